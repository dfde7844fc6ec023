"""Speed of the channels file (vctlog.channels) on one synthetic hour of two actuators.

Prints messages/s of (a) the MCAP writer alone fed pre-encoded JSON bytes — the floor — and
(b) the whole write_channels path (checks, JSON encoding, time ordering, atomic write), and their
ratio (target: (b) within 2x of (a)); also the pure-Python mcap writer on a tenth of the messages
for reference, the read_channels time and the file size.
"""

from __future__ import annotations

import operator
import tempfile
import time
from collections import deque
from pathlib import Path

import foxglove
import numpy as np
import polars as pl
from foxglove.mcap import MCAPWriteOptions
from mcap.writer import CompressionType, Writer

from vctlog.channels import (
    _WRITE_OPTIONS,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    SCHEMA_FILES,
    TOPIC_CRANK,
    TOPIC_ENGINE,
    TOPIC_EXHAUST,
    TOPIC_INLET,
    message_schema,
    read_channels,
    write_channels,
)

HOUR_S = 3600.0
TICK_S = 0.01
CRANK_S = 0.02  # 180° at 1500 rpm
START_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


def synthetic_actuator(t: np.ndarray, rng: np.random.Generator, offset_deg: float) -> pl.DataFrame:
    """A Kalman-like state: smooth steps of the reference, followed with lag, readings every 20 ms."""
    reference = offset_deg + 20.0 * np.sign(np.sin(2 * np.pi * t / 8.0))
    position = reference + np.cumsum(rng.normal(0, 0.02, t.size))
    velocity = np.gradient(position, TICK_S)
    measured = position + rng.normal(0, 0.3, t.size)
    measured[1::2] = np.nan  # one crank event per two ticks
    measured[rng.random(t.size) < 0.01] = np.nan  # dropouts
    return pl.DataFrame(
        {
            "t_s": t,
            "position_deg": position,
            "velocity_deg_s": velocity,
            "velocity_std_deg_s": 0.5 + 0.1 * rng.random(t.size),
            "measured_deg": measured,
            "reference_deg": reference,
            "duty": np.clip(0.5 + 0.01 * velocity, 0.0, 1.0),
            "valid": rng.random(t.size) > 0.001,
        }
    ).with_columns(pl.col("measured_deg").fill_nan(None))


def synthetic_hour(seed: int = 0) -> tuple[dict[str, pl.DataFrame], pl.DataFrame, pl.DataFrame]:
    rng = np.random.default_rng(seed)
    t = np.arange(round(HOUR_S / TICK_S)) * TICK_S
    actuators = {"inlet": synthetic_actuator(t, rng, 20.0), "exhaust": synthetic_actuator(t, rng, -20.0)}
    rpm = 1500.0 + 200.0 * np.sin(2 * np.pi * t / 600.0)
    engine = pl.DataFrame(
        {
            "t_s": t,
            "engine_speed_rpm": rpm,
            "map_kpa": 60.0 + rng.normal(0, 0.5, t.size),
            "oil_temp_c": np.linspace(20.0, 95.0, t.size),
        }
    )
    tc = np.arange(round(HOUR_S / CRANK_S)) * CRANK_S
    ivo = np.interp(tc, t, actuators["inlet"]["position_deg"].to_numpy()) + rng.normal(0, 0.3, tc.size)
    evo = np.interp(tc, t, actuators["exhaust"]["position_deg"].to_numpy()) + rng.normal(0, 0.3, tc.size)
    ivo[rng.random(tc.size) < 0.01] = np.nan
    crank = pl.DataFrame(
        {
            "t_s": tc,
            "crank_deg": np.arange(tc.size) * 180.0,
            "engine_speed_rpm": np.interp(tc, t, rpm),
            "ivo_deg": ivo,
            "evo_deg": evo,
        }
    ).with_columns(pl.col("ivo_deg").fill_nan(None))
    return actuators, engine, crank


def pre_encoded(frames: dict[str, pl.DataFrame]) -> tuple[list[int], list[int], list[bytes]]:
    """Channel indexes, log times (ns) and JSON bytes of every message, in time order."""
    parts = [
        frame.select(
            pl.lit(i, pl.UInt8).alias("c"),
            ((pl.col("t_s") * 1e9).round().cast(pl.Int64) + START_NS).alias("t"),
            pl.struct(pl.all()).struct.json_encode().cast(pl.Binary).alias("d"),
        )
        for i, frame in enumerate(frames.values())
    ]
    merged = pl.concat(parts).sort("t", maintain_order=True)
    return merged["c"].to_list(), merged["t"].to_list(), merged["d"].to_list()


