"""Linear analysis of a PID loop on the linearised actuator: gain and phase margins, crossovers.

The position plant at an operating duty is ``K·e^{−s·td}/(s·(M·s + 1))``
(:meth:`vctlog.model.ActuatorModel.linearise`); for the PID with nonlinear inversion it is the
inverted plant, ``K = 1`` (velocity command → velocity, :func:`inverted_plant`). The loop
``L = C·P`` is analysed in one of three forms:

- ``pade``: continuous (11), the delay by its first-order Padé approximant
  ``(1 − s·td/2)/(1 + s·td/2)`` — the paper's analysis. Padé's phase lag is smaller than the
  delay's above ``1/td``, so it overstates the gain margin;
- ``exact``: continuous (11), ``e^{−jω·td}`` itself — what tuning constrains;
- ``sampled``: the loop as it runs on the model, both sides discrete: the controller as
  :class:`vctlog.control.pid.DiscretePID` computes it and the model sampled as replays run it
  (:mod:`vctlog.control.model_loop`: the duty held over the tick, the velocity relaxing exactly,
  the trapezoid position), ``K·(1 − α)·T·(1 + z^{−1})·z^{−1−n}/(2·(1 − α·z^{−1})(1 − z^{−1}))``,
  ``α = exp(−T/M)``, ``n = td/T``, up to the Nyquist frequency. The hold costs about half a
  tick of phase more than ``e^{−s·td}``. It leaves out the crank-angle sampling of the reading
  (one reading per 180° of crank, held: on average another half crank period of delay), which
  only replays see.

Margins follow python-control's ``stability_margins`` conventions: the gain margin is read at
the real-axis crossings of ``L`` on the negative side and the most critical one (closest to
0 dB) is reported, the phase margin ``arg L − (−180°)`` at the most critical gain crossover
(smallest ``|PM|``). Python-control cannot take an exact delay, so crossings are found here:
sign changes of ``log|L|`` and of ``sin(arg L)`` on a grid dense enough that the delay turns
less than 0.1 rad between points, refined by Brent's method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numba
import numpy as np

from vctlog.control.pid import PIDGains
from vctlog.model import T_CTRL, ActuatorModel, LinearisedPlant

LoopForm = Literal["exact", "pade", "sampled"]
LOOP_FORMS: tuple[str, ...] = ("exact", "pade", "sampled")


@dataclass(frozen=True)
class Margins:
    """Stability margins of one loop.

    ``gm_db`` (dB; +inf when the phase never reaches −180°, negative when the loop is
    unstable by gain), ``pm_deg`` (deg; +inf without a gain crossover), ``wgc_rad_s`` gain
    crossover and ``wpc_rad_s`` phase crossover (rad/s; NaN when there is none): the most
    critical ones, python-control's choice. ``gm_worst_db`` and ``pm_worst_deg`` are the smallest
    over all crossings: a loop with several crossings can pass on the most critical ones and
    still encircle −1 (a crossover beyond a phase crossing with ``|L| > 1``), never on these.
    """

    gm_db: float
    pm_deg: float
    wgc_rad_s: float
    wpc_rad_s: float
    gm_worst_db: float
    pm_worst_deg: float

    def meets(self, gm_min_db: float, pm_min_deg: float) -> bool:
        """Every crossing keeps at least the given margins (the tuning constraint)."""
        return bool(self.gm_worst_db >= gm_min_db and self.pm_worst_deg >= pm_min_deg)


def inverted_plant(model: ActuatorModel) -> LinearisedPlant:
    """The plant the NLI-PID sees when ``f⁻¹`` cancels ``f``: unit gain, the model's ``M`` and delay."""
    return LinearisedPlant(gain=1.0, M=model.M, td_s=model.td_s)


