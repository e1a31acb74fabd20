"""A Marlin-like virtual printer, reachable as the pyserial URL ``sim://NAME`` and on a pseudo-terminal.

The printer checks every received line with `gatekeeper.printer.protocol.parse_host_line`
(the same code the host's framing is tested against), answers with the protocol module's reply
texts, and runs each command through a table of ``cmd_<code>`` handlers contributed by small
parts (gatekeeper/printer/sim/: heaters, motion, sdcard, reports), as Klipper's extras do.

What a test can read afterwards:

executed      every command taken from the serial line and run, in order, once (the text
              between the line number and the checksum; unknown commands included, since the
              firmware consumed them too)
sd.executed   every command run from the SD card
transcript    every non-empty line as received (corruption included)
sent          every line the printer sent
lcd_messages  every M117 text; lcd_text is the current one
halted        True after M112 or a fatal error, until the next reset
resets        board resets so far (each open of the port is one, like a USB board's DTR reset,
              unless reset_on_open is off)

Reset on open: a USB Marlin board whose DTR line resets the MCU (an Ender-3's CH340, a Prusa's
16U2) reboots whenever a host opens the port, which ends an SD print. Native-USB boards (SKR,
LPC1768, STM32 builds), boards with that reset disabled, and Klipper do not: with
``reset_on_open=False`` an open keeps every state, prints no banner, and an SD print goes on
while no host is connected.

Threads: one worker per open connection reads lines and runs them (long commands block it, as
they block Marlin's command loop); the host side only moves bytes. Without reset on open, an SD
print left running when the host goes is carried on by an offline worker until the next host's
worker takes over; a lock makes them one command loop, as on the board.
"""

from __future__ import annotations

import os
import re
import select
import termios
import threading
import time
import tty
from pathlib import Path
from typing import Callable

from gatekeeper.gcode.words import klipper_command
from gatekeeper.printer import protocol as p
from gatekeeper.printer.protocol import line_error_replies, parse_host_line
from gatekeeper.printer.sim.clock import SimClock
from gatekeeper.printer.sim.faults import FaultInjector, FaultPlan
from gatekeeper.printer.sim.heaters import Heaters
from gatekeeper.printer.sim.identities import Identity, get_identity
from gatekeeper.printer.sim.motion import Motion
from gatekeeper.printer.sim.objects import CancelObjects
from gatekeeper.printer.sim.params import Params, parse_command
from gatekeeper.printer.sim.reports import Reports
from gatekeeper.printer.sim.sdcard import SdCard
from gatekeeper.printer.sim.wire import ByteLink, LinkClosed

__all__ = [
    "VirtualPrinter",
    "Connection",
    "PtyServer",
    "get_printer",
    "register_printer",
    "forget_printer",
    "open_printer",
    "run_pty",
    "FaultPlan",
]

BUSY_INTERVAL_S = 2.0  # Marlin DEFAULT_KEEPALIVE_INTERVAL, real seconds
_KLIPPER_LINE_NO = re.compile(r"^\s*N(\d+)\s*")
_KLIPPER_CHECKSUM = re.compile(r"\*\d*\s*$")


class _Stopped(Exception):
    """The connection this worker serves is gone: unwind whatever command is running."""


class Connection:
    """One open of the port: the two directions of the line and the worker serving them."""

    def __init__(self, baud: int | None):
        self.rx = ByteLink(baud)  # host -> printer
        self.tx = ByteLink(baud)  # printer -> host
        self.stop = threading.Event()
        self.lost = False  # the disconnect fault pulled the plug
        self.thread: threading.Thread | None = None

    def close(self) -> None:
        self.stop.set()
        self.rx.close()
        self.tx.close()


