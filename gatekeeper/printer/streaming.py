"""How a PrinterLink streams: numbered, checksummed lines with resends (Marlin, Prusa), plain lines (Klipper).

`StreamEngine` is the part of PrinterLink (printer/link.py, which mixes it in) that drives one
operation, a single command or a whole stream, over the link's reader events.

Lines are numbered and checksummed (protocol.frame) and one is in flight at a time. The rules
that keep every line executed exactly once, in order:

- ``Resend: n`` replays line n from the history. On Marlin 2.x an ``ok`` follows every resend
  request and belongs to the error, not to a line; other firmwares send none. The link learns
  which from the first resend requests (an ``ok`` that arrives before the replayed line is
  written belongs to the error; two agreeing observations decide) and from then swallows
  exactly the one ``ok`` after each resend request, or none. With ADVANCED_OK the ``ok N<line>``
  says it outright. More than `max_resends` requests for one line end in ResendLoop.
- A lost ``ok`` (nothing within the timeout; ``busy:`` extends it) is recovered by asking the
  firmware which line it expects: a probe ``N0 M105`` carries a number that can never be the
  next one, so the firmware rejects it unexecuted and answers ``Resend: <last executed + 1>``.
  If that is the line after the one in flight, it was executed; otherwise it is replayed. A
  line is never renumbered, so the firmware's own line check refuses any duplicate.
- Every stream ends by the same probe: the firmware itself confirms the last line number.
- Klipper ignores line numbers and checksums and never asks for a resend: on Klipper lines are
  sent plain, nothing is ever resent, and a missing ``ok`` ends in PrinterTimeout.
- A fatal error, a ``start`` banner mid-stream (the board reset and forgot everything) or a
  disconnect stops at once with an error naming the last acknowledged line; nothing more is
  sent, and a halted printer gets nothing until it has reset.
- The printer's host action commands are obeyed between lines: ``//action:cancel`` (its LCD's
  cancel) ends the stream after the acknowledged line, ``//action:pause`` holds the next line
  until ``//action:resume``.
- Whatever stops an operation early, the next one renumbers first (``M110 N0``): the stopped
  one may have numbered a line it never sent, or one the firmware refuses for ever.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

from gatekeeper.gcode.words import read_word
from gatekeeper.printer import protocol
from gatekeeper.printer.link_errors import (PrinterDisconnected, PrinterHalted, PrinterLinkError, PrinterRefused,
                                            PrinterReset, PrinterTimeout, ResendLoop, Stop, StreamResult)
from gatekeeper.printer.protocol import Busy, Error, Ok, Resend

__all__ = ["StreamEngine", "NumberedState", "LONG_COMMANDS"]

log = logging.getLogger("gatekeeper.printer.link")  # the link's own log, as before the split

# Commands that may take minutes before their ok (homing, probing, heating, waiting for moves
# or a person). On numbered lines the answer to a recovery probe sent during them may take
# that long; on Klipper (no probes) their ok may.
LONG_COMMANDS = frozenset({"G28", "G29", "G30", "G33", "G34", "G4", "G76", "M0", "M1", "M109", "M190", "M191",
                           "M303", "M400", "M600", "M226", "M48", "G35"})
_PROBE_COMMAND = "M105"  # harmless should a corrupted probe ever be executed
_PROBE_LINE = 0  # never "last line + 1" after M110 N0, so always rejected, never executed
_HISTORY = 1024  # lines kept for replay; Marlin only ever asks for the last few


class StreamEngine:
    """The streaming methods of PrinterLink; they use its reader (`_next_event`), `_write` and state."""

    def _timeout_for(self, command: str, override: float | None) -> float:
        if override is not None:
            return float(override)
        word = read_word(command)
        return self.long_timeout_s if word is not None and word.code in LONG_COMMANDS else self.timeout_s

    def _drive(self, commands: Iterator[str], *, collect: list[str] | None, timeout_s: float | None,
               total: int | None, progress, cancel: threading.Event | None, verify: bool) -> StreamResult:
        if self.firmware == "klipper":
            return self._drive_plain(commands, collect=collect, timeout_s=timeout_s, total=total, progress=progress,
                                     cancel=cancel)
        state = NumberedState(first=self._next_line)
        started = time.monotonic()
        self._printer_cancel = self._printer_paused = False
        try:
            self._numbered_loop(state, commands, collect, timeout_s, total, progress, cancel, verify)
        # Whatever stops it, the firmware and the history may no longer agree on the next line
        # (one numbered but never sent, one refused for ever): the next operation renumbers
        # first (M110 N0), so make-safe lines never inherit a broken framing.
        except protocol.FramingError as exc:
            self._needs_sync = True
            raise PrinterLinkError(f"{exc.problem}; stopped after line {state.acked_count} was acknowledged",
                                   self.port, last_acked=state.acked_count, line_no=state.acked_no) from None
        except Stop as stop:
            self._needs_sync = True
            raise self._error(stop, last_acked=state.acked_count, line_no=state.acked_no, total=total,
                              command=self._history.get(state.inflight) if state.inflight else None) from None
        except BaseException:  # KeyboardInterrupt, a progress callback's error: a line may be in flight
            self._needs_sync = True
            raise
        return StreamResult(lines_acked=state.acked_count, resends=state.resends, recoveries=state.recoveries,
                            total=total, cancelled=state.cancelled, seconds=time.monotonic() - started,
                            last_line_no=state.acked_no if state.acked_count else None,
                            cancelled_by=state.cancelled_by)

    def _hold_new_line(self, cancel: threading.Event | None) -> bool:
        """Before a new line: True to stop (host or printer cancel); waits out a printer's pause.

        A pause (``//action:pause``: filament runout handled by the host, a button) holds the
        next line until ``//action:resume`` or a cancel, at most `long_timeout_s`.
        """
        deadline = time.monotonic() + self.long_timeout_s
        while True:
            if self._printer_cancel or (cancel is not None and cancel.is_set()):
                return True
            if not self._printer_paused:
                return False
            if time.monotonic() >= deadline:
                raise Stop("timeout", f"paused by the printer (//action:pause) and not resumed within "
                                       f"{self.long_timeout_s:g} s")
            item = self._next_event(min(deadline, time.monotonic() + 0.2))  # Action events update the flags
            if item is not None:
                log.info("%s (paused): %s", self.port, item[0])

    def _numbered_loop(self, st: "NumberedState", commands: Iterator[str], collect, timeout_s, total, progress,
                       cancel, verify) -> None:
        exhausted = False
        while True:
            if st.inflight is None:
                line_no = st.acked_no + 1
                if line_no >= self._next_line:  # a new line
                    command = None if exhausted else next(commands, None)
                    if command is None:
                        exhausted = True
                        if not verify or st.acked_no < st.first:
                            return
                        confirmed = self._probe(st, timeout_s=self.timeout_s, purpose="confirm")
                        if confirmed - 1 >= st.acked_no:
                            return
                        self._settle(st, confirmed, progress, total)  # the firmware is behind: replay
                        continue
                    if self._hold_new_line(cancel):
                        st.cancelled = True
                        st.cancelled_by = "printer" if self._printer_cancel else "host"
                        return
                    command = command.strip()
                    self._history[line_no] = command
                    self._history.pop(line_no - _HISTORY, None)
                    self._next_line = line_no + 1
                elif line_no in self._history:  # a replay: the firmware asked for it, or never got it
                    st.resends += 1
                    self.resends_total += 1
                else:
                    raise Stop("protocol", f"line {line_no} is needed again but no longer in the history")
                frame = protocol.frame(line_no, self._history[line_no])
                self._write(frame)
                st.inflight = line_no
                st.sent_max = max(st.sent_max, line_no)
                st.sends[line_no] = st.sends.get(line_no, 0) + 1
                # Even a long command is probed after the normal timeout: the probe waits in the
                # firmware's buffer and is answered when the command is done, so a lost ok after
                # G28 costs seconds, not the long timeout. Only the probe's wait is long.
                st.deadline = time.monotonic() + (self.timeout_s if timeout_s is None else float(timeout_s))
            item = self._next_event(st.deadline)
            if item is None:
                # No ok in time: ask the firmware which line it expects; that settles it either way.
                st.recoveries += 1
                self.recoveries_total += 1
                expected = self._probe(st, timeout_s=self._timeout_for(self._history[st.inflight], timeout_s),
                                       purpose="recover")
                self._settle(st, expected, progress, total)
                continue
            text, reply = item
            if isinstance(reply, Ok):
                if reply.line_no is not None and st.inflight is not None and reply.line_no < st.inflight:
                    st.swallow = False  # ADVANCED_OK names the last line taken: this ok is an error's
                    continue
                if st.swallow and not (reply.line_no is not None and reply.line_no == st.inflight):
                    st.swallow = False
                    continue
                st.swallow = False
                if collect is not None:
                    collect.append(text)
                self._acked_through(st, st.inflight, progress, total)
                continue
            if isinstance(reply, Resend):
                kind = st.last_error
                st.last_error = None
                self._count_request(st, reply.line_no)
                self._after_resend_request(st)
                if kind == "line_number" and reply.line_no == st.inflight and st.sends.get(reply.line_no) == 1:
                    # A fresh line rejected for its number: a stale answer to an earlier duplicate
                    # (its own ok follows) or a corrupted number. Wait for the ok; the timeout's
                    # probe settles the second case without a blind replay.
                    continue
                self._settle(st, reply.line_no, progress, total)
                continue
            if isinstance(reply, Busy):
                st.deadline = max(st.deadline, time.monotonic() + self.busy_extend_s)
                continue
            if isinstance(reply, Error):
                if reply.kind in ("checksum", "line_number"):
                    st.last_error = reply.kind
                    continue
                log.info("%s: %s", self.port, text)
            if collect is not None and not isinstance(reply, protocol.Wait):
                collect.append(text)

    def _count_request(self, st: "NumberedState", line_no: int) -> None:
        count = st.requests.get(line_no, 0) + 1
        st.requests[line_no] = count
        if count > self.max_resends:
            raise Stop("resend_loop", f"line {line_no} requested {count} times")

    def _after_resend_request(self, st: "NumberedState") -> None:
        """Marlin 2.x follows a resend request with an ok of its own: swallow it, or learn there is none.

        While unknown, each request waits up to `_grace_s` for that ok (consuming it when it
        comes); two agreeing observations decide, so one dropped ok cannot mislead the link.
        """
        if self.ok_after_resend is None:
            deadline = time.monotonic() + self._grace_s
            held = []
            seen = False
            while True:
                item = self._next_event(deadline)
                if item is None:
                    break
                if isinstance(item[1], Ok):
                    seen = True
                    break
                held.append(item)
                if isinstance(item[1], (Resend, Error)):
                    break
            self._pushback.extend(held)
            self._dialect_votes[seen] += 1
            if self._dialect_votes[seen] >= 2:
                self.ok_after_resend = seen
                log.info("%s: an ok %s each resend request", self.port, "follows" if seen else "does not follow")
            return
        if self.ok_after_resend:
            st.swallow = True

    def _settle(self, st: "NumberedState", expected: int, progress, total) -> None:
        """The firmware expects line `expected` next: everything before it was executed."""
        lowest = min(self._history) if self._history else st.first
        if expected > st.sent_max + 1 or expected < lowest:
            raise Stop("protocol", f"the printer asked for line {expected}, outside the lines sent "
                                    f"({lowest}..{st.sent_max})")
        if st.inflight is not None and expected - 1 >= st.inflight:
            self._acked_through(st, expected - 1, progress, total)
        else:  # not executed (or, after a misread ok, not even the lines before): replay from it
            st.acked_no = expected - 1
            st.inflight = None

    def _acked_through(self, st: "NumberedState", line_no: int | None, progress, total) -> None:
        if line_no is None:
            return
        st.acked_no = max(line_no, st.first - 1)
        st.inflight = None
        st.requests.pop(line_no, None)
        if st.acked_count > st.reported:
            st.reported = st.acked_count
            if progress is not None:
                progress(st.acked_count, total, st.resends)

    def _probe(self, st: "NumberedState", *, timeout_s: float, purpose: str) -> int:
        """Send ``N0 M105`` (always rejected unexecuted) and return the line the firmware expects.

        An ok that arrives first is the late ok of the line in flight; a checksum resend
        request for the line in flight is that line's own rejection — both are noted and the
        wait goes on for the probe's answer, so no second copy of a line is ever outstanding.
        Up to three probes, each waiting `timeout_s` (extended by ``busy:``).
        """
        self._write(protocol.frame(_PROBE_LINE, _PROBE_COMMAND))
        deadline = time.monotonic() + max(timeout_s, 0.05)
        attempts = 1
        last_error = None
        while True:
            item = self._next_event(deadline)
            if item is None:
                if attempts >= 3:
                    raise Stop("timeout", f"no ok and no answer to {attempts} probes "
                                           f"({purpose}, {timeout_s:g} s each)")
                attempts += 1
                self._write(protocol.frame(_PROBE_LINE, _PROBE_COMMAND))
                deadline = time.monotonic() + max(timeout_s, 0.05)
                continue
            text, reply = item
            if isinstance(reply, Ok):
                if reply.line_no is not None and st.inflight is not None:
                    if reply.line_no >= st.inflight:  # ADVANCED_OK: the line in flight was taken
                        st.swallow = False
                        self._acked_through(st, st.inflight, None, None)
                    continue
                if st.swallow:
                    st.swallow = False
                elif st.inflight is not None:
                    self._acked_through(st, st.inflight, None, None)
                continue
            if isinstance(reply, Error) and reply.kind in ("checksum", "line_number"):
                last_error = reply.kind
                continue
            if isinstance(reply, Busy):
                deadline = max(deadline, time.monotonic() + self.busy_extend_s)
                continue
            if isinstance(reply, Resend):
                kind, last_error = last_error, None
                self._count_request(st, reply.line_no)
                self._after_resend_request(st)
                if kind == "checksum" and st.inflight == reply.line_no:
                    continue  # the line in flight's own rejection; the probe's answer follows
                return reply.line_no

    def _drive_plain(self, commands: Iterator[str], *, collect, timeout_s, total, progress, cancel) -> StreamResult:
        """Klipper: plain lines, one ok each; nothing is ever resent."""
        acked = 0
        started = time.monotonic()
        current = None
        self._printer_cancel = self._printer_paused = False
        try:
            for command in commands:
                if self._hold_new_line(cancel):
                    return StreamResult(acked, 0, 0, total, cancelled=True, seconds=time.monotonic() - started,
                                        cancelled_by="printer" if self._printer_cancel else "host")
                current = command.strip()
                if "\n" in current or not current or not current.isascii():
                    raise PrinterLinkError(f"command {acked + 1} is empty, not ASCII or holds a newline: "
                                           f"{current[:40]!r}; stopped after line {acked} was acknowledged",
                                           self.port, last_acked=acked)
                self._write(current.encode("ascii") + b"\n")
                deadline = time.monotonic() + self._timeout_for(current, timeout_s)
                while True:
                    item = self._next_event(deadline)
                    if item is None:
                        raise Stop("timeout", f"no ok within {self._timeout_for(current, timeout_s):g} s "
                                               "(Klipper never asks for a resend, so nothing is resent)")
                    text, reply = item
                    if isinstance(reply, Ok):
                        if collect is not None:
                            collect.append(text)
                        break
                    if isinstance(reply, Busy):
                        deadline = max(deadline, time.monotonic() + self.busy_extend_s)
                    elif collect is not None and not isinstance(reply, (protocol.Wait, Resend)):
                        collect.append(text)
                acked += 1
                if progress is not None:
                    progress(acked, total, 0)
        except Stop as stop:
            raise self._error(stop, last_acked=acked, line_no=None, total=total, command=current) from None
        return StreamResult(acked, 0, 0, total, seconds=time.monotonic() - started)

    # -- errors -----------------------------------------------------------------------------

    def _error(self, stop: "Stop", *, last_acked: int, line_no: int | None, total: int | None = None,
               command: str | None = None, during: str | None = None) -> PrinterLinkError:
        of = f" of {total}" if total else ""
        where = (f"during {during}" if during else
                 f"after line {last_acked}{of} was acknowledged" if last_acked else "before any line was acknowledged")
        tail = "; nothing more was sent"
        if stop.kind == "reset":
            return PrinterReset(f"the printer reset (start banner) {where}; it has forgotten its state{tail}",
                                self.port, last_acked=last_acked, line_no=line_no)
        if stop.kind == "disconnected":
            return PrinterDisconnected(f"disconnected {where} ({self._disconnect_reason or 'the port went away'})"
                                       f"{tail}", self.port, last_acked=last_acked, line_no=line_no)
        if stop.kind == "halted":
            return PrinterHalted(f"the printer halted {where}: {stop.detail}{tail}", self.port,
                                 last_acked=last_acked, line_no=line_no)
        if stop.kind == "refused":
            return PrinterRefused(f"the printer refused {command!r} {where}: {stop.detail}{tail}", self.port,
                                  last_acked=last_acked, line_no=line_no)
        if stop.kind == "resend_loop":
            return ResendLoop(f"resend loop {where}: {stop.detail} (limit {self.max_resends}; a noisy cable or a "
                              f"wrong baud rate?){tail}", self.port, last_acked=last_acked, line_no=line_no)
        if stop.kind == "timeout":
            return PrinterTimeout(f"timed out {where}: {stop.detail}{tail}", self.port, last_acked=last_acked,
                                  line_no=line_no)
        return PrinterLinkError(f"protocol error {where}: {stop.detail}{tail}", self.port, last_acked=last_acked,
                                line_no=line_no)


@dataclass
class NumberedState:
    """The engine's state for one operation over numbered lines."""

    first: int
    acked_no: int = -1
    inflight: int | None = None
    sent_max: int = 0
    deadline: float = 0.0
    swallow: bool = False
    last_error: str | None = None
    resends: int = 0
    recoveries: int = 0
    reported: int = 0
    cancelled: bool = False
    cancelled_by: str | None = None

    def __post_init__(self) -> None:
        self.acked_no = self.first - 1
        self.sent_max = self.first - 1
        self.requests: dict[int, int] = {}  # resend requests per line number
        self.sends: dict[int, int] = {}  # copies written per line number

    @property
    def acked_count(self) -> int:
        return max(0, self.acked_no - self.first + 1)
