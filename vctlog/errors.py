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
