"""What `gatekeeper analyze` of a point cloud pays to import, stage by stage, and the whole paper job.

    python benchmarks/bench_startup.py [--repeat 5] [--dragon PATH [--before-src TREE]]

Each repeat is a fresh interpreter importing, in order, what a point-cloud analysis imports
(numpy, pydantic and its first model class, the result models, the rules, the loaders, the
topology, cc3d); every stage's CPU time (time.process_time, so other work on a shared machine
slows it less than the wall clock) is the best over the repeats. With --dragon (default
$GATEKEEPER_DRAGON), the whole paper-settings process (`python -m gatekeeper analyze DRAGON --up y
--scale-to-height 100 --layer-height 3.3 --xy-resolution 1.0 --points-only --json`), wall and CPU
(the child's own rusage), best and median; with --before-src, the same for another source tree
(e.g. `git archive <commit> | tar -x -C /tmp/before`), run alternately with this one, so before
and after share the machine's load. Every tree is byte-compiled first, as pip does on install.
bench_analysis.py has the figures against the baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_ARGS = ["--up", "y", "--scale-to-height", "100", "--layer-height", "3.3", "--xy-resolution", "1.0",
              "--points-only", "--json"]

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
import json, os, sys, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as gatekeeper.cli sets it before numpy loads
out, before = [], time.process_time()
for name, code in json.loads(sys.argv[1]):
    exec(code, {})
    now = time.process_time()
    out.append(now - before)
    before = now
print(json.dumps([out, len(sys.modules)]))
"""


def _byte_compile(tree: Path) -> None:
    import compileall

    compileall.compile_dir(str(tree / "gatekeeper"), quiet=1)


def _env(tree: Path) -> dict:
    """This interpreter's environment with `tree` first on the path and bytecode reading on
    (PYTHONSAFEPATH: `-m` and `-c` would put the working directory, maybe another tree, first)."""
    return {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "", "PYTHONSAFEPATH": "1"}


def measure(repeat: int) -> tuple[list[float], int]:
    """Best CPU seconds per stage over `repeat` fresh interpreters, and the modules they end with."""
    _byte_compile(ROOT)
    best: list[float] = [float("inf")] * len(STAGES)
    modules = 0
    for _ in range(repeat):
        done = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(STAGES)], capture_output=True, text=True,
                              check=True, env=_env(ROOT))
        times, modules = json.loads(done.stdout)
        best = [min(a, b) for a, b in zip(best, times)]
    return best, modules


def _process(tree: Path, dragon: str) -> tuple[float, float]:
    """(wall s, CPU s) of one paper-settings `gatekeeper analyze` of `tree`, output discarded."""
    argv = [sys.executable, "-m", "gatekeeper", "analyze", dragon, *PAPER_ARGS]
    out = os.open(os.devnull, os.O_WRONLY)
    try:
        t0 = time.perf_counter()
        pid = os.posix_spawn(argv[0], argv, _env(tree), file_actions=[(os.POSIX_SPAWN_DUP2, out, 1)])
        _, status, usage = os.wait4(pid, 0)
        wall = time.perf_counter() - t0
    finally:
        os.close(out)
    if os.waitstatus_to_exitcode(status) not in (0, 1):
        raise SystemExit(f"bench_startup: the analysis failed in {tree}: {' '.join(argv)}")
    return wall, usage.ru_utime + usage.ru_stime


def processes(trees: dict[str, Path], dragon: str, repeat: int) -> dict[str, list[tuple[float, float]]]:
    """Each tree's paper-settings process, `repeat` times, the trees alternating run by run."""
    for tree in trees.values():
        _byte_compile(tree)
    runs: dict[str, list] = {name: [] for name in trees}
    for _ in range(repeat):
        for name, tree in trees.items():
            runs[name].append(_process(tree, dragon))
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_startup", description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--dragon", default=os.environ.get("GATEKEEPER_DRAGON"),
                        help="the Stanford dragon (default $GATEKEEPER_DRAGON): also time the whole paper job")
    parser.add_argument("--before-src", type=Path, metavar="TREE",
                        help="another source tree whose paper job is timed alternately with this one")
    args = parser.parse_args(argv)
    if args.before_src is not None and not (args.before_src / "gatekeeper" / "__init__.py").is_file():
        parser.error(f"--before-src {args.before_src}: no gatekeeper package in it")
    if args.dragon is not None and not Path(args.dragon).is_file():
        parser.error(f"--dragon {args.dragon}: no such file")
    print(f"load average at the start: {open('/proc/loadavg').read().strip()}" if os.path.exists("/proc/loadavg")
          else f"load average at the start: {os.getloadavg()[0]:.2f}")
    best, modules = measure(args.repeat)
    for (name, _), t in zip(STAGES, best):
        print(f"{name:36s} {t * 1e3:7.1f} ms CPU")
    print(f"{'all imports':36s} {sum(best) * 1e3:7.1f} ms CPU, {modules} modules; best of {args.repeat}")
    if args.dragon:
        trees = {"before": args.before_src.resolve(), "this": ROOT} if args.before_src else {"this": ROOT}
        runs = processes(trees, str(Path(args.dragon).resolve()), args.repeat)
        print(f"paper-settings process (`gatekeeper analyze DRAGON {' '.join(PAPER_ARGS)}`), {args.repeat} runs each, "
              "alternating:")
        for name, results in runs.items():
            walls, cpus = [w for w, _ in results], [c for _, c in results]
            print(f"  {name:6s} {str(trees[name]):36s} wall best {min(walls):.3f} s, median {statistics.median(walls):.3f} s; "
                  f"CPU best {min(cpus):.3f} s, median {statistics.median(cpus):.3f} s")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
