"""Columns for ``send_columns``: the time indexes of a vctlog ``.rrd`` and the series on them.

Everything is sent as columns (one ``send_columns`` call per entity and piece of the
channels, or batch of windows): per-sample ``log`` calls are two orders of magnitude slower on
hour-long channels, and a call per window would make a chunk per window, each with a kB or
more of schema.

Rerun stores every scalar as a float64 and compresses each chunk with LZ4, which finds
nothing to remove in the noisy low bytes of a measured value. The hour-long series are
therefore sent rounded to :data:`CHANNEL_BITS` significant bits
(:func:`~vctlog.viz.inputs.significant`): the bytes below are zero, and LZ4 halves the
values' share of the file.

Every row also costs a time, a 16-byte row id and a list offset per component, which LZ4 does
not shrink much: an actuator's series, which share its ticks, are therefore one row per tick
(:func:`send_ticks`), not a row per series and tick.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pyarrow as pa
import rerun as rr

from vctlog.viz.inputs import significant
from vctlog.viz.paths import RECORDING_TIME, TICK_ARCHETYPE, TICK_FIELD, WALL_CLOCK, WINDOW

CHANNEL_BITS = 16
"""Significant bits the channels keep: a relative error of at most 2⁻¹⁶ (1.5·10⁻⁵), 0.0005° at 60°,
0.06 rpm at 6000 rpm — far below every sensor's resolution and noise (0.1° for positions)."""


def time_ns(t_s: np.ndarray) -> np.ndarray:
    """Seconds → whole nanoseconds, rounded (a plain float → int cast truncates 0.29 s to 289999999 ns)."""
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


@dataclass(frozen=True)
class Times:
    """Where rows go: ``recording_time`` at ``t_s`` (s); ``wall_clock`` at ``start_ns + t_s``
    when ``start_ns`` ≠ 0 (the channels' MCAP ``log_time``; 0: the start is unknown, or the
    rows are not wanted on that timeline); ``window`` at ``window`` (per-window rows, else None)."""

    t_s: np.ndarray
    start_ns: int
    window: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t_s)

    def indexes(self, keep: np.ndarray | None = None) -> list[rr.TimeColumn]:
        """The time columns of the rows ``keep`` (a boolean mask or indices; None: all)."""
        return self._all if keep is None else self._columns(keep)

    @cached_property
    def _all(self) -> list[rr.TimeColumn]:
        # the series of one actuator share their ticks: their index columns are built once
        return self._columns(None)

    def _columns(self, keep: np.ndarray | None) -> list[rr.TimeColumn]:
        ns = time_ns(self.t_s if keep is None else np.asarray(self.t_s)[keep])
        out = []
        if self.window is not None:
            w = np.asarray(self.window if keep is None else np.asarray(self.window)[keep], dtype=np.int64)
            out.append(rr.TimeColumn(WINDOW, sequence=w))
        out.append(rr.TimeColumn(RECORDING_TIME, duration=ns.view("timedelta64[ns]")))
        if self.start_ns:
            out.append(rr.TimeColumn(WALL_CLOCK, timestamp=(ns + self.start_ns).view("datetime64[ns]")))
        return out


BAND_BITS = 8
"""Significant bits the variances of the bands keep: the band's half-width √variance to 2⁻⁹
(0.2 %) of itself, 0.0008° of a ±0.4° band — a fraction of a pixel at any zoom, and a third of
the bytes the variances took at :data:`CHANNEL_BITS`."""


