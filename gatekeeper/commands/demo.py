"""`gatekeeper demo`: the whole product in one command, on sample jobs and the simulated printer.

A temporary queue, the three sample models of gatekeeper.samples dropped into incoming/
(the good bracket with its G-code, a leaky box, a block with an island), the daemon run
once against the simulated printer: each job is analysed, then released (streamed line by
line) or held (nothing sent but one M117 notice), and the reports are written.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from gatekeeper.port_defaults import SIM_PORT_PREFIX

__all__ = ["add_arguments", "run", "run_demo"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dir", metavar="DIR", help="where to make the queue (default: a new temporary folder)")
    parser.add_argument("--quiet", action="store_true", help="only the summary")


def run_demo(folder: Path, *, quiet: bool = False, printer_name: str = "demo"):
    """Run the demo in `folder`; returns (queue root, jobs, simulated printer or None)."""
    from gatekeeper.commands.watch import logging_to_stdout
    from gatekeeper.config import DaemonConfig, PrinterSettings, ResolutionSettings, WatchSettings
    from gatekeeper.daemon.queue import Queue
    from gatekeeper.daemon.service import Daemon
    from gatekeeper.samples import write_samples

    from gatekeeper.printer.simulator import open_printer

    # heating and moves run on the simulator's clock, here 1000x real time, so the demo takes seconds
    open_printer(printer_name, clock_speed=1000.0)
    root = folder / "queue"
    Queue(root).close()  # the folders, so the samples can be dropped before the daemon starts
    write_samples(root / "incoming")
    config = DaemonConfig(
        queue=root,
        printer=PrinterSettings(port=SIM_PORT_PREFIX + printer_name, name="simulated printer"),
        # coarse cells: the sample parts are a few cm, so the demo judges them in a fraction of a second
        resolution=ResolutionSettings(layer_height_mm=0.5, xy_mm=0.5),
        watch=WatchSettings(settle_s=0.0, pairing_wait_s=1.0, poll_s=0.05),
    )
    with logging_to_stdout(quiet):
        Daemon(config, once=True).run()
    queue = Queue(root, create=False)
    jobs = queue.jobs(transitions=True)
    queue.close()
    printer = None
    try:
        from gatekeeper.printer.simulator import get_printer

        printer = get_printer(printer_name)
    except (ImportError, KeyError, LookupError):
        pass
    return root, jobs, printer


def run(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    folder = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="gatekeeper-demo-"))
    folder.mkdir(parents=True, exist_ok=True)
    print(f"gatekeeper demo: a queue in {folder / 'queue'}, the simulated printer sim://demo")
    print("dropping good.stl + good.gcode (a bracket with a bore), leaky.stl (a box with an open top), "
          "island.stl (a block floating above another)\n")
    root, jobs, printer = run_demo(folder, quiet=args.quiet)
    print("\njobs:")
    for job in jobs:
        files = " + ".join(f.name for f in job.files if f.role != "duplicate")
        verdict = {"awaiting_clear": "RELEASED (printed; awaiting a clear bed)", "done": "RELEASED (printed)",
                   "released": "RELEASED (handed off)", "held": "HELD"}.get(job.state, job.state.upper())
        print(f"  {job.id}  {files:<24} {verdict}")
        if job.state == "held":
            for reason in job.reasons:
                print(f"       why: {reason}")
        elif job.last_acked:
            print(f"       the printer acknowledged {job.last_acked} of {job.lines_total} lines, the last a final M400")
        for kind, path in sorted(job.reports.items()):
            print(f"       {kind:<4} report: {root / path}")
    if printer is not None:
        print(f"\nprinter: executed {len(printer.executed)} commands; LCD messages: "
              + (", ".join(repr(m) for m in printer.lcd_messages) or "none"))
    print(f"\nfinished in {time.perf_counter() - start:.1f} s. Try: gatekeeper jobs list --queue {root}")
    failed = [job for job in jobs if job.state == "failed"]
    return 1 if failed else 0
