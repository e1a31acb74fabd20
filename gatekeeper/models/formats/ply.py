"""PLY, ASCII and binary (little or big endian), with faces or vertices only (a point cloud).

The fast path matters: the Stanford dragon is a 34 MB ASCII PLY. Each element is parsed as
one block by numpy's C text parser (ASCII) or viewed in place with a structured dtype
(binary); Python touches rows only in the rare layouts the block parse cannot express
(several list properties in one element, mixed polygon sizes in a binary file).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from gatekeeper.errors import ModelError
from gatekeeper.models.formats.common import RawMesh, parse_table, split_numbers, tokens_per_line, triangulate_polygons

__all__ = ["parse_ply", "VertexRows"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass
class _Property:
    name: str
    dtype: str  # numpy type code without byte order ("f4")
    count_dtype: str | None = None  # set for a list property


@dataclass
class _Element:
    name: str
    count: int
    properties: list[_Property]

    @property
    def scalar_only(self) -> bool:
        return all(p.count_dtype is None for p in self.properties)


def parse_ply(data: bytes, *, points_only: bool = False) -> RawMesh:
    """Parse a PLY file's bytes into vertices and (fan-triangulated) faces.

    Parameters
    ----------
    data : bytes
        The whole (decompressed) file.
    points_only : bool
        Skip the face element (the caller wants the vertices alone).

    Returns
    -------
    RawMesh
        faces is None when the file has no face element or it is empty (a point cloud).

    Raises
    ------
    ModelError
        No "ply" magic, no end_header, unknown format or type, counts the body cannot hold
        (a lying header), non-numeric tokens, missing x/y/z.

    Notes
    -----
    O(file size). ASCII rows are one per line, as the format specifies; blank lines are
    skipped.
    """
    if not data.startswith(b"ply"):
        raise ModelError("not a PLY file: it does not start with 'ply'")
    end = data.find(b"end_header")
    if end < 0 or end > 1 << 20:
        raise ModelError("PLY header has no end_header line")
    body_start = data.find(b"\n", end)
    if body_start < 0:
        body_start = len(data)  # header only: every count must then be 0
    else:
        body_start += 1
    fmt, elements = _parse_header(data[:end])
    if fmt == "ascii":
        tables = _ascii_body(data[body_start:], elements, points_only)
    else:
        tables = _binary_body(data, body_start, elements, "<" if fmt == "binary_little_endian" else ">", points_only)
    return _assemble(fmt, elements, tables, points_only)


def _parse_header(header: bytes) -> tuple[str, list[_Element]]:
    fmt = None
    elements: list[_Element] = []
    try:
        lines = header.decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise ModelError("PLY header is not ASCII text") from None
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
                if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                    raise ModelError(f"PLY header line {number}: unknown format '{fmt}'")
            elif words[0] == "element":
                count = int(words[2])
                if count < 0:
                    raise ValueError
                elements.append(_Element(words[1], count, []))
            elif words[0] == "property":
                if not elements:
                    raise ModelError(f"PLY header line {number}: property before any element")
                if words[1] == "list":
                    elements[-1].properties.append(_Property(words[4], _TYPES[words[3]], _TYPES[words[2]]))
                else:
                    elements[-1].properties.append(_Property(words[2], _TYPES[words[1]]))
            else:
                raise ModelError(f"PLY header line {number}: unknown keyword '{words[0]}'")
        except (IndexError, KeyError, ValueError):
            raise ModelError(f"PLY header line {number} is malformed: {line.strip()[:60]!r}") from None
    if fmt is None:
        raise ModelError("PLY header has no format line")
    vertex = next((e for e in elements if e.name == "vertex"), None)
    if vertex is None:
        raise ModelError("PLY file has no vertex element")
    names = {p.name for p in vertex.properties}
    if not {"x", "y", "z"} <= names:
        raise ModelError(f"PLY vertex element lacks x, y or z (has {', '.join(sorted(names)) or 'nothing'})")
    return fmt, elements


def _wanted(element: _Element, points_only: bool) -> bool:
    return element.name == "vertex" or (element.name == "face" and not points_only)


# ---------------------------------------------------------------------------- ASCII


class VertexRows:
    """Told the inflated chunks of a file in turn: True once they hold every ASCII row up to
    the vertex element's last, all that ``parse_ply(..., points_only=True)`` reads.

    So a points-only load stops inflating there. False throughout for a binary PLY, a header
    that is not ASCII PLY, or a vertex element that comes after the faces. O(bytes) in all.
    """

    def __init__(self) -> None:
        self._head: list[bytes] = []  # the chunks until the header has ended
        self._needed: int | None = None  # rows up to the vertex element's last; -1: never stop
        self._rows = 0  # non-empty lines after the header so far
        self._last = 10  # the byte before the next chunk (LF: a line starts there)

    def __call__(self, chunk: bytes) -> bool:
        if self._needed is None:
            self._head.append(chunk)
            head = b"".join(self._head)
            end = head.find(b"end_header")
            body = head.find(b"\n", end) + 1 if end >= 0 else 0
            if body == 0:
                not_ply = not head.startswith(b"ply") and not b"ply".startswith(head)  # (a first chunk may be 1 byte)
                self._needed = -1 if len(head) > 1 << 20 or not_ply else None
                return False
            self._needed = _rows_to_vertices(head[:end])
            self._head = []
            chunk = head[body:]
        if self._needed < 0:
            return False
        self._rows += _full_lines(chunk, self._last)
        self._last = chunk[-1] if chunk else self._last
        return self._rows >= self._needed


def _full_lines(chunk: bytes, before: int) -> int:
    """Newlines in `chunk` that end a non-empty line (as `_rows_end` counts rows); `before`: the byte before it."""
    u = np.frombuffer(chunk, dtype=np.uint8)
    newline = u == 10
    empty = int(np.count_nonzero(newline[1:] & newline[:-1])) + int(bool(len(u)) and newline[0] and before == 10)
    return int(np.count_nonzero(newline)) - empty


def _rows_to_vertices(header: bytes) -> int:
    """ASCII rows up to the vertex element's last, -1 when not an ASCII PLY header with vertices first."""
    try:
        fmt, elements = _parse_header(header)
    except ModelError:
        return -1
    at = next(i for i, e in enumerate(elements) if e.name == "vertex")
    if fmt != "ascii" or any(e.name == "face" for e in elements[:at]):
        return -1
    return sum(e.count for e in elements[:at + 1])


