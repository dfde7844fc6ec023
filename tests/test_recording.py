"""Bench recordings: round trips of every form, every bad case refused with its reason, lookup."""

from __future__ import annotations

import gc
import hashlib
import json
import re
import struct
import sys
import tempfile
from dataclasses import replace
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from asammdf import MDF, Signal
from polars.testing import assert_frame_equal

from vctlog.errors import BadRecording, UsageError
from vctlog.recording import (
    Recording,
    RecordingMeta,
    StoredFrame,
    ValidationSettings,
    find_recordings,
    recording_sha256,
    resolve_recording,
    write_recording,
    writing,
)
from vctlog.recording import read_recording, reading, stored, tables, validate


@pytest.fixture(autouse=True, params=["in memory", "stored"])
def both_ways(request, tmp_path, monkeypatch):
    """Every test here reads both ways: in memory, and with the rasters kept on disk (a Parquet
    pair then read a column at a time from its files), whose frames must be the same."""
    if request.param == "in memory":
        return
    in_memory = read_recording

    def read_stored(path, *args, **kwargs):
        rec = in_memory(path, *args, store=tempfile.mkdtemp(dir=tmp_path), **kwargs)
        assert isinstance(rec.crank, StoredFrame) and isinstance(rec.ctrl, StoredFrame)
        return replace(rec, crank=rec.crank.to_frame(), ctrl=rec.ctrl.to_frame())

    monkeypatch.setitem(globals(), "read_recording", read_stored)

FORMS = ("mf4", "parquet", "csv")
STARTED = datetime(2024, 5, 1, 8, 30, 12, 345678, tzinfo=timezone(timedelta(hours=5, minutes=30)))
CRANK_DT = 0.02  # 180° at 1500 rpm
CTRL_DT = 0.01


