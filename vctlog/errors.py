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


class ChannelMapError(BadRecording, UsageError):
    """A channel map that does not fit a recording (a glob matching no channel or several, a file
    name its identity regex does not match): a configuration error (exit status 2) that names the
    map file, and in a batch fails only the recording it met."""
