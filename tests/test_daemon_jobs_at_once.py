"""Several analyses at once (`[analysis] jobs`): the cores and the memory bound them, jobs still
reach the printer one at a time in arrival order, and a dead worker fails only its own job.

The daemon runs for real (queue, journal, worker processes, simulated printer). Where a test
needs one analysis to last, it stops that worker process with SIGSTOP (a real signal, not a
sleep), so nothing here depends on the machine's speed.
"""

from __future__ import annotations

import logging
import os
import signal
import struct

import pytest
import trimesh

from gatekeeper.daemon import analysis_pool
from gatekeeper.daemon import analysis_memory
from gatekeeper.daemon.analysis_memory import BASE_MB, BYTES_PER_FACE, Estimate, estimate_mb, job_size, mem_available_mb
from gatekeeper.daemon.analysis_pool import AnalysisPool, Limits, _Running, machine_cores, plan_limits
from gatekeeper.daemon.worker import JudgeRequest
from gatekeeper.samples import bracket_gcode, good_bracket
from test_daemon_helpers import (DaemonThread, assert_streamed_exactly_once, drop, gcode_commands, job_lines, make_config,
                                 new_sim, queue_jobs, wait_for)

two_cores = pytest.mark.skipif(machine_cores() < 2, reason="two analyses at once need two cores")


# --- how many at once ----------------------------------------------------------------------------

def test_auto_is_one_analysis_per_core_and_workers_divide_the_cores():
    assert plan_limits("auto", None, 2) == Limits(2, None, 2, [])
    assert plan_limits("auto", None, 1).jobs == 1
    assert plan_limits("auto", 2, 4).jobs == 2  # 2 x 2 processes on 4 cores
    assert plan_limits("auto", 3, 4).jobs == 1
    assert plan_limits(3, 1, 4) == Limits(3, 1, 4, [])


def test_more_than_the_cores_is_lowered_with_one_line_saying_so():
    limits = plan_limits(4, 2, 2)
    assert (limits.jobs, limits.workers) == (1, 2)
    assert limits.notes == ["[analysis] jobs = 4 x workers = 2 needs 8 cores, this machine has 2: 1 analysis at once"]
    limits = plan_limits(2, 8, 4)
    assert (limits.jobs, limits.workers) == (1, 4)
    assert limits.notes[0] == "[analysis] workers = 8 but this machine has 4 cores: 4 per analysis"
    assert "2 analyses at once" in plan_limits(3, None, 2).notes[0]


def test_a_lone_job_gets_every_core_and_jobs_starting_together_share_them():
    pool = AnalysisPool(plan_limits("auto", None, 4), timeout_s=60, max_jobs=5)
    assert pool.share(waiting=1) == 4
    assert pool.share(waiting=2) == 2
    assert pool.share(waiting=9) == 1  # four analyses of one process each
    fixed = AnalysisPool(plan_limits(2, 2, 4), timeout_s=60, max_jobs=5)
    assert fixed.share(waiting=9) == 2  # `workers` as configured


# --- how much memory -----------------------------------------------------------------------------

def _box_stl(path, extent):
    box = trimesh.creation.box(extents=extent)
    box.apply_translation(-box.bounds[0])
    path.write_bytes(box.export(file_type="stl"))
    return path


def _request(model=None, gcode=None, **kw):
    return JudgeRequest(1, "job", str(model) if model else None, str(gcode) if gcode else None, "/nonexistent/r", **kw)


