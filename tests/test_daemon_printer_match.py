"""A G-code job reaches the printer only after its printer checks ran against that printer,
whatever the order of judging and connecting (`profile = "auto"`; docs/profiles.md, "Before the
printer answers"): the daemon end to end on simulated printers, queue, journal and worker."""

from __future__ import annotations

from gatekeeper.daemon import control
from gatekeeper.daemon.queue import Queue
from gatekeeper.daemon.worker import NOT_CHECKED_YET
from gatekeeper.samples import bracket_gcode
from test_daemon_helpers import assert_streamed_exactly_once, drop, gcode_commands, job_lines, make_config, new_sim, run_once


def _drop_pair(root):
    """A job sliced for a 0.6 mm nozzle and one for 0.4 mm (the MK3S's): the commands of the second."""
    drop(root, "wide.gcode", "\n".join(bracket_gcode(nozzle_diameter_mm=0.6)) + "\n")
    return gcode_commands(drop(root, "fits.gcode", "\n".join(bracket_gcode()) + "\n"))


def _config(root, port):
    return make_config(root, port, printer={"require_clear": False})  # both jobs go, one after the other


def _assert_wide_held_fits_sent(jobs, printer, commands):
    by_name = {job.name: job for job in jobs}
    wide, fits = by_name["wide"], by_name["fits"]
    assert wide.state == "held", (wide.state, wide.reasons)
    assert any("0.6 mm nozzle" in r and "but the printer has 0.4 mm" in r and "prusa-mk3s" in r for r in wide.reasons), \
        wide.reasons
    assert fits.state == "done", (fits.state, fits.reasons)
    assert_streamed_exactly_once(printer.executed, commands)
    assert job_lines(printer.executed) == commands  # nothing of the 0.6 mm job reached the printer


def test_a_job_judged_before_the_printer_answered_is_checked_against_it_before_it_is_sent(tmp_path):
    root = tmp_path / "queue"
    commands = _drop_pair(root)
    judged = run_once(_config(root, str(tmp_path / "ttyNONE")))  # no printer yet: judged, left ready
    assert {job.name: job.state for job in judged} == {"wide": "ready", "fits": "ready"}
    wide = next(job for job in judged if job.name == "wide")
    assert NOT_CHECKED_YET in wide.warnings
    assert wide.resolution["sources"]["profile"] == "auto: the printer has not answered M115 yet"
    printer, port = new_sim(identity="mk3s")
    _assert_wide_held_fits_sent(run_once(_config(root, port)), printer, commands)


def test_a_job_judged_against_another_printer_is_checked_against_the_one_it_goes_to(tmp_path):
    root = tmp_path / "queue"
    Queue(root).close()
    queue = Queue(root)
    control.pause_queue(queue, "judge now, print later")
    commands = _drop_pair(root)
    other, other_port = new_sim(identity="marlin-3d-printer")  # answers, matches no profile, says no nozzle
    judged = run_once(_config(root, other_port))
    assert {job.name: job.state for job in judged} == {"wide": "ready", "fits": "ready"}
    control.start_queue(queue, "the MK3S is on the port now")
    queue.close()
    printer, port = new_sim(identity="mk3s")
    _assert_wide_held_fits_sent(run_once(_config(root, port)), printer, commands)
    assert job_lines(other.executed) == []


def test_a_person_released_job_is_theirs_and_is_not_checked_again(tmp_path):
    root = tmp_path / "queue"
    drop(root, "wide.gcode", "\n".join(bracket_gcode(nozzle_diameter_mm=0.6)) + "\n")
    printer, port = new_sim(identity="mk3s")
    config = _config(root, port)
    held = run_once(config)[0]
    assert held.state == "held" and any("0.6 mm nozzle" in r for r in held.reasons)  # judged on the MK3S itself
    queue = Queue(root)
    control.release_job(queue, held.id, "a 0.6 mm nozzle is fitted now", config=config)
    queue.close()
    assert run_once(config)[0].state == "done"


def test_real_prusa_slicer_gcode_for_a_06_mm_nozzle_is_held_on_the_mk3s_in_either_order(tmp_path):
    import subprocess

    from gatekeeper.samples import good_bracket
    from programs import require_program

    slicer = require_program("prusa-slicer", package="prusa-slicer")
    stl = tmp_path / "bracket.stl"
    stl.write_bytes(good_bracket().export(file_type="stl"))
    sliced = tmp_path / "n06.gcode"
    subprocess.run([slicer, "--export-gcode", str(stl), "--nozzle-diameter", "0.6", "--output", str(sliced)],
                   check=True, capture_output=True, timeout=300)
    for order in ("judged first", "connected first"):
        root = tmp_path / order.replace(" ", "-")
        drop(root, "n06.gcode", sliced.read_bytes())
        printer, port = new_sim(identity="mk3s")
        if order == "judged first":
            assert run_once(_config(root, str(tmp_path / "ttyNONE")))[0].state == "ready"
        job = run_once(_config(root, port))[0]
        assert job.state == "held", (order, job.state, job.reasons)
        assert any("0.6 mm nozzle" in r and "0.4 mm" in r for r in job.reasons), (order, job.reasons)
        assert job_lines(printer.executed) == [], order


def test_a_running_daemon_checks_a_job_against_the_printer_that_turns_up_on_its_port(tmp_path):
    from gatekeeper.printer.simulator import VirtualPrinter, run_pty
    from test_daemon_helpers import DaemonThread, queue_jobs, wait_for

    root = tmp_path / "queue"
    device = tmp_path / "ttyPRINTER"  # nothing there yet: the first connection attempt fails
    commands = _drop_pair(root)

    def states():
        return {job.name: job.state for job in queue_jobs(root)}

    with DaemonThread(_config(root, str(device))):
        wait_for(lambda: states() == {"wide": "ready", "fits": "ready"}, timeout_s=60, what="both judged, no printer")
        printer = VirtualPrinter("mk3s", clock_speed=2000.0)
        run_pty(printer, link_path=device)  # the printer is switched on: a real pty behind the port's name
        try:
            wait_for(lambda: states() == {"wide": "held", "fits": "done"}, timeout_s=60, what="the MK3S's verdicts")
        finally:
            printer.pty_server.stop()
            printer.close()
    _assert_wide_held_fits_sent(queue_jobs(root), printer, commands)
