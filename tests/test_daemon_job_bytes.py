"""The job owns its bytes: G-code changed after its analysis never reaches the printer.

Three ways a dropper can still reach a file after it was judged (issue 12, item 2): a hard link
kept outside the queue, the uploader's still-open descriptor, and writing the job's file in
place. Each is tried between the analysis and the stream: the queue is paused, the daemon
judges the job (ready), the bytes are changed, the queue is started and the daemon runs again
against the simulated printer, whose `executed` list is what the firmware ran.
"""

from __future__ import annotations

import os

import pytest

from gatekeeper.daemon import control
from gatekeeper.daemon.queue import Queue
from gatekeeper.samples import bracket_gcode
from test_daemon_helpers import assert_streamed_exactly_once, gcode_commands, job_lines, make_config, new_sim, run_once

GOOD = "\n".join(bracket_gcode()) + "\n"
EVIL = ["M500", "M104 S300", "G1 X900 Y900", "M112"]  # what the attacker wants the printer to run
TAMPERED = "\n".join(EVIL) + "\n" + GOOD


def _paused_queue(root):
    queue = Queue(root)
    control.pause_queue(queue, "judge first")
    return queue


def _judged_then_released(root, port, tamper, **config):
    """Judge with the queue paused, run `tamper(job)`, start the queue and let the daemon release."""
    queue = _paused_queue(root)
    cfg = make_config(root, port, **config)
    (job,) = run_once(cfg)
    assert job.state == "ready", job.reasons
    tamper(job)
    control.start_queue(queue, "go")
    queue.close()
    (job,) = run_once(cfg)
    return job


def _expected_commands(tmp_path):
    reference = tmp_path / "reference.gcode"
    reference.write_text(GOOD)
    return gcode_commands(reference)


def _linked_drop(tmp_path, name):
    """A G-code dropped as a hard link to a file its owner keeps outside the queue: (root, outside)."""
    root = tmp_path / "queue"
    (root / "incoming").mkdir(parents=True)
    outside = tmp_path / f"mine-{name}"
    outside.write_text(GOOD)
    os.link(outside, root / "incoming" / name)
    return root, outside


def test_a_hard_link_kept_outside_the_queue_cannot_change_what_is_streamed(tmp_path):
    printer, port = new_sim()
    root, outside = _linked_drop(tmp_path, "linked.gcode")

    def tamper(_job):
        with open(outside, "r+b") as fh:  # the same inode as the file that was dropped
            fh.write(TAMPERED.encode())

    job = _judged_then_released(root, port, tamper)
    assert job.state == "awaiting_clear", job.reasons
    assert not set(EVIL) & set(printer.executed)
    assert_streamed_exactly_once(printer.executed, _expected_commands(tmp_path))
    assert outside.read_text() == TAMPERED  # the dropper's file is theirs; the job's copy is the queue's


def test_the_uploaders_open_descriptor_cannot_change_what_is_streamed(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    incoming = root / "incoming"
    incoming.mkdir(parents=True)
    partial = incoming / "upload.gcode.part"
    fd = os.open(partial, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        os.write(fd, GOOD.encode())
        os.rename(partial, incoming / "upload.gcode")  # complete, as far as anyone can see

        def tamper(_job):
            os.pwrite(fd, TAMPERED.encode(), 0)

        job = _judged_then_released(root, port, tamper)
    finally:
        os.close(fd)
    assert job.state == "awaiting_clear", job.reasons
    assert not set(EVIL) & set(printer.executed)
    assert_streamed_exactly_once(printer.executed, _expected_commands(tmp_path))


@pytest.mark.parametrize("release", ["stream", "sd"])
def test_the_jobs_file_written_in_place_after_its_analysis_is_held_and_nothing_sent(tmp_path, release):
    printer, port = new_sim()
    root = tmp_path / "queue"
    (root / "incoming").mkdir(parents=True)
    (root / "incoming" / "inplace.gcode").write_text(GOOD)

    def tamper(job):
        path = root / job.folder / job.file("gcode").path
        os.chmod(path, 0o600)  # the job's copy is read-only; its owner can still change that
        with open(path, "r+b") as fh:
            fh.write(TAMPERED.encode())

    job = _judged_then_released(root, port, tamper, printer={"release": release})
    assert job.state == "held", (job.state, job.reasons)
    assert "changed after it was judged" in job.reason and "inplace.gcode" in job.reason
    assert job_lines(printer.executed) == []  # nothing of the job, not even the unchanged lines
    assert not [c for c in printer.executed if c.startswith(("M28", "M23", "M24"))]  # no upload, nothing started
    assert not list(printer.sd.folder.iterdir())


def test_the_job_folder_holds_a_copy_of_its_own_with_the_claimed_hash(tmp_path):
    printer, port = new_sim()
    root, outside = _linked_drop(tmp_path, "kept.gcode")
    queue = _paused_queue(root)
    (job,) = run_once(make_config(root, port))
    path = root / job.folder / job.file("gcode").path
    from gatekeeper.daemon.job_bytes import hash_file

    st, original = os.stat(path), os.stat(outside)
    assert st.st_ino != original.st_ino and st.st_nlink == 1 and (st.st_mode & 0o222) == 0
    assert job.file("gcode").sha256 == hash_file(path) == hash_file(outside)
    assert not (root / "incoming" / "kept.gcode").exists()  # the dropped name is gone from incoming/
    queue.close()


def test_a_file_changed_before_its_analysis_is_held_by_the_worker(tmp_path):
    from gatekeeper.daemon.job_bytes import copy_in
    from gatekeeper.daemon.worker import JudgeRequest, judge

    path = tmp_path / "job.gcode"
    digest, _size = copy_in(_write(tmp_path / "src.gcode", GOOD), path)
    os.chmod(path, 0o600)
    path.write_text(TAMPERED)
    result = judge(JudgeRequest(job_id=1, name="job", model_path=None, gcode_path=str(path),
                                reports_prefix=str(tmp_path / "r"), reports=[], sha256={str(path): digest}))
    assert result.decision == "hold" and "changed after it was claimed" in result.reasons[0]


def _write(path, text):
    path.write_text(text)
    return path


def test_snapshot_refuses_links_fifos_and_changed_bytes_and_never_blocks(tmp_path):
    from gatekeeper.daemon.job_bytes import BytesChanged, NotRegularFile, hash_file, open_regular, snapshot

    real = _write(tmp_path / "real.gcode", GOOD)
    digest = hash_file(real)
    link = tmp_path / "link.gcode"
    link.symlink_to(real)
    fifo = tmp_path / "fifo.gcode"
    os.mkfifo(fifo)  # nobody writes: a blocking open would wait forever
    with pytest.raises(NotRegularFile, match="symbolic link"):
        snapshot(link, digest)
    with pytest.raises(NotRegularFile, match="FIFO"):
        open_regular(fifo)
    with pytest.raises(BytesChanged):
        snapshot(real, "0" * 64)
    with pytest.raises(BytesChanged, match="never read"):
        snapshot(real, None)
    with snapshot(real, digest) as copy:
        real.write_text(TAMPERED)  # too late: the snapshot has no name and was checked
        assert copy.read() == GOOD.encode()
