"""The HTML report, read as a file: self-contained, escaped, bounded, and true to the analysis."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from gatekeeper.analysis import analyze_model
from gatekeeper.judge import JudgeOptions, judge_job, judge_outcome
from gatekeeper.models.model import LoadedModel
from gatekeeper.report.html import MAX_POINTS, MAX_SLICES, render_html, report_data, write_html
from gatekeeper.report.layout import graph_columns
from gatekeeper.report.points import tag_points
from gatekeeper.report.slices import (AIR_INTERIOR, HOLE_BIT, LEAK_BIT, cell_classes, choose_layers, reduce_blocks,
                                      run_lengths)
from gatekeeper.results import Resolution

RES = Resolution(layer_height_mm=0.4, xy_mm=0.4, overlap_mm=0.2)


def cloud_outcome(mesh, name="part.stl", count=60000, resolution=RES, seed=3):
    """A real analysis of a dense surface point cloud of `mesh` (a trimesh.Trimesh)."""
    import trimesh

    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    model = LoadedModel(path=name, format="xyz", vertices=np.asarray(points), faces=None)
    return judge_outcome(analyze_model(model, resolution))


def mesh_outcome(mesh, name="part.stl", resolution=RES, **kwargs):
    """A real analysis of a triangle mesh (densified source, mesh containment, manifold3d)."""
    model = LoadedModel(path=name, format="stl-binary", vertices=np.asarray(mesh.vertices, dtype=np.float64),
                        faces=np.asarray(mesh.faces, dtype=np.int64))
    return judge_outcome(analyze_model(model, resolution, **kwargs))


def washer_mesh(outer=10.0, inner=4.0, height=4.0):
    import trimesh

    return trimesh.creation.annulus(r_min=inner, r_max=outer, height=height, sections=64)


def decode_rle(runs, n):
    values, counts = np.asarray(runs[0::2]), np.asarray(runs[1::2])
    assert counts.sum() == n
    return np.repeat(values, counts)


def embedded_data(page: str) -> dict:
    match = re.search(r'<script type="application/json" id="gk-data">(.*?)</script>', page, re.S)
    assert match, "no data block"
    return json.loads(match.group(1))


@pytest.fixture(scope="module")
def washer():
    return mesh_outcome(washer_mesh(), name="washer.stl")


def test_page_is_self_contained(washer, tmp_path):
    path = tmp_path / "washer.html"
    write_html(washer, path)
    page = path.read_text()
    assert page.startswith("<!DOCTYPE html>")
    assert not re.search(r"https?://", page)
    for attr in re.findall(r'\b(?:src|href)\s*=\s*"([^"]*)"', page):
        assert attr.startswith("data:"), attr
    assert "@import" not in page and "url(" not in page
    assert "default-src 'none'" in page  # the browser itself refuses any fetch
    assert "'unsafe-inline'" not in page.split("script-src", 1)[1].split(";", 1)[0]  # only the hashed script runs
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically, nothing left behind


def test_data_matches_the_analysis(washer):
    data = embedded_data(render_html(washer))
    topo = washer.topology
    assert len(data["filled"]["layer"]) == topo.filled_graph.number_of_nodes() == washer.report.filled.nodes
    assert len(data["filled"]["edges"]) == 2 * topo.filled_graph.number_of_edges()
    assert len(data["empty"]["layer"]) == topo.empty_graph.number_of_nodes()
    assert sum(data["solid"]["holes"]) == washer.report.solid.holes
    # a washer: every solid node has exactly one hole (the bore)
    assert set(data["solid"]["holes"]) == {1}
    assert data["grid"]["layers"] == washer.report.layers
    for s in data["slices"]:
        n = s["w"] * s["h"]
        filled = decode_rle(s["filled"], n)
        assert filled.max() >= 1
        layer_nodes = [i for i, layer in enumerate(data["filled"]["layer"]) if layer == s["layer"]]
        assert filled.max() == len(layer_nodes)  # labels 1..k are the layer's k nodes
    assert data["points"] and len(data["points"]["q"]) == 3 * len(data["points"]["layer"]) <= 3 * MAX_POINTS


def test_points_are_tagged_with_their_component(washer):
    grid = washer.topology.grid
    view = washer.topology.layer_view(3)
    points = washer.source.points_in(*grid.slab(3))
    inner = points[(points[:, 2] >= grid.layer_bottom(3)) & (points[:, 2] < grid.layer_bottom(4))]
    layer, filled, solid = tag_points(inner, grid, {3: view})
    assert (layer == 3).all()
    # every point of the layer lies in a filled cell of its own layer's view
    assert (filled >= 0).all() and (solid >= 0).all()
    assert set(filled.tolist()) <= set(range(view.filled_labels.max()))


def test_names_are_escaped(tmp_path):
    import trimesh

    from gatekeeper.rules import evaluate, load_rule_file

    name = "<img src=x onerror=alert(1)><script>alert(2)<&.stl"  # a file name cannot hold "/"
    outcome = cloud_outcome(trimesh.creation.box(extents=(6, 6, 3)), name=name, count=8000)
    rules = tmp_path / "r.toml"
    rules.write_text('[[rule]]\nname = "</script><script>alert(3)</script>"\ncheck = "bodies"\nexactly = 1\n')
    outcome.report = outcome.report.model_copy(update={"verdict": evaluate(outcome.report, load_rule_file(rules))})
    page = render_html(outcome)
    assert "<img" not in page and "<script>alert" not in page
    assert "&lt;img src=x onerror=alert(1)&gt;&lt;script&gt;alert(2)&lt;&amp;.stl" in page
    assert "&lt;/script&gt;&lt;script&gt;alert(3)&lt;/script&gt;" in page
    data_block = page.split('id="gk-data">', 1)[1].split("</script>", 1)[0]
    assert "<" not in data_block and ">" not in data_block
    assert embedded_data(page)["model"] == name  # JSON.parse gives the name back unchanged


def test_no_topology_gives_tables_only(washer):
    from gatekeeper.analysis import AnalysisOutcome

    held = AnalysisOutcome(report=washer.report, topology=None, model=washer.model, source=None)
    page = render_html(held)
    assert "No layer topology" in page and 'id="gk-filled"' not in page
    assert embedded_data(page)["grid"] is None
    assert "Verdict" in page and "Resolution" in page


def test_resolution_sources_and_verdict_table(tmp_path):
    import trimesh

    from gatekeeper.rules import evaluate, load_rule_file

    res = Resolution(layer_height_mm=0.4, xy_mm=0.4, overlap_mm=0.2, build_volume_mm=[200, 200, 200],
                     sources={"layer_height_mm": "cli", "xy_mm": "profile prusa-mk4", "overlap_mm": "default",
                              "build_volume_mm": "printer (M115 area:)"})
    outcome = mesh_outcome(washer_mesh(), resolution=res)
    rules = tmp_path / "w.toml"
    rules.write_text('[[rule]]\nname="two bodies"\ncheck="bodies"\nexactly=2\n'
                     '[[rule]]\nname="bore"\ncheck="holes_per_component"\nexactly=1\n')
    outcome.report = outcome.report.model_copy(update={"verdict": evaluate(outcome.report, load_rule_file(rules))})
    page = render_html(outcome)
    assert "profile prusa-mk4" in page and "printer (M115 area:)" in page and "200 x 200 x 200 mm" in page
    rows = re.findall(r'<tr class="(pass|fail|warn)"><td>([^<]*)<br><small>([^<]*)</small></td>', page)
    assert rows == [("fail", "two bodies", f"{rules}:1"), ("pass", "bore", f"{rules}:5")]
    assert "Held because" in page


def test_slices_and_points_are_bounded():
    import trimesh

    # a 60 x 60 mm plate with 49 pins at 0.25 mm: 241 x 241 cells, 24 layers
    plate = trimesh.creation.box(extents=(60, 60, 2))
    plate.apply_translation((30, 30, 1))
    pins = [trimesh.creation.cylinder(radius=1.5, height=4, sections=12) for _ in range(49)]
    for k, pin in enumerate(pins):
        pin.apply_translation((6 + 8 * (k % 7), 6 + 8 * (k // 7), 4))
    mesh = trimesh.util.concatenate([plate, *pins])
    res = Resolution(layer_height_mm=0.25, xy_mm=0.25, overlap_mm=0.1)
    outcome = cloud_outcome(mesh, count=150000, resolution=res)
    data = report_data(outcome, max_slices=6, max_side=64, max_points=2000)
    assert len(data["slices"]) == 6 <= outcome.report.layers
    for s in data["slices"]:
        assert max(s["w"], s["h"]) <= 64 and s["cell"] >= 0.25 * 4
    assert len(data["points"]["layer"]) == 2000
    default = report_data(outcome)
    assert len(default["slices"]) <= MAX_SLICES


def test_reduce_blocks_keeps_a_one_cell_wall():
    image = np.zeros((9, 9), dtype=np.int32)
    image[:, 4] = 2  # a wall one cell wide, at an odd column
    reduced = reduce_blocks(image, 4)
    assert reduced.shape == (3, 3) and (reduced[:, 1] == 2).all() and reduced[:, [0, 2]].max() == 0


def test_run_lengths_round_trip():
    rng = np.random.default_rng(0)
    image = (rng.random((17, 23)) < 0.2).astype(np.int32) * rng.integers(1, 5, (17, 23))
    runs = run_lengths(image)
    assert (decode_rle(runs, image.size).reshape(image.shape) == image).all()
    assert run_lengths(np.zeros((4, 4), int)) == [0, 16]


def test_cell_classes():
    class View:
        air_enclosed = np.array([[1, 1, 0, 0]], bool)
        air_outside = np.array([[0, 0, 1, 1]], bool)
        inside_model = np.array([[1, 0, 1, 0]], bool)
        hole_mask = np.array([[1, 0, 0, 0]], bool)
        leak_mask = np.array([[0, 0, 1, 0]], bool)

    codes = cell_classes(View())
    assert codes.tolist() == [[AIR_INTERIOR | HOLE_BIT, 2, 3 | LEAK_BIT, 0]]


def test_choose_layers_puts_leaks_first(washer):
    report = washer.report
    from gatekeeper.results import Leak

    leaky = report.model_copy(update={"empty": report.empty.model_copy(update={
        "leaks": [Leak(layer=7, z_mm=2.8, x_mm=0, y_mm=0), Leak(layer=1003, z_mm=0, x_mm=0, y_mm=0)]})})
    chosen = choose_layers(leaky, 2000, 10)
    assert len(chosen) == 10 and 7 in chosen and 1003 in chosen and chosen == sorted(set(chosen))
    assert choose_layers(leaky, 5, 10) == [0, 1, 2, 3, 4]


def test_layout_separates_nodes_with_one_centroid():
    import networkx as nx

    g = nx.Graph()
    for k in range(3):  # three nested rings of one layer: the same centroid
        g.add_node((0, k), layer=0, cells=10, centroid_mm=[5.0, 5.0], holes=1, island=False, bbox_mm=[0, 0, 10, 10])
    g.add_node((1, 0), layer=1, cells=10, centroid_mm=[5.0, 5.0], holes=0, island=False, bbox_mm=[0, 0, 10, 10])
    g.add_edge((0, 0), (1, 0))
    columns = graph_columns(g, kind="filled", span_mm=10.0)
    xs = columns["x"][:3]
    assert min(abs(a - b) for a in xs for b in xs if a is not b) >= 0.5 - 1e-9
    assert abs(sum(xs) / 3 - 5.0) < 1e-9  # still centred on the centroid
    assert columns["edges"] == [0, 3]


def test_gcode_report_shows_the_toolpaths(tmp_path):
    from gatekeeper.samples import write_samples

    paths = write_samples(tmp_path)
    outcome = judge_job(None, paths["good.gcode"], JudgeOptions())
    data = report_data(outcome)
    # the 3D view samples the toolpath source (far more points than the moves' end points)
    assert len(data["points"]["layer"]) == MAX_POINTS > len(outcome.model.vertices)
    z = np.asarray(data["points"]["q"][2::3])
    assert z.min() == 0 and z.max() == 4095  # from the first layer to the last
    assert set(data["solid"]["holes"]) == {1}  # the bore, in every layer of the printed solid


def test_spread_matches_the_plain_sweep():
    from gatekeeper.report.layout import spread

    def sweep(layers, xs, gap):  # the definition, one layer at a time
        out = xs.astype(float).copy()
        for layer in np.unique(layers):
            idx = np.flatnonzero(layers == layer)
            idx = idx[np.argsort(xs[idx], kind="stable")]
            placed = xs[idx].astype(float).copy()
            for k in range(1, len(placed)):
                placed[k] = max(placed[k], placed[k - 1] + gap)
            out[idx] = placed + (xs[idx].mean() - placed.mean())
        return out

    rng = np.random.default_rng(7)
    for _ in range(50):
        n = int(rng.integers(1, 60))
        layers = rng.integers(0, 6, n)
        xs = np.round(rng.normal(50, 20, n), 1)  # ties happen
        gap = float(rng.uniform(0.1, 5))
        assert np.allclose(spread(layers, xs, gap), sweep(layers, xs, gap))


def test_a_huge_empty_graph_is_drawn_merged_per_layer_and_region(monkeypatch, tmp_path):
    """Over MAX_EMPTY_EDGES the page draws each layer's air merged per global region: the same
    layers, regions, cells and layer-to-layer links as the full graph, far fewer nodes."""
    from collections import defaultdict

    import gatekeeper.report.html as html
    from gatekeeper.samples import write_samples

    outcome = judge_job(None, write_samples(tmp_path)["good.gcode"], JudgeOptions())
    full = outcome.topology.empty_graph
    assert report_data(outcome)["empty_merged"] is False  # small: drawn as it is
    monkeypatch.setattr(html, "MAX_EMPTY_EDGES", 10)
    data = report_data(outcome)
    assert data["empty_merged"] is True and "drawn merged per layer and air region" in html.render_html(outcome)
    merged = data["empty"]
    cells = defaultdict(int)
    for (layer, _), a in full.nodes(data=True):
        cells[(layer, a["region"])] += a["cells"]
    assert {(l, r): c for l, r, c in zip(merged["layer"], merged["region"], merged["cells"])} == dict(cells)
    assert len(merged["layer"]) < full.number_of_nodes()
    key = list(zip(merged["layer"], merged["region"]))
    links = {tuple(sorted((key[a], key[b]))) for a, b in zip(merged["edges"][::2], merged["edges"][1::2])}
    expected = {tuple(sorted(((u[0], full.nodes[u]["region"]), (v[0], full.nodes[v]["region"]))))
                for u, v in full.edges}
    assert links == expected and links
