"""`gatekeeper printer info | print | clear`: talk to one printer directly.

info   what the printer reports about itself (M115, M503, M211, Prusa M862.x Q); exit 2 when the
       port cannot be opened or nothing answers.
print  stream a G-code file with a progress bar; exit 0 only when every line was acknowledged,
       1 when the printer failed (the message names the last acknowledged line), 2 when it
       could not connect or the file cannot be read.
clear  confirm the bed is clear after a print (delegates to the daemon's control module).

These open the port themselves, so they refuse while the daemon holds the printer (the lock).
"""

from __future__ import annotations

import argparse
import sys

from gatekeeper.commands.progress import ProgressBar
from gatekeeper.errors import GatekeeperError

from gatekeeper.port_defaults import BAUD, COMMAND_TIMEOUT_S, CONNECT_TIMEOUT_S

EXIT_OK, EXIT_FAILED, EXIT_ERROR = 0, 1, 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    info = sub.add_parser("info", help="print what the printer reports about itself")
    _port_arguments(info)
    info.add_argument("--json", action="store_true", help="print the PrinterInfo as JSON")

    send = sub.add_parser("print", help="stream a G-code file to the printer with a progress bar")
    _port_arguments(send)
    send.add_argument("file", metavar="FILE.gcode", help="the G-code file to print")
    send.add_argument("--no-progress", action="store_true", help="no progress bar, only the summary")

    clear = sub.add_parser("clear", help="confirm the bed is clear so the next job may start")
    clear.add_argument("--config", metavar="F", help="daemon config file (gatekeeper.toml)")
    clear.add_argument("--queue", metavar="DIR", help="queue folder")
    clear.add_argument("--reason", metavar="TEXT", help="recorded in the journal (who cleared it, what was seen)")


def _port_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", required=True, metavar="PORT",
                        help="serial device (prefer /dev/serial/by-id/...) or pyserial URL (sim://NAME)")
    parser.add_argument("--baud", type=int, default=BAUD, metavar="N", help=f"baud rate (default {BAUD})")
    parser.add_argument("--timeout", type=float, default=COMMAND_TIMEOUT_S, metavar="S",
                        help="seconds an ok may take before the link asks where the printer is "
                             f"(default {COMMAND_TIMEOUT_S:g}, as the daemon)")
    parser.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S, metavar="S",
                        help=f"seconds to wait for the board to boot and answer after opening (default {CONNECT_TIMEOUT_S:g})")


def run(args: argparse.Namespace) -> int:
    if args.action == "info":
        return _info(args)
    if args.action == "print":
        return _print(args)
    return _clear(args)


def _fail(message: str, code: int) -> int:
    print(f"gatekeeper printer: {message}", file=sys.stderr)
    return code


def _open(args: argparse.Namespace):
    from gatekeeper.printer.link import PrinterLink

    return PrinterLink.open(args.port, baud=args.baud, timeout_s=args.timeout, boot_timeout_s=args.connect_timeout)


def _info(args: argparse.Namespace) -> int:
    from gatekeeper.printer.link import PrinterLinkError
    from gatekeeper.printer.query import query_printer

    try:
        with _open(args) as link:
            info = query_printer(link)
    except (PrinterLinkError, GatekeeperError) as exc:
        return _fail(str(exc), EXIT_ERROR)
    if args.json:
        print(info.model_dump_json(indent=2))
        return EXIT_OK
    print(_describe(info))
    return EXIT_OK