_SCAN_BYTES = 1 << 22  # newline scans go 4 MiB at a time: no array of every line in the file


def _ascii_body(body: bytes, elements: list[_Element], points_only: bool) -> dict[str, object]:
    if b"\r" in body:
        body = body.replace(b"\r\n", b"\n").replace(b"\r", b"\n")  # CRLF and CR-only files
    tables: dict[str, object] = {}
    pos = 0  # byte offset of the next element's first row
    last_needed = max(i for i, e in enumerate(elements) if _wanted(e, points_only) or e.name == "vertex")
    last = max(i for i, e in enumerate(elements) if e.count)
    for index, element in enumerate(elements):
        if element.count == 0:
            continue
        if index > last_needed:
            return tables  # elements after the faces (edges, materials) are not needed
        if index == last:
            # The last element runs to the end of the file: no need to find its rows' ends;
            # the parsed row count is checked against the header instead.
            block, pos = body[pos:], len(body)
        else:
            end = _rows_end(body, pos, element.count, element.name)
            block, pos = body[pos:end], end
        if _wanted(element, points_only):
            tables[element.name] = _ascii_element(block, element)
    if body[pos:].strip():
        raise ModelError("PLY header promises fewer rows than the file holds: data follows the last element")
    return tables


def _rows_end(body: bytes, pos: int, count: int, name: str) -> int:
    """Byte offset just past the `count`-th non-empty line from `pos` (blank lines are skipped).

    Raises ModelError (truncated) when the file ends first. O(bytes scanned), in chunks.
    """
    u = np.frombuffer(body, dtype=np.uint8)
    found = 0
    line_start = pos
    scan = pos
    while scan < len(u):
        newlines = np.flatnonzero(u[scan:scan + _SCAN_BYTES] == 10) + scan  # (k,) absolute
        if len(newlines):
            starts = np.concatenate([[line_start], newlines[:-1] + 1])
            full = newlines[newlines > starts]  # ends of non-empty lines
            if found + len(full) >= count:
                return int(full[count - found - 1]) + 1
            found += len(full)
            line_start = int(newlines[-1]) + 1
        scan += _SCAN_BYTES
    if u[line_start:].tobytes().strip():  # a last row without a newline
        found += 1
        if found == count:
            return len(u)
    raise ModelError(f"truncated PLY: header says {count} {name} rows, the file holds {found}")


