"""A mesh as a point source: surface samples of the triangles crossing each slab, on demand.

A mesh's vertices alone leave gaps wherever a triangle is wider than a raster cell (the
paper's raw dragon leaks). Each slab's crossing triangles are sampled so that neighbouring
samples are at most xy_step apart in xy: steep triangles on level lines (or, given the layer
grid, on the layer boundaries), the others on a barycentric grid; only the slab's part is made.
Why this is enough, and what it costs, is in docs/topology.md ("Densifying a mesh").
May import: numpy and the leaf columns (the pure analysis core: no printer, no files).
"""

from __future__ import annotations

import math

import numpy as np

from gatekeeper.columns import column_bounds

__all__ = ["MeshSource", "edge_steps", "vertex_bounds"]

_CHUNK_POINTS = 4_000_000  # samples made per batch of triangles: bounds the temporaries (~100 MB)


def edge_steps(vertices: np.ndarray, faces: np.ndarray, xy_step_mm: float, z_step_mm: float, *,
               squared: bool = False) -> np.ndarray:
    """Each triangle edge's length in sample steps: max(|edge_xy| / xy_step, |edge_z| / z_step).

    Parameters
    ----------
    vertices : ndarray, shape (v, 3)
    faces : ndarray, shape (f, 3) int

    Returns
    -------
    ndarray, shape (f, 3) float64
        Column k is the edge opposite corner k (between corners k+1 and k+2). An edge of
        length L steps needs ceil(L) divisions for neighbouring samples to be within a step.
        With `squared`, L**2 (no square root: enough to compare against one step).
    """
    steps = np.empty((len(faces), 3))
    # Contiguous float32 columns gather about twice as fast; the counts need no more digits.
    coords = [np.ascontiguousarray(vertices[:, axis], dtype=np.float32)[faces] for axis in range(3)]
    inv_xy, inv_z = np.float32(1 / xy_step_mm**2), np.float32(1 / z_step_mm**2)
    for k in range(3):
        a, b = (k + 1) % 3, (k + 2) % 3
        dx, dy, dz = (c[:, b] - c[:, a] for c in coords)
        steps[:, k] = np.maximum((dx * dx + dy * dy) * inv_xy, dz * dz * inv_z)
    if squared:
        return steps
    np.sqrt(steps, out=steps)
    return steps


