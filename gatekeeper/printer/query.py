"""What the printer says about itself: M115 / Cap: / area:, M503, M211 and Prusa's M862.x Q -> PrinterInfo.

Only report commands are ever sent (``QUERY_COMMANDS``): nothing here moves the machine,
heats it or writes its EEPROM. In particular M360 is never sent — on Marlin it is a SCARA
move, not the RepRapFirmware "report configuration" it is elsewhere.

What counts as resolution: the printer supplies the nozzle diameter (Prusa ``M862.1 Q``)
and the printable build volume (Marlin's ``area:{...work:{...}}`` from M115) where it
reports them. Steps per mm (M92) and the soft endstops (M211) are recorded, never used as
resolution or volume: a step is not a printed feature, and soft limits can reach past the
bed (a parking position, a purge bucket).

The parsers are pure functions of the reply lines, written against the real outputs of
Marlin 1.1 / 2.0 / 2.1, Prusa-Firmware 3.x (MK3S, Marlin-1-based) and Buddy, and Klipper's
serial G-code port (which answers M115 inside its ``ok`` and knows neither M503 nor M211).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, Field

from gatekeeper.errors import PrinterError

if TYPE_CHECKING:  # the link imports pyserial; parsing does not need it
    from gatekeeper.printer.link import PrinterLink

__all__ = [
    "QUERY_COMMANDS",
    "GENERIC_UUIDS",
    "SoftEndstops",
    "PrinterInfo",
    "query_printer",
    "parse_m115",
    "parse_capabilities",
    "parse_area",
    "parse_m503",
    "parse_m211",
    "parse_m862_nozzle",
    "parse_m862_model",
    "firmware_family",
    "info_from_replies",
]

# The only commands query_printer sends, all report-only. A test holds the link to this list.
QUERY_COMMANDS = ("M115", "M503", "M211", "M862.1 Q", "M862.2 Q", "M862.3 Q")

# UUIDs that identify a firmware build, not a printer: Marlin's stock default and Prusa's zeros.
GENERIC_UUIDS = frozenset({"cede2a2f-41a2-4748-9b12-c55c62f367ff", "00000000-0000-0000-0000-000000000000"})

FirmwareFamily = Literal["marlin", "prusa", "klipper", "other"]


class SoftEndstops(BaseModel):
    """M211: whether soft limits are on and where they are (mm, machine coordinates)."""

    enabled: bool | None = None  # None when the state word was not ON/OFF (a translated LCD build)
    min_mm: list[float] | None = None  # [x, y, z]
    max_mm: list[float] | None = None  # [x, y, z]


class PrinterInfo(BaseModel):
    """Everything the printer reported about itself, with where each value came from.

    `sources` maps a field name to the command that supplied it ("M115", "M115 area:",
    "M862.1 Q", "M503 M92", "M211"); fields the printer did not report are None or empty.
    `raw` keeps every reply line per command, so a report can show what the printer said.
    """

    firmware: FirmwareFamily = "other"
    firmware_name: str | None = None  # "Marlin", "Prusa-Firmware", "Klipper"
    firmware_version: str | None = None  # "2.1.2.4", "3.14.1", "v0.12.0-60-g0665dc89"
    firmware_build: str | None = None  # the whole FIRMWARE_NAME value, build stamp included
    protocol_version: str | None = None
    source_code_url: str | None = None
    machine_type: str | None = None  # M115 MACHINE_TYPE (compared with a configured machine type)
    kinematics: str | None = None
    extruder_count: int | None = None
    uuid: str | None = None
    uuid_generic: bool = False  # the build's default UUID: shared by many printers, never an identity
    capabilities: dict[str, bool] = Field(default_factory=dict)  # Cap:NAME:0/1
    build_volume_mm: list[float] | None = None  # [x, y, z] printable extent (M115 area: work)
    build_min_mm: list[float] | None = None  # [x, y, z] of the printable area's corner
    nozzle_diameter_mm: float | None = None  # Prusa M862.1 Q
    printer_type: int | None = None  # Prusa M862.2 Q (302 = MK3S)
    printer_model: str | None = None  # Prusa M862.3 Q ("MK3S"), compared with PrusaSlicer printer_model
    steps_per_mm: dict[str, float] = Field(default_factory=dict)  # M92, axis -> steps/mm (recorded only)
    step_size_mm: dict[str, float] = Field(default_factory=dict)  # 1 / steps_per_mm (recorded only)
    soft_endstops: SoftEndstops | None = None  # M211 (recorded only)
    settings: dict[str, list[dict[str, float | None]]] = Field(default_factory=dict)  # M503 code -> lines
    sources: dict[str, str] = Field(default_factory=dict)
    raw: dict[str, list[str]] = Field(default_factory=dict)

    def resolution_hints(self) -> dict:
        """The values a Resolution may take from the printer (profile.resolve_resolution(printer=...)).

        Only `nozzle_diameter_mm` and `build_volume_mm`, and only when the printer reported
        them; steps per mm and soft endstops are deliberately absent.
        """
        hints: dict = {}
        if self.nozzle_diameter_mm is not None:
            hints["nozzle_diameter_mm"] = self.nozzle_diameter_mm
        if self.build_volume_mm is not None:
            hints["build_volume_mm"] = list(self.build_volume_mm)
        return hints


# --- M115 ------------------------------------------------------------------------------------

# A key is an upper-case word followed by ':' at the start or after a space. Values may hold
# spaces ("Prusa i3 MK3S", "Marlin 2.1.3 (Aug  1 2024 12:00:00)") and lower-case colons (URLs).
_M115_KEY = re.compile(r"(?:^|\s)([A-Z][A-Z0-9_]{2,}):")
_CAP_LINE = re.compile(r"^Cap:([A-Z0-9_]+):\s*([01])\s*$")


def _strip_ok(line: str) -> str:
    # Klipper answers M115 inside its ok: "ok FIRMWARE_NAME:Klipper FIRMWARE_VERSION:v0.12.0".
    text = line.strip()
    if text == "ok":
        return ""
    if text.startswith("ok "):
        return text[3:].strip()
    return text


def parse_m115(lines: Iterable[str]) -> dict[str, str]:
    """The KEY:value fields of the M115 identity line(s), upper-case keys, values stripped.

    Parameters
    ----------
    lines : iterable of str
        The reply lines of M115 (the ``ok`` line may carry the fields, as on Klipper).

    Returns
    -------
    dict of str to str
        e.g. {"FIRMWARE_NAME": "Marlin 2.1.2.4 (Jun 15 2024 12:00:00)", "MACHINE_TYPE": "Ender-3", ...};
        empty when no line carries FIRMWARE_NAME.

    Examples
    --------
    >>> parse_m115(["FIRMWARE_NAME:Prusa-Firmware 3.14.1 based on Marlin PROTOCOL_VERSION:1.0 MACHINE_TYPE:Prusa i3 MK3S EXTRUDER_COUNT:1", "ok"])["MACHINE_TYPE"]
    'Prusa i3 MK3S'
    """
    fields: dict[str, str] = {}
    for line in lines:
        text = _strip_ok(line)
        if text.startswith("echo:"):
            text = text[5:].strip()
        if "FIRMWARE_NAME:" not in text and "FIRMWARE_VERSION:" not in text:
            continue
        keys = list(_M115_KEY.finditer(text))
        for k, match in enumerate(keys):
            end = keys[k + 1].start() if k + 1 < len(keys) else len(text)
            fields[match.group(1)] = text[match.end():end].strip()
    return fields


def parse_capabilities(lines: Iterable[str]) -> dict[str, bool]:
    """``Cap:NAME:0|1`` lines -> {NAME: bool}, in the printer's order."""
    caps: dict[str, bool] = {}
    for line in lines:
        match = _CAP_LINE.match(line.strip())
        if match:
            caps[match.group(1)] = match.group(2) == "1"
    return caps


