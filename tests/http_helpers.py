"""Helpers for the web server's tests (no tests here): a daemon with [http] on a free port, requests."""

from __future__ import annotations

import http.client
import json
import uuid
from contextlib import contextmanager
from pathlib import Path

from gatekeeper.config import HttpSettings
from gatekeeper.daemon.queue import Queue
from gatekeeper.http.keys import KeyStore
from test_daemon_helpers import DaemonThread, make_config, new_sim, wait_for


@contextmanager
def web_daemon(root: Path, *, max_upload_mb: float = 200.0, **sections):
    """(DaemonThread, base URL, key of "alice"): a daemon on a simulated printer serving 127.0.0.1:<free port>."""
    Queue(root).close()
    key = KeyStore(root).add("alice")
    printer, port = new_sim()
    config = make_config(root, port, http=HttpSettings(listen="127.0.0.1:0", max_upload_mb=max_upload_mb), **sections)
    with DaemonThread(config) as running:
        running.printer = printer
        yield running, f"http://127.0.0.1:{running.daemon.http.port}", key


class Reply:
    def __init__(self, status: int, headers, body: bytes):
        self.status, self.headers, self.body = status, headers, body

    def json(self):
        return json.loads(self.body)


def call(base: str, method: str, path: str, *, body: bytes | dict | None = None, headers: dict | None = None,
         host: str | None = None) -> Reply:
    """One request over a fresh connection; never raises for an HTTP status."""
    netloc = base.split("//", 1)[1]
    conn = http.client.HTTPConnection(netloc, timeout=30)
    headers = dict(headers or {})
    if isinstance(body, dict):
        body = json.dumps(body).encode()
        headers.setdefault("Content-Type", "application/json")
    conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
    conn.putheader("Host", host or netloc)
    for name, value in headers.items():
        conn.putheader(name, value)
    if body is not None and "Transfer-Encoding" not in headers:
        conn.putheader("Content-Length", str(len(body)))
    conn.endheaders()
    if body is not None:
        conn.send(body)
    response = conn.getresponse()
    reply = Reply(response.status, response.headers, response.read())
    conn.close()
    return reply


def multipart(parts: list[tuple[str, dict, bytes]], boundary: str | None = None) -> tuple[bytes, str]:
    """A multipart/form-data body from (disposition, extra headers, data) parts; (body, content type)."""
    boundary = boundary or "------------------------" + uuid.uuid4().hex[:16]
    out = b""
    for disposition, extra, data in parts:
        out += f"--{boundary}\r\nContent-Disposition: {disposition}\r\n".encode()
        for name, value in extra.items():
            out += f"{name}: {value}\r\n".encode()
        out += b"\r\n" + data + b"\r\n"
    out += f"--{boundary}--\r\n".encode()
    return out, f"multipart/form-data; boundary={boundary}"


def journal_snapshot(root: Path) -> list:
    """Every job and transition row: equal before and after a refused request means nothing changed."""
    queue = Queue(root, create=False)
    try:
        return [(j.id, j.state, j.model_dump_json()) for j in queue.jobs(transitions=True)] + [
            queue.meta("paused", "0")] + [list(queue._db.execute("SELECT * FROM transitions ORDER BY id"))]
    finally:
        queue.close()


def wait_long(predicate, timeout_s: float = 180.0, **kwargs):
    """wait_for with room for a loaded machine (an analysis takes seconds when idle, a minute at load 12)."""
    return wait_for(predicate, timeout_s=timeout_s, **kwargs)