def plant_response(plant: LinearisedPlant, omega: np.ndarray, form: LoopForm, T: float = T_CTRL) -> np.ndarray:
    """The plant's frequency response in ``form`` at ``omega`` (rad/s, > 0)."""
    omega = np.asarray(omega, dtype=float)
    if form == "exact":
        return plant.frequency_response(omega)
    s = 1j * omega
    if form == "pade":
        h = 0.5 * plant.td_s * s
        return plant.gain * (1.0 - h) / (1.0 + h) / (s * (plant.M * s + 1.0))
    if form == "sampled":
        td_steps = round(plant.td_s / T)
        a = math.exp(-T / plant.M)
        zi = np.exp(-s * T)  # z^{-1}
        return plant.gain * (1.0 - a) * 0.5 * T * (1.0 + zi) * zi ** (td_steps + 1) / ((1.0 - a * zi) * (1.0 - zi))
    raise ValueError(f"loop form must be one of {LOOP_FORMS}, not {form!r}")


def controller_response(gains: PIDGains, omega: np.ndarray, form: LoopForm, T: float = T_CTRL) -> np.ndarray:
    """``C(jω)`` in ``form``: the continuous (11) for ``exact``/``pade``, the discrete law for ``sampled``."""
    omega = np.asarray(omega, dtype=float)
    return gains.discrete_response(omega, T) if form == "sampled" else gains.response(1j * omega)


def loop_response(gains: PIDGains, plant: LinearisedPlant, omega: np.ndarray, form: LoopForm,
                  T: float = T_CTRL) -> np.ndarray:
    """``L(jω) = C·P`` in ``form`` (:func:`controller_response`, :func:`plant_response`)."""
    return controller_response(gains, omega, form, T) * plant_response(plant, omega, form, T)


_FORM_CODES = {"exact": 0, "pade": 1, "sampled": 2}


def loop_parameters(gains: PIDGains, plant: LinearisedPlant, form: LoopForm, T: float = T_CTRL) -> np.ndarray:
    """The loop ``C·P`` in ``form`` as the parameter vector of the compiled scalar loop
    (:func:`loop_at`, the crossing refinement)."""
    if form not in _FORM_CODES:
        raise ValueError(f"loop form must be one of {LOOP_FORMS}, not {form!r}")
    return np.array([_FORM_CODES[form], gains.kp, gains.ki, gains.kd, gains.tau, plant.gain, plant.M,
                     plant.td_s, T, round(plant.td_s / T)], dtype=float)


@numba.njit(cache=True)
def _controller_at(p, w):
    """:func:`controller_response` at one frequency ``w`` (rad/s), the loop given by
    :func:`loop_parameters`."""
    kp, ki, kd, tau, T = p[1], p[2], p[3], p[4], p[8]
    if p[0] == 2.0:
        z = np.exp(1j * w * T)
        tt = tau * T
        return kp + ki * T * z / (z - 1.0) + 2.0 * kd * tau * (z - 1.0) / ((2.0 + tt) * z - (2.0 - tt))
    s = 1j * w
    return kp + ki / s + kd * s / (s / tau + 1.0)


@numba.njit(cache=True)
def loop_at(p, w):
    """:func:`loop_response` at one frequency ``w`` (rad/s), the loop given by
    :func:`loop_parameters`: the same formulas on scalars, compiled."""
    form, K, M, td, T, td_steps = p[0], p[5], p[6], p[7], p[8], p[9]
    c = _controller_at(p, w)
    s = 1j * w
    if form == 2.0:
        zi = np.exp(-s * T)
        a = np.exp(-T / M)
        return c * (K * (1.0 - a) * 0.5 * T * (1.0 + zi) * zi ** (int(td_steps) + 1) / ((1.0 - a * zi) * (1.0 - zi)))
    if form == 0.0:
        return c * (K * np.exp(-s * td) / (s * (M * s + 1.0)))
    h = 0.5 * td * s
    return c * (K * (1.0 - h) / (1.0 + h) / (s * (M * s + 1.0)))


