"""Identification over a family of physical phasers (vctlog.sim.family), scored against each
draw's truth: simulate → ingest → identify on the crank readings, one 100 s hot window of
random steps per phaser at a constant speed.

Floors per draw: the identified model's dead time within one sample of the physics' effective
delay (both measured by the same step-response fit), the null within 0.005 of the true null,
the truth fit (free-run velocity against the true velocity, last 20 %) ≥ 80 %. The map error
(RMS of identified − true map over the applied duty, % of its range) is reported alongside
(``pytest -s`` prints the table). The controllers are designed on the identified model and
run on the draw's own phaser: the NLI-PID's mean 2 % settling on ±40° steps at most 0.6× the
linear PID's, and its ±10° overshoot below the PID's, on every draw.

Measured over seeds 0–19 (17 keep the velocity fit, the readings fit predicting the validation
velocity worse): dead time within 0.89 samples, null within 0.0030, truth fit 84.0–90.9 %, map
error 0.7–3.1 %, NLI/PID settling 0.25–0.44 (0 on seeds 6 and 16, whose PID never stays in the
2 % band), ±10° overshoot PID 13.9–32.4 % against NLI 7.6–16.0 %. Seeds 20–39 (not asserted):
every draw within the identification floors (dead time within 0.84 samples, null within
0.0046, truth fit 80.6–92.8 %); the settling ratio above 0.6 on seed 20 (0.80, an
underlapped inlet) and the NLI overshooting more on
seeds 24 and 33 (17.7 % against 16.8 %, 14.5 % against 10.6 %).
"""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from functools import partial

import numpy as np
import pytest
from test_identify_e2e import _fit, _model, _physics_scores

from vctlog.control.replay import PhysicsPlant, ReplaySettings, replay_steps
from vctlog.control.tuning import tune
from vctlog.identify import IdentifySettings
from vctlog.ingest import channel_frames
from vctlog.sim.family import draw_phaser

SEEDS = range(20)


def _score(seed: int, settings: IdentifySettings = IdentifySettings(), *, replays: bool = False) -> dict:
    d = draw_phaser(seed)
    sim = d.simulate()
    channels = channel_frames(sim.recording)
    row = _fit(channels, d.actuator, settings=settings)
    s = _physics_scores(sim, channels, d.actuator, row)
    if replays:
        s |= _replay_scores(d, _model(row), row["oil_temp_c"])
    return {"seed": seed, "actuator": d.actuator, "kind": d.kind, "note": row["note"], **s}


CENTRES_DEG = (25.0, 30.0, 35.0)


def _replay_scores(d, model, oil_temp_c: float) -> dict:
    """Both controllers designed on the identified model, replayed on the draw's own phaser
    at its speed: the NLI/PID ratio of the mean 2 % settling time of ±40° steps from three
    mid positions, and the mean overshoot (%) of ±10° steps around the middle."""
    plant = PhysicsPlant(d.params, oil_temp_c)
    settling, overshoot = {}, {}
    for kind in ("pid", "nli_pid"):
        design = tune(kind, model)

        def steps(size, centre):
            settings = ReplaySettings(steps_deg=(size,), centre_deg=centre, rpm=d.rpm,
                                      travel_deg=d.params.travel_deg)
            return [r.metrics for r in replay_steps(design.build, plant, duty0=model.f.u0, settings=settings)]

        settling[kind] = np.mean([m.settling_s for c in CENTRES_DEG for m in steps(40.0, c)])
        overshoot[kind] = np.mean([m.overshoot_pct for m in steps(10.0, None)])
    return {"settling_ratio": settling["nli_pid"] / settling["pid"],
            "overshoot_pid_pct": overshoot["pid"], "overshoot_nli_pct": overshoot["nli_pid"]}


def test_a_delay_whose_fit_stalled_is_fitted_again_from_its_neighbours_optimum():
    """Seed 0 (inlet, map flat at the null): on the readings the fit at 3 samples, started from
    the velocity fit's optimum, stalled at an SSR of 2214 deg² against 1280 at 2 samples, and
    the window came out at 2 samples with M 18 ms — dead time −1.10 samples against the
    effective delay. Fitted again from the 2-sample optimum it reaches 1190: 3 samples,
    M 8 ms, dead time −0.25 samples, truth fit 89.3 % (88.3 % before). (By default this
    window now keeps its velocity fit, which predicts the validation velocity better.)"""
    s = _score(0, IdentifySettings(readings_max_loss_pct=None))
    assert abs(s["delay_samples"]) <= 0.5, s
    assert s["truth_fit_pct"] >= 80.0, s


