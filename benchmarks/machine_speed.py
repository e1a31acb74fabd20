"""How fast this machine is right now: the same fixed work, timed, to set beside absolute figures.

    python benchmarks/machine_speed.py [--repeat 3]

A shared virtual machine's speed drifts with its neighbours' load, which /proc/loadavg does
not show: the same process can take 1.3-1.7x longer an hour later. Ratios measured in one run
(before/after, baseline) do not move with it; absolute wall times do. Quote this line beside
them. Prints the best of --repeat for a pure-Python loop and a numpy loop (seconds).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def python_loop() -> float:
    t0 = time.perf_counter()
    total = 0
    for i in range(10_000_000):
        total += i * i
    return time.perf_counter() - t0


def numpy_loop() -> float:
    a = np.random.default_rng(0).random(2_000_000)
    t0 = time.perf_counter()
    for _ in range(50):
        a = np.sqrt(a * 1.0001 + 0.5)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    py = min(python_loop() for _ in range(args.repeat))
    nps = min(numpy_loop() for _ in range(args.repeat))
    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    print(f"machine speed: python loop {py:.2f} s, numpy loop {nps:.2f} s (best of {args.repeat}; load {load})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
