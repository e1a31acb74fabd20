"""Safety checks of a G-code job before it reaches the printer, as RuleResults.

Each check is one RuleResult (gatekeeper.results): the build volume (every move, with an
allowance for purge lines outside the bed), hotend and bed temperatures against the
profile's limits, the printer model and nozzle the G-code was sliced for (Prusa's M862.3 /
M862.1 lines and the slicer settings) against the printer, commands that change the
printer's configuration or firmware (refused unless allowed; read as the firmware reads a command
word, gcode/words.py), completeness (a file cut off in transfer has no end sequence, or a last
line cut in the middle), and command lines the printer would not read as judged (framing bytes,
over-long lines, unsubstituted slicer placeholders: gcode/linescan.py).

The checks ride on the same streaming pass as the toolpath analysis (`GcodeChecker.feed` per
MoveBlock), or run alone with `check_gcode`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from gatekeeper.results import RuleResult

__all__ = ["check_gcode", "GcodeChecker", "FORBIDDEN_COMMANDS", "DEFAULT_PURGE_ALLOWANCE_MM", "PRINTER_CHECKS",
           "hold_reasons", "same_nozzle", "same_printer_model"]

# The checks that depend on which printer the job goes to (the rest depend on the file alone).
PRINTER_CHECKS = ("gcode.build_volume", "gcode.hotend_temperature", "gcode.bed_temperature",
                  "gcode.printer_model", "gcode.nozzle")

# What each refused command does (the sentence tells the operator why it was refused).
FORBIDDEN_COMMANDS = {
    "M500": "writes the settings to EEPROM",
    "M501": "reloads the settings from EEPROM",
    "M502": "resets the settings to factory defaults",
    "M997": "starts a firmware update",
    "M28": "starts writing a file to the SD card",
    "M29": "stops writing a file to the SD card",
    "M30": "deletes a file from the SD card",
    "M92": "changes the steps per mm (calibration)",
    "M851": "changes the probe's Z offset (calibration)",
    "M206": "changes the home offsets (calibration)",
    "M303": "runs a PID autotune",
    "M112": "is an emergency stop (halts the printer until it is reset)",
    "SAVE_CONFIG": "writes Klipper's configuration file and restarts it",
    "PRUSA": "is a Prusa firmware service command (PRUSA FR resets the printer to factory settings)",
}
DEFAULT_PURGE_ALLOWANCE_MM = 10.0  # Prusa's purge line runs a few mm in front of the bed (y < 0)
Z_FLOOR_MM = -0.05  # below the bed: a crash, whatever the allowance; a hair of float noise is fine
# Nozzles come in 0.05 mm steps at the least (0.25, 0.3, 0.4, 0.6...); slicers and firmware print
# them with two decimals. Within 0.011 mm is the same nozzle, whatever rounding each side did.
SAME_NOZZLE_MM = 0.011
_END_CODES = {"M84", "M18", "M0", "M1", "M2"}  # motors off / program end
_MOVE_CODES = {"G0", "G1", "G2", "G3"}
_AXIS_WORD = re.compile(r"[XYZE]\d+(?:\.\d+)?")  # a line that starts with an axis: a motion-mode move


def hold_reasons(results: Iterable[RuleResult]) -> list[str]:
    """Sentences of the failed hold-severity results."""
    return [r.sentence for r in results if not r.passed and r.severity == "hold"]


@dataclass
class _Offence:
    line: int
    where: tuple[float, float, float]


class GcodeChecker:
    """Accumulates what the checks need while the parser streams.

    Parameters
    ----------
    path : str or path
    profile : PrinterProfile or None
        max_hotend_c, max_bed_c, build_volume_mm, printer_model, nozzle_diameter_mm. None
        (no printer known): only the printer-independent checks run (refused commands,
        completeness), plus the build volume when `printer_info` reports one.
    printer_info : PrinterInfo or None
        What the printer reported (build volume, nozzle, printer model); the smaller build
        volume wins, and the printer's own nozzle and model beat the profile's.
    allow : iterable of str
        Refused commands that the configuration allows anyway ("M500", ...).
    settings : GcodeSettings or None
        read_settings(path), when already read.
    purge_allowance_mm : float or None
        How far outside the bed (x and y) a move may go; default DEFAULT_PURGE_ALLOWANCE_MM.
    """

    def __init__(self, path, *, profile, printer_info=None, allow=(), settings=None, purge_allowance_mm=None):
        from gatekeeper.gcode.parse import read_settings

        self.path = Path(path)
        self.profile = profile
        self.printer_info = printer_info
        self.allow = {a.strip().upper() for a in allow}
        self.settings = settings if settings is not None else read_settings(self.path)
        self.allowance = DEFAULT_PURGE_ALLOWANCE_MM if purge_allowance_mm is None else float(purge_allowance_mm)
        volume = list(profile.build_volume_mm) if profile is not None else None
        pv = getattr(printer_info, "build_volume_mm", None) if printer_info is not None else None
        if pv:
            volume = [min(a, b) for a, b in zip(volume, pv)] if volume else list(pv)
        self.volume = [float(v) for v in volume] if volume else None
        self.lo_mm = np.full(3, np.inf)
        self.hi_mm = np.full(3, -np.inf)
        self.outside: list[_Offence] = []
        self.outside_count = 0
        self.last_move_line = 0

    def feed(self, parser, block) -> None:
        """Take one MoveBlock: extent and out-of-volume moves (O(moves), vectorised)."""
        if not len(block):
            return
        self.last_move_line = int(block.line[-1])
        if self.volume is None:
            return
        end = block.end
        self.lo_mm = np.minimum(self.lo_mm, end.min(axis=0))
        self.hi_mm = np.maximum(self.hi_mm, end.max(axis=0))
        a = self.allowance
        vx, vy, vz = self.volume
        bad = ((end[:, 0] < -a) | (end[:, 0] > vx + a) | (end[:, 1] < -a) | (end[:, 1] > vy + a)
               | (end[:, 2] < Z_FLOOR_MM) | (end[:, 2] > vz))
        if bad.any():
            idx = np.flatnonzero(bad)
            self.outside_count += len(idx)
            for i in idx[: max(0, 3 - len(self.outside))]:
                self.outside.append(_Offence(int(block.line[i]), tuple(float(v) for v in end[i])))

    def finish(self, parser) -> list[RuleResult]:
        """The RuleResults, once the parser has read the whole file."""
        commands = parser.commands
        printer = []
        if self.volume is not None:
            printer.append(self._volume_result())
        if self.profile is not None:
            printer += [*self._temperature_results(commands), self._model_result(commands), self._nozzle_result(commands)]
        return printer + [self._forbidden_result(commands), self._hidden_moves_result(commands),
                          self._complete_result(parser, commands), *self._line_results(parser.line_scan)]

    # -- the checks -------------------------------------------------------------------------------

    def _volume_result(self) -> RuleResult:
        vx, vy, vz = self.volume
        expected = f"every move within {vx:g} x {vy:g} x {vz:g} mm (x, y up to {self.allowance:g} mm outside the bed)"
        if self.outside_count == 0:
            measured = ("no moves" if not np.isfinite(self.lo_mm).all() else
                        f"x {self.lo_mm[0]:.1f}..{self.hi_mm[0]:.1f}, y {self.lo_mm[1]:.1f}..{self.hi_mm[1]:.1f}, "
                        f"z {self.lo_mm[2]:.2f}..{self.hi_mm[2]:.2f} mm")
            return RuleResult(name="gcode.build_volume", severity="hold", measured=measured, expected=expected,
                              passed=True, sentence="every move stays inside the build volume")
        first = self.outside[0]
        x, y, z = first.where
        sentence = (f"line {first.line} moves to x {x:.1f}, y {y:.1f}, z {z:.2f} mm, outside the printer's build "
                    f"volume {vx:g} x {vy:g} x {vz:g} mm")
        if self.outside_count > 1:
            sentence += f" ({self.outside_count} moves outside in all)"
        return RuleResult(name="gcode.build_volume", severity="hold", measured=self.outside_count, expected=expected,
                          passed=False, sentence=sentence)

    def _temperature_results(self, commands) -> list[RuleResult]:
        out = []
        for name, codes, limit, what in (
            ("gcode.hotend_temperature", ("M104", "M109"), self.profile.max_hotend_c, "hotend"),
            ("gcode.bed_temperature", ("M140", "M190"), self.profile.max_bed_c, "bed"),
        ):
            hottest, line = None, None
            for c in commands:
                if c.code in codes:
                    for letter in ("S", "R"):
                        v = c.param(letter)
                        if v is not None and (hottest is None or v > hottest):
                            hottest, line = v, c.line
            if limit is None:
                out.append(RuleResult(name=name, severity="hold", measured=hottest, expected="no limit in the profile",
                                      passed=True, sentence=f"the profile sets no {what} limit"))
            elif hottest is not None and hottest > limit:
                out.append(RuleResult(name=name, severity="hold", measured=hottest, expected=f"<= {limit:g} °C",
                                      passed=False,
                                      sentence=f"line {line} sets the {what} to {hottest:g} °C, above the printer's "
                                               f"limit of {limit:g} °C"))
            else:
                out.append(RuleResult(name=name, severity="hold", measured=hottest, expected=f"<= {limit:g} °C",
                                      passed=True, sentence=f"{what} temperatures within {limit:g} °C"))
        return out

    def _model_result(self, commands) -> RuleResult:
        reported = getattr(self.printer_info, "printer_model", None) if self.printer_info is not None else None
        want = (reported or self.profile.printer_model or "").strip().strip('"').upper()
        said, origin = None, None
        for c in commands:
            if c.code == "M862.3":
                text = c.args.split("P", 1)[-1] if "P" in c.args.upper() else c.args
                said, origin = text.strip().strip('"').strip().upper(), f"M862.3 at line {c.line}"
                break
        if said is None and self.settings.printer_model:
            said, origin = self.settings.printer_model.upper(), "; printer_model in the slicer settings"
        expected = want or "any (the profile names no printer model)"
        if not want or said is None:
            return RuleResult(name="gcode.printer_model", severity="hold", measured=said, expected=expected,
                              passed=True, sentence="printer model not checked: " +
                              ("the profile names none" if not want else "the G-code does not say"))
        ok = same_printer_model(said, want)
        return RuleResult(name="gcode.printer_model", severity="hold", measured=said, expected=want, passed=ok,
                          sentence=(f"sliced for {said}, the printer is {want}" if ok else
                                    f"sliced for a {said} ({origin}), but the printer "
                                    f"{'reports' if reported else 'is'} a {want}"))

    def _nozzle_result(self, commands) -> RuleResult:
        have = getattr(self.printer_info, "nozzle_diameter_mm", None) if self.printer_info is not None else None
        have = have or self.profile.nozzle_diameter_mm
        said, origin = None, None
        for c in commands:
            if c.code == "M862.1":
                v = c.param("P")
                if v is not None:
                    said, origin = v, f"M862.1 at line {c.line}"
                    break
        if said is None and self.settings.nozzle_diameter_mm:
            said, origin = self.settings.nozzle_diameter_mm, "; nozzle_diameter in the slicer settings"
        if have is None or said is None:
            return RuleResult(name="gcode.nozzle", severity="hold", measured=said,
                              expected="any" if have is None else f"{have:g} mm", passed=True,
                              sentence="nozzle not checked: " + ("the printer's nozzle is unknown" if have is None
                                                                 else "the G-code does not say"))
        ok = same_nozzle(said, have)
        return RuleResult(name="gcode.nozzle", severity="hold", measured=said, expected=f"{have:g} mm", passed=ok,
                          sentence=(f"sliced for a {said:g} mm nozzle, as fitted" if ok else
                                    f"sliced for a {said:g} mm nozzle ({origin}), but the printer has {have:g} mm"))

    def _forbidden_result(self, commands) -> RuleResult:
        found = [c for c in commands if c.code in FORBIDDEN_COMMANDS and c.code not in self.allow]
        allowed = sorted(self.allow & set(FORBIDDEN_COMMANDS))
        expected = "none of " + " ".join(sorted(set(FORBIDDEN_COMMANDS) - self.allow))
        if not found:
            return RuleResult(name="gcode.forbidden_commands", severity="hold", measured=0, expected=expected,
                              passed=True, sentence="no command that changes the printer's configuration or firmware"
                              + (f" (allowed by the config: {', '.join(allowed)})" if allowed else ""))
        first = found[0]
        codes = sorted({c.code for c in found})
        sentence = f"line {first.line}: {first.code} {FORBIDDEN_COMMANDS[first.code]}; refused"
        if len(found) > 1:
            sentence += f" ({len(found)} such commands: {', '.join(codes)})"
        return RuleResult(name="gcode.forbidden_commands", severity="hold", measured=", ".join(codes),
                          expected=expected, passed=False, sentence=sentence)

    def _hidden_moves_result(self, commands) -> RuleResult:
        """Moves a firmware may make that the volume check cannot place.

        The parser turns G0-G3 lines into moves, never Commands: a Command coded G0-G3 is another
        firmware's reading of a line that is not a move (Prusa before 3.9 runs the first G
        anywhere: ``M104 S0 G1 X900``), and one coded by an axis (``X300``) a line that Marlin built
        with GCODE_MOTION_MODES runs as the last G0-G3 (gcode/words.py).
        """
        expected = "every move is a G0-G3 line"
        found = [c for c in commands if c.code in _MOVE_CODES or _AXIS_WORD.fullmatch(c.code)]
        if not found:
            return RuleResult(name="gcode.hidden_moves", severity="hold", measured=0, expected=expected, passed=True,
                              sentence="no move hidden in another command")
        first = found[0]
        if first.code in _MOVE_CODES:
            sentence = (f"line {first.line}: Prusa firmware before 3.9 runs {first.code} {first.args} from it, a move "
                        "the checks cannot place; refused")
        else:
            sentence = (f"line {first.line} starts with {first.code}: Marlin built with GCODE_MOTION_MODES moves "
                        "there, where the checks cannot place it; refused")
        if len(found) > 1:
            sentence += f" ({len(found)} such lines)"
        return RuleResult(name="gcode.hidden_moves", severity="hold", measured=len(found), expected=expected,
                          passed=False, sentence=sentence)

    def _line_results(self, scan) -> list[RuleResult]:
        """Framing, length and placeholders: lines the printer would not read as they were judged.

        The length bound is the profile's firmware's (words.max_command_length; no profile: the
        strictest, Marlin's)."""
        from gatekeeper.gcode.words import MAX_READ_LENGTH, max_command_length

        limit = max_command_length(getattr(self.profile, "firmware", None))
        kinds = (
            ("gcode.framing", scan.framing, "every command line can go on the wire as one line",
             lambda line, why: f"line {line} holds {why}; the firmware would not read it as judged",
             "no command line breaks the line framing"),
            ("gcode.line_length", scan.overlong if limit == MAX_READ_LENGTH else scan.long,
             f"command lines of at most {limit} characters",
             lambda line, n: f"line {line} is {n} characters long; the firmware's command buffer takes at most {limit}"
             if limit < MAX_READ_LENGTH else f"line {line} is {n} characters long; the gatekeeper reads at most {limit}",
             f"every command line is at most {limit} characters"),
            ("gcode.placeholders", scan.placeholders, "no unsubstituted slicer placeholder",
             lambda line, text: f"line {line} holds the slicer placeholder '{text[:40]}', never substituted",
             "no unsubstituted slicer placeholder in a command line"),
        )
        out = []
        for name, found, expected, say, fine in kinds:
            if not found.count:
                out.append(RuleResult(name=name, severity="hold", measured=0, expected=expected, passed=True,
                                      sentence=fine))
                continue
            sentence = say(*found.first[0]) + (f" ({found.count} such lines)" if found.count > 1 else "")
            out.append(RuleResult(name=name, severity="hold", measured=found.count, expected=expected, passed=False,
                                  sentence=sentence))
        return out

    def _complete_result(self, parser, commands) -> RuleResult:
        summary = parser.summary
        expected = "a complete file: an end sequence and a last line that ends"
        if not summary.ends_with_newline and summary.last_line and not summary.last_line.startswith(";"):
            return RuleResult(name="gcode.complete", severity="hold", measured=summary.last_line[:40], expected=expected,
                              passed=False,
                              sentence=f"the file is truncated: its last line '{summary.last_line[:40]}' is cut in the middle")
        raw = self.settings.raw
        if "prusaslicer_config" in raw and raw["prusaslicer_config"].strip() != "end":
            return RuleResult(name="gcode.complete", severity="hold", measured=summary.last_line[:40], expected=expected,
                              passed=False, sentence="the file is truncated: PrusaSlicer's config block at the end is missing")
        if self.settings.ultigcode \
                and summary.last_line.strip().lower() == ";end of gcode":
            # Ultimaker's firmware cools down and parks by itself: Cura's UltiGCode ends with its marker
            return RuleResult(name="gcode.complete", severity="hold", measured="complete", expected=expected, passed=True,
                              sentence="the file is complete (UltiGCode: Cura's ;End of Gcode, the printer ends the print)")
        after = [c for c in commands if c.line > self.last_move_line]
        ended = any(c.code in _END_CODES or (c.code in ("M104", "M140", "M109") and c.param("S") == 0) for c in after)
        if not ended:
            return RuleResult(name="gcode.complete", severity="hold", measured="no end sequence", expected=expected,
                              passed=False,
                              sentence=f"the file is truncated: no end sequence (heaters and motors off) after the last "
                                       f"move at line {self.last_move_line}")
        return RuleResult(name="gcode.complete", severity="hold", measured="complete", expected=expected, passed=True,
                          sentence="the file is complete (end sequence present)")


def same_nozzle(a_mm: float, b_mm: float) -> bool:
    """Two nozzle diameters (mm) name the same nozzle: within SAME_NOZZLE_MM of each other.

    >>> same_nozzle(0.4, 0.40), same_nozzle(0.4, 0.41), same_nozzle(0.4, 0.6)
    (True, True, False)
    """
    return abs(float(a_mm) - float(b_mm)) <= SAME_NOZZLE_MM


def same_printer_model(a: str, b: str) -> bool:
    """Printer models match when equal, or when they differ only by Prusa's input-shaper "IS"
    suffix (an MK4 G-code runs on an MK4IS and back; the firmware's M862.3 accepts both).

    Case, spaces and surrounding quotes (``printer_model = "MK4"``) do not count. The daemon
    compares the printer's own M862.3 answer with it too.
    """
    def norm(m: str) -> str:
        m = str(m).strip().strip('"').replace(" ", "").upper()
        return m[:-2] if m.endswith("IS") and len(m) > 2 else m

    return norm(a) == norm(b)


def check_gcode(path: str | os.PathLike, *, profile, printer_info=None, allow: Iterable[str] = (),
                purge_allowance_mm: float | None = None) -> list[RuleResult]:
    """Run every safety check on a G-code file (one streaming pass).

    Parameters
    ----------
    path : str or path
        .gcode / .gco / .g / .bgcode.
    profile : PrinterProfile
    printer_info : PrinterInfo or None
    allow : iterable of str
        Refused commands the config allows ("M500"...).
    purge_allowance_mm : float or None
        Allowance outside the bed in x and y (default DEFAULT_PURGE_ALLOWANCE_MM).

    Returns
    -------
    list of RuleResult
        build_volume, hotend_temperature, bed_temperature, printer_model, nozzle,
        forbidden_commands, complete, framing, line_length, placeholders; `severity` "hold" for each, `passed` False where the
        job must be held (see `hold_reasons`).

    Raises
    ------
    GcodeError
        The file cannot be read or decoded.

    Notes
    -----
    O(file) time, memory of one parse chunk plus the non-motion commands.
    """
    from gatekeeper.gcode.parse import GcodeParser

    checker = GcodeChecker(path, profile=profile, printer_info=printer_info, allow=allow,
                           purge_allowance_mm=purge_allowance_mm)
    parser = GcodeParser(path)
    for block in parser.blocks():
        checker.feed(parser, block)
    return checker.finish(parser)
