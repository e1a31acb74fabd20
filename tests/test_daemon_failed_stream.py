"""End to end, a real daemon (`gatekeeper watch --once`) and the simulated printer on a real pty
that does not reset when the port opens (native USB, Klipper): a refused spelling never reaches
the printer, and whatever stops a stream, the printer is left with its heaters off, on a fresh
line framing, confirmed by a temperature report, or the daemon says loudly that it is not."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import serial

from gatekeeper.printer.protocol import parse_host_line
from gatekeeper.printer.safety import heater_targets
from gatekeeper.printer.sim.testhost import SimpleHost
from gatekeeper.samples import bracket_gcode
from test_daemon_helpers import (drop, gcode_commands, job_lines, pty_simulator, queue_jobs, start_watch,
                                 write_config_file)

MAKE_SAFE = ["M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F600", "G90", "M84"]


def _run(tmp_path: Path, device: str, gcode: str, **tables) -> tuple:
    """Drop one job, run the daemon once against `device`: (the job, the daemon's log, notifications)."""
    root = tmp_path / "queue"
    notes = tmp_path / "notes.jsonl"
    config = write_config_file(tmp_path / "gatekeeper.toml", root,
                               notify={"command": ["sh", "-c", f"cat >> {notes}; echo >> {notes}"]},
                               printer={"reconnect_s": 0.3, "timeout_s": 2.0}, **tables)
    text = config.read_text().split("\n", 1)  # the profile's limits judge the temperatures (a top-level key)
    config.write_text(f'{text[0]}\nprofile = "creality-ender3-v2"\n{text[1]}')
    drop(root, "job.gcode", gcode)
    log = tmp_path / "daemon.log"
    proc = start_watch(config, device, log, "--once")
    assert proc.wait(600) == 0, log.read_text()  # generous: a loaded machine is slow, not wrong
    (job,) = queue_jobs(root)
    sent = [json.loads(line) for line in notes.read_text().splitlines() if line.strip()] if notes.exists() else []
    return job, log.read_text(), sent


def _with(inserted: str, after: str = "M109 S210") -> str:
    lines = bracket_gcode()
    at = lines.index(next(line for line in lines if line.startswith(after))) + 1
    return "\n".join(lines[:at] + [inserted] + lines[at:]) + "\n"


@pytest.mark.parametrize("spelling", ["M0500", "M0104 S400", "(x)M500", "m0112"])
def test_a_refused_spelling_is_held_and_never_reaches_the_printer(tmp_path, spelling):
    with pty_simulator(line_time_s=0.001, clock_speed=2000.0, reset_on_open=False) as (printer, device):
        job, log, notes = _run(tmp_path, device, _with(spelling))
        received = list(printer.transcript)
        assert job.state == "held", (job.reason, log)
        assert "refused" in job.reason or "400 °C" in job.reason
        assert job_lines(printer.executed) == []  # not one line of the job
        assert not any(spelling.split()[0].lower() in line.lower() for line in received)
        assert printer.heaters.hotend.target == 0 and printer.heaters.bed.target == 0
        assert [n["state"] for n in notes] == ["held"]


def _commands(transcript: list[str]) -> list[tuple[int | None, str, bool]]:
    """(line number, command, framing valid) of each line the printer received, as it checks them."""
    out, last = [], None
    for raw in transcript:
        line = parse_host_line(raw.encode("latin-1"), last_line_no=last)
        if line.valid and line.line_no is not None:
            last = line.line_no
        out.append((line.line_no, line.command, line.valid))
    return out


def test_a_stream_stopped_by_a_line_the_printer_never_reads_is_made_safe_on_a_fresh_framing(tmp_path):
    # line 300 arrives damaged on every send: the printer asks for it again and again until the
    # link gives up (a resend loop), with the hotend at 210 °C and the bed at 60 °C
    with pty_simulator(line_time_s=0.001, clock_speed=2000.0, reset_on_open=False,
                       faults="garble_at:300") as (printer, device):
        job, log, notes = _run(tmp_path, device, "\n".join(bracket_gcode()) + "\n")
        received = _commands(list(printer.transcript))
        executed = job_lines(printer.executed)
        hotend, bed = printer.heaters.hotend, printer.heaters.bed
    assert job.state == "interrupted", job.reason
    assert "resend loop" in job.reason and "M105 confirms hotend" in job.reason and "bed" in job.reason
    source = tmp_path / "source.gcode"
    source.write_text("\n".join(bracket_gcode()) + "\n")
    commands = gcode_commands(source)
    n = job.last_acked
    assert 200 < n < len(commands) and executed == commands[:n] + MAKE_SAFE  # the rest of the job never ran
    # after the last copy of line 300: renumbered from 0, every make-safe line taken, then M105
    last_300 = max(i for i, (number, _c, _v) in enumerate(received) if number == 300)
    after = received[last_300 + 1:]
    assert after[0] == (0, "M110 N0", True)
    assert [c for _n, c, _v in after[1:len(MAKE_SAFE) + 2]] == MAKE_SAFE + ["M105"]
    assert all(valid for _n, _c, valid in after[:len(MAKE_SAFE) + 2])
    assert [n for n, _c, _v in after[1:len(MAKE_SAFE) + 2]] == list(range(1, len(MAKE_SAFE) + 2))
    assert hotend.target == 0 and bed.target == 0  # the simulated board's own state, not the host's word
    assert [n["state"] for n in notes] == ["interrupted"] and "M105 confirms" in notes[0]["reason"]


def test_a_printer_that_cannot_be_confirmed_safe_is_said_so_loudly(tmp_path):
    # thermal runaway at line 300: the firmware kills itself and answers nothing until reset
    with pty_simulator(line_time_s=0.001, clock_speed=2000.0, reset_on_open=False,
                       faults="fatal_at:300") as (printer, device):
        job, log, notes = _run(tmp_path, device, "\n".join(bracket_gcode()) + "\n")
        received = _commands(list(printer.transcript))
    assert job.state == "interrupted", job.reason
    assert "THE PRINTER WAS NOT CONFIRMED SAFE" in job.reason and "halted" in job.reason
    assert "ERROR" in log and "NOT CONFIRMED SAFE" in log
    assert notes and "NOT CONFIRMED SAFE" in notes[0]["reason"]
    fatal = next(i for i, (number, _c, _v) in enumerate(received) if number == 300)
    assert not {c for _n, c, _v in received[fatal + 1:]} & set(MAKE_SAFE)  # no make-safe line to a halted board


def test_gatekeeper_simulate_no_reset_on_open_reports_its_heaters_off_after_the_failed_stream(tmp_path):
    """The same through `gatekeeper simulate --no-reset-on-open` in its own process: its transcript
    file, and its own M105 asked afterwards through a second open of the pty (no reset: the state
    is the one the daemon left)."""
    transcript = tmp_path / "transcript.txt"
    proc = subprocess.Popen([sys.executable, "-m", "gatekeeper", "simulate", "--no-reset-on-open", "--baud", "0",
                             "--clock", "2000", "--faults", "garble_at:300", "--transcript", str(transcript)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        device = proc.stdout.readline().strip()
        assert device.startswith("/dev/"), proc.stderr.read()
        job, log, notes = _run(tmp_path, device, "\n".join(bracket_gcode()) + "\n")
        with serial.Serial(device, timeout=1) as port:
            host = SimpleHost(port)
            assert host.read_lines(quiet_s=0.2) == []  # no banner: the board was not reset
            host.reset_lines()
            report = heater_targets(host.command("M105"))
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    assert job.state == "interrupted" and "M105 confirms" in job.reason, job.reason
    assert report.hotend[1] == 0 and report.bed[1] == 0
    received = _commands(transcript.read_text(encoding="latin-1").splitlines())
    assert any(c == "M104 S210" for _n, c, _v in received)  # it was hot
    last_300 = max(i for i, (number, _c, _v) in enumerate(received) if number == 300)
    after = received[last_300 + 1:last_300 + len(MAKE_SAFE) + 3]
    assert after == [(0, "M110 N0", True)] + [(i + 1, c, True) for i, c in enumerate(MAKE_SAFE + ["M105"])]
