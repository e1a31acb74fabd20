"""The shipped example rule files, evaluated on real analyses of the sample models."""

from __future__ import annotations

from pathlib import Path

import pytest

from gatekeeper.results import Resolution
from gatekeeper.rules import evaluate, load_rule_file, load_rule_set, rules_for_model

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "rules" / "examples"


@pytest.fixture(scope="module")
def gcode_outcome(tmp_path_factory):
    from gatekeeper.judge import JudgeOptions, judge_job
    from gatekeeper.samples import write_samples

    folder = tmp_path_factory.mktemp("samples")
    paths = write_samples(folder)
    # the header's layer height (0.5 mm) wins over the user's 0.3
    return judge_job(None, paths["good.gcode"], JudgeOptions(cli={"layer_height_mm": 0.3, "overlap_mm": 0.15}))


def test_good_bracket_gcode_passes_its_rules(gcode_outcome):
    verdict = evaluate(gcode_outcome.report, load_rule_file(EXAMPLES / "good.toml"))
    assert verdict.decision == "release", verdict.reasons
    by_name = {r.name: r for r in verdict.rules}
    assert by_name["one bore in every layer"].measured == 1
    assert by_name["one piece"].measured == 1
    assert by_name["the mesh is a closed manifold"].passed  # G-code: not applicable, policy pass


def test_the_bracket_is_not_a_washer_with_two_bores(gcode_outcome, tmp_path):
    rules = tmp_path / "two.toml"
    rules.write_text('[[rule]]\nname = "two bores"\ncheck = "holes_per_component"\nexactly = 2\n')
    verdict = evaluate(gcode_outcome.report, load_rule_file(rules))
    assert verdict.decision == "hold" and verdict.rules[0].measured == 1


def test_example_globs_pick_their_samples():
    configured = sorted(EXAMPLES.glob("*.toml"))
    names = {path.stem: {r.name for r in rules_for_model(Path(f"/q/{path.stem}.stl"), [path]).rules}
             for path in configured if path.stem in ("good", "leaky", "island")}
    assert names["good"] and names["leaky"] and names["island"]
    # the island rules do not apply to the good bracket
    assert not rules_for_model(Path("/q/good.stl"), [EXAMPLES / "island.toml"]).rules


def test_all_examples_merge_without_error():
    merged = load_rule_set(sorted(EXAMPLES.glob("*.toml")) + [ROOT / "rules" / "default.toml"])
    assert merged.rules and len(merged.files) == len(list(EXAMPLES.glob("*.toml"))) + 1


def _mesh_report(mesh, name, **kwargs):
    import numpy as np

    from gatekeeper.analysis import analyze_model
    from gatekeeper.models.model import LoadedModel

    model = LoadedModel(path=name, format="stl-binary", vertices=np.asarray(mesh.vertices, dtype=np.float64),
                        faces=np.asarray(mesh.faces, dtype=np.int64))
    return analyze_model(model, Resolution(layer_height_mm=0.3, xy_mm=0.4, overlap_mm=0.15), **kwargs).report


@pytest.mark.parametrize("sample,decision,failing", [
    ("good", "release", set()),
    ("leaky", "hold", {"sealed"}),
    ("island", "hold", {"one body", "nothing starts in mid-air"}),
])
def test_sample_meshes_against_their_rules(sample, decision, failing):
    from gatekeeper import samples

    mesh = {"good": samples.good_bracket, "leaky": samples.leaky_box, "island": samples.island_block}[sample]()
    report = _mesh_report(mesh, f"{sample}.stl")
    configured = [EXAMPLES / f"{name}.toml" for name in ("good", "leaky", "island")]  # globs pick one each
    rule_set = rules_for_model(Path(f"/queue/{sample}.stl"), configured)
    assert rule_set.files == [str(EXAMPLES / f"{sample}.toml")]
    verdict = evaluate(report, rule_set)
    assert verdict.decision == decision, verdict.reasons
    assert {r.name for r in verdict.rules if not r.passed} == failing


