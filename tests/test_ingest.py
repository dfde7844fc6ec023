"""Ingest against the physical simulator's truth, and the `vctlog ingest` command."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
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
