"""Layers as printed: each printed layer's z and height from the G-code, and the levels they fill.

A printed layer is what the nozzle lays down between two layer markers (PrusaSlicer
`;LAYER_CHANGE`, Cura `;LAYER:n`), or, in a file without markers, the extrusion at one z. It
spans (base, top] with top its z and base = top - height. The levels of the analysis are the
z intervals between consecutive distinct bases and tops (and the bed, z 0): a layer fills every
level within its span, so layers of different heights (two objects, adaptive heights) stack as
printed, and a z range no layer fills is an empty level (material above it starts in mid-air).
See docs/gcode.md for the rules and why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LAYER_MEET_TOL_MM", "PrintedLayers", "from_markers", "from_moves"]

# Two z values closer than this are one boundary: a layer's base meets the top below it. The
# slicers print z to 1 um (3 decimals), so their rounding is 10x below it, and no real layer is
# this thin (PrusaSlicer's smallest adaptive layer is 0.07 mm, Cura's 0.04 mm).
LAYER_MEET_TOL_MM = 0.01


@dataclass(frozen=True)
class PrintedLayers:
    """The printed layers of a job and the levels they fill.

    Attributes
    ----------
    top_mm, base_mm : ndarray, shape (L,) float64
        Nozzle z and z - height of each printed layer, mm (NaN for a layer of unknown z).
    stated : ndarray, shape (L,) bool
        The height came from the file (`;HEIGHT:`), not from the layer below.
    boundaries_mm : ndarray, shape (n + 1,) float64
        Ascending; level j is (boundaries[j], boundaries[j + 1]], boundaries[0] = 0 (the bed).
    first_level, end_level : ndarray, shape (L,) int64
        Layer i fills levels first_level[i] .. end_level[i] - 1 (at least one).
    """

    top_mm: np.ndarray
    base_mm: np.ndarray
    stated: np.ndarray
    boundaries_mm: np.ndarray
    first_level: np.ndarray
    end_level: np.ndarray

    @property
    def n_levels(self) -> int:
        return max(len(self.boundaries_mm) - 1, 1)

    def spread(self, layer: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Rows of layers `layer` (m,) -> (row index of each output row or None, level of each).

        A row of a layer that fills k levels appears k times, once per level; None means every
        row appears once, in order (no copy is needed). O(m + output).
        """
        lo = self.first_level[layer]
        count = self.end_level[layer] - lo
        if np.all(count == 1):
            return None, lo
        idx = np.repeat(np.arange(len(layer)), count)
        offset = np.arange(len(idx)) - np.repeat(np.cumsum(count) - count, count)
        return idx, lo[idx] + offset


