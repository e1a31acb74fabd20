"""The topology pipeline: a point source and a layer grid -> Mapper graphs, holes, empty space.

`run_topology` streams the layers bottom to top. For each layer it reads one slab of points,
rasterises it to a crop of the grid (the filled cells' bounding box plus one cell), labels the
8-connected components and counts their holes on the filled cells alone (a shell fills about
1 % of its crop at resin resolution), labels the air and joins it to the previous layer's air;
only the previous layer is kept. Nothing of the size of the whole voxel grid is allocated.

For a bare point cloud, the printed-solid view needs to know which air is enclosed, which is
known only once every layer has been seen: a second pass re-reads the layers that hold
enclosed air. With a mesh (`inside` given) the solid is filled | inside, in the first pass.
Either way the solid is the shell's components merged through the air regions filled in
(homology.fill_components), unless a region is only partly inside. A leaky print's openings
are located by a last pass over the layers whose inside air reaches the outside.

The first pass may be cut into runs of layers, one forked process each (`workers`, see
parallel.py): each run starts from the layer below it, and the runs' node columns, band
edges and air records are joined before the regions are solved, so the result is the one
pass's.
"""

from __future__ import annotations

import gc
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Callable, Literal

import numpy as np

from gatekeeper.results import EmptySpace, GraphSummary, HoleInfo, Leak
from gatekeeper.topology.empty_space import (AirLayer, AirRegions, AirStack, AirStats, air_stats, label_air,
                                             layer_candidates, leak_clusters, rank_openings)
from gatekeeper.topology.homology import (cells_to_image, euler_holes, euler_holes_cells, fill_components,
                                          hole_regions, label_cells, label_components)
from gatekeeper.topology.labelling import bounding_boxes, dilate8
from gatekeeper.topology.layers import LayerGrid, LayerRaster, rasterise_layer, slab_points
from gatekeeper.topology.mapper import CellLabels, LayerNodes, MapperGraph, band_edges, component_attributes

if TYPE_CHECKING:  # networkx is imported only when a graph is asked for
    import networkx as nx

__all__ = ["LayerGrid", "LayerView", "TopologyResult", "run_topology"]

InsideMask = Callable[[float, np.ndarray, np.ndarray], np.ndarray]

# Sparse kernels (work per filled cell) win while the filled cells are under 1/_SPARSE_SHARE of
# the crop; above that, the dense labelling passes (work per crop cell, in C) are cheaper.
# The sparse labelling also has a fixed cost (a sparse matrix and its connected components,
# ~0.4 ms) that a small crop never earns back: on the dragon's vertices at 0.2 / 0.4 mm (crops
# of ~26k cells, ~650 filled) ndimage.label took 0.04 s for the 500 layers, the sparse one 0.22 s.
_SPARSE_SHARE = 32
_SPARSE_MIN_CROP = 1 << 17


@dataclass
class LayerView:
    """One layer's rasters over the whole grid, for the report's slice view.

    Attributes
    ----------
    index : int
    z_mm : float
        Bottom of the layer, mm.
    x0, y0, xy_mm : float
        Corner of cell (0, 0) and the cell size, mm.
    filled_labels : ndarray, shape (ny, nx) int32
        0 empty, k = component k - 1 (the node (index, k - 1) of filled_graph).
    solid_labels : ndarray, shape (ny, nx) int32
        Likewise for the printed-solid view (solid_graph).
    hole_mask : ndarray, shape (ny, nx) bool
        Air enclosed in-layer by a filled component (its holes).
    air_outside, air_enclosed : ndarray, shape (ny, nx) bool
        Air of the outside region / of enclosed regions.
    inside_model : ndarray, shape (ny, nx) bool, or None
        The containment mask (None for a bare point cloud).
    leak_mask : ndarray, shape (ny, nx) bool
        Where inside air touches air that is not inside and reaches the outside: the wall's
        openings in this layer.
    """

    index: int
    z_mm: float
    x0: float
    y0: float
    xy_mm: float
    filled_labels: np.ndarray
    solid_labels: np.ndarray
    hole_mask: np.ndarray
    air_outside: np.ndarray
    air_enclosed: np.ndarray
    inside_model: np.ndarray | None
    leak_mask: np.ndarray


