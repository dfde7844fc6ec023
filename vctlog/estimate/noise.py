"""Noise settings of the cam-position Kalman filter, taken from the recording itself.

The rule, applied by :func:`vctlog.estimate.estimate_cam` to every setting left ``None`` (why
it is this rule, and what it gives on the simulators: ``docs/design.md``, "The Kalman noise
settings"):

1. **Quantisation step** ``q_step`` (deg): the smallest spacing between distinct readings, if
   (nearly) every reading sits on that lattice, else 0 (:func:`quantisation_step`).
2. **Sensor noise** ``σ_sensor`` (deg): the RMS, trimmed at ±3σ, of each reading's residual
   against the cubic through its two neighbours on either side, less the rounding share
   ``q_step²/12`` (:func:`sensor_noise_std`).
3. **Measurement variance** ``R = σ_sensor² + q_step²/12`` (deg²), at least
   ``vctlog.estimate.cam.MEAS_STD_FLOOR_DEG`` squared (:func:`measurement_variance`).
4. **Process noise** ``q`` (deg²/s³ for cv, deg²/s⁵ for ca): the maximiser of the innovations
   log-likelihood, by a scan of log q and a bounded Brent search (:func:`process_noise_ml`).
5. **Adaptive process noise** (the default): each step between readings gets ``q·f_k``, the
   factors from a Student-t model (``ν = 0.5``) by 6 rounds of variational Bayes with MacKay's
   effective-degrees-of-freedom update, pooled over neighbouring steps
   (:func:`adaptive_process_noise`).
6. **Level of the adaptive process noise**: ``q`` rescaled, the factors kept, so that the
   forward filter's mean normalised innovation squared is 1 (:func:`process_noise_moment_matched`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.optimize import brentq, minimize_scalar
from scipy.special import ndtr

from vctlog.estimate.kalman import STATE_DIM, NodeSequence

_GAUSS_MAD = 1.482602218505602
"""σ / median(|x|) for a Gaussian x."""

_TRIM = 3.0
_TRIM_ITERATIONS = 20
_TRIM_VAR = 1.0 - 2.0 * _TRIM * (math.exp(-_TRIM**2 / 2.0) / math.sqrt(2.0 * math.pi)) / (2.0 * ndtr(_TRIM) - 1.0)
"""E[x² | |x| < 3] for a standard Gaussian x: the variance left after trimming at ±3σ."""

_ON_LATTICE_FRACTION = 0.99
"""Share of readings that must lie on the candidate lattice for it to count as quantisation."""

STUDENT_DOF = 0.5
"""ν of the heavy-tailed process noise (rule step 5)."""
POOLED_DOF = 6.0
"""Degrees of freedom behind each adaptive factor (rule step 5)."""
VB_ROUNDS = 6
"""Variational-Bayes rounds of the adaptive process noise (rule step 5). The velocity error of
the cv model stops improving after about 5–6 on the physical simulator (later rounds start
fitting noise into the factors); each round costs one smoothing pass and three likelihood
passes."""
MOMENT_REACH_DECADES = 3
"""Farthest the moment-matching rescale of rule step 6 moves q from its likelihood value."""
_LOG_Q_TOL = 0.03
"""Tolerance of the likelihood search in log q (3 % in q: the likelihood is flat at that scale)."""
_NEWTON_SPAN = 0.3
_NEWTON_REACH = 1.0
"""Half-span of the three-point parabola and the longest step of one Newton step in log q."""


def quantisation_step(readings_deg: np.ndarray) -> float:
    """Quantisation step of the readings (deg), 0.0 when they are not quantised.

    The candidate is the smallest spacing between distinct readings (float noise below
    1e-9 deg rounded away); it counts only if ≥ 99 % of the readings are whole multiples of
    it from the lowest reading — an unquantised sensor also has some very close pairs.
    """
    z = np.asarray(readings_deg, dtype=np.float64)
    z = z[np.isfinite(z)]
    levels = np.unique(np.round(z, 9))
    if levels.size < 2:
        return 0.0
    step = round(float(np.diff(levels).min()), 9)
    offset = (z - levels[0]) / step
    on_lattice = np.abs(offset - np.round(offset)) < 1e-3
    return step if on_lattice.mean() >= _ON_LATTICE_FRACTION else 0.0


def _cubic_weights(t: np.ndarray) -> np.ndarray:
    """Lagrange weights (n-4, 4) that predict t[i] from t[i-2], t[i-1], t[i+1], t[i+2]."""
    nodes = np.stack([t[:-4], t[1:-3], t[3:-1], t[4:]], axis=1)
    at = t[2:-2]
    w = np.ones_like(nodes)
    for j in range(4):
        for m in range(4):
            if m != j:
                w[:, j] *= (at - nodes[:, m]) / (nodes[:, j] - nodes[:, m])
    return w


_BLOCK = 1 << 16
"""Readings whose residuals are computed at a time: for a day's 4 million readings at once, the
weights, the neighbours and their products (four columns each) took 0.5 GB."""


def _cubic_residuals(t: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Each inner reading's deviation from the cubic through its four neighbours, in units of
    that deviation's std for white noise of unit std (n-4 values)."""
    w = _cubic_weights(t)
    neighbours = np.stack([z[:-4], z[1:-3], z[3:-1], z[4:]], axis=1)
    return (z[2:-2] - np.sum(w * neighbours, axis=1)) / np.sqrt(1.0 + np.sum(w * w, axis=1))


