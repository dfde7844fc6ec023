"""The simplified model (7)–(9) that the physical simulator itself implies at given conditions.

What an identification of the simulator should find, measured from the physics rather than from
a recording: the static map is the simulator's own steady-state velocity map
(:func:`vctlog.sim.truth.static_map`, held duty, timed mid-stroke) fitted by (7) with monotonic
branches, the delay and time constant come from the first-order-plus-dead-time fit to its
velocity step response (:func:`vctlog.sim.truth.velocity_step_fit`). Replays use it to tune
controllers for the simulator when no identified model is at hand (and tests, as a reference).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from vctlog.model import T_CTRL, ActuatorModel, StaticMap
from vctlog.sim.engine import COIL_ABOVE_OIL_K
from vctlog.sim.physics import Conditions, PhaserParams
from vctlog.sim.truth import null_duty, static_map, velocity_step_fit


def fit_static_map(duty: np.ndarray, velocity_deg_s: np.ndarray, u0: float, *,
                   weight_floor_deg_s: float = 20.0) -> StaticMap:
    """Map (7) through samples ``(duty, velocity_deg_s)`` with its null at ``u0``, least squares.

    The branches are parametrised by their edge slopes (≥ 0, so monotonic), the limits
    ``u_lo``/``u_hi`` are fitted with them (beyond them the map is flat). Residuals are relative
    to ``|v| + weight_floor_deg_s``: the slow region near the null, where a loop settles and
    the inversion is steepest, counts as much as the fast ends.
    """
    u = np.asarray(duty, dtype=float)
    v = np.asarray(velocity_deg_s, dtype=float)
    lo_gap, hi_gap = u0 - float(u.min()), float(u.max()) - u0

    def build(q: np.ndarray) -> StaticMap:
        s_hi0, s_hi1, s_lo0, s_lo1, d_lo, d_hi = q
        return StaticMap.from_edge_slopes(u0, s_hi0, s_hi1, s_lo0, s_lo1, u0 - d_lo, u0 + d_hi)

    span = float(np.ptp(v)) / max(float(np.ptp(u)), 1e-9)
    q0 = np.array([0.2 * span, 2.0 * span, 0.2 * span, 2.0 * span, 0.8 * lo_gap, 0.8 * hi_gap])
    lower = np.array([0.0, 0.0, 0.0, 0.0, 0.05 * lo_gap, 0.05 * hi_gap])
    upper = np.array([np.inf, np.inf, np.inf, np.inf, lo_gap, hi_gap])
    w = 1.0 / (np.abs(v) + weight_floor_deg_s)
    sol = least_squares(lambda q: w * (np.asarray(build(q)(u)) - v), q0, bounds=(lower, upper), x_scale="jac")
    return build(sol.x)


def physics_model(params: PhaserParams, oil_temp_c: float, rpm: float = 1500.0,
                  duty: np.ndarray | None = None, T: float = T_CTRL) -> ActuatorModel:
    """The simplified model of the phaser ``params`` at ``oil_temp_c`` (°C) and ``rpm``.

    ``duty``: where the static map is measured (default: 0–1, denser within ±0.15 of the null,
    where the map bends). The delay is the fit's dead time rounded to whole samples of ``T``: a
    sampled model's velocity starts to move exactly ``td`` after the duty does.
    """
    cond = Conditions(rpm, oil_temp_c, oil_temp_c + COIL_ABOVE_OIL_K)
    u0 = null_duty(params, cond)
    if duty is None:
        duty = np.unique(np.round(np.concatenate((
            np.linspace(0.0, 1.0, 21), u0 + np.linspace(-0.15, 0.15, 31))), 4))
    v = static_map(params, cond, duty)
    f = fit_static_map(duty, v, u0)
    step = velocity_step_fit(params, cond)
    return ActuatorModel(f, M=step.tau_s, td_steps=round(step.delay_s / T), T=T)
