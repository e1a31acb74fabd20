"""The simulated printer's G-code: heaters, motion, reports, SD card, halt, busy, per identity."""

import itertools
import time

import pytest
import serial

import gatekeeper.printer  # noqa: F401 - registers sim://
from gatekeeper.printer.protocol import (
    Busy, Echo, Error, KlipperError, KlipperInfo, Ok, Other, Position, Temperature, frame, parse_reply)
from gatekeeper.printer.sim.testhost import SimpleHost
from gatekeeper.printer.simulator import VirtualPrinter, forget_printer, register_printer

_names = itertools.count()


@pytest.fixture
def session(tmp_path):
    opened = []

    def _make(**printer_kwargs):
        name = f"features-test-{next(_names)}"
        printer_kwargs.setdefault("sd_dir", tmp_path / "sd")
        printer = register_printer(name, VirtualPrinter(**printer_kwargs))
        port = serial.serial_for_url(f"sim://{name}", timeout=1)
        host = SimpleHost(port, timeout_s=5.0)
        host.read_lines(quiet_s=0.05)
        host.reset_lines()
        opened.append((name, port))
        return port, host, printer

    yield _make
    for name, port in opened:
        port.close()
        forget_printer(name)


def _types(lines):
    return [type(parse_reply(line)) for line in lines]


# -- heaters -----------------------------------------------------------------------------------
def test_m104_heats_on_the_accelerated_clock_and_m105_reports_it(session):
    port, host, printer = session(clock_speed=100.0)
    host.command("M104 S200")
    time.sleep(0.2)  # 20 simulated seconds at 2.5 C/s
    reply = parse_reply(host.command("M105")[-1])
    actual, target = reply.temperature.hotend
    assert target == 200.0 and 40.0 < actual < 200.0


def test_m109_waits_with_temperature_lines_and_busy_until_reached(session):
    port, host, printer = session(clock_speed=400.0)
    lines = host.command("M109 S210")
    kinds = _types(lines)
    assert kinds[-1] is Ok and Busy in kinds and Temperature in kinds
    assert any(line.startswith(" T:") and line.endswith("W:?") for line in lines)
    assert printer.heaters.hotend.temperature() == pytest.approx(210.0, abs=1.0)


def test_m190_and_m140_bed(session):
    port, host, printer = session(clock_speed=400.0)
    host.command("M140 S55")
    assert printer.heaters.bed.target == 55.0
    host.command("M190 S60")
    assert printer.heaters.bed.temperature() == pytest.approx(60.0, abs=1.0)
    assert parse_reply(host.command("M105")[-1]).temperature.bed[1] == 60.0


def test_marlin_clamps_a_target_above_its_maximum(session):
    port, host, printer = session()
    host.command("M104 S400")
    assert printer.heaters.hotend.target == printer.identity.hotend_max_c - 15


def test_m155_auto_reports_temperatures(session):
    port, host, printer = session()
    host.command("M155 S1")
    lines = host.read_lines(quiet_s=1.3, limit_s=1.6)
    assert lines and all(isinstance(parse_reply(line), Temperature) for line in lines)
    host.command("M155 S0")
    host.read_lines(quiet_s=0.05)
    assert host.read_lines(quiet_s=1.2, limit_s=1.5) == []


# -- motion ------------------------------------------------------------------------------------
def test_positions_modes_and_m114(session):
    port, host, printer = session()
    host.command("G28")
    host.command("G1 X10 Y20 Z0.3 E1 F3000")
    host.command("G91")
    host.command("G1 X5 E0.5")
    host.command("G90")
    host.command("M83")
    host.command("G1 E2")
    host.command("G92 E0")
    lines = host.command("M114")
    position = parse_reply(lines[0])
    assert isinstance(position, Position)
    assert (position.x, position.y, position.z, position.e) == (15.0, 20.0, 0.3, 0.0)
    assert lines[0].endswith("Count X:1200 Y:1600 Z:120")


