"""The journal's record of each judgement the daemon acted on, and `gatekeeper jobs stats` over a period.

A row of ``verdicts`` (journal_schema.py, version 2) is one judgement: the policy mode, the
judge's decision ("release", "hold", "failed") and what the daemon did ("released", "held",
"failed"); a "hold" decision the daemon released is advisory mode's would-hold. Its
``verdict_reasons`` are the hold reasons as policy.Hold (rule key, advice/safety, sentence).
A job judged twice in a period (`jobs retry`) counts once, by its latest judgement.
May import: the standard library (the queue hands its connection in).
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass, field

__all__ = ["insert", "period_stats", "PeriodStats", "ReasonCount"]


def insert(db: sqlite3.Connection, job_id: int, at: float, *, mode: str, decision: str, action: str,
           holds: list[dict]) -> None:
    """Add one judgement (inside the caller's transaction); `holds` are policy.Hold.as_dict() dicts."""
    cur = db.execute("INSERT INTO verdicts(job_id, at, mode, decision, action) VALUES(?, ?, ?, ?, ?)",
                     (int(job_id), float(at), mode, decision, action))
    db.executemany("INSERT INTO verdict_reasons(verdict_id, rule, kind, sentence) VALUES(?, ?, ?, ?)",
                   [(cur.lastrowid, h["rule"], h["kind"], h["sentence"]) for h in holds])


@dataclass
class ReasonCount:
    rule: str
    kind: str  # "advice", "safety" (or both, "advice/safety", if rule files changed within the period)
    held: int = 0  # jobs held with this reason
    would_hold: int = 0  # jobs advisory mode released with this reason

    def rate(self, judged: int) -> float:
        """The share of the judged jobs this reason held or would have held, 0..1."""
        return (self.held + self.would_hold) / judged if judged else 0.0


@dataclass
class PeriodStats:
    since: float | None  # unix time, s; None: from the first judgement
    until: float | None  # None: up to now
    judged: int = 0  # jobs
    modes: dict[str, int] = field(default_factory=dict)  # "enforce"/"advisory" -> jobs
    released: int = 0  # decided release
    held: int = 0
    would_hold: int = 0  # decided hold, released by advisory mode
    failed: int = 0
    reasons: list[ReasonCount] = field(default_factory=list)  # most frequent first

    def as_dict(self) -> dict:
        return {"since": self.since, "until": self.until, "judged": self.judged, "modes": dict(self.modes),
                "released": self.released, "held": self.held, "would_hold": self.would_hold, "failed": self.failed,
                "would_hold_rate": self.would_hold / self.judged if self.judged else 0.0,
                "reasons": [{"rule": r.rule, "kind": r.kind, "held": r.held, "would_hold": r.would_hold,
                             "rate": r.rate(self.judged)} for r in self.reasons]}


def period_stats(db: sqlite3.Connection, since: float | None, until: float | None) -> PeriodStats:
    """The latest judgement of each job judged in [since, until), counted by outcome and by reason."""
    lo, hi = -1e300 if since is None else since, 1e300 if until is None else until
    rows = db.execute(
        "SELECT v.id, v.mode, v.decision, v.action FROM verdicts v WHERE v.at >= ? AND v.at < ? AND v.id = "
        "(SELECT MAX(w.id) FROM verdicts w WHERE w.job_id = v.job_id AND w.at >= ? AND w.at < ?)",
        (lo, hi, lo, hi)).fetchall()
    stats = PeriodStats(since, until, judged=len(rows))
    action_of = {}
    for verdict_id, mode, decision, action in rows:
        stats.modes[mode] = stats.modes.get(mode, 0) + 1
        outcome = "failed" if action == "failed" else "held" if action == "held" else \
            "would_hold" if decision == "hold" else "released"
        setattr(stats, outcome, getattr(stats, outcome) + 1)
        action_of[verdict_id] = outcome
    counts: dict[str, ReasonCount] = {}
    for verdict_id, rule, kind in _distinct_reasons(db, list(action_of)):
        outcome = action_of[verdict_id]
        if outcome not in ("held", "would_hold"):
            continue
        count = counts.setdefault(rule, ReasonCount(rule, kind))
        if kind not in count.kind.split("/"):
            count.kind = "/".join(sorted({*count.kind.split("/"), kind}))
        setattr(count, outcome, getattr(count, outcome) + 1)
    stats.reasons = sorted(counts.values(), key=lambda r: (-(r.held + r.would_hold), r.rule))
    return stats


def _distinct_reasons(db: sqlite3.Connection, verdict_ids: list[int]) -> list[tuple[int, str, str]]:
    """(verdict id, rule, kind) once per verdict and rule (a rule failing twice in one job counts once)."""
    out = []
    for start in range(0, len(verdict_ids), 500):  # SQLite's bound-parameter limit
        chunk = verdict_ids[start:start + 500]
        marks = ",".join("?" * len(chunk))
        out += db.execute(f"SELECT DISTINCT verdict_id, rule, kind FROM verdict_reasons WHERE verdict_id IN ({marks})",
                          chunk).fetchall()
    return out
