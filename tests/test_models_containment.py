"""MeshContainment: slices match analytic solids, and a missing triangle does not flip whole rows."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gatekeeper.models.containment import MeshContainment


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _grid(step=0.25, half=12.0):
    xs = np.arange(-half, half, step) + step / 2
    return xs, xs.copy()


@pytest.mark.parametrize("z", [-9.5, -3.3, 0.0, 0.05, 4.7, 9.0])
def test_sphere_slices(sphere, z):
    xs, ys = _grid()
    mask = MeshContainment(*sphere).inside_mask(z, xs, ys)
    assert mask.shape == (len(ys), len(xs))
    r = np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + z * z)
    sure = np.abs(r - 10) > 0.15  # the facets sit up to ~0.1 mm inside the true sphere
    np.testing.assert_array_equal(mask[sure], (r < 10)[sure])


def test_above_and_below_are_empty(sphere):
    xs, ys = _grid()
    c = MeshContainment(*sphere)
    assert not c.inside_mask(10.5, xs, ys).any() and not c.inside_mask(-10.5, xs, ys).any()


def test_torus_hole_is_outside():
    torus = trimesh.creation.torus(major_radius=10, minor_radius=3, major_sections=64, minor_sections=32)
    xs, ys = _grid(0.5, 15)
    mask = MeshContainment(torus.vertices, torus.faces).inside_mask(0.0, xs, ys)
    rho = np.hypot(xs[None, :], ys[:, None])
    sure = np.abs(np.abs(rho - 10) - 3) > 0.2
    np.testing.assert_array_equal(mask[sure], (np.abs(rho - 10) < 3)[sure])


@pytest.mark.parametrize("missing", [1, 2, 4])
def test_missing_triangles_do_not_flip_rows_or_columns(sphere, missing):
    v, f = sphere
    z = 3.3
    cut = np.flatnonzero((v[f][:, :, 2].min(axis=1) < z) & (v[f][:, :, 2].max(axis=1) > z))
    holed = np.delete(f, cut[:: len(cut) // missing][:missing], axis=0)
    xs, ys = _grid()
    mask = MeshContainment(v, holed).inside_mask(z, xs, ys)
    r = np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + z * z)
    sure = np.abs(r - 10) > 0.3
    # One ray direction alone would flip every cell beyond a gap along its row.
    assert (mask != (r < 10))[sure].sum() <= missing * 2


def test_a_slice_through_vertices_stays_closed():
    """A plane through a cube's corners and edges: the half-open rule cuts each once."""
    box = trimesh.creation.box(extents=[4, 4, 4])
    c = MeshContainment(box.vertices, box.faces)
    xs = np.array([-2.5, -1.5, 0.0, 1.5, 2.5])
    for z in (-2.0, 0.0, 2.0 - 1e-12):
        mask = c.inside_mask(z, xs, xs)
        expected = (np.abs(xs)[None, :] < 2) & (np.abs(xs)[:, None] < 2)
        np.testing.assert_array_equal(mask, expected)
    assert not c.inside_mask(2.0, xs, xs).any()  # z = top face: corners are not above


def test_empty_inputs():
    box = trimesh.creation.box(extents=[4, 4, 4])
    c = MeshContainment(box.vertices, box.faces)
    assert c.inside_mask(0.0, np.zeros(0), np.array([0.0])).shape == (1, 0)
    assert MeshContainment(np.zeros((0, 3)), np.zeros((0, 3), int)).inside_mask(0, np.array([0.0]), np.array([0.0])).shape == (1, 1)


def _convex_polytope(rng):
    """A random closed convex mesh (outward-oriented hull) and its half-spaces."""
    from scipy.spatial import ConvexHull

    points = rng.normal(size=(40, 3)) * rng.uniform(2, 8, size=3)
    hull = ConvexHull(points)
    faces = hull.simplices.copy()
    centre = points[hull.vertices].mean(axis=0)
    tri = points[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normals, tri[:, 0] - centre) < 0
    faces[inward] = faces[inward][:, ::-1]  # orient outward (containment must not care, but be honest)
    return points, faces, hull.equations  # equations: (m, 4), inside where A x + b <= 0


