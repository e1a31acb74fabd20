"""The journal's layout version: a queue written by gatekeeper 0.1.0 (ccead3a) opens with its history.

tests/data/journal_ccead3a.sql is the `.dump` of the journal that ccead3a's own `gatekeeper demo`
wrote (three jobs: one printed and awaiting its clear, two held; 14 transitions), made with

    git archive ccead3a | tar -x -C /tmp/base
    PYTHONPATH=/tmp/base python -m gatekeeper demo --dir /tmp/oldq --quiet
    python -c "import sqlite3; print('\\n'.join(sqlite3.connect('/tmp/oldq/queue/journal.sqlite3').iterdump()))"
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from gatekeeper.daemon import journal_schema
from gatekeeper.daemon.journal_schema import SCHEMA_VERSION, JournalError, Migration, journal_version, open_journal
from gatekeeper.daemon.queue import JOURNAL_NAME, Queue

OLD_DUMP = Path(__file__).parent / "data" / "journal_ccead3a.sql"


def _old_queue(root: Path) -> Path:
    root.mkdir(parents=True)
    db = sqlite3.connect(root / JOURNAL_NAME)
    db.executescript(OLD_DUMP.read_text())
    db.close()
    return root


def test_a_ccead3a_queue_opens_and_its_jobs_keep_their_history(tmp_path):
    root = _old_queue(tmp_path / "queue")
    before = sqlite3.connect(root / JOURNAL_NAME)
    assert journal_version(before) == 0  # 0.1.0 wrote no version
    before.close()

    queue = Queue(root)
    jobs = {job.name: job for job in queue.jobs(transitions=True)}
    assert {name: job.state for name, job in jobs.items()} == {
        "good": "awaiting_clear", "leaky": "held", "island": "held"}
    assert sum(len(job.transitions) for job in jobs.values()) == 14
    good = jobs["good"]
    assert [t.to_state for t in good.transitions][:3] == ["queued", "analysing", "ready"]
    assert good.file("model").name == "good.stl" and good.file("gcode") is not None
    assert jobs["leaky"].decision == "hold" and jobs["leaky"].reasons
    assert jobs["leaky"].settings is None  # a field added since reads as its default

    # the old journal goes on: a new transition joins its history, and the version is recorded
    queue.transition(jobs["leaky"].id, "cancelled", "cancelled by a person", expect=["held"], actor="user")
    assert [t.to_state for t in queue.get(jobs["leaky"].id).transitions][-1] == "cancelled"
    queue.close()
    after = sqlite3.connect(root / JOURNAL_NAME)
    assert journal_version(after) == SCHEMA_VERSION
    after.close()
    reopened = Queue(root)  # opening again changes nothing
    assert len(reopened.get(jobs["good"].id).transitions) == len(good.transitions)
    reopened.close()


def test_a_new_journal_has_the_same_layout_as_a_migrated_one(tmp_path):
    Queue(tmp_path / "new").close()
    Queue(_old_queue(tmp_path / "old")).close()

    def layout(root: Path):
        db = sqlite3.connect(root / JOURNAL_NAME)
        rows = sorted(db.execute("SELECT type, name, sql FROM sqlite_master WHERE name NOT LIKE 'sqlite_%'"))
        version = journal_version(db)
        db.close()
        return rows, version

    assert layout(tmp_path / "new") == layout(tmp_path / "old")


def test_a_migration_step_runs_once_in_order(tmp_path, monkeypatch):
    ran = []

    def add_column(db):
        ran.append(2)
        db.execute("ALTER TABLE jobs ADD COLUMN priority INTEGER NOT NULL DEFAULT 0")

    steps = (Migration(2, "jobs get a priority", add_column),)
    monkeypatch.setattr(journal_schema, "MIGRATIONS", steps)
    root = _old_queue(tmp_path / "queue")
    Queue(root).close()
    Queue(root).close()
    db = sqlite3.connect(root / JOURNAL_NAME)
    assert ran == [2] and journal_version(db) == 2
    assert db.execute("SELECT priority FROM jobs").fetchall() == [(0,), (0,), (0,)]
    db.close()


def test_a_failed_step_leaves_the_journal_as_it_was(tmp_path):
    root = _old_queue(tmp_path / "queue")
    db = sqlite3.connect(root / JOURNAL_NAME, isolation_level=None)

    def broken(db):
        db.execute("ALTER TABLE jobs ADD COLUMN extra TEXT")
        db.execute("ALTER TABLE no_such_table ADD COLUMN x TEXT")

    with pytest.raises(JournalError, match="migration to version 2 .*failed"):
        open_journal(db, root, (Migration(2, "broken", broken),))
    assert journal_version(db) == 0
    assert "extra" not in [row[1] for row in db.execute("PRAGMA table_info(jobs)")]
    db.close()


def test_a_journal_from_a_newer_gatekeeper_is_refused_with_one_line(tmp_path):
    root = _old_queue(tmp_path / "queue")
    db = sqlite3.connect(root / JOURNAL_NAME)
    db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    db.commit()
    db.close()
    with pytest.raises(JournalError, match=f"layout version {SCHEMA_VERSION + 1}, newer than"):
        Queue(root)
