"""The pieces of the model/G-code cross-check on code-made inputs: placements, the footprint
overlap within one cell, and the same_model rule (its thresholds, merging, a job that is no pair)."""

from __future__ import annotations

import numpy as np
import pytest

from gatekeeper.crosscheck.footprint import Placement, iou
from gatekeeper.results import CrossCheckReport, PairedCopy
from gatekeeper.rules import evaluate, load_rule_file, merge_rule_sets
from test_judge_verdict import _report


@pytest.mark.parametrize("turns", [0, 1, 2, 3])
def test_a_placement_maps_the_model_onto_the_bed_and_back(turns):
    place = Placement(centre=(5.0, 3.0), at=(100.0, 80.0), turns=turns, scale=1.5)
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 6.0], [2.0, 5.0]])
    bed = np.array([place.to_bed(x, y) for x, y in pts])
    back = np.column_stack(place.to_model(bed[:, 0], bed[:, 1]))
    assert np.allclose(back, pts)
    assert np.allclose(place.to_bed(5.0, 3.0), (100.0, 80.0))  # the centre lands where it is put
    # a quarter turn is counter-clockwise: the model's +x points along +y on the bed
    step = np.subtract(place.to_bed(6.0, 3.0), (100.0, 80.0))
    assert np.allclose(step, 1.5 * np.array([(1, 0), (0, 1), (-1, 0), (0, -1)][turns]))


def test_footprints_overlap_within_one_cell():
    a = np.zeros((20, 20), bool)
    a[5:15, 5:15] = True
    assert iou(a, a) == 1.0
    assert iou(a, np.roll(a, 1, axis=1)) == 1.0  # a cell's shift is the rasters' own uncertainty
    assert iou(a, np.roll(a, 3, axis=1)) < 0.9
    b = np.zeros_like(a)
    b[0:3, 0:3] = True
    assert iou(a, b) == 0.0 and iou(b * False, b * False) is None


def _pair(*ious: list[float]) -> CrossCheckReport:
    return CrossCheckReport(model_path="m.stl", copies=[PairedCopy(x_mm=100, y_mm=100, iou=v) for v in ious])


def _same_model(tmp_path, report, text: str = ""):
    path = tmp_path / "r.toml"
    path.write_text('[[rule]]\nname = "same model"\ncheck = "same_model"\n' + (text or "min_iou = 0.5\nmin_share = 0.5\n"))
    result = evaluate(report, load_rule_file(path)).rules[0]
    return result


def test_the_same_model_rule_counts_the_layers_that_overlap(tmp_path):
    good = _report().model_copy(update={"cross_check": _pair([0.9] * 8 + [0.2] * 2)})
    assert _same_model(tmp_path, good).passed  # 8 of 10 layers at 0.5 and more
    other = _report().model_copy(update={"cross_check": _pair([0.9] * 8 + [0.2] * 2, [0.9] * 4 + [0.1] * 6)})
    failed = _same_model(tmp_path, other)
    assert not failed.passed and failed.measured == 0.4 and failed.check == "same_model"
    assert failed.sentence.startswith("not this model: the G-code's footprint overlaps the model") \
        and "on 4 of 10 layers" in failed.sentence
    assert not _same_model(tmp_path, good, "min_iou = 0.95\nmin_share = 0.5\n").passed
    assert not _same_model(tmp_path, good, "min_iou = 0.5\nmin_share = 0.9\n").passed
    alone = _same_model(tmp_path, _report())
    assert alone.passed and alone.measured is None  # a job that is not a pair: nothing to compare
    unaligned = _same_model(tmp_path, _report().model_copy(update={"cross_check": CrossCheckReport(
        model_path="m.stl", status="the model is a bare point cloud: it has no cross-sections")}))
    assert not unaligned.passed and unaligned.severity == "warn"


def test_merged_same_model_rules_keep_the_stricter_thresholds(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text('[[rule]]\nname = "same"\ncheck = "same_model"\nmin_iou = 0.8\nmin_share = 0.5\n')
    b.write_text('[[rule]]\nname = "same"\ncheck = "same_model"\nmin_iou = 0.6\nmin_share = 0.9\n')
    rule, = merge_rule_sets([load_rule_file(a), load_rule_file(b)]).rules
    assert (rule.min_iou, rule.min_share) == (0.8, 0.9)
