"""Model + G-code pairs with real slicer output (issue 15, item 1).

A sound model and its real PrusaSlicer and CuraEngine G-code are released with both analyses
and the cross-check in the report (JSON and HTML); the same model with another model's G-code
is held as "not this model"; a pair whose G-code has a cut wall is held for the G-code. The
alignment is shown on what PrusaSlicer does to a model (turned, scaled, copied, beside another
object), and a daemon with a watched folder and the simulated printer streams the G-code of a
sound pair and holds a mismatched one.
"""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

import defects
import slicing
from gatekeeper.judge import JudgeOptions, judge_job

MATRIX = slicing.load_matrix()
CONFIGS = ["prusa-defaults", "cura-ender3"]


def _sliced(model: str, config: str) -> tuple[Path, Path]:
    """(the fitted STL as sliced, its real G-code)."""
    reason = slicing.missing(MATRIX.configs[config])
    if reason:
        pytest.skip(reason)
    return slicing.fitted_mesh(MATRIX.models[model]), slicing.slice_model(MATRIX.models[model], MATRIX.configs[config])


def _prusa(meshes: list[Path], extra: list[str], name: str) -> Path:
    """PrusaSlicer's G-code of `meshes` with extra command-line options (cached like the matrix)."""
    config = MATRIX.configs["prusa-defaults"]
    if slicing.missing(config):
        pytest.skip(slicing.missing(config))
    args = [*config.spec["args"], *extra]
    blob = json.dumps([[hashlib.sha256(m.read_bytes()).hexdigest() for m in meshes], args,
                       slicing.slicer_version("prusa-slicer")])
    out = slicing.CACHE / "gcode" / "pairs" / f"{name}-{hashlib.sha256(blob.encode()).hexdigest()[:12]}.gcode"
    if not out.is_file():
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=out.parent) as work:
            tmp = Path(work) / out.name
            done = subprocess.run([slicing.slicer_path("prusa-slicer"), "--export-gcode", *args, *map(str, meshes),
                                   "--output", str(tmp)], capture_output=True, text=True, timeout=600)
            assert done.returncode == 0 and tmp.is_file(), done.stdout + done.stderr
            tmp.replace(out)
    return out


def _l_block(tmp_path: Path) -> Path:
    """An L-shaped block, 30 x 20 x 8 mm: no quarter turn maps it onto itself."""
    import trimesh

    bar = trimesh.creation.box(extents=(30, 8, 8), transform=trimesh.transformations.translation_matrix((15, 4, 4)))
    leg = trimesh.creation.box(extents=(8, 12, 8), transform=trimesh.transformations.translation_matrix((4, 14, 4)))
    path = tmp_path / "l-block.stl"
    trimesh.boolean.union([bar, leg], engine="manifold").export(path)
    return path


@pytest.mark.corpus
@pytest.mark.parametrize("config", CONFIGS)
def test_a_sound_corpus_model_and_its_real_gcode_are_released_with_both_analyses(config, tmp_path):
    from gatekeeper.report.html import write_html
    from gatekeeper.report.json import write_json

    mesh, gcode = _sliced("testmodel", config)
    outcome = judge_job(mesh, gcode, JudgeOptions())
    rep = outcome.report
    assert rep.verdict.decision == "release", rep.verdict.reasons
    assert rep.model.format == "gcode" and rep.paired_model.model.path == str(mesh)  # the G-code's report decides
    assert rep.paired_model.verdict.decision == "release"
    cross = rep.cross_check
    assert cross.status == "compared" and len(cross.copies) == 1 and not cross.extra_parts_mm
    copy = cross.copies[0]
    assert copy.turn_deg == 0 and copy.scale == 1.0
    # where the slicer put the model (PrusaSlicer: the bed centre; Cura: relative to it)
    (x0, y0, _), (x1, y1, _) = rep.model.bounds_mm
    assert abs(copy.x_mm - (x0 + x1) / 2) <= 0.5 and abs(copy.y_mm - (y0 + y1) / 2) <= 0.5
    assert np.median(copy.iou) >= 0.85 and len(copy.iou) >= rep.layers - 2, copy.iou
    same = next(r for r in rep.verdict.rules if r.check == "same_model")
    assert same.passed and same.measured >= 0.9, same
    write_json(rep, tmp_path / "pair.json")
    data = json.loads((tmp_path / "pair.json").read_text())
    assert data["cross_check"]["copies"][0]["iou"] == copy.iou
    assert data["paired_model"]["model"]["path"] == str(mesh) and data["paired_model"]["verdict"]["decision"] == "release"
    write_html(outcome, tmp_path / "pair.html")
    page = (tmp_path / "pair.html").read_text()
    assert '<section id="pair"><h2>Model and G-code</h2>' in page and "<h3>The model's own analysis</h3>" in page


