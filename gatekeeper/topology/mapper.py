"""Mapper graphs of layer components, kept as per-layer columns, and their summaries.

A node is (layer, component); an edge joins components of layers i and i + 1 that share a
point of the overlap band (docs/topology.md). The band's points have a cell in both
layers' images, so the edges are the distinct pairs of labels read at those cells, each pair
once (sorted and de-duplicated: a doubled edge would double the cycle rank).

The graph is held as columns per layer (`LayerNodes`, `MapperGraph`): a fine job has 10^4 to
10^5 nodes, and a networkx graph of dicts cost more than every topology kernel together
(building it and reading it back for the summary). The summary is computed on the columns;
`MapperGraph.to_networkx` builds the same graph as networkx for the reports and ``--graph``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import repeat
from typing import TYPE_CHECKING

import numpy as np

from gatekeeper.results import ComponentTable, GraphSummary, HoleInfo, IslandTable, LayerInfo

if TYPE_CHECKING:  # networkx (~0.15 s to import) is imported only when a graph is asked for
    import networkx as nx

__all__ = ["CellLabels", "LayerNodes", "MapperGraph", "component_attributes", "band_edges", "summarise_graph"]


@dataclass
class CellLabels:
    """One layer's components as sparse cells: what the graphs are built from.

    Attributes
    ----------
    cells : ndarray, shape (k,) int64
        Sorted flat indices r * width + c of the filled cells in the layer's crop.
    labels : ndarray, shape (k,) int64
        0-based component of each cell.
    n : int
        Components.
    row0, col0 : int
        Grid cell of the crop's [0, 0].
    width : int
        The crop's width.

    Examples
    --------
    >>> comp = CellLabels(np.array([6, 7]), np.array([0, 0]), 1, -1, -1, 5)  # crop cells (1,1), (1,2)
    >>> comp.at(np.array([0, 1, 2]), 10).tolist()  # grid cells (0,0), (0,1), (0,2)
    [0, 0, -1]
    """

    cells: np.ndarray | None
    labels: np.ndarray | None
    n: int
    row0: int
    col0: int
    width: int
    image: np.ndarray | None = None  # (h, w) int32 dense labels (0 empty), for a solid that is not sparse
    _table: np.ndarray | None = field(default=None, repr=False)  # label per flat crop cell, made by `at`
    _sums: tuple | None = field(default=None, repr=False)  # per component counts, sums, extents (component_attributes)

    def same_components(self, other: "CellLabels") -> bool:
        """Whether both hold the very same cells and labels (arrays shared, not compared): the
        printed solid of a layer whose filled-in air merged nothing names its components as
        the shell does, so their band edges and extents are the shell's."""
        return self is other or (self.image is None and other.image is None and self.cells is other.cells
                                 and self.labels is other.labels)

    @classmethod
    def from_image(cls, labels: np.ndarray, row0: int, col0: int, n: int | None = None,
                   keep_dense: bool = False) -> "CellLabels":
        """From a dense label image (0 empty, k = component k - 1) of shape (h, w). O(h w).

        keep_dense keeps the image instead of listing its cells (cheaper when most cells are
        filled, as in the printed-solid view)."""
        if n is None:
            n = int(labels.max()) if labels.size else 0
        width = labels.shape[1] if labels.ndim == 2 else 0
        if keep_dense:
            return cls(None, None, n, row0, col0, width, labels)
        cells = np.flatnonzero(labels)
        lab = labels.ravel()[cells].astype(np.int64) - 1
        return cls(cells, lab, n, row0, col0, width)

    def at(self, grid_cells: np.ndarray, nx_cells: int) -> np.ndarray:
        """Component of each grid cell (flat row * nx + col), -1 where the layer is empty. O(q log k)."""
        out = np.full(len(grid_cells), -1, dtype=np.int64)
        if self.n == 0 or len(grid_cells) == 0:
            return out
        row, col = np.divmod(np.asarray(grid_cells, dtype=np.int64), nx_cells)
        r, c = row - self.row0, col - self.col0
        ok = (r >= 0) & (c >= 0) & (c < self.width)
        if self.image is not None:
            ok &= r < self.image.shape[0]
            out[ok] = self.image[r[ok], c[ok]].astype(np.int64) - 1
            return out
        local = r * self.width + c
        last = int(self.cells[-1])
        if len(grid_cells) * 16 > last:
            # Many queries (a well-filled layer's band): a lookup table over the crop's rows
            # beats a binary search per query (a sliced job's bands hold ~17k cells a layer).
            if self._table is None:
                self._table = np.full(last + 1, -1, dtype=np.int32)  # labels < 2^31; half the memory
                self._table[self.cells] = self.labels
            ok &= local <= last
            out[ok] = self._table[local[ok]]
            return out
        pos = np.minimum(np.searchsorted(self.cells, local), len(self.cells) - 1)
        hit = ok & (self.cells[pos] == local)
        out[hit] = self.labels[pos[hit]]
        return out


