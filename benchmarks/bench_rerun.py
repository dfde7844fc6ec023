"""Speed of the Rerun output (vctlog.viz) on one synthetic hour of two actuators.

Logs the hour's channels (10 ms ticks, crank events every 20 ms), its fits (the default
windows, 100 s every 50 s: 71 per actuator; 176 with the 20 s hop of figures before
2026-12-13), its replay table and replay traces (two controllers × two steps per window, and
the closed-loop replay over each window) to an ``.rrd`` with
:func:`vctlog.viz.log_recording`, and prints the time (target: ≤ 2 s), the file size and the
rows sent. Baselines in the same process: the same channels sent with one ``send_columns``
per series and nothing else (the floor for the time series), and 2 000 ticks of one series
logged with per-sample ``rr.log`` (extrapolated to the hour: what batching saves).

Sizes: the ``.rrd`` and ``replay_traces.parquet`` per recorded hour, as written now and as
before they were made compact (the channels at full float64 precision, an entity per series,
on both ``recording_time`` and ``wall_clock``; the traces' float32 at full precision: the
previous representation, restored here by :func:`previous_representation`), with the ratio;
and where the ``.rrd``'s bytes go, per group of entities and per column (:func:`rrd_breakdown`).

The first ``log_recording`` of a process also pays one-off imports (pyarrow loads pandas on its
first conversion, ~0.6 s here): it is printed on its own, then the best and the median of
``REPEAT`` more runs, and the floor's best of as many — the machine is shared, and the best run
is the one least disturbed by others.
"""

from __future__ import annotations

import collections
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from unittest import mock

import numpy as np
import polars as pl
import pyarrow as pa
import rerun as rr
import rerun.chunk as rrc

import vctlog.viz.inputs
import vctlog.viz.rerun_log
from vctlog import ACTUATORS
from vctlog.channels import Channels, open_channels, write_channels
from vctlog.control.replay import Trace, trace_frame
from vctlog.identify import IdentifySettings
from vctlog.model import ActuatorModel, StaticMap
from vctlog.viz import LogSettings, RrdFile, log_recording, paths
from vctlog.viz.columns import Times, send_measurements, send_scalars
from vctlog.viz.inputs import significant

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

    def trace(key: tuple, t: np.ndarray, reference: np.ndarray, position: np.ndarray, duty: np.ndarray) -> Trace:
        # what the replay stage writes: single precision, position and duty to TRACE_BITS
        # (read now: previous_representation changes it)
        bits = vctlog.viz.inputs.TRACE_BITS
        single = np.float32
        return Trace(key, (np.asarray(t, single), np.asarray(reference, single),
                           significant(position, bits).astype(single), significant(duty, bits).astype(single)))

    traces = [trace((a, s, c, "model", st), steps, np.full(steps.size, st), np.sign(st) * response,
                    0.5 + 0.1 * np.exp(-steps / 0.2))
              for a, s, c, st in keys]
    for a, frame in frames.items():
        for s in starts:
            w = frame.filter((pl.col("t_s") >= s) & (pl.col("t_s") < s + WINDOW_S))
            traces.append(trace((a, s, "bench_pi", "model", np.nan), w["t_s"].to_numpy() - s,
                                *(w[c].to_numpy() for c in ("reference_deg", "position_deg", "duty"))))
    metrics = [{"recording": "hour", "actuator": a, "t_start_s": s, "controller": c, "plant": "model",
                "step_deg": st, "overshoot_pct": 2.0, "settling_s": 0.6, "settling_1deg_s": 0.5, "rise_s": 0.3,
                "gm_db": 10.0, "pm_deg": 60.0}
               for a, s, c, st in keys]
    return channels, fits, pl.DataFrame(metrics), trace_frame(traces)


def previous_channels(stream: rr.RecordingStream, style: object, runs: object, a: str, channels: Channels,
                      settings: LogSettings) -> None:
    """A piece of an actuator's channels as ``log_recording`` wrote them before they were made
    compact: an entity per series, every tick, at full precision, on ``wall_clock`` too."""
    frame, r = channels.actuators[a], vctlog.viz.rerun_log
    ticks = Times(frame["t_s"].to_numpy(), channels.start_ns)
    band = f" ±{settings.band_sigmas:g}σ"
    crank = channels.crank.select("t_s", pl.col(f"{ACTUATORS[a]}_deg").alias("v")).drop_nulls()
    if crank.height:
        stream.log(paths.position(a, "measured"), rr.SeriesPoints(names="crank-event reading"), static=True)
        send_scalars(stream, paths.position(a, "measured"), Times(crank["t_s"].to_numpy(), channels.start_ns),
                     crank["v"].to_numpy())
    for path, name, column, std, unit in (
        (paths.position(a, "kalman"), "Kalman", "position_deg", "position_std_deg", "deg"),
        (f"/{a}/velocity/kalman", "Kalman", "velocity_deg_s", "velocity_std_deg_s", "deg/s"),
    ):
        stream.log(path, rr.Measurements.from_fields(names=[name + band], colors=[r.KALMAN], units=[unit]),
                   static=True)
        send_measurements(stream, path, ticks, frame[column].to_numpy(), frame[std].to_numpy(), settings.band_sigmas)
    for path, name, column in ((paths.position(a, "reference"), "reference", "reference_deg"),
                               (f"/{a}/duty", "duty", "duty")):
        stream.log(path, rr.SeriesLines(names=name), static=True)
        send_scalars(stream, path, ticks, frame[column].to_numpy())


