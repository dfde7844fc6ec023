"""Ingest: a bench recording → the 10 ms channels vctlog writes.

:func:`channel_frames` is the pure middle (recording in, the :class:`Channels` frames out: the Kalman
estimate of each actuator on the ctrl raster's ticks, the engine channels, the raw crank
events); :func:`estimated_channels` gives the same a piece at a time, which
:func:`ingest_recording` writes as it goes, and :func:`ingest` puts the reader around that.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from vctlog import ACTUATORS
from vctlog.channels import (
    PIECE_S,
    Channels,
    SpilledChannels,
    piece_bounds,
    reading_column,
    recording_metadata,
    recording_start_ns,
    write_channel_pieces,
)
from vctlog.errors import nearest_folder
from vctlog.estimate import KalmanSettings
from vctlog.estimate.cam import CamTrack, track_cam
from vctlog.outputs import CHANNELS
from vctlog.recording import ChannelMap, Recording, read_recording
from vctlog.recording.stored import StoredColumn, StoredFrame, column_array, time_column



RESOLUTION_DECIMALS = {"position_deg": 4, "velocity_deg_s": 3, "t_s": 9}
"""Decimals kept of the estimates and of the crank-event times: 1e-4 deg and 1e-3 deg/s are
far below the estimates' own standard deviations (~0.06 deg and ~0.8 deg/s at least behind a
0.2 deg sensor, measured), and 1 ns is the MCAP log time's resolution. The digits dropped
are noise that JSON would otherwise carry to 17 significant digits."""
SIGNIFICANT_DIGITS = {"position_std_deg": 3, "velocity_std_deg_s": 3}
"""A standard deviation is known to a few percent at best: three significant digits."""
AS_FLOAT32 = ("reference_deg", "duty", "map_kpa", "oil_temp_c")
"""The ctrl raster's recorded channels, written as float32 holds them (within a relative 1.2e-7:
a 16-bit PWM resolves 1.5e-5 of its range, a 12-bit pressure sensor 2.4e-4): a bench logs them
as float64, and the digits past float32's took an eighth of a channels file (an hour's 39.7 MB
became 35.1). A value beyond float32's range (3.4e38) becomes infinite and is refused, as
infinite values are. The crank events, and the readings and speeds taken from them, stay
exactly as recorded, as the contract says of the crank events."""


def _at_resolution(frame: pl.DataFrame) -> pl.DataFrame:
    """``frame`` with its estimates rounded and its recorded ctrl channels as float32, as the
    constants above say."""
    return frame.with_columns(
        *(pl.col(c).round(d) for c, d in RESOLUTION_DECIMALS.items() if c in frame.columns and c != "t_s"),
        *(pl.col(c).round_sig_figs(d) for c, d in SIGNIFICANT_DIGITS.items() if c in frame.columns),
        # float32's shortest decimal, held as the float64 a reader parses from it: JSON then
        # writes those digits and no more
        *(pl.col(c).cast(pl.Float32).cast(pl.String).cast(pl.Float64) for c in AS_FLOAT32 if c in frame.columns),
    )


def _latest_at(tick_t: np.ndarray, event_t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The latest event value at or before each tick (NaN before the first event)."""
    if event_t.size == 0:
        return np.full(tick_t.size, np.nan)
    i = np.searchsorted(event_t, tick_t, side="right") - 1
    out = np.where(i >= 0, values[np.maximum(i, 0)], np.nan)
    return out


_ESTIMATES = ("position_deg", "velocity_deg_s", "velocity_std_deg_s", "position_std_deg")
"""The estimates an actuator's frame holds, in its column order (which is the messages' field
order, so the file's bytes)."""


