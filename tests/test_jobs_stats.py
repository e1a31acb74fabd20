"""`gatekeeper jobs stats`: the journal's verdicts over a period (daemon/verdicts.py, commands/jobs_stats.py)."""

from __future__ import annotations

import datetime as dt
import json
import sqlite3
import time

import pytest

from gatekeeper.cli import main
from gatekeeper.commands.jobs_stats import parse_when
from gatekeeper.daemon.queue import JOURNAL_NAME, Queue
from gatekeeper.errors import GatekeeperError

WATERTIGHT = {"rule": "watertight", "kind": "advice", "sentence": "watertight: air inside reaches the outside"}
ISLANDS = {"rule": "no islands", "kind": "advice", "sentence": "no islands: a part starts in mid-air"}
HOT = {"rule": "gcode.hotend_temperature", "kind": "safety", "sentence": "line 13 sets the hotend to 320 °C"}


def test_when_takes_spans_days_dates_and_unix_seconds():
    now = dt.datetime(2026, 12, 19, 22, 50).timestamp()
    assert parse_when("7d", "--since", now) == now - 7 * 86400
    assert parse_when("-12h", "--since", now) == parse_when("12 hours", "--since", now) == now - 12 * 3600
    assert parse_when("30min", "--since", now) == parse_when("30m", "--since", now) == now - 1800
    assert parse_when("2w", "--since", now) == now - 14 * 86400
    assert parse_when("today", "--since", now) == dt.datetime(2026, 12, 19).timestamp()
    assert parse_when("yesterday", "--since", now) == dt.datetime(2026, 12, 18).timestamp()
    assert parse_when("2026-12-01", "--since", now) == dt.datetime(2026, 12, 1).timestamp()
    assert parse_when("2026-12-01T08:30", "--since", now) == dt.datetime(2026, 12, 1, 8, 30).timestamp()
    assert parse_when("@1700000000", "--since", now) == 1700000000.0
    assert parse_when(None, "--since", now) is None
    with pytest.raises(GatekeeperError, match=r"^--until: 'soon' is not a span"):
        parse_when("soon", "--until", now)


def _queue_with_verdicts(root) -> Queue:
    queue = Queue(root)
    jobs = [queue.submit([], name=f"job{i}", state="held", reason="test")[0].id for i in range(5)]
    queue.record_verdict(jobs[0], mode="enforce", decision="hold", action="held", holds=[WATERTIGHT])
    queue.record_verdict(jobs[1], mode="advisory", decision="hold", action="released", holds=[WATERTIGHT, ISLANDS])
    queue.record_verdict(jobs[2], mode="advisory", decision="hold", action="held", holds=[ISLANDS, HOT])
    queue.record_verdict(jobs[3], mode="advisory", decision="release", action="released", holds=[])
    queue.record_verdict(jobs[4], mode="advisory", decision="hold", action="released", holds=[ISLANDS])
    queue.record_verdict(jobs[4], mode="advisory", decision="failed", action="failed", holds=[])  # retried: latest counts
    return queue


def test_stats_count_each_jobs_latest_verdict_by_outcome_and_reason(tmp_path, capsys):
    queue = _queue_with_verdicts(tmp_path / "q")
    stats = queue.verdict_stats().as_dict()
    queue.close()
    assert (stats["judged"], stats["released"], stats["held"], stats["would_hold"], stats["failed"]) == (5, 1, 2, 1, 1)
    assert stats["modes"] == {"enforce": 1, "advisory": 4}
    assert stats["would_hold_rate"] == 0.2
    assert [(r["rule"], r["kind"], r["held"], r["would_hold"], r["rate"]) for r in stats["reasons"]] == [
        ("no islands", "advice", 1, 1, 0.4), ("watertight", "advice", 1, 1, 0.4),
        ("gcode.hotend_temperature", "safety", 1, 0, 0.2)]
    assert main(["jobs", "stats", "--queue", str(tmp_path / "q"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == stats
    assert main(["jobs", "stats", "--queue", str(tmp_path / "q")]) == 0
    out = capsys.readouterr().out
    assert "jobs judged from the start of the journal to now: 5 (4 in advisory mode, 1 in enforce mode)" in out
    assert "released 1, held 2, would have been held 1 (advisory mode released them), failed 1" in out


def test_stats_take_the_period_from_since_and_until(tmp_path, capsys):
    _queue_with_verdicts(tmp_path / "q").close()
    db = sqlite3.connect(tmp_path / "q" / JOURNAL_NAME)
    db.execute("UPDATE verdicts SET at = ? WHERE job_id = 1", (time.time() - 10 * 86400,))  # ten days ago
    db.commit()
    db.close()
    queue = Queue(tmp_path / "q")
    assert queue.verdict_stats(since=time.time() - 7 * 86400).judged == 4
    assert queue.verdict_stats(until=time.time() - 7 * 86400).judged == 1
    queue.close()
    assert main(["jobs", "stats", "--queue", str(tmp_path / "q"), "--since", "7d", "--until", "8d"]) == 2
    assert "--until 8d is not after --since 7d" in capsys.readouterr().err


def test_watch_in_advisory_mode_from_the_config_file_then_stats(tmp_path, capsys):
    from gatekeeper.samples import write_samples
    from test_daemon_helpers import queue_jobs

    root = tmp_path / "queue"
    write_samples(root / "incoming")  # the demo's parts, made in code: a good bracket, a leaky box, an island
    config = tmp_path / "gatekeeper.toml"
    config.write_text('[resolution]\nlayer_height_mm = 0.5\nxy_mm = 0.5\n[watch]\nsettle_s = 0\npairing_wait_s = 0.5\n'
                      '[policy]\nmode = "advisory"\n')
    assert main(["watch", "--config", str(config), "--queue", str(root), "--port", "sim://", "--once"]) == 0
    jobs = {j.name: j for j in queue_jobs(root)}
    assert {name: j.state for name, j in jobs.items()} == {"good": "awaiting_clear", "leaky": "released",
                                                          "island": "released"}  # models alone: handed off
    assert jobs["good"].would_hold == [] and jobs["leaky"].would_hold[0].startswith("watertight: ")
    assert jobs["island"].would_hold[0].startswith("no islands: ")
    capsys.readouterr()
    assert main(["jobs", "stats", "--queue", str(root), "--since", "1h", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert (stats["judged"], stats["released"], stats["would_hold"], stats["modes"]) == (3, 1, 2, {"advisory": 3})
    assert {(r["rule"], r["would_hold"]) for r in stats["reasons"]} == {("watertight", 1), ("no islands", 1)}
