"""Ingest: a bench recording → the 10 ms channels vctlog writes.

:func:`channel_frames` is the pure middle (recording in, the :class:`Channels` frames out: the Kalman
estimate of each actuator on the ctrl raster's ticks, the engine channels, the raw crank
events); :func:`ingest` puts the reader and the MCAP writer around it.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import polars as pl

from vctlog import ACTUATORS
from vctlog.channels import (
    Channels,
    recording_metadata,
    recording_start_ns,
    write_channels,
)
from vctlog.estimate import KalmanSettings, estimate_cam
from vctlog.outputs import CHANNELS
from vctlog.recording import ChannelMap, Recording, read_recording



RESOLUTION_DECIMALS = {"position_deg": 4, "velocity_deg_s": 3, "t_s": 9}
"""Decimals kept of the estimates and of the crank-event times: 1e-4 deg and 1e-3 deg/s are
far below the estimates' own standard deviations (~0.06 deg and ~0.8 deg/s at least behind a
0.2 deg sensor, measured), and 1 ns is the MCAP log time's resolution. The digits dropped
are noise that JSON would otherwise carry to 17 significant digits."""
SIGNIFICANT_DIGITS = {"position_std_deg": 3, "velocity_std_deg_s": 3}
"""A standard deviation is known to a few percent at best: three significant digits."""


def _at_resolution(frame: pl.DataFrame) -> pl.DataFrame:
    """``frame`` with its estimates rounded as the constants above say; the recorded channels
    (references, duties, engine channels, readings) stay exactly as recorded."""
    return frame.with_columns(
        *(pl.col(c).round(d) for c, d in RESOLUTION_DECIMALS.items() if c in frame.columns and c != "t_s"),
        *(pl.col(c).round_sig_figs(d) for c, d in SIGNIFICANT_DIGITS.items() if c in frame.columns),
    )


def _latest_at(tick_t: np.ndarray, event_t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The latest event value at or before each tick (NaN before the first event)."""
    i = np.searchsorted(event_t, tick_t, side="right") - 1
    out = np.where(i >= 0, values[np.maximum(i, 0)], np.nan)
    return out


def _filled(x: np.ndarray) -> np.ndarray:
    """Estimates outside the readings' span carry the nearest one (flagged invalid anyway),
    so that every tick has a number, as the schema wants."""
    ok = np.isfinite(x)
    if ok.all() or not ok.any():
        return x
    idx = np.where(ok, np.arange(len(x)), 0)
    np.maximum.accumulate(idx, out=idx)
    first = np.flatnonzero(ok)[0]
    idx[:first] = first
    return x[idx]


def channel_frames(rec: Recording, settings: KalmanSettings | None = None) -> Channels:
    """Estimate every actuator of ``rec`` on its 10 ms ticks and lay out the channels."""
    settings = KalmanSettings() if settings is None else settings
    ctrl, crank = rec.ctrl, rec.crank
    tick_t = ctrl["time_s"].to_numpy()
    event_t = crank["time_s"].to_numpy()
    bridged = ctrl["bridged"].to_numpy()
    actuators: dict[str, pl.DataFrame] = {}
    used: dict[str, dict] = {}
    for name in rec.actuators:
        p = ACTUATORS[name]
        reading = crank[f"{p}_deg"].to_numpy().astype(np.float64, copy=False)
        reading = np.where(np.isfinite(reading), reading, np.nan)
        est = estimate_cam(event_t, reading, tick_t, settings)
        used[name] = {**asdict(est.settings), "mean_nis": est.innovations.mean_nis}
        actuators[name] = pl.DataFrame(
            {
                "t_s": tick_t,
                "position_deg": _filled(est.position_deg),
                "velocity_deg_s": _filled(est.velocity_deg_s),
                "velocity_std_deg_s": _filled(est.velocity_std_deg_s),
                "position_std_deg": _filled(est.position_std_deg),
                "measured_deg": _latest_at(tick_t, event_t, reading),
                "reference_deg": ctrl[f"{p}_ref_deg"].to_numpy(),
                "duty": ctrl[f"{p}_duty"].to_numpy(),
                "valid": est.valid & ~bridged,
                "at_stop": est.at_stop,
            }
        ).with_columns(pl.col("measured_deg").fill_nan(None))
        actuators[name] = _at_resolution(actuators[name])
    engine = pl.DataFrame(
        {
            "t_s": tick_t,
            "engine_speed_rpm": _latest_at(tick_t, event_t, crank["engine_speed_rpm"].to_numpy()),
            "map_kpa": ctrl["map_kpa"].to_numpy(),
            "oil_temp_c": ctrl["oil_temp_c"].to_numpy(),
        }
    ).with_columns(pl.col("engine_speed_rpm").fill_nan(None))
    crank_out = crank.rename({"time_s": "t_s"}).drop("bridged")
    crank_out = crank_out.with_columns(pl.col("t_s").round(RESOLUTION_DECIMALS["t_s"]))
    return Channels(
        actuators=actuators,
        engine=engine,
        crank=crank_out,
        metadata=recording_metadata(rec.meta, used),
        start_ns=recording_start_ns(rec.meta),
    )


def ingest(source: str | Path, out_dir: str | Path, settings: KalmanSettings | None = None,
           progress=None, channel_map: ChannelMap | None = None) -> Path:
    """Read the recording ``source`` (its channels named as ``channel_map`` says, when given)
    and write ``out_dir/channels.mcap`` (atomically). ``progress``, when given, is called with
    the work done: 1 after reading, 2 after the estimates, 1 after writing (4 in all)."""
    tick = progress or (lambda n: None)
    rec = read_recording(source, channel_map=channel_map)
    tick(1)
    frames = channel_frames(rec, settings)
    tick(2)
    path = Path(out_dir) / CHANNELS
    write_channels(
        path,
        actuators=frames.actuators,
        engine=frames.engine,
        crank=frames.crank,
        metadata=frames.metadata,
        start_ns=frames.start_ns,
    )
    tick(1)
    return path
