"""What `gatekeeper analyze` of a point cloud pays to import, stage by stage, in CPU time.

    python benchmarks/bench_startup.py [--repeat 5]

Each repeat is a fresh interpreter importing, in order, what a point-cloud analysis imports
(numpy, pydantic and its first model class, the result models, the rules, the loaders, the
topology, cc3d); every stage's CPU time (time.process_time, so other work on a shared machine
slows it less than the wall clock) is the best over the repeats. The checkout is byte-compiled
first, as pip does on install. Whole-process figures are bench_analysis.py's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

STAGES = [
    ("numpy", "import numpy"),
    ("pydantic, its first model", "import pydantic\nclass _M(pydantic.BaseModel):\n    x: int = 0"),
    ("gatekeeper.results", "import gatekeeper.results"),
    ("gatekeeper.profile, rules, judge", "import gatekeeper.profile, gatekeeper.rules, gatekeeper.judge"),
    ("commands.analyze, analysis", "import gatekeeper.commands.analyze, gatekeeper.analysis"),
    ("models.load, formats.ply", "import gatekeeper.models.load, gatekeeper.models.formats.ply"),
    ("topology.pipeline, parallel", "import gatekeeper.topology.pipeline, gatekeeper.topology.parallel"),
    ("cc3d", "import cc3d"),
]

_CHILD = """
import json, sys, time
out, before = [], time.process_time()
for name, code in json.loads(sys.argv[1]):
    exec(code, {})
    now = time.process_time()
    out.append(now - before)
    before = now
print(json.dumps([out, len(sys.modules)]))
"""


def measure(repeat: int) -> tuple[list[float], int]:
    """Best CPU seconds per stage over `repeat` fresh interpreters, and the modules they end with."""
    import compileall
    import importlib.util

    spec = importlib.util.find_spec("gatekeeper")
    for folder in spec.submodule_search_locations or []:
        compileall.compile_dir(folder, quiet=1)
    best: list[float] = [float("inf")] * len(STAGES)
    modules = 0
    for _ in range(repeat):
        done = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(STAGES)], capture_output=True, text=True,
                              check=True)
        times, modules = json.loads(done.stdout)
        best = [min(a, b) for a, b in zip(best, times)]
    return best, modules


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_startup", description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    best, modules = measure(args.repeat)
    for (name, _), t in zip(STAGES, best):
        print(f"{name:36s} {t * 1e3:7.1f} ms CPU")
    print(f"{'all imports':36s} {sum(best) * 1e3:7.1f} ms CPU, {modules} modules; best of {args.repeat}, "
          f"load average {load:.2f} -> {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