def test_washer_rules_tell_a_washer_from_a_disc():
    import trimesh

    rules = load_rule_file(EXAMPLES / "washer.toml")
    washer = _mesh_report(trimesh.creation.annulus(r_min=4, r_max=10, height=3, sections=64), "washer.stl")
    assert evaluate(washer, rules).decision == "release"
    disc = _mesh_report(trimesh.creation.cylinder(radius=10, height=3, sections=64), "washer-blank.stl")
    verdict = evaluate(disc, rules)
    assert verdict.decision == "hold"
    assert [r.name for r in verdict.rules if not r.passed] == ["one bore per layer"]


def test_hub_with_a_blind_bore_and_its_size():
    import manifold3d
    import numpy as np
    import trimesh

    # a 45 mm hub with a 5 mm bore from the bed to 40 mm, closed above
    body = manifold3d.Manifold.cylinder(45.0, 10.0, 10.0, 48) - manifold3d.Manifold.cylinder(41.0, 2.5, 2.5, 32).translate(
        [0, 0, -1.0])
    m = body.to_mesh()
    mesh = trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts), process=True)
    report = _mesh_report(mesh, "hub.stl", persistence=True)
    verdict = evaluate(report, load_rule_file(EXAMPLES / "hub.toml"))
    assert verdict.decision == "release", verdict.reasons
    sizes = {r.name: r for r in verdict.rules}
    bore = sizes["the bore stays open in print"]
    assert bore.passed and 12 < bore.measured < 25  # a 5 mm bore: 19.6 mm^2, rasterised at 0.4 mm
    # the same hub without persistence: the size rule is undetermined, a warning
    plain = evaluate(_mesh_report(mesh, "hub.stl"), load_rule_file(EXAMPLES / "hub.toml"))
    assert plain.decision == "release" and any("persistence" in w for w in plain.warnings)


def test_resin_rules_hold_a_sealed_cavity():
    import manifold3d
    import numpy as np

    from gatekeeper.analysis import analyze_model
    from gatekeeper.models.model import LoadedModel

    def report(manifold, name):
        m = manifold.to_mesh()
        model = LoadedModel(path=name, format="stl-binary", vertices=np.asarray(m.vert_properties)[:, :3].astype(float),
                            faces=np.asarray(m.tri_verts, dtype=np.int64))
        vat = Resolution(layer_height_mm=0.3, xy_mm=0.4, overlap_mm=0.15, build_volume_mm=[120.0, 68.0, 150.0])
        return analyze_model(model, vat).report

    rules = load_rule_file(EXAMPLES / "resin.toml")
    solid = manifold3d.Manifold.cube([20, 20, 20])
    hollow = solid - manifold3d.Manifold.cube([10, 10, 10]).translate([5, 5, 5])
    assert evaluate(report(solid, "solid.stl"), rules).decision == "release"
    verdict = evaluate(report(hollow, "hollow.stl"), rules)
    assert verdict.decision == "hold"
    assert [(r.name, r.measured) for r in verdict.rules if not r.passed] == [("no trapped resin", 1)]
    too_big = evaluate(report(manifold3d.Manifold.cube([20, 67, 20]), "wide.stl"), rules)  # 67 + 2 x 2 mm > 68
    assert [r.name for r in too_big.rules if not r.passed] == ["fits the vat"]


@pytest.mark.parametrize("supports", [False, True])
def test_default_rules_judge_the_samples(supports):
    import manifold3d
    import trimesh

    from gatekeeper import samples

    hollow = manifold3d.Manifold.cube([20, 20, 20]) - manifold3d.Manifold.cube([10, 10, 10]).translate([5, 5, 5])
    m = hollow.to_mesh()
    meshes = {"good": samples.good_bracket(), "leaky": samples.leaky_box(), "island": samples.island_block(),
              "hollow": trimesh.Trimesh(m.vert_properties[:, :3], m.tri_verts, process=True)}
    default = load_rule_set([ROOT / "rules" / "default.toml"])
    failed = {}
    for name, mesh in meshes.items():
        verdict = evaluate(_mesh_report(mesh, f"{name}.stl"), default, supports=supports)
        failed[name] = (verdict.decision, sorted(r.name for r in verdict.rules if not r.passed))
    island = ("release" if supports else "hold", ["no islands"])
    assert failed == {"good": ("release", []), "leaky": ("hold", ["watertight"]), "island": island,
                      "hollow": ("release", ["no sealed cavities"])}