SIN_ARG, LOG_MAG, PHASE_DEG = 0, 1, 2
"""What :func:`_crossing` follows: ``sin(arg L)`` (zero at a phase crossing), ``log|L|``
(zero at a gain crossover), the phase margin ``arg L − (−180°)`` in deg (in [−180, 180))."""


@numba.njit(cache=True, inline="always")
def _phase_margin_deg(L):
    """``arg L − (−180°)`` in deg, in [−180, 180): the phase margin at a crossover at ``L``."""
    return np.remainder(np.degrees(np.arctan2(L.imag, L.real)), 360.0) - 180.0


@numba.njit(cache=True)
def _crossing_value(p, kind, w):
    L = loop_at(p, w)
    if kind == 0:
        return L.imag / abs(L)
    if kind == 1:
        return np.log(abs(L))
    return _phase_margin_deg(L)


@numba.njit(cache=True)
def _crossing(p, kind, target, xa, xb, xtol, rtol):
    """The ``w`` in ``[xa, xb]`` where the ``kind`` value of the loop ``p`` equals ``target``:
    Brent's method, as scipy's ``brentq`` (its C code, step for step), compiled so that the
    loop is evaluated without a Python call per point. NaN where scipy raises: the value
    does not change sign over the bracket, or 100 iterations did not converge."""
    xpre, xcur = xa, xb
    xblk = fblk = spre = scur = 0.0
    fpre = _crossing_value(p, kind, xpre) - target
    fcur = _crossing_value(p, kind, xcur) - target
    if fpre == 0.0:
        return xpre
    if fcur == 0.0:
        return xcur
    if not fpre * fcur < 0.0:  # same sign, or NaN
        return np.nan
    for _ in range(100):
        if fpre != 0.0 and fcur != 0.0 and (fpre < 0.0) != (fcur < 0.0):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = 0.5 * (xtol + rtol * abs(xcur))
        sbis = 0.5 * (xblk - xcur)
        if fcur == 0.0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:
                stry = -fcur * (xcur - xpre) / (fcur - fpre)  # secant
            else:
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))  # inverse quadratic
            if 2.0 * abs(stry) < min(abs(spre), 3.0 * abs(sbis) - delta):
                spre, scur = scur, stry
            else:
                spre = scur = sbis
        else:
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        xcur += scur if abs(scur) > delta else (delta if sbis > 0.0 else -delta)
        fcur = _crossing_value(p, kind, xcur) - target
    return np.nan


XTOL, RTOL = 1e-12, 1e-13
"""Brent's tolerances for the crossings of the margins (rad/s, relative)."""


def crossing(p: np.ndarray, kind: int, w_lo: float, w_hi: float, target: float = 0.0,
             xtol: float = XTOL, rtol: float = RTOL) -> float:
    """The frequency (rad/s) in ``[w_lo, w_hi]`` where the loop ``p``'s ``kind`` value
    (:data:`SIN_ARG`, :data:`LOG_MAG`, :data:`PHASE_DEG`) crosses ``target``. ValueError
    when it does not change sign over the bracket (or the search does not converge)."""
    w = float(_crossing(p, kind, float(target), float(w_lo), float(w_hi), xtol, rtol))
    if math.isnan(w):
        raise ValueError(f"no crossing of {target:g} in [{w_lo:g}, {w_hi:g}] rad/s")
    return w


def frequency_grid(plant: LinearisedPlant, form: LoopForm, T: float = T_CTRL) -> np.ndarray:
    """Frequencies (rad/s) to scan for crossings: log-spaced from well below the plant's corner,
    then spaced so that the delay turns at most 0.1 rad per step, then log-spaced again where
    the loop's magnitude is long negligible; up to Nyquist for ``sampled``."""
    scale = 1.0 / max(plant.td_s + plant.M, T)
    w_lo = 1e-3 * scale
    w_hi = np.pi / T if form == "sampled" else 300.0 * scale
    w_mid = min(scale, w_hi)
    step = min(0.1 / max(plant.td_s, T), 0.02 * w_mid)
    low = np.geomspace(w_lo, w_mid, 300, endpoint=False)
    high = np.arange(w_mid, w_hi, step)
    if high.size > 1500:
        high = np.concatenate((high[:1500], np.geomspace(high[1500], w_hi, 200, endpoint=False)))
    return np.concatenate((low, high, [w_hi]))