@dataclass
class TopologyResult:
    """Everything the analysis found; see run_topology.

    Attributes
    ----------
    grid : LayerGrid
    filled_table, solid_table : MapperGraph
        The shell view (filled cells) and the printed-solid view, as columns per layer.
    filled_graph, solid_graph : networkx.Graph
        The same graphs as networkx, built on first use (for the reports): nodes (layer,
        component) with attrs layer, component, z_mm, cells, bbox_mm [xmin, ymin, xmax, ymax],
        centroid_mm [x, y], holes, hole_sizes (list of HoleInfo or None), island (bool).
    empty_graph : networkx.Graph
        Built on first use: nodes (layer, k) per local air region with attrs layer, z_mm,
        cells, region (global air region, 0 = outside), outside, inside_model, centroid_mm.
    filled, solid : GraphSummary
    empty : EmptySpace
    thick_walls : bool
        Some filled cell has all six stack neighbours filled (walls at least three cells thick).
    points_read : int
        Points of the main pass's slabs (a point in an overlap band counts in both layers).
    """

    grid: LayerGrid
    filled_table: MapperGraph
    solid_table: MapperGraph
    filled: GraphSummary
    solid: GraphSummary
    empty: EmptySpace
    thick_walls: bool = False
    points_read: int = 0
    _source: object = field(default=None, repr=False)
    _inside: InsideMask | None = field(default=None, repr=False)
    _air: AirRegions | None = field(default=None, repr=False)

    @cached_property
    def filled_graph(self) -> nx.Graph:
        return self.filled_table.to_networkx()

    @cached_property
    def solid_graph(self) -> nx.Graph:
        return self.solid_table.to_networkx()

    @property
    def empty_graph(self) -> nx.Graph:
        return self._air.graph if self._air is not None else _no_graph()

    def empty_region_graph(self) -> nx.Graph:
        """The empty-space graph with each layer's air merged per global region (AirRegions.region_graph)."""
        return self._air.region_graph() if self._air is not None else _no_graph()

    def layer_view(self, i: int) -> LayerView:
        """Recompute layer i's rasters from the source, over the whole (ny, nx) grid.

        Notes
        -----
        O(cells of layer i's crop); for a leaky print also of layers i - 1 and i + 1, whose air
        shows the openings that face a layer below or above.

        Examples
        --------
        >>> from gatekeeper.topology.source import PointCloudSource
        >>> pts = np.array([[x, y, 0.0] for x in range(3) for y in range(3) if (x, y) != (1, 1)])
        >>> src = PointCloudSource(pts)
        >>> v = run_topology(src, LayerGrid.covering(src.bounds_mm, 1.0, 1.0, 0.5)).layer_view(0)
        >>> (int(v.filled_labels.max()), int(v.hole_mask.sum()), int(v.solid_labels.astype(bool).sum()))
        (1, 1, 8)
        """
        g = self.grid
        if not 0 <= i < g.n_layers:
            raise IndexError(f"layer {i} is not in 0..{g.n_layers - 1}")
        cur = _compute_layer(self._source, g, i, self._inside, leak_proxy=True)
        air = self._air
        regions = air.layer_regions(i, cur.air.n)

        def full(crop: np.ndarray, dtype) -> np.ndarray:
            out = np.zeros((g.ny, g.nx), dtype=dtype)
            if crop.size:
                r0, c0 = cur.raster.row0, cur.raster.col0
                h, w = crop.shape
                # The crop's margin may hang one cell over the grid's edge.
                rs, cs = max(0, -r0), max(0, -c0)
                re, ce = min(h, g.ny - r0), min(w, g.nx - c0)
                out[r0 + rs:r0 + re, c0 + cs:c0 + ce] = crop[rs:re, cs:ce]
            return out

        air_labels = cur.air.labels
        if air_labels.size:
            region_of_cell = regions[air_labels]  # (h, w); -1 on filled cells
            outside = full(region_of_cell == 0, bool)
            outside |= full(np.ones(air_labels.shape, bool), bool) == 0  # beyond the crop: margin air
            enclosed = full(region_of_cell > 0, bool)
        else:
            outside = np.ones((g.ny, g.nx), dtype=bool)
            enclosed = np.zeros((g.ny, g.nx), dtype=bool)
        solid = cur.raster.filled | _solid_extra(cur, regions, self._inside is not None)
        solid_labels, _ = label_components(solid)
        leak = np.zeros(cur.raster.filled.shape, dtype=bool)
        if self.empty.watertight is False and air_labels.size:
            near = [_compute_layer(self._source, g, j, self._inside, leak_proxy=True).air if 0 <= j < g.n_layers
                    else None for j in (i - 1, i + 1)]  # openings may face the layer below or above
            cand = layer_candidates(cur.air, near[0], near[1], g.n_layers)
            leak = cand & (region_of_cell == 0)
        dense = cur.dense_labels()
        hole_labels = hole_regions(dense)[0] if cur.n else np.zeros(dense.shape, np.int32)
        return LayerView(
            index=i, z_mm=g.layer_bottom(i), x0=g.x0, y0=g.y0, xy_mm=g.xy_mm,
            filled_labels=full(dense, np.int32), solid_labels=full(solid_labels, np.int32),
            hole_mask=full(hole_labels > 0, bool), air_outside=outside, air_enclosed=enclosed,
            inside_model=None if self._inside is None else full(cur.inside, bool), leak_mask=full(leak, bool),
        )


