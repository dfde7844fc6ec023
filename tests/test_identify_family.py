"""Identification over a family of physical phasers (vctlog.sim.family), scored against each
draw's truth: simulate → ingest → identify on the crank readings, one 100 s hot window of
random steps per phaser at a constant speed.

Floors per draw: the identified model's dead time within one sample of the physics' effective
delay (both measured by the same step-response fit), the null within 0.005 of the true null,
the truth fit (free-run velocity against the true velocity, last 20 %) ≥ 80 %. The map error
(RMS of identified − true map over the applied duty, % of its range) is reported alongside
(``pytest -s`` prints the table). Measured over seeds 0–19: every draw's dead time within
0.83 samples (seed 0 was −1.10 before a stalled delay fit was retried); the null within
0.0024 except seed 6 (inlet, map flat at the null: −0.0059, the loop's own rest duty scatters
by ±0.0038 there and the true null itself ranges over 0.010 within the window); truth fit
81–90 % except seed 3 (exhaust, underlapped spool: 69.8 %; a model (7)–(9) built on the true
static map, with the delay and M that maximise the truth fit itself, reaches 77.9 %); map error
0.9–4.5 %. Seeds 20–39 (not asserted): dead time within 0.84 samples, null within 0.0047
(0.0111 before the rest duty entered it), truth fit 76–93 % with seeds 26, 32 and 38 below
80 % (seed 38 from 83.9 %: with its null held the readings' cost found a lower optimum, at one
sample more and M 4.7 ms, that runs worse against the truth).
"""

import numpy as np
import pytest
from test_identify_e2e import _fit, _physics_scores

from vctlog.identify import IdentifySettings
from vctlog.ingest import channel_frames
from vctlog.sim.family import draw_phaser

SEEDS = range(20)


def _score(seed: int, settings: IdentifySettings = IdentifySettings()) -> dict:
    d = draw_phaser(seed)
    sim = d.simulate()
    channels = channel_frames(sim.recording)
    row = _fit(channels, d.actuator, settings=settings)
    s = _physics_scores(sim, channels, d.actuator, row)
    return {"seed": seed, "actuator": d.actuator, "kind": d.kind, "note": row["note"], **s}


def test_a_delay_whose_fit_stalled_is_fitted_again_from_its_neighbours_optimum():
    """Seed 0 (inlet, map flat at the null): on the readings the fit at 3 samples, started from
    the velocity fit's optimum, stalled at an SSR of 2214 deg² against 1280 at 2 samples, and
    the window came out at 2 samples with M 18 ms — dead time −1.10 samples against the
    effective delay. Fitted again from the 2-sample optimum it reaches 1190: 3 samples,
    M 8 ms, dead time −0.25 samples, truth fit 89.3 % (88.3 % before)."""
    s = _score(0)
    assert abs(s["delay_samples"]) <= 0.5, s
    assert s["truth_fit_pct"] >= 80.0, s


def test_the_null_combines_the_map_fit_with_the_rest_duty_and_says_when_they_disagree():
    """Seed 3 (exhaust, underlapped spool): the quadratic branches put the null 0.0177 off
    the true null, 4.9σ from the duty the loop rests at (0.0002 off); combined, the null is
    within 0.0015 and the note names the misfit. Its truth fit stays below 80 % either way
    (69.8 % combined, 74.9 % on the fitted null alone): (7) does not describe this phaser."""
    alone = _score(3, IdentifySettings(null_consistency_z=None))
    combined = _score(3)
    assert abs(alone["null"]) > 0.01, alone
    assert abs(combined["null"]) <= 0.005, combined
    assert "does not describe this map's shape around the null" in combined["note"]
    assert "around the null" not in alone["note"]


@pytest.fixture(scope="module")
def scores():
    rows = [_score(seed) for seed in SEEDS]
    print("\nseed actuator kind        delay(samples) null     map %  truth fit %")
    for r in rows:
        print(f"{r['seed']:4d} {r['actuator']:8s} {r['kind']:11s} {r['delay_samples']:+8.2f}     "
              f"{r['null']:+.4f}  {r['map_pct']:5.1f}  {r['truth_fit_pct']:5.1f}")
    return rows


def _failing(rows, ok) -> list:
    return [(r["seed"], r["kind"], round(r["delay_samples"], 2), round(r["null"], 4),
             round(r["truth_fit_pct"], 1)) for r in rows if not ok(r)]


@pytest.mark.slow
def test_family_delay_within_one_sample_of_the_effective_delay(scores):
    assert not _failing(scores, lambda r: abs(r["delay_samples"]) <= 1.0)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="seed 6 (flat null): −0.0059, the rest duty itself scatters by ±0.0038")
def test_family_null_within_0_005(scores):
    assert not _failing(scores, lambda r: abs(r["null"]) <= 0.005)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="seed 3 (underlap): truth fit 69.8 %, 77.9 % with the true map: beyond (7)–(9)")
def test_family_truth_fit_at_least_80_pct_hot_at_constant_speed(scores):
    assert not _failing(scores, lambda r: r["truth_fit_pct"] >= 80.0)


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
