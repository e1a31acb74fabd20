"""The command word as firmware reads it (gcode/words.py), and the lines the printer would not read
as judged (gcode/linescan.py): each spelling of a refused command is held, each framing-breaking,
over-long or placeholder line is held naming its line. On ccead3a every one of these was released."""

from __future__ import annotations

import pytest

from gatekeeper.errors import GcodeError
from gatekeeper.gcode import synth
from gatekeeper.gcode.checks import check_gcode, hold_reasons
from gatekeeper.gcode.words import MAX_COMMAND_LENGTH, Word, framing_problem, klipper_command, other_readings, read_word
from gatekeeper.printer.jobs import read_gcode_program
from gatekeeper.profile import load_profile

ENDER = load_profile("creality-ender3-v2")  # max hotend 275 °C, bed 120 °C


def _job(tmp_path, name: str, inserted: str, *, at: int = 5) -> tuple:
    """A good sliced job with one line inserted after line `at`: (path, the inserted line's number)."""
    base = synth.write_gcode(synth.SliceJob(synth.box(12, 12), height_mm=1.0), tmp_path / "base.gcode")
    lines = base.read_bytes().split(b"\n")
    path = tmp_path / f"{name}.gcode"
    path.write_bytes(b"\n".join(lines[:at] + [inserted.encode("latin-1")] + lines[at:]))
    return path, at + 1


def _failed(path, profile=ENDER):
    return {r.name: r for r in check_gcode(path, profile=profile) if not r.passed}


@pytest.mark.parametrize("text, code, args", [
    ("M0500", "M500", ""), ("M00997", "M997", ""), ("M0112", "M112", ""), ("M0104 S400", "M104", "S400"),
    ("m 0140 S200", "M140", "S200"), ("N12 M0500*33", "M500", ""), ("  g01 X1", "G1", "X1"),
    ("M862.03 P1", "M862.3", "P1"), ("T0", "T0", ""), ("M\t104 S1", "M104", "S1"),
])
def test_read_word_is_marlins_integer_reading_of_the_code(text, code, args):
    assert read_word(text) == Word(code, args)


@pytest.mark.parametrize("text, expected", [
    ("(x)M500", "M500"),  # Marlin with PAREN_COMMENTS drops the comment
    ("M5(x)00", "M500"),  # ... anywhere in the line
    ("M\\500", "M500"),  # Marlin's queue drops an escaping backslash
    ("T0 M500", "M500"),  # Prusa before 3.9: the first M anywhere
    ("G1 X1 PRUSA FR", "PRUSA"),  # Prusa looks for "PRUSA" anywhere, before any G
    ("save_config", "SAVE_CONFIG"),  # Klipper upper-cases its extended commands
    ("M117 a:M500", "M500"),  # Prusa printing from its SD card ends a line at ':' (and '#')
    ("M104 S0 G1 X900", "G1"),  # Prusa before 3.9: the first G anywhere
])
def test_other_firmware_readings_of_a_line(text, expected):
    assert expected in {w.code for w in other_readings(text, read_word(text))}


def test_a_plain_line_has_no_other_reading_and_klipper_takes_codes_as_written():
    assert other_readings("G1 X1 Y2 E0.5", read_word("G1 X1 Y2 E0.5")) == []
    assert other_readings("M104 S200", read_word("M104 S200")) == []
    assert klipper_command("M0500") == "M0500" and klipper_command("m104 S1") == "M104"
    assert klipper_command("N3 G1 X1*55") == "G1"
    heat = other_readings("SET_HEATER_TEMPERATURE HEATER=extruder TARGET=400", None)
    assert heat == [Word("M104", "S400")]


