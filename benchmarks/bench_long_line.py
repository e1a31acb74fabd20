"""One G-code command line of N characters: what it costs to judge (issue 12, item 8).

    python benchmarks/bench_long_line.py [--sizes 400000 1600000 10000000]

Writes, for each size and shape, a small job whose third line is N characters long, and times
`check_gcode` on it (one streaming parse: the moves, the checks and the line scan). On ccead3a
the cost grew as N squared (a 0.4 MB line of letters took 3 to 10 s, a 10 MB one over 300 s);
a line over 4096 characters is now read by its head only and held for its length.
Take the bench lock and quote the load average with any figure (docs/security.md).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from gatekeeper.gcode.checks import check_gcode
from gatekeeper.profile import load_profile

SHAPES = {
    "letters": lambda n: "G1 " + "X" * n,  # word letters without numbers (was the quadratic case)
    "words": lambda n: "G1" + " X1" * (n // 3),
    "message": lambda n: "M117 " + "a" * n,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[400_000, 1_600_000, 10_000_000])
    args = parser.parse_args()
    profile = load_profile("creality-ender3-v2")
    print(f"load average {open('/proc/loadavg').read().split()[0]}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in SHAPES.items():
            for n in args.sizes:
                path = os.path.join(tmp, f"{name}-{n}.gcode")
                with open(path, "w") as fh:
                    fh.write("G28\nM104 S200\n" + make(n) + "\nG1 X1 Y1 E1\nM104 S0\nM84\n")
                start = time.perf_counter()
                held = [r.sentence for r in check_gcode(path, profile=profile) if not r.passed]
                seconds = time.perf_counter() - start
                print(f"{name:8s} {n:>10d} characters: {seconds:6.2f} s; held: {held[0] if held else 'no'}")


if __name__ == "__main__":
    main()