def _no_graph() -> "nx.Graph":
    import networkx as nx

    return nx.Graph()


@dataclass
class _Layer:
    """One layer's working state (a crop): its raster, components, holes and air."""

    raster: LayerRaster
    comp: CellLabels  # the filled components, as sparse cells
    holes: np.ndarray  # (n,) int64
    inside: np.ndarray | None  # (h, w) bool containment (mesh) or None
    air: AirLayer  # its .inside is what leak candidates are made from

    @property
    def origin(self) -> tuple[int, int]:
        return self.raster.row0, self.raster.col0

    @property
    def n(self) -> int:
        return self.comp.n

    def dense_labels(self) -> np.ndarray:
        """(h, w) int32 component labels (0 empty, k = component k - 1), made on demand."""
        return cells_to_image(self.comp.cells, self.comp.labels, self.raster.shape)


def _compute_layer(source, grid: LayerGrid, i: int, inside: InsideMask | None, homology: str = "euler",
                   leak_proxy: bool = False) -> _Layer:
    # A source that knows its cells (toolpaths, already rasterised on this grid) hands the
    # raster over; every other is read as points and rasterised here.
    direct = getattr(source, "layer_raster", None)
    raster = direct(grid, i) if direct is not None else None
    if raster is None:
        raster = rasterise_layer(slab_points(source, grid, i), grid, i)
    h, w = raster.shape
    # A layer of a shell fills a few per cent of its crop: components and Euler numbers are
    # computed on the filled cells alone; only the air needs a pass over the crop.
    cells = np.flatnonzero(raster.filled)
    if len(cells) * _SPARSE_SHARE > raster.filled.size or raster.filled.size < _SPARSE_MIN_CROP:
        # Well filled (a solid part, a coarse grid) or small: the dense C labelling is cheaper.
        dense, n = label_components(raster.filled)
        labels = dense.ravel()[cells].astype(np.int64) - 1
    else:
        labels, n = label_cells(cells, w)
    comp = CellLabels(cells, labels, n, raster.row0, raster.col0, w)
    if homology == "ripser":
        from gatekeeper.topology.persistence import ripser_holes

        holes = ripser_holes(cells_to_image(cells, labels, (h, w)), n)[1]
    else:
        holes = euler_holes_cells(cells, labels, n, w)
    air_labels, n_air = label_air(raster.filled, bool(holes.sum()), cells)
    mask = None
    if inside is not None:
        if raster.empty:
            mask = np.zeros((0, 0), dtype=bool)
        else:
            mask = np.asarray(inside(grid.layer_centre(i), grid.x_centres(raster.col0, w),
                                     grid.y_centres(raster.row0, h)), dtype=bool)
            if mask.shape != (h, w):
                raise ValueError(f"inside mask has shape {mask.shape}, expected (ny, nx) = {(h, w)}")
            mask = mask.copy()
            # The margin stands for all air beyond the crop, which is outside the model.
            mask[0] = mask[-1] = mask[:, 0] = mask[:, -1] = False
    # A bare point cloud has no containment; its in-layer enclosed air stands in for "inside"
    # when openings are to be located (only reported when the cloud is judged leaky).
    leak_basis = mask if mask is not None else (air_labels > 1 if leak_proxy else None)
    air = AirLayer(i, raster.row0, raster.col0, air_labels, n_air, leak_basis, cells)
    return _Layer(raster, comp, holes, mask, air)


def _solid_extra(layer: _Layer, regions: np.ndarray, mesh: bool) -> np.ndarray:
    """Air cells the printed solid adds to the filled ones: inside air (mesh) or enclosed air (cloud)."""
    if layer.raster.empty:
        return np.zeros((0, 0), dtype=bool)
    if mesh:
        return layer.inside & ~layer.raster.filled
    return regions[layer.air.labels] > 0