@pytest.mark.parametrize("seed", range(12))
def test_random_convex_polytopes_match_their_half_spaces(seed):
    rng = np.random.default_rng(seed)
    points, faces, planes = _convex_polytope(rng)
    c = MeshContainment(points, faces)
    lo, hi = points.min(axis=0), points.max(axis=0)
    xs = np.linspace(lo[0] - 1, hi[0] + 1, 61)
    ys = np.linspace(lo[1] - 1, hi[1] + 1, 53)
    for z in rng.uniform(lo[2], hi[2], 5):
        mask = c.inside_mask(float(z), xs, ys)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)  # (ny * nx, 2) row-major like the mask
        signed = grid @ planes[:, :2].T + z * planes[:, 2] + planes[:, 3]  # (cells, m)
        distance = signed.max(axis=1).reshape(len(ys), len(xs))  # > 0 outside, < 0 inside
        sure = np.abs(distance) > 1e-6
        np.testing.assert_array_equal(mask[sure], (distance < 0)[sure])


def _segments_one_by_one(v, f, z):
    """The plane's cut, one triangle at a time (the rule of MeshContainment.segments, in plain Python)."""
    out = []
    for face in f:
        tri = v[face]
        above = tri[:, 2] > z
        if above.all() or not above.any():
            continue
        lone = int(np.flatnonzero(above)[0] if above.sum() == 1 else np.flatnonzero(~above)[0])
        p = tri[lone]
        ends = []
        for q in (tri[(lone + 1) % 3], tri[(lone + 2) % 3]):
            t = (z - p[2]) / (q[2] - p[2])
            ends.append([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])])
        out.append(ends)
    return np.asarray(out).reshape(-1, 2, 2)


@pytest.mark.parametrize("seed", range(3))
def test_segments_match_a_triangle_by_triangle_cut(seed):
    """Same segments as cutting each triangle on its own, planes through vertices included."""
    rng = np.random.default_rng(seed)
    v = np.round(rng.uniform(0, 10, (200, 3)), 1)  # many vertices exactly on the planes below
    f = rng.integers(0, 200, (300, 3))
    inside = MeshContainment(v, f)
    for z in [0.0, 2.5, 3.3, 5.0, 7.1, 9.9, 10.0, *rng.uniform(0, 10, 5)]:
        got, want = inside.segments(z), _segments_one_by_one(v, f, z)
        key = lambda s: np.lexsort(s.reshape(-1, 4).T)  # noqa: E731 (order among triangles is free)
        np.testing.assert_array_equal(got[key(got)], want[key(want)])


# --- The new inside_mask against the algorithm it replaced -----------------------------------
# A copy of MeshContainment as of c5450d9 (argmax lone corners, searchsorted per crossing,
# sort + xor-accumulate fill): the faster code must give the same masks bit for bit.


class _ReferenceContainment:
    """MeshContainment before the bit-string fill (c5450d9), kept as the reference."""

    def __init__(self, vertices, faces):
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        z = np.ascontiguousarray(vertices[:, 2])[faces]
        zmin = np.minimum(np.minimum(z[:, 0], z[:, 1]), z[:, 2])
        zmax = np.maximum(np.maximum(z[:, 0], z[:, 1]), z[:, 2])
        order = np.argsort(zmin)
        self._faces_by_zmin = faces[order]
        self._columns = [np.ascontiguousarray(vertices[:, a]) for a in range(3)]
        self._zmin = zmin[order]
        self._zmax = zmax[order]
        self._zmax_running = np.maximum.accumulate(self._zmax) if len(order) else self._zmax

    def segments(self, z_mm):
        hi = int(np.searchsorted(self._zmin, z_mm, side="right"))
        lo = int(np.searchsorted(self._zmax_running, z_mm, side="right"))
        if hi <= lo:
            return np.zeros((0, 2, 2))
        ids = np.compress(self._zmax[lo:hi] > z_mm, self._faces_by_zmin[lo:hi], axis=0)
        vx, vy, vz = self._columns
        above = vz[ids] > z_mm
        lone_above = above.sum(axis=1) == 1
        lone = np.where(lone_above, np.argmax(above, axis=1), np.argmax(~above, axis=1))
        rows = np.arange(len(ids))
        p = ids[rows, lone]
        q1 = ids[rows, (lone + 1) % 3]
        q2 = ids[rows, (lone + 2) % 3]
        out = np.empty((len(ids), 2, 2))
        pz, px, py = vz[p], vx[p], vy[p]
        for end, q in enumerate((q1, q2)):
            t = (z_mm - pz) / (vz[q] - pz)
            qx, qy = vx[q], vy[q]
            out[:, end, 0] = px + t * (qx - px)
            out[:, end, 1] = py + t * (qy - py)
        return out

    def inside_mask(self, z_mm, xs_mm, ys_mm):
        xs = np.asarray(xs_mm, dtype=np.float64)
        ys = np.asarray(ys_mm, dtype=np.float64)
        if len(xs) == 0 or len(ys) == 0:
            return np.zeros((len(ys), len(xs)), dtype=bool)
        seg = self.segments(z_mm)
        if len(seg) == 0:
            return np.zeros((len(ys), len(xs)), dtype=bool)
        left, right = _reference_ray_votes(seg, lines=ys, cells=xs, along=0)
        if not (left ^ right).any():
            return left
        down, up = _reference_ray_votes(seg, lines=xs, cells=ys, along=1)
        votes = left.astype(np.int8) + right + down.T + up.T
        return votes >= 2


