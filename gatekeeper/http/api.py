"""The JSON API (docs/http.md): the queue, a job, a person's overrides, the printer, page login.

Every override goes through gatekeeper.daemon.control, the same functions `gatekeeper jobs`
and `gatekeeper queue` call, with the key's name as the journal's actor.
"""

from __future__ import annotations

import json
import time

from aiohttp import web

from gatekeeper import __version__
from gatekeeper.daemon import control
from gatekeeper.daemon.queue import STATES, QueueError, StateConflict
from gatekeeper.errors import GatekeeperError
from gatekeeper.http import views
from gatekeeper.http.auth import SESSION_COOKIE, actor_of
from gatekeeper.http.context import CHANGES, REFRESH_S, context, json_error

__all__ = ["routes"]

routes = web.RouteTableDef()
_MAX_JSON = 64 * 1024
_ACTIONS = {
    "release": lambda ctx, q, i, reason, who, skip_objects=(): control.release_job(
        q, i, reason, config=ctx.config, who=who, skip_objects=skip_objects),
    "hold": lambda ctx, q, i, reason, who: control.hold_job(q, i, reason, who=who),
    "retry": lambda ctx, q, i, reason, who, settings=None: control.retry_job(q, i, reason, settings=settings, who=who),
    "cancel": lambda ctx, q, i, reason, who: control.cancel_job(q, i, reason, who=who),
    "remove": lambda ctx, q, i, reason, who: control.remove_job(q, i, reason, who=who),
}


async def _body(request: web.Request) -> dict:
    """The request's JSON object ({} without a body); HTTPBadRequest for anything else."""
    if not request.can_read_body:
        return {}
    raw = await request.content.read(_MAX_JSON + 1)
    if len(raw) > _MAX_JSON:
        raise web.HTTPRequestEntityTooLarge(max_size=_MAX_JSON, actual_size=len(raw))
    try:
        data = json.loads(raw or b"{}")
    except ValueError:
        raise web.HTTPBadRequest(text=json.dumps({"error": "the body is not JSON"}), content_type="application/json")
    if not isinstance(data, dict):
        raise web.HTTPBadRequest(text=json.dumps({"error": "the body must be a JSON object"}),
                                 content_type="application/json")
    return data


def _reason(data: dict) -> str | None:
    reason = data.get("reason")
    return reason if isinstance(reason, str) else None


def _retry_settings(data: dict):
    """The body's "settings" as JobSettings (None without); over HTTP a profile is a shipped name and rules
    stay on the host: a path given by a client must not make the server read its files."""
    from pydantic import ValidationError

    from gatekeeper.daemon.job_settings import JobSettings

    given = data.get("settings")
    if given is None:
        return None
    try:
        settings = JobSettings.model_validate(given)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise _bad(f"settings.{'.'.join(str(p) for p in first['loc'])}: {first['msg']}") from None
    if settings.rules is not None:
        raise _bad("rule files are chosen on the host: gatekeeper jobs retry N --rules FILE")
    if settings.profile is not None and (any(ch in settings.profile for ch in "/\\") or settings.profile[:1] in ".~"):
        raise _bad("over HTTP a profile is a shipped profile's name, not a path")
    return settings


def _skip_objects(data: dict) -> list[str]:
    """The body's "skip_objects": the names (or numbers) of a plate's objects to print without (docs/plates.md)."""
    given = data["skip_objects"]
    if not isinstance(given, list) or not all(isinstance(n, (str, int)) and not isinstance(n, bool) for n in given):
        raise _bad("skip_objects must be a list of object names or numbers")
    return [str(n) for n in given]


def _bad(message: str) -> web.HTTPBadRequest:
    return web.HTTPBadRequest(text=json.dumps({"error": message}), content_type="application/json")


def _queue_error(exc: QueueError) -> web.Response:
    text = exc.problem  # without the queue's path: the server's folders are not the client's business
    if isinstance(exc, StateConflict):
        return json_error(409, text)
    return json_error(404 if text.startswith("no job") else 400, text)


@routes.get("/api/queue")
async def get_queue(request: web.Request) -> web.Response:
    """The queue: {paused, jobs: [summary...]}; ?state=held&state=ready to filter."""
    ctx = context(request)
    states = request.query.getall("state", []) or None
    if states and any(s not in STATES for s in states):
        return json_error(400, f"unknown state; states are {', '.join(STATES)}")
    key = ("queue", tuple(states or ()))
    body = await ctx.cached(key, request.app[CHANGES].version or None,
                            lambda: json.dumps(views.queue_view(ctx.queue, states)).encode(), max_rate_s=REFRESH_S)
    return web.Response(body=body, content_type="application/json")


