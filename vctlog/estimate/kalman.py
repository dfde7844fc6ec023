"""Kalman filter and RTS smoother for a position measured at irregular times.

The state is the position and its first ``d - 1`` time derivatives: ``d = 2`` is the
constant-velocity model driven by white acceleration (``"cv"``), ``d = 3`` the
constant-acceleration model driven by white jerk (``"ca"``). Both use the exact
discretisation of the continuous model over any step ``dt`` (the "continuous white-noise"
models, as ``filterpy.common.Q_continuous_white_noise`` builds them)::

    cv: F = [[1, dt], [0, 1]]            Q = q·[[dt³/3, dt²/2], [dt²/2, dt]]
    ca: F = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]]
        Q = q·[[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]]

with ``q`` the spectral density of the driving noise (deg²/s³ for cv, deg²/s⁵ for ca).
The measurement is the position alone, ``H = [1, 0(, 0)]``, with variance ``R`` (deg²).

The state sequence is a list of *nodes* in time order: measurement nodes (a reading to
absorb) and prediction-only nodes (``z = NaN``, e.g. the 10 ms ticks at which an estimate
is wanted). Because prediction-only nodes are ordinary members of the sequence, the RTS
recursion passes through them and delivers the exact smoothed marginal at their times
(the same as conditioning the Gaussian bridge between the neighbouring measurement nodes).
A node flagged ``kick`` adds ``diag(kick_var)`` to the process noise of the step into it:
large variances on the derivatives (none on the position) decouple the motion on either
side while the position stays continuous — used at end-stop impacts, where the velocity
drops to zero faster than any smooth model allows.

The smoother solves with the predicted covariance by a Cholesky factorisation of its
correlation matrix (its diagonal spans many decades), which keeps the smoothed covariances
accurate to ~1e-12 of their range against a long-double reference. The loops are compiled
with numba and written out in scalars (2×2 and 3×3 symmetric covariances): a step costs
tens of nanoseconds.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numba
import numpy as np

Model = Literal["cv", "ca"]
STATE_DIM: dict[str, int] = {"cv": 2, "ca": 3}
"""State dimension per model: position + velocity (cv), + acceleration (ca)."""

_LOG_2PI = math.log(2.0 * math.pi)

CHUNK_NODES = 1 << 17
"""Nodes filtered at a time by :meth:`NodeSequence.run`: their filtered states, 8·(d + d²)
bytes a node, take ~6 MB (cv) to ~13 MB (ca) at a time."""


# --- constant velocity: state (a, b) = (position, velocity), P = [[p00, p01], [p01, p11]] ---


@numba.njit(cache=True, inline="always")
def _cv_predict(a, b, p00, p01, p11, dt, q, kick, kv0, kv1):
    a = a + dt * b
    p00 = p00 + dt * (2.0 * p01 + dt * p11) + q * dt * dt * dt / 3.0
    p01 = p01 + dt * p11 + q * dt * dt / 2.0
    p11 = p11 + q * dt
    if kick:
        p00 += kv0
        p11 += kv1
    return a, b, p00, p01, p11


@numba.njit(cache=True, inline="always")
def _cv_update(a, b, p00, p01, p11, z, R):
    nu = z - a
    s = p00 + R
    k0 = p00 / s
    k1 = p01 / s
    return (a + k0 * nu, b + k1 * nu, p00 - k0 * k0 * s, p01 - k0 * k1 * s, p11 - k1 * k1 * s, nu, s)


@numba.njit(cache=True)
def _cv_forward(t, z, kick, x0, P0, q, R, kv, xf, Pf, nu_out, s_out):
    a, b = x0[0], x0[1]
    p00, p01, p11 = P0[0, 0], P0[0, 1], P0[1, 1]
    xf[0, 0], xf[0, 1] = a, b
    Pf[0, 0, 0], Pf[0, 0, 1], Pf[0, 1, 0], Pf[0, 1, 1] = p00, p01, p01, p11
    nu_out[0] = np.nan
    s_out[0] = np.nan
    for k in range(1, t.shape[0]):
        a, b, p00, p01, p11 = _cv_predict(a, b, p00, p01, p11, t[k] - t[k - 1], q[k], kick[k], kv[0], kv[1])
        if math.isnan(z[k]):
            nu_out[k] = np.nan
            s_out[k] = np.nan
        else:
            a, b, p00, p01, p11, nu_out[k], s_out[k] = _cv_update(a, b, p00, p01, p11, z[k], R)
        xf[k, 0], xf[k, 1] = a, b
        Pf[k, 0, 0], Pf[k, 0, 1], Pf[k, 1, 0], Pf[k, 1, 1] = p00, p01, p01, p11


@numba.njit(cache=True)
def _cv_innovation_sums(t, z, kick, x0, P0, scale, factors, R, kv):
    a, b = x0[0], x0[1]
    p00, p01, p11 = P0[0, 0], P0[0, 1], P0[1, 1]
    ll = 0.0
    nis = 0.0
    for k in range(1, t.shape[0]):
        a, b, p00, p01, p11 = _cv_predict(a, b, p00, p01, p11, t[k] - t[k - 1], scale * factors[k], kick[k],
                                          kv[0], kv[1])
        a, b, p00, p01, p11, nu, s = _cv_update(a, b, p00, p01, p11, z[k], R)
        if not kick[k]:
            ll -= 0.5 * (_LOG_2PI + math.log(s) + nu * nu / s)
            nis += nu * nu / s
    return ll, nis


@numba.njit(cache=True, inline="always")
def _gain2(q00, q01, q11, c00, c01, c10, c11):
    """C Pp⁻¹ for Pp = [[q00, q01], [q01, q11]], by a Cholesky solve of the correlation-scaled
    system (Pp's diagonal spans decades: deg² against (deg/s)²)."""
    s0, s1 = 1.0 / math.sqrt(q00), 1.0 / math.sqrt(q11)
    r = q01 * s0 * s1
    il = 1.0 / math.sqrt(1.0 - r * r)
    y0, y1 = c00 * s0, (c01 * s1 - r * c00 * s0) * il
    g01 = y1 * il * s1
    g00 = (y0 - r * y1 * il) * s0
    y0, y1 = c10 * s0, (c11 * s1 - r * c10 * s0) * il
    g11 = y1 * il * s1
    g10 = (y0 - r * y1 * il) * s0
    return g00, g01, g10, g11


@numba.njit(cache=True)
def _cv_rts(t, kick, q, kv, xf, Pf, xs, Ps, energy, mean_energy):
    n = t.shape[0]
    xs[n - 1] = xf[n - 1]
    Ps[n - 1] = Pf[n - 1]
    energy[0] = np.nan
    mean_energy[0] = np.nan
    for k in range(n - 2, -1, -1):
        dt = t[k + 1] - t[k]
        p00, p01, p11 = Pf[k, 0, 0], Pf[k, 0, 1], Pf[k, 1, 1]
        pa, pb, q00, q01, q11 = _cv_predict(xf[k, 0], xf[k, 1], p00, p01, p11, dt, q[k + 1], kick[k + 1], kv[0], kv[1])
        # G = P Fᵀ Pp⁻¹
        c00, c01 = p00 + dt * p01, p01
        c10, c11 = p01 + dt * p11, p11
        g00, g01, g10, g11 = _gain2(q00, q01, q11, c00, c01, c10, c11)
        da, db = xs[k + 1, 0] - pa, xs[k + 1, 1] - pb
        xs[k, 0] = xf[k, 0] + g00 * da + g01 * db
        xs[k, 1] = xf[k, 1] + g10 * da + g11 * db
        # Ps = P + G (Ps[k+1] - Pp) Gᵀ
        d00 = Ps[k + 1, 0, 0] - q00
        d01 = Ps[k + 1, 0, 1] - q01
        d11 = Ps[k + 1, 1, 1] - q11
        m00, m01 = g00 * d00 + g01 * d01, g00 * d01 + g01 * d11
        m10, m11 = g10 * d00 + g11 * d01, g10 * d01 + g11 * d11
        s00 = p00 + m00 * g00 + m01 * g01
        s01 = p01 + m00 * g10 + m01 * g11
        s11 = p11 + m10 * g10 + m11 * g11
        Ps[k, 0, 0], Ps[k, 0, 1], Ps[k, 1, 0], Ps[k, 1, 1] = s00, s01, s01, s11
        if kick[k + 1] or dt <= 0.0:
            energy[k + 1] = np.nan
            mean_energy[k + 1] = np.nan
            continue
        # E[w wᵀ] of the step's process noise w = x[k+1] - F x[k] under the smoothed
        # posterior (cross-covariance Cov(x[k], x[k+1]) = G Ps[k+1]), then tr(Q₁⁻¹ E[w wᵀ])
        # with Q₁ the unit-density process noise of the step
        r00, r01, r11 = Ps[k + 1, 0, 0], Ps[k + 1, 0, 1], Ps[k + 1, 1, 1]
        c00, c01 = g00 * r00 + g01 * r01, g00 * r01 + g01 * r11
        c10, c11 = g10 * r00 + g11 * r01, g10 * r01 + g11 * r11
        f00, f01, f10, f11 = c00 + dt * c10, c01 + dt * c11, c10, c11
        m0 = xs[k + 1, 0] - xs[k, 0] - dt * xs[k, 1]
        m1 = xs[k + 1, 1] - xs[k, 1]
        e00 = m0 * m0 + r00 - 2.0 * f00 + s00 + dt * (2.0 * s01 + dt * s11)
        e01 = m0 * m1 + r01 - f01 - f10 + s01 + dt * s11
        e11 = m1 * m1 + r11 - 2.0 * f11 + s11
        i1 = 1.0 / dt
        energy[k + 1] = i1 * (4.0 * e11 + i1 * (12.0 * i1 * e00 - 12.0 * e01))
        mean_energy[k + 1] = i1 * (4.0 * m1 * m1 + i1 * (12.0 * i1 * m0 * m0 - 12.0 * m0 * m1))


# --- constant acceleration: state (a, b, c), P symmetric with p00 p01 p02 p11 p12 p22 ---


@numba.njit(cache=True, inline="always")
def _ca_predict(a, b, c, p00, p01, p02, p11, p12, p22, dt, q, kick, kv0, kv1, kv2):
    h = 0.5 * dt * dt
    a = a + dt * b + h * c
    b = b + dt * c
    # A = F P (rows), then F P Fᵀ = A Fᵀ
    a00, a01, a02 = p00 + dt * p01 + h * p02, p01 + dt * p11 + h * p12, p02 + dt * p12 + h * p22
    a11, a12 = p11 + dt * p12, p12 + dt * p22
    d2, d3 = dt * dt, dt * dt * dt
    d4, d5 = d2 * d2, d2 * d3
    n00 = a00 + dt * a01 + h * a02 + q * d5 / 20.0
    n01 = a01 + dt * a02 + q * d4 / 8.0
    n02 = a02 + q * d3 / 6.0
    n11 = a11 + dt * a12 + q * d3 / 3.0
    n12 = a12 + q * d2 / 2.0
    n22 = p22 + q * dt
    if kick:
        n00 += kv0
        n11 += kv1
        n22 += kv2
    return a, b, c, n00, n01, n02, n11, n12, n22


@numba.njit(cache=True, inline="always")
def _ca_update(a, b, c, p00, p01, p02, p11, p12, p22, z, R):
    nu = z - a
    s = p00 + R
    k0, k1, k2 = p00 / s, p01 / s, p02 / s
    return (
        a + k0 * nu, b + k1 * nu, c + k2 * nu,
        p00 - k0 * k0 * s, p01 - k0 * k1 * s, p02 - k0 * k2 * s,
        p11 - k1 * k1 * s, p12 - k1 * k2 * s, p22 - k2 * k2 * s,
        nu, s,
    )  # fmt: skip


@numba.njit(cache=True, inline="always")
def _store3(x, P, k, a, b, c, p00, p01, p02, p11, p12, p22):
    x[k, 0], x[k, 1], x[k, 2] = a, b, c
    P[k, 0, 0], P[k, 0, 1], P[k, 0, 2] = p00, p01, p02
    P[k, 1, 0], P[k, 1, 1], P[k, 1, 2] = p01, p11, p12
    P[k, 2, 0], P[k, 2, 1], P[k, 2, 2] = p02, p12, p22


@numba.njit(cache=True)
def _ca_forward(t, z, kick, x0, P0, q, R, kv, xf, Pf, nu_out, s_out):
    a, b, c = x0[0], x0[1], x0[2]
    p00, p01, p02, p11, p12, p22 = P0[0, 0], P0[0, 1], P0[0, 2], P0[1, 1], P0[1, 2], P0[2, 2]
    _store3(xf, Pf, 0, a, b, c, p00, p01, p02, p11, p12, p22)
    nu_out[0] = np.nan
    s_out[0] = np.nan
    for k in range(1, t.shape[0]):
        a, b, c, p00, p01, p02, p11, p12, p22 = _ca_predict(
            a, b, c, p00, p01, p02, p11, p12, p22, t[k] - t[k - 1], q[k], kick[k], kv[0], kv[1], kv[2]
        )
        if math.isnan(z[k]):
            nu_out[k] = np.nan
            s_out[k] = np.nan
        else:
            a, b, c, p00, p01, p02, p11, p12, p22, nu_out[k], s_out[k] = _ca_update(
                a, b, c, p00, p01, p02, p11, p12, p22, z[k], R
            )
        _store3(xf, Pf, k, a, b, c, p00, p01, p02, p11, p12, p22)


@numba.njit(cache=True)
def _ca_innovation_sums(t, z, kick, x0, P0, scale, factors, R, kv):
    a, b, c = x0[0], x0[1], x0[2]
    p00, p01, p02, p11, p12, p22 = P0[0, 0], P0[0, 1], P0[0, 2], P0[1, 1], P0[1, 2], P0[2, 2]
    ll = 0.0
    nis = 0.0
    for k in range(1, t.shape[0]):
        a, b, c, p00, p01, p02, p11, p12, p22 = _ca_predict(
            a, b, c, p00, p01, p02, p11, p12, p22, t[k] - t[k - 1], scale * factors[k], kick[k], kv[0], kv[1], kv[2]
        )
        a, b, c, p00, p01, p02, p11, p12, p22, nu, s = _ca_update(a, b, c, p00, p01, p02, p11, p12, p22, z[k], R)
        if not kick[k]:
            ll -= 0.5 * (_LOG_2PI + math.log(s) + nu * nu / s)
            nis += nu * nu / s
    return ll, nis


@numba.njit(cache=True, inline="always")
def _mm(A, B, out):
    """out = A B (3×3)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@numba.njit(cache=True, inline="always")
def _mmt(A, B, out):
    """out = A Bᵀ (3×3)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[j, 0] + A[i, 1] * B[j, 1] + A[i, 2] * B[j, 2]


@numba.njit(cache=True, inline="always")
def _gain3(Pp, C, G):
    """G = C Pp⁻¹ for symmetric positive-definite Pp (3×3), by a Cholesky solve of
    Pp Gᵀ = Cᵀ on the correlation-scaled system: the diagonal of Pp spans many decades
    (deg², (deg/s)², (deg/s²)²)."""
    s0, s1, s2 = 1.0 / math.sqrt(Pp[0, 0]), 1.0 / math.sqrt(Pp[1, 1]), 1.0 / math.sqrt(Pp[2, 2])
    r01, r02, r12 = Pp[0, 1] * s0 * s1, Pp[0, 2] * s0 * s2, Pp[1, 2] * s1 * s2
    l10 = r01
    l11 = math.sqrt(1.0 - l10 * l10)
    l20 = r02
    l21 = (r12 - l20 * l10) / l11
    l22 = math.sqrt(1.0 - l20 * l20 - l21 * l21)
    for i in range(3):
        # row i of G solves (S Pp S) (S⁻¹ gᵢᵀ) = S cᵢᵀ, S = diag(s)
        b0, b1, b2 = C[i, 0] * s0, C[i, 1] * s1, C[i, 2] * s2
        y0 = b0
        y1 = (b1 - l10 * y0) / l11
        y2 = (b2 - l20 * y0 - l21 * y1) / l22
        u2 = y2 / l22
        u1 = (y1 - l21 * u2) / l11
        u0 = y0 - l10 * u1 - l20 * u2
        G[i, 0], G[i, 1], G[i, 2] = u0 * s0, u1 * s1, u2 * s2


@numba.njit(cache=True, inline="always")
def _ca_unit_energy(M, dt):
    """tr(Q₁⁻¹ M) for symmetric M (3×3), Q₁ the ca process noise of a step dt at unit density."""
    i1 = 1.0 / dt
    i2 = i1 * i1
    i3 = i2 * i1
    e = 720.0 * i2 * i3 * M[0, 0] + 192.0 * i3 * M[1, 1] + 9.0 * i1 * M[2, 2]
    return e + 2.0 * (-360.0 * i2 * i2 * M[0, 1] + 60.0 * i3 * M[0, 2] - 36.0 * i2 * M[1, 2])


@numba.njit(cache=True)
def _ca_rts(t, kick, q, kv, xf, Pf, xs, Ps, energy, mean_energy):
    n = t.shape[0]
    xs[n - 1] = xf[n - 1]
    Ps[n - 1] = Pf[n - 1]
    energy[0] = np.nan
    mean_energy[0] = np.nan
    F = np.zeros((3, 3))
    Pp = np.empty((3, 3))
    C = np.empty((3, 3))
    G = np.empty((3, 3))
    D = np.empty((3, 3))
    A = np.empty((3, 3))
    B = np.empty((3, 3))
    dx = np.empty(3)
    for k in range(n - 2, -1, -1):
        dt = t[k + 1] - t[k]
        F[0, 0], F[0, 1], F[0, 2], F[1, 1], F[1, 2], F[2, 2] = 1.0, dt, 0.5 * dt * dt, 1.0, dt, 1.0
        P = Pf[k]
        pa, pb, pc, n00, n01, n02, n11, n12, n22 = _ca_predict(
            xf[k, 0], xf[k, 1], xf[k, 2], P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2],
            dt, q[k + 1], kick[k + 1], kv[0], kv[1], kv[2],
        )  # fmt: skip
        Pp[0, 0], Pp[0, 1], Pp[0, 2], Pp[1, 1], Pp[1, 2], Pp[2, 2] = n00, n01, n02, n11, n12, n22
        Pp[1, 0], Pp[2, 0], Pp[2, 1] = n01, n02, n12
        _mmt(P, F, C)  # P Fᵀ
        _gain3(Pp, C, G)  # G = P Fᵀ Pp⁻¹
        dx[0], dx[1], dx[2] = xs[k + 1, 0] - pa, xs[k + 1, 1] - pb, xs[k + 1, 2] - pc
        for i in range(3):
            xs[k, i] = xf[k, i] + G[i, 0] * dx[0] + G[i, 1] * dx[1] + G[i, 2] * dx[2]
            for j in range(3):
                D[i, j] = Ps[k + 1, i, j] - Pp[i, j]
        _mm(G, D, A)
        _mmt(A, G, B)  # G (Ps[k+1] - Pp) Gᵀ
        for i in range(3):
            for j in range(3):
                Ps[k, i, j] = P[i, j] + 0.5 * (B[i, j] + B[j, i])
        if kick[k + 1] or dt <= 0.0:
            energy[k + 1] = np.nan
            mean_energy[k + 1] = np.nan
            continue
        # as in _cv_rts: tr(Q₁⁻¹ E[w wᵀ]), E[w wᵀ] = m mᵀ + Ps[k+1] − F C₁ − (F C₁)ᵀ + F Ps[k] Fᵀ
        # with m = xs[k+1] − F xs[k] and C₁ = G Ps[k+1]
        _mm(G, Ps[k + 1], A)
        _mm(F, A, B)  # F C₁
        _mm(F, Ps[k], A)
        _mmt(A, F, C)  # F Ps[k] Fᵀ
        for i in range(3):
            dx[i] = xs[k + 1, i] - (F[i, 0] * xs[k, 0] + F[i, 1] * xs[k, 1] + F[i, 2] * xs[k, 2])
        for i in range(3):
            for j in range(3):
                D[i, j] = dx[i] * dx[j] + Ps[k + 1, i, j] - B[i, j] - B[j, i] + C[i, j]
        energy[k + 1] = _ca_unit_energy(D, dt)
        for i in range(3):
            for j in range(3):
                D[i, j] = dx[i] * dx[j]
        mean_energy[k + 1] = _ca_unit_energy(D, dt)


