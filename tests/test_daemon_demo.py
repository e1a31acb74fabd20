"""`gatekeeper demo`, the README's first command, run as a user would."""

from __future__ import annotations

import subprocess
import sys

from test_daemon_helpers import queue_jobs


def test_demo_judges_the_three_samples_and_writes_their_reports(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "gatekeeper", "demo", "--dir", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "Traceback" not in out + proc.stderr
    jobs = {job.name: job for job in queue_jobs(tmp_path / "queue")}
    assert {name: job.state for name, job in jobs.items()} == {
        "good": "awaiting_clear", "leaky": "held", "island": "held"}
    assert jobs["good"].last_acked == jobs["good"].lines_total > 1000
    assert "reaches the outside" in jobs["leaky"].reasons[0] and "mid-air" in jobs["island"].reasons[0]
    for job in jobs.values():
        assert (tmp_path / "queue" / job.reports["json"]).is_file()
        assert f"{job.id}  " in out and job.reasons[0] in out if job.reasons else True
    assert out.count("HELD") == 2 and "RELEASED (printed; awaiting a clear bed)" in out
    # two analyses run at once: the holds' notices come in the order the analyses end
    assert any(f"LCD messages: {order}" in out for order in ("'Held: leaky', 'Held: island'",
                                                             "'Held: island', 'Held: leaky'")), out
