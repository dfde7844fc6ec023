"""Tuning the two controllers per identified model: the fastest loop that keeps its margins.

Both designs maximise the gain crossover ``ω_c`` of ``L = C·P`` subject to a minimum gain and
phase margin with the exact delay (:mod:`vctlog.control.margins`, form ``exact``; every
crossing must keep them, :meth:`Margins.meets`):

- the linear PID (11) on the plant linearised at the operating duty ``u_op``,
  ``f'(u_op)·e^{−s·td}/(s(Ms + 1))``: GM ≥ 3 dB, PM ≥ 35° by default (the paper's design);
- the NLI-PID on the inverted plant ``e^{−s·td}/(s(Ms + 1))``: GM ≥ 8 dB, PM ≥ 49° (the
  paper's: the map's uncertainty wants the larger margins).

Where to linearise the linear PID. At ``u0`` itself the slope is ``a1`` (or ``b1``), and an
identified map's slope grows ten-fold and more within a few per cent of duty (the overlap band
of a spool valve): a PID tuned on the null's slope with a 3 dB gain margin oscillates as soon as
the duty leaves the band, i.e. on every step, and one tuned on the steepest slope crawls near
the null. The paper linearised at ``u = 0.82`` and describes good tracking while the duty is
away from ``u0`` and sluggish, overshooting settling once it returns there — a PID tuned on a
slope above the null's. ``u_op`` defaults to the duty where ``|f|`` reaches ``op_fraction``
(10 %) of the map's reach in its weaker direction, on the branch that is steeper there: scale
free, just out of the flat band. A fixed duty can be given (``u_op``).

Structure. The integral corner sits a fixed ratio below crossover, ``ki/kp = ω_c/r``
(``integral_ratio`` r = 5): left free, maximising ``ω_c`` drives ``ki`` to nothing (the
integrator only costs phase), yet the integrator is what finds the null duty. The derivative
time ``kd/kp`` and filter corner ``τ ≤ τ_max`` (the Tustin filter's pole stays non-negative)
are searched on a grid, all shapes at once on one frequency grid: for a shape the phase does
not depend on the scale ``kp``, so its largest admissible crossover follows from its phase and
magnitude curves. The best shape is scaled exactly (Brent's method on the phase, the gain
margin in closed form) and checked with :func:`vctlog.control.margins.loop_margins`; the
corner is then set from the crossover found and the design repeated until it stays put
(2–4 rounds, a few tens of milliseconds per model).

Anti-windup. The back-calculation gain is ``k_aw = 1/T_t`` with the tracking time ``T_t`` a
fixed fraction of the integral time, ``T_t = T_i/2`` (``aw_tracking_ratio``; ``T_i = kp/ki``),
inside Åström and Hägglund's ``T_d < T_t < T_i``. Replays of 40° steps on the simplified-model
truth and on the physical simulator settle fastest near ``T_t ≈ T_i/2`` for both controllers:
a longer ``T_t`` lets the integrator wind up during the slew (overshoot), a shorter one lets
the derivative kick of the step drain it (a slow creep onto the target). A fixed ``aw_gain``
can be given instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import brentq

from vctlog.control.inversion import NLIPID
from vctlog.control.margins import Margins, inverted_plant, loop_margins, loop_response
from vctlog.control.pid import PID, PIDGains
from vctlog.errors import UsageError
from vctlog.model import T_CTRL, ActuatorModel, LinearisedPlant

ControllerKind = Literal["pid", "nli_pid"]
CONTROLLERS: tuple[str, ...] = ("pid", "nli_pid")


@dataclass(frozen=True)
class TuningSettings:
    """Design targets and search ranges. Margins in dB and deg, frequencies in rad/s, duty 0–1."""

    pid_gm_min_db: float = 3.0
    pid_pm_min_deg: float = 35.0
    nli_gm_min_db: float = 8.0
    nli_pm_min_deg: float = 49.0
    u_op: float | None = None
    """Linearisation duty of the linear PID; None: where ``|f|`` is ``op_fraction`` of its reach."""
    op_fraction: float = 0.1
    tau_max_rad_s: float = 1.0 / T_CTRL
    integral_ratio: float = 5.0
    """Gain crossover over integral corner, ``ω_c/(ki/kp)``, for both designs."""
    aw_tracking_ratio: float = 0.5
    """Back-calculation tracking time over integral time, ``T_t/T_i`` (``k_aw = 1/T_t``)."""
    aw_gain: float | None = None
    """A fixed back-calculation gain (1/s) for both designs instead of ``aw_tracking_ratio``."""
    T: float = T_CTRL

    def __post_init__(self) -> None:
        if not (self.pid_pm_min_deg > 0.0 and self.nli_pm_min_deg > 0.0):
            raise UsageError("tuning phase margins must be positive degrees")
        if not self.integral_ratio > 1.0:
            raise UsageError("tuning integral_ratio must exceed 1 (integral corner below crossover)")
        if not 0.0 < self.op_fraction < 1.0:
            raise UsageError("tuning op_fraction must lie strictly between 0 and 1")
        if not self.tau_max_rad_s > 0.0:
            raise UsageError("tuning tau_max_rad_s must be positive")
        if not self.aw_tracking_ratio > 0.0:
            raise UsageError("tuning aw_tracking_ratio must be positive")
        if self.aw_gain is not None and self.aw_gain < 0.0:
            raise UsageError("tuning aw_gain must be >= 0")
        if self.tau_max_rad_s * self.T > 2.0:
            raise UsageError("tuning tau_max_rad_s above 2/T makes the Tustin filter ring")


@dataclass(frozen=True)
class TunedController:
    """A controller design on one model: its gains, the plant it was analysed on, its margins.

    ``controller`` ``pid`` or ``nli_pid``; ``model`` the identified model it is for (the NLI-PID
    inverts its map); ``u_op`` the linearisation duty (NaN for the NLI-PID); ``margins`` with the
    exact delay, ``margins_pade`` with the Padé approximant, ``margins_sampled`` of the
    discrete loop on the model's own (9).
    """

    controller: str
    gains: PIDGains
    model: ActuatorModel
    plant: LinearisedPlant
    u_op: float
    margins: Margins
    margins_pade: Margins
    margins_sampled: Margins

    def build(self) -> PID | NLIPID:
        """A fresh controller object (:class:`vctlog.sim.bench.Controller`) with these gains."""
        if self.controller == "pid":
            return PID(self.gains, self.model.T)
        return NLIPID(self.gains, self.model.f, self.model.T)


def operating_duty(model: ActuatorModel, settings: TuningSettings = TuningSettings()) -> float:
    """The linear PID's linearisation duty (see the module docstring)."""
    if settings.u_op is not None:
        return float(settings.u_op)
    f = model.f
    v = settings.op_fraction * min(float(f(f.u_hi)), -float(f(f.u_lo)))
    up = float(f.inverse(v))
    down = float(f.inverse(-v))
    return up if f.slope(up) >= f.slope(down) else down


