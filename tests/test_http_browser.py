"""The web page in a real headless Chromium against a daemon on the simulated printer.

Log in with a key, drop a model onto the page, see it appear and be held without a reload (the
event stream), open its page with the report embedded, type a reason, click Release: the
journal records the release by that key. A job whose name is markup shows as text. Screenshots
of the queue and a job at desktop and phone widths go to test-artifacts/.
"""

from __future__ import annotations

import base64
import io

import pytest

from gatekeeper.samples import leaky_box
from http_helpers import web_daemon, wait_long
from test_daemon_helpers import drop, queue_jobs
from test_report_browser import ARTIFACTS, Browser, browser  # noqa: F401 - browser is the fixture

pytestmark = pytest.mark.browser

MARKUP_NAME = "<img src=x onerror=window.__pwned=1>"


def _stl(mesh) -> bytes:
    out = io.BytesIO()
    mesh.export(out, file_type="stl")
    return out.getvalue()


def _goto(browser: Browser, url: str, width: int = 1280, height: int = 900, *, mobile: bool = False) -> None:
    browser.call("Emulation.setDeviceMetricsOverride", session=True, width=width, height=height,
                 deviceScaleFactor=2 if mobile else 1, mobile=mobile)
    mark = len(browser.events)
    browser.call("Page.navigate", session=True, url=url)
    browser.wait_event("Page.loadEventFired", since=mark)
    wait_long(lambda: browser.js("(document.body && document.body.dataset.ready === '1')"), what="the page to load its data")


def _click(browser: Browser, selector: str) -> None:
    """A real mouse click in the middle of the element (scrolled into view first)."""
    rect = browser.js(f"""(function () {{ var e = document.querySelector({selector!r}); e.scrollIntoView({{block: 'center'}});
        var r = e.getBoundingClientRect(); return {{x: r.left + r.width / 2, y: r.top + r.height / 2}}; }})()""")
    browser.click(rect["x"], rect["y"])


def _type(browser: Browser, selector: str, text: str) -> None:
    _click(browser, selector)
    browser.call("Input.insertText", session=True, text=text)


def _shot(browser: Browser, path, width: int, height: int, *, mobile: bool = False) -> None:
    """A screenshot of a viewport this size: the report's frame runs out of process (it is sandboxed), and
    headless Chromium leaves such frames blank in captureBeyondViewport shots."""
    browser.call("Emulation.setDeviceMetricsOverride", session=True, width=width, height=height,
                 deviceScaleFactor=2 if mobile else 1, mobile=mobile)
    browser.js("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
    data = browser.call("Page.captureScreenshot", session=True, format="png")["data"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(base64.b64decode(data))


def _report_frame_runs(browser: Browser) -> bool:
    """The embedded report loaded in its own (sandboxed) frame and its script ran."""
    frame = wait_long(lambda: next((t for t in browser.call("Target.getTargets")["targetInfos"]
                                   if t["type"] == "iframe" and "/reports/" in t["url"]), None), what="the report frame")
    session = browser.call("Target.attachToTarget", targetId=frame["targetId"], flatten=True)["sessionId"]
    page, browser.session = browser.session, session
    try:
        return wait_long(lambda: browser.js("typeof gatekeeperReport === 'object' && document.title.startsWith('HOLD') "
                                           "&& document.readyState === 'complete'"), what="the report's script")
    finally:
        browser.session = page


def _row_state(browser: Browser, name: str):
    return browser.js(f"""(function () {{ for (const row of document.querySelectorAll('#jobs tbody tr')) {{
        if (row.querySelector('a').textContent === {name!r}) return row.querySelector('.state').textContent; }}
        return null; }})()""")


def test_drop_hold_and_release_by_click(browser, tmp_path):
    root = tmp_path / "queue"
    with web_daemon(root) as (running, base, key):
        drop(root, f"{MARKUP_NAME}.stl", _stl(leaky_box()))  # dropped in the folder: uploads refuse such names
        wait_long(lambda: any(j.decision for j in queue_jobs(root)), what="the markup-named job judged")
        mark = len(browser.events)
        _goto(browser, base + "/")
        assert browser.js("document.getElementById('login').hidden") is False
        _type(browser, "#login-key", key)
        _click(browser, "#login button")
        wait_long(lambda: browser.js("document.getElementById('who').textContent") == "key alice", what="the login")
        browser.js("window.__sameDocument = 1")
        data = base64.b64encode(_stl(leaky_box(size_mm=(24.0, 18.0, 12.0)))).decode()
        browser.js(f"""(function () {{ const bytes = Uint8Array.from(atob({data!r}), c => c.charCodeAt(0));
            const transfer = new DataTransfer(); transfer.items.add(new File([bytes], 'box.stl'));
            const zone = document.getElementById('dropzone');
            zone.dispatchEvent(new DragEvent('dragover', {{dataTransfer: transfer, bubbles: true, cancelable: true}}));
            zone.dispatchEvent(new DragEvent('drop', {{dataTransfer: transfer, bubbles: true, cancelable: true}}));
            }})()""")
        wait_long(lambda: _row_state(browser, "box") == "held", what="the dropped box held on the page")
        assert browser.js("window.__sameDocument") == 1  # shown by the event stream, not a reload
        assert _row_state(browser, MARKUP_NAME) is not None  # the markup name is a link's text
        assert browser.js("window.__pwned === undefined && document.querySelectorAll('#jobs img[src=x]').length === 0")
        assert browser.js("document.querySelector('#jobs tbody tr img') !== null")  # the report's PNG thumbnail
        browser.screenshot(ARTIFACTS / "http-queue-desktop.png")
        _goto(browser, base + "/", 390, 844, mobile=True)
        browser.screenshot(ARTIFACTS / "http-queue-phone.png")
        _goto(browser, base + "/")
        box = next(j for j in queue_jobs(root) if j.name == "box")
        _click(browser, f'#jobs tr[data-job="{box.id}"] a')
        wait_long(lambda: browser.js(f"location.pathname === '/jobs/{box.id}' && (document.body && document.body.dataset.ready === '1')"),
                 what="the job page")
        assert browser.js("document.getElementById('report').getAttribute('src')").startswith("/reports/")
        assert _report_frame_runs(browser)
        assert "held" in browser.js("document.getElementById('job-title').textContent")
        _type(browser, "#reason", "the open top is the design")
        _click(browser, 'button[data-action="release"]')
        job = wait_long(lambda: (j := next(j for j in queue_jobs(root) if j.name == "box")).state != "held" and j,
                       what="the release in the journal")
        entered = [t for t in job.transitions if t.to_state == "ready"][-1]
        assert entered.actor == "key alice" and entered.reason == "released by a person: the open top is the design"
        wait_long(lambda: "key alice" in browser.js("document.getElementById('transitions').textContent"),
                 what="the page to show who released it")
        _goto(browser, f"{base}/jobs/{box.id}", 1280, 1500)
        assert _report_frame_runs(browser)
        _shot(browser, ARTIFACTS / "http-job-desktop.png", 1280, 1500)
        _goto(browser, f"{base}/jobs/{box.id}", 390, 1400, mobile=True)
        assert _report_frame_runs(browser)
        _shot(browser, ARTIFACTS / "http-job-phone.png", 390, 1400, mobile=True)
        assert browser.problems(mark) == []
