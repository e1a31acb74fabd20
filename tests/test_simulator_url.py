"""The sim:// pyserial URL: registration, banner, line checks as Marlin 2, one printer per NAME."""

import itertools

import pytest
import serial

import gatekeeper.printer  # noqa: F401 - registers sim://
from gatekeeper.printer.protocol import Error, Ok, Resend, Start, Temperature, frame, line_reset, parse_reply
from gatekeeper.printer.sim.testhost import SimpleHost
from gatekeeper.printer.simulator import VirtualPrinter, forget_printer, get_printer, register_printer

_names = itertools.count()


@pytest.fixture
def name():
    value = f"url-test-{next(_names)}"
    yield value
    forget_printer(value)


def _open(url, **kw):
    return serial.serial_for_url(url, timeout=2, **kw)


def test_importing_the_package_registers_the_handler():
    assert "gatekeeper.printer" in serial.protocol_handler_packages


def test_open_gives_a_marlin_banner_starting_with_start(name):
    with _open(f"sim://{name}") as port:
        banner = SimpleHost(port).read_lines()
    assert isinstance(parse_reply(banner[0]), Start)
    assert banner[1:3] == [" External Reset", "Marlin 2.1.2.1"]  # MarlinCore.cpp setup(): both bare
    assert banner[-1] == "echo:SD card ok"


def test_m110_m115_m105_g1_answer_ok(name):
    with _open(f"sim://{name}") as port:
        host = SimpleHost(port)
        host.read_lines()
        assert host.reset_lines() == ["ok"]
        m115 = host.command("M115")
        assert m115[0].startswith("FIRMWARE_NAME:Marlin 2.1.2.1") and "MACHINE_TYPE:Ender-3 V2" in m115[0]
        assert any(line.startswith("Cap:SDCARD:1") for line in m115)
        assert any(line.startswith("area:{full:{min:{x:0.00") for line in m115)
        temps = parse_reply(host.command("M105")[-1])
        assert isinstance(temps, Ok) and temps.temperature.hotend == (21.0, 0.0)
        assert host.command("G1 X5 Y5 F3000") == ["ok"]
    assert get_printer(name).executed == ["M110 N0", "M115", "M105", "G1 X5 Y5 F3000"]


def test_wrong_checksum_gets_error_and_resend_without_ok_by_default(name):
    with _open(f"sim://{name}") as port:
        host = SimpleHost(port)
        host.read_lines()
        host.reset_lines()
        good = frame(1, "G1 X1")
        bad = good.replace(b"X1", b"X7")
        port.write(bad)
        assert host.read_reply() == ["Error:checksum mismatch, Last Line: 0", "Resend: 1"]
        assert host.read_lines(quiet_s=0.2) == []  # no ok follows
        port.write(good)
        assert host.read_reply() == ["ok"]
    printer = get_printer(name)
    assert printer.executed == ["M110 N0", "G1 X1"]
    assert printer.transcript[1] == bad.decode().rstrip("\n")  # the transcript keeps it as received


def test_ok_after_resend_mode_sends_marlins_extra_ok(name):
    with _open(f"sim://{name}?resend_ok=1") as port:
        host = SimpleHost(port)
        host.read_lines()
        host.reset_lines()
        port.write(frame(2, "G28"))  # line 1 expected
        assert host.read_reply() == ["Error:Line Number is not Last Line Number+1, Last Line: 0", "Resend: 1"]
        assert host.read_reply() == ["ok"]  # the ok that belongs to the error
    assert get_printer(name).executed == ["M110 N0"]


def test_numbered_line_without_checksum(name):
    with _open(f"sim://{name}") as port:
        host = SimpleHost(port)
        host.read_lines()
        host.reset_lines()
        port.write(b"N1 M105\n")
        lines = host.read_reply()
    assert parse_reply(lines[0]) == Error("checksum", "No Checksum with line number, Last Line: 0", 0)
    assert parse_reply(lines[1]) == Resend(1)


def test_simple_host_resends_and_every_line_runs_once(name):
    with _open(f"sim://{name}?faults=corrupt:0.3&seed=4") as port:
        host = SimpleHost(port)
        host.read_lines()
        host.reset_lines()
        commands = [f"G1 X{i % 50} Y{i % 37} F6000" for i in range(200)]
        for command in commands:
            host.command(command)
    printer = get_printer(name)
    assert host.resends == printer.faults.corrupted_lines > 20
    assert printer.executed == ["M110 N0"] + commands


def test_same_name_same_printer_and_each_open_is_a_reset(name):
    with _open(f"sim://{name}?identity=prusa") as port:
        SimpleHost(port).read_lines()
        first = get_printer(name)
        port.write(line_reset(0))
    with _open(f"sim://{name}") as port:
        banner = SimpleHost(port).read_lines()
        assert banner[0] == "start"
        assert get_printer(name) is first
    assert first.resets == 2
    assert first.identity.key == "prusa"


def test_exclusive_open_is_refused_while_open(name):
    with _open(f"sim://{name}", exclusive=True):
        with pytest.raises(serial.SerialException, match="exclusively lock"):
            _open(f"sim://{name}", exclusive=True)


def test_bad_options_are_one_line_serial_errors(name):
    with pytest.raises(serial.SerialException, match="unknown option 'colour'"):
        _open(f"sim://{name}?colour=red")
    with pytest.raises(serial.SerialException, match="unknown printer identity 'repetier'"):
        _open(f"sim://{name}?identity=repetier")
    with pytest.raises(serial.SerialException, match="fault 'explode:1'"):
        _open(f"sim://{name}?faults=explode:1")


def test_a_registered_printer_is_reached_by_name(name):
    printer = register_printer(name, VirtualPrinter("klipper"))
    with _open(f"sim://{name}") as port:
        host = SimpleHost(port)
        assert host.read_lines(quiet_s=0.15) == []  # Klipper prints no banner
        reply = parse_reply(host.command("M105")[-1])
    assert isinstance(reply, Ok) and reply.temperature.bed == (21.0, 0.0)
    assert printer.executed == ["M105"]


def test_unknown_printer_name_is_a_lookup_error():
    with pytest.raises(LookupError, match="sim://nobody"):
        get_printer("nobody")


def test_temperature_line_parses(name):
    with _open(f"sim://{name}") as port:
        host = SimpleHost(port)
        host.read_lines()
        host.reset_lines()
        host.command("M104 S200")
        lines = host.command("M109 S200")
    waits = [parse_reply(line) for line in lines[:-1]]
    temps = [w for w in waits if isinstance(w, Temperature)]
    assert temps and temps[0].hotend[1] == 200.0
    assert lines[-1] == "ok"
