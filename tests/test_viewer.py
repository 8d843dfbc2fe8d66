"""planner.cli view on a recorded run: a real viser server in a real process, fetched over HTTP
and its websocket, and drawn by a real headless Chromium (where Debian's chromium is installed:
`make chromium`, which .ci/run calls)."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import shutil
import signal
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
import viser
import websockets.sync.client

from planner.export.files import write_plan_file
from planner.export.mcap_io import read_mcap
from planner.hands import REPO_ROOT
from planner.planning.recorded import RecordedRequest, record
from planner.types import ConfigurationRef, LibraryGrasp, RegraspRequest

CHROMIUM = Path("/usr/bin/chromium")
REQUEST = RegraspRequest("icub", LibraryGrasp("tripod"), LibraryGrasp("palmar_pinch"), ConfigurationRef(2), validate=True)


@pytest.fixture(scope="module")
def recorded_file(ctx, tmp_path_factory) -> Path:
    recorded = record(RecordedRequest(REQUEST), ctx)
    plan = read_mcap(recorded.recording_mcap)
    assert plan.recording is not None and not plan.recording.verdict.held  # a failing moment to mark
    path = tmp_path_factory.mktemp("view") / "run.mcap"
    write_plan_file(path, plan)
    return path


class Viewer:
    """``python -m planner.cli view FILE --port 0`` as a user runs it, stopped with SIGINT (Ctrl-C)."""

    def __init__(self, path: Path) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "planner.cli", "view", str(path), "--port", "0"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO_ROOT,
        )
        self.lines = []
        for line in self.process.stdout:  # viser's banner, then our line with the URL
            self.lines.append(line)
            if line.startswith("viewer of "):
                self.url = line.split(": ", 1)[1].split(" ")[0]
                break
        else:
            raise AssertionError("the viewer exited before printing its URL: " + "".join(self.lines) + self.process.stderr.read())
        self.port = int(self.url.rstrip("/").rsplit(":", 1)[1])

    def stop(self) -> tuple[int, str, str]:
        self.process.send_signal(signal.SIGINT)
        out, err = self.process.communicate(timeout=20)
        return self.process.returncode, "".join(self.lines) + out, err


@pytest.fixture
def viewer(recorded_file):
    running = Viewer(recorded_file)
    yield running
    if running.process.poll() is None:
        running.process.kill()
        running.process.wait()


def test_view_serves_its_page_and_websocket_and_stops_cleanly_on_ctrl_c(viewer):
    assert viewer.url.startswith("http://127.0.0.1:")
    with urllib.request.urlopen(viewer.url, timeout=10) as page:
        assert page.status == 200 and "<html" in page.read().decode().lower()
    key = base64.b64encode(os.urandom(16)).decode()
    with socket.create_connection(("127.0.0.1", viewer.port), timeout=10) as sock:
        sock.sendall((
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{viewer.port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: viser-v{viser.__version__}\r\n\r\n"
        ).encode())
        response = b""
        while b"\r\n\r\n" not in response:
            response += sock.recv(4096)
        head, _, rest = response.partition(b"\r\n\r\n")
        lines = head.decode().split("\r\n")
        assert lines[0].startswith("HTTP/1.1 101"), head
        # RFC 6455's proof that a websocket server read this handshake.
        accept = base64.b64encode(hashlib.sha1((key + "258EAFA5-E914-47DA-95CA-C5AB0DC85B11").encode()).digest()).decode()
        headers = {name.lower(): value for name, _, value in (line.partition(": ") for line in lines[1:])}
        assert headers["sec-websocket-accept"] == accept and headers["sec-websocket-protocol"] == f"viser-v{viser.__version__}"
        if not rest:
            rest = sock.recv(4096)
        assert rest[0] == 0x82  # the server starts sending the scene: a final binary frame
    code, out, err = viewer.stop()
    assert code == 0, err
    assert "viewer stopped" in out and "Traceback" not in err


def test_view_of_a_file_without_a_recording_says_how_to_make_one(tmp_path, recorded_file):
    plan = read_mcap(recorded_file.read_bytes())
    bare = tmp_path / "plan.json"
    write_plan_file(bare, type(plan)(plan.hand, plan.trajectory, plan.held_rad, plan.info, None))
    result = subprocess.run([sys.executable, "-m", "planner.cli", "view", str(bare), "--port", "0"],
                            capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.strip() == f"error: {bare}: holds no recording of a validated run: write one with plan ... --validate --out FILE.mcap"


class HeadlessChromium:
    """Headless Chromium on ``url``, driven over its DevTools protocol, so a test can take shots in
    real time until the scene is drawn. WebGL through SwiftShader (no GPU here); flags for running
    as root with no network beyond loopback. Chromium's own ``--screenshot`` waits on *virtual*
    time, which runs ahead while the page idles on its websocket: in CI a 60 s budget shot a page
    the scene had not reached (826 hand pixels)."""

    def __init__(self, url: str, size: str = "1000,700") -> None:
        # a straggling helper process may still write into the profile as it is removed (seen in
        # CI: "Directory not empty: 'Default'"): a leftover temp folder is no failure of the drawing
        self.profile = tempfile.TemporaryDirectory(ignore_cleanup_errors=True)
        self.process = subprocess.Popen(
            [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={self.profile.name}", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             f"--window-size={size}", "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0", url],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            # its own process group: /usr/bin/chromium is a shell wrapper, so terminating it alone left
            # the browser and its helpers running (and writing into the profile as it was removed)
            start_new_session=True,
        )
        listening = "DevTools listening on "  # then ws://127.0.0.1:PORT/devtools/browser/ID
        self.stderr_lines: list[str] = []
        opened = threading.Event()

        def drain() -> None:  # all of its stderr, so a chatty browser never blocks on a full pipe
            for line in self.process.stderr:
                self.stderr_lines.append(line)
                if line.startswith(listening):
                    opened.set()
            opened.set()  # it exited

        threading.Thread(target=drain, daemon=True).start()
        try:
            opened.wait(60)
            browser = next((line[len(listening):].strip() for line in self.stderr_lines if line.startswith(listening)), "")
            if not browser:
                raise AssertionError("chromium opened no DevTools port within 60 s: " + "".join(self.stderr_lines)[-2000:])
            devtools = browser.split("/devtools/", 1)[0].replace("ws://", "http://")
            with urllib.request.urlopen(devtools + "/json/list", timeout=30) as listing:
                page = next(target for target in json.load(listing) if target["type"] == "page")
            self.page = websockets.sync.client.connect(page["webSocketDebuggerUrl"], max_size=None, proxy=None, open_timeout=30)
        except BaseException:
            self._stop()
            raise
        self.calls = 0

    def screenshot_png(self) -> bytes:
        self.calls += 1
        self.page.send(json.dumps({"id": self.calls, "method": "Page.captureScreenshot", "params": {"format": "png"}}))
        while True:  # events the page sends unasked are skipped; our call's answer carries its id
            answer = json.loads(self.page.recv(timeout=120))
            if answer.get("id") == self.calls:
                return base64.b64decode(answer["result"]["data"])

    def close(self) -> None:
        self.page.close()
        self._stop()

    def _stop(self) -> None:
        group = self.process.pid  # start_new_session: the group's id is the browser's pid
        os.killpg(group, signal.SIGTERM)
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        try:
            os.killpg(group, signal.SIGKILL)  # any helper that outlived the browser
        except ProcessLookupError:
            pass
        self.profile.cleanup()


def colour_pixels(rgb: np.ndarray) -> tuple[int, int]:
    """Pixels of the viewer's hand colour (warm: red over green over blue) and of its object's
    (blue over red and green), shaded as the scene lights them (planner/validate/replay.py)."""
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    hand = (r - b > 70) & (r > g) & (g > b)
    obj = (b - r > 40) & (b - g > 20)
    return int(hand.sum()), int(obj.sum())


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium (make chromium; CI installs it)")
def test_headless_chromium_draws_the_hand_and_the_object(viewer, tmp_path):
    from PIL import Image

    shot = tmp_path / "viewer.png"
    # The page loads three.js and the scene over the websocket, then SwiftShader draws it on the
    # CPU: seconds on an idle machine, longer on a loaded one, so shots are taken every second
    # until the scene is in or three minutes of real time have passed (measured here: 15 s idle,
    # 32 s with both cores busy; the scene arrives in parts, 826 hand pixels the first).
    browser = HeadlessChromium(viewer.url)
    try:
        deadline = time.monotonic() + 180
        while True:
            shot.write_bytes(browser.screenshot_png())
            hand, obj = colour_pixels(np.asarray(Image.open(shot).convert("RGB")))
            if (hand > 10000 and obj > 5000) or time.monotonic() > deadline:
                break
            time.sleep(1)
    finally:
        browser.close()
    if "REGRASP_VIEWER_SHOT" in os.environ:  # where to keep it for a look (README's figure)
        shutil.copy(shot, os.environ["REGRASP_VIEWER_SHOT"])
    # Measured: about 35 000 hand and 23 000 object pixels of 700 000 in a 1000 x 700 window.
    assert hand > 10000 and obj > 5000, (hand, obj)
    code, _, err = viewer.stop()
    assert code == 0, err


def test_the_pixel_check_finds_nothing_on_a_blank_page():
    assert colour_pixels(np.full((70, 100, 3), 255, dtype=np.uint8)) == (0, 0)
