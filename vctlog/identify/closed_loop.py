"""Closed-loop identification: the projection method of Forssell & Ljung (1999/2000).

The duty of a closed loop is ``u = S·r + (noise fed back through the controller)``. The direct
method fits the model to ``u`` as applied; with coloured output noise the fed-back part of
``u`` correlates with the noise in the output error, and an output-error fit is biased. The
projection method first estimates the map reference → duty by a long *non-causal* FIR (stage
1), so that what remains of ``u`` is uncorrelated with the reference, and then fits the model
with the projected duty ``û`` — a function of the reference alone, hence noise-free — as input
(stage 2).

The loop here is nonlinear (a saturating map, clipped duty, end stops), so the duty's response
to a reference step is not proportional to the step, nor symmetric in its sign (the map's
branches differ). Stage 1 therefore regresses on ``order`` channels of the reference increments
— ``Δr``, ``|Δr|``, ``Δr·|Δr|``, ``Δr²``, ``Δr³`` in that order (``order`` 1 is the classical
linear projection) — each with its own FIR: still a function of ``r`` only.
It is fitted on the samples the model describes (off the end stops, where the wound-up
integrator holds the duty far from anything a step response explains).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def _channels(reference_deg: np.ndarray, order: int) -> np.ndarray:
    r = np.asarray(reference_deg, dtype=float)
    dr = np.diff(r, prepend=r[0])
    dr = np.where(np.isfinite(dr), dr, 0.0)
    scale = max(float(np.max(np.abs(dr))), 1e-12)
    x = dr / scale
    return np.array([x, np.abs(x), x * np.abs(x), x * x, x**3][:order])


def _lagged_design(C: np.ndarray, lags: np.ndarray) -> sp.csr_matrix:
    """Sparse design: column (m, j) holds channel m delayed by lag j (zero outside the data)."""
    m_ch, n = C.shape
    rows, cols, vals = [], [], []
    for m in range(m_ch):
        nz = np.flatnonzero(C[m])
        for jj, lag in enumerate(lags):
            t = nz + lag
            ok = (t >= 0) & (t < n)
            rows.append(t[ok])
            cols.append(np.full(int(ok.sum()), m * len(lags) + jj))
            vals.append(C[m, nz[ok]])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(n, m_ch * len(lags)))


def project_duty(
    reference_deg: np.ndarray,
    duty: np.ndarray,
    rows: np.ndarray,
    *,
    lags_before: int,
    lags_after: int,
    order: int = 3,
    ridge: float = 1e-6,
) -> np.ndarray:
    """The part of ``duty`` explained by the reference: stage 1 of the projection method.

    ``duty[k] ≈ β + Σ_m Σ_{j=−lags_before…lags_after} g_{m,j}·c_m[k − j]`` with ``c_m`` the
    reference-increment channels, fitted by least squares on ``rows`` (bool mask) and evaluated
    on every sample; clipped to 0–1 (a duty). The design is sparse for step references (the
    increments are), which keeps a 1.8 s FIR on 100 s cheap. ``ridge`` (relative to the mean
    diagonal) keeps lags that never saw a step determined.
    """
    u = np.asarray(duty, dtype=float)
    w = np.asarray(rows, dtype=bool) & np.isfinite(u)
    C = _channels(reference_deg, order)
    lags = np.arange(-lags_before, lags_after + 1)
    X = _lagged_design(C, lags)
    Xw = X[w]
    uw = u[w]
    # centre on the fitted rows, so the intercept drops out of the normal equations
    mean_x = np.asarray(Xw.mean(axis=0)).ravel()
    mean_u = float(uw.mean())
    G = (Xw.T @ Xw).toarray() - w.sum() * np.outer(mean_x, mean_x)
    rhs = Xw.T @ (uw - mean_u)
    G[np.diag_indices_from(G)] += ridge * max(float(np.mean(np.diag(G))), 1e-300)
    coef = np.linalg.solve(G, rhs)
    u_hat = mean_u + X @ coef - float(mean_x @ coef)
    return np.clip(u_hat, 0.0, 1.0)
