"""A layer's footprint on a window of the G-code's analysis grid: the G-code's, and the model's once placed.

The G-code's footprint is its printed beads (the cells the toolpath source fills) and the
region its outer walls enclose; the model's is the mesh's cross-section (ray parity,
gatekeeper.models.containment), asked at the G-code layer's z and mapped onto the same cells
through the copy's placement. May import: topology, models, numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Placement", "Window", "GcodeFootprint", "ModelFootprint", "iou"]

_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class Placement:
    """Model (bed coordinates, min corner at the origin) -> G-code bed: scale about the model's
    bounding-box centre `centre`, `turns` quarter turns counter-clockwise about z, centre to `at`."""

    centre: tuple[float, float]
    at: tuple[float, float]
    turns: int = 0
    scale: float = 1.0

    def to_model(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bed coordinates (mm) -> the model's own coordinates (mm), arrays of one shape."""
        dx, dy = (x - self.at[0]) / self.scale, (y - self.at[1]) / self.scale
        dx, dy = [(dx, dy), (dy, -dx), (-dx, -dy), (-dy, dx)][self.turns % 4]
        return dx + self.centre[0], dy + self.centre[1]

    def to_bed(self, x: float, y: float) -> tuple[float, float]:
        """The model's own coordinates (mm) -> bed coordinates (mm)."""
        dx, dy = (x - self.centre[0]) * self.scale, (y - self.centre[1]) * self.scale
        dx, dy = [(dx, dy), (-dy, dx), (-dx, -dy), (dy, -dx)][self.turns % 4]
        return dx + self.at[0], dy + self.at[1]


@dataclass(frozen=True)
class Window:
    """Cells [row0, row0 + h) x [col0, col0 + w) of a LayerGrid."""

    row0: int
    col0: int
    h: int
    w: int

    @classmethod
    def around(cls, grid, box_mm, margin_mm: float) -> "Window":
        """The cells of `grid` covering box_mm (x0, y0, x1, y1) plus a margin, clipped to the grid."""
        x0, y0, x1, y1 = box_mm
        c0 = max(0, int(np.floor((x0 - margin_mm - grid.x0) / grid.xy_mm)))
        r0 = max(0, int(np.floor((y0 - margin_mm - grid.y0) / grid.xy_mm)))
        c1 = min(grid.nx, int(np.ceil((x1 + margin_mm - grid.x0) / grid.xy_mm)) + 1)
        r1 = min(grid.ny, int(np.ceil((y1 + margin_mm - grid.y0) / grid.xy_mm)) + 1)
        return cls(r0, c0, max(0, r1 - r0), max(0, c1 - c0))

    def centres(self, grid) -> tuple[np.ndarray, np.ndarray]:
        return grid.x_centres(self.col0, self.w), grid.y_centres(self.row0, self.h)


class GcodeFootprint:
    """The G-code's footprint per layer: its beads and what its outer walls enclose.

    A G-code without outer-wall markers has no such inside: its printed solid (beads and the
    air they enclose in three dimensions, the point-cloud criterion) stands in, read from the
    analysis' layer views (slower: each layer is recomputed).
    """

    def __init__(self, source, topology):
        self.source, self.topology, self.grid = source, topology, topology.grid
        self._views: dict[int, np.ndarray] = {}

    def mask(self, k: int, window: Window) -> np.ndarray:
        """(h, w) bool: G-code layer k's footprint on `window`."""
        from gatekeeper.topology.layers import slab_points

        grid = self.grid
        out = np.zeros((window.h, window.w), dtype=bool)
        if not out.size or not 0 <= k < grid.n_layers:  # above the print's top layer: nothing printed
            return out
        if not getattr(self.source, "has_inside", False):
            if k not in self._views:
                if len(self._views) > 4:
                    self._views.clear()
                self._views[k] = self.topology.layer_view(k).solid_labels > 0
            return self._views[k][window.row0:window.row0 + window.h, window.col0:window.col0 + window.w].copy()
        pts = slab_points(self.source, grid, k)
        if len(pts):
            col = np.floor((pts[:, 0] - grid.x0) / grid.xy_mm).astype(np.int64) - window.col0
            row = np.floor((pts[:, 1] - grid.y0) / grid.xy_mm).astype(np.int64) - window.row0
            ok = (col >= 0) & (col < window.w) & (row >= 0) & (row < window.h)
            out[row[ok], col[ok]] = True
        xs, ys = window.centres(grid)
        out |= np.asarray(self.source.inside_mask(grid.layer_centre(k), xs, ys), dtype=bool)
        return out


