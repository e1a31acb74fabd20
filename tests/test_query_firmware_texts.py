"""query.py on report lines as the firmware sources print them (each names its source file)."""

from gatekeeper.printer.query import (
    info_from_replies,
    parse_capabilities,
    parse_m115,
    parse_m862_model,
    parse_m862_nozzle,
)

# prusa3d/Prusa-Firmware-Buddy src/marlin_stubs/host/M115.cpp: "FIRMWARE_NAME:Prusa-Firmware-Buddy "
# + project_version_full + " (Github) SOURCE_CODE_URL:https://github.com/prusa3d/Prusa-Firmware-Buddy"
# + " PROTOCOL_VERSION:" + " MACHINE_TYPE:Prusa-" + id_str + " EXTRUDER_COUNT:" + " UUID:"; then
# cap_line: "Cap:" name ":" 0/1.
BUDDY_M115 = ["FIRMWARE_NAME:Prusa-Firmware-Buddy 6.1.3+7898 (Github) "
              "SOURCE_CODE_URL:https://github.com/prusa3d/Prusa-Firmware-Buddy PROTOCOL_VERSION:1.0 "
              "MACHINE_TYPE:Prusa-MK4 EXTRUDER_COUNT:1 UUID:00000000-0000-0000-0000-000000000000",
              "Cap:SERIAL_XON_XOFF:0", "Cap:EEPROM:1", "Cap:AUTOREPORT_TEMP:1", "ok"]


def test_buddy_m862_answers_are_echo_lines():
    # Prusa-Firmware-Buddy src/marlin_stubs/M862_1.cpp: SERIAL_ECHO_START() + "  M862.1 T%u P%.2f"
    assert parse_m862_nozzle(["echo:  M862.1 T0 P0.40", "ok"]) == 0.4
    # src/marlin_stubs/M862_2_3.cpp: "  M862.2 P%lu" and "  M862.3 P \"" id_str "\"", after SERIAL_ECHO_START()
    assert parse_m862_model(["echo:  M862.2 P13", "ok"], "M862.2") == "13"
    assert parse_m862_model(['echo:  M862.3 P "MK4"', "ok"]) == "MK4"
    # other echo: lines are no answer
    assert parse_m862_model(["echo:busy: processing", "ok"]) is None
    assert parse_m862_nozzle(["echo:busy: processing", "ok"]) is None


def test_mk3s_m862_answers_are_bare():
    # prusa3d/Prusa-Firmware Firmware/Marlin_main.cpp case 862: SERIAL_PROTOCOLLN of the value
    # (a float prints with two decimals), SERIAL_PROTOCOLLNRPGM of the type name
    assert parse_m862_nozzle(["0.40", "ok"]) == 0.4
    assert parse_m862_model(["302", "ok"], "M862.2") == "302"
    assert parse_m862_model(["MK3S", "ok"]) == "MK3S"


def test_buddy_identity():
    fields = parse_m115(BUDDY_M115)
    assert fields["FIRMWARE_NAME"] == "Prusa-Firmware-Buddy 6.1.3+7898 (Github)"
    assert fields["MACHINE_TYPE"] == "Prusa-MK4"
    assert parse_capabilities(BUDDY_M115) == {"SERIAL_XON_XOFF": False, "EEPROM": True, "AUTOREPORT_TEMP": True}
    info = info_from_replies({"M115": BUDDY_M115, "M862.1 Q": ["echo:  M862.1 T0 P0.40", "ok"],
                              "M862.2 Q": ["echo:  M862.2 P13", "ok"], "M862.3 Q": ['echo:  M862.3 P "MK4"', "ok"]})
    assert (info.firmware, info.firmware_name, info.firmware_version) == ("prusa", "Prusa-Firmware-Buddy", "6.1.3")
    assert info.source_code_url == "https://github.com/prusa3d/Prusa-Firmware-Buddy"
    assert (info.nozzle_diameter_mm, info.printer_type, info.printer_model) == (0.4, 13, "MK4")


def test_marlin_m115_as_m115_cpp_prints_it():
    # MarlinFirmware/Marlin Marlin/src/gcode/host/M115.cpp: "FIRMWARE_NAME:Marlin " DETAILED_BUILD_VERSION
    # " (" __DATE__ " " __TIME__ ") SOURCE_CODE_URL:... PROTOCOL_VERSION:... MACHINE_TYPE:... EXTRUDER_COUNT:...
    # UUID:..."; cap_line "Cap:NAME:0|1"; M115_GEOMETRY_REPORT "area:{full:{min:{x:..},max:{..}},work:{..}}"
    lines = ["FIRMWARE_NAME:Marlin 2.1.2.1 (Jul 13 2023 12:00:00) SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin "
             "PROTOCOL_VERSION:1.0 MACHINE_TYPE:Ender-3 V2 EXTRUDER_COUNT:1 UUID:cede2a2f-41a2-4748-9b12-c55c62f367ff",
             "Cap:SERIAL_XON_XOFF:0", "Cap:SDCARD:1",
             "area:{full:{min:{x:-5.00,y:-5.00,z:0.00},max:{x:230.00,y:230.00,z:250.00}},"
             "work:{min:{x:0.00,y:0.00,z:0.00},max:{x:220.00,y:220.00,z:250.00}}}", "ok"]
    info = info_from_replies({"M115": lines})
    assert (info.firmware, info.firmware_version, info.machine_type) == ("marlin", "2.1.2.1", "Ender-3 V2")
    assert info.build_volume_mm == [220.0, 220.0, 250.0] and info.uuid_generic
    assert info.capabilities == {"SERIAL_XON_XOFF": False, "SDCARD": True}


def test_klipper_m115_inside_its_ok():
    # Klipper3d/klipper klippy/gcode.py cmd_M115: gcmd.ack("FIRMWARE_NAME:Klipper FIRMWARE_VERSION:<version>")
    info = info_from_replies({"M115": ["ok FIRMWARE_NAME:Klipper FIRMWARE_VERSION:v0.12.0-60-g0665dc89"]})
    assert (info.firmware, info.firmware_name, info.firmware_version) == ("klipper", "Klipper", "v0.12.0-60-g0665dc89")


def test_prusa_unknown_m_code_marks_a_command_as_unknown():
    # prusa3d/Prusa-Firmware Firmware/messages.cpp MSG_UNKNOWN_CODE "Unknown %c code: %s\n", no echo:
    info = info_from_replies({"M115": BUDDY_M115, "M211": ["Unknown M code: M211", "ok"],
                              "M862.1 Q": ["Unknown M code: M862.1 Q", "ok"]})
    assert info.soft_endstops is None and info.nozzle_diameter_mm is None
