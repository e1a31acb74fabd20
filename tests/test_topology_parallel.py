"""The layer stream split over forked processes gives the answer of one process, wherever it is cut."""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gatekeeper.topology.parallel as parallel
from gatekeeper.topology.parallel import plan_parts, run_forked, usable_workers
from gatekeeper.topology.pipeline import LayerGrid, run_topology
from gatekeeper.topology.source import PointCloudSource
from test_topology_shapes import box_surface, box_with_wall_hole, torus

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork (POSIX)")


# -- planning and forking ---------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0, 100), min_size=1, max_size=300), st.integers(1, 6), st.integers(1, 20),
       st.integers(0, 2))
def test_plans_cover_every_layer_once_in_parts_of_at_least_min_layers(weights, n_parts, min_layers, seed):
    plan = plan_parts(np.array(weights), n_parts, min_layers, seed)
    assert plan[0][0] == 0 and plan[-1][1] == len(weights)
    assert all(a < b for a, b in plan)
    assert all(plan[k][1] == plan[k + 1][0] for k in range(len(plan) - 1))
    assert len(plan) <= n_parts
    if len(plan) > 1:
        assert all(b - a >= min_layers for a, b in plan)


def test_plans_balance_the_weights_with_a_lighter_first_part():
    weights = np.r_[np.full(100, 1.0), np.full(100, 3.0)]  # the top half costs three times as much
    (a, b), (c, d) = plan_parts(weights, 2)
    first = parallel._PARENT_SHARE / 2 * weights.sum()  # this process's part: it also forks and merges
    assert parallel._PARENT_SHARE < 1
    assert abs(weights[a:b].sum() - first) <= weights.max()  # to within one layer
    assert b == 129  # 100 + 29 layers of weight 3 come nearest 0.47 of 400 (187 of 188)
    thirds = plan_parts(np.ones(300), 3)
    assert [b - a for a, b in thirds] == [94, 103, 103]  # the others share the rest equally


def test_forked_results_come_back_in_task_order_with_their_progress():
    parent = os.getpid()
    seen = []

    def work(k, tick):
        for _ in range(k + 1):
            tick()
        return (k, os.getpid() != parent)

    assert run_forked(work, 3, progress=seen.append) == [(0, False), (1, True), (2, True)]
    assert seen and seen[-1] == 6 and seen == sorted(seen)  # 1 + 2 + 3 ticks, never going back


def test_a_childs_exception_is_raised_in_the_parent():
    def work(k, tick):
        if k == 1:
            raise ValueError("bad layer 7")
        return k

    with pytest.raises(ValueError, match="bad layer 7"):
        run_forked(work, 2)


def test_a_child_that_dies_has_its_part_done_by_the_parent():
    parent = os.getpid()

    def work(k, tick):
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)  # as the out-of-memory killer would
        return k * 10

    assert run_forked(work, 3) == [0, 10, 20]


def test_forking_is_refused_while_other_threads_run():
    assert usable_workers(3) == 3
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert usable_workers(3) == 1 and usable_workers(None) == 1
    finally:
        stop.set()
        other.join()
    with pytest.raises(ValueError):
        usable_workers(0)


# -- the same answer, wherever the stack is cut ---------------------------------------------------

def _same(a, b):
    """Every part of two TopologyResults that the reports read."""
    assert a.filled == b.filled and a.solid == b.solid and a.empty == b.empty
    assert a.thick_walls == b.thick_walls and a.points_read == b.points_read
    for ta, tb in ((a.filled_table, b.filled_table), (a.solid_table, b.solid_table)):
        for la, lb in zip(ta.layers, tb.layers):
            np.testing.assert_array_equal(la.bbox_mm, lb.bbox_mm)
            np.testing.assert_array_equal(la.centroid_mm, lb.centroid_mm)
        for ea, eb in zip(ta.edges, tb.edges):
            np.testing.assert_array_equal(ea, eb)
    np.testing.assert_array_equal(a._air.region, b._air.region)
    np.testing.assert_array_equal(a._air.base, b._air.base)
    assert a._air.leaks == b._air.leaks


def _cut_at(monkeypatch, cuts):
    """Make the next split runs cut the layers at `cuts` (and nowhere else)."""
    monkeypatch.setattr(parallel, "plan_parts",
                        lambda weights, n, min_layers=8, seed=0: [(a, b) for a, b in zip([0] + cuts, cuts + [len(weights)])])


def _thick_block_on_a_stalk():
    """A one-cell stalk with a 3 x 3 cell block over layers 4..6 only: the lone thick layer is 5."""
    stalk = np.array([[0.6, 0.6, z] for z in np.arange(0, 4.0, 0.1)])
    block = np.array([[x, y, z] for x in np.arange(0.05, 1.2, 0.1) for y in np.arange(0.05, 1.2, 0.1)
                      for z in np.arange(0.85, 1.4, 0.1)])
    return np.concatenate([stalk, block])