def _area_box(prefix: str) -> str:
    return r"\{min:\{(?P<%smin>[^}]*)\},max:\{(?P<%smax>[^}]*)\}\}" % (prefix, prefix)


_AREA = re.compile(r"area:\{full:" + _area_box("f") + r"(?:,work:" + _area_box("w") + r")?\}")
_AXIS_VALUE = re.compile(r"([a-z]):(-?\d+(?:\.\d*)?)")


def _xyz(text: str) -> list[float] | None:
    axes = {axis: float(value) for axis, value in _AXIS_VALUE.findall(text)}
    if not all(axis in axes for axis in "xyz"):
        return None
    return [axes["x"], axes["y"], axes["z"]]


def parse_area(lines: Iterable[str]) -> tuple[list[float], list[float]] | None:
    """Marlin's M115_GEOMETRY_REPORT ``area:{full:{...},work:{...}}`` -> (min_mm, max_mm) of the work area.

    The ``work`` box is the bed (X_BED_SIZE...), the printable area; ``full`` is the travel
    (X_MIN_POS..X_MAX_POS), used only when a build reports no work box. None when absent.
    """
    for line in lines:
        match = _AREA.search(line.replace(" ", ""))
        if not match:
            continue
        lo_text, hi_text = (match.group("wmin"), match.group("wmax")) if match.group("wmin") is not None else (
            match.group("fmin"), match.group("fmax"))
        lo, hi = _xyz(lo_text), _xyz(hi_text)
        if lo is not None and hi is not None and all(h > l for l, h in zip(lo, hi)):
            return lo, hi
    return None


