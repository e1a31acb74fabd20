"""MeshSource: slab queries yield exactly the slab's part of the surface grid, cover it, and reuse the previous slab exactly."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gatekeeper.models.densify import MeshSource
from gatekeeper.topology.source import PointSource


def _random_mesh(seed, n_vertices=300, n_faces=200, size=10.0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, size, (n_vertices, 3)), rng.integers(0, n_vertices, (n_faces, 3))


def test_is_a_point_source_with_bounds():
    v, f = _random_mesh(0)
    src = MeshSource(v, f, xy_step_mm=0.5, z_step_mm=0.3)
    assert isinstance(src, PointSource)
    np.testing.assert_allclose(src.bounds_mm, [v.min(axis=0), v.max(axis=0)])


@pytest.mark.parametrize("seed", range(5))
def test_slabs_partition_the_samples(seed):
    """Any partition of z into slabs yields every sample exactly once: nothing lost at slab faces."""
    v, f = _random_mesh(seed)
    src = MeshSource(v, f, xy_step_mm=0.5, z_step_mm=0.3)
    everything = src.points_in(-1.0, 11.0)
    rng = np.random.default_rng(seed)
    edges = np.sort(np.concatenate([[-1.0, 11.0], rng.uniform(-1, 11, 40), np.round(rng.uniform(0, 10, 10), 1)]))
    parts = [src.points_in(lo, hi) for lo, hi in zip(edges[:-1], edges[1:])]
    assert sum(len(p) for p in parts) == len(everything)
    for (lo, hi), part in zip(zip(edges[:-1], edges[1:]), parts):
        assert np.all((part[:, 2] >= lo) & (part[:, 2] < hi))
    # every vertex is among the points
    assert len(cKDTree(everything).query(v, distance_upper_bound=1e-9)[1]) == len(v)
    assert np.all(cKDTree(everything).query(v)[0] < 1e-9)
    assert src.points_yielded == len(everything) + sum(len(p) for p in parts)


@pytest.mark.parametrize("shape", ["any", "sliver", "flat", "vertical", "tiny"])
def test_samples_cover_the_slab_part_of_each_triangle(shape):
    """Every surface point well inside the slab has a sample within one step (xy and z)."""
    rng = np.random.default_rng(zlib.crc32(shape.encode()))  # hash() of a str changes per process
    xy, zs = 0.4, 0.1
    for _ in range(8):
        tri = rng.uniform(0, 10, (3, 3))
        if shape == "sliver":
            tri[1] = tri[0] + [0.03, 0.02, 6.0]
            tri[2] = tri[0] + [5.0, 0.01, 2.0]
        elif shape == "flat":
            tri[:, 2] = 5.0 + rng.uniform(0, 0.02, 3)
        elif shape == "vertical":
            tri[:, 0] = tri[0, 0]
        elif shape == "tiny":
            tri = tri[0] + rng.uniform(0, 0.05, (3, 3))
        src = MeshSource(tri, np.array([[0, 1, 2]]), xy_step_mm=xy, z_step_mm=zs)
        zmin, zmax = tri[:, 2].min(), tri[:, 2].max()
        lo, hi = (zmin - 0.01, zmax + 0.01) if shape in ("flat", "tiny") else (zmin + 0.3 * (zmax - zmin), zmin + 0.7 * (zmax - zmin))
        samples = src.points_in(lo, hi)
        probes = rng.dirichlet([1, 1, 1], 4000) @ tri
        margin = 0 if shape in ("flat", "tiny") else zs
        probes = probes[(probes[:, 2] >= lo + margin) & (probes[:, 2] < hi - margin)]
        if len(probes) == 0:
            continue
        scale = np.array([1 / xy, 1 / xy, 1 / zs])
        _, near = cKDTree(samples * scale).query(probes * scale, k=min(8, len(samples)))
        near = near.reshape(len(probes), -1)
        diff = np.abs(samples[near] - probes[:, None, :])
        steps = np.maximum(np.hypot(diff[..., 0], diff[..., 1]) / xy, diff[..., 2] / zs).min(axis=1)
        assert steps.max() <= 1.0, (shape, steps.max())


@pytest.mark.xfail(strict=True, reason="known gap: a nearly flat triangle inside one slab can get only its 3 "
                   "vertices as samples (about 1 in 40 random ones; found by the test above with a per-process seed)")
def test_a_flat_triangle_inside_one_slab_is_covered():
    rng = np.random.default_rng(94)
    for _ in range(5):  # the 5th triangle of seed 94 is the counterexample
        tri = rng.uniform(0, 10, (3, 3))
        tri[:, 2] = 5.0 + rng.uniform(0, 0.02, 3)
        probes = rng.dirichlet([1, 1, 1], 4000) @ tri
    src = MeshSource(tri, np.array([[0, 1, 2]]), xy_step_mm=0.4, z_step_mm=0.1)
    samples = src.points_in(tri[:, 2].min() - 0.01, tri[:, 2].max() + 0.01)
    dist, _ = cKDTree(samples[:, :2]).query(probes[:, :2])
    assert dist.max() <= 0.4, (len(samples), dist.max())


def test_a_sliver_costs_its_area_not_its_length_squared():
    """100 mm tall, 0.5 mm wide: the slab part needs ~(0.5 / xy) x (slab / z) samples, not 8000^2."""
    tri = np.array([[0, 0, 0], [0.5, 0, 0], [0.25, 0, 100.0]])
    src = MeshSource(tri, np.array([[0, 1, 2]]), xy_step_mm=0.025, z_step_mm=0.0125)
    slab = src.points_in(50.0, 50.075)
    assert 0 < len(slab) < 500


def test_a_steep_wall_is_sampled_on_level_lines():
    """A 10 x 10 mm vertical wall: levels z_step apart, points xy_step apart on each, no more."""
    wall = np.array([[0, 0, 0], [10, 0, 0], [10, 0, 10], [0, 0, 10.0]])
    src = MeshSource(wall, np.array([[0, 1, 2], [0, 2, 3]]), xy_step_mm=0.5, z_step_mm=0.1)
    slab = src.points_in(5.0, 5.3)
    levels = np.unique(np.round(slab[:, 2], 9))
    np.testing.assert_allclose(levels, [5.0, 5.1, 5.2])
    assert len(slab) <= 3 * 2 * 22  # two triangles, at most 10 / 0.5 + 2 points per level each
    for z in levels:  # every level line covers the wall's whole width, no gap over 0.5 mm
        xs = np.sort(slab[np.isclose(slab[:, 2], z), 0])
        assert xs[0] == pytest.approx(0) and xs[-1] == pytest.approx(10) and np.diff(xs).max() <= 0.5 + 1e-9


def test_vertices_only_triangles_add_nothing():
    """Triangles already finer than the steps contribute their corners only (the vertices)."""
    v, f = _random_mesh(3, size=1.0)
    src = MeshSource(v, f, xy_step_mm=5.0, z_step_mm=5.0)
    out = src.points_in(-1, 2)
    assert len(out) == len(v)


def test_bad_steps_are_refused():
    v, f = _random_mesh(1)
    with pytest.raises(ValueError):
        MeshSource(v, f, xy_step_mm=0.0, z_step_mm=0.1)


@pytest.mark.dragon
def test_dragon_slabs_at_paper_settings_hold_every_band(dragon_path):
    from gatekeeper.models.load import load_model

    model = load_model(dragon_path, up="y", scale_to_height_mm=100)
    v = model.vertices - model.vertices.min(axis=0)
    r, dz, o = 1.0, 3.3, 0.5
    src = MeshSource(v, model.faces, xy_step_mm=r / 2, z_step_mm=o / 2)
    for i in range(1, 30):
        band = src.points_in(i * dz - o / 2, i * dz + o / 2)  # an overlap band
        assert len(band) > len(v[(v[:, 2] >= i * dz - o / 2) & (v[:, 2] < i * dz + o / 2)])


# --- Reusing the previous slab changes nothing the analysis sees --------------------------
# The reusing source (the default) and the from-scratch one (reuse_previous_slab=False, the
# behaviour before) must yield the same multiset of points per slab, hence the same occupied
# cells per layer and per overlap band, on meshes made in code (thin slivers, vertical walls,
# near-horizontal faces, tiny triangles, random soup) and on the dragon at a coarse setting.

from gatekeeper.topology.layers import LayerGrid, rasterise_layer  # noqa: E402


def _slivers(rng):
    base = rng.uniform(0, 20, (40, 3))
    v = np.concatenate([base, base + [0.03, 0.02, 6.0], base + [5.0, 0.01, 2.0]])
    return v, np.arange(120).reshape(3, 40).T


def _walls(rng):
    quads = []
    for k in range(10):
        x0, y0 = rng.uniform(0, 15, 2)
        w, h = rng.uniform(1, 8), rng.uniform(1, 10)
        quads.append([[x0, y0, 0], [x0 + w, y0, 0], [x0 + w, y0, h], [x0, y0, h]])  # constant y
        quads.append([[x0, y0, 0], [x0, y0 + w, 0], [x0, y0 + w, h], [x0, y0, h]])  # constant x
    v = np.asarray(quads, dtype=np.float64).reshape(-1, 3)
    q = np.arange(0, len(v), 4)[:, None]
    return v, np.concatenate([q + [0, 1, 2], q + [0, 2, 3]])


def _near_horizontal(rng):
    v = rng.uniform(0, 20, (90, 3))
    v[:, 2] = np.repeat(rng.uniform(0, 6, 30), 3) + rng.uniform(0, 0.03, 90)  # each triangle nearly flat
    return v, np.arange(90).reshape(30, 3)


def _tiny(rng):
    centres = rng.uniform(0, 10, (300, 3))
    v = (centres[:, None, :] + rng.uniform(0, 0.05, (300, 3, 3))).reshape(-1, 3)
    return v, np.arange(900).reshape(300, 3)


def _soup(rng):
    v = rng.uniform(0, 10, (300, 3))
    return v, rng.integers(0, 300, (200, 3))


def _multiset(points):
    """Rows of a (k, 3) float array as a sorted 1-D array of 24-byte records."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    return np.sort(p.view([("x", "f8"), ("y", "f8"), ("z", "f8")]).ravel())


