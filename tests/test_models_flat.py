"""What cannot print is held: a lone triangle, a flat sheet, a closed mesh around no volume.

Each is held with one reason ("the model is flat: nothing to print") by `gatekeeper analyze`
and by the daemon, before any grid exists, and never called "sealed". Solids that only look
suspicious (an inverted body beside a normal one, a misoriented cube, a thin plate) are not.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from gatekeeper.cli import main
from gatekeeper.models.flatness import FLAT_REASON, flat_problem
from test_daemon_helpers import drop, make_config, new_sim, run_once
from test_models_load import CUBE_F, CUBE_V, _3mf

SHEET_V = np.array([[0, 0, 0], [10, 0, 0], [10, 20, 0], [0, 20, 0]], dtype=np.float64)
SHEET_F = np.array([[0, 1, 2], [0, 2, 3]])


def _double_sheet(offset, axis):
    """A 10 x 20 mm rectangle, both sides: every edge has its two opposite triangles (closed)."""
    v = np.roll(SHEET_V, axis, axis=1) + offset
    return v, np.vstack([SHEET_F, SHEET_F[:, ::-1]])


def _closed_zero_volume():
    """Two back-to-back sheets in different planes: closed and consistently wound, 0 mm^3, not planar."""
    (v1, f1), (v2, f2) = _double_sheet([0, 0, 0], 0), _double_sheet([0, 0, 5], 1)
    return np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])


def _off(vertices, faces) -> str:
    return (f"OFF\n{len(vertices)} {len(faces)} 0\n" + "".join(f"{x} {y} {z}\n" for x, y, z in vertices)
            + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces))


def _flat_files() -> dict[str, bytes | str]:
    return {
        "triangle.off": _off(np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0.0]]), np.array([[0, 1, 2]])),
        "sheet.3mf": _3mf({1: (SHEET_V, SHEET_F)}, [(1, None)]),
        "zero volume.off": _off(*_closed_zero_volume()),
    }


def test_the_three_kinds_are_flat_and_say_why():
    assert flat_problem(np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0.0]]), np.array([[0, 1, 2]])).endswith(
        "(every point lies in one plane)")
    assert "one plane" in flat_problem(SHEET_V, SHEET_F)
    assert flat_problem(*_closed_zero_volume()) == f"{FLAT_REASON} (the mesh is closed but encloses a volume of 0 mm^3)"
    squashed = CUBE_V * [1, 1, 0]  # a box pressed flat: closed, in one plane
    assert flat_problem(squashed, CUBE_F).startswith(FLAT_REASON)


def test_solids_are_not_flat():
    assert flat_problem(CUBE_V, CUBE_F) is None
    # two cubes, the second wound inside out: their signed volumes cancel, each body's does not
    twin = np.vstack([CUBE_V, CUBE_V + [50, 0, 0]])
    assert flat_problem(twin, np.vstack([CUBE_F, CUBE_F[:, ::-1] + len(CUBE_V)])) is None
    misoriented = CUBE_F.copy()
    misoriented[:6] = misoriented[:6, ::-1]  # half the faces flipped: the signed volume means nothing
    assert flat_problem(CUBE_V, misoriented) is None
    plate = CUBE_V * [1, 1, 0.001]  # 10 x 20 x 0.03 mm: thin, not flat
    assert flat_problem(plate, CUBE_F) is None
    # a point cloud: only the plane test applies
    assert flat_problem(SHEET_V, None).startswith(FLAT_REASON) and flat_problem(CUBE_V, None) is None


@pytest.mark.parametrize("name", list(_flat_files()))
def test_analyze_holds_each_kind_with_the_one_reason(tmp_path, capsys, name):
    path = tmp_path / name
    data = _flat_files()[name]
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    code = main(["analyze", str(path), "--json", "--layer-height", "0.2", "--xy-resolution", "0.4"])
    report = json.loads(capsys.readouterr().out)
    assert code == 1 and report["verdict"]["decision"] == "hold"
    assert len(report["verdict"]["reasons"]) == 1 and report["verdict"]["reasons"][0].startswith(FLAT_REASON)
    assert "sealed" not in json.dumps(report)


def test_the_daemon_holds_each_kind_and_sends_it_nowhere(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    for name, data in _flat_files().items():
        drop(root, name, data)
    jobs = run_once(make_config(root, port))
    assert sorted(j.name for j in jobs) == ["sheet", "triangle", "zero volume"]
    for job in jobs:
        assert job.state == "held", (job.name, job.state, job.reasons)
        assert any(r.startswith(FLAT_REASON) for r in job.reasons), (job.name, job.reasons)
        assert not any("sealed" in r for r in job.reasons + list(job.warnings or []))
    assert sorted(c for c in printer.executed if c.startswith("M117")) == [
        "M117 Held: sheet", "M117 Held: triangle", "M117 Held: zero volume"]


def test_a_sheet_in_a_tilted_plane_is_flat_too():
    turn = np.array([[1, 0, 0], [0, np.cos(0.7), -np.sin(0.7)], [0, np.sin(0.7), np.cos(0.7)]])  # 40 deg about x
    tilted = SHEET_V @ turn.T + [3, 4, 5]
    assert np.ptp(tilted[:, 2]) > 10 and flat_problem(tilted, SHEET_F).startswith(FLAT_REASON)


@pytest.mark.corpus
def test_the_corpus_files_held_as_flat_are_the_ones_the_manifest_measures_flat(corpus_dir, corpus_manifest):
    """Flat exactly where the manifest's bounding box has a zero extent; every other readable model has a volume."""
    from gatekeeper.errors import ModelError
    from gatekeeper.models.load import load_model

    flat, measured_flat = set(), set()
    for row in corpus_manifest:
        try:
            model = load_model(corpus_dir / row["file"])
        except ModelError:
            continue
        if flat_problem(model.vertices, model.faces) is not None:
            flat.add(row["file"])
        if any(row[k] != "" and float(row[k]) == 0 for k in ("bbox_x", "bbox_y", "bbox_z")):
            measured_flat.add(row["file"])
    assert flat == measured_flat and len(flat) == 5, (flat, measured_flat)


def test_signed_volumes_in_chunks_are_the_einsum_numbers(monkeypatch):
    # The chunked column products give each face exactly a . (b x c) / 6 with np.cross's
    # products, summed x, z, y (as numpy's einsum summed them before), whatever the chunk size.
    import gatekeeper.models.flatness as flatness

    rng = np.random.default_rng(3)
    vertices = rng.normal(size=(400, 3)) * 10.0 ** rng.uniform(-3, 3, (400, 1))
    faces = rng.integers(0, 400, (1000, 3))
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    cross = np.cross(b, c)
    expected = ((a[:, 0] * cross[:, 0] + a[:, 2] * cross[:, 2]) + a[:, 1] * cross[:, 1]) / 6
    for chunk in (7, 1000, 1 << 15):
        monkeypatch.setattr(flatness, "_CHUNK_FACES", chunk)
        np.testing.assert_array_equal(flatness._signed_volumes(vertices, faces), expected)
