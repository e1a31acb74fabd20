"""The JSON shapes of the API: a job, the queue, the printer (OctoPrint's /api/printer and /api/job too).

Plain functions of the journal and a printer-status dict (daemon/status.py), run in a worker
thread of the server; URLs of reports are relative to the server's root.
"""

from __future__ import annotations

from urllib.parse import quote

from gatekeeper.daemon.queue import JobRecord, Queue
from gatekeeper.daemon.status import job_progress
from gatekeeper.policy import would_hold_line

__all__ = ["job_summary", "job_detail", "queue_view", "printer_view", "octoprint_printer", "octoprint_job"]


def _report_urls(job: JobRecord) -> dict[str, str]:
    # reports are reports/<name>; the name is quoted for the URL (it may hold any printable character)
    return {kind: "/reports/" + quote(path.rsplit("/", 1)[-1], safe="")
            for kind, path in job.reports.items() if path.startswith("reports/")}


def _advisory(job: JobRecord) -> str | None:
    """The would-hold sentence of a job advisory mode released, else None."""
    return would_hold_line(job.would_hold) if job.would_hold else None


def job_summary(job: JobRecord) -> dict:
    """One row of the queue table: no transitions, no resolution."""
    data = job.model_dump(mode="json", exclude={"transitions", "resolution"})
    data["reason"] = job.reason
    data["first_reason"] = job.reasons[0] if job.reasons else _advisory(job) or job.reason
    data["report_urls"] = _report_urls(job)
    return data


def job_detail(queue: Queue, job: JobRecord) -> dict:
    """A job with its transitions, files, resolution, report URLs and, while printing, its progress."""
    data = job.model_dump(mode="json")
    data["reason"] = job.reason
    data["report_urls"] = _report_urls(job)
    data["progress"] = job_progress(queue, job)
    data["advisory"] = _advisory(job)
    return data


def queue_view(queue: Queue, states: list[str] | None = None) -> dict:
    return {"paused": queue.paused, "jobs": [job_summary(j) for j in queue.jobs(states, transitions=True)]}


def printer_view(queue: Queue, status: dict | None) -> dict:
    """The printer, the job it prints (with progress) and the jobs awaiting a clear bed."""
    status = dict(status or {"connected": False, "error": "the daemon is not running", "temperatures": {}})
    printing = None
    if status.get("job_id") is not None:
        job = queue.get(status["job_id"])
        printing = {"id": job.id, "name": job.name, "state": job.state, "release_mode": job.release_mode,
                    "progress": job_progress(queue, job)}
    status["printing"] = printing
    status["awaiting_clear"] = [{"id": j.id, "name": j.name} for j in queue.jobs(["awaiting_clear"])]
    status["paused"] = queue.paused
    return status


def _octoprint_state(view: dict) -> tuple[str, dict]:
    printing = view.get("printing") is not None
    connected = bool(view.get("connected"))
    text = "Printing" if printing else "Operational" if connected else "Offline"
    flags = {"operational": connected, "printing": printing, "paused": False, "pausing": False,
             "cancelling": False, "ready": connected and not printing and not view.get("awaiting_clear"),
             "error": bool(view.get("error")) and not connected, "closedOrError": not connected,
             "sdReady": False, "finishing": False, "resuming": False}
    return text, flags


def octoprint_printer(view: dict) -> dict:
    """OctoPrint's GET /api/printer shape (tool0/bed temperatures, state flags), plus "gatekeeper": view."""
    text, flags = _octoprint_state(view)
    temps = {}
    for sensor, reading in (view.get("temperatures") or {}).items():
        name = {"T": "tool0", "B": "bed", "C": "chamber"}.get(sensor) or (
            f"tool{sensor[1:]}" if sensor[:1] == "T" and sensor[1:].isdigit() else None)
        if name is not None:
            temps[name] = {"actual": reading["actual"], "target": reading["target"], "offset": 0}
    return {"state": {"text": text, "flags": flags}, "temperature": temps, "sd": {"ready": False},
            "gatekeeper": view}


def octoprint_job(view: dict) -> dict:
    """OctoPrint's GET /api/job shape: the printing job's file, completion, printTime, printTimeLeft."""
    text, _flags = _octoprint_state(view)
    printing = view.get("printing") or {}
    progress = printing.get("progress") or {}
    return {
        "job": {"file": {"name": printing.get("name"), "origin": "local", "path": printing.get("name")},
                "estimatedPrintTime": progress.get("estimate_s"), "user": None},
        "progress": {"completion": progress.get("percent"), "filepos": progress.get("lines_acked"),
                     "printTime": progress.get("elapsed_s"), "printTimeLeft": progress.get("eta_s"),
                     "printTimeLeftOrigin": "estimate" if progress.get("eta_s") is not None else None},
        "state": text,
    }
