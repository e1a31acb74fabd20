"""The HTTP API against a real daemon on the simulated printer: overrides, uploads, printer state, events.

Each override goes through the same control functions as the CLI and is journaled with the
key's name; an upload lands in incoming/ and is judged like a dropped file; while a job
streams, the API and `gatekeeper jobs show` give its percent, elapsed time and ETA from the
G-code's own M73 estimate.
"""

from __future__ import annotations

import io
import json
import socket
import threading

import pytest

from gatekeeper.samples import bracket_gcode, good_bracket, leaky_box
from http_helpers import call, multipart, web_daemon, wait_long
from test_daemon_helpers import drop, queue_jobs


def _stl(mesh) -> bytes:
    out = io.BytesIO()
    mesh.export(out, file_type="stl")
    return out.getvalue()


def _by_name(root, name):
    return next((j for j in queue_jobs(root) if j.name == name), None)


def _upload(base, key, name, data):
    body, ctype = multipart([(f'form-data; name="file"; filename="{name}"', {"Content-Type": "application/octet-stream"},
                              data)])
    return call(base, "POST", "/api/files/local", body=body, headers={"Content-Type": ctype, "X-Api-Key": key})


def test_overrides_go_through_the_journal_with_the_key_name(tmp_path):
    root = tmp_path / "queue"
    with web_daemon(root) as (running, base, key):
        reply = _upload(base, key, "box.stl", _stl(leaky_box()))
        assert reply.status == 201 and reply.headers["Location"].endswith("/api/files/local/box.stl")
        job = wait_long(lambda: (j := _by_name(root, "box")) and j.state == "held" and j, what="the upload judged")
        assert job.reasons[0].startswith("watertight: air inside reaches the outside")  # the leaky box is held for its leak
        uploaded = wait_long(lambda: [t for t in _by_name(root, "box").transitions if t.actor == "key alice"],
                             what="the uploader journaled")
        assert uploaded[0].reason == "uploaded over HTTP: box.stl"
        listed = call(base, "GET", "/api/queue").json()
        row = next(r for r in listed["jobs"] if r["id"] == job.id)
        assert row["state"] == "held" and row["first_reason"] == job.reasons[0]
        assert row["report_urls"]["png"].startswith("/reports/") and call(base, "GET", row["report_urls"]["png"]).status == 200
        auth = {"X-Api-Key": key}
        refused = call(base, "POST", f"/api/jobs/{job.id}/release", body={}, headers=auth)
        assert refused.status == 400 and "reason" in refused.json()["error"]
        assert call(base, "POST", f"/api/jobs/{job.id}/hold", body={}, headers=auth).status == 400  # held already
        assert call(base, "POST", "/api/jobs/99999/hold", body={}, headers=auth).status == 404
        assert call(base, "POST", "/api/queue/pause", body={"reason": "lunch"}, headers=auth).json() == {"paused": True}
        released = call(base, "POST", f"/api/jobs/{job.id}/release", body={"reason": "an open box is intended"},
                        headers=auth)
        assert released.status == 200 and released.json()["state"] == "ready"
        assert call(base, "POST", "/api/queue/start", body={}, headers=auth).json() == {"paused": False}
        wait_long(lambda: _by_name(root, "box").state == "released", what="the handoff")
        for settings in ({"rules": ["/etc/passwd"]}, {"profile": "../../etc/x"}, {"units": "furlong"}):
            bad = call(base, "POST", f"/api/jobs/{job.id}/retry", body={"settings": settings}, headers=auth)
            assert bad.status == 400 and "error" in bad.json(), settings
        retried = call(base, "POST", f"/api/jobs/{job.id}/retry", body={"reason": "again", "settings": {"supports": True}},
                       headers=auth)
        assert retried.status == 200, retried.body
        job = wait_long(lambda: (j := _by_name(root, "box")).state == "held" and j, what="the second judgement")
        assert job.settings.supports is True
        assert call(base, "POST", f"/api/jobs/{job.id}/remove", body={}, headers=auth).json()["state"] == "removed"
        detail = call(base, "GET", f"/api/jobs/{job.id}").json()
        by_key = [(t["to_state"], t["reason"]) for t in detail["transitions"] if t["actor"] == "key alice"]
        assert ("ready", "released by a person: an open box is intended") in by_key
        assert any(state == "queued" and "retried by a person" in why and "again" in why for state, why in by_key) and ("removed", "removed by a person") in by_key
        queue_events = call(base, "GET", "/api/queue").json()
        assert queue_events["paused"] is False


def test_printer_state_and_octoprint_shapes(tmp_path):
    root = tmp_path / "queue"
    with web_daemon(root) as (running, base, key):
        printer = wait_long(lambda: (p := call(base, "GET", "/api/printer").json())["temperature"] and p,
                           what="a temperature report")
        assert printer["state"]["flags"]["operational"] is True and printer["state"]["text"] == "Operational"
        assert set(printer["temperature"]) >= {"tool0", "bed"}
        view = printer["gatekeeper"]
        assert view["connected"] and view["firmware"] and view["machine_type"] and view["printing"] is None
        version = call(base, "GET", "/api/version").json()
        assert version["api"] and version["text"].startswith("OctoPrint")
        job = call(base, "GET", "/api/job").json()
        assert job["state"] == "Operational" and job["progress"]["completion"] is None