_KERNELS = {
    "cv": (_cv_forward, _cv_rts, _cv_innovation_sums),
    "ca": (_ca_forward, _ca_rts, _ca_innovation_sums),
}


@dataclass(frozen=True)
class NodeEstimates:
    """Estimates at every node of a state sequence.

    ``x`` (n, d): state means (deg, deg/s, deg/s²); ``P`` (n, d, d): their covariances;
    ``innovation`` (n,): reading minus predicted position (deg), NaN at nodes without a
    reading; ``innovation_var`` (n,): its predicted variance (deg²), NaN likewise.
    ``x``/``P`` are the filtered (causal) or the smoothed estimates, as asked.
    ``step_energy`` (n,), smoothed runs only: for the step into each node, the expected
    process-noise energy ``tr(Q₁⁻¹ E[w wᵀ])`` under the smoothed posterior, with ``Q₁`` the
    step's process noise at unit spectral density (so its prior mean is ``d·q``); NaN at node
    0, at kicked steps and at zero-length steps. ``step_mean_energy`` (n,), likewise: the part
    of that energy carried by the smoothed mean alone, ``mᵀ Q₁⁻¹ m`` with ``m = x̂[k+1] − F x̂[k]``;
    the rest, ``step_energy − step_mean_energy``, is the posterior covariance's share.
    """

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    innovation_var: np.ndarray
    step_energy: np.ndarray | None
    step_mean_energy: np.ndarray | None


