"""The objects of a plate, as the G-code labels them, and each object's G-code alone.

Three labellings are read (docs/plates.md shows each as the slicers write it):

- PrusaSlicer's comments (``--gcode-label-objects``; the PrusaResearch print presets set it):
  ``; printing object NAME id:N copy M`` ... ``; stop printing object NAME id:N copy M``;
- M486 object labels (PrusaSlicer 2.6+ "firmware" labels, RepRapFirmware, Cura post-processing
  scripts): ``M486 S<n>`` starts object n, ``M486 S-1`` a non-object; ``M486 A<name>`` names it;
- Cura's ``;MESH:NAME`` (``;MESH:NONMESH`` is travel, skirt and the like): a block runs to the
  next ``;MESH:`` or ``;LAYER:``.

An object's G-code alone is the plate as a firmware prints it with every other object
cancelled (Marlin's CANCEL_OBJECTS): their moves are not made, and in absolute-E mode the E
they reached is kept (``G92 E``), so the next object extrudes as sliced; every other line,
comments included, stays. The stream's M486 plan puts the labels a firmware needs into a plate
labelled by comments only, and cancels the skipped objects.
May import: gcode.words, errors, the standard library.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Iterable

from gatekeeper.errors import GcodeError
from gatekeeper.gcode.words import read_word

__all__ = ["PlateObject", "PlateLabels", "read_labels", "write_object_gcode", "m486_plan", "find_objects"]

_PRUSA_START = re.compile(rb"^;\s*printing object\s+(.*?)\s*$")
_PRUSA_STOP = re.compile(rb"^;\s*stop printing object\b")
_PRUSA_NAME = re.compile(r"^(.*?)(?:\s+id:(\d+))?(?:\s+copy\s+(\d+))?$")
_MESH = b";MESH:"
_LAYER = b";LAYER:"
_M486_WORD = re.compile(r"([A-Za-z])\s*(\"[^\"]*\"|\S*)")
_E_WORD = re.compile(r"[Ee]\s*([-+]?(?:\d+\.?\d*|\.\d+))")
_MOVES = frozenset({"G0", "G1", "G2", "G3", "G5"})
NONMESH = "NONMESH"


@dataclass
class PlateObject:
    """One labelled object of a plate.

    Attributes
    ----------
    index : int
        Its number: the file's own ``M486 S`` number, else the order of first appearance (0, 1...).
    name : str
        What a person calls it: the slicer's name (``box.stl``), with `` copy M`` when the plate
        holds several copies, ``object N`` when the file names none.
    label : str
        The labelling it was read from: "prusaslicer", "m486" or "cura".
    first_line, lines : int
        The file line (1-based) of its first block, and how many file lines its blocks hold.
    """

    index: int
    name: str
    label: str
    first_line: int
    lines: int = 0


@dataclass
class PlateLabels:
    """What a G-code file says about its objects (`read_labels`).

    `blocks` are (start line, end line, object index): the object's lines are start..end-1
    (1-based file lines; the start is the label line, the end the line that ended it).
    `m486` is True when the file itself labels objects with ``M486 S``; `resets` the file lines
    of its ``M486 T`` (a reset of the firmware's cancelled set).
    """

    objects: list[PlateObject] = field(default_factory=list)
    blocks: list[tuple[int, int, int]] = field(default_factory=list)
    m486: bool = False
    resets: list[int] = field(default_factory=list)
    total_lines: int = 0

    @property
    def labelled(self) -> bool:
        """True when the plate has more than one object to judge apart."""
        return len(self.objects) > 1


def _prusa_name(text: str) -> tuple[str, str]:
    """('box.stl', 'box.stl id:1 copy 0') -> base name and the key a copy is told apart by."""
    m = _PRUSA_NAME.match(text)
    base = (m.group(1) if m else text) or text
    return base, text


def _m486_values(args: str) -> dict[str, str]:
    """M486's letter values; A takes the rest of the line (a name may hold spaces and letters)."""
    values: dict[str, str] = {}
    rest = args.strip()
    while rest:
        if rest[0] in "Aa" or rest[0] in "Nn" and not rest[1:2].lstrip("-").isdigit():
            values["A"] = rest[1:].strip().strip('"')
            break
        m = _M486_WORD.match(rest)
        if m is None:
            break
        values.setdefault(m.group(1).upper(), m.group(2).strip('"'))
        rest = rest[m.end():].lstrip()
    return values


class _Scan:
    """The state of `read_labels` over one file."""

    def __init__(self) -> None:
        self.labels = PlateLabels()
        self.keys: dict[tuple[str, str], int] = {}  # (labelling, key) -> object index
        self.bases: dict[int, str] = {}
        self.open: tuple[int, int] | None = None  # (start line, object index) of the block being read

    def object(self, label: str, key: str, base: str, line: int, index: int | None = None) -> int:
        found = self.keys.get((label, key))
        if found is None:
            found = index if index is not None else len(self.labels.objects)
            self.keys[(label, key)] = found
            self.bases[found] = base
            self.labels.objects.append(PlateObject(found, base, label, line))
        return found

    def start(self, index: int, line: int) -> None:
        self.end(line)
        self.open = (line, index)

    def end(self, line: int) -> None:
        if self.open is not None:
            start, index = self.open
            self.labels.blocks.append((start, line, index))
            self.open = None


def read_labels(path: "str | Path | IO[bytes]") -> PlateLabels:
    """The objects a G-code file labels, and where their blocks are.

    Parameters
    ----------
    path : str, Path or binary file
        A text G-code file (a binary .bgcode has no labels read here: it gives none).

    Returns
    -------
    PlateLabels
        Empty objects when the file labels none. M486 labels win over comments when a file has
        both (the firmware reads those); a name comes from ``M486 A``, else the comments.

    Raises
    ------
    GcodeError
        The file cannot be read.
    """
    shown = str(getattr(path, "name", path))
    try:
        if hasattr(path, "read"):  # a binary file open on it (the daemon's private copy)
            return _read_labels(path)
        with open(path, "rb") as fh:
            return _read_labels(fh)
    except OSError as exc:
        raise GcodeError(f"cannot read: {exc.strerror or exc}", shown) from None


_MARKERS = (b"printing object", _MESH, b"M486", b"m486")
_CHUNK = 1 << 20


def _has_markers(fh: IO[bytes]) -> bool:
    """Does the file hold any label at all? A chunked search: a plate without labels costs one read."""
    fh.seek(0)
    if fh.read(4) == b"GCDE":  # binary G-code: its labels are inside compressed blocks
        return False
    fh.seek(0)
    tail = b""
    while chunk := fh.read(_CHUNK):
        window = tail + chunk
        if any(m in window for m in _MARKERS):
            return True
        tail = window[-16:]
    return False


def _read_labels(fh: IO[bytes]) -> PlateLabels:
    if not _has_markers(fh):
        return PlateLabels()
    fh.seek(0)
    m486, comments = _Scan(), _Scan()
    number = 0
    for number, raw in enumerate(fh, start=1):
        line = raw.strip()
        if line.startswith(b";"):
            _comment_line(comments, line, number)
        elif b"M486" in line[:12].upper():
            _m486_line(m486, line, number)
    for scan in (m486, comments):
        scan.end(number + 1)
        scan.labels.total_lines = number
        for start, end, index in scan.labels.blocks:
            next(o for o in scan.labels.objects if o.index == index).lines += end - start
    scan = m486 if m486.labels.objects else comments
    if scan is m486:  # M486 blocks, named by the comments inside them when M486 A gives none
        _name_from(m486, comments)
    _finish_names(scan)
    return scan.labels


def _comment_line(scan: _Scan, line: bytes, number: int) -> None:
    m = _PRUSA_START.match(line)
    if m is not None:
        key = m.group(1).decode("utf-8", "replace")
        base, key = _prusa_name(key)
        scan.start(scan.object("prusaslicer", key, base, number), number)
    elif _PRUSA_STOP.match(line):
        scan.end(number)
    elif line.startswith(_MESH):
        name = line[len(_MESH):].decode("utf-8", "replace").strip()
        if name == NONMESH:
            scan.end(number)
        else:
            base = name.replace("\\", "/").rsplit("/", 1)[-1] or name  # CuraEngine's CLI writes the path it was given
            scan.start(scan.object("cura", name, base, number), number)
    elif line.startswith(_LAYER):
        scan.end(number)


def _m486_line(scan: _Scan, line: bytes, number: int) -> None:
    text = line.decode("ascii", "replace").split(";", 1)[0].strip()
    word = read_word(text)
    if word is None or word.code != "M486":
        return
    values = _m486_values(word.args)
    if "T" in values:
        scan.labels.resets.append(number)
    if "S" in values:
        try:
            n = int(float(values["S"]))
        except ValueError:
            return
        scan.labels.m486 = True
        if n < 0:
            scan.end(number)
        else:
            scan.start(scan.object("m486", str(n), f"object {n}", number, index=n), number)
    if "A" in values and scan.open is not None and values["A"]:
        index = scan.open[1]
        scan.bases[index] = values["A"]


def _name_from(scan: _Scan, names: _Scan) -> None:
    """Objects M486 does not name take the name of the comment label their first block holds."""
    for obj in scan.labels.objects:
        if scan.bases[obj.index] != f"object {obj.index}":
            continue
        block = next(b for b in scan.labels.blocks if b[2] == obj.index)
        inner = [o for o in names.labels.objects if block[0] <= o.first_line < block[1]]
        if inner:
            scan.bases[obj.index] = names.bases[inner[0].index]


def _finish_names(scan: _Scan) -> None:
    """Each object's name: its base name, with its copy when the plate holds several copies of it."""
    bases = list(scan.bases.values())
    for obj in scan.labels.objects:
        base = scan.bases[obj.index]
        obj.name = base
        if bases.count(base) > 1:
            key = next(k for (lab, k), i in scan.keys.items() if i == obj.index)
            m = _PRUSA_NAME.match(key)
            copy = m.group(3) if m and m.group(3) is not None else str(obj.index)
            obj.name = f"{base} copy {copy}" if f"{base} copy {copy}" not in [o.name for o in scan.labels.objects] \
                else f"{base} #{obj.index}"
    scan.labels.objects.sort(key=lambda o: o.index)


def find_objects(labels: PlateLabels, names: Iterable[str]) -> list[PlateObject]:
    """The objects `names` call (by name, or by index as "3"); GcodeError names one not on the plate."""
    found = []
    for name in names:
        wanted = str(name).strip()
        match = [o for o in labels.objects if o.name == wanted] or \
            [o for o in labels.objects if wanted.isdigit() and o.index == int(wanted)]
        if not match:
            on_plate = ", ".join(repr(o.name) for o in labels.objects) or "none"
            raise GcodeError(f"no object {wanted!r} on this plate (its objects: {on_plate})")
        found.extend(m for m in match if m not in found)
    return found


def _owner(labels: PlateLabels) -> list[int]:
    """For each file line (index = line number), the object whose block holds it, or -1."""
    owner = [-1] * (labels.total_lines + 2)
    for start, end, index in labels.blocks:
        owner[start:end] = [index] * (end - start)
    return owner


def write_object_gcode(path: str | Path, labels: PlateLabels, keep: set[int], out: IO[bytes]) -> None:
    """Write to `out` the plate of `path` as printed with every object not in `keep` cancelled.

    Lines outside any object, and every non-move line, stay as they are; a cancelled object's
    G0/G1/G2/G3 moves go (the firmware does not make them) and, when absolute E was in force,
    its last E is set with ``G92 E`` where its block ends, as Marlin keeps it. O(file).
    """
    owner = _owner(labels)
    absolute_e, e, dropped_e = True, 0.0, False
    with open(path, "rb") as fh:
        for number, raw in enumerate(fh, start=1):
            mine = owner[number] if number < len(owner) else -1
            skip = mine >= 0 and mine not in keep
            if dropped_e and not skip:
                out.write(f"G92 E{e:.5f} ; gatekeeper: the E a cancelled object reached\n".encode())
                dropped_e = False
            command = raw.split(b";", 1)[0].strip()
            if command:
                word = read_word(command.decode("ascii", "replace"))
                code = word.code if word is not None else ""
                if code in ("M82", "G90"):
                    absolute_e = True
                elif code in ("M83", "G91"):
                    absolute_e = False
                if code in _MOVES or code == "G92":
                    found = _E_WORD.search(word.args)
                    if found is not None and (absolute_e or code == "G92"):
                        e = float(found.group(1))
                        if skip and code != "G92":
                            dropped_e = True
                if skip and code in _MOVES:
                    continue
            out.write(raw)


def m486_plan(labels: PlateLabels, skip: Iterable[int]) -> dict[int, list[str]]:
    """The commands to send after file line N (0: before the first) so the firmware skips `skip`.

    A plate the file labels with M486 gets ``M486 P<n>`` for each skipped object before its
    first block and again after each ``M486 T`` (which clears the cancelled set). A plate
    labelled by comments gets the labels too: ``M486 T<count>`` and the cancels first, then
    ``M486 S<n>`` where each block starts and ``M486 S-1`` where it ends.
    """
    cancels = [f"M486 P{n}" for n in sorted(set(skip))]
    plan: dict[int, list[str]] = {}
    if not cancels:
        return plan
    if labels.m486:
        first = min(start for start, _, _ in labels.blocks)
        if not any(r < first for r in labels.resets):
            plan[0] = list(cancels)
        for reset in labels.resets:
            plan.setdefault(reset, []).extend(cancels)
        return plan
    plan[0] = [f"M486 T{len(labels.objects)}", *cancels]
    for start, end, index in labels.blocks:
        plan.setdefault(start, []).append(f"M486 S{index}")
        if end <= labels.total_lines:  # a block the file ends in needs no end
            plan.setdefault(end, []).insert(0, "M486 S-1")
    return plan
