"""How firmware reads a G-code command line: one reading for the checks, the stream and the simulator.

Pure functions, standard library only, so the analysis (gcode/checks.py through gcode/parse.py)
and the printer wing (printer/protocol.py, printer/link.py, printer/jobs.py, the simulator)
share it. The rules come from the firmwares' own parsers:

- Marlin 2 (MarlinFirmware/Marlin) Marlin/src/gcode/queue.cpp, ``process_stream_char``: a line
  ends at CR or LF; ``;`` starts a comment; with PAREN_COMMENTS ``(...)`` is dropped anywhere;
  ``\\`` escapes the next byte and is itself dropped; backspace erases the byte before it;
  bytes past MAX_CMD_SIZE - 1 are dropped. Marlin/src/gcode/parser.cpp, ``GCodeParser::parse``:
  spaces, then ``N<number> `` skipped, the letter in either case (GCODE_CASE_INSENSITIVE), spaces,
  then the number read as an integer, so ``M0500`` is M500 and ``M00997`` M997; ``.n`` a subcode.
  Marlin/src/feature/e_parser.h: M108/M112/M410 are acted on from the raw bytes of any line
  start, a CR included, before the queue sees the line.
- Prusa-Firmware (prusa3d/Prusa-Firmware) Firmware/cmdqueue.cpp, ``get_command``: CR or LF ends a
  line, a line is cut at MAX_CMD_SIZE - 1 and its rest becomes the next command, the *first*
  ``*`` ends the checksummed part. Firmware/Marlin_main.cpp, ``process_commands``: ``M117`` and
  ``PRUSA`` are looked for anywhere in the line, then the first ``G`` anywhere, then (before 3.9)
  the first ``M`` anywhere; spaces and tabs before the number; the number by strtol. Reading
  a file from its SD card, ``get_command`` also ends a line at ``#`` and ``:``.
- Klipper (Klipper3d/klipper) klippy/gcode.py, ``_process_commands``: the line upper-cased and
  split into letter runs and values; the command is the first run and its value as written (so
  ``M0500`` is no command there), extended commands (``SAVE_CONFIG``,
  ``SET_HEATER_TEMPERATURE HEATER=extruder TARGET=...``) by name.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = [
    "Word",
    "read_word",
    "other_readings",
    "klipper_command",
    "framing_problem",
    "placeholder",
    "max_command_length",
    "MAX_CMD_SIZE",
    "MAX_COMMAND_LENGTH",
    "MAX_READ_LENGTH",
]

# Marlin's and Prusa's MAX_CMD_SIZE: one command's input buffer, its terminating NUL included.
MAX_CMD_SIZE = 96
# The longest command the gatekeeper sends to Marlin, Prusa or an unknown firmware: a framed line
# "N<up to 7 digits> <command>*<cs>" must stay under MAX_CMD_SIZE (16 bytes of framing).
MAX_COMMAND_LENGTH = MAX_CMD_SIZE - 16
# The longest command line read at all (the parser reads no further, so a longer line could hide
# a word from the checks): the bound for Klipper, which has no such buffer. docs/security.md.
MAX_READ_LENGTH = 4096


@dataclass(frozen=True, slots=True)
class Word:
    """One command as a firmware reads it: `code` ("M500", "G1", "M862.3", "T0", "SAVE_CONFIG",
    "PRUSA") and `args`, the text after it (without a checksum)."""

    code: str
    args: str


# Marlin parser.cpp: [spaces] [N<number> ] letter [spaces] digits [.digits]; tabs are allowed
# here too (Prusa skips them), so this reading is never narrower than either firmware's.
_MARLIN_WORD = re.compile(r"[ \t]*(?:[Nn][ \t]*[-+]?\d+[ \t]*)?([A-Za-z])[ \t]*(\d+)(?:\.(\d+))?")
_PAREN = re.compile(r"\([^)]*(?:\)|$)")
_NEEDS_OTHERS = re.compile(r"[(\\:#]|PRUSA")  # a G or M line reads alike everywhere unless it holds these
_PRUSA_SD_BREAK = re.compile(r"[#:]")
_NUMBER_AFTER = re.compile(r"[ \t]*(\d+)")
_KLIPPER_ARGS = re.compile(r"([A-Z_]+|[A-Z*])")  # klippy/gcode.py args_r
_KLIPPER_NAME = re.compile(r"[A-Z][A-Z0-9_]*")  # what register_command accepts
_KLIPPER_PARAM = re.compile(r"([A-Za-z_]+)=(\S+)")
_PLACEHOLDER = re.compile(r"\{[^{}]*\}|\[[^\[\]]*\]|[{}\[\]]")  # a pair, else a lone one
_BRACES = re.compile(r"\{[^{}]*\}|[{}]")


def max_command_length(firmware: str | None) -> int:
    """The longest command line a firmware family ("marlin", "prusa", "klipper", "other", None)
    takes from the gatekeeper: MAX_READ_LENGTH for Klipper, MAX_COMMAND_LENGTH otherwise."""
    return MAX_READ_LENGTH if firmware == "klipper" else MAX_COMMAND_LENGTH


def _code(letter: str, number: str, sub: str | None) -> str:
    return f"{letter.upper()}{int(number)}" + (f".{int(sub)}" if sub is not None else "")


def read_word(command: str) -> Word | None:
    """Marlin's reading of one command line (its ``;`` comment already cut off).

    Parameters
    ----------
    command : str
        ``"N12 m0104 S215*93"``, ``"G1 X3"``, ``"M862.3 P \\"MK4\\""``.

    Returns
    -------
    Word or None
        The canonical code (upper case, no leading zeros: ``M104``) and the rest up to ``*``;
        None when the line does not start with a letter and a number. O(len(command)).

    >>> read_word("N7 m0104 S215*93")
    Word(code='M104', args='S215')
    """
    found = _MARLIN_WORD.match(command)
    if not found:
        return None
    rest = command[found.end():]
    star = rest.find("*")
    return Word(_code(*found.groups()), (rest if star < 0 else rest[:star]).strip())


def other_readings(command: str, primary: Word | None) -> list[Word]:
    """The commands other firmware builds may run for this line, beyond `primary` (`read_word`).

    Marlin built with PAREN_COMMENTS (``(x)M500``) or reading ``\\`` escapes (``M\\500``), Prusa's
    anywhere-in-the-line search (``PRUSA FR``; ``T0 M500`` and ``M104 S0 G1 X900`` before 3.9),
    what follows a ``#`` or ``:`` when Prusa prints from its SD card (``M117 a:M500``), Klipper's extended
    commands; ``SET_HEATER_TEMPERATURE`` reads as the M104 / M140 it amounts to. Only readings
    that differ from `primary` are returned; [] for a plain G or M line (the usual case: one
    regex search).
    """
    plain = primary is not None and (primary.code[0] == "G" or (primary.code[0] == "M" and "G" not in command))
    if plain and not _NEEDS_OTHERS.search(command):
        return []
    found: list[Word] = []
    for text in {command.replace("\\", ""), _PAREN.sub("", command), _PAREN.sub("", command.replace("\\", ""))}:
        found.append(read_word(text))
    found += _prusa_reading(command)
    found += [read_word(part) for part in _PRUSA_SD_BREAK.split(command)[1:]]
    found += _klipper_reading(command)
    out: list[Word] = []
    for word in found:
        if word is not None and word != primary and word not in out:
            out.append(word)
    return out


def _prusa_reading(command: str) -> list[Word]:
    if "M117" in command:
        return []  # shown on the LCD whatever else the line holds
    if "PRUSA" in command:
        return [Word("PRUSA", command.split("PRUSA", 1)[1].split("*", 1)[0].strip())]
    # the first G anywhere, else (before 3.9) the first M anywhere; strtod/strtol skip blanks
    letter = "G" if "G" in command else "M"
    at = command.find(letter)
    found = _NUMBER_AFTER.match(command, at + 1) if at >= 0 else None
    if not found:
        return []
    return [Word(f"{letter}{int(found.group(1))}", command[found.end():].split("*", 1)[0].strip())]


def klipper_command(command: str) -> str:
    """Klipper's command name for a line (``"M104"``, ``"M0500"``, ``"SAVE_CONFIG"``; "" for none)."""
    parts = _KLIPPER_ARGS.split(command.split(";", 1)[0].strip().upper())
    if "".join(parts[:2]) == "N":
        return "".join(parts[3:5]).strip()
    return "".join(parts[:3]).strip()


