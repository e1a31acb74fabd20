"""parse_reply on reply lines exactly as the firmware sources print them (each line names its source).

Marlin: MarlinFirmware/Marlin, Prusa MK3S: prusa3d/Prusa-Firmware, Buddy: prusa3d/Prusa-Firmware-Buddy,
Klipper: Klipper3d/klipper. Only the printed strings are quoted.
"""

import pytest

from gatekeeper.printer.protocol import (
    Busy,
    Echo,
    Error,
    KlipperError,
    KlipperInfo,
    Ok,
    Other,
    Resend,
    Start,
    parse_reply,
)


@pytest.mark.parametrize("line, kind, last_line", [
    # Marlin/src/gcode/queue.cpp gcode_line_error + language.h STR_ERR_LINE_NO / _CHECKSUM_MISMATCH / _NO_CHECKSUM
    ("Error:Line Number is not Last Line Number+1, Last Line: 41", "line_number", 41),
    ("Error:checksum mismatch, Last Line: 41", "checksum", 41),
    ("Error:No Checksum with line number, Last Line: 41", "checksum", 41),
    # Prusa-Firmware Firmware/cmdqueue.cpp get_command: a '*' without a leading N
    ("Error:No Line Number with checksum, Last Line: 41", "checksum", 41),
    # Marlin language.h STR_ERR_KILLED (kill()), STR_ERR_STOPPED, STR_T_THERMAL_RUNAWAY + STR_STOPPED_HEATER
    ("Error:Printer halted. kill() called!", "fatal", None),
    ("Error:Printer stopped due to errors. Fix the error and use M999 to restart. "
     "(Temperature is reset. Set it after restarting)", "fatal", None),
    ("Error:Thermal Runaway, system stopped! Heater_ID: 0", "fatal", None),
    ("Error:MAXTEMP triggered, system stopped! Heater_ID: bed", "fatal", None),
    # Marlin language.h STR_STOP_BLTOUCH, sent with SERIAL_ERROR_MSG
    ("Error:!! STOP called because of BLTouch error - restart with M999", "fatal", None),
    # Prusa-Firmware Firmware/messages.cpp MSG_ERR_STOPPED
    ("Error:Printer stopped due to errors. Supervision required.", "fatal", None),
])
def test_marlin_and_prusa_error_lines(line, kind, last_line):
    reply = parse_reply(line)
    assert isinstance(reply, Error) and reply.kind == kind and reply.last_line == last_line


def test_resend_and_its_ok():
    # Marlin/src/gcode/queue.cpp flush_and_request_resend: STR_RESEND "Resend: " + last_N + 1, then STR_OK
    assert parse_reply("Resend: 42") == Resend(42)
    assert parse_reply("ok") == Ok()
    # Prusa-Firmware Marlin_main.cpp FlushSerialRequestResend: "%S: %ld\n%S\n" with "Resend" and "ok"
    assert parse_reply("Resend: 42\n") == Resend(42)
    assert parse_reply("rs 42") == Resend(42)  # Repetier / Teacup short form


def test_ok_variants():
    # Marlin queue.cpp ok_to_send with ADVANCED_OK: "ok" + " N<line>" + " P<planner>" + " B<buffer>"
    assert parse_reply("ok N12 P15 B3") == Ok(line_no=12, extra="N12 P15 B3", planner_free=15, buffer_free=3)
    assert parse_reply("ok P15 B3").planner_free == 15  # an unnumbered line: no N
    # klippy/gcode.py GCodeCommand.ack: "ok %s"; cmd_M115 puts the identity there, cmd_default M105 "T:0"
    assert parse_reply("ok FIRMWARE_NAME:Klipper FIRMWARE_VERSION:v0.12.0-60-g0665dc89").extra.startswith(
        "FIRMWARE_NAME:Klipper")
    assert parse_reply("ok T:0").temperature.hotend == (0.0, None)


def test_busy_start_and_banner_lines():
    # Marlin language.h STR_BUSY_PROCESSING / STR_BUSY_PAUSED_FOR_USER / _INPUT, sent as echo: lines
    assert parse_reply("echo:busy: processing") == Busy("processing")
    assert parse_reply("echo:busy: paused for user") == Busy("paused for user")
    assert parse_reply("echo:busy: paused for input") == Busy("paused for input")
    # Marlin MarlinCore.cpp setup(): "start", the reset cause and "Marlin <version>" bare, then echo: lines
    assert parse_reply("start") == Start()
    assert isinstance(parse_reply(" External Reset"), Other)
    assert isinstance(parse_reply("Marlin 2.1.2.1"), Other)
    assert parse_reply("echo: Compiled: Jul 13 2023") == Echo("Compiled: Jul 13 2023")


@pytest.mark.parametrize("line", [
    'echo:Unknown command: "M999 garbage"',  # Marlin gcode.cpp unknown_command_warning, STR_UNKNOWN_COMMAND
    'echo:Unknown command: "FROB"(2)',  # Prusa-Firmware Marlin_main.cpp, neither G, M, T nor D
    "Unknown M code: M211",  # Prusa-Firmware messages.cpp MSG_UNKNOWN_CODE "Unknown %c code: %s\n"
    "Unknown M code: M211 ",  # older Prusa-Firmware Marlin_main.cpp: "Unknown M code: %s \n"
    '// Unknown command:"M503"',  # klippy/gcode.py cmd_default
])
def test_unknown_command_in_each_dialect(line):
    reply = parse_reply(line)
    assert isinstance(reply, Error) and reply.kind == "unknown_command" and not reply.fatal


def test_klipper_shutdown_is_fatal_although_its_error_line_names_only_the_reason():
    # klippy/gcode.py: _handle_shutdown -> _respond_state("Shutdown") -> respond_info: "// Klipper state: Shutdown"
    assert parse_reply("// Klipper state: Shutdown") == KlipperError("Klipper state: Shutdown")
    assert parse_reply("// Klipper state: Shutdown").fatal
    assert parse_reply("// Klipper state: Ready") == KlipperInfo("Klipper state: Ready")
    # A command after the shutdown: _respond_error of state message (the reason + klippy.py
    # message_shutdown): every line as "// ", then "!! " + the first line, then ok.
    after = ["// Heater extruder not heating at expected rate",
             "// See the 'verify_heater' section in docs/Config_Reference.md",
             "// Once the underlying issue is corrected, use the",
             '// "FIRMWARE_RESTART" command to reset the firmware, reload the',
             "// config, and restart the host software.",
             "// Printer is shutdown",
             "!! Heater extruder not heating at expected rate",
             "ok"]
    replies = [parse_reply(line) for line in after]
    assert [r for r in replies if getattr(r, "fatal", False)] == [KlipperError("Printer is shutdown")]
    assert all(isinstance(r, KlipperInfo) for r in replies[:5])
    assert parse_reply("!! Shutdown due to M112 command").fatal  # klippy/gcode.py cmd_M112
    assert parse_reply("!! Lost communication with MCU 'mcu'").fatal
    # klippy/extras/virtual_sdcard.py cmd_error: not fatal, the command was refused
    assert not parse_reply("!! SD write not supported").fatal


def test_marlin_sd_echo_lines():
    # Marlin cardreader.cpp mount() / announceOpen(): echo: lines, informational
    assert parse_reply("echo:SD card ok") == Echo("SD card ok")
    assert parse_reply("echo:No SD card") == Echo("No SD card")  # Marlin 2.1 STR_SD_INIT_FAIL
    assert parse_reply("echo:Now fresh file: JOB.GCO") == Echo("Now fresh file: JOB.GCO")
