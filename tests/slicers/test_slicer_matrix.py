"""Real slicers' G-code of sound models is released: zero false holds (issue 13, item 5).

Each (model, configuration) pair of tests/slicers/matrix.toml is sliced by the real slicer
(prusa-slicer, CuraEngine, slic3r; cached, see slicing.py) and judged by ``gatekeeper
analyze`` at the printer's settings. A sound model's G-code must be released; a model with a
real defect must still be held. The pairs listed under ``ci`` run by default; the rest are
marked ``slicer_matrix`` and run with ``pytest --slicer-matrix`` (docs/slicers.md).
"""

from __future__ import annotations

import pytest

import slicing
from programs import unavailable

MATRIX = slicing.load_matrix()
MESH_RESOLUTION = (0.2, 0.4)  # layer height, xy (mm): the slicing settings the models are checked at


def _marks(model: slicing.Model, in_ci: bool) -> list:
    marks = [] if in_ci else [pytest.mark.slicer_matrix]
    return marks + ([pytest.mark.corpus] if model.source.startswith("corpus:") else [])


def _pairs():
    for model, config in MATRIX.pairs():
        yield pytest.param(model, config, id=f"{model.name}/{config.name}",
                           marks=_marks(model, (model.name, config.name) in MATRIX.ci))


def _models():
    ci_models = {name for name, _ in MATRIX.ci}
    for model in MATRIX.models.values():
        yield pytest.param(model, id=model.name, marks=_marks(model, model.name in ci_models))


@pytest.fixture
def source(request, model: slicing.Model):
    """Makes a corpus model's test fail or skip as the corpus tests do when the corpus is absent."""
    if model.source.startswith("corpus:"):
        request.getfixturevalue("corpus_dir")
    return model


@pytest.mark.parametrize("model", list(_models()))
def test_fitted_mesh_has_the_expected_verdict(model, source):
    """The model itself, fitted to the beds, is sound (or, for a defect model, held) at 0.2 / 0.4 mm."""
    verdict = slicing.analyze(slicing.fitted_mesh(model), resolution=MESH_RESOLUTION)
    assert verdict.decision == model.expect, f"mesh {model.name}: expected {model.expect}: {verdict.line}"


@pytest.mark.parametrize("model,config", list(_pairs()))
def test_sliced_gcode_has_the_models_verdict(model, config, source):
    reason = slicing.missing(config)
    if reason:
        unavailable(reason)
    path = slicing.slice_model(model, config)
    verdict = slicing.analyze(path, profile=config.profile, supports=config.supports)
    expect = MATRIX.expect(model, config)
    assert verdict.decision == expect, (
        f"{model.name} sliced with {config.name} ({path}): expected {expect}, got {verdict.line}")


def _unsound():
    for (name, config), resolution in MATRIX.unsound.items():
        model = MATRIX.models[name]
        yield pytest.param(model, resolution, id=f"{name}/{config}", marks=_marks(model, False))


@pytest.mark.parametrize("model,resolution", list(_unsound()))
def test_a_pair_skipped_as_unsound_has_its_mesh_held_at_those_settings(model, resolution, source):
    """A model is sound for a configuration only if its mesh is released at the slicing settings."""
    verdict = slicing.analyze(slicing.fitted_mesh(model), resolution=resolution)
    assert verdict.decision == "hold", f"mesh {model.name} at {resolution}: {verdict.line}"


def test_every_ci_pair_is_in_the_matrix():
    pairs = {(m.name, c.name) for m, c in MATRIX.pairs()}
    assert MATRIX.ci and set(MATRIX.ci) <= pairs


@pytest.mark.corpus
def test_every_corpus_model_the_manifest_calls_sound_is_in_the_matrix_or_excluded_with_a_reason(corpus_manifest):
    sound = {row["file"] for row in corpus_manifest if row["suggested_verdict"] == "release"}
    listed = {m.source.partition(":")[2] for m in MATRIX.models.values() if m.source.startswith("corpus:")}
    assert sound == listed | set(MATRIX.excluded), sorted(sound ^ (listed | set(MATRIX.excluded)))
    assert all(reason.strip() for reason in MATRIX.excluded.values())
