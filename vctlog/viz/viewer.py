"""Open a recording's ``.rrd``: the desktop viewer, or the web viewer served on one address.

Both run the ``rerun`` executable that ships with the SDK, in the foreground until it ends (the
window closes, Ctrl-C, or SIGTERM to vctlog): no detached viewer, no zombie, no listener left
behind. The address is 127.0.0.1 unless ``--host`` says otherwise — the executable's default
(and the SDK's ``serve_grpc``/``serve_web_viewer``, which take no address) is every interface.

- desktop: ``rerun --bind HOST [--port PORT] FILE`` (on the default port 9876 the executable
  hands the file to a viewer that already listens there, says its help). Without a display
  (``DISPLAY``/``WAYLAND_DISPLAY`` unset on Linux) nothing is started: the command says so and
  points to ``--serve`` (``rr.spawn`` would warn only after seconds and leave a zombie behind).
- ``serve``: ``rerun --serve-web --bind HOST --port 0 --web-viewer-port WEB FILE``. A web port
  already taken is refused before anything starts (else the executable would point the user at
  the other program's listener). The gRPC port is the executable's to choose (``0``): the
  browser learns it from the URL, so the user never has to; the URL is printed once the
  executable has said where it listens and both ports answer.

An ``.rrd`` written beside its channels file leaves the channels' series to it
(:func:`vctlog.viz.rerun_log.log_recording`): once the viewer listens, they are read from that
file and streamed into the same recording (its id is read from the ``.rrd``), so the viewer
shows the channels with the fits as if the file held both. The file opens at once; the
channels arrive over a few seconds per recorded hour.

The child is started in its own session (a Ctrl-C in the terminal reaches vctlog only, which
then stops it) and, on Linux, with a parent-death signal, so that even a SIGKILL of vctlog
does not leave it running.
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TextIO
from urllib.parse import quote

import rerun_cli

from vctlog.errors import BadRecording, UsageError, one_line

if TYPE_CHECKING:
    from vctlog.channels import ChannelsFile
    from vctlog.viz.rerun_log import LeftChannels

HOST = "127.0.0.1"
WEB_PORT = 9090
GRPC_PORT = 9876
READY_TIMEOUT_S = 20.0
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
_PR_SET_PDEATHSIG = 1
# what the executable logs once it listens (rerun-sdk 0.2x–0.4x)
_WEB_LISTENING = re.compile(r"Hosting a web-viewer at https?://[^\s:]+:(\d+)")
_GRPC_LISTENING = re.compile(r"Listening for gRPC connections on \S+:(\d+)")


@dataclass(frozen=True)
class WebViewer:
    """A running web viewer: the ``rerun`` process, its ports and the URL to open in a browser."""

    process: subprocess.Popen
    url: str
    web_port: int
    grpc_port: int


class Stopped(Exception):
    """SIGTERM, SIGHUP or SIGINT reached vctlog while a viewer ran: stop it and end normally."""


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


def desktop_command(rrd: Path, host: str = HOST, port: int | None = None) -> list[str]:
    return [str(rerun_executable()), "--bind", host, *(["--port", str(port)] if port else []), str(rrd)]


def web_command(rrd: Path, web_port: int, host: str = HOST) -> list[str]:
    return [str(rerun_executable()), "--serve-web", "--bind", host, "--port", "0",
            "--web-viewer-port", str(web_port), str(rrd)]


def web_url(host: str, web_port: int, grpc_port: int) -> str:
    """The web viewer's address, told where to fetch the recording."""
    return f"http://{_url_host(host)}:{web_port}/?url={quote(_proxy_url(host, grpc_port), safe='')}"


def _proxy_url(host: str, grpc_port: int) -> str:
    """The gRPC proxy of the viewer listening on ``host:grpc_port``."""
    return f"rerun+http://{_url_host(host)}:{grpc_port}/proxy"


