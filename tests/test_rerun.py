"""The Rerun output (vctlog.viz): what an .rrd holds, read back with rerun.chunk.RrdReader.

A synthetic 240 s recording of two actuators goes through log_recording with its fits (100 s
windows every 20 s, one unidentifiable, drift from the sixth on), replay table and replay
traces; the file is read back and every entity is compared with the numbers it came from.
"""

from __future__ import annotations

import io
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
import uuid
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

import vctlog.viz.rerun_log

from vctlog.api import log_rerun
from vctlog.channels import PIECE_S, Channels, open_channels, write_channels
from vctlog.errors import UsageError
from vctlog.model import ActuatorModel, StaticMap
from vctlog.viz import (
    LiveViewer,
    LogSettings,
    RrdFile,
    find_rrd,
    log_recording,
    serve_web,
    view,
)
from vctlog.viz import inputs as inputs_module
from vctlog.viz import paths as P
from vctlog.viz import viewer as view_module
from vctlog.viz.canvas import HEIGHT, WIDTH, Canvas, nice_ticks, padded_range, thinned
from vctlog.viz.columns import BAND_BITS, CHANNEL_BITS, Runs
from vctlog.viz.inputs import significant
from vctlog.viz.rerun_log import CHANNELS_FILE_PROPERTY, PROPERTY, left_channels, log_channels
from vctlog.viz.viewer import rerun_executable, web_command
from vctlog.viz.windows import temperature_colors

TICK = 0.01
DURATION = 240.0
WINDOW, HOP = 100.0, 20.0
START_NS = 1_767_225_600_123_000_000
TRUE = {"u0": 0.5, "a1": 900.0, "a2": -400.0, "b1": 800.0, "b2": 300.0, "u_lo": 0.2, "u_hi": 0.8,
        "M": 0.05, "td_s": 0.03}
MAP = ("u0", "a1", "a2", "b1", "b2", "u_lo", "u_hi")
BAD_WINDOW = 2


# -- the synthetic recording ----------------------------------------------------------------

def plant(u0: float = TRUE["u0"]) -> ActuatorModel:
    return ActuatorModel(StaticMap(u0, *(TRUE[k] for k in MAP[1:])), TRUE["M"], round(TRUE["td_s"] / TICK))


def actuator_frame(t: np.ndarray, rng: np.random.Generator, offset: float) -> pl.DataFrame:
    duty = TRUE["u0"] + 0.03 * np.sign(np.sin(2 * np.pi * t / 8.0 + offset)) + rng.normal(0, 0.002, t.size)
    return pl.DataFrame({
        "t_s": t,
        "position_deg": plant().simulate_position(duty) + offset + rng.normal(0, 0.05, t.size),
        "position_std_deg": 0.1 + 0.05 * rng.random(t.size),
        "velocity_deg_s": plant().simulate_velocity(duty) + rng.normal(0, 2.0, t.size),
        "velocity_std_deg_s": 2.0 + rng.random(t.size),
        "measured_deg": np.full(t.size, np.nan),
        "reference_deg": np.round(offset + 10 * np.sign(np.sin(2 * np.pi * t / 8.0)), 1),
        "duty": duty,
        "valid": np.ones(t.size, dtype=bool),
    }).with_columns(pl.col("measured_deg").fill_nan(None))


def make_channels(actuators=("inlet", "exhaust"), start_ns: int = START_NS, seed: int = 0) -> Channels:
    rng = np.random.default_rng(seed)
    t = np.arange(round(DURATION / TICK)) * TICK
    frames = {a: actuator_frame(t, rng, 20.0 if a == "inlet" else -20.0) for a in actuators}
    tc = np.arange(round(DURATION / 0.02)) * 0.02 + 0.003
    readings = {a: np.interp(tc, t, f["position_deg"].to_numpy()) for a, f in frames.items()}
    ivo = readings.get("inlet", np.full(tc.size, np.nan))
    ivo[::37] = np.nan  # dropped crank events
    crank = pl.DataFrame({"t_s": tc, "crank_deg": np.arange(tc.size) * 180.0,
                          "engine_speed_rpm": np.full(tc.size, 1500.0), "ivo_deg": ivo,
                          "evo_deg": readings.get("exhaust", np.full(tc.size, np.nan))}).fill_nan(None)
    engine = pl.DataFrame({"t_s": t, "engine_speed_rpm": 1500.0 + 100.0 * np.sin(t / 30.0),
                           "map_kpa": 60.0 + rng.normal(0, 0.5, t.size), "oil_temp_c": np.linspace(30.0, 90.0, t.size)})
    metadata = {"source": "steps_007.mf4", "sha256": "ab" * 32, "engine_id": "E7", "bench_id": "B2",
                "started_at": "2026-01-01T00:00:00.123+00:00", "estimator_settings": "{}",
                "vctlog_version": "0.1.0", "start_ns": str(start_ns)}
    return Channels(frames, engine, crank, metadata, start_ns)


def make_fits(channels: Channels) -> pl.DataFrame:
    starts = np.arange(0.0, DURATION - WINDOW + 1e-9, HOP)
    rows = []
    for a in channels.actuators:
        for i, s in enumerate(starts):
            ok = i != BAD_WINDOW
            p = {k: (v + (0.001 * i if k == "u0" else 0.0) if ok else None) for k, v in TRUE.items()}
            std = {f"{k}_std": (0.01 * abs(v) * (1 + i) if ok else None) for k, v in TRUE.items()}
            rows.append({"recording": "steps_007", "engine_id": "E7", "actuator": a, "t_start_s": float(s),
                         "t_end_s": float(s + WINDOW), "oil_temp_c": 30.0 + 10.0 * i, **p, "b": 1.0, **std,
                         "fit_train_pct": 90.0 + i if ok else None, "fit_valid_pct": 80.0 + i if ok else None,
                         "status": "ok" if ok else "unidentifiable", "method": "direct",
                         "drift_alarm": ok and i >= 5, "drift_params": "u0,M" if ok and i >= 5 else ""})
    # rows out of window order: the writer orders them by t_start_s
    return pl.DataFrame(rows).sample(fraction=1.0, shuffle=True, seed=3)


STEPS = (20.0, -20.0)
CONTROLLERS = ("pid", "nli_pid")


def make_replays(channels: Channels, fits: pl.DataFrame) -> tuple[pl.DataFrame, pl.DataFrame]:
    traces, metrics = [], []
    ts = np.arange(120) * TICK
    for row in fits.sort("actuator", "t_start_s").iter_rows(named=True):
        if row["status"] != "ok":
            continue
        a, s = row["actuator"], row["t_start_s"]
        for ci, c in enumerate(CONTROLLERS):
            for step in STEPS:
                y = step * (1 - np.exp(-ts / (0.1 + 0.05 * ci))) + 0.001 * s
                traces.append(pl.DataFrame({"actuator": a, "t_start_s": s, "controller": c, "plant": "model",
                                            "step_deg": step, "t_s": ts, "reference_deg": np.full(ts.size, step),
                                            "position_deg": y, "duty": 0.5 + 0.01 * np.sign(step) * np.exp(-ts)}))
                metrics.append({"recording": "steps_007", "actuator": a, "t_start_s": s, "controller": c,
                                "plant": "model", "step_deg": step, "overshoot_pct": 1.0 + ci + s / 1000,
                                "settling_s": 0.4 + s / 1000, "settling_1deg_s": 0.3, "rise_s": 0.2,
                                "gm_db": 9.0 + ci, "pm_deg": 55.0 + ci, "fit_closed_loop_pct": None})
        w = channels.actuators[a].filter((pl.col("t_s") >= s) & (pl.col("t_s") < row["t_end_s"]))
        traces.append(w.select(pl.lit(a).alias("actuator"), pl.lit(s).alias("t_start_s"),
                               pl.lit("bench_pi").alias("controller"), pl.lit("model").alias("plant"),
                               pl.lit(None, pl.Float64).alias("step_deg"), (pl.col("t_s") - s).alias("t_s"),
                               "reference_deg", (pl.col("position_deg") + 0.5).alias("position_deg"), "duty"))
        metrics.append({"recording": "steps_007", "actuator": a, "t_start_s": s, "controller": "bench_pi",
                        "plant": "model", "step_deg": None, "overshoot_pct": None, "settling_s": None,
                        "settling_1deg_s": None, "rise_s": None, "gm_db": None, "pm_deg": None,
                        "fit_closed_loop_pct": 95.0 - s / 100})
    return pl.DataFrame(metrics), pl.concat(traces, how="vertical_relaxed")


# -- reading an .rrd back ---------------------------------------------------------------------