def firmware_family(firmware_name: str | None) -> FirmwareFamily:
    """"marlin" | "prusa" | "klipper" | "other" from the FIRMWARE_NAME value."""
    if not firmware_name:
        return "other"
    name = firmware_name.strip().lower()
    if name.startswith("prusa-firmware"):  # MK3S (Marlin-1-based) and Buddy (Marlin-2-based)
        return "prusa"
    if name.startswith("klipper"):
        return "klipper"
    if name.startswith("marlin"):
        return "marlin"
    return "other"


def _split_firmware_name(value: str) -> tuple[str, str | None]:
    # "Marlin 2.1.2.4 (Jun 15 2024 12:00:00)" -> ("Marlin", "2.1.2.4"); "Marlin Creality 3D" ->
    # ("Marlin", None): a vendor string without a digit is no version; "Prusa-Firmware 3.14.1
    # based on Marlin" -> ("Prusa-Firmware", "3.14.1").
    words = value.split()
    if not words:
        return value, None
    name = words[0]
    version = words[1] if len(words) > 1 and not words[1].startswith("(") else None
    if version is not None and not re.search(r"\d", version):
        version = None
    if version is not None and name.lower().startswith("prusa-firmware"):
        version = version.split("+")[0].split("-")[0]  # "3.14.1+8237_abcdef0": the build is in firmware_build
    return name, version


# --- M503 ------------------------------------------------------------------------------------

_SETTING_LINE = re.compile(r"^(?:CONFIG\s+)?([GM]\d+(?:\.\d+)?)\b(.*)$")
_PARAM = re.compile(r"([A-Z])(-?\d+(?:\.\d*)?)?(?=\s|$)")


def _unecho(line: str) -> str:
    text = line.strip()
    while text.startswith("echo:"):  # "echo:echo:  M304 ..." happens on real Marlin 2 builds
        text = text[5:].strip()
    return text


def parse_m503(lines: Iterable[str]) -> dict[str, list[dict[str, float | None]]]:
    """M503 settings -> {code: [params of each line]}: "M92" -> [{"X": 80.0, "Y": 80.0, "Z": 400.0, "E": 93.0}].

    Section titles (``; Steps per unit:`` on Marlin 2, ``Steps per unit:`` on Marlin 1 and
    Prusa) and trailing ``; comments`` are dropped; a flag without a number (``M149 C``)
    maps to None. A code that repeats (``M145 S0`` / ``M145 S1``, mesh ``G29 W I0 J0``) keeps
    one dict per line, in order.
    """
    settings: dict[str, list[dict[str, float | None]]] = {}
    for line in lines:
        text = _unecho(line)
        text = text.split(";", 1)[0].strip()
        match = _SETTING_LINE.match(text)
        if not match:
            continue
        params: dict[str, float | None] = {}
        for letter, number in _PARAM.findall(match.group(2)):
            params[letter] = None if number in ("", None) else float(number)
        settings.setdefault(match.group(1), []).append(params)
    return settings


def _steps_from_m92(settings: dict[str, list[dict[str, float | None]]]) -> dict[str, float]:
    steps: dict[str, float] = {}
    for params in settings.get("M92", []):
        tool = params.get("T")
        for axis, value in params.items():
            if axis == "T" or value is None:
                continue
            key = f"E{int(tool)}" if axis == "E" and tool is not None else axis  # DISTINCT_E_FACTORS
            steps[key] = value
    return steps


# --- M211 ------------------------------------------------------------------------------------

_M211_XYZ = r"X\s*(-?\d+(?:\.\d*)?)\s*Y\s*(-?\d+(?:\.\d*)?)\s*Z\s*(-?\d+(?:\.\d*)?)"
_M211_MIN = re.compile(r"Min:\s*" + _M211_XYZ)
_M211_MAX = re.compile(r"Max:\s*" + _M211_XYZ)
_M211_STATE_S = re.compile(r"\bM211\s+S([01])\b")
_M211_STATE_WORD = re.compile(r"Soft endstops:\s*(\w+)", re.IGNORECASE)


