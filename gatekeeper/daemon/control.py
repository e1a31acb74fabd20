"""A person's overrides: release, hold, retry, cancel, remove a job; pause or start the queue; clear the bed.

Each acts through the journal, never by opening the printer's port: a state change is a
compare-and-swap on the job's state (so it cannot race the daemon), recorded with the
person's name and reason. The running daemon picks the change up at its next tick; a
cancel of a job being printed is a request the daemon's printer thread carries out (stop
after the acknowledged line and make the printer safe, or M524 for an SD print).
"""

from __future__ import annotations

import getpass
import os
import re
from pathlib import Path

from gatekeeper.config import DaemonConfig, load_config
from gatekeeper.daemon.job_settings import JobSettings
from gatekeeper.daemon.queue import JobRecord, Queue, QueueError, TERMINAL_STATES

__all__ = [
    "open_queue",
    "actor",
    "by_a_person",
    "release_job",
    "hold_job",
    "retry_job",
    "cancel_job",
    "remove_job",
    "pause_queue",
    "start_queue",
    "clear_bed",
    "clear_printer",
    "daemon_running",
]

RELEASABLE = frozenset({"queued", "held", "interrupted", "cancelled", "failed"})
HOLDABLE = frozenset({"queued", "ready"})
RETRYABLE = frozenset({"held", "interrupted", "cancelled", "failed", "released", "done"})
CANCEL_NOW = frozenset({"queued", "ready", "held", "failed", "interrupted"})
CANCEL_LATER = frozenset({"releasing", "printing"})


def actor() -> str:
    try:
        return f"user {getpass.getuser()}"
    except (KeyError, OSError):
        return f"user uid {os.getuid()}"


def open_queue(config_path: str | Path | None, queue_dir: str | Path | None) -> tuple[Queue, DaemonConfig]:
    """The queue named by --queue, else by the config file, else ./queue; it must exist."""
    config = load_config(config_path, {"queue": queue_dir})
    return Queue(config.queue, create=False), config


def daemon_running(queue: Queue) -> bool:
    """True while a daemon holds the queue's lock."""
    import fcntl

    path = queue.root / "daemon.lock"
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def _need_reason(reason: str | None, what: str) -> str:
    text = " ".join((reason or "").split())
    if not text:
        raise QueueError(f"a {what} needs --reason TEXT: every override is journaled with its reason")
    return text


def _check(job: JobRecord, allowed: frozenset[str], what: str) -> None:
    if job.state not in allowed:
        raise QueueError(f"job {job.id} is {job.state}; {what} applies to {', '.join(sorted(allowed))} jobs")


def by_a_person(done: str, reason: str | None) -> str:
    """The journal's reason for a person's override: "held by a person" or "held by a person: <reason>".

    The prefix appears once: a reason that already starts with it (a script passing the
    default back, "by a person") is not prefixed again. Whitespace is folded to single spaces.
    """
    prefix = f"{done} by a person"
    text = " ".join((reason or "").split())
    text = re.sub(rf"^(?:{re.escape(prefix)}|by a person)\b[\s:;,-]*", "", text, count=1, flags=re.IGNORECASE)
    return f"{prefix}: {text}" if text else prefix


