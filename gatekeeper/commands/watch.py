"""`gatekeeper watch`: run the daemon on a queue folder (see gatekeeper.daemon.service)."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys

__all__ = ["add_arguments", "run", "logging_to_stdout"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="daemon config (TOML); flags below override it")
    parser.add_argument("--queue", metavar="DIR", help="queue folder (default ./queue)")
    parser.add_argument("--port", metavar="URL",
                        help="printer port: a device (/dev/ttyACM0), a pyserial URL, or sim:// for the simulator")
    parser.add_argument("--profile", metavar="NAME", help="printer profile name or TOML file")
    parser.add_argument("--rules", metavar="FILE", action="append", help="rule file (repeatable)")
    parser.add_argument("--http", metavar="HOST:PORT",
                        help="serve the web page and API (docs/http.md); the host defaults to 127.0.0.1")
    parser.add_argument("--once", action="store_true",
                        help="process what is in incoming/ and exit when the queue is idle")
    parser.add_argument("--quiet", action="store_true", help="log warnings and errors only")


class _StdoutHandler(logging.StreamHandler):
    """Writes to whatever sys.stdout is at the time (a replaced or captured stdout included)."""

    @property
    def stream(self):
        return sys.stdout

    @stream.setter
    def stream(self, _value) -> None:
        pass


@contextlib.contextmanager
def logging_to_stdout(quiet: bool = False):
    """One line per event on stdout while the command runs (journald adds the time under systemd).

    The handler and level are removed again afterwards, so running a command in-process (tests,
    the demo) leaves the `gatekeeper` loggers as it found them.
    """
    handler = _StdoutHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s %(message)s" if not sys.stdout.isatty()
                                           else "%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
    logger = logging.getLogger("gatekeeper")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING if quiet else logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def run(args: argparse.Namespace) -> int:
    from gatekeeper.config import load_config
    from gatekeeper.daemon.service import Daemon

    config = load_config(args.config, {"queue": args.queue, "port": args.port, "profile": args.profile,
                                       "rules": args.rules, "http": args.http})
    with logging_to_stdout(args.quiet):
        daemon = Daemon(config, once=args.once)  # ConfigError without a port: exit 2 with the message
        return daemon.run()
