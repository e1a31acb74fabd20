"""Benchmark of the daemon's own costs, each against a baseline measured in the same run.

    python benchmarks/bench_daemon.py [--jobs 20] [--repeat 3] [--corpus DIR] [--only stream,jobs,queue,journal]

Prints, from one run on this machine:
- stream: G-code lines per second through the daemon (journal progress twice a second,
  state changes, the final M400) against `release_stream` called directly on the same
  simulated printer (sim://, clock 2000x so heating costs nothing): the daemon's overhead
  on a print;
- jobs: seconds from "dropped in incoming/" to "judged" for --jobs small models through
  `gatekeeper watch --once` in-process (watcher, journal, worker process, reports), against
  `judge()` called in a loop in this process on the same files (the analysis alone);
- queue: jobs per second through `gatekeeper watch --once` in-process for --queue-files real
  files (the corpus's readable ones, manifest.csv's suggested_verdict other than "reject",
  repeated with distinct bytes), judged 1 and 2 at once (`[analysis] jobs`), default
  resolution and reports, the runs interleaved 1, 2, 1, 2... (--repeat pairs) so drift on a
  shared machine reaches both: the ratio is what a second analysis slot gives on this
  machine. Each run prints its CPU seconds (the daemon's process, its workers, and the
  other processes of the machine) and the machine's idle core-seconds;
- journal: crash-consistent state changes per second (intent, folder rename, commit, all
  with synchronous=FULL) against bare SQLite INSERT + COMMIT of the same settings.
"""

from __future__ import annotations

import argparse
import csv
import os
import zipfile
import shutil
import sqlite3
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

__all__ = ["main"]


def _config(root: Path, port: str, jobs: int = 1):
    from gatekeeper.config import AnalysisSettings, DaemonConfig, PrinterSettings, ResolutionSettings, WatchSettings

    return DaemonConfig(queue=root, printer=PrinterSettings(port=port, require_clear=False),
                        resolution=ResolutionSettings(layer_height_mm=0.5, xy_mm=0.5),
                        watch=WatchSettings(settle_s=0.0, pairing_wait_s=0.2, poll_s=0.02),
                        analysis=AnalysisSettings(jobs=jobs))


def _sim():
    from gatekeeper.printer.simulator import VirtualPrinter, register_printer

    name = f"bench{uuid.uuid4().hex[:8]}"
    return register_printer(name, VirtualPrinter(clock_speed=2000.0)), f"sim://{name}"


def bench_stream(work: Path, repeat: int) -> tuple[float, float, int]:
    from gatekeeper.daemon.queue import Queue
    from gatekeeper.daemon.service import Daemon
    from gatekeeper.printer.jobs import read_gcode_commands, release_stream
    from gatekeeper.printer.link import PrinterLink
    from gatekeeper.samples import bracket_gcode

    text = "\n".join(bracket_gcode(layer_height_mm=0.2)) + "\n"
    gcode = work / "stream.gcode"
    gcode.write_text(text)
    lines = len(read_gcode_commands(gcode)) + 1
    direct, daemon = [], []
    for _ in range(repeat):
        _printer, port = _sim()
        with PrinterLink.open(port) as link:
            start = time.perf_counter()
            release_stream(link, gcode)
            direct.append(time.perf_counter() - start)
        root = work / f"q{uuid.uuid4().hex[:6]}"
        Queue(root).close()
        (root / "incoming" / "stream.gcode").write_text(text)
        _printer, port = _sim()
        Daemon(_config(root, port), once=True).run()
        job = Queue(root, create=False).jobs(transitions=True)[0]
        entered = {t.to_state: t.at for t in job.transitions}
        assert job.state == "done", job.reason
        daemon.append(entered["done"] - entered["printing"])
    return lines / min(direct), lines / min(daemon), lines


def bench_jobs(work: Path, count: int) -> tuple[float, float]:
    import trimesh

    from gatekeeper.daemon.queue import Queue
    from gatekeeper.daemon.service import Daemon
    from gatekeeper.daemon.worker import JudgeRequest, judge

    sources = work / "models"
    sources.mkdir()
    for i in range(count):
        box = trimesh.creation.box(extents=(10.0 + i, 8.0, 5.0))
        box.apply_translation(-box.bounds[0])
        (sources / f"m{i}.stl").write_bytes(box.export(file_type="stl"))
    start = time.perf_counter()
    for i, path in enumerate(sorted(sources.iterdir())):
        judge(JudgeRequest(i, path.stem, str(path), None, str(work / "reports-direct" / path.stem),
                           cli_resolution={"layer_height_mm": 0.5, "xy_mm": 0.5}))
    direct = time.perf_counter() - start
    root = work / "qjobs"
    Queue(root).close()
    for path in sources.iterdir():
        shutil.copy(path, root / "incoming" / path.name)
    _printer, port = _sim()
    start = time.perf_counter()
    Daemon(_config(root, port), once=True).run()
    through = time.perf_counter() - start
    jobs = Queue(root, create=False).jobs()
    assert len(jobs) == count and all(j.state == "released" for j in jobs), [j.state for j in jobs]
    return direct, through