def floor_foxglove(
    path: Path, topics: list[str], messages: tuple[list[int], list[int], list[bytes]]
) -> float:
    """Seconds for the Rust MCAP writer (foxglove-sdk) to write pre-encoded messages.

    Same options and the same way of calling it as write_channels, so that the difference
    between the two is what write_channels adds: checks, encoding, ordering, fsync and rename.
    """
    t0 = time.perf_counter()
    context = foxglove.Context()
    with foxglove.open_mcap(path, context=context, writer_options=MCAPWriteOptions(**_WRITE_OPTIONS)):
        channels = []
        for topic in topics:
            s = message_schema(SCHEMA_FILES[topic])
            schema = foxglove.Schema(name=s.name, encoding=SCHEMA_ENCODING, data=s.data)
            channels.append(
                foxglove.Channel(topic, schema=schema, message_encoding=MESSAGE_ENCODING, context=context)
            )
        log = [c.base.log for c in channels]
        chans, times, datas = messages
        deque(map(operator.call, map(log.__getitem__, chans), datas, times), maxlen=0)
    return time.perf_counter() - t0


def floor_mcap_python(
    path: Path, topics: list[str], messages: tuple[list[int], list[int], list[bytes]]
) -> float:
    """Seconds for the pure-Python mcap writer (chunk and data CRCs on) to write pre-encoded messages."""
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        writer.start()
        ids = []
        for topic in topics:
            s = message_schema(SCHEMA_FILES[topic])
            ids.append(
                writer.register_channel(
                    topic, MESSAGE_ENCODING, writer.register_schema(s.name, SCHEMA_ENCODING, s.data)
                )
            )
        for c, t, d in zip(*messages, strict=True):
            writer.add_message(ids[c], t, d, t)
        writer.finish()
    return time.perf_counter() - t0


def main() -> None:
    actuators, engine, crank = synthetic_hour()
    frames = {
        TOPIC_INLET: actuators["inlet"],
        TOPIC_EXHAUST: actuators["exhaust"],
        TOPIC_ENGINE: engine,
        TOPIC_CRANK: crank,
    }
    topics = list(frames)
    messages = pre_encoded(frames)
    n = len(messages[0])
    metadata = {
        "source": "synthetic.mf4",
        "sha256": "0" * 64,
        "engine_id": "E1",
        "bench_id": "B1",
        "started_at": "2026-01-01T00:00:00+00:00",
        "estimator_settings": "{}",
    }
    print(
        f"one synthetic hour, two actuators: {n:,} messages "
        f"({sum(map(len, messages[2])) / 1e6:.0f} MB of JSON)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        floor_s = floor_foxglove(out / "floor.mcap", topics, messages)
        tenth = tuple(m[: n // 10] for m in messages)
        python_s = floor_mcap_python(out / "python.mcap", topics, tenth)
        del messages, tenth
        write_s = min(
            _timed(
                lambda: write_channels(
                    out / "channels.mcap",
                    actuators=actuators,
                    engine=engine,
                    crank=crank,
                    metadata=metadata,
                    start_ns=START_NS,
                )
            )
            for _ in range(2)
        )
        size_mb = (out / "channels.mcap").stat().st_size / 1e6
        read_s = min(_timed(lambda: read_channels(out / "channels.mcap")) for _ in range(2))
        back = read_channels(out / "channels.mcap")
        assert all(back.actuators[a].equals(actuators[a]) for a in actuators)
        assert back.engine.equals(engine) and back.crank.equals(crank)

    print(
        f"(a) floor, foxglove-sdk MCAP writer, pre-encoded bytes: {n / floor_s:>10,.0f} msg/s"
        f"  ({floor_s:.2f} s)"
    )
    print(
        f"    reference, mcap (pure Python) writer, pre-encoded:  {n // 10 / python_s:>10,.0f} msg/s  "
        f"(≈{python_s * 10:.1f} s for the hour)"
    )
    print(
        f"(b) write_channels, full path:                          {n / write_s:>10,.0f} msg/s"
        f"  ({write_s:.2f} s)"
    )
    print(f"    ratio (b)/(a) time: {write_s / floor_s:.2f}x  (target ≤ 2x)")
    print(f"    read_channels: {read_s:.2f} s  ({n / read_s:,.0f} msg/s), round trip exact")
    print(f"    file size: {size_mb:.1f} MB for one hour")


def _timed(run) -> float:
    t0 = time.perf_counter()
    run()
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
