"""Command lines the printer would not read as they were judged: framing, length, placeholders.

`LineScan.scan` runs on each chunk the parser reads (its code part: comments cut, newlines
kept), with a few C-level passes over the bytes; only the lines it flags (none in a good file)
are looked at one by one, with the rules of gcode/words.py. The findings feed three checks
(gcode/checks.py): ``gcode.framing``, ``gcode.line_length`` and ``gcode.placeholders``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from gatekeeper.gcode.words import MAX_COMMAND_LENGTH, MAX_READ_LENGTH, framing_problem, placeholder

__all__ = ["LineScan", "LineFindings"]

_KEEP = 3  # offending lines remembered per kind (the count covers the rest)
_BAD = np.zeros(256, bool)  # bytes no command may hold: '*', control bytes but tab/CR/LF, DEL, non-ASCII
_BAD[[i for i in range(32) if i not in (9, 10, 13)]] = True
_BAD[[42, 127]] = True
_BAD[128:] = True
_BAD_TO_1 = bytes(1 if _BAD[i] else 0 for i in range(256))
_OK_BYTES = bytes(i for i in range(256) if not _BAD[i])
_BRACES = b"{}[]"
_NOT_BRACES = bytes(i for i in range(256) if i not in _BRACES)


@dataclass
class LineFindings:
    """Offending lines of one kind: the first few as (line number, detail), and how many in all."""

    first: list[tuple[int, object]] = field(default_factory=list)
    count: int = 0

    def add(self, line: int, detail) -> None:
        self.count += 1
        if len(self.first) < _KEEP:
            self.first.append((line, detail))


@dataclass
class LineScan:
    """What the scan found in a whole file (filled chunk by chunk).

    Attributes
    ----------
    framing : LineFindings
        (line, why) of lines holding a byte that breaks the wire framing (words.framing_problem).
    long : LineFindings
        (line, characters) of command lines longer than MAX_COMMAND_LENGTH (Marlin, Prusa).
    overlong : LineFindings
        The same, longer than MAX_READ_LENGTH (every firmware; the parser reads no further).
    placeholders : LineFindings
        (line, placeholder text) of command lines holding ``{...}`` or ``[...]``.
    """

    framing: LineFindings = field(default_factory=LineFindings)
    long: LineFindings = field(default_factory=LineFindings)
    placeholders: LineFindings = field(default_factory=LineFindings)
    overlong: LineFindings = field(default_factory=LineFindings)

    def scan(self, code: bytes, starts: np.ndarray, ends: np.ndarray, line0: int) -> None:
        """Scan one chunk's code part: lines i start at `starts[i]`, end (their newline) at `ends[i]`.

        O(len(code)) in C-level passes; Python work only for the flagged lines.
        """
        flagged: set[int] = set()
        if code.translate(None, _OK_BYTES):
            bad = np.flatnonzero(np.frombuffer(code.translate(_BAD_TO_1), np.uint8))
            flagged.update(np.unique(np.searchsorted(starts, bad, side="right") - 1).tolist())
        if b"\r" in code:  # CR before more text (a CR before the newline is only a CRLF ending)
            a = np.frombuffer(code, np.uint8)
            cr = np.flatnonzero(a == 13)
            inner = cr[a[np.minimum(cr + 1, len(a) - 1)] != 10]
            flagged.update(np.unique(np.searchsorted(starts, inner, side="right") - 1).tolist())
        if b"M110" in code:  # Marlin resets its line numbers at an M110 anywhere in a line
            at = np.fromiter((m.start() for m in re.finditer(b"M110", code)), np.int64)
            flagged.update(np.unique(np.searchsorted(starts, at, side="right") - 1).tolist())
        for i in sorted(flagged):
            why = framing_problem(_line(code, starts[i], ends[i]))
            if why is not None:
                self.framing.add(line0 + i + 1, why)
        for i in np.flatnonzero(ends - starts > MAX_COMMAND_LENGTH).tolist():
            length = len(_line(code, starts[i], ends[i]).strip())
            if length > MAX_COMMAND_LENGTH:
                self.long.add(line0 + i + 1, length)
            if length > MAX_READ_LENGTH:
                self.overlong.add(line0 + i + 1, length)
        if code.translate(None, _NOT_BRACES):
            a = np.frombuffer(code, np.uint8)
            at = np.flatnonzero(np.isin(a, np.frombuffer(_BRACES, np.uint8)))
            for i in np.unique(np.searchsorted(starts, at, side="right") - 1).tolist():
                found = placeholder(_line(code, starts[i], ends[i]))
                if found is not None:
                    self.placeholders.add(line0 + i + 1, found)


def _line(code: bytes, start, end) -> str:
    return code[int(start):int(end)].decode("latin-1")
