"""True defects are still caught in real slicer output (issue 13, item 4).

The corpus 20 mm box sliced by PrusaSlicer (defaults: first layer 0.35 mm) and by CuraEngine
(Creality Ender-3, standard quality), then broken by editing its G-code (defects.py): a 3 mm
stretch of every perimeter removed on three layers (a leak), four layers' extrusion dropped
(the layers above start in mid-air), one layer moved beside the part (the graph splits). Each
is held, and the verdict names the layer (within one) and the place (within 1 mm).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import defects
import slicing
from gatekeeper.judge import JudgeOptions, judge_job

pytestmark = pytest.mark.corpus  # the corpus 20 mm box
MATRIX = slicing.load_matrix()
CONFIGS = ["prusa-defaults", "cura-ender3"]


@pytest.fixture(scope="module", params=CONFIGS)
def sliced_box(request, corpus_dir):
    config = MATRIX.configs[request.param]
    reason = slicing.missing(config)
    if reason:
        pytest.skip(reason)
    path = slicing.slice_model(MATRIX.models["20mmbox-crlf"], config)
    text = path.read_text()
    rep = judge_job(None, path, JudgeOptions()).report
    assert rep.verdict.decision == "release", rep.verdict.reasons  # the sound box first
    return request.param, text


def _judge(tmp_path, name: str, text: str):
    path = tmp_path / f"{name}.gcode"
    path.write_text(text)
    return judge_job(None, path, JudgeOptions()).report


def _named(reason: str) -> tuple[int, float, float]:
    m = re.search(r"layer (\d+) \(z [\d.]+ mm\) near x ([\d.]+), y ([\d.]+)", reason)
    assert m, reason
    return int(m.group(1)), float(m.group(2)), float(m.group(3))


def test_a_wall_opened_on_three_layers_leaks_there(sliced_box, tmp_path):
    config, text = sliced_box
    x0, y0, x1, y1 = defects.part_extent(text)
    yc = (y0 + y1) / 2
    box = (x1 - 3.0, yc - 1.5, x1 + 1.0, yc + 1.5)  # every perimeter of the +x wall, 3 mm of it
    rep = _judge(tmp_path, f"{config}-leak", defects.remove_walls(text, range(40, 43), box))
    assert rep.verdict.decision == "hold" and rep.empty.watertight is False
    layer, x, y = _named(rep.verdict.reasons[0])
    assert 39 <= layer <= 43, rep.verdict.reasons
    assert abs(x - x1) <= 1.0 and abs(y - yc) <= 1.5 + 1.0, (x, y, x1, yc)
    assert {leak.layer for leak in rep.empty.leaks} <= set(range(39, 44))


def test_a_wall_opened_in_a_file_without_markers_leaks_there(sliced_box, tmp_path):
    # the same edit, then every comment dropped (Slic3r 1.3's default output has none): inside is
    # what the closed runs of extrusion enclose (gatekeeper/gcode/markerless.py)
    config, text = sliced_box
    x0, y0, x1, y1 = defects.part_extent(text)
    yc = (y0 + y1) / 2
    edited = defects.remove_walls(text, range(40, 43), (x1 - 3.0, yc - 1.5, x1 + 1.0, yc + 1.5))
    bare = "\n".join(line.split(";", 1)[0].rstrip() for line in edited.splitlines()) + "\n"
    sound = _judge(tmp_path, f"{config}-bare", "\n".join(line.split(";", 1)[0].rstrip() for line in text.splitlines()) + "\n")
    assert sound.verdict.decision == "release", sound.verdict.reasons
    rep = _judge(tmp_path, f"{config}-bare-leak", bare)
    assert rep.verdict.decision == "hold" and rep.empty.watertight is False
    layer, x, y = _named(rep.verdict.reasons[0])
    # without markers the layers are counted by z, not by the slicer's numbers: the named
    # level's bottom is within one layer of the opened layers (40-42)
    z = float(re.search(r"\(z ([\d.]+) mm\)", rep.verdict.reasons[0]).group(1))
    h = defects.layer_top_z(text, 41) - defects.layer_top_z(text, 40)
    assert defects.layer_top_z(text, 40) - 2 * h - 0.06 <= z <= defects.layer_top_z(text, 42) + 0.06, rep.verdict.reasons  # z is printed to 0.1 mm
    # the opened layers close no run, so the leak is named from the inside air of a layer next
    # to them, the infill pocket behind the wall: within 2 mm, not 1 (docs/gcode.md)
    assert abs(x - x1) <= 2.0 and abs(y - yc) <= 1.5 + 2.0, (x, y, x1, yc)


def test_four_dropped_layers_leave_the_part_above_in_mid_air(sliced_box, tmp_path):
    config, text = sliced_box
    x0, y0, x1, y1 = defects.part_extent(text)
    rep = _judge(tmp_path, f"{config}-gap", defects.drop_layers(text, range(30, 34)))
    assert rep.verdict.decision == "hold"
    layer, x, y = _named(next(r for r in rep.verdict.reasons if "mid-air" in r))
    assert abs(layer - 34) <= 1, rep.verdict.reasons
    assert np.hypot(x - (x0 + x1) / 2, y - (y0 + y1) / 2) <= 1.0


def test_a_layer_moved_beside_the_part_splits_the_graph(sliced_box, tmp_path):
    config, text = sliced_box
    x0, y0, x1, y1 = defects.part_extent(text)
    dx = (x1 - x0) + 5.0
    rep = _judge(tmp_path, f"{config}-shift", defects.shift_layer(text, 50, dx))
    assert rep.verdict.decision == "hold" and rep.solid.bodies >= 2
    named = [_named(r) for r in rep.verdict.reasons if "mid-air" in r]
    moved = [(lay, x, y) for lay, x, y in named if abs(x - ((x0 + x1) / 2 + dx)) <= 1.0]
    assert moved and abs(moved[0][0] - 50) <= 1, rep.verdict.reasons
    assert abs(moved[0][2] - (y0 + y1) / 2) <= 1.0
