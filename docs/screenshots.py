"""Screenshots for the docs, by headless Chromium: the morning report (``make docs-images``)
and the Rerun web viewer.

    python docs/screenshots.py REPORT.html OUT_DIR
    python docs/screenshots.py --viewer RECORDING.rrd OUT_DIR

The report: ``report_demo.png`` (the page as it opens: alarms, recordings, the first figures)
and ``report_demo_full.png`` (the whole page). Chromium is given virtual time to run plotly.js
before the shot, so the figures are drawn; nothing is fetched (the report is self-contained).

The viewer (docs/viewer.md): ``vctlog view --serve`` serves the file, Chromium opens the viewer
and is driven over the DevTools protocol on a pipe (no library needed): the first actuator's
three tabs, ``rerun_viewer_signals.png``, ``rerun_viewer_model.png`` and
``rerun_viewer_replays.png``. The viewer draws on a canvas in WebGL, so virtual time does not
help: the script waits in real time for the file to load and render in software.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WIDTH, FIRST_SCREEN = 1200, 1500
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
         "--virtual-time-budget=15000")
_HEIGHT = ('<script>addEventListener("load", () => setTimeout(() => { const p = document.createElement("pre");'
           ' p.id = "height"; p.textContent = JSON.stringify(document.documentElement.scrollHeight);'
           ' document.body.append(p); }, 500));</script>')


def _chromium(browser: str, *args: str) -> str:
    with tempfile.TemporaryDirectory() as profile:
        run = subprocess.run([browser, *FLAGS, f"--user-data-dir={profile}", *args],
                             capture_output=True, text=True, timeout=300, check=False)
    if run.returncode != 0:
        raise SystemExit(f"screenshots: chromium failed: {run.stderr.strip().splitlines()[-1:]}")
    return run.stdout


VIEWER_SIZE = (1600, 1000)
VIEWER_LOAD_S = 120.0
"""Real time for the viewer to load a warm-up night's 13 MB and draw it in software (it took
about 100 s on two shared cores)."""
TAB_SETTLE_S = 12.0
VIEWER_TABS = (("rerun_viewer_signals.png", None), ("rerun_viewer_model.png", 270),
               ("rerun_viewer_replays.png", 397))
"""Each shot and where its tab's title is clicked (x, in pixels, on the tab bar at y =
:data:`TAB_Y`; None: the tab the viewer opens on). The positions are those of the inlet's
``model & drift`` and ``replays`` tabs at :data:`VIEWER_SIZE`."""
TAB_Y = 50


class DevTools:
    """A headless Chromium driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``:
    JSON messages ending in NUL, the browser reading fd 3 and writing fd 4)."""

    def __init__(self, browser: str, size: tuple[int, int]):
        to_browser, self._to_browser = os.pipe()
        self._from_browser, from_browser = os.pipe()
        self._profile = tempfile.TemporaryDirectory()

        def pipes_on_3_and_4() -> None:
            # through high numbers first: either pipe end may already be 3 or 4
            os.dup2(to_browser, 100)
            os.dup2(from_browser, 101)
            os.dup2(100, 3)
            os.dup2(101, 4)

        self._process = subprocess.Popen(
            [browser, "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             "--ignore-gpu-blocklist", "--no-first-run", "--hide-scrollbars", "--disable-background-networking",
             f"--user-data-dir={self._profile.name}", f"--window-size={size[0]},{size[1]}",
             "--remote-debugging-pipe", "about:blank"],
            close_fds=False, preexec_fn=pipes_on_3_and_4, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_browser)
        os.close(from_browser)
        self._buffer, self._id = b"", 0
        page = next(t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page")
        self._session = self.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]

    def call(self, method: str, **params) -> dict:
        self._id += 1
        message = {"id": self._id, "method": method, "params": params}
        if getattr(self, "_session", None):
            message["sessionId"] = self._session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        while True:
            while b"\0" not in self._buffer:
                chunk = os.read(self._from_browser, 1 << 16)
                if not chunk:
                    raise SystemExit("screenshots: chromium closed its DevTools pipe")
                self._buffer += chunk
            raw, self._buffer = self._buffer.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise SystemExit(f"screenshots: chromium: {method}: {reply['error'].get('message')}")
                return reply["result"]

    def screenshot(self, path: Path) -> None:
        path.write_bytes(base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"]))

    def click(self, x: int, y: int) -> None:
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def close(self) -> None:
        self._process.terminate()
        self._process.wait(30)
        os.close(self._to_browser)
        os.close(self._from_browser)
        self._profile.cleanup()


def viewer_shots(browser: str, rrd: Path, out: Path) -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen([sys.executable, "-m", "vctlog", "view", str(rrd), "--serve", "--port", str(port)],
                              stdout=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()
        url = re.search(r"open (http://\S+)", line)
        if url is None:
            print(f"screenshots: {rrd}: the viewer did not start ({line.strip()})", file=sys.stderr)
            return 1
        chromium = DevTools(browser, VIEWER_SIZE)
        try:
            chromium.call("Page.navigate", url=url[1])
            time.sleep(VIEWER_LOAD_S)
            out.mkdir(parents=True, exist_ok=True)
            for name, tab_x in VIEWER_TABS:
                if tab_x is not None:
                    chromium.click(tab_x, TAB_Y)
                    time.sleep(TAB_SETTLE_S)
                chromium.screenshot(out / name)
                print(f"wrote {out / name}")
        finally:
            chromium.close()
    finally:
        server.terminate()
        server.wait(30)
    return 0


def main(argv: list[str]) -> int:
    viewer = argv[:1] == ["--viewer"]
    argv = argv[1:] if viewer else argv
    if len(argv) != 2:
        print("\n".join(line.strip() for line in __doc__.strip().splitlines()[3:5]), file=sys.stderr)
        return 2
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        print("screenshots: chromium is not installed (make browser)", file=sys.stderr)
        return 2
    if viewer:
        rrd = Path(argv[0])
        if not rrd.is_file():
            print(f"screenshots: {rrd}: no such file (vctlog rerun DIR writes it)", file=sys.stderr)
            return 1
        return viewer_shots(browser, rrd, Path(argv[1]))
    report, out = Path(argv[0]).resolve(), Path(argv[1])
    if not report.is_file():
        print(f"screenshots: {report}: no such report (run make demo)", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        # the page's height, measured in a copy that reports it once the figures are drawn
        probe = Path(tmp) / "probe.html"
        probe.write_text(report.read_text(encoding="utf-8").replace("</body>", _HEIGHT + "</body>"), encoding="utf-8")
        dom = _chromium(browser, f"--window-size={WIDTH},{FIRST_SCREEN}", "--dump-dom", probe.as_uri())
        height = int(json.loads(re.search(r'<pre id="height">(\d+)</pre>', dom).group(1)))
    out.mkdir(parents=True, exist_ok=True)
    for name, size in (("report_demo.png", FIRST_SCREEN), ("report_demo_full.png", height)):
        _chromium(browser, f"--window-size={WIDTH},{size}", f"--screenshot={out / name}", report.as_uri())
        print(f"wrote {out / name} ({WIDTH}×{size})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
