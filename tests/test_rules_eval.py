"""Evaluating rule sets on AnalysisReport objects built in code: every check, both ways."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gatekeeper.results import (AnalysisReport, ComponentInfo, EmptySpace, GraphSummary, HoleInfo, IslandInfo,
                                LayerInfo, Leak, ModelInfo, ReferenceCheck, Resolution, Timings, Verdict)
from gatekeeper.rules import evaluate, load_rule_file, load_rule_set

ROOT = Path(__file__).resolve().parents[1]


def make_report(holes_per_layer=None, *, comps_per_layer=None, dz=0.2, watertight=True, islands=0, bodies=1,
                cycles=0, voids=0, manifold=True, size=(20.0, 20.0, 4.0), volume=(250.0, 210.0, 220.0),
                hole_area=None, leaks=0, solid=True):
    """A report of a stack of layers: layer i has comps_per_layer[i] components with holes_per_layer[i] holes each."""
    n = len(holes_per_layer or comps_per_layer or [0] * 20)
    holes_per_layer = holes_per_layer or [0] * n
    comps_per_layer = comps_per_layer or [1] * n
    layers = []
    for i in range(n):
        comps = []
        for k in range(comps_per_layer[i]):
            sizes = None
            if hole_area is not None:
                sizes = [HoleInfo(area_mm2=hole_area, cells=4, centroid_mm=[5.0, 5.0]) for _ in range(holes_per_layer[i])]
            comps.append(ComponentInfo(id=k, cells=100 - k, bbox_mm=[0, 0, 10, 10], holes=holes_per_layer[i],
                                       hole_sizes=sizes))
        layers.append(LayerInfo(index=i, z_mm=i * dz, components=comps))
    nodes = sum(comps_per_layer)
    graph = GraphSummary(nodes=nodes, edges=nodes - bodies + cycles, bodies=bodies, cycles=cycles,
                         holes=sum(h * c for h, c in zip(holes_per_layer, comps_per_layer)), islands=islands,
                         island_nodes=[IslandInfo(layer=3, component=1, z_mm=0.6, x_mm=2.0, y_mm=3.0)] * islands,
                         max_components_per_layer=max(comps_per_layer), layers=layers)
    return AnalysisReport(
        gatekeeper_version="test",
        model=ModelInfo(path="part.stl", format="stl-binary", points=1000,
                        bounds_mm=[[0, 0, 0], list(size)]),
        resolution=Resolution(layer_height_mm=dz, xy_mm=0.4, overlap_mm=dz / 2,
                              build_volume_mm=list(volume) if volume else None),
        layers=n, filled=graph, solid=graph if solid else None,
        empty=EmptySpace(regions=2, enclosed_regions=1 + voids, enclosed_voids=voids, watertight=watertight,
                         leaks=[Leak(layer=2, z_mm=0.4, x_mm=1.0, y_mm=2.0)] * leaks, inside_method="mesh"),
        reference=ReferenceCheck(manifold=manifold, status="NoError" if manifold else "NotManifold",
                                 applicable=manifold is not None),
        verdict=Verdict(decision="release"), timings_s=Timings())


def rules(tmp_path, text, name="r.toml"):
    path = tmp_path / name
    path.write_text(text)
    return load_rule_file(path)


def one(verdict):
    assert len(verdict.rules) == 1
    return verdict.rules[0]


def test_default_rules_release_a_sealed_part_and_hold_a_leak():
    default = load_rule_set([ROOT / "rules" / "default.toml"])
    assert evaluate(make_report(), default).decision == "release"
    held = evaluate(make_report(watertight=False, leaks=5), default)
    assert held.decision == "hold"
    assert "layer 2 (z 0.4 mm)" in held.reasons[0] and "the wall is open at 5 places" in held.reasons[0]
    assert held.rule_files == [str(ROOT / "rules" / "default.toml")]


def test_default_islands_hold_but_only_warn_with_supports():
    default = load_rule_set([ROOT / "rules" / "default.toml"])
    report = make_report(islands=2)
    assert evaluate(report, default).decision == "hold"
    with_supports = evaluate(report, default, supports=True)
    assert with_supports.decision == "release"
    assert any("island" in w for w in with_supports.warnings)
    islands = [r for r in with_supports.rules if r.name == "no islands"][0]
    assert (islands.measured, islands.passed, islands.severity) == (2, False, "warn")


def test_undetermined_watertightness_is_a_warning_by_default():
    default = load_rule_set([ROOT / "rules" / "default.toml"])
    verdict = evaluate(make_report(watertight=None), default)
    assert verdict.decision == "release"
    assert verdict.warnings and "could not be decided" in verdict.warnings[0]


def test_undetermined_policy_hold(tmp_path):
    rs = rules(tmp_path, '[[rule]]\nname="sealed"\ncheck="watertight"\nundetermined="hold"\n')
    assert evaluate(make_report(watertight=None), rs).decision == "hold"


def test_holes_per_component_in_a_z_range(tmp_path):
    # a hub: 10 layers of 0.2 mm; the bore (1 hole) runs in layers 2-7 only
    holes = [0, 0, 1, 1, 1, 1, 1, 1, 0, 0]
    report = make_report(holes)
    rs = rules(tmp_path, '[[rule]]\nname="bore"\ncheck="holes_per_component"\nexactly=1\nz_mm=[0.4, 1.6]\n')
    result = one(evaluate(report, rs))
    assert result.passed and result.measured == 1 and result.expected == "exactly 1"
    # widen the range by one layer at the top: layer 8 (centre 1.7 mm) has no hole
    rs = rules(tmp_path, '[[rule]]\nname="bore"\ncheck="holes_per_component"\nexactly=1\nz_mm=[0.4, 1.8]\n')
    verdict = evaluate(report, rs)
    assert verdict.decision == "hold"
    assert one(verdict).measured == "0-1"
    assert "layer 8 (z 1.60 mm)" in one(verdict).sentence and "1 of 7" in one(verdict).sentence


def test_holes_range_in_layers_and_at_least(tmp_path):
    report = make_report([0, 2, 3, 1, 0])
    ok = rules(tmp_path, '[[rule]]\nname="h"\ncheck="holes_per_component"\nat_least=1\nat_most=3\nlayers=[1,3]\n')
    assert one(evaluate(report, ok)).passed
    bad = rules(tmp_path, '[[rule]]\nname="h"\ncheck="holes_per_component"\nat_least=2\nlayers=[1,3]\n')
    result = one(evaluate(report, bad))
    assert not result.passed and "layer 3" in result.sentence


def test_holes_range_above_the_model_fails(tmp_path):
    rs = rules(tmp_path, '[[rule]]\nname="h"\ncheck="holes_per_component"\nexactly=1\nz_mm=[50, 60]\n')
    result = one(evaluate(make_report([1] * 10), rs))
    assert not result.passed and "no component" in result.sentence


def test_largest_component_selector(tmp_path):
    # two components per layer with 1 hole each; the rule on "largest" counts one per layer
    report = make_report([1] * 5, comps_per_layer=[2] * 5)
    rs = rules(tmp_path, '[[rule]]\nname="h"\ncheck="holes_per_component"\nexactly=1\ncomponent="largest"\n')
    assert one(evaluate(report, rs)).passed


def test_components_per_layer(tmp_path):
    report = make_report(comps_per_layer=[1, 1, 2, 2, 1])
    rs = rules(tmp_path, '[[rule]]\nname="c"\ncheck="components_per_layer"\nat_most=1\n')
    result = one(evaluate(report, rs))
    assert not result.passed and result.measured == "1-2" and "2 of 5" in result.sentence
    rs = rules(tmp_path, '[[rule]]\nname="c"\ncheck="components_per_layer"\nexactly=2\nz_mm=[0.4,0.8]\n')
    assert one(evaluate(report, rs)).passed


@pytest.mark.parametrize("check,key,value,good,bad", [
    ("bodies", "exactly", 1, dict(bodies=1), dict(bodies=2)),
    ("bodies", "at_most", 2, dict(bodies=2), dict(bodies=3)),
    ("cycles", "exactly", 1, dict(cycles=1), dict(cycles=0)),
    ("cycles", "at_most", 0, dict(cycles=0), dict(cycles=2)),
    ("enclosed_voids", "at_most", 0, dict(voids=0), dict(voids=1)),
    ("islands", "at_most", 1, dict(islands=1), dict(islands=2)),
])
def test_graph_counts(tmp_path, check, key, value, good, bad):
    rs = rules(tmp_path, f'[[rule]]\nname="x"\ncheck="{check}"\n{key}={value}\n')
    assert one(evaluate(make_report(**good), rs)).passed
    failed = one(evaluate(make_report(**bad), rs))
    assert not failed.passed and failed.measured == list(bad.values())[0]


def test_manifold_and_not_applicable(tmp_path):
    rs = rules(tmp_path, '[[rule]]\nname="m"\ncheck="manifold"\n')
    assert one(evaluate(make_report(manifold=True), rs)).passed
    failed = evaluate(make_report(manifold=False), rs)
    assert failed.decision == "hold" and "NotManifold" in failed.reasons[0]
    point_cloud = one(evaluate(make_report(manifold=None), rs))
    assert not point_cloud.passed and point_cloud.severity == "warn"
    rs = rules(tmp_path, '[[rule]]\nname="m"\ncheck="manifold"\nundetermined="pass"\n')
    assert one(evaluate(make_report(manifold=None), rs)).passed


def test_build_volume(tmp_path):
    rs = rules(tmp_path, '[[rule]]\nname="fits"\ncheck="build_volume"\n')
    assert one(evaluate(make_report(size=(250, 200, 10)), rs)).passed
    too_tall = one(evaluate(make_report(size=(20, 20, 230)), rs))
    assert not too_tall.passed and "along z" in too_tall.sentence and too_tall.measured == "20.0 x 20.0 x 230.0 mm"
    margin = rules(tmp_path, '[[rule]]\nname="fits"\ncheck="build_volume"\nmargin_mm=5\n')
    assert not one(evaluate(make_report(size=(245, 200, 10)), margin)).passed
    unknown = one(evaluate(make_report(volume=None), rs))
    assert not unknown.passed and unknown.severity == "warn"


def test_min_hole_size(tmp_path):
    rs = rules(tmp_path, '[[rule]]\nname="holes open"\ncheck="min_hole_size"\nmin_diameter_mm=1.0\n')
    big = one(evaluate(make_report([1] * 5, hole_area=1.0), rs))
    assert big.passed and big.measured == 1.0
    small = one(evaluate(make_report([1] * 5, hole_area=0.5), rs))
    assert not small.passed and "5 of 5" in small.sentence
    assert math.isclose(float(small.expected.split()[4]), math.pi / 4, rel_tol=1e-2)
    no_persistence = one(evaluate(make_report([1] * 5), rs))
    assert not no_persistence.passed and "persistence" in no_persistence.sentence


def test_shell_view_reads_the_filled_graph(tmp_path):
    report = make_report()
    report = report.model_copy(update={"filled": report.filled.model_copy(update={"bodies": 3})})
    shell = rules(tmp_path, '[[rule]]\nname="b"\ncheck="bodies"\nexactly=1\nview="shell"\n')
    solid = rules(tmp_path, '[[rule]]\nname="b"\ncheck="bodies"\nexactly=1\n')
    assert not one(evaluate(report, shell)).passed
    assert one(evaluate(report, solid)).passed


def test_missing_per_layer_data_is_undetermined_not_passed(tmp_path):
    report = make_report([1] * 5)
    report = report.model_copy(update={"solid": report.solid.model_copy(update={"layers": []})})
    rs = rules(tmp_path, '[[rule]]\nname="h"\ncheck="holes_per_component"\nexactly=1\n')
    result = one(evaluate(report, rs))
    assert not result.passed and result.severity == "warn"


def test_islands_on_support_material_use_the_supports_severity():
    default = load_rule_set([ROOT / "rules" / "default.toml"])
    report = make_report(islands=2)
    graph = report.solid.model_copy(update={"island_nodes": [
        IslandInfo(layer=3, component=1, z_mm=0.6, x_mm=2.0, y_mm=3.0, supported=True)] * 2})
    supported = report.model_copy(update={"solid": graph, "filled": graph})
    verdict = evaluate(supported, default)
    assert verdict.decision == "release" and "support material" in verdict.warnings[0]
    one_bare = graph.model_copy(update={"island_nodes": graph.island_nodes[:1] + [
        IslandInfo(layer=5, component=0, z_mm=1.0, x_mm=2.0, y_mm=3.0, supported=False)]})
    assert evaluate(report.model_copy(update={"solid": one_bare}), default).decision == "hold"
