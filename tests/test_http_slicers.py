"""Slicers send straight to the queue: the exact requests of PrusaSlicer's and Cura's OctoPrint clients.

PrusaSlicer (src/slic3r/Utils/OctoPrint.cpp, Http.cpp): GET api/version with X-Api-Key, which
must answer "api" and a "text" starting with "OctoPrint"; then a libcurl form POST to
api/files/local with the parts print, path and file (application/octet-stream), Expect:
100-continue. Cura's OctoPrintPlugin (OctoPrintOutputDevice.py): polls api/printer and api/job,
reads api/settings and api/printerprofiles, then posts a QHttpMultiPart (a quoted
"boundary_.oOo._..." boundary; parts path, file, select, print, each with its Content-Type) and
reads the Location header of the 201. Each upload must end as a job judged by the daemon.
"""

from __future__ import annotations

import shutil
import subprocess

import pytest

from gatekeeper.samples import bracket_gcode
from http_helpers import call, web_daemon, wait_long
from test_daemon_helpers import queue_jobs


def _gcode(client: str) -> bytes:
    # the same content twice would merge into the first job as a duplicate submission
    return ("\n".join(bracket_gcode()) + f"\n; sent by {client}\n").encode()


@pytest.fixture(scope="module")
def web(tmp_path_factory):
    root = tmp_path_factory.mktemp("slicers") / "queue"
    with web_daemon(root, printer={"require_clear": False}) as (running, base, key):
        yield root, base, key


def _judged(root, name):
    return wait_long(lambda: next((j for j in queue_jobs(root) if j.name == name and j.decision), None),
                    what=f"{name} judged")


def test_prusaslicer_test_and_upload(web):
    root, base, key = web
    agent = {"User-Agent": "PrusaSlicer/2.9.0", "Accept": "*/*", "X-Api-Key": key}
    version = call(base, "GET", "/api/version", headers=agent)
    assert version.status == 200
    assert version.json()["api"] and version.json()["text"].startswith("OctoPrint")  # validate_version_text
    boundary = "------------------------3f8a1b2c4d5e6f70"
    body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"print\"\r\n\r\nfalse\r\n"
            f"--{boundary}\r\nContent-Disposition: form-data; name=\"path\"\r\n\r\n\r\n"
            f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"prusa_bracket.gcode\"\r\n"
            f"Content-Type: application/octet-stream\r\n\r\n").encode() + _gcode("prusaslicer") + f"\r\n--{boundary}--\r\n".encode()
    reply = call(base, "POST", "/api/files/local", body=body,
                 headers={**agent, "Content-Type": f"multipart/form-data; boundary={boundary}", "Expect": "100-continue"})
    assert reply.status == 201, reply.body
    assert reply.json()["files"]["local"]["name"] == "prusa_bracket.gcode" and reply.json()["done"] is True
    job = _judged(root, "prusa_bracket")
    assert job.file("gcode").name == "prusa_bracket.gcode" and job.file("gcode").size == len(_gcode("prusaslicer"))


def test_curl_form_upload_as_libcurl_encodes_it(web, tmp_path):
    """curl's -F is libcurl's form encoder, the library PrusaSlicer's Http class drives."""
    root, base, key = web
    if shutil.which("curl") is None:
        pytest.skip("curl is not installed")
    path = tmp_path / "curl_bracket.gcode"
    path.write_bytes(_gcode("curl"))
    out = subprocess.run(["curl", "-sS", "-o", "-", "-w", "\n%{http_code}", "-H", f"X-Api-Key: {key}",
                          "-F", "print=false", "-F", "path=", "-F", f"file=@{path};type=application/octet-stream",
                          f"{base}/api/files/local"], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.rsplit("\n", 1)[1] == "201", out.stdout
    assert _judged(root, "curl_bracket").file("gcode").size == len(_gcode("curl"))


def test_cura_octoprint_plugin_polls_and_uploads(web):
    root, base, key = web
    agent = {"User-Agent": "Cura/5.7.0 OctoPrintPlugin/3.7.3", "X-Api-Key": key, "Accept-Language": "en-US,*",
             "Accept-Encoding": "gzip, deflate", "Connection": "Keep-Alive"}
    for endpoint in ("version", "settings", "printerprofiles", "printer", "job"):
        reply = call(base, "GET", f"/api/{endpoint}", headers={**agent, "Content-Type": "application/json"})
        assert reply.status == 200, (endpoint, reply.body)
    printer = call(base, "GET", "/api/printer", headers=agent).json()
    assert isinstance(printer["state"]["flags"]["operational"], bool)
    assert call(base, "GET", "/api/settings", headers=agent).json()["feature"]["sdSupport"] is False
    boundary = "boundary_.oOo._MzQ1Njc4OTAxMg==MTIzNDU2Nzg5MA=="
    parts = [('name="path"', b""), ('name="file"; filename="cura_bracket.gcode"', _gcode("cura")),
             ('name="select"', b"true"), ('name="print"', b"true")]
    body = b""
    for disposition, data in parts:
        kind = "application/octet-stream" if "filename" in disposition else "text/plain"
        body += (f"--{boundary}\r\nContent-Disposition: form-data; {disposition}\r\nContent-Type: {kind}\r\n\r\n"
                 ).encode() + data + b"\r\n"
    body += f"--{boundary}--\r\n".encode()
    reply = call(base, "POST", "/api/files/local", body=body,
                 headers={**agent, "MIME-Version": "1.0", "Content-Type": f'multipart/form-data; boundary="{boundary}"'})
    assert reply.status == 201, reply.body
    end_point = reply.headers["Location"].split("api/", 1)[1]  # what _onUploadFinished does
    assert end_point == "files/local/cura_bracket.gcode"
    job = _judged(root, "cura_bracket")
    assert job.file("gcode").size == len(_gcode("cura"))
    # select/print were asked; the gatekeeper decided instead, and journaled its own reasons
    assert job.transitions[0].actor == "daemon"
