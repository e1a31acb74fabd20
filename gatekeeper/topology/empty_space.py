"""Empty space: air regions of the layer stack, enclosed air, watertightness and leaks.

The grid is padded by one cell around and one layer below and above; air is every cell that
is not filled. Air connects in-layer with 4-connectivity and between layers where the same
cell is air in both (6-connectivity in the stack). Outside air is the region touching the
padding; enclosed air is any other region (docs/topology.md).

The stack is streamed: each layer's air is labelled in its crop (local label 1 is the crop's
margin, which stands for all the layer's air beyond the crop and is always outside air: it
reaches the padding around the grid), consecutive layers are joined through the cells that are
air in both, and a union-find over all layers' local labels (a sparse graph solved once at the
end) gives the global regions. Only the previous layer's labels are kept.

With an `inside` mask (a mesh), inside air that belongs to the outside region is a leak; the
leak is reported where the wall is open: clusters of inside-air cells that touch, in-layer or
across a layer, air that is not inside (`layer_candidates`, `leak_clusters`, `rank_openings`,
run by the pipeline only over the layers of a print already found leaky).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from itertools import repeat
from typing import TYPE_CHECKING

import numpy as np

from gatekeeper.topology.homology import label_cells
from gatekeeper.topology.labelling import graph_components, label

if TYPE_CHECKING:  # networkx is imported only when a graph is asked for
    import networkx as nx

__all__ = ["AirLayer", "AirStats", "air_stats", "label_air", "vertical_pairs", "AirStack", "AirRegions", "MAX_LEAKS"]

MAX_LEAKS = 8  # a handful of positions, biggest first: enough to find every opening of a normal part
_CLUSTERS_PER_LAYER = 32  # candidates kept per layer before the global ranking
# Row-run air labelling wins on crops of more than ~64k cells that are sparsely filled (a resin
# shell: 3-4x faster than ndimage.label on 1-3 M cell crops); below that its fixed cost loses.
_RUN_MIN_CELLS = 1 << 16
_RUN_SHARE = 16


@dataclass
class AirLayer:
    """One layer's air in its crop.

    Attributes
    ----------
    index : int
    row0, col0 : int
        Grid cell of labels[0, 0].
    labels : ndarray, shape (h, w) int32
        0 = filled, 1 = the margin's region (and every air cell beyond the crop), 2.. = air
        enclosed within the layer (the holes of its components). (0, 0) for a layer with no
        points, which is all margin air.
    n : int
        Local air regions (>= 1).
    inside : ndarray, shape (h, w) bool, or None
        Cell centres inside the model (mesh containment); None for a bare point cloud.
    cells : ndarray, shape (k,) int64, or None
        Sorted flat crop indices of the filled cells (labels == 0); derived when not given.
    """

    index: int
    row0: int
    col0: int
    labels: np.ndarray
    n: int
    inside: np.ndarray | None = None
    cells: np.ndarray | None = None

    def __post_init__(self):
        if self.cells is None:
            self.cells = np.flatnonzero(self.labels == 0) if self.labels.size else np.zeros(0, np.int64)

    def grid_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) in grid coordinates of the filled cells, each shape (k,)."""
        if not self.labels.size:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        r, c = np.divmod(self.cells, self.labels.shape[1])
        return r + self.row0, c + self.col0

    def label_at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Local air label at grid cells (rows, cols): 0 filled, 1 beyond the crop (margin air)."""
        out = np.ones(len(rows), dtype=np.int64)
        if self.labels.size:
            h, w = self.labels.shape
            r, c = rows - self.row0, cols - self.col0
            ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            out[ok] = self.labels.ravel()[(r * w + c)[ok]]  # a 1-D gather is cheaper than a 2-D one
        return out


def label_air(filled: np.ndarray, has_holes: bool = True, cells: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """4-connected air regions of a layer crop whose outer ring is air.

    Parameters
    ----------
    filled : ndarray, shape (h, w) bool
    has_holes : bool
        False when the layer's components are known to enclose no hole: then all air is the
        margin region and no labelling is needed.
    cells : ndarray, shape (k,) int64, or None
        Sorted flat indices of the filled cells, when known: a large, sparsely filled crop is
        then labelled as row runs of air (`_label_air_runs`), not cell by cell.

    Returns
    -------
    labels : ndarray, shape (h, w) int32
        0 filled, 1 the margin's region, 2.. enclosed in-layer air.
    n : int

    Notes
    -----
    O(h w) for the dense labelling; the output is one O(h w) fill either way. Raster order
    puts the margin's corner first, so it gets label 1.

    Examples
    --------
    >>> ring = np.zeros((5, 5), dtype=bool); ring[1:4, 1:4] = True; ring[2, 2] = False
    >>> labels, n = label_air(ring)
    >>> (n, int(labels[2, 2]), int(labels[0, 0]))
    (2, 2, 1)
    """
    if filled.size == 0:
        return np.zeros((0, 0), dtype=np.int32), 1
    if not has_holes:
        return (~filled).view(np.uint8).astype(np.int32), 1
    h, w = filled.shape
    if cells is not None and filled.size >= _RUN_MIN_CELLS and (len(cells) + h) * _RUN_SHARE < filled.size:
        r, c = np.divmod(cells[[0, -1]], w) if len(cells) else (np.array([1, 1]), np.array([1, 1]))
        ring_clear = not len(cells) or (r[0] > 0 and r[1] < h - 1 and not np.any(cells % w == 0)
                                        and not np.any(cells % w == w - 1))
        if ring_clear:
            return _label_air_runs(cells, h, w)
    return label(~filled, 4)


def _label_air_runs(cells: np.ndarray, h: int, w: int) -> tuple[np.ndarray, int]:
    """label_air on row runs: the air of each row comes in runs between filled cells; runs of
    consecutive rows that overlap in columns are 4-connected, and a sparse connected-components
    pass over the runs gives the regions, numbered in raster order of their first run (the
    numbering of ndimage.label). O(k log k + h) for k filled cells, plus the O(h w) fill.
    Needs an outer ring of air (a run never wraps to the next row).
    """
    from scipy.sparse import coo_matrix  # only large sparse crops come here: the import pays
    from scipy.sparse.csgraph import connected_components

    row_start = np.arange(h, dtype=np.int64) * w
    gap_after = np.ones(len(cells), dtype=bool)
    gap_after[:-1] = cells[1:] != cells[:-1] + 1
    gap_before = np.ones(len(cells), dtype=bool)
    gap_before[1:] = gap_after[:-1]
    # Disjoint, raster-ordered runs: sorted starts and sorted stops pair up.
    starts = np.sort(np.concatenate([row_start, cells[gap_after] + 1]))
    stops = np.sort(np.concatenate([row_start + w, cells[gap_before]]))
    m = len(starts)
    # The runs of the next row that overlap run j in columns are a contiguous range [lo, hi).
    lo = np.searchsorted(stops, starts + w, side="right")
    hi = np.maximum(np.searchsorted(starts, stops + w, side="left"), lo)
    count = hi - lo
    src = np.repeat(np.arange(m), count)
    dst = np.arange(len(src)) - np.repeat(np.cumsum(count) - count - lo, count)
    n, comp = connected_components(coo_matrix((np.ones(len(src), np.int8), (src, dst)), shape=(m, m)),
                                   directed=False)
    first = np.full(n, m, dtype=np.int64)
    np.minimum.at(first, comp, np.arange(m))
    rank = np.empty(n, dtype=np.int32)
    rank[np.argsort(first, kind="stable")] = np.arange(1, n + 1, dtype=np.int32)
    # Alternate air runs and filled stretches (zero-length between rows) and fill in one go.
    values = np.zeros(2 * m, dtype=np.int32)
    values[0::2] = rank[comp]
    lengths = np.zeros(2 * m, dtype=np.int64)
    lengths[0::2] = stops - starts
    lengths[1:-1:2] = starts[1:] - stops[:-1]
    return np.repeat(values, lengths).reshape(h, w), int(n)


def _in_box(layer: AirLayer, box: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(air, inside air) of the layer placed in a larger box, bool; beyond its crop: air, not inside."""
    r0, c0, h, w = box
    air = np.ones((h, w), dtype=bool)
    inside = np.zeros((h, w), dtype=bool)
    if layer.labels.size:
        sl = (slice(layer.row0 - r0, layer.row0 - r0 + layer.labels.shape[0]),
              slice(layer.col0 - c0, layer.col0 - c0 + layer.labels.shape[1]))
        air[sl] = layer.labels > 0
        if layer.inside is not None:
            inside[sl] = layer.inside
    return air, inside & air