def parse_m211(lines: Iterable[str]) -> SoftEndstops | None:
    """M211 (no parameters: report only) -> SoftEndstops, or None when the firmware has no M211.

    Handles the three Marlin shapes: 2.0.9.2+ (``  M211 S1 ; ON`` then ``  Min:  X0.00 Y0.00
    Z0.00   Max:  X220.00 ...``), 2.0.x (one ``echo:Soft endstops: ON  Min: ...`` line) and
    1.1.x (``On`` / ``Off``, no space before X). A state word in another LCD language leaves
    `enabled` None but keeps the limits.
    """
    text = " ".join(_unecho(line) for line in lines)
    lo, hi = _M211_MIN.search(text), _M211_MAX.search(text)
    state = _M211_STATE_S.search(text)
    enabled: bool | None = None
    if state:
        enabled = state.group(1) == "1"
    else:
        word = _M211_STATE_WORD.search(text)
        if word and word.group(1).upper() in ("ON", "OFF"):
            enabled = word.group(1).upper() == "ON"
    if lo is None and hi is None and state is None:
        return None
    return SoftEndstops(
        enabled=enabled,
        min_mm=[float(v) for v in lo.groups()] if lo else None,
        max_mm=[float(v) for v in hi.groups()] if hi else None,
    )


# --- Prusa M862.x Q --------------------------------------------------------------------------

_BARE_NUMBER = re.compile(r"^(\d+(?:\.\d+)?)$")


def _answer_lines(lines: Iterable[str]) -> list[str]:
    # MK3S answers bare ("0.40", "302", "MK3S": Marlin_main.cpp case 862, SERIAL_PROTOCOLLN);
    # Buddy answers as an echo: line repeating the code ("echo:  M862.1 T0 P0.40",
    # src/marlin_stubs/M862_1.cpp, SERIAL_ECHO_START): only such an echo: line is an answer.
    out = []
    for line in lines:
        text = line.strip()
        if text.startswith("echo:") and text[5:].strip().startswith("M862."):
            text = text[5:].strip()
        if not text or text == "ok" or text.startswith(("echo:", "//", "!!", "Error", "Unknown")):
            continue
        if text.startswith("ok "):
            text = text[3:].strip()
        out.append(text)
    return out


def parse_m862_nozzle(lines: Iterable[str]) -> float | None:
    """``M862.1 Q`` -> nozzle diameter in mm: ``0.40`` (MK3S) or ``echo:  M862.1 T0 P0.40`` (Buddy; newer builds add A0 F1)."""
    for text in _answer_lines(lines):
        bare = _BARE_NUMBER.match(text)
        if bare:
            value = float(bare.group(1))
        else:
            param = re.search(r"\bP(\d+(?:\.\d+)?)", text) if text.startswith("M862.1") else None
            if not param:
                continue
            value = float(param.group(1))
        if 0.05 <= value <= 3.0:  # a nozzle, not a stray number
            return value
    return None


def parse_m862_model(lines: Iterable[str], code: str = "M862.3") -> str | None:
    """``M862.3 Q`` -> printer model ("MK3S"; Buddy says ``echo:  M862.3 P "MK4"``); ``M862.2 Q`` -> type code."""
    for text in _answer_lines(lines):
        if text.startswith(code):
            text = re.sub(rf"^{re.escape(code)}\s+(?:T\d+\s+)?P\s*", "", text)
        text = text.strip().strip('"').strip()
        if text and re.fullmatch(r"[A-Za-z0-9_.+-]+", text):
            return text
    return None


def _unknown(lines: list[str]) -> bool:
    # Marlin: echo:Unknown command: "M211"; Prusa: Unknown M code: M211; Klipper: // Unknown command:"M503"
    return any("unknown" in line.lower() and ("command" in line.lower() or "code" in line.lower()) for line in lines)


# --- the query -------------------------------------------------------------------------------