def _cells(raster, grid):
    """(occupied cell ids of the layer, cell ids of its upper overlap band)."""
    r, c = np.nonzero(raster.filled)
    return np.sort((r + raster.row0) * grid.nx + (c + raster.col0)), np.sort(raster.band_up)


def _assert_same_as_from_scratch(v, f, r, dz, o, layered=False):
    v = v - v.min(axis=0)
    layers = (0.0, dz, o) if layered else None
    new = MeshSource(v, f, xy_step_mm=r / 2, z_step_mm=o / 2, layers=layers)
    old = MeshSource(v, f, xy_step_mm=r / 2, z_step_mm=o / 2, reuse_previous_slab=False, layers=layers)
    grid = LayerGrid.covering(new.bounds_mm, r, dz, o)
    reused = 0
    for i in range(grid.n_layers):  # the analysis' order: ascending, overlapping slabs
        lo, hi = grid.slab(i)
        a, b = new.points_in(lo, hi), old.points_in(lo, hi)
        np.testing.assert_array_equal(_multiset(a), _multiset(b))
        ca, cb = _cells(rasterise_layer(a, grid, i), grid), _cells(rasterise_layer(b, grid, i), grid)
        np.testing.assert_array_equal(ca[0], cb[0])
        np.testing.assert_array_equal(ca[1], cb[1])
        reused += i > 0 and len(a) > 0
    assert new.points_yielded == old.points_yielded
    return grid, reused