def initial_state(model: Model, z0: float, R: float, derivative_std: tuple[float, ...]):
    """Prior at the first reading ``z0`` (deg): position = the reading (variance ``R``, deg²),
    derivatives zero with standard deviations ``derivative_std`` (deg/s, deg/s²)."""
    d = STATE_DIM[model]
    x0 = np.zeros(d)
    x0[0] = z0
    P0 = np.diag([R, *(s * s for s in derivative_std[: d - 1])])
    return x0, P0


@dataclass(frozen=True)
class NodeChunk:
    """A stretch of a node sequence: ``t`` (s), ``z`` (deg, NaN = prediction-only node),
    ``kick`` (bool, as in :class:`NodeSequence`) and ``q`` (the process-noise density of the
    step into each node); ``layout``: whatever its builder wants to know of it again when
    :func:`run_chunks` hands the chunk's results back (e.g. where its ticks lie among its nodes)."""

    t: np.ndarray
    z: np.ndarray
    kick: np.ndarray
    q: np.ndarray
    layout: object = None


def run_chunks(
    model: Model,
    chunk: Callable[[int], NodeChunk],
    count: int,
    x0: np.ndarray,
    P0: np.ndarray,
    R: float,
    kick_var: np.ndarray,
    smooth: bool,
    *,
    innovations: Callable[[NodeChunk, np.ndarray, np.ndarray], None],
    states: Callable[[NodeChunk, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None], None],
    spill_dir: str | Path | None = None,
) -> None:
    """Filter (and, if ``smooth``, RTS-smooth) a node sequence given as ``count`` consecutive
    chunks, holding one chunk at a time.

    ``chunk(i)`` builds chunk ``i``, of at least one node (called once on the way forward and,
    when smoothing, once more on the way back, so it must give the same nodes both times); the
    sequence's first node
    holds the prior ``x0``/``P0`` (deg, deg/s…) and is not updated; ``R`` is the reading
    variance (deg²). Each chunk is filtered from the last filtered state of the one before, in
    the order one pass over the whole sequence takes: the numbers are the same, bit for bit,
    wherever the chunks are cut.

    ``innovations(c, nu, s)`` receives each chunk ``c`` (as ``chunk`` built it) with its
    innovations (deg) and their variances (deg²), NaN at nodes without a reading, in chunk
    order. ``states(c, x, P, energy, mean_energy)`` receives its states (``x`` (n, d), ``P``
    (n, d, d)): filtered, in chunk order, without smoothing; smoothed, from the last chunk back
    to the first, with the step energies of :class:`NodeEstimates` for the steps *out of* each
    node (NaN where the step is kicked or of zero length; one fewer than the nodes in the last
    chunk). Between the passes the filtered states wait in a temporary file in ``spill_dir``
    (None: the system's temporary folder).
    """
    forward, rts, _ = _KERNELS[model]
    d = x0.shape[0]
    row = d + d * d  # a node's filtered mean and covariance, as stored
    with tempfile.TemporaryFile(dir=spill_dir) as store:
        x_prev, P_prev, t_prev = x0, P0, None
        sizes = []
        for i in range(count):
            c = chunk(i)
            if c.t.shape[0] == 0:
                # (the kernels index a chunk's first and last node)
                raise ValueError(f"chunk {i} has no nodes")
            # the last node before the chunk (its filtered state as the prior) leads it; the
            # first chunk's own first node holds the prior
            lead = 0 if t_prev is None else 1
            t = c.t if t_prev is None else np.concatenate([[t_prev], c.t])
            z = c.z if t_prev is None else np.concatenate([[np.nan], c.z])
            kick = c.kick if t_prev is None else np.concatenate([[False], c.kick])
            q = c.q if t_prev is None else np.concatenate([[0.0], c.q])
            n = t.shape[0]
            xf, Pf = np.empty((n, d)), np.empty((n, d, d))
            nu, s = np.empty(n), np.empty(n)
            forward(t, z, kick, x_prev, P_prev, q, R, kick_var, xf, Pf, nu, s)
            innovations(c, nu[lead:], s[lead:])
            if smooth:
                np.hstack([xf[lead:], Pf[lead:].reshape(-1, d * d)]).tofile(store)
            else:
                states(c, xf[lead:], Pf[lead:], None, None)
            sizes.append(n - lead)
            x_prev, P_prev, t_prev = xf[-1].copy(), Pf[-1].copy(), t[-1]
        if not smooth:
            return
        ends = np.cumsum(sizes)
        x_next, P_next = np.empty((0, d)), np.empty((0, d, d))
        t_next, kick_next, q_next = np.empty(0), np.empty(0, dtype=np.bool_), np.empty(0)
        for i in reversed(range(count)):
            c = chunk(i)
            store.seek(int(ends[i] - sizes[i]) * row * 8)
            filtered = np.fromfile(store, dtype=np.float64, count=sizes[i] * row).reshape(-1, row)
            # the next chunk's first node (already smoothed) closes this one: RTS starts from it
            xf = np.vstack([filtered[:, :d], x_next])
            Pf = np.concatenate([filtered[:, d:].reshape(-1, d, d), P_next])
            t = np.concatenate([c.t, t_next])
            kick = np.concatenate([c.kick, kick_next])
            q = np.concatenate([c.q, q_next])
            xs, Ps = np.empty_like(xf), np.empty_like(Pf)
            energy, mean_energy = np.empty(t.shape[0]), np.empty(t.shape[0])
            rts(t, kick, q, kick_var, xf, Pf, xs, Ps, energy, mean_energy)
            n = sizes[i]
            states(c, xs[:n], Ps[:n], energy[1:], mean_energy[1:])
            x_next, P_next = xs[:1].copy(), Ps[:1].copy()
            t_next, kick_next, q_next = c.t[:1], c.kick[:1], c.q[:1]


