"""Every model of the real corpus through `gatekeeper analyze`, and ripser == euler on each.

Each model runs at a resolution relative to its own size (about 40 cells across its largest
extent), so the whole corpus stays quick. Rows the manifest marks `reject` (broken files) must
give exit 2 with one line naming the file; vertex-only PLY files are point clouds, which
gatekeeper reads (issue 2), so the manifest's mesh-centric `reject` does not apply to them.
For every readable model the holes of every Mapper node must be the same with
`--homology ripser` (the paper's way) as with the linear-time Euler path.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from gatekeeper.analysis import analyze_model
from gatekeeper.cli import main
from gatekeeper.errors import GatekeeperError
from gatekeeper.models.load import load_model
from gatekeeper.results import Resolution

pytestmark = pytest.mark.corpus
CELLS_ACROSS = 40


def _is_broken(row: dict) -> bool:
    return row["suggested_verdict"] == "reject" and row["category"] != "point-cloud"


def _extent(row: dict) -> float:
    sizes = [float(row[k]) for k in ("bbox_x", "bbox_y", "bbox_z") if row[k]]
    return max(sizes) if sizes else 0.0


def _holes_per_node(graph) -> dict:
    return {node: int(data["holes"]) for node, data in graph.nodes(data=True)}


def _topology(model, res, homology):
    """The topology of the model, also for one held as flat (its layer still has holes to count)."""
    outcome = analyze_model(model, res, homology=homology)
    if outcome.topology is not None:
        return outcome.topology
    from gatekeeper.analysis import _make_source
    from gatekeeper.topology.pipeline import LayerGrid, run_topology

    placed = outcome.model
    grid = LayerGrid.covering(np.stack([placed.vertices.min(axis=0), placed.vertices.max(axis=0)]),
                              res.xy_mm, res.layer_height_mm, res.overlap_mm)
    source, inside, _, _ = _make_source(placed, res, grid)
    return run_topology(source, grid, inside=inside, homology=homology)


def test_broken_files_exit_2_with_one_line_naming_the_file(corpus_dir, corpus_manifest, capsys):
    broken = [row for row in corpus_manifest if _is_broken(row)]
    assert len(broken) >= 5
    for row in broken:
        code = main(["analyze", str(corpus_dir / row["file"]), "--layer-height", "1", "--xy-resolution", "1"])
        out, err = capsys.readouterr()
        assert code == 2, (row["file"], out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and row["file"] in lines[0] and "Traceback" not in err, (row["file"], err)


def test_every_readable_model_analyses_through_the_cli(corpus_dir, corpus_manifest, capsys):
    """Exit 0 or 1 with a JSON report; models under 1 mm (files in metres) are held as such."""
    readable = [row for row in corpus_manifest if not _is_broken(row)]
    assert len(readable) >= 35
    for row in readable:
        extent = _extent(row) or 1.0
        cell = max(extent / CELLS_ACROSS, 1e-3)
        code = main(["analyze", str(corpus_dir / row["file"]), "--json", "--xy-resolution", f"{cell:.6g}",
                     "--layer-height", f"{max(cell, 0.01):.6g}"])
        out, err = capsys.readouterr()
        assert code in (0, 1), (row["file"], err)
        rep = json.loads(out)
        assert rep["verdict"]["decision"] == ("release" if code == 0 else "hold")
        assert rep["model"]["path"].endswith(row["file"])
        if extent < 1.0:
            assert code == 1 and "under 1 mm" in rep["verdict"]["reasons"][0], row["file"]
        elif rep["layers"]:
            if row["n_faces"] and int(row["n_faces"] or 0) > 0:
                assert rep["model"]["faces"] is not None
            assert rep["filled"]["nodes"] > 0


def test_ripser_and_euler_give_identical_holes_on_every_model(corpus_dir, corpus_manifest):
    """Every readable model, both ways; all differences and crashes are collected, then reported."""
    checked, with_holes, problems = 0, 0, []
    for row in corpus_manifest:
        if _is_broken(row):
            continue
        try:
            model = load_model(corpus_dir / row["file"])
        except GatekeeperError as exc:  # a readable row the loader refuses is a loader bug: say which
            problems.append(f"{row['file']}: {exc}")
            continue
        # Scale every model to 40 mm and run at 1 mm: the same ~40 cells across whatever its units.
        size = np.ptp(model.vertices, axis=0).max()
        scaled = dataclasses.replace(model, vertices=model.vertices * (CELLS_ACROSS / size))
        res = Resolution(layer_height_mm=1.0, xy_mm=1.0, overlap_mm=0.5)
        try:
            fast, slow = (_topology(scaled, res, homology) for homology in ("euler", "ripser"))
        except Exception as exc:  # noqa: BLE001 - collected with the file's name, reported below
            problems.append(f"{row['file']}: {type(exc).__name__}: {exc}")
            continue
        for view in ("filled_graph", "solid_graph"):
            a, b = _holes_per_node(getattr(fast, view)), _holes_per_node(getattr(slow, view))
            if a != b:
                diff = {k: (a.get(k), b.get(k)) for k in set(a) | set(b) if a.get(k) != b.get(k)}
                problems.append(f"{row['file']} {view}: euler and ripser differ at {diff}")
        checked += 1
        with_holes += any(_holes_per_node(fast.filled_graph).values())
    assert not problems, "\n".join(problems)
    assert checked >= 35 and with_holes >= 10