def port_taken(host: str, port: int) -> bool:
    """True when another program listens on ``host:port`` (``UsageError`` for a host that is
    not an address of this machine). ``SO_REUSEADDR`` as a server sets it: a port left in
    TIME_WAIT is free, a listening one is not."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                return True
            raise UsageError(f"--host {host}: cannot listen there ({e.strerror or e})") from None
    return False


@contextmanager
def serve_web(rrd: Path, web_port: int = WEB_PORT, host: str = HOST) -> Iterator[WebViewer]:
    """Serve ``rrd`` in the web viewer on ``host`` while the ``with`` block runs.

    ``web_port`` 0 lets the executable choose. ``UsageError`` when ``web_port`` is taken;
    ``RuntimeError`` with the executable's last words when it exits first or is not ready
    within 20 s. Yields once it has said where it listens and both ports answer. On exit the
    process is stopped (SIGTERM, then killed if it lingers).
    """
    if web_port and port_taken(host, web_port):
        raise UsageError(f"{host}:{web_port} is taken by another program; choose another port with --port")
    # its log goes to a file: a pipe nobody reads would fill up and stall a long session
    with tempfile.TemporaryFile("w+") as log:
        process = _start(web_command(rrd, web_port, host), stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + READY_TIMEOUT_S
            while True:
                log.seek(0)
                said = log.read()
                web, grpc = _WEB_LISTENING.search(said), _GRPC_LISTENING.search(said)
                if web and grpc and _listening(host, int(web[1])) and _listening(host, int(grpc[1])):
                    break
                if process.poll() is not None:
                    raise RuntimeError(f"the web viewer exited with status {process.returncode}: {_tail(said)}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the web viewer did not listen on {host} within {READY_TIMEOUT_S:g} s: "
                                       f"{_tail(said)}")
                time.sleep(0.1)
            ports = int(web[1]), int(grpc[1])
            yield WebViewer(process, web_url(host, *ports), *ports)
        finally:
            _stop(process)


def view(path: str | Path, *, serve: bool = False, host: str = HOST, port: int | None = None,
         out: TextIO = sys.stdout, err: TextIO = sys.stderr) -> int:
    """``vctlog view PATH [--serve] [--host H] [--port P]``: open the recording's ``.rrd`` and
    wait until the viewer ends.

    ``port``: the web viewer's (default 9090) with ``serve``, else the desktop viewer's (default
    9876). Returns the exit status: 0 when the viewer ended normally (or Ctrl-C, SIGTERM); 1
    when it failed; 2 (``EXIT_USAGE``) when ``PATH`` names no ``.rrd``, the port is taken, or,
    without ``serve``, there is no display — the message then suggests ``--serve``. Messages
    go to ``out``/``err``.
    """
    try:
        if port is not None and not 0 <= port <= 65535:
            raise UsageError(f"--port {port}: not a port number (0-65535)")
        rrd = find_rrd(path)
        added = _channels_to_add(rrd, err)
        with _signals_stop():
            if serve:
                return _serve(rrd, host, WEB_PORT if port is None else port, added, out, err)
            return _desktop(rrd, host, port, path, added, err)
    except UsageError as e:
        print(f"vctlog view: {e}", file=err)
        return EXIT_USAGE


@dataclass(frozen=True)
class _Added:
    """The channels an ``.rrd`` left to its channels file, and what they join there."""

    left: LeftChannels
    channels: ChannelsFile


def _channels_to_add(rrd: Path, err: TextIO) -> _Added | None:
    """What :func:`_add_channels` will stream for ``rrd``: None when the file holds its channels.
    A channels file that is missing, unreadable or not the one the ``.rrd`` was made from, or
    an ``.rrd`` whose properties cannot be read, is said on ``err`` in one line and the
    ``.rrd`` opened as it is."""
    from vctlog.channels import open_channels
    from vctlog.viz.rerun_log import left_channels

    try:
        left = left_channels(rrd)
    except ValueError as e:
        print(f"vctlog view: {rrd.name} is shown as it is (its properties could not be read: {e})", file=err)
        return None
    if left is None:
        return None
    try:
        channels = open_channels(left.path)
    except BadRecording as e:
        print(f"vctlog view: {rrd.name} is shown without its channels: {e}", file=err)
        return None
    if not left.matches(channels):
        print(f"vctlog view: {rrd.name} is shown without its channels: {left.path} is not the channels file it "
              f"was made from (ingested again since?); run `vctlog rerun` on the folder again", file=err)
        return None
    return _Added(left, channels)


def _add_channels(added: _Added | None, process: subprocess.Popen, host: str, grpc_port: int,
                  err: TextIO) -> None:
    """Stream ``added``'s channels into the viewer that listens (or will) on ``grpc_port``, on a
    thread of their own, so that the caller can wait for the viewer: closing it, or Ctrl-C,
    ends the command while they stream. A failure is said on ``err`` in one line and the
    viewer left running with what it has."""
    if added is None:
        return
    from vctlog.viz.rerun_log import LiveViewer, log_channels

    def stream() -> None:
        if not _wait_listening(process, host, grpc_port):
            if process.poll() in (None, 0):
                print(f"vctlog view: no viewer listened on {host}:{grpc_port} within {READY_TIMEOUT_S:g} s; "
                      f"{added.channels.path.name}'s channels were not added", file=err)
            return
        try:
            log_channels(LiveViewer(_proxy_url(host, grpc_port)), added.channels, added.left.recording_id,
                         settings=added.left.settings)
        except Exception as e:  # noqa: BLE001 - the viewer runs on with what it has, whatever failed
            print(f"vctlog view: the channels of {added.channels.path} did not reach the viewer: {one_line(str(e))}",
                  file=err)

    # a daemon: the command ends with the viewer, whatever the stream is doing
    threading.Thread(target=stream, name="vctlog-view-channels", daemon=True).start()


def _desktop(rrd: Path, host: str, port: int | None, path: str | Path, added: _Added | None, err: TextIO) -> int:
    if not has_display():
        print("vctlog view: no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY are unset);"
              f" use `vctlog view {shlex.quote(str(path))} --serve` and open the printed URL in a browser",
              file=err)
        return EXIT_USAGE
    process = _start(desktop_command(rrd, host, port))
    try:
        _add_channels(added, process, host, port or GRPC_PORT, err)
        status = process.wait()
    except (KeyboardInterrupt, Stopped):
        return EXIT_OK
    finally:
        _stop(process)
    return _ended(status, "the viewer", err)


def _serve(rrd: Path, host: str, web_port: int, added: _Added | None, out: TextIO, err: TextIO) -> int:
    try:
        with serve_web(rrd, web_port, host) as viewer:
            print(f"serving {rrd.name} on {host} only; open {viewer.url}  (Ctrl-C stops)", file=out, flush=True)
            try:
                _add_channels(added, viewer.process, host, viewer.grpc_port, err)
                status = viewer.process.wait()
            except (KeyboardInterrupt, Stopped):
                return EXIT_OK
    except RuntimeError as e:
        print(f"vctlog view: {e}", file=err)
        return EXIT_FAILED
    except (KeyboardInterrupt, Stopped):  # while it was starting
        return EXIT_OK
    return _ended(status, "the web viewer", err)


@contextmanager
def _signals_stop() -> Iterator[None]:
    """While a viewer runs, SIGTERM, SIGHUP and SIGINT unwind, so that the child is stopped on
    the way out: the default action of the first two would end vctlog and leave it running, and
    SIGINT is ignored altogether when vctlog was started in the background by a shell."""
    if sys.platform == "win32" or threading.current_thread() is not threading.main_thread():
        yield  # handlers can only be set from the main thread
        return

    def stop(signum, frame):
        raise Stopped(signal.Signals(signum).name)

    previous = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _start(command: list[str], **kwargs) -> subprocess.Popen:
    if sys.platform == "win32":
        return subprocess.Popen(command, stdin=subprocess.DEVNULL, **kwargs)
    return subprocess.Popen(command, stdin=subprocess.DEVNULL, start_new_session=True,
                            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None, **kwargs)


def _die_with_parent() -> None:
    # runs in the child between fork and exec: SIGTERM it when vctlog ends, however it ends
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _ended(status: int, what: str, err: TextIO) -> int:
    if status in (0, -signal.SIGINT, -signal.SIGTERM):
        return EXIT_OK
    print(f"vctlog view: {what} exited with status {status}", file=err)
    return EXIT_FAILED


def _wait_listening(process: subprocess.Popen, host: str, port: int) -> bool:
    """Wait until a viewer listens on ``port``: True once one does (``process``, or the viewer
    it handed the file to and exited), False if ``process`` failed or none listens within
    :data:`READY_TIMEOUT_S`."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not _listening(host, port):
        if process.poll() not in (None, 0) or time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def _listening(host: str, port: int) -> bool:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((_connect_host(host), port)) == 0


def _connect_host(host: str) -> str:
    # a wildcard address is listened on, not connected to
    return {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}.get(host, host)


def _url_host(host: str) -> str:
    h = _connect_host(host)
    return f"[{h}]" if ":" in h else h


def _stop(process: subprocess.Popen, grace_s: float = 5.0) -> None:
    """End ``process`` (SIGTERM; SIGKILL if it is still there after ``grace_s``)."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _tail(text: str, lines: int = 5) -> str:
    return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:]) or "(no output)"
