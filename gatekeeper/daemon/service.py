"""The daemon: files dropped in incoming/ -> jobs -> analysis -> verdict -> release or hold.

One `Daemon` drives one queue and one printer (run one instance per printer). Its main loop,
on one thread, ticks every `watch.poll_s`:

1. ingest: complete files from the watcher are grouped by stem (a model waits
   `pairing_wait_s` for its G-code; with --once, files present at start-up are all there is
   and pair at once) and claimed into the journal as jobs, CLAIMS_PER_TICK at most;
2. collect: a finished analysis becomes `held`, `failed`, `released` (handoff) or `ready`
   (its worker is given the next job first, then the journal is written);
3. analyse: the oldest queued jobs go to worker processes, `[analysis] jobs` at once, while
   cores and memory allow (analysis_pool.py), in arrival order;
4. release: the oldest ready job goes to the printer thread when the printer is free (no
   job releasing, printing or awaiting a clear bed), the queue is not paused, and no
   earlier job still waits for its analysis (arrival order);
5. requests: a person's cancel of the printing job (journaled by `gatekeeper jobs cancel`)
   is passed to the printer thread.

Bad input never stops the daemon: the worker turns every GatekeeperError into a hold with
its message and any other exception into a failure; the loop itself logs and goes on.
"""

from __future__ import annotations

import fcntl
import logging
import os
import signal
import stat
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from gatekeeper.config import DaemonConfig
from gatekeeper.port_defaults import DEFAULT_SIM_PORT, SIM_PORT_PREFIX
from gatekeeper.daemon.analysis_memory import Estimate
from gatekeeper.daemon.analysis_pool import AnalysisPool, machine_cores, plan_limits
from gatekeeper.daemon.job_settings import JobSettings, retry_hints
from gatekeeper.daemon.notify import Notifier
from gatekeeper.daemon.printer_runner import PrinterRunner
from gatekeeper.daemon.status import StatusPublisher, printer_status
from gatekeeper.daemon.queue import (JobRecord, MoveFailed, Queue, QueueError, StateConflict, is_utf8_name, shown_name,
                                     split_stem)
from gatekeeper.daemon.watcher import IncomingWatcher
from gatekeeper.daemon.worker import AnalysisWorker, JudgeRequest, JudgeResult
from gatekeeper.errors import ConfigError, GatekeeperError
from gatekeeper.policy import NOT_READ, RELEASE_CHECK, SAFETY, Hold, would_hold_line

__all__ = ["Daemon", "MODEL_SUFFIXES", "GCODE_SUFFIXES", "role_of", "no_port_message", "normalise_port"]

log = logging.getLogger("gatekeeper.daemon")

MODEL_SUFFIXES = frozenset({".stl", ".obj", ".ply", ".off", ".3mf", ".xyz", ".pts", ".asc", ".csv", ".npy",
                            ".ply.gz", ".stl.gz", ".obj.gz", ".xyz.gz"})
GCODE_SUFFIXES = frozenset({".gcode", ".gco", ".g", ".bgcode"})
# Files claimed per tick at most (each is hashed, copied and journaled): a burst of hundreds
# (files present at start, an archive dropped at once) has its first analyses running while
# the rest are claimed, instead of every core waiting for the last claim.
CLAIMS_PER_TICK = 8


def role_of(name: str) -> str:
    """"model", "gcode", "rules" or "other", from the file name's suffix."""
    suffix = split_stem(name)[1].lower()
    if suffix == ".rules.toml":
        return "rules"
    if suffix in GCODE_SUFFIXES:
        return "gcode"
    if suffix in MODEL_SUFFIXES:
        return "model"
    return "other"


def no_port_message() -> str:
    return ("no printer port configured: set [printer] port in the config file or pass --port "
            "(a device such as /dev/ttyACM0, or --port sim:// for the built-in simulated printer)")


def normalise_port(port: str) -> str:
    """``sim://`` alone names the default simulated printer."""
    if port.rstrip("/") == SIM_PORT_PREFIX.rstrip("/"):
        return DEFAULT_SIM_PORT
    return port


@dataclass
class _Group:
    stem: str
    files: dict[str, Path] = field(default_factory=dict)  # role -> path in incoming/
    first_seen: float = 0.0
    at_startup: bool = False