def _reference_ray_votes(seg, lines, cells, along):
    across = 1 - along
    m, k = len(lines), len(cells)
    a, b = seg[:, 0], seg[:, 1]
    lo_c = np.minimum(a[:, across], b[:, across])
    hi_c = np.maximum(a[:, across], b[:, across])
    first = np.searchsorted(lines, lo_c, side="right")
    stop = np.searchsorted(lines, hi_c, side="right")
    count = np.maximum(stop - first, 0)
    if count.sum() == 0:
        empty = np.zeros((m, k), dtype=bool)
        return empty, empty
    seg_of = np.repeat(np.arange(len(seg)), count)
    line_of = np.arange(len(seg_of)) - np.repeat(np.cumsum(count) - count, count) + first[seg_of]
    pa, pb = a[seg_of], b[seg_of]
    t = (lines[line_of] - pa[:, across]) / (pb[:, across] - pa[:, across])
    position = pa[:, along] + t * (pb[:, along] - pa[:, along])
    first_cell_after = np.searchsorted(cells, position, side="right")
    hits = np.sort(line_of * (k + 1) + first_cell_after)
    boundary = np.flatnonzero(np.diff(hits)) + 1
    run_starts = np.concatenate([[0], boundary])
    run_lengths = np.diff(np.concatenate([run_starts, [len(hits)]]))
    toggles = np.zeros(m * (k + 1), dtype=np.uint8)
    toggles[hits[run_starts[run_lengths % 2 == 1]]] = 1
    parity = np.bitwise_xor.accumulate(toggles.reshape(m, k + 1), axis=1)
    low = parity[:, :k].astype(bool)
    odd_line = parity[:, k].astype(bool)
    return low, low ^ odd_line[:, None]


def _reference_meshes(rng, step):
    """(name, vertices, faces): closed shapes, the same with faces deleted, triangle soups.

    Vertices are snapped to the cell grid (centres at (i + 1/2) * step, multiples of step/2)
    in about half the meshes, so crossings fall exactly on cell centres and rays run through
    vertices and along edges.
    """
    shapes = [
        ("sphere", trimesh.creation.icosphere(subdivisions=2, radius=4.0)),
        ("torus", trimesh.creation.torus(major_radius=4, minor_radius=1.5, major_sections=24, minor_sections=12)),
        ("box", trimesh.creation.box(extents=[5.0, 3.0, 4.0])),
        ("cylinder", trimesh.creation.cylinder(radius=3.0, height=6.0, sections=16)),
        ("capsule", trimesh.creation.capsule(height=4.0, radius=2.0, count=[12, 12])),
        ("annulus", trimesh.creation.annulus(r_min=1.5, r_max=4.0, height=3.0, sections=20)),
    ]
    out = []
    for name, mesh in shapes:
        v, f = np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces)
        if rng.random() < 0.5:  # tilted, so the slices are not all axis-aligned
            v = v @ trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3].T
        v = v + rng.uniform(-1, 1, 3)
        if rng.random() < 0.5:
            v = np.round(v / (step / 2)) * (step / 2)  # on centres and lines (degenerate faces too)
        out.append((name, v, f))
        holed = np.delete(f, rng.choice(len(f), size=int(rng.integers(1, 6)), replace=False), axis=0)
        out.append((name + " holed", v, holed))
    soup_v = np.round(rng.uniform(-5, 5, (40, 3)) / (step / 2)) * (step / 2)
    out.append(("soup on the grid", soup_v, rng.integers(0, 40, (60, 3))))
    out.append(("soup", rng.uniform(-5, 5, (40, 3)), rng.integers(0, 40, (60, 3))))
    return out


