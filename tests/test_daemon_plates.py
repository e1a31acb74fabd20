"""A plate with a leaky object through the daemon: real queue folder, watchdog, SQLite, the worker
process, and the simulated Marlin printer (CANCEL_OBJECTS: it runs M486) on a pty and on sim://.

The plate is real PrusaSlicer output (tests/plate_slicing.py) with the box's wall cut open: it
is held naming the box; released by a person with --skip-object, or by itself with
``[objects] skip_held``, it prints without the box: the simulator lays nothing where the box is.
"""

from __future__ import annotations

import json

import pytest

import plate_slicing
from gatekeeper.config import ObjectSettings
from test_daemon_helpers import drop, job_lines, make_config, new_sim, pty_simulator, run_once, write_config_file

CANCELS = ObjectSettings(firmware_cancels=True)  # the simulated Marlin is built with CANCEL_OBJECTS


@pytest.fixture(scope="module")
def leaky_plate(tmp_path_factory):
    reason = plate_slicing.missing("prusa-slicer")
    if reason:
        pytest.skip(reason)
    return plate_slicing.leaky(plate_slicing.prusa_plate(), tmp_path_factory.mktemp("plate") / "leaky.gcode")


def _laid(printer, box) -> int:
    x0, y0, x1, y1 = box
    xy = printer.motion.extruded_xy
    return sum(1 for x, y in zip(xy[0::2], xy[1::2]) if x0 <= x <= x1 and y0 <= y <= y1)


def _bracket(path):
    from gatekeeper.gcode.objects import read_labels

    return plate_slicing.object_extent(path.read_text(), read_labels(path), 0)


def test_held_plate_names_the_object_and_a_person_prints_it_without(tmp_path, leaky_plate, capsys):
    from gatekeeper.cli import main

    path, box = leaky_plate
    root = tmp_path / "queue"
    drop(root, "plate.gcode", path.read_bytes())
    with pty_simulator(clock_speed=1e5) as (printer, device):
        config = make_config(root, device, objects=CANCELS)
        job = run_once(config)[0]
        assert job.state == "held" and len(job.reasons) == 1, job.reasons
        assert job.reasons[0].startswith("object 'box.stl': watertight: air inside reaches the outside")
        assert job_lines(printer.executed) == []  # nothing of the plate reached the printer
        site = write_config_file(tmp_path / "gatekeeper.toml", root, objects={"firmware_cancels": True})
        release = ["jobs", "release", str(job.id), "--config", str(site), "--reason", "print the bracket"]
        assert main(release + ["--skip-object", "lid.stl"]) == 2
        assert "no object 'lid.stl' on this plate" in capsys.readouterr().err
        assert main(release + ["--skip-object", "box.stl"]) == 0
        job = run_once(config)[0]
    assert job.state == "awaiting_clear", job.reason
    assert job.skip_objects == ["box.stl"]
    released = [t for t in job.transitions if t.to_state == "ready"][-1]
    assert released.reason == "released without object(s) 'box.stl' by a person: print the bracket"
    # the probe (does the firmware run M486?), then the labels and the cancel the plate lacked
    assert [c for c in printer.executed if c.startswith("M486")][:4] == ["M486", "M486 T2", "M486 P1", "M486 S0"]
    assert printer.objects.cancelled == {1}
    assert _laid(printer, box) == 0 and _laid(printer, _bracket(path)) > 100
    assert job.last_acked == job.lines_total


def test_skip_held_prints_the_plate_without_its_held_object_by_itself(tmp_path, leaky_plate):
    path, box = leaky_plate
    printer, url = new_sim(clock_speed=1e5)
    root = tmp_path / "queue"
    drop(root, "plate.gcode", path.read_bytes())
    job = run_once(make_config(root, url, objects=ObjectSettings(skip_held=True, firmware_cancels=True)))[0]
    assert job.state == "awaiting_clear", job.reason
    assert job.decision == "release" and job.skip_objects == ["box.stl"]
    judged = [t for t in job.transitions if t.to_state == "ready"][-1]
    assert "without held object(s) 'box.stl'" in judged.reason
    assert any(w.startswith("object 'box.stl': watertight") for w in job.warnings)
    written = json.loads((root / job.reports["json"]).read_text())  # the job's own JSON report, per object
    assert [(o["name"], o["decision"]) for o in written["objects"]] == [("bracket.stl", "release"), ("box.stl", "hold")]
    assert _laid(printer, box) == 0 and _laid(printer, _bracket(path)) > 100


