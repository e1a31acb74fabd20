"""The simulator on a real pseudo-terminal, read by plain pyserial: byte-for-byte Marlin replies."""

import os
import signal
import subprocess
import sys
import time

import pytest
import serial

from gatekeeper.printer.protocol import frame, line_reset
from gatekeeper.printer.simulator import VirtualPrinter, run_pty

# Marlin MarlinCore.cpp setup(): "start", the reset cause and "Marlin <version>" bare, then echo: lines.
MARLIN_BANNER = (b"start\n"
                 b" External Reset\n"
                 b"Marlin 2.1.2.1\n"
                 b"echo: Last Updated: 2023-07-13 | Author: (simulated)\n"
                 b"echo: Compiled: Dec 12 2026\n"
                 b"echo: Free Memory: 2873  PlannerBufferBytes: 1152\n"
                 b"echo:V86 stored settings retrieved (725 bytes; crc 58429)\n"
                 b"echo:SD card ok\n")


def _read_exactly(port, n, limit_s=3.0):
    data = b""
    end = time.monotonic() + limit_s
    while len(data) < n and time.monotonic() < end:
        data += port.read(n - len(data))
    return data


@pytest.fixture
def pty_printer(tmp_path):
    printer = VirtualPrinter("marlin", sd_dir=tmp_path / "sd", baud=250000)
    path = run_pty(printer)
    yield printer, path
    printer.pty_server.stop()
    printer.close()


def test_plain_pyserial_sees_marlin_bytes(pty_printer):
    printer, path = pty_printer
    with serial.Serial(path, 250000, timeout=1) as port:
        assert _read_exactly(port, len(MARLIN_BANNER)) == MARLIN_BANNER
        port.write(line_reset(0))
        assert port.readline() == b"ok\n"
        port.write(frame(1, "M105"))
        assert port.readline() == b"ok T:21.00 /0.00 B:21.00 /0.00 @:0 B@:0\n"
        port.write(b"N2 M105*0\n")
        expected = b"Error:checksum mismatch, Last Line: 1\nResend: 2\n"
        assert _read_exactly(port, len(expected)) == expected
        port.write(frame(2, "M114"))
        assert port.readline() == b"X:0.00 Y:0.00 Z:0.00 E:0.00 Count X:0 Y:0 Z:0\n"
        assert port.readline() == b"ok\n"
        port.write(b"M999 garbage\n")  # unknown, unnumbered: taken as Marlin does
        assert port.readline() == b'echo:Unknown command: "M999 garbage"\n'
        assert port.readline() == b"ok\n"
    assert printer.executed == ["M110 N0", "M105", "M114", "M999 garbage"]


def test_each_open_is_a_board_reset_and_the_pty_survives_hosts_leaving(pty_printer):
    printer, path = pty_printer
    for attempt in range(3):
        with serial.Serial(path, 115200, timeout=1) as port:
            assert port.readline() == b"start\n"
            port.reset_input_buffer()
            port.write(line_reset(0))
            time.sleep(0.05)
            lines = []
            while not lines or lines[-1] != b"ok\n":
                line = port.readline()
                assert line, "no ok"
                lines.append(line)
            port.write(frame(1, "M117 open %d" % attempt))
            assert port.readline() == b"ok\n"
        time.sleep(0.15)  # the server notices the hang-up
    assert printer.resets == 3
    assert printer.lcd_messages == ["open 0", "open 1", "open 2"]


def test_disconnect_fault_drops_the_device_and_a_new_one_appears_at_the_link(tmp_path):
    printer = VirtualPrinter("marlin", faults="disconnect_at:2", sd_dir=tmp_path / "sd")
    link = tmp_path / "printer"
    first = run_pty(printer, link_path=link)
    try:
        assert os.path.realpath(link) == first
        with serial.Serial(str(link), 115200, timeout=0.5) as port:
            port.readline()
            port.write(line_reset(0))
            port.write(frame(1, "M105"))
            port.write(frame(2, "M105"))
            with pytest.raises(serial.SerialException):
                end = time.monotonic() + 3
                while time.monotonic() < end:
                    port.read(100)
        end = time.monotonic() + 3
        while printer.pty_server.devices_opened < 2 and time.monotonic() < end:
            time.sleep(0.05)
        assert printer.pty_server.devices_opened == 2  # the replugged board is a new device
        assert os.path.realpath(link) == printer.pty_server.path
        with serial.Serial(str(link), 115200, timeout=1) as port:
            assert port.readline() == b"start\n"
    finally:
        printer.pty_server.stop()
        printer.close()
    assert not link.exists()


def test_gatekeeper_simulate_prints_the_device_writes_the_transcript_and_stops_on_sigterm(tmp_path):
    transcript = tmp_path / "transcript.txt"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gatekeeper", "simulate", "--identity", "prusa", "--seed", "3",
         "--sd", str(tmp_path / "sd"), "--transcript", str(transcript), "--baud", "250000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        device = proc.stdout.readline().strip()
        assert device.startswith("/dev/pts/")
        for _ in range(2):  # a host closes the port and another opens it
            with serial.Serial(device, 115200, timeout=2) as port:
                assert port.readline() == b"start\n"
                port.write(line_reset(0))
                port.write(b"N1 M862.3 Q*0\n")  # bad checksum
                seen = []
                while b"MK3S\n" not in seen:
                    line = port.readline()
                    assert line, f"no answer; got {seen}"
                    seen.append(line)
                    if line == b"Resend: 1\n":  # only now: Marlin empties its buffer on an error
                        port.write(frame(1, "M862.3 Q"))
            time.sleep(0.15)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert transcript.read_text().splitlines() == ["N0 M110 N0*125", "N1 M862.3 Q*0", frame(1, "M862.3 Q").decode().strip()] * 2


def test_gatekeeper_simulate_refuses_a_bad_fault_plan():
    proc = subprocess.run([sys.executable, "-m", "gatekeeper", "simulate", "--faults", "corrupt:2"],
                          capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "corrupt:2" in proc.stderr