def _reference_grids(rng, step):
    """(xs, ys) ascending: the analysis grid's form, crops of it, linspace, uneven, tiny."""
    n = int(12 / step)
    x0, y0 = rng.uniform(-7, -5, 2)
    xs, ys = x0 + (np.arange(n) + 0.5) * step, y0 + (np.arange(n + 3) + 0.5) * step
    snapped = (np.arange(-n // 2, n // 2) + 0.5) * step  # centres exactly where snapped vertices lie
    c0, w = int(rng.integers(0, n // 2)), int(rng.integers(1, n // 2))
    return [
        (xs, ys),
        (snapped, snapped.copy()),
        (snapped[c0:c0 + w], snapped[n // 2 - w // 2:]),  # a layer's crop
        (np.linspace(-6, 6, 37), np.linspace(-5.5, 5.5, 23)),
        (np.sort(rng.uniform(-6, 6, 29)), np.sort(rng.uniform(-6, 6, 31))),  # uneven
        (np.array([0.0]), np.array([0.0])),
        (np.array([-1.0, 1.0]), snapped),
    ]


@pytest.mark.parametrize("step", [0.05, 0.25, 0.4, 1.0])
def test_inside_mask_equals_the_reference_algorithm(step):
    """Bit-identical masks (and segments) to the replaced algorithm on many random queries."""
    rng = np.random.default_rng(int(step * 1000))
    grids = _reference_grids(rng, step)
    odd_queries = 0
    for name, v, f in _reference_meshes(rng, step):
        new, old = MeshContainment(v, f), _ReferenceContainment(v, f)
        zlo, zhi = v[:, 2].min(), v[:, 2].max()
        on_vertices = rng.choice(v[:, 2], 4)  # planes through vertices
        for z in [*rng.uniform(zlo - 0.5, zhi + 0.5, 5), *on_vertices, zlo, zhi]:
            z = float(z)
            np.testing.assert_array_equal(new.segments(z), old.segments(z), err_msg=name)
            seg = old.segments(z)
            for xs, ys in grids[:: 1 + int(step < 0.1)]:  # the finest grid is large: half the grids
                got, want = new.inside_mask(z, xs, ys), old.inside_mask(z, xs, ys)
                assert got.dtype == bool and got.shape == want.shape
                np.testing.assert_array_equal(got, want, err_msg=f"{name}, z={z}")
                if len(seg):
                    low, high = _reference_ray_votes(seg, ys, xs, 0)
                    odd_queries += bool((low ^ high).any())
    assert odd_queries > 20  # the column pass and the vote were compared too, not only closed rows


def test_grid_counts_equal_searchsorted():
    """The arithmetic count is searchsorted(side="right") exactly: ties, ends, NaN, inf, uneven."""
    from gatekeeper.models.containment import _count_at_or_below

    rng = np.random.default_rng(7)
    grids = [
        0.3 + (np.arange(50) + 0.5) * 0.05,
        (np.arange(7) + 0.5) * 0.4,
        np.linspace(-1, 1, 11),
        np.sort(rng.uniform(-3, 3, 40)),
        np.array([1.0, 1.0, 2.0, 2.0, 2.0, 3.0]),  # repeated entries
        np.array([2.5]),
        np.array([0.0, 1e-300]),
    ]
    for grid in grids:
        values = np.concatenate([
            grid, np.nextafter(grid, -np.inf), np.nextafter(grid, np.inf),  # exact ties and neighbours
            (grid[:-1] + grid[1:]) / 2, rng.uniform(grid[0] - 1, grid[-1] + 1, 200),
            [-np.inf, np.inf, np.nan, -1e300, 1e300, 0.0, -0.0],
        ])
        np.testing.assert_array_equal(_count_at_or_below(grid, values), np.searchsorted(grid, values, side="right"))
