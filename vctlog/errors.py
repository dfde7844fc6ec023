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
