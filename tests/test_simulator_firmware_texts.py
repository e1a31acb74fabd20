"""The simulated printers send what the firmware sources print (each test names its source file)."""

import itertools

import pytest
import serial

import gatekeeper.printer  # noqa: F401 - registers sim://
from gatekeeper.printer.jobs import parse_sd_status
from gatekeeper.printer.protocol import Error, parse_reply
from gatekeeper.printer.sim.testhost import SimpleHost
from gatekeeper.printer.simulator import VirtualPrinter, forget_printer, register_printer

_names = itertools.count()


@pytest.fixture
def session(tmp_path):
    opened = []

    def _make(identity):
        name = f"fwtexts-{identity}-{next(_names)}"
        printer = register_printer(name, VirtualPrinter(identity, sd_dir=tmp_path / "sd"))
        port = serial.serial_for_url(f"sim://{name}", timeout=1)
        host = SimpleHost(port, timeout_s=5.0)
        host.read_lines(quiet_s=0.05)
        host.reset_lines()
        opened.append((name, port))
        return host, printer

    yield _make
    for name, port in opened:
        port.close()
        forget_printer(name)


def test_prusa_reports_an_unknown_m_code_bare(session):
    # prusa3d/Prusa-Firmware Firmware/messages.cpp MSG_UNKNOWN_CODE "Unknown %c code: %s\n"
    host, _ = session("prusa")
    lines = host.command("M9999")
    assert lines == ["Unknown M code: M9999", "ok"]
    assert isinstance(parse_reply(lines[0]), Error) and parse_reply(lines[0]).kind == "unknown_command"


def test_marlin_writes_uploaded_lines_with_crlf(session, tmp_path):
    # MarlinFirmware/Marlin Marlin/src/sd/cardreader.cpp write_command: the command, then '\r', '\n'
    host, _ = session("marlin")
    host.command("M28 crlf.gco")
    host.command("G28")
    host.command("M29")
    assert (tmp_path / "sd" / "crlf.gco").read_bytes() == b"G28\r\n"


def test_klipper_virtual_sdcard_texts(session, tmp_path):
    # Klipper3d/klipper klippy/extras/virtual_sdcard.py
    host, _ = session("klipper")
    (tmp_path / "sd").mkdir(exist_ok=True)
    (tmp_path / "sd" / "part.gcode").write_text("G28\n")
    assert host.command("M21") == ["SD card ok", "ok"]  # cmd_M21: bare, no echo:
    assert host.command("M27") == ["Not SD printing.", "ok"]  # cmd_M27: with its period
    assert parse_sd_status(["Not SD printing.", "ok"]) is None
    # cmd_M23: "File opened:%s Size:%d" (no spaces), then "File selected"
    assert host.command("M23 part.gcode") == ["File opened:part.gcode Size:4", "File selected", "ok"]
    assert host.command("M27") == ["SD printing byte 0/4", "ok"]  # a selected file reports its position
    for code in ("M28 x.gcode", "M29", "M30 part.gcode"):  # cmd_error
        assert host.command(code) == ["!! SD write not supported", "ok"]
    assert (tmp_path / "sd" / "part.gcode").exists()


def test_prusa_m27_while_printing_and_paused(session, tmp_path):
    # prusa3d/Prusa-Firmware Firmware/cardreader.cpp getStatus
    host, printer = session("prusa")
    (tmp_path / "sd").mkdir(exist_ok=True)
    (tmp_path / "sd" / "long.gco").write_text("".join(f"G1 X{i % 2 * 50} F6000\n" for i in range(400)))
    host.command("M23 long.gco")
    host.command("M24")
    lines = [line for line in host.command("M27") if not line.startswith("echo:busy")]
    assert lines[0] == "long.gco" and lines[1].startswith("SD printing byte ") and lines[2] == "00:00"
    host.command("M25")
    assert [line for line in host.command("M27") if not line.startswith("echo:busy")] == ["SD print paused", "ok"]
    host.command("M524")
    assert host.command("M27") == ["Not SD printing", "ok"]