def total_noise_std(event_t_s: np.ndarray, readings_deg: np.ndarray) -> float:
    """Robust std (deg) of the readings' noise, rounding error included (rule step 2).

    NaN readings are dropped first; needs at least 5 readings.
    """
    t = np.asarray(event_t_s, dtype=np.float64)
    z = np.asarray(readings_deg, dtype=np.float64)
    keep = np.isfinite(z)
    t, z = t[keep], z[keep]
    if z.size < 5:
        raise ValueError(f"need at least 5 readings to estimate the sensor noise, got {z.size}")
    r = np.concatenate([_cubic_residuals(t[i : i + _BLOCK + 4], z[i : i + _BLOCK + 4])
                        for i in range(0, z.size - 4, _BLOCK)])
    sigma = _GAUSS_MAD * float(np.median(np.abs(r)))
    for _ in range(_TRIM_ITERATIONS):
        if sigma == 0.0:
            break
        sigma = math.sqrt(float(np.mean(r[np.abs(r) < _TRIM * sigma] ** 2)) / _TRIM_VAR)
    return sigma


def sensor_noise_std(event_t_s: np.ndarray, readings_deg: np.ndarray, quant_deg: float) -> float:
    """σ_sensor (deg): the readings' noise with the rounding share removed (rule step 2)."""
    total = total_noise_std(event_t_s, readings_deg)
    return math.sqrt(max(total * total - quant_deg * quant_deg / 12.0, 0.0))


def measurement_variance(sensor_std_deg: float, quant_deg: float) -> float:
    """R = σ_sensor² + q_step²/12 (deg²) (rule step 3)."""
    return sensor_std_deg * sensor_std_deg + quant_deg * quant_deg / 12.0


def _negative_log_likelihood(readings: NodeSequence, factors):
    """−log-likelihood as a function of log q, for steps scaled by ``factors``."""

    def cost(log_q: float) -> float:
        return -readings.log_likelihood(math.exp(log_q) * factors)

    return cost


def process_noise_ml(readings: NodeSequence, factors: np.ndarray | float = 1.0) -> float:
    """Spectral density q maximising the innovations log-likelihood (rule step 4): a scan
    of log q, then a bounded Brent search around the best point. The step into reading k
    gets ``q·factors[k]``. ``readings``: one node per reading, none NaN (skipped events
    dropped first), as for every function here.
    """
    cost = _negative_log_likelihood(readings, factors)
    d = STATE_DIM[readings.model]
    dt = float(np.median(np.diff(readings.t)))
    step = 1.5 * math.log(10.0)
    grid = math.log(readings.R / dt ** (2 * d - 1)) + step * np.arange(-4.0, 5.0)
    costs = np.array([cost(g) for g in grid])
    best = int(np.argmin(costs))
    bounds = (grid[best] - step, grid[best] + step)
    found = minimize_scalar(cost, bounds=bounds, method="bounded", options={"xatol": _LOG_Q_TOL})
    return math.exp(found.x)


