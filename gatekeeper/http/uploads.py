"""Who uploaded a file: once the daemon has claimed it as a job, the journal says so with the key's name.

The upload itself only lands a file in incoming/ (the daemon claims it as it claims any dropped
file, as actor "daemon"); this remembers name -> key until the file shows up in a job, then
journals "uploaded over HTTP" on that job with the actor ``key <name>``. Forgotten after an hour
(a file deleted from incoming/ before it was claimed).
"""

from __future__ import annotations

import threading
import time

__all__ = ["Uploads"]

_KEEP_S = 3600.0


class Uploads:
    def __init__(self):
        self._pending: dict[str, tuple[str, float]] = {}  # file name -> (actor, upload time)
        self._lock = threading.Lock()

    def add(self, name: str, actor: str) -> None:
        with self._lock:
            self._pending[name] = (actor, time.time())

    def attribute(self, queue) -> None:
        """Journal the uploader on each job that now holds an uploaded file (runs in the server's pool)."""
        with self._lock:
            now = time.time()
            self._pending = {n: v for n, v in self._pending.items() if now - v[1] < _KEEP_S}
            if not self._pending:
                return
            pending = dict(self._pending)
        since = min(at for _actor, at in pending.values()) - 1.0
        for job in reversed(queue.jobs()):
            if job.updated_at < since:
                continue
            for entry in job.files:
                hit = pending.get(entry.name)
                if hit is not None and job.created_at >= hit[1] - 1.0 or (hit and entry.role == "duplicate"):
                    queue.note(job.id, f"uploaded over HTTP: {entry.name}", actor=hit[0])
                    with self._lock:
                        self._pending.pop(entry.name, None)
                    del pending[entry.name]