def _describe(info) -> str:
    from gatekeeper.profile_selection import AUTO, choose_profile

    def origin(field: str) -> str:
        return f" ({info.sources[field]})" if field in info.sources else ""

    rows = [
        ("firmware", f"{info.firmware_name or '?'} {info.firmware_version or ''}".strip() + f"  [{info.firmware}]"),
        ("machine type", info.machine_type or "not reported"),
        ("extruders", str(info.extruder_count) if info.extruder_count is not None else "not reported"),
        ("uuid", (info.uuid or "not reported") + ("  (the build's default: not an identity)" if info.uuid_generic
                                                  else "")),
        ("build volume", (" x ".join(f"{v:g}" for v in info.build_volume_mm) + " mm" + origin("build_volume_mm"))
         if info.build_volume_mm else "not reported (the profile's is used)"),
        ("nozzle", f"{info.nozzle_diameter_mm:g} mm{origin('nozzle_diameter_mm')}" if info.nozzle_diameter_mm
         else "not reported (the profile's is used)"),
    ]
    if info.printer_model:
        rows.append(("printer model", f"{info.printer_model}{origin('printer_model')}"))
    choice = choose_profile(AUTO, info.model_dump())
    rows.append(("profile", f"{choice.name}  ({choice.source})"))
    if info.steps_per_mm:
        steps = " ".join(f"{axis}{value:g}" for axis, value in info.steps_per_mm.items())
        rows.append(("steps/mm", f"{steps}{origin('steps_per_mm')}  (recorded; a step is not print resolution)"))
    if info.soft_endstops is not None:
        soft = info.soft_endstops
        state = {True: "on", False: "off", None: "?"}[soft.enabled]
        span = ""
        if soft.min_mm and soft.max_mm:
            span = "  " + " ".join(f"{a}{lo:g}..{hi:g}" for a, lo, hi in zip("XYZ", soft.min_mm, soft.max_mm))
        rows.append(("soft endstops", f"{state}{span}  (M211; recorded, not the build volume)"))
    if info.capabilities:
        on = [name for name, value in info.capabilities.items() if value]
        rows.append(("capabilities", f"{len(on)} of {len(info.capabilities)}: {', '.join(on)}"))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _print(args: argparse.Namespace) -> int:
    from gatekeeper.printer.jobs import file_line_of, read_gcode_program
    from gatekeeper.printer.link import PrinterLinkError, PrinterUnavailable
    from gatekeeper.printer.safety import make_safe_and_confirm

    try:
        commands, file_lines = read_gcode_program(args.file)
    except GatekeeperError as exc:
        return _fail(str(exc), EXIT_ERROR)
    commands.append("M400")  # its ok is the moment the last move has finished
    try:
        link = _open(args)
    except PrinterUnavailable as exc:
        return _fail(f"could not connect: {exc}", EXIT_ERROR)
    except PrinterLinkError as exc:
        return _fail(f"could not connect: {exc}", EXIT_ERROR)
    bar = ProgressBar.for_stderr(unit="lines", delay_s=0.0)
    bar.enabled = bar.enabled and not args.no_progress
    with link:
        try:
            result = link.stream(commands, total=len(commands), progress=bar)
        except PrinterLinkError as exc:  # whatever stopped it: renumber, make safe, confirm (printer/safety.py)
            bar.close()
            where = file_line_of(file_lines, exc.last_acked)
            safe = make_safe_and_confirm(link).summary
            return _fail(f"printing {args.file} failed after line {exc.last_acked} of {len(commands)} was "
                         f"acknowledged (file line {where}): {exc}; {safe}", EXIT_FAILED)
        except KeyboardInterrupt:  # Ctrl-C: the stream stops where it is; the same
            bar.close()
            print(f"gatekeeper printer: interrupted; {make_safe_and_confirm(link).summary}", file=sys.stderr)
            return 130
        bar.close()
    print(f"printed {args.file}: {result.lines_acked}/{len(commands)} lines acknowledged in {result.seconds:.1f} s "
          f"(resends {result.resends}, recoveries {result.recoveries})")
    return EXIT_OK if result.lines_acked == len(commands) else EXIT_FAILED


def _clear(args: argparse.Namespace) -> int:
    try:
        from gatekeeper.daemon.control import clear_printer
    except ImportError:
        return _fail("clear needs the daemon's control module (gatekeeper.daemon.control), which is not in this "
                     "build yet", EXIT_ERROR)
    return int(clear_printer(args))