class Daemon:
    """See the module docstring.

    Parameters
    ----------
    config : DaemonConfig
        printer.port must be set (ConfigError otherwise).
    once : bool
        Process what is in incoming/ and return when nothing more can progress.
    observe : bool
        Run the watchdog observer (False: periodic scans only).
    worker : AnalysisWorker or None
        An analysis worker process to use (and leave running) as the first of the pool instead
        of starting one; lets several short runs in one process (tests, batch scripts) share
        one warm worker.
    """

    def __init__(self, config: DaemonConfig, *, once: bool = False, observe: bool = True,
                 worker: AnalysisWorker | None = None):
        if not config.printer.port:
            raise ConfigError(no_port_message(), config.source)
        config.printer.port = normalise_port(config.printer.port)
        _check_references(config)
        self.config = config
        self.once = once
        self.observe = observe
        self.queue: Queue | None = None
        self.runner: PrinterRunner | None = None
        self._given_worker = worker
        self.pool: AnalysisPool | None = None
        self.watcher: IncomingWatcher | None = None
        self.notifier: Notifier | None = None
        self.http = None  # gatekeeper.http.server.HttpServer when [http] listen is set
        self._status: StatusPublisher | None = None
        self._groups: dict[str, _Group] = {}
        self._stopping = threading.Event()
        self._stop_reason = "the gatekeeper service stopped"
        self._lock_fd: int | None = None
        self._first_poll_done = False
        self._claim_more = False  # files ready to be claimed were left for the next tick
        self._sd_to_check: list[int] = []
        self._memory_wait_logged: set[int] = set()  # jobs whose wait for memory was logged (once each)
        self._stuck_logged: set[int] = set()  # jobs whose failed move was logged (once each)
        self._next_move_retry = 0.0
        self.events: list[tuple[int, str, str]] = []  # (job id, state, reason) as they happened, for the demo

    # -- life cycle -----------------------------------------------------------------------------

    def stop(self, reason: str = "the gatekeeper service stopped") -> None:
        """Ask the loop to end (thread-safe; also what SIGTERM does)."""
        self._stop_reason = reason
        self._stopping.set()
        if self.runner is not None:
            self.runner.stop(reason)

    def run(self) -> int:
        """Run until stopped (or, with once, until idle).

        Returns
        -------
        int
            0; with once, 1 when judged jobs are left waiting for a printer that could not be
            reached (or refused: wrong machine type), so a cron job notices.
        """
        self._open()
        previous = self._install_signals()
        code = 0
        try:
            while not self._stopping.is_set():
                self._tick()
                if self.once and self._idle():
                    code = self._once_summary()
                    break
                if self._claim_more:  # a burst is being claimed: no sleep between its parts
                    continue
                if self.pool.busy:  # wake as soon as an analysis ends: the next job starts without a tick's delay
                    self.pool.wait(self.config.watch.poll_s)
                else:
                    self._stopping.wait(self.config.watch.poll_s)
        finally:
            if self._stopping.is_set():  # logged here, not in the signal handler (logging takes locks)
                log.info("stopping: %s", self._stop_reason)
            self._restore_signals(previous)
            self._close()
        return code

    def _once_summary(self) -> int:
        stuck = self.queue.pending()
        if stuck:
            log.error("%d job(s) are judged but their files could not be moved (see above); the next start retries",
                      len(stuck))
            return 1
        waiting = self.queue.count(["ready"])
        if not waiting:
            return 0
        if self.queue.paused:
            log.info("%d judged job(s) wait: the queue is paused (gatekeeper queue start)", waiting)
            return 0
        if self.queue.count(["awaiting_clear"]):
            log.info("%d judged job(s) wait for a clear bed (gatekeeper printer clear)", waiting)
            return 0
        log.error("%d judged job(s) wait for the printer: %s", waiting,
                  self.runner.mismatch or self.runner.connect_error or "not connected")
        return 1

    def _install_signals(self):
        if threading.current_thread() is not threading.main_thread():
            return None
        previous = {}
        for sig, why in ((signal.SIGTERM, "the gatekeeper service stopped (SIGTERM)"),
                         (signal.SIGINT, "the gatekeeper service stopped (Ctrl-C)")):
            previous[sig] = signal.signal(sig, lambda *_a, why=why: self.stop(why))
        return previous

    @staticmethod
    def _restore_signals(previous) -> None:
        for sig, handler in (previous or {}).items():
            signal.signal(sig, handler)

    def _open(self) -> None:
        cfg = self.config
        self.queue = Queue(cfg.queue)
        self._take_lock()
        for note in self.queue.reconcile():
            log.warning("start-up: %s", note)
        if cfg.http.listen:
            self._start_http()
        self.notifier = Notifier(cfg.notify, self.queue.root)
        self.runner = PrinterRunner(cfg.printer, self.queue, on_finished=self._printer_finished, profile=cfg.profile)
        self._status = StatusPublisher(self.queue.root, self.runner)
        self._recover()
        limits = plan_limits(cfg.analysis.jobs, cfg.analysis.workers, machine_cores())
        for note in limits.notes:
            log.warning("%s", note)
        self.pool = AnalysisPool(limits, timeout_s=cfg.analysis.timeout_s, max_jobs=cfg.analysis.worker_max_jobs,
                                 first=self._given_worker)
        self.pool.warm()
        self.watcher = IncomingWatcher(self.queue.incoming, settle_s=cfg.watch.settle_s,
                                       rescan_s=cfg.watch.rescan_s, observe=self.observe)
        self.watcher.start()
        self.runner.start()
        log.info("watching %s, printer %s%s", self.queue.incoming, cfg.printer.port,
                 " (queue paused)" if self.queue.paused else "")

    def _start_http(self) -> None:
        from gatekeeper.http.server import HttpServer

        self.http = HttpServer(self.config, status=lambda: printer_status(self.runner) if self.runner else None)
        try:
            self.http.start()
        except GatekeeperError:
            self.http = None
            self._close()
            raise

    def _close(self) -> None:
        if self.http is not None:
            self.http.stop()
        if self._status is not None:
            self._status.close()
        if self.watcher is not None:
            self.watcher.stop()
        if self.runner is not None:
            self.runner.stop(self._stop_reason)
            self.runner.join(timeout=max(30.0, self.config.printer.timeout_s))
        if self.pool is not None:
            for job_id in self.pool.running:
                try:
                    self.queue.transition(job_id, "queued",
                                          f"{self._stop_reason} during the analysis; it is analysed again at the next start",
                                          expect={"analysing"})
                except GatekeeperError:
                    pass
            self.pool.stop()
        if self.notifier is not None:
            self.notifier.wait()
        if self.queue is not None:
            self.queue.close()
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _take_lock(self) -> None:
        path = self.queue.root / "daemon.lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise QueueError(f"another gatekeeper daemon (pid {holder}) runs on this queue", str(self.queue.root)) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd

    def _recover(self) -> None:
        """After a crash: analysing -> analysed again; releasing/printing -> never sent again automatically."""
        waiting = self.queue.pending()  # judged, waiting for a move: not analysed again
        for job in self.queue.jobs(["analysing"]):
            if job.id in waiting:
                continue
            self._move(job.id, "queued", "analysed again: the daemon stopped during its analysis", expect={"analysing"})
        for job in self.queue.jobs(["releasing", "printing"]):
            if job.release_mode == "sd" and job.state == "printing":
                self._sd_to_check.append(job.id)  # the printer's own status (M27) decides, once connected
                continue
            line = job.last_acked or 0
            reason = (f"interrupted at line {line}" + (f" of {job.lines_total}" if job.lines_total else "")
                      + " (the last acknowledgement journaled; progress is journaled twice a second, so the "
                      "printer may have run a few more lines): the daemon stopped while this job was being sent; "
                      "it is not sent again automatically")
            self.runner.make_safe_on_connect = True
            moved = self._move(job.id, "interrupted", reason, expect={"releasing", "printing"}, reasons=[reason])
            if moved is not None:
                self._finished(moved)

    # -- one tick of the main loop ----------------------------------------------------------------

    def _tick(self) -> None:
        for step in (self._retry_moves, self._ingest, self._collect, self._analyse, self._check_sd_jobs, self._release,
                     self._requests, self._status.tick):
            try:
                step()
            except Exception:  # noqa: BLE001 - the loop must go on; the cause is in the log
                log.exception("daemon step %s failed", step.__name__)

    def _ingest(self) -> None:
        now = time.monotonic()
        for path in self.watcher.poll():
            self._arrive(path, now, at_startup=not self._first_poll_done)
        self._first_poll_done = True
        settled = self.watcher.pending() == 0
        wait = self.config.watch.pairing_wait_s
        claims = 0
        for stem, group in list(self._groups.items()):
            complete = "model" in group.files and "gcode" in group.files
            if complete or now - group.first_seen >= wait or (self.once and group.at_startup and settled):
                if claims == CLAIMS_PER_TICK:  # the rest next tick, after the analyses have been started
                    self._claim_more = True
                    return
                del self._groups[stem]
                self._claim(group)
                claims += 1
        self._claim_more = False

    def _arrive(self, path: Path, now: float, *, at_startup: bool) -> None:
        name = path.name
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return
        role = role_of(name)
        refusal = None
        if not is_utf8_name(name):
            refusal = (f"the file name \"{shown_name(name)}\" is not valid UTF-8 (its bytes are kept in the journal): "
                       "not read; rename it and drop it again")
        elif stat.S_ISLNK(st.st_mode):
            refusal = ("a symbolic link: gatekeeper never follows links in the queue (they could point "
                       "outside it); copy the file itself into incoming/")
        elif not stat.S_ISREG(st.st_mode):
            refusal = "not a regular file (a pipe, socket or device): not read"
        elif role == "other":
            suffix = split_stem(name)[1] or "no suffix"
            refusal = (f"not a model or G-code file ({suffix}): gatekeeper judges STL/OBJ/PLY/OFF/3MF/point "
                       "files and G-code (.gcode/.gco/.g/.bgcode)")
        elif st.st_size > self.config.watch.max_file_mb * 1e6:
            refusal = f"{st.st_size / 1e6:.0f} MB is larger than the configured limit of {self.config.watch.max_file_mb:g} MB"
        if refusal is not None:
            self._refuse(path, role if role != "other" else "other", refusal)
            return
        stem = split_stem(name)[0]
        group = self._groups.get(stem)
        if group is not None and role in group.files:  # a second model of the same stem: the first goes alone
            del self._groups[stem]
            self._claim(group)
            group = None
        if group is None:
            group = self._groups[stem] = _Group(stem, first_seen=now, at_startup=at_startup)
        group.files[role] = path

    def _refuse(self, path: Path, role: str, reason: str) -> None:
        """A file that is held without being read."""
        try:
            job, _ = self.queue.submit([(role, path)], name=split_stem(path.name)[0], state="held",
                                       reason=reason, fields={"decision": "hold", "reasons": [reason]})
        except (OSError, GatekeeperError) as exc:
            log.warning("could not claim %r: %s", _shown(path.name), exc)
            return
        finally:
            self.watcher.forget(path.name)
        self._record_verdict(job, "hold", [_unread(reason)])
        self._report(job)
        self._finished(job, logged=True)

    def _claim(self, group: _Group) -> None:
        files = [(role, group.files[role]) for role in ("model", "gcode", "rules") if role in group.files]
        try:
            if "model" not in group.files and "gcode" not in group.files:
                reason = "a rules file with no model or G-code beside it (same stem): nothing to judge"
                job, merged = self.queue.submit(files, name=group.stem, state="held", reason=reason,
                                                fields={"decision": "hold", "reasons": [reason]})
            else:
                job, merged = self.queue.submit(files, name=group.stem)
        except FileNotFoundError:
            log.warning("%r vanished from incoming/ before it was claimed", _shown(group.stem))
            return
        except PermissionError as exc:  # unreadable: held unread, so it does not sit in incoming/ forever
            reason = f"cannot be read: {exc.strerror or exc}"
            try:
                job, merged = self.queue.submit(files, name=group.stem, state="held", reason=reason,
                                                fields={"decision": "hold", "reasons": [reason]})
            except (OSError, GatekeeperError) as again:
                log.error("could not claim %r: %s", _shown(group.stem), again)
                return
        except (OSError, GatekeeperError) as exc:
            log.error("could not claim %r: %s", _shown(group.stem), exc)
            return
        finally:
            for _role, path in files:
                self.watcher.forget(path.name)
        if merged:
            log.info("job %d %s: %s", job.id, _shown(job.name), _shown(job.transitions[-1].reason))
            self.events.append((job.id, "merged", job.transitions[-1].reason))
        else:
            self._report(job)
            if job.state == "held":
                self._record_verdict(job, "hold", [_unread(r) for r in job.reasons])
                self._finished(job, logged=True)

    def _analyse(self) -> None:
        """Start the oldest queued jobs while a slot, a core and the memory are free (in arrival
        order: a job that does not fit yet is not overtaken by a smaller one)."""
        if self._stopping.is_set() or not self.runner.first_attempt.is_set():
            return  # the printer's answers (nozzle, build volume) take part in the resolution
        for _ in range(self.pool.limits.jobs):
            job = self.queue.first("queued")
            if job is None:
                return
            processes = self.pool.share(self.queue.count(["queued"]))
            if processes is None:
                return
            estimate = Estimate(self._request(job), processes)
            fits, available = self.pool.fits(estimate)
            if not fits:
                if job.id not in self._memory_wait_logged:
                    self._memory_wait_logged.add(job.id)
                    log.info("job %d %s waits for memory: its analysis may need %.0f MB, %.0f MB are available "
                             "beside the %d running", job.id, _shown(job.name), estimate.read(), available,
                             len(self.pool.running))
                return
            moved = self._move(job.id, "analysing", "analysis started", expect={"queued"})
            if moved is None:
                continue
            self._memory_wait_logged.discard(job.id)
            self._report(moved)
            self.pool.submit(self._request(moved), processes, estimate)

    def _request(self, job: JobRecord) -> JudgeRequest:
        """What the worker needs to judge `job`: its files, the config, the printer's answers."""
        cfg = self.config
        info = self.runner.info
        mine = job.settings or JobSettings()  # a person's settings for this job win over the config

        def pick(value, configured):
            return configured if value is None else value

        return JudgeRequest(
            job_id=job.id, name=job.name,
            model_path=_str(self.queue.file_path(job, "model")),
            gcode_path=_str(self.queue.file_path(job, "gcode")),
            reports_prefix=str(self.queue.reports_dir / Path(job.folder).name),
            profile=pick(mine.profile, cfg.profile), cli_resolution=cfg.resolution.as_cli_dict(),
            printer_hints=info.resolution_hints() if info is not None else {},
            printer_info=info.model_dump() if info is not None else None,
            rules=pick(mine.rules, [str(p) for p in cfg.rules]), homology=cfg.analysis.homology,
            persistence=cfg.analysis.persistence, supports=pick(mine.supports, cfg.analysis.supports),
            units=pick(mine.units, cfg.analysis.units), up=pick(mine.up, cfg.analysis.up),
            scale_to_height_mm=mine.scale_to_height_mm, reports=list(cfg.analysis.reports),
            gcode_allow=list(cfg.gcode.allow), toolpaths=cfg.analysis.toolpaths, workers=cfg.analysis.workers,
            display_names={str(self.queue.file_path(job, f)): f.name for f in job.files},
            sha256={str(self.queue.file_path(job, f)): f.sha256 for f in job.files if f.role in ("model", "gcode")},
            policy=cfg.policy.mode,
            # objects are cancelled in a stream only: an SD upload or a hand-off sends every object
            skip_held=cfg.objects.skip_held and cfg.printer.release in ("auto", "stream"),
            firmware_cancels=cfg.objects.firmware_cancels,
        )

    def _collect(self) -> None:
        if self._claim_more:  # no verdict while a burst is being claimed: a copy in it must find its original unfinished
            return
        results = self.pool.poll()
        try:
            if results:  # the freed workers take their next jobs first; the journal's bookkeeping follows
                self._analyse()
        finally:
            for result in results:
                self._judged(result)

    def _judged(self, result: JudgeResult) -> None:
        root = self.queue.root
        reports = {kind: _relative(path, root) for kind, path in result.reports.items()}
        report = reports.get("html") or reports.get("json")
        fields = dict(reasons=result.reasons, warnings=result.warnings, reports=reports, report=report,
                      resolution=result.resolution)
        if result.decision == "failed":
            job = self._move(result.job_id, "failed", result.reasons[0] if result.reasons else "failed",
                             expect={"analysing"}, **fields)
        elif result.decision == "hold":
            fields["reasons"] = retry_hints(result.reasons, result.job_id)
            job = self._move(result.job_id, "held", "; ".join(fields["reasons"]) or "held",
                             expect={"analysing"}, decision="hold", **fields)
        else:
            current = self.queue.get(result.job_id, transitions=False)
            mode = self._mode(current)
            judged = (f"{would_hold_line(result.would_hold)}. Released anyway (advisory mode)" if result.would_hold
                      else "judged release")
            fields["would_hold"] = result.would_hold
            if mode == "handoff":
                job = self._move(result.job_id, "released", f"{judged}; handed off (no G-code to send)",
                                 expect={"analysing"}, decision="release", release_mode=mode, **fields)
            else:
                skipped = ("; without held object(s) " + ", ".join(repr(n) for n in result.skip_objects)
                           + " (the firmware cancels them: M486)") if result.skip_objects else ""
                job = self._move(result.job_id, "ready", f"{judged}{skipped}; waiting for the printer ({mode})",
                                 expect={"analysing"}, decision="release", release_mode=mode,
                                 skip_objects=list(result.skip_objects), **fields)
        if job is not None:
            self._record_verdict(job, "hold" if result.holds else result.decision, result.holds)
            self._report(job, seconds=result.seconds)
            self._finished(job, logged=True)

    def _record_verdict(self, job: JobRecord, decision: str, holds: list[dict]) -> None:
        """Journal the judgement for `jobs stats`; a failure to do so is logged, never a change of the verdict."""
        # a plate printed without its held objects counts as held: those reasons were enforced
        action = {"held": "held", "failed": "failed"}.get(job.state, "held" if job.skip_objects else "released")
        try:
            self.queue.record_verdict(job.id, mode=self.config.policy.mode, decision=decision, action=action,
                                      holds=holds)
        except Exception as exc:  # noqa: BLE001 - the statistics lose one row; the job's own record stands
            log.warning("job %d: its verdict could not be added to the statistics: %s", job.id, exc)

    def _mode(self, job: JobRecord) -> str:
        has_gcode = job.file("gcode") is not None
        wanted = self.config.printer.release
        if not has_gcode:
            return "handoff"
        return "stream" if wanted == "auto" else wanted

    def _check_sd_jobs(self) -> None:
        """SD prints found running at start-up: the printer's M27 says whether they still are."""
        if not self._sd_to_check or not self.runner.first_attempt.is_set():
            return
        if not self.runner.connected or self.runner.current_job is not None:
            return
        job_id = self._sd_to_check.pop(0)
        from gatekeeper.printer.jobs import sd_printing

        try:
            running = sd_printing(self.runner.link)
        except GatekeeperError:
            running = False
        if running:
            log.info("job %d: the SD print still runs after the restart; watching it", job_id)
            self.runner.resume_sd(job_id)
        else:
            reason = ("interrupted: after a restart the printer no longer prints this SD file (it finished or "
                      "stopped while gatekeeper was down); check the bed, it is not started again automatically")
            job = self._move(job_id, "interrupted", reason, expect={"printing"}, reasons=[reason])
            if job is not None:
                self._finished(job)

    def _release(self) -> None:
        if self.queue.paused or self._stopping.is_set() or self._sd_to_check:
            return
        job = self.queue.first("ready")
        if job is None:
            return
        earlier = self.queue.first("queued"), self.queue.first("analysing")
        if any(e is not None and e.id < job.id for e in earlier):
            return  # arrival order: an earlier job is still being judged
        if job.release_mode == "handoff":  # a person released a job without G-code
            moved = self._move(job.id, "released", "handed off (no G-code to send)", expect={"ready"})
            if moved is not None:
                self._report(moved)
                self._finished(moved, logged=True)
            return
        if not self.runner.can_take or self.queue.count(["releasing", "printing", "awaiting_clear"]):
            return
        self.runner.start_release(job.id)

    def _requests(self) -> None:
        current = self.runner.current_job
        if current is None:
            return
        job = self.queue.get(current, transitions=False)
        if job.cancel_requested:
            self.runner.cancel_current(job.cancel_requested)

    # -- helpers --------------------------------------------------------------------------------

    def _move(self, job_id: int, state: str, reason: str, *, expect, **fields) -> JobRecord | None:
        try:
            return self.queue.transition(job_id, state, reason, expect=expect, **fields)
        except StateConflict as exc:
            log.info("job %d: %s (a person changed it first)", job_id, exc)
            return None
        except MoveFailed as exc:  # journaled; _retry_moves finishes it, and no other job waits for it
            self._stuck_logged.add(job_id)
            log.error("%s", exc)
            return None

    def _retry_moves(self) -> None:
        """Finish the state changes whose folder move failed (held/ not writable...), once a second."""
        now = time.monotonic()
        if now < self._next_move_retry:
            return
        self._next_move_retry = now + 1.0
        moved, waiting = self.queue.retry_pending()
        for job in moved:
            log.info("job %d: its files could be moved now", job.id)
            self._stuck_logged.discard(job.id)
            self._report(job)
            self._finished(job, logged=True)
        for job_id, problem in waiting.items():
            if job_id not in self._stuck_logged:
                self._stuck_logged.add(job_id)
                log.error("%s", problem)

    def _finished(self, job: JobRecord, *, logged: bool = False) -> None:
        """A job reached a state worth a printer notice or a notification (`logged`: already in the log)."""
        if job.state == "held" and self.runner is not None:
            self.runner.notice("held", job.id, job.name)
        elif job.state == "released" and job.release_mode == "handoff" and self.runner is not None:
            self.runner.notice("handoff", job.id, job.name)
        self.events.append((job.id, job.state, job.reason))
        if not logged:
            log.info("job %d %s: %s — %s", job.id, _shown(job.name), job.state, _shown(job.reason))
        self.notifier.notify(job)

    def _printer_finished(self, job: JobRecord) -> None:
        """The printer thread ended a job; one it held before sending (another printer, changed bytes) is a safety hold."""
        if job.state == "held":
            self._record_verdict(job, "hold", [Hold(RELEASE_CHECK, SAFETY, r).as_dict() for r in job.reasons])
        self._finished(job)

    def _report(self, job: JobRecord, seconds: float | None = None) -> None:
        took = f" ({seconds:.2f} s)" if seconds is not None else ""
        if job.state in ("queued", "analysing"):
            log.info("job %d %s: %s", job.id, _shown(job.name), job.state)
        else:
            log.info("job %d %s: %s%s — %s", job.id, _shown(job.name), job.state, took, _shown(job.reason))

    def _idle(self) -> bool:
        """--once: nothing left that can progress without a person."""
        if not self._first_poll_done or self.watcher.pending() or self._groups or self.pool.busy:
            return False
        if not self.runner.first_attempt.is_set() or not self.runner.idle or self._sd_to_check:
            return False
        if self.queue.count(["queued", "analysing", "releasing", "printing"]):
            return False
        ready = self.queue.first("ready")
        if ready is not None and not self.queue.paused:
            if ready.release_mode == "handoff":
                return False
            blocked = (not self.runner.connected or self.runner.mismatch is not None
                       or self.queue.count(["awaiting_clear"]) > 0)
            if not blocked:
                return False
        return True


def _check_references(config: DaemonConfig) -> None:
    """A misspelt profile or a broken rule file stops the daemon at start (exit 2), instead of holding every job."""
    from gatekeeper.profile_selection import AUTO, choose_profile

    if config.profile != AUTO:
        choose_profile(config.profile, None)  # loads it: a misspelt name stops here
    if config.rules:
        from gatekeeper.rules import load_rule_set

        missing = [p for p in config.rules if not Path(p).is_file()]
        if missing:
            raise ConfigError(f"rules: no such rule file {missing[0]}", config.source)
        load_rule_set([Path(p) for p in config.rules])


def _unread(reason: str) -> dict:
    """The policy.Hold of a file held without being read (always safety)."""
    return Hold(NOT_READ, SAFETY, reason).as_dict()


def _shown(name: str) -> str:
    """A job name safe for one log line (a name may hold newlines or escape sequences)."""
    return "".join(ch if ch.isprintable() else "?" for ch in name)


def _str(path: Path | None) -> str | None:
    return None if path is None else str(path)


def _relative(path: str, root: Path) -> str:
    try:
        return Path(path).resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return str(path)