@dataclass(frozen=True)
class EstimatedChannels:
    """A recording's channels as ingest makes them, a stretch at a time: the Kalman estimates
    wait in temporary files (:func:`vctlog.estimate.cam.track_cam`) and each piece's frames are
    laid out when it is asked for, so that memory holds the recording (of a stored one,
    nothing: its times too are read from their files) and one piece.

    ``actuators``, ``metadata`` and ``start_ns`` as in :class:`Channels`;
    :meth:`pieces` cuts as :meth:`Channels.pieces` does; :meth:`whole` lays out everything.
    What :func:`estimated_channels` opens.
    """

    actuators: tuple[str, ...]
    metadata: dict[str, str]
    start_ns: int
    _rec: Recording = field(repr=False)
    _tracks: dict[str, CamTrack] = field(repr=False)
    _tick_t: np.ndarray | StoredColumn = field(repr=False)
    _event_t: np.ndarray | StoredColumn = field(repr=False)

    def pieces(self, piece_s: float = PIECE_S) -> Iterator[Channels]:
        """The channels in consecutive stretches of ``piece_s`` (s), as :meth:`Channels.pieces`
        cuts :meth:`whole`'s."""
        # the events' times as their frame holds them: a piece ends where the file's reader and
        # Channels.pieces end it
        decimals = RESOLUTION_DECIMALS["t_s"]
        event_t = (self._event_t.rounded(decimals) if isinstance(self._event_t, StoredColumn)
                   else pl.Series(self._event_t).round(decimals).to_numpy())
        for bounds in piece_bounds([self._tick_t, event_t], piece_s):
            yield self._channels(*bounds)

    def whole(self) -> Channels:
        """All the channels in memory: what :func:`channel_frames` returns."""
        return self._channels((0, self._rec.ctrl.height), (0, self._rec.crank.height))

    def _channels(self, ticks: tuple[int, int], events: tuple[int, int]) -> Channels:
        (i, j), (a, b) = ticks, events
        rec = self._rec
        ctrl = rec.ctrl.slice(i, j - i)
        tick_t = self._tick_t[i:j]
        # the crank events from the last one at or before the first tick: the latest readings
        lo, hi = self._event_t.searchsorted(tick_t[[0, -1]], side="right") if tick_t.size else (0, 0)
        latest = rec.crank.slice(max(int(lo) - 1, 0), int(hi) - max(int(lo) - 1, 0))
        event_t = latest["time_s"].to_numpy()
        bridged = ctrl["bridged"].to_numpy()
        actuators: dict[str, pl.DataFrame] = {}
        for name, track in self._tracks.items():
            p = ACTUATORS[name]
            est = track.estimate(i, j)
            frame = pl.DataFrame(
                {
                    "t_s": tick_t,
                    **_filled(track, est, i),
                    "measured_deg": _latest_at(tick_t, event_t, _reading(latest, name)),
                    "reference_deg": ctrl[f"{p}_ref_deg"].to_numpy(),
                    "duty": ctrl[f"{p}_duty"].to_numpy(),
                    "valid": est.valid & ~bridged,
                    "at_stop": est.at_stop,
                }
            ).with_columns(pl.col("measured_deg").fill_nan(None))
            actuators[name] = _at_resolution(frame)
        engine = _at_resolution(pl.DataFrame(
            {
                "t_s": tick_t,
                "engine_speed_rpm": _latest_at(tick_t, event_t, latest["engine_speed_rpm"].to_numpy()),
                "map_kpa": ctrl["map_kpa"].to_numpy(),
                "oil_temp_c": ctrl["oil_temp_c"].to_numpy(),
            }
        ).with_columns(pl.col("engine_speed_rpm").fill_nan(None)))
        crank = rec.crank.slice(a, b - a).rename({"time_s": "t_s"}).drop("bridged")
        crank = crank.with_columns(pl.col("t_s").round(RESOLUTION_DECIMALS["t_s"]))
        return Channels(actuators=actuators, engine=engine, crank=crank, metadata=self.metadata,
                        start_ns=self.start_ns)


def _reading(crank: pl.DataFrame | StoredFrame, actuator: str) -> np.ndarray:
    """An actuator's readings at the crank events of ``crank`` (deg), NaN where one dropped out."""
    # (a copy only where the column is not already float64 and ours: a day's readings are tens of MB)
    reading = column_array(crank, reading_column(actuator)).astype(np.float64, copy=False)
    if not reading.flags.writeable:
        reading = reading.copy()
    reading[~np.isfinite(reading)] = np.nan
    return reading


def _filled(track: CamTrack, est, start: int) -> dict[str, np.ndarray]:
    """The estimates of ticks ``start``… (``est``) with the ticks outside the readings' span
    carrying the nearest estimate (flagged invalid anyway), so that every tick has a number, as
    the schema wants."""
    i0, i1 = track.inside
    n = est.t_s.size
    out = {c: getattr(est, c) for c in _ESTIMATES}
    if i1 <= i0 or (start >= i0 and start + n <= i1):
        return out
    first, last = track.estimate(i0, i0 + 1), track.estimate(i1 - 1, i1)
    for c in _ESTIMATES:
        x = out[c]
        x[: max(min(i0 - start, n), 0)] = getattr(first, c)[0]
        x[max(i1 - start, 0) :] = getattr(last, c)[0]
    return out


