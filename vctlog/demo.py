"""``make demo``: the nightly pipeline on the bundled fixtures, then where to look.

``python -m vctlog.demo [OUT]`` runs ``vctlog nightly fixtures --out OUT`` (``out`` by default)
and prints the report's path and each recording's ``.rrd`` with the command that opens it.
"""

from __future__ import annotations

import os
import shlex
import shutil
import sys
from pathlib import Path

from vctlog.pipeline import run_nightly
from vctlog.resources import resource_dir


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0] if args else "out")
    try:
        inbox = resource_dir("fixtures")
    except FileNotFoundError:
        print("vctlog demo: the bundled fixtures/ are not here (run it from a source checkout)",
              file=sys.stderr)
        return 2
    status = run_nightly(inbox, out, workers=min(2, os.cpu_count() or 1))
    report = out / "report.html"
    if report.is_file():
        print(f"\nmorning report: {report.resolve()}")
    rrds = sorted(out.glob("*/*.rrd"))
    if rrds:
        vctlog = vctlog_command()
        print(f"Rerun recordings (open one with `{vctlog} view PATH`, add --serve without a display):")
        for path in rrds:
            print(f"  {vctlog} view {shlex.quote(str(path))}")
    return status


def vctlog_command() -> str:
    """How to run vctlog from the user's shell, as printed: ``vctlog`` when it is on PATH, else
    the script next to this Python (``make demo`` runs in a virtualenv nobody activated)."""
    if shutil.which("vctlog"):
        return "vctlog"
    beside = Path(sys.executable).parent / "vctlog"
    return shlex.quote(str(beside)) if beside.is_file() else "vctlog"


if __name__ == "__main__":
    sys.exit(main())