def test_the_estimate_reads_a_binary_stls_box_and_grows_with_the_cells(tmp_path):
    small = _box_stl(tmp_path / "small.stl", (20, 20, 10))
    wide = _box_stl(tmp_path / "wide.stl", (180, 150, 10))
    fdm = {"layer_height_mm": 0.2, "xy_mm": 0.4}
    resin = {"layer_height_mm": 0.05, "xy_mm": 0.05, "build_volume_mm": [200, 200, 200]}
    size = job_size(_request(small, cli_resolution=fdm))
    assert size.faces == 12 and size.cells == pytest.approx((20 / 0.4 + 2) * (20 / 0.4 + 2))
    assert estimate_mb(_request(small, cli_resolution=fdm)) < estimate_mb(_request(wide, cli_resolution=fdm))
    size_wide = job_size(_request(wide, cli_resolution=fdm))
    fine, coarse = (job_size(_request(wide, cli_resolution=r)).cells for r in (resin, fdm))
    assert fine / coarse == pytest.approx(64, rel=0.05)  # the cells of a layer at 0.05 mm against 0.4 mm
    assert estimate_mb(_request(wide, cli_resolution=resin), 2) > estimate_mb(_request(wide, cli_resolution=resin))
    tall = job_size(_request(wide, cli_resolution=fdm, up="y"))  # 180 x 10 on the bed
    assert tall.cells == pytest.approx((180 / 0.4 + 2) * (10 / 0.4 + 2))
    box = trimesh.creation.box(extents=(180, 150, 10))
    box.apply_translation(-box.bounds[0])
    for name, kind in (("wide.obj", "obj"), ("wide-ascii.stl", "stl_ascii")):  # text meshes: their vertex lines
        text = box.export(file_type=kind)
        (tmp_path / name).write_bytes(text.encode() if isinstance(text, str) else text)
        assert job_size(_request(tmp_path / name, cli_resolution=fdm)).cells == pytest.approx(size_wide.cells), name


def test_the_estimate_of_unreadable_or_compressed_files(tmp_path):
    broken = tmp_path / "broken.stl"
    broken.write_bytes(b"\x00" * 80 + struct.pack("<I", 1000) + b"short")  # says 1000 triangles, holds none
    assert job_size(_request(broken)).faces == pytest.approx(len(broken.read_bytes()) / BYTES_PER_FACE[".stl"])  # as text
    import gzip

    packed = tmp_path / "m.stl.gz"
    packed.write_bytes(gzip.compress(b"solid x\n" + b" " * 1_000_000))
    assert job_size(_request(packed)).faces == pytest.approx(1_000_008 / BYTES_PER_FACE[".stl"])  # the inflated size
    assert estimate_mb(_request(tmp_path / "gone.stl")) == BASE_MB


_FDM = {"layer_height_mm": 0.2, "xy_mm": 0.4}
_RESIN = {"layer_height_mm": 0.05, "xy_mm": 0.05}


def _bound_and_read(request, processes=1):
    return estimate_mb(request, processes, read=False), estimate_mb(request, processes)


def test_the_bound_from_the_file_sizes_is_never_below_the_read_estimate(tmp_path):
    import gzip

    wide = _box_stl(tmp_path / "wide.stl", (180, 150, 10))
    box = trimesh.creation.box(extents=(180, 150, 10))
    (tmp_path / "wide.obj").write_text(box.export(file_type="obj"))
    (tmp_path / "wide-ascii.stl").write_text(box.export(file_type="stl_ascii"))
    (tmp_path / "wide.stl.gz").write_bytes(gzip.compress(wide.read_bytes()))
    (tmp_path / "empty.stl").write_bytes(b"")
    gcode = tmp_path / "part.gcode"
    gcode.write_text("\n".join(bracket_gcode()) + "\n")
    for name in ("wide.stl", "wide.obj", "wide-ascii.stl", "wide.stl.gz", "empty.stl"):
        for resolution in (_FDM, _RESIN):
            for processes in (1, 2):
                bound, read = _bound_and_read(_request(tmp_path / name, gcode, cli_resolution=resolution), processes)
                assert bound >= read, (name, resolution, processes)
    bound, read = _bound_and_read(_request(wide, cli_resolution=_RESIN))
    assert bound > read  # the bed, not the part's footprint: the bound errs high


@pytest.mark.corpus
def test_the_bound_is_never_below_the_read_estimate_on_the_corpus(corpus_dir):
    for path in sorted(corpus_dir.iterdir()):
        if path.name == "manifest.csv":
            continue
        for resolution in (_FDM, _RESIN):
            bound, read = _bound_and_read(_request(path, cli_resolution=resolution))
            assert bound >= read, (path.name, resolution)


