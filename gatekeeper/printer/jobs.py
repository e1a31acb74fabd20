"""Printer-side job actions: release (stream, SD upload + start, handoff), hold notice.

The daemon decides; these functions only speak G-code over a PrinterLink. The rules they
keep:

- hold sends nothing of the job: exactly one ``M117 Held: <name>``, the name sanitised
  (printable ASCII, no ``;`` ``*`` or newline, so it can never smuggle G-code) and cut to the
  LCD width (20 characters on a 20x4 Marlin LCD);
- an SD release uploads the analysed file itself (M28 ... M29), checks the upload in the
  card's own listing (M20: the name, and the size the firmware recorded) and only then
  selects and starts it (M23 + M24) — a file that is not the one uploaded is never started;

Making a printer safe after a stream is printer/safety.py.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from threading import Event
from typing import TYPE_CHECKING, BinaryIO, Union

from gatekeeper.errors import GcodeError, PrinterError

if TYPE_CHECKING:
    from gatekeeper.printer.link import PrinterLink, StreamResult

__all__ = [
    "LCD_WIDTH",
    "sanitize_lcd_text",
    "lcd_notice",
    "make_sd_name",
    "check_sd_name",
    "parse_sd_listing",
    "parse_sd_status",
    "read_gcode_commands",
    "read_gcode_program",
    "iter_gcode_program",
    "scan_gcode",
    "file_line_of",
    "release_stream",
    "with_extra",
    "takes_m486",
    "release_sd",
    "list_sd",
    "hold_notice",
    "handoff_notice",
    "sd_printing",
]

LCD_WIDTH = 20  # characters per line of a 20x4 character LCD (Marlin's REPRAP_DISCOUNT_SMART_CONTROLLER)

# Characters a G-code line or the firmware's parser treats specially: ';' starts a comment,
# '*' a checksum, '(' ')' comments on some firmwares, '\\' escapes on Klipper; '"' quotes.
_LCD_FORBIDDEN = set(';*()"\\')
_SD_BASE_CHARS = re.compile(r"[^A-Z0-9_-]")
_SD_NAME = re.compile(r"^[A-Z0-9_-]{1,8}\.(GCO|G|GC)$")
_UPLOAD_FORBIDDEN = {"M28", "M29", "M30", "M23", "M24", "M32", "M33"}  # would end, nest or start an upload


# --- pure helpers ----------------------------------------------------------------------------

def sanitize_lcd_text(text: str, width: int = LCD_WIDTH) -> str:
    """Text that is safe as the argument of M117 and fits the LCD.

    Keeps printable ASCII (0x20-0x7e) except ``; * ( ) " \\``; every other character,
    newlines and tabs included, becomes a space; runs of spaces collapse; the result is
    stripped and cut to `width` characters. A G-code word in the name stays inert text:
    with no newline and no ``;`` it can only ever be part of the one M117 line.

    Examples
    --------
    >>> sanitize_lcd_text("bräcket;G28\\nM104 S250*12.stl")
    'br cket G28 M104 S25'
    """
    cleaned = "".join(c if 0x20 <= ord(c) <= 0x7E and c not in _LCD_FORBIDDEN else " " for c in str(text))
    return " ".join(cleaned.split())[: max(0, int(width))].rstrip()


def lcd_notice(prefix: str, job_name: str, width: int = LCD_WIDTH) -> str:
    """``"<prefix> <sanitised job name>"`` cut to the LCD width (the prefix is trusted text)."""
    name = sanitize_lcd_text(Path(str(job_name)).name if "/" in str(job_name) else job_name, width)
    return sanitize_lcd_text(f"{prefix} {name}", width)


def make_sd_name(job_name: str, taken: set[str] | frozenset[str] = frozenset(), ext: str = "GCO") -> str:
    """An 8.3 SD-card name for a job: upper case, [A-Z0-9_-], not in `taken` (case-insensitive).

    ``"My Bracket v2.gcode"`` -> ``"MYBRACKE.GCO"``; when taken, the base is cut to six and
    a two-digit counter appended (``"MYBRAC01.GCO"``). No ``~``: that is how long names'
    aliases are spelt, and one must never be mistaken for another file's alias.

    Raises
    ------
    PrinterError
        When all 100 numbered names are taken.
    """
    stem = Path(str(job_name)).stem if "." in str(job_name) else str(job_name)
    base = _SD_BASE_CHARS.sub("", stem.upper()) or "JOB"
    used = {name.upper() for name in taken}
    first = f"{base[:8]}.{ext}"
    if first not in used:
        return first
    for n in range(100):
        candidate = f"{base[:6]}{n:02d}.{ext}"
        if candidate not in used:
            return candidate
    raise PrinterError(f"no free 8.3 name for {job_name!r} on the SD card (100 numbered names taken)")


def check_sd_name(name: str) -> str:
    """Return `name` if it is a plain 8.3 G-code name (``ABCDEFGH.GCO``), else raise PrinterError."""
    if not _SD_NAME.match(name or ""):
        raise PrinterError(f"{name!r} is not an 8.3 SD name: up to 8 of A-Z 0-9 _ - then .GCO (make_sd_name makes one)")
    return name


def parse_sd_listing(lines: list[str]) -> dict[str, int | None]:
    """M20 reply -> {NAME: size in bytes or None}; names upper-cased, folders kept as paths.

    Marlin 2: ``Begin file list`` / ``NAME.GCO 1234`` (``M20 L``: a long name after the
    size) / ``End file list``; older builds and Prusa may list names without a size.
    """
    files: dict[str, int | None] = {}
    inside = False
    for line in lines:
        text = line.strip()
        if text == "Begin file list":
            inside = True
            continue
        if text == "End file list":
            break
        if not inside or not text:
            continue
        words = text.split()
        size = int(words[1]) if len(words) > 1 and words[1].isdigit() else None
        files[words[0].upper()] = size
    return files


_SD_STATUS = re.compile(r"SD printing byte\s+(\d+)\s*/\s*(\d+)")


def parse_sd_status(lines: list[str]) -> tuple[int, int] | None:
    """M27 reply -> (byte, size) while an SD file is open for printing, None when ``Not SD printing``."""
    for line in lines:
        match = _SD_STATUS.search(line)
        if match:
            return int(match.group(1)), int(match.group(2))
    return None


GcodeSource = Union[Path, str, BinaryIO]  # a file's path, or a binary file open on it (read from its start)


def read_gcode_commands(path: GcodeSource, *, max_length: int | None = None) -> list[str]:
    """The commands of a G-code file as they will be sent (see `read_gcode_program`)."""
    return read_gcode_program(path, max_length=max_length)[0]


def read_gcode_program(path: GcodeSource, *, max_length: int | None = None) -> tuple[list[str], list[int]]:
    """The commands of a G-code file as they will be sent, and the file line number of each.

    Comments are stripped and blank lines dropped, so command k (1-based) is file line
    ``file_lines[k - 1]``: what a person opens in an editor when told where a print stopped.

    The whole file is checked before anything is sent, so a bad line never leaves a job half
    printed: a line that is not ASCII, breaks the framing (gcode/words.framing_problem) or is
    longer than the firmware's limit raises. It holds the whole program; a stream reads the
    file as it goes (`iter_gcode_program`, `scan_gcode`).

    Raises
    ------
    GcodeError
        "path: line N: ..." when the file cannot be read, or a line is not ASCII, breaks the
        framing or is too long.
    """
    commands: list[str] = []
    file_lines: list[int] = []
    for number, command in iter_gcode_program(path, max_length=max_length):
        commands.append(command)
        file_lines.append(number)
    return commands, file_lines


def _shown(source: GcodeSource, name: str | None) -> str:
    """What errors call a G-code source: `name`, else its path."""
    if name:
        return name
    return str(source) if isinstance(source, (str, Path)) else str(getattr(source, "name", "<gcode>"))


@contextmanager
def _binary_lines(source: GcodeSource, name: str | None) -> Iterator[tuple[Iterator[bytes], str]]:
    """(the source's lines from its start, the name errors give it); a path is opened and closed here."""
    shown = _shown(source, name)
    if isinstance(source, (str, Path)):
        try:
            fh = open(source, "rb")
        except OSError as exc:
            raise GcodeError(f"cannot read: {exc.strerror or exc}", shown) from None
        with fh:
            yield fh, shown
        return
    source.seek(0)
    yield source, shown


def iter_gcode_program(source: GcodeSource, *, max_length: int | None = None,
                       name: str | None = None) -> Iterator[tuple[int, str]]:
    """(file line, command) for each command of a G-code file, read a line at a time (constant memory).

    A line that is not ASCII, breaks the framing or is longer than the firmware's limit raises
    GcodeError when it is reached; callers that must not stop half-way check the whole file
    first (`scan_gcode`).
    """
    from gatekeeper.gcode.words import MAX_COMMAND_LENGTH, framing_problem
    from gatekeeper.printer.protocol import strip_comment

    limit = MAX_COMMAND_LENGTH if max_length is None else max_length
    with _binary_lines(source, name) as (lines, shown):
        for number, raw in enumerate(lines, start=1):
            try:
                text = raw.decode("ascii")
            except UnicodeDecodeError:
                text = raw.decode("utf-8", "replace")
                if not strip_comment(text).isascii():
                    raise GcodeError(f"line {number}: a command holds a non-ASCII character", shown) from None
            command = strip_comment(text)
            if not command:
                continue
            why = framing_problem(command.rstrip("\r\n"))
            if why is not None:  # held at analysis too (gcode.framing); never half-streamed
                raise GcodeError(f"line {number}: {why}", shown)
            if len(command) > limit:
                raise GcodeError(f"line {number}: {len(command)} characters, the firmware takes at most {limit}", shown)
            yield number, command


def scan_gcode(source: GcodeSource, *, name: str | None = None, max_length: int | None = None) -> int:
    """Check a whole G-code file as `iter_gcode_program` reads it, holding none of it; returns its command count.

    Raises
    ------
    GcodeError
        As `iter_gcode_program`, before anything is sent.
    """
    return sum(1 for _ in iter_gcode_program(source, name=name, max_length=max_length))


# --- printer actions -------------------------------------------------------------------------

def release_stream(link: "PrinterLink", gcode_path: GcodeSource, *,
                   progress: Callable[[int, int, int], None] | None = None,
                   cancel: Event | None = None, finish_with_m400: bool = True,
                   name: str | None = None, extra: dict[int, list[str]] | None = None) -> "StreamResult":
    """Stream a G-code file over the link, one acknowledged line at a time, reading it as it goes.

    Parameters
    ----------
    gcode_path : path or binary file
        The G-code; the daemon passes its private, verified copy (daemon/job_bytes.py).
    finish_with_m400 : bool
        Append ``M400`` (wait for moves to finish): its ok is the moment the print is done.
    name : str or None
        What errors call the file (default: its path).
    extra : dict or None
        Commands to send after file line N (0: before the first), as `with_extra` merges them:
        the M486 cancels of a plate printed without some of its objects (gcode/objects.m486_plan).

    Returns
    -------
    StreamResult
        lines_acked counts the file's lines, the extra commands and the final M400; resends and recoveries.

    Raises
    ------
    GcodeError
        Before anything is sent, when the file cannot be read (the whole file is checked first).
    PrinterError
        A subclass with `.last_acked` (commands acknowledged) and `.file_line` (the file line
        of the last acknowledged command, 0 when none) when the printer failed mid-stream.
    """
    from gatekeeper.gcode.words import max_command_length
    from gatekeeper.printer.link import PrinterLinkError

    limit = max_command_length(link.firmware)  # Klipper takes longer lines (gcode/words.py)
    total = scan_gcode(gcode_path, name=name, max_length=limit) + (1 if finish_with_m400 else 0)
    total += sum(len(commands) for commands in (extra or {}).values())
    program = with_extra(iter_gcode_program(gcode_path, name=name, max_length=limit), extra)
    commands = (command for _number, command in program)
    if finish_with_m400:
        commands = itertools.chain(commands, ["M400"])
    try:
        return link.stream(commands, total=total, progress=progress, cancel=cancel)
    except PrinterLinkError as exc:
        exc.file_line = _file_line_at(gcode_path, exc.last_acked, name, limit, extra)
        raise


def with_extra(program: Iterable[tuple[int, str]], extra: dict[int, list[str]] | None) -> Iterator[tuple[int, str]]:
    """(file line, command) of `program` with ``extra[N]``'s commands after file line N (0: first).

    An extra command carries the file line it follows; those after the last command come last.
    """
    pending = sorted((extra or {}).items())
    at = 0
    for number, command in program:
        while at < len(pending) and pending[at][0] < number:
            yield from ((pending[at][0], c) for c in pending[at][1])
            at += 1
        yield number, command
    for line, commands in pending[at:]:
        yield from ((line, c) for c in commands)


def takes_m486(link: "PrinterLink") -> bool:
    """Does the firmware run M486 (cancel objects)? A bare ``M486`` changes nothing where it does;
    Marlin without CANCEL_OBJECTS, Prusa MK3S firmware and Klipper answer "Unknown ..." to it."""
    return not any("unknown" in line.lower() for line in link.command("M486"))


def _file_line_at(source: GcodeSource, acked: int, name: str | None, max_length: int | None = None,
                  extra: dict[int, list[str]] | None = None) -> int:
    """The file line of command number `acked`, read again from the file (nothing of it is kept)."""
    last = 0
    if acked <= 0:
        return 0
    program = with_extra(iter_gcode_program(source, name=name, max_length=max_length), extra)
    for count, (number, _command) in enumerate(program, start=1):
        last = number
        if count == acked:
            break
    return last


def file_line_of(file_lines: list[int], acked: int) -> int:
    """The file line of command number `acked` (1-based; 0 = none; past the file = its last line)."""
    if acked <= 0 or not file_lines:
        return 0
    return file_lines[min(acked, len(file_lines)) - 1]


def list_sd(link: "PrinterLink") -> dict[str, int | None]:
    """The SD card's files (M20): {NAME: size or None}."""
    return parse_sd_listing(link.command("M20"))


def release_sd(link: "PrinterLink", gcode_path: GcodeSource, sd_name: str, *,
               progress: Callable[[int, int, int], None] | None = None, name: str | None = None) -> None:
    """Upload the analysed G-code to the SD card, verify it there, then select and start it.

    Steps: M20 (the name must be free: an old file of that name could not be told from the
    upload), M28 NAME, the file's commands (written, not executed), M29, M20 (the name must
    be listed, with the size the firmware wrote when it reports one), M23 NAME (the size it
    opens must match), M24. Any mismatch stops before M24, and the damaged file is deleted
    (M30 NAME) when the link still works; the error says whether it was.

    Raises
    ------
    GcodeError
        Before anything is sent, when the file cannot be read or holds M28/M29/M23/M24-style
        commands that would end or nest the upload.
    PrinterError
        When the name is invalid or taken, the card refuses the file, or the check fails.
    """
    check_sd_name(sd_name)
    payload = count = 0
    for count, (_line, command) in enumerate(iter_gcode_program(gcode_path, name=name), start=1):
        if command.split()[0].upper() in _UPLOAD_FORBIDDEN:
            raise GcodeError(f"command {count} ({command.split()[0]}) would break an SD upload",
                             _shown(gcode_path, name))
        payload += len(command)
    # Marlin writes each line as command + "\r\n"; a firmware writing "\n" is accepted too.
    expected_sizes = {payload + 2 * count, payload + count}
    commands = (command for _line, command in iter_gcode_program(gcode_path, name=name))

    before = list_sd(link)
    if sd_name.upper() in before:
        raise PrinterError(f"{sd_name} already exists on the SD card; an upload under that name could not be verified")
    opened = link.command(f"M28 {sd_name}")
    if not any("Writing to file" in line for line in opened):
        raise PrinterError(f"the SD card refused {sd_name}: {_first_text(opened)}")
    try:
        _upload_and_start(link, commands, count, sd_name, expected_sizes, progress)
    except PrinterError as exc:
        # A damaged upload must not stay on the card: someone could pick it on the printer's
        # screen and print a truncated job. Deleting it needs a working link; the error says
        # which it was, and keeps its type (a disconnect is still a disconnect to the daemon).
        exc.problem = f"{exc.problem}; {_delete_damaged(link, sd_name)}"
        exc.args = (exc.problem if exc.path is None else f"{exc.path}: {exc.problem}",)
        raise


def _upload_and_start(link: "PrinterLink", commands: Iterator[str], count: int, sd_name: str,
                      expected_sizes: set[int], progress) -> None:
    """release_sd after M28 was accepted: the lines, M29, the checks, M23 and M24."""
    try:
        link.stream(commands, total=count, progress=progress)
    finally:
        # Close the file even when the upload failed, so the printer leaves write mode.
        saved = link.command("M29")
    if not any("Done saving" in line for line in saved):
        raise PrinterError(f"the SD card did not confirm saving {sd_name}: {_first_text(saved)}")

    listed = list_sd(link)
    if sd_name.upper() not in listed:
        raise PrinterError(f"{sd_name} is not in the SD listing after the upload; not started")
    size = listed[sd_name.upper()]
    if size is not None and size not in expected_sizes:
        raise PrinterError(f"{sd_name} on the SD card holds {size} bytes, the upload was "
                           f"{min(expected_sizes)}-{max(expected_sizes)}; not started")
    selected = link.command(f"M23 {sd_name}")
    opened_size = next((int(m.group(1)) for line in selected if (m := re.search(r"Size:\s*(\d+)", line))), None)
    if not any("File selected" in line or "File opened" in line for line in selected):
        raise PrinterError(f"the printer could not open {sd_name}: {_first_text(selected)}; not started")
    if opened_size is not None and opened_size not in expected_sizes:
        raise PrinterError(f"{sd_name} opened with {opened_size} bytes, not the {min(expected_sizes)} uploaded; not started")
    link.command("M24")


def _delete_damaged(link: "PrinterLink", sd_name: str) -> str:
    """Try M30 on a damaged upload; returns what happened, as the end of a sentence."""
    try:
        answer = link.command(f"M30 {sd_name}")
    except (PrinterError, OSError) as exc:  # the link is gone: the file stays until someone deletes it
        return f"it could not be deleted ({' '.join(str(exc).split())}): delete {sd_name} on the printer, do not print it"
    if any("File deleted" in line for line in answer):
        return "the damaged file was deleted from the SD card"
    return f"deleting it failed ({_first_text(answer)}): delete {sd_name} on the printer, do not print it"


def hold_notice(link: "PrinterLink", job_name: str, *, width: int = LCD_WIDTH) -> str:
    """Show ``Held: <name>`` on the printer's LCD: exactly one M117, nothing else. Returns the text."""
    text = lcd_notice("Held:", job_name, width)
    link.command(f"M117 {text}")
    return text


def handoff_notice(link: "PrinterLink", job_name: str, *, width: int = LCD_WIDTH) -> str:
    """Show ``Ready: <name>`` (released for another tool to print): one M117. Returns the text."""
    text = lcd_notice("Ready:", job_name, width)
    link.command(f"M117 {text}")
    return text


# Prusa MK3S M27 (Firmware/cardreader.cpp CardReader::getStatus) while paused: no byte counts,
# one of these lines instead; the print is held, not over.
_SD_HELD = ("SD print paused", "Print saved")


def sd_printing(link: "PrinterLink") -> bool:
    """True while the printer is printing (or paused in) an SD file.

    M27 shows ``SD printing byte a/b`` with a < b (Marlin, Klipper, Prusa), or, on a paused
    Prusa MK3S, ``SD print paused`` / ``Print saved``.
    """
    lines = link.command("M27")
    if any(line.strip() in _SD_HELD for line in lines):
        return True
    status = parse_sd_status(lines)
    return status is not None and status[0] < status[1]


def _first_text(lines: list[str]) -> str:
    text: Iterator[str] = (line.strip() for line in lines if line.strip() and line.strip() != "ok")
    return next(text, "no answer")
