"""Identification diagnostics (vctlog.identify.diagnostics) against independent truth.

The correlation estimates and the Ljung–Box statistic are statsmodels'; the verdicts' rates are
the ones their distributions state: a white residual is called coloured in 1 % of windows, an
AR(1) residual as often as the non-central χ² of the Ljung–Box statistic says, independent
series are called dependent in at most 1 %, and a residual that still holds the duty's effect
is called dependent.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal, stats
from statsmodels.stats.diagnostic import acorr_ljungbox
from statsmodels.tsa.stattools import acf, ccf

from vctlog.identify.diagnostics import (
    DiagnosticSettings,
    autocorrelation,
    cross_correlation,
    independence,
    parameter_correlation,
    residual_diagnostics,
    whiteness,
)

N = 2000
"""A 100 s window's 20 s validation part at 10 ms."""
LAGS = 25
TRIALS = 400


def ar1(rng: np.random.Generator, phi: float, n: int = N) -> np.ndarray:
    w = rng.normal(size=n)
    # started in its stationary distribution: x[0] ~ N(0, 1/(1 − φ²))
    x, _ = signal.lfilter([1.0], [1.0, -phi], w[1:], zi=[phi * w[0] / np.sqrt(1 - phi * phi)])
    return np.concatenate(([w[0] / np.sqrt(1 - phi * phi)], x))


def test_autocorrelation_and_ljung_box_are_statsmodels():
    rng = np.random.default_rng(1)
    e = ar1(rng, 0.3) + 5.0
    assert np.allclose(autocorrelation(e, LAGS), acf(e, nlags=LAGS, adjusted=False, fft=False), atol=1e-12)
    test = whiteness(e)
    lb = acorr_ljungbox(e, lags=[LAGS])
    assert test.p_value == pytest.approx(float(lb["lb_pvalue"].iloc[0]), rel=1e-9, abs=1e-300)
    assert np.allclose(test.bound[1:], stats.norm.ppf(0.995) / np.sqrt(N), rtol=1e-12)


def test_cross_correlation_is_statsmodels_with_the_duty_leading_at_positive_lags():
    rng = np.random.default_rng(2)
    u = ar1(rng, 0.8)
    e = np.roll(u, 3) + rng.normal(size=N)  # the residual follows the duty 3 samples later
    c = cross_correlation(u, e, LAGS)
    # statsmodels' ccf(x, y)[k] = corr(x[t+k], y[t]): ccf(e, u)[k] = corr(u[t], e[t+k])
    assert np.allclose(c[LAGS:], ccf(e, u, adjusted=False, fft=False)[: LAGS + 1], atol=1e-12)
    assert np.allclose(c[:LAGS + 1][::-1], ccf(u, e, adjusted=False, fft=False)[: LAGS + 1], atol=1e-12)
    assert int(np.argmax(c)) - LAGS == 3


def rejections(make, test) -> int:
    rng = np.random.default_rng(7)
    return sum(not test(*make(rng)).passed for _ in range(TRIALS))


def binomial_range(p: float) -> tuple[int, int]:
    """Counts of ``TRIALS`` draws at rate ``p`` outside which a correct test fails in 1e-4 runs."""
    return int(stats.binom.ppf(5e-5, TRIALS, p)), int(stats.binom.isf(5e-5, TRIALS, p))


def test_white_residuals_are_called_coloured_at_the_stated_one_percent():
    lo, hi = binomial_range(0.01)
    assert lo <= rejections(lambda rng: (rng.normal(size=N),), whiteness) <= hi


def test_coloured_residuals_are_called_coloured_as_often_as_the_ljung_box_power():
    phi = 0.1
    # Q is non-central χ²(L) with N·Σ ρ(k)² of the AR(1), ρ(k) = φ^k
    nc = N * np.sum(phi ** (2 * np.arange(1, LAGS + 1)))
    power = float(stats.ncx2.sf(stats.chi2.isf(0.01, LAGS), LAGS, nc))
    assert 0.3 < power < 0.8  # a rate between the extremes, so both directions are checked
    count = rejections(lambda rng: (ar1(rng, phi),), whiteness)
    # the non-central approximation is good to a few percent at this N
    lo, hi = binomial_range(power)
    assert lo - 0.03 * TRIALS <= count <= hi + 0.03 * TRIALS
    assert not whiteness(ar1(np.random.default_rng(3), 0.5)).passed


def test_independent_duty_and_coloured_residual_are_called_dependent_at_most_one_percent():
    # both coloured: the Bartlett band widens with their colour; Bonferroni keeps the rate ≤ 1 %
    count = rejections(lambda rng: (ar1(rng, 0.9), ar1(rng, 0.6)), independence)
    assert count <= binomial_range(0.01)[1]
    # the band is Bartlett's for two AR(1): N·Var = Σ_j (φ_u·φ_e)^|j| = (1 + φ_u·φ_e)/(1 − φ_u·φ_e),
    # 1.8 times the white-noise band here, the truncation at 25 lags taking next to nothing off
    rng = np.random.default_rng(9)
    test = independence(ar1(rng, 0.9), ar1(rng, 0.6))
    r = 0.9 * 0.6
    assert test.bound[0] == pytest.approx(stats.norm.ppf(0.995) * np.sqrt((1 + r) / (1 - r) / N), rel=0.15)


