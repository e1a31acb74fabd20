"""A reader that leaves (`gatekeeper jobs list --json | head`) is not an error: no message, exit 141."""

from __future__ import annotations

import os
import subprocess
import sys

from gatekeeper.daemon.queue import Queue


def _queue_of_300_jobs(root) -> None:
    queue = Queue(root)
    for n in range(300):  # more JSON than a pipe buffer holds
        model = queue.incoming / f"part{n}.stl"
        model.write_text(f"solid p{n}\nendsolid p{n}\n")
        queue.submit([("model", model)], name=f"part{n}")
    queue.close()


def test_jobs_list_into_a_closed_pipe_says_nothing_and_exits_like_cat(tmp_path):
    _queue_of_300_jobs(tmp_path / "queue")
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the first byte
    try:
        done = subprocess.run([sys.executable, "-m", "gatekeeper", "jobs", "list", "--json", "--queue",
                               str(tmp_path / "queue")], stdout=write_end, stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(write_end)
    assert done.stderr.decode() == ""
    assert done.returncode == 141


def test_a_pipe_closed_after_the_first_lines_is_silent_too(tmp_path):
    _queue_of_300_jobs(tmp_path / "queue")
    shell = (f"{sys.executable} -m gatekeeper jobs list --json --queue {tmp_path / 'queue'} 2>{tmp_path / 'err'}"
             " | head -n 3; echo ${PIPESTATUS[0]}")
    out = subprocess.run(["bash", "-c", shell], capture_output=True, text=True, timeout=120).stdout.splitlines()
    assert out[0] == "[" and len(out) == 4 and out[-1] == "141"
    assert (tmp_path / "err").read_text() == ""
