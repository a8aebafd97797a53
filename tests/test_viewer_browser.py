"""The viewer in a real browser: `rosam live --viewer web` fed by `rosam sim-device`, and a
compare.rrd served by `rerun --serve-web`, opened in headless Chromium (Debian's package,
software GL) driven over the DevTools protocol. Each test waits in real time until the view
has rendered (the loading page has none of the estimators' colours), screenshots it, checks
each estimator's colour is on the map, and that the console shows no rerun error. Also: every
socket `rosam live --viewer web` listens on is on the loopback interface.

Skipped without `chromium` (`.ci/run` installs it) or the websocket-client package.
"""
from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

websocket = pytest.importorskip("websocket")  # websocket-client
psutil = pytest.importorskip("psutil")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no chromium (`.ci/run` installs Debian's package)")

SIZE = (800, 500)  # small enough for software rendering to keep up (at 1600x1000 it falls behind)
# Real time until the view shows every estimator: ~15 s on an idle 2-core machine; with the
# machine shared by a dozen busy processes the browser's software rendering needed ~55 s.
RENDER_WAIT_S = 600.0  # a bound, not a wait: the loop ends at the first rendered frame
SHOTS = Path(os.environ.get("ROSAM_SCREENSHOTS", tempfile.gettempdir())) / "rosam-viewer-shots"
HUE = {"rosam": 205.0, "ekf": 28.0, "deadreckoning": 120.0}  # degrees, the palette's colours
# The map is the left 3/5 of the viewport; this crop keeps rerun's own (blue) buttons out.
MAP_CROP = (0.02, 0.12, 0.57, 0.88)


class Chromium:
    """Headless Chromium and one page, spoken to with a minimal DevTools protocol client."""

    def __init__(self, size=SIZE):
        self.dir = tempfile.mkdtemp(prefix="rosam-cdp-")
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--no-first-run",
             "--no-default-browser-check", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             f"--window-size={size[0]},{size[1]}", "--remote-debugging-address=127.0.0.1",
             "--remote-debugging-port=0", f"--user-data-dir={self.dir}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = Path(self.dir) / "DevToolsActivePort"
        end = time.monotonic() + 300
        while not (port_file.exists() and len(port_file.read_text().splitlines()) >= 2):
            if time.monotonic() > end or self.proc.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)
        port = int(port_file.read_text().splitlines()[0])
        pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10))
        ws_url = next(p["webSocketDebuggerUrl"] for p in pages if p["type"] == "page")
        self.ws = websocket.create_connection(ws_url, suppress_origin=True, timeout=300)
        self.n, self.events = 0, []
        for domain in ("Runtime", "Log", "Page"):
            self.call(f"{domain}.enable")

    def call(self, method: str, **params):
        self.n += 1
        self.ws.settimeout(300)
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.n:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def pump(self, seconds: float) -> None:
        """Collect events (console messages) for ``seconds`` of real time."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.ws.settimeout(max(0.05, left))
            try:
                self.events.append(json.loads(self.ws.recv()))
            except websocket.WebSocketTimeoutException:
                pass

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def console(self) -> list[tuple[str, str]]:
        out = []
        for e in self.events:
            p = e.get("params", {})
            if e.get("method") == "Runtime.consoleAPICalled":
                out.append((p.get("type", ""), " ".join(str(a.get("value", a.get("description", "")))
                                                         for a in p.get("args", []))))
            elif e.get("method") == "Log.entryAdded":
                out.append((p["entry"].get("level", ""), p["entry"].get("text", "")))
            elif e.get("method") == "Runtime.exceptionThrown":
                out.append(("exception", json.dumps(p.get("exceptionDetails", {}))[:500]))
        return out

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            shutil.rmtree(self.dir, ignore_errors=True)


def rerun_errors(console: list[tuple[str, str]]) -> list[str]:
    """rerun's own errors (its log lines 'ERROR ...', panics, uncaught exceptions). Failed
    fetches of hosts that do not resolve are the welcome screen's examples from the internet
    on an offline machine, not a fault of the view."""
    bad = []
    for level, text in console:
        offline = "ERR_NAME_NOT_RESOLVED" in text or "Failed to fetch" in text or "Failed to load examples" in text
        if offline:
            continue
        if level in ("error", "exception") or re.search(r"\bERROR\b|panicked", text):
            bad.append(f"{level}: {text[:300]}")
    return bad


def colour_pixels(png: bytes, crop=MAP_CROP) -> dict[str, int]:
    """Pixels of each estimator's hue (saturated enough to be a drawn line, any shade) in the crop."""
    from matplotlib.colors import rgb_to_hsv
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    w, h = img.size
    a = np.asarray(img.crop((int(crop[0] * w), int(crop[1] * h), int(crop[2] * w), int(crop[3] * h))),
                   dtype=float) / 255.0
    hsv = rgb_to_hsv(a.reshape(-1, 3))
    hue, sat, val = hsv[:, 0] * 360.0, hsv[:, 1], hsv[:, 2]
    drawn = (sat > 0.25) & (val > 0.25)
    return {n: int(np.sum(drawn & (np.abs((hue - h0 + 180.0) % 360.0 - 180.0) < 12.0))) for n, h0 in HUE.items()}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_rendered(browser: Chromium, url: str, names: list[str], name: str, min_pixels: int = 40):
    """Open ``url``, then screenshot every 2 s of real time until every estimator's colour is
    on the map (the loading page has none), within RENDER_WAIT_S."""
    browser.call("Page.navigate", url=url)
    end = time.monotonic() + RENDER_WAIT_S
    counts: dict = {}
    while time.monotonic() < end:
        browser.pump(2.0)
        png = browser.screenshot()
        counts = colour_pixels(png)
        if all(counts[n] >= min_pixels for n in names):
            browser.pump(2.0)  # a little longer for late console errors
            png = browser.screenshot()
            SHOTS.mkdir(parents=True, exist_ok=True)
            (SHOTS / f"{name}.png").write_bytes(png)
            return png, colour_pixels(png)
    SHOTS.mkdir(parents=True, exist_ok=True)
    (SHOTS / f"{name}-not-rendered.png").write_bytes(png)
    pytest.fail(f"the viewer did not render {names} within {RENDER_WAIT_S:.0f} s: pixels per estimator {counts}; "
                f"screenshot in {SHOTS}")