@pytest.mark.parametrize("make", [_slivers, _walls, _near_horizontal, _tiny, _soup])
@pytest.mark.parametrize("r, dz, o", [(0.4, 0.2, 0.1), (1.0, 0.3, 0.15), (0.2, 0.1, 0.05)])
def test_reuse_yields_the_same_points_and_cells(make, r, dz, o):
    v, f = make(np.random.default_rng(hash(make.__name__) % 2**32))
    grid, reused = _assert_same_as_from_scratch(v, f, r, dz, o)
    assert reused > 0  # the reuse path actually ran


def test_any_query_order_gives_the_slab_exactly():
    """Slabs asked out of order, nested, repeated or touching still get exactly their points."""
    rng = np.random.default_rng(7)
    v, f = _walls(rng)
    new = MeshSource(v, f, xy_step_mm=0.2, z_step_mm=0.05)
    old = MeshSource(v, f, xy_step_mm=0.2, z_step_mm=0.05, reuse_previous_slab=False)
    queries = [(1.0, 1.3), (1.2, 1.5), (1.2, 1.5), (1.4, 1.45), (1.42, 2.0), (0.5, 0.8), (2.0, 2.3),
               (2.29, 2.31), (2.3, 2.6)] + [tuple(sorted(rng.uniform(0, 10, 2))) for _ in range(30)]
    for lo, hi in queries:
        np.testing.assert_array_equal(_multiset(new.points_in(lo, hi)), _multiset(old.points_in(lo, hi)))


