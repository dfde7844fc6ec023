"""Bench recordings: finding, reading (with a channel map for files in a cell's own names) and
validating, writing."""

from vctlog.recording.channel_map import (
    INBOX_MAP,
    ChannelMap,
    inbox_channel_map,
    load_channel_map,
)
from vctlog.recording.locate import (
    find_recordings,
    recording_files,
    recording_sha256,
    resolve_recording,
)
from vctlog.recording.reading import read_recording
from vctlog.recording.stored import FrameStore, StoredFrame
from vctlog.recording.types import Recording, RecordingMeta
from vctlog.recording.validate import ValidationSettings
from vctlog.recording.writing import write_recording

__all__ = [
    "INBOX_MAP",
    "ChannelMap",
    "Recording",
    "RecordingMeta",
    "FrameStore",
    "StoredFrame",
    "ValidationSettings",
    "find_recordings",
    "inbox_channel_map",
    "load_channel_map",
    "read_recording",
    "recording_files",
    "recording_sha256",
    "resolve_recording",
    "write_recording",
]