def _ascii_element(block: bytes, element: _Element):
    what = f"PLY {element.name} rows"
    if element.scalar_only:
        table = parse_table(block, np.float64, what)
        _check_row_count(len(table), element)
        if table.shape != (element.count, len(element.properties)):
            raise ModelError(f"{what}: expected {len(element.properties)} numbers per row, found {table.shape[1]}")
        return table
    lists = [p for p in element.properties if p.count_dtype is not None]
    integer = all(p.dtype[0] in "iu" for p in element.properties)
    if len(lists) == 1:
        try:  # fast path: every polygon has the same size, so rows have one width
            table = parse_table(block, np.int32 if integer else np.float64, what)  # int32 parses faster
        except ModelError:
            table = None
        if table is not None and table.shape[0] == element.count:
            return _fixed_rows(table, element)
    # Mixed polygon sizes: one flat token array plus the token count of every line.
    counts = tokens_per_line(block)
    counts = counts[counts > 0]
    try:
        flat = split_numbers(block)
    except ValueError:
        raise ModelError(f"{what}: a token is not a number") from None
    return _variable_rows(flat, counts, element)


def _check_row_count(rows: int, element: _Element) -> None:
    if rows < element.count:
        raise ModelError(f"truncated PLY: header says {element.count} {element.name} rows, the file holds {rows}")
    if rows > element.count:
        raise ModelError(f"PLY header promises fewer rows than the file holds: {element.count} {element.name} "
                         f"rows declared, {rows} found")


def _fixed_rows(table: np.ndarray, element: _Element):
    """Rows of equal width: returns {property name: column(s)} with lists as (n, k)."""
    columns: dict[str, np.ndarray] = {}
    col = 0
    for prop in element.properties:
        if prop.count_dtype is None:
            columns[prop.name] = table[:, col]
            col += 1
        else:
            k = int(table[0, col]) if len(table) else 0
            if np.any(table[:, col] != k) or col + 1 + k > table.shape[1]:
                raise ModelError(f"PLY {element.name} rows: list counts do not match the row lengths")
            columns[prop.name] = (np.full(len(table), k), table[:, col + 1:col + 1 + k].reshape(-1))
            col += 1 + k
    if col != table.shape[1]:
        raise ModelError(f"PLY {element.name} rows have {table.shape[1]} numbers, the header describes {col}")
    return columns