def release_job(queue: Queue, job_id: int, reason: str | None, *, config: DaemonConfig | None = None,
                who: str | None = None, unchecked: bool = False, skip_objects: list[str] = ()) -> JobRecord:
    """Release a job a person has checked: it goes to the printer without (another) analysis.

    A job still `queued` has not been analysed: releasing it needs `unchecked` (the person says
    the analysis and the G-code checks are to be skipped, and the journal says so). A job whose
    file was never read (a symbolic link, a FIFO, a file held unread) cannot be released: it has
    no claimed copy to send.

    `skip_objects` names objects of a plate to print without (`--skip-object`): the firmware is
    told to cancel them (M486; docs/plates.md), so they must be on the plate and the firmware
    must cancel objects.

    Raises
    ------
    QueueError
        Without a reason, for a job in a state that cannot be released, for a queued job
        without `unchecked`, or for a job with nothing claimed to send.
    GatekeeperError
        An object that is not on the plate, or a firmware that does not cancel objects.
    """
    text = _need_reason(reason, "release")
    job = queue.get(job_id)
    _check(job, RELEASABLE, "release")
    if job.state == "queued" and not unchecked:
        raise QueueError(f"job {job.id} has not been analysed yet: wait for its verdict (a job that passes is "
                         "released by itself), or add --unchecked to send it with no analysis and no checks "
                         "(the journal records that)")
    gcode = job.file("gcode")
    if gcode is not None and gcode.sha256 is None:
        raise QueueError(f"job {job.id} cannot be released: its G-code {gcode.name!r} was never read "
                         f"({job.reason}); nothing is opened through a link or a pipe. Drop the file itself "
                         "into incoming/")
    mode = "handoff"
    if gcode is not None:
        wanted = config.printer.release if config is not None else "auto"
        mode = "stream" if wanted in ("auto", "handoff") else wanted
    done = "released UNCHECKED (no analysis, no G-code checks)" if job.state == "queued" else "released"
    skipped = _objects_to_skip(queue, job, list(skip_objects), config)
    if skipped and mode != "stream":
        raise QueueError(f"job {job.id}: objects are skipped in a stream only ([printer] release = {mode!r} "
                         "sends the file as it is, every object in it)")
    if skipped:
        done += " without object(s) " + ", ".join(repr(n) for n in skipped)
    return queue.transition(job.id, "ready", by_a_person(done, text), expect={job.state}, actor=who or actor(),
                            override="release-unchecked" if job.state == "queued" else "release",
                            decision="release", release_mode=mode, skip_objects=skipped)


def _objects_to_skip(queue: Queue, job: JobRecord, names: list[str], config: DaemonConfig | None) -> list[str]:
    """The names of the plate's objects `names` call (as the G-code labels them), checked printable without."""
    if not names:
        return []
    from gatekeeper.errors import GatekeeperError
    from gatekeeper.gcode.objects import find_objects, read_labels
    from gatekeeper.plates import firmware_cancels

    if job.file("gcode") is None:
        raise QueueError(f"job {job.id} has no G-code: --skip-object applies to a plate's G-code")
    labels = read_labels(queue.file_path(job, "gcode"))
    if not labels.labelled:
        raise QueueError(f"job {job.id}'s G-code labels no objects: the plate prints whole or not at all")
    found = find_objects(labels, names)
    if len(found) == len(labels.objects):
        raise QueueError(f"job {job.id}: skipping every object leaves nothing to print")
    profile = _job_profile(job, config)
    if not firmware_cancels(config.objects.firmware_cancels if config is not None else None, profile):
        named = f"profile {profile.name}" if profile is not None else "no printer profile"
        raise GatekeeperError(f"job {job.id}: the firmware does not cancel objects ({named} has no cancel_objects; "
                              "set [objects] firmware_cancels = true if it runs M486): the plate prints whole or not at all")
    return [o.name for o in found]


def _job_profile(job: JobRecord, config: DaemonConfig | None):
    """The printer profile the job was judged with (its resolution names it), else the configured one, or None."""
    from gatekeeper.errors import GatekeeperError
    from gatekeeper.profile import load_profile

    for name in ((job.resolution or {}).get("profile"), config.profile if config is not None else None):
        if name and name != "auto":
            try:
                return load_profile(name)
            except GatekeeperError:
                continue
    return None


def hold_job(queue: Queue, job_id: int, reason: str | None = None, *, who: str | None = None) -> JobRecord:
    job = queue.get(job_id)
    _check(job, HOLDABLE, "hold")
    text = by_a_person("held", reason)
    return queue.transition(job.id, "held", text, expect={job.state},
                            actor=who or actor(), decision="hold", reasons=[text])


