"""Mapper graphs -> flat, JSON-ready columns with a layer-by-layer layout (z up).

A node sits at its layer (y) and at its centroid's x in mm, so the drawing reads as a side
view of the part; nodes of one layer whose centroids coincide (a ring around a pin, the air
inside a bore and around a washer) are pushed apart along x so every node stays clickable.
The HTML report and the PNG summary draw from the same columns.
"""

from __future__ import annotations

import numpy as np

__all__ = ["graph_columns", "table_columns", "filled_columns", "node_key", "spread"]


def node_key(layer: int, index: int) -> str:
    """The id a node has in every view of the report: "layer:index"."""
    return f"{int(layer)}:{int(index)}"


def spread(layers: np.ndarray, xs: np.ndarray, gap: float) -> np.ndarray:
    """Push nodes of one layer at least `gap` apart along x, keeping each layer's mean x.

    Parameters
    ----------
    layers : ndarray, shape (n,) int
    xs : ndarray, shape (n,) float, mm
    gap : float, mm

    Returns
    -------
    ndarray, shape (n,) float
        New x of every node (input order).

    Notes
    -----
    O(n log n), vectorised. Within a layer sorted by x, the sweep
    ``p[k] = max(x[k], p[k-1] + gap)`` is ``p[k] = k*gap + cummax(x[j] - j*gap)``; a per-layer
    offset larger than any x keeps the running maximum from crossing layers.
    """
    n = len(xs)
    if n == 0:
        return np.zeros(0)
    order = np.lexsort((xs, layers))  # by layer, then x
    lay, x = layers[order], xs[order].astype(np.float64)
    starts = np.flatnonzero(np.r_[True, lay[1:] != lay[:-1]])  # (groups,) first node of each layer
    group = np.cumsum(np.r_[False, lay[1:] != lay[:-1]])  # (n,) group index, 0-based
    rank = np.arange(n) - starts[group]  # position within its layer
    shifted = x - rank * gap
    big = (np.abs(shifted).max() + 1.0) * 2.0  # larger than any difference within the data
    placed = np.maximum.accumulate(shifted + group * big) - group * big + rank * gap
    counts = np.bincount(group).astype(np.float64)
    drift = (np.bincount(group, placed) - np.bincount(group, x)) / counts  # re-centre each layer
    placed -= drift[group]
    out = np.empty(n)
    out[order] = placed
    return out


def graph_columns(graph, *, kind: str, span_mm: float) -> dict:
    """Columns of a Mapper graph's nodes and its edges, ready for JSON.

    Parameters
    ----------
    graph : networkx.Graph
        Nodes (layer, k) with the attributes of TopologyResult.filled_graph / solid_graph
        (kind "filled") or empty_graph (kind "empty").
    kind : {"filled", "empty"}
    span_mm : float
        Width of the model's xy grid, mm; sets the minimum gap between nodes of one layer.

    Returns
    -------
    dict
        ``layer``, ``index`` (the node is (layer, index); its id "layer:index"), ``cells``,
        ``x`` (layout x, mm), and per kind ``holes``, ``island``, ``bbox`` (flat
        [xmin, ymin, xmax, ymax] per node, mm), ``hole_area`` (mm^2 per hole, or None without
        persistence) or ``region``, ``outside``, ``inside``; ``edges`` a flat list of
        node-index pairs (a0, b0, a1, b1...).

    Notes
    -----
    O(n log n + m) for n nodes and m edges; one pass over the node attributes.
    """
    nodes = sorted(graph.nodes, key=lambda n: (int(n[0]), int(n[1])))
    position = {node: i for i, node in enumerate(nodes)}
    attrs = [graph.nodes[n] for n in nodes]
    n = len(nodes)
    layers = np.fromiter((int(a.get("layer", node[0])) for a, node in zip(attrs, nodes)), dtype=np.int64, count=n)
    cx = np.fromiter(((a.get("centroid_mm") or (0.0, 0.0))[0] for a in attrs), dtype=np.float64, count=n)
    per_layer = np.bincount(layers).max() if n else 1
    gap = min(0.05 * span_mm, 2.0 * span_mm / max(per_layer, 1)) if span_mm > 0 else 1.0
    columns = {
        "layer": layers.tolist(),
        "index": [int(node[1]) for node in nodes],
        "cells": [int(a.get("cells", 0)) for a in attrs],
        "x": np.round(spread(layers, cx, gap), 3).tolist(),
    }
    if kind == "filled":
        columns["holes"] = [int(a.get("holes", 0)) for a in attrs]
        columns["island"] = [1 if a.get("island") else 0 for a in attrs]
        bbox = np.array([(a.get("bbox_mm") or (0, 0, 0, 0))[:4] for a in attrs], dtype=np.float64).reshape(n, 4)
        columns["bbox"] = np.round(bbox, 3).ravel().tolist()
        columns["hole_area"] = [_hole_areas(a.get("hole_sizes")) for a in attrs]
    else:
        columns["region"] = [int(a.get("region", -1)) for a in attrs]
        columns["outside"] = [1 if a.get("outside") else 0 for a in attrs]
        columns["inside"] = [1 if a.get("inside_model") else 0 for a in attrs]
    edges = np.array([(position[a], position[b]) for a, b in graph.edges], dtype=np.int64).reshape(-1, 2)
    columns["edges"] = np.sort(edges, axis=1).ravel().tolist()
    return columns


