"""The tables a recording's ``.rrd`` is made from, checked before anything is logged.

- channels: :class:`vctlog.channels.Channels`, as read back from ``channels.mcap``;
- fits: the fits table (docs/formats.md), one row per (actuator, window) of this recording;
- replay: the replay table (docs/formats.md), one row per (actuator, window, controller, plant, step);
- replay traces: the time series behind the replay table, one row per sample (below).

**Replay traces** (a polars frame; extra columns are ignored, other dtypes are cast):

============== ======= ==========================================================================
column         dtype   meaning
============== ======= ==========================================================================
actuator       Enum    ``inlet`` / ``exhaust``
t_start_s      Float64 the window's ``t_start_s``, exactly as in the fits table (s)
controller     Enum    ``pid``, ``nli_pid`` or ``bench_pi``
plant          Enum    ``model`` or ``physics``
step_deg       Float64 signed step (deg, +40 = 40° advance); null for ``bench_pi``
t_s            Float32 s since the step (controllers) or since the window start (``bench_pi``)
reference_deg  Float32 reference the loop follows (deg)
position_deg   Float32 replayed position (deg)
duty           Float32 replayed duty (fraction 0–1)
============== ======= ==========================================================================

The samples of one trace (one actuator, window, controller, plant, step) are consecutive rows,
in increasing ``t_s``. They are single precision because they are drawn, and Rerun's line
strips keep no more (the replay table's figures are worked out from the replays themselves);
with the keys as enums, that halves the file and the time to write and read it (an hour of
recording has 1.6 million samples). ``position_deg`` and ``duty`` are moreover rounded to
:data:`TRACE_BITS` significant bits (:func:`significant`): the noisy low bits of a float32 are
what zstd cannot compress, and without them the file is a third as large.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import polars as pl

from vctlog import ACTUATORS
from vctlog.model import PARAMETERS

REPLAY_TRACE_SCHEMA: dict[str, pl.DataType] = {
    "actuator": pl.Enum(list(ACTUATORS)),
    "t_start_s": pl.Float64(),
    "controller": pl.Enum(["pid", "nli_pid", "bench_pi"]),
    "plant": pl.Enum(["model", "physics"]),
    "step_deg": pl.Float64(),
    "t_s": pl.Float32(),
    "reference_deg": pl.Float32(),
    "position_deg": pl.Float32(),
    "duty": pl.Float32(),
}
TRACE_BITS = 12
"""Significant bits of the traces' ``position_deg`` and ``duty``: at most 2⁻¹² relative, 0.008°
at 64°, a twelfth of the position sensor's 0.1° noise and a fraction of a pixel in any plot."""

TRACE_KEYS = ("actuator", "t_start_s", "controller", "plant", "step_deg")
"""Columns that name one trace — and one row of the replay table."""

FITS_COLUMNS = ("actuator", "t_start_s", "t_end_s", "oil_temp_c", *PARAMETERS, "fit_train_pct",
                "fit_valid_pct", "status", "drift_alarm", "drift_params")
"""Fits-table columns the ``.rrd`` draws from (the ``<name>_std`` columns are used when present)."""


def significant(values: np.ndarray, bits: int) -> np.ndarray:
    """``values`` rounded to ``bits`` significant bits (ties to even; zero and non-finite
    values as they are), as float64: a relative error of at most 2⁻``bits``, and every bit of
    the mantissa below them zero."""
    mantissa, exponent = np.frexp(np.asarray(values, dtype=np.float64))
    scale = float(2**bits)
    return np.ldexp(np.round(mantissa * scale) / scale, exponent)


def checked_fits(fits: pl.DataFrame) -> pl.DataFrame:
    """``fits`` after checking it has the columns drawn and holds one recording."""
    _require(fits, FITS_COLUMNS, "fits table")
    _one_recording(fits, "fits table")
    return fits


def checked_replay(replay: pl.DataFrame) -> pl.DataFrame:
    """``replay`` after checking its key columns and that it holds one recording."""
    _require(replay, TRACE_KEYS, "replay table")
    _one_recording(replay, "replay table")
    return replay


def checked_traces(traces: pl.DataFrame | pl.LazyFrame) -> pl.DataFrame | pl.LazyFrame:
    """The replay traces with :data:`REPLAY_TRACE_SCHEMA`'s columns, cast to its dtypes: a
    frame at once, a lazy frame (e.g. ``pl.scan_parquet`` of ``replay_traces.parquet``) as it
    is read (:func:`trace_keys`, :func:`streamed_traces` raise ``ValueError`` then)."""
    _require(traces.collect_schema().names(), tuple(REPLAY_TRACE_SCHEMA), "replay traces")
    try:
        return traces.select(pl.col(name).cast(dtype) for name, dtype in REPLAY_TRACE_SCHEMA.items())
    except pl.exceptions.PolarsError as e:  # a key outside its enum, a column of another kind
        raise ValueError(f"replay traces: {e}") from None


