"""A mesh as the analysis reads it in parts: sampling and containment built per z range, on demand.

A split analysis (topology.parallel) gives each process a contiguous run of layers. Building
the densified source (MeshSource) and the containment index (MeshContainment) for the whole
mesh first would cost every part the whole build (0.35 s of the dragon's 2 s at 0.2 / 0.4 mm)
before the work divides; here each part builds them from the triangles that reach its z
range only. Both answer a slab exactly as the whole mesh's would: the samples are fixed points
of each triangle, and a containment cut at height z reads only the triangles straddling z.

The whole-mesh source and containment are still needed by the passes after the first (a
leaky print's openings, the report's slice views): `LazyMeshSource` and `LazyContainment`
build them on first use, so a sealed print analysed in parts never builds them at all.
"""

from __future__ import annotations

import numpy as np

from gatekeeper.models.containment import MeshContainment
from gatekeeper.models.densify import MeshSource

__all__ = ["MeshParts", "LazyMeshSource", "LazyContainment"]


class MeshParts:
    """Per-z-range MeshSource and MeshContainment of one mesh (the `parts` of run_topology).

    Parameters
    ----------
    vertices : ndarray, shape (v, 3)
        mm, placed on the bed.
    faces : ndarray, shape (f, 3) int
    xy_step_mm, z_step_mm : float
        As MeshSource.
    layers : (z0_mm, layer_height_mm, overlap_mm)
        As MeshSource: the layer grid the parts are read on.

    Notes
    -----
    Construction is O(f): each triangle's lowest and highest z. `restricted` is O(f) to pick
    the triangles plus the builds on them; `layer_weights` O(f log layers).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, xy_step_mm: float, z_step_mm: float,
                 layers: tuple[float, float, float]):
        self.vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.xy_step_mm, self.z_step_mm, self.layers = float(xy_step_mm), float(z_step_mm), tuple(layers)
        z = np.ascontiguousarray(self.vertices[:, 2])[self.faces]  # (f, 3) mm
        self._zmin = np.minimum(np.minimum(z[:, 0], z[:, 1]), z[:, 2])  # (f,)
        self._zmax = np.maximum(np.maximum(z[:, 0], z[:, 1]), z[:, 2])

    def source(self, faces: np.ndarray | None = None) -> MeshSource:
        """The MeshSource of these faces (all of them by default)."""
        return MeshSource(self.vertices, self.faces if faces is None else faces, xy_step_mm=self.xy_step_mm,
                          z_step_mm=self.z_step_mm, layers=self.layers)

    def restricted(self, z_lo: float, z_hi: float) -> tuple[MeshSource, object]:
        """(source, inside_mask) answering every slab and containment height within [z_lo, z_hi).

        The triangles kept are those with zmin <= z_hi and zmax >= z_lo: every one a slab or
        a cut inside the range can touch (one more at an exact boundary costs nothing).
        """
        vertices, faces = self._share(z_lo, z_hi)
        return (MeshSource(vertices, faces, xy_step_mm=self.xy_step_mm, z_step_mm=self.z_step_mm, layers=self.layers),
                MeshContainment(vertices, faces).inside_mask)

    def _share(self, z_lo: float, z_hi: float) -> tuple[np.ndarray, np.ndarray]:
        """The vertices (v', 3) and faces (f', 3) a z range needs, in ascending z.

        The triangles reaching [z_lo, z_hi] (zmin <= z_hi and zmax >= z_lo), the vertices they
        use plus any vertex with z in the range (an unused vertex is still a point of its
        slab), renumbered in ascending z, and the triangles in order of their lowest corner
        (their smallest index then). Each triangle keeps its corner order, so its samples and
        its cuts are the same numbers; the builds' sorts then run over ordered data (a stable
        sort of 735k random lowest z took 83 ms, of ordered ones 3 ms) and their gathers, like
        every slab's and cut's later, read neighbouring memory.
        """
        faces = self.faces[(self._zmin <= z_hi) & (self._zmax >= z_lo)]
        z = self.vertices[:, 2]
        keep = (z >= z_lo) & (z <= z_hi)
        keep[faces.ravel()] = True
        kept = np.flatnonzero(keep)
        kept = kept[np.argsort(z[kept])]  # ties in any order: the same points either way
        rank = np.empty(len(z), dtype=np.int64)
        rank[kept] = np.arange(len(kept))
        faces = rank[faces]
        return self.vertices[kept], faces[np.argsort(faces.min(axis=1))]

    def layer_weights(self, grid) -> np.ndarray:
        """Triangles reaching each layer's slab plus a constant, shape (n_layers,): its relative cost.

        The constant (a quarter of the mean count) stands for the per-layer work that does not
        grow with the triangles (labelling the crop, the air, the graph bookkeeping).
        """
        lo, hi = grid.slabs()
        # A triangle reaches the slabs first..last: first is the first slab with hi > zmin, last
        # the last with lo <= zmax (both edges ascend). A difference array then counts them in
        # O(f), where sorting the triangles' z took 0.1 s of the dragon's 871k faces.
        dz = grid.layer_height_mm
        first = _count_at_or_below(hi, self._zmin, (self._zmin - hi[0]) / dz + 1)
        last = _count_at_or_below(lo, self._zmax, (self._zmax - lo[0]) / dz + 1) - 1
        reach = first <= last
        diff = np.bincount(first[reach], minlength=grid.n_layers + 1)[:grid.n_layers + 1].astype(np.int64)
        diff -= np.bincount(last[reach] + 1, minlength=grid.n_layers + 1)[:grid.n_layers + 1]
        counts = np.cumsum(diff[:grid.n_layers]).astype(np.float64)
        return counts + 0.25 * max(float(counts.mean()), 1.0)


def _count_at_or_below(edges: np.ndarray, values: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """How many of the ascending, evenly spaced `edges` are <= each value: searchsorted(edges,
    values, "right"), from an arithmetic `guess` corrected by one step each way against the
    edges themselves (exact for the floats; 7x faster than a binary search of unsorted values).

    Examples
    --------
    >>> _count_at_or_below(np.array([0.0, 1.0, 2.0]), np.array([-1, 0, 0.5, 2.0, 9]), np.array([0, 1, 1.5, 3, 10]))
    array([0, 1, 1, 3, 3])
    """
    n = len(edges)
    count = np.clip(np.floor(guess), 0, n).astype(np.int64)
    below = (count < n) & (edges[np.minimum(count, n - 1)] <= values)  # one more edge is <= the value
    count[below] += 1
    above = (count > 0) & (edges[np.maximum(count - 1, 0)] > values)  # the last counted edge is not
    count[above] -= 1
    return count


class LazyMeshSource:
    """The whole mesh's MeshSource, built on the first read (a PointSource).

    Attributes
    ----------
    bounds_mm : ndarray, shape (2, 3)
        Of the vertices, known without building.
    points_yielded : int
        As MeshSource (0 before the first read).
    """

    def __init__(self, parts: MeshParts):
        self._parts = parts
        self._source: MeshSource | None = None
        v = parts.vertices
        self.bounds_mm = (np.array([[v[:, a].min() for a in range(3)], [v[:, a].max() for a in range(3)]])
                          if len(v) else np.zeros((2, 3)))

    @property
    def built(self) -> bool:
        return self._source is not None

    def _get(self) -> MeshSource:
        if self._source is None:
            self._source = self._parts.source()
        return self._source

    @property
    def points_yielded(self) -> int:
        return 0 if self._source is None else self._source.points_yielded

    def points_in(self, z_lo: float, z_hi: float) -> np.ndarray:
        return self._get().points_in(z_lo, z_hi)

    def layer_raster(self, grid, i: int):
        direct = getattr(self._get(), "layer_raster", None)
        return direct(grid, i) if direct is not None else None


class LazyContainment:
    """The whole mesh's MeshContainment.inside_mask, the index built on the first call."""

    def __init__(self, parts: MeshParts):
        self._parts = parts
        self._containment: MeshContainment | None = None

    def __call__(self, z_mm: float, xs_mm: np.ndarray, ys_mm: np.ndarray) -> np.ndarray:
        if self._containment is None:
            self._containment = MeshContainment(self._parts.vertices, self._parts.faces)
        return self._containment.inside_mask(z_mm, xs_mm, ys_mm)