def _variable_rows(flat: np.ndarray, tokens: np.ndarray, element: _Element):
    """Rows of different widths (one list property), vectorised over the per-line token counts."""
    _check_row_count(len(tokens), element)
    props = element.properties
    at = next(i for i, p in enumerate(props) if p.count_dtype is not None)
    if sum(p.count_dtype is not None for p in props) != 1:
        return _walk_rows(flat, element)
    row_start = np.cumsum(tokens) - tokens  # (n,) offset of each row in flat
    n_list = flat[row_start + at]
    if np.any(n_list != np.round(n_list)) or np.any(tokens != len(props) + n_list):
        raise ModelError(f"PLY {element.name} rows: a list count does not match its row length")
    n_list = n_list.astype(np.int64)
    columns: dict[str, np.ndarray] = {}
    for i, prop in enumerate(props[:at]):
        columns[prop.name] = flat[row_start + i]
    list_start = row_start + at + 1
    take = np.repeat(list_start - (np.cumsum(n_list) - n_list), n_list) + np.arange(int(n_list.sum()))
    columns[props[at].name] = (n_list, flat[take])
    for i, prop in enumerate(props[at + 1:]):
        columns[prop.name] = flat[list_start + n_list + i]
    return columns


def _walk_rows(flat: np.ndarray, element: _Element):
    """Several list properties in one element: walk the tokens row by row (rare; Python)."""
    values: dict[str, list] = {p.name: [] for p in element.properties}
    counts: dict[str, list] = {p.name: [] for p in element.properties if p.count_dtype is not None}
    pos = 0
    try:
        for _ in range(element.count):
            for prop in element.properties:
                if prop.count_dtype is None:
                    values[prop.name].append(flat[pos])
                    pos += 1
                else:
                    k = int(flat[pos])
                    counts[prop.name].append(k)
                    values[prop.name].extend(flat[pos + 1:pos + 1 + k])
                    pos += 1 + k
    except IndexError:
        raise ModelError(f"truncated PLY {element.name} rows") from None
    return {name: (np.array(counts[name]), np.array(v)) if name in counts else np.array(v)
            for name, v in values.items()}


# ---------------------------------------------------------------------------- binary


def _binary_body(data: bytes, offset: int, elements: list[_Element], order: str, points_only: bool):
    tables: dict[str, object] = {}
    last_needed = max(i for i, e in enumerate(elements) if _wanted(e, points_only))
    for index, element in enumerate(elements):
        if index > last_needed:
            return tables  # later elements are not needed; their bytes are not checked
        if element.scalar_only:
            dtype = np.dtype([(p.name, order + p.dtype) for p in element.properties])
            need = element.count * dtype.itemsize
            if offset + need > len(data):
                raise ModelError(
                    f"truncated PLY: header says {element.count} {element.name} rows ({need} bytes), "
                    f"the file holds {max(len(data) - offset, 0)} bytes for them")
            rows = np.frombuffer(data, dtype, count=element.count, offset=offset)
            offset += need
            if _wanted(element, points_only):
                tables[element.name] = {p.name: rows[p.name] for p in element.properties}
        else:
            columns, offset = _binary_lists(data, offset, element, order)
            if _wanted(element, points_only):
                tables[element.name] = columns
    trailing = data[offset:]
    if trailing.strip(b" \t\r\n\x00"):
        raise ModelError(f"PLY header promises fewer rows than the file holds: {len(trailing)} bytes follow the last element")
    return tables


def _binary_lists(data: bytes, offset: int, element: _Element, order: str):
    """An element with list properties: one structured view when every list has one length."""
    if element.count == 0:
        return {}, offset
    lists = [p for p in element.properties if p.count_dtype is not None]
    if len(lists) == 1:
        prop = lists[0]
        before = sum(np.dtype(p.dtype).itemsize for p in element.properties[:element.properties.index(prop)])
        if offset + before + np.dtype(prop.count_dtype).itemsize > len(data):
            raise ModelError(f"truncated PLY: no room for the first {element.name} row")
        k = int(np.frombuffer(data, order + prop.count_dtype, count=1, offset=offset + before)[0])
        fields = []
        for p in element.properties:
            if p.count_dtype is None:
                fields.append((p.name, order + p.dtype))
            else:
                fields.append(("__count", order + p.count_dtype))
                fields.append((p.name, order + p.dtype, (k,)))
        dtype = np.dtype(fields)
        need = element.count * dtype.itemsize
        if offset + need <= len(data):
            rows = np.frombuffer(data, dtype, count=element.count, offset=offset)
            if np.all(rows["__count"] == k):
                columns = {p.name: rows[p.name] for p in element.properties if p.count_dtype is None}
                columns[prop.name] = (np.full(element.count, k), rows[prop.name].reshape(-1))
                return columns, offset + need
    return _binary_walk(data, offset, element, order)


