"""The `gatekeeper` command line: a thin argparse front that imports only the subcommand it runs.

Each subcommand lives in gatekeeper/commands/<name>.py with two functions:
``add_arguments(parser)`` and ``run(args) -> int``. Importing numpy, scipy and trimesh costs
about half a second on a Raspberry-Pi-class host, so `gatekeeper printer info` must not pay
for the topology stack: the subcommand module is imported only once it has been chosen.

Exit codes, for every subcommand: 0 = released / success, 1 = held / the printer failed,
2 = an error in the input or the arguments (a one-line message on stderr, never a traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from gatekeeper import __version__
from gatekeeper.errors import GatekeeperError

__all__ = ["main", "entry", "COMMANDS"]

# name -> (module, one-line help); the order is the order of `gatekeeper --help`.
COMMANDS: dict[str, tuple[str, str]] = {
    "analyze": ("gatekeeper.commands.analyze", "analyse a model or G-code file and print the verdict"),
    "watch": ("gatekeeper.commands.watch", "run the daemon: watch a queue folder, judge each job, release or hold it"),
    "jobs": ("gatekeeper.commands.jobs", "list, show, release, hold, retry, cancel or remove queued jobs; stats: held and would-hold rates"),
    "queue": ("gatekeeper.commands.queue", "pause or start the queue"),
    "printer": ("gatekeeper.commands.printer", "talk to a printer: info, print a G-code file, clear the bed"),
    "simulate": ("gatekeeper.commands.simulate", "run a simulated Marlin-like printer on a pseudo-terminal"),
    "http": ("gatekeeper.commands.http", "the web page and API: make, list or remove named API keys"),
    "demo": ("gatekeeper.commands.demo", "the embedded default: a sample queue judged against the simulated printer"),
    "bench": ("gatekeeper.commands.bench", "measure load and analysis speed against baselines"),
}

EXIT_OK, EXIT_HOLD, EXIT_ERROR = 0, 1, 2
EXIT_SIGPIPE = 128 + 13  # what `cat` and `grep` report when the reader of their output left


def _reader_went_away() -> int:
    # `gatekeeper jobs list | head`: the reader closed stdout. Not an error worth a message;
    # stdout now points at /dev/null so the interpreter's final flush cannot raise again.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return EXIT_SIGPIPE


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gatekeeper",
        description="Judge 3D print jobs by the topology of what will be printed, before the printer sees them.",
        epilog="exit codes: 0 release/success, 1 hold/printer failure, 2 bad input or arguments",
    )
    parser.add_argument("--version", action="version", version=f"gatekeeper {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def entry() -> int:
    """The `gatekeeper` console script and `python -m gatekeeper`: `main`, then an exit without the
    interpreter's last garbage collections.

    The process ends here, so its objects need not be traversed once more: freezing them (gc.freeze)
    takes ~50 ms of CPU off the exit of an analysis (docs/performance.md, start-up). Objects outside
    reference cycles are still freed as the modules are cleared; stdout and stderr are still flushed.
    """
    import gc

    code = main()
    gc.freeze()
    return code


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand and return its exit code."""
    # Before anything imports numpy: OpenBLAS would start a thread per core that spins, ~0.1-0.2 s
    # of CPU per process, for matrix products that are 3 x 3 here (docs/performance.md, start-up).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        parser = _top_parser()
        if not argv:
            parser.print_help(sys.stderr)
            return EXIT_ERROR
        parser.parse_args(argv)  # --help / --version exit here; an unknown command exits 2
        return EXIT_ERROR
    name = argv[0]
    module_name, help_text = COMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            print(f"gatekeeper {name}: this command is not available in this build", file=sys.stderr)
            return EXIT_ERROR
        raise
    parser = argparse.ArgumentParser(prog=f"gatekeeper {name}", description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    try:
        code = int(module.run(args))
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except BrokenPipeError:
        return _reader_went_away()
    except GatekeeperError as exc:
        print(f"gatekeeper {name}: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"gatekeeper {name}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a bug must not look like a crash to a queue operator
        # A GatekeeperError is the user's to fix; anything else is ours. Either way the user
        # gets one line; GATEKEEPER_DEBUG=1 shows the traceback for a bug report.
        if os.environ.get("GATEKEEPER_DEBUG"):
            raise
        where = ""
        tb = exc.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        if tb is not None:
            where = f" at {os.path.basename(tb.tb_frame.f_code.co_filename)}:{tb.tb_lineno}"
        print(f"gatekeeper {name}: internal error{where}: {type(exc).__name__}: {' '.join(str(exc).split())} "
              f"(set GATEKEEPER_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_ERROR
