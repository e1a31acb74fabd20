"""`gatekeeper printer info | print | clear`: output and exit codes, against `gatekeeper simulate` on a pty.

The simulator runs as its own process (as a user would start it) and the CLI as another, so
the port, the lock and the exit codes are the real ones.
"""

import json
import os
import subprocess
import sys

import pytest

from gatekeeper.cli import main

CLI = [sys.executable, "-m", "gatekeeper"]


@pytest.fixture
def env(tmp_path):
    return dict(os.environ, GATEKEEPER_LOCK_DIR=str(tmp_path / "locks"))


@pytest.fixture
def simulate(env, tmp_path):
    """Start `gatekeeper simulate` and return its device path (and the transcript file)."""
    procs = []

    def start(*options):
        transcript = tmp_path / f"transcript-{len(procs)}.txt"
        proc = subprocess.Popen([*CLI, "simulate", "--baud", "0", "--line-ms", "0", "--clock", "1000000",
                                 "--transcript", str(transcript), *options],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        procs.append(proc)
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else path
        return path, transcript

    yield start
    for proc in procs:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _run(args, env, timeout=60):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, env=env, timeout=timeout)


def test_info_json_has_the_agreed_keys(simulate, env):
    path, _ = simulate("--identity", "prusa")
    out = _run(["printer", "info", "--port", path, "--json"], env)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    for key in ("firmware_name", "firmware_version", "machine_type", "extruder_count", "uuid", "capabilities",
                "build_volume_mm", "nozzle_diameter_mm", "steps_per_mm"):
        assert key in info
    assert info["firmware_name"] == "Prusa-Firmware" and info["nozzle_diameter_mm"] == 0.4
    assert info["machine_type"] == "Prusa i3 MK3S" and info["sources"]["nozzle_diameter_mm"] == "M862.1 Q"


def test_info_text_says_where_values_came_from(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("GATEKEEPER_LOCK_DIR", str(tmp_path / "locks"))
    assert main(["printer", "info", "--port", "sim://cli-info?identity=marlin&clock=1000000"]) == 0
    text = capsys.readouterr().out
    assert "Marlin 2.1.2.1" in text and "220 x 220 x 250 mm (M115 area: (work))" in text
    assert "steps/mm" in text and "recorded" in text and "nozzle" in text and "not reported" in text


@pytest.mark.parametrize("action", ["info", "print"])
def test_a_port_that_cannot_be_opened_exits_2_with_one_line(env, tmp_path, action):
    gcode = tmp_path / "a.gcode"
    gcode.write_text("G28\n")
    args = ["printer", action, "--port", "/dev/ttyUSB98"] + ([str(gcode)] if action == "print" else [])
    out = _run(args, env)
    assert out.returncode == 2
    assert "/dev/ttyUSB98: no such serial device" in out.stderr and "by-id" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr


def test_a_port_where_nothing_answers_exits_2(env):
    master, slave = os.openpty()
    try:
        out = _run(["printer", "info", "--port", os.ttyname(slave), "--connect-timeout", "1"], env)
    finally:
        os.close(slave)
        os.close(master)
    assert out.returncode == 2 and "nothing answered" in out.stderr


def test_print_exits_0_only_when_every_line_was_acknowledged(simulate, env, tmp_path):
    path, transcript = simulate("--faults", "corrupt:0.03,drop_ok:0.02", "--seed", "3")
    gcode = tmp_path / "part.gcode"
    moves = [f"G1 X{i % 100 + 10} Y{(3 * i) % 100 + 10} E{0.01 * i:.2f} ; move {i}" for i in range(1, 400)]
    gcode.write_text("; part\nG28\nM83\n" + "\n".join(moves) + "\n")
    out = _run(["printer", "print", "--port", path, "--timeout", "0.1", str(gcode)], env)
    assert out.returncode == 0, out.stderr
    total = 2 + len(moves) + 1  # G28, M83, the moves, the final M400
    assert f"{total}/{total} lines acknowledged" in out.stdout
    resends = int(out.stdout.split("resends ")[1].split(",")[0])
    assert resends > 0  # the corruption was there, and was repaired
    received = transcript.read_text(encoding="latin-1").splitlines()  # corrupted bytes as received
    assert any(" M400*" in line for line in received)  # the final M400 went out, numbered


def test_print_exits_1_naming_the_last_acknowledged_line_when_the_printer_fails(simulate, env, tmp_path):
    path, _ = simulate("--faults", "fatal_at:52")
    gcode = tmp_path / "part.gcode"
    gcode.write_text("G28\n" + "\n".join(f"G1 X{i} Y{i}" for i in range(1, 200)) + "\n")
    out = _run(["printer", "print", "--port", path, "--no-progress", str(gcode)], env)
    assert out.returncode == 1
    assert "failed after line 50 of 201 was acknowledged (file line 50)" in out.stderr and "halted" in out.stderr


def test_print_of_an_unreadable_file_exits_2_before_connecting(env, tmp_path):
    out = _run(["printer", "print", "--port", "sim://never-opened", str(tmp_path / "missing.gcode")], env)
    assert out.returncode == 2 and "missing.gcode: cannot read" in out.stderr


def test_clear_delegates_to_the_daemon_and_opens_no_port(capsys, tmp_path):
    from gatekeeper.daemon.queue import Queue

    Queue(tmp_path / "queue").close()  # an empty queue: nothing awaits a clear bed
    assert main(["printer", "clear", "--queue", str(tmp_path / "queue"), "--reason", "bed looked clear"]) == 0
    assert "no print is awaiting a clear bed" in capsys.readouterr().out
    assert main(["printer", "clear", "--queue", str(tmp_path / "not-a-queue")]) == 2  # the daemon's own check
    assert "not a gatekeeper queue" in capsys.readouterr().err


def test_ctrl_c_during_print_makes_the_printer_safe(simulate, env, tmp_path):
    import signal
    import time

    path, transcript = simulate()
    gcode = tmp_path / "long.gcode"
    gcode.write_text("G28\n" + "\n".join(f"G1 X{i % 100 + 10} Y{(7 * i) % 100 + 10} E{0.001 * i:.3f}"
                                         for i in range(1, 30000)) + "\n")
    proc = subprocess.Popen([*CLI, "printer", "print", "--port", path, str(gcode)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (not transcript.exists() or transcript.stat().st_size < 20000):
        time.sleep(0.05)  # until the stream is well under way
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "interrupted; printer made safe (" in err and "M105 confirms hotend" in err
    received = [line.split(" ", 1)[1].rsplit("*", 1)[0] for line in
                transcript.read_text(encoding="latin-1").splitlines() if line.startswith("N") and " " in line]
    # renumbered first (a fresh framing), then the sequence, then the report that confirms it
    assert received[-9:] == ["M110 N0", "M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F600", "G90", "M84", "M105"]
    assert "M110 N0" in received[-9:]  # renumbered first: nothing of the job was replayed after the stop