@contextmanager
def estimated_channels(rec: Recording, settings: KalmanSettings | None = None,
                       spill_dir: str | Path | None = None) -> Iterator[EstimatedChannels]:
    """The Kalman estimate of every actuator of ``rec`` on its 10 ms ticks, held in temporary
    files in ``spill_dir`` (None: the system's temporary folder; deleted when the block ends),
    and the channels laid out from it piece by piece. ``rec`` may be in memory or on disk (read
    with a ``store``): a stored one's rasters, times included, stay in their files, read a
    stretch at a time; each track reads the events' times whole for its noise estimate, and
    lets them go when it is done."""
    tick_t, event_t = time_column(rec.ctrl, "time_s"), time_column(rec.crank, "time_s")
    with ExitStack() as stack:
        tracks = {name: stack.enter_context(
            track_cam(column_array(rec.crank, "time_s"), _reading(rec.crank, name), tick_t, settings,
                      spill_dir=spill_dir))
                  for name in rec.actuators}
        used = {name: {**asdict(t.settings), "mean_nis": t.innovations.mean_nis} for name, t in tracks.items()}
        yield EstimatedChannels(
            actuators=tuple(tracks),
            metadata=recording_metadata(rec.meta, used),
            start_ns=recording_start_ns(rec.meta),
            _rec=rec,
            _tracks=tracks,
            _tick_t=tick_t,
            _event_t=event_t,
        )


def channel_frames(rec: Recording, settings: KalmanSettings | None = None) -> Channels:
    """Estimate every actuator of ``rec`` on its 10 ms ticks and lay out the channels."""
    with estimated_channels(rec, settings) as channels:
        return channels.whole()


def ingest_recording(rec: Recording, path: str | Path, settings: KalmanSettings | None = None,
                     keep: bool = False, spill: str | Path | None = None) -> Channels | SpilledChannels | None:
    """Estimate the channels of ``rec`` and write them to the channels file ``path``
    (atomically) piece by piece; with ``keep``, return them as written (:func:`write_channels`);
    with ``spill`` (a folder), spill them there too, for later stages to go through without
    parsing the file (:class:`~vctlog.channels.SpilledChannels`); else None. The estimates wait
    beside ``path``, so that a full disk is the output's."""
    if keep and spill is not None:
        raise ValueError("keep the channels or spill them, not both")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with estimated_channels(rec, settings, spill_dir=path.parent) as channels:
        return write_channel_pieces(path, channels.pieces(), actuators=channels.actuators,
                                    metadata=channels.metadata, start_ns=channels.start_ns, keep=keep,
                                    spill=None if spill is None else Path(spill))


def recording_store(out_dir: Path) -> tempfile.TemporaryDirectory:
    """A temporary folder for a recording's rasters (:func:`vctlog.read_recording`'s ``store``)
    in the output folder ``out_dir`` (while it does not exist, in its nearest ancestor that
    does, so that a refused recording leaves no empty output folder): a full disk is then the
    output's, and the rasters are not in a system temporary folder that may be memory.
    Removed when its block ends; an OSError names ``out_dir``, the folder the user chose."""
    try:
        return tempfile.TemporaryDirectory(dir=nearest_folder(out_dir.absolute()), prefix=".vctlog-recording-")
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(out_dir)) from None


def ingest(source: str | Path, out_dir: str | Path, settings: KalmanSettings | None = None,
           progress=None, channel_map: ChannelMap | None = None) -> Path:
    """Read the recording ``source`` (its channels named as ``channel_map`` says, when given)
    and write ``out_dir/channels.mcap`` (atomically), the recording's rasters kept on disk
    beside it meanwhile (:func:`vctlog.read_recording`'s ``store``). ``progress``, when given,
    is called with the work done: 1 after reading, 3 after estimating and writing (4 in all)."""
    tick = progress or (lambda n: None)
    path = Path(out_dir) / CHANNELS
    with recording_store(path.parent) as store:
        rec = read_recording(source, channel_map=channel_map, store=store)
        tick(1)
        ingest_recording(rec, path, settings)
        tick(3)
    return path