class ModelFootprint:
    """The model's cross-sections, mapped onto G-code grid cells through a Placement.

    Parameters
    ----------
    vertices : ndarray, shape (v, 3) ; faces : ndarray, shape (f, 3)
        The model placed on the bed (mm), as the model's analysis holds it.
    cell_mm : float
        The G-code grid's cell: the model is sampled at cell_mm / scale (each G-code cell once).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, cell_mm: float):
        from gatekeeper.models.containment import MeshContainment

        self.containment = MeshContainment(vertices, faces)
        v = np.asarray(vertices, dtype=np.float64)
        self.lo, self.hi = v.min(axis=0), v.max(axis=0)
        self.cell_mm = cell_mm
        self._cache: dict[tuple[float, float], tuple[np.ndarray, float]] = {}

    def _section(self, z_mm: float, scale: float) -> tuple[np.ndarray, float]:
        """(ny, nx) inside mask of the model's own grid at z (cell cell_mm / scale), and the cell."""
        key = (round(z_mm, 6), round(scale, 9))
        if key not in self._cache:
            step = self.cell_mm / scale
            nx = int(np.ceil((self.hi[0] - self.lo[0]) / step)) + 1
            ny = int(np.ceil((self.hi[1] - self.lo[1]) / step)) + 1
            xs = self.lo[0] + (np.arange(nx) + 0.5) * step
            ys = self.lo[1] + (np.arange(ny) + 0.5) * step
            if len(self._cache) > 8:  # a few z are asked again (alignment, neighbour layers)
                self._cache.clear()
            self._cache[key] = (np.asarray(self.containment.inside_mask(z_mm, xs, ys), dtype=bool), step)
        return self._cache[key]

    def mask(self, placement: Placement, grid, z_bed_mm: float, window: Window) -> np.ndarray:
        """(h, w) bool: the placed model's cross-section at bed height z_bed_mm, on `window`."""
        z = z_bed_mm / placement.scale + self.lo[2]
        if not window.h or not window.w or not self.lo[2] <= z <= self.hi[2]:
            return np.zeros((window.h, window.w), dtype=bool)
        section, step = self._section(z, placement.scale)
        xs, ys = window.centres(grid)
        xm, ym = placement.to_model(*np.meshgrid(xs, ys))
        ix = np.floor((xm - self.lo[0]) / step).astype(np.int64)
        iy = np.floor((ym - self.lo[1]) / step).astype(np.int64)
        ok = (ix >= 0) & (ix < section.shape[1]) & (iy >= 0) & (iy < section.shape[0])
        out = np.zeros((window.h, window.w), dtype=bool)
        out[ok] = section[iy[ok], ix[ok]]
        return out


def iou(a: np.ndarray, b: np.ndarray) -> float | None:
    """Intersection over union of two footprints' outlines, within one cell; None when both are empty.

    Outlines: each mask with the air it encloses in the layer filled (holes are compared apart,
    as components and holes; a vase-mode wall then covers what its model covers). Within one
    cell: a cell of either counts as shared when the other has a cell at most one cell away (8
    neighbours), since both rasters are uncertain by a cell at every edge (beads fill every cell
    they touch, a mesh only the cells whose centre it holds); shared is the mean of the two
    matched counts (docs/pairs.md).
    """
    from scipy import ndimage

    a, b = ndimage.binary_fill_holes(a), ndimage.binary_fill_holes(b)
    na, nb = int(np.count_nonzero(a)), int(np.count_nonzero(b))
    if na + nb == 0:
        return None
    near_a, near_b = ndimage.binary_dilation(a, _EIGHT), ndimage.binary_dilation(b, _EIGHT)
    shared = 0.5 * (np.count_nonzero(a & near_b) + np.count_nonzero(b & near_a))
    return float(shared / (na + nb - shared))
