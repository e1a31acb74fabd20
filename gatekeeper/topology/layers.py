"""Slicing and rasterisation: a z slab of points -> one layer's occupancy image, cropped.

Layer i covers z in [z0 + i*dz, z0 + (i+1)*dz). With overlap o a point within o/2 of a
layer boundary belongs to both adjacent layers, so layer i reads the slab
[z0 + i*dz - o/2, z0 + (i+1)*dz + o/2) from its source. A layer's image is the set of xy
cells (size r) that hold at least one of its points (docs/topology.md).

Images are never the whole grid: each layer is cropped to the bounding box of its filled
cells plus a one-cell air margin (the margin is what the hole and air kernels need as their
border), so a resin-resolution stack costs the cells of one cross-section at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gatekeeper.errors import ResolutionError

__all__ = ["LayerGrid", "LayerRaster", "rasterise_layer", "raster_from_cells", "slab_points", "MAX_CELLS_PER_LAYER"]

# 64 Mi cells per layer: a (ny, nx) int32 label image of that size is 256 MiB, about the most a
# streaming pass can hold several of within the 1 GiB budget. Beyond it the resolution is
# absurd for the model (or the model is in the wrong units).
MAX_CELLS_PER_LAYER = 64 * 1024 * 1024


@dataclass(frozen=True)
class LayerGrid:
    """The layer stack's geometry: where cell (0, 0) of layer 0 is, cell sizes and counts.

    Attributes
    ----------
    x0, y0, z0 : float
        mm; the lower-left-bottom corner of cell (0, 0) of layer 0.
    xy_mm : float
        Cell edge r in x and y, mm.
    layer_height_mm : float
        dz, mm.
    overlap_mm : float
        o, mm, 0 < o < dz: the band around each layer boundary whose points belong to both layers.
    nx, ny, n_layers : int
        Cells in x (columns), in y (rows) and layers.
    bottoms_mm : tuple of float or None
        The real z of each layer's bottom and of the top of the last (n_layers + 1 values), for
        a stack of unequal layers laid on the grid's equal steps (G-code's printed layers):
        `layer_bottom` and `layer_centre` then give real z, while the slabs stay the equal
        steps the source reads its layers from. None: z0 + i * dz.

    Examples
    --------
    >>> g = LayerGrid.covering(np.array([[0, 0, 0], [10, 5, 2.0]]), 1.0, 0.5, 0.25)
    >>> (g.nx, g.ny, g.n_layers)
    (11, 6, 5)
    >>> g.slab(1)
    (0.375, 1.125)
    """

    x0: float
    y0: float
    z0: float
    xy_mm: float
    layer_height_mm: float
    overlap_mm: float
    nx: int
    ny: int
    n_layers: int
    bottoms_mm: tuple[float, ...] | None = None

    def __post_init__(self):
        if not (self.xy_mm > 0 and self.layer_height_mm > 0):
            raise ResolutionError(f"layer height {self.layer_height_mm} mm and xy {self.xy_mm} mm must be > 0")
        if not (0 < self.overlap_mm < self.layer_height_mm):
            raise ResolutionError(
                f"overlap {self.overlap_mm} mm must be > 0 and below the layer height {self.layer_height_mm} mm"
            )

    @classmethod
    def covering(cls, bounds_mm, xy_mm: float, layer_height_mm: float, overlap_mm: float) -> "LayerGrid":
        """The grid whose cells cover `bounds_mm`, starting at its minimum corner.

        Parameters
        ----------
        bounds_mm : array_like, shape (2, 3)
            [[xmin, ymin, zmin], [xmax, ymax, zmax]], mm.
        xy_mm, layer_height_mm, overlap_mm : float
            r, dz and o, mm.

        Returns
        -------
        LayerGrid
            nx = floor((xmax - xmin) / r) + 1 (a point at xmax still has a cell), likewise ny
            and n_layers.

        Raises
        ------
        ResolutionError
            Non-positive sizes, an overlap outside (0, dz), non-finite bounds, or more than
            MAX_CELLS_PER_LAYER cells per layer.
        """
        b = np.asarray(bounds_mm, dtype=np.float64).reshape(2, 3)
        if not np.all(np.isfinite(b)):
            raise ResolutionError(f"model bounds are not finite: {b.tolist()}")
        if not (xy_mm > 0 and layer_height_mm > 0):
            raise ResolutionError(f"layer height {layer_height_mm} mm and xy {xy_mm} mm must be > 0")
        extent = np.maximum(b[1] - b[0], 0.0)
        nx = int(math.floor(extent[0] / xy_mm)) + 1
        ny = int(math.floor(extent[1] / xy_mm)) + 1
        n_layers = int(math.floor(extent[2] / layer_height_mm)) + 1
        if nx * ny > MAX_CELLS_PER_LAYER:
            raise ResolutionError(
                f"{nx} x {ny} cells per layer at xy {xy_mm} mm is more than {MAX_CELLS_PER_LAYER}: "
                "coarser xy resolution, or check the model's units"
            )
        return cls(float(b[0, 0]), float(b[0, 1]), float(b[0, 2]), float(xy_mm), float(layer_height_mm),
                   float(overlap_mm), nx, ny, n_layers)

    def layer_bottom(self, i: int) -> float:
        """z of the bottom of layer i, mm."""
        if self.bottoms_mm is not None and 0 <= i < len(self.bottoms_mm):
            return self.bottoms_mm[i]
        return self.z0 + i * self.layer_height_mm

    def layer_centre(self, i: int) -> float:
        """z of the middle of layer i, mm (where containment is asked)."""
        if self.bottoms_mm is not None and 0 <= i < len(self.bottoms_mm) - 1:
            return 0.5 * (self.bottoms_mm[i] + self.bottoms_mm[i + 1])
        return self.z0 + (i + 0.5) * self.layer_height_mm

    def slab(self, i: int) -> tuple[float, float]:
        """[z_lo, z_hi) of the points that belong to layer i, overlap included, mm."""
        half = 0.5 * self.overlap_mm
        return (self.z0 + i * self.layer_height_mm - half, self.z0 + (i + 1) * self.layer_height_mm + half)

    def slabs(self) -> tuple[np.ndarray, np.ndarray]:
        """Every layer's slab at once: (z_lo, z_hi), each shape (n_layers,) mm, as `slab` computes them."""
        i = np.arange(self.n_layers)
        half = 0.5 * self.overlap_mm
        return self.z0 + i * self.layer_height_mm - half, self.z0 + (i + 1) * self.layer_height_mm + half

    def band_below_top(self, i: int) -> float:
        """z from which layer i's points also belong to layer i + 1 (its upper overlap band), mm."""
        return self.z0 + (i + 1) * self.layer_height_mm - 0.5 * self.overlap_mm

    def x_centres(self, col0: int, w: int) -> np.ndarray:
        """x of the centres of columns col0 .. col0 + w - 1, shape (w,), mm."""
        return self.x0 + (np.arange(col0, col0 + w) + 0.5) * self.xy_mm

    def y_centres(self, row0: int, h: int) -> np.ndarray:
        """y of the centres of rows row0 .. row0 + h - 1, shape (h,), mm."""
        return self.y0 + (np.arange(row0, row0 + h) + 0.5) * self.xy_mm


