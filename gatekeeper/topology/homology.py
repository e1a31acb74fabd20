"""Components and holes of one layer image, by linear-time digital topology.

A layer's components are 8-connected (cells touching at an edge or a corner); the holes of a
component are the 4-connected background regions it encloses (docs/topology.md). Holes
are counted from the Euler number under 8-connectivity, read off 2x2 "bit-quads" (Gray
1971): E = (Q1 - Q3 - 2 QD) / 4 and holes = 1 - E per component. Any two foreground pixels
inside one 2x2 window are 8-adjacent, so every window belongs to at most one component and a
bincount by label splits the sum per component in one pass.

`hole_regions` labels the holes themselves (the plain 4-connected background count): it is the
reference the Euler count is tested against, and what hole masks and hole sizes are made of.
"""

from __future__ import annotations

import numpy as np

from gatekeeper.topology.labelling import label

__all__ = ["EIGHT", "FOUR", "label_components", "euler_holes", "hole_regions", "background_holes",
           "label_cells", "euler_holes_cells", "cells_to_image", "fill_components"]

EIGHT = np.ones((3, 3), dtype=bool)  # 8-connectivity (foreground)
FOUR = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)  # 4-connectivity (background, air)

# Bit-quad weights for 8-connectivity, indexed by the window code a + 2b + 4c + 8d
# (a top-left, b top-right, c bottom-left, d bottom-right): Q1 (one pixel) +1, Q3 (three) -1,
# QD (the two diagonals 1+8=9 and 2+4=6) -2. Four times the Euler number is their sum.
_QUAD_WEIGHT = np.zeros(16, dtype=np.int8)
_QUAD_WEIGHT[[1, 2, 4, 8]] = 1
_QUAD_WEIGHT[[7, 11, 13, 14]] = -1
_QUAD_WEIGHT[[6, 9]] = -2


def _has_clear_border(a: np.ndarray) -> bool:
    return not (a[0].any() or a[-1].any() or a[:, 0].any() or a[:, -1].any())