def test_the_files_are_read_only_when_the_bound_does_not_settle_a_start(tmp_path, monkeypatch):
    first, second = _box_stl(tmp_path / "first.stl", (180, 150, 10)), _box_stl(tmp_path / "second.stl", (20, 20, 10))
    reads = []
    real = analysis_memory._binary_stl
    monkeypatch.setattr(analysis_memory, "_binary_stl", lambda path, size: reads.append(path.name) or real(path, size))
    pool = AnalysisPool(plan_limits(2, None, 2), timeout_s=60, max_jobs=5)  # no worker process is started here
    running, candidate = (Estimate(_request(p, cli_resolution=_RESIN)) for p in (first, second))
    pool._running[0] = _Running(1, 1, running)  # as if `first` were being analysed (its worker holds nothing yet)
    for available, fits in ((1e9, True), (None, True)):
        monkeypatch.setattr(analysis_pool, "mem_available_mb", lambda available=available: available)
        assert pool.fits(candidate)[0] is fits
    assert reads == []  # plenty of memory (or none known): the sizes settled it
    spare = analysis_pool.RESERVE_MB + candidate.read() + running.read()
    assert sorted(reads) == ["first.stl", "second.stl"]
    assert candidate.bound + running.bound > spare  # the bounds alone would not fit...
    reads.clear()
    monkeypatch.setattr(analysis_pool, "mem_available_mb", lambda: spare)
    assert pool.fits(candidate)[0] is True  # ...the read estimates do
    monkeypatch.setattr(analysis_pool, "mem_available_mb", lambda: spare - 1)
    assert pool.fits(candidate)[0] is False
    assert reads == []  # each file was read once, above, and remembered


def test_a_2_gb_pi_runs_small_jobs_side_by_side_but_one_resin_job_at_a_time(tmp_path):
    """MemAvailable 1.5 GB: four FDM-size analyses fit together, a second resin-size one does not."""
    part = _box_stl(tmp_path / "part.stl", (120, 80, 40))
    fdm = estimate_mb(_request(part, cli_resolution={"layer_height_mm": 0.2, "xy_mm": 0.4}))
    resin = estimate_mb(_request(part, cli_resolution={"layer_height_mm": 0.05, "xy_mm": 0.05}))
    def side_by_side(estimate):  # how many start one after the other, each worker just started
        n = 1  # the first always starts (alone, as one worker always did)
        while n < 8 and analysis_pool.room_for(estimate, [(estimate, BASE_MB)] * n, 0.0, 1500.0):
            n += 1
        return n

    assert side_by_side(fdm) >= 4 and side_by_side(resin) < 4
    assert not analysis_pool.room_for(resin, [(resin, BASE_MB)] * side_by_side(resin), 0.0, 1500.0)
    assert analysis_pool.room_for(resin, [(resin, resin)], 0.0, 1500.0 + resin)  # once the first holds all it will


def test_mem_available_is_read_from_meminfo(tmp_path):
    assert mem_available_mb() > 0  # this machine's /proc/meminfo
    fake = tmp_path / "meminfo"
    fake.write_text("MemTotal:        2000000 kB\nMemFree:          100000 kB\nMemAvailable:    1536000 kB\n")
    assert mem_available_mb(str(fake)) == 1500.0
    assert mem_available_mb(str(tmp_path / "none")) is None


# --- the daemon ---------------------------------------------------------------------------------

def _pair(root, stem, shift):
    drop(root, f"{stem}.stl", good_bracket().export(file_type="stl"))
    return gcode_commands(drop(root, f"{stem}.gcode", "\n".join(bracket_gcode(origin_mm=(100.0 + shift, 100.0))) + "\n"))


def _worker_of(daemon, job_id):
    pool = daemon.pool
    slot = next(i for i, run in pool._running.items() if run.job_id == job_id)
    return pool.slots[slot].pid


def _state(root, job_id):
    return next((j for j in queue_jobs(root) if j.id == job_id), None)


