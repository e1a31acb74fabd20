"""Connected components of a layer image, numbered as scipy.ndimage.label numbers them.

cc3d (connected-components-3d) does the labelling: it imports in ~10 ms, where importing
scipy.ndimage (any of its modules, private ones too) costs ~0.45 s, more than the whole
analysis of the dragon at the paper's settings (docs/performance.md, start-up).

The rest of topology/ relies on ndimage's numbering: component k is the k-th in raster order
of its first cell (`label_cells` numbers sparse cells alike). cc3d's 8-connected 2-D scan
takes two rows at a time, so `label` renumbers when its order differs. Images go to cc3d as
uint8: its bool-only path mislabels some 2-D 8-connected images from 3.27 on (measured up
to 4.1.1); the uint8 path gives the same components (tests/test_topology_labelling.py).
`graph_components` does the same for a graph's nodes without scipy.sparse.csgraph, whose
import (it pulls in scipy.sparse.linalg and scipy.linalg) costs ~50 ms.
"""

from __future__ import annotations

import numpy as np

__all__ = ["label", "bounding_boxes", "dilate8", "graph_components"]

_MAX_ROUNDS = 64  # hooking rounds before graph_components hands a graph to scipy's csgraph


def label(image: np.ndarray, connectivity: int = 8) -> tuple[np.ndarray, int]:
    """Components of the True cells of a 2-D image, 8- or 4-connected.

    Parameters
    ----------
    image : ndarray, shape (h, w) bool
    connectivity : {8, 4}
        8: cells touching at an edge or a corner are connected; 4: at an edge only.

    Returns
    -------
    labels : ndarray, shape (h, w) int32
        0 for False cells, k for a cell of the k-th component in raster order of first cells
        (what ``scipy.ndimage.label`` returns with the 3x3 or the cross structure).
    n : int
        Number of components.

    Notes
    -----
    O(h w): one cc3d pass, plus a few vectorised passes to renumber.
    """
    import cc3d

    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, not {connectivity}")
    image = np.ascontiguousarray(image, dtype=bool)
    if image.ndim != 2:
        raise ValueError(f"a 2-D image is needed, not shape {image.shape}")
    if image.size == 0:
        return np.zeros(image.shape, dtype=np.int32), 0
    labels, n = cc3d.connected_components(image.view(np.uint8), connectivity=connectivity,
                                          return_N=True, out_dtype=np.uint32)
    labels = labels.view(np.int32)  # n < cells < 2^31
    return _raster_numbered(labels, int(n), image, connectivity), int(n)


def _raster_numbered(labels: np.ndarray, n: int, image: np.ndarray, connectivity: int) -> np.ndarray:
    """`labels` renumbered so that components come in raster order of their first cell.

    The first cell of a component has no True neighbour earlier in raster order (left, and
    above: the three cells above for 8-connectivity, the one for 4), so those cells alone
    decide the order.
    """
    if n <= 1:
        return labels
    first = image.copy()
    first[:, 1:] &= ~image[:, :-1]
    first[1:] &= ~image[:-1]
    if connectivity == 8:
        first[1:, 1:] &= ~image[:-1, :-1]
        first[1:, :-1] &= ~image[:-1, 1:]
    at = np.flatnonzero(first)  # (c,) raster order; at least one per component
    earliest = np.full(n + 1, labels.size, dtype=np.int64)
    np.minimum.at(earliest, labels.ravel()[at], at)
    order = np.argsort(earliest[1:], kind="stable")  # (n,) old label - 1, in raster order
    if np.all(order[1:] > order[:-1]):
        return labels  # already ndimage's numbering
    new = np.zeros(n + 1, dtype=np.int32)
    new[order + 1] = np.arange(1, n + 1, dtype=np.int32)
    return new[labels]


def bounding_boxes(labels: np.ndarray, n: int) -> list[tuple[slice, slice] | None]:
    """Per label 1..n its bounding box as (row slice, column slice), None for an absent label.

    What ``scipy.ndimage.find_objects(labels, max_label=n)`` returns, for a 2-D int image.
    O(h w), one cc3d pass.
    """
    import cc3d

    if n == 0 or labels.size == 0:
        return [None] * n
    labels = np.ascontiguousarray(labels)
    unsigned = labels.view(np.uint32) if labels.dtype == np.int32 else labels.astype(np.uint32)  # labels >= 0
    boxes = cc3d.statistics(unsigned, no_slice_conversion=True)["bounding_boxes"]
    boxes = np.asarray(boxes, dtype=np.int64)  # (max label + 1, 4): row min, row max, col min, col max
    out: list[tuple[slice, slice] | None] = []
    for k in range(1, n + 1):
        if k >= len(boxes) or boxes[k, 0] > boxes[k, 1]:
            out.append(None)
        else:
            r0, r1, c0, c1 = (int(v) for v in boxes[k])
            out.append((slice(r0, r1 + 1), slice(c0, c1 + 1)))
    return out


def dilate8(mask: np.ndarray) -> np.ndarray:
    """`mask` grown by one cell in all 8 directions (outside the image counts as False).

    What ``scipy.ndimage.binary_dilation(mask, structure=np.ones((3, 3)))`` returns: the 3x3
    square is the product of a row and a column of 3, so two 1-D passes do it.
    """
    mask = np.asarray(mask, dtype=bool)
    rows = mask.copy()
    rows[1:] |= mask[:-1]
    rows[:-1] |= mask[1:]
    out = rows.copy()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out


def graph_components(n: int, src: np.ndarray, dst: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of an undirected graph of `n` nodes given as edge lists.

    Parameters
    ----------
    n : int
        Nodes 0..n-1.
    src, dst : ndarray, shape (e,) int
        Edge i joins src[i] and dst[i] (either order, repeats and self-loops allowed).

    Returns
    -------
    n_components : int
    labels : ndarray, shape (n,) int64
        Component of each node, numbered in order of their smallest node (what
        ``scipy.sparse.csgraph.connected_components(..., directed=False)`` returns).

    Notes
    -----
    Rounds of hooking each edge's larger root onto the smaller, then pointer jumping, all
    vectorised: O(e) per round, a few rounds on layer graphs. A graph that needs more than
    _MAX_ROUNDS is handed to csgraph, so no input costs more than that.
    """
    parent = np.arange(n, dtype=np.int64)
    src = np.asarray(src, dtype=np.int64).ravel()
    dst = np.asarray(dst, dtype=np.int64).ravel()
    for _ in range(_MAX_ROUNDS):
        a, b = parent[src], parent[dst]  # roots: `parent` is flat after each round
        differ = a != b
        if not differ.any():
            break
        src, dst, a, b = src[differ], dst[differ], a[differ], b[differ]
        np.minimum.at(parent, np.maximum(a, b), np.minimum(a, b))  # a root only ever points lower
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
    else:
        return _csgraph_components(n, src, dst)
    is_root = parent == np.arange(n)  # the root of a component is its smallest node
    return int(is_root.sum()), (np.cumsum(is_root) - 1)[parent]


def _csgraph_components(n: int, src: np.ndarray, dst: np.ndarray) -> tuple[int, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    adj = coo_matrix((np.ones(len(src), dtype=np.int8), (src, dst)), shape=(n, n))
    k, labels = connected_components(adj, directed=False)
    return int(k), labels.astype(np.int64)
