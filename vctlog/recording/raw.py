"""What the file readers hand to validation: the rasters as found, before any checks or bridging."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np
import polars as pl

from vctlog.recording.names import FileChannel
from vctlog.recording.stored import StoredFrame


@dataclass(frozen=True)
class Header:
    """Engine and bench ids and the wall-clock start, as the file states them."""

    engine_id: str | None = None
    bench_id: str | None = None
    started_at: datetime | None = None
    """Timezone-aware, or None when the file does not say."""


@dataclass(frozen=True)
class OtherRaster:
    """A channel that lies on another raster than its own (e.g. oil temperature at 100 ms):
    its samples, in vctlog's unit, on that raster's own time."""

    time_s: np.ndarray
    values: np.ndarray
    where: str
    """Where in the file it lies, for messages (e.g. ``channel group 3 (100ms)``)."""


@dataclass(frozen=True)
class RawRecording:
    """Both rasters as read: Float64 columns (NaN or null where the file has no value), in
    memory or, read with a store, on disk (:class:`~vctlog.recording.stored.StoredFrame`).

    ``crank`` and ``ctrl`` hold ``time_s`` and whichever of vctlog's channels the file has on
    that raster, under vctlog's names and in its units (duty as a fraction); ``elsewhere`` the
    channels found on other rasters. ``crank_file``/``ctrl_file`` are the files to name in errors
    (the same ``.mf4`` for MDF4); ``crank_found``/``ctrl_found`` every channel those files hold,
    as they name them (for the messages about a channel that is missing).
    """

    crank: pl.DataFrame | StoredFrame
    ctrl: pl.DataFrame | StoredFrame
    crank_file: Path
    ctrl_file: Path
    header: Header = field(default_factory=Header)
    notes: tuple[str, ...] = ()
    """Remarks from reading (e.g. unit conversions)."""
    elsewhere: Mapping[str, OtherRaster] = field(default_factory=dict)
    crank_found: tuple[FileChannel, ...] = ()
    ctrl_found: tuple[FileChannel, ...] = ()


_STREAM_REPR = re.compile(r"<_io\.\w+ object at 0x[0-9a-fA-F]+>")


def exception_summary(exc: BaseException, file_name: str = "the file") -> str:
    """One short line for an error raised by a file library: its type and first message line.

    vctlog hands libraries the bytes it read, so their messages name an in-memory stream
    (``<_io.BytesIO object at 0x…>``): that is replaced by ``file_name``.
    """
    lines = str(exc).strip().splitlines()
    first = _STREAM_REPR.sub(file_name, lines[0])[:160] if lines else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__