def label_components(image: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected components of a layer image.

    Parameters
    ----------
    image : ndarray, shape (h, w) bool
        Filled cells.

    Returns
    -------
    labels : ndarray, shape (h, w) int32
        0 for empty cells, k for a cell of component k - 1 (components numbered in raster
        order of their first cell).
    n : int
        Number of components.

    Notes
    -----
    O(h w): one labelling pass (topology.labelling) with 8-connectivity.

    Examples
    --------
    >>> labels, n = label_components(np.array([[0, 1], [1, 0]], dtype=bool))
    >>> n
    1
    """
    image = np.asarray(image, dtype=bool)
    if image.size == 0:
        return np.zeros(image.shape, dtype=np.int32), 0
    return label(image, 8)


def euler_holes(labels: np.ndarray, n: int) -> np.ndarray:
    """Holes per 8-connected component, as 1 - Euler number, from 2x2 bit-quads.

    Parameters
    ----------
    labels : ndarray, shape (h, w) int
        Component labels as from `label_components` (0 = empty, k = component k - 1).
    n : int
        Number of components.

    Returns
    -------
    ndarray, shape (n,) int64
        holes[k] = number of 4-connected background regions component k encloses.

    Notes
    -----
    O(h w) bool passes to find the mixed windows, plus O(b) for the b mixed windows (they lie
    on the components' boundaries), so no per-component loop and no second labelling.

    Examples
    --------
    >>> ring = np.ones((3, 3), dtype=bool); ring[1, 1] = False
    >>> labels, n = label_components(ring)
    >>> euler_holes(labels, n).tolist()
    [1]
    >>> diamond = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=bool)
    >>> euler_holes(*label_components(diamond)).tolist()
    [1]
    """
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if not _has_clear_border(labels):
        labels = np.pad(labels, 1)
    fg = labels > 0
    # Window (r, c) covers cells (r..r+1, c..c+1); the clear border means every window that
    # touches a foreground cell is among these (h-1)(w-1). Only mixed windows (some but not
    # all four cells filled) can weigh anything; bool passes find them, codes are read there.
    tl, tr, bl, br = fg[:-1, :-1], fg[:-1, 1:], fg[1:, :-1], fg[1:, 1:]
    mixed = (tl | tr | bl | br) & ~(tl & tr & bl & br)
    where = np.flatnonzero(mixed)
    w1 = mixed.shape[1]
    r, c = np.divmod(where, w1)
    code = (fg[r, c].view(np.uint8) | (fg[r, c + 1].view(np.uint8) << 1) | (fg[r + 1, c].view(np.uint8) << 2)
            | (fg[r + 1, c + 1].view(np.uint8) << 3))
    weight = _QUAD_WEIGHT[code]
    keep = weight != 0
    r, c, weight = r[keep], c[keep], weight[keep]
    # All foreground cells of a window share one label, so the max of the four is that label.
    lab = np.maximum(np.maximum(labels[r, c], labels[r, c + 1]), np.maximum(labels[r + 1, c], labels[r + 1, c + 1]))
    four_euler = np.bincount(lab, weights=weight, minlength=n + 1)[1:]
    return (1 - np.rint(four_euler).astype(np.int64) // 4).astype(np.int64)


def hole_regions(labels: np.ndarray) -> tuple[np.ndarray, int, np.ndarray]:
    """The holes themselves: 4-connected background regions that do not reach the border.

    Parameters
    ----------
    labels : ndarray, shape (h, w) int
        Component labels (0 = empty) as from `label_components`.

    Returns
    -------
    hole_labels : ndarray, shape (h, w) int32
        0 outside any hole, j for a cell of hole j - 1.
    n_holes : int
    owner : ndarray, shape (n_holes,) int64
        The component (0-based) that encloses each hole.

    Notes
    -----
    O(h w): one 4-connected labelling of the background. The owner of a hole is the component
    of the cell just above the hole's first cell in raster order: that cell is filled (it is
    4-adjacent to the hole and not in it), and it cannot be a component nested inside the hole,
    because background of the same hole lies above every nested component.

    Examples
    --------
    >>> ring = np.ones((4, 4), dtype=bool); ring[1:3, 1:3] = False
    >>> holes, n, owner = hole_regions(label_components(ring)[0])
    >>> (n, owner.tolist(), int((holes > 0).sum()))
    (1, [0], 4)
    """
    labels = np.asarray(labels)
    padded = not _has_clear_border(labels)
    work = np.pad(labels, 1) if padded else labels
    background = work == 0
    air, n_air = label(background, 4)
    outside = air[0, 0]  # the clear border is one background region
    if n_air <= 1:
        hole_labels = np.zeros(labels.shape, dtype=np.int32)
        return hole_labels, 0, np.zeros(0, dtype=np.int64)
    # Renumber: outside -> 0, the others 1..n_air-1 in raster order of first cell.
    remap = np.arange(n_air + 1, dtype=np.int32)
    remap[outside] = 0
    remap[outside + 1:] -= 1
    holes = remap[air]
    flat = np.flatnonzero(holes)
    first_lab, first_at = np.unique(holes.ravel()[flat], return_index=True)
    first_flat = flat[first_at]
    r, c = np.divmod(first_flat, work.shape[1])
    owner = work[r - 1, c].astype(np.int64) - 1
    if padded:
        holes = holes[1:-1, 1:-1]
    return holes, int(n_air - 1), owner


def background_holes(labels: np.ndarray, n: int) -> np.ndarray:
    """Holes per component by counting enclosed 4-connected background regions (the reference).

    Parameters
    ----------
    labels : ndarray, shape (h, w) int
    n : int
        Number of components.

    Returns
    -------
    ndarray, shape (n,) int64

    Notes
    -----
    O(h w). Gives the same counts as `euler_holes` (tested exhaustively on 4x4 images).

    Examples
    --------
    >>> two = np.zeros((5, 8), dtype=bool); two[1:4, 1:4] = two[1:4, 4:7] = True
    >>> two[2, 2] = two[2, 5] = False
    >>> background_holes(*label_components(two)).tolist()
    [2]
    """
    _, n_holes, owner = hole_regions(labels)
    return np.bincount(owner, minlength=n).astype(np.int64)[:n]


# -- sparse forms: a layer of a thin shell fills ~1 % of its crop, so work on its cells ---------

def _member(sorted_cells: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(is query in sorted_cells, its position there) by binary search."""
    pos = np.searchsorted(sorted_cells, query)
    pos_c = np.minimum(pos, len(sorted_cells) - 1)
    return sorted_cells[pos_c] == query, pos_c