@dataclass
class LayerNodes:
    """One layer's nodes as columns: the attributes of nodes (layer, 0) .. (layer, n - 1).

    Attributes
    ----------
    layer : int
    z_mm : float
        Bottom of the layer, mm.
    cells : ndarray, shape (n,) int64
        Cells per component.
    bbox_mm : ndarray, shape (n, 4) float64
        [xmin, ymin, xmax, ymax] of each component's cells (cell edges), mm.
    centroid_mm : ndarray, shape (n, 2) float64
        Mean of its cell centres [x, y], mm.
    holes : ndarray, shape (n,) int64
    hole_sizes : list of n lists of HoleInfo, or None
    """

    layer: int
    z_mm: float
    cells: np.ndarray
    bbox_mm: np.ndarray
    centroid_mm: np.ndarray
    holes: np.ndarray
    hole_sizes: list | None = None

    @property
    def n(self) -> int:
        return len(self.cells)

    @classmethod
    def empty(cls, layer: int, z_mm: float) -> "LayerNodes":
        return cls(layer, z_mm, np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros((0, 2)), np.zeros(0, np.int64))

    def attributes(self, island: np.ndarray | None = None) -> list[tuple]:
        """Node tuples ((layer, k), attrs) as networkx takes them; `island` (n,) bool or None (all False).

        attrs: layer, component, z_mm, cells, bbox_mm, centroid_mm, holes, hole_sizes, island.
        """
        layer, z = self.layer, self.z_mm
        sizes = self.hole_sizes if self.hole_sizes is not None else repeat(None, self.n)
        islands = island.tolist() if island is not None else repeat(False, self.n)
        return [
            ((layer, k), {"layer": layer, "component": k, "z_mm": z, "cells": c, "bbox_mm": bb,
                          "centroid_mm": cm, "holes": h, "hole_sizes": hs, "island": isl})
            for k, (c, bb, cm, h, hs, isl) in enumerate(zip(
                self.cells.tolist(), self.bbox_mm.tolist(), self.centroid_mm.tolist(), self.holes.tolist(),
                sizes, islands))
        ]


