"""Take the screenshots of docs/recording.md: a real `fan run` recording opened in rerun's
web viewer, in headless Chromium with ANGLE's SwiftShader (software GL), on loopback only.

    python tools/screenshots.py                  # writes docs/img/recording-*.png
    python tools/screenshots.py --keep /tmp/shots  # also keeps the runs and raw captures

Needs Chromium (Debian: `apt-get install chromium`) and the `screenshots` extra
(`pip install -e ".[screenshots]"`: websockets to drive Chromium over its DevTools
protocol, Pillow to shrink the PNGs). For maintainers, not part of the tests or CI: it
takes a few minutes of CPU. Run it from the repository root.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import websockets
from PIL import Image

REPO = Path(__file__).resolve().parent.parent
WINDOW = (1600, 1000)
CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run", "--no-default-browser-check", "--mute-audio",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_fan(out: Path, scenario: str, duration_s: float, controller: str) -> Path:
    """A real closed-loop run with this checkout's code; returns its recording."""
    subprocess.run([sys.executable, "-m", "fan_sim.cli", "run", scenario, "--out", str(out),
                    "--duration", str(duration_s), "--controller", controller, "--quiet",
                    "--force"], cwd=REPO, check=True)
    return out / "recording.rrd"


@contextmanager
def web_viewer(files: list[Path]) -> Iterator[str]:
    """rerun's web viewer serving `files` on loopback; yields the page URL."""
    http, grpc = free_port(), free_port()
    env = {**os.environ, "BROWSER": "true"}  # the viewer must not try to open a browser
    proc = subprocess.Popen(
        [sys.executable, "-m", "rerun", "--web-viewer", "--bind", "127.0.0.1",
         "--web-viewer-port", str(http), "--port", str(grpc), *map(str, files)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True)  # `python -m rerun` starts the viewer binary as a child
    try:
        _wait_http(f"http://127.0.0.1:{http}/", 60)
        proxy = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        yield f"http://127.0.0.1:{http}/?url={proxy}"
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


def _wait_http(url: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=5) as r:
                return str(r.read().decode())
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{url} did not answer within {timeout_s:.0f} s") from None
            time.sleep(0.5)


@contextmanager
def chromium(browser: str) -> Iterator[str]:
    """Headless Chromium with its DevTools endpoint on loopback; yields a page's websocket."""
    profile = tempfile.mkdtemp(prefix="fan-chromium-")
    proc = subprocess.Popen(
        ["nice", "-n", "10", browser, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
         f"--window-size={WINDOW[0]},{WINDOW[1]}", "--remote-debugging-address=127.0.0.1",
         "--remote-debugging-port=0", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        port_file = Path(profile) / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not port_file.exists() or not port_file.read_text().strip():
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"{browser} did not start its DevTools endpoint")
            time.sleep(0.2)
        port = port_file.read_text().split()[0]
        pages = json.loads(_wait_http(f"http://127.0.0.1:{port}/json/list", 30))
        yield next(p["webSocketDebuggerUrl"] for p in pages if p["type"] == "page")
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        shutil.rmtree(profile, ignore_errors=True)


class Page:
    """The few DevTools protocol calls this script needs."""

    def __init__(self, ws: websockets.ClientConnection) -> None:
        self.ws = ws
        self.next_id = 0

    async def call(self, method: str, **params: object) -> dict:
        self.next_id += 1
        await self.ws.send(json.dumps({"id": self.next_id, "method": method,
                                       "params": params}))
        while True:
            msg = json.loads(await self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return dict(msg.get("result", {}))

    async def screenshot(self) -> bytes:
        shot = await self.call("Page.captureScreenshot", format="png")
        return base64.b64decode(shot["data"])


# The viewer's state (protobuf bytes from its web handle) as text: it holds the open
# recordings, their time ranges and the views; it stops changing once the file is loaded.
VIEWER_STATE_JS = """(() => { const h = window._handle;
  if (!h) { return ""; }
  return Array.from(h.viewer_state(), c => String.fromCharCode(c)).join(""); })()"""


def _differs(a: bytes, b: bytes) -> float:
    """Fraction of pixels that differ between two PNG screenshots."""
    if not a or not b:
        return 1.0
    x = np.asarray(Image.open(io.BytesIO(a)).convert("L"), dtype=np.int16)
    y = np.asarray(Image.open(io.BytesIO(b)).convert("L"), dtype=np.int16)
    return float(np.mean(np.abs(x - y) > 8)) if x.shape == y.shape else 1.0


async def settle(page: Page, interval_s: float, deadline: float) -> bytes:
    """Wait until the viewer's state has stayed the same and its picture (nearly: a
    blinking cursor or a spinner may move) for two intervals (the wasm download, the
    file's load and SwiftShader's drawing all take a while on a busy machine)."""
    samples: list[tuple[str, bytes]] = []
    while time.monotonic() < deadline:
        await asyncio.sleep(interval_s)
        state = await page.call("Runtime.evaluate", expression=VIEWER_STATE_JS,
                                returnByValue=True)
        sample = (str(state["result"].get("value", "")), await page.screenshot())
        samples = [*samples[-2:], sample]
        if (len(samples) == 3 and "sim_time" in sample[0]
                and all(s[0] == sample[0] for s in samples)
                and all(_differs(s[1], sample[1]) < 0.002 for s in samples[:2])):
            return sample[1]
    print("warning: the viewer did not settle in time (raise --timeout); using the last "
          "picture", file=sys.stderr)
    return samples[-1][1] if samples else b""


async def click(page: Page, x: float, y: float) -> None:
    for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
        await page.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left",
                        clickCount=1)


async def capture(ws_url: str, url: str, interval_s: float, timeout_s: float
                  ) -> dict[str, bytes]:
    """The default layout once loaded, then the camera view maximised (its maximise
    button is the last one in the title bar of the top-right view)."""
    async with websockets.connect(ws_url, max_size=64 * 2**20) as ws:
        page = Page(ws)
        await page.call("Emulation.setDeviceMetricsOverride", width=WINDOW[0],
                        height=WINDOW[1], deviceScaleFactor=1, mobile=False)
        await page.call("Page.navigate", url=url)
        deadline = time.monotonic() + timeout_s
        shots = {"layout": await settle(page, interval_s, deadline)}
        await click(page, WINDOW[0] - 18, 50)
        shots["camera"] = await settle(page, interval_s, deadline)
        return shots


async def capture_two_runs(ws_url: str, url: str, interval_s: float, timeout_s: float
                           ) -> bytes:
    """Two recordings in one viewer, with the left panel open: its list of recordings."""
    async with websockets.connect(ws_url, max_size=64 * 2**20) as ws:
        page = Page(ws)
        await page.call("Emulation.setDeviceMetricsOverride", width=WINDOW[0],
                        height=WINDOW[1], deviceScaleFactor=1, mobile=False)
        await page.call("Page.navigate", url=url)
        deadline = time.monotonic() + timeout_s
        await settle(page, interval_s, deadline)
        await click(page, WINDOW[0] - 80, 17)  # the toggle of the left panel, top right
        return await settle(page, interval_s, deadline)


def shrink(png: bytes, out: Path) -> None:
    """Re-encode smaller (a palette would posterise the camera image or merge the
    plots' line colours): about 250 KB for a 1600x1000 screenshot of the viewer."""
    Image.open(io.BytesIO(png)).convert("RGB").save(out, optimize=True)
    print(f"{out}: {out.stat().st_size / 1024:.0f} KiB")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--browser", default=shutil.which("chromium") or "chromium")
    parser.add_argument("--scenario", default="distractors")
    # 23 s of following: the car passes the tunnel and is found again before the end,
    # where the viewer's time cursor rests.
    parser.add_argument("--duration", type=float, default=23.0)
    parser.add_argument("--two-runs-duration", type=float, default=4.0)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "img")
    parser.add_argument("--keep", type=Path, help="keep the runs and raw captures here")
    parser.add_argument("--recording", type=Path, help="use this .rrd instead of a new run")
    parser.add_argument("--interval", type=float, default=6.0,
                        help="seconds between the checks that the viewer has settled")
    parser.add_argument("--timeout", type=float, default=300.0)
    args = parser.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="fan-shots-"))
    work.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    rec = args.recording or run_fan(work / "run", args.scenario, args.duration, "p")
    with chromium(args.browser) as ws_url, web_viewer([rec]) as url:
        shots = asyncio.run(capture(ws_url, url, args.interval, args.timeout))
    # P and PID on the default scenario, opened together (docs: two runs side by side).
    runs = [run_fan(work / kind, "rc_car", args.two_runs_duration, kind) for kind in ("p", "pid")]
    with chromium(args.browser) as ws_url, web_viewer(runs) as url:
        shots["two-runs"] = asyncio.run(capture_two_runs(ws_url, url, args.interval,
                                                         args.timeout))
    for name, png in shots.items():
        (work / f"recording-{name}.png").write_bytes(png)
        shrink(png, args.out / f"recording-{name}.png")
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
