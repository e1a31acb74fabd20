"""What every handler shares: the queue, the config, the keys, the sessions, the printer status, a thread pool."""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

from aiohttp import web

from gatekeeper.config import DaemonConfig
from gatekeeper.daemon.queue import Queue
from gatekeeper.http.auth import Sessions
from gatekeeper.http.keys import KeyStore
from gatekeeper.http.uploads import Uploads

__all__ = ["Context", "CONTEXT", "CHANGES", "context", "json_error"]

CONTEXT = web.AppKey("gatekeeper", object)
REFRESH_S = 0.5  # the queue and printer views are recomputed at most this often, however many clients ask
CHANGES = web.AppKey("changes", object)  # events.Changes: the journal's version and the event streams


@dataclass
class Context:
    config: DaemonConfig
    queue: Queue  # the server's own connection to the journal (WAL: its reads never block the daemon)
    keys: KeyStore
    sessions: Sessions
    status: Callable[[], dict | None]  # the printer's state (daemon/status.printer_status or the file)
    listen_host: str
    uploads: Uploads = field(default_factory=Uploads)
    executor: ThreadPoolExecutor = field(default_factory=lambda: ThreadPoolExecutor(2, thread_name_prefix="gk-http"))
    _cache: dict = field(default_factory=dict)

    async def run(self, fn, *args, **kwargs):
        """fn(*args, **kwargs) in the pool: journal reads and writes never stall the event loop."""
        return await asyncio.get_running_loop().run_in_executor(self.executor, lambda: fn(*args, **kwargs))

    async def cached(self, key, version, fn, *args, max_rate_s: float = 0.0):
        """fn(*args) once per `version` of the journal, shared by every request that asks meanwhile
        (20 clients polling at once cost one query and one serialisation).

        With `max_rate_s`, a value is reused for that long even when the version moved on (a flood
        of jobs changes it several times a second); the event stream sends a trailing event after
        the last change (events.Changes), so a page still ends up with the latest state.
        """
        hit = self._cache.get(key)
        fresh = hit is not None and (hit[0] == version or time.monotonic() - hit[2] < max_rate_s)
        if not fresh:
            hit = (version, asyncio.ensure_future(self.run(fn, *args)), time.monotonic())
            self._cache[key] = hit
        try:
            return await asyncio.shield(hit[1])
        except Exception:
            if self._cache.get(key) is hit:
                del self._cache[key]
            raise

    def status_now(self, max_age_s: float = REFRESH_S) -> dict | None:
        hit = self._cache.get("status")
        if hit is None or time.monotonic() - hit[0] > max_age_s:
            hit = (time.monotonic(), self.status())
            self._cache["status"] = hit
        return hit[1]


def context(request: web.Request) -> Context:
    return request.app[CONTEXT]


def json_error(status: int, message: str) -> web.Response:
    return web.json_response({"error": message}, status=status)
