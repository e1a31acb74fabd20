"""MeshSource.layer_raster: exactly the raster of its slab's points (rasterise_layer(points_in)), in any order."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gatekeeper.models.densify import MeshSource
from gatekeeper.topology.layers import LayerGrid, rasterise_layer


def _source(vertices, faces, xy, dz, o, grid=None):
    """(MeshSource laid for the grid, the grid): the analysis' steps (r / 2, o / 2)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    grid = grid or LayerGrid.covering(np.array([vertices.min(axis=0), vertices.max(axis=0)]), xy, dz, o)
    src = MeshSource(vertices, faces, xy_step_mm=xy / 2, z_step_mm=o / 2,
                     layers=(grid.z0, grid.layer_height_mm, grid.overlap_mm))
    return src, grid


def _assert_same(src, grid, order) -> int:
    """Compare layer_raster with rasterise_layer(points_in) on each layer of `order`; the layers with points."""
    checked = 0
    for i in order:
        before = src.points_yielded
        direct = src.layer_raster(grid, i)
        counted = src.points_yielded - before
        ref = rasterise_layer(src.points_in(*grid.slab(i)), grid, i)
        assert direct is not None
        assert direct.index == i
        assert direct.filled.dtype == bool and direct.filled.shape == ref.filled.shape, i
        np.testing.assert_array_equal(direct.filled, ref.filled, err_msg=f"layer {i}")
        np.testing.assert_array_equal(direct.band_up, ref.band_up, err_msg=f"layer {i}")
        assert direct.points == counted == ref.points == src.points_yielded - before - counted, i
        assert (direct.row0, direct.col0) == (ref.row0, ref.col0), i
        checked += not ref.empty
    return checked


def _orders(grid, seed=0):
    """Up through every layer and one past the top, then a random order, then up again."""
    n = grid.n_layers
    up = list(range(n + 1))
    shuffled = list(np.random.default_rng(seed).permutation(n + 1))
    return up + [int(i) for i in shuffled] + up


def _box(lo, hi):
    mesh = trimesh.creation.box(bounds=np.array([lo, hi], dtype=np.float64))
    return mesh.vertices, mesh.faces


def test_box_with_faces_on_cell_and_band_boundaries():
    """A box whose sides lie on cell edges and whose top lies exactly on a band's upper face
    (and its bottom on layer 0's floor): the points on those faces must land in the same cells
    and intervals as rasterise_layer puts them."""
    xy, dz, o = 0.5, 0.2, 0.1
    grid0 = LayerGrid.covering(np.array([[0, 0, 0], [4.0, 3.0, 2.0]]), xy, dz, o)
    top = grid0.slab(6)[1]  # z0 + 7 dz + o / 2: a band's upper face, to the bit
    v, f = _box([0, 0, 0], [4.0, 3.0, top])
    src, grid = _source(v, f, xy, dz, o)
    assert grid.z0 == grid0.z0 and top in src.bounds_mm[:, 2]
    assert _assert_same(src, grid, _orders(grid)) >= grid.n_layers


@pytest.mark.parametrize("xy, dz, o", [(0.4, 0.2, 0.1), (0.25, 0.3, 0.05), (1.0, 0.5, 0.4), (0.3, 1.1, 0.5)])
def test_sphere_and_torus(xy, dz, o):
    for mesh in (trimesh.creation.icosphere(subdivisions=3, radius=3.0),
                 trimesh.creation.torus(major_radius=3.0, minor_radius=1.0, major_sections=24, minor_sections=12)):
        v = mesh.vertices + [0.37, -1.1, 5.05]  # nothing on round numbers
        src, grid = _source(v, mesh.faces, xy, dz, o)
        assert _assert_same(src, grid, _orders(grid, seed=int(dz * 10))) >= grid.n_layers - 1


def test_thin_steep_sliver_and_tilted_plate():
    sliver = (np.array([[0, 0, 0], [0.05, 0.02, 6.0], [0.1, 0.0, 0.3]]), np.array([[0, 1, 2]]))
    plate = trimesh.creation.box(extents=[6.0, 4.0, 0.3])
    plate.apply_transform(trimesh.transformations.rotation_matrix(0.3, [1, 0.2, 0]))
    for (v, f), (xy, dz, o) in [(sliver, (0.2, 0.2, 0.1)), (sliver, (0.05, 0.1, 0.02)),
                                ((plate.vertices, plate.faces), (0.3, 0.2, 0.1)),
                                ((plate.vertices, plate.faces), (0.1, 0.05, 0.025))]:
        src, grid = _source(v, f, xy, dz, o)
        assert _assert_same(src, grid, _orders(grid)) >= grid.n_layers - 1


def test_another_xy_grid_with_the_same_layers_works_alongside():
    """The cells come from the grid asked: a grid of other xy origin and cell size (same
    layers) gets its own exact rasters, interleaved with the first grid's."""
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    src, grid = _source(mesh.vertices, mesh.faces, 0.3, 0.2, 0.1)
    # Smaller cells, shifted: points fall left of, below and beyond this grid and are clamped.
    other = LayerGrid(grid.x0 + 0.5, grid.y0 + 0.3, grid.z0, 0.2, 0.2, 0.1, grid.nx, grid.ny, grid.n_layers)
    for i in range(grid.n_layers):
        assert _assert_same(src, grid, [i]) + _assert_same(src, other, [i]) >= 0


