"""Judge one job (resolution, analysis, rules, G-code checks, reports) in a separate process.

The daemon's main process keeps the serial stream and the queue responsive; the analysis of
a big model (seconds to minutes, hundreds of MB) runs in one long-lived worker process
started as a fresh interpreter (no threads or open ports are inherited). The worker is replaced after
`max_jobs` jobs, so a leak or fragmentation in the numeric stack never grows the daemon, and
killed when an analysis exceeds its timeout. On Linux the worker asks the kernel to kill it
when the daemon dies (PR_SET_PDEATHSIG), so a kill -9 of the daemon leaves no analysis
writing reports behind the restarted daemon's back.

`judge(request)` hands one job to gatekeeper.judge (the path `gatekeeper analyze` takes too),
writes its reports, and never raises: a GatekeeperError becomes a hold with its one-line
message, anything else a failure with the exception named. It can be called in-process (tests).
"""

from __future__ import annotations

import logging
import os
import signal
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from gatekeeper.profile_selection import AUTO

__all__ = ["JudgeRequest", "JudgeResult", "judge", "AnalysisWorker", "worker_main"]

log = logging.getLogger(__name__)

# profile = "auto" and no printer answer: the printer thread runs these checks before it sends (printer_match.py)
NOT_CHECKED_YET = ("the printer checks (nozzle, printer model, build volume, temperatures) were not run: the printer "
                   "has not answered yet; they run against it before anything is sent")


@dataclass
class JudgeRequest:
    """What the worker needs to judge one job; plain data so it pickles across processes."""

    job_id: int
    name: str
    model_path: str | None
    gcode_path: str | None
    reports_prefix: str  # reports/<job folder name>: ".json", ".html", ".png" are appended
    profile: str = AUTO  # a name, a file, or "auto": what the printer says it is
    cli_resolution: dict = field(default_factory=dict)
    printer_hints: dict = field(default_factory=dict)  # PrinterInfo.resolution_hints()
    printer_info: dict | None = None  # PrinterInfo.model_dump(), for the G-code checks
    rules: list[str] = field(default_factory=list)  # configured rule files
    homology: str = "euler"
    persistence: bool = False
    supports: bool = False
    units: str = "mm"
    up: str = "z"
    scale_to_height_mm: float | None = None
    reports: list[str] = field(default_factory=lambda: ["json", "html", "png"])
    gcode_allow: list[str] = field(default_factory=list)
    toolpaths: bool = True  # a model + G-code pair: both analysed, the G-code decides (config [analysis] toolpaths)
    display_names: dict = field(default_factory=dict)  # path in the job folder -> the name as dropped
    workers: int | None = None  # processes for the analysis (None: by the model's size and the cores)
    sha256: dict = field(default_factory=dict)  # path -> the SHA-256 recorded at claim: only those bytes are judged
    policy: str = "enforce"  # [policy] mode: "advisory" releases a job held on advice alone (gatekeeper/policy.py)
    skip_held: bool = False  # [objects] skip_held: a plate prints without its held objects where it can
    firmware_cancels: bool | None = None  # [objects] firmware_cancels (None: the profile's cancel_objects)
    max_workers: int | None = None  # the daemon's share of the cores for this job (None: all of them)


@dataclass
class JudgeResult:
    job_id: int
    decision: str  # "release" | "hold" | "failed"
    reasons: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    reports: dict[str, str] = field(default_factory=dict)  # kind -> absolute path
    resolution: dict | None = None
    summary: dict = field(default_factory=dict)  # a few figures for the log and the notification
    seconds: float = 0.0
    holds: list[dict] = field(default_factory=list)  # each hold reason as policy.Hold.as_dict(), in either mode
    would_hold: list[str] = field(default_factory=list)  # advisory mode: the reasons it was released despite
    skip_objects: list[str] = field(default_factory=list)  # released without these held objects (M486)