def _hole_infos(labels: np.ndarray, n: int, origin: tuple[int, int], grid: LayerGrid,
                with_bars: bool) -> list[list[HoleInfo]]:
    """Per component, its holes: cells, area (mm^2), centroid (mm), Ripser's bar when asked."""
    per_comp: list[list[HoleInfo]] = [[] for _ in range(n)]
    if n == 0:
        return per_comp
    holes, n_holes, owner = hole_regions(labels)
    if n_holes == 0:
        return per_comp
    rr, cc = np.nonzero(holes)
    lab = holes[rr, cc]
    cells = np.bincount(lab, minlength=n_holes + 1)
    mr = np.bincount(lab, weights=rr, minlength=n_holes + 1) / np.maximum(cells, 1)
    mc = np.bincount(lab, weights=cc, minlength=n_holes + 1) / np.maximum(cells, 1)
    r = grid.xy_mm
    slices = bounding_boxes(holes, n_holes) if with_bars else [None] * n_holes
    for j in range(1, n_holes + 1):
        birth = death = None
        if with_bars:
            from gatekeeper.topology.persistence import hole_bar

            ys, xs = slices[j - 1]
            sl = (slice(max(ys.start - 1, 0), ys.stop + 1), slice(max(xs.start - 1, 0), xs.stop + 1))
            ring = dilate8(holes[sl] == j) & (labels[sl] == owner[j - 1] + 1)
            bar = hole_bar(np.argwhere(ring))
            if bar is not None:
                birth, death = bar
        per_comp[owner[j - 1]].append(HoleInfo(
            area_mm2=float(cells[j] * r * r), cells=int(cells[j]),
            centroid_mm=[float(grid.x0 + (mc[j] + origin[1] + 0.5) * r), float(grid.y0 + (mr[j] + origin[0] + 0.5) * r)],
            birth=birth, death=death,
        ))
    return per_comp


def _add_layer_nodes(graph: MapperGraph, comp: CellLabels, holes, grid, i, persistence, with_bars,
                     dense: np.ndarray | None = None, shape=None, extra=None) -> None:
    sizes = None
    if persistence:
        if dense is None:
            dense = cells_to_image(comp.cells, comp.labels, shape)
        sizes = _hole_infos(dense, comp.n, (comp.row0, comp.col0), grid, with_bars)
    graph.set_layer(i, component_attributes(comp, grid, i, holes, sizes, extra))


def _solid_layer(cur: _Layer, stats: AirStats, fill: np.ndarray | None, graph: MapperGraph, grid: LayerGrid, i: int,
                 persistence: bool) -> CellLabels:
    """Add layer i's printed-solid nodes to `graph`; returns its components for the edges.

    fill: which local air regions become solid (cloud: the enclosed ones), or None for a mesh,
    where a region is filled when all its cells are inside. When that rule cannot describe the
    solid (inside cells in the margin's region, a region partly inside) or hole sizes are asked
    for, the solid image is labelled densely instead.
    """
    air, comp = cur.air, cur.comp
    dense_needed = persistence
    if fill is None:
        fill = np.zeros(air.n + 1, dtype=bool)
        if air.n > 1:
            fill[2:] = (stats.inside[1:] == stats.cells[1:]) & (stats.cells[1:] > 0)
            partly = (stats.inside[1:] > 0) & ~fill[2:]
            dense_needed |= bool(partly.any())
        dense_needed |= bool(stats.inside[0] > 0)
    if not dense_needed:
        if not fill.any():
            _add_layer_nodes(graph, comp, cur.holes, grid, i, False, False)
            return comp
        labels, n, holes, region_comp = fill_components(comp.cells, comp.labels, comp.n, cur.holes, comp.width,
                                                        air.labels, fill)
        # Nothing merged (fill_components hands back the shell's labels): the same components,
        # so the shell's counts and extents carry over (the filled-in air is added as `extra`).
        same = labels is comp.labels
        solid = CellLabels(comp.cells, labels, n, comp.row0, comp.col0, comp.width, _sums=comp._sums if same else None)
        k = np.flatnonzero(fill)
        extra = tuple(np.bincount(region_comp[k], weights=w[k - 1], minlength=n)
                      for w in (stats.cells, stats.sum_r, stats.sum_c))
        _add_layer_nodes(graph, solid, holes, grid, i, False, False, extra=(extra[0].astype(np.int64),) + extra[1:])
        return solid
    if cur.inside is not None:
        image = cur.raster.filled | cur.inside
    else:
        image = cur.raster.filled | fill[air.labels]
    labels, n = label_components(image)
    solid = CellLabels.from_image(labels, cur.raster.row0, cur.raster.col0, n, keep_dense=True)
    _add_layer_nodes(graph, solid, euler_holes(labels, n), grid, i, persistence, False, dense=labels)
    return solid


