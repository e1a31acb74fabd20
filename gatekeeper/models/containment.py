"""Which cell centres of a layer lie inside a mesh: slice at z, then ray parity in four directions.

The print's watertightness (docs/topology.md) needs "inside" from the mesh itself, not from the
rasterised points. A slice of the mesh at height z is a set of segments; a cell centre is
inside when a ray from it crosses them an odd number of times. One ray is fragile: a single
missing triangle opens the slice outline, and every cell beyond the gap along that ray flips.
So four rays vote (+x, -x, +y, -y): a gap flips one of the two x rays of a cell, never both
(it lies on one side of the cell), so a cell keeps at least three right votes unless its row
*and* its column both run through gaps.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MeshContainment"]


class MeshContainment:
    """Point-in-mesh tests for whole layers of cell centres.

    Parameters
    ----------
    vertices : ndarray, shape (v, 3)
        mm (placed on the bed, like the analysis grid).
    faces : ndarray, shape (f, 3) int

    Notes
    -----
    Construction is O(f log f) (triangles sorted by their lowest z with a running maximum of
    their highest z, so the triangles cut by a plane are one binary search away). A query is
    O(t + s * rows_crossed + cells) for t triangles cut and s segments: every segment is
    expanded into the rows (and columns) it crosses, each crossing finds the first cell after
    it arithmetically on an evenly spaced grid (binary search otherwise), and the cells' parity
    is a prefix xor over the layer as a bit string, 64 cells per word operation, then one
    unpack to bools (the cells term). On the dragon (871k faces) at 0.4 mm cells a query is
    ~0.25 ms, 2.5x less than with searchsorted and a per-row xor accumulate; at 0.05 mm
    cells (3.6 M) ~1 ms, 10x less.

    When every row crosses the outline an even number of times (a closed slice, the usual
    case) the row parity is the answer and the columns are not computed.

    Vote: inside when at least 3 of the 4 rays say so; a 2-2 tie (the cell's row and column
    both pass a gap in the slice outline) counts as inside. Reason: "inside" only decides
    which air must not reach the outside; calling a doubtful cell inside can at worst report a
    leak next to a real hole in the mesh (the job is held, and a person looks), while calling
    it outside could hide one (a leaking part is released).

    Examples
    --------
    >>> v = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 4.0]])
    >>> f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> MeshContainment(v, f).inside_mask(1.0, np.array([0.5, 2.5, 3.5]), np.array([0.5])).tolist()
    [[True, True, False]]
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        z = np.ascontiguousarray(vertices[:, 2])[faces]  # (f, 3): only z is needed to index
        zmin = np.minimum(np.minimum(z[:, 0], z[:, 1]), z[:, 2])
        zmax = np.maximum(np.maximum(z[:, 0], z[:, 1]), z[:, 2])
        order = np.argsort(zmin)
        # Faces and the sort order, not sorted corners, are kept: a slice gathers the corners
        # of its few crossing triangles, so building the index copies no (f, 3, 3) array.
        self._vertices = vertices
        self._faces = faces
        self._order = order  # (f,) face indices by ascending lowest z
        # The faces in that order and flat coordinate columns: a slice reads a contiguous run of
        # face rows and gathers 1-D coordinates (no (t, 3, 3) fancy-indexed corner array).
        self._faces_by_zmin = faces[order]  # (f, 3)
        self._columns = [np.ascontiguousarray(vertices[:, a]) for a in range(3)]  # x, y, z (v,)
        self._zmin = zmin[order]
        self._zmax = zmax[order]
        self._zmax_running = np.maximum.accumulate(self._zmax) if len(order) else self._zmax

    def segments(self, z_mm: float) -> np.ndarray:
        """The mesh's cut by the plane z = z_mm.

        Returns
        -------
        ndarray, shape (s, 2, 2)
            Segment end points [[x0, y0], [x1, y1]], mm. A corner counts as above the plane
            when z > z_mm, so a plane through a vertex cuts each neighbouring triangle once
            and the outline stays closed; triangles lying in the plane are left out.
        """
        ends = self._cut(z_mm)  # (2, 2, s): coordinate, end, segment
        return np.ascontiguousarray(ends.transpose(2, 1, 0))

    def _cut(self, z_mm: float) -> np.ndarray:
        """segments(z_mm) laid out as ends[coordinate, end], shape (2, 2, s), mm.

        Contiguous per coordinate and end, so the ray counts work on 1-D runs of numbers.
        """
        hi = int(np.searchsorted(self._zmin, z_mm, side="right"))  # zmin <= z
        lo = int(np.searchsorted(self._zmax_running, z_mm, side="right"))  # first possible zmax > z
        if hi <= lo:
            return np.zeros((2, 2, 0))
        ids = np.compress(self._zmax[lo:hi] > z_mm, self._faces_by_zmin[lo:hi], axis=0)  # (t, 3) straddling
        vx, vy, vz = self._columns
        # Exactly two of the three edges join an above corner to a not-above one: for each
        # triangle take its lone corner (the one on its own side) and its two edges. The
        # above-pattern as a 3-bit code picks the corner order [lone, lone + 1, lone + 2] from
        # a table (instead of a sum, two argmaxes and a where), as flat indices into ids that
        # come out transposed, (3, t), so p, q1, q2 are contiguous rows.
        code = (vz[ids] > z_mm).view(np.uint8) @ _CODE_WEIGHTS  # (t,) in 1..6
        corner = np.take(_LONE_FIRST_T, code, axis=1)  # (3, t) corner column per triangle
        corner += np.arange(0, 3 * len(ids), 3)
        vertex = np.take(ids, corner)  # (3, t) vertex ids: p, q1, q2
        pz, qz = vz[vertex[0]], vz[vertex[1:]]  # (t,), (2, t)
        t = (z_mm - pz) / (qz - pz)  # (2, t); q and p are on opposite sides: no 0/0
        ends = np.empty((2, 2, len(ids)))
        for axis, column in enumerate((vx, vy)):
            # Both ends at once, the same operations per number as one end at a time.
            pc = column[vertex[0]]
            ends[axis] = pc + t * (column[vertex[1:]] - pc)
        return ends

    def inside_mask(self, z_mm: float, xs_mm: np.ndarray, ys_mm: np.ndarray) -> np.ndarray:
        """Whether each cell centre (xs[j], ys[i]) at height z_mm is inside the mesh.

        Parameters
        ----------
        z_mm : float
        xs_mm : ndarray, shape (nx,)
            Cell-centre x, ascending, mm.
        ys_mm : ndarray, shape (ny,)
            Cell-centre y, ascending, mm.

        Returns
        -------
        ndarray, shape (ny, nx) bool
        """
        xs = np.asarray(xs_mm, dtype=np.float64)
        ys = np.asarray(ys_mm, dtype=np.float64)
        if len(xs) == 0 or len(ys) == 0:
            return np.zeros((len(ys), len(xs)), dtype=bool)
        ends = self._cut(z_mm)
        if ends.shape[2] == 0:
            return np.zeros((len(ys), len(xs)), dtype=bool)
        # Rays along x (per row y) and along y (per column x): the same count with axes swapped.
        left, odd_row = _ray_votes(ends, lines=ys, cells=xs, along=0)  # (ny, nx), (ny,)
        if not odd_row.any():
            # Every row crossed the outline an even number of times: no gap lies across a
            # row, so the row parity is exact and the columns cannot change the vote.
            return left
        right = left ^ odd_row[:, None]
        down, odd_column = _ray_votes(ends, lines=xs, cells=ys, along=1)  # (nx, ny), (nx,)
        up = down ^ odd_column[:, None]
        votes = left.astype(np.int8) + right + down.T + up.T
        return votes >= 2


