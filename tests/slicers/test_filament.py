"""The filament diameter of a job without one in its G-code comes from the printer profile (issue
13, item 2), on real CuraEngine output: Cura writes no filament diameter in its header.

UltiGCode (Ultimaker 2) has volumetric E: the beads come out one line wide whatever the
filament. Marlin-flavour E (Ender-3) is filament length: the profile's diameter sets the
widths, and without a profile 1.75 mm is assumed with a note in the report.
"""

from __future__ import annotations

import numpy as np
import pytest

import slicing
from gatekeeper.gcode.source import ToolpathSource
from gatekeeper.judge import JudgeOptions, judge_job
from gatekeeper.profile import load_profile

MATRIX = slicing.load_matrix()


def _sliced(config_name: str):
    config = MATRIX.configs[config_name]
    reason = slicing.missing(config)
    if reason:
        pytest.skip(reason)
    return slicing.slice_model(MATRIX.models["bracket"], config)


def _median_width(path, filament=None) -> float:
    src = ToolpathSource.from_gcode(path, xy_mm=0.4, layer_height_mm=0.2, filament=filament)
    return float(np.median(np.asarray(src._part_rows[:, 5])))


def test_ultigcode_beads_are_one_line_wide_from_volumetric_e():
    path = _sliced("cura-um2")
    assert ";FLAVOR:UltiGCode" in path.read_text()[:200] and "filament_diameter" not in path.read_text()
    for filament in (None, (1.75, "cli"), (2.85, "profile ultimaker2")):  # E is mm^3: no filament in it
        assert 0.3 <= _median_width(path, filament) <= 0.5  # Cura's UM2 line width is 0.35-0.4 mm
    rep = judge_job(None, path, JudgeOptions(profile=load_profile("ultimaker2"))).report
    assert "E is volumetric (mm^3)" in rep.model.notes and not any("assumed" in n for n in rep.model.notes)


def test_marlin_e_takes_the_profile_s_filament_and_says_so_without_one():
    path = _sliced("cura-ender3")
    assert "filament_diameter" not in path.read_text()
    w175 = _median_width(path, (1.75, "profile creality-ender3"))
    assert 0.35 <= w175 <= 0.5  # Cura's Ender-3 line width: 0.4 mm
    assert _median_width(path, (2.85, "profile x")) == pytest.approx(w175 * (2.85 / 1.75) ** 2, rel=0.02)  # E x the cross-section
    with_profile = judge_job(None, path, JudgeOptions(profile=load_profile("creality-ender3"))).report
    assert "filament diameter 1.75 mm from profile creality-ender3" in with_profile.model.notes
    bare = judge_job(None, path, JudgeOptions()).report
    assert any(n.startswith("filament diameter stated neither in the file nor in the printer profile: 1.75 mm assumed")
               for n in bare.model.notes), bare.model.notes