class Runs:
    """One series sent piece by piece, without the rows inside a run of equal rows (every value
    of the row, a band's variances among them, equal to those of the rows before and after it): the viewer draws a
    straight line between the run's first and last rows, which are sent, so each row left out is
    exactly what is drawn at its time. The reference's steps, an engine's speed, manifold
    pressure or oil temperature at a constant operating point, a saturated duty and a σ that has
    settled are such runs; with the values rounded (:data:`CHANNEL_BITS`), a change below that
    resolution is none.

    Whether a row is left out depends on its two neighbours only: the last row of a piece waits
    for the next piece (:meth:`end` sends it), so the rows sent are the same whatever the pieces.
    """

    def __init__(self) -> None:
        self._before: np.ndarray | None = None
        """The row before the held one (None: none yet)."""
        self._held: tuple[np.ndarray, np.ndarray] | None = None
        """The last row so far, ``(t_s, values)``, one row each: not decided yet."""

    def rows(self, t_s: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Of the held row and these (``values`` a row each: one value or several), those to send now."""
        if self._held is not None:
            t_s, values = np.concatenate((self._held[0], t_s)), np.concatenate((self._held[1], values))
        n = len(t_s)
        if n == 0:
            return t_s, values
        row = values.reshape(n, -1)
        same = np.all(row[1:] == row[:-1], axis=1)
        left = np.concatenate(([self._before is not None and np.array_equal(self._before, row[0])], same))
        keep = ~(left[:-1] & same)  # rows 0 … n − 2; the last one waits for its right neighbour
        if n > 1:
            self._before = row[-2]
        self._held = (t_s[-1:], values[-1:])
        return t_s[:-1][keep], values[:-1][keep]

    def end(self) -> tuple[np.ndarray, np.ndarray]:
        """The row held, if any: the series has ended."""
        held, self._held = self._held, None
        return held if held is not None else (np.empty(0), np.empty(0))


def send_scalars(stream: rr.RecordingStream, path: str, times: Times, values: np.ndarray,
                 bits: int | None = None, runs: Runs | None = None) -> None:
    """One scalar per row; rows with a non-finite value are left out (the line joins their
    neighbours: the viewer would draw a gap but also stretch its y axis to 0 for it).
    ``bits``: significant bits sent (:func:`significant`; None: as they are). ``runs``: the
    series is sent piece by piece, rows inside runs of equal values left out (:class:`Runs`;
    ``times`` on ``recording_time`` only)."""
    values = np.asarray(values, dtype=np.float64) if bits is None else significant(values, bits)
    keep = np.isfinite(values)
    t_s, values = np.asarray(times.t_s)[keep], values[keep]
    if runs is not None:
        t_s, values = runs.rows(t_s, values)
        times, keep = Times(t_s, times.start_ns), None
    _send_scalars(stream, path, times, keep, values)


def end_scalars(stream: rr.RecordingStream, path: str, runs: Runs) -> None:
    """The last row of a series that :func:`send_scalars` sent with ``runs``."""
    t_s, values = runs.end()
    _send_scalars(stream, path, Times(t_s, 0), None, values)


def _send_scalars(stream: rr.RecordingStream, path: str, times: Times, keep: np.ndarray | None,
                  values: np.ndarray) -> None:
    if values.size:
        stream.send_columns(path, indexes=times.indexes(None if keep is None or keep.all() else keep),
                            columns=rr.Scalars.columns(scalars=values))


def band_variances(sigma: np.ndarray, band_sigmas: float, bits: int | None = None) -> np.ndarray:
    """The variances that draw bands of ±``band_sigmas``·σ: Rerun draws ±√variance, so
    ``(band_sigmas·σ)²``; a non-finite σ gives 0 (no band there). ``bits``: as many significant
    bits, up to :data:`BAND_BITS` (None: as they are)."""
    half = band_sigmas * np.asarray(sigma, dtype=np.float64)
    variances = np.where(np.isfinite(half), half * half, 0.0)
    return variances if bits is None else significant(variances, min(bits, BAND_BITS))


def send_measurements(stream: rr.RecordingStream, path: str, times: Times, values: np.ndarray,
                      sigma: np.ndarray | None, band_sigmas: float) -> None:
    """Values with a band of ±``band_sigmas``·σ (:func:`band_variances`; ``sigma`` None: no
    variance at all), one a row; rows with a non-finite value are left out."""
    values = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(values)
    columns = {"values": values[keep]}
    if sigma is not None:
        columns["variances"] = band_variances(np.asarray(sigma)[keep], band_sigmas)
    if keep.any():
        stream.send_columns(path, indexes=times.indexes(None if keep.all() else keep),
                            columns=rr.Measurements.columns(**columns))


def send_ticks(stream: rr.RecordingStream, path: str, times: Times, fields: dict[str, np.ndarray],
               runs: Runs) -> None:
    """Several series on the same ticks as one entity's rows, sent piece by piece: a row per
    tick holding one struct (:data:`~vctlog.viz.paths.TICK`) of a float32 field per series
    (``fields``: field → values, already rounded to at most 24 significant bits, which float32
    holds exactly). A row, a time, a row id and a list offset per tick rather than per series
    and tick: those were most of the file. Rows with a non-finite value in any field are left
    out (the line joins their neighbours; a null field would be drawn at 0), and rows inside
    runs of equal rows (:class:`Runs`; ``times`` on ``recording_time`` only)."""
    values = np.column_stack([np.asarray(v, dtype=np.float64) for v in fields.values()])
    keep = np.isfinite(values).all(axis=1)
    t_s, values = runs.rows(np.asarray(times.t_s)[keep], values[keep])
    _send_ticks(stream, path, t_s, values, list(fields))


def end_ticks(stream: rr.RecordingStream, path: str, runs: Runs, names: list[str]) -> None:
    """The last row of the ticks that :func:`send_ticks` sent with ``runs`` (``names``: their fields)."""
    t_s, values = runs.end()
    _send_ticks(stream, path, t_s, values, names)


def _send_ticks(stream: rr.RecordingStream, path: str, t_s: np.ndarray, values: np.ndarray,
                names: list[str]) -> None:
    if not len(t_s):
        return
    values = values.reshape(len(t_s), len(names)).astype(np.float32)
    ticks = pa.StructArray.from_arrays([pa.array(values[:, k]) for k in range(len(names))], names=names)
    stream.send_columns(path, indexes=Times(t_s, 0).indexes(),
                        columns=rr.DynamicArchetype.columns(archetype=TICK_ARCHETYPE, components={TICK_FIELD: ticks}))


@dataclass(frozen=True)
class _Arrow:
    """An Arrow array where the SDK takes a component batch."""

    array: pa.Array

    def as_arrow_array(self) -> pa.Array:
        return self.array


def archetype_rows(per_row: list[list[rr.AsComponents]]) -> list[rr.ComponentColumn]:
    """The columns whose row i holds the archetypes ``per_row[i]`` (of the same kinds in every row)."""
    arrays: dict[rr.ComponentDescriptor, list[pa.Array]] = {}
    for archetypes in per_row:
        for batch in (b for a in archetypes for b in a.as_component_batches()):
            arrays.setdefault(batch.component_descriptor(), []).append(batch.as_arrow_array())
    return [rr.ComponentColumn(d, _Arrow(pa.concat_arrays(a)), lengths=[len(x) for x in a]) for d, a in arrays.items()]


@dataclass(frozen=True)
class WindowRows:
    """Per-window rows waiting to be sent: one ``send_columns`` per entity and batch of windows
    (:meth:`send`) rather than one per window, each of which would be a chunk of its own with a
    kB or more of schema in the file. ``strips`` rows are line strips (:func:`line_strips`),
    ``archetypes`` rows anything else (:func:`archetype_rows`)."""

    stream: rr.RecordingStream
    pending: dict[str, tuple[Times, list[int], list, bool]] = field(default_factory=dict)

    def strips(self, path: str, rows: Times, i: int, strips: list[tuple[np.ndarray, np.ndarray]]) -> None:
        self._add(path, rows, i, strips, True)

    def archetypes(self, path: str, rows: Times, i: int, archetypes: list[rr.AsComponents]) -> None:
        self._add(path, rows, i, archetypes, False)

    def _add(self, path: str, rows: Times, i: int, row: list, strips: bool) -> None:
        _, at, values, _ = self.pending.setdefault(path, (rows, [], [], strips))
        at.append(i)
        values.append(row)

    def send(self) -> None:
        """Send every row waiting."""
        for path, (rows, at, values, strips) in self.pending.items():
            columns = [line_strips(values)] if strips else archetype_rows(values)
            self.stream.send_columns(path, indexes=rows.indexes(np.array(at)), columns=columns)
        self.pending.clear()


_STRIPS_TYPE = rr.components.LineStrip2DBatch([[(0.0, 0.0)]]).as_arrow_array().type


def line_strips(per_row: list[list[tuple[np.ndarray, np.ndarray]]]) -> rr.ComponentColumn:
    """The ``LineStrips2D`` strips column whose row i holds the strips ``per_row[i]``, each an
    ``(x, y)`` pair of equal-length arrays (a row without strips clears the entity there).

    Built as one Arrow array of float32 points: the SDK's own conversion goes strip by strip.
    """
    strips = [s for row in per_row for s in row]
    points = np.empty((sum(len(x) for x, _ in strips), 2), dtype=np.float32)
    if strips:
        points[:, 0] = np.concatenate([x for x, _ in strips])
        points[:, 1] = np.concatenate([y for _, y in strips])
    offsets = np.concatenate(([0], np.cumsum([len(x) for x, _ in strips], dtype=np.int64))).astype(np.int32)
    array = pa.ListArray.from_arrays(pa.array(offsets), pa.FixedSizeListArray.from_arrays(pa.array(points.ravel()), 2))
    return rr.ComponentColumn(rr.LineStrips2D.descriptor_strips(),
                              rr.components.LineStrip2DBatch(array.cast(_STRIPS_TYPE)),
                              lengths=[len(row) for row in per_row])
