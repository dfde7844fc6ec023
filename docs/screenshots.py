"""Screenshots of a morning report for the docs, by headless Chromium (``make docs-images``).

    python docs/screenshots.py REPORT.html OUT_DIR

Writes ``report_demo.png`` (the page as it opens: alarms, recordings, the first figures) and
``report_demo_full.png`` (the whole page). Chromium is given virtual time to run plotly.js
before the shot, so the figures are drawn; nothing is fetched (the report is self-contained).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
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


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    report, out = Path(argv[0]).resolve(), Path(argv[1])
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        print("screenshots: chromium is not installed (make browser)", file=sys.stderr)
        return 2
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
