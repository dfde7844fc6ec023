"""The cam Kalman estimator (vctlog.estimate) against known truth.

The truth is generated here: a hydraulic actuator under position control following random
2 s reference steps — velocity command ``clip(K·(ref − y), ±250 deg/s)`` with ``K = 8 /s``
(about the crossover of the paper's NLI-PID loop, 8.25 rad/s), the velocity following it
with a first-order lag of 40 ms, end stops at 0 and 60° where the vane stops dead —
integrated at 0.1 ms. Crank events every 180° from an engine-speed profile (constant
1500 rpm, or a 1000→3000→1000 rpm sweep); readings are the true position at each event
plus N(0, 0.2²) deg, quantised to 0.1°; ticks every 10 ms on their own clock. The
requirements are checked once more on realistic truth, the physical simulator
(:mod:`vctlog.sim`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import polars as pl
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter, rts_smoother

from vctlog import ACTUATORS
from vctlog.estimate import CamEstimate, KalmanSettings, estimate_cam
from vctlog.estimate.cam import KICK_STD, PRIOR_DERIVATIVE_STD, STOP_TOL_SIGMAS
from vctlog.estimate.kalman import NodeSequence, initial_state
from vctlog.estimate import noise
from vctlog.estimate.noise import (
    adaptive_process_noise,
    process_noise_moment_matched,
    quantisation_step,
    total_noise_std,
)
from vctlog.estimate.stops import detect_end_stops
from vctlog.errors import UsageError
from vctlog.sim import SimConfig, simulate

FINE_DT = 1e-4
SENSOR_STD = 0.2
QUANT = 0.1
TRAVEL = (0.0, 60.0)
DURATION = 120.0


@numba.njit(cache=True)
def _actuator(ref, dt, gain, lag_s, slew, lo, hi):
    n = ref.size
    y = np.empty(n)
    v = np.empty(n)
    yy = 30.0
    vv = 0.0
    for k in range(n):
        command = min(max(gain * (ref[k] - yy), -slew), slew)
        vv += (command - vv) * dt / lag_s
        yy += vv * dt
        if yy <= lo:
            yy, vv = lo, max(vv, 0.0)
        elif yy >= hi:
            yy, vv = hi, min(vv, 0.0)
        y[k] = yy
        v[k] = vv
    return y, v


@dataclass(frozen=True)
class Bench:
    """A synthetic recording with its truth: readings at crank events, truth at the events
    (before the sensor) and at the ticks."""

    event_t: np.ndarray
    reading: np.ndarray
    true_event_pos: np.ndarray
    tick_t: np.ndarray
    true_pos: np.ndarray
    true_vel: np.ndarray


def crank_event_times(t: np.ndarray, rpm: np.ndarray, phase_deg: float) -> np.ndarray:
    """Times (s) at which the crank passes each multiple of 180°, from the speed on grid t."""
    theta = phase_deg + np.concatenate([[0.0], np.cumsum(rpm[:-1] * 6.0 * np.diff(t))])
    k = np.arange(np.ceil(theta[0] / 180.0), np.floor(theta[-1] / 180.0))
    return np.interp(k * 180.0, theta, t)


def actuator_bench(profile: str, seed: int, duration: float = DURATION) -> Bench:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, FINE_DT)
    steps = rng.uniform(TRAVEL[0] - 8.0, TRAVEL[1] + 8.0, int(duration / 2.0) + 1)
    y, v = _actuator(steps[(t // 2.0).astype(np.int64)], FINE_DT, 8.0, 0.04, 250.0, *TRAVEL)
    if profile == "const":
        rpm = np.full_like(t, 1500.0)
    else:
        rpm = 2000.0 - 1000.0 * np.cos(2.0 * np.pi * t / 40.0)
    event_t = crank_event_times(t, rpm, rng.uniform(0.0, 180.0))
    at_events = np.interp(event_t, t, y)
    tick_t = np.arange(0.003, duration, 0.01)
    return Bench(
        event_t,
        sensor_reading(at_events, rng),
        at_events,
        tick_t,
        np.interp(tick_t, t, y),
        np.interp(tick_t, t, v),
    )


def sensor_reading(true_deg: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The sensor: + N(0, SENSOR_STD²), quantised to QUANT."""
    return np.round((true_deg + rng.normal(0.0, SENSOR_STD, true_deg.size)) / QUANT) * QUANT