class Rrd:
    """One .rrd read back: per entity, its static components and its temporal rows."""

    def __init__(self, path: Path):
        reader = RrdReader(path)
        self.recordings = reader.recordings()
        self.blueprints = reader.blueprints()
        self.static: dict[str, dict[str, list]] = {}
        temporal: dict[str, list[pa.RecordBatch]] = {}
        for chunk in reader.stream():
            batch = chunk.to_record_batch()
            if chunk.is_static:
                data = [f.name for f in batch.schema if (f.metadata or {}).get(b"rerun:kind") == b"data"]
                self.static.setdefault(chunk.entity_path, {}).update(
                    {n: batch.column(n).to_pylist()[-1] for n in data})
            else:
                temporal.setdefault(chunk.entity_path, []).append(batch)
        self.rows = {}
        for path_, batches in temporal.items():
            table = pa.Table.from_batches(batches) if len(batches) == 1 else pa.concat_tables(
                [pa.Table.from_batches([b]) for b in batches], promote_options="permissive")
            order = "window" if "window" in table.column_names else P.RECORDING_TIME
            self.rows[path_] = table.sort_by(order)
        self.blueprint_batches = [c.to_record_batch() for b in self.blueprints for c in reader.stream(store=b)]

    def entities(self) -> set[str]:
        return set(self.rows) | set(self.static)

    def at(self, entity: str, window: int | None = None) -> dict[str, list]:
        """The components of ``entity``: its static ones and those of its row of ``window`` (the
        window plots have a range per window, their canvases a row per window)."""
        out = dict(self.static.get(entity, {}))
        if window is not None and entity in self.rows:
            table = self.rows[entity]
            [r] = np.flatnonzero(table.column("window").to_numpy() == window)
            out.update({n: table.column(n)[int(r)].as_py() for n in table.column_names if ":" in n})
        return out

    def windows_drawn(self, canvas: str) -> list[int | None]:
        """The windows a canvas has a row of; [None] for a canvas drawn once (static)."""
        return [None] if canvas in self.static else self.windows(canvas).tolist()

    def times_ns(self, entity: str, timeline: str = P.RECORDING_TIME) -> np.ndarray:
        return self.rows[entity].column(timeline).cast(pa.int64()).to_numpy()

    def windows(self, entity: str) -> np.ndarray:
        return self.rows[entity].column("window").to_numpy()

    def scalars(self, entity: str, component: str = "Scalars:scalars", series: int = 1) -> np.ndarray:
        """``series`` values per row (every row of these entities holds exactly as many): one
        array, or a column per series."""
        col = self.rows[entity].column(component).combine_chunks()
        assert np.all(np.diff(col.offsets.to_numpy()) == series), f"{entity}: a row without {series} value(s)"
        values = col.flatten().to_numpy()
        return values if series == 1 else values.reshape(-1, series)

    def ticks(self, entity: str) -> dict[str, np.ndarray]:
        """The fields of an entity's tick structs (one a row), each as float64."""
        col = self.rows[entity].column(P.TICK).combine_chunks()
        assert np.all(np.diff(col.offsets.to_numpy()) == 1), f"{entity}: a row without one tick"
        ticks = col.flatten()
        # the viewer draws a null field at 0: there must be none
        assert ticks.null_count == 0 and all(ticks.field(f.name).null_count == 0 for f in ticks.type), entity
        return {f.name: ticks.field(f.name).to_numpy().astype(np.float64) for f in ticks.type}

    def strips(self, entity: str) -> list[list[np.ndarray]]:
        """Per row, its line strips as (n, 2) arrays."""
        col = self.rows[entity].column("LineStrips2D:strips").combine_chunks()
        out = []
        for r in range(len(col)):
            row = col[r].values
            out.append([np.asarray(row[k].values.flatten()).reshape(-1, 2) for k in range(len(row))])
        return out


@pytest.fixture(scope="module")
def data():
    channels = make_channels()
    fits = make_fits(channels)
    replay, traces = make_replays(channels, fits)
    return channels, fits, replay, traces


@pytest.fixture(scope="module")
def full(data, tmp_path_factory) -> tuple[Path, Rrd]:
    """Written with every tick in the window plots."""
    path = tmp_path_factory.mktemp("rrd") / "full" / "steps_007.rrd"
    log_recording(RrdFile(path), *data, settings=LogSettings(window_plot_points=None))
    return path, Rrd(path)


@pytest.fixture(scope="module")
def thin(data, tmp_path_factory) -> tuple[Path, Rrd]:
    """Written with the default settings (window plots thinned)."""
    path = tmp_path_factory.mktemp("rrd") / "steps_007.rrd"
    log_recording(RrdFile(path), *data)
    return path, Rrd(path)