def readable_corpus(corpus: Path) -> list[Path]:
    """The corpus files manifest.csv does not expect to be rejected as unreadable (non-empty, suggested_verdict != reject)."""
    with open(corpus / "manifest.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return [corpus / r["file"] for r in rows if r["suggested_verdict"] != "reject" and int(r["bytes"] or 0) > 0]


def distinct_copy(source: Path, target: Path, k: int) -> None:
    """`source` as `target` with bytes of its own (a tag where the format ignores it), so no copy merges with another."""
    data, tag = source.read_bytes(), f"copy {k}"
    suffix = source.suffix.lower()
    if suffix == ".3mf":
        target.write_bytes(data)
        with zipfile.ZipFile(target, "a") as archive:
            archive.comment = tag.encode()
        return
    if suffix == ".stl" and len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little"):
        data = data[:60] + tag.encode().ljust(20)[:20] + data[80:]  # a binary STL header's free text
    elif suffix == ".ply":
        data = data.replace(b"\n", f"\ncomment {tag}\n".encode(), 1)  # after "ply"
    elif suffix in (".obj", ".off"):
        data = data.rstrip(b"\r\n") + f"\n# {tag}\n".encode()
    else:  # ASCII STL: trailing blank lines
        data = data + b"\n" * (k + 1)
    target.write_bytes(data)


def bench_queue(work: Path, corpus: Path, count: int, at_once: int) -> tuple[dict[str, int], "QueueRun"]:
    """`count` corpus copies through a daemon judging `at_once` jobs at a time: the final states
    (state -> jobs) and the run's times."""
    import resource

    from gatekeeper.config import AnalysisSettings, DaemonConfig, PrinterSettings, WatchSettings
    from gatekeeper.daemon.queue import Queue
    from gatekeeper.daemon.service import Daemon

    files = readable_corpus(corpus)
    root = work / f"queue{at_once}"
    Queue(root).close()
    for k in range(count):
        source = files[k % len(files)]
        distinct_copy(source, root / "incoming" / f"{k:03d}-{source.name}", k)
    _printer, port = _sim()
    config = DaemonConfig(queue=root, printer=PrinterSettings(port=port), watch=WatchSettings(settle_s=0.0),
                          analysis=AnalysisSettings(jobs=at_once))  # otherwise the defaults users have
    cpu = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    machine = _machine_cpu()
    start = time.perf_counter()
    Daemon(config, once=True).run()
    seconds = time.perf_counter() - start
    machine = [after - before for after, before in zip(_machine_cpu(), machine)]
    used = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    main_cpu, workers_cpu = ((u.ru_utime + u.ru_stime) - (c.ru_utime + c.ru_stime) for u, c in zip(used, cpu))
    jobs = Queue(root, create=False).jobs(transitions=True)
    assert len(jobs) == count, f"{len(jobs)} jobs from {count} files: some merged or were lost"
    _same_verdict_for_every_copy(jobs, len(files))
    states: dict[str, int] = {}
    for job in jobs:
        states[job.state] = states.get(job.state, 0) + 1
    others = max(0.0, machine[0] - main_cpu - workers_cpu)
    return states, QueueRun(seconds, main_cpu, workers_cpu, others, machine[1], _mean_running(jobs))


@dataclass
class QueueRun:
    """One queue run: wall seconds; CPU seconds of the daemon's process, its workers and the rest
    of the machine; the machine's idle core-seconds; analyses running, mean (journal times)."""

    seconds: float
    main_cpu: float
    workers_cpu: float
    others_cpu: float
    idle_s: float
    running: float


def _machine_cpu() -> tuple[float, float]:
    """(busy, idle) core-seconds of the whole machine since boot (/proc/stat; zeros where there is none)."""
    try:
        ticks = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:8]]
    except (OSError, ValueError):
        return 0.0, 0.0
    hz = os.sysconf("SC_CLK_TCK")
    idle = ticks[3] + ticks[4]  # idle + iowait
    return (sum(ticks) - idle) / hz, idle / hz


def _mean_running(jobs) -> float:
    """Analyses running at once, averaged over the time from the first start to the last end (journal times)."""
    spans = []
    for job in jobs:
        moves = job.transitions
        for k, t in enumerate(moves):
            if t.to_state == "analysing" and k + 1 < len(moves):
                spans.append((t.at, moves[k + 1].at))
    if not spans:
        return 0.0
    busy = sum(end - start for start, end in spans)
    return busy / (max(e for _, e in spans) - min(s for s, _ in spans))


def _same_verdict_for_every_copy(jobs, sources: int) -> None:
    """The copies of one file are judged alike: the tag that makes their bytes differ changed nothing."""
    by_source: dict[int, set] = {}
    for job in jobs:
        by_source.setdefault(int(job.name[:3]) % sources, set()).add((job.state, job.decision))
    odd = {k: v for k, v in by_source.items() if len(v) > 1}
    assert not odd, f"copies of one file judged differently: {odd}"