def finite_difference_velocity(event_t: np.ndarray, reading: np.ndarray, tick_t: np.ndarray) -> np.ndarray:
    """Central differences of the readings at the events, interpolated to the ticks (deg/s)."""
    ok = np.isfinite(reading)
    t, z = event_t[ok], reading[ok]
    return np.interp(tick_t, t[1:-1], (z[2:] - z[:-2]) / (t[2:] - t[:-2]))


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module", params=["const", "sweep"])
def bench(request) -> Bench:
    return actuator_bench(request.param, seed=1)


@pytest.fixture(scope="module")
def estimate(bench) -> CamEstimate:
    return estimate_cam(bench.event_t, bench.reading, bench.tick_t)


def usable(est: CamEstimate) -> np.ndarray:
    return est.valid & ~est.at_stop


def test_smoothed_velocity_error_is_at_most_half_that_of_finite_differences(bench, estimate):
    m = usable(estimate)
    fd = finite_difference_velocity(bench.event_t, bench.reading, bench.tick_t)
    kalman_err = rms(estimate.velocity_deg_s[m] - bench.true_vel[m])
    fd_err = rms(fd[m] - bench.true_vel[m])
    assert kalman_err <= 0.5 * fd_err, (kalman_err, fd_err)


def test_position_error_is_below_the_sensor_noise(bench, estimate):
    m = usable(estimate)
    assert rms(estimate.position_deg[m] - bench.true_pos[m]) <= SENSOR_STD


def test_smoother_beats_the_filter(bench, estimate):
    causal = estimate_cam(bench.event_t, bench.reading, bench.tick_t, KalmanSettings(smoother=False))
    m = usable(estimate)
    smoothed_err = rms(estimate.velocity_deg_s[m] - bench.true_vel[m])
    filtered_err = rms(causal.velocity_deg_s[m] - bench.true_vel[m])
    assert smoothed_err < 0.5 * filtered_err
    assert np.all(estimate.velocity_std_deg_s[m] <= causal.velocity_std_deg_s[m] * (1 + 1e-9))


def test_noise_rule_recovers_sensor_noise_and_quantisation(estimate):
    used = estimate.settings
    assert used.quant_deg == pytest.approx(QUANT, abs=1e-9)
    assert used.sensor_std_deg == pytest.approx(SENSOR_STD, rel=0.05)
    assert used.meas_var_deg2 == pytest.approx(SENSOR_STD**2 + QUANT**2 / 12, rel=0.1)


def test_the_noise_estimate_in_blocks_is_the_one_over_all_readings(bench, monkeypatch):
    whole = total_noise_std(bench.event_t, bench.reading)
    # the residuals are per reading: blocks that overlap by the cubic's four neighbours give
    # them all, in order, and the same robust std
    for block in (1, 7, 1000):
        monkeypatch.setattr(noise, "_BLOCK", block)
        assert total_noise_std(bench.event_t, bench.reading) == whole
    assert whole == pytest.approx(np.sqrt(SENSOR_STD**2 + QUANT**2 / 12), rel=0.1)


def test_velocity_std_is_honest_where_the_actuator_moves(bench, estimate):
    m = usable(estimate) & (np.abs(bench.true_vel) > 20.0)
    z = (estimate.velocity_deg_s[m] - bench.true_vel[m]) / estimate.velocity_std_deg_s[m]
    assert 0.5 < rms(z) < 2.0


