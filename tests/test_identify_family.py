"""Identification over a family of physical phasers (vctlog.sim.family), scored against each
draw's truth: simulate → ingest → identify on the crank readings, one 100 s hot window of
random steps per phaser at a constant speed.

Floors per draw: the identified model's dead time within one sample of the physics' effective
delay (both measured by the same step-response fit), the null within 0.005 of the true null,
the truth fit (free-run velocity against the true velocity, last 20 %) ≥ 80 %. The map error
(RMS of identified − true map over the applied duty, % of its range) is reported alongside
(``pytest -s`` prints the table). Measured over seeds 0–19: 16 draws meet every floor; dead
time −1.10 samples on seed 0 (inlet, td 2 with M 18 ms against an effective delay of 3.06
samples); null +0.0177 on seed 3 (exhaust, underlapped spool: truth fit 74.9 %, map error
4.7 %), +0.0092 on seed 4 and −0.0068 on seed 6; truth fit 81–90 % elsewhere, map error
0.9–4.7 %.
"""

import numpy as np
import pytest
from test_identify_e2e import _fit, _physics_scores

from vctlog.ingest import channel_frames
from vctlog.sim.family import draw_phaser

SEEDS = range(20)


def _score(seed: int) -> dict:
    d = draw_phaser(seed)
    sim = d.simulate()
    channels = channel_frames(sim.recording)
    s = _physics_scores(sim, channels, d.actuator, _fit(channels, d.actuator))
    return {"seed": seed, "actuator": d.actuator, "kind": d.kind, **s}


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
@pytest.mark.xfail(strict=True, raises=AssertionError, reason="seed 0: dead time −1.10 samples")
def test_family_delay_within_one_sample_of_the_effective_delay(scores):
    assert not _failing(scores, lambda r: abs(r["delay_samples"]) <= 1.0)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="null +0.0177 (seed 3, underlap), +0.0092 (seed 4), −0.0068 (seed 6)")
def test_family_null_within_0_005(scores):
    assert not _failing(scores, lambda r: abs(r["null"]) <= 0.005)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason="seed 3 (underlap): truth fit 74.9 %")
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
