"""Point sources: what the layer slicer reads, one z slab at a time.

The topology core never holds a whole densified model: it asks a source for the points of
one slab (a layer plus its overlap band), rasterises them and lets them go. A bare point
cloud, a mesh densified per slab (gatekeeper.models.densify) and G-code toolpaths
(gatekeeper.gcode) are all sources.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from gatekeeper.columns import column_bounds

__all__ = ["PointSource", "PointCloudSource"]


@runtime_checkable
class PointSource(Protocol):
    """Anything that yields the model's points slab by slab.

    Attributes
    ----------
    bounds_mm : ndarray, shape (2, 3)
        [[xmin, ymin, zmin], [xmax, ymax, zmax]] of every point the source can yield, mm.

    Notes
    -----
    A source that already holds its layers as cells of the analysis grid (G-code toolpaths)
    may also offer ``layer_raster(grid, i) -> LayerRaster | None``: the pipeline then takes
    that raster instead of rasterising ``points_in(*grid.slab(i))``; None means "not for this
    grid, read my points".
    """

    bounds_mm: np.ndarray

    def points_in(self, z_lo: float, z_hi: float) -> np.ndarray:
        """Points with z_lo <= z < z_hi, as an (k, 3) float64 array in mm (k may be 0)."""
        ...


class PointCloudSource:
    """A fixed point cloud, sorted by z once so each slab is two binary searches.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
        Points in mm. The input is not modified; a z-sorted copy is kept.

    Notes
    -----
    Construction is O(n log n) (one argsort); each `points_in` is O(log n + k) and returns
    a view, not a copy.

    Examples
    --------
    >>> src = PointCloudSource(np.array([[0, 0, 0.0], [1, 0, 0.5], [2, 0, 1.0]]))
    >>> src.points_in(0.25, 1.0)[:, 2].tolist()
    [0.5]
    """

    def __init__(self, points: np.ndarray):
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        order = np.argsort(points[:, 2], kind="stable")
        self._points = np.take(points, order, axis=0)  # (n, 3) float, ascending z (3x faster than points[order])
        self._z = self._points[:, 2]
        if len(points):
            self.bounds_mm = column_bounds(points)
        else:
            self.bounds_mm = np.zeros((2, 3))

    def __len__(self) -> int:
        return len(self._points)

    def layer_weights(self, grid) -> np.ndarray:
        """Points in each layer's slab plus a constant, shape (n_layers,): its relative cost
        when the layers are split over processes (a quarter of the mean for the per-layer work
        that does not grow with the points)."""
        lo, hi = grid.slabs()
        counts = (np.searchsorted(self._z, hi, side="left") - np.searchsorted(self._z, lo, side="left")).astype(np.float64)
        return counts + 0.25 * max(float(counts.mean()), 1.0) if len(counts) else counts

    def points_in(self, z_lo: float, z_hi: float) -> np.ndarray:
        lo = np.searchsorted(self._z, z_lo, side="left")
        hi = np.searchsorted(self._z, z_hi, side="left")
        return self._points[lo:hi]