def _gcode_with_m73(total_min: int = 10) -> str:
    lines = bracket_gcode()
    commands = [i for i, line in enumerate(lines) if line and not line.startswith(";")]
    marks = {commands[int(k * (len(commands) - 1) / 10)]: k for k in range(11)}
    out = []
    for i, line in enumerate(lines):
        if i in marks:
            k = marks[i]
            out.append(f"M73 P{k * 10} R{round(total_min * (10 - k) / 10)}")
        out.append(line)
    out.append(f"; estimated printing time (normal mode) = {total_min}m 0s")
    return "\n".join(out) + "\n"


def test_a_streaming_job_shows_percent_elapsed_and_eta_in_the_api_and_the_cli(tmp_path, capsys):
    from gatekeeper.cli import main

    root = tmp_path / "queue"
    with web_daemon(root) as (running, base, key):
        # 40 ms a line: the 1,448-line stream lasts about a minute, so it is still running while a
        # loaded machine answers the API and the CLI below (the test cancels it when done)
        running.printer.line_time_s = 0.04
        drop(root, "bracket.stl", _stl(good_bracket()))
        drop(root, "bracket.gcode", _gcode_with_m73())
        view = wait_long(lambda: (v := call(base, "GET", "/api/printer").json()["gatekeeper"])["printing"]
                        and (v["printing"]["progress"] or {}).get("lines_acked") and v,
                        what="progress of the stream")
        progress = view["printing"]["progress"]
        assert 0 < progress["percent"] < 100 and progress["source"] == "prusaslicer-m73"
        assert progress["estimate_s"] == 600 and 0 < progress["eta_s"] <= 600 and progress["elapsed_s"] >= 0
        job_id = view["printing"]["id"]
        octo = call(base, "GET", "/api/job").json()
        assert octo["state"] == "Printing" and octo["job"]["file"]["name"] == "bracket"
        capsys.readouterr()
        assert main(["jobs", "show", str(job_id), "--queue", str(root)]) == 0
        shown = capsys.readouterr().out
        assert "progress:" in shown and "% (" in shown and "elapsed, ETA" in shown and "°C" in shown
        assert main(["jobs", "list", "--queue", str(root)]) == 0
        assert f"job {job_id} printing:" in capsys.readouterr().out
        cancel = call(base, "POST", f"/api/jobs/{job_id}/cancel", body={"reason": "test over"},
                      headers={"X-Api-Key": key})
        assert cancel.status == 200
        job = wait_long(lambda: (j := _by_name(root, "bracket")).state == "cancelled" and j, what="the cancel")
        assert any(t.actor == "key alice" and "cancel requested: test over" in t.reason for t in job.transitions)


def test_the_event_stream_announces_a_change(tmp_path):
    root = tmp_path / "queue"
    with web_daemon(root) as (running, base, key):
        host, port = base.split("//")[1].split(":")
        sock = socket.create_connection((host, int(port)), timeout=20)
        sock.sendall(f"GET /api/events HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode())
        seen = b""
        while b"event: hello" not in seen:
            seen += sock.recv(4096)
        assert b"text/event-stream" in seen
        changed = threading.Event()

        def read():
            data = b""
            while b'"version": [' not in data.split(b"event: hello", 1)[-1] or b"true" not in data:
                chunk = sock.recv(4096)
                if not chunk:
                    return
                data += chunk
            changed.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        assert call(base, "POST", "/api/queue/pause", body={}, headers={"X-Api-Key": key}).status == 200
        assert changed.wait(20), "no queue event after the pause"
        sock.close()


def test_awaiting_a_clear_bed_is_shown_and_confirmed(tmp_path):
    root = tmp_path / "queue"
    with web_daemon(root) as (running, base, key):
        drop(root, "bracket.stl", _stl(good_bracket()))
        drop(root, "bracket.gcode", "\n".join(bracket_gcode()) + "\n")
        job = wait_long(lambda: (j := _by_name(root, "bracket")) and j.state == "awaiting_clear" and j,
                        what="the print to finish")
        view = call(base, "GET", "/api/printer").json()["gatekeeper"]
        assert view["awaiting_clear"] == [{"id": job.id, "name": "bracket"}]
        assert call(base, "GET", "/api/printer").json()["state"]["flags"]["ready"] is False
        assert call(base, "POST", "/api/printer/clear", body={}).status == 401
        cleared = call(base, "POST", "/api/printer/clear", body={"reason": "took the part off"},
                       headers={"X-Api-Key": key})
        assert cleared.status == 200 and [j["id"] for j in cleared.json()["cleared"]] == [job.id]
        done = _by_name(root, "bracket")
        assert done.state == "done" and done.transitions[-1].actor == "key alice"
        assert "took the part off" in done.transitions[-1].reason
