"""The daemon end to end: real queue folders, watchdog, SQLite, the worker process, and the
simulated Marlin printer on sim:// and on a real pseudo-terminal."""

from __future__ import annotations

import http.server
import json
import threading
import time

import pytest

from gatekeeper.daemon import control
from gatekeeper.daemon.queue import Queue
from gatekeeper.samples import bracket_gcode, good_bracket, island_block, leaky_box, write_samples
from test_daemon_helpers import (
    DaemonThread,
    assert_streamed_exactly_once,
    drop,
    gcode_commands,
    job_lines,
    make_config,
    new_sim,
    pty_simulator,
    queue_jobs,
    run_once,
    wait_for,
)


def _stl(mesh) -> bytes:
    return mesh.export(file_type="stl")


def _by_name(jobs):
    return {job.name: job for job in jobs}


@pytest.fixture
def pty_port():
    with pty_simulator(clock_speed=2000.0) as served:
        yield served


@pytest.mark.parametrize("transport", ["sim", "pty"])
def test_good_model_with_gcode_is_released_and_every_line_executed_once(tmp_path, transport, request):
    if transport == "sim":
        printer, port = new_sim()
    else:
        printer, port = request.getfixturevalue("pty_port")
    root = tmp_path / "queue"
    drop(root, "bracket.stl", _stl(good_bracket()))
    commands = gcode_commands(drop(root, "bracket.gcode", "\n".join(bracket_gcode()) + "\n"))
    jobs = run_once(make_config(root, port))
    assert [(j.name, j.state) for j in jobs] == [("bracket", "awaiting_clear")]
    job = jobs[0]
    assert job.decision == "release" and job.last_acked == len(commands) == job.lines_total
    assert_streamed_exactly_once(printer.executed, commands)
    assert job_lines(printer.executed) == commands  # nothing else of any job reached the printer
    states = [t.to_state for t in job.transitions if t.from_state != t.to_state]
    assert states == ["queued", "analysing", "ready", "releasing", "printing", "awaiting_clear"]
    assert "final M400" in job.reason
    # the job's G-code set the resolution, and the report says so
    assert job.resolution["sources"]["layer_height_mm"].startswith("gcode")
    assert (root / job.reports["json"]).is_file() and (root / job.folder / "bracket.gcode").is_file()
    assert job.folder.startswith("released/")


def test_leaky_model_is_held_and_the_printer_gets_only_the_notice(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "leaky box.stl", _stl(leaky_box()))
    drop(root, "leaky box.gcode", "\n".join(bracket_gcode()) + "\n")  # G-code that would print: never sent
    # the model alone decides (`toolpaths = false`, as before pairs were checked): tests/slicers/test_pairs.py
    # has the pairs the G-code decides
    jobs = run_once(make_config(root, port, analysis={"toolpaths": False}))
    job = _by_name(jobs)["leaky box"]
    assert job.state == "held" and job.decision == "hold" and job.folder.startswith("held/")
    assert any("watertight" in r or "leak" in r or "open" in r for r in job.reasons), job.reasons
    assert job_lines(printer.executed) == []
    assert [c for c in printer.executed if c.startswith("M117")] == ["M117 Held: leaky box"]
    assert printer.lcd_messages == ["Held: leaky box"]


def test_island_is_held_with_where_it_starts(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "island.stl", _stl(island_block()))
    job = run_once(make_config(root, port))[0]
    assert job.state == "held"
    assert any("island" in r.lower() or "mid-air" in r for r in job.reasons), job.reasons
    assert job_lines(printer.executed) == []


