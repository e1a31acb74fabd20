"""The web server: an aiohttp application on its own event loop, in a thread of the daemon.

aiohttp was chosen for a Raspberry-Pi-class host (docs/http.md, "Why aiohttp"): one
dependency with wheels for aarch64 and armv7, streaming multipart uploads, server-sent events
on the same loop, and no second process. `HttpServer.start()` returns once the socket is
bound (a taken port is a ConfigError at start-up, not a silent thread death).
"""

from __future__ import annotations

import asyncio
import logging
import threading
from typing import Callable

from aiohttp import web

from gatekeeper.config import DaemonConfig, split_listen
from gatekeeper.daemon.queue import Queue
from gatekeeper.daemon.status import read_status
from gatekeeper.errors import ConfigError
from gatekeeper.http import api, octoprint, pages
from gatekeeper.http.auth import Sessions, auth_middleware
from gatekeeper.http.context import CHANGES, CONTEXT, Context
from gatekeeper.http.events import Changes, events_handler
from gatekeeper.http.keys import KeyStore

__all__ = ["HttpServer", "make_app"]

log = logging.getLogger("gatekeeper.http")


@web.middleware
async def _headers(request: web.Request, handler):
    """No sniffing, no referrer, no framing (a report may be framed by the page), no caching of the API."""
    try:
        response = await handler(request)
    except web.HTTPException as exc:
        if exc.content_type == "application/json":  # raised with our own {"error": ...}
            response = web.Response(status=exc.status, text=exc.text, content_type="application/json")
        else:
            response = web.json_response({"error": exc.reason}, status=exc.status)
    response.headers.setdefault("X-Content-Type-Options", "nosniff")
    response.headers.setdefault("Referrer-Policy", "no-referrer")
    framed = request.path.startswith("/reports/")
    response.headers.setdefault("X-Frame-Options", "SAMEORIGIN" if framed else "DENY")
    if request.path.startswith("/api/"):
        response.headers.setdefault("Cache-Control", "no-store")
    if request.method not in ("GET", "HEAD"):
        request.app[CONTEXT]._cache.clear()  # a change: the next read is fresh
    return response


def make_app(config: DaemonConfig, *, status: Callable[[], dict | None] | None = None) -> web.Application:
    """The application for `config`'s queue; `status` gives the printer's state (default: the daemon's file)."""
    host, _port = split_listen(config.http.listen or "0")
    queue = Queue(config.queue, create=False)
    ctx = Context(config=config, queue=queue, keys=KeyStore(queue.root), sessions=Sessions(config.http.session_hours),
                  status=status or (lambda: read_status(queue.root)), listen_host=host)
    app = web.Application(middlewares=[_headers, auth_middleware(ctx.keys, ctx.sessions, host)],
                          client_max_size=1 << 20)
    app[CONTEXT] = ctx
    changes = Changes(ctx)
    app[CHANGES] = changes
    app.router.add_get("/api/events", events_handler)
    for table in (api.routes, octoprint.routes, pages.routes):
        app.router.add_routes(table)

    async def on_startup(_app):
        changes.start()

    async def on_shutdown(_app):
        await changes.stop()

    async def on_cleanup(_app):
        ctx.executor.shutdown(wait=True)
        queue.close()

    app.on_startup.append(on_startup)
    app.on_shutdown.append(on_shutdown)
    app.on_cleanup.append(on_cleanup)
    return app


class HttpServer:
    """Runs `make_app` on HOST:PORT (config.http.listen) in a daemon thread until `stop()`."""

    def __init__(self, config: DaemonConfig, *, status: Callable[[], dict | None] | None = None):
        self.config = config
        self.status = status
        self.host, self.port = split_listen(config.http.listen)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="gatekeeper-http", daemon=True)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    def start(self) -> None:
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise ConfigError(f"http: cannot listen on {self.host}:{self.port}: {self._error}",
                              self.config.source) from None
        log.info("web page and API on %s", self.url)

    def _run(self) -> None:
        self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve())
        except BaseException as exc:  # noqa: BLE001 - reported by start()
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()
        self._loop.run_until_complete(self._runner.cleanup())
        self._loop.close()

    async def _serve(self) -> None:
        self._runner = web.AppRunner(make_app(self.config, status=self.status), access_log=None,
                                     handle_signals=False, shutdown_timeout=2.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port, reuse_address=True)
        try:
            await site.start()
        except BaseException:
            await self._runner.cleanup()
            raise
        self.port = site._server.sockets[0].getsockname()[1]  # the real port when 0 was asked

    def stop(self) -> None:
        if self._loop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=10)
