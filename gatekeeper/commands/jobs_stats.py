"""`gatekeeper jobs stats [--since WHEN] [--until WHEN] [--json]`: held and would-hold rates per reason.

WHEN is a span back from now (``30min``, ``12h``, ``7d``, ``2w``; a leading ``-`` is allowed,
as journalctl takes it), ``today``, ``yesterday``, a local date or date-time
(``2026-12-01``, ``2026-12-01T08:00``), or ``@UNIX`` seconds (what Moonraker's history
API takes). Without --since every judgement in the journal counts (daemon/verdicts.py).
"""

from __future__ import annotations

import datetime as dt
import json
import re
import time

from gatekeeper.errors import GatekeeperError

__all__ = ["parse_when", "print_stats"]

_SPAN = re.compile(r"-?\s*(\d+(?:\.\d+)?)\s*(s|sec|min|m|h|hours?|d|days?|w|weeks?)", re.IGNORECASE)
_UNIT_S = {"s": 1, "sec": 1, "min": 60, "m": 60, "h": 3600, "hour": 3600, "hours": 3600, "d": 86400,
           "day": 86400, "days": 86400, "w": 604800, "week": 604800, "weeks": 604800}


def parse_when(text: str | None, flag: str, now: float | None = None) -> float | None:
    """Unix time (s) of a --since/--until value (see the module docstring); None for None.

    Raises
    ------
    GatekeeperError
        "--since: 'soon' is not ..." for a value of no known form.
    """
    if text is None:
        return None
    now = time.time() if now is None else now
    value = text.strip()
    span = _SPAN.fullmatch(value)
    if span:
        return now - float(span.group(1)) * _UNIT_S[span.group(2).lower()]
    midnight = dt.datetime.fromtimestamp(now).replace(hour=0, minute=0, second=0, microsecond=0)
    if value.lower() in ("today", "yesterday"):
        return (midnight - dt.timedelta(days=value.lower() == "yesterday")).timestamp()
    if value.startswith("@") and re.fullmatch(r"\d+(\.\d+)?", value[1:]):
        return float(value[1:])
    try:
        return dt.datetime.fromisoformat(value).timestamp()  # naive: local time, like the journal's display
    except ValueError:
        raise GatekeeperError(f"{flag}: {text!r} is not a span (30min, 12h, 7d, 2w), today, yesterday, a date "
                              "(2026-12-01, 2026-12-01T08:00) or @UNIX seconds") from None


def _when(at: float | None, empty: str) -> str:
    return empty if at is None else dt.datetime.fromtimestamp(at).strftime("%Y-%m-%d %H:%M")


def print_stats(queue, since: str | None, until: str | None, as_json: bool) -> int:
    """Print the statistics of the jobs judged in the period; 0."""
    now = time.time()
    lo, hi = parse_when(since, "--since", now), parse_when(until, "--until", now)
    if lo is not None and hi is not None and hi <= lo:
        raise GatekeeperError(f"--until {until} is not after --since {since}")
    stats = queue.verdict_stats(lo, hi)
    if as_json:
        print(json.dumps(stats.as_dict(), indent=2))
        return 0
    modes = ", ".join(f"{n} in {mode} mode" for mode, n in sorted(stats.modes.items()))
    print(f"jobs judged from {_when(lo, 'the start of the journal')} to {_when(hi, 'now')}: {stats.judged}"
          + (f" ({modes})" if modes else ""))
    if not stats.judged:
        return 0
    print(f"  released {stats.released}, held {stats.held}, would have been held {stats.would_hold} "
          f"(advisory mode released them), failed {stats.failed}")
    def share(n: int) -> str:
        return f"{100 * n / stats.judged:.1f} %"

    print(f"  would-hold rate {share(stats.would_hold)}, hold rate {share(stats.held)}, together "
          f"{share(stats.would_hold + stats.held)} (what enforce mode would have held)")
    if stats.reasons:
        width = max(24, *(len(r.rule) for r in stats.reasons))
        print(f"\n{'REASON':<{width}} {'KIND':<8} {'HELD':>5} {'WOULD HOLD':>11} {'RATE':>8}")
        for r in stats.reasons:
            print(f"{r.rule:<{width}} {r.kind:<8} {r.held:>5} {r.would_hold:>11} {100 * r.rate(stats.judged):>6.1f} %")
    return 0