def label_cells(cells: np.ndarray, width: int) -> tuple[np.ndarray, int]:
    """8-connected components of a set of cells given as sorted flat indices of a crop.

    Parameters
    ----------
    cells : ndarray, shape (k,) int64
        Sorted, distinct flat indices r * width + c of the filled cells of a crop whose outer
        ring is empty (so a flat neighbour never wraps to the next row).
    width : int
        The crop's width w.

    Returns
    -------
    labels : ndarray, shape (k,) int64
        0-based component of each cell, numbered in raster order of their first cell (the
        numbering of `label_components`, so dense and sparse views name components alike).
    n : int

    Notes
    -----
    O(k log k): four binary searches for the forward 8-neighbours, one sparse connected
    components pass; independent of the crop's area.

    Examples
    --------
    >>> label_cells(np.array([6, 10, 18]), 5)[0].tolist()  # (1,1) and (2,0) touch at a corner
    [0, 0, 1]
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    k = len(cells)
    if k == 0:
        return np.zeros(0, dtype=np.int64), 0
    src, dst = [], []
    for off in (1, width - 1, width, width + 1):
        hit, pos = _member(cells, cells + off)
        src.append(np.flatnonzero(hit))
        dst.append(pos[hit])
    src, dst = np.concatenate(src), np.concatenate(dst)
    n, comp = connected_components(coo_matrix((np.ones(len(src), np.int8), (src, dst)), shape=(k, k)),
                                   directed=False)
    # Renumber by first appearance in raster order (cells are sorted).
    first = np.full(n, k, dtype=np.int64)
    np.minimum.at(first, comp, np.arange(k))
    rank = np.empty(n, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(n)
    return rank[comp], int(n)


def euler_holes_cells(cells: np.ndarray, labels: np.ndarray, n: int, width: int) -> np.ndarray:
    """Holes per component from 2x2 bit-quads, on the cells alone (the sparse `euler_holes`).

    Parameters
    ----------
    cells : ndarray, shape (k,) int64
        Sorted flat indices of the filled cells (crop with an empty outer ring).
    labels : ndarray, shape (k,) int
        0-based component of each cell.
    n : int
    width : int

    Returns
    -------
    ndarray, shape (n,) int64

    Notes
    -----
    O(k) gathers for the at most 4 k windows holding a filled cell (the only ones that can
    weigh anything), plus one memset of the crop's rows for the scratch image.

    Examples
    --------
    >>> cells = np.array([6, 7, 8, 11, 13, 16, 17, 18])  # a 3x3 ring in a 5x5 crop
    >>> euler_holes_cells(cells, np.zeros(8, dtype=int), 1, 5).tolist()
    [1]
    """
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    # Window with top-left cell p covers p, p+1, p+w, p+w+1; those holding a cell c have
    # p in {c, c-1, c-w, c-w-1}. A scratch label image of the crop's bounding rows makes the
    # codes plain gathers (allocating it is one memset, far cheaper than sorting the windows).
    size = int(cells[-1]) + width + 2
    image = np.zeros(size, dtype=np.int64)
    image[cells] = labels + 1
    mark = np.zeros(size, dtype=bool)
    for off in (0, 1, width, width + 1):
        mark[np.maximum(cells - off, 0)] = True
    windows = np.flatnonzero(mark)
    corners = [image[windows + off] for off in (0, 1, width, width + 1)]
    code = ((corners[0] > 0).view(np.uint8) | ((corners[1] > 0).view(np.uint8) << 1)
            | ((corners[2] > 0).view(np.uint8) << 2) | ((corners[3] > 0).view(np.uint8) << 3))
    lab = np.maximum(np.maximum(corners[0], corners[1]), np.maximum(corners[2], corners[3])) - 1
    weight = _QUAD_WEIGHT[code]
    four_euler = np.bincount(lab, weights=weight, minlength=n)[:n]
    return (1 - np.rint(four_euler).astype(np.int64) // 4).astype(np.int64)


def cells_to_image(cells: np.ndarray, labels: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The dense label image (0 empty, k = component k - 1) of sparse cells, shape `shape` int32.

    Examples
    --------
    >>> cells_to_image(np.array([0, 3]), np.array([0, 1]), (2, 2)).tolist()
    [[1, 0], [0, 2]]
    """
    image = np.zeros(shape, dtype=np.int32)
    image.ravel()[cells] = labels + 1
    return image