def test_soft_endstops_clamp_after_homing_and_m211_reports_them(session):
    port, host, printer = session()
    host.command("G28")
    host.command("G1 X500 Y-5 F6000")
    assert printer.motion.position["X"] == 220.0 and printer.motion.position["Y"] == 0.0
    lines = host.command("M211")
    # Marlin 2.1 Marlin/src/gcode/host/M211.cpp M211_report (was the 2.0.x one-line "echo:Soft endstops: ...")
    assert lines == ["  M211 S1 ; ON", "  Min:  X0.00 Y0.00 Z0.00   Max:  X220.00 Y220.00 Z250.00", "ok"]
    assert host.command("M211 S0") == ["ok"]
    host.command("G1 X500")
    assert printer.motion.position["X"] == 500.0


def test_g28_is_busy_and_m400_waits_for_the_planner(session):
    port, host, printer = session(clock_speed=20.0)
    lines = host.command("G28")
    assert _types(lines) == [Busy, Ok]
    for i in range(20):  # more than the 16 planner blocks: the oks start to wait
        host.command(f"G1 X{10 + i * 5} F600")
    start = time.monotonic()
    host.command("M400")
    assert time.monotonic() - start < 3.0
    assert printer.motion.moves_done == 20


def test_m503_m92_settings(session):
    port, host, printer = session()
    host.command("M92 X100")
    lines = host.command("M503")
    assert "echo:  M92 X100.00 Y80.00 Z400.00 E93.00" in lines
    assert all(isinstance(parse_reply(line), (Echo, Ok)) for line in lines)


def test_fan_and_motors_off(session):
    port, host, printer = session()
    host.command("M106 S128")
    assert printer.motion.fan_speed == 128
    host.command("M107")
    assert printer.motion.fan_speed == 0
    host.command("G28")
    host.command("M84")
    assert not printer.motion.homed


# -- messages, halt, unknown ---------------------------------------------------------------------
def test_m117_is_recorded_and_m118_echoes(session):
    port, host, printer = session()
    host.command("M117 Held: bracket.stl")
    host.command("M117 Printing...")
    assert printer.lcd_messages == ["Held: bracket.stl", "Printing..."]
    assert printer.lcd_text == "Printing..."
    assert host.command("M118 hello host") == ["hello host", "ok"]
    assert host.command("M118 E1 hi") == ["echo:hi", "ok"]
    assert host.command("M118 A1 action:pause") == ["//action:pause", "ok"]


def test_m112_halts_marlin_and_nothing_answers_after(session):
    port, host, printer = session()
    port.write(frame(1, "M112"))
    assert host.read_lines(quiet_s=0.2) == ["Error:Printer halted. kill() called!"]
    assert printer.halted
    port.write(frame(2, "M105"))
    assert host.read_lines(quiet_s=0.2) == []


def test_unknown_command_gets_echo_and_ok(session):
    port, host, printer = session()
    lines = host.command("G999 X1")
    assert lines == ['echo:Unknown command: "G999 X1"', "ok"]
    assert parse_reply(lines[0]).kind == "unknown_command"
    assert printer.executed[-1] == "G999 X1"  # consumed, in order


def test_slicer_start_gcode_is_accepted_quietly(session):
    port, host, printer = session()
    for command in ("M201 X500 Y500", "M203 X500", "M204 P500", "M205 X8", "M73 P0 R10", "G21", "M900 K0"):
        assert host.command(command) == ["ok"]


# -- SD card ------------------------------------------------------------------------------------
def test_sd_upload_list_print_and_delete(session, tmp_path):
    port, host, printer = session()
    job = ["G28", "M104 S180", "G1 X10 Y10 F6000", "; a comment", "G1 X20 Y10", "M107"]
    # Marlin 2 cardreader.cpp: announceOpen() ("Now fresh file: "), then STR_SD_WRITE_TO_FILE
    assert host.command("M28 job.gco") == ["echo:Now fresh file: job.gco", "Writing to file: job.gco", "ok"]
    for line in job:
        if line.startswith(";"):
            continue
        assert host.command(line) == ["ok"]
    assert host.command("M29") == ["Done saving file.", "ok"]
    assert (tmp_path / "sd" / "job.gco").read_text().splitlines() == [l for l in job if not l.startswith(";")]
    assert printer.executed[-2:] == ["M28 job.gco", "M29"]  # uploaded lines are stored, not run

    listing = host.command("M20")
    assert listing[0] == "Begin file list" and listing[-2] == "End file list"
    assert any(l.startswith("job.gco ") for l in listing)
    size = (tmp_path / "sd" / "job.gco").stat().st_size
    # Marlin 2 cardreader.cpp openFileRead(): the name as the host spelt it, not as the card stores it
    assert host.command("M23 JOB.GCO")[:3] == ["echo:Now fresh file: JOB.GCO", f"File opened: JOB.GCO Size: {size}",
                                               "File selected"]
    assert host.command("M27") == ["Not SD printing", "ok"]
    host.command("M24")
    lines = host.read_lines(quiet_s=0.3, limit_s=10)
    assert "Done printing file" in lines
    assert printer.sd.executed == [l for l in job if not l.startswith(";")]
    assert host.command("M27") == ["Not SD printing", "ok"]
    assert host.command("M30 job.gco") == ["File deleted:job.gco", "ok"]
    assert host.command("M23 job.gco")[:2] == ["echo:Now fresh file: job.gco", "open failed, File: job.gco."]