def filled_columns(topology, view: str, *, span_mm: float) -> dict:
    """The columns of `topology`'s "filled" or "solid" graph: from its MapperGraph when it has one."""
    table = getattr(topology, f"{view}_table", None)
    if table is None:
        return graph_columns(getattr(topology, f"{view}_graph"), kind="filled", span_mm=span_mm)
    return table_columns(table, span_mm=span_mm)


def table_columns(table, *, span_mm: float) -> dict:
    """``graph_columns(table.to_networkx(), kind="filled", span_mm=span_mm)``, read from the columns.

    Parameters
    ----------
    table : MapperGraph
        TopologyResult.filled_table or solid_table.

    Notes
    -----
    O(n log n + m), no Python object per node: the raw resin dragon's 538,157 nodes as networkx
    graphs (filled and solid) took 1.45 GB. Edges come in networkx's order (each node's edges to
    the layer above, node by node), so the columns are the same numbers in the same order.
    """
    layers = table.layers
    counts = np.array([nodes.n for nodes in layers], dtype=np.int64)
    n = int(counts.sum())
    base = np.concatenate([[0], np.cumsum(counts)[:-1]])  # (L,) position of node (i, 0)

    def column(name: str, shape: tuple, dtype) -> np.ndarray:
        parts = [np.asarray(getattr(nodes, name), dtype=dtype).reshape(-1, *shape) for nodes in layers]
        return np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)

    layer = np.repeat(np.array([nodes.layer for nodes in layers], dtype=np.int64), counts)
    index = np.arange(n) - np.repeat(base, counts)
    per_layer = np.bincount(layer).max() if n else 1
    gap = min(0.05 * span_mm, 2.0 * span_mm / max(per_layer, 1)) if span_mm > 0 else 1.0
    sizes = [s for nodes in layers for s in (nodes.hole_sizes if nodes.hole_sizes is not None else [None] * nodes.n)]
    pairs = [base[[i - 1, i]] + e[np.argsort(e[:, 0], kind="stable")]
             for i, e in enumerate(table.edges) if i > 0 and len(e)]
    return {
        "layer": layer.tolist(), "index": index.tolist(), "cells": column("cells", (), np.int64).tolist(),
        "x": np.round(spread(layer, column("centroid_mm", (2,), np.float64)[:, 0], gap), 3).tolist(),
        "holes": column("holes", (), np.int64).tolist(),
        "island": np.concatenate(table.islands() or [np.zeros(0, bool)]).astype(np.int64).tolist(),
        "bbox": np.round(column("bbox_mm", (4,), np.float64), 3).ravel().tolist(),
        "hole_area": [_hole_areas(s) for s in sizes],
        "edges": np.sort(np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64), axis=1).ravel().tolist(),
    }


def _hole_areas(hole_sizes) -> list[float] | None:
    """Hole areas in mm^2 of one node, or None when persistence was not run."""
    if hole_sizes is None:
        return None
    return [round(float(h.area_mm2 if hasattr(h, "area_mm2") else h["area_mm2"]), 4) for h in hole_sizes]
