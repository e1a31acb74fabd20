"""The daemon's memory estimate of an analysis against the peak it measures, file by file.

    python benchmarks/bench_analysis_memory.py FILE_OR_DIR... [--layer-height 0.05 --xy 0.05] [--every 1]

Each file (a folder: its model and G-code files) is judged by the worker's own `judge()` with
its three reports in a fresh process (`workers = 1`), as the daemon's worker would: the peak is
that process's ru_maxrss less its VmRSS after the worker's warm imports. The estimate is
`gatekeeper.daemon.analysis_memory.estimate_mb` for the same request, less BASE_MB. The
constants of analysis_memory.py were fitted on these figures (docs/daemon.md, "Memory").
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

__all__ = ["main"]

_CHILD = """
import json, resource, sys
from gatekeeper.daemon.worker import JudgeRequest, _warm_imports, judge
from gatekeeper.daemon.analysis_memory import proc_kb_field
_warm_imports()
idle = proc_kb_field("/proc/self/status", "VmRSS")
request = JudgeRequest(**json.loads(sys.argv[1]))
result = judge(request)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"idle": idle, "peak": peak, "decision": result.decision}))
"""


def _files(paths: list[Path]) -> list[Path]:
    from gatekeeper.daemon.service import role_of

    found = []
    for path in paths:
        found += sorted(p for p in path.iterdir() if role_of(p.name) in ("model", "gcode")) if path.is_dir() else [path]
    return found


def measure(path: Path, cli: dict, reports: Path) -> tuple[float, float, str]:
    """(MB above the idle worker, MB estimated above BASE_MB, decision) for one file."""
    from gatekeeper.daemon.analysis_memory import BASE_MB, estimate_mb
    from gatekeeper.daemon.service import role_of
    from gatekeeper.daemon.worker import JudgeRequest

    gcode = role_of(path.name) == "gcode"
    fields = dict(job_id=0, name=path.stem, model_path=None if gcode else str(path), gcode_path=str(path) if gcode else None,
                  reports_prefix=str(reports / path.name), cli_resolution=cli, workers=1)
    done = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(fields)], capture_output=True, text=True, check=True)
    answer = json.loads(done.stdout.strip().splitlines()[-1])
    return answer["peak"] - answer["idle"], estimate_mb(JudgeRequest(**fields)) - BASE_MB, answer["decision"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path)
    parser.add_argument("--layer-height", type=float)
    parser.add_argument("--xy", type=float)
    parser.add_argument("--every", type=int, default=1, help="only every Nth file (by name)")
    args = parser.parse_args(argv)
    cli = {k: v for k, v in (("layer_height_mm", args.layer_height), ("xy_mm", args.xy)) if v is not None}
    import tempfile

    with tempfile.TemporaryDirectory(prefix="gatekeeper-bench-memory-") as reports:
        print(f"{'file':44} {'decision':8} {'peak-idle MB':>12} {'estimate MB':>11} {'est/peak':>8}")
        for path in _files(args.paths)[::args.every]:
            try:
                peak, estimate, decision = measure(path, cli, Path(reports))
            except subprocess.CalledProcessError as exc:
                print(f"{path.name[:44]:44} the measuring process failed: {exc.stderr.strip().splitlines()[-1:]}")
                continue
            print(f"{path.name[:44]:44} {decision:8} {peak:12.0f} {estimate:11.0f} {estimate / max(peak, 1):8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
