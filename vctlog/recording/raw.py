"""What the file readers hand to validation: the rasters as found, before any checks or bridging."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import polars as pl


@dataclass(frozen=True)
class Header:
    """Engine and bench ids and the wall-clock start, as the file states them."""

    engine_id: str | None = None
    bench_id: str | None = None
    started_at: datetime | None = None
    """Timezone-aware, or None when the file does not say."""


@dataclass(frozen=True)
class RawRecording:
    """Both rasters as read: Float64 columns (NaN or null where the file has no value).

    ``crank`` and ``ctrl`` hold ``time_s`` and whichever CONTRACT channels the file has (duty
    already as a fraction); ``crank_file``/``ctrl_file`` are the files to name in errors (the same
    ``.mf4`` for MDF4).
    """

    crank: pl.DataFrame
    ctrl: pl.DataFrame
    crank_file: Path
    ctrl_file: Path
    header: Header = field(default_factory=Header)
    notes: tuple[str, ...] = ()
    """Remarks from reading (e.g. unit conversions)."""


def exception_summary(exc: BaseException) -> str:
    """One short line for an error raised by a file library: its type and first message line."""
    lines = str(exc).strip().splitlines()
    first = lines[0][:160] if lines else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__