@contextmanager
def previous_representation() -> Iterator[None]:
    """The channels and traces as written before they were made compact: the engine's at full
    precision on ``wall_clock`` too, the actuators' as :func:`previous_channels`, the traces'
    float32 at full precision."""
    def times(t_s: np.ndarray, start_ns: int, window: np.ndarray | None = None) -> Times:
        return Times(t_s, start_ns or START_NS, window)

    with (mock.patch.object(vctlog.viz.rerun_log, "CHANNEL_BITS", None),
          mock.patch.object(vctlog.viz.rerun_log, "Times", times),
          mock.patch.object(vctlog.viz.rerun_log, "_log_channels", previous_channels),
          mock.patch.object(vctlog.viz.inputs, "TRACE_BITS", 24)):  # float32 keeps 24
        yield


def rrd_breakdown(path: Path) -> tuple[list[tuple[str, float]], list[tuple[str, float]]]:
    """Where an ``.rrd``'s bytes go: MB per group of entities (each group's chunks written
    alone, less an empty file) and MB per column kind, LZ4-compressed as the file compresses them."""
    chunks = list(rrc.RrdReader(path).stream().to_chunks())
    frames_of_hour = ("inlet", "exhaust")

    def group(entity: str) -> str:
        """The actuators' entities together, as ``/<a>/…``, two levels deep (three under the
        position and the window plots, which hold several series)."""
        first, *rest = entity.strip("/").split("/")
        if first not in frames_of_hour or not rest:
            return f"/{first}" + ("/*" if rest else "")
        return "/".join(["", "<a>", *rest[: 2 if rest[0] in ("position", "model") else 1]])

    by_group = collections.defaultdict(list)
    for c in chunks:
        by_group[group(c.entity_path)].append(c)
    with tempfile.TemporaryDirectory() as tmp:
        def size(cs: list) -> int:
            out = Path(tmp) / "part.rrd"
            rrc.ChunkStore.from_chunks(cs).write_rrd(out, application_id="bench", recording_id="part")
            return out.stat().st_size
        empty = size([])
        groups = sorted(((g, (size(cs) - empty) / 1e6) for g, cs in by_group.items()), key=lambda x: -x[1])
    columns: dict[str, float] = collections.Counter()
    for c in chunks:
        batch = c.to_record_batch()
        kind = "hour-long" if c.num_rows > 10_000 else "other"
        for field, column in zip(batch.schema, batch.columns, strict=True):
            for i, b in enumerate(column.buffers()):
                if b is not None and b.size:
                    # a component is a list per row: its offsets (0, 1, 2, … for one value a
                    # row) are a cost of their own, and one LZ4 cannot shrink
                    part = " offsets" if i == 1 and pa.types.is_list(field.type) else ""
                    columns[f"{kind} {field.name}{part}"] += len(pa.compress(b, codec="lz4", asbytes=True)) / 1e6
    return groups, sorted(columns.items(), key=lambda x: -x[1])


def sizes(tmp: Path, channels: Channels, fits: pl.DataFrame, replay: pl.DataFrame, traces: pl.DataFrame,
          name: str) -> tuple[Path, float, float]:
    """The ``.rrd`` and the traces' Parquet file, written as the rerun and replay stages do; MB of each."""
    rrd, parquet = tmp / f"{name}.rrd", tmp / f"{name}_traces.parquet"
    log_recording(RrdFile(rrd), channels, fits, replay, traces, name="hour")
    traces.write_parquet(parquet)
    return rrd, rrd.stat().st_size / 1e6, parquet.stat().st_size / 1e6


def print_sizes(tmp: Path, channels: Channels, fits: pl.DataFrame, replay: pl.DataFrame) -> None:
    hours = HOUR_S / 3600.0
    with previous_representation():
        _, old_rrd, old_traces = sizes(tmp, channels, fits, replay, synthetic_hour()[3], "previous")
    rrd, new_rrd, new_traces = sizes(tmp, channels, fits, replay, synthetic_hour()[3], "now")
    print(f"sizes per recorded hour: .rrd {old_rrd / hours:.1f} → {new_rrd / hours:.1f} MB "
          f"({old_rrd / new_rrd:.2f}× smaller); replay_traces.parquet {old_traces / hours:.1f} → "
          f"{new_traces / hours:.1f} MB ({old_traces / new_traces:.2f}× smaller)")
    groups, columns = rrd_breakdown(rrd)
    print("  .rrd by entity group (MB): " + ", ".join(f"{g} {mb:.1f}" for g, mb in groups if mb >= 0.05))
    print("  .rrd by column (MB, LZ4): " + ", ".join(f"{c} {mb:.1f}" for c, mb in columns if mb >= 0.05))
    # as the rerun stage writes it: beside the recording's channels file, which keeps the series
    write_channels(tmp / "channels.mcap", actuators=channels.actuators, engine=channels.engine,
                   crank=channels.crank, metadata=channels.metadata, start_ns=channels.start_ns)
    beside = tmp / "beside.rrd"
    log_recording(RrdFile(beside), open_channels(tmp / "channels.mcap"), fits, replay, synthetic_hour()[3],
                  name="hour", channels_file="channels.mcap")
    print(f"  beside its channels file, which keeps the channels' series: {beside.stat().st_size / 1e6 / hours:.1f} MB "
          f"per recorded hour ({new_rrd / (beside.stat().st_size / 1e6):.2f}× smaller than holding them)")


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
        print_sizes(Path(tmp), channels, fits, replay)


if __name__ == "__main__":
    main()