def bench_journal(work: Path, count: int = 300) -> tuple[float, float]:
    from gatekeeper.daemon.queue import Queue

    root = work / "qjournal"
    queue = Queue(root)
    for i in range(count):
        (root / "incoming" / f"f{i}.stl").write_text(str(i))
    ids = [queue.submit([("model", root / "incoming" / f"f{i}.stl")], name=f"f{i}")[0].id for i in range(count)]
    start = time.perf_counter()
    for job_id in ids:
        queue.transition(job_id, "held", "bench", expect={"queued"})
    ours = count / (time.perf_counter() - start)
    db = sqlite3.connect(work / "bare.sqlite3", isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=FULL")
    db.execute("CREATE TABLE t (id INTEGER PRIMARY KEY, at REAL, reason TEXT)")
    start = time.perf_counter()
    for _ in range(count):
        db.execute("BEGIN IMMEDIATE")
        db.execute("INSERT INTO t(at, reason) VALUES(?, ?)", (time.time(), "bench"))
        db.execute("COMMIT")
    bare = count / (time.perf_counter() - start)
    return ours, bare


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--corpus", type=Path, default=os.environ.get("GATEKEEPER_CORPUS"),
                        help="the model corpus folder with manifest.csv (default: $GATEKEEPER_CORPUS)")
    parser.add_argument("--queue-files", type=int, default=200)
    parser.add_argument("--only", default="stream,jobs,queue,journal", help="comma-separated parts to run")
    args = parser.parse_args(argv)
    parts = set(args.only.split(","))
    if "queue" in parts and (args.corpus is None or not (Path(args.corpus) / "manifest.csv").is_file()):
        parser.error("queue: --corpus DIR (or GATEKEEPER_CORPUS) must name the corpus folder with its manifest.csv")
    import logging

    logging.getLogger("gatekeeper").setLevel(logging.WARNING)
    work = Path(tempfile.mkdtemp(prefix="gatekeeper-bench-daemon-"))
    try:
        if "stream" in parts:
            direct_lps, daemon_lps, lines = bench_stream(work, args.repeat)
            print(f"stream  {lines} lines: daemon {daemon_lps:,.0f} lines/s, release_stream alone {direct_lps:,.0f} "
                  f"lines/s -> ratio {daemon_lps / direct_lps:.2f}")
        if "jobs" in parts:
            direct, through = bench_jobs(work, args.jobs)
            print(f"jobs    {args.jobs} models: daemon --once {through:.2f} s ({through / args.jobs * 1000:.0f} ms/job), "
                  f"judge() in a loop {direct:.2f} s -> overhead {through / direct:.2f}x "
                  f"(+{(through - direct) / args.jobs * 1000:.0f} ms/job, worker start-up included)")
        if "queue" in parts:
            print_queue(work, Path(args.corpus), args.queue_files, args.repeat)
        if "journal" in parts:
            ours, bare = bench_journal(work)
            print(f"journal state changes with a folder move: {ours:,.0f}/s, bare SQLite commits {bare:,.0f}/s "
                  f"-> ratio {ours / bare:.2f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def print_queue(work: Path, corpus: Path, count: int, repeat: int = 1) -> None:
    """The queue runs, 1, 2, 1, 2... at once (`repeat` pairs), one line each, then the ratio of
    the best and of the median jobs/s."""
    import statistics

    rates: dict[int, list[float]] = {1: [], 2: []}
    before = _loadavg()
    for k in range(repeat):
        for at_once in (1, 2):
            runs = work / f"run{k}"
            runs.mkdir()
            states, run = bench_queue(runs, corpus, count, at_once)
            seconds = run.seconds
            shutil.rmtree(runs, ignore_errors=True)
            rates[at_once].append(count / seconds)
            shown = ", ".join(f"{n} {state}" for state, n in sorted(states.items()))
            print(f"queue   {count} corpus files, {at_once} at once: {seconds:.1f} s, {count / seconds:.2f} jobs/s ({shown}); "
                  f"CPU s: daemon process {run.main_cpu:.1f}, workers {run.workers_cpu:.1f}, other processes "
                  f"{run.others_cpu:.1f}; machine idle {run.idle_s:.1f} core-s; analyses running {run.running:.2f} "
                  f"on average", flush=True)
    best = {n: max(r) for n, r in rates.items()}
    median = {n: statistics.median(r) for n, r in rates.items()}
    print(f"queue   jobs/s best {best[1]:.2f} and {best[2]:.2f}, median {median[1]:.2f} and {median[2]:.2f} (1 and 2 at once)")
    print(f"queue   2 at once / 1 at once: {best[2] / best[1]:.2f}x best of {repeat}, {median[2] / median[1]:.2f}x median "
          f"(/proc/loadavg before {before}, after {_loadavg()}; {os.cpu_count()} cores)")


def _loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


if __name__ == "__main__":
    raise SystemExit(main())
