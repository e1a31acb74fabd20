"""The HTML report in a real headless Chromium (Debian's chromium, which .ci/run installs).

The browser is driven over the DevTools protocol on a pipe (--remote-debugging-pipe: JSON
messages separated by NUL on fds 3 and 4), so there is no port to collide with other test
runs and no extra dependency. Checked: the page renders with no console error, no script
exception and no blocked load; a real mouse click on a node of the filled graph changes the
slice view (its layer and its pixels); dragging the 3D view rotates it; a model named like a
script tag runs no script. Screenshots are kept under test-artifacts/.
"""

from __future__ import annotations

import base64
import fcntl
import hashlib
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from gatekeeper.analysis import analyze_model
from gatekeeper.judge import judge_outcome
from gatekeeper.models.model import LoadedModel
from gatekeeper.report.html import write_html
from gatekeeper.results import Resolution
from programs import require_program

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"


def _chromium() -> str:
    return require_program("chromium", "chromium-browser", "google-chrome", package="chromium")


class Browser:
    """A headless Chromium and one page, spoken to over the DevTools pipe."""

    def __init__(self, timeout_s: float = 60.0):
        self.timeout_s = timeout_s
        self.profile = tempfile.mkdtemp(prefix="gk-chromium-")
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # the child's ends move to fds >= 10 first, so that neither can be 3 or 4 itself (bash's
        # "3<&3 3<&-" would close the pipe it just set up)
        to_browser_r, from_browser_w = (self._high(to_browser_r), self._high(from_browser_w))
        args = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run", "--no-default-browser-check",
                "--disable-dev-shm-usage", "--hide-scrollbars", "--mute-audio", "--disable-extensions",
                f"--user-data-dir={self.profile}", "--remote-debugging-pipe", "about:blank"]
        # bash puts the pipe ends on the fds the protocol expects (3: commands in, 4: replies out)
        script = f'exec "$0" "$@" 3<&{to_browser_r} 4>&{from_browser_w} {to_browser_r}<&- {from_browser_w}>&-'
        self.proc = subprocess.Popen(["bash", "-c", script, *args], pass_fds=(to_browser_r, from_browser_w),
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._replies: dict[int, dict] = {}
        self._events: queue.Queue = queue.Queue()
        self.events: list[dict] = []
        self._cond = threading.Condition()
        self._next_id = 0
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            self.call(f"{domain}.enable", session=True)

    @staticmethod
    def _high(fd: int) -> int:
        moved = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10)
        os.close(fd)
        return moved

    def _read(self) -> None:
        buffer = b""
        while True:
            chunk = os.read(self._from_browser, 1 << 16)
            if not chunk:
                break
            buffer += chunk
            *messages, buffer = buffer.split(b"\0")
            for raw in messages:
                message = json.loads(raw)
                with self._cond:
                    if "id" in message:
                        self._replies[message["id"]] = message
                    else:
                        self.events.append(message)
                    self._cond.notify_all()

    def call(self, method: str, session: bool = False, **params) -> dict:
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = self.session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while self._next_id not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise RuntimeError(f"chromium gave no answer to {method}: {self.proc.stderr.read1(4000)!r}"
                                       if self.proc.poll() is not None else f"chromium timed out on {method}")
                self._cond.wait(left)
            reply = self._replies.pop(self._next_id)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def wait_event(self, method: str, since: int = 0) -> dict:
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while True:
                for event in self.events[since:]:
                    if event.get("method") == method:
                        return event
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RuntimeError(f"no {method} event")
                self._cond.wait(left)

    def js(self, expression: str):
        result = self.call("Runtime.evaluate", session=True, expression=expression, returnByValue=True,
                           awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def open(self, path: Path, width: int = 1280, height: int = 1400, *, mobile: bool = False) -> None:
        self.call("Emulation.setDeviceMetricsOverride", session=True, width=width, height=height,
                  deviceScaleFactor=2 if mobile else 1, mobile=mobile)
        self.call("Emulation.setTouchEmulationEnabled", session=True, enabled=mobile)
        mark = len(self.events)
        self.call("Page.navigate", session=True, url=path.resolve().as_uri())
        self.wait_event("Page.loadEventFired", since=mark)

    def click(self, x: float, y: float) -> None:
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", session=True, type=kind, x=x, y=y, button="left", clickCount=1)

    def drag(self, x0: float, y0: float, x1: float, y1: float, steps: int = 5) -> None:
        self.call("Input.dispatchMouseEvent", session=True, type="mousePressed", x=x0, y=y0, button="left",
                  clickCount=1)
        for k in range(1, steps + 1):
            self.call("Input.dispatchMouseEvent", session=True, type="mouseMoved", button="left", buttons=1,
                      x=x0 + (x1 - x0) * k / steps, y=y0 + (y1 - y0) * k / steps)
        self.call("Input.dispatchMouseEvent", session=True, type="mouseReleased", x=x1, y=y1, button="left",
                  clickCount=1)

    def touch_drag(self, x0: float, y0: float, x1: float, y1: float, steps: int = 5) -> None:
        self.call("Input.dispatchTouchEvent", session=True, type="touchStart", touchPoints=[{"x": x0, "y": y0}])
        for k in range(1, steps + 1):
            self.call("Input.dispatchTouchEvent", session=True, type="touchMove",
                      touchPoints=[{"x": x0 + (x1 - x0) * k / steps, "y": y0 + (y1 - y0) * k / steps}])
        self.call("Input.dispatchTouchEvent", session=True, type="touchEnd", touchPoints=[])

    def screenshot(self, path: Path) -> None:
        data = self.call("Page.captureScreenshot", session=True, format="png", captureBeyondViewport=True)["data"]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))

    def problems(self, since: int = 0) -> list[str]:
        """Console errors and warnings, uncaught exceptions, failed or blocked loads, dialogs (alert)."""
        found = []
        with self._cond:
            events = list(self.events[since:])
        for event in events:
            method, params = event.get("method"), event.get("params", {})
            if method == "Runtime.exceptionThrown":
                found.append(f"exception: {params['exceptionDetails'].get('text')} "
                             f"{params['exceptionDetails'].get('exception', {}).get('description')}")
            elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert", "warning"):
                found.append(f"console.{params['type']}: {params.get('args')}")
            elif method == "Log.entryAdded" and params["entry"].get("level") in ("error", "warning"):
                found.append(f"log {params['entry']['level']}: {params['entry'].get('text')}")
            elif method == "Page.javascriptDialogOpening":
                found.append(f"dialog: {params.get('message')}")
        return found

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except Exception:  # noqa: BLE001 - the browser may already be gone; it is killed below
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._to_browser)
        self._reader.join(timeout=5)
        os.close(self._from_browser)
        self.proc.stderr.close()
        shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture(scope="module")
