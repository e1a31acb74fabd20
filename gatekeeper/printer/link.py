"""The host side of a printer's serial port: one owner, acknowledged lines, resends, recovery.

`PrinterLink.open(port)` takes a device path (prefer the stable /dev/serial/by-id/ names;
ttyUSB numbers swap between boots) or any pyserial URL (``sim://NAME`` is the simulated
printer). The port is locked exclusively — pyserial's ``exclusive=True`` on a device plus a
lock file for every port — so two programs never share a printer; a second opener is refused
with a message naming the holder. Opening resets most USB boards (DTR), so the link waits for
the ``start`` banner (or a quiet period) and then sends ``M110 N0``; a long-lived owner (the
daemon) opens once and keeps the link.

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

Every wait has a timeout; a reader thread turns reply lines into protocol.Reply events; the
public methods are serialised by a lock, so several threads may share one link.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import queue
import re
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import serial

from gatekeeper.errors import PrinterError
from gatekeeper.gcode.words import read_word
from gatekeeper.printer import protocol
from gatekeeper.printer.protocol import (
    Action,
    Busy,
    Error,
    KlipperError,
    Ok,
    Resend,
    Start,
)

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

# Commands that may take minutes before their ok (homing, probing, heating, waiting for moves
# or a person). On numbered lines the answer to a recovery probe sent during them may take
# that long; on Klipper (no probes) their ok may.
LONG_COMMANDS = frozenset({"G28", "G29", "G30", "G33", "G34", "G4", "G76", "M0", "M1", "M109", "M190", "M191",
                           "M303", "M400", "M600", "M226", "M48", "G35"})
_PROBE_COMMAND = "M105"  # harmless should a corrupted probe ever be executed
_PROBE_LINE = 0  # never "last line + 1" after M110 N0, so always rejected, never executed
_HISTORY = 1024  # lines kept for replay; Marlin only ever asks for the last few


# --- errors ----------------------------------------------------------------------------------

class PrinterLinkError(PrinterError):
    """A link failure. `last_acked` counts the lines of the current stream the printer
    acknowledged (0 when none, or outside a stream); `line_no` is the wire line number."""

    def __init__(self, problem: str, port: str | None = None, *, last_acked: int = 0, line_no: int | None = None):
        super().__init__(problem, port)
        self.last_acked = int(last_acked)
        self.line_no = line_no


class PrinterUnavailable(PrinterLinkError):
    """The port cannot be opened (no such device, no permission, a bad URL)."""


class PrinterPortBusy(PrinterUnavailable):
    """Another program (or another link in this process) holds the printer."""


class PrinterNoAnswer(PrinterUnavailable):
    """The port opened, but nothing answered the handshake (wrong baud rate, not a printer)."""


class PrinterReset(PrinterLinkError):
    """The printer reset (``start`` banner): it has forgotten line numbers, positions, heaters."""


class PrinterDisconnected(PrinterLinkError):
    """The port went away (cable, power, the link was closed)."""


class PrinterHalted(PrinterLinkError):
    """The firmware stopped (kill(), thermal protection, Klipper shutdown) and needs a reset."""


class PrinterRefused(PrinterLinkError):
    """The firmware refused a command (Klipper ``!!``): the stream stops there."""


class ResendLoop(PrinterLinkError):
    """The printer asked for the same line more than `max_resends` times (a noisy cable, wrong baud)."""


class PrinterTimeout(PrinterLinkError):
    """No ok and no answer to the recovery probe within the timeout."""


@dataclass
class StreamResult:
    """What a stream achieved: lines acknowledged (of `total`), replays and lost-ok recoveries."""

    lines_acked: int
    resends: int
    recoveries: int
    total: int | None = None
    cancelled: bool = False
    seconds: float = 0.0
    last_line_no: int | None = None  # wire number of the last acknowledged line
    cancelled_by: str | None = None  # "host" (the cancel event) or "printer" (//action:cancel)


# --- locking ---------------------------------------------------------------------------------

def _lock_dir() -> Path:
    configured = os.environ.get("GATEKEEPER_LOCK_DIR")
    if configured:
        return Path(configured)
    return Path(tempfile.gettempdir()) / "gatekeeper-locks"


# URL schemes whose "device" lives inside this process: the same name in another process is
# another printer, so their lock is per process.
_IN_PROCESS_SCHEMES = ("sim", "loop", "spy")


def _lock_key(port: str) -> str:
    """One key per printer: a device's real path, a URL without its ?options (+ the pid for sim://)."""
    if "://" in port:
        key = port.split("?", 1)[0].rstrip("/")
        if key.split("://", 1)[0].lower() in _IN_PROCESS_SCHEMES:
            key += f"@pid{os.getpid()}"
        return key
    return os.path.realpath(port)