def _rosam(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    return subprocess.Popen([sys.executable, "-m", "rosam", *args], env=env, text=True, **kw)


@pytest.fixture(scope="module")
def browser():
    """One browser for the module: the second page load reuses the compiled viewer (wasm cache)."""
    b = Chromium()
    yield b
    b.close()


# compare.rrd first: the live fixture's processes would compete with its browser for the CPU
@pytest.fixture(scope="module")
def compare_rrd(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    done = _rosam("compare", "sim:default?duration_s=40", "--out", str(out), "--no-progress", "--no-refine",
                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, err = done.communicate(timeout=300)
    assert done.returncode == 0, err
    return out / "compare.rrd"


def test_compare_rrd_renders_every_estimator_in_a_browser(compare_rrd, browser):
    from rosam.live.viewer_server import rerun_binary

    grpc, web = free_port(), free_port()
    server = subprocess.Popen([str(rerun_binary()), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
                               "--web-viewer-port", str(web), str(compare_rrd)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    browser.events.clear()
    try:
        proxy = f"rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        _, counts = wait_rendered(browser, f"http://127.0.0.1:{web}/?url={proxy}", list(HUE), "compare")
        errors = rerun_errors(browser.console())
    finally:
        # leave the page before its server goes: else the next test sees this one's "network error"
        browser.call("Page.navigate", url="about:blank")
        browser.pump(1.0)
        server.terminate()
        server.wait(timeout=10)
    assert not errors, errors


@pytest.fixture(scope="module")
def live_viewer(tmp_path_factory):
    """sim-device -> rosam live --viewer web, on free ports; yields (url, live process)."""
    tmp = tmp_path_factory.mktemp("viewer")
    cfg = tmp / "live.toml"
    cfg.write_text(f"[live]\nviewer_grpc_port = {free_port()}\nviewer_web_port = {free_port()}\n")
    dev = _rosam("sim-device", "--format", "dwm1001", "--scenario", "default?duration_s=120", "--odom",
                 "--wait-reader", "300", stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    ports = dict(dev.stdout.readline().strip().split(": ", 1) for _ in range(2))
    live = _rosam("live", "--port", ports["uwb"], "--format", "dwm1001", "--odom-port", ports["odom"],
                  "--viewer", "web", "--config", str(cfg), "--tum-dir", str(tmp),
                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    found: dict = {}
    lines: list[str] = []

    def read_stderr():
        for line in live.stderr:
            lines.append(line)
            m = re.search(r"web viewer at (\S+)", line)
            if m:
                found["url"] = m.group(1)

    threading.Thread(target=read_stderr, daemon=True).start()
    end = time.monotonic() + 300
    while "url" not in found and time.monotonic() < end and live.poll() is None:
        time.sleep(0.1)
    try:
        assert "url" in found, "rosam live printed no viewer address: " + "".join(lines)
        yield found["url"], live, lines
    finally:
        for p in (live, dev):
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_live_viewer_listens_on_localhost_only(live_viewer):
    _, live, _ = live_viewer
    procs = [psutil.Process(live.pid)] + psutil.Process(live.pid).children(recursive=True)
    listening = [c.laddr for p in procs for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
    assert len(listening) >= 2, f"expected the log server and the web viewer, got {listening}"
    assert all(a.ip in ("127.0.0.1", "::1") for a in listening), listening


def test_live_viewer_renders_every_estimator_in_a_browser(live_viewer, browser):
    url, _, _ = live_viewer
    assert url.startswith("http://127.0.0.1:")
    browser.events.clear()
    _, counts = wait_rendered(browser, url, ["rosam", "ekf"], "live")
    errors = rerun_errors(browser.console())
    assert not errors, errors
    assert counts["deadreckoning"] < min(counts["rosam"], counts["ekf"])  # not run live: nothing green


