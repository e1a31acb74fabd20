"""Who the simulated printer claims to be: an Ender-3 V2 (Marlin 2.1), a Prusa MK3S or MK4, Klipper, or a Marlin "3D Printer".

Each identity is data: its banner, its M115 answer (with ``Cap:`` lines and, where the firmware
reports it, ``area:``), its settings (M503), the shape of its temperature reports and whether it
checks line numbers and checksums. The texts follow what the firmware prints; the UUIDs are
the firmware defaults (Marlin's UUID is a compile-time constant shared by many machines).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["Identity", "IDENTITIES", "get_identity"]

# Marlin 2.1 M115 with EXTENDED_CAPABILITIES_REPORT: one Cap: line per feature (0/1).
_MARLIN_CAPS = (
    ("SERIAL_XON_XOFF", 0), ("BINARY_FILE_TRANSFER", 0), ("EEPROM", 1), ("VOLUMETRIC", 1),
    ("AUTOREPORT_POS", 0), ("AUTOREPORT_TEMP", 1), ("PROGRESS", 0), ("PRINT_JOB", 1),
    ("AUTOLEVEL", 0), ("RUNOUT", 0), ("Z_PROBE", 0), ("LEVELING_DATA", 0), ("BUILD_PERCENT", 0),
    ("SOFTWARE_POWER", 0), ("TOGGLE_LIGHTS", 0), ("CASE_LIGHT_BRIGHTNESS", 0),
    ("EMERGENCY_PARSER", 0), ("HOST_ACTION_COMMANDS", 0), ("PROMPT_SUPPORT", 0), ("SDCARD", 1),
    ("REPEAT", 0), ("SD_WRITE", 1), ("AUTOREPORT_SD_STATUS", 0), ("LONG_FILENAME", 0),
    ("LFN_WRITE", 0), ("CUSTOM_FIRMWARE_UPLOAD", 0), ("EXTENDED_M20", 0),
    ("THERMAL_PROTECTION", 1), ("MOTION_MODES", 0), ("ARCS", 1), ("BABYSTEPPING", 0),
    ("CHAMBER_TEMPERATURE", 0), ("COOLER_TEMPERATURE", 0), ("MEATPACK", 0), ("CONFIG_EXPORT", 0),
)
# Buddy's M115 (src/marlin_stubs/host/M115.cpp): cap_line() for each of these, in this order.
_BUDDY_CAPS = (
    ("SERIAL_XON_XOFF", 0), ("BINARY_FILE_TRANSFER", 0), ("EEPROM", 0), ("VOLUMETRIC", 1),
    ("AUTOREPORT_TEMP", 1), ("PROGRESS", 0), ("PRINT_JOB", 1), ("AUTOLEVEL", 1), ("Z_PROBE", 1),
    ("LEVELING_DATA", 1), ("BUILD_PERCENT", 1), ("SOFTWARE_POWER", 0), ("TOGGLE_LIGHTS", 0),
    ("CASE_LIGHT_BRIGHTNESS", 0), ("EMERGENCY_PARSER", 1), ("PROMPT_SUPPORT", 0),
    ("AUTOREPORT_SD_STATUS", 0), ("THERMAL_PROTECTION", 1), ("MOTION_MODES", 0), ("CHAMBER_TEMPERATURE", 0),
)
_PRUSA_CAPS = (("AUTOREPORT_TEMP", 1), ("AUTOREPORT_FANS", 1), ("AUTOREPORT_POSITION", 1),
               ("EXTENDED_M20", 1), ("PRUSA_MMU2", 1))


@dataclass(frozen=True)
class Identity:
    """One firmware's observable behaviour.

    key: its name in IDENTITIES. family: "marlin", "prusa" (Prusa-Firmware 3.x, Marlin-1-based)
    or "klipper", which decides the reply shapes; Buddy (MK4) is Marlin-2-based, so "marlin".
    checks_lines: line numbers and checksums are checked (Marlin, Prusa) or ignored (Klipper).
    style: "marlin" (``echo:``/``Error:`` replies, busy keep-alives) or "klipper" (``//`` /
    ``!!``, no busy, no banner). build_volume_mm: the printable volume, reported as ``area:``
    only when reports_area. m115_firmware: the FIRMWARE_NAME value and URL field, when not the
    family's. m862_echo: M862.x Q answers as ``echo:  M862.x P...`` lines (Buddy), not bare.
    """

    key: str
    firmware_name: str
    firmware_version: str
    machine_type: str
    style: str
    checks_lines: bool
    build_volume_mm: tuple[float, float, float]
    reports_area: bool
    uuid: str
    capabilities: tuple[tuple[str, int], ...]
    banner: tuple[str, ...]
    steps_per_mm: dict[str, float]
    nozzle_diameter_mm: float = 0.4
    printer_model: str | None = None  # Prusa's M862.3 model name
    printer_type: int | None = None   # Prusa's M862.2 printer type code
    hotend_max_c: float = 275.0
    bed_max_c: float = 120.0
    unsupported: frozenset[str] = frozenset()  # codes this firmware answers "Unknown command" to
    settings_report: tuple[str, ...] = ()  # M503's lines; "{M92}" is replaced by the live M92 line
    family: str = ""  # "" = the key (marlin, prusa, klipper)
    m115_firmware: str | None = None
    m862_echo: bool = False

    def __post_init__(self) -> None:
        if not self.family:
            object.__setattr__(self, "family", self.key)

    def m115_lines(self) -> list[str]:
        """M115's answer before its ok (Klipper: the text of its ok)."""
        if self.style == "klipper":
            return [f"FIRMWARE_NAME:{self.firmware_name} FIRMWARE_VERSION:{self.firmware_version}"]
        firmware = self.m115_firmware
        if firmware is None and self.family == "prusa":
            firmware = (f"{self.firmware_name} {self.firmware_version} based on Marlin "
                        "FIRMWARE_URL:https://github.com/prusa3d/Prusa-Firmware")
        elif firmware is None:
            firmware = (f"{self.firmware_name} {self.firmware_version} (Dec 12 2026 21:00:00) "
                        "SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin")
        lines = [f"FIRMWARE_NAME:{firmware} PROTOCOL_VERSION:1.0 MACHINE_TYPE:{self.machine_type} "
                 f"EXTRUDER_COUNT:1 UUID:{self.uuid}"]
        lines += [f"Cap:{cap}:{value}" for cap, value in self.capabilities]
        if self.reports_area:
            x, y, z = self.build_volume_mm
            box = f"min:{{x:0.00,y:0.00,z:0.00}},max:{{x:{x:.2f},y:{y:.2f},z:{z:.2f}}}"
            lines.append(f"area:{{full:{{{box}}},work:{{{box}}}}}")
        return lines


