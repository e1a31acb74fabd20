"""`gatekeeper jobs list | show | stats | release | hold | retry | cancel | remove`: a person's view and overrides.

They act through the queue's journal (never the printer's port); a running daemon picks the
change up within a tick. `release` requires --reason: every override is journaled with it.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["list", "show", "stats", "release", "hold", "retry", "cancel", "remove"])
    parser.add_argument("id", nargs="?", type=int, help="job id (all but list)")
    parser.add_argument("--config", metavar="FILE")
    parser.add_argument("--queue", metavar="DIR")
    parser.add_argument("--reason", metavar="TEXT", help="why (required for release; journaled)")
    parser.add_argument("--unchecked", action="store_true",
                        help="release: send a job that was never analysed, with no checks (journaled as unchecked)")
    parser.add_argument("--skip-object", action="append", default=[], metavar="NAME",
                        help="release: print the plate without this object (its name or number; repeatable); "
                             "the firmware cancels it (M486)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--state", action="append", help="list: only jobs in this state (repeatable)")
    parser.add_argument("--since", metavar="WHEN", help="stats: from WHEN (7d, 12h, today, 2026-12-01, @UNIX); default: all")
    parser.add_argument("--until", metavar="WHEN", help="stats: up to WHEN (same forms); default: now")
    from gatekeeper.daemon.job_settings import add_retry_arguments

    add_retry_arguments(parser)


def _when(at: float) -> str:
    return dt.datetime.fromtimestamp(at).strftime("%Y-%m-%d %H:%M:%S")


def _clip(text: str, width: int) -> str:
    text = " ".join(text.split())
    return text if len(text) <= width else text[: width - 1] + "…"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def _progress_line(queue, job) -> str | None:
    """'42.0 % (1200 of 2857 lines), 0:12:03 elapsed, ETA 0:20:00' for a printing stream, else None."""
    from gatekeeper.daemon.status import job_progress

    progress = job_progress(queue, job) if job.transitions else None
    if progress is None:
        return None
    eta = f"ETA {_duration(progress['eta_s'])} (slicer estimate x {progress['rate']:g})" \
        if progress["eta_s"] is not None else "no time estimate in the G-code"
    return (f"{progress['percent']} % ({progress['lines_acked']} of {progress['lines_total']} lines), "
            f"{_duration(progress['elapsed_s'])} elapsed, {eta}")


def _print_printer(queue) -> None:
    """The printer's state and temperatures as the running daemon last wrote them."""
    from gatekeeper.daemon.status import read_status

    status = read_status(queue.root)
    if status is None:
        return
    temps = ", ".join(f"{sensor} {t['actual']:.1f}/{t['target'] if t['target'] is not None else '-'} °C"
                      for sensor, t in status.get("temperatures", {}).items())
    state = "connected" if status.get("connected") else f"not connected ({status.get('error') or '?'})"
    print(f"printer {status.get('port')}: {state}; {status.get('firmware') or ''} {status.get('machine_type') or ''}"
          f"{'; ' + temps if temps else ''}")


def run(args: argparse.Namespace) -> int:
    from gatekeeper.daemon import control
    from gatekeeper.daemon.job_settings import settings_from_args
    from gatekeeper.errors import GatekeeperError

    queue, config = control.open_queue(args.config, args.queue)
    try:
        if args.action == "list":
            jobs = queue.jobs(args.state, transitions=True)
            if args.json:
                print(json.dumps([job.model_dump(mode="json") for job in jobs], indent=2, ensure_ascii=False))
                return 0
            print(f"{'ID':>5}  {'STATE':<14} {'DECISION':<8} {'NAME':<24} REASON")
            for job in jobs:
                decision = (job.decision or "-") + ("*" if job.would_hold else "")
                print(f"{job.id:>5}  {job.state:<14} {decision:<8} {_clip(job.name, 24):<24} "
                      f"{_clip(job.reason, 80)}")
            if any(job.would_hold for job in jobs):
                print("* released by advisory mode: it would have been held (`gatekeeper jobs show ID` says why)")
            for job in jobs:
                if (line := _progress_line(queue, job)) is not None:
                    print(f"job {job.id} printing: {line}")
            _print_printer(queue)
            if queue.paused:
                print("(the queue is paused)")
            return 0
        if args.action == "stats":
            from gatekeeper.commands.jobs_stats import print_stats

            return print_stats(queue, args.since, args.until, args.json)
        if args.id is None:
            raise GatekeeperError(f"`gatekeeper jobs {args.action}` needs a job id")
        settings = settings_from_args(args)
        if args.skip_object and args.action != "release":
            raise GatekeeperError(f"--skip-object applies to `gatekeeper jobs release`, not to {args.action}")
        if settings.flags() and args.action != "retry":
            raise GatekeeperError(f"{settings.flags()}: analysis settings apply to `gatekeeper jobs retry`, "
                                  f"not to {args.action}")
        if args.action == "show":
            from gatekeeper.policy import would_hold_line

            job = queue.get(args.id)
            if args.json:
                print(job.model_dump_json(indent=2))
                return 0
            print(f"job {job.id}: {job.name}  [{job.state}]  decision: {job.decision or '-'}")
            for f in job.files:
                print(f"  {f.role:<9} {f.name!r} -> {queue.root / job.folder / f.path if job.folder else '(removed)'}")
            for reason in job.reasons:
                print(f"  reason:   {reason}")
            for reason in job.would_hold:
                print(f"  would hold (advisory mode): {reason}")
            for warning in job.warnings:
                if not (job.would_hold and warning == would_hold_line(job.would_hold)):  # said just above
                    print(f"  warning:  {warning}")
            origin = ((job.resolution or {}).get("sources") or {}).get("profile")
            if origin or (job.resolution or {}).get("profile"):  # no profile: the generic defaults
                print(f"  profile:  {job.resolution.get('profile') or 'generic'}" + (f" ({origin})" if origin else ""))
            if job.skip_objects:
                print(f"  without:  {', '.join(repr(n) for n in job.skip_objects)} (the firmware cancels them: M486)")
            if job.settings is not None and job.settings.flags():
                print(f"  settings: {job.settings.flags()}")
            if job.report:
                print(f"  report:   {queue.root / job.report}")
            if job.last_acked is not None:
                print(f"  printer acknowledged {job.last_acked} of {job.lines_total} lines")
            if (line := _progress_line(queue, job)) is not None:
                print(f"  progress: {line}")
                _print_printer(queue)
            for t in job.transitions:
                print(f"  {_when(t.at)}  {t.from_state or '-':>14} -> {t.to_state:<14} {t.actor}: {t.reason}")
            return 0
        action = {
            "release": lambda: control.release_job(queue, args.id, args.reason, config=config,
                                                   unchecked=args.unchecked, skip_objects=args.skip_object),
            "hold": lambda: control.hold_job(queue, args.id, args.reason),
            "retry": lambda: control.retry_job(queue, args.id, args.reason, settings=settings),
            "cancel": lambda: control.cancel_job(queue, args.id, args.reason),
            "remove": lambda: control.remove_job(queue, args.id, args.reason),
        }[args.action]
        job = action()
        if args.action == "cancel" and job.cancel_requested:
            print(f"job {job.id} {job.name}: cancel requested; the daemon stops it after the acknowledged line")
        else:
            print(f"job {job.id} {job.name}: {job.state} ({job.reason})")
        return 0
    finally:
        queue.close()