class MeshSource:
    """Points of a mesh, slab by slab: its vertices plus level-line or grid samples of each triangle.

    Parameters
    ----------
    vertices : ndarray, shape (v, 3)
        mm, placed on the bed.
    faces : ndarray, shape (f, 3) int
    xy_step_mm : float
        Largest xy gap between neighbouring samples (the analysis uses r / 2).
    z_step_mm : float
        Largest z gap between neighbouring samples (the analysis uses overlap / 2), so every
        overlap band holds samples of every triangle crossing it.
    reuse_previous_slab : bool
        Keep the upper half of each slab's points for the next, overlapping slab (see
        `points_in`); with layers, a chunk of layers. False recomputes every slab (the
        behaviour before; benchmarks and tests compare).
    layers : (z0_mm, layer_height_mm, overlap_mm) or None
        The layer grid the slabs will come from: pass ``(grid.z0, grid.layer_height_mm,
        grid.overlap_mm)`` of the LayerGrid the analysis uses (0 < overlap < layer height;
        z_step_mm must be <= overlap / 2): samples placed for that grid's slabs and bands
        (about half as many on steep triangles), with the guarantees of `points_in`. Any z
        range may still be queried. None: samples z_step apart.

    Attributes
    ----------
    bounds_mm : ndarray, shape (2, 3)
    points_yielded : int
        Points returned by every `points_in` call so far, and counted by `layer_raster` (the
        report's point count).

    Notes
    -----
    Construction is O(f log f): triangles are sorted by their lowest z, with a running
    maximum of their highest z, so the triangles crossing a slab are one binary search
    away. Without layers a triangle is steep when |grad z| >= 2 z_step / xy_step (consecutive
    level lines at most xy_step / 2 apart in xy); triangles whose edges are all shorter than a
    step add nothing to their own corners and are skipped. With layers see `_init_layered`.
    A slab query is O(log f + t + k) for t candidate triangles and k samples; memory is O(k),
    made in batches of at most a few million samples (with layers, chunks of about a million).

    Examples
    --------
    >>> tri = np.array([[0, 0, 0], [4, 0, 0], [0, 0, 4.0]])
    >>> src = MeshSource(tri, np.array([[0, 1, 2]]), xy_step_mm=1.0, z_step_mm=1.0)
    >>> pts = src.points_in(1.0, 2.0)
    >>> sorted(set(pts[:, 2].tolist()))
    [1.0]
    >>> grid = MeshSource(tri, np.array([[0, 1, 2]]), xy_step_mm=1.0, z_step_mm=0.25, layers=(0.0, 1.0, 0.5))
    >>> sorted(set(grid.points_in(0.75, 2.25)[:, 2].tolist()))  # layer 1: its two boundaries' lines
    [1.0, 2.0]
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, xy_step_mm: float, z_step_mm: float, *,
                 reuse_previous_slab: bool = True, layers: tuple[float, float, float] | None = None):
        if not (xy_step_mm > 0 and z_step_mm > 0 and math.isfinite(xy_step_mm) and math.isfinite(z_step_mm)):
            raise ValueError(f"sample steps must be positive, got xy {xy_step_mm}, z {z_step_mm}")
        self._layers = None
        if layers is not None:
            z0, dz, o = (float(x) for x in layers)
            if not (math.isfinite(z0) and math.isfinite(dz) and 0 < o < dz):
                raise ValueError(f"layers must be (z0, layer height, overlap) with 0 < overlap < layer height, "
                                 f"got {layers}")
            if z_step_mm > 0.5 * o * (1 + 1e-12):  # the grid-sampled triangles' band guarantee needs it
                raise ValueError(f"with layers, z_step_mm ({z_step_mm}) must be at most overlap / 2 ({0.5 * o})")
            self._layers = (z0, dz, o)
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.xy_step_mm = float(xy_step_mm)
        self.z_step_mm = float(z_step_mm)
        self.points_yielded = 0
        self.reuse_previous_slab = bool(reuse_previous_slab)
        self._tail = None  # (z_from, z_to, (k, 3) points with z in [z_from, z_to)) of the last slab
        self._chunk = None  # with layers: (z_from, z_to, (k, 3) points with z in [z_from, z_to), their z)
        self._chunk_layers = 1  # layers in the next chunk
        self._cell_chunk = None  # with layers: the cells of a chunk of layers, for `layer_raster`
        self._cell_layers = 1  # layers in the next cell chunk
        order = np.argsort(vertices[:, 2])  # any order among equal z will do
        self._vertices = vertices[order]  # (v, 3) ascending z, for the vertices of a slab
        self._vz = self._vertices[:, 2]
        self.bounds_mm = vertex_bounds(vertices)
        if self._layers is not None:
            steps, faces = self._init_layered(vertices, faces)
        else:
            steps, faces = self._init_free(vertices, faces)
        # The grid grows from the corner opposite the longest edge, along its two edges, each
        # divided by its own count: a sliver (two long edges, one short) then costs
        # long x short samples, not long x long as an isotropic barycentric grid would.
        apex = np.argmax(steps, axis=1)  # (t,) corner opposite the longest edge
        rows = np.arange(len(faces))
        first, second = (apex + 1) % 3, (apex + 2) % 3
        # np.take(axis=0) gathers rows of an (n, 3) array several times faster than fancy indexing.
        origin = np.take(vertices, faces[rows, apex], axis=0)  # (t, 3) V
        e1 = np.take(vertices, faces[rows, first], axis=0) - origin  # (t, 3) V -> next corner: steps between rows
        e2 = np.take(vertices, faces[rows, second], axis=0) - origin  # (t, 3) V -> other corner: along a row
        n1 = np.maximum(np.ceil(steps[rows, second] - 1e-9), 1)  # e1 is opposite `second`
        n2 = np.maximum(np.ceil(steps[rows, first] - 1e-9), 1)
        n3 = np.maximum(np.ceil(steps[rows, apex] - 1e-9), 1)  # the far edge, sampled on its own
        z_a, z_b, z_c = origin[:, 2], origin[:, 2] + e1[:, 2], origin[:, 2] + e2[:, 2]
        zmin = np.minimum(np.minimum(z_a, z_b), z_c)
        zmax = np.maximum(np.maximum(z_a, z_b), z_c)
        by_zmin = np.argsort(zmin, kind="stable")
        self._origin, self._e1, self._e2 = (np.take(a, by_zmin, axis=0) for a in (origin, e1, e2))
        self._n1, self._n2, self._n3 = n1[by_zmin], n2[by_zmin], n3[by_zmin]  # (t,) float divisions
        self._zmin = zmin[by_zmin]  # (t,) ascending
        self._zmax = zmax[by_zmin]
        self._zmax_running = np.maximum.accumulate(self._zmax) if len(self._zmax) else self._zmax

    def _init_free(self, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Without a layer grid: level lines every z_step for steep triangles (as before layers existed).

        Returns
        -------
        (steps, faces) : ndarray, shape (t, 3) float and (t, 3) int
            The grid-sampled triangles and their edges' lengths in steps (`edge_steps`).
        """
        steps = (edge_steps(vertices, faces, self.xy_step_mm, self.z_step_mm, squared=True) if len(faces)
                 else np.zeros((0, 3)))
        # Triangles whose edges are all within a step add nothing to their corners (vertices).
        longest = np.maximum(np.maximum(steps[:, 0], steps[:, 1]), steps[:, 2])  # (f,) faster than max(axis=1)
        dense = np.flatnonzero(longest > 1 + 2e-9)  # squared steps
        steps, faces = np.sqrt(steps[dense]), faces[dense]
        # Steep triangles are sampled along level lines z = k * z_step (points xy_step apart on
        # each), the rest on a barycentric grid. Level lines are right when consecutive ones
        # lie at most xy_step / 2 apart in xy, i.e. |grad z| >= 2 z_step / xy_step: then a
        # wall costs (height / z_step) x (width / xy_step) samples, where a grid whose edges
        # all climb would need (height / z_step)^2.
        # Corner coordinates as flat (t, 3) arrays per axis: gathers and the normal's products on
        # contiguous columns (np.cross and the (t, 3, 3) corner array were half the build).
        cx, cy, cz = (np.ascontiguousarray(vertices[:, a])[faces] for a in range(3))  # (t, 3) each
        u = [c[:, 1] - c[:, 0] for c in (cx, cy, cz)]  # (t,) x, y, z of corner 1 - corner 0
        w = [c[:, 2] - c[:, 0] for c in (cx, cy, cz)]  # corner 2 - corner 0
        normal = (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0])  # np.cross
        steep = _xy_length(normal[0], normal[1]) >= (2 * self.z_step_mm / self.xy_step_mm) * np.abs(normal[2])
        steep &= (normal[0] != 0) | (normal[1] != 0) | (normal[2] != 0)  # zero-area: the grid
        self._init_levels(cx[steep], cy[steep], cz[steep])
        return steps[~steep], faces[~steep]

    def _init_layered(self, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """With the layer grid (z0, dz, o): sort the triangles into four kinds by what they need.

        With s = xy_step, g = |grad z| of a triangle and B_b = z0 + b dz the layer boundaries
        (each the middle of band b, so in band b and in the slabs of layers b - 1 and b):

        - small (every edge <= s in xy) and less than o tall: nothing. Such a triangle cannot
          reach a band or a slab (both at least o tall, half-open) without a corner in it, and
          its corners are vertices, which every slab returns; any point of it is within s of
          any of its corners.
        - small and at least o tall: one point on each boundary B_b it crosses. A band or slab
          it reaches without a corner inside is crossed whole, so holds a boundary.
        - steep (g >= o / s): level lines at B_b + j dz / m, j < m, m = ceil(dz / (g s)), with
          points on them and, where the lines' ends are too far apart, on the edges
          (`_init_levels`); every point of the triangle in a slab is then within s of one of its
          samples in that slab, and every band holds a line of each triangle crossing it.
        - the rest (shallow): the barycentric grid of steps (xy_step, z_step), as without
          layers; z_step <= o / 2 puts a sample of each edge crossing a band inside it.

        Returns
        -------
        (steps, faces) : ndarray, shape (t, 3) float and (t, 3) int
            The grid-sampled triangles and their edges' lengths in steps (`edge_steps`).
        """
        z0, dz, o = self._layers
        s = self.xy_step_mm
        cx, cy, cz = (np.ascontiguousarray(vertices[:, a])[faces] for a in range(3))  # (f, 3) each, mm
        u = [c[:, 1] - c[:, 0] for c in (cx, cy, cz)]  # (f,) x, y, z of corner 1 - corner 0
        w = [c[:, 2] - c[:, 0] for c in (cx, cy, cz)]  # corner 2 - corner 0
        # Squared xy edge lengths from the two corner-0 edges and their difference (the third).
        longest_xy2 = np.maximum(np.maximum(u[0] * u[0] + u[1] * u[1], w[0] * w[0] + w[1] * w[1]),
                                 (w[0] - u[0]) ** 2 + (w[1] - u[1]) ** 2)  # (f,) the xy diameter, squared
        extent = np.maximum(np.maximum(u[2], w[2]), 0) - np.minimum(np.minimum(u[2], w[2]), 0)  # (f,) z, mm
        # The margins err towards sampling: a triangle exactly s wide or o tall is treated as bigger.
        small = longest_xy2 <= s * s * (1 - 1e-9)
        anchor = small & (extent >= o * (1 - 1e-9))
        normal = (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0])  # np.cross
        across = _xy_length(normal[0], normal[1])  # g = across / |normal z|
        upright = np.abs(normal[2])
        # g >= o / s: a slab's lowest line (B_b, o / 2 above its floor) is then <= s / 2 away in xy
        # from every point of the triangle below it, and likewise its highest line from above.
        steep = ~small & (across >= (o / s) * upright) & (across > 0)
        levels = np.flatnonzero(steep | anchor)
        is_steep = steep[levels]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_g = np.where(is_steep, upright[levels] / across[levels], 0.0)  # (t,) 1 / g, 0 for walls
        lines = np.maximum(np.ceil(dz * inv_g / s - 1e-9), 1)  # (t,) m: lines <= s apart in xy
        grid = np.flatnonzero(~small & ~steep)
        corners = [np.take(c, levels, axis=0) for c in (cx, cy, cz)]
        # The per-face temporaries go before _init_levels makes its own: ~40 % lower peak for the
        # build, which in a fresh (forked) process is paid in page faults (0.06 s of 0.2 s).
        del cx, cy, cz, u, w, longest_xy2, extent, small, anchor, normal, across, upright, steep
        self._init_levels(*corners, per_layer=lines, single=~is_steep, inv_g=inv_g)
        del corners
        faces = np.take(faces, grid, axis=0)
        steps = (np.sqrt(edge_steps(vertices, faces, self.xy_step_mm, self.z_step_mm, squared=True))
                 if len(grid) else np.zeros((0, 3)))
        return steps, faces

    def _init_levels(self, cx: np.ndarray, cy: np.ndarray, cz: np.ndarray, *, per_layer: np.ndarray | None = None,
                     single: np.ndarray | None = None, inv_g: np.ndarray | None = None) -> None:
        """Steep triangles, corners sorted by z and indexed by their lowest z.

        Parameters
        ----------
        cx, cy, cz : ndarray, shape (t, 3)
            x, y and z of each steep triangle's three corners, mm.
        per_layer : ndarray, shape (t,) float (whole numbers >= 1), or None
            With layers: the triangle's lines per layer height m (at z0 + (b + j / m) dz).
        single : ndarray, shape (t,) bool, or None
            With layers: one point per line (the line's end on the low-high edge), not a row.
        inv_g : ndarray, shape (t,) float, or None
            With layers: 1 / |grad z| of each triangle (0 for a vertical one).

        Notes
        -----
        With layers, the points of each line are placed min(2 (s - reach), s) apart and an edge
        whose lines' ends leave a gap gets points of its own, so every point of the triangle in
        a slab has a sample within s = xy_step (the proof: docs/topology.md, "Densifying a mesh").
        """
        z0, z1, z2 = cz[:, 0], cz[:, 1], cz[:, 2]
        # First lowest and last highest corner: always two different corners (all equal: 0, 2).
        low = np.where(z0 <= z1, np.where(z0 <= z2, 0, 2), np.where(z1 <= z2, 1, 2))
        high = np.where(z2 >= z1, np.where(z2 >= z0, 2, 0), np.where(z1 >= z0, 1, 0))
        middle = 3 - low - high
        order = np.argsort(np.minimum(np.minimum(z0, z1), z2), kind="stable")  # ascending lowest z
        # Flat (t, 3) positions of the low, middle and high corner of each triangle, in z order:
        # one 1-D gather per coordinate and corner (1-D gathers are the fast kind).
        base = order * 3
        at_low, at_mid, at_high = base + low[order], base + middle[order], base + high[order]
        self._low_xy, self._mid_xy, self._long_d, self._lower_d, self._upper_d = [], [], [], [], []
        for c in (cx, cy):
            flat = c.reshape(-1)
            lo_c, mid_c, hi_c = flat[at_low], flat[at_mid], flat[at_high]
            self._low_xy.append(lo_c)
            self._mid_xy.append(mid_c)
            self._long_d.append(hi_c - lo_c)
            self._lower_d.append(mid_c - lo_c)
            self._upper_d.append(hi_c - mid_c)
        flat_z = cz.reshape(-1)
        self._level_zmin = flat_z[at_low]  # (t,) ascending
        self._level_zmax = flat_z[at_high]
        self._mid_z = flat_z[at_mid]
        with np.errstate(divide="ignore"):
            rise_long = self._level_zmax - self._level_zmin
            rise_lower = self._mid_z - self._level_zmin
            rise_upper = self._level_zmax - self._mid_z
            self._inv_long = np.where(rise_long > 0, 1 / rise_long, 0.0)  # steep: always > 0
            self._inv_lower = np.where(rise_lower > 0, 1 / rise_lower, 0.0)  # 0: that edge is flat
            self._inv_upper = np.where(rise_upper > 0, 1 / rise_upper, 0.0)
        self._level_zmax_running = (np.maximum.accumulate(self._level_zmax) if len(order)
                                    else self._level_zmax)
        if per_layer is not None:
            self._per_layer = np.asarray(per_layer, dtype=np.float64)[order]  # (t,) m
            self._single = np.asarray(single, dtype=bool)[order]
            dz, o, s = self._layers[1], self._layers[2], self.xy_step_mm
            inv_g = np.asarray(inv_g, dtype=np.float64)[order]
            gap = dz / self._per_layer  # (t,) mm between lines
            face = np.minimum(0.5 * o, gap)
            spacing = s - np.maximum(0.5 * gap, face) * inv_g  # (t,) mm, s - reach >= s / 2
            self._line_step = np.minimum(2 * spacing, s)
            # Per edge (low-high, low-middle, middle-high): divisions of its own points, 0 for none.
            # (More lines per layer than m0 would spare some edges their points, as lines' ends come
            # closer; choosing per triangle saved 5 % of the dragon's samples and cost as much
            # build time as it saved in the slabs.)
            self._edge_n = []
            margin = 1 - 1e-9  # when in doubt, sample
            for d, rise in ((self._long_d, self._level_zmax - self._level_zmin),
                            (self._lower_d, self._mid_z - self._level_zmin),
                            (self._upper_d, self._level_zmax - self._mid_z)):
                length = _xy_length(d[0], d[1])
                n = np.ceil(length / spacing - 1e-9)  # divisions at most `spacing` long
                sparse = ((gap * (rise * inv_g + length) > 2 * s * rise * margin)
                          | (face * length > s * rise * margin))
                self._edge_n.append(np.where(sparse & (n >= 2) & ~self._single, n, 0.0))

    def __len__(self) -> int:
        return len(self._vertices)

    def crossing(self, z_lo: float, z_hi: float, *, steep: bool = False) -> np.ndarray:
        """Indices (into the sorted grid or level arrays) of the sampled triangles reaching [z_lo, z_hi)."""
        zmin, zmax, running = ((self._level_zmin, self._level_zmax, self._level_zmax_running) if steep
                               else (self._zmin, self._zmax, self._zmax_running))
        return _reaching(zmin, zmax, running, z_lo, z_hi)

    def _edge_samples(self, tri: np.ndarray, z_lo: float, z_hi: float) -> np.ndarray:
        """Steep triangles' own edge points (layers only) with z in [z_lo, z_hi), shape (k, 3) mm.

        Edge e of triangle t, with n = _edge_n[e][t] >= 2 divisions: corner + j d / n for
        j = 1 .. n - 1 (the corners are vertices).
        """
        origins, steps, last = [], [], []
        starts = ((self._low_xy, self._level_zmin), (self._low_xy, self._level_zmin), (self._mid_xy, self._mid_z))
        ends = ((self._long_d, self._level_zmax), (self._lower_d, self._mid_z), (self._upper_d, self._level_zmax))
        for n_e, (xy, z), (d, z_end) in zip(self._edge_n, starts, ends):
            t = tri[n_e[tri] > 0]
            n = n_e[t]
            step = np.stack([d[0][t] / n, d[1][t] / n, (z_end[t] - z[t]) / n], axis=1)  # (e, 3)
            origins.append(np.stack([xy[0][t], xy[1][t], z[t]], axis=1) + step)
            steps.append(step)
            last.append(n - 2)
        pad = 1e-6 * max(1.0, abs(z_hi), abs(z_lo))
        return _along_rows(np.concatenate(origins), np.concatenate(steps), np.concatenate(last), z_lo, z_hi, pad)

    def points_in(self, z_lo: float, z_hi: float) -> np.ndarray:
        """Vertices with z_lo <= z < z_hi plus the surface samples of the triangles crossing it.

        Returns
        -------
        ndarray, shape (k, 3) float64
            mm. Samples may repeat a vertex (the grid includes the corners). The same multiset
            of points whether or not the previous slab is reused (the order may differ).

        Notes
        -----
        Ascending overlapping slabs (the analysis' order) reuse the previous slab's upper half;
        with layers, slabs are cut from chunks of up to 16 layers made at once. With layers,
        for that grid's slabs and bands: every vertex in the slab is returned; every band and
        slab holds a sample of each triangle reaching it; every point of a steep or small
        triangle has a sample of the slab within xy_step in xy; the samples are fixed points
        of the surface, so any query order or reuse gives the same multiset. The proofs and
        the one measured exception (shallow triangles next to a slab face: 1.05 xy_step) are
        in docs/topology.md ("Densifying a mesh").
        """
        z_lo, z_hi = float(z_lo), float(z_hi)
        tail = self._tail
        if self.reuse_previous_slab and self._layers is not None:
            points = self._from_chunk(z_lo, z_hi)
        elif self.reuse_previous_slab and tail is not None and tail[0] <= z_lo < tail[1] <= z_hi:
            # np.compress: a mask row selection of an (k, 3) array ~10x faster than tail[mask].
            kept = np.compress(tail[2][:, 2] >= z_lo, tail[2], axis=0)  # (k1, 3) the points in [z_lo, previous top)
            points = np.concatenate([kept, self._compute(tail[1], z_hi)])
        else:
            points = self._compute(z_lo, z_hi)
        if self.reuse_previous_slab and self._layers is None:
            middle = 0.5 * (z_lo + z_hi)
            self._tail = (middle, z_hi, np.compress(points[:, 2] >= middle, points, axis=0))  # half a slab
        self.points_yielded += len(points)
        return points

    def _from_chunk(self, z_lo: float, z_hi: float) -> np.ndarray:
        """[z_lo, z_hi) cut from the current chunk, made or extended first if it does not hold it."""
        chunk = self._chunk
        if chunk is None or not (chunk[0] <= z_lo and z_hi <= chunk[1]):
            if chunk is not None and chunk[0] <= z_lo < chunk[1] < z_hi:
                # Going up through the layers: a chunk twice as tall as the last (up to about
                # _CHUNK_POINTS / 4 points, 16 layers), keeping what is made already.
                top = max(z_hi, z_lo + self._chunk_layers * self._layers[1])
                kept = np.compress(chunk[3] >= z_lo, chunk[2], axis=0)  # (k1, 3)
                points = np.concatenate([kept, self._compute(chunk[1], top)])
                self._chunk_layers = _grown(self._chunk_layers, len(points), (top - z_lo) / self._layers[1])
            else:  # a jump (the first query, or a later pass re-reading a few layers): the slab only
                top = z_hi
                points = self._compute(z_lo, top)
                self._chunk_layers = 1
            chunk = self._chunk = (z_lo, top, points, np.ascontiguousarray(points[:, 2]))
        z = chunk[3]
        return np.compress((z >= z_lo) & (z < z_hi), chunk[2], axis=0)  # a copy: the caller may write to it

    def layer_raster(self, grid, i: int):
        """Layer i's LayerRaster made from the samples' cells, or None for a grid this source was not laid for.

        Exactly ``rasterise_layer(self.points_in(*grid.slab(i)), grid, i)`` (the same crop,
        cells, upper band and point count, and points_yielded grows as much), without making
        or copying the slab's (k, 3) points: the analysis' pipeline asks this first.

        Parameters
        ----------
        grid : LayerGrid
            Must have the z0, layer height and overlap given as `layers` (else None: the
            pipeline then reads `points_in`); its xy origin and cell size may be any.
        i : int
            The layer number.

        Notes
        -----
        The points of a chunk of layers are made once (as `points_in` makes them) and turned
        into grid cells, grouped by the z interval each lies in: the overlap bands
        [B_b - o / 2, B_b + o / 2) and the cores between them. Layer i is then bands i and
        i + 1 and core i, one contiguous run, and its upper band is band i + 1: a band's
        points are neither selected twice nor rasterised twice. The intervals' faces are the
        grid's own floats (slab, band_below_top) and a point's interval is decided by the
        same comparisons, so the sets are those of `points_in`. Chunks grow going up as in
        `points_in`; a query elsewhere (a later pass re-reading a layer) makes only its slab.
        """
        from gatekeeper.topology.layers import LayerRaster, raster_from_cells

        if self._layers is None or self._layers != (grid.z0, grid.layer_height_mm, grid.overlap_mm):
            return None
        chunk = self._cells_for(grid, i)
        if chunk is None:
            return None
        first, offsets, row, col = chunk[1], chunk[3], chunk[4], chunk[5]
        start, band, stop = (int(offsets[2 * (i - first) + k]) for k in (0, 2, 3))  # band i .. band i + 1
        self.points_yielded += stop - start
        if stop == start:
            return LayerRaster.empty_layer(i)
        return raster_from_cells(i, row[start:stop], col[start:stop], row[band:stop], col[band:stop], grid.nx,
                                 stop - start)

    def _cells_for(self, grid, i: int):
        """The cell chunk holding layer i, made or extended first if need be; None if the grid's faces disorder.

        A chunk is (xy key, first layer, last layer + 1, offsets, row, col): the cells (row,
        col int32 arrays, shape (k,)) of the points with z in [B_first - o / 2, B_last + o / 2),
        grouped by interval, interval k (band first + k / 2 for even k, else the core above
        it) being row[offsets[k]:offsets[k + 1]].
        """
        key = (grid.x0, grid.y0, grid.xy_mm, grid.nx, grid.ny)
        chunk = self._cell_chunk
        if chunk is not None and chunk[0] == key and chunk[1] <= i < chunk[2]:
            return chunk
        if chunk is not None and chunk[0] == key and chunk[1] <= i == chunk[2]:
            # Going up: keep band i (the chunk's top interval), add the layers above it.
            last = i + self._cell_layers
            edges = _interval_faces(grid, i, last)
            if edges is None:
                return None
            offsets, row, col = self._cells(edges[1:], grid)
            top = int(chunk[3][-2])
            offsets = np.concatenate([[0], offsets + (int(chunk[3][-1]) - top)])
            row, col = np.concatenate([chunk[4][top:], row]), np.concatenate([chunk[5][top:], col])
            self._cell_layers = _grown(self._cell_layers, len(row), last - i)
        else:  # a jump: layer i alone
            last = i + 1
            edges = _interval_faces(grid, i, last)
            if edges is None:
                return None
            offsets, row, col = self._cells(edges, grid)
            self._cell_layers = 1
        chunk = self._cell_chunk = (key, i, last, offsets, row, col)
        return chunk

    def _cells(self, edges: list[float], grid):
        """The grid cells of the points with z in [edges[0], edges[-1]), grouped by the interval between edges.

        Parameters
        ----------
        edges : list of float, ascending, mm
        grid : LayerGrid
            Its xy origin, cell size and counts give the cells (as rasterise_layer computes them).

        Returns
        -------
        offsets : ndarray, shape (len(edges),) int64
            Interval k's cells are row[offsets[k]:offsets[k + 1]], col[...] (in the order made).
        row, col : ndarray, shape (k,) int32
        """
        faces = np.asarray(edges)
        bins, rows, cols = [], [], []
        for part in self._parts(edges[0], edges[-1], self._level_lines):
            if isinstance(part, tuple):  # level lines: one z per line, so one interval per line
                z, count, fraction, ends = part
                bins.append(np.repeat(np.searchsorted(faces, z, side="right").astype(np.int16), count))
                x, y = (_on_lines(*ends[a], count, fraction) for a in range(2))
            else:
                bins.append(np.searchsorted(faces, part[:, 2], side="right").astype(np.int16))
                x, y = part[:, 0], part[:, 1]
            rows.append(_cell_index(y, grid.y0, grid.xy_mm, grid.ny))
            cols.append(_cell_index(x, grid.x0, grid.xy_mm, grid.nx))
        # searchsorted "right" counts the faces <= z: 1 for the first interval. A stable sort of
        # the small int is a radix sort, O(k).
        bins = np.concatenate(bins)
        order = np.argsort(bins, kind="stable")
        offsets = np.concatenate([[0], np.cumsum(np.bincount(bins, minlength=len(edges))[1:len(edges)])])
        return offsets, np.concatenate(rows)[order], np.concatenate(cols)[order]

    def _compute(self, z_lo: float, z_hi: float) -> np.ndarray:
        """The points of [z_lo, z_hi) made from scratch, shape (k, 3) mm."""
        parts = list(self._parts(z_lo, z_hi, self._level_samples))
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()

    def _parts(self, z_lo: float, z_hi: float, levels):
        """The points of [z_lo, z_hi) in batches: the vertices (a view), grid rows, level lines, edges.

        Yields (k, 3) float arrays, mm, except for the steep triangles' level lines, which are
        ``levels(tri, z_lo, z_hi)`` for each batch `tri` (`_level_samples` for points,
        `_level_lines` for the cells of `layer_raster`).
        """
        a = int(np.searchsorted(self._vz, z_lo, side="left"))
        b = int(np.searchsorted(self._vz, z_hi, side="left"))
        yield self._vertices[a:b]
        triangles = self.crossing(z_lo, z_hi)
        if len(triangles):
            # Batches sized by an upper bound of their samples keep the temporaries bounded.
            sizes = (self._n1[triangles] + 1) * (self._n2[triangles] + 1) + self._n3[triangles]
            cumulative = np.cumsum(sizes)  # (t,) an upper bound of each triangle's whole grid
            cuts = np.searchsorted(cumulative, np.arange(_CHUNK_POINTS, int(cumulative[-1]), _CHUNK_POINTS)) + 1
            cuts = np.unique(np.concatenate([[0], np.minimum(cuts, len(triangles)), [len(triangles)]]))
            for start, stop in zip(cuts[:-1], cuts[1:]):
                yield self._samples(triangles[start:stop], z_lo, z_hi)
        steep = self.crossing(z_lo, z_hi, steep=True)
        if len(steep):
            # Level lines in the slab per triangle: about slab height / z_step, each a short row.
            per_mm = (1 / self.z_step_mm if self._layers is None
                      else self._per_layer[steep] / self._layers[1])  # lines per mm of z
            lines = np.floor((np.minimum(self._level_zmax[steep], z_hi) - np.maximum(self._level_zmin[steep], z_lo))
                             * per_mm) + 2
            cumulative = np.cumsum(lines)
            per_batch = max(1, _CHUNK_POINTS // 64)  # rows per batch; a row holds a few dozen samples
            cuts = np.searchsorted(cumulative, np.arange(per_batch, int(cumulative[-1]), per_batch)) + 1
            cuts = np.unique(np.concatenate([[0], np.minimum(cuts, len(steep)), [len(steep)]]))
            for start, stop in zip(cuts[:-1], cuts[1:]):
                yield levels(steep[start:stop], z_lo, z_hi)
            if self._layers is not None:
                yield self._edge_samples(steep, z_lo, z_hi)

    def _samples(self, tri: np.ndarray, z_lo: float, z_hi: float) -> np.ndarray:
        """Grid points V + (i / n1) e1 + (j / n2) e2 with i / n1 + j / n2 <= 1, and the far edge, in the slab.

        Only rows i that meet the slab are made (an interval, since the slab's cut of a
        triangle is convex and the rows are parallel), and in each row only the j range
        whose z lies in the slab, so a tall triangle costs what its slab part holds.
        """
        n1, n2 = self._n1[tri], self._n2[tri]  # (t,)
        z0 = self._origin[tri, 2]
        d1 = self._e1[tri, 2] / n1  # (t,) z change from one row to the next
        z2 = self._e2[tri, 2]  # (t,) z change along a whole row 0
        # Row i runs (continuously) from s(i) = z0 + i d1 to e(i) = z0 + z2 + i (d1 - z2 / n1),
        # where it meets the far edge. The rows meeting the slab form an interval whose ends
        # are among i = 0, n1 and the roots of s(i), e(i) = z_lo or z_hi.
        slope_e = d1 - z2 / n1
        with np.errstate(divide="ignore", invalid="ignore"):
            roots = np.stack([(z_lo - z0) / d1, (z_hi - z0) / d1,
                              (z_lo - z0 - z2) / slope_e, (z_hi - z0 - z2) / slope_e], axis=1)
        cands = np.concatenate([np.zeros((len(tri), 1)), n1[:, None], np.clip(roots, 0, n1[:, None])], axis=1)
        s = z0[:, None] + cands * d1[:, None]
        e = z0[:, None] + z2[:, None] + cands * slope_e[:, None]
        # The roots sit exactly on the slab's faces, where rounding decides: test with a
        # margin and widen to whole rows; the exact z filter at the end decides (a spare row
        # costs nothing, a missed one is a gap).
        pad = 1e-6 * max(1.0, abs(z_hi), abs(z_lo))
        feasible = np.isfinite(cands) & (np.minimum(s, e) <= z_hi + pad) & (np.maximum(s, e) >= z_lo - pad)
        i_first = np.maximum(np.floor(np.where(feasible, cands, np.inf).min(axis=1)), 0)
        i_last = np.minimum(np.ceil(np.where(feasible, cands, -np.inf).max(axis=1)), n1)
        ok = np.flatnonzero(i_first <= i_last)
        i_first, i_last = i_first[ok].astype(np.int64), i_last[ok].astype(np.int64)
        rows_per = i_last - i_first + 1  # (t,)
        row_tri = np.repeat(ok, rows_per)  # (rows,) position in `tri` of each row
        i = (np.arange(len(row_tri)) - np.repeat(np.cumsum(rows_per) - rows_per, rows_per)
             + np.repeat(i_first, rows_per)).astype(np.float64)
        t = tri[row_tri]
        origins = np.take(self._origin, t, axis=0) + (i / n1[row_tri])[:, None] * np.take(self._e1, t, axis=0)  # (rows, 3)
        steps = np.take(self._e2, t, axis=0) / n2[row_tri][:, None]  # (rows, 3)
        last = np.floor(n2[row_tri] * (1 - i / n1[row_tri]) + 1e-9)  # (rows,) last j inside
        # The far edge (e1 end -> e2 end) as one more row per triangle.
        origin, e1, e2 = (np.take(a, tri, axis=0) for a in (self._origin, self._e1, self._e2))
        far_origin = origin + e1
        far_step = (e2 - e1) / self._n3[tri][:, None]
        return _along_rows(np.concatenate([origins, far_origin]), np.concatenate([steps, far_step]),
                           np.concatenate([last, self._n3[tri]]), z_lo, z_hi, pad)

    def _level_samples(self, tri: np.ndarray, z_lo: float, z_hi: float) -> np.ndarray:
        """Samples of steep triangles on their level lines inside [z_lo, z_hi), shape (k, 3) mm (`_level_lines`)."""
        z, count, fraction, ends = self._level_lines(tri, z_lo, z_hi)
        out = np.empty((len(fraction), 3))  # (k, 3)
        for a in range(2):
            out[:, a] = _on_lines(*ends[a], count, fraction)
        out[:, 2] = np.repeat(z, count)
        return out

    def _level_lines(self, tri: np.ndarray, z_lo: float, z_hi: float):
        """The level lines z = k * z_step of steep triangles inside [z_lo, z_hi), and where their points lie.

        Returns
        -------
        z, count : ndarray, shape (rows,) float and int
            Each line's level (mm) and number of points.
        fraction : ndarray, shape (k,) float
            Each point's place along its line, 0 .. 1 (the lines' points in turn).
        ends : list of two (start, span) pairs of ndarray, shape (rows,)
            x, then y, of each line's first end and its span to the other end, mm: a point is
            ``_on_lines(start, span, count, fraction)``.

        Notes
        -----
        With layers the levels are z0 + (b + j / m) dz instead (m per triangle), the lines'
        points min(2 (xy_step - reach), xy_step) apart (`_init_levels`), and a small triangle's line is one
        point, its end on the low-high edge.

        The levels are global (k * z_step), so adjacent and overlapping slabs see the same
        lines and every overlap band of width >= z_step holds one. Each line is the segment
        where the plane z = level cuts the triangle: from the low-high edge to the low-middle
        edge (below the middle corner) or the middle-high edge (above it), sampled at most
        xy_step apart. O(rows + samples).
        """
        z_low, z_high = self._level_zmin[tri], self._level_zmax[tri]
        if self._layers is None:
            h = self.z_step_mm
            k_first = np.ceil(np.maximum(z_low, z_lo) / h - 1e-9).astype(np.int64)
            k_last = np.floor(np.minimum(z_high, z_hi) / h + 1e-9).astype(np.int64)
        else:
            # Line k of a triangle with m lines per layer: B_b + j dz / m, b = k // m, j = k % m.
            # The lines' z and these bounds differ from exact by a few ulps of z, far inside the
            # margin (in lines), so no line the exact filter below keeps is left out; a margin of
            # whole lines made three candidates per line kept on the dragon.
            z0, dz, _ = self._layers
            m = self._per_layer[tri]
            margin = 1e-9 * (1 + (abs(z0) + abs(z_lo) + abs(z_hi)) / dz * m)  # (t,) lines
            k_first = np.ceil((np.maximum(z_low, z_lo) - z0) / dz * m - margin).astype(np.int64)
            k_last = np.floor((np.minimum(z_high, z_hi) - z0) / dz * m + margin).astype(np.int64)
        per_tri = np.maximum(k_last - k_first + 1, 0)
        row_tri = np.repeat(tri, per_tri)  # (rows,) triangle of each level line
        k = np.arange(len(row_tri)) - np.repeat(np.cumsum(per_tri) - per_tri, per_tri) + np.repeat(k_first, per_tri)
        if self._layers is None:
            z = k * h  # (rows,) the level of each line
        else:
            m_row = self._per_layer[row_tri]
            b = np.floor(k / m_row)
            # The boundary itself (j = 0) is z0 + b dz to the bit, as LayerGrid computes it, so it
            # lies inside band b however the band's faces round.
            z = (z0 + b * dz) + (k - b * m_row) * (dz / m_row)
        keep = (z >= z_lo) & (z < z_hi) & (z >= self._level_zmin[row_tri]) & (z <= self._level_zmax[row_tri])
        t, z = row_tri[keep], z[keep]
        from_low = z - self._level_zmin[t]
        long_part = from_low * self._inv_long[t]  # (rows,) along low -> high
        below = z < self._mid_z[t]
        # Below the middle corner the line ends on low -> middle, else on middle -> high.
        short_part = np.where(below, from_low * self._inv_lower[t], (z - self._mid_z[t]) * self._inv_upper[t])
        np.clip(short_part, 0.0, 1.0, out=short_part)
        ends = []
        for a in range(2):  # x, then y, of both ends of every line
            low = self._low_xy[a][t]
            start = low + long_part * self._long_d[a][t]
            base = np.where(below, low, self._mid_xy[a][t])
            stop = base + short_part * np.where(below, self._lower_d[a][t], self._upper_d[a][t])
            ends.append((start, stop - start))
        length = _xy_length(ends[0][1], ends[1][1])
        if self._layers is None:
            gaps = np.ceil(length / self.xy_step_mm - 1e-9).astype(np.int64)  # (rows,) >= 0
        else:
            gaps = np.ceil(length / self._line_step[t] - 1e-9).astype(np.int64)
            gaps[self._single[t]] = 0  # small triangles: the line's first end is enough
        count = gaps + 1
        j = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)  # (k,) point on its line
        fraction = j / np.repeat(np.maximum(gaps, 1), count)
        return z, count, fraction, ends


