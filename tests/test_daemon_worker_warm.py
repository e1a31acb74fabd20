"""The analysis worker imports its libraries when it starts, not in its first job.

A worker starts while the daemon connects to the printer (and, in a burst, while the other
files are claimed), so what it imports then costs no job any time; what a first job imports
delays that job. The check runs in a fresh interpreter, as the worker does.
"""

from __future__ import annotations

import json
import subprocess
import sys

from gatekeeper.samples import write_samples

# libraries that cost a first job tenths of a second each to import
HEAVY = ("numpy", "scipy", "networkx", "manifold3d", "cc3d", "trimesh", "pydantic")

PROBE = """
import json, sys
from gatekeeper.daemon.worker import JudgeRequest, _warm_imports, judge
_warm_imports()
before = set(sys.modules)
decisions = []
for i, path in enumerate(sys.argv[2:]):
    request = JudgeRequest(i, "x", path, None, sys.argv[1] + f"/r{i}", cli_resolution={"layer_height_mm": 0.5, "xy_mm": 0.5},
                           max_workers=1)
    decisions.append(judge(request).decision)
print(json.dumps([decisions, sorted(set(sys.modules) - before)]))
"""


def test_a_first_job_imports_none_of_the_analysis_libraries(tmp_path):
    samples = write_samples(tmp_path / "samples", with_gcode=False)
    models = [str(p) for p in sorted(samples.values()) if p.suffix == ".stl"]
    out = subprocess.run([sys.executable, "-c", PROBE, str(tmp_path), *models], capture_output=True, text=True,
                         check=True).stdout
    decisions, imported = json.loads(out.splitlines()[-1])
    assert decisions and "failed" not in decisions  # the jobs were judged (a hold is a judgement)
    late = [m for m in imported if m.split(".")[0] in HEAVY]
    assert late == [], f"imported by the first job, not at the worker's start: {late[:10]}"