def test_writing_to_a_result_does_not_change_the_next_slab():
    v, f = _walls(np.random.default_rng(3))
    new = MeshSource(v, f, xy_step_mm=0.2, z_step_mm=0.05)
    old = MeshSource(v, f, xy_step_mm=0.2, z_step_mm=0.05, reuse_previous_slab=False)
    first = new.points_in(1.0, 1.3)
    first[:] = -1.0  # the caller owns what it gets
    np.testing.assert_array_equal(_multiset(new.points_in(1.2, 1.5)), _multiset(old.points_in(1.2, 1.5)))


@pytest.mark.dragon
def test_dragon_coarse_same_cells(dragon_path):
    from gatekeeper.models.load import load_model

    model = load_model(dragon_path, up="y", scale_to_height_mm=100)
    _assert_same_as_from_scratch(model.vertices, model.faces, 1.0, 2.0, 1.0)


# --- With the layer grid (layers=): guarantees checked by brute force ----------------------
# MeshSource(..., layers=(z0, dz, o)) drops the z spacing: every band and slab of the grid
# holds a sample of every triangle reaching it (2), and every point of a triangle in a slab
# has a sample of that slab within xy_step in xy (3; shallow grid-sampled triangles: see
# _check_layered_triangle). Both are checked per triangle (a source of that one triangle: the
# mesh source is exactly their union, checked below), at the slabs' and bands' faces
# included, on shapes that break naive samplers.

from gatekeeper.models.containment import MeshContainment  # noqa: E402
from gatekeeper.topology.pipeline import run_topology  # noqa: E402

_GRIDS = [(0.4, 0.2, 0.1), (1.0, 3.3, 0.5), (0.4, 0.3, 0.05), (0.05, 0.05, 0.025)]


def _cross_section(tri, z):
    """(2, 3) the ends of the triangle's cut at height z, or None."""
    ends = [tri[a] + (z - tri[a, 2]) / (tri[b, 2] - tri[a, 2]) * (tri[b] - tri[a])
            for a, b in ((0, 1), (1, 2), (2, 0))
            if tri[a, 2] != tri[b, 2] and min(tri[a, 2], tri[b, 2]) <= z <= max(tri[a, 2], tri[b, 2])]
    return np.array(ends[:2]) if len(ends) >= 2 else None


