"""Output-error fit of the sampled model (8) by separable least squares (variable projection).

The model is the recursion of :mod:`vctlog.model`, ``v[k] = a·v[k−1] + (1 − a)·f(u[k − 1 − td])``
with ``a = exp(−T/M)``. For a fixed null ``u0``, pole, delay and saturation limits the model velocity is
linear in the map's coefficients, so the cost (10) is minimised exactly over them by a small
bounded least-squares problem, and only ``(u0, M, u_lo, u_hi)`` are searched nonlinearly.

The quadratic map is written by the slopes of each branch at the null and at its limit
(:meth:`vctlog.model.StaticMap.from_edge_slopes`): the model is linear in these four slopes and
the map is monotonic exactly when all four are ≥ 0, so monotonicity is a bound of the inner
problem (the fits keep the map monotonic), solved exactly by active-set enumeration. The linear map ``K·(u − u0)``
is the same model with the four slopes tied to one ``K ≥ 0``.

The outer search is Levenberg–Marquardt on the projected residual with Kaufman's Jacobian
``J = −(I − P)·∂(Aθ)/∂x``: the sensitivities of the model output to ``u0``, ``log M`` and the
limits at fixed inner coefficients, filtered through the velocity recursion, projected off the span of the inner
columns. Everything it needs — the cost, ``JᵀJ`` and ``Jᵀr`` — follows from 4×4 cross-product
sums accumulated in one pass over the window, so no N-row residual or Jacobian is ever formed:
an iteration costs two passes over the samples. (:func:`scipy.optimize.least_squares` would
take the N×4 Jacobian and factor it at every step, several times the work for four unknowns;
the benchmark compares against it.)

Excluded samples (invalid, at an end stop) are simulated through but left out of the cost;
the model state is re-initialised to the measured velocity at the first sample after each
excluded stretch (``reset``), so a stop, where the real piston halts and the model does not hold,
cannot leave a wrong state behind. With ``M`` of a few tens of ms, the initial state's noise is
forgotten within a few samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from vctlog.identify.errors import FitFailed, numerical_failure
from vctlog.model import (
    ActuatorModel,
    StaticMap,
    delayed_duty,
    pole_log_sensitivity,
    velocity_pole,
    velocity_recursion,
)

QUADRATIC = "quadratic"
LINEAR = "linear"

M_BOUNDS_S = (1.0e-3, 2.0)
"""Search range of the velocity time constant (s)."""
MIN_BRANCH = 0.02
"""Smallest duty span between the null and a saturation limit."""

_RESOLVED = 1e-10
"""Smallest projected curvature ``(JᵀJ)ᵢᵢ``, relative to the unprojected ``(DᵀD)ᵢᵢ``, that the
cross-product expansion resolves (its rounding is ~1e-16 of it; a clipped sample gives ~1e-3)."""

_TIES = {QUADRATIC: np.eye(4), LINEAR: np.ones((4, 1))}
"""Edge slopes = tie @ inner coefficients: four free slopes, or one gain K for all four."""


@numba.njit(cache=True, inline="always")
def _phi(u, u0, lo, hi, ih, il):
    """Edge-slope regressors of one sample: f = s0·φ0 + s1·φ1 + r0·φ2 + r1·φ3.

    Branch-free (the duty dithers across u0 while the loop rests, which would defeat branch
    prediction): with ``d⁺ = max(d, 0)``, ``d⁻ = min(d, 0)``, ``ih = 1/(2·D_h)``,
    ``il = 1/(2·D_l)``.
    """
    d = min(max(u, lo), hi) - u0
    dp = max(d, 0.0)
    dm = min(d, 0.0)
    qp = dp * dp * ih
    qm = dm * dm * il
    return dp - qp, qp, qm + dm, -qm


@numba.njit(cache=True)
def _normal_equations(ud, fit, reset, v_init, a, u0, lo, hi, y, G, c):
    """Normal equations of the inner problem; returns ``zᵀz``.

    The regressors are the columns φ (slopes upper at u0, at u_hi, lower at u0, at u_lo)
    filtered through the velocity recursion with zero state at the resets, ``Y``; the output is ``z = y − F``,
    ``F`` the decay of the reset states ``v_init``. Writes ``G = YᵀY`` and ``c = Yᵀz`` over the
    fit rows. (Unrolled over the four columns: this loop is the identifier's inner kernel.)
    """
    n = ud.shape[0]
    b = 1.0 - a
    ih = 0.5 / (hi - u0)
    il = 0.5 / (u0 - lo)
    s0 = s1 = s2 = s3 = 0.0
    g00 = g01 = g02 = g03 = g11 = g12 = g13 = g22 = g23 = g33 = 0.0
    c0 = c1 = c2 = c3 = 0.0
    zz = 0.0
    free = 0.0
    for k in range(n):
        x0, x1, x2, x3 = _phi(ud[k], u0, lo, hi, ih, il)
        if reset[k] or k == 0:
            free = v_init[k]
            s0 = s1 = s2 = s3 = 0.0
        free *= a
        s0 = a * s0 + b * x0
        s1 = a * s1 + b * x1
        s2 = a * s2 + b * x2
        s3 = a * s3 + b * x3
        if fit[k]:
            zk = y[k] - free
            zz += zk * zk
            c0 += s0 * zk
            c1 += s1 * zk
            c2 += s2 * zk
            c3 += s3 * zk
            g00 += s0 * s0
            g01 += s0 * s1
            g02 += s0 * s2
            g03 += s0 * s3
            g11 += s1 * s1
            g12 += s1 * s2
            g13 += s1 * s3
            g22 += s2 * s2
            g23 += s2 * s3
            g33 += s3 * s3
    G[0, 0], G[0, 1], G[0, 2], G[0, 3] = g00, g01, g02, g03
    G[1, 0], G[1, 1], G[1, 2], G[1, 3] = g01, g11, g12, g13
    G[2, 0], G[2, 1], G[2, 2], G[2, 3] = g02, g12, g22, g23
    G[3, 0], G[3, 1], G[3, 2], G[3, 3] = g03, g13, g23, g33
    c[0], c[1], c[2], c[3] = c0, c1, c2, c3
    return zz


@numba.njit(cache=True)
def map_constants(a, u0, lo, hi, slopes):
    """What the sensitivity recursions need of the pole and of (7) in edge-slope form:
    ``1 − a``, ``da/d(log M)``, the half inverse branch widths ``1/(2·D_h)``, ``1/(2·D_l)``, the
    slopes at u0 ``s0``/``r0``, the curvatures ``κ``/``μ`` and the inverse widths ``1/D_h``,
    ``1/D_l`` (``D_h = u_hi − u0``, ``D_l = u0 − u_lo``)."""
    dh = hi - u0
    dl = u0 - lo
    s0, s1, r0, r1 = slopes[0], slopes[1], slopes[2], slopes[3]
    return (1.0 - a, pole_log_sensitivity(a), 0.5 / dh, 0.5 / dl, s0, r0,
            (s1 - s0) / (2.0 * dh), (r0 - r1) / (2.0 * dl), 1.0 / dh, 1.0 / dl)


@numba.njit(cache=True, inline="always")
def map_terms(u, u0, lo, hi, s0, r0, kap, mu, idh, idl):
    """(7) at duty ``u`` in edge-slope form (constants from :func:`map_constants`) and its
    derivatives at fixed edge slopes: ``(f, ∂f/∂u0, ∂f/∂u_lo, ∂f/∂u_hi)`` — what both
    sensitivity recursions (velocity and readings) filter through the velocity recursion."""
    d = min(max(u, lo), hi) - u0
    dp = max(d, 0.0)
    dm = min(d, 0.0)
    up = 1.0 if d >= 0.0 else 0.0
    f = (s0 + kap * dp) * dp + (r0 + mu * dm) * dm
    qh = kap * dp * dp * idh
    ql = mu * dm * dm * idl
    fu = -(up * s0 + (1.0 - up) * r0) - 2.0 * kap * dp + qh - 2.0 * mu * dm - ql
    # a duty exactly at a limit counts as clipped: the inward derivative, the only one a limit
    # started at the duty's extreme (its box bound) may follow — the outward one is 0 there
    fl = (r0 + 2.0 * mu * dm if u <= lo else 0.0) + ql
    fh = (s0 + 2.0 * kap * dp if u >= hi else 0.0) - qh
    return f, fu, fl, fh


@numba.njit(cache=True)
def _sensitivity_products(ud, fit, reset, v_init, a, u0, lo, hi, y, slopes, DD, DY, Dz):
    """Cross products of the output sensitivities ``D = ∂(model)/∂(u0, log M, u_lo, u_hi)``
    (edge slopes fixed) with themselves, with the regressors ``Y`` and with ``z``, over the
    fit rows (→ ``DD``, ``DY``, ``Dz``).

    ``f = s0·d⁺ + κ·d⁺² + r0·d⁻ + μ·d⁻²`` with ``κ = (s1 − s0)/(2·D_h)``,
    ``μ = (r0 − r1)/(2·D_l)``, ``D_h = u_hi − u0``, ``D_l = u0 − u_lo`` (``d⁺``/``d⁻``: the
    positive/negative part of the clipped duty less u0); the clipped duty moves with a limit.
    The pole's sensitivity follows from differentiating the recursion:
    ``∂v[k]/∂a = v[k−1] + a·∂v[k−1]/∂a − f[k]``, times ``da/dlog M = −a·ln a``.
    """
    n = ud.shape[0]
    b, ab, ih, il, s0, r0, kap, mu, idh, idl = map_constants(a, u0, lo, hi, slopes)
    y0 = y1 = y2 = y3 = 0.0
    e0 = e2 = e3 = 0.0  # filtered ∂f/∂u0, ∂f/∂u_lo, ∂f/∂u_hi
    # accumulated products: DD (symmetric, 10), DY (16), Dz (4)
    p00 = p01 = p02 = p03 = p11 = p12 = p13 = p22 = p23 = p33 = 0.0
    q00 = q01 = q02 = q03 = q10 = q11 = q12 = q13 = 0.0
    q20 = q21 = q22 = q23 = q30 = q31 = q32 = q33 = 0.0
    w0 = w1 = w2 = w3 = 0.0
    v = 0.0
    ga = 0.0
    free = 0.0
    for k in range(n):
        u = ud[k]
        x0, x1, x2, x3 = _phi(u, u0, lo, hi, ih, il)
        f, fu, fl, fh = map_terms(u, u0, lo, hi, s0, r0, kap, mu, idh, idl)
        if reset[k] or k == 0:
            v = v_init[k]
            free = v_init[k]
            ga = 0.0
            y0 = y1 = y2 = y3 = 0.0
            e0 = e2 = e3 = 0.0
        ga = v + a * ga - f
        v = a * v + b * f
        free *= a
        y0 = a * y0 + b * x0
        y1 = a * y1 + b * x1
        y2 = a * y2 + b * x2
        y3 = a * y3 + b * x3
        e0 = a * e0 + b * fu
        e2 = a * e2 + b * fl
        e3 = a * e3 + b * fh
        if fit[k]:
            zk = y[k] - free
            d0, d1, d2, d3 = e0, ga * ab, e2, e3
            p00 += d0 * d0
            p01 += d0 * d1
            p02 += d0 * d2
            p03 += d0 * d3
            p11 += d1 * d1
            p12 += d1 * d2
            p13 += d1 * d3
            p22 += d2 * d2
            p23 += d2 * d3
            p33 += d3 * d3
            q00 += d0 * y0
            q01 += d0 * y1
            q02 += d0 * y2
            q03 += d0 * y3
            q10 += d1 * y0
            q11 += d1 * y1
            q12 += d1 * y2
            q13 += d1 * y3
            q20 += d2 * y0
            q21 += d2 * y1
            q22 += d2 * y2
            q23 += d2 * y3
            q30 += d3 * y0
            q31 += d3 * y1
            q32 += d3 * y2
            q33 += d3 * y3
            w0 += d0 * zk
            w1 += d1 * zk
            w2 += d2 * zk
            w3 += d3 * zk
    DD[0, 0], DD[0, 1], DD[0, 2], DD[0, 3] = p00, p01, p02, p03
    DD[1, 0], DD[1, 1], DD[1, 2], DD[1, 3] = p01, p11, p12, p13
    DD[2, 0], DD[2, 1], DD[2, 2], DD[2, 3] = p02, p12, p22, p23
    DD[3, 0], DD[3, 1], DD[3, 2], DD[3, 3] = p03, p13, p23, p33
    DY[0, 0], DY[0, 1], DY[0, 2], DY[0, 3] = q00, q01, q02, q03
    DY[1, 0], DY[1, 1], DY[1, 2], DY[1, 3] = q10, q11, q12, q13
    DY[2, 0], DY[2, 1], DY[2, 2], DY[2, 3] = q20, q21, q22, q23
    DY[3, 0], DY[3, 1], DY[3, 2], DY[3, 3] = q30, q31, q32, q33
    Dz[0], Dz[1], Dz[2], Dz[3] = w0, w1, w2, w3


@numba.njit(cache=True)
def _filter_columns(X, a, reset):
    """The velocity recursion applied to every column of ``X`` with zero state at the resets."""
    n, p = X.shape
    Y = np.empty((n, p))
    b = 1.0 - a
    for k in range(n):
        if reset[k] or k == 0:
            for j in range(p):
                Y[k, j] = b * X[k, j]
        else:
            for j in range(p):
                Y[k, j] = a * Y[k - 1, j] + b * X[k, j]
    return Y


@numba.njit(cache=True)
def _pole_sensitivity(x, a, reset, v_init):
    """∂v/∂a of the velocity recursion on map values ``x``, restarting with the state at the resets."""
    n = x.shape[0]
    g = np.empty(n)
    b = 1.0 - a
    v = 0.0
    ga = 0.0
    for k in range(n):
        if reset[k] or k == 0:
            v = v_init[k]
            ga = 0.0
        ga = v + a * ga - x[k]
        v = a * v + b * x[k]
        g[k] = ga
    return g


@numba.njit(cache=True)
def _bounded_small_lsq(G, c, nonneg):
    """argmin ½θᵀGθ − cᵀθ subject to θᵢ ≥ 0 where ``nonneg[i]``, for a handful of unknowns.

    Convex QP solved exactly: the unconstrained optimum when it is feasible, else the
    lowest-cost feasible one of the solutions with some bounded unknowns held at 0 (the optimum
    is one of them). A tiny ridge keeps columns without data (a branch the duty never visited)
    at 0 instead of undetermined.
    """
    p = c.shape[0]
    ridge = 1e-10 * (np.trace(G) / p + 1e-300)
    bounded = np.flatnonzero(nonneg)
    nb = bounded.shape[0]
    best = np.zeros(p)
    best_cost = 0.0
    for mask in range(1 << nb):
        free = np.ones(p, dtype=np.bool_)
        for i in range(nb):
            if (mask >> i) & 1:
                free[bounded[i]] = False
        idx = np.flatnonzero(free)
        m = idx.shape[0]
        if m == 0:
            continue
        Gs = np.empty((m, m))
        cs = np.empty(m)
        for i in range(m):
            cs[i] = c[idx[i]]
            for j in range(m):
                Gs[i, j] = G[idx[i], idx[j]]
            Gs[i, i] += ridge
        ths = np.linalg.solve(Gs, cs)
        feasible = True
        for i in range(m):
            if nonneg[idx[i]] and ths[i] < 0.0:
                feasible = False
        if not feasible:
            continue
        cost = -0.5 * np.dot(cs, ths)
        if cost < best_cost:
            best = np.zeros(p)
            for i in range(m):
                best[idx[i]] = ths[i]
            best_cost = cost
            if mask == 0:
                break  # the unconstrained optimum is feasible: it is the optimum
    return best


@numba.njit(cache=True)
def _inner_solve(G, c, zz, tie, nonneg):
    """Inner coefficients θ ≥ 0 for columns ``Y·tie``; returns (cost, edge slopes ``tie·θ``, θ > 0)."""
    q = tie.shape[1]
    Gt = np.zeros((q, q))
    ct = np.zeros(q)
    for i in range(q):
        for k in range(4):
            ct[i] += tie[k, i] * c[k]
            for m in range(4):
                for j in range(q):
                    Gt[i, j] += tie[k, i] * G[k, m] * tie[m, j]
    theta = _bounded_small_lsq(Gt, ct, nonneg)
    slopes = np.zeros(4)
    for k in range(4):
        for i in range(q):
            slopes[k] += tie[k, i] * theta[i]
    cost = zz
    for k in range(4):
        cost -= 2.0 * slopes[k] * c[k]
        for m in range(4):
            cost += slopes[k] * G[k, m] * slopes[m]
    return max(cost, 0.0), slopes, theta > 0.0


@numba.njit(cache=True)
def _gauss_newton_terms(G, c, slopes, tf, DD, DY, Dz, cols):
    """``(JᵀJ, Jᵀr)`` on the outer columns ``cols`` from the accumulated cross products.

    ``S = D − Y·W`` with ``W = tf·(tfᵀ·G·tf)⁻¹·tfᵀ·YᵀD`` (``tf``: the free inner columns' ties):
    ``JᵀJ = SᵀS = DᵀD − DᵀY·W − (DᵀY·W)ᵀ + Wᵀ·G·W`` and ``Jᵀr = −Sᵀr`` with
    ``Sᵀr = (Dᵀz − DᵀY·s) − Wᵀ·(c − G·s)``. (4×4 algebra written out: numba's matmul on
    transposed views costs more than the whole pass over the samples.)
    """
    q = tf.shape[1]
    W = np.zeros((4, 4))
    if q > 0:
        GA = np.zeros((q, q))
        R = np.zeros((q, 4))  # tfᵀ·YᵀD
        for i in range(q):
            for j in range(q):
                acc = 0.0
                for k in range(4):
                    for m in range(4):
                        acc += tf[k, i] * G[k, m] * tf[m, j]
                GA[i, j] = acc
            for j in range(4):
                acc = 0.0
                for k in range(4):
                    acc += tf[k, i] * DY[j, k]
                R[i, j] = acc
        tr = 0.0
        for i in range(q):
            tr += GA[i, i]
        for i in range(q):
            GA[i, i] += 1e-12 * tr
        B = np.linalg.solve(GA, R)
        for k in range(4):
            for j in range(4):
                acc = 0.0
                for i in range(q):
                    acc += tf[k, i] * B[i, j]
                W[k, j] = acc
    DYW = np.zeros((4, 4))
    WGW = np.zeros((4, 4))
    GW = np.zeros((4, 4))
    for i in range(4):
        for j in range(4):
            a1 = 0.0
            a2 = 0.0
            for k in range(4):
                a1 += DY[i, k] * W[k, j]
                a2 += G[i, k] * W[k, j]
            DYW[i, j] = a1
            GW[i, j] = a2
    for i in range(4):
        for j in range(4):
            acc = 0.0
            for k in range(4):
                acc += W[k, i] * GW[k, j]
            WGW[i, j] = acc
    yr = np.zeros(4)  # Yᵀr = c − G·s
    dr = np.zeros(4)  # Dᵀr = Dᵀz − DᵀY·s
    for i in range(4):
        a1 = c[i]
        a2 = Dz[i]
        for k in range(4):
            a1 -= G[i, k] * slopes[k]
            a2 -= DY[i, k] * slopes[k]
        yr[i] = a1
        dr[i] = a2
    p = cols.shape[0]
    H = np.empty((p, p))
    g = np.empty(p)
    for ii in range(p):
        i = cols[ii]
        acc = dr[i]
        for k in range(4):
            acc -= W[k, i] * yr[k]
        g[ii] = -acc
        for jj in range(p):
            j = cols[jj]
            H[ii, jj] = DD[i, j] - DYW[i, j] - DYW[j, i] + WGW[i, j]
    # A column the inner columns span (a limit no duty reaches: the edge slopes absorb its
    # shape change) is left with the expansion's rounding, ~1e-16 of DᵀD, of either sign;
    # as a direction it would move the parameter by noise, so that input bits decide the path.
    for ii in range(p):
        i = cols[ii]
        if H[ii, ii] <= _RESOLVED * DD[i, i]:
            g[ii] = 0.0
            for jj in range(p):
                H[ii, jj] = 0.0
                H[jj, ii] = 0.0
    return H, g


@numba.njit(cache=True)
def _lm_step(H, g, x, lb, ub, lam):
    """One projected, Marquardt-scaled Levenberg–Marquardt step; None when no variable may move.

    Variables at a bound whose gradient points out of the box sit the step out; the damping
    is ``lam`` times the diagonal of ``H`` (floored), which makes steps unit-invariant.
    """
    p = x.shape[0]
    idx = np.empty(p, dtype=np.int64)
    m = 0
    hmax = 0.0
    for i in range(p):
        hmax = max(hmax, H[i, i])
        if not ((x[i] <= lb[i] and g[i] > 0.0) or (x[i] >= ub[i] and g[i] < 0.0)):
            idx[m] = i
            m += 1
    if m == 0:
        return None
    A = np.empty((m, m))
    rhs = np.empty(m)
    for i in range(m):
        rhs[i] = -g[idx[i]]
        for j in range(m):
            A[i, j] = H[idx[i], idx[j]]
        A[i, i] += lam * max(H[idx[i], idx[i]], 1e-12 * hmax + 1e-300)
    step = np.linalg.solve(A, rhs)
    x_new = x.copy()
    for i in range(m):
        k = idx[i]
        x_new[k] = min(max(x[k] + step[i], lb[k]), ub[k])
    return x_new


@dataclass(frozen=True)
class OEData:
    """What one output-error fit sees (arrays of one length, on the window's ticks).

    ``duty`` the input (the applied duty, or its projection for the closed-loop method),
    ``velocity`` the measured output (deg/s), ``fit`` the rows in the cost, ``reset`` the rows
    where the model state restarts from ``v_init`` (deg/s), ``T`` the sample period (s).
    """

    duty: np.ndarray
    velocity: np.ndarray
    fit: np.ndarray
    reset: np.ndarray
    v_init: np.ndarray
    T: float

    def delayed(self, td: int) -> np.ndarray:
        """The duty that drives each ``v[k]`` at delay ``td``: ``duty[k − 1 − td]``
        (:func:`vctlog.model.delayed_duty`)."""
        return delayed_duty(self.duty, td)


@dataclass(frozen=True)
class OEFit:
    """The optimum of one separable fit at a fixed delay.

    ``outer`` the searched parameters (see :class:`OEProblem`), ``ssr`` the cost (10) over the
    fit rows (deg²/s²), ``n`` their number, ``nfev`` the projected-residual evaluations used.
    """

    kind: str
    td: int
    outer: np.ndarray
    ssr: float
    n: int
    nfev: int
    model: ActuatorModel


class OEProblem:
    """The projected output-error problem of one window at one delay, for one map ``kind``.

    Outer vector ``(u0, log M, u_lo, u_hi)`` less the saturation limits held fixed
    (``fixed_lo``/``fixed_hi`` pin a limit, e.g. to the observed duty range when the duty
    never reached it).
    """

    def __init__(self, data: OEData, td: int, kind: str = QUADRATIC, *,
                 fixed_lo: float | None = None, fixed_hi: float | None = None):
        self.data = data
        self.td = td
        self.kind = kind
        self.ud = data.delayed(td)
        self.fixed_lo = fixed_lo
        self.fixed_hi = fixed_hi
        self._tie = _TIES[kind]
        self._nonneg = np.ones(self._tie.shape[1], dtype=np.bool_)
        self.n_fit = int(data.fit.sum())
        # the kernels stop after the last fit row: what follows cannot change the cost
        rows = np.flatnonzero(data.fit)
        end = int(rows[-1]) + 1 if rows.size else 0
        self._k = (self.ud[:end], data.fit[:end], data.reset[:end], data.v_init[:end], data.velocity[:end])
        self._cols = np.array([0, 1] + ([2] if fixed_lo is None else []) + ([3] if fixed_hi is None else []))
        self._template = np.array([0.0, 0.0, np.nan if fixed_lo is None else fixed_lo,
                                   np.nan if fixed_hi is None else fixed_hi])
        self._cache: tuple | None = None
        self.nfev = 0

    @property
    def outer_names(self) -> tuple[str, ...]:
        return tuple(("u0", "log_M", "u_lo", "u_hi")[c] for c in self._cols)

    def unpack(self, x: np.ndarray) -> tuple[float, float, float, float]:
        """``(u0, M, u_lo, u_hi)`` from the outer vector."""
        full = self._template.copy()
        full[self._cols] = x
        return float(full[0]), float(np.exp(full[1])), float(full[2]), float(full[3])

    def pack(self, u0: float, M: float, lo: float, hi: float) -> np.ndarray:
        return np.array((u0, np.log(M), lo, hi), dtype=float)[self._cols]

    def _pole(self, M: float) -> float:
        return velocity_pole(M, self.data.T)

    def _evaluate(self, x: np.ndarray):
        """Inner solve at ``x``: (cost, edge slopes, inner coefficients not at a bound, G, c)."""
        if self._cache is not None and (self._cache[0] == x).all():
            return self._cache[1:]
        self.nfev += 1
        u0, M, lo, hi = self.unpack(x)
        G, c = np.empty((4, 4)), np.empty(4)
        ud, fit, reset, v_init, y = self._k
        zz = _normal_equations(ud, fit, reset, v_init, self._pole(M), u0, lo, hi, y, G, c)
        cost, slopes, free = _inner_solve(G, c, zz, self._tie, self._nonneg)
        self._cache = (x.copy(), cost, slopes, free, G, c)
        return self._cache[1:]

    def cost(self, x: np.ndarray) -> float:
        """The projected cost (10) at ``x`` (deg²/s²): the SSR with the inner problem solved.
        Raises :class:`~vctlog.identify.errors.FitFailed` when the inner problem is singular."""
        with numerical_failure(f"{self.kind} fit at delay {self.td}"):
            return self._evaluate(x)[0]

    def gauss_newton(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(JᵀJ, Jᵀr)`` of the projected residual ``r`` at ``x``, Kaufman's ``J``.

        With ``S = D − Y·W`` the sensitivities less their projection on the free inner columns
        ``Y·tie_f`` (``W = tie_f·(tie_fᵀ·G·tie_f)⁻¹·tie_fᵀ·YᵀD``): ``JᵀJ = SᵀS`` and
        ``Jᵀr = −Sᵀr``, both expanded in the accumulated cross products.
        """
        _, slopes, free, G, c = self._evaluate(x)
        u0, M, lo, hi = self.unpack(x)
        DD, DY, Dz = np.empty((4, 4)), np.empty((4, 4)), np.empty(4)
        ud, fit, reset, v_init, y = self._k
        _sensitivity_products(ud, fit, reset, v_init, self._pole(M), u0, lo, hi, y, slopes, DD, DY, Dz)
        tf = np.ascontiguousarray(self._tie[:, free])
        return _gauss_newton_terms(G, c, slopes, tf, DD, DY, Dz, self._cols)

    def model_at(self, x: np.ndarray) -> ActuatorModel:
        """The :class:`ActuatorModel` at outer ``x`` with the inner problem solved."""
        slopes = self._evaluate(x)[1]
        u0, M, lo, hi = self.unpack(x)
        f = StaticMap.from_edge_slopes(u0, *map(float, slopes), lo, hi)
        return ActuatorModel(f, M, self.td, self.data.T)

    def bounds(self, u0_range: tuple[float, float], lo_range: tuple[float, float],
               hi_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds of the outer vector from the allowed ranges of u0 and of each limit."""
        lb = (u0_range[0], np.log(M_BOUNDS_S[0]), lo_range[0], hi_range[0])
        ub = (u0_range[1], np.log(M_BOUNDS_S[1]), lo_range[1], hi_range[1])
        return np.array([lb[c] for c in self._cols]), np.array([ub[c] for c in self._cols])

    def optimise(self, x0: np.ndarray, lb: np.ndarray, ub: np.ndarray, *, max_iter: int = 40,
                 ftol: float = 0.01, xtol: float = 1e-6) -> OEFit:
        """Projected Levenberg–Marquardt from ``x0`` within the box ``[lb, ub]``.

        Stops when an accepted step lowers the cost by less than ``ftol`` residual variances
        (``ftol·SSR/N``: a change of Δχ² = 0.01 means nothing statistically, and near the
        optimum the cost is only piecewise smooth — samples cross u0 and the limits — so
        Gauss–Newton steps stop paying), or moves no parameter by more than ``xtol``, or after
        eight rejected steps in a row (damping up to ×10⁷: a limit started at the duty's extreme
        sits on a kink of the cost — the samples held there are all clipped at once as it moves
        in — and its first step pays only heavily damped). Raises
        :class:`~vctlog.identify.errors.FitFailed` when a step's linear algebra breaks down or the
        cost is not finite.
        """
        with numerical_failure(f"{self.kind} fit at delay {self.td}"):
            return self._optimise(x0, lb, ub, max_iter, ftol, xtol)

    def _optimise(self, x0, lb, ub, max_iter, ftol, xtol) -> OEFit:
        x = np.clip(np.asarray(x0, dtype=float), lb, ub)
        before = self.nfev
        f = self.cost(x)
        if not np.isfinite(f):
            raise FitFailed(f"{self.kind} fit at delay {self.td}: cost not finite at the start")
        H, g = self.gauss_newton(x)
        lam = 1e-3
        rejected = 0
        for _ in range(max_iter):
            x_new = _lm_step(H, g, x, lb, ub, lam)
            if x_new is None:
                break
            f_new = self.cost(x_new)
            if f_new < f:
                done = (f - f_new) <= ftol * f / self.n_fit or float(np.max(np.abs(x_new - x))) <= xtol
                x, f = x_new, f_new
                lam = max(lam / 5.0, 1e-10)
                rejected = 0
                if done:
                    break
                H, g = self.gauss_newton(x)
            else:
                lam *= 10.0
                rejected += 1
                if rejected >= 8:
                    break
        return OEFit(self.kind, self.td, x, f, self.n_fit, self.nfev - before, self.model_at(x))


def simulate_oe(model: ActuatorModel, data: OEData, duty: np.ndarray | None = None) -> np.ndarray:
    """Model velocity (deg/s) on every row of ``data``, with its resets, from ``duty`` (default
    ``data.duty``): the free-run output the fit and the fit scores refer to."""
    u = data.duty if duty is None else duty
    x = np.asarray(model.f(model.delayed(u)), dtype=float)
    return velocity_recursion(x, model.pole, data.reset, data.v_init)


def branch_design_columns(X: np.ndarray, a: float, reset: np.ndarray) -> np.ndarray:
    """Each column of ``X`` (n × p, map-value derivatives) through the velocity recursion, zero state at resets."""
    return _filter_columns(np.ascontiguousarray(X, dtype=float), a, reset)


def pole_sensitivity(f_values: np.ndarray, a: float, reset: np.ndarray, v_init: np.ndarray) -> np.ndarray:
    """∂(model velocity)/∂a for map values ``f_values``: ``g[k] = v[k−1] + a·g[k−1] − f[k]``."""
    return _pole_sensitivity(np.asarray(f_values, dtype=float), a, reset, v_init)
