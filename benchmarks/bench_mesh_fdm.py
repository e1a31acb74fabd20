"""The Stanford dragon's mesh at FDM settings, whole process, this tree against another, interleaved.

    python benchmarks/bench_mesh_fdm.py --dragon DRAGON [--before-src DIR] [--after-src DIR] [--repeat 5] [-- extra analyze args]

Runs `gatekeeper analyze DRAGON --up y --scale-to-height 100 --layer-height 0.2 --xy-resolution
0.4 --json --quiet` (issue 17: under 2 s) as fresh processes, alternating this tree and
`--before-src` (an unpacked checkout, e.g. `git archive COMMIT | tar -x -C DIR`; `--after-src`
another instead of this tree) so both see the same machine. Each run's wall time, CPU (user + system, the process and every process it reaped:
the forked layer parts and the reference check) and largest resident set (wait4's ru_maxrss,
the process and the descendants it reaped) are printed, with the best and median of each tree,
the ratio of the best walls, and /proc/loadavg before and after. The reports' JSON (timings
aside) must be the same: the run fails otherwise. Both trees are byte-compiled first.
`--kernels` also times, in one process per tree, the load's weld and the flatness check on the
dragon's mesh (best of 7, ms).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["--up", "y", "--scale-to-height", "100", "--layer-height", "0.2", "--xy-resolution", "0.4", "--json", "--quiet"]
TARGET_S = 2.0


def run_once(tree: Path, dragon: str, extra: list[str]) -> dict:
    """One `gatekeeper analyze` of `tree`: wall s, cpu s, peak MiB, the report (timings removed)."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="")
    with tempfile.TemporaryFile() as out:
        start = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "gatekeeper", "analyze", dragon, *ARGS, *extra],
                                env=env, stdout=out, stderr=subprocess.DEVNULL, cwd=str(tree))
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        report = json.loads(out.read().decode().replace(str(tree), "TREE"))  # the rule files' paths
    for key in ("timings_s", "gatekeeper_version"):
        report.pop(key, None)
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime, "peak_mib": usage.ru_maxrss / 1024,
            "exit": proc.returncode, "report": report}


KERNELS = """
import sys, time
from pathlib import Path
import numpy as np
from gatekeeper.models.load import _parse, load_model, weld_vertices
from gatekeeper.models.flatness import flat_problem
raw = _parse(Path(sys.argv[1]), 1 << 30, False)
v, f = np.asarray(raw.vertices, dtype=np.float64), np.asarray(raw.faces, dtype=np.int64)
model = load_model(sys.argv[1], up="y", scale_to_height_mm=100)
placed = model.vertices - model.vertices.min(axis=0)
def best(fn):
    times = []
    for _ in range(7):
        start = time.perf_counter(); fn(); times.append(time.perf_counter() - start)
    return 1000 * min(times)
print(f"weld_vertices {best(lambda: weld_vertices(v, f)):.1f} ms, flat_problem {best(lambda: flat_problem(placed, model.faces)):.1f} ms")
"""


def kernels(tree: Path, dragon: str) -> str:
    """The weld and flatness times of `tree` on the dragon, one line (KERNELS in a child)."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="")
    return subprocess.run([sys.executable, "-c", KERNELS, dragon], env=env, check=True, capture_output=True,
                          text=True, cwd=str(tree)).stdout.strip()


def _summary(runs: list[dict]) -> str:
    walls = [r["wall_s"] for r in runs]
    cpus = [r["cpu_s"] for r in runs]
    return (f"wall best {min(walls):.3f} s, median {statistics.median(walls):.3f} s "
            f"[{', '.join(f'{w:.2f}' for w in walls)}]; cpu median {statistics.median(cpus):.2f} s; "
            f"peak {max(r['peak_mib'] for r in runs):.0f} MiB")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dragon", default=os.environ.get("GATEKEEPER_DRAGON"), required="GATEKEEPER_DRAGON" not in os.environ)
    parser.add_argument("--before-src", type=Path, help="an unpacked checkout to compare with")
    parser.add_argument("--after-src", type=Path, help="an unpacked checkout instead of this tree")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--kernels", action="store_true", help="also time the weld and the flatness check")
    parser.add_argument("extra", nargs="*", help="more `gatekeeper analyze` arguments (after --)")
    args = parser.parse_args(argv)
    trees = {"this tree": ROOT if args.after_src is None else args.after_src.resolve()}
    if args.before_src is not None:
        trees = {"before": args.before_src.resolve(), **trees}
    for tree in trees.values():
        subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "gatekeeper")], check=True)
    print(f"loadavg before: {Path('/proc/loadavg').read_text().strip()}")
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    for _ in range(args.repeat):
        for name, tree in trees.items():
            runs[name].append(run_once(tree, args.dragon, args.extra))
    if args.kernels:
        for name, tree in trees.items():
            print(f"{name:10s} {kernels(tree, args.dragon)}")
    print(f"loadavg after:  {Path('/proc/loadavg').read_text().strip()}")
    reports = [r["report"] for rs in runs.values() for r in rs]
    same = all(r == reports[0] for r in reports)
    for name, rs in runs.items():
        print(f"{name:10s} {_summary(rs)}")
    best = {name: min(r["wall_s"] for r in rs) for name, rs in runs.items()}
    if "before" in best:
        print(f"best wall before / this tree: {best['before'] / best['this tree']:.2f}x")
    print(f"this tree, best wall {best['this tree']:.3f} s: target < {TARGET_S:g} s "
          f"{'met' if best['this tree'] < TARGET_S else 'missed'}; reports identical: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