@numba.njit(cache=True)
def _critical(p, kind, omega, brackets):
    """The crossings of ``kind`` (:data:`SIN_ARG` or :data:`LOG_MAG`) refined in the grid
    ``brackets``: the most critical one's frequency (NaN without any) and ``(its margin,
    the worst margin)`` — the gain margin as a factor (closest to 1 most critical), the phase
    margin in deg (smallest magnitude most critical).

    A bracket whose ends the scalar loop sees on one side (a grid point at the crossing itself,
    to rounding) refines to nothing: it is left out.
    """
    w_best, best, margin, worst = np.nan, np.inf, np.inf, np.inf
    for i in brackets:
        w = _crossing(p, kind, 0.0, omega[i], omega[i + 1], XTOL, RTOL)
        if np.isnan(w):
            continue
        m = 1.0 / abs(loop_at(p, w)) if kind == SIN_ARG else _crossing_value(p, PHASE_DEG, w)
        closeness = abs(np.log(m)) if kind == SIN_ARG else abs(m)
        if closeness < best:
            w_best, best, margin = w, closeness, m
        worst = min(worst, m)
    return w_best, (margin, worst)


@numba.njit(cache=True)
def _margins(p, omega, plant_on, gain_crossovers):
    """``(gm_db, w_pc, gm_worst_db, pm_deg, w_gc, pm_worst_deg)`` of the loop ``p`` on the grid
    ``omega`` with the plant's response ``plant_on`` (the phase margins only when
    ``gain_crossovers``; inf/NaN where there is no crossing)."""
    n = omega.shape[0]
    L = np.empty(n, dtype=np.complex128)
    for i in range(n):
        L[i] = _controller_at(p, omega[i]) * plant_on[i]
    pc, gc = _crossing_brackets(L, gain_crossovers)
    w_pc, gm = _critical(p, SIN_ARG, omega, pc)
    gm_db, gm_worst = (np.inf, np.inf) if np.isnan(w_pc) else (20.0 * np.log10(gm[0]), 20.0 * np.log10(gm[1]))
    w_gc, pm = _critical(p, LOG_MAG, omega, gc)
    pm_deg, pm_worst = (np.inf, np.inf) if np.isnan(w_gc) else (pm[0], pm[1])
    return gm_db, w_pc, gm_worst, pm_deg, w_gc, pm_worst


