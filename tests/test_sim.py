"""The simulator against the physics it claims (issue: Foundation, 'Tested')."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vctlog.sim import PHASERS, SIMPLIFIED, SimConfig, simulate
from vctlog.sim.bench import BenchPI, PhysicalPlant, SensorSpec, run_loop
from vctlog.sim.engine import COIL_ABOVE_OIL_K, engine_profile
from vctlog.sim.physics import Conditions
from vctlog.sim.truth import null_duty, static_map, steady_velocity


@pytest.fixture(scope="module")
def steps():
    return simulate(SimConfig(scenario="steps", seed=3))


def hot(rpm=1500.0, oil=90.0):
    return Conditions(rpm, oil, oil + COIL_ABOVE_OIL_K)


@pytest.mark.parametrize("name", ["inlet", "exhaust"])
def test_stop_to_stop_slew_is_that_of_a_cam_phaser(name):
    p = PHASERS[name]
    full = static_map(p, hot(), np.array([0.0, 1.0]))
    assert 100.0 <= -full[0] <= 300.0, full
    assert 100.0 <= full[1] <= 300.0, full


@pytest.mark.parametrize("name", ["inlet", "exhaust"])
def test_bench_pi_rests_at_the_null_whatever_the_held_position(name):
    """The paper's evidence for an integrator: the duty converges to one value in steady state."""
    p = PHASERS[name]
    rng = np.random.default_rng(7)
    profile = engine_profile(20.0, dt=0.01, rng=rng, rpm=1500.0, oil_temp_c=90.0)
    events, _ = profile.crank_events()
    rest = []
    for held in (10.0, 30.0, 50.0):
        rec = run_loop(PhysicalPlant(p, profile, y0=held), BenchPI(), np.full(len(profile.t_s), held),
                       profile, events, SensorSpec(), rng.standard_normal(len(events)))
        assert abs(np.mean(rec.position_deg[-500:]) - held) < 0.5
        rest.append(np.mean(rec.duty[-1000:]))
    truth = null_duty(p, hot())
    assert max(rest) - min(rest) < 0.01, rest
    assert abs(np.mean(rest) - truth) < 0.01, (rest, truth)


@pytest.mark.parametrize("name", ["inlet", "exhaust"])
@pytest.mark.parametrize("oil", [20.0, 90.0])
def test_static_map_is_flat_at_null_and_steep_away(name, oil):
    p = PHASERS[name]
    c = hot(oil=oil)
    u0 = null_duty(p, c)
    assert abs(steady_velocity(p, c, u0)) < 0.5

    def slope(u):
        return (steady_velocity(p, c, u + 0.01) - steady_velocity(p, c, u - 0.01)) / 0.02

    at_null = slope(u0)
    assert 0.0 < at_null <= slope(u0 + 0.1) / 3.0
    assert at_null <= slope(u0 - 0.1) / 3.0
    grid = static_map(p, c, np.linspace(0.05, 0.95, 37))
    assert np.all(np.diff(grid) >= -0.5), "the map must be monotonic"


def test_null_duty_rises_with_oil_temperature_through_warmup():
    sim = simulate(SimConfig(scenario="warmup", duration_s=600.0, seed=5, actuators=("inlet",)))
    t = sim.truth.actuators["inlet"]
    oil = sim.truth.frame["oil_temp_c"].to_numpy()
    assert oil[0] < 25.0 and oil[-1] > 80.0
    assert t.null_duty[-1] - t.null_duty[0] > 0.015
    # it follows the oil temperature (the jitter on top is the bench's ±20 rpm speed wander,
    # which moves the supply pressure)
    oil_at = np.interp(t.null_t_s, sim.truth.frame["t_s"].to_numpy(), oil)
    assert np.corrcoef(oil_at, t.null_duty)[0, 1] > 0.9
    # and the loop's own resting duty follows it: the bench PI finds the null.
    duty = sim.recording.ctrl["ivo_duty"].to_numpy()
    ref = sim.recording.ctrl["ivo_ref_deg"].to_numpy()
    pos = sim.truth.frame["inlet_position_deg"].to_numpy()
    # settled on a held reference, off the stops: there the PI's duty is the null
    still = (np.abs(np.gradient(pos)) < 0.005) & (np.abs(ref - pos) < 0.5) & (pos > 2.0)
    early, late = still & (np.arange(len(duty)) < 6000), still & (np.arange(len(duty)) > len(duty) - 6000)
    assert early.sum() > 200 and late.sum() > 200
    assert np.median(duty[late]) - np.median(duty[early]) > 0.01


