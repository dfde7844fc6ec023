"""Drift judged at matching conditions: each window against the reference at its oil temperature."""

from __future__ import annotations

import warnings

import numpy as np
import polars as pl
import pytest

from vctlog.control.truth_model import physics_model
from vctlog.errors import UsageError
from vctlog.identify.drift import CHARTED, DriftSettings, detect_drift
from vctlog.sim.physics import EXHAUST, INLET

WINDOW_S, HOP_S = 100.0, 50.0
GRID_C = (20.0, 40.0, 60.0, 80.0, 90.0)


@pytest.fixture(scope="module")
def truth() -> dict[str, dict[str, np.ndarray]]:
    """Per actuator, the physical phaser's simplified-model parameters at the grid's oil
    temperatures (°C): the null rises by ~0.03 and M falls by a third from 20 to 90 °C."""
    out = {}
    for name, params in (("inlet", INLET), ("exhaust", EXHAUST)):
        models = [physics_model(params, t) for t in GRID_C]
        out[name] = {p: np.array([getattr(m.f, p) if p != "M" else m.M for m in models]) for p in CHARTED}
    return out


def _sigma(p: str, value: np.ndarray) -> np.ndarray:
    """The Jacobian σ a window reports: duty parameters to a few thousandths, gains to 5 %."""
    if p in ("u0", "u_lo", "u_hi"):
        return np.full_like(value, 0.002)
    if p == "M":
        return 0.03 * np.abs(value)
    return 0.05 * np.abs(value) + 2.0


def _night(truth, recording: str, temps_c: np.ndarray, seed: int, u0_shift: dict[str, float] | None = None,
           engine_id: str | None = "E1") -> pl.DataFrame:
    """Identified windows (100 s every 50 s) of both actuators at ``temps_c``: the truth at each
    window's temperature, scattered by its σ; ``u0_shift`` moves an actuator's null."""
    rng = np.random.default_rng(seed)
    rows = []
    for actuator, table in truth.items():
        shift = (u0_shift or {}).get(actuator, 0.0)
        for k, temp in enumerate(temps_c):
            row = {"recording": recording, "engine_id": engine_id, "actuator": actuator,
                   "t_start_s": k * HOP_S, "t_end_s": k * HOP_S + WINDOW_S, "oil_temp_c": float(temp),
                   "status": "ok"}
            for p in CHARTED:
                value = np.interp(temp, GRID_C, table[p]) + (shift if p == "u0" else 0.0)
                sigma = float(_sigma(p, np.array([value]))[0])
                row[p], row[f"{p}_std"] = float(value + sigma * rng.standard_normal()), sigma
            rows.append(row)
    return pl.DataFrame(rows)


def _warm_up(truth) -> pl.DataFrame:
    """A cold start: 40 windows (34 minutes), twenty minutes idling cold (20–30 °C), then the
    oil warming to 90 °C: most of the reference is cold, its median the cold engine's."""
    return _night(truth, "cold", np.concatenate((np.linspace(20.0, 30.0, 24), np.linspace(33.0, 90.0, 16))), seed=1)


def _hot(truth, seed: int, **kw) -> pl.DataFrame:
    return _night(truth, f"hot{seed}", 90.0 + np.random.default_rng(seed + 100).uniform(-1.0, 1.0, 24), seed, **kw)


def test_an_unchanged_hot_night_does_not_alarm_against_a_warm_up_reference(truth):
    reference = _warm_up(truth)
    for seed in (2, 3, 4):
        charted = detect_drift(_hot(truth, seed), reference)
        assert not charted["drift_alarm"].any(), charted.filter(pl.col("drift_alarm"))["drift_params"].to_list()
        assert charted["drift_score"].max() < 1.0


def test_a_null_moved_by_003_on_a_hot_night_alarms_on_that_actuator(truth):
    reference = _warm_up(truth)
    for seed in (2, 3, 4):
        charted = detect_drift(_hot(truth, seed, u0_shift={"inlet": 0.03}), reference)
        inlet = charted.filter(pl.col("actuator") == "inlet")
        exhaust = charted.filter(pl.col("actuator") == "exhaust")
        assert inlet["drift_alarm"][-1] and "u0" in inlet["drift_params"][-1].split(",")
        assert not exhaust["drift_alarm"].any()


def test_a_window_is_compared_with_the_reference_at_its_temperature(truth):
    """The same hot night read against the warm-up's hottest windows alone charts alike: the
    colder windows of the reference play no part for it."""
    reference = _warm_up(truth)
    hot = _hot(truth, 5)
    hottest = reference.group_by("actuator", maintain_order=True).agg(pl.all().sort_by("oil_temp_c").tail(5))
    hottest = hottest.explode([c for c in hottest.columns if c != "actuator"]).select(reference.columns)
    a, b = detect_drift(hot, reference), detect_drift(hot, hottest)
    assert a["drift_score"].to_list() == pytest.approx(b["drift_score"].to_list(), rel=1e-9)


def test_recordings_without_an_engine_id_match_their_own_reference_quietly(truth):
    """No meta.json: engine_id is null. The reference of the null engine is used (not another
    engine's), and polars is not asked to compare with None."""
    reference = pl.concat([_warm_up(truth).with_columns(engine_id=pl.lit(None, dtype=pl.Utf8)),
                           _night(truth, "other", np.full(24, 90.0), 7, u0_shift={"inlet": 0.03},
                                  engine_id="E2")])
    hot = _hot(truth, 2, engine_id=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        charted = detect_drift(hot, reference)
    assert not charted["drift_alarm"].any()
    # against E2's null alone, 0.03 away, the same night alarms: the match above was the null engine's
    assert detect_drift(hot, reference.filter(pl.col("engine_id") == "E2"))["drift_alarm"].any()


@pytest.mark.parametrize(("kwargs", "problem"), [
    ({"ewma_lambda": 5.0}, "ewma_lambda"),
    ({"ewma_lambda": 0.0}, "ewma_lambda"),
    ({"ewma_lambda": float("nan")}, "ewma_lambda"),
    ({"limit": -1.0}, "limit"),
    ({"limit": float("inf")}, "limit"),
    ({"baseline_windows": 0}, "baseline_windows"),
    ({"relative_floor": -0.1}, "relative_floor"),
    ({"parameters": ("u0", "U_HI")}, "U_HI"),
    ({"absolute_floor": (("uo", 0.003),)}, "uo"),
    ({"absolute_floor": (("u0", -0.003),)}, "absolute_floor"),
])
def test_settings_out_of_range_are_refused_when_built(kwargs, problem):
    with pytest.raises(UsageError, match=problem):
        DriftSettings(**kwargs)


def test_settings_at_the_ends_of_their_ranges_are_taken():
    DriftSettings(ewma_lambda=1.0, baseline_windows=1, relative_floor=0.0, parameters=("td_s",),
                  absolute_floor=(("td_s", 0.0),))