def _binary_walk(data: bytes, offset: int, element: _Element, order: str):
    """Mixed list lengths in a binary file: row by row (rare; bounded by the file size)."""
    min_row = sum(np.dtype(p.count_dtype or p.dtype).itemsize for p in element.properties)
    if offset + element.count * min_row > len(data):
        raise ModelError(f"truncated PLY: header says {element.count} {element.name} rows, the file cannot hold them")
    codes = {t: order + struct.Struct(np.dtype(t).char).format for t in set(_TYPES.values())}
    unpackers = {t: struct.Struct(code) for t, code in codes.items()}
    values: dict[str, list] = {p.name: [] for p in element.properties}
    counts: dict[str, list] = {p.name: [] for p in element.properties if p.count_dtype is not None}
    try:
        for _ in range(element.count):
            for p in element.properties:
                if p.count_dtype is None:
                    u = unpackers[p.dtype]
                    values[p.name].append(u.unpack_from(data, offset)[0])
                    offset += u.size
                else:
                    cu = unpackers[p.count_dtype]
                    k = cu.unpack_from(data, offset)[0]
                    offset += cu.size
                    size = np.dtype(p.dtype).itemsize * k
                    if offset + size > len(data):
                        raise struct.error
                    values[p.name].append(np.frombuffer(data, order + p.dtype, count=k, offset=offset))
                    counts[p.name].append(k)
                    offset += size
    except struct.error:
        raise ModelError(f"truncated PLY: the file ends inside the {element.name} rows") from None
    columns = {}
    for p in element.properties:
        if p.count_dtype is None:
            columns[p.name] = np.array(values[p.name])
        else:
            flat = np.concatenate(values[p.name]) if values[p.name] else np.zeros(0)
            columns[p.name] = (np.array(counts[p.name], dtype=np.int64), flat)
    return columns, offset


# ---------------------------------------------------------------------------- assembly


def _assemble(fmt: str, elements: list[_Element], tables: dict, points_only: bool) -> RawMesh:
    kind = "ply-ascii" if fmt == "ascii" else "ply-binary"
    vertex = tables.get("vertex")
    if vertex is None:  # a vertex element with count 0
        raise ModelError("PLY file has 0 vertices")
    if isinstance(vertex, np.ndarray):  # ASCII table: columns in header order
        names = [p.name for p in next(e for e in elements if e.name == "vertex").properties]
        vertices = vertex[:, [names.index("x"), names.index("y"), names.index("z")]].astype(np.float64)
    else:
        vertices = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    notes: list[str] = []
    face = tables.get("face")
    if points_only or not face:
        if not points_only:
            notes.append("no faces: a point cloud")
        return RawMesh(vertices, None, kind, notes=notes)
    list_name = next((n for n in _FACE_LISTS if n in face), None)
    if list_name is None:
        list_name = next((n for n, v in face.items() if isinstance(v, tuple)), None)
    if list_name is None:
        raise ModelError("PLY face element has no vertex_indices list")
    counts, flat = face[list_name]
    flat = np.asarray(flat)
    if flat.dtype.kind == "f":
        if np.any(flat != np.round(flat)):
            raise ModelError("PLY face vertex indices are not integers")
    flat = flat.astype(np.int64)
    triangles = triangulate_polygons(flat, counts, notes)
    return RawMesh(vertices, triangles, kind, notes=notes)
