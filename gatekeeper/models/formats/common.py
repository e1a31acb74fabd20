"""What every format parser returns, and the small array helpers they share."""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np

from gatekeeper.errors import ModelError
from gatekeeper.models.formats import decimals

__all__ = ["RawMesh", "fan_triangulate", "triangulate_polygons", "first_three", "parse_table", "split_numbers",
           "tokens_per_line"]


@dataclass
class RawMesh:
    """A parser's output, before units, orientation and welding.

    Attributes
    ----------
    vertices : ndarray, shape (v, 3) float64
        In the file's units.
    faces : ndarray, shape (f, 3) int64, or None
        Triangles (polygons already fan-triangulated); None for a point cloud. Indices may
        still be out of range: the loader checks them once for every format.
    format : str
        "stl-binary", "ply-ascii", ...
    units : str or None
        The unit the file itself declares (3MF), else None (the caller's --units applies).
    notes : list of str
        Remarks for the report.
    """

    vertices: np.ndarray
    faces: np.ndarray | None
    format: str
    units: str | None = None
    notes: list[str] = field(default_factory=list)


def fan_triangulate(indices: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, int]:
    """Split polygons into triangle fans (v0, vk, vk+1), vectorised.

    Parameters
    ----------
    indices : ndarray, shape (sum(counts),) int
        The polygons' vertex indices, concatenated.
    counts : ndarray, shape (p,) int
        Vertices per polygon.

    Returns
    -------
    triangles : ndarray, shape (sum(max(counts - 2, 0)), 3) int64
    dropped : int
        Polygons with fewer than 3 vertices (points and lines), which make no triangle.

    Notes
    -----
    O(total vertices). A fan is exact for convex polygons, which is what exporters write;
    a concave n-gon may get triangles outside it, as in every fan-triangulating loader.

    Examples
    --------
    >>> fan_triangulate(np.array([0, 1, 2, 3, 4, 5, 6]), np.array([4, 3]))[0].tolist()
    [[0, 1, 2], [0, 2, 3], [4, 5, 6]]
    """
    indices = np.asarray(indices, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.cumsum(counts) - counts  # (p,) offset of each polygon's first vertex
    n_tri = np.maximum(counts - 2, 0)  # (p,) triangles per polygon
    poly = np.repeat(np.arange(len(counts)), n_tri)  # (t,) polygon of each triangle
    k = np.arange(len(poly)) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1  # (t,) 1..n-2
    base = starts[poly]
    triangles = np.stack([indices[base], indices[base + k], indices[base + k + 1]], axis=1)
    return triangles, int(np.count_nonzero(counts < 3))


def triangulate_polygons(indices: np.ndarray, counts: np.ndarray, notes: list[str]) -> np.ndarray:
    """`fan_triangulate`, plus the report notes every polygon format writes about it.

    Parameters
    ----------
    indices, counts : ndarray
        As in `fan_triangulate`: the concatenated vertex indices, and vertices per polygon.
    notes : list of str
        Appended to: "fan-triangulated N polygons" and "ignored N faces with fewer than 3
        vertices", each only when N > 0.

    Returns
    -------
    ndarray, shape (t, 3) int64
        The triangles. When every polygon already is one, the indices are reshaped, not fanned
        (the same triangles, without the O(n) index arithmetic).
    """
    indices = np.asarray(indices, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    if len(counts) and np.all(counts == 3):
        return indices.reshape(-1, 3)
    triangles, dropped = fan_triangulate(indices, counts)
    polygons = int(np.count_nonzero(counts > 3))
    if polygons:
        notes.append(f"fan-triangulated {polygons} polygons")
    if dropped:
        notes.append(f"ignored {dropped} faces with fewer than 3 vertices")
    return triangles


def first_three(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The first three numbers of each row of a ragged table, as (x, y, z).

    Parameters
    ----------
    flat : ndarray, shape (sum(counts),) float64
        Every row's numbers, concatenated.
    counts : ndarray, shape (n,) int
        Numbers per row; the caller has checked that each is at least 3.

    Returns
    -------
    ndarray, shape (n, 3) float64
        O(n); extra columns (OBJ's w, vertex colours) are ignored.
    """
    start = np.cumsum(counts) - counts  # (n,) offset of each row's first number
    return np.stack([flat[start], flat[start + 1], flat[start + 2]], axis=1)


def xyz_rows(block: bytes, rows: str, first_row: int = 1, *, skip_blank: bool = False) -> np.ndarray:
    """x y z of each line of `block` (extra numbers ignored), as (n, 3) float64.

    `rows` names the lines in errors ("OBJ vertex line", "point line"); `first_row` is the
    number of the block's first line. Raises ModelError when a line holds fewer than three
    numbers (a blank one too, unless `skip_blank`: a mesh's vertex lines are numbered by the
    faces, a point file's blank lines are nothing) or a token is not a number. O(len(block)).
    """
    counts = tokens_per_line(block)
    short = (counts < 3) & (counts > 0) if skip_blank else counts < 3
    if np.any(short):  # numbered among all the block's lines, blank ones included
        raise ModelError(f"{rows} {first_row + int(np.argmax(short))} has fewer than 3 numbers")
    if skip_blank:
        counts = counts[counts > 0]
    try:
        flat = split_numbers(block)
    except ValueError:
        raise ModelError(f"a coordinate of the {rows}s is not a number") from None
    return first_three(flat, counts)


def split_numbers(block: bytes, dtype=np.float64) -> np.ndarray:
    """``np.array(block.split(), dtype)``: every token of `block`, in order, as float64 or int64.

    The exact vectorised parser (`decimals.parse_numbers`) reads plain decimals; a block it
    refuses goes to numpy as before, which raises ValueError on a token that is not a number.
    """
    fast = decimals.parse_numbers(block, integer=np.dtype(dtype).kind in "iu")
    return np.array(block.split(), dtype=dtype) if fast is None else fast.astype(dtype, copy=False)


def parse_table(block: bytes, dtype=np.float64, what: str = "rows") -> np.ndarray:
    """Whitespace-separated numbers, one row per line, as an (n, columns) array: ``np.loadtxt``'s.

    The exact vectorised parser (`decimals.parse_rows`) reads a table of plain decimals; what
    it refuses goes to np.loadtxt, whose verdict and message stand. Raises ModelError (without
    a path; the loader adds it) when a token is not a number or the rows have different lengths.
    """
    fast = decimals.parse_rows(block, dtype)
    if fast is not None:
        return fast
    try:
        return np.loadtxt(io.BytesIO(block), dtype=dtype, ndmin=2, comments=None)
    except ValueError as exc:
        problem = str(exc).splitlines()[-1] if str(exc) else "unreadable number"
        raise ModelError(f"{what}: {problem}") from None


def tokens_per_line(block: bytes) -> np.ndarray:
    """How many whitespace-separated tokens each line of `block` holds, vectorised.

    Returns
    -------
    ndarray, shape (lines,) int64
        One entry per '\\n'-terminated line (plus a last unterminated one), blank lines 0.

    Notes
    -----
    O(len(block)): a token starts where a printable byte follows whitespace; each start is
    assigned to its line by a binary search over the newline positions.
    """
    u = np.frombuffer(block, dtype=np.uint8)
    printable = u > 32
    starts = printable.copy()
    starts[1:] &= ~printable[:-1]
    newlines = np.flatnonzero(u == 10)
    n_lines = len(newlines) + (0 if len(u) and u[-1] == 10 else 1)
    line_of_token = np.searchsorted(newlines, np.flatnonzero(starts))
    return np.bincount(line_of_token, minlength=n_lines)[:n_lines]
