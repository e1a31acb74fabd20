"""The queue folders and the SQLite journal: every job, every state change, crash-consistent.

Layout of a queue root::

    incoming/   users and slicers drop files here (the only folder they write)
    work/       one folder per job while it is queued, analysed or printed
    held/       judged "hold", unreadable, interrupted or cancelled: for a person to decide
    released/   handed on, or printed (awaiting_clear, done)
    failed/     the gatekeeper's or the printer's fault
    reports/    JSON / HTML / PNG reports, named after the job folder
    journal.sqlite3 (+ -wal, -shm)   the journal, SQLite in WAL mode

Every job lives in one folder (``00007-bracket/``), so a state change moves one directory:
one rename. A change is made in three steps: (1) the intent (target state, the moves) is
committed to the journal, (2) the files are moved, (3) the new state is committed and the
intent deleted. `Queue.reconcile()` at start-up rolls every left-over intent forward (the
moves are idempotent), so a kill -9 at any point leaves journal and folders consistent.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator, Literal

from pydantic import BaseModel, ConfigDict, Field

from gatekeeper.daemon.job_bytes import copy_in, hash_file
from gatekeeper.daemon.job_settings import JobSettings
from gatekeeper.daemon.journal_schema import open_journal
from gatekeeper.errors import GatekeeperError

__all__ = [
    "STATES",
    "ACTIVE_STATES",
    "TERMINAL_STATES",
    "PRINTER_BUSY_STATES",
    "FOLDER_OF_STATE",
    "JobFile",
    "Transition",
    "JobRecord",
    "Queue",
    "QueueError",
    "StateConflict",
    "MoveFailed",
    "safe_name",
    "shown_name",
    "is_utf8_name",
    "sha256_file",
    "split_stem",
]

STATES = (
    "queued",  # claimed from incoming/, waiting for analysis
    "analysing",  # in the worker process
    "ready",  # judged "release", waiting for the printer
    "releasing",  # upload / stream starting
    "printing",  # G-code going to the printer, or an SD print running
    "awaiting_clear",  # printed (final M400 acknowledged); the bed must be cleared by a person
    "done",  # printed and the bed cleared
    "released",  # handed off (no G-code sent by gatekeeper)
    "held",  # judged "hold" or unreadable: nothing of it was sent
    "interrupted",  # a release that stopped part-way ("interrupted at line N"): a person decides
    "cancelled",  # stopped by a person
    "failed",  # the gatekeeper's or the printer's fault
    "removed",  # deleted by a person; the journal keeps the record
)
# A file submitted again merges into a job in one of these states; later it is a new job.
ACTIVE_STATES = frozenset({"queued", "analysing", "ready", "releasing", "printing"})
TERMINAL_STATES = frozenset({"done", "released", "held", "interrupted", "cancelled", "failed", "removed"})
# The printer takes no new job while one of its jobs is in these states.
PRINTER_BUSY_STATES = frozenset({"releasing", "printing", "awaiting_clear"})
FOLDER_OF_STATE: dict[str, str | None] = {
    "queued": "work",
    "analysing": "work",
    "ready": "work",
    "releasing": "work",
    "printing": "work",
    "awaiting_clear": "released",
    "done": "released",
    "released": "released",
    "held": "held",
    "interrupted": "held",
    "cancelled": "held",
    "failed": "failed",
    "removed": None,
}
FOLDERS = ("incoming", "work", "held", "released", "failed", "reports")
JOURNAL_NAME = "journal.sqlite3"
STAGING = ".claiming"  # claim-time copies before their job's intent moves them in (left-overs: reconcile)

State = Literal[
    "queued", "analysing", "ready", "releasing", "printing", "awaiting_clear", "done",
    "released", "held", "interrupted", "cancelled", "failed", "removed",
]


class QueueError(GatekeeperError):
    """A queue operation that cannot be done (unknown job, wrong state, unusable folder)."""


class StateConflict(QueueError):
    """The job is no longer in the state the caller expected (another process moved it on)."""


class MoveFailed(QueueError):
    """A state change is journaled but its folder could not be moved (held/ not writable...): it is retried."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class JobFile(_Model):
    role: Literal["model", "gcode", "rules", "duplicate", "other"]
    name: str  # the name as dropped into incoming/ (may hold any printable character)
    path: str  # where it is, relative to the job's folder ("bracket.stl", "duplicates/...")
    sha256: str | None = None  # of the job's own copy; None for a file never read (a link, a FIFO, held unread)
    size: int = 0
    symlink: bool = False
    raw_name: str | None = None  # the name's bytes in hex when they are not UTF-8 (`name` shows them escaped)


