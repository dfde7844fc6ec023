"""Bench recordings (CONTRACT §1): finding, reading and validating, writing."""

from vctlog.recording.locate import (
    find_recordings,
    recording_files,
    recording_sha256,
    resolve_recording,
)
from vctlog.recording.reading import read_recording
from vctlog.recording.types import Recording, RecordingMeta
from vctlog.recording.validate import ValidationSettings
from vctlog.recording.writing import write_recording

__all__ = [
    "Recording",
    "RecordingMeta",
    "ValidationSettings",
    "find_recordings",
    "read_recording",
    "recording_files",
    "recording_sha256",
    "resolve_recording",
    "write_recording",
]
