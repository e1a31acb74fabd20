"""A file name whose bytes are not UTF-8 becomes a held job with its bytes kept (issue 12, item 6)."""

from __future__ import annotations

import logging
import os

from gatekeeper.samples import good_bracket
from test_daemon_helpers import job_lines, make_config, new_sim, run_once


def test_a_name_with_non_utf8_bytes_is_held_with_its_bytes_kept_and_leaves_incoming(tmp_path, caplog):
    printer, port = new_sim()
    root = tmp_path / "queue"
    incoming = root / "incoming"
    incoming.mkdir(parents=True)
    data = good_bracket().export(file_type="stl")
    raw = b"\xff\xfe.stl"
    with open(os.path.join(os.fsencode(incoming), raw), "wb") as fh:
        fh.write(data)
    with caplog.at_level(logging.INFO):
        (job,) = run_once(make_config(root, port))
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR], [r.getMessage() for r in caplog.records]
    assert job.state == "held" and "not valid UTF-8" in job.reason and r"\xff\xfe.stl" in job.reason
    entry = job.file("model")
    assert bytes.fromhex(entry.raw_name) == raw and entry.name == r"\xff\xfe.stl"
    assert os.listdir(os.fsencode(incoming)) == []  # not left behind in incoming/
    assert (root / job.folder / entry.path).read_bytes() == data  # nothing lost
    assert job_lines(printer.executed) == []