def test_recording_shape_and_sensor(steps):
    rec = steps.recording
    crank, ctrl = rec.crank, rec.ctrl
    assert rec.actuators == ("inlet", "exhaust")
    assert len(ctrl) == 10_000
    dt = np.diff(crank["time_s"].to_numpy())
    assert np.allclose(dt, 0.02, atol=0.0006)  # 180° at ~1500 rpm
    assert np.all(np.diff(crank["crank_deg"].to_numpy()) == 180.0)
    reading = crank["ivo_deg"].to_numpy()
    assert np.allclose(np.round(reading / 0.1) * 0.1, reading)
    true_at_events = np.interp(crank["time_s"].to_numpy(), steps.truth.frame["t_s"].to_numpy(),
                               steps.truth.frame["inlet_position_deg"].to_numpy())
    err = reading - true_at_events
    assert 0.15 < np.std(err) < 0.3  # 0.2° noise + 0.1° quantisation, plus ≤ 10 ms interpolation
    duty = ctrl["ivo_duty"].to_numpy()
    assert duty.min() == 0.0 and duty.max() == 1.0  # big steps saturate the PI


def test_simulation_is_deterministic(steps):
    again = simulate(SimConfig(scenario="steps", seed=3))
    assert again.recording.crank.equals(steps.recording.crank)
    assert again.recording.ctrl.equals(steps.recording.ctrl)
    other = simulate(SimConfig(scenario="steps", seed=4, duration_s=10.0))
    assert not np.array_equal(other.recording.ctrl["ivo_ref_deg"].to_numpy()[:1000],
                              steps.recording.ctrl["ivo_ref_deg"].to_numpy()[:1000])


def test_truth_delay_and_time_constant_come_from_the_physics(steps):
    for name, t in steps.truth.actuators.items():
        p = PHASERS[name]
        assert t.transport_delay_s == p.transport_delay_s
        # the spool lag adds dead time and a time constant of the order of its own
        assert p.transport_delay_s <= t.effective_delay_s <= p.transport_delay_s + p.spool_tau_hot
        assert 0.5 * p.spool_tau_hot <= t.time_constant_s <= 3.0 * p.spool_tau_hot
        assert np.allclose(t.null_duty, t.null_duty[0], atol=0.006)  # hot soak: steady null


def test_simplified_plant_is_the_sampled_model_exactly():
    """Velocity at the ticks the exact zero-order-hold recursion, position its trapezoid."""
    sim = simulate(SimConfig(plant="simplified", seed=2, duration_s=30.0))
    for name in ("inlet", "exhaust"):
        model = SIMPLIFIED[name]
        duty = sim.recording.ctrl[f"{'ivo' if name == 'inlet' else 'evo'}_duty"].to_numpy()
        v = sim.truth.frame[f"{name}_velocity_deg_s"].to_numpy()
        y = sim.truth.frame[f"{name}_position_deg"].to_numpy()
        a = model.pole
        pred = a * v[:-1] + (1 - a) * model.f(model.delayed(duty))[1:]
        free = (y[1:] > 0.0) & (y[1:] < PHASERS[name].travel_deg) & (y[:-1] > 0.0)
        assert free.mean() > 0.8
        np.testing.assert_allclose(v[1:][free], pred[free], rtol=1e-12, atol=1e-9)
        trapezoid = y[:-1] + 0.005 * (v[:-1] + v[1:])
        np.testing.assert_allclose(y[1:][free], trapezoid[free], rtol=1e-12, atol=1e-9)
        t = sim.truth.actuators[name]
        assert t.model["u0"] == model.f.u0 and t.effective_delay_s == model.td_s


def test_speed_sweep_changes_the_crank_event_spacing():
    sim = simulate(SimConfig(seed=1, duration_s=20.0, rpm=(1000.0, 3000.0), actuators=("exhaust",)))
    crank = sim.recording.crank
    dt = np.diff(crank["time_s"].to_numpy())
    assert dt[0] == pytest.approx(0.03, abs=0.001) and dt[-1] == pytest.approx(0.01, abs=0.0005)
    assert sim.recording.actuators == ("exhaust",)
    assert "ivo_duty" not in sim.recording.ctrl.columns


def test_underlapped_spool_has_the_gain_at_the_null_an_overlapped_one_lacks():
    cond = Conditions(1500.0, 90.0, 90.0 + COIL_ABOVE_OIL_K)
    slope = {}
    for overlap in (-0.04, 0.12):
        p = replace(PHASERS["inlet"], overlap=overlap)
        u0 = null_duty(p, cond)
        v = static_map(p, cond, np.array([u0 - 0.01, u0 + 0.01]))
        slope[overlap] = (v[1] - v[0]) / 0.02
    assert slope[-0.04] > 5.0 * slope[0.12] > 0.0