def _klipper_reading(command: str) -> list[Word]:
    name = klipper_command(command)
    if not _KLIPPER_NAME.fullmatch(name) or name[1:2].isdigit():
        return []  # no command, or a traditional code: Marlin's reading covers it (Klipper reads fewer spellings)
    args = command.split(None, 1)[1] if len(command.split(None, 1)) > 1 else ""
    if name == "SET_HEATER_TEMPERATURE":
        params = {k.upper(): v for k, v in _KLIPPER_PARAM.findall(args)}
        heater = params.get("HEATER", "").lower()
        code = "M104" if heater.startswith("extruder") else "M140" if heater == "heater_bed" else None
        if code is not None and "TARGET" in params:
            return [Word(code, f"S{params['TARGET']}")]
    return [Word(name, args.strip())]


def framing_problem(command: str) -> str | None:
    """Why a command line cannot go on the wire as one line the firmware reads as judged, or None.

    `command` is the line without its ``;`` comment and without its line ending. A ``*`` (the
    checksum mark: Prusa takes the first one, the link refuses it), a CR before more text (it
    ends the line in every firmware, and Marlin's emergency parser acts on what follows), a NUL
    (ends a C string), a backspace (Marlin erases the byte before it), any other control byte,
    or a byte that is not ASCII; or ``M110`` anywhere in the line (Marlin's get_serial_commands
    looks for it anywhere and takes the line's number from the ``N`` after it: the stream's
    numbering would break mid-job).

    >>> framing_problem("M117 a*b")
    "a '*' (the checksum mark) inside the command"
    """
    for at, ch in enumerate(command):
        o = ord(ch)
        if ch == "*":
            return "a '*' (the checksum mark) inside the command"
        if ch == "\r" and command[at + 1:].strip():
            return "a carriage return inside the command (the firmware ends the line there)"
        if (o < 32 and ch not in "\t\r") or o == 127:
            return f"a control byte 0x{o:02x} inside the command"
        if o > 127:
            return "a byte that is not ASCII inside the command"
    if "M110" in command:
        return "M110, which resets the firmware's line numbers (Marlin finds it anywhere in a line)"
    return None


def placeholder(command: str) -> str | None:
    """The first unsubstituted slicer placeholder (``{machine_depth}``, ``[first_layer_temperature]``)
    or lone brace/bracket in a command line (comment already cut off), or None.

    In a Klipper extended command only braces count: its values may be lists
    (``EXCLUDE_OBJECT_DEFINE NAME=a POLYGON=[[1,2],[3,4]]``, as slicers write it).
    """
    extended = read_word(command) is None and bool(_klipper_reading(command))
    found = (_BRACES if extended else _PLACEHOLDER).search(command)
    return found.group() if found else None
