"""One-σ uncertainty of the identified parameters from the Jacobian at the optimum.

``cov = s²·(JᵀJ)⁻¹`` with ``s² = SSR/(N − p)`` is exact for white residuals. Output-error
residuals of a velocity *estimate* are coloured (a Kalman filter's error is correlated over
tens of samples), and then that formula is optimistic by roughly the residual's correlation
length. vctlog uses the heteroscedasticity-and-autocorrelation-consistent sandwich
``(JᵀJ)⁻¹·S·(JᵀJ)⁻¹·N/(N − p)`` with the Newey–West (Bartlett) estimate ``S`` of the score's
long-run covariance; for white residuals it reduces to the textbook formula. (The fit rows
are taken in sequence across excluded stretches; those are short against the window.)

Measured calibration on closed-loop data of the simplified model with Kalman-like coloured
noise (tests, 40 windows): the standardised errors ``(θ − θ₀)/σ`` have an RMS of 1.0–1.1 for
u0, b1, b2, 1.3 for a1, M and u_lo and 1.5 for a2 — the linearisation of the saturation kinks
and curvatures is optimistic by up to that factor; |z| > 3 occurred in ≤ 5 % of the windows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vctlog.identify.errors import FitFailed
from vctlog.identify.linalg import cross
from vctlog.identify.separable import (
    OEData,
    branch_design_columns,
    pole_sensitivity,
    simulate_oe,
)
from vctlog.model import CONTINUOUS_PARAMETERS, ActuatorModel, pole_log_sensitivity

PARAMETERS = CONTINUOUS_PARAMETERS
"""Covariance order: the model's continuous parameters (``b`` is fixed, ``td`` discrete)."""


@dataclass(frozen=True)
class ParameterCovariance:
    """Covariance of the estimated parameters ``names`` (a subset of :data:`PARAMETERS`).

    ``residual_variance`` is ``SSR/(N − p)`` (deg²/s²); ``long_run_factor`` the ratio of the
    sandwich to the white-noise variance of the score (≈ the residual's correlation length in
    samples; 1 for white residuals).
    """

    names: tuple[str, ...]
    values: np.ndarray
    covariance: np.ndarray
    residual_variance: float
    long_run_factor: float
    dof: int

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def std_of(self, name: str) -> float:
        """One-σ of parameter ``name``; NaN when it was not estimated."""
        return float(self.std[self.names.index(name)]) if name in self.names else float("nan")

    def with_independent(self, name: str, value: float, std: float) -> ParameterCovariance:
        """These parameters and ``name`` (estimated apart from them, uncorrelated with them:
        the others' covariance is the one given its value), in :data:`PARAMETERS` order."""
        names = tuple(n for n in PARAMETERS if n in self.names or n == name)
        old = [self.names.index(n) if n != name else -1 for n in names]
        values = np.array([value if i < 0 else self.values[i] for i in old])
        cov = np.zeros((len(names), len(names)))
        keep = [j for j, i in enumerate(old) if i >= 0]
        cov[np.ix_(keep, keep)] = self.covariance[np.ix_([old[j] for j in keep], [old[j] for j in keep])]
        cov[old.index(-1), old.index(-1)] = std ** 2
        return ParameterCovariance(names, values, cov, self.residual_variance, self.long_run_factor,
                                   self.dof)


def _bartlett_long_run(g: np.ndarray, max_lag: int) -> np.ndarray:
    """Newey–West long-run sum ``Σ_{|l|≤L} (1 − |l|/(L+1))·Γ_l`` of the rows of ``g`` (n × p).

    Computed as the cross product of moving sums over ``L + 1`` rows divided by ``L + 1`` — the
    same Bartlett weights up to edge terms, in one pass instead of one per lag.
    """
    n, p = g.shape
    L = int(min(max_lag, n - 2))
    csum = np.vstack((np.zeros((1, p)), np.cumsum(g, axis=0)))
    blocks = csum[L + 1:] - csum[: n - L]
    return cross(blocks) / (L + 1) * (n / blocks.shape[0])


def long_run_factor(r: np.ndarray, max_lag: int) -> float:
    """Long-run over white variance of a residual series (≈ its correlation length, ≥ 1)."""
    r = np.asarray(r, dtype=float) - np.mean(r)
    white = float(r @ r)
    if white <= 0.0 or len(r) < 3:
        return 1.0
    return max(float(_bartlett_long_run(r[:, None], max_lag)[0, 0]) / white, 1.0)