def analyse(controller: ControllerKind, model: ActuatorModel, gains: PIDGains,
            settings: TuningSettings = TuningSettings()) -> TunedController:
    """The margins of fixed ``gains`` on ``model`` (for a user's own gains, or a design)."""
    if controller == "pid":
        u_op = operating_duty(model, settings)
        plant = model.linearise(u_op)
    elif controller == "nli_pid":
        u_op = float("nan")
        plant = inverted_plant(model)
    else:
        raise UsageError(f"controller must be one of {CONTROLLERS}, not {controller!r}")
    return TunedController(
        controller=controller, gains=gains, model=model, plant=plant, u_op=u_op,
        margins=loop_margins(gains, plant, "exact", settings.T),
        margins_pade=loop_margins(gains, plant, "pade", settings.T),
        margins_sampled=loop_margins(gains, plant, "sampled", settings.T),
    )


def tune(controller: ControllerKind, model: ActuatorModel,
         settings: TuningSettings = TuningSettings()) -> TunedController:
    """The fastest ``controller`` on ``model`` that meets the settings' margins (exact delay).

    Raises ValueError when no gains meet them (a plant without gain at ``u_op``).
    """
    if controller == "pid":
        plant = model.linearise(operating_duty(model, settings))
        gm, pm = settings.pid_gm_min_db, settings.pid_pm_min_deg
    elif controller == "nli_pid":
        plant = inverted_plant(model)
        gm, pm = settings.nli_gm_min_db, settings.nli_pm_min_deg
    else:
        raise UsageError(f"controller must be one of {CONTROLLERS}, not {controller!r}")
    gains = fastest_gains(plant, gm, pm, settings)
    return analyse(controller, model, gains, settings)