def process_noise_newton_step(readings: NodeSequence, factors: np.ndarray, q: float) -> float:
    """One Newton step from ``q`` toward the maximum-likelihood q (rule steps 4–5): the
    vertex of the parabola through the log-likelihood at log q and log q ± 0.3, moved at most
    ±1 in log q (downhill by 1 where the parabola is not yet convex)."""
    cost = _negative_log_likelihood(readings, factors)
    c, h = math.log(q), _NEWTON_SPAN
    lo, mid, hi = cost(c - h), cost(c), cost(c + h)
    curvature = lo - 2.0 * mid + hi
    if curvature > 0.0:
        shift = 0.5 * h * (lo - hi) / curvature
    else:
        shift = _NEWTON_REACH if hi < lo else -_NEWTON_REACH
    return math.exp(c + min(max(shift, -_NEWTON_REACH), _NEWTON_REACH))


def _pooled(values: np.ndarray, weight: float) -> np.ndarray:
    """values[k] + weight·(values[k-1] + values[k+1]), ends padded with 0."""
    out = values.copy()
    out[1:] += weight * values[:-1]
    out[:-1] += weight * values[1:]
    return out


def adaptive_process_noise(readings: NodeSequence, spill_dir: str | Path | None = None
                           ) -> tuple[float, np.ndarray]:
    """Base density q and per-reading factors f (step into reading k: q·f[k]) by rule steps
    5 and 6.

    Starts from the constant maximum-likelihood q (:func:`process_noise_ml`). Factors of
    steps without an energy of their own (the first reading, kicked steps) come from their
    neighbours. The smoothing passes' filtered states wait in ``spill_dir``
    (:meth:`NodeSequence.step_energies`).
    """
    d = STATE_DIM[readings.model]
    neighbour_weight = (POOLED_DOF / d - 1.0) / 2.0
    factors = np.ones(readings.t.size)
    q = process_noise_ml(readings)
    for _ in range(VB_ROUNDS):
        step_energy, step_mean_energy = readings.step_energies(q * factors, spill_dir=spill_dir)
        known = np.isfinite(step_energy)
        # (in place where the numbers allow: each array is a long recording's readings long)
        mean_energy = np.where(known, step_mean_energy, 0.0)
        mean_energy /= q
        # the posterior covariance's share of the energy, in units of the step's own prior
        # (q·f), is the part of the step's d degrees of freedom the readings leave undetermined
        determined = step_energy  # (NaN where unknown, until set to 0 below)
        determined -= step_mean_energy
        del step_energy, step_mean_energy
        determined /= q * factors
        np.subtract(d, determined, out=determined)
        np.clip(determined, 0.0, d, out=determined)
        determined[~known] = 0.0
        factors = _pooled(mean_energy, neighbour_weight)
        del mean_energy
        factors += STUDENT_DOF
        pooled_determined = _pooled(determined, neighbour_weight)
        del determined
        pooled_determined += STUDENT_DOF
        factors /= pooled_determined
        del pooled_determined
        q = process_noise_newton_step(readings, factors, q)
    q = process_noise_moment_matched(readings, factors, q)
    return q, factors


def _nis_excess(log_c: float, readings: NodeSequence, factors: np.ndarray, q: float) -> float:
    """The forward filter's mean NIS less 1 at the density q·exp(log_c)·factors."""
    return readings.mean_nis(q * math.exp(log_c) * factors) - 1.0


def process_noise_moment_matched(readings: NodeSequence, factors: np.ndarray, q: float) -> float:
    """The rescaled density c·q at which the forward filter's mean NIS over the readings is 1
    (rule step 6), the steps keeping their ``factors``.

    The mean NIS falls as q grows; the root is bracketed by doublings (or halvings) from
    ``q`` — the rescale is usually within a factor 2 — at most ``MOMENT_REACH_DECADES`` out
    (with no root inside, the bound is kept), and found by ``scipy.optimize.brentq``.
    """
    a, fa = 0.0, _nis_excess(0.0, readings, factors, q)
    if fa == 0.0:
        return q
    step = -math.log(2.0) if fa < 0.0 else math.log(2.0)
    while abs(a) < MOMENT_REACH_DECADES * math.log(10.0):
        b = a + step
        fb = _nis_excess(b, readings, factors, q)
        if (fb < 0.0) != (fa < 0.0):
            lo, hi = min(a, b), max(a, b)
            # (the readings as brentq's arguments, not a closure's: its wrapper of the function
            # is a reference cycle, which would keep a long recording's arrays until the
            # collector runs)
            return q * math.exp(brentq(_nis_excess, lo, hi, args=(readings, factors, q), xtol=_LOG_Q_TOL))
        a, fa = b, fb
    return q * math.exp(a)