def _union_box(a: AirLayer, b: AirLayer) -> tuple[int, int, int, int]:
    boxes = [(x.row0, x.col0, x.row0 + x.labels.shape[0], x.col0 + x.labels.shape[1]) for x in (a, b) if x.labels.size]
    r0 = min(t[0] for t in boxes)
    c0 = min(t[1] for t in boxes)
    return r0, c0, max(t[2] for t in boxes) - r0, max(t[3] for t in boxes) - c0


def _crop_of(layer: AirLayer, box, mask: np.ndarray) -> np.ndarray:
    """The part of a box-sized mask that lies over the layer's crop."""
    r0, c0, _, _ = box
    h, w = layer.labels.shape
    return mask[layer.row0 - r0:layer.row0 - r0 + h, layer.col0 - c0:layer.col0 - c0 + w]


def vertical_pairs(lower: AirLayer, upper: AirLayer, method: str = "auto") -> np.ndarray:
    """Distinct (lower local label, upper local label) pairs of air regions that share a cell.

    Parameters
    ----------
    lower, upper : AirLayer
        Consecutive layers.
    method : "auto", "sparse" or "dense"
        Read only next to filled cells, or every cell of the two crops' union box; "auto" picks
        by how filled the layers are. Both give the same pairs.

    Returns
    -------
    ndarray, shape (m, 2) int64
        Always includes (1, 1): the margins meet in the padding around the grid.

    Notes
    -----
    O(k) for k filled cells in the two layers, or O(cells of the union of the two crops) when
    the layers are well filled; pairs are de-duplicated with a bincount when the label product
    is small, else with a sort.

    Examples
    --------
    >>> a = AirLayer(0, 0, 0, np.array([[1, 1, 1], [1, 2, 1], [1, 1, 1]], dtype=np.int32), 2)
    >>> b = AirLayer(1, 0, 0, np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.int32), 1)
    >>> vertical_pairs(a, b).tolist()
    [[1, 1]]
    """
    frame = np.array([[1, 1]], dtype=np.int64)
    if lower.n == 1 and upper.n == 1:
        return frame
    # Two regions that share a cell share one next to a filled cell of either layer: their
    # overlap is bounded (one of them is enclosed air), and where it ends one label changes,
    # which between two air cells only happens across a filled one. So only the filled cells
    # and their 4-neighbours are read: O(k) for a thin shell, not O(crop).
    box = _union_box(lower, upper)
    well_filled = 10 * (len(lower.cells) + len(upper.cells)) > box[2] * box[3] // 4
    if method == "dense" or (method == "auto" and well_filled):
        return _dense_pairs(lower, upper, box)  # well filled: one pass over the box is cheaper
    rows, cols = [], []
    for layer in (lower, upper):
        r, c = layer.grid_cells()
        for dr, dc in ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)):
            rows.append(r + dr)
            cols.append(c + dc)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    a = lower.label_at(rows, cols)
    b = upper.label_at(rows, cols)
    both = (a > 0) & (b > 0)
    av, bv = a[both], b[both]
    span = upper.n + 1
    if (lower.n + 1) * span <= 1 << 22:
        key = np.flatnonzero(np.bincount(av * span + bv, minlength=(lower.n + 1) * span))
    else:
        key = np.unique(av * span + bv)
    pairs = np.column_stack(np.divmod(key[key != span + 1], span))  # (1, 1) is `frame`
    return np.concatenate([frame, pairs]).astype(np.int64)


