"""Tell a person when a job needs them: a command, or a webhook POST with the report's PNG.

Both run in a background thread with a timeout, so a slow endpoint never stalls the queue;
a failure is logged and journaled, never raised.

Webhook: ``POST`` of ``multipart/form-data`` with a ``summary`` part (the job summary,
JSON) and, when the job has one, a ``report`` part (the PNG). Command: run with the summary
JSON on stdin and GATEKEEPER_JOB_ID, GATEKEEPER_JOB_STATE, GATEKEEPER_JOB_NAME,
GATEKEEPER_REPORT_PNG in the environment.
"""

from __future__ import annotations

import json
import logging
import os
import shlex
import subprocess
import threading
import urllib.request
import uuid
from pathlib import Path

from gatekeeper.config import NotifySettings
from gatekeeper.daemon.queue import JobRecord

__all__ = ["Notifier", "job_summary"]

log = logging.getLogger(__name__)


def job_summary(job: JobRecord, queue_root: Path) -> dict:
    """The JSON a notification carries: what happened to which job, and why."""
    return {
        "schema": "gatekeeper.job/1",
        "id": job.id,
        "name": job.name,
        "state": job.state,
        "decision": job.decision,
        "reason": job.reason,
        "reasons": job.reasons,
        "warnings": job.warnings,
        "would_hold": job.would_hold,
        "files": [f.name for f in job.files if f.role != "duplicate"],
        "last_acked": job.last_acked,
        "report": None if job.report is None else str(queue_root / job.report),
        "queue": str(queue_root),
    }


class Notifier:
    def __init__(self, settings: NotifySettings, queue_root: Path):
        self.settings = settings
        self.queue_root = queue_root
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()  # notify() is called from the main loop and the printer thread
        self.sent: list[tuple[int, str, str]] = []  # (job id, channel, outcome) for the journal and tests

    @property
    def enabled(self) -> bool:
        return bool(self.settings.command or self.settings.webhook)

    def wants(self, state: str) -> bool:
        return self.enabled and state in self.settings.on

    def notify(self, job: JobRecord) -> None:
        # an advisory release is announced once, as it is judged (ready, or released by handoff)
        would_hold = bool(job.would_hold) and job.state in ("ready", "released") and self.wants("would_hold")
        if not (self.wants(job.state) or would_hold):
            return
        thread = threading.Thread(target=self._send, args=(job,), name=f"notify-{job.id}", daemon=True)
        thread.start()
        with self._lock:
            self._threads = [t for t in self._threads if t.is_alive()] + [thread]

    def wait(self, timeout_s: float | None = None) -> None:
        """Wait for the notifications in flight (before a --once run exits)."""
        with self._lock:
            threads = list(self._threads)
        for thread in threads:
            thread.join(timeout_s if timeout_s is not None else self.settings.timeout_s + 1)

    def _png(self, job: JobRecord) -> Path | None:
        png = job.reports.get("png")
        return None if png is None else self.queue_root / png

    def _send(self, job: JobRecord) -> None:
        summary = job_summary(job, self.queue_root)
        png = self._png(job)
        if self.settings.command:
            self.sent.append((job.id, "command", self._run_command(job, summary, png)))
        if self.settings.webhook:
            self.sent.append((job.id, "webhook", self._post(summary, png)))

    def _run_command(self, job: JobRecord, summary: dict, png: Path | None) -> str:
        command = self.settings.command
        argv = shlex.split(command) if isinstance(command, str) else list(command)
        env = dict(os.environ, GATEKEEPER_JOB_ID=str(job.id), GATEKEEPER_JOB_STATE=job.state,
                   GATEKEEPER_JOB_NAME=job.name, GATEKEEPER_REPORT_PNG=str(png) if png else "")
        try:
            proc = subprocess.run(argv, input=json.dumps(summary).encode(), env=env, timeout=self.settings.timeout_s,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        except (OSError, subprocess.TimeoutExpired) as exc:
            log.warning("job %d: notify command failed: %s", job.id, exc)
            return f"error: {exc}"
        if proc.returncode != 0:
            log.warning("job %d: notify command exited %d: %s", job.id, proc.returncode,
                        proc.stderr.decode(errors="replace").strip()[:200])
        return f"exit {proc.returncode}"

    def _post(self, summary: dict, png: Path | None) -> str:
        boundary = uuid.uuid4().hex
        parts = [(b'Content-Disposition: form-data; name="summary"\r\nContent-Type: application/json\r\n\r\n',
                  json.dumps(summary).encode())]
        if png is not None and png.is_file():
            parts.append((b'Content-Disposition: form-data; name="report"; filename="report.png"\r\n'
                          b"Content-Type: image/png\r\n\r\n", png.read_bytes()))
        body = b"".join(b"--" + boundary.encode() + b"\r\n" + head + data + b"\r\n" for head, data in parts)
        body += b"--" + boundary.encode() + b"--\r\n"
        request = urllib.request.Request(self.settings.webhook, data=body, method="POST", headers={
            "Content-Type": f"multipart/form-data; boundary={boundary}", "User-Agent": "gatekeeper"})
        try:
            with urllib.request.urlopen(request, timeout=self.settings.timeout_s) as response:
                return f"http {response.status}"
        except Exception as exc:  # noqa: BLE001 - URLError, timeouts, refused connections: logged, never raised
            log.warning("webhook %s failed: %s", self.settings.webhook, exc)
            return f"error: {exc}"
