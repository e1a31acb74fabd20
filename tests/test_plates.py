"""Plates judged per object (issue 15, item 2), on real PrusaSlicer and CuraEngine plates.

A bracket and a box on one plate, sliced by the real slicers (tests/plate_slicing.py); the
leaky plate has the box's wall cut open. Each object is judged alone, the hold names the
box, and the simulated Marlin printer, told to cancel the box (M486), lays none of it.
"""

from __future__ import annotations

import json

import pytest

import plate_slicing
from gatekeeper.commands.analyze import format_summary
from gatekeeper.gcode.objects import find_objects, m486_plan, read_labels, write_object_gcode
from gatekeeper.judge import JudgeOptions, judge_job
from gatekeeper.printer.jobs import release_stream
from gatekeeper.printer.link import PrinterLink
from gatekeeper.report.plate import objects_html
from test_daemon_helpers import new_sim


def _sliced(slicer: str, make):
    reason = plate_slicing.missing(slicer)
    if reason:
        pytest.skip(reason)
    return make()


@pytest.fixture(scope="module")
def prusa_plate():
    return _sliced("prusa-slicer", plate_slicing.prusa_plate)


@pytest.fixture(scope="module")
def leaky_prusa(prusa_plate, tmp_path_factory):
    return plate_slicing.leaky(prusa_plate, tmp_path_factory.mktemp("plates") / "leaky.gcode")


@pytest.fixture(scope="module")
def cura_plate():
    return _sliced("cura-engine", plate_slicing.cura_plate)


def test_prusaslicer_labels_two_objects_by_name(prusa_plate):
    labels = read_labels(prusa_plate)
    assert [(o.index, o.name, o.label) for o in labels.objects] == [(0, "bracket.stl", "prusaslicer"),
                                                                     (1, "box.stl", "prusaslicer")]
    layers = prusa_plate.read_text().count(";LAYER_CHANGE")
    assert len(labels.blocks) >= layers  # the box's blocks end with its 10 mm, the bracket's earlier
    assert find_objects(labels, ["1"]) == find_objects(labels, ["box.stl"])
    with pytest.raises(Exception, match="no object 'lid.stl' on this plate.*'bracket.stl', 'box.stl'"):
        find_objects(labels, ["lid.stl"])


def test_a_sound_plate_is_released_with_a_verdict_per_object(prusa_plate):
    report = judge_job(None, prusa_plate, JudgeOptions()).report
    assert report.verdict.decision == "release", report.verdict.reasons
    assert [(o.name, o.decision, o.watertight) for o in report.objects] == [("bracket.stl", "release", True),
                                                                           ("box.stl", "release", True)]
    bracket, box = report.objects
    assert bracket.holes > 0 and box.holes == 0  # the bracket's bore is its own, not the box's
    assert box.bounds_mm[1][2] == pytest.approx(10.0, abs=0.3) and bracket.bounds_mm[1][2] < 7.0


def test_the_hold_names_the_leaky_object_and_only_it(leaky_prusa):
    path, (x0, y0, x1, y1) = leaky_prusa
    report = judge_job(None, path, JudgeOptions()).report
    assert report.verdict.decision == "hold"
    assert len(report.verdict.reasons) == 1 and report.verdict.reasons[0].startswith("object 'box.stl': watertight:")
    bracket, box = report.objects
    assert bracket.decision == "release" and bracket.watertight is True
    assert box.decision == "hold" and box.watertight is False
    leak = box.leaks[0]
    assert x1 - 3.5 <= leak.x_mm <= x1 + 1.0 and y0 <= leak.y_mm <= y1  # at the cut
    dumped = json.loads(report.to_json())
    assert [(o["name"], o["decision"]) for o in dumped["objects"]] == [("bracket.stl", "release"), ("box.stl", "hold")]
    text = format_summary(report)
    assert "object 1    'box.stl' (prusaslicer): HOLD" in text and "'bracket.stl' (prusaslicer): RELEASE" in text
    page = objects_html(report)
    assert page.count('<tr class="fail">') == 1 and "box.stl" in page and "watertight: air inside" in page


def test_each_object_alone_is_the_plate_with_the_others_moves_gone(prusa_plate, tmp_path):
    labels = read_labels(prusa_plate)
    alone = tmp_path / "bracket-alone.gcode"
    with open(alone, "wb") as out:
        write_object_gcode(prusa_plate, labels, {0}, out)
    text, original = alone.read_text(), prusa_plate.read_text()
    assert "; printing object box.stl" in text  # comments stay: the features' state is the plate's
    assert len(text.splitlines()) < len(original.splitlines())
    report = judge_job(None, alone, JudgeOptions()).report
    # still labelled, but the box lays nothing there: released, with a warning that says so
    assert [(o.name, o.decision, o.warnings) for o in report.objects] == [
        ("bracket.stl", "release", []), ("box.stl", "release", ["it lays no material of its own"])]
    box_extent = plate_slicing.object_extent(original, labels, 1)
    assert report.model.bounds_mm[1][2] < 7.0 and report.model.bounds_mm[0][1] > box_extent[3]


