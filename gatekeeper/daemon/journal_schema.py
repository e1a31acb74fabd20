"""The journal's tables and their versions: a queue written by any earlier gatekeeper opens.

The version is SQLite's ``PRAGMA user_version``. Version 1 is the journal of gatekeeper 0.1.0
(commit ccead3a), which wrote no version: a journal at 0 holding the tables is that one, and
an empty file becomes version 1 by `BASE_SCHEMA`. Every later change is one `Migration`
appended to `MIGRATIONS`, the only place a journal's layout changes: a new queue is made at
version 1 and migrated like an old one, so both end the same.

A JobRecord field kept in the JSON ``data`` column needs no step when it has a default (an old
row simply lacks it); a new column, table, index or a rewrite of old rows does.
May import: errors, the standard library.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from gatekeeper.errors import GatekeeperError

__all__ = ["BASE_SCHEMA", "Migration", "MIGRATIONS", "SCHEMA_VERSION", "JournalError", "open_journal",
           "journal_version"]

# Version 1: the journal as gatekeeper 0.1.0 (ccead3a) wrote it. Never edit: add a Migration.
BASE_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    state TEXT NOT NULL,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    folder TEXT,
    data TEXT NOT NULL              -- the rest of JobRecord, as JSON
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state);
CREATE TABLE IF NOT EXISTS transitions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id INTEGER NOT NULL,
    at REAL NOT NULL,
    from_state TEXT,
    to_state TEXT NOT NULL,
    reason TEXT NOT NULL,
    actor TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS transitions_job ON transitions(job_id);
CREATE TABLE IF NOT EXISTS intents (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id INTEGER NOT NULL,
    from_state TEXT,
    to_state TEXT NOT NULL,
    reason TEXT NOT NULL,
    actor TEXT NOT NULL,
    moves TEXT NOT NULL,            -- JSON [[src, dst], ...] relative to the root
    fields TEXT NOT NULL,           -- JSON of the JobRecord fields to set
    at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


class JournalError(GatekeeperError):
    """A journal this gatekeeper cannot open (written by a newer version, or a step failed)."""


@dataclass(frozen=True)
class Migration:
    """One step of the journal's layout: run inside the transaction that sets `version`.

    `apply` gets the connection (no BEGIN/COMMIT of its own, no executescript: it commits)."""

    version: int  # the user_version this step produces: the previous one + 1
    what: str  # one line for the log and the docs
    apply: Callable[[sqlite3.Connection], None]


def _verdicts_tables(db: sqlite3.Connection) -> None:
    # one row per judgement the daemon acted on, and its hold reasons: `gatekeeper jobs stats` (daemon/verdicts.py)
    db.execute("CREATE TABLE verdicts (id INTEGER PRIMARY KEY AUTOINCREMENT, job_id INTEGER NOT NULL, "
               "at REAL NOT NULL, mode TEXT NOT NULL, decision TEXT NOT NULL, action TEXT NOT NULL)")
    db.execute("CREATE INDEX verdicts_at ON verdicts(at)")
    db.execute("CREATE TABLE verdict_reasons (verdict_id INTEGER NOT NULL, rule TEXT NOT NULL, kind TEXT NOT NULL, "
               "sentence TEXT NOT NULL)")
    db.execute("CREATE INDEX verdict_reasons_verdict ON verdict_reasons(verdict_id)")


# Append a step here (version = the last one + 1) to change the journal.
MIGRATIONS: tuple[Migration, ...] = (
    Migration(2, "verdicts and verdict_reasons: what each judgement held or would have held (jobs stats)",
              _verdicts_tables),
)


def _latest(migrations: tuple[Migration, ...]) -> int:
    return migrations[-1].version if migrations else 1


SCHEMA_VERSION = _latest(MIGRATIONS)


def journal_version(db: sqlite3.Connection) -> int:
    """The journal's layout version (0: not yet made, or gatekeeper 0.1.0's unversioned journal)."""
    return int(db.execute("PRAGMA user_version").fetchone()[0])


def open_journal(db: sqlite3.Connection, path: Path | str | None = None,
                 migrations: tuple[Migration, ...] | None = None) -> int:
    """Make or migrate the journal on `db` (autocommit connection) to the latest version.

    One IMMEDIATE transaction: two processes opening an old queue at once migrate it once,
    and a failed step leaves the journal as it was. Returns the version reached.

    Raises
    ------
    JournalError
        The journal is newer than this gatekeeper knows, or a migration step failed.
    """
    steps = MIGRATIONS if migrations is None else migrations
    latest = _latest(steps)
    where = str(path) if path is not None else None
    db.execute("BEGIN IMMEDIATE")
    try:
        version = journal_version(db)
        if version > latest:
            raise JournalError(f"the journal has layout version {version}, newer than this gatekeeper's {latest}: "
                               "open it with the gatekeeper that wrote it (or a newer one)", where)
        if version == 0:
            for statement in BASE_SCHEMA.split(";"):
                if statement.strip():
                    db.execute(statement)
            version = 1
            db.execute("PRAGMA user_version = 1")
        for step in steps:
            if step.version > version:
                if step.version != version + 1:
                    raise JournalError(f"journal migration {step.version} does not follow {version}", where)
                try:
                    step.apply(db)
                except sqlite3.Error as exc:
                    raise JournalError(f"journal migration to version {step.version} ({step.what}) failed: {exc}",
                                       where) from exc
                version = step.version
                db.execute(f"PRAGMA user_version = {int(version)}")
        db.execute("COMMIT")
    except BaseException:
        db.execute("ROLLBACK")
        raise
    return version
