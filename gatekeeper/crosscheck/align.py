"""Where the model lies on the G-code's plate: scale, quarter turn and position of each copy.

Slicers move the model (PrusaSlicer centres it on the bed, Cura places it relative to the bed
centre), may turn it about z, scale it, and print several copies. The copies are the
connected parts of the G-code's projection whose extent is the model's (turned or not), at the
scale of the two heights or unscaled; each copy's turn and position are the ones whose
footprints overlap most on a few sampled layers. Derivation and limits: docs/pairs.md. May import: numpy, scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gatekeeper.crosscheck.footprint import GcodeFootprint, ModelFootprint, Placement, Window, iou

__all__ = ["Alignment", "align", "SAMPLE_LAYERS", "JOIN_MM"]

SAMPLE_LAYERS = 12  # layers that choose a copy's turn and shift (spread over its height)
JOIN_MM = 1.0  # G-code parts closer than this belong to one copy (copies are set further apart)
SIZE_TOL = (1.5, 0.08)  # a part has the model's extent within max(1.5 mm, 8 %) along x and y


@dataclass
class Alignment:
    """The copies found (with their grid windows) and the G-code parts no copy explains."""

    copies: list[Placement]
    windows: list[Window]
    extra_parts: list[tuple[float, float, float, float]]  # (x0, y0, x1, y1) mm


def _height_scale(model_h: float, gcode_h: float, dz: float) -> float:
    """1 when the heights agree within a layer and a half (or 1 %), else their ratio."""
    if model_h <= 0 or gcode_h <= 0 or abs(gcode_h - model_h) <= max(1.5 * dz, 0.01 * model_h):
        return 1.0
    return gcode_h / model_h


def _projection_parts(gcode: GcodeFootprint, layers: list[int]) -> list[tuple[float, float, float, float]]:
    """Bounding boxes (mm) of the G-code's parts seen from above: the union of the sampled layers'
    beads, parts closer than JOIN_MM joined."""
    from scipy import ndimage

    grid = gcode.grid
    whole = Window(0, 0, grid.ny, grid.nx)
    top = np.zeros((grid.ny, grid.nx), dtype=bool)
    for k in layers:
        top |= gcode.mask(k, whole)
    reach = max(1, int(np.ceil(JOIN_MM / 2 / grid.xy_mm)))
    labels, n = ndimage.label(ndimage.binary_dilation(top, iterations=reach), structure=np.ones((3, 3)))
    boxes = []
    for sl in ndimage.find_objects(labels):
        rows, cols = np.nonzero(top[sl])
        if not len(rows):
            continue
        r0, c0 = sl[0].start + rows.min(), sl[1].start + cols.min()
        r1, c1 = sl[0].start + rows.max() + 1, sl[1].start + cols.max() + 1
        boxes.append((grid.x0 + c0 * grid.xy_mm, grid.y0 + r0 * grid.xy_mm,
                      grid.x0 + c1 * grid.xy_mm, grid.y0 + r1 * grid.xy_mm))
    return boxes


def _fits(box, w: float, h: float) -> bool:
    bw, bh = box[2] - box[0], box[3] - box[1]
    tol = max(SIZE_TOL[0], SIZE_TOL[1] * max(w, h))
    return abs(bw - w) <= tol and abs(bh - h) <= tol


def _turns(model: ModelFootprint, box, scale: float) -> list[int]:
    """The quarter turns under which the scaled model has the extent of `box`."""
    w, h = (model.hi[0] - model.lo[0]) * scale, (model.hi[1] - model.lo[1]) * scale
    return [t for t in range(4) if _fits(box, *((w, h) if t % 2 == 0 else (h, w)))]


def _sampled(n_layers: int) -> list[int]:
    return sorted({int(round(v)) for v in np.linspace(0, n_layers - 1, min(SAMPLE_LAYERS, n_layers))})


def _best(model: ModelFootprint, gcode: GcodeFootprint, box, turns: list[int], scale: float) -> tuple[Placement, Window]:
    """The turn and the shift (within a cell) whose footprints overlap most on the sampled layers."""
    grid = gcode.grid
    window = Window.around(grid, box, margin_mm=2.0 + 2 * grid.xy_mm)
    layers = _sampled(grid.n_layers)
    masks = {k: gcode.mask(k, window) for k in layers}
    centre = ((model.lo[0] + model.hi[0]) / 2, (model.lo[1] + model.hi[1]) / 2)
    at = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    best, score = None, -1.0
    shifts = [(0.0, 0.0)] + [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]
    for turn in turns:
        for dx, dy in shifts:  # unshifted first: a shift must overlap strictly more to be taken
            place = Placement(centre, (at[0] + dx * grid.xy_mm, at[1] + dy * grid.xy_mm), turn, scale)
            values = [iou(masks[k], model.mask(place, grid, grid.layer_centre(k), window)) for k in layers]
            values = [v for v in values if v is not None]
            mean = float(np.mean(values)) if values else 0.0
            if mean > score + 1e-9:
                best, score = place, mean
    return best, window


def align(model: ModelFootprint, gcode: GcodeFootprint, gcode_height_mm: float) -> Alignment:
    """Find the model's copies on the G-code's plate.

    Parameters
    ----------
    model : ModelFootprint
    gcode : GcodeFootprint
        The G-code's footprints on its analysis grid.
    gcode_height_mm : float
        The print's height (from the bed to its top layer), mm.

    Returns
    -------
    Alignment
        One Placement (and grid window) per part of the G-code's projection with the model's
        extent (x, y or turned); when no part has it, one placement over all of them (a
        different model, or one part joined to another), so that the footprints still say how
        far apart the two are. `extra_parts`: the other parts' boxes.
    """
    grid = gcode.grid
    height = _height_scale(model.hi[2] - model.lo[2], gcode_height_mm, grid.layer_height_mm)
    parts = _projection_parts(gcode, list(range(grid.n_layers)) if grid.n_layers <= 4 * SAMPLE_LAYERS
                              else _sampled(grid.n_layers) + _sampled(grid.n_layers - 1))
    copies, windows, extra = [], [], []
    for box in parts:
        # a scale is taken only when the part's extent agrees with it too (heights alone would
        # stretch any model onto any G-code)
        for scale in dict.fromkeys((height, 1.0)):
            turns = _turns(model, box, scale)
            if turns:
                place, window = _best(model, gcode, box, turns, scale)
                copies.append(place)
                windows.append(window)
                break
        else:
            extra.append(box)
    if not copies and parts:  # no part has the model's extent: compare with all of them, unscaled
        box = (min(b[0] for b in parts), min(b[1] for b in parts), max(b[2] for b in parts), max(b[3] for b in parts))
        place, window = _best(model, gcode, box, [0, 1, 2, 3], 1.0)
        copies, windows, extra = [place], [window], []
    return Alignment(copies, windows, extra)