def velocity_sensitivities(model: ActuatorModel, data: OEData, names: tuple[str, ...]) -> np.ndarray:
    """d(model velocity)/d(parameter) on every row of ``data`` (one column per name), analytically.

    With ``d = clip(u) − u0`` and ``f = a1·d⁺ + a2·d⁺² + b1·d⁻ + b2·d⁻²``: the map's
    derivatives — the monomials for the coefficients, ``−f'(u)`` for ``u0``, ``f'(limit)``
    where the duty is clipped for each limit — filtered through the velocity recursion; ``M``
    through the pole, ``∂v[k]/∂a = v[k−1] + a·∂v[k−1]/∂a − f[k]`` and
    ``da/dM = da/d(log M) / M``.
    """
    f = model.f
    u = model.delayed(data.duty)
    d = np.clip(u, f.u_lo, f.u_hi) - f.u0
    dp, dm = np.maximum(d, 0.0), np.minimum(d, 0.0)
    up = d >= 0.0
    slope = np.where(up, f.a1 + 2.0 * f.a2 * dp, f.b1 + 2.0 * f.b2 * dm)
    columns = {
        "u0": -slope, "a1": dp, "a2": dp * dp, "b1": dm, "b2": dm * dm,
        "u_lo": np.where(u < f.u_lo, slope, 0.0), "u_hi": np.where(u > f.u_hi, slope, 0.0),
    }
    X = np.column_stack([columns[n] for n in names if n != "M"])
    Y = branch_design_columns(X, model.pole, data.reset)
    out, j = [], 0
    for name in names:
        if name == "M":
            fv = np.asarray(f(u), dtype=float)
            da_dM = pole_log_sensitivity(model.pole) / model.M
            out.append(pole_sensitivity(fv, model.pole, data.reset, data.v_init) * da_dM)
        else:
            out.append(Y[:, j])
            j += 1
    return np.column_stack(out)


def model_jacobian(model: ActuatorModel, data: OEData, names: tuple[str, ...]) -> np.ndarray:
    """d(model velocity)/d(parameter) on the fit rows (:func:`velocity_sensitivities`)."""
    return velocity_sensitivities(model, data, names)[data.fit]


def parameter_values(model: ActuatorModel, names: tuple[str, ...]) -> np.ndarray:
    """The values of parameters ``names`` (of :data:`PARAMETERS`) in ``model``."""
    return np.array([model.M if k == "M" else getattr(model.f, k) for k in names])


def parameter_covariance(model: ActuatorModel, data: OEData, names: tuple[str, ...],
                         max_lag: int) -> ParameterCovariance:
    """Sandwich covariance of ``names`` at ``model`` (the optimum of the fit on ``data``).

    ``max_lag`` is the Bartlett window's last lag (samples). Raises :class:`FitFailed`
    when the Jacobian is rank-deficient (a parameter the data do not determine).
    """
    rows = data.fit
    r = data.velocity[rows] - simulate_oe(model, data)[rows]
    return sandwich_covariance(model_jacobian(model, data, names), r, names,
                               parameter_values(model, names), max_lag)


def sandwich_covariance(J: np.ndarray, r: np.ndarray, names: tuple[str, ...], values: np.ndarray,
                        max_lag: int) -> ParameterCovariance:
    """HAC sandwich covariance from the Jacobian ``J`` (n × p, columns ``names``) and the
    residuals ``r`` (n) at the optimum ``values``; ``max_lag`` the Bartlett window's last lag
    (rows). Raises :class:`FitFailed` when ``J`` is rank-deficient or not finite."""
    n, p = J.shape
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0.0] = 1.0
    Js = J / scale
    info = cross(Js)
    if not np.all(np.isfinite(info)):
        raise FitFailed("Jacobian not finite")
    if np.linalg.cond(info) > 1e14:
        raise FitFailed("Jacobian rank-deficient: " + ", ".join(names) + " not all determined")
    bread = np.linalg.inv(info)
    g = Js * r[:, None]
    white = np.einsum("ij,ij->j", g, g)
    meat = _bartlett_long_run(g, max_lag)
    dof = n - p
    cov_s = bread @ meat @ bread * (n / dof)
    cov = cov_s / np.outer(scale, scale)
    s2 = float(r @ r) / dof
    # factor: long-run / white variance of the score, averaged over parameters
    factor = float(np.mean(np.diag(meat) / np.maximum(white, 1e-300)))
    return ParameterCovariance(tuple(names), np.asarray(values, dtype=float), cov, s2, factor, dof)