class VirtualPrinter:
    """A simulated Marlin 2.1, Prusa MK3S or Klipper printer.

    Parameters
    ----------
    identity : str
        A name in gatekeeper.printer.sim.identities.IDENTITIES: "marlin" (= "ender3-v2"),
        "prusa" (= "mk3s"), "mk4", "klipper", "marlin-3d-printer".
    faults : FaultPlan, str or None
        What goes wrong (``"corrupt:0.02,drop_ok:0.01"``; see gatekeeper.printer.sim.faults).
    sd_dir : path or None
        The folder behind the SD card; None gives a private temporary folder.
    clock_speed : float
        Simulated seconds per real second for heating, moves and dwells.
    seed : int
        Seed of every random fault draw.
    baud : int or None
        Line speed the link is throttled to (10 bits a byte), None for no throttling.
    line_time_s : float
        Processing time per received line, real seconds (added to the line's transfer time).
    ok_after_resend : bool
        Send an ``ok`` after each ``Resend:`` as Marlin 2.x and Prusa firmware do (default:
        none, as other firmwares; a host must cope with both).
    advanced_ok : bool
        Marlin's ADVANCED_OK: ``ok N<line> P<free planner blocks> B<free command slots>``.
    boot_time_s : float
        After a reset, bytes received during this long are lost (a bootloader's wait).
    transcript_path : path or None
        Also append every received line to this file.
    reset_on_open : bool or None
        Whether opening the port reboots the board (None: the identity's way; Marlin and
        Prusa over a DTR-reset USB chip do, Klipper's pseudo-tty does not). Without it, the
        first open finds the board already booted (its power-on banner went to nobody) and
        every later open finds it as the last host left it, a running SD print included.
    """

    def __init__(self, identity: str = "marlin", faults: FaultPlan | str | None = None, sd_dir=None,
                 clock_speed: float = 100.0, *, seed: int = 0, baud: int | None = None,
                 line_time_s: float = 0.0, ok_after_resend: bool = False, boot_time_s: float = 0.0,
                 transcript_path=None, advanced_ok: bool = False, reset_on_open: bool | None = None):
        self.identity: Identity = get_identity(identity)
        self.reset_on_open = self.identity.style != "klipper" if reset_on_open is None else bool(reset_on_open)
        plan = faults if isinstance(faults, FaultPlan) else FaultPlan.parse(faults)
        self.faults = FaultInjector(plan, seed)
        self.clock = SimClock(clock_speed)
        self.baud = baud
        self.line_time_s = line_time_s
        self.ok_after_resend = ok_after_resend
        self.advanced_ok = advanced_ok
        self._ok_line_no: int | None = None  # the number of the line being answered (ADVANCED_OK)
        self.boot_time_s = boot_time_s
        self.executed: list[str] = []
        self.transcript: list[str] = []
        self.sent: list[str] = []
        self.lcd_messages: list[str] = []
        self.lcd_text = ""
        self.halted = False
        self._shutdown_reason = ""  # Klipper: what shut it down (its state message)
        self.resets = 0
        self.last_line_no = 0
        self.klipper_lines = 0  # lines a Klipper identity has received, the count its faults fire at
        self._handlers: dict[str, Callable[[Params], str | None]] = {}
        self._conn: Connection | None = None
        self._lock = threading.RLock()
        self._loop = threading.RLock()  # held while a command runs: host lines and SD lines share one loop
        self._local = threading.local()  # .stop: the event that ends this thread's loop (pause() obeys it)
        self._closed = threading.Event()
        self._offline: threading.Thread | None = None
        self._last_busy = 0.0
        self._transcript_file = open(transcript_path, "a", encoding="latin-1") if transcript_path else None
        self.pty_server: PtyServer | None = None
        # The parts, each registering its cmd_<code> handlers.
        self.heaters = Heaters(self)
        self.motion = Motion(self)
        self.sd = SdCard(self, sd_dir)
        self.reports = Reports(self)
        self.objects = CancelObjects(self)

    # -- the parts' interface --------------------------------------------------------------
    def register(self, code: str, handler: Callable[[Params], str | None]) -> None:
        """Make `handler` run `code` ("G1", "M862.1"); it returns the text to append to ok, or None."""
        self._handlers[code] = handler

    @property
    def commands(self) -> list[str]:
        """The codes this printer runs (the dispatch table's keys, minus the identity's unsupported)."""
        return sorted(c for c in self._handlers if c not in self.identity.unsupported)

    def send(self, text: str) -> None:
        """One reply line to the host (dropped when nobody is connected)."""
        self.sent.append(text)
        conn = self._conn
        if conn is not None and not conn.tx.closed:
            try:
                conn.tx.write(text.encode("latin-1", "replace") + b"\n")
            except LinkClosed:
                pass

    def error(self, message: str) -> None:
        """A command's error in this firmware's style (Klipper ``!! ``, else ``Error:``)."""
        if self.identity.style == "klipper":
            self.send(p.KLIPPER_ERROR_PREFIX + message)
        else:
            self.send(p.ERROR_PREFIX + message)

    def pause(self, real_seconds: float, *, busy: bool, reason: str = p.BUSY_PROCESSING) -> None:
        """Let `real_seconds` pass inside a command, sending Marlin's busy keep-alive when `busy`."""
        stop = getattr(self._local, "stop", None)
        deadline = time.monotonic() + max(0.0, real_seconds)
        while True:
            if stop is not None and stop.is_set():
                raise _Stopped()
            now = time.monotonic()
            if busy and self.identity.style != "klipper" and now - self._last_busy >= BUSY_INTERVAL_S:
                self._last_busy = now
                self.send(reason)
            if now >= deadline:
                return
            time.sleep(min(0.01, deadline - now))

    def halt(self, reason: str) -> None:
        """kill(): the error line, then silence until a reset (Klipper: shut down, still answering).

        Klipper (klippy/gcode.py _handle_shutdown) only says ``// Klipper state: Shutdown`` when it
        shuts down; the reason comes with the refusal of each later command (`_klipper_refuse`).
        Both switch the heaters off (Marlin/src/MarlinCore.cpp kill(): disable_all_heaters();
        Klipper's MCU drives every output to its shutdown value).
        """
        self.heaters.hotend.set_target(0.0)
        self.heaters.bed.set_target(0.0)
        if self.identity.style == "klipper":
            self._shutdown_reason = reason
            self.send(p.KLIPPER_INFO_PREFIX + p.KLIPPER_STATE_SHUTDOWN)
        else:
            self.send(p.ERROR_PREFIX + p.ERR_KILLED)
        self.halted = True

    def _klipper_refuse(self) -> None:
        """A command after Klipper's shutdown: its state message as ``//`` lines, ``!! <reason>``, ok.

        klippy/gcode.py _respond_error of the state message (the reason + klippy.py message_shutdown).
        """
        reason = self._shutdown_reason or p.KLIPPER_SHUTDOWN
        for line in (reason, *p.KLIPPER_SHUTDOWN_TRAILER):
            self.send(p.KLIPPER_INFO_PREFIX + line)
        self.send(p.KLIPPER_ERROR_PREFIX + reason)
        self.send(p.OK)

    # -- connections ------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._conn is not None and not self._conn.stop.is_set()

    def connect(self, *, baud: int | None = None, exclusive: bool = False) -> Connection:
        """A host opens the port: the board resets (fresh banner) and a worker starts serving.

        A previous connection is dropped (its reads fail as on an unplugged board), unless
        `exclusive` asks for the port alone, which then raises BlockingIOError while it is open.
        Without reset_on_open (Klipper's pseudo-tty, native-USB boards) the state is kept and
        nothing is printed.
        """
        with self._lock:
            old = self._conn
            if old is not None and not old.stop.is_set():
                if exclusive:
                    raise BlockingIOError("port is open by another host")
                self._drop(old)
            conn = Connection(baud if baud is not None else self.baud)
            self._conn = conn
            if self.reset_on_open:
                self._board_reset()
            elif self.resets == 0:
                self._board_reset(announce=False)  # powered on before any host: the banner went to nobody
            conn.thread = threading.Thread(target=self._serve, args=(conn,), name="virtual-printer", daemon=True)
            conn.thread.start()
            return conn

    def disconnect(self, conn: Connection) -> None:
        """The host closed the port."""
        with self._lock:
            self._drop(conn)
            if self._conn is conn:
                self._conn = None

    def _drop(self, conn: Connection) -> None:
        conn.close()
        if conn.thread is not None and conn.thread is not threading.current_thread():
            # Without a reset the loop lock keeps an old worker (finishing an SD line) and the
            # next one apart, so a host's close need not wait for a long SD command.
            conn.thread.join(timeout=2.0 if self.reset_on_open else 0.2)

    def close(self) -> None:
        """Drop any connection and release files (the transcript, a temporary SD folder)."""
        self._closed.set()
        conn = self._conn
        if conn is not None:
            self.disconnect(conn)
        offline = self._offline
        if offline is not None and offline is not threading.current_thread():
            offline.join(timeout=2.0)
        with self._loop:  # no SD line is running when the card goes
            self.sd.close()
        if self._transcript_file is not None:
            self._transcript_file.close()
            self._transcript_file = None

    def _board_reset(self, *, announce: bool = True) -> None:
        """Power-on state: every setting, line number and job forgotten; then the banner (when `announce`)."""
        self.resets += 1
        self.halted = False
        self.last_line_no = 0
        self.lcd_text = ""
        self._last_busy = 0.0
        self.clock.reset()
        self.heaters.reset()
        self.motion.reset()
        self.sd.reset()
        self.objects.reset()
        conn = self._conn
        if conn is not None:
            conn.rx.discard_arrived()
            if self.boot_time_s > 0:
                time.sleep(self.boot_time_s)
                conn.rx.discard_arrived()  # what the host sent while the bootloader ran is lost
        if not announce:
            return
        for line in self.identity.banner:
            self.send(line)
        if self.identity.style != "klipper" and self.sd.mounted:
            self.send(p.SD_CARD_OK)

    # -- the command loop -------------------------------------------------------------------
    def _serve(self, conn: Connection) -> None:
        self._local.stop = conn.stop
        try:
            while not conn.stop.is_set():
                printing = self.sd.printing and not self.halted
                raw = conn.rx.read_until(b"\n\r", 0.0 if printing else 0.05, partial=False)
                if raw is None:
                    with self._loop:
                        if not self.halted:
                            self.heaters.idle()
                            if printing:
                                self._sd_step()
                    continue
                with self._loop:
                    self._receive(raw, conn)
        except (_Stopped, LinkClosed):
            pass
        if not self.reset_on_open and not self._closed.is_set() and self.sd.printing:
            self._offline = threading.Thread(target=self._print_offline, name="virtual-printer-offline",
                                             daemon=True)
            self._offline.start()

    def _sd_step(self) -> None:
        """One SD line. Without reset on open the host leaving does not cut it short: the board goes on."""
        if self.reset_on_open:
            self.sd.step()
            return
        saved, self._local.stop = self._local.stop, self._closed
        try:
            self.sd.step()
        finally:
            self._local.stop = saved

    def _print_offline(self) -> None:
        """The SD print goes on while no host is connected, until it ends or a host's worker takes over."""
        self._local.stop = self._closed
        try:
            while not self._closed.is_set():
                with self._loop:
                    conn = self._conn
                    if conn is not None and not conn.stop.is_set():
                        return  # a host is back: its worker prints on
                    if self.halted or not self.sd.printing:
                        return
                    self.heaters.idle()
                    self.sd.step()
        except _Stopped:
            pass

    def _record(self, text: str) -> None:
        self.transcript.append(text)
        if self._transcript_file is not None:
            self._transcript_file.write(text + "\n")
            self._transcript_file.flush()

    def _receive(self, raw: bytes, conn: Connection) -> None:
        raw = self.faults.corrupt(raw)
        text = raw.decode("latin-1").rstrip("\r\n")
        if not text.strip():
            return  # Marlin skips empty lines without an answer
        self._record(text)
        if self.line_time_s > 0:
            time.sleep(self.line_time_s)
        if self.halted:
            if self.identity.style == "klipper":
                self._receive_klipper_shutdown(text)
            return  # Marlin after kill(): nothing answers
        if self.identity.style == "klipper":
            self._receive_klipper(text, conn)
            return
        line = parse_host_line(raw, last_line_no=self.last_line_no)
        if line.empty:
            return
        if line.valid and line.line_no is None and self.sd.saving and not _is_m29(line.command):
            line_error = "no_checksum"  # Marlin: while saving to SD every line must be numbered
        else:
            line_error = line.error
        if line_error is not None:
            conn.rx.discard_arrived()  # Marlin empties its RX buffer before asking for a resend
            for reply in line_error_replies(line_error, self.last_line_no):
                self.send(reply)
            if self.ok_after_resend:
                self.send(p.OK)
            return
        if line.line_no is not None:
            if self._line_fault(line.line_no, conn):
                return
            self.last_line_no = line.line_no
        self._ok_line_no = line.line_no
        if self.sd.saving and not _is_m29(line.command):
            self.sd.write_line(line.command)
            self._ok(None)
            return
        self.execute(line.command)

    def _receive_klipper(self, text: str, conn: Connection) -> None:
        """Klipper reads a line number and a checksum as ignored parameters: no check, no resend.

        A host sends Klipper plain lines, so its planned faults (reset_at, fatal_at,
        disconnect_at) fire at the N-th non-empty line received since power-on, numbered or not.
        """
        self.klipper_lines += 1
        if self._line_fault(self.klipper_lines, conn):
            return
        command = p.strip_comment(text)
        numbered = _KLIPPER_LINE_NO.match(command)
        if numbered:
            command = command[numbered.end():]
        command = _KLIPPER_CHECKSUM.sub("", command).strip()
        if command:
            self.execute(command)

    def _receive_klipper_shutdown(self, text: str) -> None:
        """Klipper after a shutdown: the commands registered before the config (klippy/gcode.py
        M110, M112, M115 ...) still run, M105 gets ``ok T:0``, everything else is refused."""
        command = p.strip_comment(text)
        numbered = _KLIPPER_LINE_NO.match(command)
        if numbered:
            command = command[numbered.end():]
        command = _KLIPPER_CHECKSUM.sub("", command).strip()
        if not command:
            return
        code = klipper_command(command)
        if code in ("M110", "M112", "M115"):
            self.execute(command)
        elif code == "M105":
            self.executed.append(command)
            self.send(f"{p.OK} T:0")
        else:
            self.executed.append(command)
            self._klipper_refuse()

    def _line_fault(self, line_no: int, conn: Connection) -> bool:
        """Fire a one-shot fault planned for this line; True when the line is not run."""
        faults = self.faults
        if faults.fires("fatal_at", line_no):
            if self.identity.style == "klipper":
                self.halt(p.KLIPPER_HEATER_FAULT)
                self._klipper_refuse()  # the line arrived after the shutdown
            else:
                self.send(p.ERROR_PREFIX + p.ERR_THERMAL_RUNAWAY.format(heater=0))
                self.halt("thermal runaway")
            return True
        if faults.fires("reset_at", line_no):
            if self.identity.style == "klipper":
                self.halt(p.KLIPPER_MCU_LOST)
                self._klipper_refuse()
            else:
                self._board_reset()
            return True
        if faults.fires("disconnect_at", line_no):
            conn.lost = True
            conn.close()
            raise _Stopped()
        return False

    def execute(self, command: str, *, from_sd: bool = False) -> None:
        """Run one command through the dispatch table and answer ok (not for SD lines)."""
        params = parse_command(command)
        if not from_sd:
            self.executed.append(command)
        handler = None
        if params is not None and self.identity.style == "klipper" and klipper_command(command) != params.code:
            params = None  # Klipper takes a code as written: "M0104" is no command there (gcode/words.py)
        if params is not None and params.code not in self.identity.unsupported:
            handler = self._handlers.get(params.code)
        extra = None
        if handler is None:
            self._unknown(command, params)
        else:
            try:
                extra = handler(params)
            except ValueError as exc:
                self.error(str(exc))
        if from_sd or (self.halted and self.identity.style != "klipper"):
            return
        self._ok(extra)

    def _unknown(self, command: str, params: Params | None) -> None:
        if self.identity.style == "klipper":
            word = klipper_command(command) or command
            self.send(p.KLIPPER_INFO_PREFIX + p.KLIPPER_UNKNOWN_COMMAND.format(command=word))
        elif self.identity.family == "prusa" and command[:1].upper() in ("G", "M"):
            self.send(p.PRUSA_UNKNOWN_CODE.format(letter=command[0].upper(), command=command))
        else:
            self.send(p.ECHO_PREFIX + p.UNKNOWN_COMMAND.format(command=command))

    def _ok(self, extra: str | None) -> None:
        if self.faults.drop_ok():
            return
        if self.faults.plan.slow > 0:
            self.pause(self.faults.plan.slow, busy=False)
        if self.advanced_ok and not extra and self.identity.style != "klipper":
            number = "" if self._ok_line_no is None else f" N{self._ok_line_no}"
            # One command slot of Marlin's BUFSIZE 4 is the one just answered.
            extra = f"{number.strip()} P{self.motion.planner_free()} B3".strip()
        self.send(p.OK if not extra else f"{p.OK} {extra}")