def _dense_pairs(lower: AirLayer, upper: AirLayer, box) -> np.ndarray:
    """vertical_pairs by reading every cell of the union box (for well-filled layers)."""
    a = _box_labels(lower, box)
    b = _box_labels(upper, box)
    sel = ((a > 1) | (b > 1)) & (a > 0) & (b > 0)
    av, bv = a[sel].astype(np.int64), b[sel].astype(np.int64)
    span = upper.n + 1
    if (lower.n + 1) * span <= 1 << 22:
        key = np.flatnonzero(np.bincount(av * span + bv, minlength=(lower.n + 1) * span))
    else:
        key = np.unique(av * span + bv)
    pairs = np.column_stack(np.divmod(key[key != span + 1], span))
    return np.concatenate([np.array([[1, 1]], dtype=np.int64), pairs]).astype(np.int64)


def _box_labels(layer: AirLayer, box) -> np.ndarray:
    """The layer's air labels in a larger box, int32; beyond its crop: 1 (margin air)."""
    r0, c0, h, w = box
    labels = np.ones((h, w), dtype=np.int32)
    if layer.labels.size:
        labels[layer.row0 - r0:layer.row0 - r0 + layer.labels.shape[0],
               layer.col0 - c0:layer.col0 - c0 + layer.labels.shape[1]] = layer.labels
    return labels


@dataclass
class AirStats:
    """Per local air region of one layer (index k - 1 for label k; the margin's entries are 0,
    AirStack fills them in by difference): cells, sums of grid rows and columns, inside cells."""

    cells: np.ndarray  # (n,) int64
    sum_r: np.ndarray  # (n,) float
    sum_c: np.ndarray  # (n,) float
    inside: np.ndarray  # (n,) int64; the margin's entry is exact (inside air beyond the others)


