"""jobs.py's SD reply parsing on lines as Marlin, Prusa and Klipper print them (sources named per line)."""

from gatekeeper.printer.jobs import parse_sd_listing, parse_sd_status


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