def trace_keys(traces: pl.LazyFrame) -> list[tuple]:
    """The :data:`TRACE_KEYS` values of every trace of ``traces`` (checked, see
    :func:`checked_traces`), in the order they first appear; only those columns are read."""
    try:
        # (streaming: only the distinct keys are held, not the key columns of every sample)
        return traces.select(TRACE_KEYS).unique(maintain_order=True).collect(engine="streaming").rows()
    except pl.exceptions.PolarsError as e:
        raise ValueError(f"replay traces: {e}") from None


def _require(frame: pl.DataFrame | list[str], columns: tuple[str, ...], what: str) -> None:
    have = frame if isinstance(frame, list) else frame.columns
    missing = [c for c in columns if c not in have]
    if missing:
        raise ValueError(f"{what} lacks column(s) {', '.join(missing)}")


def _one_recording(frame: pl.DataFrame, what: str) -> None:
    if "recording" in frame.columns and frame["recording"].n_unique() > 1:
        raise ValueError(f"{what} holds several recordings; one .rrd shows one recording")


def traces_match(traces: pl.DataFrame | pl.LazyFrame, replay: pl.DataFrame) -> bool:
    """Whether ``traces`` are the time series behind ``replay``'s own rows (its cross replays,
    tuned on another window, have none): one trace per row, keyed alike (only the traces' key
    columns are read)."""
    own = replay.filter(pl.col("tuned_on_t_start_s").is_null()
                        | (pl.col("tuned_on_t_start_s") == pl.col("t_start_s")))
    keys = traces.lazy().select(TRACE_KEYS).unique().collect(engine="streaming")
    return set(keys.iter_rows()) == set(own.select(TRACE_KEYS).iter_rows())


def trace_blocks(traces: pl.DataFrame) -> Iterator[tuple[tuple, slice]]:
    """``(key, rows)`` of every trace in ``traces`` (checked, see :func:`checked_traces`): its
    :data:`TRACE_KEYS` values and its slice of rows. ``ValueError`` when the rows of a trace are
    not consecutive or its ``t_s`` does not increase."""
    if traces.is_empty():
        return
    starts = traces.select(pl.any_horizontal(pl.col(k).ne_missing(pl.col(k).shift(1)) for k in TRACE_KEYS))
    first = np.flatnonzero(starts.to_series().to_numpy())
    keys = traces[first].select(TRACE_KEYS)
    if keys.is_duplicated().any():
        raise ValueError("replay traces: the rows of each trace must be consecutive")
    t = traces["t_s"].to_numpy()
    step = np.diff(t)
    step[first[1:] - 1] = 1.0  # a new trace may start anywhere
    if not (step > 0.0).all():
        raise ValueError("replay traces: t_s must increase within each trace")
    bounds = np.append(first, traces.height)
    for key, lo, hi in zip(keys.iter_rows(), bounds[:-1], bounds[1:], strict=True):
        yield key, slice(int(lo), int(hi))


TRACE_BATCH_ROWS = 1 << 15
"""Rows of the replay traces read at a time by :func:`streamed_traces` (about a MB)."""


def streamed_traces(traces: pl.LazyFrame, batch_rows: int | None = None) -> Iterator[tuple[tuple, pl.DataFrame]]:
    """``(key, samples)`` of every trace of ``traces`` (checked, see :func:`checked_traces`),
    read ``batch_rows`` rows at a time (None: :data:`TRACE_BATCH_ROWS`): its :data:`TRACE_KEYS` values and its rows. Only the
    batch at hand and the trace that straddles its end are held. ``ValueError`` as
    :func:`trace_blocks` says, also for a trace whose rows are split by another's."""
    seen: set[tuple] = set()
    held: pl.DataFrame | None = None

    def checked(key: tuple) -> tuple:
        if key in seen:
            raise ValueError("replay traces: the rows of each trace must be consecutive")
        seen.add(key)
        return key

    try:
        for batch in traces.collect_batches(chunk_size=batch_rows or TRACE_BATCH_ROWS):
            frame = batch if held is None else pl.concat([held, batch])
            *done, (_, last) = trace_blocks(frame) if frame.height else [(None, slice(0, 0))]
            for key, rows in done:
                yield checked(key), frame[rows]
            held = frame[last]
    except pl.exceptions.PolarsError as e:
        raise ValueError(f"replay traces: {e}") from None
    if held is not None and held.height:
        [(key, rows)] = trace_blocks(held)
        yield checked(key), held[rows]