@pytest.mark.corpus
@pytest.mark.parametrize("config", CONFIGS)
def test_the_model_with_another_models_gcode_is_held_as_not_this_model(config):
    mesh, _ = _sliced("testmodel", config)
    _, other = _sliced("20mmbox-crlf", config)
    assert judge_job(None, other, JudgeOptions()).report.verdict.decision == "release"  # a sound G-code alone
    rep = judge_job(mesh, other, JudgeOptions()).report
    assert rep.verdict.decision == "hold"
    assert [r for r in rep.verdict.reasons if r.startswith("same model: not this model: ")] == rep.verdict.reasons
    # the differences of a G-code of another model would say nothing: they are not listed
    assert not [w for w in rep.verdict.warnings if w.startswith("model vs G-code:")]


@pytest.mark.corpus
@pytest.mark.parametrize("config", CONFIGS)
def test_a_pair_whose_gcode_has_a_cut_wall_is_held_for_the_gcode(config, tmp_path):
    mesh, gcode = _sliced("20mmbox-crlf", config)
    text = gcode.read_text()
    x0, y0, x1, y1 = defects.part_extent(text)
    yc = (y0 + y1) / 2
    cut = tmp_path / "cut.gcode"
    cut.write_text(defects.remove_walls(text, range(40, 43), (x1 - 3.0, yc - 1.5, x1 + 1.0, yc + 1.5)))
    rep = judge_job(mesh, cut, JudgeOptions()).report
    assert rep.verdict.decision == "hold" and rep.paired_model.verdict.decision == "release"
    assert any(r.startswith("watertight: air inside reaches the outside at layer 4") for r in rep.verdict.reasons), \
        rep.verdict.reasons
    assert not any("not this model" in r for r in rep.verdict.reasons)
    said = [w for w in rep.verdict.warnings if w.startswith("model vs G-code: the model is watertight but the G-code leaks")]
    assert said and 39 <= int(re.search(r"leaks at layer (\d+)", said[0]).group(1)) <= 43, rep.verdict.warnings


@pytest.mark.parametrize("turn", [90, 270])
def test_a_model_the_slicer_turned_is_aligned_by_its_quarter_turn(turn, tmp_path):
    mesh = _l_block(tmp_path)
    rep = judge_job(mesh, _prusa([mesh], ["--rotate", str(turn)], f"l-block-rotate-{turn}"), JudgeOptions()).report
    copy = rep.cross_check.copies[0]
    assert rep.verdict.decision == "release", rep.verdict.reasons
    assert copy.turn_deg == turn and min(copy.iou) >= 0.8, copy
    assert rep.cross_check.agrees, rep.cross_check.sentences


def test_a_model_the_slicer_scaled_is_aligned_at_its_scale(tmp_path):
    mesh = _l_block(tmp_path)
    rep = judge_job(mesh, _prusa([mesh], ["--scale", "150%"], "l-block-scale-150"), JudgeOptions()).report
    copy = rep.cross_check.copies[0]
    assert rep.verdict.decision == "release", rep.verdict.reasons
    assert abs(copy.scale - 1.5) <= 0.03 and np.median(copy.iou) >= 0.85, copy


def test_each_copy_on_the_plate_is_matched(tmp_path):
    mesh = _l_block(tmp_path)
    rep = judge_job(mesh, _prusa([mesh], ["--duplicate", "3"], "l-block-x3"), JudgeOptions()).report
    copies = rep.cross_check.copies
    assert rep.verdict.decision == "release", rep.verdict.reasons
    assert len(copies) == 3 and all(min(c.iou) >= 0.8 for c in copies), copies
    centres = sorted((c.x_mm, c.y_mm) for c in copies)
    assert min(np.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(centres, centres[1:])) > 20  # three places


