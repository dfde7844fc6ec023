"""Atomic file output: write to a temporary name in the target's folder, rename on success.

A reader (or a crashed run's successor) sees either the old file or the complete new one,
never a partial one; a failed write leaves nothing behind.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

_NAME_CHARS = 200
"""Most characters of the target's name that its temporary name repeats."""

_FSYNC_DEFERRED: ContextVar[bool] = ContextVar("vctlog_fsync_deferred", default=False)


@contextmanager
def fsync_deferred() -> Iterator[None]:
    """Within this block (in this context: threads started in it do not inherit it),
    :func:`atomic_path` renames without its fsync: for a caller that writes into a staging
    folder and makes each file durable itself before it installs it (the pipeline runner)."""
    token = _FSYNC_DEFERRED.set(True)
    try:
        yield
    finally:
        _FSYNC_DEFERRED.reset(token)


@contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on normal exit it is fsynced and renamed onto
    ``target``, on an exception it is removed."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    # (the name cut short: a file system allows 255 characters, and the target may have ~250)
    fd, name = tempfile.mkstemp(prefix=f".{target.name[:_NAME_CHARS]}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(name)
    # mkstemp makes the file private; outputs get the permissions of any other new file.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        if not _FSYNC_DEFERRED.get():
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