def ns(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def ordered_windows(fits: pl.DataFrame, a: str) -> pl.DataFrame:
    return fits.filter(pl.col("actuator") == a).sort("t_start_s")


# -- the file -------------------------------------------------------------------------------

def test_rerun_rrd_verify_accepts_the_file(thin):
    path, _ = thin
    exe = rerun_executable()
    result = subprocess.run([str(exe), "rrd", "verify", str(path)], check=False, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert not list(path.parent.glob(".*.tmp")), "a temporary file was left behind"


def test_one_recording_with_its_blueprint_and_properties(thin, data):
    _, rrd = thin
    channels = data[0]
    assert len(rrd.recordings) == 1 and rrd.recordings[0].application_id == "vctlog"
    assert len(rrd.blueprints) == 1 and rrd.blueprints[0].application_id == "vctlog"
    props = rrd.static["/__properties/vctlog"]
    assert props["engine_id"] == ["E7"] and props["sha256"] == [channels.metadata["sha256"]]
    assert rrd.static["/__properties"]["RecordingInfo:start_time"] == [START_NS]
    assert rrd.static["/__properties"]["RecordingInfo:name"] == ["steps_007"]


# -- channels -------------------------------------------------------------------------------

def to_channel_bits(values: np.ndarray) -> np.ndarray:
    """``values`` as the channels are sent: :data:`CHANNEL_BITS` significant bits, checked to be
    within the stated relative error of the frame's values."""
    rounded = significant(values, CHANNEL_BITS)
    assert np.allclose(rounded, values, rtol=2.0 ** -CHANNEL_BITS, atol=0)
    return rounded


def to_band_bits(variances: np.ndarray) -> np.ndarray:
    """``variances`` as the bands are sent: the band's half-width within 2⁻⁹ of itself."""
    rounded = significant(variances, BAND_BITS)
    assert np.allclose(np.sqrt(rounded), np.sqrt(variances), rtol=2.0 ** -(BAND_BITS + 1), atol=0)
    return rounded


def test_significant_zeroes_the_low_mantissa_bits():
    x = np.array([0.0, -0.1, 1.0 / 3.0, 59.99, 6000.123, np.nan, np.inf])
    r = significant(x, 16)
    assert r[0] == 0.0 and np.array_equal(np.sign(r[:5]), np.sign(x[:5])) and np.isnan(r[5]) and r[6] == np.inf
    assert np.all(np.abs(r[:5] - x[:5]) <= np.abs(x[:5]) * 2.0 ** -16)
    assert not np.any(r[:5].view(np.uint64) & np.uint64(2**36 - 1))  # 52 − 16 low bits are zero
    assert np.array_equal(significant(r, 16), r, equal_nan=True)


@pytest.mark.parametrize("a", ["inlet", "exhaust"])
def test_channels_equal_the_frames_on_recording_time(thin, data, a):
    _, rrd = thin
    frame = data[0].actuators[a]
    entity = P.channels(a)
    assert np.array_equal(rrd.times_ns(entity), ns(frame["t_s"].to_numpy()))
    # the start is known, but wall_clock is on the per-window rows only
    assert P.WALL_CLOCK not in rrd.rows[entity].column_names
    # every series of a tick in one row, a field each, and nothing else on the entity
    assert [c for c in rrd.rows[entity].column_names if ":" in c] == [P.TICK]
    ticks = rrd.ticks(entity)
    assert list(ticks) == ["position_deg", "position_band_var", "reference_deg", "velocity_deg_s",
                           "velocity_band_var", "duty"]
    for column in ("position_deg", "reference_deg", "velocity_deg_s", "duty"):
        assert np.array_equal(ticks[column], to_channel_bits(frame[column].to_numpy())), column
    assert np.array_equal(ticks["position_band_var"], to_band_bits((2 * frame["position_std_deg"].to_numpy()) ** 2))
    assert np.array_equal(ticks["velocity_band_var"], to_band_bits((2 * frame["velocity_std_deg_s"].to_numpy()) ** 2))
    for gone in (P.position(a, "tracking"), f"/{a}/velocity/kalman", f"/{a}/duty"):
        assert gone not in rrd.entities(), gone


def test_a_tick_with_a_non_finite_series_is_left_out_whole(tmp_path):
    channels = make_channels(("inlet",))
    frame = channels.actuators["inlet"]
    bad = np.zeros(frame.height, dtype=bool)
    bad[[10, 11, 500]] = True
    frame = frame.with_columns(velocity_deg_s=np.where(bad, np.nan, frame["velocity_deg_s"].to_numpy()))
    path = tmp_path / "r.rrd"
    log_recording(RrdFile(path), Channels({"inlet": frame}, channels.engine, channels.crank, channels.metadata,
                                          channels.start_ns))
    rrd = Rrd(path)
    assert np.array_equal(rrd.times_ns(P.channels("inlet")), ns(frame["t_s"].to_numpy()[~bad]))
    assert np.array_equal(rrd.ticks(P.channels("inlet"))["duty"], to_channel_bits(frame["duty"].to_numpy()[~bad]))


def test_a_position_without_its_sigma_has_no_band(tmp_path):
    channels = make_channels(("inlet",))
    frame = channels.actuators["inlet"].drop("position_std_deg")
    path = tmp_path / "r.rrd"
    log_recording(RrdFile(path), Channels({"inlet": frame}, channels.engine, channels.crank, channels.metadata,
                                          channels.start_ns))
    assert not Rrd(path).ticks(P.channels("inlet"))["position_band_var"].any()
    drawn = view_series(path)["inlet position (deg)"]
    assert [(name, band) for _, name, _, _, _, band in drawn] == [("Kalman", None), ("reference", None)]


def test_rows_inside_runs_of_equal_rows_are_left_out_and_drawn_as_they_were(tmp_path):
    channels = make_channels(("inlet",))
    t = channels.engine["t_s"].to_numpy()
    # an operating point held in stretches, an actuator held still (every series of its tick
    # constant), a σ that settles: runs of equal rows, some across the pieces' ends
    engine = channels.engine.with_columns(engine_speed_rpm=np.where(t < 100.0, 1500.0, 2000.0),
                                          oil_temp_c=np.floor(t / 60.0) + 80.0)
    frame = channels.actuators["inlet"]
    still = (t >= 40.0) & (t < 80.0)
    held = frame.with_columns(*(pl.when(pl.Series(still)).then(pl.lit(float(frame[c][0]))).otherwise(pl.col(c)).alias(c)
                                for c in ("position_deg", "position_std_deg", "reference_deg", "velocity_deg_s",
                                          "velocity_std_deg_s", "duty")))
    held = held.with_columns(velocity_std_deg_s=np.where(t < 30.0, held["velocity_std_deg_s"].to_numpy(), 2.0))
    changed = Channels({"inlet": held}, engine, channels.crank, channels.metadata, channels.start_ns)
    path = tmp_path / "runs.rrd"
    log_recording(RrdFile(path), changed, piece_s=37.0)
    rrd = Rrd(path)
    every = ns(t).astype(float)
    for entity, column, fewer in ((P.engine("speed_rpm"), engine["engine_speed_rpm"], 0.01),
                                  (P.engine("oil_temp_c"), engine["oil_temp_c"], 0.01),
                                  (P.engine("map_kpa"), engine["map_kpa"], 1.0)):
        sent, values = rrd.times_ns(entity).astype(float), rrd.scalars(entity)
        assert len(sent) <= fewer * len(t) and sent[0] == every[0] and sent[-1] == every[-1], entity
        # the line the viewer draws through the rows sent is every tick's value
        assert np.array_equal(np.interp(every, sent, values), to_channel_bits(column.to_numpy())), entity
    # the ticks: only the still stretch is left out (the σ settling alone is not a run, the
    # velocity has not), and each field's line through the rows sent is every tick's value
    sent, ticks = rrd.times_ns(P.channels("inlet")).astype(float), rrd.ticks(P.channels("inlet"))
    assert len(sent) == len(t) - (still.sum() - 2) and sent[0] == every[0] and sent[-1] == every[-1]
    for column in ("position_deg", "reference_deg", "velocity_deg_s", "duty"):
        assert np.array_equal(np.interp(every, sent, ticks[column]), to_channel_bits(held[column].to_numpy())), column


@pytest.mark.parametrize("cuts", [[], [1], [5, 6, 7], [3, 250, 251, 600], list(range(0, 1000, 37))])
def test_the_rows_left_out_do_not_depend_on_the_pieces(cuts):
    rng = np.random.default_rng(4)
    t = np.arange(1000) * 0.01
    # runs of every length, two series of a row changing apart, a variance of its own
    values = np.column_stack((np.repeat(rng.integers(0, 3, 500), rng.integers(1, 6, 500))[:1000],
                              np.repeat(rng.integers(0, 2, 400), 3)[:1000])).astype(float)
    variances = np.repeat(rng.integers(0, 2, 250), 4)[:1000].astype(float)

    rows = np.column_stack((values, variances))

    def sent(bounds: list[int]) -> tuple[np.ndarray, ...]:
        runs, parts = Runs(), []
        for lo, hi in zip([0, *bounds], [*bounds, len(t)], strict=True):
            parts.append(runs.rows(t[lo:hi], rows[lo:hi]))
        parts.append(runs.end())
        return tuple(np.concatenate([p[k] for p in parts if len(p[0])]) for k in range(2))

    whole = sent([])
    assert 0 < len(whole[0]) < 0.9 * len(t)
    for got, expected in zip(sent(cuts), whole, strict=True):
        assert np.array_equal(got, expected)
    # what is left out is what the line between the rows sent draws
    at, kept = whole
    assert np.array_equal(np.column_stack([np.interp(t, at, kept[:, k]) for k in range(2)]), values)
    assert np.array_equal(np.interp(t, at, kept[:, 2]), variances)


def test_crank_readings_are_the_raw_events_without_dropouts(thin, data):
    _, rrd = thin
    crank = data[0].crank.select("t_s", "ivo_deg").drop_nulls()
    entity = P.position("inlet", "measured")
    assert len(crank) < data[0].crank.height  # the fixture has dropouts
    assert np.array_equal(rrd.times_ns(entity), ns(crank["t_s"].to_numpy()))
    assert np.array_equal(rrd.scalars(entity), to_channel_bits(crank["ivo_deg"].to_numpy()))


def test_engine_channels(thin, data):
    _, rrd = thin
    engine = data[0].engine
    for column, name in P.ENGINE_SERIES.items():
        entity = P.engine(name)
        every = ns(engine["t_s"].to_numpy())
        sent = rrd.times_ns(entity)
        # the sine's top, at the channels' resolution, is runs of equal rows (see the test above)
        assert np.isin(sent, every).all() and len(sent) > 0.5 * len(every)
        assert np.array_equal(np.interp(every.astype(float), sent.astype(float), rrd.scalars(entity)),
                              to_channel_bits(engine[column].to_numpy()))


def test_unknown_start_time_gives_no_wall_clock(tmp_path):
    path = tmp_path / "r.rrd"
    log_recording(RrdFile(path), make_channels(("exhaust",), start_ns=0))
    rrd = Rrd(path)
    assert P.WALL_CLOCK not in rrd.rows[P.channels("exhaust")].column_names
    assert not any(e.startswith("/inlet") for e in rrd.entities())


# -- per-window values ------------------------------------------------------------------------

@pytest.mark.parametrize("a", ["inlet", "exhaust"])
def test_parameter_trajectories_with_bands_at_the_window_ends(thin, data, a):
    _, rrd = thin
    windows = ordered_windows(data[1], a)
    ok = np.flatnonzero((windows["status"] == "ok").to_numpy())
    for p in P.PARAMETERS:
        entity = P.param(a, p)
        assert np.array_equal(rrd.windows(entity), ok), p  # the unidentifiable window has no row
        assert np.array_equal(rrd.times_ns(entity), ns(windows["t_end_s"].to_numpy()[ok]))
        assert np.array_equal(rrd.times_ns(entity, P.WALL_CLOCK), ns(windows["t_end_s"].to_numpy()[ok]) + START_NS)
        assert np.array_equal(rrd.scalars(entity, "Measurements:values"), windows[p].to_numpy()[ok])
        assert np.allclose(rrd.scalars(entity, "Measurements:variances"),
                           (2 * windows[f"{p}_std"].to_numpy()[ok]) ** 2, rtol=1e-12, atol=0)
    drift = np.flatnonzero(windows["drift_alarm"].to_numpy())
    for p in ("u0", "M"):
        assert np.array_equal(rrd.windows(P.param_drift(a, p)), drift)
        assert np.array_equal(rrd.scalars(P.param_drift(a, p)), windows[p].to_numpy()[drift])
    assert P.param_drift(a, "a1") not in rrd.entities()
    assert np.array_equal(rrd.scalars(P.fit(a, "valid_pct")), windows["fit_valid_pct"].to_numpy()[ok])
    assert np.array_equal(rrd.scalars(P.drift_alarm(a)), windows["drift_alarm"].to_numpy().astype(float))


def test_text_log_names_the_unidentifiable_window_and_the_alarms(thin, data):
    _, rrd = thin
    log = rrd.rows[P.text_log("inlet")]
    texts = [t[0] for t in log.column("TextLog:text").to_pylist()]
    levels = [t[0] for t in log.column("TextLog:level").to_pylist()]
    windows = log.column("window").to_pylist()
    # one line per window (see the next test), plus one per alarm, the bad window as a warning
    notable = [(w, t, lv) for w, t, lv in zip(windows, texts, levels) if lv != "INFO"]
    assert notable == [(2, "window 2 (40–140 s): unidentifiable", "WARN")] + [
        (i, f"window {i} ({20 * i:g}–{20 * i + 100:g} s): drift alarm on M, u0", "ERROR") for i in (5, 6, 7)]


# -- window plots ----------------------------------------------------------------------------

def expected_window(frame: pl.DataFrame, row: dict, train_fraction: float = 0.8):
    """The window's ticks, Kalman curves and model response, computed here from the model."""
    w = frame.filter((pl.col("t_s") >= row["t_start_s"]) & (pl.col("t_s") < row["t_end_s"]))
    t = w["t_s"].to_numpy() - row["t_start_s"]
    v, y, u = (w[c].to_numpy() for c in ("velocity_deg_s", "position_deg", "duty"))
    n_train = round(train_fraction * len(t))
    if row["status"] != "ok":
        return t, v, y, None, None, n_train
    model = ActuatorModel(StaticMap(*(row[k] for k in MAP)), row["M"], round(row["td_s"] / TICK))
    return t, v, y, model.simulate_velocity(u, v[0]), model.simulate_position(u, y[0], v[0]), n_train


def box(rrd: Rrd, canvas: str, window: int | None = None) -> tuple[float, float, float, float]:
    """The data box ``x0, x1, y0, y1`` of a canvas (at ``window``: see :meth:`Rrd.at`), from the
    transform in the file (its corners go to the screen box's: ``x0 ↦ 0``, ``x1 ↦ WIDTH``,
    ``y1 ↦ 0``, ``y0 ↦ HEIGHT``)."""
    found = rrd.at(canvas, window)
    [(sx, sy, _)], [(tx, ty, _)] = found["Transform3D:scale"], found["Transform3D:translation"]
    return -tx / sx, (WIDTH - tx) / sx, (HEIGHT - ty) / sy, -ty / sy


def test_window_plots_show_kalman_and_model_over_each_window(full, data):
    _, rrd = full
    a = "inlet"
    windows = ordered_windows(data[1], a)
    frame = data[0].actuators[a]
    velocity = {s: rrd.strips(P.model_series(a, "velocity", s)) for s in ("kalman", "train", "valid")}
    position = {s: rrd.strips(P.model_series(a, "position", s)) for s in ("kalman", "train", "valid")}
    residual = {s: rrd.strips(P.model_series(a, "residual", s)) for s in ("train", "valid")}
    assert np.array_equal(rrd.windows(P.model_series(a, "velocity", "train")), np.arange(windows.height))
    for i, row in enumerate(windows.iter_rows(named=True)):
        t, v, y, mv, my, k = expected_window(frame, row)
        # each window's plots span its own Kalman curves, with a margin; a model run free can
        # leave that range: it is drawn along the border there
        _, _, p0, p1 = box(rrd, P.model_canvas(a, "position"), i)
        _, _, r0, r1 = box(rrd, P.model_canvas(a, "residual"), i)
        assert np.allclose((p0, p1), padded_range(y)) and np.allclose(box(rrd, P.model_canvas(a, "velocity"), i)[2:],
                                                                      padded_range(v))
        assert np.allclose(box(rrd, P.model_canvas(a, "velocity"), i)[:2], (0.0, row["t_end_s"] - row["t_start_s"]))
        assert np.allclose(velocity["kalman"][i][0], np.column_stack((t, v)).astype(np.float32))
        assert np.allclose(position["kalman"][i][0], np.column_stack((t, y)).astype(np.float32))
        if row["status"] != "ok":
            # an empty row: the previous window's model is not left on screen
            assert velocity["train"][i] == [] and position["valid"][i] == [] and residual["train"][i] == []
            continue
        assert len(t) == 10_000 and k == 8_000
        f32 = np.float32
        assert np.allclose(velocity["train"][i][0], np.column_stack((t[:k], mv[:k])).astype(f32), rtol=1e-6)
        assert np.allclose(velocity["valid"][i][0], np.column_stack((t[k - 1:], mv[k - 1:])).astype(f32), rtol=1e-6)
        assert np.allclose(position["train"][i][0], np.column_stack((t[:k], np.clip(my[:k], p0, p1))).astype(f32),
                           rtol=1e-6, atol=1e-4)
        # the validation part restarts from the Kalman position at its first tick
        anchored = np.clip(my[k - 1:] - my[k - 1] + y[k - 1], p0, p1)
        assert np.allclose(position["valid"][i][0], np.column_stack((t[k - 1:], anchored)).astype(f32),
                           rtol=1e-6, atol=1e-4)
        assert np.allclose(residual["train"][i][0][:, 1], np.clip(v - mv, r0, r1)[:k], atol=1e-4)
        assert np.allclose(residual["valid"][i][0][:, 1], np.clip(v - mv, r0, r1)[k - 1:], atol=1e-4)


@pytest.mark.parametrize("series", ["kalman", "train", "valid"])
def test_thinned_window_plots_keep_exact_samples(thin, full, series):
    _, t_rrd = thin
    _, f_rrd = full
    entity = P.model_series("exhaust", "velocity", series)
    points = LogSettings().window_plot_points
    for thinned_row, full_row in zip(t_rrd.strips(entity), f_rrd.strips(entity), strict=True):
        if not full_row:
            assert thinned_row == []
            continue
        small, whole = thinned_row[0], full_row[0]
        # as densely over the plot's width as a curve across all of it: a part gets its share
        share = np.ceil(points * (whole[-1, 0] - whole[0, 0]) / WINDOW)
        assert 0.9 * share <= len(small) <= share < len(whole)
        # samples of the curve, in its order, from its first to its last, with its extremes
        kept = np.flatnonzero((whole[:, None, :] == small[None, :, :]).all(axis=2).any(axis=1))
        assert len(kept) == len(small) and np.array_equal(whole[kept], small)
        assert kept[0] == 0 and kept[-1] == len(whole) - 1
        assert small[:, 1].max() == whole[:, 1].max() and small[:, 1].min() == whole[:, 1].min()


def test_train_fraction_moves_the_split(data, tmp_path):
    path = tmp_path / "r.rrd"
    log_recording(RrdFile(path), *data, settings=LogSettings(train_fraction=0.5, window_plot_points=None))
    rrd = Rrd(path)
    train = rrd.strips(P.model_series("inlet", "velocity", "train"))
    assert len(train[0][0]) == 5_000


# -- maps ------------------------------------------------------------------------------------

def test_static_maps_one_strip_per_model_coloured_by_oil_temperature(thin, data):
    _, rrd = thin
    windows = ordered_windows(data[1], "exhaust")
    ok = np.flatnonzero((windows["status"] == "ok").to_numpy())
    static = rrd.static[P.map_windows("exhaust")]
    assert static["window_index"] == list(ok)
    strips = [np.asarray(s, dtype=float) for s in static["LineStrips2D:strips"]]
    assert len(strips) == len(ok)
    grid = strips[0][:, 0]
    assert np.allclose(grid, np.linspace(TRUE["u_lo"], TRUE["u_hi"], LogSettings().map_points), atol=1e-6)
    for strip, i in zip(strips, ok, strict=True):
        row = windows.row(int(i), named=True)
        f = StaticMap(*(row[k] for k in MAP))
        assert np.allclose(strip[:, 1], f(grid.astype(np.float32)), rtol=1e-5, atol=1e-3)
    rgba = np.array(static["LineStrips2D:colors"], dtype=np.uint32)
    rgb = np.column_stack(((rgba >> 24) & 0xFF, (rgba >> 16) & 0xFF, (rgba >> 8) & 0xFF))
    temps = windows["oil_temp_c"].to_numpy()[ok]
    assert np.array_equal(rgb, temperature_colors(temps, temps.min(), temps.max()))
    assert tuple(rgb[0]) == (59, 76, 192) and tuple(rgb[-1]) == (180, 4, 38)  # coldest blue, hottest red
    current = rrd.strips(P.map_current("exhaust"))
    assert current[BAD_WINDOW] == [] and len(current) == windows.height


def test_temperature_colors_run_from_blue_to_red():
    c = temperature_colors(np.array([10.0, 50.0, 90.0, np.nan, 200.0]), 10.0, 90.0)
    assert tuple(c[0]) == (59, 76, 192) and tuple(c[2]) == (180, 4, 38) and tuple(c[1]) == (221, 221, 221)
    assert tuple(c[3]) == (221, 221, 221) and tuple(c[4]) == tuple(c[2])


# -- replays ---------------------------------------------------------------------------------

def test_step_replay_traces_per_window(thin, data):
    _, rrd = thin
    traces = data[3]
    windows = ordered_windows(data[1], "inlet")
    entity = P.replay_trace("inlet", "position", "nli_pid", "model", "retard_20")
    rows = rrd.strips(entity)
    assert len(rows) == windows.height and rows[BAD_WINDOW] == []
    for i, row in enumerate(windows.iter_rows(named=True)):
        if row["status"] != "ok":
            continue
        tr = traces.filter((pl.col("actuator") == "inlet") & (pl.col("t_start_s") == row["t_start_s"])
                           & (pl.col("controller") == "nli_pid") & (pl.col("step_deg") == -20.0))
        reference, position = rows[i]
        assert np.allclose(reference, tr.select("t_s", "reference_deg").to_numpy().astype(np.float32))
        assert np.allclose(position, tr.select("t_s", "position_deg").to_numpy().astype(np.float32))
    duty = rrd.strips(P.replay_trace("inlet", "duty", "pid", "model", "advance_20"))
    assert len(duty[0]) == 1 and len(duty[0][0]) == 120


def test_closed_loop_replay_joins_the_window_position_plot(full, data):
    _, rrd = full
    traces = data[3]
    rows = rrd.strips(P.model_series("exhaust", "position", "closed_loop_model"))
    first = traces.filter((pl.col("actuator") == "exhaust") & (pl.col("controller") == "bench_pi")
                          & (pl.col("t_start_s") == 0.0))
    assert np.allclose(rows[0][0], first.select("t_s", "position_deg").to_numpy().astype(np.float32))


def test_replay_metrics_per_window(thin, data):
    _, rrd = thin
    replay = data[2]
    expected = replay.filter((pl.col("actuator") == "inlet") & (pl.col("controller") == "pid")
                             & (pl.col("step_deg") == 20.0)).sort("t_start_s")
    entity = P.replay_metric("inlet", "overshoot_pct", "pid", "model", "advance_20")
    assert np.array_equal(rrd.scalars(entity), expected["overshoot_pct"].to_numpy())
    assert list(rrd.windows(entity)) == [0, 1, 3, 4, 5, 6, 7]
    fit = P.replay_metric("inlet", "fit_closed_loop_pct", "bench_pi", "model", None)
    assert np.allclose(rrd.scalars(fit), 95.0 - np.array([0, 20, 60, 80, 100, 120, 140]) / 100)
    margins = P.replay_metric("inlet", "gm_db", "nli_pid", "model", None)
    assert np.array_equal(rrd.scalars(margins), np.full(7, 10.0))


# -- the blueprint ---------------------------------------------------------------------------

def test_blueprint_lays_out_every_part(thin):
    _, rrd = thin
    views, names, timeline = set(), set(), None
    contents = set()
    for batch in rrd.blueprint_batches:
        cols = batch.schema.names
        if "ViewBlueprint:class_identifier" in cols:
            for cls, origin in zip(batch.column("ViewBlueprint:class_identifier").to_pylist(),
                                   batch.column("ViewBlueprint:space_origin").to_pylist(), strict=True):
                views.add((cls[0], origin[0]))
        if "ContainerBlueprint:display_name" in cols:
            names |= {n[0] for n in batch.column("ContainerBlueprint:display_name").to_pylist() if n}
        if "ViewContents:query" in cols:
            contents |= {q for qs in batch.column("ViewContents:query").to_pylist() if qs for q in qs}
        if "TimePanelBlueprint:timeline" in cols:
            timeline = batch.column("TimePanelBlueprint:timeline").to_pylist()[0][0]
    assert timeline == P.RECORDING_TIME
    for a in ("inlet", "exhaust"):
        assert {f"{a} · signals & window fit", f"{a} · model & drift", f"{a} · replays"} <= names
        assert {("TimeSeries", f"/{a}/position"), ("TimeSeries", f"/{a}/channels"),
                ("TimeSeries", f"/{a}/params/u0"), ("TimeSeries", f"/{a}/fit"), ("TextLog", f"/{a}/log"),
                ("2D", f"/{a}/model"), ("2D", f"/{a}"), ("2D", f"/{a}/replay"),
                ("TimeSeries", f"/{a}/replay/metrics/overshoot_pct")} <= views
        assert {f"/{a}/model/velocity/**", f"/{a}/model/position/**", f"/{a}/model/residual/**",
                f"/{a}/map/**", f"/{a}/replay/position/**"} <= contents
    assert ("TimeSeries", "/engine/oil_temp_c") in views


def test_every_entity_in_the_file_is_in_a_view(thin):
    _, rrd = thin
    contents = set()
    origins = set()
    for batch in rrd.blueprint_batches:
        if "ViewContents:query" in batch.schema.names:
            contents |= {q for qs in batch.column("ViewContents:query").to_pylist() if qs for q in qs}
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origins |= {o[0] for o in batch.column("ViewBlueprint:space_origin").to_pylist()}
    prefixes = {q.removesuffix("/**").replace("$origin", "") for q in contents}
    prefixes |= origins  # "$origin/**" views show their origin's subtree
    shown = [e for e in rrd.entities() if not e.startswith("/__properties")]
    missing = [e for e in shown if not any(e == p or e.startswith(p.rstrip("/") + "/") for p in prefixes if p)]
    assert not missing


# -- names, legends, units, readable plots ----------------------------------------------------

SERIES_NAMES = ("SeriesLines:names", "SeriesPoints:names", "Measurements:names")


def canvases(rrd: Rrd) -> list[str]:
    """The 2D plots: the entities that hold a data → screen transform."""
    return sorted(e for e in rrd.entities()
                  if "Transform3D:scale" in rrd.static.get(e, {}) or (e in rrd.rows and "Transform3D:scale" in rrd.rows[e].column_names))


def curves(rrd: Rrd, canvas: str) -> list[str]:
    """The line-strip entities drawn on ``canvas`` (not its axes and grid)."""
    return sorted(e for e in rrd.entities() if e.startswith(canvas + "/") and e != P.axes(canvas)
                  and ("LineStrips2D:strips" in rrd.static.get(e, {})
                       or (e in rrd.rows and "LineStrips2D:strips" in rrd.rows[e].column_names)))


def rgb(packed: list[int]) -> list[tuple[int, int, int]]:
    return [((c >> 24) & 0xFF, (c >> 16) & 0xFF, (c >> 8) & 0xFF) for c in packed]


def test_every_series_and_curve_is_named_and_every_colour_is_in_a_legend(thin):
    _, rrd = thin
    series = [e for e, t in rrd.rows.items()
              if any(n.startswith(("Scalars:", "Measurements:")) for n in t.column_names)]
    assert len(series) > 40
    for e in series:
        [names] = [v for n, v in rrd.static.get(e, {}).items() if n in SERIES_NAMES] or [None]
        assert names and all(names), e
    plots = canvases(rrd)
    assert len(plots) == 2 * 6  # per actuator: window velocity, position, residual; maps; replay position, duty
    for canvas in plots:
        legend = rrd.at(P.legend(canvas), rrd.windows_drawn(canvas)[0])
        keys = dict(zip(rgb(legend["Points2D:colors"]), legend["Points2D:labels"], strict=True))
        assert len(keys) == len(legend["Points2D:labels"]) and all(keys.values()), canvas  # one name per colour
        drawn = curves(rrd, canvas)
        assert drawn, canvas
        for e in drawn:
            static = rrd.static[e]
            labels, colors = static["LineStrips2D:labels"], rgb(static["LineStrips2D:colors"])
            assert len(labels) == len(colors) and all(labels), e
            if e == P.map_windows(e.split("/")[1]):
                # coloured on the oil-temperature scale, each window named with its temperature
                assert all(re.fullmatch(r"window \d+, -?\d+ °C", label) for label in labels)
                assert sum(name.endswith("°C") for name in keys.values()) == 5
            else:
                assert set(colors) <= set(keys), (e, colors, keys)


def test_every_view_name_carries_units(thin):
    _, rrd = thin
    views = []
    for batch in rrd.blueprint_batches:
        if "ViewBlueprint:display_name" in batch.schema.names:
            views += [(c[0], n[0]) for c, n in zip(batch.column("ViewBlueprint:class_identifier").to_pylist(),
                                                   batch.column("ViewBlueprint:display_name").to_pylist(), strict=True)]
    assert len(views) > 40
    for cls, name in views:
        if cls == "2D":
            # what, then y and x, each with its unit
            y, x = name.split(": ", 1)[1].split(" vs ")
            assert re.search(r"\(\S+\)$", y) and re.search(r"\(\S+\)$", x), name
        elif cls == "TimeSeries":  # the x axis is the timeline, in its own units
            assert re.search(r"\([^()]+\)$", name), name


def test_curves_stay_inside_their_plot_and_text_does_not_overlap(thin):
    _, rrd = thin
    for canvas in canvases(rrd):
        for window in rrd.windows_drawn(canvas):
            x0, x1, y0, y1 = box(rrd, canvas, window)
            slack_x, slack_y = 1e-4 * (x1 - x0), 1e-4 * (y1 - y0)
            for e in curves(rrd, canvas):
                if e in rrd.rows:
                    rows = rrd.strips(e)
                    if window is not None:
                        rows = [r for r, w in zip(rows, rrd.windows(e), strict=True) if w == window]
                else:
                    rows = [[np.asarray(s) for s in rrd.static[e]["LineStrips2D:strips"]]]
                if not any(rows):
                    continue
                points = np.concatenate([s for row in rows for s in row])
                assert points[:, 0].min() >= x0 - slack_x and points[:, 0].max() <= x1 + slack_x, e
                assert points[:, 1].min() >= y0 - slack_y and points[:, 1].max() <= y1 + slack_y, e
            axes = rrd.at(P.axes(canvas), window)
            where = np.asarray(axes["Points2D:positions"], dtype=float)
            labels = axes["Points2D:labels"]
            # tick labels only (the titles are in the view's name), the legend row under the x ticks
            assert all(re.fullmatch(r"-?\d+(\.\d+)?", t) for t in labels), labels
            below = where[:, 1] < y0
            assert below.sum() >= 3 and (where[~below, 0] < x0).all()
            legend_y = np.asarray(rrd.at(P.legend(canvas), window)["Points2D:positions"], dtype=float)[:, 1]
            assert np.ptp(legend_y) == 0 and legend_y[0] < where[below, 1].min() - 0.05 * (y1 - y0)


# -- in pieces -------------------------------------------------------------------------------

def logged(path: Path) -> tuple[dict, dict, list]:
    """What an .rrd shows: per entity its static components and its rows (their row ids left
    out: they are made anew by every write), and its blueprint's views."""
    rrd = Rrd(path)
    rows = {e: t.drop([c for c in t.column_names if c.startswith("rerun.")]) for e, t in rrd.rows.items()}
    return rrd.static, rows, sorted(blueprint_views(path))


@pytest.mark.parametrize("piece_s", [37.0, PIECE_S])
def test_the_same_file_from_channels_in_memory_or_in_pieces_of_their_file(data, tmp_path, monkeypatch, piece_s):
    channels, fits, replay, traces = data
    # the channels as they are read back from their file, in memory, and the traces in batches of
    # a few traces (a window's closed-loop replay straddles several)
    stored = write_channels(tmp_path / "channels.mcap", actuators=channels.actuators, engine=channels.engine,
                            crank=channels.crank, metadata=channels.metadata, start_ns=channels.start_ns)
    traces.write_parquet(tmp_path / "traces.parquet")
    # in a folder of their own: beside their channels file they would leave the channels to it
    whole, pieces = tmp_path / "rrd" / "whole.rrd", tmp_path / "rrd" / "pieces.rrd"
    log_recording(RrdFile(whole), stored, fits, replay, traces, piece_s=10 * DURATION)
    monkeypatch.setattr(inputs_module, "TRACE_BATCH_ROWS", 1000)
    log_recording(RrdFile(pieces), open_channels(tmp_path / "channels.mcap"), fits, replay,
                  pl.scan_parquet(tmp_path / "traces.parquet"), piece_s=piece_s)
    (static, rows, views), (static_p, rows_p, views_p) = logged(whole), logged(pieces)
    assert static_p == static
    assert views_p == views
    assert rows_p.keys() == rows.keys() and len(rows) > 40
    for entity, table in rows.items():
        assert rows_p[entity].equals(table), entity


# -- an .rrd beside its channels file ----------------------------------------------------------

CHANNEL_ENTITIES = {*(P.channels(a) for a in ("inlet", "exhaust")), *(P.position(a, "measured") for a in ("inlet", "exhaust")),
                    *(P.engine(name) for name in P.ENGINE_SERIES.values())}


@pytest.fixture(scope="module")
def beside(data, tmp_path_factory) -> tuple[Path, Path]:
    """The recording's channels file and, in its folder, the .rrd written from it."""
    channels, fits, replay, traces = data
    folder = tmp_path_factory.mktemp("beside")
    write_channels(folder / "channels.mcap", actuators=channels.actuators, engine=channels.engine,
                   crank=channels.crank, metadata=channels.metadata, start_ns=channels.start_ns)
    log_recording(RrdFile(folder / "steps_007.rrd"), open_channels(folder / "channels.mcap"), fits, replay, traces,
                  channels_file="channels.mcap")
    return folder / "channels.mcap", folder / "steps_007.rrd"


def test_an_rrd_beside_its_channels_file_leaves_their_series_to_it(beside, thin):
    mcap, rrd = beside
    alone, whole = Rrd(rrd), thin[1]
    assert CHANNEL_ENTITIES <= whole.entities()
    assert alone.entities() == whole.entities() - CHANNEL_ENTITIES
    assert alone.static[f"/__properties/{PROPERTY}"][CHANNELS_FILE_PROPERTY] == ["channels.mcap"]
    assert CHANNELS_FILE_PROPERTY not in whole.static[f"/__properties/{PROPERTY}"]
    # the layout is the same: its views get the channels when the viewer adds them
    assert sorted(blueprint_views(rrd)) == sorted(blueprint_views(thin[0]))
    left = left_channels(rrd)
    assert (left.recording_id, left.path) == (alone.recordings[0].recording_id, mcap)
    assert left.matches(open_channels(mcap)) and left.settings.band_sigmas == LogSettings().band_sigmas
    assert left_channels(thin[0]) is None
    assert rrd.stat().st_size < 0.5 * thin[0].stat().st_size


def test_the_channels_added_make_the_file_that_holds_them(beside, data, tmp_path):
    mcap, rrd = beside
    channels, fits, replay, traces = data
    left = left_channels(rrd)
    recording_id = left.recording_id
    added, whole = tmp_path / "added.rrd", tmp_path / "whole.rrd"
    log_channels(RrdFile(added), open_channels(left.path), recording_id, piece_s=37.0, settings=left.settings)
    log_recording(RrdFile(whole), open_channels(mcap), fits, replay, traces,
                  settings=LogSettings(channels_in_file=True))
    assert Rrd(added).recordings[0].recording_id == recording_id
    (static_a, rows_a, _), (static_f, rows_f, _) = logged(added), logged(rrd)
    static, rows, _ = logged(whole)
    assert rows_a.keys() == CHANNEL_ENTITIES & rows.keys() and rows_a.keys().isdisjoint(rows_f)
    assert rows.keys() == rows_a.keys() | rows_f.keys()
    for entity, table in rows.items():
        assert (rows_a.get(entity) or rows_f[entity]).equals(table), entity
    properties = f"/__properties/{PROPERTY}"
    assert {**static_f, properties: static[properties]} | static_a == static


def test_log_rerun_leaves_the_channels_to_their_file_only_beside_it_and_unless_asked(beside, tmp_path):
    mcap, _ = beside
    own = tmp_path / "own"
    own.mkdir()
    (own / "channels.mcap").write_bytes(mcap.read_bytes())
    opened = open_channels(own / "channels.mcap")
    log_rerun(opened, own / "beside.rrd")
    assert left_channels(own / "beside.rrd").path == own / "channels.mcap"
    assert not CHANNEL_ENTITIES & Rrd(own / "beside.rrd").entities()
    log_rerun(opened, own / "self_contained.rrd", settings=LogSettings(channels_in_file=True))
    log_rerun(opened, tmp_path / "elsewhere.rrd")
    for path in (own / "self_contained.rrd", tmp_path / "elsewhere.rrd"):
        assert left_channels(path) is None, path
        assert {P.channels("inlet"), P.channels("exhaust")} <= Rrd(path).entities(), path


def a_viewer_that_has_ended(monkeypatch) -> list[list[str]]:
    """A display, and in place of the viewer's process one that has ended (status 0): the
    commands it was started with."""
    monkeypatch.setenv("DISPLAY", ":0")
    started = []

    class Viewer:
        def __init__(self, command, **kwargs):
            started.append(command)

        def wait(self, timeout=None):
            return 0

        def poll(self):
            return 0

    monkeypatch.setattr(view_module.subprocess, "Popen", Viewer)
    return started


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_view_streams_the_channels_into_the_viewer_it_opens(beside, data, tmp_path, monkeypatch):
    mcap, rrd = beside
    sent = to_channel_bits(data[0].actuators["exhaust"]["duty"].to_numpy())
    received, log = tmp_path / "received.rrd", tmp_path / "server.log"
    # a gRPC server that saves what it gets stands in for the viewer the desktop command starts
    with log.open("w") as out:
        server = subprocess.Popen([str(rerun_executable()), "--serve-grpc", "--bind", "127.0.0.1", "--port", "0",
                                   "--save", str(received)], stdout=out, stderr=subprocess.STDOUT)
    try:
        port = announced_port(server, log, view_module._GRPC_LISTENING)
        monkeypatch.setenv("DISPLAY", ":0")
        started = []

        class Viewer:
            def __init__(self, command, **kwargs):
                started.append(command)
                self.status = None

            def wait(self, timeout=None):
                # the viewer's window is closed once the server has written what it got
                deadline = time.monotonic() + 60.0
                while time.monotonic() < deadline and arrived(received, "exhaust") < sent.size:
                    time.sleep(0.1)
                self.status = 0
                return 0

            def poll(self):
                return self.status

        monkeypatch.setattr(view_module.subprocess, "Popen", Viewer)
        err = io.StringIO()
        assert view(rrd.parent, port=port, err=err) == 0, err.getvalue()
    finally:
        view_module._stop(server)
    assert started == [[str(rerun_executable()), "--bind", "127.0.0.1", "--port", str(port), str(rrd)]]
    [entry] = RrdReader(received).recordings()
    assert entry.recording_id == left_channels(rrd).recording_id and entry.application_id == "vctlog"
    assert np.array_equal(streamed_duty(received, "exhaust"), sent)


def test_view_opens_an_rrd_without_its_channels_file_and_says_so(beside, tmp_path, monkeypatch):
    mcap, rrd = beside
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    copied = lonely / rrd.name
    copied.write_bytes(rrd.read_bytes())
    started = a_viewer_that_has_ended(monkeypatch)
    err = io.StringIO()
    assert view(copied, err=err) == 0
    assert started and f"{rrd.name} is shown without its channels" in err.getvalue()
    assert str(lonely / "channels.mcap") in err.getvalue() and err.getvalue().count("\n") == 1
    # a file whose properties cannot be read is the viewer's to judge
    (tmp_path / "bad.rrd").write_bytes(b"not an rrd")
    err = io.StringIO()
    assert view(tmp_path / "bad.rrd", err=err) == 0 and "bad.rrd is shown as it is" in err.getvalue()
    assert started[-1][-1] == str(tmp_path / "bad.rrd")


def test_view_adds_no_channels_from_another_channels_file_and_says_so(beside, tmp_path, monkeypatch):
    mcap, rrd = beside
    folder = tmp_path / "again"
    folder.mkdir()
    (folder / rrd.name).write_bytes(rrd.read_bytes())
    # ingested again since: another recording's channels (its metadata record differs)
    other = make_channels(("inlet",), seed=9)
    write_channels(folder / "channels.mcap", actuators=other.actuators, engine=other.engine, crank=other.crank,
                   metadata={**other.metadata, "sha256": "cd" * 32}, start_ns=other.start_ns)
    streamed = []
    monkeypatch.setattr(vctlog.viz.rerun_log, "log_channels", lambda *a, **k: streamed.append(a))
    a_viewer_that_has_ended(monkeypatch)
    err = io.StringIO()
    assert view(folder, err=err) == 0 and streamed == []
    assert "is not the channels file it was made from" in err.getvalue() and err.getvalue().count("\n") == 1


def test_the_bands_a_file_left_to_its_channels_file_are_drawn_at_its_width(data, tmp_path):
    channels, fits, _, _ = data
    write_channels(tmp_path / "channels.mcap", actuators=channels.actuators, engine=channels.engine,
                   crank=channels.crank, metadata=channels.metadata, start_ns=channels.start_ns)
    wide = LogSettings(band_sigmas=3.0)
    log_recording(RrdFile(tmp_path / "wide.rrd"), open_channels(tmp_path / "channels.mcap"), fits, settings=wide,
                  channels_file="channels.mcap")
    left = left_channels(tmp_path / "wide.rrd")
    assert left.settings.band_sigmas == 3.0
    log_channels(RrdFile(tmp_path / "added.rrd"), open_channels(left.path), left.recording_id, settings=left.settings)
    log_recording(RrdFile(tmp_path / "rrd" / "whole.rrd"), channels, fits, settings=wide)
    added, whole = Rrd(tmp_path / "added.rrd"), Rrd(tmp_path / "rrd" / "whole.rrd")
    for a in ("inlet", "exhaust"):
        assert np.array_equal(added.ticks(P.channels(a))["velocity_band_var"],
                              whole.ticks(P.channels(a))["velocity_band_var"])


# -- several recordings, sinks, failures ------------------------------------------------------

def test_several_recordings_in_one_process_stay_apart(tmp_path):
    a, b = make_channels(("inlet",), seed=1), make_channels(("exhaust",), seed=2)
    log_recording(RrdFile(tmp_path / "a.rrd"), a, make_fits(a))
    log_recording(RrdFile(tmp_path / "b.rrd"), b)
    ra, rb = Rrd(tmp_path / "a.rrd"), Rrd(tmp_path / "b.rrd")
    assert ra.recordings[0].recording_id != rb.recordings[0].recording_id
    assert P.channels("inlet") in ra.entities() and P.channels("exhaust") not in ra.entities()
    assert P.channels("exhaust") in rb.entities() and not any("/params/" in e for e in rb.entities())
    assert np.array_equal(rb.ticks(P.channels("exhaust"))["duty"],
                          to_channel_bits(b.actuators["exhaust"]["duty"].to_numpy()))


def test_a_failure_while_writing_leaves_nothing_behind(data, tmp_path):
    channels, fits, replay, traces = data
    stray = traces.with_columns(pl.when(pl.col("controller") == "bench_pi").then(pl.col("t_start_s") + 1.0)
                                .otherwise(pl.col("t_start_s")).alias("t_start_s"))
    target = tmp_path / "out" / "r.rrd"
    with pytest.raises(ValueError, match="no row in the fits table"):
        log_recording(RrdFile(target), channels, fits, replay, stray)
    assert list((tmp_path / "out").iterdir()) == []


def test_bad_tables_are_refused_before_writing(data, tmp_path):
    channels, fits, replay, traces = data
    with pytest.raises(ValueError, match="fits table lacks column"):
        log_recording(RrdFile(tmp_path / "r.rrd"), channels, fits.drop("u_hi"))
    with pytest.raises(ValueError, match="consecutive"):
        log_recording(RrdFile(tmp_path / "r.rrd"), channels, fits, replay, traces.sort("t_s"))
    with pytest.raises(ValueError, match="several recordings"):
        log_recording(RrdFile(tmp_path / "r.rrd"), channels,
                      pl.concat([fits, fits.with_columns(pl.lit("other").alias("recording"))]))
    assert not (tmp_path / "r.rrd").exists()


def blueprint_views(path: Path) -> list[tuple[str, str, list[str], str]]:
    """The views of the file's blueprint: (class, origin, content queries with $origin filled
    in, name)."""
    reader = RrdReader(path)
    views: dict[str, dict] = {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            view = views.setdefault(chunk.entity_path, {})
            if "ViewBlueprint:class_identifier" in batch.schema.names:
                view["class"] = batch.column("ViewBlueprint:class_identifier").to_pylist()[-1][0]
                view["origin"] = batch.column("ViewBlueprint:space_origin").to_pylist()[-1][0]
                view["name"] = batch.column("ViewBlueprint:display_name").to_pylist()[-1][0]
            if "ViewContents:query" in batch.schema.names:
                view["queries"] = batch.column("ViewContents:query").to_pylist()[-1] or []
    found = []
    for entity, view in views.items():
        if "class" in view:
            queries = views.get(entity + "/ViewContents", {}).get("queries")
            queries = [q.replace("$origin", view["origin"]) for q in (queries or ["$origin/**"])]
            found.append((view["class"], view["origin"], queries, view["name"]))
    return found


def view_series(path: Path) -> dict[str, list[tuple]]:
    """Per view (by name), the series its blueprint's visualizer overrides draw from an
    actuator's ticks, as read back from the file: (visualizer, name, colour, unit, field of
    its values, field of its band's variances or None). Only the active visualizers, in order."""
    reader = RrdReader(path)
    names, instructions, active = {}, {}, {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            cols = {n: batch.column(n).to_pylist()[-1] for n in batch.schema.names if ":" in n}
            parts = chunk.entity_path.strip("/").split("/")
            if "ViewBlueprint:display_name" in cols:
                names[parts[1]] = cols["ViewBlueprint:display_name"][0]
            if "/ViewContents/overrides/" in chunk.entity_path and parts[-1] == "visualizers":
                active[parts[1]] = [str(uuid.UUID(bytes=bytes(i))) for i in cols["ActiveVisualizers:instruction_ids"]]
            elif "/ViewContents/overrides/" in chunk.entity_path:
                instructions.setdefault((parts[1], parts[-1]), {}).update(cols)
    out: dict[str, list[tuple]] = {}
    for view_id, ids in active.items():
        for i in ids:
            got = instructions[(view_id, i)]
            kind = got["VisualizerInstruction:visualizer_type"][0]
            style = "Measurements" if kind == "MeasurementsSeries" else kind
            fields = {}
            for m in got["VisualizerInstruction:component_map"]:
                assert m["source_kind"] == 1 and m["source_component"] == P.TICK, m  # a field of the ticks
                assert m["selector"].startswith("."), m
                fields[m["target"]] = m["selector"][1:]
            values = fields.pop("Measurements:values", None) or fields.pop("Scalars:scalars")
            band = fields.pop("Measurements:variances", None)
            assert not fields, fields
            [name], [color] = got[f"{style}:names"], rgb(got[f"{style}:colors"])
            unit = got.get(f"{style}:units", [None])[0]
            out.setdefault(names[view_id], []).append((kind, name, color, unit, values, band))
    return out


SIGNALS = {"position (deg)": [("MeasurementsSeries", "Kalman ±2σ", (80, 160, 255), "deg", "position_deg",
                               "position_band_var"),
                              ("MeasurementsSeries", "reference", (190, 190, 190), "deg", "reference_deg", None)],
           "velocity (deg/s)": [("MeasurementsSeries", "Kalman ±2σ", (80, 160, 255), "deg/s", "velocity_deg_s",
                                 "velocity_band_var")],
           "duty (fraction)": [("SeriesLines", "duty", (120, 220, 120), None, "duty", None)]}
"""Each signal view's series as the file drew them as entities of their own (names, colours
and units as they were)."""


def test_each_signal_view_draws_exactly_its_series_of_the_ticks(thin):
    path, rrd = thin
    drawn = view_series(path)
    assert set(drawn) == {f"{a} {panel}" for a in ("inlet", "exhaust") for panel in SIGNALS}
    for a in ("inlet", "exhaust"):
        for panel, series in SIGNALS.items():
            assert drawn[f"{a} {panel}"] == series, (a, panel)
        # no field of the ticks is left undrawn, none is drawn twice
        fields = [f for panel in SIGNALS for s in drawn[f"{a} {panel}"] for f in s[4:] if f]
        assert sorted(fields) == sorted(rrd.ticks(P.channels(a)))


def test_each_signal_view_holds_its_entities_only(thin):
    path, rrd = thin
    shown = entities_with_data(rrd)
    views = {name: queries for _, _, queries, name in blueprint_views(path)}
    for a in ("inlet", "exhaust"):
        for panel, entities in (("position (deg)", {P.channels(a), P.position(a, "measured")}),
                                ("velocity (deg/s)", {P.channels(a)}), ("duty (fraction)", {P.channels(a)})):
            queries = views[f"{a} {panel}"]
            assert {e for e in shown if any(_matches(e, q) for q in queries)} == entities, (a, panel)


def entities_with_data(rrd: Rrd) -> set[str]:
    """Entities with some temporal value to draw: a finite scalar, a text, a strip, a point."""
    shown = set()
    for entity, table in rrd.rows.items():
        for name in table.column_names:
            if ":" not in name:
                continue  # a timeline
            values = table.column(name)
            while pa.types.is_list(values.type) or pa.types.is_large_list(values.type):
                values = pa.chunked_array([c.flatten() for c in values.chunks], type=values.type.value_type)
            if name.startswith("Scalars:"):
                if np.isfinite(values.to_numpy(zero_copy_only=False).astype(float)).any():
                    shown.add(entity)
            elif values.null_count < len(values):
                shown.add(entity)
    return shown


def _matches(entity: str, query: str) -> bool:
    if query.endswith("/**"):
        root = query.removesuffix("/**").rstrip("/")
        return entity == root or entity.startswith(root + "/") or root == ""
    return entity == query


@pytest.fixture(scope="module")
def sparse(data, tmp_path_factory) -> tuple[Path, Rrd]:
    """One actuator, no drift stage (no verdicts), no fit % and no replays."""
    channels, fits, _, _ = data
    channels = make_channels(("inlet",))
    fits = fits.filter(pl.col("actuator") == "inlet").with_columns(
        pl.lit(None, dtype=pl.Boolean).alias("drift_alarm"), pl.lit(None, dtype=pl.Float64).alias("fit_train_pct"),
        pl.lit(None, dtype=pl.Float64).alias("fit_valid_pct"))
    path = tmp_path_factory.mktemp("rrd") / "sparse.rrd"
    log_recording(RrdFile(path), channels, fits)
    return path, Rrd(path)


@pytest.mark.parametrize("which", ["thin", "sparse"])
def test_every_view_of_the_blueprint_shows_data(which, request):
    path, rrd = request.getfixturevalue(which)
    drawn = entities_with_data(rrd)
    views = blueprint_views(path)
    assert len(views) > 5
    empty = [(cls, origin) for cls, origin, queries, _ in views
             if not any(_matches(e, q) for e in drawn for q in queries)]
    assert not empty
    origins = {origin for _, origin, _, _ in views}
    if which == "sparse":
        assert "/inlet/fit" not in origins and "/inlet/drift" not in origins and "/exhaust/position" not in origins
    else:
        assert {"/inlet/fit", "/inlet/drift"} <= origins


def test_the_status_log_tells_what_happened_to_each_window(thin, data):
    _, rrd = thin
    _, fits, _, _ = data
    inlet = fits.filter(pl.col("actuator") == "inlet").sort("t_start_s")
    text = rrd.rows[P.text_log("inlet")].column("TextLog:text").to_pylist()
    text = [t[0] if isinstance(t, list) else t for t in text]
    for i, row in enumerate(inlet.iter_rows(named=True)):
        span = f"window {i} ({row['t_start_s']:g}–{row['t_end_s']:g} s): "
        [line] = [t for t in text if t.startswith(span) and "drift alarm" not in t]
        if row["status"] == "ok":
            assert line.startswith(span + f"identified; fit {row['fit_train_pct']:.0f} % training")
        else:
            assert line == span + row["status"]


def announced_port(process: subprocess.Popen, log: Path, pattern, timeout_s: float = 20.0) -> int:
    """The port ``process`` (a ``rerun`` started with ``--port 0``) says it listens on: no port
    chosen here that another program could take first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = pattern.search(log.read_text(errors="replace")) if log.exists() else None
        if found:
            return int(found[1])
        assert process.poll() is None, f"rerun exited: {log.read_text(errors='replace')[-500:]}"
        time.sleep(0.05)
    raise AssertionError("rerun did not say where it listens")


def streamed_duty(received: Path, actuator: str) -> np.ndarray:
    ticks = [c for c in RrdReader(received).stream() if c.entity_path == P.channels(actuator) and not c.is_static]
    return np.concatenate([c.to_record_batch().column(P.TICK).flatten().field("duty").to_numpy().astype(np.float64)
                           for c in ticks] or [np.empty(0)])


def arrived(received: Path, actuator: str) -> int:
    """Samples of ``actuator``'s duty in the file so far (0 while its last message is half written)."""
    try:
        return streamed_duty(received, actuator).size
    except RuntimeError as e:
        if "exceeds file size" in str(e) or "No such file" in str(e):
            return 0
        raise
    except ValueError as e:  # nothing of the recording written yet
        if "No recording store" in str(e):
            return 0
        raise


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_streaming_to_a_running_viewer(tmp_path, monkeypatch):
    received, log = tmp_path / "received.rrd", tmp_path / "server.log"
    channels = make_channels(("inlet",))
    sent = to_channel_bits(channels.actuators["inlet"]["duty"].to_numpy())
    # what the stream is given, in order: a live viewer plots the ticks only once it has a layout
    calls = []
    for method in ("send_blueprint", "send_columns"):
        original = getattr(rr.RecordingStream, method)

        def recorded(self, *args, _original=original, _method=method, **kwargs):
            calls.append((_method, args[0] if args and isinstance(args[0], str) else None))
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(rr.RecordingStream, method, recorded)
    with log.open("w") as out:
        server = subprocess.Popen([str(rerun_executable()), "--serve-grpc", "--bind", "127.0.0.1", "--port", "0",
                                   "--save", str(received)], stdout=out, stderr=subprocess.STDOUT)
    try:
        port = announced_port(server, log, view_module._GRPC_LISTENING)
        log_recording(LiveViewer(f"rerun+http://127.0.0.1:{port}/proxy"), channels)
        # the server writes what it received on its own time (and drops its queue when stopped):
        # wait for the last sample to arrive, however long that takes here
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and arrived(received, "inlet") < sent.size:
            time.sleep(0.1)
    finally:
        view_module._stop(server)
    reader = RrdReader(received)
    # each layout sent is a blueprint of its own: the first piece's, and the final one once the
    # server has written it
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) in (1, 2)
    assert np.array_equal(streamed_duty(received, "inlet"), sent)
    first_ticks = calls.index(("send_columns", P.channels("inlet")))
    assert calls[:first_ticks].count(("send_blueprint", None)) == 1 and calls[-1] == ("send_blueprint", None)


# -- the viewer -------------------------------------------------------------------------------

def test_view_without_a_display_points_to_serve(thin, monkeypatch):
    path, _ = thin
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(view_module.sys, "platform", "linux")

    def no_viewer(*args, **kwargs):
        raise AssertionError("a viewer was started")

    monkeypatch.setattr(view_module.subprocess, "Popen", no_viewer)
    err = io.StringIO()
    assert view(path, err=err) == 2
    assert "--serve" in err.getvalue() and "no display" in err.getvalue()


def test_view_runs_the_desktop_viewer_in_the_foreground(thin, monkeypatch):
    path, _ = thin
    started = a_viewer_that_has_ended(monkeypatch)
    assert view(path.parent) == 0
    assert started == [[str(rerun_executable()), "--bind", "127.0.0.1", str(path)]]


def test_view_of_a_path_without_an_rrd(tmp_path):
    err = io.StringIO()
    assert view(tmp_path, err=err) == 2 and "no .rrd file" in err.getvalue()
    (tmp_path / "x.txt").write_text("x")
    assert view(tmp_path / "x.txt", err=err) == 2
    with pytest.raises(UsageError, match="no such file"):
        find_rrd(tmp_path / "missing.rrd")


def test_find_rrd_in_a_nightly_output_folder(thin, tmp_path):
    path, _ = thin
    assert find_rrd(path.parent) == path
    assert find_rrd(path) == path
    (tmp_path / "a.rrd").touch()
    (tmp_path / "b.rrd").touch()
    with pytest.raises(UsageError, match="2 .rrd files"):
        find_rrd(tmp_path)


def listening_addresses(port: int) -> set[str]:
    """Local addresses listening on TCP ``port`` (Linux /proc/net/tcp*), as hex."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.rsplit(":", 1)
            if state == "0A" and int(hex_port, 16) == port:
                found.add(address)
    return found


def test_serve_listens_on_localhost_only_and_gives_the_url(thin):
    path, _ = thin
    assert web_command(path, 0)[1:7] == ["--serve-web", "--bind", "127.0.0.1", "--port", "0", "--web-viewer-port"]
    with serve_web(path, 0) as viewer:
        web, grpc = viewer.web_port, viewer.grpc_port
        assert viewer.url == (f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy")
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
            assert page.status == 200 and b"rerun" in page.read().lower()
        if Path("/proc/net/tcp").exists():
            assert listening_addresses(web) == {"0100007F"} and listening_addresses(grpc) == {"0100007F"}
        process = viewer.process
    assert process.poll() is not None  # stopped on leaving the block


def test_serve_refuses_a_taken_port_before_starting_anything(thin, monkeypatch):
    path, _ = thin
    monkeypatch.setattr(view_module.subprocess, "Popen", lambda *a, **k: pytest.fail("a viewer was started"))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        out, err = io.StringIO(), io.StringIO()
        assert view(path, serve=True, port=busy, out=out, err=err) == 2
    assert err.getvalue() == f"vctlog view: 127.0.0.1:{busy} is taken by another program; choose another port with --port\n"
    assert out.getvalue() == ""


def test_view_refuses_a_bad_port_or_host(thin):
    path, _ = thin
    err = io.StringIO()
    assert view(path, serve=True, port=70000, err=err) == 2 and "--port 70000: not a port number" in err.getvalue()
    err = io.StringIO()
    # TEST-NET-1: not an address of this machine
    assert view(path, serve=True, host="192.0.2.1", port=9, err=err) == 2
    assert err.getvalue().startswith("vctlog view: --host 192.0.2.1: cannot listen there")


def test_the_cli_takes_host_and_port():
    from vctlog.cli import build_parser

    args = build_parser().parse_args(["view", "x.rrd", "--serve"])
    assert (args.host, args.port) == ("127.0.0.1", None)
    args = build_parser().parse_args(["view", "x.rrd", "--serve", "--host", "::1", "--port", "8000"])
    assert (args.host, args.port) == ("::1", 8000)


def children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def serving(path: Path) -> tuple[subprocess.Popen, int, int]:
    """``vctlog view PATH --serve --port 0`` started as a user would, once it printed its URL:
    the process, the viewer's pid and the web port."""
    vctlog = subprocess.Popen([sys.executable, "-c", "import sys; from vctlog.cli import main; sys.exit(main())",
                               "view", str(path), "--serve", "--port", "0"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = vctlog.stdout.readline()
    assert line.startswith("serving "), vctlog.stderr.read()
    port = int(re.search(r"http://127\.0\.0\.1:(\d+)/", line)[1])
    [viewer] = children(vctlog.pid)
    return vctlog, viewer, port


def ended(pid: int, timeout_s: float) -> bool:
    """True once ``pid`` (not our child) has ended, waiting on its pidfd: an event, not a poll."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], timeout_s)[0])
    finally:
        os.close(fd)


linux_only = pytest.mark.skipif(not hasattr(os, "pidfd_open") or not Path("/proc/self/task").exists(),
                                reason="needs Linux (pidfd, /proc)")


@linux_only
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_signal_to_view_serve_stops_the_viewer_too(thin, sig):
    path, _ = thin
    vctlog, viewer, port = serving(path)
    try:
        vctlog.send_signal(sig)  # to vctlog alone, not its process group
        assert vctlog.wait(15) == 0
        # vctlog waited for the viewer to end: nothing listens any more
        assert ended(viewer, 0.0) and listening_addresses(port) == set()
        assert vctlog.stderr.read() == ""
    finally:
        if vctlog.poll() is None:
            vctlog.kill()
        if not ended(viewer, 0.0):
            os.kill(viewer, signal.SIGKILL)


@linux_only
def test_a_killed_view_serve_takes_the_viewer_with_it(thin):
    path, _ = thin
    vctlog, viewer, port = serving(path)
    try:
        vctlog.kill()
        vctlog.wait()
        assert ended(viewer, 15.0)
    finally:
        if not ended(viewer, 0.0):
            os.kill(viewer, signal.SIGKILL)


# -- plot helpers ----------------------------------------------------------------------------

def test_canvas_maps_the_data_box_onto_the_screen_box_with_y_up():
    c = Canvas((0.2, 0.8), (-300.0, 300.0))
    tr = c.transform()
    (sx, sy, _), (tx, ty, _) = tr.scale.as_arrow_array().to_pylist()[0], tr.translation.as_arrow_array().to_pylist()[0]
    corner = lambda x, y: (sx * x + tx, sy * y + ty)
    # the transform is float32: a few thousandths of a screen unit
    assert np.allclose(corner(0.2, 300.0), (0.0, 0.0), atol=1e-3)
    assert np.allclose(corner(0.8, -300.0), (WIDTH, HEIGHT), atol=1e-3)


def test_nice_ticks_and_thinning():
    assert list(nice_ticks(0.0, 100.0)) == [0, 20, 40, 60, 80, 100]
    assert list(nice_ticks(-0.93, 0.93)) == pytest.approx([-0.8, -0.6, -0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8])
    assert list(nice_ticks(-300.0, 300.0)) == [-300, -200, -100, 0, 100, 200, 300]
    assert list(nice_ticks(-25.0, 25.0)) == [-20, -10, 0, 10, 20]
    x = np.arange(10.0)
    # one run of the eight inner samples: its lowest and highest
    xs, ys = thinned(x, 2 * x, 4)
    assert list(xs) == [0, 1, 8, 9] and list(ys) == [0, 2, 16, 18]
    # runs of three, three and two: each run's extremes, a spike and a dip kept wherever they are
    y = np.array([0.0, 1, 9, 1, 1, -7, 1, 1, 1, 1, 0])
    xs, ys = thinned(np.arange(11.0), y, 8)
    assert list(xs) == [0, 1, 2, 4, 5, 7, 10] and list(ys) == [0, 1, 9, 1, -7, 1, 0]
    # with a gap, runs of four and three: each keeps its extremes and its first NaN, where the
    # line breaks
    y = np.array([0.0, np.nan, 5, np.nan, np.nan, np.nan, np.nan, 2, 0])
    xs, ys = thinned(np.arange(9.0), y, 8)
    assert list(xs) == [0, 1, 2, 5, 7, 8] and list(np.isnan(ys)) == [False, True, False, True, False, False]
    t = np.linspace(0.0, 100.0, 10_000)
    spiky = np.where(np.arange(t.size) % 997 == 13, 50.0, np.sin(t))
    xs, ys = thinned(t, spiky, 1000)
    assert len(xs) <= 1000 and np.count_nonzero(ys == 50.0) == np.count_nonzero(spiky == 50.0)
    assert thinned(x, x, None)[0] is x and thinned(x, x, 10)[0] is x
    with pytest.raises(ValueError, match="≥ 4"):
        thinned(x, x, 3)
    # a gap shorter than a run stays a gap: the line is not drawn across it
    gappy = np.sin(t)
    gappy[5000:5012] = np.nan
    xs, ys = thinned(t, gappy, 1000)
    assert len(xs) <= 1000 and np.isnan(ys).any()
    assert xs[np.isnan(ys)].min() >= t[5000] and xs[np.isnan(ys)].max() < t[5012]


def test_view_from_another_thread_leaves_the_signal_handlers_alone(thin, monkeypatch):
    # a caller embedding view() in a worker thread: no "signal only works in main thread"
    path, _ = thin
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(view_module.sys, "platform", "linux")
    errors, status = [], []
    before = signal.getsignal(signal.SIGTERM)

    def run():
        try:
            status.append(view(path, err=io.StringIO()))  # no display: returns 2 once inside
        except Exception as e:  # noqa: BLE001 - the test reports whatever escaped
            errors.append(e)

    worker = threading.Thread(target=run)
    worker.start()
    worker.join(30)
    assert errors == [] and status == [2] and signal.getsignal(signal.SIGTERM) is before