MARLIN = Identity(
    key="marlin",
    firmware_name="Marlin",
    firmware_version="2.1.2.1",
    machine_type="Ender-3 V2",
    style="marlin",
    checks_lines=True,
    build_volume_mm=(220.0, 220.0, 250.0),
    reports_area=True,
    uuid="cede2a2f-41a2-4748-9b12-c55c62f367ff",
    capabilities=_MARLIN_CAPS,
    # MarlinCore.cpp setup(): "start", the reset cause (a DTR reset is an external one) and
    # "Marlin <version>" bare (SERIAL_ECHOLNPGM), then SERIAL_ECHO_MSG lines; settings.cpp's load.
    banner=("start", " External Reset", "Marlin 2.1.2.1", "echo: Last Updated: 2023-07-13 | Author: (simulated)",
            "echo: Compiled: Dec 12 2026", "echo: Free Memory: 2873  PlannerBufferBytes: 1152",
            "echo:V86 stored settings retrieved (725 bytes; crc 58429)"),
    steps_per_mm={"X": 80.0, "Y": 80.0, "Z": 400.0, "E": 93.0},
    hotend_max_c=260.0,
    bed_max_c=110.0,
    unsupported=frozenset({"M862.1", "M862.2", "M862.3"}),
    settings_report=("echo:; Linear Units:", "echo:  G21 ; (mm)", "echo:; Temperature Units:",
                     "echo:  M149 C ; Units in Celsius", "echo:; Steps per unit:", "echo:  {M92}",
                     "echo:; Max feedrates (units/s):", "echo:  M203 X500.00 Y500.00 Z5.00 E25.00",
                     "echo:; Max Acceleration (units/s2):", "echo:  M201 X500.00 Y500.00 Z100.00 E5000.00",
                     "echo:; Home offset:", "echo:  M206 X0.00 Y0.00 Z0.00",
                     "echo:; Hotend PID:", "echo:  M301 P21.73 I1.54 D76.55"),
)