def _joined(n_nodes: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of a small graph: for each node, the smallest node id of its component.

    Parameters
    ----------
    n_nodes : int
    a, b : ndarray, shape (m,) int
        The edges (a[i], b[i]), each pair once (a layer's component-region touches: a few dozen).

    Notes
    -----
    Min-label propagation with pointer jumping, O(m) per round and a few rounds: for the
    graphs of one layer it takes tens of microseconds, where building a scipy sparse matrix
    for csgraph.connected_components took 0.4 ms (96 of the dragon's 198 lower layers need one).

    Examples
    --------
    >>> _joined(5, np.array([0, 3]), np.array([2, 4])).tolist()
    [0, 1, 0, 3, 3]
    """
    label = np.arange(n_nodes)
    while True:
        low = np.minimum(label[a], label[b])
        new = label.copy()
        np.minimum.at(new, a, low)
        np.minimum.at(new, b, low)
        new = new[new]  # jump: a node takes its label's label
        if np.array_equal(new, label):
            return label
        label = new


def fill_components(cells: np.ndarray, labels: np.ndarray, n: int, holes: np.ndarray, width: int,
                    air_labels: np.ndarray, fill: np.ndarray) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    """Components and holes after whole in-layer air regions are filled in (the printed solid).

    Parameters
    ----------
    cells, labels : ndarray, shape (k,)
        Sorted flat crop indices of the filled cells and their 0-based components.
    n : int
    holes : ndarray, shape (n,) int
    width : int
    air_labels : ndarray, shape (h, w) int
        4-connected air regions of the crop (0 filled, 1 the margin's, 2.. enclosed in-layer).
    fill : ndarray, shape (n_air + 1,) bool
        Which air regions become solid (never 0 or 1).

    Returns
    -------
    solid_labels : ndarray, shape (k,) int64
        0-based solid component of each filled cell, numbered in raster order of first cell
        (the order a dense labelling of the solid image gives); `labels` itself (int64) when
        nothing merges, so a caller can tell by identity that the components kept their names.
    n_solid : int
    solid_holes : ndarray, shape (n_solid,) int64
        A filled-in region was a hole of exactly one of the components it merges; the rest of
        their holes stay.
    region_component : ndarray, shape (n_air + 1,) int64
        Solid component each filled-in region joins; -1 for the others.

    Notes
    -----
    O(k): the regions a component touches are read at its cells' 8 neighbours (a region's cells
    border only filled cells, so every merge is seen there); no labelling of the solid image,
    which holds the model's whole inside.

    Examples
    --------
    >>> ring = np.zeros((5, 5), dtype=bool); ring[1:4, 1:4] = True; ring[2, 2] = False
    >>> dot_air = np.where(ring, 0, 1); dot_air[2, 2] = 2
    >>> cells = np.flatnonzero(ring)
    >>> out = fill_components(cells, np.zeros(len(cells), int), 1, np.array([1]), 5, dot_air, np.array([0, 0, 1], bool))
    >>> (out[1], out[2].tolist(), out[3].tolist())
    (1, [0], [-1, -1, 0])
    """
    n_air = len(fill) - 1
    filled_in = np.flatnonzero(fill)
    if n == 1:
        # One component (a sliced layer, most shells): every filled-in region borders only it,
        # so nothing merges and each such region was one of its holes; no neighbours to read.
        region_component = np.full(n_air + 1, -1, dtype=np.int64)
        region_component[filled_in] = 0
        return labels.astype(np.int64, copy=False), 1, holes.astype(np.int64) - len(filled_in), region_component
    flat_air = air_labels.ravel()
    offsets = np.array([-width - 1, -width, -width + 1, -1, 1, width - 1, width, width + 1])
    around = flat_air[(cells[:, None] + offsets).ravel()]  # (8k,) air label next to each cell
    touch = fill[around]
    comp_of = np.repeat(labels, 8)[touch]
    region_of = around[touch]
    # Usual case: each filled-in region touches one component only (a shell around its inside):
    # nothing merges, and the components keep their names.
    key = region_of * n + comp_of
    span = (n_air + 1) * n
    pair = np.flatnonzero(np.bincount(key, minlength=span)) if span <= 1 << 22 else np.unique(key)
    if len(pair) == np.count_nonzero(np.bincount(region_of, minlength=n_air + 1)):
        region_component = np.full(n_air + 1, -1, dtype=np.int64)
        region_component[pair // n] = pair % n
        solid_holes = holes.astype(np.int64) - np.bincount(pair % n, minlength=n)
        return labels.astype(np.int64, copy=False), n, solid_holes, region_component
    # Graph: components 0..n-1, regions n + label; filled-in regions glue their neighbours.
    group = _joined(n + n_air + 1, pair % n, n + pair // n)
    comp_group = group[:n]
    # Number the solid components by their first filled component (raster order of first cell).
    first = np.full(group.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, comp_group, np.arange(n))
    used = np.unique(comp_group)
    rank = np.full(group.max() + 1, -1, dtype=np.int64)
    rank[used[np.argsort(first[used], kind="stable")]] = np.arange(len(used))
    n_solid = len(used)
    solid_holes = np.bincount(rank[comp_group], weights=holes, minlength=n_solid).astype(np.int64)
    region_component = np.full(n_air + 1, -1, dtype=np.int64)
    region_component[filled_in] = rank[group[n + filled_in]]
    solid_holes -= np.bincount(region_component[filled_in], minlength=n_solid).astype(np.int64)
    return rank[comp_group][labels], n_solid, solid_holes, region_component