def _on_lines(start: np.ndarray, span: np.ndarray, count: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """One coordinate of the lines' points, start + fraction * span per point: shape (k,) mm.

    Per-line values are expanded to the line's points with np.repeat (a sequential copy)
    rather than gathered through a (k,) line index: the same values, about half the time.
    """
    return np.repeat(start, count) + fraction * np.repeat(span, count)


def _grown(layers: int, points: int, chunk_layers: float) -> int:
    """Layers in the next chunk going up: twice the last, up to about _CHUNK_POINTS / 4 points and 16 layers.

    `points` were made for the last chunk's `chunk_layers` layers.
    """
    per_layer = points / max(chunk_layers, 1.0)
    cap = min(16, max(1, (_CHUNK_POINTS // 4) / max(per_layer, 1.0)))
    return int(min(2 * layers, cap))


def _interval_faces(grid, first: int, last: int) -> list[float] | None:
    """The faces of bands first .. last and the cores between them, ascending z, mm; None if they are not.

    [slab(first)[0], slab(first - 1)[1], slab(first + 1)[0], ..., slab(last - 1)[1]]: band b is
    [B_b - o / 2, B_b + o / 2), as the grid's own methods compute its faces, so a point is on
    the same side of each face as `points_in` and rasterise_layer put it. None (the caller
    falls back to points) if those floats are not strictly ascending or band_below_top(b - 1)
    is not slab(b)[0].
    """
    faces = []
    for b in range(first, last + 1):
        low = grid.slab(b)[0]
        if b > first and grid.band_below_top(b - 1) != low:
            return None
        faces += [low, grid.slab(b - 1)[1]]
    return faces if all(a < b for a, b in zip(faces, faces[1:])) else None


def _cell_index(coordinate: np.ndarray, origin: float, cell_mm: float, cells: int) -> np.ndarray:
    """Grid column (or row) of each x (or y), shape (k,) int32, as rasterise_layer computes it.

    rasterise_layer truncates (x - x0) / r to an integer, then clips it to [0, cells - 1];
    clipping the float first and then truncating gives the same integers (truncation is
    monotone and maps 0 and cells - 1 to themselves) and fits int32: half the bytes to
    sort and crop.
    """
    offset = coordinate - origin
    np.multiply(offset, 1.0 / cell_mm, out=offset)  # in place: one temporary, not two
    np.clip(offset, 0, cells - 1, out=offset)
    return offset.astype(np.int32)


def vertex_bounds(vertices: np.ndarray) -> np.ndarray:
    """[[xmin, ymin, zmin], [xmax, ymax, zmax]] of (v, 3) vertices, shape (2, 3) mm; zeros when empty."""
    if not len(vertices):
        return np.zeros((2, 3))
    return column_bounds(vertices)


def _xy_length(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """sqrt(dx^2 + dy^2), shape of dx, mm: np.hypot's guard against overflow costs twice the time,
    and mm lengths of a printable model are nowhere near overflowing."""
    return np.sqrt(dx * dx + dy * dy)


def _reaching(zmin: np.ndarray, zmax: np.ndarray, running: np.ndarray, z_lo: float, z_hi: float) -> np.ndarray:
    """Indices i with zmin[i] < z_hi and zmax[i] >= z_lo: O(log n + candidates).

    zmin is ascending and running its running maximum of zmax, so the candidates are one
    binary search each side away.
    """
    hi = int(np.searchsorted(zmin, z_hi, side="left"))  # zmin < z_hi
    lo = int(np.searchsorted(running, z_lo, side="left"))  # first possible zmax >= z_lo
    if hi <= lo:
        return np.zeros(0, dtype=np.int64)
    candidates = np.arange(lo, hi)
    return candidates[zmax[lo:hi] >= z_lo]


def _along_rows(origins: np.ndarray, steps: np.ndarray, last: np.ndarray, z_lo: float, z_hi: float,
                pad: float) -> np.ndarray:
    """Points origin + j step, j = 0..last, whose z lies in [z_lo, z_hi); vectorised over rows.

    Parameters
    ----------
    origins, steps : ndarray, shape (rows, 3)
    last : ndarray, shape (rows,) float (whole numbers)

    Returns
    -------
    ndarray, shape (k, 3)
        O(rows + k): each row's j range in the slab is solved in closed form.
    """
    c, dj = origins[:, 2], steps[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ja, jb = (z_lo - c) / dj, (z_hi - c) / dj
    flat = np.abs(dj) <= 1e-12  # a row at constant z: all of it or nothing
    in_slab = (c >= z_lo - pad) & (c <= z_hi + pad)
    j_first = np.where(flat, np.where(in_slab, 0, 1), np.ceil(np.minimum(ja, jb) - 1e-6))
    j_last = np.where(flat, np.where(in_slab, last, 0), np.floor(np.maximum(ja, jb) + 1e-6))
    j_first = np.maximum(j_first, 0).astype(np.int64)
    j_last = np.minimum(j_last, last).astype(np.int64)
    per_row = np.maximum(j_last - j_first + 1, 0)  # (rows,)
    # Rows expanded to their samples with np.repeat (a sequential copy, not a gather).
    j = np.arange(int(per_row.sum())) - np.repeat(np.cumsum(per_row) - per_row - j_first, per_row)  # (k,)
    points = np.repeat(origins, per_row, axis=0) + j[:, None] * np.repeat(steps, per_row, axis=0)  # (k, 3)
    return np.compress((points[:, 2] >= z_lo) & (points[:, 2] < z_hi), points, axis=0)  # ~10x points[mask]
