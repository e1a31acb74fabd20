"""Printer profiles (profiles/*.toml) and the resolution an analysis runs at, with each value's origin.

A profile is what a printer can do: layer height, xy resolution (nozzle diameter for FDM,
pixel size for resin), build volume, firmware flavour. `resolve_resolution` merges it with
what the CLI, the printer (M115 / M503 query) and the job's G-code header say; the most
specific origin wins, and `Resolution.sources` records which one gave each value.
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from gatekeeper.errors import ProfileError, ResolutionError
from gatekeeper.paths import shipped_dir
from gatekeeper.results import Resolution

__all__ = [
    "PrinterProfile",
    "PROFILES_DIR",
    "DEFAULT_PROFILE",
    "load_profile",
    "list_profiles",
    "resolve_resolution",
    "gcode_level",
    "default_overlap_mm",
]

PROFILES_DIR = shipped_dir("profiles")  # profiles/ at the repo top level, or share/gatekeeper/ of a wheel
DEFAULT_PROFILE = "generic"  # used when nothing else gives a value
PROFILES_ENV = "GATEKEEPER_PROFILES"  # an extra folder of profiles, searched first

# Precedence, most specific first (the interfaces file): the job's own G-code knows what was
# sliced; the user's CLI/config choice beats what the printer reports; the printer's own
# report beats the catalogue profile; the generic profile fills what is left.
_LEVELS = ("gcode", "cli", "printer", "profile", "default")
_LOADED: dict[tuple, "PrinterProfile"] = {}  # (device, inode, size, mtime, ctime) -> its profile: a changed file is read again
_FIELDS = ("layer_height_mm", "xy_mm", "overlap_mm", "build_volume_mm", "nozzle_diameter_mm", "filament_diameter_mm")


class PrinterProfile(BaseModel):
    """One printer's capabilities, as read from a profiles/*.toml file.

    Attributes
    ----------
    name : str
        Short name the CLI uses (``--profile prusa-mk4``); equals the file stem.
    layer_height_mm : float
        The layer height the analysis slices at by default, mm.
    xy_mm : float
        The smallest feature the printer lays in xy, mm: the nozzle diameter (FDM) or the
        LCD pixel pitch (resin).
    build_volume_mm : list of 3 floats
        Printable extent [x, y, z], mm.
    max_hotend_c, max_bed_c : float or None
        The firmware's shutdown limits (Marlin HEATER_0_MAXTEMP / BED_MAXTEMP, Klipper
        max_temp): a job that asks for more can never print.
    machine_type : str or None
        What the printer's M115 reports as MACHINE_TYPE, to recognise it on the serial port.
    machine_aliases : list of str
        Other MACHINE_TYPE spellings of the same machine (vendor or community firmware builds);
        ``profile = "auto"`` matches them too (gatekeeper.profile_selection).
    printer_types : list of int
        Prusa's M862.2 printer type codes of the machine (302 = MK3S).
    cancel_objects : bool
        Its firmware cancels labelled objects with M486 (docs/plates.md).
    printer_model : str or None
        The slicer's printer_model in the G-code config block, to recognise its jobs.
    filament_diameter_mm : float or None
        The filament the printer takes (1.75 or 2.85 mm): bead widths from E when the job's
        G-code does not say (gatekeeper/gcode/beads.py).
    """

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1)
    display_name: str = Field(min_length=1)
    technology: Literal["fdm", "resin"]
    firmware: Literal["marlin", "prusa", "klipper", "other"]
    layer_height_mm: float = Field(gt=0, le=5)
    xy_mm: float = Field(gt=0, le=5)
    nozzle_diameter_mm: float | None = Field(default=None, gt=0, le=5)
    filament_diameter_mm: float | None = Field(default=None, gt=0, le=5)
    build_volume_mm: list[float] = Field(min_length=3, max_length=3)
    max_hotend_c: float | None = Field(default=None, gt=0, le=600)
    max_bed_c: float | None = Field(default=None, gt=0, le=300)
    machine_type: str | None = None  # what M115 reports as MACHINE_TYPE
    machine_aliases: list[str] = Field(default_factory=list)  # other firmware builds' names for it (auto)
    printer_model: str | None = None  # PrusaSlicer's printer_model, in the G-code config block
    printer_types: list[int] = Field(default_factory=list)  # Prusa's M862.2 printer type codes
    cancel_objects: bool = False  # the firmware takes M486 (cancel object)

    @field_validator("build_volume_mm")
    @classmethod
    def _positive_extent(cls, value: list[float]) -> list[float]:
        if any(not (math.isfinite(v) and v > 0) for v in value):
            raise ValueError("every build volume extent must be a positive number of mm")
        return value


def _search_dirs() -> list[Path]:
    dirs = []
    env = os.environ.get(PROFILES_ENV)
    if env:
        dirs.append(Path(env))
    dirs.append(PROFILES_DIR)
    return dirs


def list_profiles() -> list[str]:
    """Names of every profile found (GATEKEEPER_PROFILES folder first, then profiles/), sorted."""
    names = set()
    for folder in _search_dirs():
        if folder.is_dir():
            names.update(p.stem for p in folder.glob("*.toml"))
    return sorted(names)


def _format_validation(exc: ValidationError, text: str = "") -> str:
    """Each error as "line N, key 'K': problem" (the line when the key is in the text)."""
    from gatekeeper.toml_lines import key_lines, line_of

    lines = key_lines(text)
    parts = []
    for err in exc.errors():
        key = ".".join(str(x) for x in err["loc"]) or "(file)"
        msg = "unknown key (not a profile field)" if err["type"] == "extra_forbidden" else err["msg"]
        line = line_of(lines, tuple(str(x) for x in err["loc"][:1]))
        parts.append(f"{f'line {line}, ' if line is not None else ''}key '{key}': {msg}")
    return "; ".join(parts)


def load_profile(name_or_path: str | os.PathLike) -> PrinterProfile:
    """Read a printer profile by name (``prusa-mk4``) or by path (``./my-printer.toml``).

    Parameters
    ----------
    name_or_path : str or path
        A name is looked up as NAME.toml in $GATEKEEPER_PROFILES, then in profiles/. Anything
        ending in .toml or containing a path separator is read as a file.

    Returns
    -------
    PrinterProfile

    Raises
    ------
    ProfileError
        Unknown name (the message lists the known ones), unreadable file, bad TOML (with its
        line), or a key that is missing, unknown or out of range (the message names the key
        and its line).
    """
    text = str(name_or_path)
    if text.endswith(".toml") or os.sep in text or "/" in text:
        path = Path(text)
        if not path.is_file():
            raise ProfileError("no such profile file", path)
    else:
        path = next((d / f"{text}.toml" for d in _search_dirs() if (d / f"{text}.toml").is_file()), None)
        if path is None:
            known = ", ".join(list_profiles()) or "none"
            raise ProfileError(f"unknown printer profile '{text}' (known: {known})")
    try:
        st = path.stat()
        seen = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
        if seen in _LOADED:  # the daemon asks for every profile with each job (profile = "auto")
            return _LOADED[seen].model_copy(deep=True)
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"not valid TOML: {exc}", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"cannot read: {exc}", path) from None
    data.setdefault("name", path.stem)
    try:
        profile = PrinterProfile.model_validate(data)
    except ValidationError as exc:
        raise ProfileError(_format_validation(exc, text), path) from None
    _LOADED[seen] = profile.model_copy(deep=True)
    return profile


def default_overlap_mm(layer_height_mm: float) -> float:
    """The default slice overlap: min(0.5 mm, half the layer height) (docs/topology.md)."""
    return min(0.5, layer_height_mm / 2.0)


def _positive(value, field: str, origin: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ResolutionError(f"{field} from {origin} is not a number: {value!r}") from None
    if not (math.isfinite(number) and number > 0):
        raise ResolutionError(f"{field} from {origin} must be a positive number of mm, got {value!r}")
    return number


def _volume(value, origin: str) -> list[float]:
    try:
        extents = [float(v) for v in value]
    except (TypeError, ValueError):
        raise ResolutionError(f"build_volume_mm from {origin} is not three numbers: {value!r}") from None
    if len(extents) != 3 or any(not (math.isfinite(v) and v > 0) for v in extents):
        raise ResolutionError(f"build_volume_mm from {origin} must be three positive mm: {value!r}")
    return extents


def _origin(level: str, given: dict, field: str, profile: PrinterProfile | None) -> str:
    # A level may say where inside it a value came from: {"sources": {"layer_height_mm":
    # "; layer_height = 0.2"}} -> "gcode (; layer_height = 0.2)".
    if level == "profile":
        return f"profile {profile.name}"
    if level == "default":
        return "default"  # the generic profile's figures
    detail = (given.get("sources") or {}).get(field)
    if not detail:
        return level
    return detail if detail.startswith(level) else f"{level} ({detail})"  # "gcode (...)" is not wrapped twice


def gcode_level(settings: "GcodeSettings | None") -> dict:
    """A G-code header's slicing values as the ``gcode=`` level of `resolve_resolution`.

    Parameters
    ----------
    settings : GcodeSettings or None
        From `gatekeeper.gcode.parse.read_settings`.

    Returns
    -------
    dict
        layer_height_mm; xy_mm, the extrusion width, else the nozzle diameter (a line is about
        one nozzle wide); nozzle_diameter_mm; each only when the file states it, and ``sources``
        naming the header line it came from. Never a machine limit (build volume): the
        printer's and the profile's are checked against the G-code, not replaced by it.

    Examples
    --------
    >>> from gatekeeper.gcode.settings import GcodeSettings
    >>> gcode_level(GcodeSettings(layer_height_mm=0.2, sources={"layer_height_mm": "; layer_height = 0.2"}))
    {'layer_height_mm': 0.2, 'sources': {'layer_height_mm': '; layer_height = 0.2'}}
    """
    level: dict = {}
    sources: dict = {}
    if settings is None:
        return {"sources": sources}
    said = settings.sources
    if settings.layer_height_mm:
        level["layer_height_mm"] = settings.layer_height_mm
        sources["layer_height_mm"] = said.get("layer_height_mm", "layer height")
    if settings.extrusion_width_mm:
        level["xy_mm"] = settings.extrusion_width_mm
        sources["xy_mm"] = said.get("extrusion_width_mm", "extrusion width")
    if settings.nozzle_diameter_mm:
        level["nozzle_diameter_mm"] = settings.nozzle_diameter_mm
        sources["nozzle_diameter_mm"] = said.get("nozzle_diameter_mm", "nozzle diameter")
        if "xy_mm" not in level:
            level["xy_mm"] = settings.nozzle_diameter_mm
            sources["xy_mm"] = f"{sources['nozzle_diameter_mm']} nozzle diameter"
    if settings.filament_diameter_mm:
        level["filament_diameter_mm"] = settings.filament_diameter_mm
        sources["filament_diameter_mm"] = said.get("filament_diameter_mm", "filament diameter")
    level["sources"] = sources
    return level


def resolve_resolution(
    *,
    profile: PrinterProfile | None = None,
    cli: dict | None = None,
    printer: dict | None = None,
    gcode: dict | None = None,
) -> Resolution:
    """Merge every origin of layer height, xy, overlap and build volume into one Resolution.

    Parameters
    ----------
    profile : PrinterProfile or None
        The configured printer profile.
    cli, printer, gcode : dict or None
        Values from the command line / config, the printer's own answers and the job's G-code
        header (`gcode_level` of its GcodeSettings),
        keyed by ``layer_height_mm``, ``xy_mm``, ``overlap_mm``, ``build_volume_mm`` ([x, y, z]
        mm) and ``nozzle_diameter_mm``. None values and other keys are ignored. An optional
        ``sources`` dict (field -> detail) annotates the origin, e.g. "gcode (; layer_height = 0.2)".

    Returns
    -------
    Resolution
        With ``sources[field]`` naming the origin of every value.

    Raises
    ------
    ResolutionError
        A value that is not a positive number, or an overlap not strictly between 0 and the
        layer height (with no overlap no Mapper edge can form).

    Notes
    -----
    Precedence per slicing value (layer height, xy, overlap, nozzle, filament): gcode > cli > printer >
    profile > default (the generic profile). The ``printer`` level is what the printer
    reports (`PrinterInfo.resolution_hints()`: its M115 area, its M862.1 nozzle). Machine
    limits (the build volume) come from cli, else printer and profile, never from the G-code:
    the G-code checks hold a job against them.
    An xy resolution not given at a level falls back to that level's nozzle diameter (an FDM
    printer lays lines about one nozzle wide). The printer's and the profile's build volumes
    are both physical limits, so the smaller of the two wins, axis by axis. The overlap
    defaults to min(0.5 mm, layer height / 2).

    Examples
    --------
    >>> r = resolve_resolution(cli={"layer_height_mm": 0.1})
    >>> r.layer_height_mm, r.overlap_mm, r.sources["layer_height_mm"]
    (0.1, 0.05, 'cli')
    """
    default = load_profile(DEFAULT_PROFILE)
    levels: dict[str, dict] = {
        "gcode": dict(gcode or {}),
        "cli": dict(cli or {}),
        "printer": dict(printer or {}),
        "profile": profile.model_dump() if profile is not None else {},
        "default": default.model_dump(),
    }
    if profile is not None:
        # A resin profile has no nozzle; the generic FDM nozzle must not stand in for it.
        levels["default"].pop("nozzle_diameter_mm")
    values: dict[str, object] = {}
    sources: dict[str, str] = {}

    def pick(field: str):
        for level in _LEVELS:
            given = levels[level]
            if given.get(field) is not None:
                return given[field], _origin(level, given, field, profile)
        return None, None

    for field in ("layer_height_mm", "nozzle_diameter_mm", "filament_diameter_mm"):
        value, origin = pick(field)
        if value is not None:
            values[field] = _positive(value, field, origin)
            sources[field] = origin

    for level in _LEVELS:  # xy: the level's xy, else its nozzle diameter
        given = levels[level]
        if given.get("xy_mm") is not None:
            origin = _origin(level, given, "xy_mm", profile)
            values["xy_mm"], sources["xy_mm"] = _positive(given["xy_mm"], "xy_mm", origin), origin
            break
        if level in ("gcode", "cli", "printer") and given.get("nozzle_diameter_mm") is not None:
            origin = _origin(level, given, "nozzle_diameter_mm", profile) + " nozzle diameter"
            values["xy_mm"] = _positive(given["nozzle_diameter_mm"], "xy_mm", origin)
            sources["xy_mm"] = origin
            break

    for level in ("cli",):  # a machine limit: never the G-code's (the checks hold it against the printer's)
        given = levels[level]
        if given.get("build_volume_mm") is not None:
            origin = _origin(level, given, "build_volume_mm", profile)
            values["build_volume_mm"], sources["build_volume_mm"] = _volume(given["build_volume_mm"], origin), origin
            break
    else:
        limits = [(level, levels[level]["build_volume_mm"]) for level in ("printer", "profile")
                  if levels[level].get("build_volume_mm") is not None]
        if not limits:
            limits = [("default", levels["default"]["build_volume_mm"])]
        origins = [_origin(level, levels[level], "build_volume_mm", profile) for level, _ in limits]
        extents = [_volume(vol, origin) for (_, vol), origin in zip(limits, origins)]
        values["build_volume_mm"] = [min(axis) for axis in zip(*extents)]
        if len(extents) == 1 or extents[0] == extents[1]:
            sources["build_volume_mm"] = origins[0]
        else:
            winners = [origins[min(range(len(extents)), key=lambda k: extents[k][a])] for a in range(3)]
            if len(set(winners)) == 1:
                sources["build_volume_mm"] = f"{winners[0]} (smaller than {origins[1 - origins.index(winners[0])]})"
            else:
                sources["build_volume_mm"] = "smaller per axis of " + " and ".join(origins)

    layer = values["layer_height_mm"]
    overlap, origin = pick("overlap_mm")
    if overlap is None:
        values["overlap_mm"] = default_overlap_mm(layer)
        sources["overlap_mm"] = "default"  # min(0.5 mm, layer height / 2)
    else:
        try:
            number = float(overlap)
        except (TypeError, ValueError):
            raise ResolutionError(f"overlap_mm from {origin} is not a number: {overlap!r}") from None
        values["overlap_mm"], sources["overlap_mm"] = number, origin

    shown = ("layer_height_mm", "xy_mm", "overlap_mm", "build_volume_mm")
    given = sorted({sources[f] for f in shown} - {"default"})
    defaulted = [f.removesuffix("_mm") for f in shown if sources[f] == "default"]
    if not given:
        summary = "default"
    elif len(given) == 1:  # one origin, the rest filled in: "profile prusa-mk4 (default overlap)"
        summary = given[0] + (f" (default {', '.join(defaulted)})" if defaulted else "")
    else:
        summary = ", ".join(f"{f.removesuffix('_mm')} {sources[f]}" for f in shown)
    try:
        return Resolution(
            layer_height_mm=values["layer_height_mm"],
            xy_mm=values["xy_mm"],
            overlap_mm=values["overlap_mm"],
            build_volume_mm=values["build_volume_mm"],
            nozzle_diameter_mm=values.get("nozzle_diameter_mm"),
            filament_diameter_mm=values.get("filament_diameter_mm"),
            profile=profile.name if profile is not None else None,
            source=summary,
            sources=sources,
        )
    except ValidationError as exc:  # the overlap rule is Resolution's own; say where each value came from
        raise ResolutionError(
            f"overlap {values['overlap_mm']:g} mm (from {sources['overlap_mm']}) must be greater than 0 and less than "
            f"the layer height {values['layer_height_mm']:g} mm (from {sources['layer_height_mm']})") from exc
