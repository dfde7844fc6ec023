"""What the physics says the identification should find, measured from the physics itself.

Nothing here is typed in: the static map is measured by holding a duty and timing the vane
mid-stroke, the null duty is the root of that map, and the effective delay and time constant
come from a first-order-plus-dead-time fit to the simulated velocity step response.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vctlog.model import ActuatorModel
from vctlog.sim.physics import Conditions, PhaserParams, advance, initial_state

DT_TRUTH = 2.5e-4
_NO_EVENTS = np.empty(0)


def _hold(p: PhaserParams, cond: Conditions, duty: float, y0: float, duration: float, step: float):
    """Phase every ``step`` s while duty is held from a resting state at ``y0``, the spool
    already at its command (so the valve lag does not colour the steady state)."""
    pr = p.as_array()
    ca = cond.as_array(p)
    s = initial_state(y0, p, cond)
    s[4] = min(max((duty * ca[2] - p.valve_centre_duty) / p.valve_half_span, -1.0), 1.0)
    times = np.arange(0.0, duration + 0.5 * step, step)
    out = np.empty_like(times)
    advance(s, 0.0, duration, duty, duty, 0.0, 0.0, ca[0], pr, ca, DT_TRUTH, times, out, _NO_EVENTS)
    return times, out


def steady_velocity(p: PhaserParams, cond: Conditions, duty: float) -> float:
    """Steady-state phase velocity (crank deg/s) at a held duty, measured mid-stroke.

    Slow motion (creep in the overlap band) is timed over 0.3 s from mid-stroke after it
    settles; fast motion is restarted near the stop it leaves and timed across the middle
    third of the stroke. Both spans cover whole cam-torque cycles or many of them, so the
    firing-frequency ripple averages out.
    """
    mid = 0.5 * p.travel_deg
    # A short probe tells creep from motion before paying for the long measurement.
    t, y = _hold(p, cond, duty, mid, 0.15, 0.001)
    if abs(y[-1] - mid) < 0.1 * p.travel_deg:
        t, y = _hold(p, cond, duty, mid, 0.4, 0.001)
        settle = t >= 0.1
        if 0.1 * p.travel_deg < y.min() and y.max() < 0.9 * p.travel_deg:
            return float((y[settle][-1] - y[settle][0]) / (t[settle][-1] - t[settle][0]))
    # Faster than ~40 deg/s: restart near the stop it leaves and time the middle third.
    direction = 1.0 if y[-1] > mid else -1.0
    start = 0.02 * p.travel_deg if direction > 0 else 0.98 * p.travel_deg
    lo, hi = p.travel_deg / 3.0, 2.0 * p.travel_deg / 3.0
    a, b = (lo, hi) if direction > 0 else (hi, lo)
    duration = 0.8
    while True:
        t, y = _hold(p, cond, duty, start, duration, 0.0005)
        progress = direction * (y - start)
        if progress[-1] > direction * (b - start) or duration > 10.0:
            break
        duration *= 2.0
    ta = np.interp(direction * (a - start), progress, t)
    tb = np.interp(direction * (b - start), progress, t)
    return float((b - a) / (tb - ta))


def static_map(p: PhaserParams, cond: Conditions, duties: np.ndarray) -> np.ndarray:
    """Steady-state velocity (deg/s) at each duty of ``duties``: the true f of model (7)."""
    return np.array([steady_velocity(p, cond, float(u)) for u in duties])


def null_duty(p: PhaserParams, cond: Conditions) -> float:
    """The duty at which the vane holds still: the root of the static map."""
    # (scipy here, not at the top: the replays import this module for its constants only)
    from scipy.optimize import brentq

    centre = p.valve_centre_duty / cond.as_array(p)[2]
    lo, hi = centre - 0.15, centre + 0.15
    return float(brentq(lambda u: steady_velocity(p, cond, u), lo, hi, xtol=1e-4))


@dataclass(frozen=True)
class StepResponseFit:
    """First-order-plus-dead-time fit ``v = K·(1 − exp(−(t − θ)/τ))`` of a velocity step."""

    delay_s: float
    tau_s: float
    gain_deg_s: float


def _fopdt(t: np.ndarray, v: np.ndarray, x0: list[float]) -> StepResponseFit:
    """Fit ``K·(1 − exp(−(t − θ)/τ))`` after ``θ`` to a step response ``v(t)``."""
    from scipy.optimize import least_squares

    def model(q):
        theta, tau, k = q
        return np.where(t > theta, k * (1.0 - np.exp(-(t - theta) / tau)), 0.0)

    sol = least_squares(lambda q: model(q) - v, x0=x0, bounds=([0.0, 1e-3, -1e4], [0.2, 0.5, 1e4]))
    theta, tau, k = sol.x
    return StepResponseFit(delay_s=float(theta), tau_s=float(tau), gain_deg_s=float(k))


STEP_DT = 0.0005
STEP_SMOOTHING = 40
"""The step responses are sampled every 0.5 ms and averaged over 20 ms (one firing period at
1500 rpm) before the fit, for the physics and for a model alike."""


def model_step_fit(model: ActuatorModel) -> StepResponseFit:
    """The same first-order-plus-dead-time fit as :func:`velocity_step_fit`, of an identified
    model's own velocity step response — the duty stepped at a logging tick reaches the valve
    ``td·T`` later and the velocity follows it with the time constant ``M`` — sampled, smoothed
    and fitted as the physics' is, so that an identified delay and time constant compare with
    the physics' effective ones like for like."""
    t = np.arange(int(0.25 / STEP_DT)) * STEP_DT
    v = np.where(t > model.td_s, -np.expm1(-(t - model.td_s) / model.M), 0.0)
    v = np.convolve(v, np.ones(STEP_SMOOTHING) / STEP_SMOOTHING, mode="same")
    return _fopdt(t, v, [model.td_s, max(model.M, 0.005), 1.0])


def velocity_step_fit(p: PhaserParams, cond: Conditions, duty_step: float = 0.12) -> StepResponseFit:
    """Effective dead time and time constant of the velocity response to a duty step from the
    null, the transport delay included: what the simplified model (8) sees of the valve lag
    and the oil column."""
    u0 = null_duty(p, cond)
    pr = p.as_array()
    ca = cond.as_array(p)
    s = initial_state(0.15 * p.travel_deg, p, cond)
    # Settle at the null first, so the step starts from rest.
    advance(s, 0.0, 0.2, u0, u0, 0.0, 0.0, ca[0], pr, ca, DT_TRUTH, _NO_EVENTS, _NO_EVENTS, _NO_EVENTS)
    s[1] = 0.0
    dt = STEP_DT
    n = int(0.25 / dt)
    t = np.arange(n) * dt
    v = np.empty(n)
    for k in range(n):
        v[k] = s[1]
        t0 = k * dt
        u = u0 if t0 < p.transport_delay_s else u0 + duty_step
        advance(s, t0, t0 + dt, u, u, 0.0, 0.0, ca[0], pr, ca, DT_TRUTH, _NO_EVENTS, _NO_EVENTS, _NO_EVENTS)
    # Average the cam-torque ripple out of the target before fitting.
    v_smooth = np.convolve(v, np.ones(STEP_SMOOTHING) / STEP_SMOOTHING, mode="same")
    return _fopdt(t, v_smooth, [p.transport_delay_s + 0.01, 0.02, v[-50:].mean()])
