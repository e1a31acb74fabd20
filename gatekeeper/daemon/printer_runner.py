"""The daemon's one owner of the printer's port: a thread that connects, releases and notifies.

Every byte to the printer goes through this thread: releases (stream, SD upload + start),
hold and handoff notices (one M117 each) and make-safe sequences. One job at a time; the
main loop hands it the next job only when it is idle, so a long analysis in the worker
process never delays a line of a stream, and a stream never waits for an analysis.

Journal rules kept here: a job is `releasing` before its first line is sent, `printing`
while lines go out (progress journaled twice a second), and `awaiting_clear` (or `done`)
only after the ok of the final M400. Any failure mid-stream journals the job as
`interrupted` at the last acknowledged line. Whatever stopped a stream, the printer is made
safe on a fresh framing and the result confirmed by M105 (printer/safety.py) before the job's
reason is written, which says which; a printer that could not be confirmed safe is said so in
the log (error), the job's reason and its notification, and is tried again at the next connect.
"""

from __future__ import annotations

import logging
import os
import queue as queue_mod
import threading
import time
from typing import Callable

from gatekeeper.config import PrinterSettings
from gatekeeper.daemon.queue import JobRecord, Queue, StateConflict
from gatekeeper.errors import GatekeeperError, GcodeError, PrinterError
from gatekeeper.port_defaults import is_sim_port
from gatekeeper.profile_selection import AUTO

__all__ = ["PrinterRunner"]

log = logging.getLogger(__name__)

_PROGRESS_EVERY_S = 0.5
_TEMPERATURE_EVERY_S = 5.0