def test_a_residual_holding_the_duty_is_called_dependent():
    rng = np.random.default_rng(4)
    u = ar1(rng, 0.9)
    e = 0.1 * np.roll(u, 4) + ar1(rng, 0.5)
    test = independence(u, e)
    assert not test.passed and test.p_value < 1e-6
    assert int(test.lags[np.argmax(np.abs(test.values))]) == 4


def test_residual_diagnostics_give_the_fits_columns():
    rng = np.random.default_rng(5)
    u, e = rng.normal(size=N), rng.normal(size=N)
    e[10] = np.nan  # a dropped sample is left out of both
    d = residual_diagnostics(u, e)
    cols = d.columns()
    assert cols["resid_n"] == N - 1 and len(cols["resid_acf"]) == LAGS + 1 and cols["resid_acf"][0] == 1.0
    assert len(cols["duty_resid_ccf"]) == 2 * LAGS + 1
    assert cols["resid_acf_max"] == pytest.approx(np.max(np.abs(cols["resid_acf"][1:])))
    assert isinstance(cols["resid_white"], bool) and isinstance(cols["duty_resid_independent"], bool)
    assert residual_diagnostics(u[:99], e[:99]) is None  # fewer than 4 × 25 samples
    with pytest.raises(ValueError, match="differ in length"):
        residual_diagnostics(u, e[:-1])
    with pytest.raises(ValueError, match="max_lag"):
        DiagnosticSettings(max_lag=0)


def test_parameter_correlation_of_a_known_covariance():
    std = np.array([0.01, 5.0, 0.002])
    rho = np.array([[1.0, 0.95, -0.2], [0.95, 1.0, 0.1], [-0.2, 0.1, 1.0]])
    corr = parameter_correlation(("u0", "a1", "M"), rho * np.outer(std, std))
    assert np.allclose(corr.matrix, rho, atol=1e-12)
    assert corr.strongest == ("u0", "a1", pytest.approx(0.95))
    cols = corr.columns()
    assert cols["param_corr_names"] == "u0,a1,M" and cols["param_corr_pair"] == "u0,a1"
    assert np.allclose(np.reshape(cols["param_corr"], (3, 3)), rho)


# -- in the fits table ---------------------------------------------------------------------------

def _window_fits(noise: np.ndarray):
    """One 100 s window of the simplified model's velocity under a duty that steps from its null
    to either side and back every second (with dither), ``noise`` added to the velocity,
    through the identifier."""
    import polars as pl

    from vctlog.identify import identify_windows
    from vctlog.model import ActuatorModel, StaticMap

    rng = np.random.default_rng(11)
    n = noise.size
    t = np.arange(n) * 0.01
    duty = 0.5 + 0.06 * np.array([0.0, 1.0, 0.0, -1.0])[(t // 1.0).astype(int) % 4] + rng.normal(0, 0.01, n)
    model = ActuatorModel(StaticMap(0.5, 900.0, -400.0, 800.0, 300.0, 0.2, 0.8), 0.05, 3)
    v = model.simulate_velocity(duty)
    frame = pl.DataFrame({"t_s": t, "position_deg": model.simulate_position(duty), "velocity_deg_s": v + noise,
                          "velocity_std_deg_s": np.full(n, 2.0), "reference_deg": np.cumsum(duty - 0.5),
                          "duty": duty, "valid": np.ones(n, dtype=bool)})
    fits = identify_windows(frame, None, recording="r", engine_id=None, actuator="inlet")
    return fits.row(0, named=True)


def test_the_fits_table_carries_each_windows_diagnostics():
    rng = np.random.default_rng(12)
    white = _window_fits(rng.normal(0, 2.0, 10_000))
    assert white["status"] == "ok"
    # the right model on white noise leaves a white residual the duty does not predict
    assert white["resid_white"] and white["duty_resid_independent"]
    assert white["resid_n"] > 1500 and len(white["resid_acf"]) == LAGS + 1
    names = white["param_corr_names"].split(",")
    corr = np.reshape(white["param_corr"], (len(names), len(names)))
    assert np.allclose(corr, corr.T) and np.allclose(np.diag(corr), 1.0)
    a, b = white["param_corr_pair"].split(",")
    assert corr[names.index(a), names.index(b)] == pytest.approx(white["param_corr_max"])
    # a coloured velocity error (a Kalman estimate's) is called so, the duty still independent
    coloured = _window_fits(2.0 * ar1(rng, 0.9, 10_000) * np.sqrt(1 - 0.81))
    assert coloured["status"] == "ok" and not coloured["resid_white"]
    assert coloured["resid_acf"][1] == pytest.approx(0.9, abs=0.05)
    assert coloured["duty_resid_independent"]


def test_the_lags_are_those_of_the_full_direct_correlation():
    """Each lag is summed as the direct (not FFT) full correlation sums it: the same numbers."""
    rng = np.random.default_rng(3)
    u, e = ar1(rng, 0.8), ar1(rng, 0.5) + 2.0
    x = e - e.mean()
    full = np.correlate(x, x, mode="full")
    assert np.array_equal(autocorrelation(e, LAGS), full[N - 1: N + LAGS] / full[N - 1])
    uu, ee = u - u.mean(), e - e.mean()
    full = np.correlate(ee, uu, mode="full")
    assert np.array_equal(cross_correlation(u, e, LAGS), full[N - 1 - LAGS: N + LAGS] / np.sqrt((uu @ uu) * (ee @ ee)))
