"""Ripser persistence of layer components: the paper's way of counting holes, and hole sizes.

The paper computes H1 of each layer component with Ripser on its points. Here the points are
the component's cell centres (cell size 1): the Vietoris-Rips complex at eps in [sqrt 2, 2) is
the nerve of closed unit squares, one per cell, so its H0 counts 8-connected components and
its H1 the 4-connected background regions they enclose (docs/topology.md). Only pairs of
8-neighbours (distance 1 or sqrt 2) are ever needed, so the distance matrix is sparse with
about 4 entries per cell; a dense one would need ~7 GB for 30,000 cells. Ripser stores
distances as float32, so the threshold is 1.5 cells, never sqrt 2 exactly.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

__all__ = ["RIPS_EPS", "neighbour_distance_matrix", "ripser_diagrams", "ripser_betti", "ripser_holes",
           "hole_bar"]

RIPS_EPS = 1.5  # cells: strictly between sqrt 2 and 2, safe in float32

# The four "forward" 8-neighbour offsets (drow, dcol); with their mirror images they are all 8.
_FORWARD = ((0, 1), (1, -1), (1, 0), (1, 1))


def neighbour_distance_matrix(cells_rc: np.ndarray) -> sparse.coo_matrix:
    """Sparse distances between 8-neighbouring cells, in cells (1 or sqrt 2).

    Parameters
    ----------
    cells_rc : ndarray, shape (m, 2) int
        Distinct (row, column) cells.

    Returns
    -------
    scipy.sparse.coo_matrix, shape (m, m)
        Upper-triangle-or-lower entries for each 8-adjacent pair once; absent pairs are at
        infinite distance for Ripser.

    Notes
    -----
    O(m + bbox cells): an index image over the cells' bounding box, four shifted lookups.

    Examples
    --------
    >>> neighbour_distance_matrix(np.array([[0, 0], [0, 1], [1, 1]])).nnz
    3
    """
    cells_rc = np.asarray(cells_rc, dtype=np.int64).reshape(-1, 2)
    m = len(cells_rc)
    if m == 0:
        return sparse.coo_matrix((0, 0))
    r = cells_rc[:, 0] - cells_rc[:, 0].min() + 1
    c = cells_rc[:, 1] - cells_rc[:, 1].min() + 1
    index = np.full((int(r.max()) + 2, int(c.max()) + 2), -1, dtype=np.int64)  # bbox + margin
    index[r, c] = np.arange(m)
    rows, cols, dists = [], [], []
    for dr, dc in _FORWARD:
        other = index[r + dr, c + dc]
        ok = other >= 0
        rows.append(np.flatnonzero(ok))
        cols.append(other[ok])
        dists.append(np.full(int(ok.sum()), np.hypot(dr, dc)))
    return sparse.coo_matrix((np.concatenate(dists), (np.concatenate(rows), np.concatenate(cols))), shape=(m, m))


def ripser_diagrams(cells_rc: np.ndarray, thresh: float = RIPS_EPS) -> list[np.ndarray]:
    """Ripser's H0 and H1 diagrams of cell centres, on the sparse 8-neighbour matrix.

    Parameters
    ----------
    cells_rc : ndarray, shape (m, 2) int
    thresh : float
        Filtration threshold, in cells.

    Returns
    -------
    list of two ndarrays, shapes (p, 2) and (q, 2)
        (birth, death) pairs of H0 and H1, in cells; death is inf for a class alive at thresh.

    Notes
    -----
    Ripser on a flag complex of m vertices and <= 4m edges; in practice close to linear in m at
    this threshold (only unit squares and right triangles form).

    Examples
    --------
    >>> h0, h1 = ripser_diagrams(np.array([[0, 0], [0, 1], [5, 5]]))
    >>> int(np.isinf(h0[:, 1]).sum()), len(h1)  # two pieces survive, no loop
    (2, 0)
    """
    from ripser import ripser  # imported here: a plain `gatekeeper analyze` does not pay for it

    cells_rc = np.asarray(cells_rc).reshape(-1, 2)
    if len(cells_rc) == 0:
        return [np.zeros((0, 2)), np.zeros((0, 2))]
    if len(cells_rc) == 1:  # ripser rejects a 1x1 sparse matrix without entries on some builds
        return [np.array([[0.0, np.inf]]), np.zeros((0, 2))]
    dgms = ripser(neighbour_distance_matrix(cells_rc), distance_matrix=True, maxdim=1, thresh=thresh)["dgms"]
    return [np.asarray(d, dtype=np.float64) for d in dgms]


def ripser_betti(cells_rc: np.ndarray, eps: float = RIPS_EPS) -> tuple[int, int]:
    """(H0, H1) ranks of the Rips complex of the cells at scale eps: bars with birth <= eps < death.

    Examples
    --------
    >>> ring = np.array([(r, c) for r in range(3) for c in range(3) if (r, c) != (1, 1)])
    >>> ripser_betti(ring)
    (1, 1)
    >>> ripser_betti(np.array([[0, 1], [1, 0], [1, 2], [2, 1]]))  # the diamond
    (1, 1)
    """
    h0, h1 = ripser_diagrams(cells_rc, thresh=eps)
    alive = lambda d: int(np.count_nonzero((d[:, 0] <= eps) & (d[:, 1] > eps)))  # noqa: E731
    return alive(h0), alive(h1)


def ripser_holes(labels: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """H0 and H1 per component by Ripser on each component's cells (the paper's way).

    Parameters
    ----------
    labels : ndarray, shape (h, w) int
        Component labels (0 = empty, k = component k - 1).
    n : int

    Returns
    -------
    h0, h1 : ndarray, shape (n,) int64
        h0 is 1 for every component (a check of 8-connectivity); h1 its holes.

    Notes
    -----
    One Ripser run per component, each near-linear in the component's cells; much slower in
    the constant than `euler_holes`, which the benchmark measures.

    Examples
    --------
    >>> ring = np.ones((3, 3), dtype=int); ring[1, 1] = 0
    >>> [a.tolist() for a in ripser_holes(ring, 1)]
    [[1], [1]]
    """
    from gatekeeper.topology.labelling import bounding_boxes

    h0 = np.zeros(n, dtype=np.int64)
    h1 = np.zeros(n, dtype=np.int64)
    if n == 0:  # an empty layer's (0, 0) image has no boxes
        return h0, h1
    for k, sl in enumerate(bounding_boxes(labels, n)):
        if sl is None:
            continue
        rr, cc = np.nonzero(labels[sl] == k + 1)
        h0[k], h1[k] = ripser_betti(np.column_stack([rr, cc]))
    return h0, h1


def hole_bar(ring_rc: np.ndarray, max_cells: int = 2000) -> tuple[float, float] | None:
    """The most persistent H1 bar of the cells bordering one hole: its (birth, death), in cells.

    Parameters
    ----------
    ring_rc : ndarray, shape (m, 2) int
        The filled cells 8-adjacent to the hole.
    max_cells : int
        Above this the dense full-scale Rips run would cost too much; None is returned.

    Returns
    -------
    (birth, death) or None
        birth is 1 or sqrt 2 (when the ring closes), death the scale at which the hole fills in,
        which grows with the hole's width (about sqrt 3 times its radius for a round hole).

    Notes
    -----
    O(m^2) memory for the dense matrix of the ring alone (not the whole component), which is
    why it is capped. The ring is what bounds the hole, so its longest bar is the hole's.

    Examples
    --------
    >>> ring = np.array([(r, c) for r in range(3) for c in range(3) if (r, c) != (1, 1)])
    >>> birth, death = hole_bar(ring)
    >>> (birth, death)  # the one-cell hole fills in across the diagonal of its 3x3 ring
    (1.0, 2.0)
    """
    from ripser import ripser

    ring_rc = np.asarray(ring_rc, dtype=np.float64).reshape(-1, 2)
    if len(ring_rc) < 4 or len(ring_rc) > max_cells:
        return None
    h1 = ripser(ring_rc, maxdim=1)["dgms"][1]
    if len(h1) == 0:
        return None
    k = int(np.argmax(h1[:, 1] - h1[:, 0]))
    return float(h1[k, 0]), float(h1[k, 1])
