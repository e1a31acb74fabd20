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
from gatekeeper.models.densify import MeshSource, vertex_bounds

__all__ = ["MeshParts", "LazyMeshSource", "LazyContainment"]


class MeshParts:
    """Per-z-range MeshSource and MeshContainment of one mesh (the `parts` of run_topology).

    Parameters
    ----------
    vertices, faces, xy_step_mm, z_step_mm, layers
        As MeshSource ((v, 3) mm placed on the bed, (f, 3) int, mm, mm, and the layer grid
        (z0_mm, layer_height_mm, overlap_mm) the parts are read on).

    Notes
    -----
    Construction is O(1) (no copies of C-ordered float64 / int64 input). `restricted` is O(v + f)
    to pick the triangles plus the builds on them; `layer_weights` O(v).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, xy_step_mm: float, z_step_mm: float,
                 layers: tuple[float, float, float]):
        self.vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.xy_step_mm, self.z_step_mm, self.layers = float(xy_step_mm), float(z_step_mm), tuple(layers)

    def source(self) -> MeshSource:
        """The whole mesh's MeshSource."""
        return self._source_of(self.vertices, self.faces)

    def _source_of(self, vertices: np.ndarray, faces: np.ndarray) -> MeshSource:
        return MeshSource(vertices, faces, xy_step_mm=self.xy_step_mm, z_step_mm=self.z_step_mm, layers=self.layers)

    def restricted(self, z_lo: float, z_hi: float) -> tuple[MeshSource, object]:
        """(source, inside_mask) answering every slab and containment height within [z_lo, z_hi).

        The triangles kept are those with zmin <= z_hi and zmax >= z_lo: every one a slab or
        a cut inside the range can touch (one more at an exact boundary costs nothing).
        """
        vertices, faces = self._share(z_lo, z_hi)
        return self._source_of(vertices, faces), MeshContainment(vertices, faces).inside_mask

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
        # A triangle misses the range when all its corners lie below it or all above: a 2-bit
        # code per vertex (1 below, 2 above), one byte gathered per corner, and the corners'
        # codes and-ed (3 ms for the dragon; per-face lowest and highest z made once before
        # forking cost 20 ms that no process shared). np.compress and np.take(axis=0) select
        # rows of an (n, 3) array 5-8x faster than boolean or fancy indexing does.
        z = self.vertices[:, 2]
        below, above = z < z_lo, z > z_hi
        code = np.take(below.view(np.uint8) | (above.view(np.uint8) << 1), self.faces)  # (f, 3)
        faces = np.compress((code[:, 0] & code[:, 1] & code[:, 2]) == 0, self.faces, axis=0)
        keep = ~below & ~above
        keep[faces.ravel()] = True
        kept = np.flatnonzero(keep)
        kept = kept[np.argsort(z[kept])]  # ties in any order: the same points either way
        rank = np.empty(len(z), dtype=np.int64)
        rank[kept] = np.arange(len(kept))
        faces = rank[faces]
        lowest = np.minimum(np.minimum(faces[:, 0], faces[:, 1]), faces[:, 2])  # 3x faster than min(axis=1)
        return np.take(self.vertices, kept, axis=0), np.take(faces, np.argsort(lowest), axis=0)

    def layer_weights(self, grid) -> np.ndarray:
        """Vertices in each layer plus a constant, shape (n_layers,): its relative cost.

        A layer's sampling, containment and labelling grow with the triangles it cuts, which a
        scan's or a CAD export's vertices follow closely enough to balance the parts; counting
        vertices is one O(v) bincount, where exact per-slab triangle counts cost 22 ms of the
        dragon before any process could start. The constant (a quarter of the mean) stands
        for the work that does not grow with the triangles (the crop, the air, the graph).

        Examples
        --------
        >>> from gatekeeper.topology.layers import LayerGrid
        >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.1], [0, 0, 2.0]])  # three low corners, one apex
        >>> grid = LayerGrid.covering(np.array([[0, 0, 0], [1, 1, 2.0]]), 0.5, 1.0, 0.5)
        >>> MeshParts(v, np.array([[0, 1, 2], [0, 1, 3]]), 0.25, 0.25, (0.0, 1.0, 0.5)).layer_weights(grid).tolist()
        [3.3333333333333335, 0.3333333333333333, 1.3333333333333333]
        """
        layer = np.floor((self.vertices[:, 2] - grid.z0) / grid.layer_height_mm)
        np.clip(layer, 0, grid.n_layers - 1, out=layer)
        counts = np.bincount(layer.astype(np.intp), minlength=grid.n_layers).astype(np.float64)
        return counts + 0.25 * max(float(counts.mean()), 1.0)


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
        self.bounds_mm = vertex_bounds(parts.vertices)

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