def _add_band_edges(graph: MapperGraph, prev_band, nx_cells, lower: CellLabels, upper: CellLabels, i) -> None:
    graph.set_edges(i, band_edges(prev_band, nx_cells, lower, upper))


class _ThickWalls:
    """Looks for one filled cell whose six stack neighbours are all filled (a wall >= 3 cells thick)."""

    def __init__(self):
        self.found = False
        self._window: list[LayerRaster] = []

    def push(self, raster: LayerRaster) -> None:
        if self.found:
            return
        self._window = (self._window + [raster])[-3:]
        if len(self._window) < 3:
            return
        below, mid, above = self._window
        f = mid.filled
        if f.size == 0 or below.empty or above.empty:
            return
        core = f.copy()
        core[1:-1, 1:-1] &= f[:-2, 1:-1] & f[2:, 1:-1] & f[1:-1, :-2] & f[1:-1, 2:]
        core[0] = core[-1] = core[:, 0] = core[:, -1] = False
        flat = np.flatnonzero(core)
        if not len(flat):
            return
        rr, cc = np.divmod(flat, f.shape[1])
        rr, cc = rr + mid.row0, cc + mid.col0

        def filled_at(r: LayerRaster) -> np.ndarray:
            lr, lc = rr - r.row0, cc - r.col0
            ok = (lr >= 0) & (lr < r.filled.shape[0]) & (lc >= 0) & (lc < r.filled.shape[1])
            out = np.zeros(len(rr), dtype=bool)
            out[ok] = r.filled[lr[ok], lc[ok]]
            return out

        self.found = bool(np.any(filled_at(below) & filled_at(above)))


