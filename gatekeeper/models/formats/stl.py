"""STL, binary and ASCII: one record per triangle, so vertices repeat until the loader welds them."""

from __future__ import annotations

import re

import numpy as np

from gatekeeper.errors import ModelError
from gatekeeper.models.formats.common import RawMesh, parse_table

__all__ = ["parse_stl"]

_HEADER_BYTES = 80
_RECORD = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])  # 50 bytes


def parse_stl(data: bytes) -> RawMesh:
    """Parse an STL file's bytes; binary or ASCII is decided by the content, not the header word.

    Many binary STLs start their 80-byte header with "solid" (SolidWorks, some Thingiverse
    exports), and a few ASCII files happen to have a binary STL's size, so neither the word
    nor the size decides alone: text (no control bytes) with STL keywords up to its last
    ``endsolid`` is ASCII; otherwise a file whose size is 84 + 50 * (facet count at byte 80)
    is binary. Keywords are matched in any case (``SOLID``, ``FACET NORMAL``, as numpy-stl
    and some CAD exporters write); bytes after the last ``endsolid`` are ignored with a note.

    Raises
    ------
    ModelError
        Empty, truncated (the facet count promises more bytes than there are), trailing
        facets the count does not mention, an ASCII facet without 3 vertices, no facets.
    """
    if not data:
        raise ModelError("empty file")
    n_facets = int(np.frombuffer(data, "<u4", count=1, offset=_HEADER_BYTES)[0]) if len(data) >= 84 else -1
    expected = _HEADER_BYTES + 4 + 50 * n_facets
    text_end = _ascii_end(data)
    # A header saying "solid ... vertex ... endsolid" is text too: then the records after it
    # (exactly as many bytes as its facet count) make it binary, not trailing garbage.
    if text_end is not None and not (len(data) == expected and data[text_end:].strip()):
        return _ascii(data, text_end)
    if n_facets < 0:
        raise ModelError(f"not an STL file: {len(data)} bytes is shorter than a binary STL header and not ASCII STL")
    if len(data) == expected:
        return _binary(data, n_facets)
    if len(data) < expected:
        held = (len(data) - _HEADER_BYTES - 4) // 50
        raise ModelError(f"truncated binary STL: header says {n_facets} facets ({expected} bytes), file holds {held} ({len(data)} bytes)")
    extra = len(data) - expected
    if extra >= 50:
        raise ModelError(f"binary STL header says {n_facets} facets but {extra} more bytes follow them (about {extra // 50} facets)")
    mesh = _binary(data, n_facets)
    mesh.notes.append(f"ignored {extra} trailing bytes after the last facet")
    return mesh


_ENDSOLID = re.compile(rb"endsolid[^\n\r]*", re.IGNORECASE)
_TAIL_SEARCH = 1 << 20  # the last endsolid is looked for in the last MiB first


def _ascii_end(data: bytes) -> int | None:
    """Where the ASCII STL text ends (after its last endsolid line), or None when it is not ASCII STL.

    ASCII means: it starts with "solid" or "facet" (any case) and holds no control byte (NUL, 0x01-0x08, 0x0e-0x1f) before that end. A binary STL's
    records always hold such bytes (a facet count, float exponents near 0, attribute words).
    """
    head = data[:1024].lstrip()[:5].lower()
    if head not in (b"solid", b"facet"):
        return None
    start = max(len(data) - _TAIL_SEARCH, 0)
    last = None
    for start in (start, 0) if start else (0,):
        for last in _ENDSOLID.finditer(data, start):
            pass
        if last is not None:
            break
    end = last.end() if last is not None else len(data)
    u = np.frombuffer(data, dtype=np.uint8, count=end)
    control = (u < 9) | ((u > 13) & (u < 32))
    return None if control.any() else end


