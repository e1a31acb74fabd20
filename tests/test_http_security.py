"""The web server refuses what it must, and a refused request changes nothing in the journal.

A real daemon on the simulated printer serves 127.0.0.1; requests are raw HTTP (http.client)
so every header is the test's choice: wrong key, no key, cross-site POST, a remote or
rebinding client, path traversal, an oversized upload, markup and separators in a file name.
"""

from __future__ import annotations

import os

import pytest

from gatekeeper.samples import leaky_box
from http_helpers import call, journal_snapshot, multipart, web_daemon, wait_long
from test_daemon_helpers import drop, queue_jobs


def _stl(mesh) -> bytes:
    import io

    out = io.BytesIO()
    mesh.export(out, file_type="stl")
    return out.getvalue()


@pytest.fixture(scope="module")
def web(tmp_path_factory):
    root = tmp_path_factory.mktemp("web") / "queue"
    with web_daemon(root, max_upload_mb=0.01) as (running, base, key):
        drop(root, "box.stl", _stl(leaky_box()))
        wait_long(lambda: [j for j in queue_jobs(root) if j.state == "held" and j.transitions
                           and j.transitions[-1].reason.startswith(("printer shows", "no held notice"))],
                  what="the box held, its notice shown")
        yield root, base, key


def _upload(base, name, data=b"solid x\nendsolid x\n", headers=None):
    quoted = name.replace("\\", "\\\\").replace('"', '\\"')  # a quoted-string, as curl and browsers escape it
    body, ctype = multipart([('form-data; name="path"', {}, b""),
                             (f'form-data; name="file"; filename="{quoted}"', {"Content-Type": "application/octet-stream"},
                              data)])
    return call(base, "POST", "/api/files/local", body=body, headers={"Content-Type": ctype, **(headers or {})})


def _held(root):
    return next(j for j in queue_jobs(root) if j.name == "box")


def test_no_key_and_wrong_key_change_nothing(web):
    root, base, key = web
    before = journal_snapshot(root)
    job = _held(root)
    assert call(base, "GET", "/api/queue").status == 200  # loopback reads need no key
    for headers in ({}, {"X-Api-Key": "gk_wrong"}, {"X-Api-Key": key[:-1]}, {"X-Api-Key": ""}):
        reply = call(base, "POST", f"/api/jobs/{job.id}/release", body={"reason": "x"}, headers=headers)
        assert reply.status == 401, (headers, reply.body)
        assert call(base, "POST", "/api/queue/pause", body={}, headers=headers).status == 401
        assert _upload(base, "x.stl", headers=headers).status == 401
    assert call(base, "GET", "/api/queue", headers={"X-Api-Key": "gk_wrong"}).status == 401
    assert journal_snapshot(root) == before
    assert os.listdir(root / "incoming") == []


def test_reads_without_a_key_only_for_loopback_by_a_loopback_name(web):
    root, base, key = web
    assert call(base, "GET", "/api/queue", headers={"X-Forwarded-For": "192.0.2.7"}).status == 401
    assert call(base, "GET", "/api/queue", headers={"Forwarded": "for=192.0.2.7"}).status == 401
    # a DNS-rebinding page reaches 127.0.0.1 under its own host name
    assert call(base, "GET", "/api/queue", host="evil.example:80").status == 401
    assert call(base, "GET", f"/api/jobs/{_held(root).id}", host="evil.example").status == 401
    assert call(base, "GET", "/api/queue", host="evil.example", headers={"X-Api-Key": key}).status == 200
    assert call(base, "GET", "/", host="evil.example").status == 200  # the shell: no data, the login form


def test_cross_site_post_is_refused_even_with_a_key(web):
    root, base, key = web
    before = journal_snapshot(root)
    job = _held(root)
    for headers in ({"Origin": "http://evil.example"}, {"Origin": "null"}, {"Sec-Fetch-Site": "cross-site"},
                    {"Sec-Fetch-Site": "same-site"}):
        reply = call(base, "POST", f"/api/jobs/{job.id}/release", body={"reason": "x"},
                     headers={"X-Api-Key": key, **headers})
        assert reply.status == 403, (headers, reply.body)
        assert _upload(base, "x.stl", headers={"X-Api-Key": key, **headers}).status == 403
        assert call(base, "POST", "/api/login", body={"key": key}, headers=headers).status == 403
    assert journal_snapshot(root) == before
    assert os.listdir(root / "incoming") == []


