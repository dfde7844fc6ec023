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
  :class:`vctlog.control.pid.DiscretePID` computes it and the model's own (9) with its
  backward-Euler position, ``K·(1 − a)·T·z^{−td}/((1 − a·z^{−1})(1 − z^{−1}))``,
  ``a = M/(M + T)``, up to the Nyquist frequency. It leaves out the crank-angle sampling of
  the reading (one reading per 180° of crank, held: on average another half crank period of
  delay), which only replays see.

Margins follow python-control's ``stability_margins`` conventions: the gain margin is read at
the real-axis crossings of ``L`` on the negative side and the most critical one (closest to
0 dB) is reported, the phase margin ``arg L − (−180°)`` at the most critical gain crossover
(smallest ``|PM|``). Python-control cannot take an exact delay, so crossings are found here:
sign changes of ``log|L|`` and of ``sin(arg L)`` on a grid dense enough that the delay turns
less than 0.1 rad between points, refined by Brent's method.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import brentq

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
        a = plant.M / (plant.M + T)
        zi = np.exp(-s * T)  # z^{-1}
        return plant.gain * (1.0 - a) * T * zi**td_steps / ((1.0 - a * zi) * (1.0 - zi))
    raise ValueError(f"loop form must be one of {LOOP_FORMS}, not {form!r}")


def loop_response(gains: PIDGains, plant: LinearisedPlant, omega: np.ndarray, form: LoopForm,
                  T: float = T_CTRL) -> np.ndarray:
    """``L(jω) = C·P`` in ``form``: the continuous (11) for ``exact``/``pade``, the discrete law for ``sampled``."""
    omega = np.asarray(omega, dtype=float)
    c = gains.discrete_response(omega, T) if form == "sampled" else gains.response(1j * omega)
    return c * plant_response(plant, omega, form, T)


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


def margins_of(response: Callable[[np.ndarray], np.ndarray], omega: np.ndarray) -> Margins:
    """Margins of the loop whose frequency response is ``response`` (vectorised), scanned on ``omega``.

    Crossings are located on the grid; only the ones that can be the most critical are
    refined (the nearest to 0 dB, resp. the smallest ``|PM|``, their runners-up and the worst).
    """
    L = response(omega)
    mag = np.abs(L)
    logm = np.log(mag)
    sin_phase = L.imag / mag

    def log_mag(w: float) -> float:
        return float(np.log(np.abs(response(np.array([w]))[0])))

    def sin_arg(w: float) -> float:
        v = response(np.array([w]))[0]
        return float(v.imag / abs(v))

    # Phase crossings: sin(arg L) changes sign on the negative real side. Refined: the two
    # nearest 0 dB (python-control's choice) and the one of largest |L| (the worst).
    pc = _brackets(sin_phase)
    pc = pc[(L.real[pc] + L.real[pc + 1]) < 0.0]
    level = logm[pc] + logm[pc + 1]
    pc = np.unique(np.concatenate((pc[np.argsort(np.abs(level))[:2]], pc[np.argsort(-level)[:1]])))
    wpc = _refine(sin_arg, omega, pc)
    if wpc.size:
        gm = 1.0 / np.abs(response(wpc))
        i = int(np.argmin(np.abs(np.log(gm))))
        gm_db, w_pc = float(20.0 * np.log10(gm[i])), float(wpc[i])
        gm_worst = float(20.0 * np.log10(gm.min()))
    else:
        gm_db, w_pc, gm_worst = float("inf"), float("nan"), float("inf")

    gc = _brackets(logm)
    pm_grid = np.remainder(np.angle(L[gc], deg=True), 360.0) - 180.0
    gc = np.unique(np.concatenate((gc[np.argsort(np.abs(pm_grid))[:2]], gc[np.argsort(pm_grid)[:1]])))
    wgc = _refine(log_mag, omega, gc)
    if wgc.size:
        pm = np.remainder(np.angle(response(wgc), deg=True), 360.0) - 180.0
        i = int(np.argmin(np.abs(pm)))
        pm_deg, w_gc = float(pm[i]), float(wgc[i])
        pm_worst = float(pm.min())
    else:
        pm_deg, w_gc, pm_worst = float("inf"), float("nan"), float("inf")
    return Margins(gm_db=gm_db, pm_deg=pm_deg, wgc_rad_s=w_gc, wpc_rad_s=w_pc,
                   gm_worst_db=gm_worst, pm_worst_deg=pm_worst)


def _brackets(values: np.ndarray) -> np.ndarray:
    """Indices ``i`` where ``values`` changes sign between grid points ``i`` and ``i + 1``
    (a value that is exactly zero counts with the interval it ends)."""
    s = np.sign(values)
    return np.flatnonzero((s[:-1] * s[1:] < 0.0) | ((s[1:] == 0.0) & (s[:-1] != 0.0)))


def _refine(fn: Callable[[float], float], omega: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The zero of ``fn`` in each bracket ``[omega[i], omega[i + 1]]`` (Brent's method)."""
    return np.array([brentq(fn, omega[i], omega[i + 1], xtol=1e-12, rtol=1e-13) for i in idx], dtype=float)


def loop_margins(gains: PIDGains, plant: LinearisedPlant, form: LoopForm = "exact",
                 T: float = T_CTRL) -> Margins:
    """Margins of the PID ``gains`` on ``plant`` in ``form`` (see the module docstring)."""
    omega = frequency_grid(plant, form, T)
    return margins_of(lambda w: loop_response(gains, plant, w, form, T), omega)