def fastest_gains(plant: LinearisedPlant, gm_min_db: float, pm_min_deg: float,
                  settings: TuningSettings = TuningSettings()) -> PIDGains:
    """PID gains of the largest gain crossover ``ω_c`` on ``plant`` with GM ≥ ``gm_min_db`` and
    PM ≥ ``pm_min_deg`` (exact delay), the integral corner at ``ki/kp = ω_c/integral_ratio``.

    The corner depends on the crossover it sets, so the design iterates: shape and scale for a
    corner, the corner from the crossover found, until it moves by less than 0.5 %.
    """
    if not plant.gain > 0.0:
        raise ValueError(f"the plant has no gain to design on (K = {plant.gain})")
    wi = 0.0
    for _ in range(20):
        shape = _best_shape(plant, wi, gm_min_db, pm_min_deg, settings)
        if shape is None:
            raise ValueError(f"no PID shape reaches GM >= {gm_min_db} dB and PM >= {pm_min_deg} deg")
        td, tau = shape
        k, margins = _largest_scale(PIDGains(1.0, wi, td, tau, 0.0), plant, gm_min_db, pm_min_deg, settings.T)
        wi_next = margins.wgc_rad_s / settings.integral_ratio
        if abs(wi_next - wi) <= 5e-3 * wi_next:
            break
        wi = wi_next
    else:
        raise ValueError("the PID design did not settle on an integral corner")
    kp, ki, kd = k, k * wi, k * td
    aw = settings.aw_gain if settings.aw_gain is not None else ki / (kp * settings.aw_tracking_ratio)
    return PIDGains(float(kp), float(ki), float(kd), float(tau), float(aw))


def _shape_grid(plant: LinearisedPlant, settings: TuningSettings) -> np.ndarray:
    """Candidate derivative shapes ``(kd/kp [s], τ [rad/s])``, rows, scaled to the plant's
    time ``θ = td + M``; no derivative at all among them."""
    theta = plant.td_s + plant.M
    td = np.geomspace(0.03, 1.5, 12) * theta
    tau = np.unique(np.minimum(np.geomspace(3.0, 30.0, 5) / theta, settings.tau_max_rad_s))
    g = np.array(np.meshgrid(td, tau, indexing="ij")).reshape(2, -1).T
    return np.vstack(([0.0, tau[-1]], g))


