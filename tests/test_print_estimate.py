"""The ETA from the G-code's own estimate: PrusaSlicer's M73 and footer, Cura's ;TIME / ;TIME_ELAPSED.

Code-made files prove the rules (interpolation between marks, the measured-rate correction);
files sliced by the real PrusaSlicer (and CuraEngine, when its definitions are on
CURA_ENGINE_SEARCH_PATH) prove the slicers write what the rules read.
"""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest

from gatekeeper.printer.estimate import parse_duration, read_estimate, stream_progress
from gatekeeper.printer.jobs import read_gcode_commands
from gatekeeper.samples import good_bracket


def test_durations_as_prusaslicer_writes_them():
    assert parse_duration("1d 2h 3m 4s") == 93784
    assert parse_duration("6m 44s") == 404 and parse_duration("45s") == 45 and parse_duration("soon") is None


def test_m73_marks_count_commands_like_the_stream(tmp_path):
    path = tmp_path / "p.gcode"
    path.write_text("; header\nM73 P0 R10\nG28 ; home\n\nG1 X1\nM73 P50 R5\nG1 X2\nG1 X3\nM73 P100 R0\n"
                    "; estimated printing time (normal mode) = 10m 0s\n")
    estimate = read_estimate(path)
    assert estimate.source == "prusaslicer-m73" and estimate.total_s == 600
    assert estimate.commands_total == len(read_gcode_commands(path)) == 7
    assert estimate.commands == [1, 4, 7] and estimate.elapsed_s == [0.0, 300.0, 600.0]
    assert estimate.elapsed_at(4) == 300 and estimate.elapsed_at(5) == 400 and estimate.elapsed_at(99) == 600


def test_the_eta_is_scaled_by_the_measured_rate(tmp_path):
    path = tmp_path / "c.gcode"
    path.write_text(";FLAVOR:Marlin\n;TIME:6666\nG28\n;LAYER:0\nG1 X1\n;TIME_ELAPSED:100\nG1 X2\nG1 X3\n"
                    ";TIME_ELAPSED:400\n")
    estimate = read_estimate(path)
    assert estimate.source == "cura" and estimate.total_s == 400  # not the placeholder header
    on_time = stream_progress(estimate, 2, 4, elapsed_s=100)
    assert on_time["rate"] == 1.0 and on_time["eta_s"] == 300 and on_time["percent"] == 50
    slow = stream_progress(estimate, 2, 4, elapsed_s=150)  # 1.5 s for every estimated second so far
    assert slow["rate"] == 1.5 and slow["eta_s"] == 450
    early = stream_progress(estimate, 1, 4, elapsed_s=30)  # heating: too little estimate to measure a rate by
    assert early["rate"] == 1.0


def test_a_file_without_an_estimate_gives_progress_without_eta(tmp_path):
    path = tmp_path / "plain.gcode"
    path.write_text("G28\nG1 X1\n")
    progress = stream_progress(read_estimate(path), 1, 3, 10.0)
    assert progress["percent"] == 33.3 and progress["eta_s"] is None and progress["source"] is None


def _bracket_stl(tmp_path):
    stl = tmp_path / "bracket.stl"
    good_bracket().export(stl)
    return stl


def test_real_prusaslicer_output(tmp_path):
    exe = shutil.which("prusa-slicer")
    if exe is None:
        pytest.skip("prusa-slicer is not installed (.ci/run installs Debian's prusa-slicer)")
    out = tmp_path / "bracket.gcode"
    subprocess.run(["nice", "-n", "10", exe, "--remaining-times", "--gcode-flavor", "marlin2", "--export-gcode",
                    str(_bracket_stl(tmp_path)), "-o", str(out)], check=True, capture_output=True, timeout=300)
    estimate = read_estimate(out)
    footer = next(line for line in out.read_text().splitlines() if line.startswith("; estimated printing time (normal"))
    assert estimate.source == "prusaslicer-m73" and estimate.total_s == parse_duration(footer.split("=")[1])
    assert len(estimate.commands) > 10 and estimate.elapsed_s == sorted(estimate.elapsed_s)
    half = stream_progress(estimate, estimate.commands_total // 2, estimate.commands_total + 1, elapsed_s=0.0)
    assert 0 < half["eta_s"] < estimate.total_s


def test_real_curaengine_output(tmp_path):
    exe, search = shutil.which("CuraEngine"), os.environ.get("CURA_ENGINE_SEARCH_PATH")
    if exe is None or not search:
        pytest.skip("CuraEngine with its definitions on CURA_ENGINE_SEARCH_PATH is needed (Debian's cura package)")
    definition = next(os.path.join(d, "creality_ender3.def.json") for d in search.split(":")
                      if os.path.isfile(os.path.join(d, "creality_ender3.def.json")))
    out = tmp_path / "bracket.gcode"
    subprocess.run(["nice", "-n", "10", exe, "slice", "-j", definition, "-l", str(_bracket_stl(tmp_path)), "-o",
                    str(out)], check=True, capture_output=True, timeout=300)
    estimate = read_estimate(out)
    last = [line for line in out.read_text().splitlines() if line.startswith(";TIME_ELAPSED:")][-1]
    assert estimate.source == "cura" and estimate.total_s == float(last.split(":")[1])
    assert estimate.commands_total == len(read_gcode_commands(out))
