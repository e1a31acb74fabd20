"""Point files (.xyz, .pts, .csv, .txt, .asc): "x y z" per line, extra columns ignored."""

from __future__ import annotations

import numpy as np

from gatekeeper.errors import ModelError
from gatekeeper.models.formats.common import RawMesh, parse_table, xyz_rows

__all__ = ["parse_points"]


def _is_number(token: bytes) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def parse_points(data: bytes, *, points_only: bool = True) -> RawMesh:
    """Parse a text point file: separators may be spaces, tabs, commas or semicolons.

    A header line (column names) and a Leica .pts count line (a single number) at the top
    are skipped, as are lines starting with '#' or '//'.

    Raises
    ------
    ModelError
        Binary bytes, a line with fewer than 3 numbers, a token that is not a number, no points.

    Notes
    -----
    O(file size): numpy's C parser when every line has the same number of columns,
    otherwise one flat token parse plus per-line token counts.
    """
    if b"\x00" in data[:65536]:
        raise ModelError("not a text point file (binary bytes)")
    text = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    text = text.replace(b",", b" ").replace(b";", b" ").replace(b"\t", b" ")
    lines = text.split(b"\n", 8)
    skip = 0
    for line in lines[:8]:
        words = line.split()
        if not words or words[0].startswith((b"#", b"//")) or not _is_number(words[0]) or len(words) < 3:
            skip += 1
            continue
        break
    body = b"\n".join(text.split(b"\n", skip)[skip:]) if skip else text
    body = b"\n".join(line for line in body.split(b"\n") if line.strip() and not line.lstrip().startswith((b"#", b"//"))) \
        if (b"#" in body or b"//" in body) else body
    if not body.strip():
        raise ModelError("no points: no line holds three numbers x y z")
    try:
        table = parse_table(body, np.float64, "point rows")
        if table.shape[1] < 3:
            raise ModelError(f"point rows have {table.shape[1]} columns, need x y z")
        vertices = table[:, :3]
    except ModelError as exc:
        if "columns" in exc.problem and "need" in exc.problem:
            raise
        vertices = xyz_rows(body, "point line", first_row=skip + 1, skip_blank=True)
    notes = [f"skipped {skip} header lines"] if skip else []
    return RawMesh(np.ascontiguousarray(vertices), None, "xyz", notes=notes)
