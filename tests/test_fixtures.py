"""The bundled fixtures are what their seeds regenerate, and every form reads back intact."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from vctlog.fixtures import FIXTURES, regenerate
from vctlog.recording import read_recording
from vctlog.sim import SimConfig, Truth, simulate, write_simulation

FIXTURE_DIR = Path(__file__).resolve().parent.parent / "fixtures"


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fixtures")
    regenerate(folder)
    return folder


@pytest.mark.parametrize("stem", sorted(FIXTURES))
def test_fixture_still_matches_its_seed(stem, regenerated):
    fmt = FIXTURES[stem][1]
    source = f"{stem}.mf4" if fmt == "mf4" else f"{stem}.crank.{fmt}"
    bundled, fresh = read_recording(FIXTURE_DIR / source), read_recording(regenerated / source)
    # Another CPU's libm may round a last bit differently: the numbers must agree far below
    # any sensor resolution, not bit for bit.
    assert_frames_close(bundled.crank, fresh.crank)
    assert_frames_close(bundled.ctrl, fresh.ctrl)
    assert_json_close(json.loads((FIXTURE_DIR / f"{stem}.truth.json").read_text()),
                      json.loads((regenerated / f"{stem}.truth.json").read_text()))
    assert_frames_close(Truth.read(FIXTURE_DIR / stem).frame, Truth.read(regenerated / stem).frame)


def assert_frames_close(a: pl.DataFrame, b: pl.DataFrame, rtol: float = 1e-9) -> None:
    assert a.columns == b.columns and a.height == b.height
    for col in a.columns:
        if a[col].dtype.is_float():
            np.testing.assert_allclose(b[col].to_numpy(), a[col].to_numpy(), rtol=rtol, atol=1e-9, err_msg=col)
        else:
            assert a[col].equals(b[col]), col


def assert_json_close(a, b, path: str = "") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            assert_json_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_json_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert b == pytest.approx(a, rel=1e-9, abs=1e-12), path
    else:
        assert a == b, path


@pytest.mark.parametrize("fmt", ["mf4", "parquet", "csv"])
def test_simulated_recording_round_trips_in_every_form(fmt, tmp_path):
    sim = simulate(SimConfig(seed=8, duration_s=10.0))
    write_simulation(sim, tmp_path / "rec", fmt)
    back = read_recording(tmp_path / "rec")  # the stem names either form
    for a, b in ((sim.recording.crank, back.crank), (sim.recording.ctrl, back.ctrl)):
        assert a.columns == b.columns
        for col in a.columns:
            if a[col].dtype == pl.Float64:
                np.testing.assert_allclose(b[col].to_numpy(), a[col].to_numpy(), rtol=1e-12, atol=1e-12)
            else:
                assert a[col].equals(b[col])
    assert back.meta.engine_id == sim.recording.meta.engine_id
    assert back.meta.bench_id == sim.recording.meta.bench_id
    assert back.meta.started_at == sim.recording.meta.started_at
    truth = Truth.read(tmp_path / "rec")
    assert truth.frame.equals(sim.truth.frame)
    assert truth.actuators["inlet"].null_duty.tolist() == sim.truth.actuators["inlet"].null_duty.tolist()