def test_innovations_are_consistent_on_the_actuator(bench, estimate):
    # The level of the adaptive process noise is set so that this holds (noise rule step 6):
    # what it checks is that the rescale converged on the actuator; the tests below check
    # the noise model against data it was not fitted to.
    inn = estimate.innovations
    assert inn.consistent, (inn.mean_nis, inn.band)
    # every reading is an update except the first (the prior) and the end-stop impacts: every
    # arrival of the true position at a stop is an impact within two events of it, and every
    # impact is within a degree of a stop. (A hover just inside a stop reads as a few impacts
    # more: seed 1 has 9 arrivals and 13/17 impacts, the extra ones in one hover each.)
    skipped = np.flatnonzero(np.isnan(inn.nis))
    assert skipped[0] == 0
    true = bench.true_event_pos
    pinned = (true <= TRAVEL[0]) | (true >= TRAVEL[1])
    near = (true <= TRAVEL[0] + 1.0) | (true >= TRAVEL[1] - 1.0)
    arrivals = np.flatnonzero(pinned[1:] & ~pinned[:-1]) + 1
    assert arrivals.size >= 5
    assert all(np.min(np.abs(skipped - k)) <= 2 for k in arrivals)
    assert near[skipped[1:]].all()
    assert skipped.size - 1 <= 2 * arrivals.size
    assert inn.count == inn.nis.size - skipped.size


def test_fitted_noise_model_predicts_a_second_noise_draw(bench, estimate):
    # The same motion read again with fresh sensor noise, filtered with the noise model (R, q
    # and the per-step factors) fitted to the first draw: its mean NIS is no longer pinned.
    # It sits a few per cent above 1 — the share of the first draw's noise the factors
    # absorbed (0–9 % on the physical simulator) — and a profile that fitted the noise rather
    # than the motion, or an R far off, would move it out of this window.
    used = estimate.settings
    R = used.meas_var_deg2
    first = bench.reading
    stops = detect_end_stops(first, STOP_TOL_SIGMAS * np.sqrt(R), used.stop_min_events)
    kick_var = np.square(KICK_STD[:2])
    x0, P0 = initial_state("cv", first[0], R, PRIOR_DERIVATIVE_STD)
    q, factors = adaptive_process_noise(NodeSequence("cv", bench.event_t, first, stops.impact, x0, P0, R, kick_var))
    assert q == pytest.approx(used.process_noise)
    second = sensor_reading(bench.true_event_pos, np.random.default_rng(99))
    x0_second, _ = initial_state("cv", second[0], R, PRIOR_DERIVATIVE_STD)
    fresh = NodeSequence("cv", bench.event_t, second, stops.impact, x0_second, P0, R, kick_var).mean_nis(q * factors)
    assert 0.97 < fresh < 1.08, fresh


@pytest.fixture(scope="module", params=[1500.0, (1000.0, 3000.0)], ids=["1500rpm", "sweep"])
def physical(request):
    """60 s of the physical simulator's bench test (both phasers under the bench's PI loop)."""
    return simulate(SimConfig(seed=22, duration_s=60.0, rpm=request.param))


@pytest.mark.parametrize("name", list(ACTUATORS))
def test_requirements_hold_on_the_physical_simulator(physical, name):
    # Realistic truth: the simulator's mean motion under cam-torque ripple, valve lag and end
    # stops. Velocity at most half the error of central differences, position within the
    # sensor noise, and the innovations in their band (by the noise rule's construction,
    # step 6; the rule before it left the mean NIS at 0.89–0.96 here).
    crank, truth = physical.recording.crank, physical.truth.frame
    event_t, reading = crank["time_s"].to_numpy(), crank[f"{ACTUATORS[name]}_deg"].to_numpy()
    ticks = truth["t_s"].to_numpy()
    est = estimate_cam(event_t, reading, ticks)
    use = usable(est) & (ticks > ticks[0] + 0.1) & (ticks < ticks[-1] - 0.1)
    true_vel = truth[f"{name}_velocity_deg_s"].to_numpy()
    fd = finite_difference_velocity(event_t, reading, ticks)
    assert rms(est.velocity_deg_s[use] - true_vel[use]) <= 0.5 * rms(fd[use] - true_vel[use])
    assert rms(est.position_deg[use] - truth[f"{name}_position_deg"].to_numpy()[use]) <= SENSOR_STD
    assert est.innovations.consistent, (est.innovations.mean_nis, est.innovations.band)
    assert est.settings.sensor_std_deg == pytest.approx(SENSOR_STD, rel=0.05)