def component_attributes(comp: CellLabels, grid, layer: int, holes: np.ndarray,
                         hole_sizes: list[list[HoleInfo]] | None = None,
                         extra: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> LayerNodes:
    """The node columns of one layer's components.

    Parameters
    ----------
    comp : CellLabels
    grid : LayerGrid
    layer : int
    holes : ndarray, shape (n,) int
    hole_sizes : list of n lists of HoleInfo, or None
    extra : (cells, sum_rows, sum_cols), each shape (n,), or None
        Cells a component holds besides `comp.cells` (filled-in air of the printed solid) and
        the sums of their grid rows and columns; they lie inside the component's bounding box.

    Returns
    -------
    LayerNodes

    Notes
    -----
    O(k) bincounts for counts and centroids over the k filled cells; the bounding boxes take
    one pass per component when there are few, else one O(k log k) sort by component.

    Examples
    --------
    >>> from gatekeeper.topology.layers import LayerGrid
    >>> g = LayerGrid.covering(np.array([[0, 0, 0], [3, 3, 1.0]]), 1.0, 1.0, 0.5)
    >>> labels = np.zeros((3, 3), dtype=np.int32); labels[1, 1] = 1
    >>> nodes = component_attributes(CellLabels.from_image(labels, -1, -1), g, 0, np.array([0]))
    >>> (nodes.cells.tolist(), nodes.bbox_mm.tolist(), nodes.centroid_mm.tolist())
    ([1], [[0.0, 0.0, 1.0, 1.0]], [[0.5, 0.5]])
    """
    n = comp.n
    z = grid.layer_bottom(layer)
    if n == 0:
        return LayerNodes.empty(layer, z)
    if comp.image is not None:
        return _dense_attributes(comp, grid, layer, holes, hole_sizes)
    if comp._sums is None:
        comp._sums = _component_sums(comp)
    cells, sum_r, sum_c, lo_c, hi_c, lo_r, hi_r = comp._sums
    if extra is not None:
        cells = cells + extra[0]
        sum_r, sum_c = sum_r + extra[1], sum_c + extra[2]
    r = grid.xy_mm
    centroid = np.empty((n, 2))
    centroid[:, 0] = grid.x0 + (sum_c / cells + 0.5) * r  # (n,) mm
    centroid[:, 1] = grid.y0 + (sum_r / cells + 0.5) * r
    bbox = np.empty((n, 4))
    bbox[:, 0] = grid.x0 + (lo_c + comp.col0) * r
    bbox[:, 1] = grid.y0 + (lo_r + comp.row0) * r
    bbox[:, 2] = grid.x0 + (hi_c + comp.col0 + 1) * r
    bbox[:, 3] = grid.y0 + (hi_r + comp.row0 + 1) * r
    return LayerNodes(layer, z, cells.astype(np.int64), bbox, centroid, np.asarray(holes, dtype=np.int64).reshape(n),
                      hole_sizes)


def _component_sums(comp: CellLabels) -> tuple:
    """(cells, sum of grid rows, sum of grid columns, min and max crop column, min and max crop
    row) per component of sparse cells, each shape (n,): what a layer's node columns are made
    of, kept on `comp` so the printed solid that shares its components reuses them."""
    n = comp.n
    rr, cc = np.divmod(comp.cells, comp.width)  # (k,) crop rows and columns
    lab = comp.labels
    cells = np.bincount(lab, minlength=n)  # (n,) int
    sum_c = np.bincount(lab, weights=cc, minlength=n) + cells * comp.col0  # (n,) grid columns
    sum_r = np.bincount(lab, weights=rr, minlength=n) + cells * comp.row0
    if n <= 16:  # a pass per component beats sorting a big solid's cells
        lo_c, hi_c, lo_r, hi_r = (np.empty(n, np.int64) for _ in range(4))
        for k in range(n):
            mine = lab == k
            ck, rk = cc[mine], rr[mine]
            lo_c[k], hi_c[k], lo_r[k], hi_r[k] = ck.min(), ck.max(), rk[0], rk[-1]  # rows ascend
    else:
        order = np.argsort(lab, kind="stable")
        starts = np.flatnonzero(np.r_[True, lab[order][1:] != lab[order][:-1]])
        lo_c, hi_c = np.minimum.reduceat(cc[order], starts), np.maximum.reduceat(cc[order], starts)
        lo_r, hi_r = np.minimum.reduceat(rr[order], starts), np.maximum.reduceat(rr[order], starts)
    return cells, sum_r, sum_c, lo_c, hi_c, lo_r, hi_r


def _dense_attributes(comp: CellLabels, grid, layer, holes, hole_sizes) -> LayerNodes:
    """component_attributes from a dense label image: per component, row and column counts
    over its bounding box (O(bbox) each), cheaper than listing a filled-in solid's cells."""
    from gatekeeper.topology.labelling import bounding_boxes

    r = grid.xy_mm
    n = comp.n
    h, w = comp.image.shape
    boxes = (bounding_boxes(comp.image, n) if n > 4 else [(slice(0, h), slice(0, w))] * n)
    cells = np.empty(n, np.int64)
    bbox = np.empty((n, 4))
    centroid = np.empty((n, 2))
    for k, (ys, xs) in enumerate(boxes):
        mine = comp.image[ys, xs] == k + 1
        per_row = np.count_nonzero(mine, axis=1)
        per_col = np.count_nonzero(mine, axis=0)
        # Tighten a whole-crop box to the component (the bbox is reported).
        rows, cols = np.flatnonzero(per_row), np.flatnonzero(per_col)
        ys = slice(ys.start + rows[0], ys.start + rows[-1] + 1)
        xs = slice(xs.start + cols[0], xs.start + cols[-1] + 1)
        per_row, per_col = per_row[rows[0]:rows[-1] + 1], per_col[cols[0]:cols[-1] + 1]
        cells[k] = int(per_row.sum())
        my = float(per_row @ np.arange(ys.start, ys.stop)) / cells[k]
        mx = float(per_col @ np.arange(xs.start, xs.stop)) / cells[k]
        bbox[k] = [grid.x0 + (xs.start + comp.col0) * r, grid.y0 + (ys.start + comp.row0) * r,
                   grid.x0 + (xs.stop + comp.col0) * r, grid.y0 + (ys.stop + comp.row0) * r]
        centroid[k] = [grid.x0 + (mx + comp.col0 + 0.5) * r, grid.y0 + (my + comp.row0 + 0.5) * r]
    return LayerNodes(layer, grid.layer_bottom(layer), cells, bbox, centroid,
                      np.asarray(holes, dtype=np.int64).reshape(n), hole_sizes)


def band_edges(band_cells: np.ndarray, nx_cells: int, lower: CellLabels, upper: CellLabels) -> np.ndarray:
    """Distinct (lower component, upper component) pairs that share an overlap-band cell.

    Parameters
    ----------
    band_cells : ndarray, shape (b,) int64
        Flat grid cells (row * nx + col) of the band's points.
    nx_cells : int
        Columns of the grid.
    lower, upper : CellLabels
        Components of layers i and i + 1.

    Returns
    -------
    ndarray, shape (m, 2) int64
        0-based component indices (lower, upper), sorted, each pair once.

    Notes
    -----
    O(b log k + m log m).

    Examples
    --------
    >>> lo = CellLabels.from_image(np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0]]), -1, -1)
    >>> band_edges(np.array([0, 0]), 1, lo, lo).tolist()
    [[0, 0]]
    """
    a = lower.at(band_cells, nx_cells)
    b = upper.at(band_cells, nx_cells)
    both = (a >= 0) & (b >= 0)
    span = max(upper.n, 1)
    key = a[both] * span + b[both]
    if lower.n * span <= max(1 << 16, 4 * len(key)):  # few label pairs: mark them, no sort
        key = np.flatnonzero(np.bincount(key, minlength=lower.n * span))
    else:
        key = np.unique(key)
    return np.column_stack(np.divmod(key, span)).astype(np.int64).reshape(-1, 2)


@dataclass
class MapperGraph:
    """A Mapper graph of layer components, as columns per layer.

    Attributes
    ----------
    layers : list of LayerNodes
        One entry per layer of the grid (LayerNodes.empty for a layer without components).
    edges : list of ndarray, shape (m, 2) int64
        edges[i] joins layer i - 1 and layer i: rows (component in i - 1, component in i),
        sorted, each pair once; edges[0] is empty.

    Notes
    -----
    Node (layer, k) is component k of layer `layer`, the name networkx and the reports use.
    Replacing a layer's nodes (`set_layer`) keeps its edges; the caller sets them again when
    its labels changed.
    """

    layers: list
    edges: list = field(default_factory=list)

    @classmethod
    def for_grid(cls, grid) -> "MapperGraph":
        layers = [LayerNodes.empty(i, grid.layer_bottom(i)) for i in range(grid.n_layers)]
        return cls(layers, [np.zeros((0, 2), np.int64) for _ in range(grid.n_layers)])

    def set_layer(self, i: int, nodes: LayerNodes) -> None:
        self.layers[i] = nodes

    def set_edges(self, i: int, pairs: np.ndarray) -> None:
        """The edges between layer i - 1 and layer i, shape (m, 2): (component below, component in i)."""
        self.edges[i] = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)

    def copy(self) -> "MapperGraph":
        """A copy whose layers and edges can be replaced without touching this one (the columns are shared)."""
        return MapperGraph(list(self.layers), list(self.edges))

    def number_of_nodes(self) -> int:
        return sum(nodes.n for nodes in self.layers)

    def number_of_edges(self) -> int:
        return sum(len(e) for e in self.edges)

    def islands(self) -> list[np.ndarray]:
        """Per layer, (n,) bool: a node above layer 0 with no edge to the layer below. O(nodes + edges)."""
        out = []
        for i, nodes in enumerate(self.layers):
            island = np.full(nodes.n, i > 0)
            if i > 0:
                island[self.edges[i][:, 1]] = False
            out.append(island)
        return out

    def bodies(self) -> int:
        """Connected components of the graph. O(nodes + edges)."""
        from gatekeeper.topology.labelling import graph_components

        n = self.number_of_nodes()
        if n == 0:
            return 0
        counts = np.array([nodes.n for nodes in self.layers], dtype=np.int64)
        base = np.concatenate([[0], np.cumsum(counts)[:-1]])  # (layers,) global id of (i, 0)
        pairs = [e + [base[i - 1], base[i]] for i, e in enumerate(self.edges) if i > 0 and len(e)]
        edges = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
        return graph_components(n, edges[:, 0], edges[:, 1])[0]

    def summary(self, reuse: GraphSummary | None = None, changed: set[int] | None = None) -> GraphSummary:
        """Bodies, cycles, holes and islands, and every layer's components (what summarise_graph gives).

        reuse, changed: a summary of a graph equal to this one except in the `changed` layers;
        its LayerInfo entries are taken as they are for the other layers (no re-validation).
        O(nodes + edges).
        """
        n_nodes, n_edges = self.number_of_nodes(), self.number_of_edges()
        bodies = self.bodies()
        island_columns: list[tuple] = []  # per layer with islands: (layer, ks, z, x, y)
        layers = []
        for i, (nodes, island) in enumerate(zip(self.layers, self.islands())):
            ks = np.flatnonzero(island)
            if len(ks):
                island_columns.append((i, ks, nodes.z_mm, nodes.centroid_mm[ks]))
            if reuse is not None and i not in changed:
                layers.append(reuse.layers[i])
                continue
            # The node columns themselves (no copy, no per-component object): see RecordTable.
            components = ComponentTable({"id": np.arange(nodes.n), "cells": nodes.cells, "bbox_mm": nodes.bbox_mm,
                                         "holes": nodes.holes, "hole_sizes": nodes.hole_sizes})
            layers.append(LayerInfo.model_construct(index=i, z_mm=nodes.z_mm, components=components))
        islands = _island_table(island_columns)
        return GraphSummary.model_construct(
            nodes=n_nodes, edges=n_edges, bodies=bodies, cycles=n_edges - n_nodes + bodies,
            holes=int(sum(int(nodes.holes.sum()) for nodes in self.layers)), islands=len(islands),
            island_nodes=islands, max_components_per_layer=max((nodes.n for nodes in self.layers), default=0),
            layers=layers,
        )

    def to_networkx(self) -> nx.Graph:
        """The same graph as networkx: nodes (layer, k) with the attrs of LayerNodes.attributes, islands marked.

        O(nodes + edges), with a Python dict per node: for the reports, not the analysis.
        """
        import networkx as nx

        graph = nx.Graph()
        for nodes, island in zip(self.layers, self.islands()):
            graph.add_nodes_from(nodes.attributes(island))
        for i, e in enumerate(self.edges):
            if i > 0 and len(e):
                graph.add_edges_from(zip(zip(repeat(i - 1), e[:, 0].tolist()), zip(repeat(i), e[:, 1].tolist())))
        return graph


