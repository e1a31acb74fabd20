"""The host side of a printer's serial port: one owner, acknowledged lines, resends, recovery.

`PrinterLink.open(port)` takes a device path (prefer the stable /dev/serial/by-id/ names;
ttyUSB numbers swap between boots) or any pyserial URL (``sim://NAME`` is the simulated
printer). The port is locked exclusively — pyserial's ``exclusive=True`` on a device plus a
lock file for every port — so two programs never share a printer; a second opener is refused
with a message naming the holder. Opening resets most USB boards (DTR), so the link waits for
the ``start`` banner (or a quiet period) and then sends ``M110 N0``; a long-lived owner (the
daemon) opens once and keeps the link.

Lines are numbered and checksummed, one in flight at a time, resent on request and recovered
after a lost ok: printer/streaming.py says how. The port and its lock are printer/port.py, the
errors printer/link_errors.py.

Every wait has a timeout; a reader thread turns reply lines into protocol.Reply events; the
public methods are serialised by a lock, so several threads may share one link.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable

import serial

from gatekeeper.printer import protocol
from gatekeeper.printer.link_errors import (PrinterDisconnected, PrinterHalted, PrinterLinkError, PrinterNoAnswer,
                                            PrinterPortBusy, PrinterRefused, PrinterReset, PrinterTimeout,
                                            PrinterUnavailable, ResendLoop, Stop, StreamResult)
from gatekeeper.printer.port import PortLock, by_id_hint, open_serial
from gatekeeper.printer.protocol import Action, Error, KlipperError, Ok, Resend, Start
from gatekeeper.printer.streaming import LONG_COMMANDS, StreamEngine
from gatekeeper.port_defaults import BAUD, COMMAND_TIMEOUT_S, CONNECT_TIMEOUT_S, LONG_COMMAND_TIMEOUT_S

__all__ = [
    "PrinterLink",
    "StreamResult",
    "PrinterLinkError",
    "PrinterUnavailable",
    "PrinterPortBusy",
    "PrinterNoAnswer",
    "PrinterReset",
    "PrinterDisconnected",
    "PrinterHalted",
    "PrinterRefused",
    "ResendLoop",
    "PrinterTimeout",
    "LONG_COMMANDS",
]

log = logging.getLogger(__name__)


_CLOSED = object()  # reader -> queue: the port went away


class PrinterLink(StreamEngine):
    """One exclusive connection to one printer. Use `PrinterLink.open`; a context manager."""

    def __init__(self, ser: serial.SerialBase, port: str, lock: PortLock | None, *, timeout_s: float,
                 long_timeout_s: float, max_resends: int, ok_after_resend: bool | None, busy_extend_s: float):
        self.port = port
        self.timeout_s = float(timeout_s)
        self.long_timeout_s = float(long_timeout_s)
        self.busy_extend_s = float(busy_extend_s)
        self.max_resends = int(max_resends)
        self.ok_after_resend = ok_after_resend  # None until learnt at the first resend request
        self.firmware: str = "other"  # "marlin" | "prusa" | "klipper" | "other" (from M115)
        self.firmware_name: str | None = None
        self.resends_total = 0
        self.recoveries_total = 0
        self._ser = ser
        self._lock = lock
        self._op_lock = threading.RLock()
        self._events: queue.Queue = queue.Queue()
        self._pushback: deque = deque()
        self._recent: deque[str] = deque(maxlen=40)  # last reply lines, for error messages
        self.temperature: tuple[float, protocol.Temperature] | None = None  # (unix time, last report), for status
        self._closed = False
        self._disconnect_reason: str | None = None
        self._halted: str | None = None  # the fatal text, until the printer resets
        self._needs_sync = False  # a reset was reported: renumber (M110) before the next line
        self._printer_cancel = False  # //action:cancel arrived: send no new line
        self._printer_paused = False  # //action:pause arrived and no //action:resume yet
        self._next_line = 1
        self._history: dict[int, str] = {}
        self._grace_s = 0.3  # how long a resend request waits for Marlin's following ok while learning
        self._dialect_votes = {True: 0, False: 0}
        self._reader = threading.Thread(target=self._read_loop, name=f"printer-reader {port}", daemon=True)
        self._reader.start()

    # -- opening and closing ----------------------------------------------------------------

    @classmethod
    def open(cls, port: str, *, baud: int = BAUD, timeout_s: float = COMMAND_TIMEOUT_S,
             long_timeout_s: float = LONG_COMMAND_TIMEOUT_S, firmware: str | None = None,
             boot_timeout_s: float = CONNECT_TIMEOUT_S, quiet_s: float = 1.0,
             max_resends: int = 10, ok_after_resend: bool | None = None, busy_extend_s: float = 5.0) -> "PrinterLink":
        """Open, lock and synchronise with a printer.

        Parameters
        ----------
        port : str
            A device path (/dev/serial/by-id/usb-...) or a pyserial URL (sim://NAME?identity=prusa).
        baud : int
            Serial speed (ignored by ptys and most URL handlers).
        timeout_s : float
            How long an ok may take before the link asks the firmware where it is.
        long_timeout_s : float
            The same for LONG_COMMANDS (homing, heating, M400).
        firmware : str or None
            "marlin", "prusa", "klipper" or "other"; None asks M115 (Klipper is sent plain lines).
        boot_timeout_s : float
            How long to wait for the board's ``start`` banner and the first ok.
        quiet_s : float
            Without a banner, a silence this long means the board did not reset.
        max_resends : int
            Resend requests for one line before ResendLoop (OctoPrint's limit is 10).
        ok_after_resend : bool or None
            Whether an ok follows each resend request; None learns it at the first one.

        Raises
        ------
        PrinterUnavailable, PrinterPortBusy, PrinterNoAnswer
            The port cannot be opened, is held by another program, or nothing answers.
        """
        lock = PortLock(port)
        try:
            ser = open_serial(port, baud)
        except BaseException:
            lock.release()
            raise
        link = cls(ser, port, lock, timeout_s=timeout_s, long_timeout_s=long_timeout_s, max_resends=max_resends,
                   ok_after_resend=ok_after_resend, busy_extend_s=busy_extend_s)
        try:
            link._handshake(boot_timeout_s=boot_timeout_s, quiet_s=quiet_s, end_sd_write=firmware != "klipper")
            if firmware is None:
                link._identify()
            else:
                link.firmware = firmware
        except BaseException:
            link.close()
            raise
        return link

    def __enter__(self) -> "PrinterLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop the reader, close the port, release the lock. Sends nothing; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._disconnect_reason = self._disconnect_reason or "the link was closed"
        cancel = getattr(self._ser, "cancel_read", None)
        try:
            if cancel is not None:
                cancel()
        except Exception:  # noqa: BLE001 - a port that is already gone
            pass
        self._reader.join(timeout=2.0)
        try:
            self._ser.close()
        except Exception:  # noqa: BLE001
            pass
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        self._events.put(_CLOSED)

    # -- public operations ------------------------------------------------------------------

    def command(self, cmd: str, timeout_s: float | None = None) -> list[str]:
        """Send one command and return its reply lines up to and including its ``ok`` line.

        The protocol's own traffic (resend requests, busy, wait) is left out; ``echo:``,
        reports and error lines are kept. Klipper answers some commands inside the ok
        (``ok FIRMWARE_NAME:Klipper ...``), which is why the ok line is included.

        Raises
        ------
        PrinterLinkError
            A subclass: reset, disconnect, halted, refused, resend loop or timeout.
        """
        with self._op_lock:
            self._begin()
            replies: list[str] = []
            self._drive(iter([cmd]), collect=replies, timeout_s=timeout_s, total=1, progress=None, cancel=None,
                        verify=False)
            return replies

    def stream(self, lines: Iterable[str], *, total: int | None = None,
               progress: Callable[[int, int | None, int], None] | None = None,
               cancel: threading.Event | None = None) -> StreamResult:
        """Send every command of `lines` (already without comments), each acknowledged before the next.

        Parameters
        ----------
        lines : iterable of str
            Commands, consumed lazily (a generator over a large file is fine).
        total : int or None
            For progress: how many there are.
        progress : callable(acked, total, resends) or None
            Called after each acknowledged line.
        cancel : threading.Event or None
            When set, the stream stops after the line in flight is acknowledged.

        Returns
        -------
        StreamResult
            Only when every line was acknowledged, or the stream was cancelled.

        Raises
        ------
        PrinterLinkError
            A subclass with `.last_acked`; nothing more is sent after it.
        """
        with self._op_lock:
            self._begin()
            return self._drive(iter(lines), collect=None, timeout_s=None, total=total, progress=progress,
                               cancel=cancel, verify=True)

    def resync(self) -> None:
        """Renumber from line 1 (``M110 N0``), forgetting whatever was in flight (after an interrupt)."""
        with self._op_lock:
            if self._closed:
                raise PrinterDisconnected(f"not connected: {self._disconnect_reason}", self.port)
            try:
                self._pushback.clear()
                self._drain(quiet_s=0.05)
            except Stop as stop:
                if stop.kind != "reset":
                    raise self._error(stop, last_acked=0, line_no=None, during="resynchronising") from None
            if self._halted:  # (a start banner seen in the drain has cleared it: the board rebooted)
                raise PrinterHalted(f"the printer halted earlier ({self._halted}); it takes nothing until it is "
                                    "reset; nothing was sent", self.port)
            self._resync()

    # -- the reader -------------------------------------------------------------------------

    def _read_loop(self) -> None:
        buffer = bytearray()
        while not self._closed:
            try:
                waiting = self._ser.in_waiting
                chunk = self._ser.read(waiting if waiting else 1)
            except Exception as exc:  # noqa: BLE001 - SerialException, OSError, a closed handler
                if not self._closed:
                    self._disconnect_reason = f"the port went away: {exc}"
                    self._events.put(_CLOSED)
                return
            if not chunk:
                continue
            buffer += chunk
            while True:
                end = buffer.find(b"\n")
                if end < 0:
                    break
                raw = bytes(buffer[:end]).decode("ascii", "replace").strip("\r ")
                del buffer[: end + 1]
                if not raw:
                    continue
                self._recent.append(raw)
                log.debug("%s < %s", self.port, raw)
                reply = protocol.parse_reply(raw)
                report = reply if isinstance(reply, protocol.Temperature) else getattr(reply, "temperature", None)
                if report is not None:
                    self.temperature = (time.time(), report)
                self._events.put((raw, reply))

    def _next_event(self, deadline: float):
        """The next (text, reply) before `deadline`, or None. Raises on reset, disconnect, fatal."""
        if self._pushback:
            return self._pushback.popleft()
        remaining = deadline - time.monotonic()
        try:
            item = self._events.get(timeout=max(0.0, remaining)) if remaining > 0 else self._events.get_nowait()
        except queue.Empty:
            return None
        if item is _CLOSED:
            self._events.put(_CLOSED)  # every later wait sees it too
            raise Stop("disconnected")
        text, reply = item
        if isinstance(reply, Start):
            self._needs_sync = True
            self._halted = None  # a fresh boot: no longer halted, but everything is forgotten
            raise Stop("reset")
        if isinstance(reply, Error) and reply.fatal:
            self._halted = text
            raise Stop("halted", text)
        if isinstance(reply, KlipperError):
            if reply.fatal:
                self._halted = text
                raise Stop("halted", text)
            raise Stop("refused", text)
        if isinstance(reply, Action):  # host action commands (Marlin HOST_ACTION_COMMANDS, M118 A1)
            name = reply.name.lower()
            if name == "cancel":
                self._printer_cancel = True
            elif name in ("pause", "paused"):
                self._printer_paused = True
            elif name in ("resume", "resumed"):
                self._printer_paused = False
        return item

    # -- the handshake ----------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        if self._closed:
            raise Stop("disconnected")
        try:
            self._ser.write(data)
        except Exception as exc:  # noqa: BLE001
            self._disconnect_reason = f"writing failed: {exc}"
            raise Stop("disconnected") from None
        log.debug("%s > %s", self.port, data.decode("ascii", "replace").rstrip())

    def _handshake(self, *, boot_timeout_s: float, quiet_s: float, end_sd_write: bool = True) -> None:
        """Wait for the reset banner or a quiet period, end an SD write left open, then M110 N0 until an ok.

        A board that does not reset on open (native USB, Klipper) is as the last host left it:
        after a host died inside an upload (M28 ... M29) Marlin still writes every line it
        receives into the file — M110, M115, make-safe commands — and answers only ok. So
        before M110 a plain ``M105`` asks whether it is saving (`_end_sd_write`), and a plain
        ``M29`` closes the file if so. (Outside saving mode Marlin's M29 would only answer ok
        and Klipper's ``// Unknown command:"M29"``, but the probe keeps even that off a
        board that is not saving.)
        """
        start = time.monotonic()
        deadline = start + boot_timeout_s
        saw_start = False
        heard = False
        try:
            while time.monotonic() < deadline:
                quiet = 0.25 if saw_start else quiet_s  # banner lines come together once it has booted
                try:
                    item = self._next_event(min(deadline, time.monotonic() + quiet))
                except Stop as stop:
                    if stop.kind != "reset":
                        raise
                    saw_start = heard = True
                    continue
                if item is None:
                    break
                heard = True
            self._pushback.clear()
            if end_sd_write:
                heard = self._end_sd_write() or heard
            deadline = time.monotonic() + boot_timeout_s  # the M110 exchange gets its own budget
            while time.monotonic() < deadline:
                self._write(protocol.line_reset(0))
                answer_by = min(deadline, time.monotonic() + 1.5)  # a booted board answers M110 at once
                while True:
                    try:
                        item = self._next_event(answer_by)
                    except Stop as stop:
                        if stop.kind != "reset":
                            raise
                        saw_start = True  # it rebooted under us: start over
                        break
                    if item is None:
                        break
                    heard = True
                    if isinstance(item[1], Ok):
                        self._next_line = 1
                        self._history.clear()
                        self._needs_sync = False
                        self._drain(quiet_s=0.05)
                        return
        except Stop as stop:
            raise self._error(stop, last_acked=0, line_no=None, during="the handshake") from None
        last_heard = "".join(c if " " <= c <= "~" else "?" for c in (self._recent[-1] if self._recent else ""))[:40]
        what = f"answered ({last_heard!r}...), but never with ok" if heard and last_heard else (
            "answered, but never with ok" if heard else "nothing answered")
        raise PrinterNoAnswer(f"{what} to M110 within {boot_timeout_s:g} s (wrong baud rate? not a printer? "
                              f"{'a plain device path: ' + by_id_hint() if '://' not in self.port else ''})".rstrip(),
                              self.port)

    def _end_sd_write(self) -> bool:
        """Find out whether an SD write was left open, and close it with a plain M29. True if heard.

        A plain (unnumbered) ``M105`` goes first: outside saving mode every firmware runs it
        and answers ok; while saving, Marlin and Prusa refuse any unnumbered line but M29
        ("No Checksum with line number", then ``Resend:``). Only that refusal sends ``M29``:
        it closes the file ("Done saving file.", ok). No answer at all (a bootloader swallowed
        the bytes) is no failure: the M110 exchange that follows retries until the board answers.
        """
        heard = False
        saving = False
        try:
            self._write(b"\n")  # ends a half line the dead host left in the firmware's buffer
            self._drain(quiet_s=0.05)  # that half line's error and resend request, if any
            self._write(b"M105\n")
            answer_by = time.monotonic() + 1.5
            while True:
                item = self._next_event(answer_by)
                if item is None:
                    break
                heard = True
                reply = item[1]
                if isinstance(reply, Resend) or (isinstance(reply, Error) and reply.kind in ("checksum", "line_number")):
                    saving = True  # only saving mode asks a number of a plain M105
                    break
                if isinstance(reply, Ok):
                    break
            if saving:
                self._drain(quiet_s=0.1)  # the rest of the refusal (Marlin 2's ok after a resend request)
                self._write(b"M29\n")
                answer_by = time.monotonic() + 1.5
                closed = False
                while True:
                    item = self._next_event(answer_by)
                    if item is None:
                        break
                    closed = closed or "done saving" in item[0].lower()
                    if closed and isinstance(item[1], Ok):
                        break
                log.warning("%s: the printer was still writing an SD file (a host died mid-upload); M29 %s. "
                            "The half-written file is not an analysed job.", self.port,
                            "closed it" if closed else "got no 'Done saving file.'")
        except Stop as stop:
            if stop.kind != "reset":
                raise
            heard = True  # it rebooted meanwhile: a fresh board is not saving
        self._pushback.clear()
        return heard

    def _identify(self) -> None:
        from gatekeeper.printer.query import firmware_family, parse_m115

        lines = self.command("M115")
        name = parse_m115(lines).get("FIRMWARE_NAME")
        self.firmware_name = name
        self.firmware = firmware_family(name)

    def _drain(self, quiet_s: float = 0.0) -> None:
        """Drop replies that arrived while idle (auto-reports, late oks); raise on reset/close/halt."""
        deadline = time.monotonic() + quiet_s
        while True:
            item = self._next_event(deadline)
            if item is None:
                return

    def _begin(self) -> None:
        """Before an operation: refuse after a close or halt, report an idle reset once, resynchronise."""
        if self._closed:
            raise PrinterDisconnected(f"not connected: {self._disconnect_reason}; nothing was sent", self.port)
        was_halted = self._halted
        self._pushback.clear()
        while True:
            try:
                self._drain()  # a start banner here clears a halt (the board rebooted) and is reported once
                break
            except Stop as stop:
                if stop.kind == "halted" and was_halted:
                    continue  # more of the same kill() messages: already reported
                raise self._error(stop, last_acked=0, line_no=None, during="idle") from None
        if self._halted:
            raise PrinterHalted(f"the printer halted earlier ({self._halted}); it needs a reset before it takes "
                                "anything; nothing was sent", self.port)
        if self._needs_sync:
            self._resync()

    def _resync(self) -> None:
        try:
            for _attempt in range(3):
                self._write(protocol.line_reset(0))
                deadline = time.monotonic() + 1.5
                item = None
                while True:
                    item = self._next_event(deadline)
                    if item is None or isinstance(item[1], Ok):
                        break
                if item is not None:
                    break
            else:
                raise PrinterNoAnswer("no ok to M110 N0 (three tries) while resynchronising line numbers", self.port)
        except Stop as stop:
            raise self._error(stop, last_acked=0, line_no=None, during="resynchronising") from None
        self._next_line = 1
        self._history.clear()
        self._needs_sync = False
