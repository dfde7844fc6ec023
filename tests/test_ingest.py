"""Ingest against the physical simulator's truth, and the `vctlog ingest` command."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from vctlog import ACTUATORS
from vctlog.channels import read_channels
from vctlog.cli import main
from vctlog.ingest import channel_frames
from vctlog.recording import recording_sha256
from vctlog.sim import SimConfig, simulate

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"


def central_differences(t: np.ndarray, z: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """The naive baseline: central differences of the crank-event readings, at the ticks."""
    v = (z[2:] - z[:-2]) / (t[2:] - t[:-2])
    return np.interp(ticks, t[1:-1], v)


@pytest.fixture(scope="module", params=[1500.0, (1000.0, 3000.0)], ids=["1500rpm", "sweep"])
def estimated(request):
    sim = simulate(SimConfig(seed=21, duration_s=60.0, rpm=request.param))
    return sim, channel_frames(sim.recording)


@pytest.mark.parametrize("name", list(ACTUATORS))
def test_smoothed_velocity_beats_finite_differences_twice_over(estimated, name):
    sim, frames = estimated
    f = frames.actuators[name]
    truth = sim.truth.frame
    ticks = f["t_s"].to_numpy()
    v_true = truth[f"{name}_velocity_deg_s"].to_numpy()
    use = f["valid"].to_numpy() & ~f["at_stop"].to_numpy()
    # the same ticks for both, and away from the ends where differences are undefined
    use &= (ticks > ticks[0] + 0.1) & (ticks < ticks[-1] - 0.1)
    crank = sim.recording.crank
    fd = central_differences(crank["time_s"].to_numpy(), crank[f"{ACTUATORS[name]}_deg"].to_numpy(), ticks)
    rms_kalman = np.sqrt(np.mean((f["velocity_deg_s"].to_numpy() - v_true)[use] ** 2))
    rms_fd = np.sqrt(np.mean((fd - v_true)[use] ** 2))
    assert use.mean() > 0.8
    assert rms_kalman <= 0.5 * rms_fd, (rms_kalman, rms_fd)


@pytest.mark.parametrize("name", list(ACTUATORS))
def test_position_error_below_sensor_noise_and_innovations_consistent(estimated, name):
    sim, frames = estimated
    f = frames.actuators[name]
    use = f["valid"].to_numpy() & ~f["at_stop"].to_numpy()
    err = f["position_deg"].to_numpy() - sim.truth.frame[f"{name}_position_deg"].to_numpy()
    assert np.sqrt(np.mean(err[use] ** 2)) <= sim.truth.config["sensor"]["noise_deg"]
    import json

    settings = json.loads(frames.metadata["estimator_settings"])[name]
    assert 0.15 < settings["sensor_std_deg"] < 0.25  # the simulator's 0.2° found from the data


def test_ingest_every_fixture_form(tmp_path):
    # a pair's stem or either half stands for the pair, which its crank file names
    sources = {FIXTURES / "steps_hot_a.mf4": "steps_hot_a.mf4",
               FIXTURES / "steps_hot_b.crank.csv": "steps_hot_b.crank.csv",
               FIXTURES / "steps_hot_b.ctrl.csv": "steps_hot_b.crank.csv",
               FIXTURES / "steps_hot_b": "steps_hot_b.crank.csv"}
    for i, (src, source_name) in enumerate(sources.items()):
        out = tmp_path / f"o{i}"
        assert main(["ingest", str(src), "--out", str(out), "--quiet"]) == 0
        ch = read_channels(out / "channels.mcap")
        assert set(ch.actuators) == {"inlet", "exhaust"}
        assert len(ch.engine) == 10_000 and len(ch.actuators["inlet"]) == 10_000
        assert ch.metadata["source"] == source_name
        assert ch.metadata["sha256"] == recording_sha256(src)
        assert [p.name for p in out.iterdir()] == ["channels.mcap"]


def test_bad_recording_is_one_line_naming_the_file_and_leaves_nothing(tmp_path, capsys):
    bad = tmp_path / "cut.mf4"
    bad.write_bytes((FIXTURES / "steps_hot_a.mf4").read_bytes()[:200_000])
    assert main(["ingest", str(bad), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0]
    assert not (tmp_path / "o" / "channels.mcap").exists()
    half = tmp_path / "pair"
    half.mkdir()
    shutil.copy(FIXTURES / "steps_hot_b.crank.csv", half / "r.crank.csv")
    assert main(["ingest", str(half / "r.crank.csv"), "--out", str(tmp_path / "o2")]) == 1
    assert "r.ctrl" in capsys.readouterr().err


# -------------------------------------------------- randomised bad inputs: one line, exit 1


def _write_form(crank, ctrl, stem: Path, fmt: str) -> Path:
    """The two rasters as a recording of form ``fmt``, whatever their columns and dtypes."""
    if fmt != "mf4":
        for raster, frame in (("crank", crank), ("ctrl", ctrl)):
            target = stem.with_name(f"{stem.name}.{raster}.{fmt}")
            frame.write_parquet(target) if fmt == "parquet" else frame.write_csv(target)
        return stem.with_name(f"{stem.name}.crank.{fmt}")
    from asammdf import MDF, Signal

    units = {"engine_speed_rpm": "rpm", "map_kpa": "kPa", "oil_temp_c": "degC"}
    mdf = MDF(version="4.10")
    for frame in (crank, ctrl):
        t = frame["time_s"].to_numpy() if "time_s" in frame.columns else np.arange(frame.height) * 0.01
        signals = []
        for name in frame.columns:
            if name == "time_s":
                continue
            x = frame[name]
            text = x.dtype == pl.String
            values = x.cast(pl.Binary).to_numpy().astype("S8") if text else x.to_numpy()
            unit = "deg" if name.endswith("_deg") else "1" if name.endswith("_duty") else units.get(name, "")
            signals.append(Signal(values, t, name=name, unit=unit, encoding="utf-8" if text else None))
        mdf.append(signals, common_timebase=True)
    path = stem.with_name(f"{stem.name}.mf4")
    mdf.save(path)
    mdf.close()
    return path


def _corrupted(kind: str, crank, ctrl, rng: np.random.Generator):
    """The rasters with one fault of ``kind`` at a random place, of a random size."""
    which = rng.integers(2)
    frame = (crank, ctrl)[which]
    channels = [c for c in frame.columns if c != "time_s"]
    name = channels[rng.integers(len(channels))]
    n = frame.height
    if kind == "column":
        frame = frame.drop(str(rng.choice(frame.columns)))
    elif kind == "name":
        foreign = "".join(rng.choice(list("abcdefXYZ_0123"), size=8))
        frame = frame.rename({name: f"{foreign}\\ETK:1"})
    elif kind == "dtype":
        row = int(rng.integers(n))
        text = frame[name].cast(pl.String).to_numpy().astype(object)
        text[row] = str(rng.choice(["n/a", "1,5e", "--", "#WERT!"]))
        frame = frame.with_columns(pl.Series(name, text, dtype=pl.String))
    elif kind == "nan_run":
        dt = float(np.median(np.diff(frame["time_s"].to_numpy())))
        rows = int(np.ceil(0.1 / dt)) + int(rng.integers(0, 200))
        start = int(rng.integers(0, n - rows))
        x = frame[name].to_numpy().copy()
        x[start:start + rows] = np.nan
        frame = frame.with_columns(pl.Series(name, x))
    elif kind == "gap":
        dt = float(np.median(np.diff(frame["time_s"].to_numpy())))
        # the ctrl raster tolerates the one tick expected: one more row for it
        rows = int(np.ceil(0.1 / dt)) + int(which) + int(rng.integers(0, 200))
        start = int(rng.integers(1, n - rows - 1))
        frame = frame.filter(~pl.int_range(n).is_between(start, start + rows - 1))
    elif kind == "time":
        i = int(rng.integers(1, n))
        t = frame["time_s"].to_numpy().copy()
        t[i] = t[i - 1] - float(rng.uniform(0, 1))
        frame = frame.with_columns(pl.Series("time_s", t))
    return (frame, ctrl) if which == 0 else (crank, frame)


BAD_KINDS = ("column", "name", "dtype", "nan_run", "gap", "time")
HOSTILE_STEMS = ("run 1", "Prüfstand-ß 7", "-rf", "a;b&c", "x'y\"z", "ünï cödé")


@pytest.mark.parametrize("seed", range(36))
def test_random_bad_recording_is_one_line_exit_1_and_leaves_nothing(tmp_path, capsys, seed):
    from test_recording import synthetic

    rng = np.random.default_rng(seed)
    kind, fmt = BAD_KINDS[seed % len(BAD_KINDS)], ("mf4", "parquet", "csv")[seed // len(BAD_KINDS) % 3]
    rec = synthetic(float(rng.uniform(3.0, 8.0)))
    crank, ctrl = _corrupted(kind, rec.crank.drop("bridged"), rec.ctrl.drop("bridged"), rng)
    folder = tmp_path / "in"
    folder.mkdir()
    src = _write_form(crank, ctrl, folder / str(rng.choice(HOSTILE_STEMS)), fmt)
    before = sorted(p.name for p in folder.iterdir())
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["ingest", str(src), "--out", str(out)]) == 1, (kind, fmt)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vctlog: "), (kind, fmt, captured.err)
    stem = src.name.split(".")[0]
    assert stem in lines[0] and "Traceback" not in captured.err and captured.out == ""
    assert not out.exists() or not any(out.iterdir())
    assert sorted(p.name for p in folder.iterdir()) == before


def test_random_bad_recordings_in_a_nightly_fail_alone_with_one_line_each(tmp_path, capsys):
    from test_recording import synthetic

    from vctlog.recording import write_recording

    inbox = tmp_path / "inbox"
    inbox.mkdir()
    stems = []
    for seed, kind in enumerate(BAD_KINDS):
        rng = np.random.default_rng(100 + seed)
        rec = synthetic(float(rng.uniform(3.0, 8.0)))
        crank, ctrl = _corrupted(kind, rec.crank.drop("bridged"), rec.ctrl.drop("bridged"), rng)
        stems.append(f"{HOSTILE_STEMS[seed]} {seed}")
        _write_form(crank, ctrl, inbox / stems[-1], ("mf4", "parquet", "csv")[seed % 3])
    write_recording(synthetic(12.0), inbox / "good", "mf4")
    pipeline = tmp_path / "p.toml"
    pipeline.write_text('[pipeline]\nstages = ["ingest"]\n')
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["nightly", str(inbox), "--out", str(out), "--pipeline", str(pipeline), "--quiet"]) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == len(stems) and "Traceback" not in captured.err, captured.err
    for stem in stems:
        assert sum(line.startswith(f"vctlog: {inbox / stem}.") for line in lines) == 1, (stem, lines)
    # the good one is done; the bad ones leave nothing but the run's bookkeeping
    assert sorted(p.name for p in out.iterdir()) == [".vctlog", "good"]
    assert [p.name for p in (out / "good").iterdir()] == ["channels.mcap"]
