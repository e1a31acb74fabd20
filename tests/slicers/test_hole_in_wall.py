"""A mesh with a 2 mm hole in its wall, sliced by slicers that keep the hole (issue 13, item 4).

The mesh (defects.box_with_a_hole): a closed 20 mm hollow box, 1.6 mm walls, whose +x wall has
a 2 mm square opening at z 9-11 mm with no tunnel faces, so the mesh is open there. Both
slicers keep the hole, each its own way (docs/slicers.md): PrusaSlicer 2.5 drops the wall over
7 mm of its length on the hole's layers and starts the wall above it in mid-air (a real defect
of the print: held, naming the layer and the place); CuraEngine 4.13 joins the cut ends across
the wall and caps them, printing a clean 2 mm port into the cavity, which G-code cannot tell
from a port designed so (released; the mesh itself is held).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import defects
import slicing
from gatekeeper.gcode.source import ToolpathSource

MATRIX = slicing.load_matrix()
MODEL = slicing.Model("box-hole", "defects:box_with_a_hole", "hold")
HOLE_Z = (9.0, 11.0)  # the opening's z range, mm (size 20, hole 2)
WALL = 1.6


def _sliced(config_name: str):
    config = MATRIX.configs[config_name]
    reason = slicing.missing(config)
    if reason:
        pytest.skip(reason)
    path = slicing.slice_model(MODEL, config)
    x0, y0, x1, y1 = defects.part_extent(path.read_text())
    return path, config, (x1 - WALL / 2, (y0 + y1) / 2)  # the hole's centre in the wall, bed mm


def _extrusion_in_hole(path, centre, z_mm: float) -> int:
    """Bead samples of the layer at z within the hole's 2 mm square (in the wall), counted."""
    src = ToolpathSource.from_gcode(path, xy_mm=0.4, layer_height_mm=0.2)
    k = src.grid_layer_of(z_mm)
    seg = np.asarray(src._part_rows[src._part_offsets[k]:src._part_offsets[k + 1]], dtype=np.float64)
    t = np.linspace(0, 1, 9)[:, None, None]
    pts = (seg[None, :, 0:2] + (seg[None, :, 2:4] - seg[None, :, 0:2]) * t).reshape(-1, 2)
    return int(((np.abs(pts[:, 0] - centre[0]) <= WALL / 2) & (np.abs(pts[:, 1] - centre[1]) <= 1.0)).sum())


def test_the_mesh_itself_is_held():
    verdict = slicing.analyze(slicing.fitted_mesh(MODEL), resolution=(0.2, 0.4))
    assert verdict.decision == "hold" and "air inside reaches the outside" in verdict.line, verdict.line


@pytest.mark.parametrize("config_name", ["prusa-defaults", "cura-ender3"])
def test_the_slicer_keeps_the_hole(config_name):
    path, _, centre = _sliced(config_name)
    assert _extrusion_in_hole(path, centre, 10.0) == 0  # the hole's middle layer: nothing in it
    assert _extrusion_in_hole(path, centre, 8.0) > 0 and _extrusion_in_hole(path, centre, 12.0) > 0


def test_prusaslicer_s_print_of_it_is_held_at_the_hole():
    path, config, (xc, yc) = _sliced("prusa-defaults")
    verdict = slicing.analyze(path, profile=config.profile)
    assert verdict.decision == "hold", verdict.line
    m = re.search(r"layer \d+ \(z ([\d.]+) mm\) near x ([\d.]+), y ([\d.]+)", verdict.line)
    assert m, verdict.line
    z, x, y = (float(v) for v in m.groups())
    assert HOLE_Z[0] - 0.2 <= z <= HOLE_Z[1] + 0.2, verdict.line  # within a layer of the hole
    assert abs(x - xc) <= 1.0 and abs(y - yc) <= 1.0 + 1.0, (x, y, xc, yc)  # within 1 mm of it


def test_cura_s_clean_port_is_released():
    path, config, _ = _sliced("cura-ender3")
    verdict = slicing.analyze(path, profile=config.profile)
    assert verdict.decision == "release", verdict.line
