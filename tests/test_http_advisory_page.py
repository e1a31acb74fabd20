"""The web page in headless Chromium shows what advisory mode released that enforce mode would hold.

The leaky box made in code (gatekeeper.samples), a model alone: advisory mode hands it off, and the
queue table's decision reads "release (would hold)" beside the would-hold sentence, and the job's
page says it too.
"""

from __future__ import annotations

import io

import pytest

from gatekeeper.config import PolicySettings
from gatekeeper.samples import leaky_box
from http_helpers import wait_long, web_daemon
from test_daemon_helpers import drop, queue_jobs
from test_http_browser import _goto
from test_report_browser import browser  # noqa: F401 - browser is the fixture

pytestmark = pytest.mark.browser


def _stl(mesh) -> bytes:
    out = io.BytesIO()
    mesh.export(out, file_type="stl")
    return out.getvalue()


def test_the_queue_and_the_job_page_show_the_would_hold(browser, tmp_path):
    root = tmp_path / "queue"
    with web_daemon(root, policy=PolicySettings(mode="advisory")) as (running, base, key):
        drop(root, "open box.stl", _stl(leaky_box()))
        job = wait_long(lambda: next((j for j in queue_jobs(root) if j.state == "released"), None),
                        what="the leaky box released by advisory mode")
        line = f"advisory mode: this job would have been held: {job.would_hold[0]}"
        assert job.would_hold[0].startswith("watertight: ")
        _goto(browser, base + "/")
        cells = wait_long(lambda: browser.js("""(function () { const row = document.querySelector('#jobs tbody tr');
            return row && Array.from(row.querySelectorAll('td')).map(td => td.textContent); })()"""),
                          what="the queue table")
        assert cells[2] == "release (would hold)" and cells[3] == line, cells
        _goto(browser, f"{base}/jobs/{job.id}")
        reason = wait_long(lambda: browser.js("document.getElementById('job-reason').textContent"), what="the job page")
        assert line in reason and "handed off" in reason, reason
