"""Every option of `vctlog simulate`, and `vctlog identify --method`, checked for its effect.

Each simulated recording is read back through vctlog's own reader and compared with what the
option asks for (speeds, actuators, lost crank events, the warm-up), not with golden numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from vctlog.cli import main
from vctlog.recording import read_recording
from vctlog.sim import Truth

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
EVENT_DEG = 180.0


def simulate(tmp_path: Path, name: str, *options: str) -> Path:
    stem = tmp_path / name
    assert main(["simulate", str(stem), "--quiet", *options]) == 0
    return stem


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """10 s of the inlet alone over a 1000 → 3000 rpm sweep, losing a fifth of the crank events."""
    return simulate(tmp_path_factory.mktemp("sweep"), "sweep", "--duration", "10", "--seed", "3",
                    "--format", "parquet", "--actuators", "inlet", "--rpm", "1000:3000",
                    "--dropout-rate", "0.2")


def test_actuators_option_records_only_the_named_actuator(sweep):
    rec = read_recording(sweep.with_name("sweep.crank.parquet"))
    assert rec.actuators == ("inlet",)
    assert not any(c.startswith("evo") for c in rec.crank.columns + rec.ctrl.columns)
    assert set(Truth.read(sweep).actuators) == {"inlet"}


def test_rpm_sweep_runs_from_start_to_end_speed(sweep):
    crank = read_recording(sweep.with_name("sweep.crank.parquet")).crank
    t, rpm = crank["time_s"].to_numpy(), crank["engine_speed_rpm"].to_numpy()
    assert np.median(rpm[t < 1.0]) == pytest.approx(1100.0, rel=0.1)  # 1000 + 200 rpm/s over 0.5 s
    assert np.median(rpm[t > 9.0]) == pytest.approx(2900.0, rel=0.1)
    # the crank angle advances as the stated speed says: 6·rpm degrees per second
    angle = float(np.trapezoid(6.0 * rpm, t))
    assert angle == pytest.approx(float(crank["crank_deg"][-1] - crank["crank_deg"][0]), rel=0.02)


def test_dropout_rate_loses_that_fraction_of_crank_events(sweep):
    crank_deg = read_recording(sweep.with_name("sweep.crank.parquet")).crank["crank_deg"].to_numpy()
    expected_events = round((crank_deg[-1] - crank_deg[0]) / EVENT_DEG) + 1
    lost = 1.0 - crank_deg.size / expected_events
    # binomial scatter of ~650 events at p = 0.2: σ ≈ 0.016
    assert lost == pytest.approx(0.2, abs=0.06)


def test_constant_rpm_holds_the_engine_speed(tmp_path):
    stem = simulate(tmp_path, "c", "--duration", "6", "--seed", "1", "--format", "csv",
                    "--rpm", "1800", "--actuators", "exhaust")
    rec = read_recording(stem.with_name("c.crank.csv"))
    assert rec.actuators == ("exhaust",)
    assert float(rec.crank["engine_speed_rpm"].median()) == pytest.approx(1800.0, rel=0.02)
    # at constant speed the events are 180° apart in angle and 60/(2·rpm) s apart in time
    dt = np.diff(rec.crank["time_s"].to_numpy())
    assert float(np.median(dt)) == pytest.approx(60.0 / (2 * 1800.0), rel=0.02)


def test_formats_hold_the_same_recording(tmp_path):
    frames = {}
    for fmt, source in (("mf4", "r.mf4"), ("parquet", "r.crank.parquet"), ("csv", "r.crank.csv")):
        d = tmp_path / fmt
        d.mkdir()
        stem = simulate(d, "r", "--duration", "5", "--seed", "7", "--format", fmt)
        frames[fmt] = read_recording(d / source)
        assert stem.with_name("r.truth.json").exists()
    ref = frames["parquet"]
    for fmt in ("mf4", "csv"):
        for raster in ("crank", "ctrl"):
            a, b = getattr(frames[fmt], raster), getattr(ref, raster)
            assert a.columns == b.columns and a.height == b.height
            for col in a.columns:
                if a[col].dtype.is_float():
                    np.testing.assert_allclose(a[col].to_numpy(), b[col].to_numpy(), rtol=1e-9, atol=1e-9,
                                               err_msg=f"{fmt} {raster}.{col}")


def test_seed_decides_the_recording(tmp_path):
    a = simulate(tmp_path, "a", "--duration", "5", "--seed", "11", "--format", "parquet")
    b = simulate(tmp_path, "b", "--duration", "5", "--seed", "11", "--format", "parquet")
    c = simulate(tmp_path, "c", "--duration", "5", "--seed", "12", "--format", "parquet")
    read = {s: pl.read_parquet(s.with_name(s.name + ".ctrl.parquet")) for s in (a, b, c)}
    assert read[a].equals(read[b])
    assert not read[a]["ivo_ref_deg"].equals(read[c]["ivo_ref_deg"])


def test_warmup_scenario_warms_the_oil_and_steps_stay_hot(tmp_path):
    warm = read_recording(simulate(tmp_path, "w", "--scenario", "warmup", "--duration", "60",
                                   "--format", "parquet").with_name("w.crank.parquet"))
    hot = read_recording(simulate(tmp_path, "h", "--scenario", "steps", "--duration", "60",
                                  "--format", "parquet").with_name("h.crank.parquet"))
    oil_w, oil_h = warm.ctrl["oil_temp_c"].to_numpy(), hot.ctrl["oil_temp_c"].to_numpy()
    assert oil_w[-100:].mean() - oil_w[:100].mean() > 3.0  # a cold start warms within a minute
    assert oil_w[:100].mean() < oil_h.mean() - 20.0
    assert np.ptp(oil_h) < 2.0


def test_simplified_plant_is_recorded_as_such(tmp_path):
    stem = simulate(tmp_path, "s", "--duration", "5", "--plant", "simplified", "--format", "parquet")
    truth = json.loads(stem.with_name("s.truth.json").read_text())
    assert truth["config"]["plant"] == "simplified"


def test_too_short_a_simulation_is_a_usage_error(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "x"), "--duration", "4", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--duration" in err[0]
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_identify_method_projection_is_used_and_finds_the_null(tmp_path):
    assert main(["ingest", str(FIXTURES / "steps_hot_a.mf4"), "--out", str(tmp_path), "--quiet"]) == 0
    assert main(["identify", str(tmp_path), "--method", "projection", "--quiet"]) == 0
    fits = pl.read_parquet(tmp_path / "fits.parquet")
    assert set(fits["method"]) == {"projection"}
    truth = Truth.read(FIXTURES / "steps_hot_a")
    for row in fits.filter(pl.col("status") == "ok").iter_rows(named=True):
        t = truth.actuators[row["actuator"]]
        null = float(np.interp(0.5 * (row["t_start_s"] + row["t_end_s"]), t.null_t_s, t.null_duty))
        assert abs(row["u0"] - null) <= 0.01, (row["actuator"], row["u0"], null)
    assert fits.filter(pl.col("status") == "ok").height >= 1


@pytest.mark.slow
def test_nightly_with_the_shipped_pipeline_end_to_end(tmp_path, capsys):
    """`vctlog nightly INBOX --out OUT` as a user first runs it: the shipped pipeline, every stage,
    on the two bundled recordings (an MDF4 and a CSV pair), then a second night that redoes
    nothing."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    inbox.mkdir()
    for path in FIXTURES.glob("steps_hot_*"):
        if ".truth." not in path.name:
            (inbox / path.name).write_bytes(path.read_bytes())
    assert main(["nightly", str(inbox), "--out", str(out)]) == 0
    capsys.readouterr()
    for stem in ("steps_hot_a", "steps_hot_b"):
        for name in ("channels.mcap", "fits.parquet", "replay.parquet", f"{stem}.rrd"):
            assert (out / stem / name).stat().st_size > 0, (stem, name)
        fits = pl.read_parquet(out / stem / "fits.parquet")
        assert set(fits["actuator"]) == {"inlet", "exhaust"} and set(fits["status"]) == {"ok"}
    drift = pl.read_parquet(out / "drift.parquet")
    assert set(drift["recording"]) == {"steps_hot_a", "steps_hot_b"}
    report = (out / "report.html").read_text(encoding="utf-8")
    assert "steps_hot_a" in report and "steps_hot_b" in report
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and ".vctlog" not in p.parts}
    assert main(["nightly", str(inbox), "--out", str(out)]) == 0
    assert "all up to date" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in before} == before