@dataclass
class LayerRaster:
    """One layer's occupancy, cropped to its filled bounding box plus a one-cell air margin.

    Attributes
    ----------
    index : int
        Layer number i.
    row0, col0 : int
        Grid cell (row = y index, column = x index) of filled[0, 0]; -1 when the margin lies
        left of / below the grid.
    filled : ndarray, shape (h, w) bool
        True where a cell holds a point. Its outer ring is always False. (0, 0) for a layer
        without points.
    band_up : ndarray, shape (k,) int64
        Sorted, unique flat grid cells (row * nx + col) of the points in the overlap band shared
        with layer i + 1: each is filled in both layers' images.
    points : int
        Points in the layer's slab.
    """

    index: int
    row0: int
    col0: int
    filled: np.ndarray
    band_up: np.ndarray
    points: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.filled.shape

    @property
    def empty(self) -> bool:
        return self.filled.size == 0

    @classmethod
    def empty_layer(cls, i: int) -> "LayerRaster":
        """Layer i without points: a (0, 0) image and no band."""
        return cls(i, 0, 0, np.zeros((0, 0), dtype=bool), np.zeros(0, dtype=np.int64), 0)


def rasterise_layer(points: np.ndarray, grid: LayerGrid, i: int) -> LayerRaster:
    """Rasterise the points of layer i's slab into its cropped occupancy image.

    Parameters
    ----------
    points : ndarray, shape (k, 3) float
        The slab's points, mm (as returned by ``source.points_in(*grid.slab(i))``).
    grid : LayerGrid
    i : int
        The layer number.

    Returns
    -------
    LayerRaster
        Points outside the grid's xy extent are clamped onto its edge cells: the grid is made to
        cover the source (LayerGrid.covering), so only float rounding can put one there.

    Notes
    -----
    O(k + cells of the crop): one truncation per point and two scatters into the crop (the
    occupancy and the band's cells).

    Examples
    --------
    >>> g = LayerGrid.covering(np.array([[0, 0, 0], [3, 3, 1.0]]), 1.0, 1.0, 0.5)
    >>> r = rasterise_layer(np.array([[0.5, 0.5, 0.2], [2.5, 1.5, 0.9]]), g, 0)
    >>> (r.row0, r.col0, r.filled.shape, r.band_up.tolist())
    (-1, -1, (4, 5), [6])
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return LayerRaster.empty_layer(i)
    inv = 1.0 / grid.xy_mm
    # Truncation is floor for the non-negative offsets of points inside the grid; the clip
    # catches float rounding at the edges (a point at xmax is in cell nx-1 by construction).
    col = ((pts[:, 0] - grid.x0) * inv).astype(np.int64)  # (k,) int
    row = ((pts[:, 1] - grid.y0) * inv).astype(np.int64)
    np.clip(col, 0, grid.nx - 1, out=col)
    np.clip(row, 0, grid.ny - 1, out=row)
    in_band = pts[:, 2] >= grid.band_below_top(i)
    return raster_from_cells(i, row, col, row[in_band], col[in_band], grid.nx, len(pts))


def raster_from_cells(i: int, row: np.ndarray, col: np.ndarray, band_row: np.ndarray, band_col: np.ndarray,
                      nx_cells: int, points: int) -> LayerRaster:
    """Layer i's cropped raster from the grid cells its points fall in.

    Parameters
    ----------
    row, col : ndarray, shape (k,) int
        Grid row and column of each point (repeats allowed), k > 0.
    band_row, band_col : ndarray, shape (b,) int
        Those of the points in the upper overlap band (a subset of the cells above).
    nx_cells : int
        Columns of the grid (band_up is flat row * nx + col).
    points : int
        What LayerRaster.points reports.

    Notes
    -----
    O(k + cells of the crop): two scatters into the crop (the occupancy and the band's cells).
    """
    row0, col0 = int(row.min()) - 1, int(col.min()) - 1
    h, w = int(row.max()) - row0 + 2, int(col.max()) - col0 + 2
    filled = np.zeros(h * w, dtype=bool)
    filled[(row - row0) * w + (col - col0)] = True
    # The band's distinct cells, by marking rather than sorting: O(crop) beats O(b log b) here.
    band = np.zeros(h * w, dtype=bool)
    band[(band_row - row0) * w + (band_col - col0)] = True
    br, bc = np.divmod(np.flatnonzero(band), w)
    band_up = (br + row0) * nx_cells + (bc + col0)
    return LayerRaster(i, row0, col0, filled.reshape(h, w), band_up, points)


def slab_points(source, grid: LayerGrid, i: int) -> np.ndarray:
    """The points of layer i, overlap included: ``source.points_in(*grid.slab(i))``, shape (k, 3) mm.

    Examples
    --------
    >>> from gatekeeper.topology.source import PointCloudSource
    >>> src = PointCloudSource(np.array([[0, 0, 0.0], [0, 0, 0.9], [0, 0, 1.6]]))
    >>> g = LayerGrid.covering(src.bounds_mm, 1.0, 1.0, 0.5)
    >>> slab_points(src, g, 1)[:, 2].tolist()  # layer 1 is [1, 2) plus 0.25 below
    [0.9, 1.6]
    """
    lo, hi = grid.slab(i)
    return source.points_in(lo, hi)
