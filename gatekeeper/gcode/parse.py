"""Streaming G-code parser: moves (as numpy blocks), commands, layer and feature markers.

A G-code file is read in chunks of 1 MB (constant memory, whatever the file size). The
bulk of a sliced file is `G0`/`G1`/`G2`/`G3` lines; those go through a vectorised fast path:
the chunk's bytes are masked to the lines' code parts, byte counts prove that every word
letter carries its number, the letters are taken from a letters-only copy of the chunk and
all numbers of the chunk are read by one numpy text-reader call (the conversion is about
half the parse time: the floor of this design). Everything else (M-codes,
G90/G91, M82/M83, G92, G28, G10/G11, lines with checksums or leading blanks) goes through a
per-line path, which also handles motion, so the fast path is only an optimisation (the
tests compare the two). Modal state is then evolved over the chunk's records with cumulative
sums (absolute / relative positions and extrusion, E resets), arcs are linearised, and each
chunk yields one `MoveBlock` of arrays.

Semantics follow Marlin: G90/G91 set X, Y, Z and E absolute/relative; M82/M83 set E only;
G92 sets the logical position (E resets are the common case); G28 homes the named axes (all
when none is named) to 0; G20/G21 select inches/mm; G10/G11 are firmware retract/unretract
(no E in the file); I/J of G2/G3 are always relative to the arc's start.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from gatekeeper.errors import GcodeError
from gatekeeper.gcode.bgcode import open_gcode_file
from gatekeeper.gcode.linescan import LineScan
from gatekeeper.gcode.words import MAX_READ_LENGTH, other_readings, read_word

__all__ = [
    "Move",
    "MoveBlock",
    "Command",
    "ParseSummary",
    "GcodeParser",
    "iter_blocks",
    "iter_moves",
    "read_settings",
    "open_gcode_chunks",
    "feature_class",
    "perimeter_class",
    "CHUNK_BYTES",
]

# 1 MB: big enough that numpy's per-call overhead vanishes, small enough that a chunk and its
# per-byte masks stay in a core's L2 cache across the dozen passes over them (measured on the
# 20 MB benchmark: 1 MB chunks parse about 13 % faster than 4 MB, 8 MB are slower still)
CHUNK_BYTES = 1 << 20
ARC_MAX_SEGMENT_MM = 0.5  # linearised arcs: chords at most this long ...
ARC_MAX_SAGITTA_MM = 0.005  # ... and at most this far from the true arc
EXTRUDE_EPS = 1e-7  # filament mm: less than this is not an extrusion (float noise of absolute E)

# Record kinds of the per-chunk table (motion first, so `kind <= ARC_CCW` selects moves).
MOVE, ARC_CW, ARC_CCW, SET_POS, HOME, ABS, REL, E_ABS, E_REL, INCH, MM, FW_RETRACT, FW_UNRETRACT = range(13)
_AXES = "XYZEFIJR"  # the columns of the record table
_COL = {c: i for i, c in enumerate(_AXES)}
# a literal "\n;" prefix lets the regex engine skip to comment lines at memchr speed
_MARKER_RE = re.compile(rb"\n;(LAYER_CHANGE|LAYER:|Z:|TYPE:|HEIGHT:|WIDTH:)([^\r\n]*)")


@dataclass(frozen=True)
class Move:
    """One move as the nozzle makes it (an arc arrives as its chords).

    Attributes
    ----------
    line : int
        1-based line number of the command in the file (the decoded text for .bgcode).
    start, end : tuple of 3 floats
        Nozzle position before and after, mm, machine coordinates.
    extruded_mm : float
        Filament pushed during the move, mm (negative = retraction).
    feature : str
        The slicer's `;TYPE:` at that point ("" when none was given).
    layer : int
        Layer counter of the `;LAYER_CHANGE` / `;LAYER:` markers (-1 before the first).
    """

    line: int
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    extruded_mm: float
    feature: str
    layer: int


@dataclass
class MoveBlock:
    """The moves of one chunk of the file, as arrays (m moves).

    Attributes
    ----------
    start, end : ndarray, shape (m, 3) float64
        Nozzle position before / after each move, mm.
    extruded_mm : ndarray, shape (m,) float64
        Filament per move, mm (negative = retraction).
    feature : ndarray, shape (m,) int16
        Index into `GcodeParser.features` (0 = no `;TYPE:` yet).
    layer : ndarray, shape (m,) int32
        Marker layer counter (-1 before the first marker).
    line : ndarray, shape (m,) int64
        1-based line numbers.
    width_mm : ndarray, shape (m,) float32
        Extrusion width of the last `;WIDTH:` marker (PrusaSlicer), NaN before any.
    height_mm : ndarray, shape (m,) float32
        Path height of the last `;HEIGHT:` marker (PrusaSlicer: the layer's, or a bridge's), NaN before any.
    """

    start: np.ndarray
    end: np.ndarray
    extruded_mm: np.ndarray
    feature: np.ndarray
    layer: np.ndarray
    line: np.ndarray
    width_mm: np.ndarray | None = None  # (m,) float32 the last ;WIDTH: marker, NaN when none
    height_mm: np.ndarray | None = None  # (m,) float32 the last ;HEIGHT: marker, NaN when none

    def __len__(self) -> int:
        return len(self.line)


@dataclass(frozen=True)
class Command:
    """A non-motion command (M-codes, G28, G92...), for the safety checks.

    `code` is upper case ("M104", "G28", "T0"); `args` the rest of the line without its comment.
    """

    line: int
    code: str
    args: str

    def param(self, letter: str) -> float | None:
        """The number after `letter` in the arguments (M104 S215 -> param("S") == 215.0)."""
        m = re.search(rf"(?:^|\s){letter}\s*([-+]?\d*\.?\d+)", self.args, re.I)
        return float(m.group(1)) if m else None


@dataclass
class ParseSummary:
    """What a full pass learned besides the moves (filled in as the parser runs)."""

    lines: int = 0
    bytes: int = 0
    moves: int = 0
    fast_lines: int = 0  # lines that took the vectorised path
    arcs: int = 0
    firmware_retractions: int = 0
    layer_markers: int = 0
    # per marker layer: ;Z:, else the z of its first extrusion, else the lowest z its moves reach
    layer_z_mm: list[float] = field(default_factory=list)
    # per marker layer: the first ;HEIGHT: after it (later ones are path heights, e.g. bridges), NaN if none
    layer_height_mm: list[float] = field(default_factory=list)
    # per marker layer: Cura's n of ;LAYER:n (it skips the numbers of empty layers), NaN for ;LAYER_CHANGE
    layer_number: list[float] = field(default_factory=list)
    ends_with_newline: bool = True
    last_line: str = ""  # the last non-empty line (truncation check)
    inches: bool = False  # G20 seen


def feature_class(name: str) -> str:
    """Which kind of material a slicer `;TYPE:` is.

    Returns "support" (support and its interface: material, reported separately), "aux"
    (skirt, brim, wipe/prime tower, custom start G-code such as purge lines: material that is
    not the part) or "part" (everything else, and "" for a file without markers).
    """
    low = name.strip().lower()
    if "support" in low:
        return "support"
    if low.startswith(("skirt", "brim", "wipe", "prime", "custom", "purge")):
        return "aux"
    return "part"


def perimeter_class(name: str) -> str | None:
    """"outer" for the wall that faces air (PrusaSlicer External perimeter, Cura WALL-OUTER),
    "overhang" for PrusaSlicer's Overhang perimeter (it can be a piece of an outer loop),
    "inner" for other perimeters, None for anything else."""
    low = name.strip().lower()
    if low in ("external perimeter", "wall-outer", "outer wall"):
        return "outer"
    if low == "overhang perimeter":
        return "overhang"
    if "perimeter" in low or low.startswith("wall"):
        return "inner"
    return None


# ---------------------------------------------------------------------------------------------
# Reading bytes: plain files and .bgcode


def open_gcode_chunks(path: str | os.PathLike, chunk_bytes: int = CHUNK_BYTES) -> Iterator[bytes]:
    """Yield the G-code text of `path` as byte chunks (a .bgcode file is decoded on the fly).

    Raises
    ------
    GcodeError
        The file cannot be read, or a .bgcode block cannot be decoded (the message says why).
    """
    path = Path(path)
    with open_gcode_file(path) as fh:
        head = fh.read(4)
        fh.seek(0)
        if head == b"GCDE":
            from gatekeeper.gcode.bgcode import iter_gcode_bytes

            yield from iter_gcode_bytes(path)
            return
        while True:
            data = fh.read(chunk_bytes)
            if not data:
                return
            yield data


# ---------------------------------------------------------------------------------------------
# The parser


_LETTER = np.zeros(256, bool)
_LETTER[ord("A") : ord("Z") + 1] = True
_LETTER[ord("a") : ord("z") + 1] = True
_NUMSTART = np.zeros(256, bool)
for _c in b"0123456789.-+":
    _NUMSTART[_c] = True
_FAST_OK = _LETTER | _NUMSTART  # bytes allowed in a fast line's code part
for _c in b" \t\r":
    _FAST_OK[_c] = True
_LETTER_COL = np.full(256, -1, np.int8)  # byte -> record column, -1 = not one we keep
for _c, _i in _COL.items():
    _LETTER_COL[ord(_c)] = _i
    _LETTER_COL[ord(_c.lower())] = _i
_COMMENT_RE = re.compile(rb";[^\n]*")
_READ_BOUND = MAX_READ_LENGTH  # characters of a line the per-line path reads (longer lines are held)
_FAST_BYTES = bytes(i for i in range(256) if _FAST_OK[i]) + b"\n"
_NOT_FAST_TO_1 = bytes(0 if (_FAST_OK[i] or i == 10) else 1 for i in range(256))  # translate: bad bytes -> 1
_LETTER_TO_1 = bytes(1 if _LETTER[i] else 0 for i in range(256))  # translate table: letters -> 1
_LETTER_TO_SPACE = bytes(32 if _LETTER[i] else i for i in range(256))  # letters -> blank
_WORD_RE = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+))?")
# the paired-word scan: a fast line's code part reduced to a class per byte (letter "L", number
# byte "0", anything else " "), so bytes.count can prove every letter carries its number
_WORD_CLASS = bytes(76 if _LETTER[i] else 48 if _NUMSTART[i] else 32 for i in range(256))
_KEEP_LETTERS_AND_NL = bytes(i for i in range(256) if not (_LETTER[i] or i == 10))  # delete table


class GcodeParser:
    """Parse one G-code stream; iterate `blocks()` once.

    Parameters
    ----------
    path : str or path
        A .gcode/.gco/.g text file or a .bgcode file.
    chunk_bytes : int
        Bytes read per chunk (memory is O(chunk_bytes), whatever the file size).
    fast : bool
        Use the vectorised path for G0-G3 lines (False sends every line through the
        per-line path: the reference the tests compare against).
    word_scan : {"pairs", "positions"}
        How the vectorised path assigns numbers to word letters: "pairs" (default) proves
        with byte counts that every letter carries its number and takes the letters from a
        letters-only copy of the chunk; "positions" (the earlier scan, kept as the benchmark's
        baseline and as the fallback for odd lines such as "G1 X") locates every letter in
        the whole chunk. Both give identical records.

    Attributes
    ----------
    features : list of str
        `;TYPE:` names in order of appearance; MoveBlock.feature indexes it (0 = "").
    commands : list of Command
        Non-motion commands, in order (filled as blocks are produced; they are few), each
        under every code a firmware may read for its line (gcode/words.py).
    line_scan : LineScan
        Lines that break the framing, are too long, or hold slicer placeholders.
    summary : ParseSummary
    """

    def __init__(self, path: str | os.PathLike, *, chunk_bytes: int = CHUNK_BYTES, fast: bool = True,
                 word_scan: str = "pairs"):
        if word_scan not in ("pairs", "positions"):
            raise ValueError(f"word_scan must be 'pairs' or 'positions', not {word_scan!r}")
        self.path = Path(path)
        self.chunk_bytes = chunk_bytes
        self.fast = fast
        self.word_scan = word_scan
        self.features: list[str] = [""]
        self._feature_ids: dict[str, int] = {"": 0}
        self.commands: list[Command] = []
        self.summary = ParseSummary()
        self.line_scan = LineScan()  # lines the printer would not read as judged (gcode/linescan.py)
        # modal state, carried across chunks
        self._pos = np.zeros(3)  # machine position, mm
        self._offset = np.zeros(3)  # machine - logical (G92 on X/Y/Z)
        self._e = 0.0  # logical E, mm
        self._abs_xyz = True
        self._abs_e = True
        self._unit = 1.0  # 25.4 after G20
        self._feature = 0
        self._width = math.nan
        self._height = math.nan
        self._layer = -1
        self._layer_z_pending = False  # a marker layer whose Z is not known yet
        self._height_pending = False  # a marker layer whose first ;HEIGHT: is still to come
        self._layer_move_zmin: dict[int, float] = {}  # lowest move z per marker layer (layers without extrusion)

    # -- driver ---------------------------------------------------------------------------------

    def blocks(self) -> Iterator[MoveBlock]:
        """Yield one MoveBlock per chunk of the file (possibly empty blocks are skipped)."""
        line0 = 0
        rest = b""
        pending: list[bytes] = []  # chunks of one line longer than a chunk, joined once it ends
        last_chunk_tail = b""
        for data in open_gcode_chunks(self.path, self.chunk_bytes):
            self.summary.bytes += len(data)
            if b"\n" not in data:
                pending.append(data)  # (concatenating here made one long line cost O(length^2))
                continue
            buf = b"".join([rest, *pending, data])
            pending.clear()
            cut = buf.rfind(b"\n")
            rest = buf[cut + 1 :]
            chunk = buf[: cut + 1]
            last_chunk_tail = chunk[-4096:]
            block = self._parse_chunk(chunk, line0)
            line0 += chunk.count(b"\n")
            if len(block):
                yield block
        rest = b"".join([rest, *pending])
        if rest:
            # a last line without a newline: parsed, and remembered for the truncation check
            self.summary.ends_with_newline = False
            block = self._parse_chunk(rest + b"\n", line0)
            line0 += 1
            last_chunk_tail = rest
            if len(block):
                yield block
        self.summary.lines = line0
        for lay, zmin in self._layer_move_zmin.items():
            if lay < len(self.summary.layer_z_mm) and math.isnan(self.summary.layer_z_mm[lay]):
                self.summary.layer_z_mm[lay] = zmin
        tail_lines = [ln.strip() for ln in last_chunk_tail.split(b"\n") if ln.strip()]
        self.summary.last_line = tail_lines[-1].decode("utf-8", "replace") if tail_lines else ""

    # -- one chunk --------------------------------------------------------------------------------

    def _parse_chunk(self, buf: bytes, line0: int) -> MoveBlock:
        # Line structure and markers come from the raw chunk; the code (comments stripped by
        # one C-level regex pass, newlines kept so line numbers hold) feeds the fast path.
        raw = np.frombuffer(buf, np.uint8)
        raw_nl = np.flatnonzero(raw == 10)
        # searched in "\n" + chunk: a match starts at the raw offset of its line (the "\n" is one byte ahead)
        found = [(m.start(), m.group(1), m.group(2)) for m in _MARKER_RE.finditer(b"\n" + buf)]
        marker_lines = np.searchsorted(raw_nl, np.fromiter((f[0] for f in found), np.int64, len(found)))
        markers = [(int(li), key, value) for li, (_, key, value) in zip(marker_lines.tolist(), found)]
        code = _COMMENT_RE.sub(b"", buf) if b";" in buf else buf
        a = np.frombuffer(code, np.uint8)
        nl = np.flatnonzero(a == 10)  # (n_lines,) index of each line's newline
        n_lines = len(nl)
        starts = np.empty(n_lines, np.int64)
        starts[0] = 0
        starts[1:] = nl[:-1] + 1
        code_end = nl
        self.line_scan.scan(code, starts, code_end, line0)
        padded = np.concatenate([a, np.zeros(3, np.uint8)])
        b0, b1, b2 = padded[starts], padded[starts + 1], padded[starts + 2]
        fast = np.zeros(n_lines, bool)
        if self.fast:
            # "G0".."G3" followed by a blank or a word letter (so G10, G28 and G1.5 are not fast)
            fast = ((b0 == 71) | (b0 == 103)) & (b1 >= 48) & (b1 <= 51) & ((b2 == 32) | (b2 == 9) | _LETTER[b2] | (b2 == 10) | (b2 == 13))
            if code.translate(None, _FAST_BYTES):  # some byte a fast line cannot hold ('*', quotes...)
                bad = np.flatnonzero(np.frombuffer(code.translate(_NOT_FAST_TO_1), np.uint8))
                fast[np.searchsorted(starts, bad, side="right") - 1] = False
            fast &= (code_end - starts) <= _READ_BOUND  # an over-long line: the per-line path reads its head
            if b"PRUSA" in code:  # Prusa runs "PRUSA ..." found anywhere, even in a G1 line (words.py)
                at = np.fromiter((m.start() for m in re.finditer(b"PRUSA", code)), np.int64)
                fast[np.searchsorted(starts, at, side="right") - 1] = False
        self.summary.fast_lines += int(fast.sum())
        slow_idx = np.flatnonzero(~fast & (code_end > starts))
        rec_line, rec_kind, rec_vals = self._slow_records(code, starts, code_end, slow_idx, line0)
        if fast.any():
            f_line, f_kind, f_vals = self._fast_records(code, a, starts, code_end, fast, slow_idx)
            if f_line is None:  # malformed numbers somewhere: redo the chunk line by line
                slow_idx = np.flatnonzero(code_end > starts)
                self._forget_commands_after(line0)
                rec_line, rec_kind, rec_vals = self._slow_records(code, starts, code_end, slow_idx, line0)
            else:
                # both are sorted by line and the per-line records are few: insert them in place
                at = np.searchsorted(f_line, rec_line)
                rec_line = np.insert(f_line, at, rec_line)
                rec_kind = np.insert(f_kind, at, rec_kind)
                rec_vals = np.insert(f_vals, at, rec_vals, axis=1)
        return self._evolve(rec_line, rec_kind, rec_vals, markers, line0)

    def _forget_commands_after(self, line0: int) -> None:
        """Forget the commands recorded for this chunk (it is being parsed again)."""
        while self.commands and self.commands[-1].line > line0:
            self.commands.pop()

    def _fast_records(self, code: bytes, a, starts, code_end, fast, slow_idx):
        """Records of the G0-G3 lines by bytes/array operations: (line, kind, vals (8, k)) or Nones.

        The other lines are blanked; then the paired-word scan (`_paired_word_records`), or,
        with word_scan="positions" or when a letter has no number, the positional scan: word
        letters are found by one translate, the numbers of the whole chunk are split and
        converted in one call each, and every value goes to its line's column by a
        searchsorted. O(bytes) with C-level passes only.
        """
        idx = np.flatnonzero(fast)
        g = a[starts[idx] + 1] - 48  # G0/G1 -> 0/1, G2 -> 2, G3 -> 3
        kind = np.choose(g, [MOVE, MOVE, ARC_CW, ARC_CCW]).astype(np.int8)
        work = np.array(a)  # writable copy of the chunk's code
        for i in slow_idx.tolist():  # the few lines that are not G0-G3 (M-codes, G92...): blanked
            work[starts[i] : code_end[i]] = 32
        s = starts[idx]
        work[s] = 32  # the command word itself ("G1") is known from the line start: not a number to convert
        work[s + 1] = 32  # (feed rates are converted too: removing them costs more than converting them)
        text = work.tobytes()
        if self.word_scan == "pairs":
            paired = _paired_word_records(text, idx, len(starts))
            if paired is not False:
                return (None, None, None) if paired is None else (idx.astype(np.int64), kind, paired)
        t = work
        letter_pos = np.flatnonzero(np.frombuffer(text.translate(_LETTER_TO_1), np.uint8) == 1)
        follower = t[np.minimum(letter_pos + 1, len(t) - 1)]
        has_number = _NUMSTART[follower]
        numbers = text.translate(_LETTER_TO_SPACE)
        if not has_number.all():
            # a letter without a number (e.g. "G1 X"): give it a placeholder so numbers and
            # letters stay paired, and drop the value afterwards
            tmp = bytearray(numbers)
            for p in letter_pos[~has_number].tolist():
                tmp[p] = 48
            numbers = bytes(tmp)
        try:
            values = np.array(numbers.split(), dtype=np.float64)
        except ValueError:
            return None, None, None
        if len(values) != len(letter_pos):
            return None, None, None
        # letters per line (a searchsorted of the lines into the letters: fewer than the other way)
        first_letter = np.searchsorted(letter_pos, s)
        per_line = np.diff(np.append(first_letter, len(letter_pos)))
        owner = np.repeat(np.arange(len(idx)), per_line)  # (n_letters,) fast-line index
        col = _LETTER_COL[t[letter_pos]].astype(np.int64)
        col[(col < 0) | ~has_number] = len(_AXES)  # words we do not keep land in a spare row
        vals = np.full((len(_AXES) + 1, len(idx)), np.nan)
        vals[col, owner] = values
        return idx.astype(np.int64), kind, vals[: len(_AXES)]

    def _slow_records(self, buf, starts, code_end, line_idx, line0):
        """Records (and Commands) of the lines in `line_idx`, one Python step per line."""
        lines, kinds, cols = [], [], []
        for i in line_idx.tolist():
            # A line over _READ_BOUND is held for its length on every firmware (linescan, checks):
            # only its head is read, so its cost does not grow with it.
            raw = buf[starts[i] : min(code_end[i], starts[i] + _READ_BOUND)].decode("ascii", "replace").strip()
            if not raw:
                continue
            # the command word as the firmware reads it ("N12 m0104 S215*93" is M104 S215), and
            # what other firmware builds would run instead: every reading is a Command for the checks
            word = read_word(raw)
            for other in other_readings(raw, word):
                self.commands.append(Command(line0 + i + 1, other.code, other.args))
            if word is None:
                continue
            code, args = word.code, word.args
            kind = _SLOW_KINDS.get(code)
            if kind is None and code[0] == "G" and "." not in code and int(code[1:]) <= 3:
                kind = (MOVE, MOVE, ARC_CW, ARC_CCW)[int(code[1:])]
            if kind is None:
                self.commands.append(Command(line0 + i + 1, code, args))
                continue
            if kind in (HOME, SET_POS, FW_RETRACT, FW_UNRETRACT):
                self.commands.append(Command(line0 + i + 1, code, args))
            vals = [math.nan] * len(_AXES)
            letters = set()  # a set: "letters += letter" made a long line quadratic
            for wm in _WORD_RE.finditer(args):
                letter = wm.group(1).upper()
                letters.add(letter)
                if wm.group(2) is not None and letter in _COL:
                    vals[_COL[letter]] = float(wm.group(2))
            if kind == HOME and not any(c in letters for c in "XYZ"):
                vals[0] = vals[1] = vals[2] = 0.0  # G28 (or G28 W) homes every axis
            elif kind == HOME:
                for c in "XYZ":
                    if c in letters:
                        vals[_COL[c]] = 0.0
            if kind == SET_POS and not letters:
                vals[0] = vals[1] = vals[2] = vals[3] = 0.0  # bare G92 zeroes every axis
            if kind == FW_RETRACT and any(c in letters for c in "LP"):
                continue  # G10 L/P is a workspace/tool offset (RepRapFirmware), not a retraction
            lines.append(i)
            kinds.append(kind)
            cols.append(vals)
        vals = np.array(cols, dtype=np.float64).reshape(-1, len(_AXES)).T.copy()
        return np.array(lines, dtype=np.int64), np.array(kinds, dtype=np.int8), vals

    # -- modal state over a chunk ---------------------------------------------------------------

    def _evolve(self, rec_line, rec_kind, vals, markers, line0) -> MoveBlock:
        """Positions and extrusion of every record, then the moves (arcs as chords)."""
        n = len(rec_line)
        # markers: features and marker layers, assigned to records by line number
        feat_lines, feat_ids, layer_lines = [], [], []
        width_lines, widths = [], []
        height_lines, heights = [], []
        for li, key, value in markers:
            if key == b"TYPE:":
                name = value.decode("utf-8", "replace").strip()
                fid = self._feature_ids.get(name)
                if fid is None:
                    fid = self._feature_ids[name] = len(self.features)
                    self.features.append(name)
                feat_lines.append(li)
                feat_ids.append(fid)
            elif key == b"LAYER_CHANGE" or key == b"LAYER:":
                layer_lines.append(li)
                self.summary.layer_markers += 1
                self.summary.layer_z_mm.append(math.nan)  # filled by ;Z: or the first extrusion
                self.summary.layer_height_mm.append(math.nan)
                number = _first_number(value.decode("ascii", "replace")) if key == b"LAYER:" else None
                self.summary.layer_number.append(math.nan if number is None else number)
                self._layer_z_pending = self._height_pending = True
            elif key == b"Z:":
                self._marker_z(value)
            elif key == b"WIDTH:":
                try:
                    widths.append(float(value))
                    width_lines.append(li)
                except ValueError:
                    pass
            elif key == b"HEIGHT:":
                try:
                    h = float(value)
                except ValueError:
                    continue
                heights.append(h)
                height_lines.append(li)
                if self._height_pending:
                    self.summary.layer_height_mm[-1] = h
                    self._height_pending = False
        # a ;Z: right after ;LAYER_CHANGE fills that layer's z; Cura has no ;Z:, so its layer z
        # comes from the first extrusion (below)
        if n == 0:
            self._advance_markers(feat_lines, feat_ids, layer_lines)
            if widths:
                self._width = widths[-1]
            if heights:
                self._height = heights[-1]
            return _empty_block()
        kind = rec_kind
        chunk_start_pos = self._pos.copy()
        # modes in force at each record: the last mode command before it (or the carried state)
        abs_xyz = _ffill_mode(kind, {ABS: True, REL: False}, self._abs_xyz)
        e_mode_events = {ABS: True, REL: False, E_ABS: True, E_REL: False}
        abs_e = _ffill_mode(kind, e_mode_events, self._abs_e)
        unit = _ffill_mode(kind, {INCH: 25.4, MM: 1.0}, self._unit)
        if (kind == INCH).any():
            self.summary.inches = True
        is_motion = kind <= ARC_CCW
        pos = np.empty((n, 3))
        # X, Y, Z: segments between G92-with-XYZ and G28 (rare) are evolved one after another,
        # because those events depend on the position reached
        set_pos = np.flatnonzero(kind == SET_POS)  # few: G92 lines only
        xyz_event = kind == HOME
        xyz_event[set_pos] = ~np.all(np.isnan(vals[:3, set_pos]), axis=0)
        cuts = np.flatnonzero(xyz_event)
        seg_start = 0
        for cut in list(cuts) + [n]:
            if cut > seg_start:
                sl = slice(seg_start, cut)
                pos[sl] = self._evolve_xyz(kind[sl], vals[:3, sl], abs_xyz[sl], unit[sl], is_motion[sl])
            if cut < n:
                v = vals[:3, cut] * unit[cut]
                if kind[cut] == HOME:
                    homed = ~np.isnan(v)
                    self._pos[homed] = 0.0
                    self._offset[homed] = 0.0
                else:
                    given = ~np.isnan(v)
                    self._offset[given] = self._pos[given] - v[given]
                pos[cut] = self._pos
            seg_start = cut + 1
        # E: one linear recurrence e_i = a_i * e_{i-1} + b_i (a = 0 resets: absolute values, G92 E)
        ev = vals[3] * unit
        has_e = ~np.isnan(ev)
        reset = has_e & ((is_motion & abs_e) | (kind == SET_POS))
        bare_g92 = np.zeros(n, bool)
        bare_g92[set_pos] = np.all(np.isnan(vals[:4, set_pos]), axis=0)
        reset |= bare_g92
        ev = np.where(bare_g92, 0.0, ev)
        incr = np.where(has_e & is_motion & ~abs_e, ev, 0.0)
        csum = np.cumsum(incr)
        idx = np.where(reset, np.arange(n), -1)
        last = np.maximum.accumulate(idx)
        base = np.where(last >= 0, np.where(last >= 0, ev[np.maximum(last, 0)], 0.0) - csum[np.maximum(last, 0)], self._e)
        e_log = base + csum  # (n,) logical E after each record
        e_prev = np.concatenate([[self._e], e_log[:-1]])
        self._e = float(e_log[-1])
        self._abs_xyz = bool(_last_mode(kind, {ABS: True, REL: False}, self._abs_xyz))
        self._abs_e = bool(_last_mode(kind, e_mode_events, self._abs_e))
        self._unit = float(_last_mode(kind, {INCH: 25.4, MM: 1.0}, self._unit))
        self.summary.firmware_retractions += int((kind == FW_RETRACT).sum())
        # moves: start = position after the previous record
        mi = np.flatnonzero(is_motion)
        start_all = np.empty_like(pos)
        start_all[0] = chunk_start_pos
        start_all[1:] = pos[:-1]
        # np.compress: a row selection by mask several times faster than fancy indexing
        start, end = np.compress(is_motion, start_all, axis=0), np.compress(is_motion, pos, axis=0)
        extruded = np.compress(is_motion, e_log - e_prev)
        lines = np.compress(is_motion, rec_line) + line0 + 1
        arc = kind[mi] >= ARC_CW
        if arc.any():
            start, end, extruded, lines, n_arcs = _linearise_arcs(start, end, extruded, lines, kind[mi], vals[4:, mi] * unit[mi], arc)
            self.summary.arcs += n_arcs
        # labels by line number
        rel_lines = lines - line0 - 1
        feature = _label_by_line(rel_lines, feat_lines, feat_ids, self._feature).astype(np.int16)
        layer_counts = np.searchsorted(np.asarray(layer_lines, dtype=np.int64), rel_lines, side="right")
        layer = (self._layer + layer_counts).astype(np.int32)
        width = _label_by_line(rel_lines, width_lines, widths, self._width).astype(np.float32)
        height = _label_by_line(rel_lines, height_lines, heights, self._height).astype(np.float32)
        if widths:
            self._width = widths[-1]
        if heights:
            self._height = heights[-1]
        self._record_layer_z(layer, end, extruded, layer_lines)
        self._advance_markers(feat_lines, feat_ids, layer_lines)
        self.summary.moves += len(lines)
        return MoveBlock(start=start, end=end, extruded_mm=extruded, feature=feature, layer=layer, line=lines,
                         width_mm=width, height_mm=height)

    def _evolve_xyz(self, kind, v, abs_xyz, unit, is_motion) -> np.ndarray:
        """Machine X/Y/Z after each record of one segment without G92-XYZ/G28: (k, 3)."""
        k = len(kind)
        out = np.empty((k, 3))
        ar = np.arange(k)
        all_abs = bool(abs_xyz.all())
        for ax in range(3):
            val = v[ax] * unit
            has = ~np.isnan(val) & is_motion
            if all_abs:  # the common segment (G90 throughout): a forward fill, no running sums
                last = np.maximum.accumulate(np.where(has, ar, -1))
                out[:, ax] = np.where(last >= 0, val[np.maximum(last, 0)] + self._offset[ax], self._pos[ax])
                continue
            reset = has & abs_xyz
            absval = val + self._offset[ax]
            incr = np.where(has & ~abs_xyz, val, 0.0)
            csum = np.cumsum(incr)
            last = np.maximum.accumulate(np.where(reset, ar, -1))
            safe = np.maximum(last, 0)
            out[:, ax] = np.where(last >= 0, absval[safe] - csum[safe], self._pos[ax]) + csum
        self._pos = out[-1].copy()
        return out

    def _marker_z(self, value: bytes) -> None:
        try:
            z = float(value)
        except ValueError:
            return
        if self._layer_z_pending and self.summary.layer_z_mm:
            self.summary.layer_z_mm[-1] = z
            self._layer_z_pending = False

    def _record_layer_z(self, layer, end, extruded, layer_lines) -> None:
        """One z per marker layer: the ;Z: marker, else the z of its first extrusion (else, at the
        end of the file, the lowest z its moves reach: a layer whose extrusion was removed)."""
        zs = self.summary.layer_z_mm
        if not zs:
            return
        if len(layer):  # `layer` never decreases within a block
            cuts = np.flatnonzero(np.diff(layer)) + 1
            starts = np.concatenate([[0], cuts])
            for lay, zmin in zip(layer[starts].tolist(), np.minimum.reduceat(end[:, 2], starts).tolist()):
                if lay >= 0:
                    self._layer_move_zmin[lay] = min(zmin, self._layer_move_zmin.get(lay, math.inf))
        ext = np.flatnonzero(extruded > EXTRUDE_EPS)
        if not len(ext):
            return
        layers_here, first = np.unique(layer[ext], return_index=True)
        for lay, fi in zip(layers_here.tolist(), first.tolist()):
            if 0 <= lay < len(zs) and math.isnan(zs[lay]):
                zs[lay] = float(end[ext[fi], 2])

    def _advance_markers(self, feat_lines, feat_ids, layer_lines) -> None:
        if feat_ids:
            self._feature = feat_ids[-1]
        self._layer += len(layer_lines)


_SLOW_KINDS = {
    "G92": SET_POS,
    "G28": HOME,
    "G90": ABS,
    "G91": REL,
    "M82": E_ABS,
    "M83": E_REL,
    "G20": INCH,
    "G21": MM,
    "G10": FW_RETRACT,
    "G11": FW_UNRETRACT,
}


def _bulk_floats(numbers: bytes) -> np.ndarray | None:
    """(k,) float64 of the blank-separated decimal numbers in `numbers`, or None if one is malformed.

    One C-level pass (numpy's text reader) instead of a list of k bytes objects; the values are
    the same correctly rounded doubles as float(). O(len(numbers)).
    """
    with warnings.catch_warnings():
        # a token numpy cannot read ("1.2.3", "-") stops the reader with a DeprecationWarning
        warnings.simplefilter("error")
        try:
            return np.fromstring(numbers, dtype=np.float64, sep=" ")
        except (DeprecationWarning, ValueError):
            return None
        except (AttributeError, TypeError):  # a numpy without the text reader: split and convert
            try:
                return np.array(numbers.split(), dtype=np.float64)
            except ValueError:
                return None


def _paired_word_records(text: bytes, idx: np.ndarray, n_lines: int):
    """Values (8, k) of the k fast lines `idx` when every word letter is followed by its number.

    `text` is the chunk's code with every byte but the fast lines' words blanked (newlines
    kept). Counts prove the pairing: as many "letter, number byte" pairs as letters and as
    numbers, so the i-th number belongs to the i-th letter, and the
    letters (with the newlines that give their lines) come from a copy of the chunk with
    every other byte deleted: a few C-level passes over the chunk, then arrays of the words'
    size only. O(bytes).

    Returns
    -------
    ndarray (8, k) float64, NaN where a line has no such word ; None when a number is
    malformed (the caller redoes the chunk line by line) ; False when some letter has no number
    right after it (the caller uses the positional scan).
    """
    classes = text.translate(_WORD_CLASS)
    letters_nl = np.frombuffer(text.translate(None, _KEEP_LETTERS_AND_NL), np.uint8)
    is_nl = letters_nl == 10
    n_letters = len(letters_nl) - int(np.count_nonzero(is_nl))
    if classes.count(b"L0") != n_letters:
        return False
    values = _bulk_floats(text.translate(_LETTER_TO_SPACE))
    # each "letter, number byte" pair starts its own number, so as many numbers as pairs means
    # no number stands alone ("G1 X5 7"): the i-th number is the i-th letter's
    if values is None or len(values) != n_letters:
        return None
    # letters per line from the newlines' gaps (blanked lines keep their newline, so line i of
    # the copy is line i of the chunk); only fast lines hold letters, since the rest is blanked
    nl_at = np.flatnonzero(is_nl)
    if len(nl_at) != n_lines:
        return False
    per_line = np.diff(nl_at, prepend=-1) - 1
    per_fast_line = per_line[idx]
    if int(per_fast_line.sum()) != n_letters:  # a letter outside the fast lines (they are blanked)
        return False
    owner = np.repeat(np.arange(len(idx)), per_fast_line)  # (n_letters,) fast line of each letter
    col = _LETTER_COL[letters_nl[~is_nl]].astype(np.int64)
    col[col < 0] = len(_AXES)  # words we do not keep land in a spare row
    vals = np.full((len(_AXES) + 1) * len(idx), np.nan)
    vals[col * len(idx) + owner] = values
    return vals.reshape(len(_AXES) + 1, len(idx))[: len(_AXES)]


def _empty_block() -> MoveBlock:
    return MoveBlock(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int16), np.zeros(0, np.int32),
                     np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))


def _ffill_mode(kind: np.ndarray, events: dict[int, float], initial: float) -> np.ndarray:
    """(n,) the value of a modal setting in force at each record (last event at or before it)."""
    n = len(kind)
    if not np.isin(kind, list(events)).any():  # the common chunk: no mode change at all
        return np.full(n, initial, dtype=bool if isinstance(initial, bool) else np.float64)
    values = np.full(n, np.nan)
    for k, v in events.items():
        values[kind == k] = v
    idx = np.maximum.accumulate(np.where(~np.isnan(values), np.arange(n), -1))
    out = np.where(idx >= 0, values[np.maximum(idx, 0)], initial)
    return out.astype(bool) if isinstance(initial, bool) else out


def _last_mode(kind: np.ndarray, events: dict[int, float], current):
    hits = np.flatnonzero(np.isin(kind, list(events)))
    if not len(hits):
        return current
    return events[int(kind[hits[-1]])]


def _label_by_line(rec_lines: np.ndarray, marker_lines: list[int], marker_ids: list, current) -> np.ndarray:
    """(m,) the label of the last marker at or before each line (`current` before the first)."""
    if not marker_lines:
        return np.full(len(rec_lines), current)
    ml = np.asarray(marker_lines, dtype=np.int64)
    ids = np.concatenate([[current], np.asarray(marker_ids)])
    return ids[np.searchsorted(ml, rec_lines, side="right")]


def _linearise_arcs(start, end, extruded, lines, kind, ijr, arc):
    """Replace each G2/G3 move by chords (vectorised over all arcs of the chunk).

    Parameters
    ----------
    start, end : (m, 3) ; extruded, lines : (m,) ; kind : (m,) record kinds
    ijr : (4, m) F, I, J, R in mm (F unused) ; arc : (m,) bool

    Returns the expanded start, end, extruded, lines and the number of arcs. Each arc of
    radius rho sweeping theta becomes n = ceil(max(theta*rho / ARC_MAX_SEGMENT_MM,
    theta / (2 acos(1 - sagitta/rho)))) chords; z and E are spread evenly (helices too).
    O(total chords).
    """
    ai = np.flatnonzero(arc)
    s, e = start[ai, :2], end[ai, :2]
    i_off, j_off, r = ijr[1, ai], ijr[2, ai], ijr[3, ai]
    cw = kind[ai] == ARC_CW
    use_r = np.isnan(i_off) & np.isnan(j_off) & ~np.isnan(r)
    centre = s + np.stack([np.nan_to_num(i_off), np.nan_to_num(j_off)], axis=1)
    if use_r.any():
        # R form: the centre lies on the chord's perpendicular bisector; R < 0 picks the long arc
        chord = e[use_r] - s[use_r]
        d = np.linalg.norm(chord, axis=1)
        rr = r[use_r]
        h = np.sqrt(np.maximum(rr * rr - (d / 2) ** 2, 0.0))
        perp = np.stack([-chord[:, 1], chord[:, 0]], axis=1) / np.maximum(d, 1e-12)[:, None]
        # for a CW short arc the centre is to the right of the chord
        side = np.where(cw[use_r], -1.0, 1.0) * np.sign(rr)
        centre[use_r] = (s[use_r] + e[use_r]) / 2 + perp * (h * side)[:, None]
    v0, v1 = s - centre, e - centre
    rho = np.linalg.norm(v0, axis=1)
    a0 = np.arctan2(v0[:, 1], v0[:, 0])
    a1 = np.arctan2(v1[:, 1], v1[:, 0])
    sweep = a1 - a0
    full = np.isclose(s, e).all(axis=1)  # start == end: a full circle
    sweep = np.where(cw, np.where(sweep >= 0, sweep - 2 * np.pi, sweep), np.where(sweep <= 0, sweep + 2 * np.pi, sweep))
    sweep = np.where(full, np.where(cw, -2 * np.pi, 2 * np.pi), sweep)
    with np.errstate(divide="ignore", invalid="ignore"):
        step_sag = 2 * np.arccos(np.clip(1 - ARC_MAX_SAGITTA_MM / np.maximum(rho, 1e-9), -1, 1))
        n_seg = np.ceil(np.maximum(np.abs(sweep) * rho / ARC_MAX_SEGMENT_MM, np.abs(sweep) / np.maximum(step_sag, 1e-6)))
    n_seg = np.clip(np.nan_to_num(n_seg, nan=1), 1, 100000).astype(np.int64)
    reps = np.ones(len(start), np.int64)
    reps[ai] = n_seg
    out_idx = np.repeat(np.arange(len(start)), reps)  # (M,) original move of each output move
    # position of each output move within its arc: 0..n-1
    offsets = np.cumsum(reps) - reps
    k = np.arange(len(out_idx)) - np.repeat(offsets, reps)
    new_start = start[out_idx].copy()
    new_end = end[out_idx].copy()
    new_ext = extruded[out_idx].copy()
    new_lines = lines[out_idx]
    is_arc_out = arc[out_idx]
    if is_arc_out.any():
        arc_of = np.full(len(start), -1)
        arc_of[ai] = np.arange(len(ai))
        q = arc_of[out_idx[is_arc_out]]
        kk = k[is_arc_out].astype(np.float64)
        nn = n_seg[q].astype(np.float64)
        t0, t1 = kk / nn, (kk + 1) / nn
        ang0 = a0[q] + sweep[q] * t0
        ang1 = a0[q] + sweep[q] * t1
        c = centre[q]
        z0, z1 = start[out_idx[is_arc_out], 2], end[out_idx[is_arc_out], 2]
        ps = np.stack([c[:, 0] + rho[q] * np.cos(ang0), c[:, 1] + rho[q] * np.sin(ang0), z0 + (z1 - z0) * t0], axis=1)
        pe = np.stack([c[:, 0] + rho[q] * np.cos(ang1), c[:, 1] + rho[q] * np.sin(ang1), z0 + (z1 - z0) * t1], axis=1)
        last = kk == nn - 1
        pe[last] = end[out_idx[is_arc_out]][last]  # land exactly on the commanded end point
        first = kk == 0
        ps[first] = start[out_idx[is_arc_out]][first]
        new_start[is_arc_out] = ps
        new_end[is_arc_out] = pe
        new_ext[is_arc_out] = new_ext[is_arc_out] / nn
    return new_start, new_end, new_ext, new_lines, len(ai)


# ---------------------------------------------------------------------------------------------
# Public helpers


def iter_blocks(path: str | os.PathLike, *, chunk_bytes: int = CHUNK_BYTES, fast: bool = True) -> Iterator[MoveBlock]:
    """Stream `path` as MoveBlocks (see GcodeParser; use the class to also get commands and summary)."""
    yield from GcodeParser(path, chunk_bytes=chunk_bytes, fast=fast).blocks()


def iter_moves(path: str | os.PathLike, *, chunk_bytes: int = CHUNK_BYTES) -> Iterator[Move]:
    """Stream every move of `path` as a `Move` (arcs as chords), in file order.

    Convenient and constant-memory, but one Python object per move: the analysis uses the
    array blocks of `GcodeParser.blocks()` instead.
    """
    parser = GcodeParser(path, chunk_bytes=chunk_bytes)
    for block in parser.blocks():
        names = parser.features
        for i in range(len(block)):
            yield Move(
                line=int(block.line[i]),
                start=tuple(block.start[i].tolist()),
                end=tuple(block.end[i].tolist()),
                extruded_mm=float(block.extruded_mm[i]),
                feature=names[int(block.feature[i])],
                layer=int(block.layer[i]),
            )


# ---------------------------------------------------------------------------------------------
# Slicer settings

HEAD_BYTES = 96 << 10  # header comments (Cura's settings, PrusaSlicer's width summary) live here
TAIL_BYTES = 512 << 10  # PrusaSlicer's config block (30-80 kB) and Cura's ;SETTING_3 lines live here
_PRUSA_KV = re.compile(rb"^;[ \t]*([a-z_][a-z0-9_]*)[ \t]*=[ \t]*([^\r\n]*?)[ \t]*\r?$", re.M)
_CURA_KV = re.compile(rb"^;[ \t]*(FLAVOR|Layer height|TARGET_MACHINE\.NAME|Generated with|MINX|MINY|MINZ|MAXX|MAXY|MAXZ|Filament used|TIME|LAYER_COUNT)[ \t]*:[ \t]*([^\r\n]*?)[ \t]*\r?$", re.M)
_PRUSA_WIDTH = re.compile(rb"^;[ \t]*(external perimeters|perimeters|infill|solid infill|top infill|support material|first layer) extrusion width\s*=\s*([\d.]+)\s*mm", re.M)


def _first_number(text: str) -> float | None:
    m = re.match(r"\s*([-+]?\d*\.?\d+)", text)
    return float(m.group(1)) if m else None


def _numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(r"[-+]?\d*\.?\d+", text)]


def read_settings(path: str | os.PathLike) -> "GcodeSettings":
    """The slicer settings a G-code states about itself, from its head and tail only.

    PrusaSlicer (and its forks) write `; key = value` lines in a config block at the end and
    a summary of the computed extrusion widths near the top; Cura writes `;FLAVOR:`,
    `;Layer height:` and `;TARGET_MACHINE.NAME:` in its header. Only the first 96 kB and the
    last 512 kB are read, so this is O(1) in the file size. A .bgcode file's printer and
    slicer metadata blocks are read instead.

    Returns
    -------
    GcodeSettings
        The values the file states (None where it does not), with `raw` (every key/value
        found, as strings) and `sources` (the header line of each value).

    Raises
    ------
    GcodeError
        The file cannot be read.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
            if magic == b"GCDE":
                from gatekeeper.gcode.bgcode import read_gcode_head, read_metadata

                # PrusaSlicer moves its config block into the slicer metadata block; the
                # extrusion width summary stays in the G-code's first lines
                tail = read_metadata(path)
                head = read_gcode_head(path, HEAD_BYTES) + b"\n" + tail
            else:
                fh.seek(0)
                head = fh.read(HEAD_BYTES)
                size = fh.seek(0, os.SEEK_END)
                fh.seek(max(0, size - TAIL_BYTES))
                tail = fh.read(TAIL_BYTES)
    except OSError as exc:
        raise GcodeError(f"cannot read: {exc.strerror or exc}", path) from None
    raw: dict[str, str] = {}
    origin: dict[str, str] = {}
    for blob in (head, tail):
        for m in _PRUSA_KV.finditer(blob):
            key = m.group(1).decode("ascii")
            value = m.group(2).decode("utf-8", "replace")
            raw[key] = value
            origin[key] = f"; {key} = {value}"
        for m in _CURA_KV.finditer(blob):
            key = m.group(1).decode("ascii")
            value = m.group(2).decode("utf-8", "replace")
            raw[key] = value
            origin[key] = f";{key}:{value}"
    widths = {m.group(1).decode(): float(m.group(2)) for m in _PRUSA_WIDTH.finditer(head + b"\n" + tail)}
    out: dict = {"raw": raw}
    src: dict[str, str] = {}

    def put(name: str, value, key: str) -> None:
        if value is None:
            return
        out[name] = value
        src[name] = origin.get(key, key)

    text = (head[:400]).decode("utf-8", "replace")
    if "PrusaSlicer" in text or "prusaslicer_config" in raw or "printer_model" in raw:
        out["slicer"] = "prusaslicer"
    elif "SuperSlicer" in text:
        out["slicer"] = "superslicer"
    elif "FLAVOR" in raw or "Cura" in raw.get("Generated with", ""):
        out["slicer"] = "cura"
    nozzle = _numbers(raw.get("nozzle_diameter", ""))
    put("nozzle_diameter_mm", nozzle[0] if nozzle else None, "nozzle_diameter")
    filament = _numbers(raw.get("filament_diameter", ""))
    put("filament_diameter_mm", filament[0] if filament and filament[0] > 0 else None, "filament_diameter")
    lh = _first_number(raw.get("layer_height", ""))
    if lh is not None and lh > 0:
        put("layer_height_mm", lh, "layer_height")
    elif "Layer height" in raw:
        put("layer_height_mm", _first_number(raw["Layer height"]), "Layer height")
    flh = raw.get("first_layer_height", "")
    if flh.endswith("%") and "layer_height_mm" in out:
        put("first_layer_height_mm", out["layer_height_mm"] * float(flh[:-1]) / 100, "first_layer_height")
    elif _first_number(flh):
        put("first_layer_height_mm", _first_number(flh), "first_layer_height")
    # extrusion width: the computed perimeter width from the header summary, else a plain mm
    # value of the config (0 = auto and "%" of the nozzle are resolved against the nozzle)
    width = widths.get("perimeters") or widths.get("external perimeters")
    if width:
        out["extrusion_width_mm"] = width
        src["extrusion_width_mm"] = f"; perimeters extrusion width = {width}mm"
    else:
        for key in ("perimeter_extrusion_width", "extrusion_width", "external_perimeter_extrusion_width"):
            w = _width_value(raw.get(key, ""), out.get("nozzle_diameter_mm"))
            if w:
                put("extrusion_width_mm", w, key)
                break
    if widths.get("external perimeters"):
        out["external_perimeter_width_mm"] = widths["external perimeters"]
    model = raw.get("printer_model", "").strip().strip('"')
    if model:
        put("printer_model", model, "printer_model")
    if "FLAVOR" in raw:
        put("flavor", raw["FLAVOR"], "FLAVOR")
    elif raw.get("gcode_flavor"):
        put("flavor", raw["gcode_flavor"], "gcode_flavor")
    if raw.get("TARGET_MACHINE.NAME"):
        put("machine_name", raw["TARGET_MACHINE.NAME"], "TARGET_MACHINE.NAME")
    elif raw.get("printer_settings_id"):
        put("machine_name", raw["printer_settings_id"].strip('"'), "printer_settings_id")
    for key, name in (
        ("bed_temperature", "bed_temperature_c"),
        ("first_layer_bed_temperature", "first_layer_bed_temperature_c"),
        ("temperature", "temperature_c"),
        ("first_layer_temperature", "first_layer_temperature_c"),
    ):
        vals = _numbers(raw.get(key, ""))
        if vals:
            put(name, max(vals), key)
    if raw.get("bed_shape"):
        pts = [_numbers(p) for p in raw["bed_shape"].split(",")]
        pts = [p[:2] for p in pts if len(p) >= 2]
        if pts:
            put("bed_shape", pts, "bed_shape")
    if _first_number(raw.get("max_print_height", "")):
        put("max_print_height_mm", _first_number(raw["max_print_height"]), "max_print_height")
    if raw.get("support_material") in ("0", "1"):
        out["support_material"] = raw["support_material"] == "1"
    from gatekeeper.gcode.settings import GcodeSettings

    return GcodeSettings(sources=src, **out)


def _width_value(text: str, nozzle: float | None) -> float | None:
    text = text.strip()
    if not text:
        return None
    if text.endswith("%"):
        try:
            pct = float(text[:-1])
        except ValueError:
            return None
        return nozzle * pct / 100 if nozzle and pct > 0 else None
    try:
        value = float(text)
    except ValueError:
        return None
    return value if value > 0 else None