def air_stats(air: AirLayer) -> AirStats:
    """Cells, coordinate sums and inside cells of a layer's enclosed air regions.

    Notes
    -----
    O(k) for the k filled cells (enclosed air is read as runs between them), plus one read of
    the inside mask over the runs' span when there is one.

    Examples
    --------
    >>> labels = np.array([[1, 1, 1, 1], [1, 0, 0, 1], [1, 0, 2, 0], [1, 0, 0, 0]], dtype=np.int32)
    >>> st = air_stats(AirLayer(0, 0, 0, np.pad(labels, ((0, 1), (0, 1)), constant_values=1), 2))
    >>> (st.cells.tolist(), st.sum_r.tolist(), st.sum_c.tolist())
    ([0, 1], [0.0, 2.0], [0.0, 2.0])
    """
    n = air.n
    cells = np.zeros(n, dtype=np.int64)
    sum_r = np.zeros(n)
    sum_c = np.zeros(n)
    inside = np.zeros(n, dtype=np.int64)
    labels = air.labels
    if labels.size and n > 1:
        # Enclosed air never reaches the crop's border, so in every row it comes in runs between
        # two filled cells that follow each other in raster order: the runs, hence the areas
        # and coordinate sums, are read off the sorted filled cells, O(k).
        w = labels.shape[1]
        f = air.cells
        gap = np.flatnonzero((np.diff(f) > 1) & (f[1:] // w == f[:-1] // w))
        start, stop = f[gap] + 1, f[gap + 1]  # flat [start, stop) of each air run
        lab = labels.ravel()[start].astype(np.int64)
        enclosed = lab > 1
        start, stop, lab = start[enclosed], stop[enclosed], lab[enclosed] - 1
        length = stop - start
        row, col = np.divmod(start, w)
        cells += np.bincount(lab, weights=length, minlength=n).astype(np.int64)
        sum_r += np.bincount(lab, weights=length * (row + air.row0), minlength=n)
        sum_c += np.bincount(lab, weights=length * (col + air.col0) + length * (length - 1) / 2, minlength=n)
        if air.inside is not None and len(start):
            # Inside cells per run by one reduceat over [start, stop) bounds: it reads the mask
            # once and writes a number per run, where a running count writes 8 bytes per cell
            # (about 4x the time on a resin crop). Bounds strictly increase (runs are disjoint
            # and separated by filled cells); the odd entries are the gaps, dropped. A run lies
            # in one row, so its count fits 16 bits when the row does (a gap's sum may wrap:
            # it is dropped); uint16 sums run about 4x faster than int64 ones.
            bounds = np.empty(2 * len(start), dtype=np.int64)
            bounds[0::2], bounds[1::2] = start, stop
            mask = np.ascontiguousarray(air.inside).ravel().view(np.uint8)
            per_run = np.add.reduceat(mask, bounds, dtype=np.uint16 if w < 1 << 16 else np.int64)[0::2]
            inside += np.bincount(lab, weights=per_run, minlength=n).astype(np.int64)
    if air.inside is not None and labels.size:
        inside_air = int(np.count_nonzero(air.inside)) - int(np.count_nonzero(air.inside.ravel()[air.cells]))
        inside[0] = inside_air - inside[1:].sum()
    return AirStats(cells, sum_r, sum_c, inside)


@dataclass
class AirRegions:
    """The finished air analysis of a stack.

    Attributes
    ----------
    base : ndarray, shape (n_layers,) int64
        Global id of local label 1 of each layer (local label l -> base + l - 1).
    region : ndarray, shape (n_ids,) int64
        Region of each global id; region 0 is the outside air (id 0 is the padding).
    n_regions : int
    enclosed_regions : int
    region_cells, region_inside_cells : ndarray, shape (n_regions,) int64
    region_inside_model : ndarray, shape (n_regions,) bool
        A region is inside the model when most of its cells are (mesh); for a bare point cloud,
        every enclosed region is.
    inside_air_outside : int
        Inside-air cells in the outside region (> 0: the print leaks). 0 without a mask.
    id_inside : ndarray, shape (n_ids,) int64
        Inside-air cells of each global id.
    leaks : list of (layer, x_mm, y_mm, cells)
        Openings, biggest first, at most MAX_LEAKS (filled in by `locate_openings`).
    n_nodes, n_edges : int
        Size of the empty-space Mapper graph.
    graph : networkx.Graph
        The empty-space Mapper graph, built on first use (for the reports): nodes (layer, k)
        for local air region k (k = label - 1), attrs layer, z_mm, cells, region, outside,
        inside_model, centroid_mm; edges between layers where the regions share a cell. A
        sliced job's infill leaves 10^6 such edges, so it is not built unless read.
    """

    base: np.ndarray
    region: np.ndarray
    n_regions: int
    enclosed_regions: int
    region_cells: np.ndarray
    region_inside_cells: np.ndarray
    region_inside_model: np.ndarray
    inside_air_outside: int
    id_inside: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    leaks: list = field(default_factory=list)
    n_nodes: int = 0
    n_edges: int = 0
    _columns: tuple = field(default=((), (), (), (), None), repr=False)  # cells, sum_r, sum_c, edges, grid

    @cached_property
    def graph(self) -> nx.Graph:
        layer_cells, layer_sum_r, layer_sum_c, empty_edges, g = self._columns
        import networkx as nx

        graph = nx.Graph()
        for layer, base in enumerate(self.base.tolist()):
            cells = layer_cells[layer]
            k = np.arange(len(cells))
            region = self.region[base + k]
            c = np.maximum(cells, 1)
            cx = g.x0 + (layer_sum_c[layer] / c + 0.5) * g.xy_mm
            cy = g.y0 + (layer_sum_r[layer] / c + 0.5) * g.xy_mm
            z = g.layer_bottom(layer)
            graph.add_nodes_from(
                ((layer, kk), {"layer": layer, "z_mm": z, "cells": n, "region": reg, "outside": reg == 0,
                               "inside_model": inside, "centroid_mm": [x, y]})
                for kk, n, reg, inside, x, y in zip(k.tolist(), np.asarray(cells, np.int64).tolist(), region.tolist(),
                                                    self.region_inside_model[region].tolist(), cx.tolist(), cy.tolist()))
        for lower, pairs in empty_edges:
            graph.add_edges_from(zip(zip(repeat(lower), (pairs[:, 0] - 1).tolist()),
                                     zip(repeat(lower + 1), (pairs[:, 1] - 1).tolist())))
        return graph

    def region_graph(self) -> nx.Graph:
        """The empty-space graph with each layer's local regions merged per global region.

        Nodes (layer, region) with the attrs of `graph` (cells summed, centroid the cells'
        mean); an edge joins (i, g) and (i + 1, g) where the two layers' air of region g
        shares a cell. The same regions and layers as `graph` in far fewer nodes and edges:
        a sliced job's infill pockets (~10^5 local regions, ~10^6 edges) become a few
        chains, small enough to draw. O(local regions + edges).
        """
        layer_cells, layer_sum_r, layer_sum_c, empty_edges, g = self._columns
        import networkx as nx

        graph = nx.Graph()
        for layer, base in enumerate(self.base.tolist()):
            cells = np.asarray(layer_cells[layer], dtype=np.float64)
            regions, local = np.unique(self.region[base:base + len(cells)], return_inverse=True)
            total = np.bincount(local, weights=cells, minlength=len(regions))
            c = np.maximum(total, 1)
            cx = g.x0 + (np.bincount(local, weights=layer_sum_c[layer], minlength=len(regions)) / c + 0.5) * g.xy_mm
            cy = g.y0 + (np.bincount(local, weights=layer_sum_r[layer], minlength=len(regions)) / c + 0.5) * g.xy_mm
            z = g.layer_bottom(layer)
            graph.add_nodes_from(
                ((layer, reg), {"layer": layer, "z_mm": z, "cells": int(n), "region": reg, "outside": reg == 0,
                                "inside_model": inside, "centroid_mm": [x, y]})
                for reg, n, inside, x, y in zip(regions.tolist(), total.tolist(),
                                                self.region_inside_model[regions].tolist(), cx.tolist(), cy.tolist()))
        for lower, pairs in empty_edges:
            shared = np.unique(self.region[self.base[lower] + pairs[:, 0] - 1])  # = the upper ends' regions
            graph.add_edges_from(((lower, reg), (lower + 1, reg)) for reg in shared.tolist())
        return graph

    def leaky_layers(self, proxy: bool) -> list[int]:
        """Layers whose inside air (proxy: in-layer enclosed air) belongs to the outside region."""
        ends = np.r_[self.base[1:], len(self.region)]
        out = []
        for i, (b, e) in enumerate(zip(self.base.tolist(), ends.tolist())):
            outside = self.region[b:e] == 0
            if (outside[1:].any() if proxy else bool(np.any(outside & (self.id_inside[b:e] > 0)))):
                out.append(i)
        return out

    def layer_regions(self, layer: int, n_local: int) -> np.ndarray:
        """Region of each local label 0..n_local of a layer, shape (n_local + 1,); label 0 (filled) -> -1."""
        out = np.full(n_local + 1, -1, dtype=np.int64)
        out[1:] = self.region[self.base[layer]:self.base[layer] + n_local]
        return out


_PER_LAYER_ARRAYS = ("_cells", "_sum_r", "_sum_c", "_inside")


class AirStack:
    """Feed layers bottom to top with `push`, then `finish` to get the AirRegions.

    Parameters
    ----------
    grid : LayerGrid
    inside_is_model : bool
        True when the layers carry the model's containment (a mesh): a region is then inside
        the model when most of its cells are. False for a bare point cloud: every enclosed
        region is then taken as inside the model.

    Notes
    -----
    O(cells of each crop) per layer; memory: two layers' crops plus a few numbers per local
    air region.

    Examples
    --------
    A closed hollow box: layer 1 holds a ring whose middle is air enclosed by the full
    layers 0 and 2.

    >>> from gatekeeper.topology.layers import LayerGrid
    >>> g = LayerGrid.covering(np.array([[0, 0, 0], [2, 2, 2.0]]), 1.0, 1.0, 0.5)
    >>> full = np.zeros((5, 5), dtype=bool); full[1:4, 1:4] = True
    >>> ring = full.copy(); ring[2, 2] = False
    >>> stack = AirStack(g, inside_is_model=False)
    >>> for i, img in enumerate([full, ring, full]):
    ...     stack.push(AirLayer(i, -1, -1, *label_air(img)))
    >>> stack.finish().enclosed_regions
    1
    """

    def __init__(self, grid, inside_is_model: bool = True):
        self.grid = grid
        self.inside_is_model = inside_is_model
        self.first = 0  # the first layer this stack holds (a part of a split stack: see `seed`)
        self._n: list[int] = []  # local air regions per layer
        self._empty_edges: list[tuple[int, np.ndarray]] = []  # (lower layer, local label pairs)
        self._cells: list[np.ndarray] = []
        self._sum_r: list[np.ndarray] = []
        self._sum_c: list[np.ndarray] = []
        self._inside: list[np.ndarray] = []
        self._prev: AirLayer | None = None
        ny, nx_ = grid.ny, grid.nx
        self._grid_cells = (ny + 2) * (nx_ + 2)
        self._grid_sum_r = (nx_ + 2) * (ny * (ny + 1) // 2 - 1)  # rows -1..ny, each nx+2 cells
        self._grid_sum_c = (ny + 2) * (nx_ * (nx_ + 1) // 2 - 1)

    # -- per layer -------------------------------------------------------------------------
    def seed(self, air: AirLayer) -> None:
        """Start an empty stack above layer air.index (kept only for its edges to the next layer).

        A stack split by layers (one part per process) starts each part but the first with
        the layer below it; `extend` then joins the parts. The seed itself is not recorded.
        """
        if self._n:
            raise ValueError("seed() starts an empty stack")
        self.first = air.index + 1
        self._prev = air

    def push(self, air: AirLayer, stats: "AirStats | None" = None) -> None:
        """Add the next layer (layers must come in order, from `first`); `stats` if already made."""
        if air.index != self.first + len(self._n):
            raise ValueError(f"layer {air.index} pushed, layer {self.first + len(self._n)} expected")
        self._n.append(air.n)
        self._stats(air, stats)
        if self._prev is not None:
            self._empty_edges.append((self._prev.index, vertical_pairs(self._prev, air)))
        self._prev = air

    def extend(self, upper: "AirStack") -> None:
        """Append a stack of the layers just above this one's (seeded with this one's last layer)."""
        if upper.first != self.first + len(self._n):
            raise ValueError(f"a stack from layer {upper.first} cannot follow layers "
                             f"{self.first}..{self.first + len(self._n) - 1}")
        for mine, theirs in ((self._n, upper._n), (self._empty_edges, upper._empty_edges), (self._cells, upper._cells),
                             (self._sum_r, upper._sum_r), (self._sum_c, upper._sum_c), (self._inside, upper._inside)):
            mine.extend(theirs)
        self._prev = upper._prev

    def __getstate__(self) -> dict:
        # Sent between processes without the last layer's crop (only `push` reads it) and with
        # the per-layer arrays packed into a few (parallel.pack_ragged).
        from gatekeeper.topology.parallel import pack_ragged

        state = {**self.__dict__, "_prev": None}
        for name in _PER_LAYER_ARRAYS:
            state[name] = pack_ragged(state[name])
        lowers = [lower for lower, _ in self._empty_edges]
        state["_empty_edges"] = (lowers, pack_ragged([pairs for _, pairs in self._empty_edges]))
        return state

    def __setstate__(self, state: dict) -> None:
        from gatekeeper.topology.parallel import unpack_ragged

        for name in _PER_LAYER_ARRAYS:
            state[name] = unpack_ragged(state[name])
        lowers, pairs = state["_empty_edges"]
        state["_empty_edges"] = list(zip(lowers, unpack_ragged(pairs)))
        self.__dict__.update(state)

    def _stats(self, air: AirLayer, stats: "AirStats | None") -> None:
        st = stats if stats is not None else air_stats(air)
        cells, sum_r, sum_c = st.cells.copy(), st.sum_r.copy(), st.sum_c.copy()
        fr, fc = air.grid_cells()
        # The margin's region is all air of the padded grid but the crop's other cells.
        cells[0] = self._grid_cells - len(fr) - cells[1:].sum()
        sum_r[0] = self._grid_sum_r - float(fr.sum()) - sum_r[1:].sum()
        sum_c[0] = self._grid_sum_c - float(fc.sum()) - sum_c[1:].sum()
        self._cells.append(cells)
        self._sum_r.append(sum_r)
        self._sum_c.append(sum_c)
        self._inside.append(st.inside)

    # -- at the end --------------------------------------------------------------------------
    def finish(self) -> AirRegions:
        """Solve the union-find, name the regions, rank the leaks and build the empty-space graph."""
        if self.first != 0 or len(self._n) != self.grid.n_layers:
            raise ValueError(f"the stack holds layers {self.first}..{self.first + len(self._n) - 1}, "
                             f"not all {self.grid.n_layers}")
        n_local = np.asarray(self._n, dtype=np.int64)
        base = 1 + np.concatenate([[0], np.cumsum(n_local)[:-1]]).astype(np.int64)  # global id of label 1
        n_ids = int(1 + n_local.sum())  # global id 0: the padding (outside air)
        # The padding layer below layer 0 (above the last) is air over every cell, so all of their
        # air joins it; in the other layers, the crop's margin (local label 1) stands for the air
        # beyond the crop, which the padding ring around the grid reaches.
        ends = [0, len(n_local) - 1] if len(n_local) > 1 else [0]
        whole = [base[i] + np.arange(n_local[i]) for i in ends]
        margins = np.delete(base, ends)
        padded = np.concatenate(whole + [margins])
        edges = [np.column_stack([np.zeros(len(padded), np.int64), padded])]
        for lower, pairs in self._empty_edges:
            edges.append(np.column_stack([base[lower] + pairs[:, 0] - 1, base[lower + 1] + pairs[:, 1] - 1]))
        edges = np.concatenate(edges)
        n_regions, comp = graph_components(n_ids, edges[:, 0], edges[:, 1])
        # Renumber the regions in order of their first id: the outside (the padding's region,
        # which holds id 0) becomes 0.
        order = np.empty(n_regions, dtype=np.int64)
        order[np.argsort(np.unique(comp, return_index=True)[1])] = np.arange(n_regions)
        region = order[comp]
        cells = np.concatenate([[0]] + self._cells).astype(np.int64)  # id 0 (padding) counts no cell
        inside = np.concatenate([[0]] + self._inside).astype(np.int64)
        region_cells = np.bincount(region, weights=cells, minlength=n_regions).astype(np.int64)
        region_inside = np.bincount(region, weights=inside, minlength=n_regions).astype(np.int64)
        if self.inside_is_model:
            inside_model = 2 * region_inside > region_cells
        else:
            inside_model = np.arange(n_regions) > 0
        inside_model[0] = False
        result = AirRegions(
            base=base, region=region, n_regions=int(n_regions),
            enclosed_regions=int(n_regions - 1), region_cells=region_cells, region_inside_cells=region_inside,
            region_inside_model=inside_model, inside_air_outside=int(region_inside[0]), id_inside=inside,
            n_nodes=n_ids - 1, n_edges=sum(len(pairs) for _, pairs in self._empty_edges),
            _columns=(self._cells, self._sum_r, self._sum_c, self._empty_edges, self.grid),
        )
        return result


# -- openings: where inside air meets air that is not inside ------------------------------------

def layer_candidates(air: AirLayer, below: AirLayer | None, above: AirLayer | None, n_layers: int) -> np.ndarray:
    """Inside-air cells of a layer that touch air that is not inside: in-layer (4-adjacent) or in
    the same cell of the layer below or above (the padding layers count as not inside).

    Parameters
    ----------
    air : AirLayer
        With `inside` set (the containment, or a proxy).
    below, above : AirLayer or None
        The neighbouring layers (None beyond the stack).
    n_layers : int

    Returns
    -------
    ndarray, shape (h, w) bool

    Notes
    -----
    O(cells of the three crops), bool passes only.

    Examples
    --------
    >>> labels = np.ones((3, 4), dtype=np.int32)
    >>> inside = np.zeros((3, 4), dtype=bool); inside[1, 1:3] = True
    >>> int(layer_candidates(AirLayer(0, 0, 0, labels, 1, inside), None, None, 1).sum())  # both touch open air
    2
    """
    labels, inside = air.labels, air.inside
    if labels.size == 0:
        return np.zeros((0, 0), dtype=bool)
    is_air = labels > 0
    open_air = is_air & ~inside
    touch = np.zeros_like(open_air)
    touch[1:] |= open_air[:-1]
    touch[:-1] |= open_air[1:]
    touch[:, 1:] |= open_air[:, :-1]
    touch[:, :-1] |= open_air[:, 1:]
    inside_air = is_air & inside
    candidates = touch & inside_air
    if air.index == 0 or air.index == n_layers - 1:
        candidates |= inside_air  # the padding layer is air, and not inside
    for other in (below, above):
        if other is None:
            continue
        box = _union_box(air, other)
        o_air, o_in = _in_box(other, box)
        candidates |= inside_air & _crop_of(air, box, o_air & ~o_in)
    return candidates


def leak_clusters(air: AirLayer, candidates: np.ndarray, grid, keep: int = _CLUSTERS_PER_LAYER) -> list[tuple]:
    """8-connected clusters of a layer's candidates, biggest first: (layer, cells, x_mm, y_mm, local label).

    Examples
    --------
    >>> from gatekeeper.topology.layers import LayerGrid
    >>> g = LayerGrid.covering(np.array([[0, 0, 0], [3, 2, 1.0]]), 1.0, 1.0, 0.5)
    >>> cand = np.zeros((4, 5), dtype=bool); cand[1, 1:3] = True
    >>> leak_clusters(AirLayer(0, -1, -1, np.ones((4, 5), np.int32), 1), cand, g)
    [(0, 2, 1.0, 0.5, 1)]
    """
    flat = np.flatnonzero(candidates) if candidates.size else np.zeros(0, np.int64)
    if not len(flat):
        return []
    w = candidates.shape[1]
    if len(flat) * 32 > candidates.size:  # many: the dense C labelling is cheaper
        dense, m = label(candidates, 8)
        lab = dense.ravel()[flat].astype(np.int64) - 1
    else:
        lab, m = label_cells(flat, w)
    rr, cc = np.divmod(flat, w)
    size = np.bincount(lab, minlength=m)
    mean_r = np.bincount(lab, weights=rr, minlength=m) / size
    mean_c = np.bincount(lab, weights=cc, minlength=m) / size
    local = np.zeros(m, dtype=np.int64)
    local[lab] = air.labels.ravel()[flat]  # every cell of a cluster is air; any one names its region
    out = []
    for k in np.argsort(-size, kind="stable")[:keep]:
        x = grid.x0 + (mean_c[k] + air.col0 + 0.5) * grid.xy_mm
        y = grid.y0 + (mean_r[k] + air.row0 + 0.5) * grid.xy_mm
        out.append((air.index, int(size[k]), float(x), float(y), int(local[k])))
    return out


def rank_openings(clusters: list[tuple], grid, limit: int = MAX_LEAKS) -> list[tuple]:
    """(layer, x_mm, y_mm, cells) of the biggest clusters, one per opening: a cluster within 3
    layers and 3 cells + 1 mm of a bigger one is the same opening seen again.

    Examples
    --------
    >>> from gatekeeper.topology.layers import LayerGrid
    >>> g = LayerGrid.covering(np.array([[0, 0, 0], [9, 9, 9.0]]), 1.0, 1.0, 0.5)
    >>> rank_openings([(2, 5, 1.0, 1.0, 1), (3, 9, 1.5, 1.0, 1), (3, 4, 8.0, 8.0, 1)], g)
    [(3, 1.5, 1.0, 9), (3, 8.0, 8.0, 4)]
    """
    found = sorted(clusters, key=lambda c: (-c[1], c[0]))
    chosen: list[tuple[int, float, float, int]] = []
    near_mm = 3.0 * grid.xy_mm + 1.0
    for layer, size, x, y, *_ in found:
        if any(abs(layer - l2) <= 3 and np.hypot(x - x2, y - y2) <= near_mm for l2, x2, y2, _ in chosen):
            continue
        chosen.append((layer, x, y, size))
        if len(chosen) == limit:
            break
    return chosen