class _PortLock:
    """An exclusive, non-blocking flock on a per-port file, held for the link's whole life.

    The file is removed on release. That is safe because a locker checks, after taking the
    flock, that the path still names the inode it locked (else it locked a removed file and
    tries again), so two holders can never each hold "the" lock.
    """

    def __init__(self, port: str):
        key = _lock_key(port)
        directory = _lock_dir()
        directory.mkdir(parents=True, exist_ok=True)
        safe = re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_")[-40:]
        self.path = directory / f"{safe}-{hashlib.sha1(key.encode()).hexdigest()[:10]}.lock"
        for _attempt in range(5):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o664)
            try:
                # flock conflicts between open file descriptions, even within one process.
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = ""
                try:
                    holder = os.pread(fd, 200, 0).decode("ascii", "replace").strip()
                except OSError:
                    pass
                os.close(fd)
                raise PrinterPortBusy(
                    f"already in use ({holder or 'by another program'}; lock {self.path}); two programs must never "
                    "share a printer: stop the other one (is the gatekeeper daemon running?) and retry", port) from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the holder released and removed it meanwhile: lock the new file
        else:
            raise PrinterPortBusy(f"the lock file {self.path} keeps changing; another program is opening it", port)
        self._fd = fd
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} holds {key}\n".encode(), 0)

    def release(self) -> None:
        if self._fd >= 0:
            try:
                try:
                    os.unlink(self.path)  # still locked: nobody can have taken this inode meanwhile
                except OSError:
                    pass
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = -1


def _by_id_hint() -> str:
    by_id = Path("/dev/serial/by-id")
    names = sorted(str(p) for p in by_id.glob("*")) if by_id.is_dir() else []
    if names:
        return "stable names in /dev/serial/by-id/: " + ", ".join(names[:6])
    return "no /dev/serial/by-id/ names exist (is the printer plugged in and powered?)"