def _is_m29(command: str) -> bool:
    """Marlin's is_M29: "M29" not followed by a digit."""
    return command[:3].upper() == "M29" and not command[3:4].isdigit()


# ---------------------------------------------------------------------------------------------
# The registry behind sim://NAME
# ---------------------------------------------------------------------------------------------
_PRINTERS: dict[str, VirtualPrinter] = {}
_CONFIGS: dict[str, dict] = {}
_REGISTRY_LOCK = threading.Lock()


def get_printer(name: str) -> VirtualPrinter:
    """The virtual printer that ``sim://NAME`` reaches in this process; LookupError if none yet."""
    with _REGISTRY_LOCK:
        try:
            return _PRINTERS[name]
        except KeyError:
            raise LookupError(f"sim://{name}: no virtual printer of that name in this process") from None


def register_printer(name: str, printer: VirtualPrinter) -> VirtualPrinter:
    """Make ``sim://NAME`` reach `printer` (a test builds one with the options it needs)."""
    with _REGISTRY_LOCK:
        old = _PRINTERS.get(name)
        _PRINTERS[name] = printer
        _CONFIGS[name] = {}
    if old is not None and old is not printer:
        old.close()
    return printer


def forget_printer(name: str) -> None:
    """Close and drop ``sim://NAME``."""
    with _REGISTRY_LOCK:
        printer = _PRINTERS.pop(name, None)
        _CONFIGS.pop(name, None)
    if printer is not None:
        printer.close()


