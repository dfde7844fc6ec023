"""The steps between files, as pure functions on typed inputs: what the commands and the
nightly pipeline's stages both run."""

from __future__ import annotations

from collections.abc import Callable

import polars as pl

from vctlog.channels import Channels
from vctlog.identify import FITS_SCHEMA, IdentifySettings, identify_windows
from vctlog.model import T_CTRL
from vctlog.recording.types import recording_stem


def recording_name(channels: Channels) -> str:
    """The recording a channels file came from, as the tables name it (its stem)."""
    return recording_stem(channels.metadata.get("source", ""))


def fits_table(
    channels: Channels,
    settings: IdentifySettings = IdentifySettings(),
    *,
    recording: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> pl.DataFrame:
    """Sliding-window fits of every actuator in ``channels``: the fits table."""
    name = recording_name(channels) if recording is None else recording
    engine_id = channels.metadata.get("engine_id") or None
    parts = [
        identify_windows(frame, channels.engine, recording=name, engine_id=engine_id,
                         actuator=actuator, settings=settings, crank=channels.crank, progress=progress)
        for actuator, frame in channels.actuators.items()
    ]
    return pl.concat(parts) if parts else pl.DataFrame(schema=FITS_SCHEMA)


def window_count(channels: Channels, settings: IdentifySettings) -> int:
    """How many windows :func:`fits_table` will fit (for progress bars)."""
    from vctlog.identify.windows import window_starts

    window = int(round(settings.window_s / T_CTRL))
    hop = max(1, int(round(settings.hop_s / T_CTRL)))
    return sum(len(window_starts(f.height, window, hop)) for f in channels.actuators.values())