def test_a_session_needs_its_csrf_token_and_journals_the_key_name(web):
    root, base, key = web
    job = _held(root)
    assert call(base, "POST", "/api/login", body={"key": "gk_wrong"}).status == 401
    login = call(base, "POST", "/api/login", body={"key": key})
    assert login.status == 200 and login.json()["name"] == "alice"
    cookie = login.headers["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Path=/" in cookie
    session = cookie.split(";", 1)[0]
    before = journal_snapshot(root)
    for csrf in ({}, {"X-CSRF-Token": "wrong"}):
        reply = call(base, "POST", f"/api/jobs/{job.id}/release", body={"reason": "x"},
                     headers={"Cookie": session, **csrf})
        assert reply.status == 403
    assert journal_snapshot(root) == before
    reply = call(base, "POST", f"/api/jobs/{job.id}/release", body={"reason": "checked the box"},
                 headers={"Cookie": session, "X-CSRF-Token": login.json()["csrf"]})
    assert reply.status == 200, reply.body
    entered = [t for t in queue_jobs(root)[0].transitions if t.to_state == "ready"][-1]
    assert entered.actor == "key alice" and entered.reason == "released by a person: checked the box"
    # the daemon hands it off (no G-code) and shows a notice: the journal is still before the next test
    wait_long(lambda: queue_jobs(root)[0].transitions[-1].reason.startswith(("printer shows", "no handoff")),
             what="the handoff notice")


@pytest.mark.parametrize("path", [
    "/reports/..%2Fjournal.sqlite3", "/reports/%2e%2e%2Fjournal.sqlite3", "/reports/../journal.sqlite3",
    "/reports/%2e%2e/http-keys.json", "/reports/..%5Chttp-keys.json", "/reports/.hidden.json",
    "/reports/%2Fetc%2Fpasswd", "/static/..%2F..%2Fkeys.py", "/static/index.html", "/reports/link.json",
])
def test_nothing_outside_the_reports_is_served(web, path):
    root, base, key = web
    if not (root / "reports" / "link.json").is_symlink():
        (root / "reports" / "link.json").symlink_to(root / "http-keys.json")
    (root / "reports" / ".hidden.json").write_text("{}")
    reply = call(base, "GET", path, headers={"X-Api-Key": key})
    assert reply.status in (400, 404), (path, reply.status)
    assert b"sha256" not in reply.body and b"SQLite" not in reply.body and b"root:" not in reply.body


def test_a_report_is_served_with_its_csp_and_a_sandbox(web):
    root, base, key = web
    job = _held(root)
    name = job.reports["html"].rsplit("/", 1)[-1]
    reply = call(base, "GET", f"/reports/{name}")
    assert reply.status == 200 and b"Content-Security-Policy" in reply.body  # its own meta policy
    assert reply.headers["Content-Security-Policy"].startswith("sandbox allow-scripts;")
    assert reply.headers["X-Content-Type-Options"] == "nosniff"


def test_an_oversized_upload_is_refused_and_leaves_nothing(web):
    root, base, key = web
    before = journal_snapshot(root)
    big = b"x" * 20_000  # the limit is 0.01 MB
    assert _upload(base, "big.stl", big, headers={"X-Api-Key": key}).status == 413
    body, ctype = multipart([('form-data; name="file"; filename="big.stl"', {}, big)])
    chunked = b"%x\r\n%s\r\n0\r\n\r\n" % (len(body), body)  # no Content-Length: refused while streaming
    reply = call(base, "POST", "/api/files/local", body=chunked,
                 headers={"X-Api-Key": key, "Content-Type": ctype, "Transfer-Encoding": "chunked"})
    assert reply.status == 413
    assert os.listdir(root / "incoming") == []  # no temporary file left behind
    assert journal_snapshot(root) == before


@pytest.mark.parametrize("name", ["<img src=x onerror=alert(1)>.stl", "../evil.stl", "a/b.stl", "a\\b.stl",
                                  ".hidden.stl", "bell\x07.stl", "notes.txt", "it's.stl"])
def test_a_bad_file_name_is_refused(web, name):
    root, base, key = web
    before = journal_snapshot(root)
    reply = _upload(base, name, headers={"X-Api-Key": key})
    assert reply.status == 400, reply.body
    assert reply.headers["Content-Type"].startswith("text/plain")
    assert os.listdir(root / "incoming") == []
    assert not (root.parent / "evil.stl").exists()
    assert journal_snapshot(root) == before
