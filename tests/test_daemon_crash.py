"""kill -9 and SIGTERM of a real daemon process (`python -m gatekeeper watch`) talking to the
simulated printer on a real pseudo-terminal that outlives it: nothing lost, nothing sent twice."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from gatekeeper.daemon.queue import FOLDER_OF_STATE
from gatekeeper.samples import bracket_gcode, good_bracket
from test_daemon_helpers import (assert_streamed_exactly_once, drop, gcode_commands, job_lines, pty_simulator, queue_jobs,
                                 start_watch, wait_for, write_config_file)

MAKE_SAFE = ["M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F600", "G90", "M84"]


@pytest.fixture
def pty_printer():
    with pty_simulator(line_time_s=0.002, clock_speed=2000.0) as served:
        yield served


def _config(tmp_path: Path, root: Path, **sections) -> Path:
    return write_config_file(tmp_path / "gatekeeper.toml", root, **sections)


def _at_once(jobs: int) -> None:
    if jobs > 1 and len(os.sched_getaffinity(0)) < jobs:
        pytest.skip(f"{jobs} analyses at once need {jobs} cores")


def _bracket_stl(k: int) -> bytes:
    """The bracket moved k mm: other bytes, so jobs k = 0, 1 are not merged as duplicates."""
    return good_bracket().apply_translation([float(k), 0.0, 0.0]).export(file_type="stl")


def _analysing(root: Path, jobs: int) -> bool:
    return (root / "journal.sqlite3").exists() and sum(j.state == "analysing" for j in queue_jobs(root)) == jobs


def _settle(printer, quiet_s: float = 0.3) -> None:
    """Wait until the printer has executed nothing new for `quiet_s`."""
    count, since = len(printer.executed), time.monotonic()
    while time.monotonic() - since < quiet_s:
        time.sleep(0.02)
        if len(printer.executed) != count:
            count, since = len(printer.executed), time.monotonic()


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except FileNotFoundError:  # a thread that ended while the tasks were listed
            continue
    return kids


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
    except FileNotFoundError:
        return True


def _assert_consistent(root: Path) -> None:
    jobs = queue_jobs(root)
    known = set()
    for job in jobs:
        assert job.folder.startswith(FOLDER_OF_STATE[job.state] + "/"), (job.state, job.folder)
        for entry in job.files:
            assert (root / job.folder / entry.path).is_file()
        known.add(job.folder)
    for base in ("work", "held", "released", "failed"):
        for folder in (root / base).iterdir():
            assert f"{base}/{folder.name}" in known, f"a folder the journal does not know: {folder}"
    assert not [p for p in (root / "incoming").iterdir() if not p.name.startswith(".")]


def _job(root: Path, state: str):
    return next((j for j in queue_jobs(root) if j.state == state), None) if (root / "journal.sqlite3").exists() else None


@pytest.mark.parametrize("jobs", [1, 2])
def test_kill_9_during_analysis_then_restart_analyses_it_again(tmp_path, pty_printer, jobs):
    _at_once(jobs)
    printer, device = pty_printer
    root = tmp_path / "queue"
    # several jobs: none waits for a clear bed, so each one's stream can be checked
    config = _config(tmp_path, root, analysis={"jobs": jobs}, printer={"reconnect_s": 0.3, "require_clear": jobs == 1})
    streams = []
    for k in range(jobs):
        drop(root, f"crash{k}.stl", _bracket_stl(k))
        gcode = "\n".join(bracket_gcode(origin_mm=(100.0 + 10 * k, 100.0))) + "\n"
        streams.append(gcode_commands(drop(root, f"crash{k}.gcode", gcode)))
    log = tmp_path / "daemon.log"
    proc = start_watch(config, device, log)
    try:
        # the journal says "analysing" as the job is handed over; its worker process may still be
        # starting (an extra worker starts on demand), so wait for both before the kill
        wait_for(lambda: _analysing(root, jobs) and len(_children(proc.pid)) >= jobs,
                 what=f"{jobs} job(s) to be analysing, each in a worker process")
        workers = _children(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert len(workers) >= jobs, "each analysis runs in a child process of its own"
    wait_for(lambda: all(_gone(w) for w in workers), 10, what="the workers to die with the daemon")
    assert job_lines(printer.executed) == []
    restarted = start_watch(config, device, log, "--once")
    assert restarted.wait(60 * jobs) == 0, log.read_text()  # a bound for a loaded machine, not a timing
    found = sorted(queue_jobs(root), key=lambda j: j.id)
    assert [j.name for j in found] == [f"crash{k}" for k in range(jobs)]
    for job in found:
        assert job.state == ("awaiting_clear" if jobs == 1 else "done"), (job.reason, log.read_text())
        assert any(t.reason.startswith("analysed again") for t in job.transitions)
        assert [t.to_state for t in job.transitions].count("analysing") == 2
    for commands in streams:
        assert_streamed_exactly_once(printer.executed, commands)
    assert job_lines(printer.executed) == sum(streams, [])  # one after the other, in arrival order
    _assert_consistent(root)


def test_kill_9_during_streaming_is_never_sent_again(tmp_path, pty_printer):
    printer, device = pty_printer
    root = tmp_path / "queue"
    config = _config(tmp_path, root)
    gcode = drop(root, "stream.gcode", "\n".join(bracket_gcode()) + "\n")
    commands = gcode_commands(gcode)
    log = tmp_path / "daemon.log"
    proc = start_watch(config, device, log)
    try:
        wait_for(lambda: (j := _job(root, "printing")) is not None and (j.last_acked or 0) > 200,
                 what="the stream to be under way")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    _settle(printer)  # the line in flight when the daemon died may still be executing
    before = job_lines(printer.executed)
    assert 200 < len(before) < len(commands) and before == commands[:len(before)]
    restarted = start_watch(config, device, log, "--once")
    assert restarted.wait(60) == 0, log.read_text()
    (job,) = queue_jobs(root)
    assert job.state == "interrupted" and job.reason.startswith(f"interrupted at line {job.last_acked}")
    assert "not sent again automatically" in job.reason
    assert 200 < job.last_acked <= len(before)  # the journal never claims more than the printer executed
    after = job_lines(printer.executed)
    assert after[:len(before)] == before
    assert after[len(before):] == MAKE_SAFE  # the printer was made safe first, and nothing of the job resent
    _assert_consistent(root)


def test_sigterm_during_a_stream_stops_after_the_acknowledged_line_and_makes_safe(tmp_path, pty_printer):
    printer, device = pty_printer
    root = tmp_path / "queue"
    config = _config(tmp_path, root)
    gcode = drop(root, "term.gcode", "\n".join(bracket_gcode()) + "\n")
    commands = gcode_commands(gcode)
    log = tmp_path / "daemon.log"
    proc = start_watch(config, device, log)
    try:
        wait_for(lambda: (j := _job(root, "printing")) is not None and (j.last_acked or 0) > 100,
                 what="the stream to be under way")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    (job,) = queue_jobs(root)
    assert job.state == "interrupted", job.reason
    n = job.last_acked
    assert f"interrupted at line {n} of {len(commands)}" in job.reason and "SIGTERM" in job.reason
    sent = job_lines(printer.executed)
    assert sent[:n] == commands[:n] and sent[n:] == MAKE_SAFE
    _assert_consistent(root)


@pytest.mark.parametrize("jobs", [1, 2])
def test_sigterm_during_analysis_leaves_the_job_queued_for_the_next_start(tmp_path, pty_printer, jobs):
    _at_once(jobs)
    printer, device = pty_printer
    root = tmp_path / "queue"
    config = _config(tmp_path, root, analysis={"jobs": jobs})
    for k in range(jobs):
        drop(root, f"later{k}.stl", _bracket_stl(k))
    log = tmp_path / "daemon.log"
    proc = start_watch(config, device, log)
    try:
        wait_for(lambda: _analysing(root, jobs), what=f"{jobs} job(s) to be analysing")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    found = queue_jobs(root)
    assert len(found) == jobs
    for job in found:
        assert job.state == "queued" and "SIGTERM" in job.reason and "analysed again" in job.reason
        assert [t.to_state for t in job.transitions][-2:] == ["analysing", "queued"]
        assert job.folder.startswith("work/") and (root / job.folder / f"{job.name}.stl").is_file()
    assert "stopping: the gatekeeper service stopped (SIGTERM)" in log.read_text()  # the log says why
    assert job_lines(printer.executed) == []
