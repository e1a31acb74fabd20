"""`gatekeeper simulate`: a simulated Marlin-like printer on a pseudo-terminal, until stopped.

Prints the device path (one line on stdout), then serves it: any serial host program can open
the path, and every open is a board reset with a fresh banner (with --no-reset-on-open, or
--identity klipper, an open keeps the printer as it was). Ends on SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from gatekeeper.errors import GatekeeperError
from gatekeeper.port_defaults import BAUD
from gatekeeper.printer.sim.faults import FaultPlan
from gatekeeper.printer.sim.identities import IDENTITIES

# A pty has no line speed; the simulator holds each byte for the UART's time at this rate.
DEFAULT_BAUD = BAUD
# Per received line, on top of its transfer time: the firmware's parse and plan (a model
# parameter, not a measurement of any board).
DEFAULT_LINE_MS = 0.5


class SimulateError(GatekeeperError):
    """The simulator cannot start with these arguments."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--identity", choices=sorted(IDENTITIES), default="marlin",
                        help="firmware to behave like (default marlin: Marlin 2.1)")
    parser.add_argument("--faults", default="",
                        help="fault plan, e.g. corrupt:0.02,drop_ok:0.01,reset_at:500,disconnect_at:800,"
                             "fatal_at:300,garble_at:400,slow:0.05")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fault draws (default 0)")
    parser.add_argument("--baud", type=int, default=DEFAULT_BAUD,
                        help=f"line speed to throttle to, bits/s, 10 bits a byte (default {DEFAULT_BAUD}; 0 = none)")
    parser.add_argument("--line-ms", type=float, default=DEFAULT_LINE_MS,
                        help=f"processing time per received line in ms (default {DEFAULT_LINE_MS})")
    parser.add_argument("--clock", type=float, default=100.0,
                        help="simulated seconds per real second for heating and moves (default 100)")
    parser.add_argument("--resend-ok", action="store_true",
                        help="send an ok after each Resend, as Marlin 2.x firmware does")
    parser.add_argument("--advanced-ok", action="store_true",
                        help="answer ok N<line> P<planner> B<buffer> (Marlin's ADVANCED_OK)")
    parser.add_argument("--no-reset-on-open", dest="reset_on_open", action="store_false", default=None,
                        help="opening the device does not reboot the board (native-USB boards, Klipper): the state "
                             "and a running SD print survive a reconnect, and no banner is printed "
                             "(default: marlin and prusa reset on every open, klipper does not)")
    parser.add_argument("--sd", default=None, help="folder behind the SD card (default: a temporary folder)")
    parser.add_argument("--transcript", default=None, help="append every line received, as received, to this file")
    parser.add_argument("--link", default=None,
                        help="also keep a symlink at this path to the current device (it survives a disconnect fault)")


def run(args: argparse.Namespace) -> int:
    from gatekeeper.printer.simulator import VirtualPrinter, run_pty

    try:
        plan = FaultPlan.parse(args.faults)
    except GatekeeperError as exc:
        raise SimulateError(str(exc)) from None
    if args.baud < 0 or args.line_ms < 0 or args.clock <= 0:
        raise SimulateError("--baud and --line-ms must be >= 0 and --clock > 0")
    try:
        printer = VirtualPrinter(args.identity, plan, args.sd, args.clock, seed=args.seed,
                                 baud=args.baud or None, line_time_s=args.line_ms / 1000.0,
                                 ok_after_resend=args.resend_ok, transcript_path=args.transcript,
                                 advanced_ok=args.advanced_ok, reset_on_open=args.reset_on_open)
    except OSError as exc:
        raise SimulateError(f"{exc.filename or args.transcript or args.sd}: {exc.strerror}") from None

    stop = threading.Event()

    def _stop(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    def _announce(path: str) -> None:
        print(path, flush=True)

    run_pty(printer, link_path=args.link, on_new_device=_announce)
    print(f"gatekeeper simulate: {printer.identity.firmware_name} on the device above "
          f"(baud {args.baud or 'unthrottled'}, faults {str(plan) or 'none'}, "
          f"{'resets' if printer.reset_on_open else 'does not reset'} on open); stop with Ctrl-C",
          file=sys.stderr, flush=True)
    while not stop.wait(0.2):
        pass
    printer.pty_server.stop()
    printer.close()
    return 0