PRUSA = Identity(
    key="prusa",
    firmware_name="Prusa-Firmware",
    firmware_version="3.13.3",
    machine_type="Prusa i3 MK3S",
    style="marlin",
    checks_lines=True,
    build_volume_mm=(250.0, 210.0, 210.0),
    reports_area=False,
    uuid="00000000-0000-0000-0000-000000000000",
    capabilities=_PRUSA_CAPS,
    banner=("start", "echo: 3.13.3-7094", "echo: Last Updated: Jan 30 2024 13:10:30 | Author: (none, default config)",
            "echo: Free Memory: 2360  PlannerBufferBytes: 1456", "echo:Stored settings retrieved"),
    steps_per_mm={"X": 100.0, "Y": 100.0, "Z": 400.0, "E": 280.0},
    printer_model="MK3S",
    printer_type=302,
    hotend_max_c=305.0,
    bed_max_c=125.0,
    settings_report=("echo:Steps per unit:", "echo:  {M92}", "echo:Maximum feedrates (mm/s):",
                     "echo:  M203 X200.00 Y200.00 Z12.00 E120.00", "echo:Filament settings: Disabled",
                     "echo:  M200 D1.75"),
)

KLIPPER = Identity(
    key="klipper",
    firmware_name="Klipper",
    firmware_version="v0.12.0-0-gsimulated",
    machine_type="",
    style="klipper",
    checks_lines=False,
    build_volume_mm=(235.0, 235.0, 250.0),
    reports_area=False,
    uuid="",
    capabilities=(),
    banner=(),  # the pseudo-tty of klippy prints nothing when a host opens it
    # M28/M29/M30 are known to virtual_sdcard.py, which refuses them ("!! SD write not supported").
    # M486: Klipper cancels objects by EXCLUDE_OBJECT; M486 only through a macro of one's own
    unsupported=frozenset({"M211", "M503", "M92", "M155", "M524", "M862.1", "M862.2", "M862.3", "M486"}),
    steps_per_mm={"X": 80.0, "Y": 80.0, "Z": 400.0, "E": 93.0},
)

# Prusa MK4, Buddy firmware (Marlin-2-based). Its M115 (src/marlin_stubs/host/M115.cpp):
# "FIRMWARE_NAME:Prusa-Firmware-Buddy <version> (Github) SOURCE_CODE_URL:https://github.com/
# prusa3d/Prusa-Firmware-Buddy PROTOCOL_VERSION:1.0 MACHINE_TYPE:Prusa-<id_str> ..." with id_str
# "MK4"; M862.1/.2/.3 Q answer as echo: lines (src/marlin_stubs/M862_1.cpp, M862_2_3.cpp:
# "  M862.2 P130", '  M862.3 P "MK4"'). It reports no area: (M115.cpp prints none).
MK4 = replace(
    MARLIN,
    key="mk4",
    family="marlin",
    firmware_name="Prusa-Firmware-Buddy",
    firmware_version="6.1.3+8296",
    m115_firmware=("Prusa-Firmware-Buddy 6.1.3+8296 (Github) "
                   "SOURCE_CODE_URL:https://github.com/prusa3d/Prusa-Firmware-Buddy"),
    machine_type="Prusa-MK4",
    build_volume_mm=(250.0, 210.0, 220.0),
    reports_area=False,
    banner=("start",),
    capabilities=_BUDDY_CAPS,
    printer_model="MK4",
    printer_type=130,
    hotend_max_c=305.0,
    bed_max_c=125.0,
    unsupported=frozenset(),
    m862_echo=True,
)

# A Marlin build nobody named: Marlin/src/inc/Version.h's default MACHINE_NAME "3D Printer",
# which no profile claims (auto stays generic and says so).
MARLIN_3D_PRINTER = replace(MARLIN, key="marlin-3d-printer", family="marlin", machine_type="3D Printer")

# Names the simulator answers to (sim://NAME?identity=...): the firmware families, and the
# shipped profiles' machines where their identities differ.
IDENTITIES: dict[str, Identity] = {
    "marlin": MARLIN, "ender3-v2": MARLIN,
    "prusa": PRUSA, "mk3s": PRUSA,
    "mk4": MK4,
    "klipper": KLIPPER,
    "marlin-3d-printer": MARLIN_3D_PRINTER,
}


def get_identity(key: str) -> Identity:
    """The identity called `key`; ValueError naming the known ones otherwise."""
    try:
        return IDENTITIES[key.lower()]
    except KeyError:
        raise ValueError(f"unknown printer identity {key!r}: expected one of {', '.join(IDENTITIES)}") from None
