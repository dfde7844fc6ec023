"""The errors vctlog reports to users: each names the file and the reason in one line."""

from __future__ import annotations

import errno
import shutil
from pathlib import Path


class VctlogError(Exception):
    """Base class of the errors that the command line turns into one clear line.

    Catch it to handle every problem vctlog reports about its inputs (a bad recording, a bad
    channel map or pipeline file, an output folder in use) while letting programming errors
    through. The message is one line that names the file and the reason.

    Attributes
    ----------
    args : tuple
        As for any exception: ``str(error)`` is the one-line message.

    Examples
    --------
    >>> import vctlog
    >>> issubclass(vctlog.BadRecording, vctlog.VctlogError), issubclass(vctlog.UsageError, vctlog.VctlogError)
    (True, True)
    >>> try:
    ...     vctlog.read_recording("no_such_bench_file.mf4")
    ... except vctlog.VctlogError as err:
    ...     print(type(err).__name__)
    BadRecording
    """


class BadRecording(VctlogError):
    """A recording (or a channels file) that cannot be used, with the file and the reason.

    Raised by :func:`vctlog.read_recording`, :func:`vctlog.recording_from_frames` and
    :func:`vctlog.read_channels` for a file that is missing, corrupt, implausible or lacks a
    channel; the message is ``"<path>: <reason>"``.

    Parameters
    ----------
    path : str or Path
        The file at fault.
    reason : str
        Why it cannot be used, in one line.

    Attributes
    ----------
    path : Path
        The file at fault.
    reason : str
        Why it cannot be used.

    Examples
    --------
    >>> import vctlog
    >>> err = vctlog.BadRecording("bench_01.mf4", "ctrl raster: time_s not increasing")
    >>> str(err)
    'bench_01.mf4: ctrl raster: time_s not increasing'
    >>> err.path.name, err.reason
    ('bench_01.mf4', 'ctrl raster: time_s not increasing')
    """

    def __init__(self, path: str | Path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class UsageError(VctlogError):
    """Bad command-line usage or configuration (exit status 2).

    Raised for settings out of range (the settings dataclasses check themselves when built), a
    bad pipeline file or channel map, an inbox that is not a folder, or an output folder
    another run holds. The command line prints the message and exits with status 2.

    Attributes
    ----------
    args : tuple
        As for any exception: ``str(error)`` is the one-line message.

    Examples
    --------
    >>> import vctlog
    >>> try:
    ...     vctlog.IdentifySettings(method="guess")
    ... except vctlog.UsageError as err:
    ...     print(err)
    identify method must be one of direct, projection, not 'guess'
    """


class ChannelMapError(BadRecording, UsageError):
    """A channel map that does not fit a recording (a glob matching no channel or several, a file
    name its identity regex does not match): a configuration error (exit status 2) that names the
    map file, and in a batch fails only the recording it met."""


def one_line(text: str) -> str:
    """``text`` as one line of printable characters: control characters (a newline or an escape
    sequence in a file name, say) are written as Python escapes (``\\n``, ``\\x1b``), so that a
    name can neither start a line of its own on stderr nor move the terminal's cursor."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def os_error_line(exc: OSError) -> str:
    """An OSError as "FILE: cause" (``No space left on device``, ``Read-only file system``…)."""
    where = exc.filename if exc.filename is not None else "vctlog"
    return f"{where}: {exc.strerror or exc}"


def quiet_native_logs() -> None:
    """Keep the logs of the Rust MCAP writer (foxglove) off stderr: on a full disk it logs a
    line for every message it could not write, thousands of them, where vctlog reports the
    failure once. Takes effect in a process only before its first MCAP file is written."""
    import foxglove

    foxglove.set_log_level("CRITICAL")


FULL_BYTES = 1 << 20
"""A device with less free space than this is full: no output of vctlog fits in it."""


def nearest_folder(folder: Path) -> Path | None:
    """``folder`` or, while it does not exist, its nearest ancestor that does (the device a
    write into it lands on)."""
    return next((p for p in (folder, *folder.parents) if p.is_dir()), None)


def out_of_space(folder: Path, exc: BaseException) -> str | None:
    """Why a write into ``folder`` failed (``exc``) when its device is full, else None. A
    writer in native code need not say why it failed (the MCAP writer's error names no
    cause), so the device is asked too, before the caller removes what it wrote."""
    errors = [exc, *(e for e in (exc.__cause__, exc.__context__) if e is not None)]
    no_space = any(isinstance(e, OSError) and e.errno == errno.ENOSPC for e in errors)
    existing = nearest_folder(folder)
    try:
        usage = shutil.disk_usage(existing)
    except (OSError, TypeError):
        return None
    if not no_space and usage.free >= FULL_BYTES:
        return None
    return (f"no space left on the device of {folder} ({usage.free // 1024} KiB free "
            f"of {usage.total // 1024} KiB); free some space and run again")