def retry_job(queue: Queue, job_id: int, reason: str | None = None, *, settings: JobSettings | None = None,
              who: str | None = None) -> JobRecord:
    """Judge a finished job again from the start (a new analysis), with a person's settings when given.

    `settings` go over the job's earlier ones and are recorded on it and in the transition's
    reason ("retried by a person with --units m: ..."). A profile or rule file that does not
    load is refused here, before the job is queued (GatekeeperError, one line).
    """
    job = queue.get(job_id)
    _check(job, RETRYABLE, "retry")
    text = by_a_person("retried", reason)
    fields = {}
    if settings is not None and settings.flags():
        _check_settings(settings)
        fields["settings"] = settings.over(job.settings)
        text = text.replace("by a person", f"by a person with {settings.flags()}", 1)  # "...with --units m[: why]"
    return queue.transition(job.id, "queued", text,
                            expect={job.state}, actor=who or actor(), decision=None, reasons=[], override=None,
                            last_acked=None, cancel_requested=None, skip_objects=[], **fields)


def _check_settings(settings: JobSettings) -> None:
    """The profile and rule files a retry names must load now, not fail the job later."""
    if settings.profile is not None:
        from gatekeeper.profile import load_profile

        load_profile(settings.profile)
    if settings.rules:
        from gatekeeper.errors import ConfigError
        from gatekeeper.rules import load_rule_set

        missing = [r for r in settings.rules if not Path(r).is_file()]
        if missing:
            raise ConfigError(f"--rules: no such rule file {missing[0]}")
        load_rule_set([Path(r) for r in settings.rules])


def cancel_job(queue: Queue, job_id: int, reason: str | None = None, *, who: str | None = None) -> JobRecord:
    """Cancel a job; one being printed gets a request the daemon's printer thread carries out."""
    job = queue.get(job_id)
    text = by_a_person("cancelled", reason)
    if job.state in CANCEL_LATER:
        queue.update(job.id, cancel_requested=text)  # the printer thread's reason starts "cancelled"
        why = text.partition(": ")[2]  # the person's words, without the prefix
        queue.note(job.id, f"cancel requested: {why}" if why else "cancel requested", actor=who or actor())
        return queue.get(job.id)
    _check(job, CANCEL_NOW | CANCEL_LATER, "cancel")
    return queue.transition(job.id, "cancelled", text, expect={job.state},
                            actor=who or actor(), reasons=[text])


def remove_job(queue: Queue, job_id: int, reason: str | None = None, *, who: str | None = None) -> JobRecord:
    """Delete a finished job's files and reports; the journal keeps its record and history."""
    job = queue.get(job_id)
    _check(job, TERMINAL_STATES - {"removed"}, "remove")
    removed = queue.transition(job.id, "removed", by_a_person("removed", reason), expect={job.state}, actor=who or actor())
    for relative in job.reports.values():  # its reports go too; the journal keeps the verdict
        report = queue.root / relative
        if report.parent == queue.reports_dir and report.is_file():
            report.unlink()
    return removed


def pause_queue(queue: Queue, reason: str | None = None, *, who: str | None = None) -> None:
    queue.set_paused(True, reason=" ".join((reason or "").split()) or "paused by a person", actor=who or actor())


def start_queue(queue: Queue, reason: str | None = None, *, who: str | None = None) -> None:
    queue.set_paused(False, reason=" ".join((reason or "").split()) or "started by a person", actor=who or actor())


def clear_bed(queue: Queue, reason: str | None = None, *, who: str | None = None) -> list[JobRecord]:
    """A person confirms the bed is clear: every awaiting_clear job is done and the printer takes the next."""
    text = " ".join((reason or "").split()) or "a person confirmed the bed is clear"
    return [queue.transition(job.id, "done", text, expect={"awaiting_clear"}, actor=who or actor())
            for job in queue.jobs(["awaiting_clear"])]


def clear_printer(args) -> int:
    """`gatekeeper printer clear`: reads args.config, args.queue (and args.reason when present)."""
    queue, _config = open_queue(getattr(args, "config", None), getattr(args, "queue", None))
    try:
        cleared = clear_bed(queue, getattr(args, "reason", None))
    finally:
        queue.close()
    if not cleared:
        print("no print is awaiting a clear bed")
        return 0
    for job in cleared:
        print(f"job {job.id} {job.name}: done; the printer takes the next job")
    return 0