def _binary(data: bytes, n_facets: int) -> RawMesh:
    if n_facets == 0:
        raise ModelError("binary STL with 0 facets: no triangles")
    records = np.frombuffer(data, _RECORD, count=n_facets, offset=_HEADER_BYTES + 4)
    vertices = records["corners"].reshape(-1, 3).astype(np.float64)  # (3f, 3)
    faces = np.arange(3 * n_facets, dtype=np.int64).reshape(n_facets, 3)
    return RawMesh(vertices, faces, "stl-binary")


def _ascii(data: bytes, end: int) -> RawMesh:
    trailing = len(data[end:].strip())
    data = data[:end]
    if not data.islower():  # SOLID / FACET NORMAL / VERTEX: the keywords are case-insensitive
        data = data.lower()
    vertices = _vertex_rows(data)  # (3f, 3)
    loops = len(re.findall(rb"outer[ \t]+loop", data))
    if len(vertices) == 0:
        raise ModelError("ASCII STL without a single facet: no triangles")
    if len(vertices) != 3 * loops and not (loops == 0 and len(vertices) % 3 == 0):
        # (facets without "outer loop" lines are accepted, as most slicers do)
        raise ModelError(f"ASCII STL has {len(vertices)} vertices in {loops} facets: a facet does not have "
                         "exactly 3 vertices (truncated or polygonal)")
    tail = data.rstrip()[-200:]
    if b"endsolid" not in tail and not tail.endswith(b"endfacet"):
        raise ModelError("truncated ASCII STL: it does not end with endsolid")
    solids = data.count(b"endsolid")
    n = len(vertices) // 3
    mesh = RawMesh(vertices, np.arange(3 * n, dtype=np.int64).reshape(n, 3), "stl-ascii")
    if solids > 1:
        mesh.notes.append(f"{solids} solids merged into one mesh")
    if trailing:
        mesh.notes.append(f"warning: ignored {trailing} bytes of trailing data after the last endsolid")
    return mesh


def _vertex_rows(data: bytes) -> np.ndarray:
    """The x y z after every "vertex" keyword, as an (n, 3) float64 array, vectorised.

    Notes
    -----
    O(file size) with numpy, no Python loop per line: the keyword's positions come from one
    comparison per letter, the bytes from each keyword to its line end (LF, CRLF or CR-only)
    are kept by a +1/-1 running sum, and the kept lines go to numpy's C text parser.
    """
    u = np.frombuffer(data, dtype=np.uint8)
    ends = np.flatnonzero(u == ord("x"))  # "vertex" ends with its only x
    ends = ends[(ends >= 6) & (ends + 1 < len(u))]
    keyword = np.ones(len(ends), dtype=bool)
    for back, letter in enumerate(b"etrev", start=1):  # x <- e <- t <- r <- e <- v
        keyword &= u[ends - back] == letter
    before = u[ends - 6]
    after = u[ends + 1]
    keyword &= ((before == 32) | (before == 9) | (before == 10) | (before == 13))  # a word of its own
    keyword &= (after == 32) | (after == 9)
    starts = ends[keyword] + 1  # first byte after "vertex"
    if len(starts) == 0:
        return np.zeros((0, 3))
    line_ends = np.flatnonzero((u == 10) | (u == 13))
    stops = line_ends[np.minimum(np.searchsorted(line_ends, starts), len(line_ends) - 1)] if len(line_ends) else \
        np.full(len(starts), len(u))
    stops = np.where(stops < starts, len(u), stops)  # the last line may have no newline
    delta = np.zeros(len(u) + 2, dtype=np.int8)
    delta[starts] = 1
    delta[stops + 1] -= 1  # keep the line end too: one row per line for the parser
    keep = np.cumsum(delta[:len(u)], dtype=np.int8).astype(bool)
    out = u[keep]  # every vertex line's "x y z" and its line end, back to back
    out[out == 13] = 10  # CR-only and CRLF files: the kept line end becomes LF
    table = parse_table(out.tobytes(), np.float64, "ASCII STL vertex rows")
    if table.shape[1] != 3:
        raise ModelError(f"ASCII STL vertex rows hold {table.shape[1]} numbers, not x y z")
    return table