def synthetic(
    duration_s: float = 10.0,
    actuators: tuple[str, ...] = ("ivo", "evo"),
    engine_id: str | None = "EA888 #3 & <spare>",
    bench_id: str | None = "Prüfstand 7",
    started_at: datetime | None = STARTED,
) -> Recording:
    """A plausible recording: crank events every 20 ms at 1500 rpm, ctrl ticks every 10 ms.

    Each cam follows a reference stepping between two timings every 2 s, through a 50 ms lag
    driven by a duty around its 0.5 null.
    """
    tc = np.arange(round(duration_s / CRANK_DT)) * CRANK_DT
    tt = np.arange(round(duration_s / CTRL_DT)) * CTRL_DT
    crank: dict[str, np.ndarray] = {
        "time_s": tc,
        "crank_deg": 180.0 * np.arange(tc.size) + 720.0,
        "engine_speed_rpm": 1500.0 + 5.0 * np.sin(2 * np.pi * 0.3 * tc),
    }
    refs, duties = {}, {}
    for k, p in enumerate(actuators):
        ref = np.where((tt // 2.0) % 2 == 0, 10.0 + 5 * k, 40.0 + 5 * k)
        pos = np.empty_like(ref)
        pos[0] = ref[0]
        for i in range(1, tt.size):
            pos[i] = pos[i - 1] + (ref[i - 1] - pos[i - 1]) * CTRL_DT / 0.05
        refs[f"{p}_ref_deg"] = ref
        duties[f"{p}_duty"] = np.clip(0.5 + 0.01 * (ref - pos), 0.0, 1.0)
        crank[f"{p}_deg"] = np.interp(tc, tt, pos) + 0.1 * np.sin(7.0 * tc)
    ctrl = {
        "time_s": tt,
        **refs,
        **duties,
        "map_kpa": 95.0 + 2.0 * np.sin(tt),
        "oil_temp_c": 80.0 + 0.5 * tt,
    }
    meta = RecordingMeta(
        source=Path("synthetic"),
        sha256="",
        engine_id=engine_id,
        bench_id=bench_id,
        started_at=started_at,
    )
    return Recording(
        crank=pl.DataFrame(crank).with_columns(bridged=pl.lit(False)),
        ctrl=pl.DataFrame(ctrl).with_columns(bridged=pl.lit(False)),
        meta=meta,
    )


def with_frames(
    rec: Recording, crank: pl.DataFrame | None = None, ctrl: pl.DataFrame | None = None
):
    return Recording(
        crank=rec.crank if crank is None else crank,
        ctrl=rec.ctrl if ctrl is None else ctrl,
        meta=rec.meta,
    )


def with_values(
    frame: pl.DataFrame, column: str, rows: slice | list[int], value: float
) -> pl.DataFrame:
    x = frame[column].to_numpy().copy()
    x[rows] = value
    return frame.with_columns(pl.Series(column, x))


def write_mdf_groups(path: Path, groups: list[list[Signal]]) -> Path:
    """An MDF4 file with the given channel groups (each sharing its first signal's time master)."""
    mdf = MDF(version="4.10")
    for signals in groups:
        mdf.append(signals, common_timebase=True)
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def signals_of(frame: pl.DataFrame, units: dict[str, str] | None = None) -> list[Signal]:
    units = units or {}
    t = frame["time_s"].to_numpy()
    return [
        Signal(
            frame[c].to_numpy(), t, name=c, unit=units.get(c, "deg" if c.endswith("_deg") else "")
        )
        for c in frame.columns
        if c not in ("time_s", "bridged")
    ]


def bad_reason(path: Path) -> BadRecording:
    with pytest.raises(BadRecording) as info:
        read_recording(path)
    return info.value


# ---------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("fmt", FORMS)
def test_round_trip_keeps_values_and_metadata(tmp_path, fmt):
    rec = synthetic()
    written = write_recording(rec, tmp_path / "steps_001", fmt)
    got = read_recording(written[0])

    assert_frame_equal(got.crank, rec.crank, check_exact=False, rel_tol=1e-12)
    assert_frame_equal(got.ctrl, rec.ctrl, check_exact=False, rel_tol=1e-12)
    assert got.meta.engine_id == rec.meta.engine_id
    assert got.meta.bench_id == rec.meta.bench_id
    assert got.meta.started_at == STARTED
    assert got.meta.started_at.utcoffset() == timedelta(hours=5, minutes=30)
    assert got.meta.started_at.microsecond == 345678
    assert got.meta.source == written[0]
    assert got.meta.stem == "steps_001"
    assert got.meta.sha256 == recording_sha256(written[0])
    assert got.notes == ()
    assert got.actuators == ("inlet", "exhaust")


CONTRACT_CRANK = ["time_s", "crank_deg", "engine_speed_rpm", "ivo_deg", "evo_deg", "bridged"]
CONTRACT_CTRL = ["time_s", "ivo_ref_deg", "evo_ref_deg", "ivo_duty", "evo_duty", "map_kpa",
                 "oil_temp_c", "bridged"]


@pytest.mark.parametrize("fmt", FORMS)
def test_frames_come_in_contract_order_and_float64_whatever_the_file_holds(tmp_path, fmt):
    """A file with its columns in another order and stored as float32 / integers: the frames
    still have the contract's columns, in its order, as Float64, with the file's values."""
    rec = synthetic()
    crank = rec.crank.drop("bridged").select(list(reversed(CONTRACT_CRANK[:-1])))
    crank = crank.with_columns(pl.col("crank_deg").cast(pl.Int64), pl.col("ivo_deg").cast(pl.Float32))
    ctrl = rec.ctrl.drop("bridged").select(["oil_temp_c", "time_s", "evo_duty", "map_kpa",
                                            "ivo_ref_deg", "ivo_duty", "evo_ref_deg"])
    ctrl = ctrl.with_columns(pl.col("map_kpa").cast(pl.Float32), pl.col("ivo_ref_deg").cast(pl.Int32))
    if fmt == "mf4":
        path = write_mdf_groups(tmp_path / "r.mf4", [signals_of(crank, {"engine_speed_rpm": "rpm"}),
                                                      signals_of(ctrl, {"map_kpa": "kPa"})])
    else:
        for raster, frame in (("crank", crank), ("ctrl", ctrl)):
            target = tmp_path / f"r.{raster}.{fmt}"
            frame.write_parquet(target) if fmt == "parquet" else frame.write_csv(target)
        path = tmp_path / f"r.crank.{fmt}"
    got = read_recording(path)
    assert got.crank.columns == CONTRACT_CRANK and got.ctrl.columns == CONTRACT_CTRL
    for frame in (got.crank, got.ctrl):
        assert frame.schema["bridged"] == pl.Boolean and not frame["bridged"].any()
        assert all(dtype == pl.Float64 for name, dtype in frame.schema.items() if name != "bridged")
    for mine, stored in ((got.crank, crank), (got.ctrl, ctrl)):
        for name in stored.columns:
            # what the file holds, to its own precision (float32, which CSV writes in its
            # shortest decimal form: 2**-24 relative)
            rtol = 2**-24 if stored.schema[name] == pl.Float32 else 1e-12
            np.testing.assert_allclose(mine[name].to_numpy(), stored[name].cast(pl.Float64).to_numpy(),
                                       rtol=rtol, err_msg=name)
    # and that is the truth, to the precision it was stored at
    np.testing.assert_allclose(got.ctrl["map_kpa"].to_numpy(), rec.ctrl["map_kpa"].to_numpy(), rtol=2**-23)
    np.testing.assert_allclose(got.crank["crank_deg"].to_numpy(), rec.crank["crank_deg"].to_numpy(), rtol=1e-15)


@pytest.mark.parametrize("fmt", FORMS)
def test_one_actuator_recording_round_trips(tmp_path, fmt):
    rec = synthetic(actuators=("evo",))
    got = read_recording(write_recording(rec, tmp_path / "exhaust_only", fmt)[0])
    assert got.actuators == ("exhaust",)
    assert "ivo_deg" not in got.crank.columns and "ivo_duty" not in got.ctrl.columns
    assert_frame_equal(got.crank, rec.crank, check_exact=False, rel_tol=1e-12)
    assert_frame_equal(got.ctrl, rec.ctrl, check_exact=False, rel_tol=1e-12)


@pytest.mark.parametrize("fmt", FORMS)
def test_recording_without_metadata_round_trips_as_unknown(tmp_path, fmt):
    stem = tmp_path / "anon"
    if fmt != "mf4":
        Path(f"{stem}.meta.json").write_text('{"engine_id": "stale"}')
    written = write_recording(synthetic(engine_id=None, bench_id=None, started_at=None), stem, fmt)
    got = read_recording(written[0])
    assert (got.meta.engine_id, got.meta.bench_id, got.meta.started_at) == (None, None, None)
    assert not Path(f"{stem}.meta.json").exists()
    assert len(written) == (1 if fmt == "mf4" else 2)


def test_percent_duty_in_mdf4_is_converted_to_a_fraction(tmp_path):
    rec = synthetic()
    path = write_recording(rec, tmp_path / "pct", "mf4", duty_unit="%")[0]
    with MDF(path) as mdf:
        stored = mdf.get("ivo_duty")
        assert stored.unit == "%"
        np.testing.assert_allclose(stored.samples, 100 * rec.ctrl["ivo_duty"].to_numpy())
    got = read_recording(path)
    np.testing.assert_allclose(
        got.ctrl["ivo_duty"].to_numpy(), rec.ctrl["ivo_duty"].to_numpy(), rtol=1e-12
    )
    np.testing.assert_allclose(
        got.ctrl["evo_duty"].to_numpy(), rec.ctrl["evo_duty"].to_numpy(), rtol=1e-12
    )
    assert any("ivo_duty converted from %" in n for n in got.notes)


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_percent_duty_cannot_be_written_to_unitless_forms(tmp_path, fmt):
    with pytest.raises(ValueError, match="fraction"):
        write_recording(synthetic(), tmp_path / "x", fmt, duty_unit="%")
    assert list(tmp_path.iterdir()) == []


def test_unitless_mdf4_duty_within_0_1_is_read_as_a_fraction(tmp_path):
    rec = synthetic()
    path = write_mdf_groups(
        tmp_path / "nounit.mf4", [signals_of(rec.crank), signals_of(rec.ctrl, {"map_kpa": "kPa"})]
    )
    got = read_recording(path)
    assert_frame_equal(got.ctrl, rec.ctrl, check_exact=False, rel_tol=1e-12)


# --------------------------------------------------------------------------- damaged MDF4 files


def test_truncated_mdf4_is_unreadable_at_every_cut(tmp_path, monkeypatch):
    data = write_recording(synthetic(2.0), tmp_path / "whole", "mf4")[0].read_bytes()
    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)
    cuts = sorted(
        {
            0,
            1,
            63,
            64,
            100,
            *range(0, len(data), len(data) // 40),
            *range(len(data) - 40, len(data)),
        }
    )
    for cut in cuts:
        path = tmp_path / "cut.mf4"
        path.write_bytes(data[:cut])
        err = bad_reason(path)
        assert err.path == path and "cut.mf4" in str(err)
        assert err.reason.startswith("unreadable MDF4"), (cut, err.reason)
    gc.collect()
    assert unraisable == []  # no "Exception ignored" noise from asammdf's half-built objects


def in_plausible_ranges(rec: Recording) -> bool:
    """Independent statement of what a reader may return: increasing time, sane values."""
    crank, ctrl = rec.crank, rec.ctrl
    ok = bool(
        (np.diff(crank["time_s"].to_numpy()) > 0).all()
        and (np.diff(ctrl["time_s"].to_numpy()) > 0).all()
    )
    steps = np.diff(crank["crank_deg"].to_numpy()) / 180.0
    ok &= bool(
        (np.abs(steps - np.rint(steps)) * 180.0 <= 10.0).all() and (np.rint(steps) >= 1).all()
    )
    limits = {
        "engine_speed_rpm": (100, 10000),
        "ivo_deg": (-100, 200),
        "evo_deg": (-100, 200),
        "ivo_ref_deg": (-100, 200),
        "evo_ref_deg": (-100, 200),
        "ivo_duty": (0, 1),
        "evo_duty": (0, 1),
        "map_kpa": (0, 400),
        "oil_temp_c": (-50, 200),
    }
    for frame in (crank, ctrl):
        for name, (lo, hi) in limits.items():
            if name in frame.columns:
                ok &= bool(frame[name].drop_nulls().is_between(lo, hi).all())
    return ok


def test_corrupted_mdf4_bytes_are_read_identically_or_refused(tmp_path):
    rec = synthetic(2.0)
    data = write_recording(rec, tmp_path / "whole", "mf4")[0].read_bytes()
    rng = np.random.default_rng(20240501)
    outcomes = {"read": 0, "refused by a range check": 0, "refused": 0}
    for _ in range(300):
        damaged = bytearray(data)
        for pos in rng.integers(0, len(data), size=3):
            damaged[pos] = rng.integers(0, 256)
        path = tmp_path / "damaged.mf4"
        path.write_bytes(bytes(damaged))
        try:
            got = read_recording(path)
        except BadRecording as err:
            assert err.path == path
            outcomes["refused by a range check" if "outside" in err.reason else "refused"] += 1
        else:
            assert in_plausible_ranges(got)
            outcomes["read"] += 1
    assert all(n > 10 for n in outcomes.values()), outcomes


def test_corrupt_exponent_byte_is_refused_by_the_range_check(tmp_path):
    rec = synthetic(2.0)
    marker = 23.456789012345
    rec = with_frames(rec, crank=with_values(rec.crank, "ivo_deg", [40], marker))
    path = write_recording(rec, tmp_path / "r", "mf4")[0]
    data = bytearray(path.read_bytes())
    at = data.find(struct.pack("<d", marker))
    assert at > 0
    data[at + 7] = 0x7F  # sign and high exponent bits: the value becomes ~1e300
    path.write_bytes(bytes(data))
    err = bad_reason(path)
    assert err.reason.startswith("ivo_deg = ") and "at t=0.80 s is outside -100…200" in err.reason


def channel_block(data: bytes, name: str) -> int:
    """Address of the MDF4 CN block whose name is ``name``."""
    at = 0
    while (at := data.find(b"##CN", at + 1)) > 0:
        tx_name = struct.unpack_from("<Q", data, at + 40)[0]
        text = data[tx_name + 24 : tx_name + 24 + len(name) + 1]
        if text == name.encode() + b"\0":
            return at
    raise AssertionError(f"no CN block for {name}")


def test_corrupt_channel_byte_offset_is_refused_not_a_crash(tmp_path):
    path = write_recording(synthetic(2.0), tmp_path / "r", "mf4")[0]
    data = bytearray(path.read_bytes())
    cn = channel_block(bytes(data), "map_kpa")
    struct.pack_into("<I", data, cn + 92, 0x00FFFF00)  # cn_byte_offset far beyond the record
    path.write_bytes(bytes(data))
    err = bad_reason(path)
    assert err.reason == "unreadable MDF4 (map_kpa lies outside its group's records)"


def test_corrupt_record_count_is_refused_before_allocating(tmp_path):
    path = write_recording(synthetic(2.0), tmp_path / "r", "mf4")[0]
    data = bytearray(path.read_bytes())
    groups = [m.start() for m in re.finditer(b"##CG", data)]
    struct.pack_into("<Q", data, groups[-1] + 80, 10**12)  # cg_cycle_count of the last group
    path.write_bytes(bytes(data))
    err = bad_reason(path)
    assert (
        err.reason.startswith("unreadable MDF4 (channel group 1 (ctrl) ")
        and "claims 1000000000000 records" in err.reason
    )


# ------------------------------------------------------------------------------- bad structure


@pytest.mark.parametrize("fmt", FORMS)
def test_missing_channel_is_named(tmp_path, fmt):
    rec = synthetic()
    rec = with_frames(rec, ctrl=rec.ctrl.drop("oil_temp_c"))
    path = write_recording(rec, tmp_path / "r", fmt)[0]
    err = bad_reason(path)
    assert err.reason == "required channel oil_temp_c missing from the ctrl raster"
    assert err.path.name == ("r.mf4" if fmt == "mf4" else f"r.ctrl.{fmt}")


@pytest.mark.parametrize("fmt", FORMS)
def test_partly_present_actuator_is_missing_a_channel(tmp_path, fmt):
    rec = synthetic()
    rec = with_frames(rec, ctrl=rec.ctrl.drop("ivo_duty"))
    err = bad_reason(write_recording(rec, tmp_path / "r", fmt)[0])
    assert err.reason == "required channel ivo_duty missing from the ctrl raster"


@pytest.mark.parametrize("fmt", FORMS)
def test_recording_with_no_actuator_is_bad(tmp_path, fmt):
    rec = synthetic()
    keep = [c for c in rec.crank.columns if not c.startswith(("ivo", "evo"))]
    keep_ctrl = [c for c in rec.ctrl.columns if not c.startswith(("ivo", "evo"))]
    rec = with_frames(rec, crank=rec.crank.select(keep), ctrl=rec.ctrl.select(keep_ctrl))
    err = bad_reason(write_recording(rec, tmp_path / "r", fmt)[0])
    assert err.reason == "no actuator channels: neither ivo_* nor evo_*"


def test_mdf4_crank_deg_without_a_group_of_its_own_is_bad(tmp_path):
    rec = synthetic()
    tc, tt = rec.crank["time_s"].to_numpy(), rec.ctrl["time_s"].to_numpy()
    ctrl_on_crank_clock = [
        Signal(np.interp(tc, tt, rec.ctrl[c].to_numpy()), tc, name=c)
        for c in rec.ctrl.columns
        if c not in ("time_s", "bridged")
    ]
    one_group = signals_of(rec.crank) + ctrl_on_crank_clock
    path = write_mdf_groups(tmp_path / "one_group.mf4", [one_group])
    err = bad_reason(path)
    assert "crank raster needs a channel group of its own with its own time master" in err.reason


def test_mdf4_crank_channel_outside_the_crank_group_is_interpolated_onto_the_events(tmp_path):
    rec = synthetic()
    tt = rec.ctrl["time_s"].to_numpy()
    speed_10ms = 1500.0 + 40.0 * np.sin(2 * np.pi * 0.5 * tt)  # smooth: linear is near-exact
    crank = signals_of(rec.crank.drop("engine_speed_rpm"))
    ctrl = signals_of(rec.ctrl) + [Signal(speed_10ms, tt, name="engine_speed_rpm", unit="rpm")]
    got = read_recording(write_mdf_groups(tmp_path / "split.mf4", [crank, ctrl]))
    tc = rec.crank["time_s"].to_numpy()
    # independent truth: the sine at each event; linear interpolation of 10 ms samples of a
    # 0.5 Hz sine errs at most by A·(ω·dt)²/8 = 40·(π·0.01)²/8 ≈ 5e-3 rpm
    truth = 1500.0 + 40.0 * np.sin(2 * np.pi * 0.5 * np.clip(tc, tt[0], tt[-1]))
    np.testing.assert_allclose(got.crank["engine_speed_rpm"].to_numpy(), truth, atol=5e-3)
    assert any("engine_speed_rpm from channel group 1" in n and "interpolated linearly" in n
               for n in got.notes)


def test_mdf4_groups_are_found_by_their_channels_not_their_order(tmp_path):
    rec = synthetic()
    path = write_mdf_groups(
        tmp_path / "swapped.mf4",
        [signals_of(rec.ctrl, {"ivo_duty": "1", "evo_duty": "1"}), signals_of(rec.crank)],
    )
    got = read_recording(path)
    assert_frame_equal(got.crank, rec.crank, check_exact=False, rel_tol=1e-12)
    assert_frame_equal(got.ctrl, rec.ctrl, check_exact=False, rel_tol=1e-12)


def test_mdf4_pressure_in_bar_is_converted(tmp_path):
    rec = synthetic()
    ctrl = rec.ctrl.with_columns(map_kpa=pl.col("map_kpa") / 100.0)  # 1 bar = 100 kPa
    path = write_mdf_groups(
        tmp_path / "bar.mf4", [signals_of(rec.crank), signals_of(ctrl, {"map_kpa": "bar"})]
    )
    got = read_recording(path)
    np.testing.assert_allclose(got.ctrl["map_kpa"].to_numpy(), rec.ctrl["map_kpa"].to_numpy(), rtol=1e-12)


@pytest.mark.parametrize(
    ("unit", "expected"),
    [
        ("V", "map_kpa has unit 'V', which does not convert to kPa (state the right one in the "
              "channel map's [units])"),
        ("kPaa", "map_kpa has unit 'kPaa', which is not a unit (state the right one in "
                     "the channel map's [units])"),
    ],
)
def test_mdf4_channel_in_an_unconvertible_unit_is_refused(tmp_path, unit, expected):
    rec = synthetic()
    path = write_mdf_groups(
        tmp_path / "volt.mf4", [signals_of(rec.crank), signals_of(rec.ctrl, {"map_kpa": unit})]
    )
    err = bad_reason(path)
    assert err.reason == expected and err.path == path


def test_unitless_duty_above_one_is_refused_as_ambiguous(tmp_path):
    rec = synthetic()
    ctrl = rec.ctrl.with_columns(ivo_duty=pl.col("ivo_duty") * 100).with_columns(
        ivo_duty=pl.when(pl.col("time_s") == 3.0)
        .then(87.5)
        .otherwise(pl.col("ivo_duty").clip(0, 80))
    )
    path = write_mdf_groups(
        tmp_path / "ambiguous.mf4",
        [signals_of(rec.crank), signals_of(ctrl, {"ivo_duty": "", "evo_duty": "1"})],
    )
    err = bad_reason(path)
    assert err.reason == (
        "ivo_duty has no unit and reaches 87.5: percent or fraction? refusing to guess "
        "(state it in the channel map's [units])"
    ) and err.path == path


@pytest.mark.parametrize("unit", ["pct", "%", "percent"])
def test_duty_in_a_percent_spelling_is_converted(tmp_path, unit):
    rec = synthetic()
    ctrl = rec.ctrl.with_columns(ivo_duty=pl.col("ivo_duty") * 100)
    path = write_mdf_groups(
        tmp_path / "pct.mf4",
        [signals_of(rec.crank), signals_of(ctrl, {"ivo_duty": unit, "evo_duty": "1"})],
    )
    got = read_recording(path)
    np.testing.assert_allclose(got.ctrl["ivo_duty"].to_numpy(), rec.ctrl["ivo_duty"].to_numpy(), rtol=1e-12)


# --------------------------------------------------------------------------------- missing files


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
@pytest.mark.parametrize("missing", ["crank", "ctrl"])
def test_missing_half_of_a_pair_is_named(tmp_path, fmt, missing):
    stem = tmp_path / "steps_002"
    write_recording(synthetic(), stem, fmt)
    gone = Path(f"{stem}.{missing}.{fmt}")
    gone.unlink()
    there = Path(f"{stem}.{'ctrl' if missing == 'crank' else 'crank'}.{fmt}")
    for name in (there, stem):
        err = bad_reason(name)
        assert err.path == there
        assert err.reason == f"half of the pair is missing: {gone.name} not found"
        with pytest.raises(BadRecording, match="half of the pair is missing"):
            resolve_recording(name)
    assert find_recordings(tmp_path) == [there]


# ---------------------------------------------------------------------------------- bad values


@pytest.mark.parametrize("fmt", FORMS)
@pytest.mark.parametrize("raster", ["crank", "ctrl"])
def test_time_not_increasing_is_bad_and_located(tmp_path, fmt, raster):
    rec = synthetic()
    frame = getattr(rec, raster)
    t = frame["time_s"].to_numpy().copy()
    t[100] = t[98]
    rec = with_frames(rec, **{raster: frame.with_columns(pl.Series("time_s", t))})
    err = bad_reason(write_recording(rec, tmp_path / "r", fmt)[0])
    assert err.reason == (
        f"{raster} raster: time_s is not strictly increasing at index 100 (t={t[98]:.6g} s after t={t[99]:.6g} s)"
    )


@pytest.mark.parametrize("fmt", FORMS)
def test_long_nan_run_is_bad(tmp_path, fmt):
    rec = synthetic(20.0)
    rec = with_frames(rec, crank=with_values(rec.crank, "ivo_deg", slice(620, 620 + 18), np.nan))
    err = bad_reason(write_recording(rec, tmp_path / "r", fmt)[0])
    assert err.reason.startswith("ivo_deg is NaN for 0.36 s from t=12.40 s")


@pytest.mark.parametrize(("rows", "bad"), [(9, False), (10, True)])
def test_ctrl_dropout_limit_is_100_ms(tmp_path, rows, bad):
    rec = synthetic()
    rec = with_frames(rec, ctrl=with_values(rec.ctrl, "map_kpa", slice(300, 300 + rows), np.inf))
    path = write_recording(rec, tmp_path / "r", "parquet")[0]
    if bad:
        assert bad_reason(path).reason.startswith("map_kpa is inf for 0.10 s from t=3.00 s")
    else:
        assert read_recording(path).ctrl["bridged"].sum() == rows


@pytest.mark.parametrize("fmt", FORMS)
@pytest.mark.parametrize("hold_block", [None, 3], ids=["whole", "held in blocks of 3 rows"])
def test_short_dropouts_are_bridged_and_flagged(tmp_path, fmt, hold_block, monkeypatch):
    if hold_block is not None:  # (a day's columns are held a block at a time: the seams carry the last good row)
        monkeypatch.setattr(validate, "_HOLD_BLOCK", hold_block)
    rec = synthetic()
    crank = with_values(rec.crank, "ivo_deg", slice(50, 53), np.nan)
    crank = with_values(crank, "engine_speed_rpm", [200], np.inf)
    ctrl = with_values(rec.ctrl, "evo_duty", slice(400, 405), np.nan)
    ctrl = with_values(ctrl, "oil_temp_c", slice(0, 2), np.nan)
    if fmt != "mf4":  # Parquet/CSV can hold a null too: it is a dropout like NaN
        ctrl = ctrl.with_columns(
            map_kpa=pl.when(pl.col("time_s") == 7.0).then(None).otherwise(pl.col("map_kpa"))
        )
    got = read_recording(write_recording(with_frames(rec, crank, ctrl), tmp_path / "r", fmt)[0])

    assert got.crank.height == rec.crank.height
    assert got.crank["bridged"].arg_true().to_list() == [50, 51, 52, 200]
    assert (
        got.crank["ivo_deg"][50:53].is_null().all() and got.crank["engine_speed_rpm"][200] is None
    )
    assert got.crank["ivo_deg"].null_count() == 3
    expected_rows = [0, 1, *range(400, 405)] + ([700] if fmt != "mf4" else [])
    assert got.ctrl["bridged"].arg_true().to_list() == expected_rows
    assert got.ctrl["evo_duty"][400:405].to_list() == [rec.ctrl["evo_duty"][399]] * 5
    assert got.ctrl["oil_temp_c"][0:2].to_list() == [rec.ctrl["oil_temp_c"][2]] * 2
    assert got.ctrl.null_count().sum_horizontal().item() == 0
    if fmt != "mf4":
        assert got.ctrl["map_kpa"][700] == rec.ctrl["map_kpa"][699]
    untouched = ~got.ctrl["bridged"]
    assert_frame_equal(
        got.ctrl.filter(untouched), rec.ctrl.filter(untouched), check_exact=False, rel_tol=1e-12
    )
    notes = " | ".join(got.notes)
    assert (
        "ivo_deg: 1 short dropout bridged (3 rows" in notes and "evo_duty: 1 short dropout" in notes
    )


@pytest.mark.parametrize(("rows", "bad"), [(2, False), (5, True)])
def test_crank_events_without_an_angle_are_dropped_or_refused(tmp_path, rows, bad):
    rec = synthetic()
    rec = with_frames(
        rec, crank=with_values(rec.crank, "crank_deg", slice(300, 300 + rows), np.nan)
    )
    path = write_recording(rec, tmp_path / "r", "mf4")[0]
    if bad:
        assert bad_reason(path).reason.startswith("crank_deg is NaN for 0.10 s from t=6.00 s")
    else:
        got = read_recording(path)
        assert got.crank.height == rec.crank.height - rows
        assert 6.0 not in got.crank["time_s"] and 6.02 not in got.crank["time_s"]
        assert any(n.startswith("crank_deg: 1 short dropout bridged (2 rows") for n in got.notes)
        assert any("2 missing crank events in 1 gap" in n for n in got.notes)


@pytest.mark.parametrize("fmt", FORMS)
def test_duty_above_one_is_bad(tmp_path, fmt):
    rec = synthetic()
    rec = with_frames(rec, ctrl=with_values(rec.ctrl, "ivo_duty", [300], 1.2))
    err = bad_reason(write_recording(rec, tmp_path / "r", fmt)[0])
    assert err.reason == "ivo_duty = 1.2 at t=3.00 s is outside 0…1 (duty is a fraction)"


def test_implausible_value_is_refused(tmp_path):
    rec = synthetic()
    rec = with_frames(rec, ctrl=with_values(rec.ctrl, "oil_temp_c", [123], 250.0))
    err = bad_reason(write_recording(rec, tmp_path / "r", "parquet")[0])
    assert err.reason == "oil_temp_c = 250 at t=1.23 s is outside -50…200 °C"



@pytest.mark.parametrize("name", ["engine_speed_rpm", "cam_deg", "duty", "map_kpa", "oil_temp_c"])
@pytest.mark.parametrize("bounds", [(160.0, -40.0), (1.0, 1.0), (float("nan"), 1.0)])
def test_a_plausible_range_must_run_from_low_to_high(name, bounds):
    with pytest.raises(UsageError, match=f"validation {name} must be"):
        ValidationSettings(**{name: bounds})


@pytest.mark.parametrize("fmt", FORMS)
def test_missing_crank_events_are_allowed_and_noted(tmp_path, fmt, event_block):
    rec = synthetic()
    keep = ~pl.int_range(rec.crank.height).is_in([100, 200, 201])
    rec = with_frames(rec, crank=rec.crank.filter(keep))
    got = read_recording(write_recording(rec, tmp_path / "r", fmt)[0])
    assert_frame_equal(got.crank, rec.crank, check_exact=False, rel_tol=1e-12)
    assert any(
        "3 missing crank events in 2 gaps (longest 2 events before t=4.04 s)" in n
        for n in got.notes
    )


@pytest.fixture(params=[None, 7], ids=["whole", "blocks of 7"])
def event_block(request, monkeypatch):
    """The crank events' checks over all steps at once, and over blocks of 7 steps (a long
    recording's are checked a block at a time): the same findings."""
    if request.param is not None:
        monkeypatch.setattr(validate, "_EVENT_BLOCK", request.param)


def test_crank_step_that_is_not_whole_events_is_bad(tmp_path, event_block):
    rec = synthetic()
    rec = with_frames(
        rec,
        crank=rec.crank.with_columns(
            crank_deg=pl.when(pl.int_range(pl.len()) >= 100)
            .then(pl.col("crank_deg") + 90)
            .otherwise(pl.col("crank_deg"))
        ),
    )
    err = bad_reason(write_recording(rec, tmp_path / "r", "parquet")[0])
    assert err.reason.startswith("crank_deg steps by 270° at t=2.000 s (index 100)")


def test_crank_event_timing_must_match_engine_speed(tmp_path, event_block):
    rec = synthetic()
    t = rec.crank["time_s"].to_numpy().copy()
    t[100] = t[99] + 0.002
    rec = with_frames(rec, crank=rec.crank.with_columns(pl.Series("time_s", t)))
    err = bad_reason(write_recording(rec, tmp_path / "r", "mf4")[0])
    assert err.reason.startswith("crank event at t=1.982 s comes 2 ms after the previous one")
    # a wrong step anywhere is named before a wrong timing
    late_step = pl.when(pl.int_range(pl.len()) >= 300).then(pl.col("crank_deg") + 90).otherwise(pl.col("crank_deg"))
    rec = with_frames(rec, crank=rec.crank.with_columns(crank_deg=late_step))
    err = bad_reason(write_recording(rec, tmp_path / "s", "parquet")[0])
    assert err.reason.startswith("crank_deg steps by 270° at t=6.000 s (index 300)")


@pytest.mark.parametrize("fmt", ["parquet", "mf4"])
def test_a_recording_changed_while_it_is_read_is_refused(tmp_path, monkeypatch, fmt):
    # with a store, a pair or an .mf4 is digested from its files and then read from them (a
    # column or a channel at a time), not from one copy of their bytes: a file replaced in
    # between is refused
    from vctlog.recording import mdf

    files = write_recording(synthetic(), tmp_path / "r", fmt)
    touched = files[1] if fmt == "parquet" else files[0]  # (a pair's ctrl file)
    module, name = (reading, "read_pair") if fmt == "parquet" else (mdf, "read_mdf")
    read = getattr(module, name)

    def read_then_touch(*args, **kwargs):
        raw = read(*args, **kwargs)
        touched.write_bytes(touched.read_bytes())  # a copy still landing: same bytes, a later time
        return raw

    monkeypatch.setattr(module, name, read_then_touch)
    with pytest.raises(BadRecording) as err:
        reading.read_recording(files[0], store=tmp_path / "store")
    assert err.value.path == touched
    assert err.value.reason == "the file changed while it was being read (still being copied?)"
    # (read from its files: the same recording as read from its bytes)
    monkeypatch.setattr(module, name, read)
    stored_rec, whole = reading.read_recording(files[0], store=tmp_path / "again"), reading.read_recording(files[0])
    assert_frame_equal(stored_rec.ctrl.to_frame(), whole.ctrl)
    assert_frame_equal(stored_rec.crank.to_frame(), whole.crank)
    assert stored_rec.meta == whole.meta


def test_a_stored_frame_answers_as_the_frame_it_holds(tmp_path):
    rng = np.random.default_rng(5)
    x = rng.normal(size=50)
    x[[3, 17, 18]] = np.nan
    frame = pl.DataFrame({"t": np.arange(50.0), "x": pl.Series(x, nan_to_null=True),
                          "flag": rng.random(50) > 0.5})
    store = stored.FrameStore(tmp_path / "f")
    for column in frame.iter_columns():
        store.add(column.name, column.to_numpy())
    kept = store.frame()
    assert kept.columns == frame.columns and kept.height == 50 and dict(kept.dtypes) == dict(frame.schema)
    assert_frame_equal(kept.to_frame(), frame)
    for offset, length in [(0, 1), (3, 16), (17, None), (49, 5), (60, 3), (-2, 4), (10, 0)]:
        assert_frame_equal(kept.slice(offset, length), frame.slice(max(offset, 0), length))
    assert kept["x"].null_count() == 3
    np.testing.assert_array_equal(kept.array("x"), x)
    with pytest.raises(pl.exceptions.ColumnNotFoundError):
        kept["y"]
    store = stored.FrameStore(tmp_path / "g")
    store.add("a", np.zeros(3))
    with pytest.raises(ValueError, match="rows"):
        store.add("b", np.zeros(4))
    with pytest.raises(ValueError, match="already"):
        store.add("a", np.zeros(3))


def test_a_parquet_file_read_a_stretch_of_rows_at_a_time_is_the_same_recording(tmp_path, monkeypatch):
    # (each column in stretches of rows: what bounds polars' buffers on a day's file; here the
    # stretches cut its row groups, nulls and a float32 and an integer column)
    rec = synthetic()
    ctrl = rec.ctrl.drop("bridged").with_columns(pl.col("map_kpa").cast(pl.Float32),
                                                 pl.col("ivo_ref_deg").cast(pl.Int32))
    ctrl = ctrl.with_columns(pl.when(pl.int_range(pl.len()) % 101 == 3).then(None).otherwise(pl.col("oil_temp_c"))
                             .alias("oil_temp_c"))
    rec.crank.drop("bridged").write_parquet(tmp_path / "r.crank.parquet", row_group_size=1000)
    ctrl.write_parquet(tmp_path / "r.ctrl.parquet", row_group_size=999)
    whole = read_recording(tmp_path / "r.crank.parquet")
    monkeypatch.setattr(tables, "_PARQUET_ROWS", 7)
    stretched = read_recording(tmp_path / "r.crank.parquet")
    for mine, theirs in ((stretched.crank, whole.crank), (stretched.ctrl, whole.ctrl)):
        assert_frame_equal(mine if isinstance(mine, pl.DataFrame) else mine.to_frame(),
                           theirs if isinstance(theirs, pl.DataFrame) else theirs.to_frame())
    assert stretched.notes == whole.notes and any("oil_temp_c" in note for note in whole.notes)


@pytest.mark.parametrize("every", [1, 4, 7, 4096])
def test_a_stored_time_column_answers_as_its_array(tmp_path, monkeypatch, every):
    # a long recording's times stay in their files while ingest goes through them; the
    # searches narrow by an index of every `every`-th value, at the seams of which (and at
    # repeated values, which rounding makes) they must still find numpy's positions
    rng = np.random.default_rng(every)
    t = np.round(np.cumsum(rng.exponential(0.01, 997)) + 0.3, 2)
    store = stored.FrameStore(tmp_path / "f")
    store.add("time_s", t)
    monkeypatch.setattr(stored.StoredColumn, "INDEX_EVERY", every)
    column = store.frame().sorted_column("time_s")
    assert column.size == len(column) == t.size and column.shape == t.shape
    np.testing.assert_array_equal(column[:], t)
    np.testing.assert_array_equal(column[5:300], t[5:300])
    assert column[0] == t[0] and column[-1] == t[-1] and column[996] == t[996]
    with pytest.raises(IndexError):
        column[997]
    probes = np.concatenate([t[::13], t[::17] + 1e-9, t[::19] - 1e-9, [t[0] - 1.0, t[-1] + 1.0, t[500]]])
    for side in ("left", "right"):
        np.testing.assert_array_equal(column.searchsorted(probes, side=side), np.searchsorted(t, probes, side=side))
        assert column.searchsorted(float(t[123]), side=side) == np.searchsorted(t, t[123], side=side)
    raw = stored.FrameStore(tmp_path / "g")
    raw.add("time_s", t + 0.004)
    rounded = raw.frame().sorted_column("time_s").rounded(2)
    expected = pl.Series(t + 0.004).round(2).to_numpy()
    np.testing.assert_array_equal(rounded[:], expected)
    np.testing.assert_array_equal(rounded.searchsorted(probes, side="left"), np.searchsorted(expected, probes))


@pytest.mark.parametrize(("rows", "bad"), [(3, False), (15, True)])
def test_ctrl_gaps_are_noted_or_refused(tmp_path, rows, bad):
    rec = synthetic()
    rec = with_frames(
        rec, ctrl=rec.ctrl.filter(~pl.int_range(pl.len()).is_between(500, 500 + rows - 1))
    )
    path = write_recording(rec, tmp_path / "r", "csv")[0]
    if bad:
        assert bad_reason(path).reason.startswith(
            "ctrl raster has no rows for 0.16 s after t=4.99 s"
        )
    else:
        got = read_recording(path)
        assert any(
            n.startswith("ctrl raster: 1 gap of missing ticks (longest 0.040 s") for n in got.notes
        )


# ------------------------------------------------------------------------- bad tables and meta


def test_truncated_parquet_is_unreadable(tmp_path):
    written = write_recording(synthetic(), tmp_path / "r", "parquet")
    data = written[1].read_bytes()
    written[1].write_bytes(data[: len(data) // 2])
    err = bad_reason(written[0])
    assert err.path == written[1] and err.reason.startswith("unreadable Parquet (")


def test_csv_cut_mid_line_is_truncated(tmp_path):
    written = write_recording(synthetic(), tmp_path / "r", "csv")
    data = written[1].read_bytes()
    for cut in (len(data) - 1, len(data) - 7, len(data) // 2 + 3):
        written[1].write_bytes(data[:cut])
        err = bad_reason(written[0])
        assert (
            err.path == written[1] and err.reason == "truncated CSV (the last line has no line end)"
        )


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_corrupted_table_bytes_are_read_plausibly_or_refused(tmp_path, fmt):
    crank, ctrl, _ = write_recording(synthetic(2.0), tmp_path / "r", fmt)
    originals = {crank: crank.read_bytes(), ctrl: ctrl.read_bytes()}
    rng = np.random.default_rng(7)
    refused = 0
    for case in range(80):
        target = crank if case % 2 else ctrl
        damaged = bytearray(originals[target])
        for pos in rng.integers(0, len(damaged), size=3):
            damaged[pos] = rng.integers(0, 256)
        target.write_bytes(bytes(damaged))
        try:
            got = read_recording(crank)
        except BadRecording as err:
            assert err.path == target
            refused += 1
        else:
            assert in_plausible_ranges(got)
        target.write_bytes(originals[target])
    assert refused > 20


def test_csv_value_that_is_not_a_number_is_located(tmp_path):
    written = write_recording(synthetic(), tmp_path / "r", "csv")
    lines = written[0].read_text().splitlines()
    cells = lines[5].split(",")
    cells[3] = "n/a"
    lines[5] = ",".join(cells)
    written[0].write_text("\n".join(lines) + "\n")
    err = bad_reason(written[0])
    assert err.reason == "ivo_deg in data row 5 is 'n/a', not a number"


def test_parquet_time_must_be_float_seconds(tmp_path):
    written = write_recording(synthetic(), tmp_path / "r", "parquet")
    frame = pl.read_parquet(written[1])
    frame.with_columns((pl.col("time_s") * 1e9).cast(pl.Int64)).write_parquet(written[1])
    assert bad_reason(written[0]).reason == "time_s must be float64 seconds, not Int64"


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        ("{not json", "unreadable meta.json (JSONDecodeError"),
        (
            '{"started_at": "2024-05-01T08:00:00"}',
            "started_at '2024-05-01T08:00:00' has no UTC offset",
        ),
        ('{"started_at": "yesterday"}', "started_at 'yesterday' is not an ISO 8601 time"),
        ('{"engine_id": 42}', "engine_id must be a string or null, not 42"),
    ],
)
def test_bad_meta_json_is_named(tmp_path, content, reason):
    written = write_recording(synthetic(), tmp_path / "r", "parquet")
    meta = tmp_path / "r.meta.json"
    meta.write_text(content)
    err = bad_reason(written[0])
    assert err.path == meta and err.reason.startswith(reason)


def test_meta_json_is_plain_iso_8601(tmp_path):
    write_recording(synthetic(), tmp_path / "r", "csv")
    meta = json.loads((tmp_path / "r.meta.json").read_text())
    assert meta == {
        "engine_id": "EA888 #3 & <spare>",
        "bench_id": "Prüfstand 7",
        "started_at": "2024-05-01T08:30:12.345678+05:30",
    }


# ------------------------------------------------------------------- resolution, lookup, digests


def test_stem_or_either_file_resolves_to_the_canonical_source(tmp_path):
    pair = write_recording(synthetic(), tmp_path / "pair", "parquet")
    mf4 = write_recording(synthetic(), tmp_path / "single", "mf4")[0]
    for name in (tmp_path / "pair", pair[0], pair[1]):
        assert resolve_recording(name) == pair[0]
        assert read_recording(name).meta.source == pair[0]
    assert resolve_recording(tmp_path / "single") == mf4 == resolve_recording(mf4)


def test_names_that_are_not_one_recording_are_refused(tmp_path):
    write_recording(synthetic(), tmp_path / "both", "parquet")
    write_recording(synthetic(), tmp_path / "both", "mf4")
    (tmp_path / "notes.txt").write_text("hello")
    cases = {
        tmp_path / "both": "more than one recording has this stem",
        tmp_path / "notes.txt": "not a recording",
        tmp_path / "nothing": "no recording found",
        tmp_path / "nothing.mf4": "no such file",
        tmp_path: "is a folder, not a recording",
    }
    for name, reason in cases.items():
        with pytest.raises(BadRecording, match=reason):
            resolve_recording(name)


def test_find_recordings_lists_each_recording_once(tmp_path):
    a = write_recording(synthetic(), tmp_path / "a", "mf4")[0]
    b = write_recording(synthetic(), tmp_path / "b", "parquet")[0]
    c = write_recording(synthetic(), tmp_path / "c", "csv")[0]
    d = write_recording(synthetic(), tmp_path / "d", "csv")
    d[0].unlink()  # a lone ctrl half: listed, so that reading it names the missing crank file
    (tmp_path / "a.truth.json").write_text("{}")
    (tmp_path / ".e.mf4.1234.tmp").write_bytes(b"partial")
    (tmp_path / "readme.txt").write_text("")
    (tmp_path / "sub").mkdir()
    write_recording(synthetic(), tmp_path / "sub" / "f", "mf4")
    assert find_recordings(tmp_path) == [a, b, c, d[1]]
    with pytest.raises(UsageError):
        find_recordings(tmp_path / "absent")


def test_sha256_covers_the_file_or_both_halves(tmp_path):
    mf4 = write_recording(synthetic(), tmp_path / "m", "mf4")[0]
    assert recording_sha256(mf4) == hashlib.sha256(mf4.read_bytes()).hexdigest()
    crank, ctrl, _ = write_recording(synthetic(), tmp_path / "p", "parquet")
    pair_digest = hashlib.sha256(
        hashlib.sha256(crank.read_bytes()).digest() + hashlib.sha256(ctrl.read_bytes()).digest()
    ).hexdigest()
    assert recording_sha256(tmp_path / "p") == pair_digest == read_recording(ctrl).meta.sha256
    write_recording(synthetic(actuators=("ivo",)), tmp_path / "q", "parquet")
    (tmp_path / "q.crank.parquet").replace(crank)
    assert recording_sha256(crank) != pair_digest


# ------------------------------------------------------------------------------ atomic writing


@pytest.mark.parametrize("fmt", FORMS)
def test_writing_leaves_only_the_recording(tmp_path, fmt):
    written = write_recording(synthetic(), tmp_path / "out" / "r", fmt)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in written)


def test_failed_write_leaves_nothing_partial(tmp_path, monkeypatch):
    stem = tmp_path / "r"
    old = write_recording(synthetic(2.0), stem, "parquet")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real_write_table = writing.write_table
    calls = []

    def failing_write_table(frame, f, form):
        calls.append(form)
        if len(calls) == 2:  # the ctrl half: fail part-way through
            f.write(b"half")
            raise OSError("disk full")
        real_write_table(frame, f, form)

    monkeypatch.setattr(writing, "write_table", failing_write_table)
    with pytest.raises(OSError, match="disk full"):
        write_recording(synthetic(5.0), stem, "parquet")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert read_recording(old[0]).ctrl.height == 200


def test_unwritable_header_writes_nothing(tmp_path):
    rec = synthetic(started_at=datetime(2024, 5, 1, 8, 0))
    for fmt in FORMS:
        with pytest.raises(ValueError, match="timezone-aware"):
            write_recording(rec, tmp_path / "naive", fmt)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------- gaps and dropouts refused at the same length


@pytest.mark.parametrize("fmt", FORMS)
@pytest.mark.parametrize(("missing", "bad"), [(4, False), (5, True), (500, True)])
def test_crank_event_gaps_are_refused_like_nan_runs(tmp_path, fmt, missing, bad):
    """n missing events on a 20 ms raster last n·20 ms, as n NaN rows would: 4 are bridged,
    5 (100 ms) are refused, and so is a 10 s gap (once accepted with a fit "ok")."""
    rec = synthetic(15.0)
    keep = ~pl.int_range(rec.crank.height).is_between(200, 200 + missing - 1)
    gapped = with_frames(rec, crank=rec.crank.filter(keep))
    nan_run = with_frames(rec, crank=with_values(rec.crank, "ivo_deg", slice(200, 200 + missing), np.nan))
    for case, r in (("gap", gapped), ("nan", nan_run)):
        path = write_recording(r, tmp_path / case, fmt)[0]
        if not bad:
            read_recording(path)
            continue
        reason = bad_reason(path).reason
        if case == "gap":
            assert reason.startswith(
                f"crank raster has no events for {missing * CRANK_DT:.2f} s after t=3.98 s "
                f"({missing} crank events missing; only gaps shorter than 0.1 s are bridged)"
            )
        else:
            assert reason.startswith(f"ivo_deg is NaN for {missing * CRANK_DT:.2f} s from t=4.00 s")


# -------------------------------------------------------------- what the readers say, and where


def test_library_errors_name_the_file_not_a_stream(tmp_path):
    for fmt in ("mf4", "parquet"):
        written = write_recording(synthetic(2.0), tmp_path / fmt, fmt)
        written[0].write_bytes(b"\x00garbage" * 64)
        err = bad_reason(written[0])
        assert err.path == written[0]
        assert "_io." not in str(err) and "object at 0x" not in str(err), str(err)


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda text: text.split("\n", 1)[1], "CSV has no header row: its first line is numbers"),
        (lambda text: text.replace(",", ";"), "CSV columns are separated by ';', not ',' (set separator = \";\""),
        (lambda text: text.replace(",", "\t"), "CSV columns are separated by '\\t', not ','"),
    ],
    ids=["header-less", "semicolon", "tab"],
)
def test_csv_in_another_layout_says_what_it_is(tmp_path, edit, reason):
    written = write_recording(synthetic(2.0), tmp_path / "r", "csv")
    written[0].write_text(edit(written[0].read_text()))
    err = bad_reason(written[0])
    assert err.path == written[0] and err.reason.startswith(reason), err.reason


def test_utf16_csv_is_read_by_its_bom_and_refused_without_one(tmp_path):
    rec = synthetic(2.0)
    written = write_recording(rec, tmp_path / "r", "csv")
    text = written[1].read_text()
    written[1].write_bytes(text.encode("utf-16"))  # with a byte-order mark
    got = read_recording(written[0])
    assert_frame_equal(got.ctrl, rec.ctrl, check_exact=False, rel_tol=1e-12)
    written[1].write_bytes(text.encode("utf-16-le"))
    err = bad_reason(written[0])
    assert err.path == written[1]
    assert err.reason.startswith("CSV holds NUL bytes: UTF-16 without a byte-order mark?")
