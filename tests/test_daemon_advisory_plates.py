"""Advisory mode and plates judged per object (issue 15 items 2 and 3) through the daemon.

The plate is real PrusaSlicer output (tests/plate_slicing.py: a bracket and a box, the box's wall cut
open). Advisory mode prints the whole plate, box included (it releases whatever the verdict; skipping
objects is enforcing), and the would-hold names the box; enforce mode with ``[objects] skip_held``
prints it without the box, and `jobs stats` counts that as held, not as a would-hold.
"""

from __future__ import annotations

import json

import pytest

from gatekeeper.cli import main
from gatekeeper.config import ObjectSettings, PolicySettings
from test_daemon_helpers import drop, make_config, new_sim, run_once
from test_daemon_plates import _laid, leaky_plate  # noqa: F401 - leaky_plate is the fixture

SKIP = ObjectSettings(skip_held=True, firmware_cancels=True)  # the simulated Marlin is built with CANCEL_OBJECTS


def _stats(root, capsys) -> dict:
    capsys.readouterr()
    assert main(["jobs", "stats", "--queue", str(root), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("mode", ["advisory", "enforce"])
def test_a_leaky_plate_with_skip_held(tmp_path, leaky_plate, mode, capsys):
    path, box = leaky_plate
    printer, url = new_sim(clock_speed=1e5)
    root = tmp_path / "queue"
    drop(root, "plate.gcode", path.read_bytes())
    job = run_once(make_config(root, url, objects=SKIP, policy=PolicySettings(mode=mode)))[0]
    assert job.state == "awaiting_clear", job.reason
    stats = _stats(root, capsys)
    watertight = next(r for r in stats["reasons"] if r["rule"] == "watertight")
    if mode == "advisory":
        assert job.skip_objects == [] and _laid(printer, box) > 100  # the whole plate, the leaky box too
        assert job.would_hold[0].startswith("object 'box.stl': watertight: air inside reaches the outside")
        assert (stats["would_hold"], stats["held"], watertight["would_hold"]) == (1, 0, 1)
    else:
        assert job.skip_objects == ["box.stl"] and job.would_hold == [] and _laid(printer, box) == 0
        assert (stats["would_hold"], stats["held"], watertight["held"]) == (0, 1, 1)
