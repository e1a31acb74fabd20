"""Several analyses at once: how many, how many processes each, and whether the next one fits.

`[analysis] jobs` analyses run at once, each in its own worker process (`AnalysisWorker`);
`[analysis] workers` is how many processes one analysis may fork for its layers. The cores
bound the processes of all running analyses together (`plan_limits`, `AnalysisPool.share`),
the memory each start (`AnalysisPool.fits`, with `analysis_memory.Estimate`). The rules and
the measurements behind them: docs/daemon.md, "Several analyses at once".
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

from gatekeeper.daemon.analysis_memory import Estimate, mem_available_mb
from gatekeeper.daemon.worker import AnalysisWorker, JudgeRequest, JudgeResult

__all__ = ["Limits", "plan_limits", "machine_cores", "room_for", "AnalysisPool", "RESERVE_MB"]

log = logging.getLogger("gatekeeper.daemon")

RESERVE_MB = 200.0  # left free for the daemon itself, the printer thread and the system


def machine_cores() -> int:
    """The cores this process may run on (its CPU affinity, which a container or taskset narrows)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@dataclass(frozen=True)
class Limits:
    """What the configuration asks for, made to fit the machine.

    jobs : analyses at once (>= 1); workers : processes per analysis as configured (None: by
    the job's size), never more than the cores; notes : one line per setting that was lowered.
    """

    jobs: int
    workers: int | None
    cores: int
    notes: list[str] = field(default_factory=list)


def plan_limits(jobs: int | str, workers: int | None, cores: int) -> Limits:
    """`[analysis] jobs` and `workers` on a machine of `cores` cores: jobs x workers <= cores.

    A setting the machine cannot give is lowered with a note (logged as a warning at start),
    not refused: the same file is valid on a bigger machine. "auto" jobs: cores // workers.
    """
    notes = []
    if workers is not None and workers > cores:
        notes.append(f"[analysis] workers = {workers} but this machine has {cores} cores: {cores} per analysis")
        workers = cores
    most = max(1, cores // (workers or 1))
    if jobs == "auto":
        jobs = most
    elif jobs > most:
        per = f" x workers = {workers}" if workers else ""
        notes.append(f"[analysis] jobs = {jobs}{per} needs {jobs * (workers or 1)} cores, this machine has {cores}: "
                     f"{most} analys{'i' if most == 1 else 'e'}s at once")
        jobs = most
    return Limits(int(jobs), workers, cores, notes)


def room_for(estimate_mb: float, running: list[tuple[float, float]], idle_mb: float, available_mb: float) -> bool:
    """Whether another analysis fits: its estimate less what its idle worker already holds
    (`idle_mb`), plus what each running (estimate, resident) analysis may still grow by, within
    `available_mb` (MemAvailable) less RESERVE_MB."""
    still = sum(max(0.0, estimate - resident) for estimate, resident in running)
    return max(0.0, estimate_mb - idle_mb) + still <= available_mb - RESERVE_MB


@dataclass
class _Running:
    job_id: int
    processes: int  # the share of the cores this analysis was given
    estimate: Estimate


class AnalysisPool:
    """Up to `limits.jobs` worker processes, each judging one job; slot 0 may be given (tests).

    Worker processes past the first start when a second job is started, not before, so a
    daemon that never has two jobs at once never pays for a second interpreter.
    """

    def __init__(self, limits: Limits, *, timeout_s: float, max_jobs: int, first: AnalysisWorker | None = None):
        self.limits = limits
        self._timeout_s, self._max_jobs = timeout_s, max_jobs
        self._own_first = first is None
        self.slots: list[AnalysisWorker | None] = [first] + [None] * (limits.jobs - 1)
        if first is None:
            self.slots[0] = self._new()
        else:
            first.timeout_s = timeout_s
        self._running: dict[int, _Running] = {}  # slot -> what it judges

    def _new(self) -> AnalysisWorker:
        return AnalysisWorker(timeout_s=self._timeout_s, max_jobs=self._max_jobs)

    def warm(self) -> None:
        self.slots[0].warm()

    @property
    def busy(self) -> bool:
        return bool(self._running)

    @property
    def running(self) -> list[int]:
        """The ids of the jobs being analysed."""
        return [r.job_id for r in self._running.values()]

    def share(self, waiting: int) -> int | None:
        """Processes the next analysis may use, `waiting` jobs being queued (this one included);
        None when no slot or no core is free. A job alone gets every free core; jobs that can
        start together share them."""
        if len(self._running) >= self.limits.jobs:
            return None
        free = self.limits.cores - sum(r.processes for r in self._running.values())
        want = self.limits.workers or 1
        if free < want:
            return None
        if self.limits.workers is not None:
            return self.limits.workers
        together = max(1, min(self.limits.jobs - len(self._running), waiting))
        return max(1, free // together)

    def fits(self, estimate: Estimate) -> tuple[bool, float | None]:
        """Whether an analysis of `estimate` peak may start now, and the memory available.

        The first analysis always may (alone, it is what one worker always did). Another
        starts when its estimate, less what an idle worker already holds, plus what the
        running analyses may still grow by, fits in MemAvailable less RESERVE_MB. The
        estimates' bounds are tried first: when they fit, the read estimates (never larger)
        do too, and the files are not read.
        """
        available = mem_available_mb()
        if not self._running or available is None:
            return True, available
        resident = {slot: self.slots[slot].rss_mb() or 0.0 for slot in self._running}
        idle = next((w for i, w in enumerate(self.slots) if i not in self._running and w is not None), None)
        idle_mb = (idle.rss_mb() or 0.0) if idle is not None else 0.0
        for told in (lambda e: e.bound, Estimate.read):
            running = [(told(run.estimate), resident[slot]) for slot, run in self._running.items()]
            if room_for(told(estimate), running, idle_mb, available):
                return True, available
        return False, available

    def submit(self, request: JudgeRequest, processes: int, estimate: Estimate) -> None:
        slot = next(i for i in range(len(self.slots)) if i not in self._running)
        if self.slots[slot] is None:
            self.slots[slot] = self._new()
        request.max_workers = processes
        self.slots[slot].submit(request)
        self._running[slot] = _Running(request.job_id, processes, estimate)

    def wait(self, timeout_s: float) -> None:
        """Sleep until a running analysis has its result (or died), at most `timeout_s`."""
        import select

        busy = [self.slots[slot] for slot in self._running if self.slots[slot].fileno() >= 0]
        try:
            select.select(busy, [], [], timeout_s)
        except (OSError, ValueError):  # a pipe closed meanwhile: poll() finds out
            pass

    def poll(self) -> list[JudgeResult]:
        """The results that came in (a dead or timed-out worker answers "failed" for its own job only)."""
        results = []
        for slot in list(self._running):
            result = self.slots[slot].poll()
            if result is not None:
                del self._running[slot]
                results.append(result)
        return results

    def stop(self) -> None:
        """Stop the busy workers and the ones this pool started (a given idle worker is left running)."""
        for i, worker in enumerate(self.slots):
            if worker is not None and (i in self._running or i > 0 or self._own_first):
                worker.stop()
        self._running.clear()