@routes.get("/api/jobs/{job_id:[0-9]{1,12}}")
async def get_job(request: web.Request) -> web.Response:
    ctx = context(request)
    job_id = int(request.match_info["job_id"])
    try:
        job = await ctx.run(ctx.queue.get, job_id)
    except QueueError as exc:
        return _queue_error(exc)
    return web.json_response(await ctx.run(views.job_detail, ctx.queue, job))


@routes.post("/api/jobs/{job_id:[0-9]{1,12}}/{action}")
async def post_job_action(request: web.Request) -> web.Response:
    """release (a reason is required) | hold | retry | cancel | remove, body {"reason": TEXT}.

    A release may carry {"skip_objects": ["box.stl"]}: the plate is printed without them (M486).

    A retry may carry {"settings": {"units": "m", "up": "y", "scale_to_height_mm": 40, "supports": true,
    "profile": NAME}} (daemon/job_settings.JobSettings).
    """
    ctx = context(request)
    action = _ACTIONS.get(request.match_info["action"])
    if action is None:
        return json_error(404, f"no such action; actions are {', '.join(_ACTIONS)}")
    data = await _body(request)
    who = actor_of(request["identity"])
    extra = {}
    if request.match_info["action"] == "retry":
        extra["settings"] = _retry_settings(data)
    if request.match_info["action"] == "release" and "skip_objects" in data:
        extra["skip_objects"] = _skip_objects(data)
    try:
        job = await ctx.run(action, ctx, ctx.queue, int(request.match_info["job_id"]), _reason(data), who, **extra)
    except QueueError as exc:
        return _queue_error(exc)
    except GatekeeperError as exc:  # a retry's profile that does not load, an object not on the plate
        return json_error(400, exc.problem)
    return web.json_response(views.job_summary(job))


@routes.post("/api/queue/{action:pause|start}")
async def post_queue(request: web.Request) -> web.Response:
    ctx = context(request)
    data = await _body(request)
    change = control.pause_queue if request.match_info["action"] == "pause" else control.start_queue
    await ctx.run(change, ctx.queue, _reason(data), who=actor_of(request["identity"]))
    return web.json_response({"paused": await ctx.run(lambda: ctx.queue.paused)})


@routes.post("/api/printer/clear")
async def post_clear(request: web.Request) -> web.Response:
    """A person confirms the bed is clear: the jobs awaiting it are done."""
    ctx = context(request)
    data = await _body(request)
    cleared = await ctx.run(control.clear_bed, ctx.queue, _reason(data), who=actor_of(request["identity"]))
    return web.json_response({"cleared": [views.job_summary(j) for j in cleared]})


async def _printer(request: web.Request) -> dict:
    ctx = context(request)
    moment = int(time.monotonic() / REFRESH_S)  # temperatures change without the journal
    return await ctx.cached("printer", (request.app[CHANGES].version, moment),
                            lambda: views.printer_view(ctx.queue, ctx.status_now()))


@routes.get("/api/printer")
async def get_printer(request: web.Request) -> web.Response:
    """OctoPrint's printer state (temperature.tool0/bed, state.flags) with everything under "gatekeeper"."""
    return web.json_response(views.octoprint_printer(await _printer(request)))


@routes.get("/api/job")
async def get_current_job(request: web.Request) -> web.Response:
    """OctoPrint's current-job shape: file name, completion (% of lines), printTime, printTimeLeft (s)."""
    return web.json_response(views.octoprint_job(await _printer(request)))


@routes.post("/api/login")
async def post_login(request: web.Request) -> web.Response:
    """Body {"key": KEY} (the page) or an X-Api-Key header with {"passive": true} (OctoPrint clients).

    Sets the session cookie (HttpOnly, SameSite=Strict) and answers {name, csrf}.
    """
    ctx = context(request)
    data = await _body(request)
    key = data.get("key") if isinstance(data.get("key"), str) else request.headers.get("X-Api-Key")
    name = ctx.keys.check(key)
    if name is None:
        return json_error(401, "wrong API key")
    token, csrf = ctx.sessions.create(name)
    response = web.json_response({"name": name, "csrf": csrf, "active": True, "admin": False})
    response.set_cookie(SESSION_COOKIE, token, httponly=True, samesite="Strict", path="/",
                        secure=request.secure, max_age=int(ctx.sessions.seconds))
    return response


@routes.post("/api/logout")
async def post_logout(request: web.Request) -> web.Response:
    context(request).sessions.drop(request.cookies.get(SESSION_COOKIE))
    response = web.json_response({"name": None})
    response.del_cookie(SESSION_COOKIE, path="/")
    return response


@routes.get("/api/session")
async def get_session(request: web.Request) -> web.Response:
    """Who the page is: {name (None: not logged in), csrf, version}."""
    identity = request["identity"]
    return web.json_response({"name": identity.name, "csrf": identity.csrf if identity.via == "session" else None,
                              "version": __version__})