class PrinterRunner(threading.Thread):
    """Owns the PrinterLink; see the module docstring.

    Parameters
    ----------
    settings : PrinterSettings
    queue : Queue
        The journal (thread-safe; shared with the main loop).
    on_finished : callable(JobRecord)
        Called with a job after the runner moved it to a state a person may want to hear of.
    profile : str
        The config's ``profile`` (a job's own setting wins), for the printer checks before a release.
    """

    def __init__(self, settings: PrinterSettings, queue: Queue, *, on_finished: Callable[[JobRecord], None],
                 profile: str = AUTO):
        super().__init__(name="gatekeeper-printer", daemon=True)
        self.settings = settings
        self.profile = profile  # the config's profile: the printer checks before a release use it
        self.queue = queue
        self.on_finished = on_finished
        self.link = None
        self.info = None  # PrinterInfo after the first successful connect
        self.mismatch: str | None = None  # why no job may be released to this printer
        self.connect_error: str | None = None
        self.first_attempt = threading.Event()
        self.make_safe_on_connect = False  # a stream was in flight when the daemon died, or the last make-safe failed
        self._unsafe_job: int | None = None  # the job whose stop left the printer unconfirmed
        self.current_job: int | None = None
        self._actions: queue_mod.Queue = queue_mod.Queue()
        self._cancel = threading.Event()
        self._cancel_reason = ""
        self._stopping = threading.Event()
        self._next_connect = 0.0
        self._next_temperature = 0.0
        self._pending_notices = 0
        self._lock = threading.Lock()
        self.retry_after = 0.0  # monotonic time before which the printer takes no job (it was busy)

    # -- called from the main loop -------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.link is not None and not self.link.closed

    @property
    def can_take(self) -> bool:
        """Connected, no job of its own, not waiting out a busy printer."""
        return self.connected and self.current_job is None and time.monotonic() >= self.retry_after

    @property
    def idle(self) -> bool:
        with self._lock:
            return self.current_job is None and self._pending_notices == 0 and self._actions.empty()

    def start_release(self, job_id: int) -> None:
        with self._lock:
            if self.current_job is not None:
                raise RuntimeError("the printer is busy")
            self.current_job = job_id
            self._cancel.clear()
        self._actions.put(("release", job_id))

    def resume_sd(self, job_id: int) -> None:
        """Watch an SD print that was running when the daemon restarted."""
        with self._lock:
            self.current_job = job_id
            self._cancel.clear()
        self._actions.put(("watch_sd", job_id))

    def notice(self, kind: str, job_id: int, name: str) -> None:
        """Queue one M117 notice ("held" or "handoff") for when the printer is free."""
        with self._lock:
            self._pending_notices += 1
        self._actions.put((kind, job_id, name))

    def cancel_current(self, reason: str) -> None:
        self._cancel_reason = reason
        self._cancel.set()

    def stop(self, reason: str = "the gatekeeper service is stopping") -> None:
        self._stopping.set()
        if self.current_job is not None:
            self.cancel_current(reason)

    # -- the thread ----------------------------------------------------------------------------

    def run(self) -> None:
        try:
            while not self._stopping.is_set():
                if not self.connected and time.monotonic() >= self._next_connect:
                    self._connect()
                try:
                    action = self._actions.get(timeout=0.1)
                except queue_mod.Empty:
                    self._poll_temperature()
                    continue
                try:
                    self._do(action)
                except Exception as exc:  # noqa: BLE001 - the printer thread must survive anything
                    log.exception("printer action %s failed", action[0])
                    self._fail_current(f"internal error in the printer thread: {type(exc).__name__}: {exc}")
                finally:
                    if action[0] in ("held", "handoff"):
                        with self._lock:
                            self._pending_notices -= 1
                    elif action[0] in ("release", "watch_sd"):
                        with self._lock:
                            self.current_job = None
        finally:
            self._close_link()

    def _do(self, action: tuple) -> None:
        kind = action[0]
        if kind in ("held", "handoff"):
            _, job_id, name = action
            self._send_notice(kind, job_id, name)
        elif kind == "release":
            self._release(action[1])
        elif kind == "watch_sd":
            self._watch_sd(self.queue.get(action[1]))

    # -- connection ----------------------------------------------------------------------------

    def _connect(self) -> None:
        from gatekeeper.printer.link import PrinterLink
        from gatekeeper.printer.query import query_printer

        if is_sim_port(self.settings.port):
            import gatekeeper.printer.simulator  # noqa: F401 - registers the sim:// URL handler
        try:
            self.link = PrinterLink.open(self.settings.port, baud=self.settings.baud, timeout_s=self.settings.timeout_s)
            info = query_printer(self.link)
        except GatekeeperError as exc:
            self._close_link()
            self.connect_error = str(exc)
            self._next_connect = time.monotonic() + self.settings.reconnect_s
            log.warning("printer %s: %s (retrying in %g s)", self.settings.port, exc, self.settings.reconnect_s)
            self.first_attempt.set()
            return
        self.info, self.connect_error = info, None
        wanted = self.settings.machine_type
        if wanted and (info.machine_type or "").strip().lower() != wanted.strip().lower():
            self.mismatch = (f"the printer on {self.settings.port} reports MACHINE_TYPE "
                             f"{info.machine_type or '(none)'}, the config expects {wanted}: nothing is released to it")
            log.error(self.mismatch)
        else:
            self.mismatch = None
        log.info("printer %s connected: %s %s, machine type %s", self.settings.port, info.firmware_name,
                 info.firmware_version or "", info.machine_type)
        if self.make_safe_on_connect:  # a stream was in flight when gatekeeper stopped, or a make-safe failed
            self.make_safe_on_connect = False
            job_id = self._unsafe_job
            text = self._make_safe(job_id)
            if job_id is not None:
                self.queue.note(job_id, f"on reconnecting: {text}")
        self.first_attempt.set()

    def _poll_temperature(self) -> None:
        """M105 every few seconds while no job runs, for the status page (a job's own replies report during it)."""
        now = time.monotonic()
        if not self.connected or self.current_job is not None or now < self._next_temperature:
            return
        self._next_temperature = now + _TEMPERATURE_EVERY_S
        try:
            self.link.command("M105")
        except PrinterError as exc:
            log.warning("the printer did not answer M105: %s", exc)
            self._lost_link()

    def _close_link(self) -> None:
        if self.link is not None:
            try:
                self.link.close()
            except Exception:  # noqa: BLE001
                pass
            self.link = None

    def _lost_link(self) -> None:
        self._close_link()
        self._next_connect = time.monotonic() + self.settings.reconnect_s

    # -- notices -------------------------------------------------------------------------------

    def _send_notice(self, kind: str, job_id: int, name: str) -> None:
        from gatekeeper.printer.jobs import handoff_notice, hold_notice

        if not self.connected:
            self.queue.note(job_id, f"no {kind} notice on the printer: {self.connect_error or 'not connected'}")
            return
        try:
            text = (hold_notice if kind == "held" else handoff_notice)(self.link, name)
        except PrinterError as exc:
            self.queue.note(job_id, f"the {kind} notice failed: {exc}")
            self._lost_link()
            return
        self.queue.note(job_id, f"printer shows: M117 {text}")

    # -- releases ------------------------------------------------------------------------------

    def _fail_current(self, reason: str) -> None:
        if self.current_job is None:
            return
        try:
            job = self.queue.transition(self.current_job, "failed", reason,
                                        expect={"ready", "releasing", "printing"}, reasons=[reason])
            self.on_finished(job)
        except GatekeeperError:
            pass

    def _finish(self, job: JobRecord, state: str, reason: str, **fields) -> JobRecord:
        job = self.queue.transition(job.id, state, reason, expect={"ready", "releasing", "printing"}, **fields)
        self.on_finished(job)
        return job

    def _release(self, job_id: int) -> None:
        from gatekeeper.printer.jobs import sd_printing

        job = self.queue.get(job_id)
        if job.state != "ready":
            return
        if self.mismatch:
            self._finish(job, "held", self.mismatch, decision="hold", reasons=[self.mismatch])  # notice via on_finished
            return
        if not self.connected:
            return  # stays ready; the main loop offers it again once connected
        try:
            if sd_printing(self.link):
                log.info("job %d waits: the printer is running an SD print of its own", job.id)
                self.retry_after = time.monotonic() + self.settings.sd_poll_s
                return
        except PrinterError as exc:
            log.warning("the printer did not answer M27: %s", exc)
            self._lost_link()
            return
        source = self._judged_bytes(job)  # first: changed bytes are held as such, before any check reads them
        if source is None:
            return
        with source:
            if self._wrong_printer(job, source):  # reads that private copy: the bytes it checks are the ones sent
                return
            mode = job.release_mode or "stream"
            if job.skip_objects and mode != "stream":  # only a stream can tell the firmware to cancel them
                reason = f"objects to skip ({', '.join(job.skip_objects)}) need a stream release, not {mode}"
                self._finish(job, "held", reason, decision="hold", reasons=[reason])
                return
            try:
                job = self.queue.transition(job.id, "releasing", f"releasing to {self.settings.port} ({mode})",
                                            expect={"ready"})
            except StateConflict:
                return  # a person held or cancelled it in the meantime
            if mode == "sd":
                self._release_sd(job, source)
            else:
                self._stream(job, source)

    def _wrong_printer(self, job: JobRecord, source) -> bool:
        """Hold `job` (True) when `source`, its judged bytes, fail a printer check against the connected printer.

        It may have been judged before this printer answered, or against another one. A
        person's release (`jobs release`) is theirs and is not second-guessed.
        """
        from gatekeeper.daemon.printer_match import printer_mismatch

        entry = job.file("gcode")
        if job.override:
            return False
        # the private copy itself (it has no name); elsewhere the claimed file, which it was copied from
        path = f"/proc/self/fd/{source.fileno()}" if os.path.isdir("/proc/self/fd") else self.queue.file_path(job, entry)
        configured = (job.settings.profile if job.settings is not None else None) or self.profile
        try:
            reasons = printer_mismatch(path, configured, self.info)
        except GatekeeperError as exc:
            reasons = [str(exc).replace(str(path), entry.name)]
        if reasons:
            self._finish(job, "held", "; ".join(reasons), decision="hold", reasons=reasons)
        return bool(reasons)

    def _judged_bytes(self, job: JobRecord):
        """A private copy of the job's G-code that hashes as claimed and judged, or None (the job is held).

        A link, a FIFO or a file changed since its claim is never opened or sent (daemon/job_bytes.py).
        """
        from gatekeeper.daemon.job_bytes import snapshot

        entry = job.file("gcode")
        if entry is None:
            self._finish(job, "held", "the job has no G-code to send", decision="hold", reasons=["no G-code"])
            return None
        try:
            return snapshot(self.queue.file_path(job, entry), entry.sha256)
        except (GatekeeperError, OSError) as exc:
            reason = str(exc) if isinstance(exc, GatekeeperError) else f"{entry.name}: cannot read: {exc.strerror or exc}"
            reason = reason.replace(str(self.queue.file_path(job, entry)), entry.name)
            self._finish(job, "held", reason, decision="hold", reasons=[reason])
            return None

    def _progress(self, job: JobRecord):
        last = [0.0]

        def progress(acked: int, total: int | None, _resends: int) -> None:
            self._acked = acked
            now = time.monotonic()
            if now - last[0] >= _PROGRESS_EVERY_S:
                last[0] = now
                self.queue.update(job.id, last_acked=acked, lines_total=total)
        self._acked = 0
        return progress

    def _stream(self, job: JobRecord, gcode) -> None:
        from gatekeeper.gcode.words import max_command_length
        from gatekeeper.printer.jobs import release_stream, scan_gcode

        name = job.file("gcode").name
        extra = self._skip_plan(job, gcode)
        if extra is None:
            return
        try:
            total = scan_gcode(gcode, name=name, max_length=max_command_length(self.link.firmware)) + 1  # + M400
        except GcodeError as exc:
            self._finish(job, "held", str(exc), decision="hold", reasons=[str(exc)])
            return
        total += sum(len(commands) for commands in extra.values())
        job = self.queue.transition(job.id, "printing", f"streaming {total} lines", expect={"releasing"},
                                    lines_total=total, last_acked=0)
        progress = self._progress(job)
        try:
            result = release_stream(self.link, gcode, progress=progress, cancel=self._cancel, name=name, extra=extra)
        except GcodeError as exc:
            self._finish(job, "held", str(exc), decision="hold", reasons=[str(exc)])
            return
        except PrinterError as exc:
            last = getattr(exc, "last_acked", self._acked)
            reason = f"interrupted at line {last} of {total}: {exc}; {self._make_safe(job.id, exc)}"
            self._finish(job, "interrupted", reason, reasons=[reason], last_acked=last)
            return
        if result.cancelled or result.lines_acked < total:
            self._stopped(job, result.lines_acked, total)
            return
        done = "awaiting_clear" if self.settings.require_clear else "done"
        self._finish(job, done, f"printed: the final M400 was acknowledged ({result.lines_acked} lines, "
                                f"{result.resends} resends)", last_acked=result.lines_acked)

    def _skip_plan(self, job: JobRecord, gcode) -> dict[int, list[str]] | None:
        """The M486 commands that cancel the job's skipped objects ({} when none); None: the job was held.

        The firmware is asked first (`takes_m486`): one that does not run M486 would print them.
        """
        if not job.skip_objects:
            return {}
        from gatekeeper.gcode.objects import find_objects, m486_plan, read_labels
        from gatekeeper.printer.jobs import takes_m486

        names = ", ".join(repr(n) for n in job.skip_objects)
        try:
            labels = read_labels(gcode)
            plan = m486_plan(labels, [o.index for o in find_objects(labels, job.skip_objects)])
            if not takes_m486(self.link):
                raise GcodeError(f"the printer answered M486 with 'Unknown command': it cannot print the plate "
                                 f"without {names}; nothing was sent")
        except (GcodeError, PrinterError) as exc:
            reason = f"{job.file('gcode').name}: {exc.problem if isinstance(exc, GcodeError) else exc}"
            self._finish(job, "held", reason, decision="hold", reasons=[reason])
            return None
        log.info("job %d: printing without %s (M486 cancels them)", job.id, names)
        return plan

    def _stopped(self, job: JobRecord, acked: int, total: int | None) -> None:
        """A cancel (person or SIGTERM) stopped the stream after the acknowledged line."""
        reason = self._cancel_reason or "stopped"
        safe = self._make_safe(job.id)
        state = "cancelled" if reason.startswith("cancelled") else "interrupted"
        text = f"{reason}: interrupted at line {acked} of {total}; {safe}"
        self._finish(job, state, text, reasons=[text], last_acked=acked, cancel_requested=None)

    def _make_safe(self, job_id: int | None, exc: PrinterError | None = None) -> str:
        """Renumber, make safe, confirm with M105 (printer/safety.py); the sentence for the job's reason.

        Unconfirmed (halted, disconnected, silent, a heater still set) is logged as an error, the
        link is dropped and the make-safe is tried again at the next connect.
        """
        from gatekeeper.printer.link import PrinterDisconnected
        from gatekeeper.printer.safety import SafeState, make_safe_and_confirm

        if isinstance(exc, PrinterDisconnected) or not self.connected:
            state = SafeState((), False, f"the printer is not connected ({exc or self.connect_error or 'no link'}); "
                                         "it will be made safe when it reconnects")
        else:
            state = make_safe_and_confirm(self.link)
        if state.confirmed:
            log.info("printer %s: %s", self.settings.port, state.summary)
            self._unsafe_job = None
        else:
            log.error("printer %s%s: %s", self.settings.port, f" (job {job_id})" if job_id else "", state.summary)
            self._lost_link()
            self.make_safe_on_connect = True
            self._unsafe_job = job_id
        return state.summary

    def _release_sd(self, job: JobRecord, gcode) -> None:
        from gatekeeper.printer.jobs import list_sd, make_sd_name, release_sd

        try:
            sd_name = make_sd_name(job.name, taken=set(list_sd(self.link)))
            progress = self._progress(job)
            self.queue.note(job.id, f"uploading to the SD card as {sd_name}")
            release_sd(self.link, gcode, sd_name, progress=progress, name=job.file("gcode").name)
        except GcodeError as exc:
            self._finish(job, "held", str(exc), decision="hold", reasons=[str(exc)])
            return
        except PrinterError as exc:
            reason = f"the SD upload failed, nothing was started: {exc}; {self._make_safe(job.id, exc)}"
            self._finish(job, "failed", reason, reasons=[reason])
            return
        job = self.queue.transition(job.id, "printing", f"SD print of {sd_name} started (M23 + M24)",
                                    expect={"releasing"})
        self._watch_sd(job)

    def _watch_sd(self, job: JobRecord) -> None:
        from gatekeeper.printer.jobs import sd_printing

        while True:
            if self._cancel.wait(self.settings.sd_poll_s):
                reason = self._cancel_reason or "stopped"
                if reason.startswith("cancelled"):
                    try:
                        self.link.command("M524")  # abort the SD print
                        reason += ": SD print aborted with M524"
                    except PrinterError as exc:
                        reason += f" (M524 was not acknowledged: {exc})"
                    reason += f"; {self._make_safe(job.id)}"
                    self._finish(job, "cancelled", reason, reasons=[reason])
                # a stopping daemon leaves an SD print running: it is the printer's own; the restart watches it
                return
            try:
                running = sd_printing(self.link)
            except PrinterError as exc:
                reason = f"the printer stopped answering during the SD print: {exc}"
                self._finish(job, "interrupted", reason, reasons=[reason])
                self._lost_link()
                return
            if not running:
                break
        try:
            self.link.command("M400")
        except PrinterError as exc:
            self._finish(job, "interrupted", f"the final M400 was not acknowledged: {exc}", reasons=[str(exc)])
            return
        done = "awaiting_clear" if self.settings.require_clear else "done"
        self._finish(job, done, "printed from the SD card: M27 reports it finished, the final M400 was acknowledged")