def open_printer(name: str, **config) -> VirtualPrinter:
    """The printer NAME, made with `config` on first use.

    A later call with a different, non-empty `config` replaces it with a fresh printer of that
    configuration; the same or no configuration keeps it (with the faults it already fired).
    """
    with _REGISTRY_LOCK:
        printer = _PRINTERS.get(name)
        if printer is not None and (not config or config == _CONFIGS.get(name)):
            return printer
        new = VirtualPrinter(**config)
        _PRINTERS[name] = new
        _CONFIGS[name] = dict(config)
    if printer is not None:
        printer.close()
    return new


# ---------------------------------------------------------------------------------------------
# The pseudo-terminal
# ---------------------------------------------------------------------------------------------
class PtyServer:
    """Serves a VirtualPrinter on a pseudo-terminal, for any serial host program.

    Each time a host opens the device the board resets and prints its banner (unless the
    printer's reset_on_open is off); when the host closes it, the printer waits for the next one. A disconnect fault closes the terminal and
    opens a new one after a moment (a replugged board gets a new device); `link_path`, when
    given, is a symlink that always points at the current device.
    """

    def __init__(self, printer: VirtualPrinter, *, link_path: str | os.PathLike | None = None,
                 replug_s: float = 0.5, on_new_device: Callable[[str], None] | None = None):
        self.printer = printer
        self.link_path = Path(link_path) if link_path else None
        self.replug_s = replug_s
        self.on_new_device = on_new_device
        self.path = ""
        self.devices_opened = 0  # 1, then one more after each disconnect fault
        self._master = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _open_device(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation: bytes pass as on a USB serial port
        self.path = os.ttyname(slave)
        self.devices_opened += 1
        os.close(slave)  # with no host holding it, the master reports a hang-up
        self._master = master
        if self.link_path is not None:
            tmp = self.link_path.with_name(self.link_path.name + ".tmp")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.path)
            os.replace(tmp, self.link_path)
        if self.on_new_device is not None:
            self.on_new_device(self.path)

    def start(self) -> str:
        """Open the device and serve it in a background thread; the device path."""
        self._open_device()
        self._thread = threading.Thread(target=self._run, name="virtual-printer-pty", daemon=True)
        self._thread.start()
        return self.path

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        if self._master >= 0:
            os.close(self._master)
            self._master = -1
        if self.link_path is not None and self.link_path.is_symlink():
            self.link_path.unlink()

    def _pump_out(self, conn: Connection, master: int) -> None:
        while not conn.stop.is_set():
            try:
                data = conn.tx.read(4096, 0.1)
            except LinkClosed:
                return
            while data:
                try:
                    written = os.write(master, data)
                except BlockingIOError:
                    time.sleep(0.001)
                    continue
                except OSError:
                    return
                data = data[written:]

    def _run(self) -> None:
        conn: Connection | None = None
        pump: threading.Thread | None = None
        poller = select.poll()
        poller.register(self._master, select.POLLIN)
        try:
            while not self._stop.is_set():
                events = poller.poll(50)
                hung_up = any(ev & select.POLLHUP for _, ev in events)
                if conn is not None and (hung_up or conn.lost):
                    lost = conn.lost
                    self.printer.disconnect(conn)
                    if pump is not None:
                        pump.join(timeout=1.0)
                    conn = pump = None
                    if lost:  # the disconnect fault: this device is gone, a new one comes up
                        poller.unregister(self._master)
                        os.close(self._master)
                        time.sleep(self.replug_s)
                        self._open_device()
                        poller.register(self._master, select.POLLIN)
                    continue
                if conn is None:
                    if hung_up:
                        time.sleep(0.02)
                        continue
                    termios.tcflush(self._master, termios.TCIOFLUSH)  # nothing stale for the new host
                    conn = self.printer.connect()
                    pump = threading.Thread(target=self._pump_out, args=(conn, self._master), daemon=True)
                    pump.start()
                if any(ev & select.POLLIN for _, ev in events):
                    try:
                        data = os.read(self._master, 4096)
                    except OSError:
                        continue  # EIO: the host closed it; the next poll sees the hang-up
                    try:
                        conn.rx.write(data)
                    except LinkClosed:
                        pass
        finally:
            if conn is not None:
                self.printer.disconnect(conn)


def run_pty(printer: VirtualPrinter, *, link_path=None, on_new_device=None) -> str:
    """Serve `printer` on a new pseudo-terminal in the background; the device path.

    The server is `printer.pty_server` (call its stop() to end it).
    """
    server = PtyServer(printer, link_path=link_path, on_new_device=on_new_device)
    printer.pty_server = server
    return server.start()