@pytest.mark.parametrize("points", [box_surface(), box_with_wall_hole()[0], torus(), _thick_block_on_a_stalk()],
                         ids=["closed-box", "leaky-box", "torus", "thick-block"])
def test_a_point_cloud_split_anywhere_gives_the_same_result(points, monkeypatch):
    src = PointCloudSource(points)
    grid = LayerGrid.covering(src.bounds_mm, 0.4, 0.2, 0.1)
    whole = run_topology(src, grid)
    for cut in range(1, grid.n_layers, max(1, grid.n_layers // 9)):
        _cut_at(monkeypatch, [cut])
        _same(whole, run_topology(src, grid, workers=2))
    _cut_at(monkeypatch, [grid.n_layers // 3, 2 * grid.n_layers // 3])
    _same(whole, run_topology(src, grid, workers=3))


def test_the_thick_wall_seen_only_by_a_parts_seed_layers_still_counts(monkeypatch):
    src = PointCloudSource(_thick_block_on_a_stalk())
    grid = LayerGrid.covering(src.bounds_mm, 0.4, 0.2, 0.1)
    whole = run_topology(src, grid)
    assert whole.thick_walls and whole.empty.watertight is True  # thick, and no air to leak
    for cut in (5, 6, 7):  # the window 4-5-6 lies across the cut, or in the seeds of the upper part
        _cut_at(monkeypatch, [cut])
        split = run_topology(src, grid, workers=2)
        assert split.thick_walls and split.empty.watertight is True


def _meshes():
    import manifold3d as m3d
    import trimesh

    def mesh(man):
        out = man.to_mesh()
        return np.asarray(out.vert_properties[:, :3], dtype=np.float64), np.asarray(out.tri_verts, dtype=np.int64)

    hollow = m3d.Manifold.cube([12, 10, 6], center=True) - m3d.Manifold.cube([8, 6, 3], center=True)
    # A box with a 2 mm window cut out of its +x face: its inside reaches the outside air.
    box = trimesh.creation.box([12, 10, 6])
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=0.5)
    centre = v[f].mean(axis=1)
    window = (centre[:, 0] > 5.99) & (np.hypot(centre[:, 1], centre[:, 2]) < 2.0)
    opened = trimesh.Trimesh(v, f[~window], process=False)
    opened.remove_unreferenced_vertices()  # the window's own vertices would be points of the wall
    ring = trimesh.creation.torus(6.0, 2.0)
    return {"hollow-box": mesh(hollow), "open-box": (np.asarray(opened.vertices), np.asarray(opened.faces)),
            "torus": (np.asarray(ring.vertices), np.asarray(ring.faces))}


@pytest.mark.parametrize("name", ["hollow-box", "open-box", "torus"])
def test_a_mesh_split_anywhere_gives_the_same_result(name, monkeypatch):
    from gatekeeper.models.containment import MeshContainment
    from gatekeeper.models.densify import MeshSource
    from gatekeeper.models.mesh_parts import LazyContainment, LazyMeshSource, MeshParts

    vertices, faces = _meshes()[name]
    vertices = vertices - vertices.min(axis=0)
    r, dz, o = 0.5, 0.3, 0.15
    grid = LayerGrid.covering(np.array([vertices.min(axis=0), vertices.max(axis=0)]), r, dz, o)
    layers = (grid.z0, dz, o)
    whole = run_topology(MeshSource(vertices, faces, r / 2, o / 2, layers=layers), grid,
                         inside=MeshContainment(vertices, faces).inside_mask)
    if name == "open-box":
        assert whole.empty.watertight is False and whole.empty.leaks  # the openings pass ran
    else:
        assert whole.empty.watertight is True
    n = grid.n_layers
    for cuts in ([1], [n // 2], [n - 1], [n // 4, n // 2, 3 * n // 4]):
        _cut_at(monkeypatch, cuts)
        parts = MeshParts(vertices, faces, r / 2, o / 2, layers)
        lazy = LazyMeshSource(parts)
        split = run_topology(lazy, grid, inside=LazyContainment(parts), workers=len(cuts) + 1, parts=parts)
        _same(whole, split)
        assert lazy.built == (name == "open-box")  # the whole mesh's source only for the later pass
        view_a, view_b = whole.layer_view(n // 2), split.layer_view(n // 2)
        for field in ("filled_labels", "solid_labels", "air_enclosed", "inside_model", "leak_mask"):
            np.testing.assert_array_equal(getattr(view_a, field), getattr(view_b, field))


def test_mesh_parts_weigh_each_layer_by_its_vertices():
    from gatekeeper.models.mesh_parts import MeshParts

    vertices, faces = _meshes()["open-box"]  # subdivided: its vertices spread over every layer
    vertices = vertices - vertices.min(axis=0)
    grid = LayerGrid.covering(np.array([vertices.min(axis=0), vertices.max(axis=0)]), 0.5, 0.3, 0.15)
    weights = MeshParts(vertices, faces, 0.25, 0.075, (grid.z0, 0.3, 0.15)).layer_weights(grid)
    z = vertices[:, 2]
    per_layer = np.array([np.count_nonzero((z >= grid.layer_bottom(i)) & (z < grid.layer_bottom(i + 1)))
                          for i in range(grid.n_layers)])
    per_layer[-1] += np.count_nonzero(z >= grid.layer_bottom(grid.n_layers))  # the top vertices: the last layer
    assert per_layer.sum() == len(z) and per_layer.max() > per_layer.min() > 0  # the lids hold more
    np.testing.assert_allclose(weights - per_layer, 0.25 * per_layer.mean())


def test_grid_slabs_are_each_layers_slab_to_the_bit():
    grid = LayerGrid.covering(np.array([[0, 0, 0.37], [3, 3, 7.31]]), 1.0, 0.3, 0.1)
    lo, hi = grid.slabs()
    assert [(a, b) for a, b in zip(lo.tolist(), hi.tolist())] == [grid.slab(i) for i in range(grid.n_layers)]


def test_a_cloud_is_weighed_by_the_points_of_each_slab():
    points = np.array([[0, 0, z] for z in (0.0, 0.05, 0.1, 0.35, 0.9)])
    grid = LayerGrid.covering(PointCloudSource(points).bounds_mm, 1.0, 0.3, 0.1)
    weights = PointCloudSource(points).layer_weights(grid)
    counts = np.array([len(PointCloudSource(points).points_in(*grid.slab(i))) for i in range(grid.n_layers)])
    assert counts.tolist() == [3, 1, 1, 1]  # slabs [-0.05, 0.35), [0.25, 0.65), [0.55, 0.95), [0.85, 1.25)
    np.testing.assert_allclose(weights - counts, 0.25 * counts.mean())


# -- through the analysis and the command line ------------------------------------------------------

@pytest.mark.parametrize("shape", ["leaky-box", "open-box", "cloud"])
def test_an_analysis_in_two_processes_reports_what_one_process_does(shape, monkeypatch):
    from gatekeeper.analysis import analyze_model
    from gatekeeper.models.model import LoadedModel
    from gatekeeper.results import Resolution
    from test_analysis_shapes import box_surface_points, leaky_box

    if shape == "cloud":
        model = LoadedModel(path="c.xyz", format="xyz", vertices=box_surface_points((12, 10, 6), 0.2), faces=None)
    else:
        mesh = leaky_box((12.0, 10.0, 6.0)) if shape == "leaky-box" else None
        v, f = (np.asarray(mesh.vertices), np.asarray(mesh.faces)) if mesh is not None else _meshes()["open-box"]
        model = LoadedModel(path="m.stl", format="stl", vertices=v, faces=f)
    res = Resolution(layer_height_mm=0.2, xy_mm=0.4, overlap_mm=0.1)
    forks = []
    real = parallel.run_forked
    monkeypatch.setattr(parallel, "run_forked", lambda work, n, progress=None: forks.append(n) or real(work, n, progress))
    one = analyze_model(model, res, workers=1)
    assert forks == []
    two = analyze_model(model, res, workers=2)
    assert forks == [2]  # really split (this test process runs no other thread)
    drop = {"timings_s"}
    assert one.report.model_dump(exclude=drop) == two.report.model_dump(exclude=drop)
    assert one.topology.grid.n_layers >= 16  # enough layers for two parts of at least 8
    if shape != "cloud":
        assert one.report.empty.watertight is False and one.report.empty.leaks  # a leak located in both


def test_the_command_line_takes_workers_and_prints_the_same_report(tmp_path):
    import json
    import subprocess
    import sys

    from test_analysis_shapes import leaky_box, write_mesh

    path = write_mesh(leaky_box((12.0, 10.0, 6.0)), tmp_path / "leaky.stl")
    out = []
    for w in ("1", "2"):
        run = subprocess.run([sys.executable, "-m", "gatekeeper", "analyze", str(path), "--json", "--quiet",
                              "--workers", w], capture_output=True, text=True, timeout=120)
        assert run.returncode == 1, run.stderr  # held: it leaks
        report = json.loads(run.stdout)
        report.pop("timings_s")
        out.append(report)
    assert out[0] == out[1]
    bad = subprocess.run([sys.executable, "-m", "gatekeeper", "analyze", str(path), "--workers", "0"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--workers: must be at least 1" in bad.stderr



def test_the_analysis_splits_only_jobs_big_enough_to_pay_for_the_forks(monkeypatch):
    import gatekeeper.analysis as analysis
    from gatekeeper.models.model import LoadedModel

    monkeypatch.setattr(parallel, "usable_workers", lambda requested: 4 if requested is None else requested)  # 4 cores, one thread
    grid = lambda nx, ny, layers: LayerGrid(0, 0, 0, 1.0, 1.0, 0.5, nx, ny, layers)  # noqa: E731
    cloud = LoadedModel(path="c.xyz", format="xyz", vertices=np.zeros((500_000, 3)), faces=None)
    mesh = LoadedModel(path="m.stl", format="stl", vertices=np.zeros((10, 3)), faces=np.zeros((200_000, 3), int))
    small_mesh = LoadedModel(path="s.stl", format="stl", vertices=np.zeros((8, 3)), faces=np.zeros((12, 3), int))
    assert analysis._workers_for(None, cloud, grid(90, 45, 31)) == 1  # the paper's raw dragon: too few cells
    assert analysis._workers_for(None, cloud, grid(375, 175, 501)) == 4  # the same at 0.2 / 0.4 mm
    assert analysis._workers_for(None, mesh, grid(90, 45, 31)) == 4  # many triangles to index
    assert analysis._workers_for(None, small_mesh, grid(50, 50, 40)) == 1
    assert analysis._workers_for(None, small_mesh, grid(2000, 2000, 40)) == 4  # a resin grid
    assert analysis._workers_for(None, mesh, grid(90, 45, 10)) == 1  # too few layers for two parts
    assert analysis._workers_for(3, small_mesh, grid(5, 5, 2)) == 3  # asked for: as asked


def test_a_part_process_dies_with_its_parent(tmp_path):
    """The daemon kills a timed-out worker with SIGKILL: the processes it forked for its parts
    must not live on (PR_SET_PDEATHSIG)."""
    import subprocess
    import sys
    import time

    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    pid_file = tmp_path / "child.pid"
    script = ("import os, sys, time\n"
              "from gatekeeper.topology.parallel import run_forked\n"
              "def work(k, tick):\n"
              "    if k == 1:\n"
              "        open(sys.argv[1], 'w').write(str(os.getpid()))\n"
              "    time.sleep(60)\n"
              "run_forked(work, 2)\n")
    parent = subprocess.Popen([sys.executable, "-c", script, str(pid_file)])
    try:
        deadline = time.monotonic() + 30
        while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
            time.sleep(0.05)
        child = int(pid_file.read_text())
        assert _alive(child)
    finally:
        parent.kill()
        parent.wait()
    deadline = time.monotonic() + 10
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child)


def _alive(pid: int) -> bool:
    """Running (not gone, not a zombie waiting to be reaped)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("job", ["ring", "gap"])
def test_a_gcode_job_in_two_processes_reports_what_one_process_does(job, tmp_path, monkeypatch):
    from gatekeeper.analysis import analyze_file
    from gatekeeper.gcode import synth
    from gatekeeper.results import Resolution

    outline = synth.ring(10, 5) if job == "ring" else synth.box(14, 10)
    gap = None if job == "ring" else (12, 100.0 - 7.0, 100.0)  # an opening in the wall at layer 12
    path = synth.write_gcode(synth.SliceJob(outline, height_mm=6.0, gap=gap), tmp_path / f"{job}.gcode")
    forks = []
    real = parallel.run_forked
    monkeypatch.setattr(parallel, "run_forked", lambda work, n, progress=None: forks.append(n) or real(work, n, progress))
    res = Resolution(layer_height_mm=0.2, xy_mm=0.4, overlap_mm=0.1)
    one, two = (analyze_file(path, resolution=res, workers=w).report for w in (1, 2))
    assert forks == [2] and one.layers >= 16
    drop = {"timings_s"}
    assert one.model_dump(exclude=drop) == two.model_dump(exclude=drop)
    assert one.filled.holes > 0 if job == "ring" else one.empty.watertight is False


def test_plans_count_each_later_parts_seed_layers_in_its_cost():
    weights = np.ones(31)  # the paper's 31 layers, even
    (a, b), (c, d) = plan_parts(weights, 2, min_layers=1, seed=1)
    parent, child = weights[a:b].sum(), weights[c - 1:d].sum()  # the child recomputes layer c - 1
    assert abs(parent - parallel._PARENT_SHARE * (parent + child) / 2) <= 1
    (_, b0), _ = plan_parts(weights, 2, min_layers=1, seed=0)
    assert b >= b0  # the seed moves work to this process's part, never away from it
