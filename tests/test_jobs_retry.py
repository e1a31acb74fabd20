"""Mending a held job: `gatekeeper jobs retry N --units m ...` records the settings and re-judges.

The daemon runs for real (queue folders, SQLite journal, worker process, simulated printer);
the hold reasons name the retry command, and following it releases the job.
"""

from __future__ import annotations

import argparse

import pytest
import trimesh

from gatekeeper.cli import main
from gatekeeper.daemon.job_settings import JobSettings, add_retry_arguments, retry_hints, settings_from_args
from gatekeeper.daemon.queue import Queue
from gatekeeper.samples import island_block
from test_daemon_helpers import drop, make_config, new_sim, run_once


def _box_in_metres() -> bytes:
    """A 20 x 20 x 10 mm box written in metres: 0.02 units across, held as "under 1 mm"."""
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.01))
    box.apply_translation((0.01, 0.01, 0.005))
    return box.export(file_type="stl")


def _only_job(root):
    queue = Queue(root, create=False)
    try:
        (job,) = queue.jobs(transitions=True)
        return job
    finally:
        queue.close()


def test_a_job_held_for_units_is_released_after_retry_with_units_m(tmp_path, capsys):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "bracket in m.stl", _box_in_metres())
    config = make_config(root, port)
    (held,) = run_once(config)
    assert held.state == "held" and "under 1 mm" in held.reasons[0]
    assert f"to fix: gatekeeper jobs retry {held.id} --units m" in held.reasons[0], held.reasons

    assert main(["jobs", "retry", str(held.id), "--units", "m", "--queue", str(root)]) == 0
    assert "queued" in capsys.readouterr().out
    queued = _only_job(root)
    assert queued.state == "queued" and queued.settings == JobSettings(units="m")
    assert queued.transitions[-1].reason == "retried by a person with --units m"

    (job,) = run_once(config)
    assert job.state == "released" and job.decision == "release", job.reasons
    assert job.settings.units == "m"
    assert any("converted from m to mm" in n for n in _report_notes(root, job))
    assert main(["jobs", "show", str(job.id), "--queue", str(root)]) == 0
    assert "settings: --units m" in capsys.readouterr().out


def _report_notes(root, job):
    import json

    return json.loads((root / job.reports["json"]).read_text())["model"]["notes"]


def test_an_island_names_supports_and_a_second_retry_keeps_the_first_settings(tmp_path, capsys):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "island.stl", island_block().export(file_type="stl"))
    config = make_config(root, port)
    (held,) = run_once(config)
    assert held.state == "held"
    assert any(r.endswith(f"to fix: gatekeeper jobs retry {held.id} --supports") for r in held.reasons), held.reasons
    assert main(["jobs", "retry", str(held.id), "--up", "z", "--queue", str(root)]) == 0
    (again,) = run_once(config)
    assert again.state == "held" and again.settings == JobSettings(up="z")  # a new, real reason: still mid-air
    assert main(["jobs", "retry", str(held.id), "--supports", "--reason", "printed on a raft",
                 "--queue", str(root)]) == 0
    (job,) = run_once(config)
    assert job.state == "released" and job.settings == JobSettings(up="z", supports=True)
    assert any(w.startswith("no islands:") and "mid-air" in w for w in job.warnings), job.warnings
    retried = [t.reason for t in job.transitions if t.reason.startswith("retried")]
    assert retried == ["retried by a person with --up z",
                       "retried by a person with --supports: printed on a raft"]


def test_scale_to_height_fixes_a_file_in_metres_too(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "tiny.stl", _box_in_metres())
    config = make_config(root, port)
    (held,) = run_once(config)
    assert main(["jobs", "retry", str(held.id), "--scale-to-height", "10", "--queue", str(root)]) == 0
    (job,) = run_once(config)
    assert job.state == "released" and job.resolution is not None
    assert any("to 10 mm high" in n for n in _report_notes(root, job))


def test_a_retry_whose_profile_or_rules_cannot_load_is_refused_and_the_job_stays(tmp_path, capsys):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "tiny.stl", _box_in_metres())
    (held,) = run_once(make_config(root, port))
    capsys.readouterr()
    for flags, words in ((["--profile", "no-such-printer"], "no-such-printer"),
                         (["--rules", str(tmp_path / "missing.toml")], "missing.toml"),
                         (["--scale-to-height", "-3"], "--scale-to-height"),
                         (["--units", "furlong"], "furlong")):
        with pytest.raises(SystemExit) if flags[0] == "--units" else _no_raise():
            code = main(["jobs", "retry", str(held.id), *flags, "--queue", str(root)])
            assert code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert words in err[-1], (flags, err)
        assert _only_job(root).state == "held" and _only_job(root).settings is None
    assert main(["jobs", "hold", str(held.id), "--units", "m", "--queue", str(root)]) == 2
    assert "apply to `gatekeeper jobs retry`" in capsys.readouterr().err


class _no_raise:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_settings_flags_parse_into_the_one_typed_object():
    parser = argparse.ArgumentParser()
    add_retry_arguments(parser)
    args = parser.parse_args(["--units", "inch", "--no-supports", "--scale-to-height", "25"])
    settings = settings_from_args(args)
    assert settings == JobSettings(units="inch", supports=False, scale_to_height_mm=25.0)
    assert settings.flags() == "--units inch --scale-to-height 25 --no-supports"
    assert JobSettings(profile="prusa-mk4").over(settings) == settings.model_copy(update={"profile": "prusa-mk4"})
    assert settings_from_args(parser.parse_args([])).flags() == ""


def test_retry_hints_name_the_flags_each_reason_asks_for():
    reasons = ["the model is 300.0 x 10.0 x 10.0 mm, larger than the build volume 250.0 x 210.0 x 220.0 mm: "
               "is the file in another unit (--units) or meant to be scaled (--scale-to-height)?",
               "air inside reaches the outside at layer 3 (z 0.6 mm) near x 12.4, y 8.0"]
    hinted = retry_hints(reasons, 4)
    assert hinted[0].endswith("to fix: gatekeeper jobs retry 4 --units UNIT (or --scale-to-height MM)")
    assert hinted[1] == reasons[1]  # a leak is not mended by a setting
