"""One layer of a copy, the model's footprint against the G-code's: what differs, where, how wide.

Components are 8-connected filled cells, holes 4-connected air the layer encloses (the
convention of gatekeeper.topology). Specks of at most SPECK_CELLS cells are left out on both
sides: a cell or two of difference is the raster, not the print. May import: numpy, scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Event", "layer_counts", "layer_events", "SPECK_CELLS"]

SPECK_CELLS = 4  # components and holes of at most this many cells are not counted
_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class Event:
    """One difference: `kind` (closed_gap, split, closed_hole, new_hole, extra, missing), where (mm)."""

    kind: str
    layer: int
    x_mm: float
    y_mm: float
    size_mm: float = 0.0


def _parts(mask: np.ndarray) -> list[np.ndarray]:
    """The components of `mask` larger than a speck, each as a bool mask."""
    from scipy import ndimage

    labels, n = ndimage.label(mask, structure=_EIGHT)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    return [labels == i for i in range(1, n + 1) if sizes[i] > SPECK_CELLS]


def _holes(mask: np.ndarray) -> list[np.ndarray]:
    """The air regions `mask` encloses (not touching the window's edge), larger than a speck."""
    from scipy import ndimage

    labels, n = ndimage.label(~mask)
    edge = set(np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])).tolist())
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    return [labels == i for i in range(1, n + 1) if i not in edge and sizes[i] > SPECK_CELLS]


def layer_counts(mask: np.ndarray) -> tuple[int, int]:
    """(components, holes) of one footprint, specks left out."""
    return len(_parts(mask)), len(_holes(mask))


def _gap(a: np.ndarray, b: np.ndarray, cell_mm: float) -> tuple[float, int, int]:
    """(width mm, row, col) of the narrowest gap between two components.

    The closest cells of the two sides are d cells apart (centre to centre): d - 1 empty cells
    lie between them, and the true gap is that run plus up to one cell, so (d - 0.5) cells,
    within half a cell.
    """
    from scipy import ndimage

    dist, (ri, ci) = ndimage.distance_transform_edt(~a, return_indices=True)
    rows, cols = np.nonzero(b)
    j = int(np.argmin(dist[rows, cols]))
    r, c = rows[j], cols[j]
    return max(0.0, (float(dist[r, c]) - 0.5) * cell_mm), (r + ri[r, c]) // 2, (c + ci[r, c]) // 2


def _centre(mask: np.ndarray) -> tuple[float, float]:
    rows, cols = np.nonzero(mask)
    return float(rows.mean()), float(cols.mean())


def layer_events(model: np.ndarray, gcode: np.ndarray, layer: int, x_of, y_of, cell_mm: float) -> list[Event]:
    """What differs between the model's footprint and the G-code's on one layer.

    Parameters
    ----------
    model, gcode : ndarray, shape (h, w) bool
        The two footprints on one window of the G-code grid.
    layer : int
    x_of, y_of : callable
        Column / row (float) -> mm.
    cell_mm : float

    Returns
    -------
    list of Event
        A G-code component holding two model components: the slicer closed the gap between
        them (its width); a model component split over two G-code components: a gap the G-code
        leaves; model holes the G-code fills, G-code holes inside the model (equivalent
        diameters); G-code parts off the model ("extra"), model parts the G-code lacks.
    """
    events: list[Event] = []

    def at(kind: str, row: float, col: float, size: float = 0.0) -> None:
        events.append(Event(kind, layer, round(float(x_of(col)), 2), round(float(y_of(row)), 2), round(size, 2)))

    mparts, gparts = _parts(model), _parts(gcode)
    # a part of one side over two of the other: the gap between those two was closed, or left
    for ours, theirs, alone, joined in ((gparts, mparts, "extra", "closed_gap"), (mparts, gparts, "missing", "split")):
        for part in ours:
            over = [other for other in theirs if np.any(other & part)]
            if not over:
                at(alone, *_centre(part))
            for a, b in zip(over, over[1:]):
                width, r, c = _gap(a, b, cell_mm)
                at(joined, r, c, width)
    area = cell_mm * cell_mm
    for hole in _holes(model):
        if np.count_nonzero(hole & gcode) * 2 > np.count_nonzero(hole):
            at("closed_hole", *_centre(hole), 2 * np.sqrt(np.count_nonzero(hole) * area / np.pi))
    for hole in _holes(gcode):
        if np.count_nonzero(hole & model) * 2 > np.count_nonzero(hole):
            at("new_hole", *_centre(hole), 2 * np.sqrt(np.count_nonzero(hole) * area / np.pi))
    return events
