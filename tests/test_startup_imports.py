"""What a plain `gatekeeper analyze --quiet` of a point cloud imports: only what the job needs.

Start-up is most of what a user waits for on a print host (docs/performance.md, start-up): each
module below costs from tens of milliseconds (scipy.sparse.csgraph) to half a second
(scipy.ndimage) and is not needed to judge a point cloud. A fresh interpreter runs the real
command and reports its sys.modules; nothing is timed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

# Not imported by a point-cloud run: each is needed only by another kind of job or output.
NOT_NEEDED = [
    "scipy",  # ndimage (0.45 s with numpy.f2py), sparse.csgraph: labelling is topology.labelling's
    "networkx",  # only for --graph, the HTML/PNG reports and the daemon's reports
    "numpy.f2py",
    "trimesh", "manifold3d",  # meshes and the reference check
    "ripser", "gatekeeper.topology.persistence",  # --homology ripser, --persistence
    "gatekeeper.models.densify", "gatekeeper.models.containment", "gatekeeper.reference",
    "gatekeeper.gcode", "gatekeeper.crosscheck",  # G-code jobs and pairs
    "gatekeeper.report", "PIL", "matplotlib",  # --report, --png
    "gatekeeper.daemon", "gatekeeper.printer", "gatekeeper.http", "gatekeeper.config",
    "aiohttp", "serial", "watchdog", "sqlite3", "asyncio",
]

PROBE = """
import json, os, sys
from gatekeeper.cli import main
code = main(sys.argv[1:])
sys.stdout.flush()
threads = len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else None
print("\\nMODULES " + json.dumps([code, sorted(sys.modules), threads]))
"""


def _run(*argv: str, env: dict | None = None) -> tuple[int, set[str], int | None]:
    """The exit code, the modules imported and the OS threads alive at the end of a fresh CLI run."""
    proc = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=120,
                          env=env)
    line = next((l for l in proc.stdout.splitlines() if l.startswith("MODULES ")), None)
    assert line is not None, proc.stdout[-2000:] + proc.stderr[-2000:]
    code, modules, threads = json.loads(line[len("MODULES "):])
    return code, set(modules), threads


def _modules_of(*argv: str) -> tuple[int, set[str]]:
    code, modules, _ = _run(*argv)
    return code, modules


def _imported(name: str, modules: set[str]) -> bool:
    return any(m == name or m.startswith(name + ".") for m in modules)


@pytest.fixture(scope="module")
def cloud(tmp_path_factory):
    """Points on the surface of a 20 mm box with an open top, as a point file."""
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 20, (6000, 3))
    side = rng.integers(0, 5, len(p))  # 0-3 the walls, 4 the floor
    axis, value = np.array([0, 0, 1, 1, 2])[side], np.array([0, 20, 0, 20, 0])[side]
    p[np.arange(len(p)), axis] = value
    path = tmp_path_factory.mktemp("cloud") / "box.xyz"
    np.savetxt(path, p, fmt="%.4f")
    return path


def test_a_point_cloud_run_imports_none_of_the_heavy_modules(cloud):
    code, modules = _modules_of("analyze", str(cloud), "--quiet")
    assert code in (0, 1)  # judged, released or held
    assert "gatekeeper.topology.pipeline" in modules and "cc3d" in modules  # the analysis did run
    assert [name for name in NOT_NEEDED if _imported(name, modules)] == []


def test_a_graph_asked_for_brings_networkx(cloud, tmp_path):
    """The probe sees imports: asking for the graphs does import networkx."""
    code, modules = _modules_of("analyze", str(cloud), "--quiet", "--graph", str(tmp_path / "g.json"))
    assert code in (0, 1) and _imported("networkx", modules)
    assert json.loads((tmp_path / "g.json").read_text())["filled"]["nodes"]


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads in /proc/self/task (Linux)")
def test_no_blas_thread_pool_unless_the_user_asks_for_one(cloud):
    """OpenBLAS's threads spin for ~0.1 s of CPU each as numpy loads: the CLI runs it on one thread
    (its products are 3 x 3), and a user's own OPENBLAS_NUM_THREADS still wins."""
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    code, _, threads = _run("analyze", str(cloud), "--quiet", env=env)
    assert code in (0, 1) and threads == 1  # the import prefetch thread is done too
    if min(os.cpu_count() or 1, len(os.sched_getaffinity(0))) >= 2:  # OpenBLAS starts no more threads than cores
        _, _, threads = _run("analyze", str(cloud), "--quiet", env={**env, "OPENBLAS_NUM_THREADS": "2"})
        assert threads == 2
