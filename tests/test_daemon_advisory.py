"""Advisory mode end to end (issue 15, item 3): real watched folders, the worker process, SQLite and the
simulated printer, on real slicer output.

The job is the corpus 20 mm box sliced by PrusaSlicer (defaults) with a 3 mm stretch of every
perimeter removed on layers 40-42 (tests/slicers/defects.py): a true leak that enforce mode holds.
Advisory mode streams it to the printer, says in the journal and the reports that it would have been
held and why, and `jobs stats` counts it under "watertight"; a safety reason (a hotend temperature
above the profile's limit, another printer than the G-code's) is held in advisory mode too. An upload
over the OctoPrint API, as PrusaSlicer sends it, shows the would-hold in the API. A model paired with
another model's real G-code ("not this model", docs/pairs.md) is advice: streamed, counted under "same model".
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "slicers"))

import defects  # noqa: E402
import slicing  # noqa: E402
from gatekeeper.cli import main  # noqa: E402
from gatekeeper.config import PolicySettings  # noqa: E402
from gatekeeper.http.views import job_summary  # noqa: E402
from http_helpers import call, multipart, wait_long, web_daemon  # noqa: E402
from test_daemon_helpers import assert_streamed_exactly_once, drop, gcode_commands, job_lines, make_config, new_sim, \
    queue_jobs, run_once  # noqa: E402

pytestmark = pytest.mark.corpus  # the corpus 20 mm box
ADVISORY = PolicySettings(mode="advisory")


@pytest.fixture(scope="module")
def leaky_box(corpus_dir) -> str:
    config = slicing.load_matrix().configs["prusa-defaults"]
    if reason := slicing.missing(config):
        pytest.skip(reason)
    text = slicing.slice_model(slicing.load_matrix().models["20mmbox-crlf"], config).read_text()
    x0, y0, x1, y1 = defects.part_extent(text)
    yc = (y0 + y1) / 2
    return defects.remove_walls(text, range(40, 43), (x1 - 3.0, yc - 1.5, x1 + 1.0, yc + 1.5))


def _stats(root: Path, capsys, *extra: str) -> dict:
    capsys.readouterr()
    assert main(["jobs", "stats", "--queue", str(root), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_advisory_mode_streams_a_leaky_job_that_enforce_mode_holds(tmp_path, leaky_box, capsys):
    printer, port = new_sim()
    enforce = tmp_path / "enforce"
    drop(enforce, "leaky box.gcode", leaky_box)
    held = run_once(make_config(enforce, port))[0]
    assert held.state == "held" and held.would_hold == []
    assert held.reasons[0].startswith("watertight: air inside reaches the outside at layer 4"), held.reasons
    assert job_lines(printer.executed) == []

    printer, port = new_sim()
    advisory = tmp_path / "advisory"
    commands = gcode_commands(drop(advisory, "leaky box.gcode", leaky_box))
    notified = tmp_path / "notified.jsonl"
    hook = {"command": ["sh", "-c", f"cat >> '{notified}'; echo >> '{notified}'"], "on": ["held", "would_hold"]}
    job = run_once(make_config(advisory, port, policy=ADVISORY, notify=hook))[0]
    assert job.state == "awaiting_clear" and job.decision == "release" and job.reasons == []
    assert job.would_hold == held.reasons  # the same judgement, released
    assert_streamed_exactly_once(printer.executed, commands)
    line = f"advisory mode: this job would have been held: {held.reasons[0]}"
    ready = next(t for t in job.transitions if t.to_state == "ready")
    assert ready.reason.startswith(line) and "Released anyway" in ready.reason
    report = json.loads((advisory / job.reports["json"]).read_text())
    assert report["verdict"]["decision"] == "release" and report["verdict"]["would_hold"] == held.reasons
    assert report["verdict"]["warnings"][0] == line
    page = (advisory / job.reports["html"]).read_text().replace("&#x27;", "'")
    assert f"<p>{line}</p></header>" in page  # the page's summary line, not "every rule passed"

    assert job_summary(job)["first_reason"] == line  # the web page's queue table
    sent = [json.loads(text) for text in notified.read_text().splitlines() if text.strip()]
    assert [(n["state"], n["would_hold"]) for n in sent] == [("ready", held.reasons)]  # once, as it was judged

    assert main(["jobs", "list", "--queue", str(advisory)]) == 0
    assert re.search(r"^ +1  awaiting_clear +release\* +leaky box ", capsys.readouterr().out, re.M)
    assert main(["jobs", "show", str(job.id), "--queue", str(advisory)]) == 0
    shown = capsys.readouterr().out
    assert f"would hold (advisory mode): {held.reasons[0]}" in shown and "warning:  advisory mode" not in shown
    stats = _stats(advisory, capsys, "--since", "1h")
    assert (stats["judged"], stats["would_hold"], stats["held"], stats["modes"]) == (1, 1, 0, {"advisory": 1})
    assert stats["reasons"] == [{"rule": "watertight", "kind": "advice", "held": 0, "would_hold": 1, "rate": 1.0}]
    assert _stats(enforce, capsys)["reasons"] == [
        {"rule": "watertight", "kind": "advice", "held": 1, "would_hold": 0, "rate": 1.0}]
    assert _stats(advisory, capsys, "--until", "1h")["judged"] == 0  # judged within the last hour, not before
    assert main(["jobs", "stats", "--queue", str(advisory)]) == 0
    text = capsys.readouterr().out
    assert re.search(r"^watertight +advice +0 +1 +100\.0 %$", text, re.M), text
    assert "would-hold rate 100.0 %, hold rate 0.0 %, together 100.0 % (what enforce mode would have held)" in text


def test_advisory_mode_still_holds_a_hotend_above_the_profiles_limit(tmp_path, leaky_box, capsys):
    printer, port = new_sim()
    root = tmp_path / "queue"
    hot = re.sub(r"^M104 S\d+", "M104 S320", leaky_box, count=1, flags=re.M)
    assert hot != leaky_box
    drop(root, "hot box.gcode", hot)
    job = run_once(make_config(root, port, policy=ADVISORY, profile="prusa-mk4"))[0]
    assert job.state == "held" and job.would_hold == []
    assert any("sets the hotend to 320 °C, above the printer's limit of 305 °C" in r for r in job.reasons), job.reasons
    assert any(r.startswith("watertight: ") for r in job.reasons), job.reasons
    assert job_lines(printer.executed) == []
    stats = _stats(root, capsys)
    assert (stats["held"], stats["would_hold"]) == (1, 0)
    kinds = {r["rule"]: (r["kind"], r["held"]) for r in stats["reasons"]}
    assert kinds["gcode.hotend_temperature"] == ("safety", 1) and kinds["watertight"] == ("advice", 1)


def test_advisory_mode_still_holds_a_job_for_another_printer_just_before_sending(tmp_path, leaky_box, capsys):
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "typed box.gcode", leaky_box)
    job = run_once(make_config(root, port, policy=ADVISORY, printer={"machine_type": "Prusa-MK4"}))[0]
    assert job.state == "held" and "MACHINE_TYPE" in job.reason and job_lines(printer.executed) == []
    assert job.would_hold[0].startswith("watertight: ")  # judged and released by advisory mode first
    stats = _stats(root, capsys)
    assert (stats["judged"], stats["held"], stats["would_hold"]) == (1, 1, 0)  # its last verdict: held
    assert [(r["rule"], r["kind"], r["held"]) for r in stats["reasons"]] == [("release check", "safety", 1)]


def test_an_upload_as_from_prusaslicer_is_released_in_advisory_mode_and_the_api_says_it_would_hold(tmp_path,
                                                                                                   leaky_box):
    root = tmp_path / "queue"
    with web_daemon(root, policy=ADVISORY) as (running, base, key):
        body, ctype = multipart([('form-data; name="file"; filename="leaky box.gcode"',
                                  {"Content-Type": "application/octet-stream"}, leaky_box.encode())])
        reply = call(base, "POST", "/api/files/local", body=body, headers={"Content-Type": ctype, "X-Api-Key": key})
        assert reply.status == 201
        job = wait_long(lambda: next((j for j in queue_jobs(root) if j.state == "awaiting_clear"), None),
                        what="the upload judged and printed")
        row = next(r for r in call(base, "GET", "/api/queue").json()["jobs"] if r["id"] == job.id)
        detail = call(base, "GET", f"/api/jobs/{job.id}").json()
    line = f"advisory mode: this job would have been held: {job.would_hold[0]}"
    assert job.would_hold[0].startswith("watertight: air inside reaches the outside")
    assert row["would_hold"] == job.would_hold and row["first_reason"] == line
    assert detail["advisory"] == line and detail["state"] == "awaiting_clear"
    assert job_lines(running.printer.executed)  # the printer received the job


def test_advisory_mode_streams_a_pair_whose_gcode_is_of_another_model(tmp_path, corpus_dir, capsys):
    matrix, config = slicing.load_matrix(), slicing.load_matrix().configs["prusa-defaults"]
    if reason := slicing.missing(config):
        pytest.skip(reason)
    mesh = slicing.fitted_mesh(matrix.models["testmodel"])
    other = slicing.slice_model(matrix.models["20mmbox-crlf"], config)  # a sound G-code, of the 20 mm box
    printer, port = new_sim()
    root = tmp_path / "queue"
    drop(root, "part.stl", mesh.read_bytes())
    commands = gcode_commands(drop(root, "part.gcode", other.read_bytes()))
    job = run_once(make_config(root, port, policy=ADVISORY))[0]
    assert job.state == "awaiting_clear" and {f.role for f in job.files} >= {"model", "gcode"}
    assert [r for r in job.would_hold if r.startswith("same model: not this model: ")] == job.would_hold != []
    assert_streamed_exactly_once(printer.executed, commands)
    assert [(r["rule"], r["kind"], r["would_hold"]) for r in _stats(root, capsys)["reasons"]] == [
        ("same model", "advice", 1)]
