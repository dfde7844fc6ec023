"""Speed of the Rerun output (vctlog.viz) on one synthetic hour of two actuators.

Logs the hour's channels (10 ms ticks, crank events every 20 ms), its fits (the default
windows, 100 s every 50 s: 71 per actuator; 176 with the 20 s hop of figures before
2026-12-13), its replay table and replay traces (two controllers × two steps per window, and
the closed-loop replay over each window) to an ``.rrd`` with
:func:`vctlog.viz.log_recording`, and prints the time (target: ≤ 2 s), the file size and the
rows sent. Baselines in the same process: the same channels sent with one ``send_columns``
per series and nothing else (the floor for the time series), and 2 000 ticks of one series
logged with per-sample ``rr.log`` (extrapolated to the hour: what batching saves).

The first ``log_recording`` of a process also pays one-off imports (pyarrow loads pandas on its
first conversion, ~0.6 s here): it is printed on its own, then the best and the median of
``REPEAT`` more runs, and the floor's best of as many — the machine is shared, and the best run
is the one least disturbed by others.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import polars as pl
import rerun as rr

from vctlog.channels import Channels
from vctlog.identify import IdentifySettings
from vctlog.model import ActuatorModel, StaticMap
from vctlog.viz import LogSettings, RrdFile, log_recording
from vctlog.viz.columns import Times, send_scalars

HOUR_S = 3600.0
TICK_S = 0.01
CRANK_S = 0.02
WINDOW_S, HOP_S = IdentifySettings().window_s, IdentifySettings().hop_s
REPEAT = 3
START_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z
TRUE = {"u0": 0.5, "a1": 900.0, "a2": -400.0, "b1": 800.0, "b2": 300.0, "u_lo": 0.2, "u_hi": 0.8,
        "M": 0.05, "td_s": 0.03}
MAP = ("u0", "a1", "a2", "b1", "b2", "u_lo", "u_hi")


def plant() -> ActuatorModel:
    return ActuatorModel(StaticMap(*(TRUE[k] for k in MAP)), TRUE["M"], round(TRUE["td_s"] / TICK_S))


def actuator_frame(t: np.ndarray, rng: np.random.Generator, offset: float) -> pl.DataFrame:
    """Open-loop steps of the duty through the plant (vectorised: a closed loop would need a
    Python loop per tick); the reference follows the position, as a tracking loop would."""
    m = plant()
    duty = TRUE["u0"] + 0.03 * np.sign(np.sin(2 * np.pi * t / 8.0 + offset)) + rng.normal(0, 0.002, t.size)
    v = m.simulate_velocity(duty)
    y = m.simulate_position(duty) + offset
    return pl.DataFrame({
        "t_s": t, "position_deg": y + rng.normal(0, 0.05, t.size), "position_std_deg": np.full(t.size, 0.1),
        "velocity_deg_s": v + rng.normal(0, 2.0, t.size), "velocity_std_deg_s": np.full(t.size, 2.0),
        "measured_deg": np.where(np.arange(t.size) % 2 == 0, y, np.nan), "reference_deg": np.round(y, 0),
        "duty": duty, "valid": np.ones(t.size, dtype=bool),
    }).with_columns(pl.col("measured_deg").fill_nan(None))


def synthetic_hour(seed: int = 0) -> tuple[Channels, pl.DataFrame, pl.DataFrame, pl.DataFrame]:
    rng = np.random.default_rng(seed)
    t = np.arange(round(HOUR_S / TICK_S)) * TICK_S
    frames = {"inlet": actuator_frame(t, rng, 20.0), "exhaust": actuator_frame(t, rng, -20.0)}
    tc = np.arange(round(HOUR_S / CRANK_S)) * CRANK_S
    crank = pl.DataFrame({
        "t_s": tc, "crank_deg": np.arange(tc.size) * 180.0, "engine_speed_rpm": np.full(tc.size, 1500.0),
        "ivo_deg": np.interp(tc, t, frames["inlet"]["position_deg"].to_numpy()),
        "evo_deg": np.interp(tc, t, frames["exhaust"]["position_deg"].to_numpy()),
    })
    engine = pl.DataFrame({"t_s": t, "engine_speed_rpm": 1500.0 + 200.0 * np.sin(t / 100.0),
                           "map_kpa": 60.0 + rng.normal(0, 0.5, t.size), "oil_temp_c": np.linspace(20.0, 95.0, t.size)})
    metadata = {"source": "hour.mf4", "sha256": "0" * 64, "engine_id": "E1", "bench_id": "B1",
                "started_at": "2026-01-01T00:00:00+00:00", "estimator_settings": "{}"}
    channels = Channels(frames, engine, crank, metadata, START_NS)

    starts = np.arange(0.0, HOUR_S - WINDOW_S + 1e-9, HOP_S)
    fits = pl.DataFrame([
        {"recording": "hour", "engine_id": "E1", "actuator": a, "t_start_s": s, "t_end_s": s + WINDOW_S,
         "oil_temp_c": 20.0 + 75.0 * (s + WINDOW_S / 2) / HOUR_S, **TRUE, "b": 1.0,
         **{f"{k}_std": 0.02 * abs(v) for k, v in TRUE.items()}, "fit_train_pct": 90.0, "fit_valid_pct": 85.0,
         "status": "ok", "method": "direct", "drift_alarm": False, "drift_params": ""}
        for a in frames for s in starts
    ])
    steps = np.arange(150) * TICK_S
    response = 20.0 * (1.0 - np.exp(-steps / 0.2))
    keys = [(a, s, c, st) for a in frames for s in starts for c in ("pid", "nli_pid") for st in (20.0, -20.0)]
    n = steps.size
    traces = pl.DataFrame({
        "actuator": np.repeat([k[0] for k in keys], n), "t_start_s": np.repeat([k[1] for k in keys], n),
        "controller": np.repeat([k[2] for k in keys], n), "plant": "model",
        "step_deg": np.repeat([k[3] for k in keys], n), "t_s": np.tile(steps, len(keys)),
        "reference_deg": np.repeat([k[3] for k in keys], n),
        "position_deg": np.concatenate([np.sign(k[3]) * response for k in keys]),
        "duty": np.tile(0.5 + 0.1 * np.exp(-steps / 0.2), len(keys)),
    })
    closed = [frames[a].filter((pl.col("t_s") >= s) & (pl.col("t_s") < s + WINDOW_S))
              .select(pl.lit(a).alias("actuator"), pl.lit(s).alias("t_start_s"), pl.lit("bench_pi").alias("controller"),
                      pl.lit("model").alias("plant"), pl.lit(None, pl.Float64).alias("step_deg"),
                      (pl.col("t_s") - s).alias("t_s"), "reference_deg", "position_deg", "duty")
              for a in frames for s in starts]
    traces = pl.concat([traces, *closed], how="vertical_relaxed")
    metrics = [{"recording": "hour", "actuator": a, "t_start_s": s, "controller": c, "plant": "model",
                "step_deg": st, "overshoot_pct": 2.0, "settling_s": 0.6, "settling_1deg_s": 0.5, "rise_s": 0.3,
                "gm_db": 10.0, "pm_deg": 60.0}
               for a, s, c, st in keys]
    return channels, fits, pl.DataFrame(metrics), traces


def floor_series(path: Path, channels: Channels) -> tuple[float, int]:
    """Seconds to send the same channel columns, one ``send_columns`` per series, and rows sent."""
    t0 = time.perf_counter()
    stream = rr.RecordingStream("vctlog-bench", recording_id="floor")
    stream.save(path)
    rows = 0
    for a, frame in channels.actuators.items():
        times = Times(frame["t_s"].to_numpy(), channels.start_ns)
        for column in ("position_deg", "reference_deg", "velocity_deg_s", "duty", "position_std_deg",
                       "velocity_std_deg_s"):
            send_scalars(stream, f"/{a}/{column}", times, frame[column].to_numpy())
            rows += frame.height
    times = Times(channels.engine["t_s"].to_numpy(), channels.start_ns)
    for column in ("engine_speed_rpm", "map_kpa", "oil_temp_c"):
        send_scalars(stream, f"/engine/{column}", times, channels.engine[column].to_numpy())
        rows += channels.engine.height
    stream.flush()
    stream.disconnect()
    return time.perf_counter() - t0, rows


def per_sample(path: Path, channels: Channels, n: int = 2000) -> float:
    """Seconds per tick for one series logged with ``rr.log`` per sample."""
    stream = rr.RecordingStream("vctlog-bench", recording_id="per-sample")
    stream.save(path)
    frame = channels.actuators["inlet"]
    t0 = time.perf_counter()
    for t, y in zip(frame["t_s"][:n].to_list(), frame["position_deg"][:n].to_list(), strict=True):
        stream.set_time("recording_time", duration=t)
        stream.log("/inlet/position", rr.Scalars(y))
    stream.flush()
    stream.disconnect()
    return (time.perf_counter() - t0) / n


def main() -> None:
    t0 = time.perf_counter()
    channels, fits, replay, traces = synthetic_hour()
    print(f"synthetic hour: {channels.actuators['inlet'].height} ticks × 2 actuators, {fits.height} windows, "
          f"{traces.height} replay-trace samples (built in {time.perf_counter() - t0:.1f} s)")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "hour.rrd"
        runs, cpu = [], []
        for _ in range(REPEAT + 1):
            t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
            log_recording(RrdFile(out), channels, fits, replay, traces, name="hour", settings=LogSettings())
            runs.append(time.perf_counter() - t0)
            cpu.append((time.process_time() - c0, time.thread_time() - m0))
        best = min(runs[1:])
        print(f"log_recording, first in process: {runs[0]:.2f} s; then best {best:.2f} s, median "
              f"{float(np.median(runs[1:])):.2f} s of {REPEAT} (target ≤ 2 s); {out.stat().st_size / 1e6:.0f} MB")
        process, main_thread = cpu[1 + runs[1:].index(best)]
        print(f"  CPU time of that run: {process:.2f} s in all threads (the SDK encodes and writes on its own), "
              f"{main_thread:.2f} s in the calling thread — independent of what else the machine runs")
        floors = [floor_series(Path(tmp) / "floor.rrd", channels) for _ in range(REPEAT)]
        floor, rows = min(floors)
        print(f"floor: the {rows / 1e6:.1f} M channel rows alone, one send_columns per series: best {floor:.2f} s "
              f"→ log_recording / floor = {best / floor:.2f}")
        one = per_sample(Path(tmp) / "per_sample.rrd", channels)
        hour = one * rows
        print(f"per-sample rr.log: {one * 1e6:.0f} µs a row → {hour:.0f} s for those rows, "
              f"{hour / floor:.0f}× the columns")


if __name__ == "__main__":
    main()