@numba.njit(cache=True)
def _integrated_white_noise(t, density, order, seed):
    """Exact samples of (position, its derivatives) driven by white noise of the given
    spectral density in the ``order``-th derivative (1: white acceleration … cv)."""
    np.random.seed(seed)
    d = order + 1
    x = np.zeros(d)
    out = np.empty(t.size)
    out[0] = 0.0
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        # sample the exact discretised step: Cholesky of Q(dt)
        Q = np.empty((d, d))
        fact = np.ones(2 * d)
        for i in range(1, 2 * d):
            fact[i] = fact[i - 1] * i
        for i in range(d):
            for j in range(d):
                m = 2 * d - 1 - i - j
                Q[i, j] = density * dt**m / (m * fact[d - 1 - i] * fact[d - 1 - j])
        L = np.linalg.cholesky(Q)
        w = L @ np.random.standard_normal(d)
        xn = np.zeros(d)
        for i in range(d):
            for j in range(i, d):
                xn[i] += dt ** (j - i) / fact[j - i] * x[j]
        x = xn + w
        out[k] = x[0]
    return out


@pytest.mark.parametrize("model, density", [("cv", 2.0e3), ("ca", 2.0e6)])
def test_forward_filter_is_consistent_where_the_model_is_true(model, density):
    # A trajectory drawn from the model itself, sampled at the sweep's irregular crank events,
    # with the same sensor noise and quantiser: the mean NIS of the forward filter must lie in
    # its chi-square band — this checks the discretisation for irregular steps, the noise rule
    # and the likelihood fit together.
    rng = np.random.default_rng(7)
    t = np.arange(0.0, DURATION, 1e-3)
    event_t = crank_event_times(t, 2000.0 - 1000.0 * np.cos(2.0 * np.pi * t / 40.0), 30.0)
    pos = _integrated_white_noise(event_t, density, 1 if model == "cv" else 2, 11)
    reading = sensor_reading(pos, rng)
    # estimates at the events themselves, where the truth is known
    constant = KalmanSettings(model=model, end_stops=False, adaptive_noise=False)
    est = estimate_cam(event_t, reading, event_t, constant)
    inn = est.innovations
    assert inn.band[0] <= inn.mean_nis <= inn.band[1], (inn.mean_nis, inn.band)
    assert est.settings.process_noise == pytest.approx(density, rel=0.1)
    # on a homogeneous process the adaptive factors only scatter around 1: that costs a
    # little accuracy against the constant q the model calls for, no more
    adaptive = estimate_cam(event_t, reading, event_t, KalmanSettings(model=model, end_stops=False))
    assert rms(adaptive.position_deg - pos) <= 1.1 * rms(est.position_deg - pos)


@pytest.mark.parametrize("model, density", [("cv", 2.0e3), ("ca", 2.0e6)])
def test_moment_matched_level_recovers_the_density_where_the_model_is_true(model, density):
    # Rule step 6 on its own, every factor 1: where the model is true the moment condition
    # estimates the same q as the likelihood (less efficiently), from any starting level.
    rng = np.random.default_rng(7)
    t = np.arange(0.0, DURATION, 1e-3)
    event_t = crank_event_times(t, 2000.0 - 1000.0 * np.cos(2.0 * np.pi * t / 40.0), 30.0)
    reading = sensor_reading(_integrated_white_noise(event_t, density, 1 if model == "cv" else 2, 11), rng)
    R = SENSOR_STD**2 + QUANT**2 / 12
    x0, P0 = initial_state(model, reading[0], R, PRIOR_DERIVATIVE_STD)
    common = (model, event_t, reading, np.zeros(event_t.size, dtype=bool), x0, P0)
    kick_var = np.square(KICK_STD[: 2 if model == "cv" else 3])
    for start in (density / 30.0, density, density * 30.0):
        q = process_noise_moment_matched(NodeSequence(*common, R, kick_var), np.ones(event_t.size), start)
        assert q == pytest.approx(density, rel=0.15), (start, q)
        assert NodeSequence(*common, R, kick_var).mean_nis(q) == pytest.approx(1.0, abs=0.01)