@numba.njit(cache=True)
def _crossing_brackets(L, gain_crossovers):
    """Grid brackets ``[i, i + 1]`` of the crossings of ``L`` that can be the most critical.

    Phase crossings, where ``sin(arg L)`` changes sign on the negative real side: the two
    nearest 0 dB (python-control's choice) and the one of largest ``|L|`` (the worst). Gain
    crossovers (when ``gain_crossovers``), where ``log|L|`` changes sign: the two of smallest
    ``|PM|`` on the grid and the one of least PM. Sorted indices, each once; a value exactly
    zero counts with the interval it ends.
    """
    # Signs only on the whole grid — of Im L, and of |L|² − 1 for log|L| — and logarithms
    # at the brackets found: the grid is long and the crossings few.
    n = len(L)
    sq = np.empty(n)
    sin_sign = np.empty(n)
    mag_sign = np.empty(n)
    for i in range(n):
        sq[i] = L[i].real * L[i].real + L[i].imag * L[i].imag
        sin_sign[i] = np.sign(L[i].imag) if sq[i] > 0.0 else np.nan
        mag_sign[i] = np.sign(sq[i] - 1.0)
    pc = np.empty(n, dtype=np.int64)
    level = np.empty(n)
    n_pc = 0
    for i in range(n - 1):
        a, b = sin_sign[i], sin_sign[i + 1]
        if (a * b < 0.0 or (b == 0.0 and a != 0.0)) and L[i].real + L[i + 1].real < 0.0:
            pc[n_pc] = i
            level[n_pc] = 0.5 * (np.log(sq[i]) + np.log(sq[i + 1]))
            n_pc += 1
    picked_pc = _pick(pc[:n_pc], np.abs(level[:n_pc]), -level[:n_pc])
    if not gain_crossovers:
        return picked_pc, np.empty(0, dtype=np.int64)
    gc = np.empty(n, dtype=np.int64)
    pm = np.empty(n)
    n_gc = 0
    for i in range(n - 1):
        a, b = mag_sign[i], mag_sign[i + 1]
        if a * b < 0.0 or (b == 0.0 and a != 0.0):
            gc[n_gc] = i
            pm[n_gc] = _phase_margin_deg(L[i])
            n_gc += 1
    return picked_pc, _pick(gc[:n_gc], np.abs(pm[:n_gc]), pm[:n_gc])


@numba.njit(cache=True)
def _pick(idx, closeness, worstness):
    """``idx`` at the two smallest ``closeness`` and the smallest ``worstness`` (the first on
    ties), sorted, each once."""
    first = second = worst = -1
    for k in range(len(idx)):
        if first < 0 or closeness[k] < closeness[first]:
            first, second = k, first
        elif second < 0 or closeness[k] < closeness[second]:
            second = k
        if worst < 0 or worstness[k] < worstness[worst]:
            worst = k
    return np.unique(np.array([idx[k] for k in (first, second, worst) if k >= 0], dtype=np.int64))


@lru_cache(maxsize=64)
def plant_on_grid(plant: LinearisedPlant, form: LoopForm, T: float = T_CTRL) -> tuple[np.ndarray, np.ndarray]:
    """:func:`frequency_grid` and the plant's response on it (read-only): tuning analyses one
    plant with many controllers."""
    omega = _grid(plant, form == "sampled", T)
    p = plant_response(plant, omega, form, T)
    p.flags.writeable = False
    return omega, p


@lru_cache(maxsize=64)
def _grid(plant: LinearisedPlant, sampled: bool, T: float) -> np.ndarray:
    """:func:`frequency_grid`, read-only; ``exact`` and ``pade`` share theirs."""
    omega = frequency_grid(plant, "sampled" if sampled else "exact", T)
    omega.flags.writeable = False
    return omega


def loop_margins(gains: PIDGains, plant: LinearisedPlant, form: LoopForm = "exact",
                 T: float = T_CTRL) -> Margins:
    """Margins of the PID ``gains`` on ``plant`` in ``form`` (see the module docstring)."""
    omega, p = plant_on_grid(plant, form, T)
    # Crossings are located on the grid; only the ones that can be the most critical are
    # refined (the nearest to 0 dB, resp. the smallest |PM|, their runners-up and the worst).
    gm_db, w_pc, gm_worst, pm_deg, w_gc, pm_worst = _margins(loop_parameters(gains, plant, form, T), omega, p, True)
    return Margins(gm_db=float(gm_db), pm_deg=float(pm_deg), wgc_rad_s=float(w_gc), wpc_rad_s=float(w_pc),
                   gm_worst_db=float(gm_worst), pm_worst_deg=float(pm_worst))


def worst_gain_margin_db(gains: PIDGains, plant: LinearisedPlant, form: LoopForm = "exact",
                         T: float = T_CTRL) -> float:
    """:attr:`Margins.gm_worst_db` of :func:`loop_margins`, without the gain crossovers' work."""
    omega, p = plant_on_grid(plant, form, T)
    return float(_margins(loop_parameters(gains, plant, form, T), omega, p, False)[2])
