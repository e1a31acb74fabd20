"""What `gatekeeper jobs release` may open and send (issue 12, items 4, 5, 12, and the job id of 13).

A job held for being a symbolic link or a FIFO was never read, so there is nothing of it to
send: the command refuses it, and the printer thread, should such a job reach `ready` anyway,
opens nothing (no link followed, no FIFO blocking it). A job never analysed is sent only when a
person says `--unchecked`, and the journal records it. Real queue, real daemon, simulated printer.
"""

from __future__ import annotations

import os
import threading

from gatekeeper.cli import main
from gatekeeper.daemon.queue import Queue
from gatekeeper.samples import bracket_gcode
from test_daemon_helpers import assert_streamed_exactly_once, gcode_commands, job_lines, make_config, new_sim, run_once

EVIL = "M500\nM104 S300\nG1 X900 Y900\n"


def _release(root, job_id, *extra):
    return main(["jobs", "release", str(job_id), "--queue", str(root), "--reason", "I checked it", *extra])


def _force_ready(root, job_id):
    """What an older `jobs release` did: the held job straight to ready, to be streamed."""
    queue = Queue(root)
    try:
        queue.transition(job_id, "ready", "released by a person: forced", expect={"held"}, override="release",
                         decision="release", release_mode="stream")
    finally:
        queue.close()


def test_a_job_held_for_being_a_symlink_is_never_opened_by_a_release(tmp_path, capsys):
    printer, port = new_sim()
    root = tmp_path / "queue"
    (root / "incoming").mkdir(parents=True)
    secret = tmp_path / "secret.gcode"
    secret.write_text(EVIL)
    (root / "incoming" / "link.gcode").symlink_to(secret)
    config = make_config(root, port)
    (job,) = run_once(config)
    assert job.state == "held" and "symbolic link" in job.reason
    assert _release(root, job.id) == 2
    err = capsys.readouterr().err
    assert "never read" in err and len(err.strip().splitlines()) == 1
    _force_ready(root, job.id)
    (job,) = run_once(config)
    assert job.state == "held" and "symbolic link" in job.reason, job.reasons
    assert job_lines(printer.executed) == []  # nothing of the link's target reached the printer


def _run_once_unblocking(config, fifo):
    """run_once; if it is still running after 60 s (blocked opening the FIFO), open the FIFO's other end."""
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("jobs", run_once(config)), daemon=True)
    thread.start()
    thread.join(60)
    blocked = thread.is_alive()
    if blocked:
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))  # the blocked reader gets EOF
        thread.join(60)
    return blocked, result.get("jobs")


def test_a_job_held_for_being_a_fifo_never_blocks_the_printer_thread(tmp_path, capsys):
    printer, port = new_sim()
    root = tmp_path / "queue"
    (root / "incoming").mkdir(parents=True)
    os.mkfifo(root / "incoming" / "pipe.gcode")
    config = make_config(root, port)
    (job,) = run_once(config)
    assert job.state == "held" and "not a regular file" in job.reason
    assert _release(root, job.id) == 2 and "never read" in capsys.readouterr().err
    _force_ready(root, job.id)
    blocked, jobs = _run_once_unblocking(config, root / job.folder / job.file("gcode").path)
    assert not blocked, "the printer thread blocked opening the FIFO"
    (job,) = jobs
    assert job.state == "held" and "FIFO" in job.reason, job.reasons
    assert job_lines(printer.executed) == []


def test_a_job_never_analysed_is_released_only_unchecked_and_the_journal_says_so(tmp_path, capsys):
    printer, port = new_sim()
    root = tmp_path / "queue"
    queue = Queue(root)
    dropped = queue.incoming / "early.gcode"
    dropped.write_text("\n".join(bracket_gcode()) + "\n")
    commands = gcode_commands(dropped)
    job, _ = queue.submit([("gcode", dropped)], name="early")
    queue.close()
    assert job.state == "queued"
    assert _release(root, job.id) == 2
    err = capsys.readouterr().err
    assert "not been analysed" in err and "--unchecked" in err
    assert _release(root, job.id, "--unchecked") == 0
    (job,) = run_once(make_config(root, port))
    assert job.override == "release-unchecked" and job.state == "awaiting_clear", job.reasons
    released = next(t for t in job.transitions if t.to_state == "ready")
    assert "UNCHECKED" in released.reason and released.actor.startswith("user")
    assert "analysing" not in [t.to_state for t in job.transitions]
    assert_streamed_exactly_once(printer.executed, commands)


def test_a_job_id_beyond_sqlite_integers_is_no_job_not_an_internal_error(tmp_path, capsys):
    Queue(tmp_path / "queue").close()
    assert main(["jobs", "show", "99999999999999999999", "--queue", str(tmp_path / "queue")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no job 99999999999999999999" in err and "internal error" not in err and len(err.splitlines()) == 1
