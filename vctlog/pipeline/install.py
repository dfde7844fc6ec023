"""Installing a stage's outputs: staged in a temporary folder, made durable, renamed into place,
then vouched for by the stage's manifest.

The runner does this for every stage alike. A recording's stages hand their installs to an
:class:`Installer`, which works through them on a thread of its own: the fsyncs are disk time
(more of it when two workers write at once) that the next stage's computing can overlap.
The order is that of the stages, so a manifest is written after its outputs are in place and
after every earlier stage's manifest; once an install fails, nothing later is installed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Self

from vctlog.pipeline.cache import STATE_DIR, Output


_LABEL_CHARS = 64
"""Most characters of a label a staging folder's name keeps: with a long stem (up to ~250
characters) the whole label would pass the file system's 255 a name may have."""


def new_staging(out: Path, label: str) -> Path:
    """A fresh temporary folder under ``OUT/.vctlog/tmp/`` (same file system as the outputs,
    so that installing is a rename), its name starting with ``label`` (cut short)."""
    root = out / STATE_DIR / "tmp"
    root.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f"{label[:_LABEL_CHARS]}.", dir=root))


@contextmanager
def staging(out: Path, label: str) -> Iterator[Path]:
    """:func:`new_staging`, removed on exit."""
    path = new_staging(out, label)
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def install(staged: Mapping[str, Path], target_dir: Path, out: Path) -> dict[str, Output]:
    """Move every staged output into ``target_dir`` (fsync, then rename); returns each output's
    size and digest keyed by its path relative to ``out``."""
    missing = [n for n, p in staged.items() if not p.is_file()]
    if missing:
        raise RuntimeError(f"the stage did not write {', '.join(missing)}")
    target_dir.mkdir(parents=True, exist_ok=True)
    written: dict[str, Output] = {}
    for name, tmp in staged.items():
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        written[str((target_dir / name).relative_to(out))] = Output.of(tmp)
    for name, tmp in staged.items():
        os.replace(tmp, target_dir / name)
    dir_fd = os.open(target_dir, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return written


class InstallFailed(Exception):
    """An install of ``stage`` raised ``error`` (the task fails at that stage)."""

    def __init__(self, stage: str, error: Exception):
        super().__init__(stage, error)
        self.stage, self.error = stage, error


class Installer:
    """One task's installs, in order, on a background thread (see the module docstring).

    ``submit(stage, staging_dir, job)`` queues ``job()`` (install and manifest) and removes
    ``staging_dir`` after it, whether it ran or not. Once a job has raised, later jobs are
    skipped, and :meth:`check` (at once) and :meth:`settle` (after waiting for everything
    queued) raise its error from then on: :class:`InstallFailed` for an ``Exception``, anything
    else (an interpreter exit, say) as it is. Use as a context manager: leaving it waits for
    what is queued; the caller settles before it trusts the installs.
    """

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="vctlog-install")
        self._queued: list[Future] = []
        self._error: tuple[str, BaseException] | None = None

    def submit(self, stage: str, staging_dir: Path, job: Callable[[], None]) -> None:
        try:
            self.check()
            self._queued.append(self._pool.submit(self._run, stage, staging_dir, job))
        except BaseException:
            shutil.rmtree(staging_dir, ignore_errors=True)
            raise

    def _run(self, stage: str, staging_dir: Path, job: Callable[[], None]) -> None:
        try:
            if self._error is None:
                job()
        except BaseException as error:
            self._error = (stage, error)
        finally:
            shutil.rmtree(staging_dir, ignore_errors=True)

    def check(self) -> None:
        """Raise the error of a failed install, if one has failed by now."""
        if self._error is not None:
            stage, error = self._error
            if isinstance(error, Exception):
                raise InstallFailed(stage, error) from error
            raise error

    def settle(self) -> None:
        """Wait for every install queued so far, then :meth:`check`."""
        for future in list(self._queued):
            future.result()
        self.check()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_) -> None:
        # the queued installs finish (after an error too): every staged output ends installed
        # or removed
        self._pool.shutdown(wait=True)
