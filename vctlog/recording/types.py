"""The one form of a bench recording, whatever file it came from."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import polars as pl

from vctlog import ACTUATORS
from vctlog.recording.stored import StoredFrame

CRANK_COLUMNS = ("time_s", "crank_deg", "engine_speed_rpm")
"""Crank-raster columns every recording has; ``ivo_deg``/``evo_deg`` per actuator present."""

CTRL_COLUMNS = ("time_s", "map_kpa", "oil_temp_c")
"""Ctrl-raster columns every recording has; ``*_ref_deg``/``*_duty`` per actuator present."""


def actuator_columns(actuator: str) -> dict[str, tuple[str, ...]]:
    """Columns an actuator contributes to each raster, e.g. inlet → ivo_deg; ivo_ref_deg, ivo_duty."""
    p = ACTUATORS[actuator]
    return {"crank": (f"{p}_deg",), "ctrl": (f"{p}_ref_deg", f"{p}_duty")}


def recording_stem(file_name: str) -> str:
    """A recording's name without its form: ``steps_001.mf4`` and ``steps_001.crank.csv`` → ``steps_001``."""
    for suffix in (".crank.parquet", ".crank.csv", ".ctrl.parquet", ".ctrl.csv", ".mf4", ".MF4"):
        if file_name.endswith(suffix):
            return file_name[: -len(suffix)]
    return Path(file_name).stem


@dataclass(frozen=True)
class RecordingMeta:
    """Header of a recording: where it came from and which engine and bench made it."""

    source: Path
    """The file the recording was read from (the ``.mf4``, or the pair's ``.crank.*`` file)."""
    sha256: str
    """sha256 of the source file(s): one file's digest, or the digest of a pair's digests."""
    engine_id: str | None = None
    bench_id: str | None = None
    started_at: datetime | None = None
    """Wall-clock start of the recording (timezone-aware), when the file says."""

    @property
    def stem(self) -> str:
        return recording_stem(self.source.name)


@dataclass(frozen=True)
class Recording:
    """A bench recording: the crank raster, the ctrl raster and the header.

    ``crank``: one row per 180° crank event — ``time_s`` (s since start, strictly increasing),
    ``crank_deg`` (cumulative crank angle, deg), ``engine_speed_rpm``, and ``ivo_deg``/``evo_deg``
    (measured cam timing, crank deg; null where a reading dropped out).

    ``ctrl``: one row per 10 ms controller tick — ``time_s``, ``ivo_ref_deg``/``evo_ref_deg``
    (deg), ``ivo_duty``/``evo_duty`` (fraction 0–1), ``map_kpa``, ``oil_temp_c``.

    Both frames carry a boolean ``bridged`` column: true on rows where a short dropout
    (< 100 ms) was bridged by the reader (values held from the last good row on the ctrl
    raster; readings left null on the crank raster so the estimator skips them).

    A Recording is what :func:`vctlog.read_recording`, :func:`vctlog.recording_from_frames`
    and :func:`vctlog.simulate` give, already validated; building one directly skips the
    validation. Read with a ``store``, its frames are :class:`~vctlog.recording.StoredFrame`
    (columns, a column, a slice of rows, read from disk).

    Parameters
    ----------
    crank : polars.DataFrame or StoredFrame
        The crank raster, columns as above.
    ctrl : polars.DataFrame or StoredFrame
        The ctrl raster, columns as above.
    meta : RecordingMeta
        The header: ``source`` file, ``sha256``, ``engine_id``, ``bench_id``, ``started_at``
        (timezone-aware, or None); ``meta.stem`` is the recording's name.
    notes : tuple of str, default ()
        Human-readable remarks from validation (bridged dropouts, converted units).

    Examples
    --------
    >>> from pathlib import Path
    >>> import polars as pl
    >>> from vctlog.recording import Recording, RecordingMeta
    >>> crank = pl.DataFrame({"time_s": [0.0, 0.02, 0.04], "crank_deg": [0.0, 180.0, 360.0],
    ...                       "engine_speed_rpm": [1500.0] * 3, "ivo_deg": [10.0, 10.5, 11.0]})
    >>> ctrl = pl.DataFrame({"time_s": [0.0, 0.01, 0.02, 0.03, 0.04], "ivo_ref_deg": [12.0] * 5,
    ...                      "ivo_duty": [0.55] * 5, "map_kpa": [60.0] * 5, "oil_temp_c": [90.0] * 5})
    >>> rec = Recording(crank, ctrl, RecordingMeta(source=Path("bench_01.mf4"), sha256=""))
    >>> rec.actuators, round(rec.duration_s, 4), rec.meta.stem
    (('inlet',), 0.04, 'bench_01')
    """

    crank: pl.DataFrame | StoredFrame
    ctrl: pl.DataFrame | StoredFrame
    meta: RecordingMeta
    notes: tuple[str, ...] = field(default=())
    """Human-readable remarks from validation (bridged dropouts, converted units)."""

    @property
    def actuators(self) -> tuple[str, ...]:
        """The actuators this recording holds, inlet first, then exhaust.

        Returns
        -------
        tuple of str
            ``"inlet"`` when the crank raster has ``ivo_deg``, ``"exhaust"`` when it has
            ``evo_deg``.
        """
        return tuple(
            a for a in ACTUATORS if all(c in self.crank.columns for c in actuator_columns(a)["crank"])
        )

    @property
    def duration_s(self) -> float:
        """Time from the first to the last ctrl tick.

        Returns
        -------
        float
            Duration in seconds.
        """
        # (the first and last rows only: a stored raster reads no more)
        first, last = self.ctrl.slice(0, 1)["time_s"], self.ctrl.slice(self.ctrl.height - 1, 1)["time_s"]
        return float(last[0] - first[0])