@two_cores
def test_a_job_judged_early_waits_for_an_earlier_one_still_being_analysed(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    config = make_config(root, port, printer={"require_clear": False}, analysis={"jobs": 2})
    first, second = _pair(root, "first", 0), _pair(root, "second", 10)  # both there at start: they start together
    with DaemonThread(config) as running:
        wait_for(lambda: len(running.daemon.pool.running) == 2, what="two analyses at once")
        (one, two) = sorted(running.daemon.pool.running)
        assert [_state(root, i).name for i in (one, two)] == ["first", "second"]  # arrival order
        os.kill(_worker_of(running.daemon, one), signal.SIGSTOP)  # the first job's analysis lasts
        try:
            wait_for(lambda: _state(root, two).state == "ready", what="the second job to be judged")
            assert job_lines(printer.executed) == []  # judged, but the earlier job is still being analysed
            assert _state(root, one).state == "analysing"
        finally:
            os.kill(_worker_of(running.daemon, one), signal.SIGCONT)
        wait_for(lambda: all(j.state == "done" for j in queue_jobs(root)) and len(queue_jobs(root)) == 2, 60,
                 what="both jobs to print")
    assert job_lines(printer.executed) == first + second  # the first job first, each once, nothing between
    jobs = {j.id: j for j in queue_jobs(root)}
    ready_at = {i: next(t.at for t in jobs[i].transitions if t.to_state == "ready") for i in jobs}
    assert ready_at[two] < ready_at[one]  # the second was judged first and released second
    sent_at = next(t.at for t in jobs[two].transitions if t.to_state == "releasing")
    assert sent_at > max(t.at for t in jobs[one].transitions if t.to_state == "releasing")


@two_cores
def test_a_killed_worker_fails_only_its_own_job_and_the_other_analysis_goes_on(tmp_path):
    printer, port = new_sim()
    root = tmp_path / "queue"
    config = make_config(root, port, printer={"require_clear": False}, analysis={"jobs": 2})
    _pair(root, "doomed", 0)
    survivor = _pair(root, "survivor", 10)
    with DaemonThread(config) as running:
        wait_for(lambda: len(running.daemon.pool.running) == 2, what="two analyses at once")
        (doomed, other) = sorted(running.daemon.pool.running)
        assert [_state(root, i).name for i in (doomed, other)] == ["doomed", "survivor"]
        os.kill(_worker_of(running.daemon, doomed), signal.SIGKILL)
        wait_for(lambda: _state(root, other).state == "done", 60, what="the other job to print")
    jobs = {j.id: j for j in queue_jobs(root)}
    assert jobs[doomed].state == "failed"
    assert jobs[doomed].reason == "the analysis worker process died (exit code -9) while judging this job"
    assert jobs[other].decision == "release" and "died" not in (jobs[other].reason or "")
    assert_streamed_exactly_once(printer.executed, survivor)
    assert job_lines(printer.executed) == survivor  # nothing of the failed job


def test_a_job_that_does_not_fit_in_memory_waits_for_the_running_one(tmp_path, monkeypatch, caplog):
    # The machine's MemAvailable is the one value made up here: room for one small analysis at a time.
    monkeypatch.setattr(analysis_pool, "mem_available_mb", lambda: analysis_pool.RESERVE_MB + BASE_MB * 0.5)
    beside = []  # how many analyses were running as each one started
    submit = AnalysisPool.submit
    monkeypatch.setattr(AnalysisPool, "submit", lambda pool, *a: beside.append(len(pool.running)) or submit(pool, *a))
    printer, port = new_sim()
    root = tmp_path / "queue"
    config = make_config(root, port, printer={"require_clear": False}, analysis={"jobs": 2})
    caplog.set_level(logging.INFO, logger="gatekeeper.daemon")
    first, second = _pair(root, "first", 0), _pair(root, "second", 10)
    with DaemonThread(config):
        wait_for(lambda: len(queue_jobs(root)) == 2 and all(j.state == "done" for j in queue_jobs(root)), 60,
                 what="both jobs to print")
    assert beside == [0, 0]  # one analysis at a time: the second started once the first had ended
    assert job_lines(printer.executed) == first + second
    if machine_cores() >= 2:  # with one core the second never had a slot to wait in
        assert any("waits for memory" in r.getMessage() for r in caplog.records)


def test_a_config_asking_for_more_than_the_cores_is_lowered_with_a_warning(tmp_path, caplog):
    printer, port = new_sim()
    root = tmp_path / "queue"
    caplog.set_level(logging.WARNING, logger="gatekeeper.daemon")
    with DaemonThread(make_config(root, port, analysis={"jobs": 64})) as running:
        assert running.daemon.pool.limits.jobs == machine_cores()
    assert f"[analysis] jobs = 64 needs 64 cores, this machine has {machine_cores()}" in caplog.text


def test_a_workers_limit_caps_what_an_analysis_of_this_process_forks():
    from gatekeeper.topology.parallel import limit_workers, usable_workers

    try:
        limit_workers(1)
        assert usable_workers(None) == 1 and usable_workers(3) == 1
        limit_workers(2)
        assert usable_workers(3) == 2
    finally:
        limit_workers(None)
    assert usable_workers(3) == 3
