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
    finite = np.isfinite(z)
    # the rounded readings sorted in place, and the test a block at a time: a day's readings
    # are tens of MB, and each step of this an array of them
    levels = z[finite]
    np.round(levels, 9, out=levels)
    levels.sort()
    if levels.size < 2 or levels[0] == levels[-1]:
        return 0.0
    spacing = np.diff(levels)
    step = round(float(np.min(spacing, initial=np.inf, where=spacing > 0.0)), 9)
    lowest = float(levels[0])
    del levels, spacing
    on = 0
    for a in range(0, z.size, _BLOCK):
        block = z[a : a + _BLOCK][finite[a : a + _BLOCK]]
        offset = (block - lowest) / step
        on += int(np.count_nonzero(np.abs(offset - np.round(offset)) < 1e-3))
    return step if on / int(np.count_nonzero(finite)) >= _ON_LATTICE_FRACTION else 0.0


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
    if not keep.all():
        t, z = t[keep], z[keep]
    if z.size < 5:
        raise ValueError(f"need at least 5 readings to estimate the sensor noise, got {z.size}")
    # the residuals' sizes, the only thing the trimmed RMS needs of them, filled in a block at
    # a time: an array of the readings' length (and, while the median is taken, its copy)
    size = np.empty(z.size - 4)
    for i in range(0, z.size - 4, _BLOCK):
        r = _cubic_residuals(t[i : i + _BLOCK + 4], z[i : i + _BLOCK + 4])
        np.abs(r, out=size[i : i + r.size])
    sigma = _GAUSS_MAD * float(np.median(size))
    for _ in range(_TRIM_ITERATIONS):
        if sigma == 0.0:
            break
        kept = size[size < _TRIM * sigma]
        np.square(kept, out=kept)
        sigma = math.sqrt(float(np.mean(kept)) / _TRIM_VAR)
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
        return -readings.log_likelihood(math.exp(log_q), factors)

    return cost


def process_noise_ml(readings: NodeSequence, factors: np.ndarray | None = None) -> float:
    """Spectral density q maximising the innovations log-likelihood (rule step 4): a scan
    of log q, then a bounded Brent search around the best point. The step into reading k
    gets ``q·factors[k]``. ``readings``: one node per reading, none NaN (skipped events
    dropped first), as for every function here.
    """
    cost = _negative_log_likelihood(readings, factors)
    d = STATE_DIM[readings.model]
    dt = float(np.median(np.diff(readings.t), overwrite_input=True))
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


_OP_BLOCK = 1 << 16
"""Steps of :func:`adaptive_process_noise`'s updates done at a time: whole, each operation on
a day's 4 million readings made an array of tens of MB."""


def _pooled(values: np.ndarray, weight: float, out: np.ndarray) -> np.ndarray:
    """``out`` (another array of ``values``' size) set to values[k] + weight·(values[k-1] +
    values[k+1]), ends padded with 0, a block at a time."""
    n = values.size
    for a in range(0, n, _OP_BLOCK):
        b = min(a + _OP_BLOCK, n)
        here = out[a:b]
        here[:] = values[a:b]
        lo = max(a, 1)
        here[lo - a :] += weight * values[lo - 1 : b - 1]
        hi = min(b, n - 1)
        here[: hi - a] += weight * values[a + 1 : hi + 1]
    return out


def _step_shares(step_energy: np.ndarray, mean_energy: np.ndarray, q: float, factors: np.ndarray, d: int) -> None:
    """A round's energies turned, in place and a block at a time, into what the factors'
    update pools: ``mean_energy`` into the mean's energy in units of q, ``step_energy`` into
    the degrees of freedom the readings determine; both 0 where a step has no energy."""
    for a in range(0, factors.size, _OP_BLOCK):
        part = slice(a, a + _OP_BLOCK)
        energy, mean = step_energy[part], mean_energy[part]
        known = np.isfinite(energy)
        mean[~known] = 0.0
        # the posterior covariance's share of the energy, in units of the step's own prior
        # (q·f), is the part of the step's d degrees of freedom the readings leave undetermined
        energy -= mean
        energy /= q * factors[part]
        np.subtract(d, energy, out=energy)
        np.clip(energy, 0.0, d, out=energy)
        energy[~known] = 0.0
        mean /= q


def adaptive_process_noise(readings: NodeSequence, spill_dir: str | Path | None = None
                           ) -> tuple[float, np.ndarray]:
    """Base density q and per-reading factors f (step into reading k: q·f[k]) by rule steps
    5 and 6.

    Starts from the constant maximum-likelihood q (:func:`process_noise_ml`). Factors of
    steps without an energy of their own (the first reading, kicked steps) come from their
    neighbours. The smoothing passes' filtered states wait in ``spill_dir``
    (:meth:`NodeSequence.step_energies`); besides the readings, it holds three arrays of their
    length (the factors and a round's two energies).
    """
    d = STATE_DIM[readings.model]
    neighbour_weight = (POOLED_DOF / d - 1.0) / 2.0
    factors = np.ones(readings.t.size)
    q = process_noise_ml(readings)
    for _ in range(VB_ROUNDS):
        determined, mean_energy = readings.step_energies(q, spill_dir=spill_dir, factors=factors)
        _step_shares(determined, mean_energy, q, factors, d)
        factors = _pooled(mean_energy, neighbour_weight, out=factors)
        factors += STUDENT_DOF
        pooled_determined = _pooled(determined, neighbour_weight, out=mean_energy)
        pooled_determined += STUDENT_DOF
        factors /= pooled_determined
        del determined, mean_energy, pooled_determined
        q = process_noise_newton_step(readings, factors, q)
    q = process_noise_moment_matched(readings, factors, q)
    return q, factors


def _nis_excess(log_c: float, readings: NodeSequence, factors: np.ndarray, q: float) -> float:
    """The forward filter's mean NIS less 1 at the density q·exp(log_c)·factors."""
    return readings.mean_nis(q * math.exp(log_c), factors) - 1.0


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