class Transition(_Model):
    at: float  # unix time, s
    from_state: str | None
    to_state: str
    reason: str
    actor: str = "daemon"


class JobRecord(_Model):
    id: int
    name: str  # the job's stem as dropped
    state: State
    created_at: float
    updated_at: float
    folder: str | None  # the job folder relative to the queue root; None once removed
    files: list[JobFile] = Field(default_factory=list)
    decision: Literal["release", "hold"] | None = None
    reasons: list[str] = Field(default_factory=list)  # why it is held / failed / interrupted
    warnings: list[str] = Field(default_factory=list)
    would_hold: list[str] = Field(default_factory=list)  # advisory mode: the hold reasons it was released despite
    report: str | None = None  # the HTML report (or JSON when HTML was not written), relative to the root
    reports: dict[str, str] = Field(default_factory=dict)  # kind ("json", "html", "png") -> path
    release_mode: str | None = None  # stream | sd | handoff
    last_acked: int | None = None  # G-code lines acknowledged by the printer
    lines_total: int | None = None
    override: str | None = None  # "release" after `gatekeeper jobs release`
    cancel_requested: str | None = None  # the reason, while a cancel waits for the printer thread
    resolution: dict | None = None
    settings: JobSettings | None = None  # a person's analysis settings for this job (`jobs retry N --units m`)
    skip_objects: list[str] = Field(default_factory=list)  # a plate's objects the firmware is told to cancel (M486)
    transitions: list[Transition] = Field(default_factory=list)

    @property
    def reason(self) -> str:
        """Why the job is in its state: the reason of the transition that entered it (notes skipped)."""
        for t in reversed(self.transitions):
            if t.from_state != t.to_state:
                return t.reason
        return self.transitions[-1].reason if self.transitions else ""

    def file(self, role: str) -> JobFile | None:
        return next((f for f in self.files if f.role == role), None)


# A job's state for scheduling: the state it is moving to while a journaled change waits for its move.
_EFFECTIVE_STATE = ("COALESCE((SELECT to_state FROM intents WHERE intents.job_id = jobs.id ORDER BY intents.id DESC "
                    "LIMIT 1), state)")

# JobRecord fields kept in the JSON `data` column (the others are columns of their own).
_DATA_FIELDS = (
    "files", "decision", "reasons", "warnings", "report", "reports", "release_mode",
    "last_acked", "lines_total", "override", "cancel_requested", "resolution", "settings", "would_hold",
    "skip_objects",
)


def sha256_file(path: Path) -> str:
    """SHA-256 of a regular file in constant memory, never following a link (job_bytes.hash_file)."""
    return hash_file(path)


def split_stem(name: str) -> tuple[str, str]:
    """("bracket", ".stl") for "bracket.stl"; double suffixes ".rules.toml", ".ply.gz" stay whole."""
    lower = name.lower()
    for double in (".rules.toml", ".ply.gz", ".stl.gz", ".obj.gz", ".xyz.gz"):
        if lower.endswith(double) and len(name) > len(double):
            return name[: -len(double)], name[-len(double):]
    stem, dot, suffix = name.rpartition(".")
    if not dot or not stem:
        return name, ""
    return stem, "." + suffix


