"""The live event stream (server-sent events): one poller of the journal for every subscriber.

Every 0.3 s the poller reads the journal's version (last transition id, last job update, the
pause flag) and the printer's state; a change sends ``event: queue`` or ``event: printer`` to
every open stream, and the page re-reads the API. Nothing is pushed that the API does not
also answer, so a missed event costs only a later refresh.
"""

from __future__ import annotations

import asyncio
import json
import logging
import sqlite3
import threading
from pathlib import Path

from aiohttp import web

from gatekeeper.http.context import CHANGES, REFRESH_S


__all__ = ["Changes", "JournalVersion", "events_handler"]

log = logging.getLogger(__name__)
_POLL_S = 0.3
_HEARTBEAT_S = 15.0


class JournalVersion:
    """(last transition id, last job update, job count, paused) from a read-only connection of its own."""

    def __init__(self, root: Path):
        uri = (Path(root) / "journal.sqlite3").resolve().as_uri() + "?mode=ro"
        self._db = sqlite3.connect(uri, uri=True, timeout=30.0, check_same_thread=False)
        self._lock = threading.Lock()

    def __call__(self) -> tuple:
        with self._lock:
            self._db.execute("BEGIN")  # one snapshot for the three reads
            try:
                last = self._db.execute("SELECT COALESCE(MAX(id), 0) FROM transitions").fetchone()[0]
                updated, count = self._db.execute("SELECT COALESCE(MAX(updated_at), 0), COUNT(*) FROM jobs").fetchone()
                paused = self._db.execute("SELECT value FROM meta WHERE key = 'paused'").fetchone()
            finally:
                self._db.execute("COMMIT")
        return last, updated, count, bool(paused and paused[0] == "1")

    def close(self) -> None:
        with self._lock:
            self._db.close()


def _printer_digest(status: dict | None) -> str:
    status = status or {}
    temps = {k: [round(v["actual"] or 0), v["target"]] for k, v in (status.get("temperatures") or {}).items()}
    return json.dumps([status.get("connected"), status.get("error"), status.get("job_id"), temps], sort_keys=True)


class Changes:
    """Polls for changes while the server runs; `version` is the journal's latest."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.journal = JournalVersion(ctx.queue.root)
        self.version: tuple = ()
        self.subscribers: set[asyncio.Queue] = set()
        self._task: asyncio.Task | None = None
        self._printer = ""
        self._changed_at: float | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._poll())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
        for queue in list(self.subscribers):
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(None)  # each stream ends
        self.journal.close()

    async def _poll(self) -> None:
        while True:
            try:
                version = await self.ctx.run(self.journal)
                printer = _printer_digest(self.ctx.status_now())
                now = asyncio.get_running_loop().time()
                if version != self.version:
                    self.version = version
                    self._changed_at = now
                    self._send("queue", {"version": list(version)})
                    await self.ctx.run(self.ctx.uploads.attribute, self.ctx.queue)
                elif self._changed_at is not None and now - self._changed_at > REFRESH_S:
                    self._changed_at = None  # the trailing event: the views cached meanwhile are stale now
                    self._send("queue", {"version": list(version)})
                if printer != self._printer:
                    self._printer = printer
                    self._send("printer", {})
            except asyncio.CancelledError:
                raise
            except Exception:  # noqa: BLE001 - the stream must survive a busy journal
                log.exception("the event poller failed once")
            await asyncio.sleep(_POLL_S)

    def _send(self, kind: str, data: dict) -> None:
        for queue in list(self.subscribers):
            if queue.full():  # a client that does not read loses old events, never the server's memory
                queue.get_nowait()
            queue.put_nowait((kind, data))


async def events_handler(request: web.Request) -> web.StreamResponse:
    """GET /api/events: ``text/event-stream`` of queue and printer changes, a comment every 15 s."""
    changes: Changes = request.app[CHANGES]
    response = web.StreamResponse(headers={"Content-Type": "text/event-stream", "Cache-Control": "no-store",
                                           "X-Accel-Buffering": "no"})
    await response.prepare(request)
    queue: asyncio.Queue = asyncio.Queue(maxsize=16)
    changes.subscribers.add(queue)
    try:
        await response.write(b"retry: 2000\n\nevent: hello\ndata: {}\n\n")
        while True:
            try:
                item = await asyncio.wait_for(queue.get(), _HEARTBEAT_S)
            except asyncio.TimeoutError:
                await response.write(b": ping\n\n")
                continue
            if item is None:
                break
            kind, data = item
            await response.write(f"event: {kind}\ndata: {json.dumps(data)}\n\n".encode())
    except (ConnectionResetError, asyncio.CancelledError):
        pass
    finally:
        changes.subscribers.discard(queue)
    return response
