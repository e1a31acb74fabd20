"""A print's time from the G-code's own estimate, and the ETA of a stream corrected by its measured rate.

Slicers write their estimate into the file: PrusaSlicer ``M73 P<percent> R<minutes left>``
lines (with "remaining times" on) and a footer ``; estimated printing time (normal mode) = 1h
2m 3s``; Cura ``;TIME:<s>`` in the header and ``;TIME_ELAPSED:<s>`` at each layer change. `read_estimate` turns them into
marks (command number -> estimated seconds elapsed); `stream_progress` interpolates the mark
of the acknowledged line and scales what is left by how fast the print runs compared with the
estimate. Command numbers count as `printer.jobs.read_gcode_program` does (comments stripped,
blank lines dropped), so they match the acknowledged-line count the daemon journals.
"""

from __future__ import annotations

import bisect
import re
from dataclasses import dataclass, field
from pathlib import Path

from gatekeeper.printer.protocol import strip_comment

__all__ = ["TimeEstimate", "read_estimate", "stream_progress", "parse_duration"]

_M73 = re.compile(r"^M73\b(?=.*\bP(\d+(?:\.\d+)?))(?=.*\bR(\d+(?:\.\d+)?))", re.IGNORECASE)
_FOOTER = re.compile(r"^;\s*estimated printing time(?: \(normal mode\))?\s*=\s*(.+)$", re.IGNORECASE)
_CURA_TOTAL = re.compile(r"^;TIME:(\d+(?:\.\d+)?)\s*$")
_CURA_ELAPSED = re.compile(r"^;TIME_ELAPSED:(\d+(?:\.\d+)?)\s*$")
_UNITS = {"d": 86400, "h": 3600, "m": 60, "s": 1}
# below this much estimated time the measured rate says little (heating dominates the start)
_MIN_RATE_BASIS_S = 60.0


def parse_duration(text: str) -> float | None:
    """Seconds of "1d 2h 3m 4s" (any subset, in order); None when it holds none."""
    parts = re.findall(r"(\d+)\s*([dhms])", text.lower())
    return float(sum(int(n) * _UNITS[u] for n, u in parts)) if parts else None


@dataclass
class TimeEstimate:
    """The slicer's estimate: total seconds and marks (command number, estimated seconds elapsed)."""

    total_s: float | None = None
    source: str | None = None  # "prusaslicer-m73", "prusaslicer-footer", "cura"
    commands: list[int] = field(default_factory=list)  # ascending command numbers of the marks
    elapsed_s: list[float] = field(default_factory=list)
    commands_total: int = 0  # commands in the file (the end of the last stretch)

    def elapsed_at(self, command: int) -> float | None:
        """Estimated seconds elapsed when `command` is acknowledged (linear between marks, then to the end)."""
        if self.total_s is None:
            return None
        xs = [0, *self.commands, max(self.commands_total, self.commands[-1] if self.commands else 0)]
        ys = [0.0, *self.elapsed_s, self.total_s]
        k = min(max(bisect.bisect_right(xs, command), 1), len(xs) - 1)
        (c0, e0), (c1, e1) = (xs[k - 1], ys[k - 1]), (xs[k], ys[k])
        if c1 <= c0:
            return min(e1, self.total_s)
        return min(self.total_s, e0 + (e1 - e0) * (min(command, c1) - c0) / (c1 - c0))


def read_estimate(path: str | Path) -> TimeEstimate:
    """The estimate written into a G-code file (an empty TimeEstimate when it has none or cannot be read)."""
    m73: list[tuple[int, float, float]] = []  # (command, percent, minutes left)
    cura: list[tuple[int, float]] = []
    footer = cura_total = None
    count = 0
    try:
        with open(path, "rb") as fh:
            for raw in fh:
                text = raw.decode("utf-8", "replace").strip()
                if text.startswith(";"):
                    if (found := _CURA_ELAPSED.match(text)) is not None:
                        cura.append((count, float(found.group(1))))
                    elif (found := _CURA_TOTAL.match(text)) is not None:
                        cura_total = float(found.group(1))
                    elif (found := _FOOTER.match(text)) is not None:
                        footer = parse_duration(found.group(1))
                    continue
                if not strip_comment(text):
                    continue
                count += 1
                if (found := _M73.match(text)) is not None:
                    m73.append((count, float(found.group(1)), float(found.group(2))))
    except OSError:
        return TimeEstimate()
    if m73:
        total = footer if footer is not None else m73[0][2] * 60.0
        return TimeEstimate(total, "prusaslicer-m73", [c for c, _p, _r in m73],
                            [min(total, max(0.0, total - r * 60.0)) for _c, _p, r in m73], count)
    if cura:  # the last ;TIME_ELAPSED is the total: CuraEngine alone writes a placeholder ;TIME:6666 header
        return TimeEstimate(cura[-1][1], "cura", [c for c, _e in cura], [e for _c, e in cura], count)
    if cura_total is not None:
        return TimeEstimate(cura_total, "cura", commands_total=count)
    if footer is not None:
        return TimeEstimate(footer, "prusaslicer-footer", commands_total=count)
    return TimeEstimate(commands_total=count)


def stream_progress(estimate: TimeEstimate, acked: int, lines_total: int | None, elapsed_s: float) -> dict:
    """Progress of a stream: {percent (of lines), elapsed_s, estimate_s, eta_s, rate, source}.

    `rate` is measured seconds per estimated second (1.0 until the estimate covers a minute);
    eta_s is what the estimate leaves, times that rate; None without an estimate.
    """
    percent = round(100.0 * acked / lines_total, 1) if lines_total else None
    out = {"lines_acked": acked, "lines_total": lines_total, "percent": percent, "elapsed_s": round(elapsed_s, 1),
           "estimate_s": estimate.total_s, "eta_s": None, "rate": None, "source": estimate.source}
    done = estimate.elapsed_at(acked)
    if done is None:
        return out
    rate = elapsed_s / done if done >= _MIN_RATE_BASIS_S and elapsed_s > 0 else 1.0
    out["rate"] = round(rate, 3)
    out["eta_s"] = round(max(0.0, estimate.total_s - done) * rate, 1)
    return out
