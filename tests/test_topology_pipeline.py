"""run_topology on synthetic shapes: the answers follow from how each shape is built."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from gatekeeper.errors import ResolutionError
from gatekeeper.topology.pipeline import LayerGrid, run_topology
from gatekeeper.topology.source import PointCloudSource
from test_topology_shapes import (arch_on_base, box_inside, box_surface, box_with_wall_hole, floating_block, plate,
                                  solid_box, torus, washer, washer_inside)

R, DZ, O = 0.4, 0.2, 0.1  # FDM-like cells used for the boxes


def run(points, r=R, dz=DZ, o=O, **kw):
    src = PointCloudSource(points)
    return run_topology(src, LayerGrid.covering(src.bounds_mm, r, dz, o), **kw)


def layer_components(graph, layer):
    return sorted((a for n, a in graph.nodes(data=True) if n[0] == layer), key=lambda a: a["component"])


# -- the grid -----------------------------------------------------------------------------------

def test_grid_covers_the_bounds_and_rejects_bad_overlap():
    g = LayerGrid.covering(np.array([[1, 2, 3], [5, 4, 3.9]]), 0.5, 0.2, 0.1)
    assert (g.x0, g.y0, g.z0) == (1, 2, 3)
    assert g.nx == 9 and g.ny == 5 and g.n_layers == 5
    lo, hi = g.slab(2)
    assert math.isclose(lo, 3.35) and math.isclose(hi, 3.65)
    with pytest.raises(ResolutionError):
        LayerGrid.covering(np.array([[0, 0, 0], [1, 1, 1.0]]), 0.5, 0.2, 0.2)
    with pytest.raises(ResolutionError):
        LayerGrid.covering(np.array([[0, 0, 0], [1e6, 1e6, 1.0]]), 0.01, 0.2, 0.1)


def test_each_layer_reads_its_slab_once_in_order():
    pts = box_surface()
    asked = []

    class Recording(PointCloudSource):
        def points_in(self, lo, hi):
            asked.append((lo, hi))
            return super().points_in(lo, hi)

    src = Recording(pts)
    grid = LayerGrid.covering(src.bounds_mm, 0.5, 0.5, 0.25)
    done = []
    run_topology(src, grid, inside=box_inside(), progress=lambda d, t: done.append((d, t)))
    assert asked == [grid.slab(i) for i in range(grid.n_layers)]
    assert done == [(i + 1, grid.n_layers) for i in range(grid.n_layers)]


# -- filled space ---------------------------------------------------------------------------------

def test_hollow_closed_box_rings_hold_one_hole_and_enclose_air():
    pts = box_surface()
    res = run(pts)
    grid = res.grid
    for i in range(grid.n_layers):
        lo, hi = grid.slab(i)
        comps = layer_components(res.filled_graph, i)
        assert len(comps) == 1
        # A layer that reaches neither the bottom (z 0) nor the top face (z 5) is a wall ring.
        assert comps[0]["holes"] == (1 if lo > 0 and hi <= 5 else 0), i
    assert res.filled.bodies == 1 and res.filled.cycles == 0 and res.filled.islands == 0
    assert res.filled.nodes == grid.n_layers and res.filled.edges == grid.n_layers - 1
    assert res.empty.enclosed_regions == 1 and res.empty.watertight is True
    # The solid view fills the enclosed air: no layer has a hole left.
    assert res.solid.holes == 0 and res.solid.bodies == 1
    comp = layer_components(res.filled_graph, 10)[0]
    assert comp["bbox_mm"] == pytest.approx([0, 0, grid.x0 + grid.nx * R, grid.y0 + grid.ny * R])
    assert comp["centroid_mm"] == pytest.approx([5.0, 5.0], abs=R)


def test_washer_is_two_rings_in_the_shell_and_one_holed_solid():
    pts = washer()
    res = run(pts)
    mid = res.grid.n_layers // 2
    shell = layer_components(res.filled_graph, mid)
    assert [c["holes"] for c in shell] == [1, 1]  # outer wall and inner wall
    solid = layer_components(res.solid_graph, mid)
    assert [c["holes"] for c in solid] == [1]
    assert res.solid.bodies == 1 and res.solid.cycles == 0
    assert all(len(layer_components(res.solid_graph, i)) == 1 for i in range(res.grid.n_layers))
    # Shell view: the bottom face splits into two walls that rejoin in the top face.
    assert res.filled.bodies == 1 and res.filled.cycles == 1
    assert res.empty.watertight is True and res.empty.enclosed_regions == 1
    # The solid summary reuses the shell's entries for layers without enclosed air: it must
    # equal a summary made afresh.
    from gatekeeper.topology.mapper import summarise_graph

    assert res.solid == summarise_graph(res.solid_graph, res.grid)
    assert res.solid.layers[0] == res.filled.layers[0] and res.solid.layers[mid] != res.filled.layers[mid]
    mesh = run(pts, inside=washer_inside())
    assert [c["holes"] for c in layer_components(mesh.solid_graph, mid)] == [1]
    assert mesh.empty.watertight is True and mesh.empty.enclosed_voids == 0


def test_solid_box_is_one_body_without_holes_or_air():
    res = run(solid_box(), r=0.5, dz=0.5, o=0.25)
    assert res.filled.bodies == 1 and res.filled.holes == 0 and res.filled.cycles == 0
    assert res.filled.max_components_per_layer == 1 and res.filled.nodes == res.grid.n_layers
    assert res.empty.regions == 1 and res.empty.enclosed_regions == 0
    assert res.thick_walls and res.empty.watertight is True  # solid material: nothing to leak
    mesh = run(solid_box(), r=0.5, dz=0.5, o=0.25, inside=box_inside())
    assert mesh.empty.watertight is True and mesh.solid == mesh.filled


def test_torus_solid_has_one_hole_per_layer():
    res = run(torus(), r=0.4, dz=0.4, o=0.2)
    assert res.solid.bodies == 1 and res.solid.cycles == 0
    for i in range(res.grid.n_layers):
        (comp,) = layer_components(res.solid_graph, i)
        assert comp["holes"] == 1, i
        assert comp["centroid_mm"] == pytest.approx([8, 8], abs=0.4)
    assert res.empty.watertight is True and res.empty.enclosed_regions == 1
    # In the shell view the tube's walls split and rejoin: one body, a cycle.
    assert res.filled.bodies == 1 and res.filled.cycles == 1 and res.filled.max_components_per_layer == 2


def test_arch_on_a_base_is_one_cycle():
    res = run(arch_on_base(), r=0.5, dz=0.5, o=0.25)
    assert res.filled.bodies == 1 and res.filled.cycles == 1 and res.filled.islands == 0
    assert res.filled.max_components_per_layer == 2
    assert res.filled.nodes - res.filled.edges == 0  # cycle rank 1 of one body: E - N + 1 = 1


def test_floating_block_is_an_island_where_it_starts():
    pts, facts = floating_block()
    res = run(pts, r=0.5, dz=0.5, o=0.25)
    grid = res.grid
    first = min(i for i in range(grid.n_layers) if grid.slab(i)[1] > facts["island_z"])
    assert res.filled.bodies == 2 and res.filled.islands == 1
    isl = res.filled.island_nodes[0]
    assert isl.layer == first and isl.z_mm == pytest.approx(grid.layer_bottom(first))
    assert (isl.x_mm, isl.y_mm) == pytest.approx(facts["island_xy"], abs=0.5)
    assert res.filled_graph.nodes[(first, 0)]["island"] is True
    assert sum(a["island"] for _, a in res.filled_graph.nodes(data=True)) == 1
    # Solid blocks: thick walls and no air inside any layer, so nothing can leak.
    assert res.thick_walls and res.empty.watertight is True


def test_two_blocks_standing_on_the_bed_are_two_bodies_without_islands():
    pts = np.concatenate([solid_box((0, 0, 0), (3, 3, 3)), solid_box((6, 0, 0), (9, 3, 2))])
    res = run(pts, r=0.5, dz=0.5, o=0.25)
    assert res.filled.bodies == 2 and res.filled.islands == 0 and res.filled.cycles == 0


def test_duplicate_band_pairs_make_one_edge():
    # Many points of the same two components in one band: still one edge per pair.
    pts = solid_box((0, 0, 0), (4, 4, 2), step=0.05)
    res = run(pts, r=0.5, dz=0.5, o=0.25)
    assert res.filled.edges == res.grid.n_layers - 1 and res.filled.cycles == 0


# -- empty space and watertightness -----------------------------------------------------------

def test_mesh_box_with_a_wall_hole_leaks_at_the_opening():
    pts, hole = box_with_wall_hole()
    res = run(pts, inside=box_inside())
    assert res.empty.watertight is False and res.empty.inside_method == "mesh"
    assert 1 <= len(res.empty.leaks) <= 8
    leak = res.empty.leaks[0]
    lo, hi = res.grid.slab(leak.layer)
    assert hi > hole["z"][0] and lo < hole["z"][1]  # a layer the opening crosses
    assert leak.z_mm == pytest.approx(res.grid.layer_bottom(leak.layer))
    assert abs(leak.x_mm - hole["x"]) <= 2 * R
    assert hole["y"][0] - R <= leak.y_mm <= hole["y"][1] + R
    # The same wall without the opening is sealed.
    sealed = run(box_surface(), inside=box_inside())
    assert sealed.empty.watertight is True and sealed.empty.leaks == []
    assert sealed.empty.enclosed_regions == 1 and sealed.empty.enclosed_voids == 0


def test_leak_on_the_other_wall_is_reported_there():
    pts = box_surface()
    cut = np.isclose(pts[:, 1], 10) & (pts[:, 0] > 7) & (pts[:, 0] < 8.5) & (pts[:, 2] > 1) & (pts[:, 2] < 1.8)
    res = run(pts[~cut], inside=box_inside())
    assert res.empty.watertight is False
    leak = res.empty.leaks[0]
    assert 7 - R <= leak.x_mm <= 8.5 + R and abs(leak.y_mm - 10) <= 2 * R
    assert res.grid.slab(leak.layer)[1] > 1 and res.grid.slab(leak.layer)[0] < 1.8


def test_bare_cloud_with_a_thin_open_wall_is_undetermined():
    pts, _ = box_with_wall_hole()
    res = run(pts)
    assert res.empty.enclosed_regions == 0
    assert not res.thick_walls and res.empty.watertight is None and res.empty.leaks == []


def test_bare_cloud_with_thick_walls_and_an_opening_leaks():
    shell = solid_box((0, 0, 0), (8, 8, 6), step=0.2)
    cavity = np.all((shell > [1.5, 1.5, 1.5]) & (shell < [6.5, 6.5, 4.5]), axis=1)
    opening = (shell[:, 0] < 1.6) & (np.abs(shell[:, 1] - 4) < 1) & (np.abs(shell[:, 2] - 3) < 0.8)
    sealed = run(shell[~cavity], r=0.5, dz=0.5, o=0.25)
    assert sealed.empty.watertight is True and sealed.empty.enclosed_regions == 1
    open_ = run(shell[~cavity & ~opening], r=0.5, dz=0.5, o=0.25)
    assert open_.thick_walls and open_.empty.enclosed_regions == 0
    assert open_.empty.watertight is False and open_.empty.leaks


def test_thin_plate_with_mesh_containment_is_watertight_without_inside_air():
    pts = plate(1.0)
    bare = run(pts, r=0.5, dz=0.6, o=0.3)
    assert bare.grid.n_layers == 2
    assert bare.empty.enclosed_regions == 0 and bare.empty.watertight is None
    mesh = run(pts, r=0.5, dz=0.6, o=0.3, inside=box_inside((0, 0, 0), (10, 10, 1.0)))
    assert mesh.empty.watertight is True and mesh.empty.enclosed_regions == 0 and mesh.empty.leaks == []


def test_sealed_cavity_outside_the_model_is_an_enclosed_void():
    # A mesh whose containment is only the walls (a box with an internal cavity modelled as
    # empty): the enclosed air is not inside the model -> a void that would trap resin.
    pts = box_surface()
    walls_only = lambda z, xs, ys: np.zeros((len(ys), len(xs)), dtype=bool)  # noqa: E731
    res = run(pts, inside=walls_only)
    assert res.empty.enclosed_regions == 1 and res.empty.enclosed_voids == 1
    assert res.empty.watertight is True


def test_empty_graph_splits_outside_and_inside_air():
    res = run(box_surface())
    regions = {a["region"] for _, a in res.empty_graph.nodes(data=True)}
    assert regions == {0, 1}
    inner = [a for _, a in res.empty_graph.nodes(data=True) if not a["outside"]]
    assert inner and all(a["inside_model"] for a in inner)
    assert all(a["region"] == 0 for n, a in res.empty_graph.nodes(data=True) if n[1] == 0)
    assert res.empty.nodes == res.empty_graph.number_of_nodes()
    assert res.empty.edges == res.empty_graph.number_of_edges() > 0
    # Every node of the inner region has the interior's centre as its centroid.
    assert all(a["centroid_mm"] == pytest.approx([5, 5], abs=R) for a in inner)


# -- the slice view --------------------------------------------------------------------------

def test_layer_view_matches_the_graphs():
    pts, hole = box_with_wall_hole()
    res = run(pts, inside=box_inside())
    grid = res.grid
    leak = res.empty.leaks[0]
    v = res.layer_view(leak.layer)
    assert v.filled_labels.shape == (grid.ny, grid.nx) and v.filled_labels.dtype == np.int32
    for a in layer_components(res.filled_graph, leak.layer):
        assert int((v.filled_labels == a["component"] + 1).sum()) == a["cells"]
    assert v.leak_mask.any()
    rows, cols = np.nonzero(v.leak_mask)
    assert np.all(grid.x0 + (cols + 0.5) * grid.xy_mm <= hole["x"] + 2 * R)
    assert v.inside_model is not None and not (v.air_enclosed & v.air_outside).any()
    # Hollow box, a middle layer: the enclosed air is exactly the hole of the ring.
    box = run(box_surface())
    w = box.layer_view(10)
    assert (w.air_enclosed == w.hole_mask).all() and w.hole_mask.sum() > 0
    assert ((w.filled_labels > 0) | w.air_enclosed | w.air_outside).all()
    assert (w.solid_labels > 0).sum() == (w.filled_labels > 0).sum() + w.hole_mask.sum()
    assert not w.leak_mask.any() and w.inside_model is None


# -- streaming --------------------------------------------------------------------------------

def test_memory_stays_per_layer_not_per_stack():
    # 600 layers of a 150 x 150 mm tube at 0.5 mm: a dense bool voxel grid would be 54 MB.
    t = np.linspace(0, 2 * np.pi, 3000, endpoint=False)
    z = np.arange(0, 60, 0.05)
    T, Z = np.meshgrid(t, z)
    pts = np.column_stack([75 + 74 * np.cos(T.ravel()), 75 + 74 * np.sin(T.ravel()), Z.ravel()])
    src = PointCloudSource(pts)
    grid = LayerGrid.covering(src.bounds_mm, 0.5, 0.1, 0.05)
    dense_bytes = grid.nx * grid.ny * grid.n_layers
    tracemalloc.start()
    res = run_topology(src, grid)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert res.filled.bodies == 1 and res.filled.holes == grid.n_layers
    assert peak < dense_bytes / 5, (peak, dense_bytes)


# -- the streamed air against a dense 3D labelling -------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402
from scipy import ndimage  # noqa: E402


@settings(max_examples=150, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(1, 6), st.integers(2, 9), st.integers(2, 9)),
              elements=st.sampled_from([True, True, False])))
def test_streamed_air_regions_match_a_dense_6_connected_labelling(voxels):
    layers, ny, nx = voxels.shape
    z, y, x = np.nonzero(voxels)
    # One point per filled voxel, at the middle of its cell and layer (no overlap-band points).
    pts = np.column_stack([x + 0.5, y + 0.5, z + 0.5])
    grid = LayerGrid(0.0, 0.0, 0.0, 1.0, 1.0, 0.2, nx, ny, layers)
    res = run_topology(PointCloudSource(pts), grid)
    air = np.pad(~voxels, 1, constant_values=True)  # one cell around, one layer below and above
    labels, n = ndimage.label(air)  # default structure: 6-connectivity
    assert res.empty.regions == n
    assert res.empty.enclosed_regions == n - 1
    assert {a["region"] for _, a in res.empty_graph.nodes(data=True)} == set(range(n))
    # Per layer, each local air region's cells agree with the dense labels' cells.
    sizes = np.bincount(labels[1:-1].ravel(), minlength=n + 1)
    outside = labels[0, 0, 0]
    enclosed_cells = sum(int(sizes[k]) for k in range(1, n + 1) if k != outside)
    streamed = sum(a["cells"] for _, a in res.empty_graph.nodes(data=True) if not a["outside"])
    assert streamed == enclosed_cells


@settings(max_examples=200, deadline=None)
@given(arrays(np.bool_, st.tuples(st.just(2), st.integers(3, 14), st.integers(3, 14)),
              elements=st.sampled_from([True, False, False])), st.integers(-3, 3), st.integers(-3, 3))
def test_air_pairs_read_next_to_filled_cells_equal_a_full_pass(images, dr, dc):
    from gatekeeper.topology.empty_space import AirLayer, label_air, vertical_pairs

    layers = []
    for k, img in enumerate(images):
        img = np.pad(img, 1)
        labels, n = label_air(img)
        layers.append(AirLayer(k, (dr, dc)[0] * k, (dr, dc)[1] * k, labels, n))  # shifted crops
    sparse = vertical_pairs(*layers, method="sparse")
    dense = vertical_pairs(*layers, method="dense")
    assert sorted(map(tuple, sparse.tolist())) == sorted(map(tuple, dense.tolist()))


@settings(max_examples=200, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(2, 14), st.integers(2, 14)), elements=st.sampled_from([True, False])),
       st.integers(0, 2 ** 16))
def test_air_region_stats_from_runs_equal_counting_cells(image, seed):
    from gatekeeper.topology.empty_space import AirLayer, air_stats, label_air

    image = np.pad(image, 1)
    labels, n = label_air(image)
    inside = np.random.default_rng(seed).random(image.shape) < 0.5
    st_ = air_stats(AirLayer(0, 3, -1, labels, n, inside))
    for k in range(2, n + 1):
        rr, cc = np.nonzero(labels == k)
        assert st_.cells[k - 1] == len(rr)
        assert st_.sum_r[k - 1] == pytest.approx((rr + 3).sum())
        assert st_.sum_c[k - 1] == pytest.approx((cc - 1).sum())
        assert st_.inside[k - 1] == int(inside[labels == k].sum())
    assert st_.inside[0] == int(inside[labels == 1].sum())


@pytest.mark.parametrize("homology", ["euler", "ripser"])
def test_empty_layers_and_tiny_inputs(homology):
    # Two dots 5 mm apart: the upper one starts in mid-air; every layer between is empty air.
    pts = np.array([[0, 0, 0.0], [0, 0, 5.0]])
    res = run(pts, homology=homology, persistence=True)
    assert res.filled.nodes == 3 and res.filled.bodies == 2 and res.filled.islands == 1
    assert res.empty.regions == 1 and res.empty.watertight is None
    assert res.layer_view(10).air_outside.all()
    nothing = run(np.zeros((0, 3)), homology=homology)
    assert nothing.filled.nodes == 0 and nothing.empty.regions == 1


# -- the graph as columns ---------------------------------------------------------------------------

@pytest.mark.parametrize("shape", ["washer", "arch", "floating", "torus", "box"])
@pytest.mark.parametrize("persistence", [False, True])
def test_column_summary_equals_the_networkx_reference(shape, persistence):
    """MapperGraph.summary (columns) gives what summarise_graph gives on the same graph as networkx.

    The shapes cover islands (floating block), cycles (arch, torus), holes, the cloud's second
    solid pass (washer, box) and hole sizes.
    """
    from gatekeeper.topology.mapper import summarise_graph

    pts = {"washer": washer, "arch": arch_on_base, "floating": lambda: floating_block()[0], "torus": torus,
           "box": box_surface}[shape]()
    res = run(pts, persistence=persistence)
    for table, summary in ((res.filled_table, res.filled), (res.solid_table, res.solid)):
        graph = table.to_networkx()
        assert graph.number_of_nodes() == table.number_of_nodes() == summary.nodes
        assert graph.number_of_edges() == table.number_of_edges() == summary.edges
        assert summary == summarise_graph(graph, res.grid)
        # the networkx view's node order is layer by layer, components in order
        assert list(graph.nodes) == sorted(graph.nodes)
    assert res.filled.islands == sum(a["island"] for _, a in res.filled_graph.nodes(data=True))
    assert res.filled.islands == (1 if shape == "floating" else 0)


@pytest.mark.parametrize("seed", range(4))
def test_component_lookup_by_table_equals_binary_search(seed):
    """CellLabels.at answers many queries from a lookup table, few by binary search: the same labels."""
    from gatekeeper.topology.mapper import CellLabels

    rng = np.random.default_rng(seed)
    h, w, nx_cells = 40, 30, 100
    cells = np.sort(rng.choice(np.arange(w + 1, (h - 1) * w), 300, replace=False))
    comp = CellLabels(cells, rng.integers(0, 7, len(cells)), 7, row0=5, col0=-1, width=w)
    rows, cols = rng.integers(0, 50, 2000), rng.integers(-2, 40, 2000)
    queries = rows * nx_cells + np.clip(cols, 0, nx_cells - 1)
    many = comp.at(queries, nx_cells)  # 2000 queries: the table
    few = np.concatenate([comp.at(queries[i:i + 5], nx_cells) for i in range(0, len(queries), 5)])  # searches
    assert comp._table is not None
    np.testing.assert_array_equal(many, few)
    assert (many >= 0).sum() > 50  # the queries do hit cells
