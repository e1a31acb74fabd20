"""The page (one HTML shell, its script and style) and the queue's reports; nothing else is served.

A report is served only when its name is one plain file name (no separator, no dot first) of a
regular file directly in reports/ (a symbolic link is never followed); an HTML report keeps its
own Content-Security-Policy and gets a sandbox on top, so its script runs in an opaque origin
that cannot use the page's session.
"""

from __future__ import annotations

import os
import stat
from importlib import resources

from aiohttp import web

from gatekeeper.http.context import context

__all__ = ["routes", "PAGE_CSP", "REPORT_CSP"]

routes = web.RouteTableDef()
PAGE_CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; "
            "frame-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
# on top of the report's own meta policy (both apply): a sandbox, and embedding only by the page
REPORT_CSP = ("sandbox allow-scripts; default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
              "img-src data:; frame-ancestors 'self'")
_TYPES = {".html": "text/html; charset=utf-8", ".json": "application/json", ".png": "image/png"}
_STATIC = {"app.js": "text/javascript; charset=utf-8", "app.css": "text/css; charset=utf-8"}


def _asset(name: str) -> bytes:
    return resources.files("gatekeeper.http").joinpath("static", name).read_bytes()


async def _shell(request: web.Request) -> web.Response:
    return web.Response(body=_asset("index.html"), content_type="text/html", charset="utf-8",
                        headers={"Content-Security-Policy": PAGE_CSP, "Cache-Control": "no-store"})


routes.get("/")(_shell)


@routes.get("/favicon.ico")
async def favicon(_request: web.Request) -> web.Response:
    return web.Response(status=204)

routes.get(r"/jobs/{job_id:[0-9]{1,12}}")(_shell)


@routes.get("/static/{name}")
async def static(request: web.Request) -> web.Response:
    name = request.match_info["name"]
    if name not in _STATIC:
        raise web.HTTPNotFound()
    return web.Response(body=_asset(name), headers={"Content-Type": _STATIC[name], "Cache-Control": "no-cache"})


def _report_file(reports_dir: str, name: str) -> tuple[str, os.stat_result] | None:
    if not name or "/" in name or "\\" in name or "\0" in name or name.startswith("."):
        return None
    path = os.path.join(reports_dir, name)
    if os.path.dirname(os.path.abspath(path)) != os.path.abspath(reports_dir):
        return None
    try:
        st = os.lstat(path)
    except OSError:
        return None
    return (path, st) if stat.S_ISREG(st.st_mode) else None


@routes.get("/reports/{name}")
async def report(request: web.Request) -> web.Response:
    ctx = context(request)
    name = request.match_info["name"]
    found = _report_file(str(ctx.queue.reports_dir), name)
    kind = os.path.splitext(name)[1].lower()
    if found is None or kind not in _TYPES:
        return web.json_response({"error": "no such report"}, status=404)
    path, _st = found
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    with os.fdopen(fd, "rb") as fh:
        body = await ctx.run(fh.read)
    headers = {"Content-Type": _TYPES[kind], "Cache-Control": "no-cache"}
    if kind == ".html":
        headers["Content-Security-Policy"] = REPORT_CSP
    return web.Response(body=body, headers=headers)