def test_the_null_combines_the_map_fit_with_the_rest_duty_and_says_when_they_disagree():
    """Seed 3 (exhaust, underlapped spool) fitted on the readings alone: the quadratic branches
    put the null 0.0177 off the true null, 4.9σ from the duty the loop rests at (0.0002 off);
    combined, the null is within 0.0015 and the note names the misfit."""
    on_readings = IdentifySettings(readings_max_loss_pct=None)
    alone = _score(3, replace(on_readings, null_consistency_z=None))
    combined = _score(3, on_readings)
    assert abs(alone["null"]) > 0.01, alone
    assert abs(combined["null"]) <= 0.005, combined
    assert "does not describe this map's shape around the null" in combined["note"]
    assert "around the null" not in alone["note"]


@pytest.mark.parametrize("seed", [3, 21])
def test_a_readings_fit_that_predicts_the_velocity_worse_gives_way_to_the_velocity_fit(seed):
    """Underlapped spools (seed 21 is held out of the floors' draws): on the readings the fit
    finds a short ``M`` (2–4 ms) and a map with a third of the true slope at the null, truth
    fit 69.8 %/80.4 %; it predicts the validation velocity 13.5/10.4 points worse than the fit
    on the velocity, which is kept: truth fit 83.8 %/91.9 %, map error 0.7 %/0.5 %."""
    on_readings = _score(seed, IdentifySettings(readings_max_loss_pct=None))
    kept = _score(seed)
    assert "kept the fit on the velocity" in kept["note"]
    assert kept["truth_fit_pct"] >= on_readings["truth_fit_pct"] + 3.0, (kept, on_readings)
    assert kept["map_pct"] < on_readings["map_pct"]
    assert abs(kept["delay_samples"]) <= 1.0 and abs(kept["null"]) <= 0.005, kept


@pytest.fixture(scope="module")
def scores():
    # the draws are independent: one process per core halves the suite's longest fixture
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("forkserver")) as pool:
        rows = list(pool.map(partial(_score, replays=True), SEEDS))
    print("\nseed actuator kind        delay(samples) null     map %  truth fit %  NLI/PID 40°  10° overshoot PID/NLI %")
    for r in rows:
        print(f"{r['seed']:4d} {r['actuator']:8s} {r['kind']:11s} {r['delay_samples']:+8.2f}     "
              f"{r['null']:+.4f}  {r['map_pct']:5.1f}  {r['truth_fit_pct']:5.1f}        {r['settling_ratio']:5.2f}"
              f"        {r['overshoot_pid_pct']:5.1f} / {r['overshoot_nli_pct']:5.1f}")
    return rows


def _failing(rows, ok) -> list:
    return [(r["seed"], r["kind"], round(r["delay_samples"], 2), round(r["null"], 4),
             round(r["truth_fit_pct"], 1), round(r["settling_ratio"], 2)) for r in rows if not ok(r)]


@pytest.mark.slow
def test_family_delay_within_one_sample_of_the_effective_delay(scores):
    assert not _failing(scores, lambda r: abs(r["delay_samples"]) <= 1.0)


@pytest.mark.slow
def test_family_null_within_0_005(scores):
    assert not _failing(scores, lambda r: abs(r["null"]) <= 0.005)


@pytest.mark.slow
def test_family_truth_fit_at_least_80_pct_hot_at_constant_speed(scores):
    assert not _failing(scores, lambda r: r["truth_fit_pct"] >= 80.0)


@pytest.mark.slow
def test_family_nli_settles_40pct_faster_on_40deg_steps_on_each_phaser(scores):
    """The paper's result on every draw, controllers designed on the identified model and run
    on the phaser itself (a PID that never settles counts as infinitely slow: ratio 0)."""
    assert not _failing(scores, lambda r: r["settling_ratio"] <= 0.6)


@pytest.mark.slow
def test_family_nli_overshoots_less_on_10deg_steps_on_each_phaser(scores):
    assert not _failing(scores, lambda r: r["overshoot_nli_pct"] < r["overshoot_pid_pct"])


def test_family_draws_are_fixed_and_span_the_ranges():
    draws = [draw_phaser(s) for s in SEEDS]
    assert draws[3] == draw_phaser(3)
    p = [d.params for d in draws]
    assert {d.actuator for d in draws} == {"inlet", "exhaust"}
    assert any(q.overlap < 0 for q in p) and any(q.overlap >= 0.14 for q in p)
    assert all(0.02 <= q.transport_delay_s <= 0.06 and 0.005 <= q.spool_tau_hot <= 0.025 for q in p)
    assert all(0.1 <= d.sensor.noise_deg <= 0.5 for d in draws)
    assert len({d.sensor.quant_deg for d in draws}) > 1
    assert np.ptp([d.rpm for d in draws]) > 800.0
    assert draw_phaser(0, sweep=True).rpm == (1000.0, 3000.0)