def test_nan_readings_are_skipped():
    b = actuator_bench("sweep", seed=2, duration=40.0)
    rng = np.random.default_rng(3)
    dropped = rng.random(b.reading.size) < 0.05
    with_nan = np.where(dropped, np.nan, b.reading)
    est = estimate_cam(b.event_t, with_nan, b.tick_t)
    without = estimate_cam(b.event_t[~dropped], b.reading[~dropped], b.tick_t)
    np.testing.assert_allclose(est.velocity_deg_s, without.velocity_deg_s, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(est.valid, without.valid)
    assert np.all(np.isnan(est.innovations.nis[dropped]))
    assert est.innovations.count == without.innovations.count


def test_a_long_gap_is_flagged_invalid_and_grows_the_uncertainty():
    b = actuator_bench("const", seed=3, duration=40.0)
    gap = (b.event_t > 20.0) & (b.event_t < 20.3)
    est = estimate_cam(b.event_t, np.where(gap, np.nan, b.reading), b.tick_t)
    last_before = b.event_t[~gap & (b.event_t <= 20.0)][-1]
    first_after = b.event_t[~gap & (b.event_t >= 20.3)][0]
    inside = (b.tick_t > last_before) & (b.tick_t < first_after)
    assert inside.sum() >= 29
    assert not est.valid[inside].any()
    assert np.all(np.isfinite(est.velocity_deg_s[inside]))
    mid = np.argmin(np.abs(b.tick_t - 0.5 * (last_before + first_after)))
    assert est.position_std_deg[mid] > 3.0 * np.median(est.position_std_deg[est.valid])
    around = (np.abs(b.tick_t - 20.15) < 1.0) & ~inside
    assert est.valid[around].all()


def test_ticks_outside_the_readings_are_invalid_and_empty():
    b = actuator_bench("const", seed=4, duration=10.0)
    ticks = np.arange(-0.5, 10.5, 0.01)
    est = estimate_cam(b.event_t, b.reading, ticks)
    outside = (ticks < b.event_t[0]) | (ticks > b.event_t[-1])
    assert outside.sum() > 90
    assert not est.valid[outside].any()
    assert np.all(np.isnan(est.position_deg[outside]))
    assert est.valid[~outside].mean() > 0.99


def test_stop_levels_are_the_same_taken_a_block_at_a_time(bench, estimate, monkeypatch):
    # a long recording's running median is taken a block of windows at a time; blocks of 7
    # windows, cut anywhere against the plateaus, find the levels the whole pass finds
    from vctlog.estimate import stops

    tol = STOP_TOL_SIGMAS * estimate.settings.meas_std_deg
    whole = stops.stop_levels(bench.reading[np.isfinite(bench.reading)], tol, 5)
    monkeypatch.setattr(stops, "_MEDIAN_BLOCK", 7)
    assert stops.stop_levels(bench.reading[np.isfinite(bench.reading)], tol, 5) == whole
    assert whole == estimate.settings.end_stop_levels_deg


def test_end_stops_are_found_and_flagged(bench, estimate):
    # holds just inside the travel pull the plateau medians in by up to a quantisation step
    lo, hi = estimate.settings.end_stop_levels_deg
    assert lo == pytest.approx(TRAVEL[0], abs=0.2)
    assert hi == pytest.approx(TRAVEL[1], abs=0.2)
    pinned = (bench.true_pos <= TRAVEL[0]) | (bench.true_pos >= TRAVEL[1])
    # ticks pinned at a stop for more than 0.15 s either side are all flagged
    width = 15
    long_pinned = np.convolve(pinned, np.ones(2 * width + 1), "same") == 2 * width + 1
    assert long_pinned.sum() > 500
    assert estimate.at_stop[long_pinned].all()
    # and what is flagged sits at a stop or within a degree of it
    near = (bench.true_pos <= TRAVEL[0] + 1.0) | (bench.true_pos >= TRAVEL[1] - 1.0)
    assert near[estimate.at_stop].mean() > 0.95
    assert rms(estimate.velocity_deg_s[long_pinned]) < 2.0


def test_constant_acceleration_model_is_selectable_and_beats_finite_differences(bench):
    est = estimate_cam(bench.event_t, bench.reading, bench.tick_t, KalmanSettings(model="ca"))
    m = usable(est)
    fd = finite_difference_velocity(bench.event_t, bench.reading, bench.tick_t)
    assert est.settings.model == "ca"
    assert rms(est.velocity_deg_s[m] - bench.true_vel[m]) <= 0.7 * rms(fd[m] - bench.true_vel[m])


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_equal_to_filterpy_on_a_short_record(model):
    b = actuator_bench("sweep", seed=5, duration=6.0)
    reading = b.reading.copy()
    reading[[7, 8, 30]] = np.nan
    settings = KalmanSettings(
        model=model,
        sensor_std_deg=SENSOR_STD,
        quant_deg=QUANT,
        process_noise=3.0e4 if model == "cv" else 3.0e7,
        end_stops=False,
    )
    ours = estimate_cam(b.event_t, reading, b.tick_t, settings)

    # the reference: filterpy's own predict/update loop over the same time-ordered readings
    # and ticks (a reading before a tick at the same instant), then its RTS smoother
    d = 2 if model == "cv" else 3
    ok = np.isfinite(reading)
    ev_t, ev_z = b.event_t[ok], reading[ok]
    ticks = b.tick_t[(b.tick_t >= ev_t[0]) & (b.tick_t <= ev_t[-1])]
    kind = np.concatenate([np.zeros(ev_t.size), np.ones(ticks.size)])
    times = np.concatenate([ev_t, ticks])
    values = np.concatenate([ev_z, np.full(ticks.size, np.nan)])
    order = np.lexsort((kind, times))
    times, values, kind = times[order], values[order], kind[order]
    R = settings.meas_var_deg2
    kf = KalmanFilter(dim_x=d, dim_z=1)
    kf.x = np.zeros(d)
    kf.x[0] = values[0]
    kf.P = np.diag([R, *(s**2 for s in PRIOR_DERIVATIVE_STD[: d - 1])])
    kf.R = np.array([[R]])
    kf.H = np.eye(1, d)
    xs, Ps, Fs, Qs = [kf.x.copy()], [kf.P.copy()], [], []
    for k in range(1, times.size):
        dt = times[k] - times[k - 1]
        F = np.eye(d)
        for i in range(d - 1):
            F[i, i + 1] = dt
        if d == 3:
            F[0, 2] = dt * dt / 2
        Q = Q_continuous_white_noise(d, dt, settings.process_noise)
        kf.predict(F=F, Q=Q)
        if np.isfinite(values[k]):
            kf.update(values[k])
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
        Fs.append(F)
        Qs.append(Q)
    Fs.append(np.eye(d))
    Qs.append(np.zeros((d, d)))
    x_ref, P_ref, _, _ = rts_smoother(np.array(xs), np.array(Ps), Fs, Qs)
    on_tick = kind == 1
    inside = (b.tick_t >= ev_t[0]) & (b.tick_t <= ev_t[-1])
    for i, (mean, std) in enumerate(
        [(ours.position_deg, ours.position_std_deg), (ours.velocity_deg_s, ours.velocity_std_deg_s)]
    ):
        scale = max(1.0, np.abs(x_ref[:, i]).max())
        np.testing.assert_allclose(mean[inside], x_ref[on_tick, i], rtol=0, atol=1e-9 * scale)
        # filterpy inverts the predicted covariance with np.linalg.inv; against a long-double
        # reference its own variances are off by up to ~2e-9 of their range where the diffuse
        # prior still dominates (ours by ~1e-12), hence 1e-8 here
        var_scale = np.abs(P_ref[:, i, i]).max()
        np.testing.assert_allclose(std[inside] ** 2, P_ref[on_tick, i, i], rtol=0, atol=1e-8 * var_scale)


def test_to_frame_holds_every_tick_and_nulls_for_no_estimate():
    b = actuator_bench("const", seed=6, duration=5.0)
    ticks = np.arange(-0.1, 5.0, 0.01)
    est = estimate_cam(b.event_t, b.reading, ticks)
    frame = est.to_frame()
    assert frame.columns == [
        "t_s",
        "position_deg",
        "velocity_deg_s",
        "position_std_deg",
        "velocity_std_deg_s",
        "valid",
        "at_stop",
        "noise_factor",
    ]
    assert frame.height == ticks.size
    assert frame.schema["valid"] == pl.Boolean
    # ticks outside the readings: null estimates, not valid; inside: the estimate's own numbers
    inside = (ticks >= b.event_t[0]) & (ticks <= b.event_t[-1])
    assert 0 < inside.sum() < ticks.size
    for col in ("position_deg", "velocity_deg_s", "position_std_deg", "velocity_std_deg_s", "noise_factor"):
        assert frame[col].is_null().to_numpy().tolist() == (~inside).tolist(), col
        np.testing.assert_allclose(frame[col].to_numpy()[inside], getattr(est, col)[inside], rtol=1e-15, err_msg=col)
    assert not frame["valid"].to_numpy()[~inside].any() and frame["valid"].to_numpy()[inside].all()
    np.testing.assert_allclose(frame["t_s"].to_numpy(), ticks, rtol=1e-15)
    # and they are the actuator's position, to within the sensor noise
    true_pos = np.interp(ticks[inside], b.tick_t, b.true_pos)
    assert rms(frame["position_deg"].to_numpy()[inside] - true_pos) < SENSOR_STD


def test_quantisation_step_is_found_only_on_a_lattice():
    rng = np.random.default_rng(8)
    continuous = rng.normal(20.0, 5.0, 5000)
    assert quantisation_step(continuous) == 0.0
    assert quantisation_step(np.round(continuous / 0.25) * 0.25) == pytest.approx(0.25)


def test_bad_inputs_are_refused():
    t = np.arange(10) * 0.02
    with pytest.raises(ValueError, match="increasing"):
        estimate_cam(t[::-1], np.zeros(10), t)
    with pytest.raises(ValueError, match="valid readings"):
        estimate_cam(t, np.full(10, np.nan), t)
    with pytest.raises(UsageError, match="model"):
        KalmanSettings(model="xyz")


@pytest.mark.parametrize(("kwargs", "problem"), [
    ({"sensor_std_deg": -0.1}, "sensor_std_deg"),
    ({"quant_deg": float("nan")}, "quant_deg"),
    ({"process_noise": 0.0}, "process_noise"),
    ({"gap_s": 0.0}, "gap_s"),
    ({"stop_min_events": 1}, "stop_min_events"),
    ({"end_stop_levels_deg": (60.0, 0.0)}, "end_stop_levels_deg"),
])
def test_settings_out_of_range_are_usage_errors_like_the_other_settings(kwargs, problem):
    with pytest.raises(UsageError, match=problem):
        KalmanSettings(**kwargs)


def test_readings_that_never_change_still_give_an_estimate():
    t = np.arange(200) * 0.02
    est = estimate_cam(t, np.full(200, 12.5), np.arange(0.0, 4.0, 0.01))
    assert est.valid[2:-2].all()
    np.testing.assert_allclose(est.position_deg[est.valid], 12.5, atol=1e-6)
    np.testing.assert_allclose(est.velocity_deg_s[est.valid], 0.0, atol=1e-3)
    assert not est.at_stop.any()