def test_without_m486_in_the_firmware_the_whole_plate_stays_held(tmp_path, leaky_plate, capsys):
    from gatekeeper.cli import main

    path, box = leaky_plate
    printer, url = new_sim(clock_speed=1e5)
    root = tmp_path / "queue"
    drop(root, "plate.gcode", path.read_bytes())
    # the profile the printer's M115 names (Ender-3 V2) has no cancel_objects: skip_held cannot skip
    config = make_config(root, url, objects=ObjectSettings(skip_held=True))
    job = run_once(config)[0]
    assert job.state == "held" and job.reasons[0].startswith("object 'box.stl'")
    assert any("firmware does not cancel objects" in w for w in job.warnings), job.warnings
    assert main(["jobs", "release", str(job.id), "--queue", str(root), "--skip-object", "box.stl",
                 "--reason", "print the bracket"]) == 2
    assert "the firmware does not cancel objects" in capsys.readouterr().err
    assert job_lines(printer.executed) == []


def test_a_firmware_that_answers_m486_unknown_gets_nothing(tmp_path, leaky_plate):
    """Configured as cancelling objects, but the printer (Klipper, no M486 macro) says it does not."""
    path, box = leaky_plate
    printer, url = new_sim(identity="klipper", clock_speed=1e5)
    root = tmp_path / "queue"
    drop(root, "plate.gcode", path.read_bytes())
    job = run_once(make_config(root, url, objects=ObjectSettings(skip_held=True, firmware_cancels=True)))[0]
    assert job.state == "held", job.reason
    assert "answered M486 with 'Unknown command'" in job.reason
    assert not any(c.startswith("G1") for c in printer.executed)


def test_an_sd_release_never_skips_an_object(tmp_path, leaky_plate, capsys):
    """An SD upload sends the file as it is, every object in it: the plate stays held whole."""
    from gatekeeper.cli import main

    path, _ = leaky_plate
    printer, url = new_sim(clock_speed=1e5)
    root = tmp_path / "queue"
    drop(root, "plate.gcode", path.read_bytes())
    job = run_once(make_config(root, url, printer={"release": "sd"},
                               objects=ObjectSettings(skip_held=True, firmware_cancels=True)))[0]
    assert job.state == "held" and job.skip_objects == []
    site = write_config_file(tmp_path / "gatekeeper.toml", root, printer={"release": "sd"},
                             objects={"firmware_cancels": True})
    assert main(["jobs", "release", str(job.id), "--config", str(site), "--skip-object", "box.stl",
                 "--reason", "print the bracket"]) == 2
    assert "objects are skipped in a stream only" in capsys.readouterr().err
    assert list(printer.sd.folder.iterdir()) == [] and job_lines(printer.executed) == []  # nothing uploaded


def test_the_http_api_releases_a_plate_without_an_object(tmp_path, leaky_plate):
    """POST /api/jobs/N/release {"reason", "skip_objects"}: the same control function as the CLI."""
    from http_helpers import call, wait_long, web_daemon
    from test_daemon_helpers import queue_jobs

    path, box = leaky_plate
    root = tmp_path / "queue"
    with web_daemon(root, objects=CANCELS) as (running, base, key):
        drop(root, "plate.gcode", path.read_bytes())
        job = wait_long(lambda: (jobs := queue_jobs(root)) and jobs[0].state == "held" and jobs[0], what="the plate held")
        auth, url = {"X-Api-Key": key}, f"/api/jobs/{job.id}/release"
        for bad, said in (({"skip_objects": "box.stl"}, "must be a list"), ({"skip_objects": ["lid.stl"]}, "no object 'lid.stl'")):
            refused = call(base, "POST", url, body={"reason": "print the bracket", **bad}, headers=auth)
            assert refused.status == 400 and said in refused.json()["error"], refused.body
        released = call(base, "POST", url, body={"reason": "print the bracket", "skip_objects": ["box.stl"]}, headers=auth)
        assert released.status == 200 and released.json()["skip_objects"] == ["box.stl"], released.body
        job = wait_long(lambda: (j := queue_jobs(root)[0]).state == "awaiting_clear" and j, what="the plate printed")
        printer = running.printer
    released_by = [t for t in job.transitions if t.to_state == "ready"][-1]
    assert released_by.actor == "key alice" and "without object(s) 'box.stl'" in released_by.reason
    assert _laid(printer, box) == 0 and _laid(printer, _bracket(path)) > 100