def _cluster(values: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Sorted distinct values (a new one wherever the gap to the previous exceeds `tol`) and each
    input's index among them: ((u,), (v,))."""
    order = np.argsort(values, kind="stable")
    v = values[order]
    new = np.ones(len(v), bool)
    new[1:] = np.diff(v) > tol
    group = np.cumsum(new) - 1
    out = np.empty(len(v), np.int64)
    out[order] = group
    return v[new], out


def _build(top: np.ndarray, height: np.ndarray, part: np.ndarray | None = None, number: np.ndarray | None = None,
           nominal: float | None = None) -> PrintedLayers:
    """PrintedLayers from tops and heights (NaN: derived, see `_derived_bases`). `part` (L,) bool
    marks the layers holding part material: the others (support only, or nothing) add
    boundaries only where no part layer spans them, so support layers interleaved with the
    object's do not split its layers, and a removed layer stays a level."""
    tol = LAYER_MEET_TOL_MM
    top = np.asarray(top, np.float64)
    height = np.asarray(height, np.float64)
    known = np.isfinite(top)
    part = known if part is None else (np.asarray(part, bool) & known)
    stated = known & np.isfinite(height) & (height > 0)
    base = np.where(stated, top - np.where(stated, height, 0.0), _derived_bases(top, known, number, nominal))
    base = np.where(known, np.maximum(base, 0.0), np.nan)  # nothing is printed below the bed
    other = known & ~part
    values = np.concatenate([[0.0], top[part], base[part], top[other], base[other]])
    keep = np.ones(len(values), bool)
    keep[1 + 2 * int(part.sum()):] = ~_strictly_inside(values[1 + 2 * int(part.sum()):], base[part], top[part], tol)
    bounds, _ = _cluster(values[keep], tol)
    # layer i fills the levels its (base, top] overlaps by more than tol
    first = np.zeros(len(top), np.int64)
    end = np.ones(len(top), np.int64)
    lo = np.searchsorted(bounds, base[known] + tol, side="right") - 1
    hi = np.searchsorted(bounds, top[known] - tol, side="left")
    lo = np.clip(lo, 0, np.maximum(hi - 1, 0))
    first[known], end[known] = lo, np.maximum(hi, lo + 1)
    return PrintedLayers(top, base, stated, bounds, first, end)


# a derived height above this many nominal layer heights means the layers between were empty
MAX_STEP_LAYERS = 1.5


def _derived_bases(top: np.ndarray, known: np.ndarray, number: np.ndarray | None, nominal: float | None) -> np.ndarray:
    """(L,) the base of each layer whose height the file does not state.

    Cura numbers its layers (`;LAYER:n`) and skips the numbers of empty ones: layer n reaches
    down to the top of the last layer numbered n - 1, and when there is none (the layers
    between were empty), one nominal height. Without numbers, a layer reaches down to the
    nearest top below it, at most MAX_STEP_LAYERS nominal heights (a longer step is empty
    layers, e.g. Slic3r's z moves through the air under a floating part). A layer with no
    layer below reaches the bed (a slicer puts every model on the bed).
    """
    tol = LAYER_MEET_TOL_MM
    tops, _ = _cluster(top[known], tol) if known.any() else (np.zeros(0), None)
    if not (nominal and nominal > 0):
        nominal = _typical_step(top, known, number, tops)
    below = np.searchsorted(tops, np.where(known, top, 0.0) - tol, side="left") - 1
    nearest = np.where(below >= 0, tops[np.maximum(below, 0)], 0.0)
    lowest = below < 0
    if nominal and nominal > 0:
        step = np.where(lowest | (top - nearest <= MAX_STEP_LAYERS * nominal + tol), nearest, top - nominal)
    else:
        step = nearest
    if number is None or not np.isfinite(number).any():
        return step
    out = step.copy()
    last_z: dict[float, float] = {}  # layer number -> z of the last layer so numbered (file order)
    lowest_number = np.nanmin(number)
    for i in range(len(top)):
        n = number[i]
        if not (known[i] and np.isfinite(n)):
            continue
        if n - 1 in last_z:
            out[i] = last_z[n - 1]
        elif n > lowest_number and nominal and nominal > 0:
            out[i] = top[i] - nominal  # the layers numbered below it were empty (not written)
        else:
            out[i] = 0.0 if lowest[i] else nearest[i]
        last_z[n] = top[i]
    return out


def _typical_step(top: np.ndarray, known: np.ndarray, number: np.ndarray | None, tops: np.ndarray) -> float | None:
    """The median z step between consecutively numbered layers (or between distinct tops): the
    nominal layer height of a file whose header does not state it (Cura's UltiGCode header)."""
    if number is not None and np.isfinite(number).sum() > 1:
        ok = known & np.isfinite(number)
        n, z = number[ok], top[ok]
        consecutive = np.diff(n) == 1
        steps = np.diff(z)[consecutive]
    else:
        steps = np.diff(tops)
    steps = steps[steps > LAYER_MEET_TOL_MM]
    return float(np.median(steps)) if len(steps) else None


def _strictly_inside(v: np.ndarray, base: np.ndarray, top: np.ndarray, tol: float) -> np.ndarray:
    """(k,) bool: v lies inside some span (base + tol, top - tol)."""
    if not len(base) or not len(v):
        return np.zeros(len(v), bool)
    order = np.argsort(base)
    reach = np.maximum.accumulate(top[order])  # highest top among spans starting at or below
    i = np.searchsorted(base[order], v - tol, side="left") - 1
    return (i >= 0) & (reach[np.maximum(i, 0)] > v + tol)


def from_markers(z_mm, height_mm, part=None, number=None, nominal_mm: float | None = None) -> PrintedLayers:
    """Printed layers of a file with layer markers.

    Parameters
    ----------
    z_mm : sequence of float, length L
        Each marker layer's z (GcodeParser.summary.layer_z_mm; NaN if it has no move at all).
    height_mm : sequence of float, length L
        Its height (NaN where the file states none, e.g. Cura).
    part : sequence of bool, length L, or None
        Which layers hold part material (None: all).
    number : sequence of float, length L, or None
        Cura's layer numbers (NaN where none), see `_derived_bases`.
    nominal_mm : float or None
        The job's layer height (its header or config), for the heights the file does not state.

    Examples
    --------
    >>> pl = from_markers([0.35, 0.55, 0.75], [0.35, 0.2, 0.2])
    >>> pl.boundaries_mm.tolist(), pl.first_level.tolist()
    ([0.0, 0.35, 0.55, 0.75], [0, 1, 2])
    >>> from_markers([0.3, 0.5, 1.5], [float("nan")] * 3).base_mm.tolist()  # Cura: from the layer below
    [0.0, 0.3, 0.5]
    """
    num = None if number is None else np.asarray(number, np.float64)
    return _build(np.asarray(z_mm, np.float64), np.asarray(height_mm, np.float64), part, num, nominal_mm)


def from_moves(z_mm: np.ndarray, nominal_mm: float | None = None) -> tuple[np.ndarray, PrintedLayers]:
    """Printed layers of a file without layer markers: one per distinct extrusion z.

    Parameters
    ----------
    z_mm : ndarray, shape (m,)
        The z of each extruding move, mm.

    Returns
    -------
    (layer of each move (m,) int64, PrintedLayers)

    Examples
    --------
    >>> ids, pl = from_moves(np.array([0.3, 0.3, 0.5, 0.7, 0.3]))
    >>> ids.tolist(), pl.base_mm.tolist()
    ([0, 0, 1, 2, 0], [0.0, 0.3, 0.5])
    """
    z = np.asarray(z_mm, np.float64)
    if not len(z):
        return np.zeros(0, np.int64), _build(np.zeros(0), np.zeros(0))
    tops, ids = _cluster(z, LAYER_MEET_TOL_MM)
    return ids, _build(tops, np.full(len(tops), np.nan), nominal=nominal_mm)