def query_printer(link: "PrinterLink", *, timeout_s: float | None = None) -> PrinterInfo:
    """Ask the printer what it is (report commands only) and return a PrinterInfo.

    Sends M115, then by firmware family: Marlin M503 and M211; Prusa M503 and M862.1 / M862.2 /
    M862.3 with Q (query); Klipper nothing more (it knows neither M503 nor M211; its build
    volume lives in printer.cfg, which the serial port does not report). `timeout_s` None uses
    the link's own ok timeout.

    Raises
    ------
    PrinterError
        When the printer does not answer M115 with a FIRMWARE_NAME (the message names the port).
    """
    raw: dict[str, list[str]] = {}

    def ask(command: str) -> list[str]:
        assert command in QUERY_COMMANDS, command  # nothing that could move the machine
        lines = link.command(command, timeout_s=timeout_s)
        raw[command] = list(lines)
        return lines

    m115 = ask("M115")
    fields = parse_m115(m115)
    if "FIRMWARE_NAME" not in fields:
        raise PrinterError("answered M115 without FIRMWARE_NAME; is this a 3D printer's G-code port?",
                           getattr(link, "port", None))
    info = info_from_replies({"M115": m115})
    if info.firmware in ("marlin", "prusa", "other"):
        ask("M503")
    if info.firmware in ("marlin", "other"):
        ask("M211")
    if info.firmware == "prusa":
        for command in ("M862.1 Q", "M862.2 Q", "M862.3 Q"):
            ask(command)
    return info_from_replies(raw)


def info_from_replies(raw: dict[str, list[str]]) -> PrinterInfo:
    """Build a PrinterInfo from the reply lines of each query command (pure; see query_printer)."""
    sources: dict[str, str] = {}
    m115 = raw.get("M115", [])
    fields = parse_m115(m115)
    build = fields.get("FIRMWARE_NAME")
    name, version = _split_firmware_name(build) if build else (None, None)
    if fields.get("FIRMWARE_VERSION"):  # Klipper reports it as its own key
        version = fields["FIRMWARE_VERSION"]
    family = firmware_family(name)
    extruders = fields.get("EXTRUDER_COUNT")
    uuid = fields.get("UUID") or None
    present = {"firmware_name": name, "firmware_version": version, "machine_type": fields.get("MACHINE_TYPE"),
               "extruder_count": extruders, "uuid": uuid, "capabilities": parse_capabilities(m115) or None}
    sources.update({key: "M115" for key, value in present.items() if value})

    volume = min_corner = None
    area = parse_area(m115)
    if area is not None:
        lo, hi = area
        min_corner = lo
        volume = [round(h - l, 6) for l, h in zip(lo, hi)]
        sources["build_volume_mm"] = "M115 area: (work)"

    settings = parse_m503(raw.get("M503", [])) if "M503" in raw and not _unknown(raw["M503"]) else {}
    steps = _steps_from_m92(settings)
    if steps:
        sources["steps_per_mm"] = "M503 M92"
    if settings:
        sources["settings"] = "M503"

    soft = None
    if "M211" in raw and not _unknown(raw["M211"]):
        soft = parse_m211(raw["M211"])
        if soft is not None:
            sources["soft_endstops"] = "M211"

    nozzle = printer_type = model = None
    if "M862.1 Q" in raw and not _unknown(raw["M862.1 Q"]):
        nozzle = parse_m862_nozzle(raw["M862.1 Q"])
        if nozzle is not None:
            sources["nozzle_diameter_mm"] = "M862.1 Q"
    if "M862.2 Q" in raw and not _unknown(raw["M862.2 Q"]):
        text = parse_m862_model(raw["M862.2 Q"], "M862.2")
        if text and text.isdigit():
            printer_type = int(text)
            sources["printer_type"] = "M862.2 Q"
    if "M862.3 Q" in raw and not _unknown(raw["M862.3 Q"]):
        model = parse_m862_model(raw["M862.3 Q"], "M862.3")
        if model:
            sources["printer_model"] = "M862.3 Q"

    return PrinterInfo(
        firmware=family,
        firmware_name=name,
        firmware_version=version,
        firmware_build=build,
        protocol_version=fields.get("PROTOCOL_VERSION"),
        source_code_url=fields.get("SOURCE_CODE_URL") or fields.get("FIRMWARE_URL"),
        machine_type=fields.get("MACHINE_TYPE") or None,
        kinematics=fields.get("KINEMATICS"),
        extruder_count=int(extruders) if extruders and extruders.isdigit() else None,
        uuid=uuid,
        uuid_generic=uuid is not None and (uuid.lower() in GENERIC_UUIDS or set(uuid) <= {"0", "-"}),
        capabilities=parse_capabilities(m115),
        build_volume_mm=volume,
        build_min_mm=min_corner,
        nozzle_diameter_mm=nozzle,
        printer_type=printer_type,
        printer_model=model,
        steps_per_mm=steps,
        step_size_mm={axis: round(1.0 / value, 9) for axis, value in steps.items() if value > 0},
        soft_endstops=soft,
        settings=settings,
        sources=sources,
        raw={command: list(lines) for command, lines in raw.items()},
    )
