"""Output-error fit of the sampled model on the crank-event position readings themselves.

The velocity the identifier fits first is a Kalman estimate from readings taken once per 180°
of crank (every 20 ms at 1500 rpm). The RTS smoother behind it spreads every change of velocity
over several readings, both ways in time, so a velocity fit sees the response begin early and
rise slowly. Comparing like with like removes that bias: the model's own position — its
velocity at the ticks integrated by the trapezoid, the velocity moving linearly between the
ticks, so that a reading between two ticks sees the position at its own time
(:func:`vctlog.model.interval_weights`) — is fitted to the raw readings, whose noise is white
(sensor noise and quantisation).

A free-running integrator drifts (any map error integrates), and the paper fits velocity so as
not to weigh steady-state accuracy; so the position is compared over segments. The window's
usable stretches are cut at every restart after an excluded stretch and once in every
``segment_s`` seconds, at the calmest tick (smallest estimated speed) of the block's middle half.
Segments cost something too: their nuisance parameters (below) are estimated from the
segment's own readings, and short segments bias the fit, falling off with their length (as
fixed effects do in a dynamic panel model, whose regressors — here the duty, through the
closed loop — depend on earlier noise); hence 10 s by default (``docs/design.md``).
In each segment the model starts from rest in its own forced response, and the segment's position
offset and initial velocity are free nuisance parameters — the readings alone determine them,
so no smeared velocity estimate enters the fit. They are eliminated exactly: every column of the
problem is projected, segment by segment, off the span of the constant and of the position the
initial velocity alone produces (``g``, the free response ``a^j`` integrated) (Frisch–Waugh),
which leaves the variable-projection problem of :mod:`vctlog.identify.separable` — inner edge
slopes ≥ 0, outer ``(u0, log M, u_lo, u_hi)`` by Levenberg–Marquardt with Kaufman's Jacobian
from accumulated cross products — in the position domain.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numba
import numpy as np

from vctlog.identify.separable import (
    OEData,
    OEProblem,
    _gauss_newton_terms,
    _inner_solve,
    _phi,
    map_constants,
    map_terms,
    simulate_oe,
)
from vctlog.identify.uncertainty import (
    ParameterCovariance,
    parameter_values,
    sandwich_covariance,
    velocity_sensitivities,
)
from vctlog.model import ActuatorModel, interval_weights, position_from_velocity


@dataclass(frozen=True)
class CrankReadings:
    """One actuator's readings at the crank events: times ``t_s`` (s, increasing) and the
    measured timing ``deg`` (crank deg; NaN where a reading is missing)."""

    t_s: np.ndarray
    deg: np.ndarray

    def __post_init__(self) -> None:
        if len(self.t_s) != len(self.deg):
            raise ValueError("CrankReadings t_s and deg must have the same length")

    def between(self, t0: float, t1: float) -> CrankReadings:
        """The readings with ``t0 < t_s <= t1`` (views)."""
        i0, i1 = np.searchsorted(self.t_s, [t0, t1], side="right")
        return CrankReadings(self.t_s[i0:i1], self.deg[i0:i1])


@dataclass(frozen=True)
class ReadingData:
    """What one fit on the readings sees.

    ``ticks``: the window's 10 ms data (duty, fit rows) with ``reset`` marking every segment
    start (the model's forced response restarts from rest there; ``v_init`` is 0). Readings,
    sorted in time: ``tick`` — the tick ``k`` closing the interval ``(t_{k−1}, t_k]`` the
    reading lies in, ``c_prev``/``c_next`` — the weights of ``T·v[k−1]`` and ``T·v[k]`` in the
    position it sees beyond ``y[k−1]`` (:func:`vctlog.model.interval_weights` of its place in
    the interval), ``deg`` — the reading, ``fit`` — in the cost (both ticks of its interval
    fitted, in one segment), ``segment`` — its segment's number (segments count from 0 at the
    window's first tick). ``segment_first_tick``: per tick, the first tick of its segment.
    """

    ticks: OEData
    tick: np.ndarray
    c_prev: np.ndarray
    c_next: np.ndarray
    deg: np.ndarray
    fit: np.ndarray
    segment: np.ndarray
    segment_first_tick: np.ndarray

    @property
    def n_fit(self) -> int:
        return int(self.fit.sum())


def segment_starts(usable: np.ndarray, speed: np.ndarray, segment_ticks: int) -> np.ndarray:
    """Segment starts: the first tick of every usable stretch, and a break in every block of
    ``segment_ticks`` ticks at the calmest usable tick (smallest ``|speed|``, deg/s) of the
    block's middle half — so that breaks lie at least half a block apart, and few of them cut
    through a transient (whose start the segment's initial velocity would then absorb).
    """
    n = len(usable)
    first = usable & ~np.concatenate(([False], usable[:-1]))
    if segment_ticks < 4 or n < segment_ticks:
        return first
    calm = np.where(usable & ~first & np.isfinite(speed), np.abs(speed), np.inf)
    q = segment_ticks // 4
    blocks = n // segment_ticks
    middle = calm[: blocks * segment_ticks].reshape(blocks, segment_ticks)[:, q: segment_ticks - q]
    at = np.argmin(middle, axis=1)
    found = np.isfinite(middle[np.arange(blocks), at])
    starts = first.copy()
    starts[(np.arange(blocks) * segment_ticks + q + at)[found]] = True
    return starts


def reading_data(window: OEData, usable: np.ndarray, t_s: np.ndarray, speed: np.ndarray,
                 readings: CrankReadings, segment_s: float) -> ReadingData:
    """The fit on ``readings`` over one window: ``window`` its 10 ms data (fit rows, duty),
    ``usable`` its usable ticks, ``t_s`` their times (s, uniform), ``speed`` the velocity
    estimate (deg/s) that places the segment breaks."""
    T = window.T
    n = len(t_s)
    starts = segment_starts(usable, speed, round(segment_s / T)) | window.reset
    starts[0] = True
    ticks = OEData(window.duty, window.velocity, window.fit, starts, np.zeros(n), T)
    ok = np.isfinite(readings.deg)
    et, ez = readings.t_s[ok], readings.deg[ok]
    k = np.searchsorted(t_s, et, side="left")
    inside = (k >= 1) & (k < n)
    et, ez, k = et[inside], ez[inside], k[inside]
    c_prev, c_next = interval_weights((et - t_s[k - 1]) / T)
    fit = window.fit[k] & window.fit[k - 1] & ~starts[k]
    segment = np.cumsum(starts)[k] - 1
    first_tick = np.maximum.accumulate(np.where(starts, np.arange(n), 0))
    return ReadingData(ticks, k.astype(np.int64), c_prev, c_next, ez, fit, segment.astype(np.int64),
                       first_tick)


SINGULAR = 1e-9
"""A segment whose readings see no rise of ``g`` (relative spread below this) keeps only its
offset: its initial velocity is then indistinguishable from the offset."""

N_STATS = 13
"""Per-segment sums kept by the cost pass: count, Σg, Σg², Σ and Σ·g of the 5 columns."""


@numba.njit(cache=True)
def _reading_products(ud, reset, a, u0, lo, hi, T, slopes, v0, sens,
                      ev_k, ev_cp, ev_cn, ev_z, ev_seg, ev_fit, out, stats):
    """Cross products of the reading columns, each segment's projected off ``[1, g]``, summed
    over segments → ``out`` (zeroed by the caller: 5 × 5, filled symmetric; with ``sens``
    9 × 9, of which only rows and columns 5–8, all the sensitivity pass needs). The
    per-segment sums (count, Σg, Σg², Σ and Σ·g of columns 0–4) → ``stats`` (n_seg × 13, or
    no rows).

    The columns at a fitted reading: the reading ``z``, then the tick states' columns 1…
    carried to its time, ``p[k−1] + T·(c_prev·v[k−1] + c_next·v[k])``; ``g`` (column 0,
    likewise) spans the nuisance with the constant. The tick states are velocities ``v`` —
    column 0 the free response of a unit initial velocity, 1–4 the edge-slope regressors
    filtered through the velocity recursion, with ``sens`` 5–8 the sensitivities to
    ``(u0, log M, u_lo, u_hi)`` at edge slopes ``slopes`` (the pole's with each segment's
    initial velocity ``v0[segment]``: its free response depends on the pole too), the
    recursions of :func:`vctlog.identify.separable._sensitivity_products` — and their
    positions ``p``, from 0 at each segment start, the trapezoid
    ``p[k] = p[k−1] + T·(v[k−1] + v[k])/2``.

    One pass over the fitted readings (in time order), the ticks advanced to each one's, its
    columns added into one scalar per sum: every sum adds its terms in reading order, as a
    dot product over the segment's readings would, but the sums' additions overlap instead
    of each waiting on the one before, and no per-tick or per-reading array is written.
    (Unrolled, like the separable kernels: this is the readings fit's inner loop. Not
    fastmath: a vectorised reduction sums in an order set by the CPU's vector width, so fits
    would differ in the last digits between machines.)
    """
    ne = ev_k.shape[0]
    first = 5 if sens else 0
    b, ab, ih, il, s0, r0, kap, mu, idh, idl = map_constants(a, u0, lo, hi, slopes)
    h = 0.5 * T
    gv = y0 = y1 = y2 = y3 = e0 = e2 = e3 = v = ga = 0.0
    # the columns' velocities at tick k (n), at the tick before (w) and their positions there (p)
    n0 = n1 = n2 = n3 = n4 = n5 = n6 = n7 = n8 = w0 = w1 = w2 = w3 = w4 = w5 = w6 = w7 = w8 = 0.0
    p0 = p1 = p2 = p3 = p4 = p5 = p6 = p7 = p8 = 0.0
    # the segment's sums: Σc_i (S), Σc_i·g (G), Σc_i·c_j (q), count, Σg, Σg²
    S0 = S1 = S2 = S3 = S4 = S5 = S6 = S7 = S8 = G0 = G1 = G2 = G3 = G4 = G5 = G6 = G7 = G8 = 0.0
    q00 = q01 = q02 = q03 = q04 = q11 = q12 = q13 = q14 = q22 = q23 = q24 = q33 = q34 = q44 = 0.0
    q50 = q51 = q52 = q53 = q54 = q55 = q56 = q57 = q58 = 0.0
    q60 = q61 = q62 = q63 = q64 = q66 = q67 = q68 = 0.0
    q70 = q71 = q72 = q73 = q74 = q77 = q78 = 0.0
    q80 = q81 = q82 = q83 = q84 = q88 = 0.0
    cnt = 0
    sg = sgg = 0.0
    S = np.empty(9)
    Sg = np.empty(9)
    EE = np.empty((9, 9))
    current = -1  # the segment of the readings summed
    seg = -1
    k = -1
    start = False
    for r in range(ne + 1):
        if r < ne and not ev_fit[r]:
            continue
        if r == ne or ev_seg[r] != current:
            if cnt:
                S[0], S[1], S[2], S[3], S[4] = S0, S1, S2, S3, S4
                S[5], S[6], S[7], S[8] = S5, S6, S7, S8
                Sg[0], Sg[1], Sg[2], Sg[3], Sg[4] = G0, G1, G2, G3, G4
                Sg[5], Sg[6], Sg[7], Sg[8] = G5, G6, G7, G8
                EE[0, 0], EE[0, 1], EE[0, 2], EE[0, 3], EE[0, 4] = q00, q01, q02, q03, q04
                EE[1, 1], EE[1, 2], EE[1, 3], EE[1, 4] = q11, q12, q13, q14
                EE[2, 2], EE[2, 3], EE[2, 4] = q22, q23, q24
                EE[3, 3], EE[3, 4] = q33, q34
                EE[4, 4] = q44
                EE[5, 0], EE[5, 1], EE[5, 2], EE[5, 3], EE[5, 4] = q50, q51, q52, q53, q54
                EE[5, 5], EE[5, 6], EE[5, 7], EE[5, 8] = q55, q56, q57, q58
                EE[6, 0], EE[6, 1], EE[6, 2], EE[6, 3], EE[6, 4] = q60, q61, q62, q63, q64
                EE[6, 6], EE[6, 7], EE[6, 8] = q66, q67, q68
                EE[7, 0], EE[7, 1], EE[7, 2], EE[7, 3], EE[7, 4] = q70, q71, q72, q73, q74
                EE[7, 7], EE[7, 8] = q77, q78
                EE[8, 0], EE[8, 1], EE[8, 2], EE[8, 3], EE[8, 4] = q80, q81, q82, q83, q84
                EE[8, 8] = q88
                _segment_done(current, cnt, sg, sgg, S, Sg, EE, first, out, stats)
            if r == ne:
                break
            current = ev_seg[r]
            S0 = S1 = S2 = S3 = S4 = S5 = S6 = S7 = S8 = G0 = G1 = G2 = G3 = G4 = G5 = G6 = 0.0
            G7 = G8 = 0.0
            q00 = q01 = q02 = q03 = q04 = q11 = q12 = q13 = q14 = q22 = q23 = q24 = q33 = q34 = 0.0
            q44 = 0.0
            q50 = q51 = q52 = q53 = q54 = q55 = q56 = q57 = q58 = 0.0
            q60 = q61 = q62 = q63 = q64 = q66 = q67 = q68 = 0.0
            q70 = q71 = q72 = q73 = q74 = q77 = q78 = 0.0
            q80 = q81 = q82 = q83 = q84 = q88 = 0.0
            cnt = 0
            sg = sgg = 0.0
        while k < ev_k[r]:
            if k >= 0:
                # past tick k: the positions at it
                if start:
                    p0 = p1 = p2 = p3 = p4 = p5 = p6 = p7 = p8 = 0.0
                else:
                    p0 += h * (w0 + n0)
                    p1 += h * (w1 + n1)
                    p2 += h * (w2 + n2)
                    p3 += h * (w3 + n3)
                    p4 += h * (w4 + n4)
                    if sens:
                        p5 += h * (w5 + n5)
                        p6 += h * (w6 + n6)
                        p7 += h * (w7 + n7)
                        p8 += h * (w8 + n8)
                w0, w1, w2, w3, w4, w5, w6, w7, w8 = n0, n1, n2, n3, n4, n5, n6, n7, n8
            k += 1
            u = ud[k]
            x0, x1, x2, x3 = _phi(u, u0, lo, hi, ih, il)
            start = reset[k] or k == 0
            if start:
                seg += 1
                gv = 1.0
                y0 = y1 = y2 = y3 = e0 = e2 = e3 = ga = 0.0
                v = v0[seg] if sens else 0.0
            gv *= a
            y0 = a * y0 + b * x0
            y1 = a * y1 + b * x1
            y2 = a * y2 + b * x2
            y3 = a * y3 + b * x3
            n0, n1, n2, n3, n4 = gv, y0, y1, y2, y3
            if sens:
                f, fu, fl, fh = map_terms(u, u0, lo, hi, s0, r0, kap, mu, idh, idl)
                ga = v + a * ga - f
                v = a * v + b * f
                e0 = a * e0 + b * fu
                e2 = a * e2 + b * fl
                e3 = a * e3 + b * fh
                n5, n6, n7, n8 = e0, ga * ab, e2, e3
        cp = T * ev_cp[r]
        cn = T * ev_cn[r]
        g = p0 + cp * w0 + cn * n0
        c0 = ev_z[r]
        c1 = p1 + cp * w1 + cn * n1
        c2 = p2 + cp * w2 + cn * n2
        c3 = p3 + cp * w3 + cn * n3
        c4 = p4 + cp * w4 + cn * n4
        cnt += 1
        sg += g
        sgg += g * g
        S0 += c0
        S1 += c1
        S2 += c2
        S3 += c3
        S4 += c4
        G0 += c0 * g
        G1 += c1 * g
        G2 += c2 * g
        G3 += c3 * g
        G4 += c4 * g
        if sens:
            c5 = p5 + cp * w5 + cn * n5
            c6 = p6 + cp * w6 + cn * n6
            c7 = p7 + cp * w7 + cn * n7
            c8 = p8 + cp * w8 + cn * n8
            S5 += c5
            S6 += c6
            S7 += c7
            S8 += c8
            G5 += c5 * g
            G6 += c6 * g
            G7 += c7 * g
            G8 += c8 * g
            q50 += c5 * c0
            q51 += c5 * c1
            q52 += c5 * c2
            q53 += c5 * c3
            q54 += c5 * c4
            q55 += c5 * c5
            q56 += c5 * c6
            q57 += c5 * c7
            q58 += c5 * c8
            q60 += c6 * c0
            q61 += c6 * c1
            q62 += c6 * c2
            q63 += c6 * c3
            q64 += c6 * c4
            q66 += c6 * c6
            q67 += c6 * c7
            q68 += c6 * c8
            q70 += c7 * c0
            q71 += c7 * c1
            q72 += c7 * c2
            q73 += c7 * c3
            q74 += c7 * c4
            q77 += c7 * c7
            q78 += c7 * c8
            q80 += c8 * c0
            q81 += c8 * c1
            q82 += c8 * c2
            q83 += c8 * c3
            q84 += c8 * c4
            q88 += c8 * c8
        else:
            q00 += c0 * c0
            q01 += c0 * c1
            q02 += c0 * c2
            q03 += c0 * c3
            q04 += c0 * c4
            q11 += c1 * c1
            q12 += c1 * c2
            q13 += c1 * c3
            q14 += c1 * c4
            q22 += c2 * c2
            q23 += c2 * c3
            q24 += c2 * c4
            q33 += c3 * c3
            q34 += c3 * c4
            q44 += c4 * c4
    for i in range(first, out.shape[0]):
        for j in range(0 if first else i + 1, out.shape[0]):
            out[j, i] = out[i, j]


@numba.njit(cache=True)
def _segment_done(seg, cnt, sg, sgg, S, Sg, EE, first, out, stats):
    """Add one segment's projected products to ``out`` and its sums to ``stats``
    (:func:`_reading_products`)."""
    m = out.shape[0]
    det = cnt * sgg - sg * sg
    both = cnt > 1 and det > SINGULAR * cnt * sgg
    for i in range(first, m):
        for j in range(m):
            if first <= j < i:
                continue  # below the diagonal of the block computed: filled from above it
            if both:
                # [S_i, Sg_i]·(NᵀN)⁻¹·[S_j, Sg_j]ᵀ with NᵀN = [[cnt, sg], [sg, sgg]]
                proj = (sgg * S[i] * S[j] - sg * (S[i] * Sg[j] + Sg[i] * S[j]) + cnt * Sg[i] * Sg[j]) / det
            else:
                proj = S[i] * S[j] / cnt
            out[i, j] += EE[i, j] - proj
    if seg < stats.shape[0]:
        stats[seg, 0] = cnt
        stats[seg, 1] = sg
        stats[seg, 2] = sgg
        for i in range(5):
            stats[seg, 3 + i] = S[i]
            stats[seg, 8 + i] = Sg[i]


def _initial_velocities(stats: np.ndarray, slopes: np.ndarray) -> np.ndarray:
    """Each segment's least-squares initial velocity (deg/s) at edge slopes ``slopes``, from
    the cost pass's sums (0 where the segment keeps only its offset)."""
    cnt, sg, sgg = stats[:, 0], stats[:, 1], stats[:, 2]
    rz = stats[:, 3] - stats[:, 4:8] @ slopes
    rg = stats[:, 8] - stats[:, 9:13] @ slopes
    det = cnt * sgg - sg * sg
    both = (cnt > 1) & (det > SINGULAR * cnt * sgg)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(both, (cnt * rg - sg * rz) / det, 0.0)


class ReadingProblem(OEProblem):
    """The projected output-error problem on the readings of one window at one delay.

    The same outer vector, bounds, inner problem and optimiser as :class:`OEProblem`; the cost
    is the SSR of the readings (deg²) with each segment's offset and initial velocity
    eliminated, and ``n_fit`` the number of fitted readings.
    """

    def __init__(self, data: ReadingData, td: int, kind: str, *,
                 fixed_lo: float | None = None, fixed_hi: float | None = None):
        super().__init__(data.ticks, td, kind, fixed_lo=fixed_lo, fixed_hi=fixed_hi)
        self.readings = data
        self.n_fit = data.n_fit
        rows = np.flatnonzero(data.fit)
        end = int(data.tick[rows[-1]]) + 1 if rows.size else 0
        ne = int(rows[-1]) + 1 if rows.size else 0
        reset = data.ticks.reset[:end]
        # readings past the last fitted one, and ticks past its interval, cannot change the cost
        self._r = (self.ud[:end], reset, data.tick[:ne], data.c_prev[:ne], data.c_next[:ne],
                   data.deg[:ne], data.segment[:ne], data.fit[:ne])
        self._n_seg = int(reset.sum())  # reading_data starts a segment at tick 0

    def _products(self, x: np.ndarray, slopes: np.ndarray, v0: np.ndarray | None):
        u0, M, lo, hi = self.unpack(x)
        sens = v0 is not None
        m = 9 if sens else 5
        ud, reset, ek, ecp, ecn, ez, es, ef = self._r
        out = np.zeros((m, m))
        stats = np.zeros((0 if sens else self._n_seg, N_STATS))
        _reading_products(ud, reset, self._pole(M), u0, lo, hi, self.data.T, slopes,
                          v0 if sens else np.zeros(0), sens, ek, ecp, ecn, ez, es, ef, out, stats)
        return out, stats

    def _evaluate(self, x: np.ndarray):
        if self._cache is not None and (self._cache[0] == x).all():
            return self._cache[1:]
        self.nfev += 1
        P, stats = self._products(x, np.zeros(4), None)
        G, c = np.ascontiguousarray(P[1:, 1:]), np.ascontiguousarray(P[1:, 0])
        cost, slopes, free = _inner_solve(G, c, P[0, 0], self._tie, self._nonneg)
        self._cache = (x.copy(), cost, slopes, free, G, c, stats)
        return self._cache[1:]

    def gauss_newton(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(JᵀJ, Jᵀr)`` of the projected reading residual at ``x`` (Kaufman's ``J``)."""
        _, slopes, free, G, c, stats = self._evaluate(x)
        P, _ = self._products(x, slopes, _initial_velocities(stats, slopes))
        DD = np.ascontiguousarray(P[5:, 5:])
        DY = np.ascontiguousarray(P[5:, 1:5])
        Dz = np.ascontiguousarray(P[5:, 0])
        tf = np.ascontiguousarray(self._tie[:, free])
        return _gauss_newton_terms(G, c, slopes, tf, DD, DY, Dz, self._cols)


def _segment_positions(values: np.ndarray, data: ReadingData) -> np.ndarray:
    """Per-tick velocities (rows; columns allowed) → their position at every fitted reading,
    from 0 at each segment start: the trapezoid between ticks, carried to the reading's time
    with the velocity moving linearly."""
    T = data.ticks.T
    p = position_from_velocity(values, 0.0, T)
    p -= p[data.segment_first_tick]
    k = data.tick[data.fit]
    cp, cn = T * data.c_prev[data.fit], T * data.c_next[data.fit]
    if values.ndim > 1:
        cp, cn = cp[:, None], cn[:, None]
    return p[k - 1] + cp * values[k - 1] + cn * values[k]


def _free_position(model: ActuatorModel, data: ReadingData) -> np.ndarray:
    """``g``: the position (deg per deg/s) a unit initial velocity alone gives at every fitted
    reading; its velocity is ``a^(j+1)`` ``j`` ticks into its segment."""
    n = len(data.ticks.reset)
    j = np.arange(n) - data.segment_first_tick
    return _segment_positions(np.exp((j + 1) * np.log(model.pole)), data)


def _projected(x: np.ndarray, g: np.ndarray, data: ReadingData) -> tuple[np.ndarray, np.ndarray]:
    """Columns of ``x`` (the fitted readings, in time order) less their least-squares fit on
    ``[1, g]`` within each segment (offset only where ``g`` does not rise), and the
    coefficients of ``g`` (one row per segment with fitted readings, one column per column)."""
    seg = data.segment[data.fit]
    edges = np.flatnonzero(np.concatenate(([True], seg[1:] != seg[:-1])))
    counts = np.diff(np.append(edges, len(seg)))
    X = x[:, None] if x.ndim == 1 else x
    n = counts[:, None].astype(float)
    sg, sgg = np.add.reduceat(g, edges)[:, None], np.add.reduceat(g * g, edges)[:, None]
    sx, sxg = np.add.reduceat(X, edges, axis=0), np.add.reduceat(X * g[:, None], edges, axis=0)
    det = n * sgg - sg * sg
    both = (n > 1) & (det > SINGULAR * n * sgg)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(both, (n * sxg - sg * sx) / det, 0.0)
    offset = (sx - slope * sg) / n
    out = X - np.repeat(offset, counts, axis=0) - np.repeat(slope, counts, axis=0) * g[:, None]
    return (out[:, 0] if x.ndim == 1 else out), slope


def _fitted_nuisance(model: ActuatorModel, data: ReadingData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(g, residual, v0)`` at ``model``: ``g`` and the residual (deg) at the fitted readings —
    reading − model position, each segment's offset and initial velocity the least-squares
    ones — and those initial velocities (deg/s, on the segment-start ticks, 0 elsewhere)."""
    g = _free_position(model, data)
    r = data.deg[data.fit] - _segment_positions(simulate_oe(model, data.ticks), data)
    resid, slope = _projected(r, g, data)
    seg = data.segment[data.fit]
    first = np.flatnonzero(np.concatenate(([True], seg[1:] != seg[:-1])))
    v0 = np.zeros(len(data.ticks.reset))
    v0[np.flatnonzero(data.ticks.reset)[seg[first]]] = slope[:, 0]
    return g, resid, v0


def reading_residual(model: ActuatorModel, data: ReadingData) -> np.ndarray:
    """Residual (deg) at the fitted readings: reading − model position, each segment's offset
    and initial velocity the least-squares ones."""
    return _fitted_nuisance(model, data)[1]


def reading_covariance(model: ActuatorModel, data: ReadingData, names: tuple[str, ...],
                       max_lag: int) -> ParameterCovariance:
    """Sandwich covariance of ``names`` at ``model`` (the optimum of the fit on the readings
    ``data``); ``max_lag`` in readings. Raises :class:`~vctlog.identify.errors.FitFailed` when the Jacobian
    is rank-deficient.

    The Jacobian is that of the model position at the fitted readings, projected off each
    segment's offset and initial velocity (Frisch–Waugh: the nuisances profiled out): the
    velocity sensitivities of :func:`vctlog.identify.uncertainty.velocity_sensitivities` —
    the pole's with each segment's fitted initial velocity — integrated per segment.
    """
    g, resid, v0 = _fitted_nuisance(model, data)
    sens = velocity_sensitivities(model, replace(data.ticks, v_init=v0), names)
    J = _projected(_segment_positions(sens, data), g, data)[0]
    return sandwich_covariance(J, resid, names, parameter_values(model, names), max_lag)
