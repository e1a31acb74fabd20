"""The G-code line protocol of Marlin-family firmware, both sides of the wire; pure functions.

The host side frames numbered, checksummed lines (`frame`) and turns each reply line into a
typed event (`parse_reply`). The firmware side (`parse_host_line`) checks a received line the
way Marlin 2 does, so the simulated printer and the real one reject the same lines. Every reply
text the simulated printer sends is a constant of this module: one place for each string, shared
by the code that writes it and the code that reads it.

Wire format (Marlin 2, Prusa firmware; Klipper accepts it and ignores both numbers)::

    N<n> <command>*<checksum>\\n        checksum = XOR of every byte before '*', in decimal

Facts of Marlin 2 that the host must know (GCodeQueue::get_serial_commands):

- only a line that *starts* with ``N`` is numbered; its number is checked before its checksum,
  so a wrong number is reported as a line-number error even when the checksum is also wrong;
- a numbered line without ``*`` is an error ("No Checksum with line number");
- ``M110`` skips the number check and sets the last line number (from its own ``N`` parameter
  when it has one), so ``N0 M110 N0*125`` makes ``N1`` the next expected line;
- after every error the firmware answers ``Error:<why>, Last Line: <last>`` then
  ``Resend: <last+1>``; Marlin 2.x and Prusa then send an ``ok`` that belongs to the error (not to
  any line; the ring-buffer queue of Marlin 2.0.9.x sent none, 2.1 again does), other firmwares
  send none, Klipper never asks for a resend at all (see `ok_follows_resend`);
- a line longer than ``MAX_LINE_LENGTH - 1`` bytes is cut by the firmware (its input buffer is
  ``MAX_CMD_SIZE`` bytes including the terminating NUL), so `frame` refuses to build one;
- after ``kill()`` (``Error:Printer halted. kill() called!``) the firmware answers nothing more
  until it is reset.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import reduce
from operator import xor
from typing import Iterable, Iterator, Union

from gatekeeper.errors import GcodeError
from gatekeeper.gcode.words import MAX_CMD_SIZE

__all__ = [
    "MAX_LINE_LENGTH",
    "FramingError",
    "checksum",
    "frame",
    "line_reset",
    "strip_comment",
    "sendable_lines",
    "parse_reply",
    "parse_host_line",
    "line_error_replies",
    "ok_follows_resend",
    "HostLine",
    "Reply",
    "Ok",
    "Resend",
    "Busy",
    "Wait",
    "Echo",
    "Temperature",
    "Position",
    "Error",
    "Start",
    "Action",
    "KlipperInfo",
    "KlipperError",
    "Other",
]

# Marlin's MAX_CMD_SIZE: the input buffer of one command, including its terminating NUL, so a
# line may hold at most MAX_LINE_LENGTH - 1 bytes before its newline (Prusa firmware: the same).
MAX_LINE_LENGTH = MAX_CMD_SIZE

# ---------------------------------------------------------------------------------------------
# Reply texts, exactly as the firmware prints them (Marlin 2 language.h / Prusa messages).
# ---------------------------------------------------------------------------------------------
OK = "ok"
START = "start"
WAIT = "wait"
RESEND = "Resend: "
ERROR_PREFIX = "Error:"
ECHO_PREFIX = "echo:"
ERR_LINE_NUMBER = "Line Number is not Last Line Number+1, Last Line: "
ERR_CHECKSUM = "checksum mismatch, Last Line: "
ERR_NO_CHECKSUM = "No Checksum with line number, Last Line: "
ERR_KILLED = "Printer halted. kill() called!"
ERR_STOPPED = ("Printer stopped due to errors. Fix the error and use M999 to restart. "
               "(Temperature is reset. Set it after restarting)")  # Marlin 2 STR_ERR_STOPPED
ERR_THERMAL_RUNAWAY = "Thermal Runaway, system stopped! Heater_ID: {heater}"
# M211 alone, Marlin 2.1 (gcode/host/M211.cpp M211_report with forReplay: no heading, no echo:):
# "  M211 S" digit " ; " ON/OFF, then STR_SOFT_MIN / STR_SOFT_MAX with print_pos. Marlin 2.0.x
# printed one "echo:Soft endstops: ON  Min: ..." line instead (query.parse_m211 reads both).
SOFT_ENDSTOPS_STATE = "  M211 S{digit} ; {state}"
SOFT_ENDSTOPS_LIMITS = ("  Min:  X{min_x:.2f} Y{min_y:.2f} Z{min_z:.2f}   "
                        "Max:  X{max_x:.2f} Y{max_y:.2f} Z{max_z:.2f}")
UNKNOWN_COMMAND = 'Unknown command: "{command}"'  # sent as an echo: line, followed by ok
# Prusa-Firmware (MK3S, messages.cpp MSG_UNKNOWN_CODE "Unknown %c code: %s"): an M or G code it
# does not know, printed bare (no echo:, no quotes), followed by ok.
PRUSA_UNKNOWN_CODE = "Unknown {letter} code: {command}"
BUSY_PROCESSING = "echo:busy: processing"
BUSY_PAUSED_FOR_USER = "echo:busy: paused for user"
# Marlin 2 setup() (MarlinCore.cpp): the reset cause is printed bare after "start" (STR_EXTERNAL_RESET,
# with its leading space), then "Marlin <version>" bare; the later banner lines are echo: lines.
EXTERNAL_RESET = " External Reset"
# SD card (Marlin 2 cardreader.cpp, language.h)
SD_CARD_OK = "echo:SD card ok"
SD_CARD_RELEASED = "echo:SD card released"
SD_INIT_FAIL = "echo:No SD card"  # Marlin 2.1 STR_SD_INIT_FAIL; Marlin 1.1 / 2.0: "SD init fail"
SD_BEGIN_FILE_LIST = "Begin file list"
SD_END_FILE_LIST = "End file list"
SD_NOW_FRESH_FILE = "echo:Now fresh file: {name}"  # Marlin 2 announceOpen(), before M23's and M28's answer
SD_FILE_OPENED = "File opened: {name} Size: {size}"
SD_FILE_SELECTED = "File selected"
SD_OPEN_FAILED = "open failed, File: {name}."
SD_WRITING_TO_FILE = "Writing to file: {name}"
SD_DONE_SAVING = "Done saving file."
SD_PRINTING_BYTE = "SD printing byte {done}/{total}"
SD_NOT_PRINTING = "Not SD printing"
SD_DONE_PRINTING = "Done printing file"
SD_FILE_DELETED = "File deleted:{name}"
SD_DELETION_FAILED = "Deletion failed, File: {name}."
# Klipper (klippy/gcode.py): errors start with "!! ", information with "// ".
KLIPPER_ERROR_PREFIX = "!! "
KLIPPER_INFO_PREFIX = "// "
KLIPPER_UNKNOWN_COMMAND = 'Unknown command:"{command}"'
# klippy/gcode.py _respond_state: sent as "// Klipper state: Shutdown" the moment klippy shuts down.
KLIPPER_STATE_SHUTDOWN = "Klipper state: Shutdown"
# klippy.py message_shutdown, appended to the reason: every later command (but M105, M110, M112,
# M115 ...) is answered by "// " + each line of reason + these, then "!! " + the reason's first line, then ok.
KLIPPER_SHUTDOWN_TRAILER = ("Once the underlying issue is corrected, use the",
                            '"FIRMWARE_RESTART" command to reset the firmware, reload the',
                            "config, and restart the host software.",
                            "Printer is shutdown")
KLIPPER_SHUTDOWN = "Printer is shutdown"
KLIPPER_M112_SHUTDOWN = "Shutdown due to M112 command"
KLIPPER_MUST_HOME = "Must home axis first: {x:.3f} {y:.3f} {z:.3f} [{e:.3f}]"
KLIPPER_UNABLE_TO_PARSE_MOVE = "Unable to parse move '{command}'"
KLIPPER_TEMPERATURE_RANGE = "Requested temperature ({value:.1f}) out of range (0.0:{max_c:.1f})"
KLIPPER_HEATER_FAULT = "Heater extruder not heating at expected rate"
KLIPPER_MCU_LOST = "Lost communication with MCU 'mcu'"
# Klipper's virtual_sdcard.py: M28/M29/M30 raise this error; M23 and M27 word their answers its own way.
KLIPPER_SD_WRITE_UNSUPPORTED = "SD write not supported"
KLIPPER_SD_CARD_OK = "SD card ok"
KLIPPER_FILE_OPENED = "File opened:{name} Size:{size}"
KLIPPER_NOT_SD_PRINTING = "Not SD printing."
ACTION_PREFIX = "//action:"

# Words in an Error: line after which the firmware has stopped (or will, and needs a reset or
# M999): thermal protection, kill(), the "stopped" state.
_FATAL_MARKERS = (
    "kill() called",
    "printer halted",
    "system stopped",
    "printer stopped",
    "m999",
    "mintemp",
    "maxtemp",
    "thermal runaway",
    "heating failed",
    "emergency stop",
)

# Firmware names (M115 FIRMWARE_NAME, lower case) whose resend request is followed by an ok that
# belongs to the error; None = not known.
_OK_AFTER_RESEND = (("marlin", True), ("prusa", True), ("klipper", False), ("repetier", False),
                    ("smoothie", False), ("reprapfirmware", False))


class FramingError(GcodeError):
    """A command cannot be put on the wire as one Marlin line (too long, a newline, a '*')."""


# ---------------------------------------------------------------------------------------------
# Host side: framing
# ---------------------------------------------------------------------------------------------
def checksum(payload: bytes) -> int:
    """XOR of every byte of `payload`, the checksum Marlin expects after ``*``.

    Parameters
    ----------
    payload : bytes
        Everything before the ``*``, line number included (``b"N7 G1 X1"``).

    Returns
    -------
    int
        0..255.

    Examples
    --------
    >>> checksum(b"N0 M110 N0")
    125
    """
    return reduce(xor, payload, 0)


def frame(line_no: int, command: str, *, max_length: int = MAX_LINE_LENGTH) -> bytes:
    """One numbered, checksummed line ready to write: ``b"N<n> <command>*<cs>\\n"``.

    Parameters
    ----------
    line_no : int
        The line number, >= 0 (Marlin keeps it in a signed 32-bit long).
    command : str
        One G-code command, already without its comment (see `strip_comment`); surrounding
        whitespace is dropped.
    max_length : int
        The firmware's command buffer size including its NUL (`MAX_LINE_LENGTH` for Marlin and
        Prusa); the framed line without its newline must be shorter.

    Returns
    -------
    bytes
        The framed line, newline included, ASCII.

    Raises
    ------
    FramingError
        The command is empty, holds a newline, a ``*`` or a non-ASCII character, or the framed
        line would be cut by the firmware.

    Examples
    --------
    >>> frame(0, "M110 N0")
    b'N0 M110 N0*125\\n'
    """
    text = command.strip()
    if not text:
        raise FramingError(f"line {line_no}: empty command")
    if "\n" in text or "\r" in text or "*" in text:
        raise FramingError(f"line {line_no}: a command may not hold a newline or '*': {text!r}")
    if not 0 <= line_no < 2**31:
        raise FramingError(f"line {line_no}: line number out of range 0..2147483647")
    try:
        payload = f"N{line_no} {text}".encode("ascii")
    except UnicodeEncodeError:
        raise FramingError(f"line {line_no}: non-ASCII character in {text!r}") from None
    body = payload + b"*" + str(checksum(payload)).encode("ascii")
    if len(body) >= max_length:
        raise FramingError(
            f"line {line_no}: {len(body)} bytes framed, the firmware keeps at most {max_length - 1}: {text[:40]!r}"
        )
    return body + b"\n"


def line_reset(last_line_no: int = 0) -> bytes:
    """The framed ``M110`` that makes ``last_line_no + 1`` the next line the firmware expects.

    ``N0 M110 N0*125`` is what OctoPrint and Pronterface send after a connect; M110 itself skips
    the line-number check, so it works whatever the firmware expected before.
    """
    return frame(last_line_no, f"M110 N{last_line_no}")


def strip_comment(line: str) -> str:
    """`line` without its ``;`` comment and surrounding whitespace ("" for a blank or comment line).

    ``( )`` comments are left in place: Marlin drops them itself when built with PAREN_COMMENTS
    and otherwise they are part of the command, as the slicer meant.

    Examples
    --------
    >>> strip_comment("G1 X10 Y5 ; perimeter")
    'G1 X10 Y5'
    >>> strip_comment("   ;LAYER:3")
    ''
    """
    cut = line.find(";")
    if cut >= 0:
        line = line[:cut]
    return line.strip()


def sendable_lines(lines: Iterable[str]) -> Iterator[str]:
    """The commands of a G-code stream that go on the wire: comments stripped, blank lines dropped."""
    for line in lines:
        command = strip_comment(line)
        if command:
            yield command


def ok_follows_resend(firmware_name: str | None) -> bool | None:
    """Whether this firmware follows ``Resend: n`` with an ``ok`` that belongs to the error.

    Marlin (1.1 and early 2.0: ``flush_and_request_resend`` ends in ``ok_to_send()``; 2.1 prints
    ``STR_OK`` there; the 2.0.9.x ring-buffer queue sends none, so it is None) and Prusa firmware
    (``FlushSerialRequestResend``: ``"Resend: n"`` then ``"ok"``) do; Klipper never requests a resend; Repetier, Smoothieware and RepRapFirmware send
    no such ok. A host that counts that ok as the acknowledgement of the resent line ends up with
    two lines in flight; a host that waits for it on a firmware that sends none stalls until its
    timeout. None means not known: the host should then tell by timing (an ``ok`` that arrives
    before the resent line was written belongs to the error).

    Parameters
    ----------
    firmware_name : str or None
        M115's FIRMWARE_NAME ("Marlin 2.1.2.1 (...)", "Prusa-Firmware 3.13.3 ...", "Klipper").
    """
    if not firmware_name:
        return None
    name = firmware_name.lower()
    if re.match(r"marlin\s+(?:bugfix-)?2\.0\.9", name):
        # The ring-buffer queue of Marlin 2.0.9.x (gcode/queue.cpp flush_and_request_resend)
        # ends after "Resend: n" with no ok; Marlin 2.1 sends it again. Not known for sure per
        # build: let timing tell.
        return None
    for word, answer in _OK_AFTER_RESEND:
        if word in name:
            return answer
    return None


# ---------------------------------------------------------------------------------------------
# Host side: replies
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Temperature:
    """A temperature report (``T:20.00 /0.00 B:20.00 /0.00 @:0 B@:0``), alone or after ``ok``.

    readings maps a sensor (``T`` current hotend, ``T0``.., ``B`` bed, ``C`` chamber, ``P``
    probe, ``A`` ambient) to (actual, target) in degrees Celsius; target is None when the
    firmware prints none. power maps ``@``, ``@0``.., ``B@`` to the heater PWM value (0..127 or
    0..255, firmware dependent).
    """

    readings: dict[str, tuple[float, float | None]]
    power: dict[str, int] = field(default_factory=dict)
    text: str = ""

    @property
    def hotend(self) -> tuple[float, float | None] | None:
        """(actual, target) of the active hotend (``T``, else ``T0``)."""
        return self.readings.get("T", self.readings.get("T0"))

    @property
    def bed(self) -> tuple[float, float | None] | None:
        """(actual, target) of the bed, or None without a heated bed."""
        return self.readings.get("B")


@dataclass(frozen=True, slots=True)
class Position:
    """An M114 position report (``X:0.00 Y:0.00 Z:0.00 E:0.00 Count X:0 Y:0 Z:0``), in mm.

    axes holds the logical position before ``Count``; the stepper counts are not kept.
    """

    axes: dict[str, float]
    text: str = ""

    @property
    def x(self) -> float | None:
        return self.axes.get("X")

    @property
    def y(self) -> float | None:
        return self.axes.get("Y")

    @property
    def z(self) -> float | None:
        return self.axes.get("Z")

    @property
    def e(self) -> float | None:
        return self.axes.get("E")


@dataclass(frozen=True, slots=True)
class Ok:
    """``ok``: the firmware took one line (or, right after a Resend on Marlin, the error).

    line_no is set by ADVANCED_OK (``ok N12 P15 B3``) and by Repetier-style ``ok 12``;
    planner_free / buffer_free are ADVANCED_OK's P and B; extra is everything after ``ok``
    (Klipper answers M105 and M115 in it); temperature is parsed from extra when it holds one.
    """

    line_no: int | None = None
    extra: str = ""
    planner_free: int | None = None
    buffer_free: int | None = None
    temperature: Temperature | None = None


@dataclass(frozen=True, slots=True)
class Resend:
    """``Resend: n`` / ``rs n``: the firmware wants line n (and every later one) again."""

    line_no: int


@dataclass(frozen=True, slots=True)
class Busy:
    """``echo:busy: processing`` / ``busy: paused for user``: still working, keep waiting for ok."""

    reason: str


@dataclass(frozen=True, slots=True)
class Wait:
    """``wait``: the firmware is idle with an empty command queue."""


@dataclass(frozen=True, slots=True)
class Echo:
    """An ``echo:`` line (informational), the prefix removed."""

    text: str


@dataclass(frozen=True, slots=True)
class Error:
    """An ``Error:`` line, classified.

    kind is "checksum" (mismatch or missing), "line_number", "unknown_command" (Marlin prints
    it as ``echo:Unknown command: "X"``, Klipper as ``// Unknown command:"X"``: both land here),
    "fatal" (the firmware has stopped: kill(), thermal protection, M999 needed) or "other".
    last_line is the "Last Line: n" a line error names.
    """

    kind: str
    text: str
    last_line: int | None = None

    @property
    def fatal(self) -> bool:
        return self.kind == "fatal"


@dataclass(frozen=True, slots=True)
class Start:
    """``start``: the firmware has just (re)booted and forgotten every state, line numbers too."""


@dataclass(frozen=True, slots=True)
class Action:
    """``//action:<name> <args>`` (Klipper: ``// action:...``): a host action command (pause, resume, cancel, prompt_begin...)."""

    name: str
    args: str = ""


@dataclass(frozen=True, slots=True)
class KlipperInfo:
    """Klipper's ``// text`` (informational)."""

    text: str


@dataclass(frozen=True, slots=True)
class KlipperError:
    """Klipper's ``!! text``: the command failed; fatal when the printer has shut down.

    Klipper's ``// Klipper state: Shutdown`` and ``// Printer is shutdown`` lines are parsed as a
    (fatal) KlipperError too: after a shutdown its ``!!`` line names only the reason, which
    need not say "shutdown" (klippy/gcode.py ``_respond_error``, klippy.py ``message_shutdown``).
    """

    text: str

    @property
    def fatal(self) -> bool:
        lowered = self.text.lower()
        return "shutdown" in lowered or "not ready" in lowered or "lost communication" in lowered


@dataclass(frozen=True, slots=True)
class Other:
    """Any other line (SD card messages, M114 extras, banner text)."""

    text: str


Reply = Union[Ok, Resend, Busy, Wait, Echo, Temperature, Position, Error, Start, Action, KlipperInfo,
              KlipperError, Other]

_INT = re.compile(r"[+-]?\d+")
_LAST_LINE = re.compile(r"Last Line:\s*(-?\d+)", re.IGNORECASE)
# One temperature field: key (T, T0, B, C, P, A, @, B@, @0, ...), value, optional /target.
_TEMP_FIELD = re.compile(r"([A-Z]\d*@?|@\d*):\s*(-?\d+(?:\.\d*)?)(?:\s*/\s*(-?\d+(?:\.\d*)?))?")
_TEMP_START = re.compile(r"^(?:T\d*|B|C):\s*-?\d")
_ADVANCED_OK = re.compile(r"^(?:N(\d+))?\s*(?:P(\d+))?\s*(?:B(\d+))?\s*$")
_POSITION_FIELD = re.compile(r"([XYZEABCUVW]):\s*(-?\d+(?:\.\d*)?)")
_TEMPERATURE_KEYS = re.compile(r"^(?:T\d*|B|C|P|A|R)$")
_PRUSA_UNKNOWN_CODE = re.compile(r"^Unknown [A-Z] code:", re.IGNORECASE)
_KLIPPER_SHUTDOWN_INFO = (KLIPPER_STATE_SHUTDOWN.lower(), KLIPPER_SHUTDOWN.lower())


def _parse_temperature(text: str) -> Temperature | None:
    readings: dict[str, tuple[float, float | None]] = {}
    power: dict[str, int] = {}
    for key, actual, target in _TEMP_FIELD.findall(text):
        if "@" in key:
            power[key] = int(float(actual))
        elif _TEMPERATURE_KEYS.match(key):
            readings[key] = (float(actual), float(target) if target else None)
    if not readings:
        return None
    return Temperature(readings=readings, power=power, text=text)


def _parse_ok(rest: str) -> Ok:
    rest = rest.strip()
    if not rest:
        return Ok()
    if rest.isdigit():  # Repetier: "ok 12" acknowledges line 12
        return Ok(line_no=int(rest), extra=rest)
    advanced = _ADVANCED_OK.match(rest)
    if advanced and any(advanced.groups()):
        n, p, b = (None if g is None else int(g) for g in advanced.groups())
        return Ok(line_no=n, extra=rest, planner_free=p, buffer_free=b)
    return Ok(extra=rest, temperature=_parse_temperature(rest))


def _classify_error(text: str) -> Error:
    lowered = text.lower()
    found = _LAST_LINE.search(text)
    last_line = int(found.group(1)) if found else None
    if "checksum" in lowered:
        kind = "checksum"
    elif "line number" in lowered:
        kind = "line_number"
    elif "unknown command" in lowered:
        kind = "unknown_command"
    elif any(marker in lowered for marker in _FATAL_MARKERS):
        kind = "fatal"
    else:
        kind = "other"
    return Error(kind=kind, text=text, last_line=last_line)


def parse_reply(line: str) -> Reply:
    """One line from the firmware as a typed event.

    Parameters
    ----------
    line : str
        One reply line, with or without its line ending.

    Returns
    -------
    Reply
        Ok, Resend, Busy, Wait, Echo, Temperature, Position, Error, Start, Action, KlipperInfo,
        KlipperError or Other.

    Examples
    --------
    >>> parse_reply("Resend: 7")
    Resend(line_no=7)
    >>> parse_reply("Error:checksum mismatch, Last Line: 6").kind
    'checksum'
    """
    text = line.strip()
    lowered = text.lower()
    if lowered == OK or lowered.startswith("ok "):
        return _parse_ok(text[2:])
    if lowered.startswith("resend") or lowered.startswith("rs "):
        found = _INT.search(text)
        if found:
            return Resend(int(found.group()))
        return Other(text)
    if lowered.startswith("echo:busy:") or lowered.startswith("busy:"):
        return Busy(text.split(":", 2)[-1].strip() if lowered.startswith("echo:") else text[5:].strip())
    if lowered == WAIT:
        return Wait()
    if lowered == START:
        return Start()
    if text.startswith("!!"):
        return KlipperError(text[2:].strip())
    if text.startswith("//"):
        info = text[2:].strip()
        # Marlin prints "//action:cancel"; Klipper's RESPOND TYPE=command and its
        # action_respond_info print "// action:cancel", with a space: both are the same command.
        if info.lower().startswith(ACTION_PREFIX[2:]):
            name, _, args = info[len(ACTION_PREFIX) - 2:].strip().partition(" ")
            return Action(name=name, args=args.strip())
        if info.lower().startswith("unknown command"):
            return Error(kind="unknown_command", text=info)
        if info.lower() in _KLIPPER_SHUTDOWN_INFO:
            # Klipper says it has shut down in "//" lines: "// Klipper state: Shutdown" when it
            # happens, "// Printer is shutdown" before each later refusal, whose "!!" line names
            # only the reason ("!! Heater extruder not heating at expected rate").
            return KlipperError(info)
        return KlipperInfo(info)
    if lowered.startswith("error:"):
        return _classify_error(text[6:].strip())
    if _PRUSA_UNKNOWN_CODE.match(text):  # Prusa MK3S: "Unknown M code: M211", no echo: prefix
        return Error(kind="unknown_command", text=text)
    if lowered.startswith(ECHO_PREFIX):
        echo = text[len(ECHO_PREFIX):].strip()
        if echo.lower().startswith("unknown command"):
            return Error(kind="unknown_command", text=echo)
        return Echo(echo)
    if _TEMP_START.match(text):
        temperature = _parse_temperature(text)
        if temperature is not None:
            return temperature
    if text.startswith("X:"):
        axes_text = text.split("Count", 1)[0]
        axes = {axis: float(value) for axis, value in _POSITION_FIELD.findall(axes_text)}
        if axes:
            return Position(axes=axes, text=text)
    return Other(text)


# ---------------------------------------------------------------------------------------------
# Firmware side
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class HostLine:
    """One received line as Marlin 2's serial reader sees it.

    line_no is the number the firmware stores as its last line when the line is taken (for
    ``N0 M110 N5`` that is 5: M110's own N wins), None for an unnumbered line. command is the
    text between the number and ``*`` (the whole line when unnumbered; "" for a blank or comment
    line, which Marlin drops without an answer). checksum is the number after ``*`` as the
    firmware reads it (strtol: 0 when no digits follow). error is None, "line_number",
    "checksum" or "no_checksum"; valid is ``error is None``. resets_line_no: the line is an M110.
    """

    line_no: int | None
    command: str
    checksum: int | None
    valid: bool
    error: str | None = None
    resets_line_no: bool = False

    @property
    def empty(self) -> bool:
        return not self.command and self.line_no is None


def _strtol(data: bytes) -> int:
    """C strtol(data, NULL, 10): leading whitespace, a sign, digits; 0 when there are none."""
    found = _INT.match(data.lstrip(b" \t").decode("latin-1"))
    return int(found.group()) if found else 0


def parse_host_line(raw: bytes, *, last_line_no: int | None = None) -> HostLine:
    """Check one received line exactly as Marlin 2 does (GCodeQueue::get_serial_commands).

    Parameters
    ----------
    raw : bytes
        One line as received, with or without its ``\\n``/``\\r``; bytes after the first line
        ending are ignored.
    last_line_no : int or None
        The last line number the firmware took; when given, a numbered line other than M110
        must carry ``last_line_no + 1``. None skips that check.

    Returns
    -------
    HostLine

    Notes
    -----
    In Marlin's order: the line ends at the first NUL (C string) or ``;`` (comment mode);
    bytes past ``MAX_LINE_LENGTH - 1`` are dropped; leading spaces are skipped; a line is
    numbered only when it starts with ``N``; then the number is checked, then the checksum
    (the last ``*``; XOR of every byte before it). An unnumbered line is never checked, so a
    corrupted leading ``N`` turns a line into an unchecked command: the one byte of a framed
    line that the checksum cannot protect. O(len(raw)).
    """
    data = raw.split(b"\n", 1)[0].split(b"\r", 1)[0]
    data = data.split(b"\0", 1)[0].split(b";", 1)[0][: MAX_LINE_LENGTH - 1]
    data = data.lstrip(b" ")
    resets = b"M110" in data
    if not data.startswith(b"N"):
        star = data.rfind(b"*")
        received = _strtol(data[star + 1:]) if star >= 0 else None
        command = (data[:star] if star >= 0 else data).decode("latin-1").strip()
        return HostLine(line_no=None, command=command, checksum=received, valid=True, resets_line_no=resets)

    number_at = 0
    if resets:
        second_n = data.find(b"N", 4)  # Marlin: strchr(command + 4, 'N'), M110's own N wins
        if second_n >= 0:
            number_at = second_n
    line_no = _strtol(data[number_at + 1:])
    star = data.rfind(b"*")
    received = _strtol(data[star + 1:]) if star >= 0 else None
    # The command: after "N<digits>" and its spaces, before '*'.
    head = re.match(rb"N\s*[+-]?\d*\s*", data)
    command = data[head.end(): star if star >= 0 else len(data)].decode("latin-1").strip()

    error = None
    if last_line_no is not None and line_no != last_line_no + 1 and not resets:
        error = "line_number"
    elif star < 0:
        error = "no_checksum"
    elif received != checksum(data[:star]):
        error = "checksum"
    return HostLine(line_no=line_no, command=command, checksum=received, valid=error is None, error=error,
                    resets_line_no=resets)


def line_error_replies(error: str, last_line_no: int) -> list[str]:
    """The lines Marlin 2 answers to a rejected line: ``Error:<why><last>`` and ``Resend: <last+1>``.

    The ``ok`` Marlin adds after them (see `ok_follows_resend`) is the caller's choice.

    Parameters
    ----------
    error : str
        HostLine.error: "line_number", "checksum" or "no_checksum".
    last_line_no : int
        The last line the firmware took.
    """
    why = {"line_number": ERR_LINE_NUMBER, "checksum": ERR_CHECKSUM, "no_checksum": ERR_NO_CHECKSUM}[error]
    return [f"{ERROR_PREFIX}{why}{last_line_no}", f"{RESEND}{last_line_no + 1}"]
