"""The errors vctlog reports to users: each names the file and the reason in one line."""

from __future__ import annotations

from pathlib import Path


class VctlogError(Exception):
    """Base class of the errors that the command line turns into one clear line."""


class BadRecording(VctlogError):
    """A recording (or a channels file) that cannot be used, with the file and the reason."""

    def __init__(self, path: str | Path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class UsageError(VctlogError):
    """Bad command-line usage or configuration (exit status 2)."""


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
