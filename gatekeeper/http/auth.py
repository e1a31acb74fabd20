"""Who a request is and what it may do: API keys, page sessions with a CSRF token, loopback, Origin.

Rules (docs/http.md, "Security"):
- ``X-Api-Key`` names a key (keys.py); a wrong key is refused on every route (401).
- A page login sets a session cookie (HttpOnly, SameSite=Strict); a change made with it must
  carry the session's CSRF token in ``X-CSRF-Token``.
- Without a key or session, only reads are answered, and only to loopback clients that address
  the server by a loopback name (a DNS-rebinding page names its own host) and come through no
  proxy (a proxy's ``X-Forwarded-For`` / ``Forwarded`` makes it a remote request).
- A change whose ``Origin`` is another host, or that the browser marks ``Sec-Fetch-Site:
  cross-site``/``same-site``, is refused (403) whatever it carries.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
import threading
import time
from dataclasses import dataclass
from urllib.parse import urlsplit

from aiohttp import web

__all__ = ["Identity", "Sessions", "SESSION_COOKIE", "auth_middleware", "actor_of", "PUBLIC_READS"]

SESSION_COOKIE = "gatekeeper_session"
_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
_LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
# answered to anyone: the page shell and its script hold no queue data; login needs no identity yet
PUBLIC_READS = frozenset({"/", "/favicon.ico", "/static/app.js", "/static/app.css", "/api/session"})


@dataclass(frozen=True)
class Identity:
    name: str | None  # the key's name; None: anonymous
    via: str | None = None  # "key" | "session"
    csrf: str | None = None


def actor_of(identity: Identity) -> str:
    """The journal's actor for a change made over HTTP."""
    return f"key {identity.name}"


@dataclass
class _Session:
    name: str
    csrf: str
    expires: float


class Sessions:
    """Page logins in memory (a restart logs everyone out): token -> key name, CSRF token, expiry."""

    def __init__(self, hours: float, limit: int = 1000):
        self.seconds = hours * 3600.0
        self.limit = limit
        self._items: dict[str, _Session] = {}
        self._lock = threading.Lock()

    def create(self, name: str) -> tuple[str, str]:
        token, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
        now = time.time()
        with self._lock:
            self._items = {t: s for t, s in self._items.items() if s.expires > now}
            while len(self._items) >= self.limit:
                self._items.pop(next(iter(self._items)))
            self._items[token] = _Session(name, csrf, now + self.seconds)
        return token, csrf

    def get(self, token: str | None) -> _Session | None:
        with self._lock:
            session = self._items.get(token or "")
        return session if session is not None and session.expires > time.time() else None

    def drop(self, token: str | None) -> None:
        with self._lock:
            self._items.pop(token or "", None)

    def drop_name(self, name: str) -> None:
        """Log out every session of a removed key."""
        with self._lock:
            self._items = {t: s for t, s in self._items.items() if s.name != name}


def _refuse(status: int, message: str) -> web.Response:
    return web.json_response({"error": message}, status=status)


def is_loopback_client(request: web.Request, listen_host: str) -> bool:
    """A client on this host, addressing it by a loopback name, through no proxy."""
    if "X-Forwarded-For" in request.headers or "Forwarded" in request.headers:
        return False
    try:
        if not ipaddress.ip_address((request.remote or "").split("%")[0]).is_loopback:
            return False
    except ValueError:
        return False
    host = urlsplit(f"//{request.host}").hostname or ""
    return host in _LOOPBACK_NAMES or host == listen_host


def cross_site(request: web.Request) -> str | None:
    """Why a change comes from another site, or None."""
    fetch_site = request.headers.get("Sec-Fetch-Site")
    if fetch_site in ("cross-site", "same-site"):
        return f"the browser marks this request {fetch_site}"
    origin = request.headers.get("Origin")
    if origin is not None and urlsplit(origin).netloc.lower() != request.host.lower():
        return "its Origin is another site"
    return None


def _identity(request: web.Request, keys, sessions: Sessions) -> Identity | web.Response:
    key = request.headers.get("X-Api-Key")
    if key is not None:
        name = keys.check(key)
        return Identity(name, "key") if name else _refuse(401, "wrong API key")
    session = sessions.get(request.cookies.get(SESSION_COOKIE))
    if session is not None and keys.known(session.name):
        return Identity(session.name, "session", session.csrf)
    return Identity(None)


def auth_middleware(keys, sessions: Sessions, listen_host: str):
    """The aiohttp middleware applying the module's rules; sets request["identity"]."""

    @web.middleware
    async def middleware(request: web.Request, handler):
        identity = _identity(request, keys, sessions)
        if isinstance(identity, web.Response):
            return identity
        if request.method not in _SAFE_METHODS:
            why = cross_site(request)
            if why is not None:
                return _refuse(403, f"cross-site request refused: {why}")
            if request.path != "/api/login":
                if identity.name is None:
                    return _refuse(401, "a change needs an API key (X-Api-Key) or a page login")
                if identity.via == "session" and not hmac.compare_digest(
                        request.headers.get("X-CSRF-Token", ""), identity.csrf or "-"):
                    return _refuse(403, "missing or wrong CSRF token (X-CSRF-Token)")
        elif identity.name is None and request.path not in PUBLIC_READS and not request.path.startswith("/jobs/"):
            if not is_loopback_client(request, listen_host):
                return _refuse(401, "an API key (X-Api-Key) or a page login is needed from another host")
        request["identity"] = identity
        return await handler(request)

    return middleware
