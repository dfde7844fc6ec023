"""Closed-loop test data from the simplified model (7)–(8): a detuned bench PI on a noisy
position reading, random 2 s reference steps over a 0–60° travel with end stops.

Test support only (the product's simulator is ``vctlog.sim``): the plant is the model with the
parameters of an :class:`vctlog.model.ActuatorModel`, optionally with its null duty and gains
ramping over the recording (a warm-up), so identification results can be scored against known
truth. It is written here from the sampling convention itself, not from vctlog's code: the duty
``u[k]`` computed at ``t_k`` is held until ``t_{k+1}`` and reaches the valve ``td`` ticks later;
the velocity at ``t_k`` is (8) solved exactly over each tick, ``v[k] = e^{−T/M}·v[k−1] +
(1 − e^{−T/M})·f(u[k − 1 − td])``; between ticks the velocity moves linearly, so position is the
trapezoid and a crank event between ticks sees ``y[k−1] + T·(w·v[k−1] + w²/2·(v[k] − v[k−1]))``
at fraction ``w`` of the interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import polars as pl
from scipy.signal import lfilter

from vctlog.identify.scores import nrmse_fit_pct
from vctlog.identify.separable import OEData, simulate_oe
from vctlog.model import ActuatorModel, StaticMap

TRUE_MAP = StaticMap(u0=0.47, a1=250.0, a2=900.0, b1=220.0, b2=-700.0, u_lo=0.15, u_hi=0.85)
TRUE_MODEL = ActuatorModel(TRUE_MAP, M=0.04, td_steps=4)


@dataclass(frozen=True)
class Loop:
    """The bench loop: PI gains (duty per deg, per deg·s), back-calculation anti-windup (1/s)."""

    kp: float = 0.012
    ki: float = 0.03
    aw: float = 10.0
    travel_deg: float = 60.0
    step_s: float = 2.0
    margin_deg: float = 5.0
    """Step levels are uniform over the travel less this margin at each end…"""
    park_probability: float = 0.1
    """…except now and then the park level −1°, below the stop: the loop pushes onto it."""


@dataclass(frozen=True)
class Noise:
    """Measurement noise.

    ``position_deg``: white noise on the tick position the PI uses. ``reading_deg`` and
    ``reading_quant_deg``: the crank-event sensor's white noise and quantisation. ``velocity_white``/``velocity_
    coloured`` (deg/s): independent velocity-estimate errors, the coloured one AR(1) with pole
    ``velocity_pole``. ``feedback`` (deg/s): an AR(1) (pole ``feedback_pole``) error common to
    both readings — in the velocity as is, in the position as its leaky integral — so that the
    coloured velocity noise feeds back through the PI.
    """

    position_deg: float = 0.1
    reading_deg: float = 0.2
    reading_quant_deg: float = 0.1
    velocity_white: float = 3.0
    velocity_coloured: float = 8.0
    velocity_pole: float = 0.8
    feedback: float = 0.0
    feedback_pole: float = 0.95
    feedback_leak: float = 0.99


@dataclass(frozen=True)
class Drift:
    """Linear ramps over the recording: null duty shift and gain factor at the end."""

    u0_shift: float = 0.0
    gain_factor_end: float = 1.0


@dataclass(frozen=True)
class ClosedLoopData:
    frame: pl.DataFrame
    """Actuator channels (CONTRACT §2 columns + ``at_stop``)."""
    engine: pl.DataFrame
    crank: pl.DataFrame
    """Crank events every 180° at 1500 rpm (``t_s``, the inlet's ``ivo_deg`` reading)."""
    true_velocity: np.ndarray
    true_position: np.ndarray
    u0: np.ndarray
    """True null duty at each tick."""
    gain: np.ndarray
    """True gain factor at each tick (multiplies a1, a2, b1, b2)."""
    model: ActuatorModel


def _ar1(rng, n, sigma, pole):
    if sigma == 0.0:
        return np.zeros(n)
    e = rng.standard_normal(n) * sigma * np.sqrt(1.0 - pole * pole)
    return lfilter([1.0], [1.0, -pole], e)


@numba.njit(cache=True)
def _run(ref, u0_t, g_t, mp, M, td, T, kp, ki, aw, travel, y0, pos_noise, vel_noise, duty0):
    n = ref.shape[0]
    a1, a2, b1, b2, lo, hi = mp
    a = np.exp(-T / M)
    duty = np.empty(n)
    y = np.empty(n)
    v = np.empty(n)
    stop = np.zeros(n, dtype=np.bool_)
    yk, vk, integ = y0, 0.0, duty0
    for k in range(n):
        # plant: the duty logged 1 + td ticks earlier held over the tick, then the end stops
        ud = duty[k - 1 - td] if k - 1 - td >= 0 else duty0
        uc = min(max(ud, lo), hi)
        d = uc - u0_t[k]
        fv = g_t[k] * ((a1 + a2 * d) * d if d >= 0.0 else (b1 + b2 * d) * d)
        v_prev = vk
        vk = a * vk + (1.0 - a) * fv
        yk = yk + 0.5 * T * (v_prev + vk)
        if yk <= 0.0 or yk >= travel:
            yk = min(max(yk, 0.0), travel)
            vk = 0.0
            stop[k] = True
        y[k] = yk
        v[k] = vk
        # bench PI on the noisy reading, duty clipped to 0–1, back-calculation anti-windup
        e = ref[k] - (yk + pos_noise[k])
        u_raw = kp * e + integ
        u = min(max(u_raw, 0.0), 1.0)
        integ += T * (ki * e + aw * (u - u_raw))
        duty[k] = u
    return duty, y, v, stop


def closed_loop(duration_s: float = 100.0, seed: int = 0, *, model: ActuatorModel = TRUE_MODEL,
                loop: Loop = Loop(), noise: Noise = Noise(), drift: Drift = Drift(),
                oil_temp_c: float = 90.0) -> ClosedLoopData:
    """Simulate the loop for ``duration_s`` at the model's sample period."""
    rng = np.random.default_rng(seed)
    T = model.T
    n = round(duration_s / T)
    hold = round(loop.step_s / T)
    levels = rng.uniform(loop.margin_deg, loop.travel_deg - loop.margin_deg, n // hold + 1)
    levels[rng.random(len(levels)) < loop.park_probability] = -1.0
    levels[0] = 0.5 * loop.travel_deg
    ref = np.repeat(levels, hold)[:n]
    ramp = np.linspace(0.0, 1.0, n)
    f = model.f
    u0_t = f.u0 + drift.u0_shift * ramp
    g_t = 1.0 + (drift.gain_factor_end - 1.0) * ramp
    fb_v = _ar1(rng, n, noise.feedback, noise.feedback_pole)
    fb_p = lfilter([T], [1.0, -noise.feedback_leak], fb_v)
    pos_noise = rng.standard_normal(n) * noise.position_deg + fb_p
    vel_noise = (rng.standard_normal(n) * noise.velocity_white
                 + _ar1(rng, n, noise.velocity_coloured, noise.velocity_pole) + fb_v)
    mp = np.array([f.a1, f.a2, f.b1, f.b2, f.u_lo, f.u_hi])
    duty, y, v, stop = _run(ref, u0_t, g_t, mp, model.M, model.td_steps, T, loop.kp, loop.ki,
                            loop.aw, loop.travel_deg, 0.5 * loop.travel_deg, pos_noise, vel_noise,
                            f.u0)
    t = np.arange(n) * T
    # crank events every 20 ms from a random phase; the truth at each from its interval (at a
    # stop the stored velocity is 0: those events are off the fitted stretches anyway)
    ev_t = np.arange(rng.uniform(T, 0.02), t[-1], 0.02)
    k = np.searchsorted(t, ev_t, side="left")
    w = (ev_t - t[k - 1]) / T
    ev_true = np.clip(y[k - 1] + T * (w * v[k - 1] + 0.5 * w * w * (v[k] - v[k - 1])), 0.0, loop.travel_deg)
    q = noise.reading_quant_deg
    reading = np.round((ev_true + noise.reading_deg * rng.standard_normal(len(ev_t))) / q) * q
    vel_std = float(np.hypot(np.hypot(noise.velocity_white, noise.velocity_coloured), noise.feedback))
    frame = pl.DataFrame({
        "t_s": t,
        "position_deg": y + pos_noise,
        "velocity_deg_s": v + vel_noise,
        "velocity_std_deg_s": np.full(n, vel_std),
        "measured_deg": y + pos_noise,
        "reference_deg": ref,
        "duty": duty,
        "valid": np.ones(n, dtype=bool),
        "at_stop": stop,
    })
    engine = pl.DataFrame({
        "t_s": t,
        "engine_speed_rpm": np.full(n, 1500.0),
        "map_kpa": np.full(n, 45.0),
        "oil_temp_c": np.full(n, oil_temp_c),
    })
    crank = pl.DataFrame({"t_s": ev_t, "ivo_deg": reading})
    return ClosedLoopData(frame, engine, crank, v, y, u0_t, g_t, model)


def map_error_pct(identified: StaticMap, truth: StaticMap, duty: np.ndarray) -> float:
    """RMS of identified − true map over the 1st–99th percentile of the applied duty, as % of
    the true map's range there."""
    q1, q99 = np.quantile(duty, [0.01, 0.99])
    g = np.linspace(q1, q99, 400)
    ft = truth(g)
    return float(100.0 * np.sqrt(np.mean((identified(g) - ft) ** 2)) / (ft.max() - ft.min()))


def truth_fit_pct(model: ActuatorModel, data: ClosedLoopData, start: int) -> float:
    """NRMSE fit (%) of ``model`` run free from the applied duty against the TRUE velocity,
    on the samples from ``start`` on that are off the end stops. The model restarts from the
    true velocity (0) after each stop, where the real piston halts and (9) does not hold."""
    stop = data.frame["at_stop"].to_numpy()
    free = ~stop
    reset = free & ~np.concatenate(([False], free[:-1]))
    v = data.true_velocity
    v_prev = np.concatenate(([0.0], v[:-1]))
    oe = OEData(data.frame["duty"].to_numpy(), v, free, reset, np.where(reset, v_prev, 0.0), model.T)
    rows = free & (np.arange(len(v)) >= start)
    return nrmse_fit_pct(v[rows], simulate_oe(model, oe)[rows])