def test_the_vendor_mk3s_preset_labels_the_plate_by_itself():
    """PrusaSlicer's PrusaResearch print presets set gcode_label_objects: a user's plate is labelled as sliced."""
    reason = plate_slicing.missing("prusa-slicer", bundle="PrusaResearch")
    if reason:
        pytest.skip(reason)
    path = plate_slicing.prusa_mk3s_plate()
    assert [o.name for o in read_labels(path).objects] == ["bracket.stl", "box.stl"]
    report = judge_job(None, path, JudgeOptions(profile=_profile("prusa-mk3s"))).report
    assert report.verdict.decision == "release", report.verdict.reasons
    assert [(o.name, o.decision) for o in report.objects] == [("bracket.stl", "release"), ("box.stl", "release")]


def test_cura_mesh_labels_judge_each_mesh(cura_plate, tmp_path):
    labels = read_labels(cura_plate)
    assert [(o.name, o.label) for o in labels.objects] == [("bracket.stl", "cura"), ("box.stl", "cura")]
    options = JudgeOptions(profile=_profile("creality-ender3"))
    sound = judge_job(None, cura_plate, options).report
    assert sound.verdict.decision == "release", sound.verdict.reasons
    assert [o.decision for o in sound.objects] == ["release", "release"]
    path, _ = plate_slicing.leaky(cura_plate, tmp_path / "leaky-cura.gcode")
    held = judge_job(None, path, options).report
    assert held.verdict.decision == "hold"
    assert [r.split(":", 1)[0] for r in held.verdict.reasons] == ["object 'box.stl'"], held.verdict.reasons
    assert [o.decision for o in held.objects] == ["release", "hold"]


def _profile(name):
    from gatekeeper.profile import load_profile

    return load_profile(name)


def _laid_in(printer, box) -> int:
    x0, y0, x1, y1 = box
    xy = printer.motion.extruded_xy
    return sum(1 for x, y in zip(xy[0::2], xy[1::2]) if x0 <= x <= x1 and y0 <= y <= y1)


@pytest.mark.parametrize("skip", [False, True])
def test_the_simulator_cancels_an_object_told_by_m486(leaky_prusa, skip):
    path, extent = leaky_prusa
    labels = read_labels(path)
    extra = m486_plan(labels, [1] if skip else [])
    printer, url = new_sim(clock_speed=1e6)
    with PrinterLink.open(url, timeout_s=5.0, quiet_s=0.2) as link:
        result = release_stream(link, path, extra=extra)
    assert result.lines_acked == result.total
    bracket = plate_slicing.object_extent(path.read_text(), labels, 0)
    assert _laid_in(printer, bracket) > 100
    if skip:
        assert _laid_in(printer, extent) == 0 and printer.objects.cancelled == {1}
        assert [c for c in printer.executed if c.startswith("M486")][:4] == ["M486 T2", "M486 P1", "M486 S0",
                                                                              "M486 S-1"]
    else:
        assert _laid_in(printer, extent) > 100 and not any(c.startswith("M486") for c in printer.executed)


def _as_m486(plate, path):
    """`plate` as PrusaSlicer 2.6+ labels it for the firmware: M486 S/A around each object, M486 T first."""
    lines = ["M486 T2"]
    for line in plate.read_text().splitlines():
        if line.startswith("; printing object "):
            name = line.split("; printing object ", 1)[1].split(" id:")[0]
            lines += [f"M486 S{0 if name == 'bracket.stl' else 1}", f"M486 A{name}"]
        elif line.startswith("; stop printing object"):
            lines.append("M486 S-1")
        else:
            lines.append(line)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_plate_labelled_with_m486_is_read_and_skipped_by_its_own_numbers(leaky_prusa, tmp_path):
    leaky, extent = leaky_prusa
    path = _as_m486(leaky, tmp_path / "m486.gcode")
    labels = read_labels(path)
    assert labels.m486 and [(o.index, o.name, o.label) for o in labels.objects] == [(0, "bracket.stl", "m486"),
                                                                                     (1, "box.stl", "m486")]
    plan = m486_plan(labels, [1])
    assert plan == {1: ["M486 P1"]}  # after the file's own M486 T (line 1), which clears what came before
    report = judge_job(None, path, JudgeOptions()).report
    assert [r.split(":", 1)[0] for r in report.verdict.reasons] == ["object 'box.stl'"]
    printer, url = new_sim(clock_speed=1e6)
    with PrinterLink.open(url, timeout_s=5.0, quiet_s=0.2) as link:
        release_stream(link, path, extra=plan)
    assert _laid_in(printer, extent) == 0 and printer.objects.names == {0: "bracket.stl", 1: "box.stl"}


def test_a_cura_plate_gets_its_m486_labels_in_the_stream_and_the_box_is_not_laid(cura_plate, tmp_path):
    """Cura writes no M486: the stream adds them at its ;MESH: labels, and the firmware skips the box."""
    path, extent = plate_slicing.leaky(cura_plate, tmp_path / "leaky-cura.gcode")
    labels = read_labels(path)
    printer, url = new_sim(clock_speed=1e6)
    with PrinterLink.open(url, timeout_s=5.0, quiet_s=0.2) as link:
        release_stream(link, path, extra=m486_plan(labels, [find_objects(labels, ["box.stl"])[0].index]))
    bracket = plate_slicing.object_extent(path.read_text(), labels, find_objects(labels, ["bracket.stl"])[0].index)
    assert _laid_in(printer, extent) == 0 and _laid_in(printer, bracket) > 100