def judge(request: JudgeRequest) -> JudgeResult:
    """Decide one job. Never raises (see the module docstring)."""
    from gatekeeper.errors import GatekeeperError

    start = time.perf_counter()
    try:
        _check_bytes(request, "after it was claimed")
        result = _judge(request)
        _check_bytes(request, "during the analysis")
    except GatekeeperError as exc:
        from gatekeeper.policy import error_hold

        result = JudgeResult(request.job_id, "hold", reasons=[str(exc)], holds=[error_hold(exc).as_dict()])
    except MemoryError:
        result = JudgeResult(request.job_id, "failed", reasons=["the analysis ran out of memory"])
    except Exception as exc:  # noqa: BLE001 - the daemon must go on; the job records what broke
        where = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        at = f" (at {Path(where.filename).name}:{where.lineno})" if where else ""
        result = JudgeResult(request.job_id, "failed",
                             reasons=[f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}{at}"])
    result.seconds = time.perf_counter() - start
    # messages name the file as the user dropped it, not its place inside the queue
    for path, shown in sorted(request.display_names.items(), key=lambda kv: -len(kv[0])):
        result.reasons = [r.replace(path, shown) for r in result.reasons]
        result.warnings = [w.replace(path, shown) for w in result.warnings]
        result.would_hold = [w.replace(path, shown) for w in result.would_hold]
        for hold in result.holds:
            hold["sentence"] = hold["sentence"].replace(path, shown)
    return result


def _check_bytes(request: JudgeRequest, when: str) -> None:
    """The files still hold the bytes the job claimed (BytesChanged otherwise): the verdict is about them."""
    from gatekeeper.daemon.job_bytes import verify

    for path, expected in request.sha256.items():
        verify(path, expected, when=when)


def _judge(request: JudgeRequest) -> JudgeResult:
    from gatekeeper.judge import JudgeOptions, judge_job
    from gatekeeper.profile_selection import choose_profile
    from gatekeeper.topology.parallel import limit_workers

    limit_workers(request.max_workers)  # other analyses may run beside this one
    choice = choose_profile(request.profile, request.printer_info)  # "auto": what the printer says it is
    info = None
    if request.printer_info:
        from gatekeeper.printer.query import PrinterInfo

        info = PrinterInfo.model_validate(request.printer_info)
    options = JudgeOptions(
        profile=choice.profile, profile_source=choice.source, cli=dict(request.cli_resolution),
        printer=dict(request.printer_hints),
        printer_info=info, rules=[Path(p) for p in request.rules], supports=request.supports,
        homology=request.homology, persistence=request.persistence, units=request.units, up=request.up,
        scale_to_height_mm=request.scale_to_height_mm, allow=tuple(request.gcode_allow), toolpaths=request.toolpaths, workers=request.workers)
    outcome = judge_job(request.model_path, request.gcode_path, options)
    holds = _apply_policy(outcome, request.policy)
    verdict = outcome.report.verdict
    warnings = list(verdict.warnings)
    if request.gcode_path and choice.profile is None and info is None:
        warnings.append(NOT_CHECKED_YET)
    skip = _skip_held(outcome.report, request, choice.profile, warnings)
    reports = _write_reports(outcome, request, warnings)
    report = outcome.report
    summary = {
        "layers": report.layers,
        "bodies": report.filled.bodies,
        "holes": report.filled.holes,
        "islands": (report.solid or report.filled).islands,
        "watertight": report.empty.watertight,
        "analysis_s": round(report.timings_s.total, 3),
    }
    reasons = list(verdict.reasons)
    if skip:  # released without its held objects: their reasons stay as warnings
        warnings, reasons = warnings + reasons, []
    return JudgeResult(request.job_id, "release" if skip else verdict.decision, reasons=reasons, warnings=warnings,
                       reports=reports, resolution=report.resolution.model_dump(), summary=summary,
                       holds=[h.as_dict() for h in holds], would_hold=list(verdict.would_hold), skip_objects=skip)


def _apply_policy(outcome, mode: str) -> list:
    """Classify the verdict's reasons (policy.Hold); in advisory mode, release a job held on advice alone."""
    from gatekeeper.analysis import extent_problems
    from gatekeeper.policy import advisory_verdict, classify

    report = outcome.report
    size = list(outcome.unfit) + extent_problems(report.model.bounds_mm, report.resolution)
    holds = classify(report.verdict, named={sentence: "extent" for sentence in size})
    released = advisory_verdict(report.verdict, holds) if mode == "advisory" else None
    if released is not None:
        outcome.report = report.model_copy(update={"verdict": released})
    return holds


def _skip_held(report, request: JudgeRequest, profile, warnings: list[str]) -> list[str]:
    """With ``[objects] skip_held``: the held objects a plate is printed without (gatekeeper.plates), or none.

    When a plate cannot be printed without them, the warnings say why (the whole plate stays held).
    """
    from gatekeeper.plates import firmware_cancels, objects_to_skip

    if not request.skip_held or not report.objects:
        return []
    names, why_not = objects_to_skip(report.verdict, report.objects,
                                     firmware_cancels(request.firmware_cancels, profile))
    if why_not:
        warnings.append(f"not printed without its held objects: {why_not}")
    return names


def _write_reports(outcome, request: JudgeRequest, warnings: list[str]) -> dict[str, str]:
    """Write each asked-for report; a report that cannot be written is a warning, not a failure."""
    written: dict[str, str] = {}
    prefix = Path(request.reports_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    for kind in request.reports:
        target = prefix.with_name(prefix.name + "." + kind)
        try:
            if kind == "json":
                from gatekeeper.report.json import write_json

                write_json(outcome.report, target)
            elif kind == "html":
                from gatekeeper.report.html import write_html

                if outcome.topology is None:
                    continue
                write_html(outcome, target)
            elif kind == "png":
                from gatekeeper.report.png import write_png

                if outcome.topology is None:
                    continue
                write_png(outcome, target)
        except Exception as exc:  # noqa: BLE001 - the verdict stands without its picture
            warnings.append(f"the {kind} report could not be written: {type(exc).__name__}: {exc}")
            continue
        written[kind] = str(target)
    return written


# --- the worker process ----------------------------------------------------------------------
# A fresh interpreter (`python -m gatekeeper.daemon.worker`), not multiprocessing: nothing of
# the daemon (threads, the open port, the journal) is inherited, and the daemon's own main
# module is never imported again in the child. Messages are pickles with an 8-byte length,
# on the child's stdin (requests) and a dedicated pipe (results); stdout stays free for logs.


def _read_message(fd: int):
    import pickle

    head = _read_exact(fd, 8)
    if head is None:
        return None
    body = _read_exact(fd, int.from_bytes(head, "big"))
    return None if body is None else pickle.loads(body)


def _read_exact(fd: int, n: int) -> bytes | None:
    chunks, left = [], n
    while left:
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _write_message(fd: int, message) -> None:
    import pickle

    body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    data = len(body).to_bytes(8, "big") + body
    while data:
        written = os.write(fd, data)
        data = data[written:]


# The analysis stack imports most of its libraries inside the functions that use them (the
# CLI's start-up); a daemon's worker takes them all at once, at its start.
_WARM_MODULES = (
    "gatekeeper.judge", "gatekeeper.analysis", "gatekeeper.models.load", "gatekeeper.models.densify", "gatekeeper.models.containment",
    "gatekeeper.models.flatness", "gatekeeper.models.formats.threemf", "gatekeeper.topology.pipeline",
    "gatekeeper.topology.parallel", "gatekeeper.reference", "gatekeeper.profile", "gatekeeper.rules", "gatekeeper.policy",
    "gatekeeper.plates", "gatekeeper.crosscheck", "gatekeeper.daemon.job_bytes",
    "gatekeeper.gcode.parse", "gatekeeper.gcode.analysis", "gatekeeper.report.json", "gatekeeper.report.html",
    "gatekeeper.report.png", "scipy.sparse.csgraph", "networkx", "manifold3d", "cc3d",
)


def _warm_imports() -> None:
    """Import the analysis stack now, while the daemon connects to the printer, not in the first job
    (tests/test_daemon_worker_warm.py checks that a first job imports none of its libraries)."""
    import importlib

    for name in _WARM_MODULES:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - a missing or broken part is reported by the job that needs it
            pass


def worker_main(parent_pid: int, request_fd: int, result_fd: int) -> None:
    """The child's loop: read a JudgeRequest, write its JudgeResult, until EOF or None."""
    from gatekeeper.topology.parallel import die_with_parent

    # The daemon starts its worker from the main loop, which lives as long as the process, so
    # this is "when the daemon dies", kill -9 included.
    die_with_parent()
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the daemon's to handle
    _warm_imports()
    while True:
        try:
            request = _read_message(request_fd)
        except OSError:
            return
        if request is None:
            return
        result = judge(request)
        try:
            _write_message(result_fd, result)
        except OSError:
            return


class AnalysisWorker:
    """One analysis at a time in a child process (the daemon runs several: analysis_pool.py); `submit`, then `poll` until a result comes.

    Parameters
    ----------
    timeout_s : float
        An analysis running longer is killed; `poll` then returns a "failed" result.
    max_jobs : int
        The process is replaced after this many jobs (bounded memory over a long run).
    """

    def __init__(self, *, timeout_s: float = 600.0, max_jobs: int = 50):
        self.timeout_s = timeout_s
        self.max_jobs = max_jobs
        self._process = None
        self._to_child: int | None = None
        self._from_child: int | None = None
        self._jobs_done = 0
        self._current: JudgeRequest | None = None
        self._started = 0.0
        self.restarts = 0

    @property
    def busy(self) -> bool:
        return self._current is not None

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def fileno(self) -> int:
        """The pipe its result comes on (for select: a daemon sleeps until one of its analyses ends)."""
        return -1 if self._from_child is None else self._from_child

    def rss_mb(self) -> float | None:
        """The worker process's resident memory now (MB; None when it is not running)."""
        from gatekeeper.daemon.analysis_memory import proc_kb_field

        return None if self.pid is None else proc_kb_field(f"/proc/{self.pid}/status", "VmRSS")

    def _ensure(self) -> None:
        import subprocess
        import sys

        if self._process is not None and self._process.poll() is None and self._jobs_done < self.max_jobs:
            return
        if self._process is not None:
            self.stop()
            self.restarts += 1
        req_r, req_w = os.pipe()
        res_r, res_w = os.pipe()
        code = (f"from gatekeeper.daemon.worker import worker_main; worker_main({os.getpid()}, {req_r}, {res_w})")
        # as cli.main does, whoever started the daemon: OpenBLAS's spinning threads cost each start ~0.3 s of CPU
        env = {"OPENBLAS_NUM_THREADS": "1", **os.environ}
        self._process = subprocess.Popen([sys.executable, "-c", code], pass_fds=(req_r, res_w),
                                         stdin=subprocess.DEVNULL, close_fds=True, env=env)
        os.close(req_r)
        os.close(res_w)
        self._to_child, self._from_child = req_w, res_r
        self._jobs_done = 0

    def warm(self) -> None:
        """Start the process now, so its imports overlap with other start-up work."""
        self._ensure()

    def submit(self, request: JudgeRequest) -> None:
        if self.busy:
            raise RuntimeError("the analysis worker is busy")
        self._ensure()
        self._current = request
        self._started = time.monotonic()
        try:
            _write_message(self._to_child, request)
        except OSError:
            pass  # the child is gone: poll() reports it

    def poll(self, wait_s: float = 0.0) -> JudgeResult | None:
        """The result of the running job once there is one (else None)."""
        import select

        if self._current is None:
            return None
        request = self._current
        readable, _, _ = select.select([self._from_child], [], [], wait_s)
        if readable:
            try:
                result = _read_message(self._from_child)
            except OSError:
                result = None
            if result is not None:
                self._current = None
                self._jobs_done += 1
                return result
        elif self._process.poll() is None:
            if time.monotonic() - self._started <= self.timeout_s:
                return None
            self._kill()
            return JudgeResult(request.job_id, "failed",
                               reasons=[f"the analysis took longer than {self.timeout_s:g} s and was stopped"])
        self._process.wait(5)
        code = self._process.returncode
        self._kill()
        return JudgeResult(request.job_id, "failed",
                           reasons=[f"the analysis worker process died (exit code {code}) while judging this job"])

    def _kill(self) -> None:
        self._current = None
        if self._process is not None:
            if self._process.poll() is None:
                self._process.kill()
            self._process.wait(5)
            self._process = None
        for fd in (self._to_child, self._from_child):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._to_child = self._from_child = None

    def stop(self) -> None:
        """Stop the worker (a running analysis is abandoned; an idle worker holds no state, so it is just ended)."""
        self._kill()