def _best_shape(plant: LinearisedPlant, wi: float, gm_min_db: float, pm_min_deg: float,
                settings: TuningSettings) -> tuple[float, float] | None:
    """The grid's derivative shape whose admissible crossover is the highest with the integral
    corner ``wi`` (rad/s), or None if none is admissible.

    For a shape (kp = 1) the phase does not depend on the scale: a grid frequency is an
    admissible crossover when the phase there leaves the phase margin, the magnitude there is
    the gain margin above the magnitude at the first phase crossover, and the crossover would
    be the only one (the magnitude below all before it and above all after).
    """
    theta = plant.td_s + plant.M
    shapes = _shape_grid(plant, settings)
    w = np.geomspace(0.01, 20.0, 500) / theta
    s = 1j * w
    td, tau = shapes[:, :1], shapes[:, 1:]
    L = (1.0 + wi / s + td * s / (s / tau + 1.0)) * plant.frequency_response(w)
    mag = np.abs(L)
    phase = _unwrapped_phase_deg(L)
    below = phase < -180.0
    # The first fall under −180° is the phase crossover the gain margin is read at; a shape
    # already under −180° at the bottom of the grid is conditionally stable: out.
    first_pc = np.where(below.any(axis=1), np.argmax(below, axis=1), len(w) - 1)
    m_pc = mag[np.arange(len(shapes)), first_pc]
    left_min = np.minimum.accumulate(mag, axis=1)
    right_max = np.maximum.accumulate(mag[:, ::-1], axis=1)[:, ::-1]
    after_max = np.concatenate((right_max[:, 1:], np.zeros((len(shapes), 1))), axis=1)
    feasible = (~below[:, :1] & (np.arange(len(w))[None, :] < first_pc[:, None])
                & (mag <= left_min) & (after_max < mag)
                & (phase >= -180.0 + pm_min_deg) & (mag >= m_pc[:, None] * 10.0 ** (gm_min_db / 20.0)))
    if not feasible.any():
        return None
    best_j = np.where(feasible.any(axis=1), len(w) - 1 - np.argmax(feasible[:, ::-1], axis=1), -1)
    i = int(np.argmax(best_j))
    return float(shapes[i, 0]), float(shapes[i, 1])


def _unwrapped_phase_deg(L: np.ndarray) -> np.ndarray:
    """Phase (deg) of each row of ``L`` along its frequency axis, continuous, on the branch that
    starts within ±180° of −180° (a type-2 loop starts near −180°)."""
    phase = np.unwrap(np.angle(L), axis=1)
    phase -= 2.0 * np.pi * np.round((phase[:, :1] + np.pi) / (2.0 * np.pi))
    return np.degrees(phase)


def _largest_scale(unit: PIDGains, plant: LinearisedPlant, gm_min_db: float, pm_min_deg: float,
                   T: float) -> tuple[float, Margins]:
    """The largest ``kp`` scaling ``unit`` (kp = 1) that meets both margins (exact delay), and
    the margins it has."""
    m1 = loop_margins(unit, plant, "exact", T)
    k_gm = 10.0 ** ((m1.gm_worst_db - gm_min_db) / 20.0) if np.isfinite(m1.gm_worst_db) else np.inf

    def phase_deg(w: float) -> float:
        v = loop_response(unit, plant, np.array([w]), "exact", T)[0]
        return float(np.remainder(np.angle(v, deg=True), 360.0) - 180.0)

    # The phase margin a crossover at w would have rises from ~0 at low frequency to a peak and
    # falls to 0 at the first phase crossover: put the crossover where, past the peak, it
    # meets the limit.
    theta = plant.td_s + plant.M
    w = np.geomspace(0.01, 20.0, 2000) / theta
    pm_curve = 180.0 + _unwrapped_phase_deg(loop_response(unit, plant, w, "exact", T)[None, :])[0]
    under = np.flatnonzero(pm_curve < 0.0)
    end = int(under[0]) if under.size else len(w)
    peak = int(np.argmax(pm_curve[:end]))
    after = np.flatnonzero(pm_curve[peak:end] < pm_min_deg)
    if after.size:
        j = peak + int(after[0])
        w_star = brentq(lambda x: phase_deg(x) - pm_min_deg, w[j - 1], w[j], xtol=1e-10)
        k_pm = 1.0 / abs(loop_response(unit, plant, np.array([w_star]), "exact", T)[0])
    else:
        k_pm = np.inf
    k = min(k_gm, k_pm) * (1.0 - 1e-7)
    if not np.isfinite(k):
        raise ValueError("the PID shape meets the margins at any gain: no crossover to maximise")
    # Guard against a second crossing the scaling did not see: back off until the check passes.
    for _ in range(60):
        scaled = PIDGains(k, unit.ki * k, unit.kd * k, unit.tau, 0.0)
        m = loop_margins(scaled, plant, "exact", T)
        if m.meets(gm_min_db, pm_min_deg):
            return k, m
        k *= 0.97
    raise ValueError("no scaling of the PID shape meets the margins")