def _open_serial(port: str, baud: int) -> serial.SerialBase:
    is_url = "://" in port
    try:
        if is_url:  # exclusive where the handler supports it (sim:// does); the lock file covers the rest
            return serial.serial_for_url(port, baudrate=baud, timeout=0.05, write_timeout=5.0, exclusive=True)
        return serial.Serial(port, baudrate=baud, timeout=0.05, write_timeout=5.0, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        text = str(exc)
        lowered = text.lower()
        if "exclusively lock" in lowered or "resource temporarily unavailable" in lowered:
            raise PrinterPortBusy("already in use by another program (the device is locked); two programs must "
                                  "never share a printer", port) from None
        if not is_url and ("no such file" in lowered or "errno 2" in lowered):
            raise PrinterUnavailable(f"no such serial device; prefer a /dev/serial/by-id/ name, ttyUSB numbers "
                                     f"change between boots; {_by_id_hint()}", port) from None
        if "permission denied" in lowered or "errno 13" in lowered:
            raise PrinterUnavailable("permission denied: add the user to the dialout group", port) from None
        raise PrinterUnavailable(f"cannot open the port: {text}", port) from None


# --- the link --------------------------------------------------------------------------------

_CLOSED = object()  # reader -> queue: the port went away


class PrinterLink:
    """One exclusive connection to one printer. Use `PrinterLink.open`; a context manager."""

    def __init__(self, ser: serial.SerialBase, port: str, lock: _PortLock | None, *, timeout_s: float,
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
    def open(cls, port: str, *, baud: int = 115200, timeout_s: float = 10.0, long_timeout_s: float = 1800.0,
             firmware: str | None = None, boot_timeout_s: float = 10.0, quiet_s: float = 1.0,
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
        lock = _PortLock(port)
        try:
            ser = _open_serial(port, baud)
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
            except _Stop as stop:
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
            raise _Stop("disconnected")
        text, reply = item
        if isinstance(reply, Start):
            self._needs_sync = True
            self._halted = None  # a fresh boot: no longer halted, but everything is forgotten
            raise _Stop("reset")
        if isinstance(reply, Error) and reply.fatal:
            self._halted = text
            raise _Stop("halted", text)
        if isinstance(reply, KlipperError):
            if reply.fatal:
                self._halted = text
                raise _Stop("halted", text)
            raise _Stop("refused", text)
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
            raise _Stop("disconnected")
        try:
            self._ser.write(data)
        except Exception as exc:  # noqa: BLE001
            self._disconnect_reason = f"writing failed: {exc}"
            raise _Stop("disconnected") from None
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
                except _Stop as stop:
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
                    except _Stop as stop:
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
        except _Stop as stop:
            raise self._error(stop, last_acked=0, line_no=None, during="the handshake") from None
        last_heard = "".join(c if " " <= c <= "~" else "?" for c in (self._recent[-1] if self._recent else ""))[:40]
        what = f"answered ({last_heard!r}...), but never with ok" if heard and last_heard else (
            "answered, but never with ok" if heard else "nothing answered")
        raise PrinterNoAnswer(f"{what} to M110 within {boot_timeout_s:g} s (wrong baud rate? not a printer? "
                              f"{'a plain device path: ' + _by_id_hint() if '://' not in self.port else ''})".rstrip(),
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
        except _Stop as stop:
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
            except _Stop as stop:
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
        except _Stop as stop:
            raise self._error(stop, last_acked=0, line_no=None, during="resynchronising") from None
        self._next_line = 1
        self._history.clear()
        self._needs_sync = False

    # -- the engine -------------------------------------------------------------------------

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
        state = _Numbered(first=self._next_line)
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
        except _Stop as stop:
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
                raise _Stop("timeout", f"paused by the printer (//action:pause) and not resumed within "
                                       f"{self.long_timeout_s:g} s")
            item = self._next_event(min(deadline, time.monotonic() + 0.2))  # Action events update the flags
            if item is not None:
                log.info("%s (paused): %s", self.port, item[0])

    def _numbered_loop(self, st: "_Numbered", commands: Iterator[str], collect, timeout_s, total, progress,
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
                    raise _Stop("protocol", f"line {line_no} is needed again but no longer in the history")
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

    def _count_request(self, st: "_Numbered", line_no: int) -> None:
        count = st.requests.get(line_no, 0) + 1
        st.requests[line_no] = count
        if count > self.max_resends:
            raise _Stop("resend_loop", f"line {line_no} requested {count} times")

    def _after_resend_request(self, st: "_Numbered") -> None:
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

    def _settle(self, st: "_Numbered", expected: int, progress, total) -> None:
        """The firmware expects line `expected` next: everything before it was executed."""
        lowest = min(self._history) if self._history else st.first
        if expected > st.sent_max + 1 or expected < lowest:
            raise _Stop("protocol", f"the printer asked for line {expected}, outside the lines sent "
                                    f"({lowest}..{st.sent_max})")
        if st.inflight is not None and expected - 1 >= st.inflight:
            self._acked_through(st, expected - 1, progress, total)
        else:  # not executed (or, after a misread ok, not even the lines before): replay from it
            st.acked_no = expected - 1
            st.inflight = None

    def _acked_through(self, st: "_Numbered", line_no: int | None, progress, total) -> None:
        if line_no is None:
            return
        st.acked_no = max(line_no, st.first - 1)
        st.inflight = None
        st.requests.pop(line_no, None)
        if st.acked_count > st.reported:
            st.reported = st.acked_count
            if progress is not None:
                progress(st.acked_count, total, st.resends)

    def _probe(self, st: "_Numbered", *, timeout_s: float, purpose: str) -> int:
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
                    raise _Stop("timeout", f"no ok and no answer to {attempts} probes "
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
                        raise _Stop("timeout", f"no ok within {self._timeout_for(current, timeout_s):g} s "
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
        except _Stop as stop:
            raise self._error(stop, last_acked=acked, line_no=None, total=total, command=current) from None
        return StreamResult(acked, 0, 0, total, seconds=time.monotonic() - started)

    # -- errors -----------------------------------------------------------------------------

    def _error(self, stop: "_Stop", *, last_acked: int, line_no: int | None, total: int | None = None,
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


class _Stop(Exception):
    """Internal: why the engine stopped; turned into a PrinterLinkError with the acked count."""

    def __init__(self, kind: str, detail: str = ""):
        super().__init__(kind)
        self.kind = kind
        self.detail = detail


@dataclass
class _Numbered:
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