@pytest.mark.parametrize("spelling, rule, said", [
    ("M0500", "gcode.forbidden_commands", "M500 writes the settings to EEPROM"),
    ("M00997", "gcode.forbidden_commands", "M997 starts a firmware update"),
    ("M0112", "gcode.forbidden_commands", "M112 is an emergency stop"),
    ("(x)M500", "gcode.forbidden_commands", "M500"),
    ("m0500 ; lower case", "gcode.forbidden_commands", "M500"),
    ("T0 M502", "gcode.forbidden_commands", "M502"),
    ("G1 X1 PRUSA FR", "gcode.forbidden_commands", "PRUSA"),
    ("SAVE_CONFIG", "gcode.forbidden_commands", "SAVE_CONFIG"),
    ("M117 done#M502", "gcode.forbidden_commands", "M502"),
    ("M0104 S400", "gcode.hotend_temperature", "sets the hotend to 400 °C"),
    ("M0140 S200", "gcode.bed_temperature", "sets the bed to 200 °C"),
    ("SET_HEATER_TEMPERATURE HEATER=extruder TARGET=400", "gcode.hotend_temperature", "400 °C"),
])
def test_every_spelling_the_firmware_runs_is_held(tmp_path, spelling, rule, said):
    path, line = _job(tmp_path, "spelled", spelling)
    failed = _failed(path)
    assert set(failed) == {rule}, hold_reasons(failed.values())
    assert said in failed[rule].sentence and f"line {line}" in failed[rule].sentence


@pytest.mark.parametrize("inserted, why", [
    ("M117 a*b", "'*'"),
    ("N7 G1 X1*33", "'*'"),  # a file's own checksum: the link frames lines itself
    ("M117 a\rM112", "carriage return"),
    ("M117 a\x00b", "0x00"),
    ("G1 X1\x0cY2", "0x0c"),
    ("G1 X5\x08\x08\x08M500", "0x08"),  # Marlin's backspace erases: the printer would run M500
    ("M117 caf\xe9", "not ASCII"),
    ("M117 M110 N100", "M110"),  # Marlin would take N100 as its last line number: the stream breaks
    ("M110 N0", "M110"),
])
def test_a_line_that_breaks_the_framing_is_held_with_its_line_number(tmp_path, inserted, why):
    path, line = _job(tmp_path, "framing", inserted)
    failed = _failed(path)
    assert "gcode.framing" in failed, hold_reasons(failed.values())
    assert failed["gcode.framing"].sentence.startswith(f"line {line} holds ") and why in failed["gcode.framing"].sentence
    with pytest.raises(GcodeError, match=f"line {line}: "):
        read_gcode_program(path)  # and the stream refuses the file before sending a line


def test_framing_bytes_in_comments_and_crlf_endings_are_fine(tmp_path):
    path, _ = _job(tmp_path, "fine", "G1 X1 ; a*b \x0c (c) {machine_depth}")
    crlf = tmp_path / "crlf.gcode"
    crlf.write_bytes(path.read_bytes().replace(b"\n", b"\r\n"))
    for p in (path, crlf):
        assert _failed(p) == {}
        read_gcode_program(p)
    assert framing_problem("G1 X1\r") is None and framing_problem("G1 X1\r  ") is None


def test_a_line_longer_than_the_command_buffer_is_held_with_its_line_number(tmp_path):
    fits = "M117 " + "a" * (MAX_COMMAND_LENGTH - 5)
    path, _ = _job(tmp_path, "fits", fits + "   ; a long comment " + "x" * 200)
    assert _failed(path) == {}
    path, line = _job(tmp_path, "long", fits + "b")
    failed = _failed(path)
    assert set(failed) == {"gcode.line_length"}
    assert failed["gcode.line_length"].sentence == (f"line {line} is {MAX_COMMAND_LENGTH + 1} characters long; the "
                                                    f"firmware's command buffer takes at most {MAX_COMMAND_LENGTH}")
    with pytest.raises(GcodeError, match=f"line {line}: {MAX_COMMAND_LENGTH + 1} characters"):
        read_gcode_program(path)


def test_a_line_longer_than_the_read_chunk_is_parsed_and_held(tmp_path):
    from gatekeeper.gcode.parse import GcodeParser

    path, line = _job(tmp_path, "huge", "G1 " + "X" * 300_000)  # a letter with no number: the per-line path
    parser = GcodeParser(path, chunk_bytes=4096)  # the line spans 70 chunks
    moves = sum(len(b) for b in parser.blocks())
    assert parser.line_scan.long.first == [(line, 300_003)]
    assert moves == sum(len(b) for b in GcodeParser(path).blocks()) > 0
    assert parser.summary.lines == path.read_bytes().count(b"\n")