@dataclass(frozen=True)
class NodeSequence:
    """The nodes a filter runs over and what it holds fixed, whatever the process noise.

    ``t`` (s, non-decreasing), ``z`` (deg, NaN = prediction-only node), ``kick`` (bool: the
    step into the node gets ``diag(kick_var)`` added to its process noise); node 0 holds the
    prior ``x0``/``P0`` and is not updated; ``R``: reading variance (deg²). Each method takes
    ``q``, the process-noise spectral density: one for all steps or one per node (for the step
    into it).
    """

    model: Model
    t: np.ndarray
    z: np.ndarray
    kick: np.ndarray
    x0: np.ndarray
    P0: np.ndarray
    R: float
    kick_var: np.ndarray

    def __post_init__(self) -> None:
        # contiguous float/bool arrays, as the compiled kernels take them
        for name, dtype in (("t", np.float64), ("z", np.float64), ("kick", np.bool_), ("x0", np.float64),
                            ("P0", np.float64), ("kick_var", np.float64)):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), dtype=dtype))
        object.__setattr__(self, "R", float(self.R))

    def _scaled(self, q: float | np.ndarray, factors: np.ndarray | None) -> tuple[float, np.ndarray]:
        """``q`` as a scale and per-node factors, the step into node k getting
        ``scale·factors[k]``: ``factors`` as given (no array ``q·factors`` of every node, tens of
        MB for a day's readings), a constant's a view that holds no memory."""
        if factors is not None:
            factors = np.ascontiguousarray(factors, dtype=np.float64)
            if factors.shape != self.t.shape:  # (the compiled kernels do not check their bounds)
                raise ValueError(f"factors must have one value per node {self.t.shape}, got {factors.shape}")
            return float(q), factors
        if np.ndim(q) == 0:
            return float(q), np.broadcast_to(1.0, self.t.shape)
        return 1.0, np.ascontiguousarray(np.broadcast_to(np.asarray(q, dtype=np.float64), self.t.shape))

    def run(self, q: float | np.ndarray, smooth: bool, chunk_nodes: int | None = None,
            factors: np.ndarray | None = None) -> NodeEstimates:
        """Filter (and, if ``smooth``, RTS-smooth) the nodes; with ``factors``, the step into
        node k gets ``q·factors[k]``.

        A sequence longer than ``chunk_nodes`` (None → :data:`CHUNK_NODES`) goes through
        :func:`run_chunks` in chunks of that many nodes: the same numbers, bit for bit, with the
        filtered states of one chunk in memory at a time (the results are still every node's).
        """
        return self._run(q, factors, smooth, chunk_nodes, states=True)

    def step_energies(self, q: float | np.ndarray, chunk_nodes: int | None = None,
                      spill_dir: str | Path | None = None, *, factors: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """``step_energy`` and ``step_mean_energy`` of the smoothed run (see
        :class:`NodeEstimates`) without the states: a long sequence's noise estimate holds two
        numbers a node, not ``d + d²``. The filtered states wait in ``spill_dir`` (as in
        :func:`run_chunks`); ``factors`` as in :meth:`run`."""
        nodes = self._run(q, factors, True, chunk_nodes, states=False, spill_dir=spill_dir)
        return nodes.step_energy, nodes.step_mean_energy

    def _run(self, q: float | np.ndarray, factors: np.ndarray | None, smooth: bool, chunk_nodes: int | None,
             states: bool, spill_dir: str | Path | None = None) -> NodeEstimates:
        scale, factors = self._scaled(q, factors)
        n, d = self.t.shape[0], self.x0.shape[0]
        size = CHUNK_NODES if chunk_nodes is None else chunk_nodes
        if size < 2:
            raise ValueError(f"chunk_nodes must be ≥ 2, got {size}")
        starts = range(0, n, size)
        # (the innovations only with the states: the noise estimate's runs want neither, and
        # a long recording's readings make each array tens of MB)
        nu, s = (np.empty(n), np.empty(n)) if states else (None, None)
        x = np.empty((n, d)) if states else None
        P = np.empty((n, d, d)) if states else None
        energy = np.full(n, np.nan) if smooth else None
        mean_energy = np.full(n, np.nan) if smooth else None

        def chunk(i: int) -> NodeChunk:
            part = slice(starts[i], starts[i] + size)
            return NodeChunk(self.t[part], self.z[part], self.kick[part], scale * factors[part], layout=starts[i])

        def innovations(c, nu_c, s_c):
            if states:
                nu[c.layout : c.layout + nu_c.shape[0]], s[c.layout : c.layout + s_c.shape[0]] = nu_c, s_c

        def kept(c, x_c, P_c, e_c, me_c):
            lo = c.layout
            if states:
                x[lo : lo + x_c.shape[0]], P[lo : lo + P_c.shape[0]] = x_c, P_c
            if e_c is not None:
                energy[lo + 1 : lo + 1 + e_c.shape[0]] = e_c
                mean_energy[lo + 1 : lo + 1 + me_c.shape[0]] = me_c

        run_chunks(self.model, chunk, len(starts), self.x0, self.P0, self.R, self.kick_var, smooth,
                   innovations=innovations, states=kept, spill_dir=spill_dir)
        return NodeEstimates(x, P, nu, s, energy, mean_energy)

    def _innovation_sums(self, q: float | np.ndarray, factors: np.ndarray | None):
        return _KERNELS[self.model][2](self.t, self.z, self.kick, self.x0, self.P0, *self._scaled(q, factors),
                                       self.R, self.kick_var)

    def log_likelihood(self, q: float | np.ndarray, factors: np.ndarray | None = None) -> float:
        """Innovations log-likelihood of the readings (none NaN), the step into node k at
        ``q·factors[k]`` when ``factors`` are given.

        The first reading is the prior; the steps into kicked readings are left out, since
        their innovation variance is set by the kick rather than by ``q``.
        """
        return float(self._innovation_sums(q, factors)[0])

    def mean_nis(self, q: float | np.ndarray, factors: np.ndarray | None = None) -> float:
        """Mean normalised innovation squared ν²/S of the forward filter over the readings
        (none NaN): the same readings, and the same ``factors``, as :meth:`log_likelihood`
        (all but the first and the kicked ones)."""
        count = self.t.shape[0] - 1 - int(np.count_nonzero(self.kick[1:]))
        return float(self._innovation_sums(q, factors)[1]) / max(count, 1)
