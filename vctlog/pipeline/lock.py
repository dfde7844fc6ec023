"""One nightly run per output folder: an advisory lock on ``OUT/.vctlog/lock``.

``flock`` is held by the open file, so the kernel releases it when the holder exits in any way,
SIGKILL included: a killed run never leaves a stale lock behind. The file keeps the holder's pid,
host and start time so that the refusal says who holds it. (``flock`` locks are local to a
machine: several machines writing one OUT over NFS are not kept apart by it.)
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
from datetime import datetime
from pathlib import Path
from typing import Self

from vctlog.errors import UsageError
from vctlog.pipeline.cache import STATE_DIR


class OutputBusy(UsageError):
    """Another run holds the output folder (exit status 2: nothing was done)."""


class OutputLock:
    """Context manager holding the lock of output folder ``out`` (raises OutputBusy when taken)."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.path = self.out / STATE_DIR / "lock"
        self._fd: int | None = None

    def __enter__(self) -> Self:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:  # a read-only OUT, say: nothing can be done in it
            raise UsageError(f"{self.out}: cannot write to the output folder ({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise OutputBusy(
                f"{self.out} is in use by another vctlog nightly run{holder}; wait for it to "
                f"finish or use another --out"
            ) from None
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "since": datetime.now().astimezone().isoformat(timespec="seconds")}
        try:
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps(info).encode())
        except OSError as exc:  # a full disk: no room for the run's outputs either
            os.close(fd)
            raise UsageError(f"{self.out}: cannot write to the output folder ({exc.strerror or exc})") from None
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            # Closing releases the lock; the file stays (removing it would race with a
            # run that has just opened it).
            os.close(self._fd)
            self._fd = None


def _holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        return f" (pid {info['pid']} on {info['host']}, since {info['since']})"
    except (OSError, ValueError, KeyError, TypeError):
        return ""