def test_a_part_of_another_model_on_the_plate_is_named_where_it_is(tmp_path):
    import trimesh

    mesh = _l_block(tmp_path)
    cube = tmp_path / "cube.stl"
    trimesh.creation.box(extents=(12, 12, 8), transform=trimesh.transformations.translation_matrix((6, 6, 4))).export(cube)
    rep = judge_job(mesh, _prusa([mesh, cube], ["--merge"], "l-block-and-cube"), JudgeOptions()).report
    cross = rep.cross_check
    assert len(cross.copies) == 1 and min(cross.copies[0].iou) >= 0.8 and len(cross.extra_parts_mm) == 1
    x, y = cross.extra_parts_mm[0]
    said = [w for w in rep.verdict.warnings if w.startswith(f"model vs G-code: the G-code has a part at x {x:.1f}, y {y:.1f}")]
    assert said and said[0].endswith("that the model does not: supports, or another model?"), rep.verdict.warnings
    assert rep.verdict.decision == "release"  # what it prints is sound; the warning says what to look at


def test_a_watched_queue_prints_the_gcode_of_a_sound_pair_and_holds_a_mismatched_one(tmp_path):
    from test_daemon_helpers import (DaemonThread, assert_streamed_exactly_once, drop, gcode_commands, make_config,
                                     new_sim, queue_jobs, wait_for)

    mesh, gcode = _sliced("bracket", "prusa-defaults")  # the code-made bracket, real PrusaSlicer G-code
    _, other = _sliced("island", "prusa-defaults")
    printer, port = new_sim()
    root = tmp_path / "queue"
    config = make_config(root, port, resolution={"layer_height_mm": None, "xy_mm": None})  # the defaults
    with DaemonThread(config):
        drop(root, "wrong.stl", mesh.read_bytes())
        drop(root, "wrong.gcode", other.read_bytes())
        drop(root, "part.stl", mesh.read_bytes())
        commands = gcode_commands(drop(root, "part.gcode", gcode.read_bytes()))
        jobs = wait_for(lambda: (lambda js: js if {j.name: j.state for j in js} == {"part": "awaiting_clear", "wrong": "held"}
                                 else None)(queue_jobs(root)), timeout_s=300, what="the sound pair printed, the other held")
    part, wrong = sorted(jobs, key=lambda j: j.name)
    assert {f.role for f in part.files} == {"model", "gcode"} and part.decision == "release"
    report = json.loads((root / part.reports["json"]).read_text())
    assert report["model"]["format"] == "gcode" and report["paired_model"]["verdict"]["decision"] == "release"
    assert report["cross_check"]["status"] == "compared" and len(report["cross_check"]["copies"]) == 1
    assert any(r.startswith("same model: not this model: ") for r in wrong.reasons), wrong.reasons
    assert_streamed_exactly_once(printer.executed, commands)  # only the pair's G-code reached the printer
    assert [c for c in printer.executed if c.startswith("M117 Held")] == ["M117 Held: wrong"]


def test_the_cli_judges_a_pair_as_the_daemon_does():
    """`gatekeeper analyze MODEL --gcode GCODE`: the same judge path, its exit code and summary."""
    import sys

    mesh, gcode = _sliced("bracket", "prusa-defaults")
    _, other = _sliced("island", "prusa-defaults")  # the floating block's G-code: held, and another model
    run = [sys.executable, "-m", "gatekeeper", "analyze", str(mesh)]
    sound = subprocess.run([*run, "--gcode", str(gcode)], capture_output=True, text=True, timeout=300)
    assert sound.returncode == 0, sound.stdout + sound.stderr
    assert "model alone  RELEASE" in sound.stdout and "cross-check  agree: 1 copy" in sound.stdout, sound.stdout
    assert re.search(r"verdict\s+RELEASE", sound.stdout), sound.stdout
    mixed = subprocess.run([*run, "--gcode", str(other), "--quiet"], capture_output=True, text=True, timeout=300)
    assert mixed.returncode == 1 and mixed.stdout.startswith("HOLD"), mixed.stdout + mixed.stderr
    twice = subprocess.run([sys.executable, "-m", "gatekeeper", "analyze", str(gcode), "--gcode", str(gcode)],
                           capture_output=True, text=True, timeout=300)
    assert twice.returncode == 2 and twice.stderr.count("\n") == 1 and str(gcode) in twice.stderr, twice.stderr