def test_sd_pause_progress_and_abort(session, tmp_path):
    port, host, printer = session(clock_speed=10.0)  # slow moves: the print takes seconds
    (tmp_path / "sd").mkdir(exist_ok=True)
    (tmp_path / "sd" / "long.gco").write_text("".join(f"G1 X{i % 2 * 50} F6000\n" for i in range(200)))
    host.command("M23 long.gco")
    host.command("M24")
    time.sleep(0.3)
    reply = host.command("M27")
    assert reply[0].startswith("SD printing byte ")
    host.command("M25")
    done_at_pause = len(printer.sd.executed)
    time.sleep(0.3)
    assert len(printer.sd.executed) <= done_at_pause + 1
    host.command("M524")
    assert host.command("M27") == ["Not SD printing", "ok"]
    assert 0 < len(printer.sd.executed) < 201


def test_unnumbered_line_while_saving_is_an_error_as_in_marlin(session):
    port, host, printer = session()
    host.command("M28 a.gco")
    port.write(b"G1 X1\n")
    assert host.read_reply()[0].startswith("Error:No Checksum with line number")


def test_sd_names_cannot_leave_the_folder(session):
    port, host, printer = session()
    assert host.command("M23 ../etc/passwd")[1] == "open failed, File: ../etc/passwd."
    assert host.command("M28 ../x.gco")[1] == "open failed, File: ../x.gco."


# -- identities ----------------------------------------------------------------------------------
def test_prusa_identity(session):
    port, host, printer = session(identity="prusa")
    m115 = host.command("M115")
    assert "FIRMWARE_NAME:Prusa-Firmware 3.13.3 based on Marlin" in m115[0]
    assert "MACHINE_TYPE:Prusa i3 MK3S" in m115[0]
    assert not any(line.startswith("area:") for line in m115)
    assert host.command("M862.1 Q") == ["0.40", "ok"]
    assert host.command("M862.3 Q") == ["MK3S", "ok"]
    assert host.command('M862.3 P "MK3S"') == ["ok"]
    temps = parse_reply(host.command("M105")[-1]).temperature
    assert set(temps.readings) >= {"T", "B", "T0", "P", "A"}


def test_marlin_does_not_know_prusa_checks(session):
    port, host, printer = session(identity="marlin")
    assert parse_reply(host.command("M862.1 Q")[0]).kind == "unknown_command"


def test_klipper_ignores_line_numbers_and_checksums_and_never_asks_for_a_resend(session):
    port, host, printer = session(identity="klipper")
    port.write(b"N77 G28*0\n")  # wrong number and wrong checksum: Klipper does not care
    assert host.read_reply() == ["ok"]
    port.write(frame(5, "G1 X1.5 F6000").replace(b"X1.5", b"X1#5"))  # a corrupted line is not caught...
    lines = host.read_reply()
    assert isinstance(parse_reply(lines[0]), KlipperError)  # ...only its garbage is refused
    assert lines[-1] == "ok"
    assert host.command("M115") == ["ok FIRMWARE_NAME:Klipper FIRMWARE_VERSION:v0.12.0-0-gsimulated"]
    lines = host.command("FROBNICATE")
    assert lines[0] == '// Unknown command:"FROBNICATE"' and parse_reply(lines[0]).kind == "unknown_command"
    assert printer.executed[:2] == ["M110 N0", "G28"]