def is_utf8_name(name: str) -> bool:
    """False for a name whose bytes are not UTF-8 (Python holds them as lone surrogates)."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def shown_name(name: str) -> str:
    """The name as text: itself when its bytes are UTF-8, else with each other byte escaped (``\\xff``)."""
    if is_utf8_name(name):
        return name
    return os.fsencode(name).decode("utf-8", "backslashreplace")


def _raw_name(name: str) -> str | None:
    return None if is_utf8_name(name) else os.fsencode(name).hex()


def safe_name(name: str, *, limit_bytes: int = 120) -> str:
    """A file-system-safe version of a dropped name: printable, no separators, no leading dot.

    Unicode letters are kept (a Japanese file name stays readable); control characters,
    newlines and path separators become "_"; the stem is cut so the UTF-8 name fits
    `limit_bytes` while the suffix is kept.
    """
    cleaned = "".join(ch if ch.isprintable() and ch not in "/\\" else "_" for ch in name)
    cleaned = cleaned.lstrip(". ") or "file"
    stem, suffix = split_stem(cleaned)
    suffix = suffix[:16]
    while len((stem + suffix).encode("utf-8")) > limit_bytes and stem:
        stem = stem[:-1]
    return (stem or "file") + suffix


class Queue:
    """A queue root with its folders and journal. Thread-safe; one instance per process is enough.

    Several processes may open the same queue (the daemon and `gatekeeper jobs`): SQLite
    serialises the writers, and every state change is a compare-and-swap on the job's state
    (`expect=`), so a person's `hold` and the daemon's claim cannot both win.
    """

    def __init__(self, root: str | Path, *, create: bool = True):
        self.root = Path(root).expanduser().absolute()
        if create:
            for folder in FOLDERS:
                (self.root / folder).mkdir(parents=True, exist_ok=True)
        elif not (self.root / JOURNAL_NAME).is_file():
            raise QueueError("not a gatekeeper queue (no journal.sqlite3)", str(self.root))
        self._lock = threading.RLock()
        self._db = sqlite3.connect(self.root / JOURNAL_NAME, timeout=30.0, isolation_level=None,
                                   check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA busy_timeout=30000")
        open_journal(self._db, self.root / JOURNAL_NAME)  # creates or migrates it (daemon/journal_schema.py)

    # -- folders -------------------------------------------------------------------------

    @property
    def incoming(self) -> Path:
        return self.root / "incoming"

    @property
    def reports_dir(self) -> Path:
        return self.root / "reports"

    def path(self, relative: str) -> Path:
        return self.root / relative

    def file_path(self, job: JobRecord, role_or_file: str | JobFile) -> Path | None:
        """The absolute path of a job's file (by role, or a JobFile); None when the job has none."""
        entry = job.file(role_or_file) if isinstance(role_or_file, str) else role_or_file
        if entry is None or job.folder is None:
            return None
        return self.root / job.folder / entry.path

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # -- reading ---------------------------------------------------------------------------

    def _job(self, job_id: int) -> JobRecord:
        """The job's record, without its transitions (the caller holds the lock); QueueError if none."""
        row = None
        if 0 < int(job_id) < 2**63:  # SQLite's INTEGER range: a larger id is no job, not an OverflowError
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (int(job_id),)).fetchone()
        if row is None:
            raise QueueError(f"no job {job_id}", str(self.root))
        return self._record(row)

    def get(self, job_id: int, *, transitions: bool = True) -> JobRecord:
        with self._lock:
            record = self._job(job_id)
            if transitions:
                record.transitions = self._transitions(record.id)
        return record

    def jobs(self, states: Iterable[str] | None = None, *, transitions: bool = False) -> list[JobRecord]:
        """Jobs in arrival order, optionally only those in `states`."""
        with self._lock:
            if states is None:
                rows = self._db.execute("SELECT * FROM jobs ORDER BY id").fetchall()
            else:
                wanted = list(states)
                marks = ",".join("?" * len(wanted))
                rows = self._db.execute(f"SELECT * FROM jobs WHERE state IN ({marks}) ORDER BY id", wanted).fetchall()
            records = [self._record(r) for r in rows]
            if transitions:
                for record in records:
                    record.transitions = self._transitions(record.id)
        return records

    def first(self, state: str) -> JobRecord | None:
        """The oldest job in `state` (arrival order), skipping jobs whose state change waits for a move (`pending`)."""
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE state = ? AND id NOT IN (SELECT job_id FROM intents) "
                                   "ORDER BY id LIMIT 1", (state,)).fetchone()
            return None if row is None else self._record(row)

    def count(self, states: Iterable[str]) -> int:
        """Jobs in `states`; a job whose state change waits for a move counts in the state it is moving to."""
        wanted = list(states)
        marks = ",".join("?" * len(wanted))
        with self._lock:
            return self._db.execute(f"SELECT COUNT(*) FROM jobs WHERE {_EFFECTIVE_STATE} IN ({marks})",
                                    wanted).fetchone()[0]

    def pending(self) -> dict[int, str]:
        """Jobs whose journaled state change waits for its folder to move (e.g. held/ not writable): id -> target state."""
        with self._lock:
            rows = self._db.execute("SELECT job_id, to_state FROM intents ORDER BY id").fetchall()
        return dict(rows)

    def retry_pending(self) -> tuple[list[JobRecord], dict[int, str]]:
        """Try every waiting state change again: (the jobs that moved now, {job id: why it still waits})."""
        moved, waiting = [], {}
        for job_id in self.pending():
            try:
                self._finish_pending(job_id)
            except MoveFailed as exc:
                waiting[job_id] = str(exc)
            else:
                moved.append(self.get(job_id))
        return moved, waiting

    # -- meta: pause flag ------------------------------------------------------------------

    def meta(self, key: str, default: str | None = None) -> str | None:
        with self._lock:
            row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return default if row is None else row[0]

    def set_meta(self, key: str, value: str) -> None:
        with self._lock:
            self._db.execute("INSERT INTO meta(key, value) VALUES(?, ?) ON CONFLICT(key) DO UPDATE SET value = ?",
                             (key, value, value))

    @property
    def paused(self) -> bool:
        return self.meta("paused", "0") == "1"

    def set_paused(self, paused: bool, *, reason: str, actor: str = "user") -> None:
        """Pause or start the queue: a paused queue analyses on but releases nothing new."""
        with self._lock:
            with self._transaction():
                value = "1" if paused else "0"
                self._db.execute("INSERT INTO meta(key, value) VALUES('paused', ?) ON CONFLICT(key) DO UPDATE SET value = ?",
                                 (value, value))
                self._db.execute("INSERT INTO transitions(job_id, at, from_state, to_state, reason, actor) VALUES(0, ?, ?, ?, ?, ?)",
                                 (time.time(), None, "paused" if paused else "started", reason, actor))

    # -- writing: submission ---------------------------------------------------------------

    def submit(self, files: list[tuple[str, Path]], *, name: str, reason: str = "submitted",
               actor: str = "daemon", state: str = "queued", fields: dict | None = None) -> tuple[JobRecord, bool]:
        """Claim files from incoming/ as one job, or merge them into an unfinished job with the same content.

        Parameters
        ----------
        files : list of (role, path)
            role "model", "gcode", "rules" or "other"; paths inside incoming/.
        name : str
            The job's name (the shared stem as dropped).
        state : str
            The new job's first state: "queued", or "held" for a file that is refused unread.
        fields : dict or None
            JobRecord fields to set (reasons, decision...).

        Returns
        -------
        (JobRecord, merged)
            merged is True when the files were identical to an unfinished job's and went into
            its folder under duplicates/ (nothing is deleted, nothing analysed twice).
        """
        entries, copies = [], []  # copies[i]: the job's own copy of files[i], None when it is moved itself
        try:
            for role, path in files:
                path = Path(path)
                st = path.lstat()
                is_link = os.path.islink(path)
                digest, size, copy = None, st.st_size, None
                if state == "queued" and _is_regular(st):  # the job owns its bytes: see job_bytes
                    copy = self._staging() / f"{uuid.uuid4().hex}"
                    copies.append(copy)
                    digest, size = copy_in(path, copy)
                else:
                    copies.append(None)
                entries.append(JobFile(role=role, name=shown_name(path.name), path="", sha256=digest, size=size,
                                       symlink=is_link, raw_name=_raw_name(path.name)))
        except BaseException:
            for copy in copies:
                if copy is not None:
                    copy.unlink(missing_ok=True)
            raise
        now = time.time()
        name = shown_name(name)
        with self._lock:
            with self._transaction():
                target = self._find_duplicate(entries) if state == "queued" else None
                if target is not None:
                    job = self._job(target)
                    moves = []
                    for entry, (_role, path), copy in zip(entries, files, copies):
                        rel = f"duplicates/{int(now * 1000)}-{safe_name(entry.name)}"
                        moves += self._claim_moves(path, copy, f"{job.folder}/{rel}")
                        job.files.append(JobFile(role="duplicate", name=entry.name, path=rel,
                                                 sha256=entry.sha256, size=entry.size))
                    note = "merged a duplicate submission: " + ", ".join(repr(e.name) for e in entries)
                    self._insert_intent(job.id, job.state, job.state, note, actor, moves,
                                        {"files": [f.model_dump() for f in job.files]}, now)
                    merged = True
                else:
                    cur = self._db.execute(
                        "INSERT INTO jobs(name, state, created_at, updated_at, folder, data) VALUES(?, ?, ?, ?, NULL, '{}')",
                        (name, "queued", now, now))
                    job_id = cur.lastrowid
                    folder_base = FOLDER_OF_STATE[state]
                    folder = f"{folder_base}/{job_id:05d}-{safe_name(name, limit_bytes=80)}"
                    moves, used = [], set()
                    for entry, (_role, path), copy in zip(entries, files, copies):
                        inner = safe_name(entry.name)
                        while inner in used:
                            inner = "_" + inner
                        used.add(inner)
                        entry.path = inner
                        moves += self._claim_moves(path, copy, f"{folder}/{inner}")
                    data = {"files": [e.model_dump() for e in entries]}
                    data.update(fields or {})
                    self._db.execute("UPDATE jobs SET folder = ?, data = ? WHERE id = ?",
                                     (folder, json.dumps(data), job_id))
                    # the job row exists with from_state None: reconcile finishes it as a submission
                    self._insert_intent(job_id, None, state, reason, actor, moves, {}, now)
                    target, merged = job_id, False
            self._finish_pending(target)
            return self.get(target), merged

    # -- writing: state changes --------------------------------------------------------------

    def transition(self, job_id: int, to_state: str, reason: str, *, expect: Iterable[str] | None = None,
                   actor: str = "daemon", **fields) -> JobRecord:
        """Move a job to `to_state`, with its folder, crash-consistently.

        Parameters
        ----------
        expect : states or None
            The states the caller believes the job is in; StateConflict when it is not (another
            process, e.g. `gatekeeper jobs hold`, changed it first).
        fields : JobRecord fields to set with the change (decision, reasons, report, last_acked...).
        """
        if to_state not in STATES:
            raise QueueError(f"unknown state {to_state!r}")
        reason = " ".join(str(reason).split())
        now = time.time()
        with self._lock:
            with self._transaction():
                job = self._job(job_id)
                if expect is not None and job.state not in set(expect):
                    raise StateConflict(f"job {job_id} is {job.state}, not {'/'.join(sorted(set(expect)))}")
                moves = []
                if job.folder is not None:
                    base = FOLDER_OF_STATE[to_state]
                    if base is None:  # removed: the folder is deleted after the commit
                        moves.append([job.folder, None])
                    else:
                        dst = f"{base}/{Path(job.folder).name}"
                        if dst != job.folder:
                            moves.append([job.folder, dst])
                self._insert_intent(job.id, job.state, to_state, reason, actor, moves,
                                    _jsonable(fields), now)
            self._finish_pending(job.id)
            return self.get(job.id)

    def update(self, job_id: int, **fields) -> None:
        """Set JobRecord fields without a state change (stream progress, a cancel request)."""
        with self._lock:
            with self._transaction():
                job = self._job(job_id)
                data = {name: getattr(job, name) for name in _DATA_FIELDS}
                data = _jsonable(data)
                data.update(_jsonable(fields))
                self._db.execute("UPDATE jobs SET data = ?, updated_at = ? WHERE id = ?",
                                 (json.dumps(data), time.time(), job.id))

    def note(self, job_id: int, reason: str, *, actor: str = "daemon") -> None:
        """Journal an event of a job that does not change its state (a notice sent, a warning)."""
        with self._lock:
            state = self._db.execute("SELECT state FROM jobs WHERE id = ?", (int(job_id),)).fetchone()
            self._db.execute("INSERT INTO transitions(job_id, at, from_state, to_state, reason, actor) VALUES(?, ?, ?, ?, ?, ?)",
                             (int(job_id), time.time(), state[0] if state else None, state[0] if state else "?",
                              " ".join(reason.split()), actor))

    def record_verdict(self, job_id: int, *, mode: str, decision: str, action: str, holds: list[dict]) -> None:
        """Journal one judgement the daemon acted on, for `gatekeeper jobs stats` (daemon/verdicts.py)."""
        from gatekeeper.daemon.verdicts import insert

        with self._lock:
            with self._transaction():
                insert(self._db, job_id, time.time(), mode=mode, decision=decision, action=action, holds=holds)

    def verdict_stats(self, since: float | None = None, until: float | None = None):
        """verdicts.PeriodStats of the jobs judged in [since, until) (unix times; None: unbounded)."""
        from gatekeeper.daemon.verdicts import period_stats

        with self._lock:
            return period_stats(self._db, since, until)

    # -- start-up ----------------------------------------------------------------------------

    def reconcile(self) -> list[str]:
        """Make journal and folders agree after a crash; returns what was done, as sentences.

        1. Every left-over intent is rolled forward (moves are idempotent, then the state is committed).
        2. A job whose folder is gone is looked for in the other state folders (a person moved
           it), else an unfinished job is failed ("its files vanished").
        """
        notes = []
        with self._lock:
            pending = [r[0] for r in self._db.execute("SELECT DISTINCT job_id FROM intents ORDER BY id").fetchall()]
        for job_id in pending:
            try:
                self._finish_pending(job_id)
            except MoveFailed as exc:
                notes.append(str(exc))
                continue
            notes.append(f"job {job_id}: finished a state change interrupted by a crash")
        waiting = self.pending()
        for job in self.jobs():
            if job.folder is None or job.state == "removed" or job.id in waiting:
                continue
            if self.path(job.folder).exists() or os.path.islink(self.path(job.folder)):
                continue
            name = Path(job.folder).name
            found = next((f"{base}/{name}" for base in ("work", "held", "released", "failed")
                          if self.path(f"{base}/{name}").is_dir()), None)
            if found is not None:
                self._set_folder(job.id, found)
                notes.append(f"job {job.id}: found its folder in {found}")
            elif job.state not in TERMINAL_STATES:
                self.transition(job.id, "failed", "its files vanished from the queue", actor="reconcile")
                notes.append(f"job {job.id}: failed, its files vanished")
        staging = self.root / STAGING
        if staging.is_dir():  # copies of claims that a crash stopped before their intent: the file is still in incoming/
            for left in staging.iterdir():
                left.unlink(missing_ok=True)
        return notes

    # -- internals ---------------------------------------------------------------------------

    @contextmanager
    def _transaction(self) -> Iterator[None]:
        """BEGIN IMMEDIATE ... COMMIT, rolled back when anything in the block (or the COMMIT) raises.

        The caller holds ``self._lock``; every journal write goes through here, so a crash leaves
        either the whole change or none of it.
        """
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
            self._db.execute("COMMIT")
        except BaseException:
            self._db.execute("ROLLBACK")
            raise

    def _staging(self) -> Path:
        """Where claim-time copies are written before their job's intent moves them in."""
        folder = self.root / STAGING
        folder.mkdir(exist_ok=True)
        return folder

    def _claim_moves(self, path: Path, copy: Path | None, target: str) -> list[list]:
        """The moves that claim `path` into `target`: the job's copy goes in, the dropped name goes away.

        A file that was not copied (a link, a pipe, a file held unread) is moved itself.
        """
        if copy is None:
            return [[self._rel(path), target]]
        return [[self._rel(copy), target], [self._rel(path), None]]

    def _rel(self, path: Path) -> str:
        absolute = Path(os.path.abspath(path))
        try:
            return absolute.relative_to(self.root).as_posix()
        except ValueError:
            raise QueueError("refusing to move a file from outside the queue", str(path)) from None

    def _insert_intent(self, job_id, from_state, to_state, reason, actor, moves, fields, now) -> None:
        self._db.execute(
            "INSERT INTO intents(job_id, from_state, to_state, reason, actor, moves, fields, at) VALUES(?, ?, ?, ?, ?, ?, ?, ?)",
            (job_id, from_state, to_state, reason, actor, json.dumps(moves), json.dumps(fields), now))

    def _finish_pending(self, job_id: int) -> None:
        """Steps 2 and 3 of every intent of `job_id`: move, then commit the state."""
        with self._lock:
            intents = self._db.execute("SELECT * FROM intents WHERE job_id = ? ORDER BY id", (job_id,)).fetchall()
            for intent in intents:
                cols = [d[0] for d in self._db.execute("SELECT * FROM intents LIMIT 0").description]
                it = dict(zip(cols, intent))
                moves = json.loads(it["moves"])
                missing = self._do_moves(job_id, it["to_state"], moves)
                fields = json.loads(it["fields"])
                to_state, reason = it["to_state"], it["reason"]
                if missing and it["from_state"] is None:
                    # a submission whose file disappeared before it was claimed (deleted by its owner)
                    to_state, reason = "failed", f"{reason}; but {', '.join(missing)} vanished before it was claimed"
                with self._transaction():
                    job = self._job(job_id)
                    data = _jsonable({name: getattr(job, name) for name in _DATA_FIELDS})
                    data.update(fields)
                    folder = job.folder
                    if moves and moves[0][0] == job.folder:
                        folder = moves[0][1]
                    if to_state == "failed" and it["from_state"] is None and folder is not None:
                        folder = None if not self.path(folder).exists() else folder
                    self._db.execute("UPDATE jobs SET state = ?, folder = ?, data = ?, updated_at = ? WHERE id = ?",
                                     (to_state, folder, json.dumps(data), it["at"], job_id))
                    if to_state != it["from_state"] or reason:
                        self._db.execute(
                            "INSERT INTO transitions(job_id, at, from_state, to_state, reason, actor) VALUES(?, ?, ?, ?, ?, ?)",
                            (job_id, it["at"], it["from_state"], to_state, reason, it["actor"]))
                    self._db.execute("DELETE FROM intents WHERE id = ?", (it["id"],))

    def _do_moves(self, job_id: int, to_state: str, moves: list) -> list[str]:
        """Do an intent's moves; returns the sources that vanished. MoveFailed when the file system refuses one."""
        missing = []
        for src, dst in moves:
            try:
                if not self._move(src, dst):
                    missing.append(src)
            except OSError as exc:
                where = f"to {Path(dst).parent}/" if dst else "(deleting it)"
                raise MoveFailed(f"job {job_id}: its change to {to_state} is journaled but its files could not be "
                                 f"moved {where}: {exc.strerror or exc}; retried until it works",
                                 str(self.root)) from None
        return missing

    def _move(self, src: str, dst: str | None) -> bool:
        """Idempotent move of a file, link or folder inside the root; False when neither end exists."""
        source = self.path(src)
        if dst is None:
            if os.path.lexists(source):
                _remove_tree(source)
            return True
        target = self.path(dst)
        if os.path.lexists(source):
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(source, target)  # moves a symbolic link itself, never its target
            return True
        return os.path.lexists(target)

    def _set_folder(self, job_id: int, folder: str) -> None:
        with self._lock:
            self._db.execute("UPDATE jobs SET folder = ? WHERE id = ?", (folder, job_id))

    def _find_duplicate(self, entries: list[JobFile]) -> int | None:
        digests = {e.sha256 for e in entries}
        if None in digests:
            return None
        marks = ",".join("?" * len(ACTIVE_STATES))
        # the stored files alone, not whole JobRecords: a burst of n files compares each with up to n jobs
        rows = self._db.execute(f"SELECT id, data FROM jobs WHERE state IN ({marks}) ORDER BY id", sorted(ACTIVE_STATES))
        for job_id, data in rows:
            if digests <= {f.get("sha256") for f in json.loads(data).get("files", ()) if f.get("sha256")}:
                return job_id
        return None

    def _transitions(self, job_id: int) -> list[Transition]:
        rows = self._db.execute(
            "SELECT at, from_state, to_state, reason, actor FROM transitions WHERE job_id = ? ORDER BY id", (job_id,))
        return [Transition(at=r[0], from_state=r[1], to_state=r[2], reason=r[3], actor=r[4]) for r in rows]

    @staticmethod
    def _record(row) -> JobRecord:
        job_id, name, state, created_at, updated_at, folder, data = row
        fields = json.loads(data)
        return JobRecord(id=job_id, name=name, state=state, created_at=created_at, updated_at=updated_at,
                         folder=folder, **{k: v for k, v in fields.items() if k in _DATA_FIELDS})


def _jsonable(fields: dict) -> dict:
    out = {}
    for key, value in fields.items():
        if key not in _DATA_FIELDS:
            raise QueueError(f"not a job field: {key}")
        if isinstance(value, list):
            value = [v.model_dump() if isinstance(v, BaseModel) else v for v in value]
        elif isinstance(value, BaseModel):
            value = value.model_dump()
        out[key] = value
    return out


def _is_regular(st: os.stat_result) -> bool:
    import stat

    return stat.S_ISREG(st.st_mode)


def _remove_tree(path: Path) -> None:
    import shutil

    if os.path.islink(path) or not path.is_dir():
        os.unlink(path)
    else:
        shutil.rmtree(path)
