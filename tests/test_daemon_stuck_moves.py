"""A state change whose folder cannot move (held/ not writable) is retried and blocks no other job (issue 12, item 7)."""

from __future__ import annotations

import os
import subprocess
from contextlib import contextmanager

from gatekeeper.daemon.queue import Queue
from gatekeeper.samples import bracket_gcode, leaky_box
from test_daemon_helpers import (
    DaemonThread,
    assert_streamed_exactly_once,
    drop,
    gcode_commands,
    make_config,
    new_sim,
    queue_jobs,
    wait_for,
)


@contextmanager
def unwritable(folder):
    """`folder` refuses new entries: mode 0555, or for root (whom modes do not stop) the immutable attribute."""
    if os.geteuid() == 0:
        subprocess.run(["chattr", "+i", str(folder)], check=True)
        undo = ["chattr", "-i", str(folder)]
    else:
        os.chmod(folder, 0o555)
        undo = None
    try:
        yield lambda: subprocess.run(undo, check=True) if undo else os.chmod(folder, 0o755)
    finally:
        if undo:
            subprocess.run(undo, check=False)
        else:
            os.chmod(folder, 0o755)


def _pending(root):
    """The journal's unfinished state changes, read with sqlite3 itself: {job id: target state}."""
    import sqlite3

    with sqlite3.connect(root / "journal.sqlite3") as db:
        return dict(db.execute("SELECT job_id, to_state FROM intents").fetchall())


def test_a_job_that_cannot_be_moved_to_held_is_retried_and_blocks_no_other_job(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    Queue(root).close()
    with unwritable(root / "held") as make_writable, DaemonThread(make_config(root, port)):
        drop(root, "leaky.stl", leaky_box().export(file_type="stl"))
        wait_for(lambda: "held" in _pending(root).values(), what="the leaky job's move to held/ to fail")
        (stuck,) = queue_jobs(root)
        assert stuck.state == "analysing" and _pending(root) == {stuck.id: "held"}
        commands = gcode_commands(drop(root, "good.gcode", "\n".join(bracket_gcode()) + "\n"))
        good = wait_for(lambda: next((j for j in queue_jobs(root) if j.name == "good" and j.state == "awaiting_clear"),
                                     None), timeout_s=60, what="the later good job to print")
        assert_streamed_exactly_once(printer.executed, commands)
        make_writable()
        held = wait_for(lambda: next((j for j in queue_jobs(root) if j.id == stuck.id and j.state == "held"), None),
                        what="the retried move to held/")
    assert held.folder.startswith("held/") and (root / held.folder).is_dir() and good.id > held.id
    assert any("leak" in r or "watertight" in r for r in held.reasons), held.reasons
    assert _pending(root) == {}
