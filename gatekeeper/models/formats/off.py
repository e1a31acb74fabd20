"""OFF (Object File Format): counts, vertex rows, then "n i1 ... in [colour]" polygon rows."""

from __future__ import annotations

import re

import numpy as np

from gatekeeper.errors import ModelError
from gatekeeper.models.formats.common import RawMesh, split_numbers, tokens_per_line, triangulate_polygons, xyz_rows

__all__ = ["parse_off"]

_COMMENT = re.compile(rb"#[^\n]*")


def parse_off(data: bytes, *, points_only: bool = False) -> RawMesh:
    """Parse an ASCII OFF file (also COFF, NOFF, CNOFF, STOFF: extra per-vertex columns).

    Raises
    ------
    ModelError
        Not OFF, binary OFF, counts that are not numbers, fewer (or more) rows than the
        counts say, a polygon row shorter than its vertex count, no faces.

    Notes
    -----
    O(file size), vectorised over the per-line token counts.
    """
    text = _COMMENT.sub(b"", data.replace(b"\r\n", b"\n").replace(b"\r", b"\n"))
    lines = [line for line in text.split(b"\n") if line.strip()]
    if not lines:
        raise ModelError("empty OFF file")
    first = lines[0].split()
    keyword = first[0]
    if not keyword.endswith(b"OFF"):
        raise ModelError("not an OFF file: it does not start with OFF")
    if b"BINARY" in first[1:2]:
        raise ModelError("binary OFF is not supported (convert it to ASCII OFF, PLY or STL)")
    rest = first[1:]
    body = 1
    if len(rest) < 2:  # counts on the next line
        if len(lines) < 2:
            raise ModelError("truncated OFF: no vertex/face counts")
        rest = lines[1].split()
        body = 2
    try:
        n_vertices, n_faces = int(rest[0]), int(rest[1])
    except (IndexError, ValueError):
        raise ModelError("OFF counts line is not 'vertices faces edges'") from None
    if n_vertices <= 0 or n_faces < 0:
        raise ModelError(f"OFF counts {n_vertices} vertices, {n_faces} faces: nothing to read")
    if len(lines) - body < n_vertices + n_faces:
        raise ModelError(f"truncated OFF: counts say {n_vertices} vertices and {n_faces} faces, "
                         f"the file holds {len(lines) - body} rows")
    if len(lines) - body > n_vertices + n_faces:
        raise ModelError(f"OFF counts say {n_vertices} vertices and {n_faces} faces, but "
                         f"{len(lines) - body - n_vertices - n_faces} more rows follow")
    vertices = xyz_rows(b"\n".join(lines[body:body + n_vertices]), "OFF vertex row")
    kind = "off"
    if points_only or n_faces == 0:
        if not points_only:
            raise ModelError(f"OFF file has {n_vertices} vertices and no faces: no triangles")
        return RawMesh(vertices, None, kind)
    face_block = b"\n".join(lines[body + n_vertices:])
    f_counts = tokens_per_line(face_block)
    try:
        f_flat = split_numbers(face_block)  # colours may be floats
    except ValueError:
        raise ModelError("OFF face row holds something that is not a number") from None
    f_start = np.cumsum(f_counts) - f_counts
    sizes = f_flat[f_start]
    if np.any(sizes != np.round(sizes)) or np.any(sizes < 0) or np.any(f_counts < 1 + sizes):
        raise ModelError("an OFF face row is shorter than its vertex count")
    sizes = sizes.astype(np.int64)
    take = np.repeat(f_start + 1, sizes) + (np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes))
    indices = f_flat[take]
    if np.any(indices != np.round(indices)):
        raise ModelError("OFF face vertex index is not an integer")
    notes: list[str] = []
    triangles = triangulate_polygons(indices.astype(np.int64), sizes, notes)
    return RawMesh(vertices, triangles, kind, notes=notes)