@pytest.mark.parametrize("inserted, text", [
    ("G1 X0 Y{machine_depth}", "{machine_depth}"),  # CuraEngine's Ender-3 end code, unsubstituted
    ("M104 S[first_layer_temperature]", "[first_layer_temperature]"),  # PrusaSlicer's legacy syntax
    ("G1 Z{layer_z + 5", "{"),
])
def test_an_unsubstituted_placeholder_is_held_naming_the_line(tmp_path, inserted, text):
    path, line = _job(tmp_path, "placeholder", inserted)
    failed = _failed(path)
    assert "gcode.placeholders" in failed
    assert failed["gcode.placeholders"].sentence.startswith(f"line {line} holds the slicer placeholder '{text}'")


def test_the_simulator_reads_a_code_as_its_firmware_does():
    from gatekeeper.printer.simulator import VirtualPrinter

    marlin = VirtualPrinter("marlin")
    marlin.execute("M0104 S200")
    assert marlin.heaters.hotend.target == 200.0  # Marlin runs M0104 as M104
    klipper = VirtualPrinter("klipper")
    klipper.execute("M0104 S200")
    assert klipper.heaters.hotend.target == 0.0  # Klipper has no command "M0104"
    klipper.execute("m104 S180")
    assert klipper.heaters.hotend.target == 180.0


def test_docs_security_lists_exactly_the_refused_commands():
    import re
    from pathlib import Path

    from gatekeeper.gcode.checks import FORBIDDEN_COMMANDS

    page = (Path(__file__).parent.parent / "docs" / "security.md").read_text()
    section = page.split("### Refused command words", 1)[1].split("###", 1)[0]
    assert set(re.findall(r"^\| `([A-Z0-9_]+)` \|", section, re.M)) == set(FORBIDDEN_COMMANDS)


POLYGON = "EXCLUDE_OBJECT_DEFINE NAME=cube_id_0 CENTER=110,110 POLYGON=" + str([[100 + i, 100] for i in range(30)])


def test_the_length_bound_is_the_profiles_firmwares_and_klipper_lists_are_no_placeholders(tmp_path):
    # Klipper: no 96-byte command buffer (the synthetic job says MK4: the model is not checked here)
    voron = load_profile("voron-2.4-350").model_copy(update={"printer_model": None})
    path, line = _job(tmp_path, "klipper", POLYGON)
    assert len(POLYGON) > MAX_COMMAND_LENGTH
    assert _failed(path, voron) == {}  # the list is a Klipper value, not a [placeholder]
    assert set(_failed(path)) == {"gcode.line_length"}  # the Ender's Marlin would cut the line
    huge, line = _job(tmp_path, "huge", "M104 S200 " + " " * 5000 + "S400")
    failed = _failed(huge, voron)
    assert set(failed) == {"gcode.line_length"}
    assert failed["gcode.line_length"].sentence.startswith(f"line {line} is 5014 characters long; the gatekeeper reads")


def test_a_klipper_stream_takes_the_long_lines_its_analysis_allowed(tmp_path):
    from gatekeeper.printer.jobs import release_stream
    from gatekeeper.printer.link import PrinterLink
    from gatekeeper.printer.simulator import VirtualPrinter, forget_printer, register_printer

    path, _ = _job(tmp_path, "klipper", POLYGON)
    name = f"klipper-long-{id(tmp_path)}"
    printer = register_printer(name, VirtualPrinter("klipper", clock_speed=1e6))
    try:
        with pytest.raises(GcodeError, match="characters, the firmware takes at most 80"):
            read_gcode_program(path)  # the Marlin bound, the default
        with PrinterLink.open(f"sim://{name}", timeout_s=5.0, quiet_s=0.2) as link:
            result = release_stream(link, path)
        assert result.lines_acked == result.total and POLYGON in printer.executed
    finally:
        forget_printer(name)


@pytest.mark.parametrize("inserted, said", [
    ("M104 S0 G1 X900", "Prusa firmware before 3.9 runs G1 X900 from it"),
    ("X300 Y10", "starts with X300: Marlin built with GCODE_MOTION_MODES"),
])
def test_a_move_hidden_in_another_command_is_held(tmp_path, inserted, said):
    path, line = _job(tmp_path, "hidden", inserted)
    failed = _failed(path)
    assert set(failed) == {"gcode.hidden_moves"}, hold_reasons(failed.values())
    assert failed["gcode.hidden_moves"].sentence.startswith(f"line {line}") and said in failed["gcode.hidden_moves"].sentence


def test_a_g_in_a_name_is_no_hidden_move(tmp_path):
    path, _ = _job(tmp_path, "named", 'M486 AGear')
    assert _failed(path) == {}
