"""The steps between files, as pure functions on typed inputs: what the commands and the
nightly pipeline's stages both run."""

from __future__ import annotations

from collections.abc import Callable

import polars as pl

from vctlog.channels import PIECE_S, ChannelSource
from vctlog.identify import FITS_SCHEMA, IdentifySettings
from vctlog.identify.windows import RecordingWindows
from vctlog.model import T_CTRL
from vctlog.recording.types import recording_stem


def recording_name(channels: ChannelSource) -> str:
    """The recording a channels file came from, as the tables name it (its stem)."""
    return recording_stem(channels.metadata.get("source", ""))


def fits_table(
    channels: ChannelSource,
    settings: IdentifySettings = IdentifySettings(),
    *,
    recording: str | None = None,
    progress: Callable[[int], None] | None = None,
    piece_s: float = PIECE_S,
) -> pl.DataFrame:
    """Sliding-window fits of every actuator in ``channels``: the fits table.

    The channels are gone through once, in pieces of ``piece_s`` (s), every actuator's windows
    fitted as their pieces come in (:class:`vctlog.identify.windows.RecordingWindows`): the
    table is the same whatever ``piece_s``, and for channels in memory or in their file.
    """
    name = recording_name(channels) if recording is None else recording
    engine_id = channels.metadata.get("engine_id") or None
    windows = RecordingWindows(list(channels.actuators), recording=name, engine_id=engine_id,
                               settings=settings, progress=progress)
    for piece in channels.pieces(piece_s):
        windows.add(piece.actuators, piece.engine, piece.crank)
    parts = list(windows.tables().values())
    return pl.concat(parts) if parts else pl.DataFrame(schema=FITS_SCHEMA)


def window_count(channels: ChannelSource, settings: IdentifySettings) -> int:
    """How many windows :func:`fits_table` will fit (for progress bars), from the actuators'
    tick counts (a file's summary holds them)."""
    from vctlog.identify.windows import window_starts

    window = int(round(settings.window_s / T_CTRL))
    hop = max(1, int(round(settings.hop_s / T_CTRL)))
    return sum(len(window_starts(n, window, hop)) for n in channels.ticks.values())