def test_klipper_must_home_first_and_shutdown(session):
    port, host, printer = session(identity="klipper")
    lines = host.command("G1 X10")
    assert lines[0] == "!! Must home axis first: 10.000 0.000 0.000 [0.000]"
    # klippy/gcode.py: M112 shuts down ("// Klipper state: Shutdown", _respond_state), then acks;
    # later commands get the state message as "//" lines, "!! <reason>" and ok; M105 gets "ok T:0".
    lines = host.command("M112")
    assert lines == ["// Klipper state: Shutdown", "ok"] and parse_reply(lines[0]).fatal
    lines = host.command("G28")
    assert lines == ["// Shutdown due to M112 command", "// Once the underlying issue is corrected, use the",
                     '// "FIRMWARE_RESTART" command to reset the firmware, reload the',
                     "// config, and restart the host software.", "// Printer is shutdown",
                     "!! Shutdown due to M112 command", "ok"]
    assert [type(parse_reply(l)) for l in lines] == [KlipperInfo] * 4 + [KlipperError, KlipperError, Ok]
    assert host.command("M105") == ["ok T:0"]
    assert host.command("M115")[0].startswith("ok FIRMWARE_NAME:Klipper")


def test_klipper_reopen_keeps_state_and_prints_nothing(tmp_path):
    name = "klipper-reopen"
    printer = register_printer(name, VirtualPrinter("klipper", sd_dir=tmp_path))
    try:
        with serial.serial_for_url(f"sim://{name}", timeout=1) as port:
            SimpleHost(port).command("M104 S150")
        with serial.serial_for_url(f"sim://{name}", timeout=1) as port:
            assert SimpleHost(port).read_lines(quiet_s=0.15) == []
        assert printer.heaters.hotend.target == 150.0 and printer.resets == 1
    finally:
        forget_printer(name)


def test_dispatch_table_holds_the_required_codes():
    printer = VirtualPrinter("marlin")
    required = ("G0 G1 G28 G90 G91 G92 M82 M83 M104 M105 M106 M107 M109 M110 M112 M114 M115 M117 M118 M140 "
                "M155 M190 M20 M21 M23 M24 M25 M26 M27 M28 M29 M30 M211 M400 M503 M524 M84").split()
    assert set(required) <= set(printer.commands)
    printer.close()


def test_other_and_info_replies_parse(session):
    # Each SD message the printer sends is typed by the same protocol module.
    assert isinstance(parse_reply("Done printing file"), Other)
    assert isinstance(parse_reply("// Klipper state: Ready"), KlipperInfo)
    assert isinstance(parse_reply("Error:checksum mismatch, Last Line: 1"), Error)


def test_unnumbered_m110_sets_the_line_number(session):
    port, host, printer = session()
    port.write(b"M110 N41\n")
    assert host.read_reply() == ["ok"]
    port.write(frame(42, "M105"))
    assert host.read_reply()[-1].startswith("ok T:")
    assert printer.last_line_no == 42


def test_prusa_m503_reports_steps(session):
    port, host, printer = session(identity="prusa")
    lines = host.command("M503")
    assert lines[:2] == ["echo:Steps per unit:", "echo:  M92 X100.00 Y100.00 Z400.00 E280.00"]


def test_klipper_does_not_know_marlin_only_reports(session):
    port, host, printer = session(identity="klipper")
    for command in ("M503", "M211"):
        assert parse_reply(host.command(command)[0]).kind == "unknown_command"


def test_advanced_ok_reports_line_and_free_space(session):
    port, host, printer = session(advanced_ok=True)
    reply = parse_reply(host.command("G1 X1 F6000")[-1])
    assert isinstance(reply, Ok) and reply.line_no == 1 and reply.buffer_free == 3
    assert 0 <= reply.planner_free <= 15


def test_m0_with_a_time_is_busy_paused_for_user(session):
    port, host, printer = session(clock_speed=1.0)
    lines = host.command("M0 S0.3")
    assert lines == ["echo:busy: paused for user", "ok"]
    assert parse_reply(lines[0]) == Busy("paused for user")
