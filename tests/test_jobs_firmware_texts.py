"""jobs.py's SD reply parsing on lines as Marlin, Prusa and Klipper print them (sources named per line)."""

import pytest

from gatekeeper.printer.jobs import parse_sd_listing, parse_sd_status, sd_printing


class _Answers:
    """A link stand-in that answers M27 with fixed lines."""

    def __init__(self, lines):
        self.lines = lines

    def command(self, command, **_):
        assert command == "M27"
        return list(self.lines)


def test_marlin_listing():
    # MarlinFirmware/Marlin Marlin/src/sd/cardreader.cpp printListing: prepend (a "/DIR/" path) + filename
    # + ' ' + fileSize, between STR_BEGIN_FILE_LIST and STR_END_FILE_LIST
    lines = ["Begin file list", "JOB.GCO 1234", "/OLD/PART.GCO 99", "End file list", "ok"]
    assert parse_sd_listing(lines) == {"JOB.GCO": 1234, "/OLD/PART.GCO": 99}


def test_klipper_listing():
    # Klipper3d/klipper klippy/extras/virtual_sdcard.py cmd_M20: "Begin file list", "%s %d", "End file list"
    lines = ["Begin file list", "benchy.gcode 4242", "End file list", "ok"]
    assert parse_sd_listing(lines) == {"BENCHY.GCODE": 4242}


def test_status_lines():
    # Marlin cardreader.cpp report_status: STR_SD_PRINTING_BYTE sdpos '/' filesize, else STR_SD_NOT_PRINTING
    assert parse_sd_status(["SD printing byte 120/4242", "ok"]) == (120, 4242)
    assert parse_sd_status(["Not SD printing", "ok"]) is None
    # Klipper virtual_sdcard.py cmd_M27: "SD printing byte %d/%d" or "Not SD printing." (with the period)
    assert parse_sd_status(["Not SD printing.", "ok"]) is None


@pytest.mark.parametrize("lines, running", [
    # prusa3d/Prusa-Firmware Firmware/cardreader.cpp getStatus: the file name, the bytes, then hh:mm
    (["JOB.GCO", "SD printing byte 120/4242", "00:12", "ok"], True),
    # the same getStatus while paused: no bytes; the print is held, not finished
    (["SD print paused", "ok"], True),
    (["Print saved", "ok"], True),
    (["Not SD printing", "ok"], False),
    (["SD printing byte 4242/4242", "ok"], False),  # Marlin: the whole file read
    (["Not SD printing.", "ok"], False),  # Klipper virtual_sdcard.py
])
def test_sd_printing_on_each_m27_answer(lines, running):
    assert sd_printing(_Answers(lines)) is running