# Corner order [lone, lone + 1, lone + 2] (mod 3) by the 3-bit above-pattern of a triangle
# (bit a set when corner a is above): the lone corner is the only above one (codes 1, 2, 4)
# or the only one not above (6, 5, 3). Codes 0 and 7 do not straddle and never occur.
_CODE_WEIGHTS = np.array([1, 2, 4], dtype=np.uint8)
_LONE_FIRST_T = np.array([[(lone + i) % 3 for lone in (0, 0, 1, 2, 2, 1, 0, 0)] for i in range(3)])  # (3, 8)


def _count_at_or_below(grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """How many grid entries are <= each value: np.searchsorted(grid, values, side="right").

    Parameters
    ----------
    grid : ndarray, shape (n,)
        Ascending positions, mm (cell centres or ray lines; usually evenly spaced).
    values : ndarray, shape (c,)
        mm.

    Returns
    -------
    ndarray, shape (c,) int in 0..n

    Notes
    -----
    On an evenly spaced grid the count is arithmetic, O(c) instead of a binary search per
    value. The guess is then checked exactly (grid[e - 1] <= v < grid[e], with -inf / +inf
    beyond the ends), and only the values where it is off (a tie with a centre that the
    division rounded the wrong way, an uneven grid, NaN) take the binary search, so the
    result is the searchsorted one on every grid.
    """
    n = len(grid)
    if n < 2 or not grid[-1] > grid[0]:
        return np.searchsorted(grid, values, side="right")
    step = (grid[-1] - grid[0]) / (n - 1)
    with np.errstate(over="ignore", invalid="ignore"):  # huge or infinite values: checked below
        guess = np.floor((values - grid[0]) / step)
    guess += 1
    # fmax / fmin (not clip) send NaN to 0 and keep the cast below free of invalid values.
    guess = np.fmin(np.fmax(guess, 0.0, out=guess), n, out=guess).astype(np.intp)
    padded = np.concatenate(([-np.inf], grid, [np.inf]))  # padded[e] = grid[e - 1]
    right = (padded[guess] <= values) & (values < padded[guess + 1])
    if not right.all():
        wrong = np.flatnonzero(~right)
        guess[wrong] = np.searchsorted(grid, values[wrong], side="right")
    return guess


def _ray_votes(ends: np.ndarray, lines: np.ndarray, cells: np.ndarray, along: int) -> tuple[np.ndarray, np.ndarray]:
    """Odd crossings on the low side of each cell, and odd lines, for cells on lines of constant coordinate.

    Parameters
    ----------
    ends : ndarray, shape (2, 2, s)
        Segment end points ends[coordinate, end], mm (MeshContainment._cut).
    lines : ndarray, shape (m,)
        The constant coordinate of each ray line (y for rays along x), ascending.
    cells : ndarray, shape (k,)
        The cell positions along a line (x for rays along x), ascending.
    along : int
        0: rays along x; 1: rays along y.

    Returns
    -------
    low : ndarray, shape (m, k) bool
        An odd number of crossings before each cell. After it: ``low ^ odd_line[:, None]``.
    odd_line : ndarray, shape (m,) bool
        An odd number of crossings on the whole line (it runs through a gap).

    Notes
    -----
    A segment crosses line c when exactly one end has coordinate > c (half-open, so a line
    through a shared end point counts once). Each segment is expanded into the lines it
    crosses, O(s * lines crossed); each crossing toggles the cells after it on its line, a
    scanline fill. The fill is done on bits: the layer is one bit string of m * k cells, row
    after row; a crossing before cell e of line r flips bits r * k + e and (r + 1) * k (a run
    to the end of its own line, so no line leaks into the next), and a prefix xor over
    64-bit words gives every cell's parity, O(c + m * k / 64) word operations plus one unpack
    to bytes. On a closed outline every line has an even number of crossings and both sides
    agree; on a line through a gap the count is odd and the two sides disagree on every cell
    of it, which is what the vote absorbs.
    """
    across = 1 - along
    m, k = len(lines), len(cells)
    (a_across, b_across), (a_along, b_along) = ends[across], ends[along]  # (s,) each
    lo_c = np.minimum(a_across, b_across)
    hi_c = np.maximum(a_across, b_across)
    # Lines c with lo_c < c <= hi_c are crossed (half-open): an index range per segment.
    first, stop = _count_at_or_below(lines, np.concatenate([lo_c, hi_c])).reshape(2, -1)
    count = stop - first  # (s,) lines crossed (>= 0: lo_c <= hi_c)
    crossing = np.flatnonzero(count)  # most segments of a slice cross no line: drop them first
    if len(crossing) == 0:
        return np.zeros((m, k), dtype=bool), np.zeros(m, dtype=bool)
    count = count[crossing]
    seg_of = np.repeat(crossing, count)  # (c,) segment of each crossing
    line_of = np.arange(len(seg_of)) - np.repeat(np.cumsum(count) - count, count) + first[seg_of]
    pa, pb = a_across[seg_of], b_across[seg_of]
    t = (lines[line_of] - pa) / (pb - pa)  # ends differ: no 0/0
    qa = a_along[seg_of]
    position = qa + t * (b_along[seg_of] - qa)  # (c,) where the line is crossed
    first_cell_after = _count_at_or_below(cells, position)  # (c,) in 0..k
    odd_line = (np.bincount(line_of, minlength=m) & 1).astype(bool)  # two crossings cancel
    # Crossings after the last cell (first_cell_after == k) flip no cell, only odd_line.
    on_line = first_cell_after < k
    flip = np.concatenate([(line_of * k + first_cell_after)[on_line], ((line_of + 1) * k)[on_line]])
    # xor.at, so two crossings before the same cell cancel (no sort of the crossings). The
    # words are little-endian: bit i of word w is cell 64 w + i, as unpackbits reads them.
    words = np.zeros((m * k + 1) // 64 + 1, dtype="<u8")  # + 1 bit: the last line's run end
    np.bitwise_xor.at(words, flip >> 6, np.left_shift(np.uint64(1), (flip & 63).astype(np.uint64)))
    for shift in (1, 2, 4, 8, 16, 32):  # prefix xor inside each word: bit i = xor of bits 0..i
        words ^= words << np.uint64(shift)
    top = words >> np.uint64(63)  # (w,) parity of each word's bits
    words ^= -(np.bitwise_xor.accumulate(top) ^ top)  # all ones where the words before are odd
    low = np.unpackbits(words.view(np.uint8), count=m * k, bitorder="little").view(bool).reshape(m, k)
    return low, odd_line