def _island_table(per_layer: list[tuple]) -> IslandTable:
    """The islands of every layer, [(layer, components (k,), z_mm, centroids (k, 2))], as one table."""
    if not per_layer:
        return IslandTable.empty()
    counts = [len(ks) for _, ks, _, _ in per_layer]
    xy = np.concatenate([c for _, _, _, c in per_layer])
    return IslandTable({
        "layer": np.repeat([layer for layer, _, _, _ in per_layer], counts),
        "component": np.concatenate([ks for _, ks, _, _ in per_layer]),
        "z_mm": np.repeat(np.array([z for _, _, z, _ in per_layer], dtype=np.float64), counts),
        "x_mm": np.ascontiguousarray(xy[:, 0]), "y_mm": np.ascontiguousarray(xy[:, 1]), "supported": None,
    })


def summarise_graph(graph: nx.Graph, grid, reuse: GraphSummary | None = None,
                    changed: set[int] | None = None) -> GraphSummary:
    """Bodies, cycles, holes and islands of a layer-component graph held as networkx; marks island nodes.

    The reference for `MapperGraph.summary`, which computes the same on columns (the tests
    hold them equal); for graphs made or edited as networkx.

    Parameters
    ----------
    graph : networkx.Graph
        Nodes (layer, k) with the attributes of `component_attributes`. The nodes' "island"
        attribute is set here (True for a node above layer 0 with no edge to the layer below).
    grid : LayerGrid
    reuse, changed : GraphSummary and set of layers, or None
        A summary of a graph whose nodes equal this one's except in the `changed` layers: its
        LayerInfo entries are taken as they are for the other layers (no re-validation).

    Returns
    -------
    GraphSummary
        bodies = connected components; cycles = edges - nodes + bodies (the cycle rank);
        layers lists every layer, with its components in order.

    Notes
    -----
    O(nodes + edges).

    Examples
    --------
    >>> from gatekeeper.topology.layers import LayerGrid
    >>> g = LayerGrid.covering(np.array([[0, 0, 0], [1, 1, 1.0]]), 1.0, 0.5, 0.25)
    >>> import networkx as nx
    >>> G = nx.Graph()
    >>> for i in range(3):
    ...     G.add_node((i, 0), layer=i, component=0, z_mm=i * 0.5, cells=1, bbox_mm=[0, 0, 1, 1],
    ...                centroid_mm=[0.5, 0.5], holes=0, hole_sizes=None, island=False)
    >>> G.add_edge((0, 0), (1, 0))
    >>> s = summarise_graph(G, g)
    >>> (s.bodies, s.cycles, s.islands, s.island_nodes[0].layer)
    (2, 0, 1, 2)
    """
    n_nodes, n_edges = graph.number_of_nodes(), graph.number_of_edges()
    import networkx as nx

    bodies = nx.number_connected_components(graph) if n_nodes else 0
    supported = set()
    for a, b in graph.edges:
        if a[0] != b[0]:
            supported.add(max(a, b))  # the upper node of an edge between layers
    islands = []
    per_layer: list[list[dict]] = [[] for _ in range(grid.n_layers)]
    total_holes = 0
    counts = [0] * grid.n_layers
    for node, attrs in sorted(graph.nodes(data=True)):
        layer, k = node
        total_holes += attrs["holes"]
        counts[layer] += 1
        island = layer > 0 and node not in supported
        attrs["island"] = island
        if island:
            islands.append({"layer": layer, "component": k, "z_mm": attrs["z_mm"],
                            "x_mm": attrs["centroid_mm"][0], "y_mm": attrs["centroid_mm"][1]})
        if reuse is None or layer in changed:
            per_layer[layer].append({"id": k, "cells": attrs["cells"], "bbox_mm": attrs["bbox_mm"],
                                     "holes": attrs["holes"], "hole_sizes": attrs["hole_sizes"]})
    layers = [reuse.layers[i] if reuse is not None and i not in changed else
              {"index": i, "z_mm": grid.layer_bottom(i), "components": comps} for i, comps in enumerate(per_layer)]
    # One validation of the whole nested dict runs in pydantic's core, several times faster
    # than building ~10^5 ComponentInfo objects one by one.
    return GraphSummary.model_validate({
        "nodes": n_nodes, "edges": n_edges, "bodies": bodies, "cycles": n_edges - n_nodes + bodies,
        "holes": int(total_holes), "islands": len(islands), "island_nodes": islands,
        "max_components_per_layer": max(counts, default=0), "layers": layers,
    })
