"""Wavefront OBJ: vertices, polygons (fan-triangulated), 1-based and negative (relative) indices."""

from __future__ import annotations

import re

import numpy as np

from gatekeeper.errors import ModelError
from gatekeeper.models.formats.common import RawMesh, split_numbers, tokens_per_line, triangulate_polygons, xyz_rows

__all__ = ["parse_obj"]

_SLASH_PART = re.compile(rb"/\S*")  # "12/5/7" -> "12": texture and normal indices are not needed


def parse_obj(data: bytes, *, points_only: bool = False) -> RawMesh:
    """Parse an OBJ file's bytes.

    Every ``o``/``g`` group goes into one mesh. Indices are 1-based; a negative index counts
    back from the last vertex defined before its face line. ``\\`` at a line end continues
    the line. Index 0 or one past the last vertex is left out of range, for the loader to
    drop (with a note) rather than guess.

    Raises
    ------
    ModelError
        Binary content, a coordinate or index that is not a number, no vertices, or no faces
        (unless `points_only`).

    Notes
    -----
    O(file size); one Python pass classifies lines (OBJ has no counts to slice by), the
    numbers are parsed by numpy in two blocks.
    """
    if b"\x00" in data[:65536]:
        raise ModelError("not a text OBJ file (binary bytes)")
    data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    data = data.replace(b"\\\n", b" ")  # line continuations
    vertex_lines: list[bytes] = []
    face_lines: list[bytes] = []
    face_base: list[int] = []  # vertices defined before each face line (for negative indices)
    skipped = 0
    for line in data.split(b"\n"):
        head = line[:2]
        if head == b"v " or head == b"v\t":
            vertex_lines.append(line[2:])
        elif head == b"f " or head == b"f\t":
            face_lines.append(line[2:])
            face_base.append(len(vertex_lines))
        elif head in (b"l ", b"p ", b"l\t", b"p\t"):
            skipped += 1
    if not vertex_lines:
        raise ModelError("OBJ file has no vertices")
    vertices = xyz_rows(b"\n".join(vertex_lines), "OBJ vertex line")  # the n-th "v" line; w, colours ignored
    notes = []
    if skipped:
        notes.append(f"ignored {skipped} line/point elements")
    if points_only or not face_lines:
        if not points_only:
            raise ModelError(f"OBJ file has {len(vertices)} vertices and no faces: no triangles "
                             "(use points-only to analyse the vertices as a point cloud)")
        return RawMesh(vertices, None, "obj", notes=notes)
    block = _SLASH_PART.sub(b"", b"\n".join(face_lines))
    counts = tokens_per_line(block)  # (faces,) vertices per polygon
    try:
        flat = split_numbers(block, np.int64)
    except ValueError:
        raise ModelError("OBJ face index is not an integer") from None
    base = np.repeat(np.array(face_base, dtype=np.int64), counts)
    # 1-based -> 0-based; -1 is the last vertex defined so far; 0 becomes -1 (out of range).
    absolute = np.where(flat < 0, base + flat, flat - 1)
    absolute[flat == 0] = -1
    triangles = triangulate_polygons(absolute, counts, notes)
    return RawMesh(vertices, triangles, "obj", notes=notes)