def run_topology(source, grid: LayerGrid, *, inside: InsideMask | None = None,
                 homology: Literal["euler", "ripser"] = "euler", persistence: bool = False,
                 progress: Callable[[int, int], None] | None = None, workers: int = 1,
                 parts=None) -> TopologyResult:
    """Analyse the printed topology of a point source, layer by layer.

    Parameters
    ----------
    source : PointSource
        ``points_in(z_lo, z_hi) -> (k, 3)`` mm; read once per layer, in order. Two later
        passes re-read only some layers: a bare cloud's layers holding enclosed air (for the
        solid view), and a leaky print's layers around its openings (to locate them).
    grid : LayerGrid
        Usually ``LayerGrid.covering(source.bounds_mm, r, dz, o)``.
    inside : callable or None
        ``inside(z_mm, xs_mm (w,), ys_mm (h,)) -> (h, w) bool``: cell centres inside the model
        (a mesh's containment, e.g. MeshContainment.inside_mask). None for a bare point cloud.
    homology : "euler" or "ripser"
        How holes are counted: the linear-time Euler number, or Ripser per component (the
        paper's way; identical counts, much slower).
    persistence : bool
        Attach, per component, its holes' cells, area_mm2 and centroid (HoleInfo); with
        homology="ripser" also the hole's Ripser bar (birth, death in cells).
    progress : callable or None
        ``progress(layers_done, layers_total)`` after each layer of the main pass.
    workers : int
        Processes for the main pass (parallel.py): > 1 cuts the layers into that many parts of
        about equal work (by ``layer_weights(grid)`` of `parts` or of the source, when it has
        one) and forks a process per part but the first. Only call it with > 1 from a process
        with a single thread (parallel.usable_workers). The result is the same for any number.
    parts : object or None
        With workers > 1, where each part reads its layers: ``parts.restricted(z_lo, z_hi) ->
        (source, inside)`` for the slabs within [z_lo, z_hi) (a mesh: only the triangles
        crossing it, so each process builds its own share of the sampling and containment
        indexes), and optionally ``parts.layer_weights(grid) -> (n_layers,)`` costs. None: each
        part reads `source` and `inside` themselves (shared with the children by fork).
        `source` and `inside` still serve the later passes (solid, openings, layer views).

    Returns
    -------
    TopologyResult

    Notes
    -----
    O(points + cells of the layer crops) time, the crops' bounding boxes being each layer's
    filled extent plus one cell; memory: two layers' crops and a few numbers per component and
    air region. Watertightness: with `inside`, the print leaks when inside air belongs to the
    outside region. Without it (a bare cloud): watertight when enclosed air exists; with none,
    undetermined (None) when no wall is three cells thick (a thin plate or shell cannot be told
    from a leaky one); with thick walls, leaky when some layer encloses air in-layer that escapes
    through the stack (a cavity with an opening), and watertight when no layer encloses any
    air (the part is solid material through and through, nothing to leak).

    Examples
    --------
    A ring of 8 points on one layer: one body, one hole; its middle is open to the air above
    and below, so the solid keeps the hole and no air is enclosed.

    >>> from gatekeeper.topology.source import PointCloudSource
    >>> pts = np.array([[x, y, 0.0] for x in range(3) for y in range(3) if (x, y) != (1, 1)])
    >>> src = PointCloudSource(pts)
    >>> res = run_topology(src, LayerGrid.covering(src.bounds_mm, 1.0, 1.0, 0.5))
    >>> (res.filled.bodies, res.filled.holes, res.solid.holes, res.empty.enclosed_regions)
    (1, 1, 1, 0)
    """
    if homology not in ("euler", "ripser"):
        raise ValueError(f"homology must be 'euler' or 'ripser', not {homology!r}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    with _cyclic_gc_paused():
        return _run_topology(source, grid, inside, homology, persistence, progress, workers, parts)


@contextmanager
def _cyclic_gc_paused():
    """Pause Python's cyclic garbage collector for the block (restored after, whatever happens).

    A fine job builds 10^5 small lists and dicts (node columns as lists, the summary's nested
    dicts, pydantic's models): each allocation burst triggers a collection that walks every
    tracked object of the process: the dragon's vertices at 0.2 / 0.4 mm (41,875 nodes) took
    0.48 s to summarise with the collector running and 0.13 s without. Nothing made here forms
    a reference cycle, so reference counting frees it all the same; the collector resumes after.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _run_topology(source, grid: LayerGrid, inside: InsideMask | None, homology: str, persistence: bool,
                  progress: Callable[[int, int], None] | None, workers: int, parts) -> TopologyResult:
    mesh = inside is not None
    passes = _first_pass_parts(source, grid, inside, homology, persistence, progress, workers, parts)
    filled_graph, solid_graph, stack = _merge_passes(passes, grid)
    layer_air = [n for p in passes for n in p.layer_air]
    thick_found = any(p.thick for p in passes)
    points_read = sum(p.points for p in passes)
    air = stack.finish()

    filled = filled_graph.summary()
    if mesh:
        solid = solid_graph.summary()
    else:
        changed = [i for i in range(grid.n_layers) if layer_air[i] > 1
                   and np.any(air.layer_regions(i, layer_air[i])[2:] > 0)]
        if changed:
            solid_graph = _solid_pass(source, grid, air, filled_graph, persistence, changed)
            solid = solid_graph.summary(reuse=filled, changed=set(changed))
        else:  # no enclosed air anywhere: the printed solid is the shell
            solid_graph = filled_graph.copy()
            solid = filled.model_copy()

    if mesh:
        watertight: bool | None = air.inside_air_outside == 0
        voids = int(np.count_nonzero(~air.region_inside_model[1:]))
    else:
        voids = 0
        if air.enclosed_regions > 0:
            watertight = True
        elif not thick_found:
            watertight = None
        else:
            watertight = max(layer_air, default=1) == 1
    leaks = []
    if watertight is False:
        air.leaks = _openings(source, grid, inside, air)
        leaks = [Leak(layer=l, z_mm=grid.layer_bottom(l), x_mm=round(x, 3), y_mm=round(y, 3)) for l, x, y, _ in air.leaks]
    empty = EmptySpace(
        regions=air.n_regions, enclosed_regions=air.enclosed_regions, enclosed_voids=voids,
        inside_method="mesh" if mesh else "point-cloud", watertight=watertight, leaks=leaks,
        nodes=air.n_nodes, edges=air.n_edges,
    )
    return TopologyResult(grid=grid, filled_table=filled_graph, solid_table=solid_graph,
                          filled=filled, solid=solid, empty=empty, thick_walls=thick_found, points_read=points_read,
                          _source=source, _inside=inside, _air=air)


@dataclass
class _Pass:
    """The first pass over layers first..stop-1: their nodes, edges, air and counts (see _first_pass)."""

    first: int
    stop: int
    filled_layers: list
    filled_edges: list  # filled_edges[j] joins layers first + j - 1 and first + j
    solid_layers: list | None  # None for a bare cloud (its solid is made after the pass)
    solid_edges: list | None
    air: AirStack
    layer_air: list[int]
    thick: bool
    points: int

    # Sent from a forked part to its parent: the columns of every layer packed into a few arrays.
    def __getstate__(self) -> dict:
        from gatekeeper.topology.parallel import pack_ragged

        state = dict(self.__dict__)
        for name in ("filled_layers", "solid_layers"):
            layers = state[name]
            if layers is not None:
                state[name] = ([(n.layer, n.z_mm, n.hole_sizes) for n in layers],
                               [pack_ragged([getattr(n, column) for n in layers]) for column in _NODE_COLUMNS])
        for name in ("filled_edges", "solid_edges"):
            if state[name] is not None:
                state[name] = pack_ragged(state[name])
        return state

    def __setstate__(self, state: dict) -> None:
        from gatekeeper.topology.parallel import unpack_ragged

        for name in ("filled_layers", "solid_layers"):
            if state[name] is not None:
                heads, packed = state[name]
                columns = [unpack_ragged(p) for p in packed]
                state[name] = [LayerNodes(layer, z, *values, hole_sizes=sizes)
                               for (layer, z, sizes), *values in zip(heads, *columns)]
        for name in ("filled_edges", "solid_edges"):
            if state[name] is not None:
                state[name] = unpack_ragged(state[name])
        self.__dict__.update(state)


_NODE_COLUMNS = ("cells", "bbox_mm", "centroid_mm", "holes")  # LayerNodes' arrays, in its field order


def _first_pass_parts(source, grid: LayerGrid, inside, homology, persistence, progress, workers, parts) -> list[_Pass]:
    """The first pass, in one process or split by layers over `workers` forked processes."""
    n = grid.n_layers
    plan = [(0, n)]
    if workers > 1:
        from gatekeeper.topology.parallel import plan_parts

        weigh = getattr(parts if parts is not None else source, "layer_weights", None)
        weights = np.asarray(weigh(grid), dtype=np.float64) if weigh is not None else np.ones(n)
        plan = plan_parts(weights, workers, seed=_seed_layers(n, inside is not None))

    def work(k: int, tick: Callable[[], None]) -> _Pass:
        first, stop = plan[k]
        src, ins = source, inside
        if parts is not None:
            seeds = _seed_layers(first, inside is not None)
            src, ins = parts.restricted(grid.slab(first - seeds)[0], grid.slab(stop - 1)[1])
            if (ins is None) != (inside is None):
                raise ValueError("parts.restricted must give an inside mask exactly when the analysis has one")
        return _first_pass(src, grid, ins, homology, persistence, first, stop, tick)

    if len(plan) == 1:
        done = [0]

        def tick() -> None:
            done[0] += 1
            if progress is not None:
                progress(done[0], n)
        return [work(0, tick)]
    from gatekeeper.topology.parallel import run_forked

    return run_forked(work, len(plan), None if progress is None else (lambda d: progress(min(d, n), n)))


def _seed_layers(first: int, mesh: bool) -> int:
    """Layers below `first` a part recomputes: the one below for its edges and air joins, and
    for a bare cloud one more, so the thick-wall window (three layers) centred on it is seen."""
    return min(first, 1 if mesh else 2)


def _first_pass(source, grid: LayerGrid, inside, homology: str, persistence: bool, first: int, stop: int,
                tick: Callable[[], None]) -> _Pass:
    """Stream layers first..stop-1 (after the seed layers below them, whose nodes are not kept)."""
    mesh = inside is not None
    # Only layers first..stop-1 are kept (and the seeds written): no empty columns for the rest.
    filled_graph = MapperGraph([None] * grid.n_layers, [None] * grid.n_layers)
    solid_graph = MapperGraph([None] * grid.n_layers, [None] * grid.n_layers)
    stack = AirStack(grid, inside_is_model=mesh)
    thick = _ThickWalls()
    prev: _Layer | None = None
    prev_solid: CellLabels | None = None
    layer_air: list[int] = []  # local air regions per layer (> 1: air enclosed in-layer)
    points = 0
    for i in range(first - _seed_layers(first, mesh), stop):
        own = i >= first
        cur = _compute_layer(source, grid, i, inside, homology)
        if own:
            _add_layer_nodes(filled_graph, cur.comp, cur.holes, grid, i, persistence, homology == "ripser",
                             shape=cur.raster.shape)
            if prev is not None:
                _add_band_edges(filled_graph, prev.raster.band_up, grid.nx, prev.comp, cur.comp, i)
        stats = air_stats(cur.air)
        if own:
            stack.push(cur.air, stats)
            layer_air.append(cur.air.n)
            points += cur.raster.points
        elif i == first - 1:
            stack.seed(cur.air)
        if mesh:
            s_comp = _solid_layer(cur, stats, None, solid_graph, grid, i, persistence)
            if prev_solid is not None and own:
                if prev_solid.same_components(prev.comp) and s_comp.same_components(cur.comp):
                    solid_graph.set_edges(i, filled_graph.edges[i])  # the same labels read at the same cells
                else:
                    _add_band_edges(solid_graph, prev.raster.band_up, grid.nx, prev_solid, s_comp, i)
            prev_solid = s_comp
        else:
            thick.push(cur.raster)
        prev = cur
        if own:
            tick()

    def edges(graph: MapperGraph) -> list:  # layer 0 has no layer below: no edges
        return [e if e is not None else np.zeros((0, 2), np.int64) for e in graph.edges[first:stop]]

    solid = (solid_graph.layers[first:stop], edges(solid_graph)) if mesh else (None, None)  # a cloud's comes later
    return _Pass(first, stop, filled_graph.layers[first:stop], edges(filled_graph), *solid, stack, layer_air,
                 thick.found, points)


def _merge_passes(passes: list[_Pass], grid: LayerGrid) -> tuple[MapperGraph, MapperGraph, AirStack]:
    """Join the parts of a split first pass into the whole stack's graphs and air."""
    filled, solid = MapperGraph.for_grid(grid), MapperGraph.for_grid(grid)
    for p in passes:
        filled.layers[p.first:p.stop], filled.edges[p.first:p.stop] = p.filled_layers, p.filled_edges
        if p.solid_layers is not None:
            solid.layers[p.first:p.stop], solid.edges[p.first:p.stop] = p.solid_layers, p.solid_edges
    stack = passes[0].air
    for p in passes[1:]:
        stack.extend(p.air)
    return filled, solid, stack


def _openings(source, grid: LayerGrid, inside: InsideMask | None, air: AirRegions) -> list:
    """Where inside air meets air that is not inside and reaches the outside (a leaky print).

    Re-reads the layers whose inside air (a bare cloud: in-layer enclosed air) belongs to the
    outside region, and their neighbours, a window of three at a time; the first pass's local
    labels name the same regions, so each cluster's region is known without a new union-find.
    """
    proxy = inside is None
    layers = air.leaky_layers(proxy)
    window: dict[int, AirLayer] = {}

    def get(j: int) -> AirLayer | None:
        if not 0 <= j < grid.n_layers:
            return None
        if j not in window:
            window[j] = _compute_layer(source, grid, j, inside, leak_proxy=True).air
        return window[j]

    clusters = []
    for i in layers:
        for j in [j for j in window if j < i - 1]:
            del window[j]
        cur = get(i)
        candidates = layer_candidates(cur, get(i - 1), get(i + 1), grid.n_layers)
        regions = air.layer_regions(i, cur.n)
        clusters += [c for c in leak_clusters(cur, candidates, grid) if regions[c[4]] == 0]
    return rank_openings(clusters, grid)


def _solid_pass(source, grid: LayerGrid, air: AirRegions, filled_graph: MapperGraph, persistence: bool,
                changed: list[int]) -> MapperGraph:
    """Second pass for a bare cloud: the solid is filled | enclosed air, now that regions are known.

    Only the `changed` layers (those holding enclosed air) differ from the shell: their nodes are
    replaced, and the edges to their neighbours re-read, which needs the neighbours' labels
    too. Every other layer keeps the filled graph's nodes and edges.
    """
    graph = filled_graph.copy()
    changed_set = set(changed)
    needed = sorted({j for i in changed for j in (i - 1, i, i + 1) if 0 <= j < grid.n_layers})
    state: dict[int, tuple[CellLabels, np.ndarray]] = {}
    for i in needed:
        cur = _compute_layer(source, grid, i, None)
        comp = cur.comp
        if i in changed_set:
            regions = air.layer_regions(i, cur.air.n)
            fill = regions > 0
            fill[:2] = False  # filled cells and the margin's air never fill in
            comp = _solid_layer(cur, air_stats(cur.air), fill, graph, grid, i, persistence)
        # else: the first pass's labelling, so the same node names
        state[i] = (comp, cur.raster.band_up)
        below = state.get(i - 1)
        # A replaced layer's labels changed: its edges to both neighbours are read again.
        if below is not None and (i in changed_set or i - 1 in changed_set):
            _add_band_edges(graph, below[1], grid.nx, below[0], comp, i)
    return graph