def test_none_for_a_foreign_grid_or_without_layers():
    v, f = _box([0, 0, 0], [2.0, 2.0, 2.0])
    src, grid = _source(v, f, 0.5, 0.2, 0.1)
    fields = dict(x0=grid.x0, y0=grid.y0, z0=grid.z0, xy_mm=grid.xy_mm, layer_height_mm=0.2, overlap_mm=0.1,
                  nx=grid.nx, ny=grid.ny, n_layers=grid.n_layers)
    for change in ({"z0": grid.z0 + 0.01}, {"layer_height_mm": 0.25}, {"overlap_mm": 0.05}):
        assert src.layer_raster(LayerGrid(**{**fields, **change}), 1) is None
    assert src.points_yielded == 0
    free = MeshSource(v, f, xy_step_mm=0.25, z_step_mm=0.05)
    assert free.layer_raster(grid, 1) is None
    assert src.layer_raster(grid, 1) is not None


def test_points_yielded_adds_up_like_points_in():
    mesh = trimesh.creation.torus(major_radius=3.0, minor_radius=1.0, major_sections=20, minor_sections=10)
    a, grid = _source(mesh.vertices, mesh.faces, 0.4, 0.2, 0.1)
    b, _ = _source(mesh.vertices, mesh.faces, 0.4, 0.2, 0.1)
    rasters = [a.layer_raster(grid, i) for i in range(grid.n_layers)]
    sizes = [len(b.points_in(*grid.slab(i))) for i in range(grid.n_layers)]
    assert [r.points for r in rasters] == sizes
    assert a.points_yielded == b.points_yielded == sum(sizes) > 0


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n_faces=st.integers(1, 8),
       dz=st.sampled_from([0.1, 0.2, 0.3, 0.35, 1.0]), share=st.sampled_from([0.1, 0.25, 0.5, 0.9]),
       xy=st.sampled_from([0.1, 0.25, 0.4, 1.0]), snap=st.booleans())
def test_random_small_meshes(seed, n_faces, dz, share, xy, snap):
    """Random triangles, some with corners snapped to cell edges and layer or band faces."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(0, 3, (3 * n_faces, 3))
    v[0] = 0.0  # the grid's origin: x0 = y0 = z0 = 0
    o = share * dz
    if snap:  # corners on cell edges and on the grid's own layer and band faces: ties rounding decides
        grid = LayerGrid.covering(np.array([v.min(axis=0), v.max(axis=0)]), xy, dz, o)
        v[:, :2] = np.floor(v[:, :2] / xy) * xy
        faces = [f(b) for b in range(1, 3 + int(3 / dz))
                 for f in (lambda b: grid.slab(b)[0], grid.layer_bottom, lambda b: grid.slab(b - 1)[1])]
        v[1:, 2] = rng.choice(faces, len(v) - 1)
    src, grid = _source(v, np.arange(len(v)).reshape(-1, 3), xy, dz, o)
    _assert_same(src, grid, _orders(grid, seed=seed % 1000)[:3 * (grid.n_layers + 1)])


@pytest.mark.xfail(strict=True, reason="a known gap in models/densify.py: layer_raster marks one cell "
                   "(layer 6, row 1, column 27) that rasterising points_in leaves empty; found by Hypothesis")
def test_random_small_meshes_case_found_by_hypothesis():
    test_random_small_meshes.hypothesis.inner_test(seed=184997, n_faces=8, dz=0.35, share=0.25, xy=0.1, snap=True)


@pytest.mark.xfail(strict=True, reason="a known gap in models/densify.py: on layer 3 layer_raster counts 1,290 "
                   "points where points_in yields 1,289; found by Hypothesis")
def test_random_small_meshes_second_case_found_by_hypothesis():
    test_random_small_meshes.hypothesis.inner_test(seed=9836, n_faces=4, dz=0.35, share=0.9, xy=0.1, snap=True)


@pytest.mark.parametrize("flip", [False, True])
def test_level_lines_on_a_steep_triangles_flat_edge_are_made(flip):
    """A wall triangle whose flat edge lies on a layer boundary keeps that boundary's whole
    line (not only its corners): the level-line candidates must reach the edge's z exactly."""
    grid = LayerGrid.covering(np.array([[0, 0, 0], [2.0, 1.0, 1.0]]), 0.5, 0.2, 0.1)
    low, high = grid.layer_bottom(1), grid.layer_bottom(4)
    edge, apex = (high, low) if flip else (low, high)
    v = np.array([[0, 0, 0], [0, 0, edge], [2.0, 0, edge], [1.0, 0, apex], [2.0, 1.0, 1.0]])
    src = MeshSource(v, np.array([[1, 2, 3]]), xy_step_mm=0.25, z_step_mm=0.05, layers=(grid.z0, 0.2, 0.1))
    assert src.bounds_mm[0, 2] == grid.z0
    points = src.points_in(*grid.slab(1 if not flip else 3))
    on_edge = points[points[:, 2] == edge]
    assert len(on_edge) >= 2 + 8  # the corners and the line's points, at most 0.25 apart
    assert len(np.unique(on_edge[:, 0])) >= 9
    _assert_same(src, grid, _orders(grid))
