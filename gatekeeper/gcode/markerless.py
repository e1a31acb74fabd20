"""What is not the part, in a file without feature markers (Slic3r 1.3 and other plain G-code).

Without `;TYPE:` lines a skirt, a brim ring or a purge line is extrusion like any other. The
rule used instead (docs/gcode.md): among the lowest `BED_LAYERS` extrusion z levels, a piece
of one level (its extrusion's cells, 8-connected) that shares no cell with the extrusion of
the levels right below and above it stands apart on the bed, and is not the part. The part's
first layers always carry the next layer; a skirt (one layer high), a purge line, or a prime
blob does not. Higher up nothing is dropped: a lone piece in mid-print is a defect to report.

Inside and outside without markers: a perimeter is a closed run of extrusion (the nozzle
extrudes without a break back to where it began), so `perimeter_moves` hands the outer-loop
tracer every extruding move; the closed runs of a layer come in concentric families (a
contour's or a hole's perimeters) whose boundary loop bounds the part (source.boundary_loops).
"""

from __future__ import annotations

import numpy as np

from gatekeeper.topology.labelling import label

__all__ = ["BED_LAYERS", "apart_on_the_bed", "perimeter_moves"]

BED_LAYERS = 3  # the first layer, and a purge line or first layer printed a step higher or lower


def _cells(rows: np.ndarray, cell_mm: float, origin: np.ndarray) -> np.ndarray:
    """(p, 3) int64 (row index, cell x, cell y) of points every cell_mm / 2 along each segment."""
    p0, p1 = rows[:, 0:2], rows[:, 2:4]
    n = np.maximum(1, np.ceil(np.hypot(*(p1 - p0).T) / (cell_mm / 2)).astype(np.int64))
    idx = np.repeat(np.arange(len(rows)), n + 1)
    t = (np.arange(len(idx)) - np.repeat(np.cumsum(n + 1) - (n + 1), n + 1)) / np.repeat(n, n + 1)
    pts = p0[idx] + (p1[idx] - p0[idx]) * t[:, None]
    c = np.floor((pts - origin) / cell_mm).astype(np.int64)
    return np.column_stack([idx, c])


def apart_on_the_bed(rows: np.ndarray, layer: np.ndarray, tops: np.ndarray, cell_mm: float) -> np.ndarray:
    """Which extruding rows stand apart on the bed (see the module docstring).

    Parameters
    ----------
    rows : ndarray, shape (m, >= 4)
        x0 y0 x1 y1 of each extruding segment, mm.
    layer : ndarray, shape (m,) int
        Its z level (index into `tops`).
    tops : ndarray, shape (L,)
        The levels' z, ascending, mm.
    cell_mm : float
        The raster's cell (the analysis xy).

    Returns
    -------
    ndarray, shape (m,) bool

    Notes
    -----
    O(segments of the lowest levels + their cells).
    """
    out = np.zeros(len(rows), bool)
    low = min(BED_LAYERS, len(tops))
    if low == 0:
        return out
    sel = np.flatnonzero(layer < low + 1)  # the bed levels and the one above the last of them
    seg = np.asarray(rows[sel, :4], np.float64)
    origin = np.minimum(seg[:, 0:2], seg[:, 2:4]).min(axis=0) - cell_mm
    cells = _cells(seg, cell_mm, origin)
    lay = layer[sel][cells[:, 0]]
    shape = tuple(int(v) + 2 for v in cells[:, 1:].max(axis=0))
    images = []
    for k in range(low + 1):
        img = np.zeros(shape, bool)
        c = cells[lay == k]
        img[c[:, 1], c[:, 2]] = True
        images.append(img)
    for k in range(low):
        labels, n = label(images[k], 8)
        if n == 0:
            continue
        touched = np.zeros(n + 1, bool)
        for j in (k - 1, k + 1):
            if 0 <= j <= low:
                touched[np.unique(labels[images[j]])] = True
        mine = cells[lay == k]
        lone = ~touched[labels[mine[:, 1], mine[:, 2]]]
        out[sel[np.unique(mine[lone, 0])]] = True
    return out


def perimeter_moves(rows: np.ndarray, layer: np.ndarray) -> np.ndarray:
    """Rows for the outer-loop tracer (source._outer_loops) from a marker-less file's extrusion.

    Parameters
    ----------
    rows : (m, >= 4) x0 y0 x1 y1 of the part's extruding moves, in file order, mm
    layer : (m,) int printed layer of each

    Returns
    -------
    (m, 7) x0 y0 x1 y1 layer how outer: every move extruding (how 1) and not outer-typed
    (outer 0), so each closed run of extrusion is a loop kept for `boundary_loops`, and a run
    that does not close is dropped where the nozzle leaves it.
    """
    m = len(rows)
    return np.column_stack([np.asarray(rows[:, :4], np.float64), layer, np.ones(m), np.zeros(m)])
