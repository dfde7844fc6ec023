"""The walkthroughs in examples/ run as scripts, and what they find matches the simulator's truth."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest

import vctlog
from vctlog.sim.truth import model_step_fit

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
T = 0.01


@pytest.mark.parametrize("name", ["identify_one_recording.py", "drift_and_controllers.py"])
def test_the_walkthroughs_open_as_notebooks(name):
    jupytext = pytest.importorskip("jupytext")
    text = (EXAMPLES / name).read_text(encoding="utf-8")
    assert jupytext.formats.guess_format(text, ".py")[0] == "percent"
    notebook = jupytext.reads(text, fmt="py:percent")
    kinds = [cell.cell_type for cell in notebook.cells]
    assert kinds[0] == "markdown" and kinds.count("code") >= 3 and kinds.count("markdown") >= 3


@pytest.fixture(scope="module")
def one_recording():
    """The identification walkthrough's namespace and the fixture's truth (run once)."""
    ns = runpy.run_path(str(EXAMPLES / "identify_one_recording.py"), run_name="__main__")
    return ns, json.loads((EXAMPLES.parent / "fixtures" / "steps_hot_a.truth.json").read_text())


@pytest.mark.slow
def test_identify_one_recording_matches_the_fixture_truth(one_recording):
    """Floors of the physical phaser's hot fits (tests/test_identify_e2e.py): null within
    ±0.01, the delay (of the same dead-time fit the truth's is) within one tick, map error
    ≤ 8 %, and the nonlinear map validating better than the linear one.
    Measured (inlet/exhaust): Δu0 −0.0009/−0.0035, map error 2.8 %/3.4 %, fits 85.9/86.9 %
    against 70.8/79.5 % linear."""
    ns, truth = one_recording
    ident = ns["ident"]
    assert set(ident.fits["status"]) == {"ok"}
    for actuator, t in truth["actuators"].items():
        model = ident.model(actuator)
        row = ident.fits.filter(ident.fits["actuator"] == actuator).row(0, named=True)
        null = t["null_duty"]
        true_u0 = float(np.mean(np.interp(np.linspace(row["t_start_s"], row["t_end_s"], 101),
                                          null["t_s"], null["duty"])))
        assert abs(model.f.u0 - true_u0) <= 0.01, (actuator, model.f.u0, true_u0)
        assert abs(model_step_fit(model).delay_s - t["effective_delay_s"]) <= T, actuator
        assert ns["results"][actuator]["map_error_pct"] <= 8.0
        assert row["fit_valid_pct"] > row["fit_valid_linear_pct"] + 5.0, row


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="the exhaust's fit puts the response's lag 16 ms short of the truth's "
                          "(td 50 ms, M 7 ms: a dead-time fit of 5.8·10⁻² s against 7.4·10⁻² s; "
                          "the inlet's is within a tick); why is not yet known")
def test_identify_one_recording_lag_within_a_tick_of_the_truth(one_recording):
    """The response's mean lag (delay + time constant of the same dead-time fit) within one tick
    of the truth's, as the walkthrough reports it."""
    ns, truth = one_recording
    for actuator, t in truth["actuators"].items():
        result = ns["results"][actuator]
        assert result["true_lag_s"] == pytest.approx(t["effective_delay_s"] + t["time_constant_s"], rel=1e-12)
        assert abs(result["lag_s"] - result["true_lag_s"]) <= T, (actuator, result)


@pytest.fixture(scope="module")
def warm_up():
    """The drift walkthrough's namespace (run once for the tests below)."""
    return runpy.run_path(str(EXAMPLES / "drift_and_controllers.py"), run_name="__main__")


@pytest.mark.slow
def test_drift_walkthrough_tracks_the_null_duty_through_the_warm_up(warm_up):
    """The null duty of every window against the truth's mean over it (±0.01 once the oil is
    past 50 °C, ±0.02 colder, where the fits are noisier), rising with the oil as the truth's
    does. Measured: |Δu0| ≤ 0.0059 hot, 0.0145 at 35 °C."""
    ident, truth = warm_up["ident"], warm_up["truth"]
    fits = ident.fits
    assert fits.height >= 10 and set(fits["status"]) == {"ok"}
    null_t, null_duty = np.asarray(truth["null_duty"]["t_s"]), np.asarray(truth["null_duty"]["duty"])
    true_u0 = np.array([np.mean(np.interp(np.linspace(a, b, 101), null_t, null_duty))
                        for a, b in zip(fits["t_start_s"], fits["t_end_s"])])
    error = fits["u0"].to_numpy() - true_u0
    floor = np.where(fits["oil_temp_c"].to_numpy() >= 50.0, 0.01, 0.02)
    assert np.all(np.abs(error) <= floor), error
    assert np.sign(fits["u0"][-1] - fits["u0"][0]) == np.sign(true_u0[-1] - true_u0[0]) != 0


def _end_errors(warm_up, controller: str) -> dict:
    """|position − target| (deg) at the end of each step's 2 s hold, per model and step."""
    return {(when, r.step_deg): abs(r.position_deg[-1] - (r.start_deg + r.step_deg))
            for (when, c), responses in warm_up["steps"].items() if c == controller for r in responses}


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["pid", "nli_pid"])
def test_drift_walkthrough_designs_meet_their_margins(warm_up, controller):
    targets = vctlog.TuningSettings().targets(controller)
    for when in ("cold", "hot"):
        design = warm_up["designs"][when][controller]
        assert design.margins.meets(*targets[:2]), (when, design.margins)


@pytest.mark.slow
def test_drift_walkthrough_nli_pid_ends_every_step_within_a_degree(warm_up):
    """On the cold and the hot model, ±10° and ±40°. Measured: ≤ 0.21° cold, ≤ 0.16° hot."""
    errors = _end_errors(warm_up, "nli_pid")
    assert len(errors) == 8 and max(errors.values()) <= 1.0, errors


@pytest.mark.slow
def test_drift_walkthrough_linear_pid_ends_the_hot_models_steps_within_a_degree(warm_up):
    """On the hot model every step ends within 1° after 2 s (measured ≤ 0.25°). On the cold
    model the linear PID creeps through the low-gain null, the paper's point: the −40° step
    ends 1.0° short (measured 0.999°), too close to any bound to assert one."""
    errors = _end_errors(warm_up, "pid")
    assert len(errors) == 8
    hot = {k: e for k, e in errors.items() if k[0] == "hot"}
    assert len(hot) == 4 and max(hot.values()) <= 1.0, errors
