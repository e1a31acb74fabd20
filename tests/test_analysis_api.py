"""analyze_model / analyze_file as a library: placement, untouched inputs, timings, the outcome's parts."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from gatekeeper.analysis import analyze_file, analyze_model
from gatekeeper.errors import ModelError, ResolutionError
from gatekeeper.models.model import LoadedModel
from gatekeeper.results import Resolution
from test_analysis_shapes import box, box_surface_points, write_mesh

RES = Resolution(layer_height_mm=1.0, xy_mm=1.0, overlap_mm=0.5)


def _cloud(offset=(0.0, 0.0, 0.0)) -> LoadedModel:
    return LoadedModel(path="cloud.xyz", format="xyz", vertices=box_surface_points((12, 10, 6), 0.25) + offset,
                       faces=None)


def test_the_model_is_placed_on_the_bed_and_the_input_is_left_untouched():
    model = _cloud(offset=(-40.0, 15.0, 7.5))
    before = model.vertices.copy()
    outcome = analyze_model(model, RES)
    assert np.array_equal(model.vertices, before)  # a new array, the caller's is untouched
    assert outcome.model.vertices.min(axis=0).tolist() == [0.0, 0.0, 0.0]
    assert outcome.report.model.bounds_mm == [[0.0, 0.0, 0.0], [12.0, 10.0, 6.0]]
    grid = outcome.topology.grid
    assert (grid.x0, grid.y0, grid.z0) == (0.0, 0.0, 0.0)  # the grid starts at the model's min corner


def test_placement_does_not_change_the_topology():
    here, there = analyze_model(_cloud(), RES).report, analyze_model(_cloud((103.0, -7.0, 55.0)), RES).report
    assert here.filled == there.filled and here.empty == there.empty


def test_outcome_parts_and_timings(tmp_path):
    path = write_mesh(box((10, 8, 5)), tmp_path / "b.stl")
    outcome = analyze_file(path, resolution=RES)
    rep = outcome.report
    assert outcome.topology is not None and outcome.source is not None
    assert outcome.model.is_mesh and rep.model.faces == 12
    t = rep.timings_s
    assert t.load > 0 and t.analysis > 0 and t.total >= t.load + t.analysis
    assert rep.reference.manifold is True and rep.reference.volume_mm3 == pytest.approx(400.0)


def test_progress_reports_every_layer_in_order():
    seen = []
    analyze_model(_cloud(), RES, progress=lambda done, total: seen.append((done, total)))
    assert seen == [(i, 7) for i in range(1, 8)]


def test_bad_models_and_resolutions_raise_one_line_errors():
    with pytest.raises(ModelError, match="no points"):
        analyze_model(LoadedModel(path="e.xyz", format="xyz", vertices=np.zeros((0, 3)), faces=None), RES)
    nan = _cloud()
    nan.vertices[3, 1] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        analyze_model(nan, RES)
    with pytest.raises(ValidationError, match="overlap 0.3 mm must be greater than 0 and less than the layer"):
        Resolution(layer_height_mm=0.2, xy_mm=0.4, overlap_mm=0.3)  # a Resolution checks itself
    with pytest.raises(ResolutionError, match="homology"):
        analyze_model(_cloud(), RES, homology="gudhi")
