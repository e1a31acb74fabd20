"""The printer's state and the printing job's progress, for the web page, the API and `gatekeeper jobs`.

The daemon's printer thread knows the printer (connected, firmware, the last temperature
report); the journal knows the job (acknowledged lines, when it started printing). The
daemon writes a snapshot of the first to ``<queue>/printer-status.json`` once a second, so
`gatekeeper jobs` in another process shows the same as the page; `job_progress` joins it
with the journal and the G-code's own time estimate (printer/estimate.py).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import OrderedDict
from pathlib import Path

from gatekeeper.daemon.queue import JobRecord, Queue

__all__ = ["STATUS_FILE", "printer_status", "StatusPublisher", "read_status", "job_progress"]

STATUS_FILE = "printer-status.json"
_STALE_S = 30.0  # an older snapshot is from a daemon that is gone
_ESTIMATES: OrderedDict = OrderedDict()  # (job id, gcode path) -> TimeEstimate, the last few printed
_ESTIMATES_LOCK = threading.Lock()  # the web server's threads and the CLI share the cache


def printer_status(runner) -> dict:
    """What a PrinterRunner knows: {port, connected, error, firmware..., temperatures, temperatures_at, job_id}."""
    info, link = runner.info, runner.link
    stamped = getattr(link, "temperature", None) if link is not None else None
    temperatures = {}
    if stamped is not None:
        temperatures = {sensor: {"actual": actual, "target": target}
                        for sensor, (actual, target) in stamped[1].readings.items()}
    return {
        "port": runner.settings.port, "connected": runner.connected,
        "error": runner.mismatch or (None if runner.connected else runner.connect_error),
        "firmware": info.firmware_name if info else None, "firmware_version": info.firmware_version if info else None,
        "machine_type": info.machine_type if info else None, "printer_model": info.printer_model if info else None,
        "temperatures": temperatures, "temperatures_at": stamped[0] if stamped else None,
        "job_id": runner.current_job, "at": time.time(),
    }


class StatusPublisher:
    """Writes `printer_status(runner)` to the queue's STATUS_FILE at most once a second (temp + rename)."""

    def __init__(self, root: Path, runner):
        self.path = Path(root) / STATUS_FILE
        self.runner = runner
        self._next = 0.0

    def tick(self) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + 1.0
        temp = self.path.with_name(f".{STATUS_FILE}.tmp")
        temp.write_text(json.dumps(printer_status(self.runner)), encoding="utf-8")
        os.replace(temp, self.path)

    def close(self) -> None:
        """The daemon stops: no snapshot outlives it."""
        self.path.unlink(missing_ok=True)


def read_status(root: Path) -> dict | None:
    """The last snapshot a running daemon wrote, or None (no daemon, or it stopped over 30 s ago)."""
    try:
        status = json.loads((Path(root) / STATUS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return status if time.time() - status.get("at", 0) < _STALE_S else None


def job_progress(queue: Queue, job: JobRecord, *, now: float | None = None) -> dict | None:
    """A printing stream's progress (printer/estimate.stream_progress), or None for any other job.

    `job` must carry its transitions (elapsed runs from the one into "printing").
    """
    from gatekeeper.printer.estimate import read_estimate, stream_progress

    if job.state != "printing" or job.last_acked is None:
        return None
    started = next((t.at for t in reversed(job.transitions) if t.to_state == "printing" and t.from_state != "printing"),
                   None)
    gcode = queue.file_path(job, "gcode")
    if started is None or gcode is None:
        return None
    key = (job.id, str(gcode))
    with _ESTIMATES_LOCK:
        estimate = _ESTIMATES.get(key)
    if estimate is None:
        estimate = read_estimate(gcode)  # outside the lock: a big file takes a while
        with _ESTIMATES_LOCK:
            _ESTIMATES[key] = estimate
            while len(_ESTIMATES) > 4:
                _ESTIMATES.popitem(last=False)
    return stream_progress(estimate, job.last_acked, job.lines_total, (time.time() if now is None else now) - started)