def test_model_waits_for_its_gcode_under_the_same_stem(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    config = make_config(root, port, watch={"pairing_wait_s": 5.0})
    with DaemonThread(config):
        drop(root, "pair.stl", _stl(good_bracket()))
        time.sleep(0.6)
        assert [j.state for j in queue_jobs(root)] == []  # still waiting for its G-code
        commands = gcode_commands(drop(root, "pair.gcode", "\n".join(bracket_gcode()) + "\n"))
        job = wait_for(lambda: next((j for j in queue_jobs(root) if j.state == "awaiting_clear"), None),
                       what="the paired job to print")
    assert {f.role for f in job.files} == {"model", "gcode"}
    assert_streamed_exactly_once(printer.executed, commands)


def test_a_model_alone_is_judged_after_the_pairing_wait_and_handed_off(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "solo.stl", _stl(good_bracket()))
    job = run_once(make_config(root, port))[0]
    assert job.state == "released" and job.release_mode == "handoff"
    assert job_lines(printer.executed) == []
    assert [c for c in printer.executed if c.startswith("M117")] == ["M117 Ready: solo"]


def test_gcode_only_job_is_judged_by_its_toolpaths_and_streamed(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    commands = gcode_commands(drop(root, "only.gcode", "\n".join(bracket_gcode()) + "\n"))
    job = run_once(make_config(root, port))[0]
    assert job.state == "awaiting_clear", job.reasons
    assert_streamed_exactly_once(printer.executed, commands)


def test_gcode_sliced_for_another_nozzle_is_held(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "nozzle.stl", _stl(good_bracket()))
    drop(root, "nozzle.gcode", "\n".join(bracket_gcode(nozzle_diameter_mm=0.6)) + "\n")
    job = run_once(make_config(root, port))[0]
    assert job.state == "held"
    assert any("0.6 mm nozzle" in r for r in job.reasons), job.reasons
    assert job_lines(printer.executed) == []


def test_a_printer_of_another_machine_type_gets_nothing(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "typed.stl", _stl(good_bracket()))
    drop(root, "typed.gcode", "\n".join(bracket_gcode()) + "\n")
    job = run_once(make_config(root, port, printer={"machine_type": "Prusa-MK4"}))[0]
    assert job.state == "held" and "MACHINE_TYPE" in job.reason and "Prusa-MK4" in job.reason
    assert job_lines(printer.executed) == []


def test_pause_holds_back_releases_until_start(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    Queue(root).close()
    queue = Queue(root)
    control.pause_queue(queue, "maintenance")
    drop(root, "p.stl", _stl(good_bracket()))
    commands = gcode_commands(drop(root, "p.gcode", "\n".join(bracket_gcode()) + "\n"))
    config = make_config(root, port)
    job = run_once(config)[0]
    assert job.state == "ready" and job_lines(printer.executed) == []  # judged, not sent
    control.start_queue(queue, "done")
    job = run_once(config)[0]
    assert job.state == "awaiting_clear"
    assert_streamed_exactly_once(printer.executed, commands)
    queue.close()


def test_the_next_print_waits_until_the_bed_is_cleared(tmp_path, capsys):
    import argparse

    printer, port = new_sim()
    root = tmp_path / "queue"
    first = gcode_commands(drop(root, "one.gcode", "\n".join(bracket_gcode(origin_mm=(90.0, 90.0))) + "\n"))
    second = gcode_commands(drop(root, "two.gcode", "\n".join(bracket_gcode(origin_mm=(120.0, 120.0))) + "\n"))
    config = make_config(root, port)
    jobs = _by_name(run_once(config))
    assert jobs["one"].state == "awaiting_clear" and jobs["two"].state == "ready"
    assert job_lines(printer.executed) == first
    assert control.clear_printer(argparse.Namespace(config=None, queue=str(root))) == 0
    assert "done" in capsys.readouterr().out
    jobs = _by_name(run_once(config))
    assert jobs["one"].state == "done" and jobs["two"].state == "awaiting_clear"
    assert job_lines(printer.executed) == first + second


def test_person_overrides_are_journaled_and_a_release_needs_a_reason(tmp_path, capsys):
    from gatekeeper.cli import main

    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "held.stl", _stl(leaky_box()))
    drop(root, "held.gcode", "\n".join(bracket_gcode()) + "\n")
    config = make_config(root, port, analysis={"toolpaths": False})  # the leaky model decides
    job = run_once(config)[0]
    assert job.state == "held"
    assert main(["jobs", "release", str(job.id), "--queue", str(root)]) == 2
    assert "--reason" in capsys.readouterr().err
    assert main(["jobs", "release", str(job.id), "--queue", str(root), "--reason", "open top is intended"]) == 0
    job = run_once(config)[0]
    assert job.state == "awaiting_clear"
    entered_ready = [t for t in job.transitions if t.to_state == "ready"]
    assert entered_ready[-1].reason == "released by a person: open top is intended"
    assert entered_ready[-1].actor.startswith("user ")
    capsys.readouterr()
    assert main(["jobs", "list", "--json", "--queue", str(root)]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert {"id", "files", "state", "decision", "reasons", "report"} <= set(listed[0])
    assert listed[0]["state"] == "awaiting_clear"
    # retry, hold, cancel, remove: each a journaled transition
    queue = Queue(root)
    control.clear_bed(queue)
    assert control.retry_job(queue, job.id, "again").state == "queued"
    assert control.hold_job(queue, job.id, "wait").state == "held"
    assert control.cancel_job(queue, job.id, "no").state == "cancelled"
    assert (root / job.reports["json"]).is_file()
    assert control.remove_job(queue, job.id).state == "removed"
    assert not any((root / "held").iterdir()) and not (root / job.reports["json"]).exists()
    queue.close()


def test_cancel_stops_the_stream_after_the_acknowledged_line_and_makes_safe(tmp_path):
    printer, port = new_sim(line_time_s=0.002)
    root = tmp_path / "queue"
    commands = gcode_commands(drop(root, "long.gcode", "\n".join(bracket_gcode()) + "\n"))
    with DaemonThread(make_config(root, port)):
        job = wait_for(lambda: next((j for j in queue_jobs(root) if j.state == "printing" and (j.last_acked or 0) > 100),
                                    None), what="the stream to be under way")
        queue = Queue(root)
        control.cancel_job(queue, job.id, "wrong colour")
        job = wait_for(lambda: next((j for j in queue_jobs(root) if j.state == "cancelled"), None), what="cancel")
        queue.close()
    sent = job_lines(printer.executed)
    acked = job.last_acked
    assert 100 < acked < len(commands)
    assert sent[:acked] == commands[:acked]  # the acknowledged prefix, each line once
    assert sent[acked:] == ["M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F600", "G90", "M84"]
    assert f"interrupted at line {acked} of {len(commands)}" in job.reason and "wrong colour" in job.reason


def test_printer_disconnecting_mid_job_is_interrupted_at_the_last_acknowledged_line(tmp_path):
    printer, port = new_sim(faults="disconnect_at:400")
    root = tmp_path / "queue"
    commands = gcode_commands(drop(root, "cut.gcode", "\n".join(bracket_gcode()) + "\n"))
    job = run_once(make_config(root, port))[0]
    assert job.state == "interrupted", job.reason
    assert job.last_acked is not None and 0 < job.last_acked < len(commands)
    assert f"interrupted at line {job.last_acked} of {len(commands)}" in job.reason
    sent = job_lines(printer.executed)
    assert sent[:job.last_acked] == commands[:job.last_acked]
    assert len(sent) <= job.last_acked + 1  # at most the line in flight when the cable went


class _Hook(http.server.BaseHTTPRequestHandler):
    received: list = []

    def do_POST(self):  # noqa: N802 - http.server's name
        body = self.rfile.read(int(self.headers["Content-Length"]))
        _Hook.received.append((self.headers["Content-Type"], body))
        self.send_response(204)
        self.end_headers()

    def log_message(self, *args):
        pass


def test_held_job_posts_its_summary_and_report_png_to_the_webhook(tmp_path):
    server = http.server.HTTPServer(("127.0.0.1", 0), _Hook)
    _Hook.received = []
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        printer, port = new_sim()
        root = tmp_path / "queue"
        drop(root, "hook.stl", _stl(leaky_box()))
        log = tmp_path / "notified.json"
        config = make_config(root, port, notify={"webhook": f"http://127.0.0.1:{server.server_port}/hook",
                                                 "command": ["sh", "-c", f"cat > '{log}'"]})
        job = run_once(config)[0]
    finally:
        server.shutdown()
        server.server_close()
    assert job.state == "held"
    assert len(_Hook.received) == 1
    content_type, body = _Hook.received[0]
    assert content_type.startswith("multipart/form-data; boundary=")
    summary = json.loads(body.split(b"\r\n\r\n", 1)[1].split(b"\r\n--", 1)[0])
    assert summary["id"] == job.id and summary["state"] == "held" and summary["reasons"] == job.reasons
    if "png" in job.reports:
        assert b"\x89PNG" in body and b'name="report"' in body
    assert json.loads(log.read_text())["name"] == "hook"


def test_bad_input_never_stops_the_daemon(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "garbage.stl", b"solid x\nfacet normal nonsense\n")
    drop(root, "empty.stl", b"")
    drop(root, "notes.txt", "hello")
    drop(root, "orphan.rules.toml", "[ruleset]\n")
    drop(root, "fine.gcode", "\n".join(bracket_gcode()) + "\n")
    lines = bracket_gcode(origin_mm=(80.0, 80.0))
    drop(root, "eeprom.gcode", "\n".join(lines[:12] + ["M500"] + lines[12:]) + "\n")
    jobs = _by_name(run_once(make_config(root, port)))
    assert jobs["eeprom"].state == "held" and any("M500" in r for r in jobs["eeprom"].reasons)
    assert jobs["garbage"].state == "held" and "garbage.stl" in jobs["garbage"].reasons[0]
    assert jobs["empty"].state == "held" and "empty.stl" in jobs["empty"].reasons[0]
    assert jobs["notes"].state == "held" and "not a model or G-code file (.txt)" in jobs["notes"].reason
    assert jobs["orphan"].state == "held" and "rules file" in jobs["orphan"].reason
    assert jobs["fine"].state == "awaiting_clear"
    assert "M500" not in printer.executed
    for job in jobs.values():
        assert "\n" not in job.reason and "Traceback" not in job.reason


def test_an_analysis_over_its_time_limit_fails_and_the_next_job_goes_on(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "slow.stl", _stl(good_bracket()))
    config = make_config(root, port, resolution={"layer_height_mm": 0.02, "xy_mm": 0.02},
                         analysis={"timeout_s": 0.5})
    job = run_once(config)[0]
    assert job.state == "failed" and "longer than 0.5 s" in job.reason


def test_watch_without_a_port_says_so_and_exits_2(tmp_path, capsys):
    from gatekeeper.cli import main

    assert main(["watch", "--queue", str(tmp_path / "q"), "--once"]) == 2
    err = capsys.readouterr().err
    assert "no printer port configured" in err and "--port sim://" in err


def test_watch_once_on_the_command_line_with_the_builtin_simulator(tmp_path, capsys):
    from gatekeeper.cli import main

    root = tmp_path / "queue"
    write_samples(root / "incoming")
    config = tmp_path / "gatekeeper.toml"
    config.write_text('[resolution]\nlayer_height_mm = 0.5\nxy_mm = 0.5\n[watch]\nsettle_s = 0\npairing_wait_s = 0.5\n')
    assert main(["watch", "--config", str(config), "--queue", str(root), "--port", "sim://", "--once"]) == 0
    states = {j.name: j.state for j in queue_jobs(root)}
    assert states == {"good": "awaiting_clear", "leaky": "held", "island": "held"}


def test_sd_release_uploads_the_analysed_file_then_starts_it(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "card.stl", _stl(good_bracket()))
    commands = gcode_commands(drop(root, "card.gcode", "\n".join(bracket_gcode()) + "\n"))
    job = run_once(make_config(root, port, printer={"release": "sd"}))[0]
    assert job.state == "awaiting_clear", job.reason
    assert job.release_mode == "sd" and "SD card" in job.reason
    host = printer.executed
    assert "M24" in host and host.index("M23 CARD.GCO") < host.index("M24")
    assert printer.sd.executed == commands[:-1]  # the file printed from the card is the analysed one, once
    assert host[-1] == "M400" or "M400" in host[host.index("M24"):]


def test_printer_clear_command_lets_the_next_job_print(tmp_path, capsys):
    from gatekeeper.cli import main

    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "a.gcode", "\n".join(bracket_gcode(origin_mm=(90.0, 90.0))) + "\n")
    run_once(make_config(root, port))
    assert main(["printer", "clear", "--queue", str(root)]) == 0
    assert "done" in capsys.readouterr().out
    (job,) = queue_jobs(root)
    assert job.state == "done" and job.transitions[-1].actor.startswith("user ")


def test_after_a_restart_the_printers_m27_decides_about_an_sd_print(tmp_path):
    """Opening a Marlin board's USB port resets it (DTR), which ends its SD print: M27 then
    reports no print, and the job is interrupted for a person, never started again."""
    printer, port = new_sim(clock_speed=60.0)  # slow clock: heating takes seconds of the SD print
    root = tmp_path / "queue"
    drop(root, "long.stl", _stl(good_bracket()))
    commands = gcode_commands(drop(root, "long.gcode", "\n".join(bracket_gcode()) + "\n"))
    config = make_config(root, port, printer={"release": "sd"})
    with DaemonThread(config):  # stopping the daemon leaves the printer's own SD print running
        wait_for(lambda: any(j.state == "printing" for j in queue_jobs(root)), what="the SD print to start")
    (job,) = queue_jobs(root)
    assert job.state == "printing" and printer.sd.executed != commands[:-1]  # still running on the printer
    job = run_once(config)[0]
    assert job.state == "interrupted" and "no longer prints this SD file" in job.reason
    assert printer.sd.executed == commands[:len(printer.sd.executed)]  # a prefix, each line once
    assert printer.executed.count("M24") == 1  # never started twice


def test_a_second_daemon_on_the_same_queue_is_refused(tmp_path):
    from gatekeeper.daemon.service import Daemon
    from gatekeeper.errors import GatekeeperError

    _printer, port = new_sim()
    root = tmp_path / "queue"
    with DaemonThread(make_config(root, port)):
        with pytest.raises(GatekeeperError, match="another gatekeeper daemon"):
            Daemon(make_config(root, port), once=True).run()


def test_a_broken_rule_file_or_unknown_profile_stops_watch_at_start(tmp_path, capsys):
    from gatekeeper.cli import main

    rules = tmp_path / "site.rules.toml"
    rules.write_text("[ruleset]\nname = 'site'\n[[rule]]\nname = 'x'\ncheck = 'bogus'\n")
    base = ["watch", "--queue", str(tmp_path / "q"), "--port", "sim://", "--once"]
    assert main(base + ["--rules", str(rules)]) == 2
    assert str(rules) in capsys.readouterr().err
    assert main(base + ["--rules", str(tmp_path / "absent.toml")]) == 2
    assert "no such rule file" in capsys.readouterr().err
    assert main(base + ["--profile", "no-such-printer"]) == 2
    assert "no-such-printer" in capsys.readouterr().err


def test_cancel_of_an_sd_print_sends_m524(tmp_path):
    printer, port = new_sim(clock_speed=60.0)
    root = tmp_path / "queue"
    drop(root, "sdc.stl", _stl(good_bracket()))
    drop(root, "sdc.gcode", "\n".join(bracket_gcode()) + "\n")
    with DaemonThread(make_config(root, port, printer={"release": "sd"})):
        job = wait_for(lambda: next((j for j in queue_jobs(root) if j.state == "printing"), None),
                       what="the SD print to start")
        queue = Queue(root)
        control.cancel_job(queue, job.id, "filament ran out")
        queue.close()
        job = wait_for(lambda: next((j for j in queue_jobs(root) if j.state == "cancelled"), None), what="cancel")
    assert "M524" in printer.executed[printer.executed.index("M24"):]
    assert "filament ran out" in job.reason and "M524" in job.reason


def test_gcode_for_another_printer_model_than_the_printer_reports_is_held(tmp_path):
    printer, port = new_sim(identity="prusa")
    root = tmp_path / "queue"
    drop(root, "model.stl", _stl(good_bracket()))
    drop(root, "model.gcode", "\n".join(bracket_gcode()) + "\n; printer_model = MK4\n")
    job = run_once(make_config(root, port))[0]
    assert job.state == "held"
    assert any("MK4" in r and "MK3S" in r for r in job.reasons), job.reasons
    assert job_lines(printer.executed) == []


def test_a_model_larger_than_the_build_volume_is_held(tmp_path):
    import trimesh

    printer, port = new_sim()
    root = tmp_path / "queue"
    big = trimesh.creation.box(extents=(320.0, 20.0, 10.0))
    big.apply_translation(-big.bounds[0])
    drop(root, "big.stl", _stl(big))
    job = run_once(make_config(root, port, resolution={"layer_height_mm": 2.0, "xy_mm": 2.0}))[0]
    assert job.state == "held" and any("build volume" in r for r in job.reasons), job.reasons


def test_a_rules_file_dropped_beside_a_job_tightens_its_rules(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "pair of parts.stl", _stl(good_bracket()))
    drop(root, "pair of parts.rules.toml", '[ruleset]\nname = "two"\n\n[[rule]]\nname = "two bodies"\n'
                                           'check = "bodies"\nexactly = 2\n')
    drop(root, "plain.stl", b"other header" + _stl(good_bracket())[12:])  # same part, other bytes: not a duplicate
    jobs = _by_name(run_once(make_config(root, port)))
    tightened = jobs["pair of parts"]
    assert {f.role for f in tightened.files} == {"model", "rules"}
    assert tightened.state == "held" and any("two bodies" in r for r in tightened.reasons), tightened.reasons
    assert jobs["plain"].state == "released"  # the same model without the extra rule passes


def test_a_noisy_line_still_executes_every_line_once(tmp_path):
    import re

    printer, port = new_sim(faults="corrupt:0.02,drop_ok:0.003", seed=3)
    root = tmp_path / "queue"
    commands = gcode_commands(drop(root, "noisy.gcode", "\n".join(bracket_gcode()) + "\n"))
    # a lost ok is noticed after the link's timeout: short here, so the test does not wait long
    job = run_once(make_config(root, port, printer={"timeout_s": 0.3}))[0]
    assert job.state == "awaiting_clear", job.reason
    assert job_lines(printer.executed) == commands
    resends = int(re.search(r"(\d+) resends", job.reason).group(1))
    assert resends > 0  # the faults really fired and were recovered


def test_once_with_an_unreachable_printer_judges_everything_and_exits_1(tmp_path, capsys):
    from gatekeeper.cli import main

    root = tmp_path / "queue"
    drop(root, "solo.stl", _stl(good_bracket()))
    drop(root, "part.gcode", "\n".join(bracket_gcode()) + "\n")
    config = tmp_path / "gatekeeper.toml"
    config.write_text('[resolution]\nlayer_height_mm = 0.5\nxy_mm = 0.5\n[watch]\nsettle_s = 0\npairing_wait_s = 0.3\n')
    code = main(["watch", "--config", str(config), "--queue", str(root), "--port", str(tmp_path / "ttyNONE"),
                 "--once"])
    out = capsys.readouterr().out
    assert code == 1
    states = {j.name: j.state for j in queue_jobs(root)}
    assert states == {"solo": "released", "part": "ready"}  # judged; the print waits for the printer
    assert "wait for the printer" in out and "ttyNONE" in out


def test_a_long_analysis_does_not_stall_a_stream_in_progress(tmp_path):
    printer, port = new_sim(line_time_s=0.002)
    root = tmp_path / "queue"
    config = make_config(root, port, resolution={"layer_height_mm": 0.05, "xy_mm": 0.05})  # a slow analysis
    with DaemonThread(config):
        commands = gcode_commands(drop(root, "first.gcode", "\n".join(bracket_gcode()) + "\n"))
        wait_for(lambda: any(j.state == "printing" for j in queue_jobs(root)), what="the stream")
        drop(root, "second.stl", _stl(good_bracket()))
        wait_for(lambda: any(j.name == "second" and j.state == "analysing" for j in queue_jobs(root)),
                 what="the second job's analysis")
        during = []
        while any(j.name == "second" and j.state == "analysing" for j in queue_jobs(root)) and len(during) < 12:
            during.append(len(printer.executed))
            time.sleep(0.1)
        wait_for(lambda: {j.name: j.state for j in queue_jobs(root)}.get("first") == "awaiting_clear",
                 what="the stream to finish")
    assert len(during) >= 5, "the analysis was too quick to overlap the stream"
    assert during[-1] - during[0] > 100  # lines kept going to the printer while the worker analysed
    assert job_lines(printer.executed)[:len(commands)] == commands


def test_resolution_takes_gcode_over_config_over_printer_over_profile(tmp_path):
    printer, port = new_sim(identity="prusa")  # answers M862.1 Q with its nozzle, M115 with its area
    root = tmp_path / "queue"
    drop(root, "alone.stl", _stl(good_bracket()))
    drop(root, "sliced.stl", b"other header" + _stl(good_bracket())[12:])
    drop(root, "sliced.gcode", "\n".join(bracket_gcode()) + "\n")
    jobs = _by_name(run_once(make_config(root, port, resolution={"layer_height_mm": 0.5, "xy_mm": None})))
    alone = jobs["alone"].resolution["sources"]
    assert alone["layer_height_mm"] == "cli"  # config beats printer and profile
    assert alone["nozzle_diameter_mm"].startswith("printer")  # the printer beats the profile
    assert alone["xy_mm"].startswith("printer")  # no xy in the config: the printer's nozzle
    sliced = jobs["sliced"].resolution["sources"]
    assert sliced["layer_height_mm"].startswith("gcode")  # the job's own G-code beats the config


def test_queue_commands_pause_start_and_status(tmp_path, capsys):
    from gatekeeper.cli import main

    root = tmp_path / "queue"
    assert main(["queue", "status", "--queue", str(root)]) == 2  # no queue there yet: a clear error
    assert "not a gatekeeper queue" in capsys.readouterr().err
    Queue(root).close()
    assert main(["queue", "pause", "--queue", str(root), "--reason", "nozzle change"]) == 0
    assert main(["queue", "status", "--queue", str(root)]) == 0
    assert "paused, no daemon is running" in capsys.readouterr().out
    assert main(["queue", "start", "--queue", str(root)]) == 0
    queue = Queue(root)
    assert not queue.paused
    reasons = [r[0] for r in queue._db.execute("SELECT reason FROM transitions WHERE job_id = 0 ORDER BY id")]
    assert reasons == ["nozzle change", "started by a person"]
    queue.close()


def test_a_running_daemon_picks_up_a_release_made_through_the_journal(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    with DaemonThread(make_config(root, port, analysis={"toolpaths": False})) as running:  # the model decides
        drop(root, "open top.stl", _stl(leaky_box()))
        commands = gcode_commands(drop(root, "open top.gcode", "\n".join(bracket_gcode()) + "\n"))
        job = wait_for(lambda: next((j for j in queue_jobs(root) if j.state == "held"), None), what="the hold")
        assert running.daemon.runner.connected  # the daemon holds the port; the override does not need it
        queue = Queue(root)
        control.release_job(queue, job.id, "an open box is what the customer ordered")
        queue.close()
        job = wait_for(lambda: next((j for j in queue_jobs(root) if j.state == "awaiting_clear"), None),
                       what="the released job to print")
    assert_streamed_exactly_once(printer.executed, commands)
    assert printer.lcd_messages == ["Held: open top"]
