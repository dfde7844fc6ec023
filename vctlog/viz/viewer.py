"""Open a recording's ``.rrd``: the desktop viewer, or the web viewer served on 127.0.0.1.

Both run the ``rerun`` executable that ships with the SDK, in the foreground until it ends (the
window closes, or Ctrl-C): no detached viewer, no zombie. Everything listens on 127.0.0.1
only — the executable's default (and the SDK's ``serve_grpc``/``serve_web_viewer``, which take
no address) is every interface.

- desktop: ``rerun --bind 127.0.0.1 FILE`` (on the default port 9876 the executable hands the
  file to a viewer that already listens there, says its help). Without a display (``DISPLAY``/``WAYLAND_DISPLAY`` unset on Linux)
  nothing is started: the command says so and points to ``--serve`` (``rr.spawn`` would warn
  only after seconds and leave a zombie behind).
- ``serve``: ``rerun --serve-web --bind 127.0.0.1 --port GRPC --web-viewer-port WEB FILE``; once
  both ports answer, the URL to open is printed.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO
from urllib.parse import quote

import rerun_cli

from vctlog.errors import UsageError

HOST = "127.0.0.1"
WEB_PORT = 9090
GRPC_PORT = 9876
READY_TIMEOUT_S = 20.0
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


@dataclass(frozen=True)
class WebViewer:
    """A running web viewer: the ``rerun`` process and the URL to open in a browser."""

    process: subprocess.Popen
    url: str


def find_rrd(path: str | Path) -> Path:
    """The ``.rrd`` that ``path`` names: the file itself, or the only ``.rrd`` in a folder
    (a nightly output folder ``OUT/<stem>/``). ``UsageError`` when there is none (or several)."""
    path = Path(path)
    if path.is_dir():
        found = sorted(path.glob("*.rrd"))
        if len(found) != 1:
            what = "no .rrd file" if not found else f"{len(found)} .rrd files ({', '.join(p.name for p in found)})"
            raise UsageError(f"{path}: {what} in this folder; name the file")
        return found[0]
    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    if path.suffix != ".rrd":
        raise UsageError(f"{path}: not an .rrd file")
    return path


def rerun_executable() -> Path:
    """The ``rerun`` executable of the installed SDK (``rerun_cli``), else the one on PATH."""
    bundled = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
    if bundled.is_file():
        return bundled
    found = shutil.which("rerun")
    if found is None:
        raise UsageError("the Rerun viewer executable was not found (install rerun-sdk)")
    return Path(found)


def has_display(environ: dict[str, str] | None = None) -> bool:
    """True where a desktop window can open: always on macOS and Windows, elsewhere with an
    X11 (``DISPLAY``) or Wayland (``WAYLAND_DISPLAY``) display."""
    env = os.environ if environ is None else environ
    if sys.platform == "darwin" or sys.platform == "win32":
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def desktop_command(rrd: Path) -> list[str]:
    return [str(rerun_executable()), "--bind", HOST, str(rrd)]


def web_command(rrd: Path, web_port: int, grpc_port: int) -> list[str]:
    return [str(rerun_executable()), "--serve-web", "--bind", HOST, "--port", str(grpc_port),
            "--web-viewer-port", str(web_port), str(rrd)]


def web_url(web_port: int, grpc_port: int) -> str:
    """The web viewer's address, told where to fetch the recording (both on 127.0.0.1)."""
    proxy = f"rerun+http://{HOST}:{grpc_port}/proxy"
    return f"http://{HOST}:{web_port}/?url={quote(proxy, safe='')}"


@contextmanager
def serve_web(rrd: Path, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> Iterator[WebViewer]:
    """Serve ``rrd`` in the web viewer on 127.0.0.1 while the ``with`` block runs.

    Yields once both ports accept connections; ``RuntimeError`` with the executable's last
    words when it exits first (a port taken, say) or is not ready within 20 s. On exit the
    process is stopped (SIGINT, then killed if it lingers).
    """
    # its log goes to a file: a pipe nobody reads would fill up and stall a long session
    with tempfile.TemporaryFile("w+") as log:
        process = subprocess.Popen(web_command(rrd, web_port, grpc_port), stdin=subprocess.DEVNULL,
                                   stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + READY_TIMEOUT_S
            while not (_listening(web_port) and _listening(grpc_port)):
                if process.poll() is not None:
                    log.seek(0)
                    raise RuntimeError(f"the web viewer exited with status {process.returncode}: {_tail(log.read())}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the web viewer did not listen on {HOST}:{web_port} and :{grpc_port} "
                                       f"within {READY_TIMEOUT_S:g} s")
                time.sleep(0.1)
            yield WebViewer(process, web_url(web_port, grpc_port))
        finally:
            _stop(process)


def view(path: str | Path, *, serve: bool = False, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT,
         out: TextIO = sys.stdout, err: TextIO = sys.stderr) -> int:
    """``vctlog view PATH [--serve]``: open the recording's ``.rrd`` and wait until the viewer ends.

    Returns the exit status: 0 when the viewer ended normally (or Ctrl-C); 1 when it failed;
    2 (``EXIT_USAGE``) when ``PATH`` names no ``.rrd`` or, without ``serve``, there is no display
    — the message then suggests ``--serve``. Messages go to ``out``/``err``.
    """
    try:
        rrd = find_rrd(path)
    except UsageError as e:
        print(f"vctlog view: {e}", file=err)
        return EXIT_USAGE
    if serve:
        return _serve(rrd, web_port, grpc_port, out, err)
    if not has_display():
        print("vctlog view: no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY are unset);"
              f" use `vctlog view {path} --serve` and open the printed URL in a browser", file=err)
        return EXIT_USAGE
    process = subprocess.Popen(desktop_command(rrd), stdin=subprocess.DEVNULL)
    try:
        status = process.wait()
    except KeyboardInterrupt:
        _stop(process)
        return EXIT_OK
    return _ended(status, "the viewer", err)


def _serve(rrd: Path, web_port: int, grpc_port: int, out: TextIO, err: TextIO) -> int:
    try:
        with serve_web(rrd, web_port, grpc_port) as viewer:
            print(f"serving {rrd.name} on {HOST} only; open {viewer.url}  (Ctrl-C stops)", file=out, flush=True)
            try:
                status = viewer.process.wait()
            except KeyboardInterrupt:
                return EXIT_OK
    except RuntimeError as e:
        print(f"vctlog view: {e}", file=err)
        return EXIT_FAILED
    return _ended(status, "the web viewer", err)


def _ended(status: int, what: str, err: TextIO) -> int:
    # Ctrl-C in the terminal reaches the viewer too: ended by SIGINT is a normal end
    if status in (0, -signal.SIGINT):
        return EXIT_OK
    print(f"vctlog view: {what} exited with status {status}", file=err)
    return EXIT_FAILED


def _listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((HOST, port)) == 0


def _stop(process: subprocess.Popen, grace_s: float = 5.0) -> None:
    """End ``process`` (SIGINT, as Ctrl-C would; SIGKILL if it is still there after ``grace_s``)."""
    if process.poll() is None:
        if sys.platform == "win32":
            process.terminate()
        else:
            process.send_signal(signal.SIGINT)
        try:
            process.wait(grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _tail(text: str, lines: int = 5) -> str:
    return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:]) or "(no output)"
