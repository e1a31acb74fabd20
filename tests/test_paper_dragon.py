"""The paper's experiment on the Stanford dragon, reproduced: y up, 100 mm high, dz 3.3 mm, r 1.0 mm.

Overlap: 0.5 mm, our default min(0.5, dz/2) and inside the 0.25-2 mm the paper used.

What the paper reports, and what we measure (the figures asserted below):
- one body; rings with one hole each through the body (the coiled body's cross-sections);
  bifurcations: cycles of the Mapper graph where the body splits and rejoins.
- the raw vertices (--points-only) are not a sealed print: judged against the mesh's own
  inside, their inside air reaches the outside air at the flat base (layers 0-1), whose large
  triangles carry too few vertices to close 1 mm cells. The bare point-cloud criterion alone
  (TOPOLOGY.md: watertight when some air is enclosed) still says watertight, because 15 small
  single-layer pockets are sealed — a difference from the paper, written down in docs/paper.md.
- densified ("error-corrected"): the print is watertight and the empty space splits into the
  outside air and the inside air (one main inside region through layers 1-28, plus small
  pockets where the coarse 3.3 mm layers cut the inside into pieces), none of it a void.
The raw-vertex figures (104 nodes, 107 edges, 1 body, 4 cycles, 169 holes, 16 air regions of
which 15 enclosed) were also produced, independently, by the KeplerMapper + DBSCAN + ripser
baseline of benchmarks/bench_analysis.py on this machine.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from gatekeeper.analysis import analyze_model
from gatekeeper.judge import JudgeOptions, decide
from gatekeeper.models.containment import MeshContainment
from gatekeeper.models.load import load_model
from gatekeeper.profile import resolve_resolution
from gatekeeper.topology.pipeline import LayerGrid, run_topology
from gatekeeper.topology.source import PointCloudSource

pytestmark = pytest.mark.dragon
PAPER = dict(layer_height_mm=3.3, xy_mm=1.0, overlap_mm=0.5)


@pytest.fixture(scope="module")
def dragon(dragon_path):
    return load_model(dragon_path, up="y", scale_to_height_mm=100.0)


@pytest.fixture(scope="module")
def resolution():
    res = resolve_resolution(cli=PAPER)
    return res.model_copy(update={"build_volume_mm": None})  # 141.8 x 63.4 x 100 mm; fit is not the point here


@pytest.fixture(scope="module")
def raw(dragon_path, resolution):
    """The vertices as the file has them (not welded), as `gatekeeper analyze --points-only` reads them."""
    cloud = load_model(dragon_path, up="y", scale_to_height_mm=100.0, points_only=True)
    return analyze_model(cloud, resolution, points_only=True)


@pytest.fixture(scope="module")
def densified(dragon, resolution):
    return analyze_model(dragon, resolution)


def _holes_per_layer(graph) -> dict[int, list[int]]:
    layers: dict[int, list[int]] = {}
    for (layer, _k), data in sorted(graph.nodes(data=True)):
        layers.setdefault(layer, []).append(int(data["holes"]))
    return layers


def test_placement_and_layers(raw):
    rep = raw.report
    size = [hi - lo for lo, hi in zip(*rep.model.bounds_mm)]
    assert size[2] == pytest.approx(100.0)
    assert size[0] == pytest.approx(141.8, abs=0.1) and size[1] == pytest.approx(63.4, abs=0.1)  # y-up scan
    assert rep.layers == 31 and rep.model.points == 437_645 and rep.model.faces is None


def test_raw_vertices_one_body_with_rings_and_bifurcations(raw):
    f = raw.report.filled
    assert (f.bodies, f.nodes, f.edges, f.cycles, f.holes) == (1, 104, 107, 4, 169)
    holes = Counter(d["holes"] for _, d in raw.topology.filled_graph.nodes(data=True))
    assert holes[1] == 43  # rings: components with exactly one hole
    per_layer = _holes_per_layer(raw.topology.filled_graph)
    for layer in (7, 8, 10):  # z 23-36 mm: the coiled body, cut into rings, one hole each
        assert per_layer[layer] and all(h == 1 for h in per_layer[layer]), (layer, per_layer[layer])
    # the bifurcations: each independent cycle of the graph spans several layers (split, rejoin)
    import networkx as nx

    spans = sorted(max(l for l, _ in c) - min(l for l, _ in c) for c in nx.cycle_basis(raw.topology.filled_graph))
    assert len(spans) == 4 and all(span >= 2 for span in spans)


def test_raw_vertices_leak_at_the_base_against_the_mesh_inside(dragon, raw):
    # The point-cloud criterion of the paper: some enclosed air -> watertight.
    e = raw.report.empty
    assert (e.regions, e.enclosed_regions, e.watertight, e.inside_method) == (16, 15, True, "point-cloud")
    # Sealed pockets are single layers; the body's inside air is part of the outside region.
    region_layers = Counter(d["region"] for _, d in raw.topology.empty_graph.nodes(data=True) if not d["outside"])
    assert max(region_layers.values()) <= 2
    # Judged against the mesh's own inside, the raw vertices leak where the base's big
    # triangles leave 1 mm cells empty.
    mesh_placed = dragon.vertices - dragon.vertices.min(axis=0)  # welding moves no point: same frame
    assert (raw.model.vertices.max(axis=0) == pytest.approx(mesh_placed.max(axis=0)))
    inside = MeshContainment(mesh_placed, dragon.faces).inside_mask
    src = PointCloudSource(raw.model.vertices)
    grid = LayerGrid.covering(src.bounds_mm, PAPER["xy_mm"], PAPER["layer_height_mm"], PAPER["overlap_mm"])
    judged = run_topology(src, grid, inside=inside)
    assert judged.empty.watertight is False
    assert {leak.layer for leak in judged.empty.leaks} == {0, 1}


def test_densified_dragon_is_watertight_and_its_air_splits_into_outside_and_inside(densified):
    rep = densified.report
    assert rep.model.densified and rep.model.points > rep.model.vertices  # surface samples added
    assert rep.filled.bodies == 1 and rep.filled.cycles == 4 and rep.filled.nodes == 104
    e = rep.empty
    assert e.inside_method == "mesh" and e.watertight is True and e.leaks == []
    assert e.enclosed_voids == 0  # every enclosed region is inside the model: no trapped cavity
    cells: Counter = Counter()
    layers: dict[int, set] = {}
    for _, d in densified.topology.empty_graph.nodes(data=True):
        cells[d["region"]] += d["cells"]
        layers.setdefault(d["region"], set()).add(d["layer"])
    outside, inside_main = cells.most_common(2)
    assert outside[0] == 0 and inside_main[1] > 30_000  # mm^2-cells of inside air, summed over layers
    assert min(layers[inside_main[0]]) <= 1 and max(layers[inside_main[0]]) >= 28  # through the body
    pockets = [r for r in cells if r not in (0, inside_main[0])]
    assert all(cells[r] < 0.01 * inside_main[1] for r in pockets)
    # the printed solid: the rings fill in; the body stays one, and its splits still rejoin
    assert rep.solid.bodies == 1 and rep.solid.cycles >= 1 and rep.solid.holes <= 2


def test_islands_where_the_dragon_starts_in_mid_air(raw, densified):
    """Four parts of the dragon begin in mid-air (a printer needs support under them)."""
    for rep in (raw.report, densified.report):
        islands = [(i.layer, round(i.x_mm), round(i.y_mm)) for i in rep.filled.island_nodes]
        assert [layer for layer, _, _ in islands] == [14, 17, 18, 22]
        assert decide(rep, [], JudgeOptions(), Path(rep.model.path)).decision == "hold"