def _probes(tri, rng, n=1500):
    """Random points of the triangle, of its edges, and its corners, shape (k, 3)."""
    t = rng.uniform(0, 1, (n // 3, 1))
    edges = [tri[a] + t * (tri[(a + 1) % 3] - tri[a]) for a in range(3)]
    return np.concatenate([rng.dirichlet([1, 1, 1], n) @ tri, *edges, tri])


def _check_layered_triangle(tri, r, dz, o, rng, z0=0.0):
    """Assert guarantees 2 and 3 for one triangle; returns the worst xy gap / xy_step over its slabs.

    Guarantee 3 is proved for the steep and small triangles (bound xy_step). The shallow ones
    keep the grid of (xy_step, z_step) steps, unproved next to a slab's faces, where a cell
    may hold the slab's only sample at its far corner: 1.05 xy_step is the worst seen in
    14,000 random triangles; 1.25 is asserted for them.
    """
    s = r / 2
    src = MeshSource(tri, np.array([[0, 1, 2]]), xy_step_mm=s, z_step_mm=o / 2, layers=(z0, dz, o))
    bound = 1.25 if len(src._zmin) else 1.0  # grid-sampled (shallow) or not
    zmin, zmax = tri[:, 2].min(), tri[:, 2].max()
    probes, worst = _probes(tri, rng), 0.0
    for b in range(int(np.floor((zmin - z0) / dz)) - 1, int(np.ceil((zmax - z0) / dz)) + 2):
        band = (z0 + b * dz - 0.5 * o, z0 + b * dz + 0.5 * o)  # LayerGrid's arithmetic, to the bit
        slab = (z0 + b * dz - 0.5 * o, z0 + (b + 1) * dz + 0.5 * o)
        for lo, hi in (band, slab):
            pts = src.points_in(lo, hi)
            assert np.all((pts[:, 2] >= lo) & (pts[:, 2] < hi))
            reaches = zmax >= lo and zmin < hi
            assert (len(pts) > 0) == reaches, (tri.tolist(), lo, hi)  # guarantee 2 (and nothing made up)
        lo, hi = slab
        if not (zmax >= lo and zmin < hi):
            continue
        # The cuts at the slab's floor and just under its ceiling: where rounding and one-sided
        # neighbours would show.
        cuts = [c for z in (lo, np.nextafter(hi, -np.inf)) if (c := _cross_section(tri, z)) is not None]
        along = [c[0] + rng.uniform(0, 1, (200, 1)) * (c[1] - c[0]) for c in cuts]
        p = np.concatenate([probes, *along])
        p = p[(p[:, 2] >= lo) & (p[:, 2] < hi)]
        if len(p):
            gap, _ = cKDTree(src.points_in(lo, hi)[:, :2]).query(p[:, :2])
            worst = max(worst, gap.max() / s)
    assert worst <= bound + 1e-9, (tri.tolist(), worst)  # guarantee 3
    return worst


def _level_sliver(rng):
    """A steep plane's long, thin triangle lying almost along its level lines (the case that
    needs edge points: its lines' ends are far apart along the long edges)."""
    c = rng.uniform(0, 10, 3)
    d = rng.normal(size=2)
    d /= np.linalg.norm(d)
    n = np.array([-d[1], d[0]])
    g = rng.uniform(0.3, 5)  # |grad z|
    width, length = rng.uniform(0.05, 0.5), rng.uniform(1, 8)
    return np.array([[*c[:2], c[2]], [*(c[:2] + length * d + 0.3 * width * n), c[2] + 0.3 * width * g],
                     [*(c[:2] + width * n), c[2] + width * g]])


def _shallow_sliver(rng):
    """A nearly flat, long triangle with a wide angle (the grid's worst cells)."""
    a = rng.uniform(0, 10, 3)
    d = np.array([*rng.normal(size=2), 0.0])
    b = a + d / np.linalg.norm(d) * rng.uniform(1, 5) + [0, 0, rng.uniform(-0.1, 0.1)]
    e = np.array([*rng.normal(size=2), 0.0])
    c = (a + b) / 2 + e / np.linalg.norm(e) * rng.uniform(0.01, 0.4) + [0, 0, rng.uniform(-0.1, 0.1)]
    return np.array([a, b, c])


def _shape(kind, rng):
    tri = rng.uniform(0, 10, (3, 3))
    if kind == "sliver":
        tri[1], tri[2] = tri[0] + [0.03, 0.02, 6.0], tri[0] + [5.0, 0.01, 2.0]
    elif kind == "flat":
        tri[:, 2] = 5.0 + rng.uniform(0, 0.05, 3)
    elif kind == "vertical":
        tri[:, 0] = tri[0, 0]
    elif kind == "wall":  # axis-aligned quad half, horizontal edge included
        x, y, z = tri[0]
        tri = np.array([[x, y, z], [x + rng.uniform(0.1, 5), y, z], [x, y, z + rng.uniform(0.1, 5)]])
    elif kind == "tiny":
        tri = tri[0] + rng.uniform(0, 0.3, (3, 3))
    elif kind == "level_sliver":
        tri = _level_sliver(rng)
    elif kind == "shallow_sliver":
        tri = _shallow_sliver(rng)
    return tri


@pytest.mark.parametrize("kind", ["any", "sliver", "flat", "vertical", "wall", "tiny", "level_sliver",
                                  "shallow_sliver"])
def test_layered_triangles_hold_every_band_and_cover_every_slab(kind):
    rng = np.random.default_rng(sum(map(ord, kind)))
    for r, dz, o in _GRIDS[:3]:
        for _ in range(25):
            _check_layered_triangle(_shape(kind, rng), r, dz, o, rng)


def test_layered_triangles_at_resin_steps_and_an_offset_origin():
    rng = np.random.default_rng(11)
    r, dz, o = _GRIDS[3]
    for kind in ["any", "vertical", "tiny", "level_sliver", "shallow_sliver"]:
        for _ in range(4):
            tri = _shape(kind, rng) * 0.1 + 0.05  # 1 mm models: triangles of tens of cells
            _check_layered_triangle(tri, r, dz, o, rng, z0=0.0123)


def _sphere():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=6.0)
    return m.vertices + [7, 7, 6], m.faces


def _torus():
    import trimesh

    m = trimesh.creation.torus(major_radius=8.0, minor_radius=2.5, major_sections=48, minor_sections=24)
    return m.vertices + [11, 11, 2.5], m.faces


def _bored_box():
    """A 20 x 20 x 8 mm box with a 6 mm bore through it (an annulus of square-ish outline)."""
    import trimesh

    m = trimesh.creation.annulus(r_min=3.0, r_max=10.0, height=8.0, sections=40)
    return m.vertices + [10, 10, 4], m.faces


def _tilted_torus():
    import trimesh

    m = trimesh.creation.torus(major_radius=6.0, minor_radius=1.2, major_sections=40, minor_sections=16)
    rot = trimesh.transformations.rotation_matrix(0.6, [1, 0.3, 0])[:3, :3]
    v = m.vertices @ rot.T
    return v - v.min(axis=0), m.faces


@pytest.mark.parametrize("make", [_sphere, _torus])
def test_layered_mesh_triangles_hold_every_band_and_cover_every_slab(make):
    v, f = make()
    rng = np.random.default_rng(5)
    for r, dz, o in _GRIDS[:3]:
        for face in rng.choice(len(f), 40, replace=False):
            _check_layered_triangle(v[f[face]], r, dz, o, rng)


def _single_triangle_union(v, f, s, o, layers, lo, hi):
    """The points of [lo, hi) as the union of one-triangle sources: vertices once, then each
    triangle's samples less its own corners."""
    parts = [v[(v[:, 2] >= lo) & (v[:, 2] < hi)]]
    for face in f:
        pts = MeshSource(v[face], np.array([[0, 1, 2]]), s, o / 2, layers=layers).points_in(lo, hi)
        corners = _multiset(v[face][(v[face][:, 2] >= lo) & (v[face][:, 2] < hi)])
        own = _multiset(pts)
        keep = np.ones(len(own), dtype=bool)
        for c in corners:  # drop one copy of each corner
            keep[np.flatnonzero((own == c) & keep)[0]] = False
        parts.append(np.array(own[keep].tolist()).reshape(-1, 3))
    return np.concatenate(parts)


@pytest.mark.parametrize("make", [_walls, _slivers, _tiny])
def test_layered_mesh_source_is_the_union_of_its_triangles(make):
    v, f = make(np.random.default_rng(2))
    v = v - v.min(axis=0)
    r, dz, o = 0.4, 0.2, 0.1
    layers = (0.0, dz, o)
    src = MeshSource(v, f, r / 2, o / 2, layers=layers)
    for lo, hi in [(0.15, 0.45), (1.95, 2.25), (-1.0, 30.0)]:
        np.testing.assert_array_equal(_multiset(src.points_in(lo, hi)),
                                      _multiset(_single_triangle_union(v, f, r / 2, o, layers, lo, hi)))


@pytest.mark.parametrize("seed", range(3))
def test_layered_slabs_partition_the_samples(seed):
    v, f = _random_mesh(seed)
    src = MeshSource(v, f, xy_step_mm=0.5, z_step_mm=0.15, layers=(0.0, 0.5, 0.3), reuse_previous_slab=False)
    everything = src.points_in(-1.0, 11.0)
    rng = np.random.default_rng(seed)
    grid_faces = np.concatenate([np.arange(-1, 23) * 0.5 - 0.15, np.arange(-1, 23) * 0.5 + 0.15])
    edges = np.sort(np.concatenate([[-1.0, 11.0], rng.uniform(-1, 11, 40), grid_faces, np.arange(0, 11, 0.5)]))
    parts = [src.points_in(lo, hi) for lo, hi in zip(edges[:-1], edges[1:])]
    np.testing.assert_array_equal(_multiset(np.concatenate(parts)), _multiset(everything))
    assert np.all(cKDTree(everything).query(v)[0] < 1e-9)  # every vertex is among the points


@pytest.mark.parametrize("make", [_slivers, _walls, _near_horizontal, _tiny, _soup, _tilted_torus])
@pytest.mark.parametrize("r, dz, o", [(0.4, 0.2, 0.1), (1.0, 0.3, 0.15)])
def test_layered_reuse_yields_the_same_points_and_cells(make, r, dz, o):
    v, f = make(np.random.default_rng(hash(make.__name__) % 2**32)) if make is not _tilted_torus else make()
    grid, reused = _assert_same_as_from_scratch(v, f, r, dz, o, layered=True)
    assert reused > 0


def _verdicts(result):
    return (result.filled.bodies, result.filled.cycles, result.filled.holes, result.filled.islands,
            result.solid.bodies, result.solid.cycles, result.solid.holes, result.empty.watertight,
            result.empty.enclosed_regions)


_CLOSED = [(make, *res) for make in (_torus, _bored_box, _sphere, _tilted_torus)
           for res in ((0.4, 0.2, 0.1), (1.0, 1.0, 0.5), (0.25, 0.3, 0.1))
           # Left out: the 1.2 mm thick tilted torus at 1 mm cells. There both sources miss
           # about 7 % of the cells the surface crosses (samples r / 2 apart cannot catch a
           # surface clipping a cell's corner), at different places: 8 filled holes without
           # layers, 10 with, 4 from a source 20x denser; see the test after this one.
           if not (make is _tilted_torus and res == (1.0, 1.0, 0.5))]


@pytest.mark.parametrize("make, r, dz, o", _CLOSED)
def test_layered_analysis_of_closed_meshes_is_unchanged(make, r, dz, o):
    """Same bodies, cycles, holes, islands, enclosed air and watertight verdict with and without
    layers (an observation on these meshes: sampling r / 2 apart guarantees no cell set)."""
    v, f = make()
    inside = MeshContainment(v, f).inside_mask
    results = []
    for layered in (False, True):
        grid = LayerGrid.covering(np.array([v.min(axis=0), v.max(axis=0)]), r, dz, o)
        layers = (grid.z0, grid.layer_height_mm, grid.overlap_mm) if layered else None
        src = MeshSource(v, f, xy_step_mm=r / 2, z_step_mm=o / 2, layers=layers)
        results.append(run_topology(src, grid, inside=inside))
    plain, layered = results
    assert _verdicts(layered) == _verdicts(plain)
    assert layered.empty.watertight is True  # closed meshes: a leak would be a gap in the samples


def test_layered_and_plain_miss_about_as_many_crossed_cells():
    """Where the analyses differ (the case left out above): neither source is the truth. Both
    miss cells the surface crosses, about as many, and both see one watertight body."""
    v, f = _tilted_torus()
    r, dz, o = 1.0, 1.0, 0.5
    grid = LayerGrid.covering(np.array([v.min(axis=0), v.max(axis=0)]), r, dz, o)

    def cells(src):
        return [set(_cells(rasterise_layer(src.points_in(*grid.slab(i)), grid, i), grid)[0].tolist())
                for i in range(grid.n_layers)]

    truth = cells(MeshSource(v, f, r / 40, o / 40))  # 20x denser: essentially every crossed cell
    missed = []
    for layers in (None, (grid.z0, dz, o)):
        got = cells(MeshSource(v, f, r / 2, o / 2, layers=layers))
        assert all(g <= t for g, t in zip(got, truth))  # every cell it finds, the denser source finds too
        missed.append(sum(len(t - g) for g, t in zip(got, truth)))
    total = sum(map(len, truth))
    assert 0 < missed[0] < 0.1 * total and abs(missed[1] - missed[0]) <= 0.02 * total, (missed, total)


def test_bad_layers_are_refused():
    v, f = _random_mesh(1)
    for layers in [(0.0, 0.2, 0.2), (0.0, 0.2, 0.0), (float("nan"), 0.2, 0.1), (0.0, -0.2, 0.1)]:
        with pytest.raises(ValueError):
            MeshSource(v, f, xy_step_mm=0.2, z_step_mm=0.05, layers=layers)
    with pytest.raises(ValueError):  # the grid's band guarantee needs z_step <= o / 2
        MeshSource(v, f, xy_step_mm=0.2, z_step_mm=0.06, layers=(0.0, 0.2, 0.1))


@pytest.mark.dragon
def test_dragon_layered_at_paper_settings(dragon_path):
    """The dragon at the paper's 3.3 / 1.0 / 0.5: chunked slabs equal from-scratch ones, every
    band holds samples beyond its vertices, and the analysis finds the same one watertight
    body, cycles and islands as without layers (holes and enclosed air are compared by the
    benchmark: they move by one or two, as between any two samplers r / 2 apart)."""
    from gatekeeper.models.load import load_model

    model = load_model(dragon_path, up="y", scale_to_height_mm=100)
    v = model.vertices - model.vertices.min(axis=0)
    r, dz, o = 1.0, 3.3, 0.5
    grid = LayerGrid.covering(np.array([v.min(axis=0), v.max(axis=0)]), r, dz, o)
    layers = (grid.z0, grid.layer_height_mm, grid.overlap_mm)
    chunked = MeshSource(v, model.faces, r / 2, o / 2, layers=layers)
    scratch = MeshSource(v, model.faces, r / 2, o / 2, layers=layers, reuse_previous_slab=False)
    for i in range(grid.n_layers):
        np.testing.assert_array_equal(_multiset(chunked.points_in(*grid.slab(i))),
                                      _multiset(scratch.points_in(*grid.slab(i))))
    for b in range(1, grid.n_layers):
        lo, hi = b * dz - o / 2, b * dz + o / 2
        assert len(scratch.points_in(lo, hi)) > np.count_nonzero((v[:, 2] >= lo) & (v[:, 2] < hi))
    inside = MeshContainment(v, model.faces).inside_mask
    plain = run_topology(MeshSource(v, model.faces, r / 2, o / 2), grid, inside=inside)
    layered = run_topology(MeshSource(v, model.faces, r / 2, o / 2, layers=layers), grid, inside=inside)
    for summary in ("filled", "solid"):
        a, b = getattr(plain, summary), getattr(layered, summary)
        assert (a.bodies, a.cycles, a.islands) == (b.bodies, b.cycles, b.islands)
    assert plain.empty.watertight is layered.empty.watertight is True


@pytest.mark.parametrize("r, dz, o", [(1.0, 1.0, 0.5), (0.5, 0.3, 0.15), (0.4, 0.2, 0.1), (0.25, 0.25, 0.1)])
@pytest.mark.parametrize("offset", [0.0, 0.1])
def test_layered_walls_on_cell_boundaries_leave_no_gap(r, dz, o, offset):
    """A box whose faces lie on cell boundaries (points along its walls land on cell edges, where
    rounding picks the cell): every layer's wall ring must close, or inside air leaks out. Line
    points 2 (s - reach) apart, up to r, let rounding skip a cell here (a 20 mm box at 1 mm
    cells leaked at layer 6); at most s = r / 2 apart they cannot."""
    import trimesh

    from gatekeeper.topology.empty_space import label_air

    box = trimesh.creation.box((20.0, 20.0, 10.0))
    v = np.asarray(box.vertices) - np.asarray(box.vertices).min(axis=0) + [offset, offset, 0.0]
    f = np.asarray(box.faces)
    grid = LayerGrid.covering(np.array([[0.0, 0.0, 0.0], v.max(axis=0)]), r, dz, o)
    src = MeshSource(v, f, xy_step_mm=r / 2, z_step_mm=o / 2, layers=(grid.z0, dz, o))
    walls = [i for i in range(grid.n_layers) if grid.slab(i)[0] > 0 and grid.slab(i)[1] <= 10.0]
    assert len(walls) >= grid.n_layers - 4
    for i in walls:  # the layers of walls only (their slabs hold no part of the top or bottom face)
        raster = rasterise_layer(src.points_in(*grid.slab(i)), grid, i)
        _, n_air = label_air(raster.filled)
        assert n_air >= 2, f"layer {i}: the wall ring is open"
    assert run_topology(src, grid, inside=MeshContainment(v, f).inside_mask).empty.watertight is True
