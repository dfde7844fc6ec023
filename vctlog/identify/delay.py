"""Initial transport delay from an impulse-response estimate, reference → velocity (paper §3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vctlog.identify.linalg import cross


@dataclass(frozen=True)
class DelayEstimate:
    """Impulse-response estimate of the closed loop, reference → velocity, and the delay it shows.

    ``response[j]`` (deg/s per deg of reference) is the velocity ``lags[j]`` samples after a
    unit reference step; ``noise_floor`` is the largest coefficient magnitude not yet ruled
    out as noise. ``steps`` is the first lag ≥ 0 whose coefficient rises above the floor, or
    None when no coefficient does (no usable excitation).
    """

    steps: int | None
    lags: np.ndarray
    response: np.ndarray
    noise_floor: float


def estimate_delay(
    reference_deg: np.ndarray,
    velocity_deg_s: np.ndarray,
    usable: np.ndarray,
    *,
    increments: bool = True,
    max_lag: int = 40,
    lead: int = 10,
    threshold: float = 4.0,
    peak_fraction: float = 0.15,
) -> DelayEstimate:
    """Least-squares FIR of the velocity on reference increments ``Δr[k − j]``, ``j = −lead…max_lag``.

    The bench PI moves the duty in the same tick as a reference step, and the duty of tick
    ``j`` first drives the velocity at tick ``j + 1 + td``, so the closed-loop response is zero
    for lags up to the plant delay and the first significant lag is the delay plus one.
    Regressing on the increments (sparse, nearly white for step references) rather than on the
    reference level keeps the problem well conditioned, and the closed loop's velocity response
    to a reference step dies out within the FIR. With ``increments=False`` the regressor is the
    signal itself — for the duty → velocity response, which settles to the map's value instead
    of dying out. The non-causal lags ``−lead…−1`` must be
    zero in truth; their scatter calibrates the noise floor (robust to coloured velocity noise,
    for which the textbook LS σ is optimistic): a lag counts once
    ``|h_j| > max(threshold·rms(h_{<0}), peak_fraction·max|h|)``.
    Only rows where ``usable`` holds (and the velocity is finite) enter the regression.
    """
    r = np.asarray(reference_deg, dtype=float)
    v = np.asarray(velocity_deg_s, dtype=float)
    dr = np.diff(r, prepend=r[0]) if increments else r - np.nanmean(r)
    dr = np.where(np.isfinite(dr), dr, 0.0)
    lags = np.arange(-lead, max_lag + 1)
    n = len(v)
    rows = np.flatnonzero(usable & np.isfinite(v))
    rows = rows[(rows >= max_lag) & (rows < n - lead)]
    if rows.size < 4 * len(lags) or not np.any(dr[rows[0] - max_lag:] != 0.0):
        return DelayEstimate(None, lags, np.zeros(len(lags)), np.inf)
    X = dr[rows[:, None] - lags[None, :]]
    X = np.column_stack((X, np.ones(len(rows))))
    # normal equations: a few dozen unknowns, thousands of rows (an SVD would cost 10× more)
    G = cross(X)
    G[np.diag_indices_from(G)] += 1e-9 * np.trace(G) / len(G)
    coef = np.linalg.solve(G, cross(X, v[rows]))
    h = coef[:-1]
    noise = threshold * float(np.sqrt(np.mean(h[lags < 0] ** 2)))
    floor = max(noise, peak_fraction * float(np.max(np.abs(h))))
    above = np.flatnonzero((lags >= 0) & (np.abs(h) > floor))
    return DelayEstimate(int(lags[above[0]]) if above.size else None, lags, h, floor)
