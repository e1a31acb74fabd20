"""What slicers send an OctoPrint host: GET /api/version and POST /api/files/local (multipart).

PrusaSlicer's OctoPrint client (src/slic3r/Utils/OctoPrint.cpp) checks that /api/version has
an "api" field and a "text" starting with "OctoPrint", then posts the parts ``print``,
``path`` and ``file``; Cura's OctoPrintPlugin posts ``path``, ``file`` and maybe ``select``
and ``print``, and reads the Location header of the 201. The file lands in incoming/ the way
a dropped file does: written under a temporary dot-name (the watcher ignores it), then
linked to its own name in one step, so the daemon never sees half a file. ``path``,
``select`` and ``print`` are read and ignored: incoming/ is flat, and the gatekeeper, not the
slicer, decides whether a job prints.
"""

from __future__ import annotations

import os
import secrets
from urllib.parse import quote

from aiohttp import web
from aiohttp.http_exceptions import BadHttpMessage

from gatekeeper import __version__
from gatekeeper.daemon.service import role_of
from gatekeeper.http.auth import actor_of
from gatekeeper.http.context import context

__all__ = ["routes", "upload_name_problem", "OCTOPRINT_API_VERSION"]

routes = web.RouteTableDef()
OCTOPRINT_API_VERSION = "0.1"  # what OctoPrint 1.x answers as "api"
_SERVER_VERSION = "1.10.0"  # the OctoPrint release whose upload API this follows
_FIELD_LIMIT = 4096
_CHUNK = 1 << 16


def _text(status: int, message: str) -> web.Response:
    # text/plain: Cura shows a text/plain error body to the user, PrusaSlicer shows any body
    return web.Response(status=status, text=message, content_type="text/plain")


def upload_name_problem(name: str | None) -> str | None:
    """Why an uploaded file name is refused, or None: path separators, control or markup characters, dotfiles."""
    if not name:
        return "the upload has no file name"
    if "/" in name or "\\" in name:
        return "a file name with a path separator is refused"
    if any(not ch.isprintable() for ch in name):
        return "a file name with control characters is refused"
    if any(ch in "<>\"'`&" for ch in name):
        return "a file name with markup characters (< > \" ' ` &) is refused"
    if name.startswith(".") or name in ("", ".", ".."):
        return "a file name starting with a dot is refused (the queue ignores hidden files)"
    if len(name.encode("utf-8")) > 200:
        return "a file name over 200 bytes is refused"
    if role_of(name) == "other":
        return f"{name}: not a model or G-code file (STL/OBJ/PLY/OFF/3MF/point files, .gcode/.gco/.g/.bgcode)"
    return None


@routes.get("/api/version")
async def get_version(request: web.Request) -> web.Response:
    return web.json_response({"api": OCTOPRINT_API_VERSION, "server": _SERVER_VERSION,
                              "text": f"OctoPrint {_SERVER_VERSION} (gatekeeper {__version__}: an OctoPrint-style "
                                      f"upload API in front of a print queue)"})


@routes.get("/api/settings")
async def get_settings(request: web.Request) -> web.Response:
    """The few settings OctoPrint clients ask for: no SD upload, no webcam, no plugins."""
    return web.json_response({"feature": {"sdSupport": False}, "webcam": {}, "plugins": {}})


@routes.get("/api/printerprofiles")
async def get_printer_profiles(request: web.Request) -> web.Response:
    printer = context(request).config.printer
    return web.json_response({"profiles": {"_default": {"id": "_default", "name": printer.name, "current": True,
                                                        "default": True, "model": printer.machine_type or ""}}})


async def _save(field, incoming, limit: int) -> tuple[str, int]:
    """Stream the part to incoming/.upload-<random>.part; (temp path, bytes). Raises HTTPRequestEntityTooLarge."""
    temp = os.path.join(incoming, f".upload-{secrets.token_hex(8)}.part")
    size = 0
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o640)
    try:
        with os.fdopen(fd, "wb") as fh:
            while chunk := await field.read_chunk(_CHUNK):
                size += len(chunk)
                if size > limit:
                    raise web.HTTPRequestEntityTooLarge(max_size=limit, actual_size=size)
                fh.write(chunk)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        os.unlink(temp)
        raise
    return temp, size


@routes.post("/api/files/{location:local|sdcard}")
async def post_files(request: web.Request) -> web.Response:
    """An upload into incoming/: 201 with OctoPrint's answer and a Location header."""
    ctx = context(request)
    if request.match_info["location"] != "local":
        return _text(409, "the gatekeeper has no SD card: upload to local")
    limit = int(ctx.config.http.max_upload_mb * 1e6)
    if request.content_length is not None and request.content_length > limit + 64 * 1024:
        return _text(413, f"the upload is larger than the limit of {ctx.config.http.max_upload_mb:g} MB")
    try:
        reader = await request.multipart()
    except (AssertionError, ValueError, KeyError):
        return _text(400, "expected a multipart/form-data upload with a part named file")
    saved = name = None
    try:
        while (part := await reader.next()) is not None:
            if part.name == "file" and saved is None:
                name = part.filename
                problem = upload_name_problem(name)
                if problem is not None:
                    return _text(400, problem)
                saved = await _save(part, ctx.queue.incoming, limit)
            else:
                await part.read_chunk(_FIELD_LIMIT)  # path / select / print: read and ignored
        if saved is None:
            return _text(400, "expected a multipart/form-data upload with a part named file")
        final = os.path.join(ctx.queue.incoming, name)
        try:
            os.link(saved[0], final)  # atomic and never replaces a file still waiting in incoming/
        except FileExistsError:
            return _text(409, f"{name} is already waiting in incoming/; upload it under another name")
        ctx.uploads.add(name, actor_of(request["identity"]))
    except web.HTTPRequestEntityTooLarge:
        return _text(413, f"the upload is larger than the limit of {ctx.config.http.max_upload_mb:g} MB")
    except (BadHttpMessage, ValueError) as exc:
        return _text(400, f"a malformed multipart upload: {exc.message if hasattr(exc, 'message') else exc}"[:200])
    finally:
        if saved is not None:
            os.unlink(saved[0])
    location = f"{request.scheme}://{request.host}/api/files/local/{quote(name)}"
    entry = {"name": name, "display": name, "path": name, "origin": "local",
             "refs": {"resource": location}, "size": saved[1]}
    return web.json_response({"files": {"local": entry}, "done": True, "effectiveSelect": False,
                              "effectivePrint": False}, status=201, headers={"Location": location})
