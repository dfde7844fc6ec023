"""Identification diagnostics of one window: what MATLAB's ``resid`` shows, per window.

A model is adequate for its data when what it leaves over — the residual ``e = v − v̂``
(deg/s) of the velocity simulated from the applied duty — holds nothing the model could have
explained: no correlation with itself at non-zero lags (it is *white*) and none with the past
input (the duty does not predict it). Both are tested here on one window's validation
samples, at lags ``0 … max_lag`` samples (25 of 10 ms by default, MATLAB's default):

- **whiteness**: the normalised autocorrelation ``ρ_e(k)`` (biased estimate, mean removed) and
  its pointwise ``confidence`` bound ``±z/√N`` for a white residual; the verdict is the
  Ljung–Box portmanteau test ``Q = N(N+2)·Σ_{k=1..L} ρ_e(k)²/(N−k)``, χ² with ``L`` degrees of
  freedom for a white residual: *white* when its p-value is at least ``1 − confidence``, so a
  white residual is called coloured in 1 % of windows at the default 99 %;
- **independence of the duty**: the cross-correlation ``ρ_ue(k) = corr(u[t], e[t+k])`` for
  ``k = −L … L`` (positive lags: the duty leads the residual, as it would if the model missed
  part of its effect) and its pointwise bound ``±z·√(Σ_{|j|≤L} ρ_u(j)·ρ_e(j))/√N`` (Bartlett's
  variance of the cross-correlation of two independent series: valid when the residual is
  coloured too); the verdict is the largest standardised ``|ρ_ue(k)|`` against the Bonferroni
  bound over the ``2L + 1`` lags, so that independent series are called dependent in at most
  1 % of windows.

A Kalman velocity estimate's error is correlated over tens of samples, so residuals of the
velocity are rarely white even for the right model: the whiteness verdict then says how far the
residual is from white (its ``acf_max``), and the duty verdict — which allows for the colour —
is the one that tells a wrong model.

:func:`parameter_correlation` turns a parameter covariance into its correlation matrix: two
parameters correlated near ±1 are not separately determined by the window's data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl
from scipy import special

MAX_LAG = 25
"""Lags tested, in samples (MATLAB ``resid``'s default)."""
CONFIDENCE = 0.99


@dataclass(frozen=True)
class DiagnosticSettings:
    """``max_lag``: lags tested (samples); ``confidence``: of the bounds and the verdicts."""

    max_lag: int = MAX_LAG
    confidence: float = CONFIDENCE

    def __post_init__(self) -> None:
        if self.max_lag < 1:
            raise ValueError(f"max_lag must be at least 1 sample, got {self.max_lag}")
        if not 0.5 < self.confidence < 1.0:
            raise ValueError(f"confidence must lie between 0.5 and 1, got {self.confidence}")

    @property
    def z(self) -> float:
        """Two-sided normal quantile of ``confidence`` (2.576 at 99 %)."""
        return float(special.ndtri(0.5 + 0.5 * self.confidence))


DEFAULT_DIAGNOSTICS = DiagnosticSettings()


@dataclass(frozen=True)
class Correlogram:
    """A correlation function with its confidence band and the verdict of its test.

    ``lags`` (samples), ``values`` (normalised correlation, −1…1), ``bound`` (half-width of the
    pointwise band at each lag), ``p_value`` of the portmanteau (whiteness) or Bonferroni
    (independence) test, ``passed``: ``p_value ≥ 1 − confidence``.
    """

    lags: np.ndarray
    values: np.ndarray
    bound: np.ndarray
    p_value: float
    passed: bool

    @property
    def tested(self) -> np.ndarray:
        """The lags the verdict is about (all but lag 0 of an autocorrelation)."""
        return self.lags != 0 if self.lags.min() == 0 else np.ones(self.lags.size, dtype=bool)

    @property
    def max_abs(self) -> float:
        """Largest |correlation| at the tested lags."""
        v = np.abs(self.values[self.tested])
        return float(v.max()) if v.size else float("nan")

    @property
    def outside(self) -> int:
        """How many tested lags lie outside the pointwise band."""
        return int(np.sum(np.abs(self.values[self.tested]) > self.bound[self.tested]))


@dataclass(frozen=True)
class ResidualDiagnostics:
    """The two tests of one window's validation residual (``n`` samples)."""

    n: int
    autocorrelation: Correlogram
    cross_correlation: Correlogram

    def columns(self) -> dict[str, object]:
        """The window's fits-table columns (:data:`DIAGNOSTIC_SCHEMA`)."""
        a, c = self.autocorrelation, self.cross_correlation
        return {
            "resid_n": self.n,
            "resid_acf": a.values.tolist(), "resid_acf_bound": float(a.bound[-1]),
            "resid_acf_max": a.max_abs, "resid_white_p": a.p_value, "resid_white": a.passed,
            "duty_resid_ccf": c.values.tolist(), "duty_resid_ccf_bound": float(c.bound[0]),
            "duty_resid_ccf_max": c.max_abs, "duty_resid_p": c.p_value, "duty_resid_independent": c.passed,
        }


@dataclass(frozen=True)
class ParameterCorrelation:
    """Correlation matrix of the estimated parameters ``names`` (symmetric, unit diagonal)."""

    names: tuple[str, ...]
    matrix: np.ndarray

    @property
    def strongest(self) -> tuple[str, str, float]:
        """The most correlated pair of distinct parameters and their correlation."""
        p = len(self.names)
        if p < 2:
            return "", "", float("nan")
        i, j = np.triu_indices(p, 1)
        k = int(np.argmax(np.abs(self.matrix[i, j])))
        return self.names[i[k]], self.names[j[k]], float(self.matrix[i[k], j[k]])

    def columns(self) -> dict[str, object]:
        """The window's fits-table columns (:data:`DIAGNOSTIC_SCHEMA`)."""
        a, b, r = self.strongest
        return {"param_corr_names": ",".join(self.names), "param_corr": self.matrix.ravel().tolist(),
                "param_corr_max": r if np.isfinite(r) else None, "param_corr_pair": f"{a},{b}" if a else None}


DIAGNOSTIC_SCHEMA: dict[str, pl.DataType] = {
    "resid_n": pl.Int64,
    "resid_acf": pl.List(pl.Float64), "resid_acf_bound": pl.Float64, "resid_acf_max": pl.Float64,
    "resid_white_p": pl.Float64, "resid_white": pl.Boolean,
    "duty_resid_ccf": pl.List(pl.Float64), "duty_resid_ccf_bound": pl.Float64,
    "duty_resid_ccf_max": pl.Float64, "duty_resid_p": pl.Float64, "duty_resid_independent": pl.Boolean,
    "param_corr_names": pl.Utf8, "param_corr": pl.List(pl.Float64), "param_corr_max": pl.Float64,
    "param_corr_pair": pl.Utf8,
}
"""Fits-table columns of the diagnostics, all dimensionless. ``resid_n``: validation samples
tested; ``resid_acf``: the residual's autocorrelation at lags 0…25 samples (10 ms each),
``resid_acf_bound`` its 99 % band for a white residual, ``resid_acf_max`` the largest |value|
at lags 1…25, ``resid_white_p`` the Ljung–Box p-value, ``resid_white`` its verdict;
``duty_resid_ccf``: corr(duty[t], residual[t+k]) at k = −25…25, ``duty_resid_ccf_bound`` its
99 % band, ``duty_resid_ccf_max`` the largest |value|, ``duty_resid_p`` the Bonferroni p-value,
``duty_resid_independent`` its verdict; ``param_corr``: the parameters' correlation matrix,
row by row, over ``param_corr_names`` (comma-separated), ``param_corr_max`` its largest
off-diagonal value by magnitude (signed), ``param_corr_pair`` the two parameters."""


def _lagged_products(x: np.ndarray, y: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """``Σ_t x[t+k]·y[t]`` over the overlap of ``x`` and ``y`` (one length) for each ``k`` of
    ``lags`` (negative allowed): the lags of a full cross-correlation that the tests use.

    One dot product per lag, the sum a direct correlation forms there: the full correlation
    costs N² products (or, for long series, FFTs whose rounding spreads over every lag) where
    the tests need a few dozen lags.
    """
    n = x.size
    return np.array([x[k:] @ y[: n - k] if k >= 0 else x[: n + k] @ y[-k:] for k in lags], dtype=float)


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """``ρ_x(k)`` for ``k = 0 … max_lag``: the biased estimate ``Σ_t x̃[t]·x̃[t+k] / Σ_t x̃[t]²``
    of the mean-removed ``x̃`` (statsmodels' ``acf`` with ``adjusted=False``); NaN for a
    constant series."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    sums = _lagged_products(x, x, np.arange(max_lag + 1))
    energy = sums[0]
    if not energy > 0.0:
        return np.full(max_lag + 1, np.nan)
    return sums / energy


def cross_correlation(u: np.ndarray, e: np.ndarray, max_lag: int) -> np.ndarray:
    """``corr(u[t], e[t+k])`` for ``k = −max_lag … max_lag`` (biased, means removed, divided by
    ``N·σ_u·σ_e``); NaN when either series is constant."""
    u = np.asarray(u, dtype=float) - np.mean(u)
    e = np.asarray(e, dtype=float) - np.mean(e)
    scale = np.sqrt(float(u @ u) * float(e @ e))
    if not scale > 0.0:
        return np.full(2 * max_lag + 1, np.nan)
    return _lagged_products(e, u, np.arange(-max_lag, max_lag + 1)) / scale


def ljung_box(acf: np.ndarray, n: int) -> tuple[float, float]:
    """Ljung–Box ``Q`` over lags 1 … len(acf)−1 of an autocorrelation ``acf`` of ``n`` samples,
    and its p-value (χ² with that many degrees of freedom)."""
    k = np.arange(1, acf.size)
    q = float(n * (n + 2) * np.sum(acf[1:] ** 2 / (n - k)))
    return q, float(special.chdtrc(k.size, q))


def whiteness(e: np.ndarray, settings: DiagnosticSettings = DEFAULT_DIAGNOSTICS) -> Correlogram:
    """The residual's autocorrelation, its band for a white residual, and the Ljung–Box verdict."""
    n = len(e)
    lags = min(settings.max_lag, n - 2)
    acf = autocorrelation(e, lags)
    bound = np.full(lags + 1, settings.z / np.sqrt(n))
    bound[0] = 0.0
    if not np.isfinite(acf).all():
        return Correlogram(np.arange(lags + 1), acf, bound, float("nan"), False)
    _, p = ljung_box(acf, n)
    return Correlogram(np.arange(lags + 1), acf, bound, p, p >= 1.0 - settings.confidence)


def independence(u: np.ndarray, e: np.ndarray, settings: DiagnosticSettings = DEFAULT_DIAGNOSTICS) -> Correlogram:
    """The duty → residual cross-correlation, its band for independent series, and the
    Bonferroni verdict over its ``2L + 1`` lags."""
    n = len(e)
    lags = min(settings.max_lag, n - 2)
    ccf = cross_correlation(u, e, lags)
    both = autocorrelation(u, lags) * autocorrelation(e, lags)
    # Bartlett: N·Var ρ_ue(k) ≈ Σ_j ρ_u(j)·ρ_e(j) over all j (both sides: twice the positive lags)
    variance = float(both[0] + 2.0 * np.sum(both[1:])) / n
    sigma = np.sqrt(variance) if variance > 0.0 else float("nan")
    bound = np.full(2 * lags + 1, settings.z * sigma)
    if not (np.isfinite(ccf).all() and np.isfinite(sigma)):
        return Correlogram(np.arange(-lags, lags + 1), ccf, bound, float("nan"), False)
    largest = float(np.max(np.abs(ccf))) / sigma
    p = min(1.0, ccf.size * 2.0 * float(special.ndtr(-largest)))
    return Correlogram(np.arange(-lags, lags + 1), ccf, bound, p, p >= 1.0 - settings.confidence)


def residual_diagnostics(duty: np.ndarray, residual: np.ndarray,
                         settings: DiagnosticSettings = DEFAULT_DIAGNOSTICS) -> ResidualDiagnostics | None:
    """Both tests on one window's validation samples: the applied ``duty`` (fraction) and the
    velocity ``residual`` (deg/s, measured − model) at the same ticks. None with fewer than
    ``4·max_lag`` samples (too few for the lags tested)."""
    e = np.asarray(residual, dtype=float)
    u = np.asarray(duty, dtype=float)
    if e.size != u.size:
        raise ValueError(f"duty and residual differ in length ({u.size} vs {e.size})")
    keep = np.isfinite(e) & np.isfinite(u)
    e, u = e[keep], u[keep]
    if e.size < 4 * settings.max_lag:
        return None
    return ResidualDiagnostics(e.size, whiteness(e, settings), independence(u, e, settings))


def parameter_correlation(names: tuple[str, ...], covariance: np.ndarray) -> ParameterCorrelation:
    """The correlation matrix ``C_ij / (σ_i·σ_j)`` of a parameter covariance (NaN rows for a
    parameter without variance)."""
    cov = np.asarray(covariance, dtype=float)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    corr = np.clip(corr, -1.0, 1.0)
    np.fill_diagonal(corr, np.where(std > 0.0, 1.0, np.nan))
    return ParameterCorrelation(tuple(names), corr)
