"""The judge's verdict (rules/default.toml, the extent and the checks) on hand-made reports: what holds,
what warns, in which words."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from gatekeeper.analysis import MIN_EXTENT_MM, extent_problems
from gatekeeper.judge import JudgeOptions, decide
from gatekeeper.results import (
    AnalysisReport,
    EmptySpace,
    GraphSummary,
    IslandInfo,
    Leak,
    ModelInfo,
    ReferenceCheck,
    Resolution,
    RuleResult,
    Timings,
)


def default_verdict(report, *, supports=False, checks=()):
    """The verdict of the default policy (rules/default.toml) with nothing configured."""
    return decide(report, list(checks), JudgeOptions(supports=supports), Path(report.model.path))


def _report(*, watertight=True, leaks=(), islands=(), bodies=1, size=(20.0, 20.0, 10.0), build_volume=None,
            layers=10, manifold=True, agrees=True, explanation=None) -> AnalysisReport:
    graph = GraphSummary(nodes=layers * bodies, edges=(layers - 1) * bodies, bodies=bodies, cycles=0, holes=0,
                         islands=len(islands), island_nodes=list(islands), max_components_per_layer=bodies)
    return AnalysisReport(
        schema="gatekeeper.analysis/1",
        gatekeeper_version="test",
        model=ModelInfo(path="part.stl", format="stl-binary", points=1000, vertices=8, faces=12,
                        bounds_mm=[[0, 0, 0], list(size)]),
        resolution=Resolution(layer_height_mm=1.0, xy_mm=1.0, overlap_mm=0.5, build_volume_mm=build_volume),
        layers=layers,
        filled=graph,
        solid=graph,
        empty=EmptySpace(regions=2, enclosed_regions=0, watertight=watertight, leaks=list(leaks),
                         inside_method="mesh"),
        reference=ReferenceCheck(manifold=manifold, status="NoError", agrees=agrees, explanation=explanation),
        timings_s=Timings(),
    )


def test_sealed_part_without_islands_is_released_with_nothing_to_say():
    verdict = default_verdict(_report())
    assert verdict.decision == "release" and verdict.reasons == [] and verdict.warnings == []
    assert [r.name for r in verdict.rules] == ["watertight", "no islands", "no sealed cavities", "same model"]
    assert all(r.passed for r in verdict.rules) and verdict.rule_files[0].endswith("default.toml")


def test_leak_is_held_with_its_layer_height_and_position_in_words():
    leaks = [Leak(layer=5, z_mm=1.0, x_mm=3.0, y_mm=4.0), Leak(layer=3, z_mm=0.6, x_mm=12.4, y_mm=8.0),
             Leak(layer=3, z_mm=0.6, x_mm=12.4, y_mm=9.0)]
    verdict = default_verdict(_report(watertight=False, leaks=leaks))
    assert verdict.decision == "hold"
    (reason,) = verdict.reasons
    assert reason.startswith("watertight: air inside reaches the outside at layer 3 (z 0.6 mm) near x 12.4, y 8.0")
    assert "3 places in layers 3-5" in reason


def test_undetermined_watertightness_is_a_warning_not_a_hold():
    verdict = default_verdict(_report(watertight=None))
    assert verdict.decision == "release"
    assert any("could not be decided" in w for w in verdict.warnings)


def test_islands_hold_unless_printed_with_supports():
    island = IslandInfo(layer=8, component=0, z_mm=8.0, x_mm=10.0, y_mm=10.0)
    held = default_verdict(_report(islands=[island]))
    assert held.decision == "hold"
    assert held.reasons == ["no islands: a part starts in mid-air at layer 8 (z 8.0 mm) near x 10.0, y 10.0 "
                            "with nothing below it to stand on"]
    supported = default_verdict(_report(islands=[island]), supports=True)
    assert supported.decision == "release" and supported.reasons == []
    assert len(supported.warnings) == 1 and "mid-air at layer 8" in supported.warnings[0]


def test_many_islands_are_summarised_after_three():
    islands = [IslandInfo(layer=k, component=0, z_mm=float(k), x_mm=1.0, y_mm=1.0) for k in range(2, 9)]
    (reason,) = default_verdict(_report(islands=islands)).reasons
    clauses = reason.split("; ")
    assert len(clauses) == 4 and clauses[-1] == "4 more parts start in mid-air"


def test_supported_islands_of_a_gcode_job_only_warn():
    islands = [IslandInfo(layer=8, component=0, z_mm=8.0, x_mm=10.0, y_mm=10.0, supported=True)]
    verdict = default_verdict(_report(islands=islands))
    assert verdict.decision == "release"
    assert verdict.warnings == ["no islands: a part starts in mid-air at layer 8 (z 8.0 mm) near x 10.0, y 10.0, "
                                "held up by the job's support material"]


def test_failed_checks_hold_or_warn_after_the_rules():
    leak = Leak(layer=3, z_mm=0.6, x_mm=1.0, y_mm=1.0)
    checks = [RuleResult(name="gcode.complete", severity="hold", measured="no end sequence", expected="complete",
                         passed=False, sentence="the file is truncated"),
              RuleResult(name="gcode.x", severity="warn", measured=1, expected="0", passed=False, sentence="odd"),
              RuleResult(name="gcode.nozzle", severity="hold", measured=0.4, expected="0.4", passed=True,
                         sentence="as fitted")]
    verdict = default_verdict(_report(watertight=False, leaks=[leak]), checks=checks)
    assert verdict.decision == "hold"
    assert verdict.reasons[0].startswith("watertight: ") and verdict.reasons[1:] == ["the file is truncated"]
    assert verdict.warnings == ["odd"]
    assert [r.name for r in verdict.rules][-3:] == ["gcode.complete", "gcode.x", "gcode.nozzle"]


def test_several_bodies_on_the_bed_are_fine():
    verdict = default_verdict(_report(bodies=3))
    assert verdict.decision == "release" and not verdict.warnings


def test_mesh_and_print_disagreement_is_explained_as_a_warning():
    text = "the mesh has a gap narrower than the xy resolution, which closes in print"
    verdict = default_verdict(_report(manifold=False, agrees=False, explanation=text))
    assert verdict.decision == "release" and verdict.warnings == [text]


@pytest.mark.parametrize("size", [(0.07, 0.03, 0.03), (0.9, 0.2, 0.5)])
def test_a_model_under_a_millimetre_is_held_as_a_unit_mistake(size):
    problems = extent_problems(np.array([[0, 0, 0], size]), Resolution(layer_height_mm=0.2, xy_mm=0.4,
                                                                          overlap_mm=0.1))
    assert len(problems) == 1
    assert f"under {MIN_EXTENT_MM:g} mm" in problems[0] and "--units m" in problems[0]
    verdict = default_verdict(_report(size=size, layers=0))
    assert verdict.decision == "hold" and verdict.reasons == problems and verdict.rules == []


def test_build_volume_bounds_the_model_and_allows_a_quarter_turn():
    res = Resolution(layer_height_mm=0.2, xy_mm=0.4, overlap_mm=0.1, build_volume_mm=[250, 210, 220], profile="mk4")
    assert extent_problems(np.array([[0, 0, 0], [240, 200, 100]]), res) == []
    assert extent_problems(np.array([[0, 0, 0], [200, 240, 100]]), res) == []  # fits turned by 90 degrees
    (too_tall,) = extent_problems(np.array([[0, 0, 0], [20, 20, 230]]), res)
    assert "20.0 x 20.0 x 230.0 mm, larger than the build volume 250.0 x 210.0 x 220.0 mm of mk4" in too_tall
    (in_inches_as_mm,) = extent_problems(np.array([[0, 0, 0], [2540, 100, 10]]), res)
    assert "--units" in in_inches_as_mm
    # without a known build volume only the lower bound applies
    assert extent_problems(np.array([[0, 0, 0], [5000, 10, 10]]), res.model_copy(update={"build_volume_mm": None})) == []


def test_verdict_reasons_are_single_sentences_without_internal_names():
    leaks = [Leak(layer=1, z_mm=0.2, x_mm=1.0, y_mm=2.0)]
    island = IslandInfo(layer=4, component=1, z_mm=0.8, x_mm=3.0, y_mm=3.0)
    verdict = default_verdict(_report(watertight=False, leaks=leaks, islands=[island], build_volume=[10, 10, 10]))
    assert len(verdict.reasons) == 3  # too big, leak, island
    assert verdict.reasons[0].startswith("the model is 20.0 x 20.0 x 10.0 mm, larger than the build volume")
    for reason in verdict.reasons:
        assert "\n" not in reason
        assert not re.search(r"inside_mask|watertight=|LayerGrid|None", reason)


def test_the_docstring_examples_run():
    import doctest

    import gatekeeper.analysis

    failures, tried = doctest.testmod(gatekeeper.analysis, raise_on_error=False)
    assert tried >= 3 and failures == 0