def browser():
    b = Browser()
    try:
        yield b
    finally:
        b.close()


def _bracket_outcome(name: str):
    """A real analysis of the sample bracket mesh (a block with a bore: one hole in every layer)."""
    from gatekeeper.samples import good_bracket

    mesh = good_bracket()
    model = LoadedModel(path=name, format="stl-binary", vertices=np.asarray(mesh.vertices, dtype=np.float64),
                        faces=np.asarray(mesh.faces, dtype=np.int64))
    return judge_outcome(analyze_model(model, Resolution(layer_height_mm=0.3, xy_mm=0.3, overlap_mm=0.15)))


def _canvas_hash(b: Browser, canvas_id: str) -> str:
    return hashlib.sha1(b.js(f"document.getElementById({canvas_id!r}).toDataURL()").encode()).hexdigest()


def test_click_on_a_node_changes_the_slice(browser, tmp_path):
    outcome = _bracket_outcome("bracket.stl")
    page = tmp_path / "bracket.html"
    write_html(outcome, page)
    mark = len(browser.events)
    browser.open(page)
    browser.js("document.getElementById('gk-filled').scrollIntoView()")
    shown = browser.js("gatekeeperReport.shownLayer()")
    assert shown is not None
    # a node of the filled graph whose layer is embedded and differs from the one shown
    target = browser.js(f"""(function () {{
        var R = gatekeeperReport, g = R.state.view === 'solid' ? 'solid' : 'filled';
        var D = JSON.parse(document.getElementById('gk-data').textContent)[g];
        for (var i = D.layer.length - 1; i >= 0; i--) {{
            if (R.sliceLayers.indexOf(D.layer[i]) >= 0 && Math.abs(D.layer[i] - {shown}) > 3) {{
                var c = R.nodeCenter('filled', i); return {{i: i, layer: D.layer[i], x: c.x, y: c.y}};
            }}
        }}
        return null; }})()""")
    assert target is not None
    before = _canvas_hash(browser, "gk-slice")
    text_before = browser.js("document.getElementById('gk-selection').textContent")
    browser.click(target["x"], target["y"])
    assert browser.js("gatekeeperReport.shownLayer()") == target["layer"]
    assert browser.js("gatekeeperReport.state.sel && gatekeeperReport.state.sel.layer") == target["layer"]
    assert _canvas_hash(browser, "gk-slice") != before
    text = browser.js("document.getElementById('gk-selection').textContent")
    assert text != text_before and f"layer {target['layer']}" in text and "1 hole" in text

    # shift-click adds a second node: both ringed, both highlighted in the 3D view
    second = browser.js(f"""(function () {{
        var R = gatekeeperReport, D = JSON.parse(document.getElementById('gk-data').textContent).solid;
        for (var i = 0; i < D.layer.length; i++) {{
            if (Math.abs(D.layer[i] - {target['layer']}) > 3) {{
                var c = R.nodeCenter('filled', i); return {{layer: D.layer[i], x: c.x, y: c.y}};
            }}
        }}
        return null; }})()""")
    before_3d = _canvas_hash(browser, "gk-3d")
    for kind in ("mousePressed", "mouseReleased"):
        browser.call("Input.dispatchMouseEvent", session=True, type=kind, x=second["x"], y=second["y"], button="left",
                     clickCount=1, modifiers=8)  # 8 = shift
    assert browser.js("gatekeeperReport.state.more.length") == 1
    assert browser.js("gatekeeperReport.state.sel.layer") == target["layer"]  # the first stays selected
    assert _canvas_hash(browser, "gk-3d") != before_3d
    assert "also selected" in browser.js("document.getElementById('gk-selection').textContent")

    # a node of the empty-space graph: selected there, its layer shown in the slice
    air = browser.js("""(function () {
        var R = gatekeeperReport, D = JSON.parse(document.getElementById('gk-data').textContent).empty;
        for (var i = 0; i < D.layer.length; i++) {
            if (R.sliceLayers.indexOf(D.layer[i]) >= 0 && D.layer[i] !== R.shownLayer() && !D.outside[i]) {
                var c = R.nodeCenter('empty', i); return {layer: D.layer[i], x: c.x, y: c.y};
            }
        }
        return null; })()""")
    assert air is not None, "no enclosed air node in an embedded layer"
    browser.click(air["x"], air["y"])
    assert browser.js("gatekeeperReport.state.sel.graph") == "empty"
    assert browser.js("gatekeeperReport.shownLayer()") == air["layer"]
    assert browser.js("document.getElementById('gk-selection').textContent").startswith("Air node")

    # the wheel zooms a graph (around the cursor), a double click resets it
    graph = browser.js("(function(){var r=document.getElementById('gk-filled').getBoundingClientRect();"
                       "return [r.left + r.width / 2, r.top + r.height / 2];})()")
    before_zoom = _canvas_hash(browser, "gk-filled")
    browser.call("Input.dispatchMouseEvent", session=True, type="mouseWheel", x=graph[0], y=graph[1], deltaX=0,
                 deltaY=-400)
    assert browser.js("gatekeeperReport.zoom.filled.k") > 2
    assert _canvas_hash(browser, "gk-filled") != before_zoom
    browser.call("Input.dispatchMouseEvent", session=True, type="mousePressed", x=graph[0], y=graph[1],
                 button="left", clickCount=2)
    browser.call("Input.dispatchMouseEvent", session=True, type="mouseReleased", x=graph[0], y=graph[1],
                 button="left", clickCount=2)
    assert browser.js("gatekeeperReport.zoom.filled.k") == 1

    # the 3D view turns with the mouse
    box = browser.js("(function(){var r=document.getElementById('gk-3d').getBoundingClientRect();"
                     "return [r.left + r.width / 2, r.top + r.height / 2];})()")
    before_3d = _canvas_hash(browser, "gk-3d")
    browser.drag(box[0], box[1], box[0] + 80, box[1] + 20)
    assert _canvas_hash(browser, "gk-3d") != before_3d

    browser.screenshot(ARTIFACTS / "report-bracket.png")
    assert browser.events[mark:] and not browser.problems(since=mark), browser.problems(since=mark)


def test_script_in_a_model_or_rule_name_does_not_run(browser, tmp_path):
    from gatekeeper.rules import evaluate, load_rule_file

    name = "<script>alert('x')<\\script><img src=x onerror=alert(1)>.stl"
    outcome = _bracket_outcome(name)
    rules = tmp_path / "evil.toml"
    rules.write_text('[[rule]]\nname = "</script><script>alert(2)</script>"\ncheck = "bodies"\nexactly = 1\n')
    outcome.report = outcome.report.model_copy(update={"verdict": evaluate(outcome.report, load_rule_file(rules))})
    page = tmp_path / "evil.html"
    write_html(outcome, page)
    mark = len(browser.events)
    browser.open(page)
    assert browser.js("document.title").split(": ", 1)[1].startswith(name)
    assert browser.js("document.querySelectorAll('script').length") == 2
    assert browser.js("document.querySelectorAll('img').length") == 0
    assert "</script><script>alert(2)</script>" in browser.js("document.querySelector('table.rules').textContent")
    assert browser.js("typeof gatekeeperReport") == "object"  # the page's own script still ran
    assert not browser.problems(since=mark), browser.problems(since=mark)
    browser.screenshot(ARTIFACTS / "report-escaped-name.png")


def test_phone_layout_and_touch(browser, tmp_path):
    outcome = _bracket_outcome("bracket.stl")
    page = tmp_path / "phone.html"
    write_html(outcome, page)
    mark = len(browser.events)
    browser.open(page, width=390, height=844, mobile=True)
    # nothing wider than the phone's screen: no sideways scrolling of the page
    assert browser.js("document.documentElement.scrollWidth") <= 391
    box = browser.js("(function(){var c=document.getElementById('gk-3d'); c.scrollIntoView();"
                     "var r=c.getBoundingClientRect(); return [r.left + r.width / 2, r.top + r.height / 2];})()")
    before = _canvas_hash(browser, "gk-3d")
    browser.touch_drag(box[0], box[1], box[0] + 60, box[1])
    assert _canvas_hash(browser, "gk-3d") != before  # a finger turns the points too
    # tapping a slice cell of a component selects that component's node
    cell = browser.js("""(function () {
        var c = document.getElementById('gk-slice'); c.scrollIntoView();
        var r = c.getBoundingClientRect(), k = c.width / r.width;
        var px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;  // one readback
        for (var y = 5; y < r.height - 5; y += 3) for (var x = 5; x < r.width - 5; x += 3) {
            var o = (Math.round(y * k) * c.width + Math.round(x * k)) * 4;
            if (px[o] === 46 && px[o + 1] === 111 && px[o + 2] === 167) return [r.left + x, r.top + y];
        }
        return null; })()""")
    assert cell is not None, "no cell of component 0 drawn in the slice"
    browser.click(cell[0], cell[1])
    assert browser.js("gatekeeperReport.state.sel && gatekeeperReport.state.sel.index") == 0
    browser.screenshot(ARTIFACTS / "report-phone.png")
    assert not browser.problems(since=mark), browser.problems(since=mark)


def test_csp_blocks_a_script_that_got_in_anyway(browser, tmp_path):
    from gatekeeper.report.html import render_html

    # defence in depth: were a name ever left unescaped, the page's CSP admits only its own script
    page = render_html(_bracket_outcome("bracket.stl")).replace("<main>", "<main><script>window.pwned = 1</script>", 1)
    path = tmp_path / "tampered.html"
    path.write_text(page)
    mark = len(browser.events)
    browser.open(path)
    assert browser.js("typeof window.pwned") == "undefined"
    assert browser.js("typeof gatekeeperReport") == "object"
    assert any("Content Security Policy" in p for p in browser.problems(since=mark))
