"""Tuning the two controllers per identified model, as the paper designs them (§4).

Both designs maximise the gain crossover ``ω_c`` of ``L = C·P`` subject to a minimum gain and
phase margin with the exact delay (:mod:`vctlog.control.margins`, form ``exact``; every
crossing must keep them, :meth:`Margins.meets`):

- the linear PID (11) on the plant linearised at a high-gain duty ``u_op``,
  ``f'(u_op)·e^{−s·θ}/(s(Ms + 1))``: GM ≥ 3.35 dB, PM ≥ 34.9° (the paper's design);
- the NLI-PID on the inverted plant ``e^{−s·θ}/(s(Ms + 1))``: GM ≥ 8 dB, PM ≥ 49° (the
  paper's: the map's uncertainty wants the larger margins).

``θ`` is the loop's delay in seconds (:meth:`TuningSettings.loop_delay_s`): the model's
transport delay ``td``, half a tick for the duty held over the tick, and half the time between
position readings (``reading_period_s``) for the age of the reading the controller acts on.
``u_op``, unless given, lies halfway between the null and the limit on the branch of larger
mean slope, where a quadratic's slope is the branch's mean slope ``f(limit)/(limit − u0)``
(:func:`operating_duty`).

The integral corner sits a fixed ratio below crossover, ``ki/kp = ω_c/r`` (``r`` = 7.56 for the
PID, 33 for the NLI-PID: the paper's). The derivative time ``kd/kp`` and the filter corner
``τ ≤ τ_max`` are searched on a grid, all shapes at once on one frequency grid; the best shape
is scaled exactly (Brent's method on the phase, the gain margin in closed form) and checked with
:func:`vctlog.control.margins.loop_margins`. The corner is then set from the crossover found and
the design repeated until it stays put or cycles between grid shapes, when the cycle's design
with the highest crossover is taken, deterministically.

Anti-windup: the linear PID back-calculates with ``k_aw = 1/T_t``, ``T_t = T_i/2``
(``aw_tracking_ratio``; ``T_i = kp/ki``); the NLI-PID has no back-calculation gain
(``aw_gain`` 0) and holds its integrator while the command is beyond the map's reach
(:mod:`vctlog.control.inversion`). A fixed ``aw_gain`` makes both designs back-calculate.

Why these choices, and the paper's figures behind the defaults: ``docs/design.md``,
"Controller design".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numba
import numpy as np

from vctlog.control.inversion import NLIPID
from vctlog.control.margins import (
    PHASE_DEG,
    Margins,
    crossing,
    inverted_plant,
    loop_at,
    loop_margins,
    loop_parameters,
    worst_gain_margin_db,
)
from vctlog.control.pid import PID, PIDGains
from vctlog.errors import UsageError
from vctlog.model import T_CTRL, ActuatorModel, LinearisedPlant
from vctlog.sim.engine import CRANK_EVENT_DEG

EPS = float(np.finfo(float).eps)

ControllerKind = Literal["pid", "nli_pid"]
CONTROLLERS: tuple[str, ...] = ("pid", "nli_pid")


def reading_period_s(rpm: float) -> float:
    """Time (s) between the position readings at engine speed ``rpm``: one per 180° of crank."""
    return CRANK_EVENT_DEG / (6.0 * rpm)


@dataclass(frozen=True)
class TuningSettings:
    """Design targets and search ranges. Margins in dB and deg, frequencies in rad/s, duty 0–1,
    times in s.

    The settings of :func:`vctlog.design_controllers`: the margins each design must keep (the
    paper's by default), where the linear PID is linearised, the integral corners and the
    anti-windup, and the loop's timing, which sets the delay the designs are counted with
    (:meth:`loop_delay_s`). The constructor raises :class:`vctlog.UsageError` for a value out
    of range.

    Parameters
    ----------
    pid_gm_min_db, pid_pm_min_deg : float, default 3.35, 34.9
        Least gain margin (dB, > 0) and phase margin (deg, > 0) of the linear PID.
    nli_gm_min_db, nli_pm_min_deg : float, default 8.0, 49.0
        The same for the NLI-PID.
    u_op : float, optional
        Linearisation duty (fraction 0–1) of the linear PID; None: halfway from ``u0`` to the
        limit on the branch of larger mean slope.
    tau_max_rad_s : float, default 1/T (100.0)
        Highest corner of the derivative filter (rad/s), at most ``2/T``.
    pid_integral_ratio : float, default 7.56
        Gain crossover over integral corner, ``ω_c/(ki/kp)``, of the linear PID (> 1).
    nli_integral_ratio : float, default 33.0
        The same for the NLI-PID.
    aw_tracking_ratio : float, default 0.5
        Back-calculation tracking time over integral time, ``T_t/T_i`` (``k_aw = 1/T_t``).
    aw_gain : float, optional
        A fixed back-calculation gain (1/s) for both designs instead of ``aw_tracking_ratio``;
        None: the linear PID back-calculates and the NLI-PID holds its integrator in saturation.
    reading_period_s : float, default 0.02
        Time between the position readings the controller acts on (s): one per 180° of crank,
        20 ms at 1500 rpm; replays set it from their engine speed.
    T : float, default 0.01
        The controller's tick (s).

    Examples
    --------
    >>> from vctlog import ActuatorModel, StaticMap, TuningSettings
    >>> settings = TuningSettings()
    >>> settings.targets("pid"), settings.targets("nli_pid")
    ((3.35, 34.9, 7.56), (8.0, 49.0, 33.0))
    >>> f = StaticMap(u0=0.5, a1=400.0, a2=200.0, b1=300.0, b2=-100.0, u_lo=0.2, u_hi=0.8)
    >>> round(settings.loop_delay_s(ActuatorModel(f, M=0.05, td_steps=3)), 4)  # 0.03 + T/2 + 0.02/2
    0.045
    """

    pid_gm_min_db: float = 3.35
    pid_pm_min_deg: float = 34.9
    nli_gm_min_db: float = 8.0
    nli_pm_min_deg: float = 49.0
    u_op: float | None = None
    """Linearisation duty of the linear PID; None: halfway along the branch of larger mean slope."""
    tau_max_rad_s: float = 1.0 / T_CTRL
    pid_integral_ratio: float = 7.56
    """Gain crossover over integral corner, ``ω_c/(ki/kp)``, of the linear PID."""
    nli_integral_ratio: float = 33.0
    """Gain crossover over integral corner of the NLI-PID."""
    aw_tracking_ratio: float = 0.5
    """Back-calculation tracking time over integral time, ``T_t/T_i`` (``k_aw = 1/T_t``)."""
    aw_gain: float | None = None
    """A fixed back-calculation gain (1/s) for both designs instead of ``aw_tracking_ratio``."""
    reading_period_s: float = reading_period_s(1500.0)
    """Time between the position readings the controller acts on (one per 180° of crank: 20 ms
    at 1500 rpm); replays set it from their engine speed."""
    T: float = T_CTRL

    def __post_init__(self) -> None:
        # 0 dB or less admits a loop at or past instability; an infinite margin admits no gain.
        if not all(math.isfinite(g) and g > 0.0 for g in (self.pid_gm_min_db, self.nli_gm_min_db)):
            raise UsageError("tuning gain margins must be positive, finite decibels")
        if not (self.pid_pm_min_deg > 0.0 and self.nli_pm_min_deg > 0.0):
            raise UsageError("tuning phase margins must be positive degrees")
        if not (self.pid_integral_ratio > 1.0 and self.nli_integral_ratio > 1.0):
            raise UsageError("tuning integral ratios must exceed 1 (integral corner below crossover)")
        if not self.tau_max_rad_s > 0.0:
            raise UsageError("tuning tau_max_rad_s must be positive")
        if not self.aw_tracking_ratio > 0.0:
            raise UsageError("tuning aw_tracking_ratio must be positive")
        if self.aw_gain is not None and self.aw_gain < 0.0:
            raise UsageError("tuning aw_gain must be >= 0")
        if self.tau_max_rad_s * self.T > 2.0:
            raise UsageError("tuning tau_max_rad_s above 2/T makes the Tustin filter ring")
        if not (math.isfinite(self.reading_period_s) and self.reading_period_s >= 0.0):
            raise UsageError("tuning reading_period_s must be a finite time >= 0")

    def targets(self, controller: str) -> tuple[float, float, float]:
        """``controller``'s gain margin (dB), phase margin (deg) and integral ratio.

        Parameters
        ----------
        controller : {"pid", "nli_pid"}
            The design.

        Returns
        -------
        (float, float, float)
            Least gain margin (dB), least phase margin (deg), ``ω_c/(ki/kp)``.

        Raises
        ------
        vctlog.UsageError
            For a name not in :data:`CONTROLLERS` (``"PID"`` too: no design is a default).
        """
        if controller == "pid":
            return self.pid_gm_min_db, self.pid_pm_min_deg, self.pid_integral_ratio
        if controller == "nli_pid":
            return self.nli_gm_min_db, self.nli_pm_min_deg, self.nli_integral_ratio
        raise UsageError(f"controller must be one of {CONTROLLERS}, not {controller!r}")

    def loop_delay_s(self, model: ActuatorModel) -> float:
        """The loop's delay (s) on ``model``: its transport delay, half a tick of hold, and the
        mean age of the reading (half the reading period).

        Parameters
        ----------
        model : ActuatorModel
            The model designed on.

        Returns
        -------
        float
            ``model.td_s + T/2 + reading_period_s/2`` (s).
        """
        return model.td_s + 0.5 * self.T + 0.5 * self.reading_period_s


@dataclass(frozen=True)
class TunedController:
    """A controller design on one model: its gains, the plant it was analysed on, its margins.

    ``controller`` ``pid`` or ``nli_pid``; ``model`` the identified model it is for (the NLI-PID
    inverts its map); ``plant`` the linearised plant with the loop's delay the design is for;
    ``u_op`` the linearisation duty (NaN for the NLI-PID); ``margins`` with the exact delay,
    ``margins_pade`` with the Padé approximant, ``margins_sampled`` of the discrete loop on the
    model as replays sample it, the readings taken at the ticks.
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
        # Without a back-calculation gain the inversion holds its integrator while saturated.
        return NLIPID(self.gains, self.model.f, self.model.T, hold_integral=self.gains.aw_gain == 0.0)


def operating_duty(model: ActuatorModel, settings: TuningSettings = TuningSettings()) -> float:
    """The linear PID's linearisation duty: halfway from ``u0`` to the limit on the branch of
    larger mean slope (see the module docstring), or the settings' ``u_op``."""
    if settings.u_op is not None:
        return float(settings.u_op)
    f = model.f
    up = float(f(f.u_hi)) / (f.u_hi - f.u0) if f.u_hi > f.u0 else 0.0
    down = -float(f(f.u_lo)) / (f.u0 - f.u_lo) if f.u0 > f.u_lo else 0.0
    return 0.5 * (f.u0 + f.u_hi) if up >= down else 0.5 * (f.u0 + f.u_lo)


def _design_plant(controller: ControllerKind, model: ActuatorModel,
                  settings: TuningSettings) -> tuple[float, LinearisedPlant]:
    """The linearisation duty (NaN for the NLI-PID) and the model's own linearised plant there."""
    if controller == "pid":
        u_op = operating_duty(model, settings)
        return u_op, model.linearise(u_op)
    if controller == "nli_pid":
        return float("nan"), inverted_plant(model)
    raise UsageError(f"controller must be one of {CONTROLLERS}, not {controller!r}")


def _analysed(controller: ControllerKind, model: ActuatorModel, gains: PIDGains, u_op: float,
              own: LinearisedPlant, settings: TuningSettings, margins: Margins | None = None) -> TunedController:
    """The design of ``gains`` on the model's plant ``own``: margins with the loop's delay
    (``margins`` for the exact delay when already known), sampled on ``own`` itself."""
    plant = dataclasses.replace(own, td_s=settings.loop_delay_s(model))
    return TunedController(
        controller=controller, gains=gains, model=model, plant=plant, u_op=u_op,
        margins=margins if margins is not None else loop_margins(gains, plant, "exact", settings.T),
        margins_pade=loop_margins(gains, plant, "pade", settings.T),
        margins_sampled=loop_margins(gains, own, "sampled", settings.T),
    )


def analyse(controller: ControllerKind, model: ActuatorModel, gains: PIDGains,
            settings: TuningSettings = TuningSettings()) -> TunedController:
    """The margins of fixed ``gains`` on ``model`` (for a user's own gains, or a design)."""
    u_op, plant = _design_plant(controller, model, settings)
    return _analysed(controller, model, gains, u_op, plant, settings)


def tune(controller: ControllerKind, model: ActuatorModel,
         settings: TuningSettings = TuningSettings()) -> TunedController:
    """The fastest ``controller`` on ``model`` that meets the settings' margins (exact delay).

    Raises ValueError when no gains meet them (a plant without gain at ``u_op``).
    """
    u_op, own = _design_plant(controller, model, settings)
    gm, pm, ratio = settings.targets(controller)
    plant = dataclasses.replace(own, td_s=settings.loop_delay_s(model))
    gains, margins = _fastest(plant, gm, pm, ratio, settings)
    if controller == "nli_pid" and settings.aw_gain is None:
        gains = dataclasses.replace(gains, aw_gain=0.0)
    return _analysed(controller, model, gains, u_op, own, settings, margins)


def fastest_gains(plant: LinearisedPlant, gm_min_db: float, pm_min_deg: float, integral_ratio: float,
                  settings: TuningSettings = TuningSettings()) -> PIDGains:
    """PID gains of the largest gain crossover ``ω_c`` on ``plant`` with GM ≥ ``gm_min_db`` and
    PM ≥ ``pm_min_deg`` (exact delay), the integral corner at ``ki/kp = ω_c/integral_ratio``.

    The corner depends on the crossover it sets, so the design iterates: shape and scale for a
    corner, the corner from the crossover found, until it moves by less than 0.5 %. When it has
    not after 20 rounds but came back (within 0.5 %) to an earlier round's corner, the rounds
    cycle between grid shapes: the cycle's round with the highest crossover is taken (each
    round's design meets the margins).
    """
    return _fastest(plant, gm_min_db, pm_min_deg, integral_ratio, settings)[0]


def _fastest(plant: LinearisedPlant, gm_min_db: float, pm_min_deg: float, integral_ratio: float,
             settings: TuningSettings) -> tuple[PIDGains, Margins]:
    """:func:`fastest_gains` and the gains' margins (exact delay), which its last check computed."""
    if not plant.gain > 0.0:
        raise ValueError(f"the plant has no gain to design on (K = {plant.gain})")
    rounds: list[tuple[float, float, float, float, Margins]] = []  # (wi, k, td, tau, margins)
    wi = 0.0
    for _ in range(20):
        shape = _best_shape(plant, wi, gm_min_db, pm_min_deg, settings)
        if shape is None:
            raise ValueError(f"no PID shape reaches GM >= {gm_min_db} dB and PM >= {pm_min_deg} deg")
        td, tau = shape
        k, margins = _largest_scale(PIDGains(1.0, wi, td, tau, 0.0), plant, gm_min_db, pm_min_deg, settings.T)
        rounds.append((wi, k, td, tau, margins))
        wi_next = margins.wgc_rad_s / integral_ratio
        if abs(wi_next - wi) <= 5e-3 * wi_next:
            break
        wi = wi_next
    else:
        # Two grid shapes can each move the corner to where the other is best: the rounds then
        # cycle, back (within 0.5 %) to an earlier round's corner. Every round's design meets
        # the margins, its corner within the cycle's spread of ω_c/r: the cycle's fastest is taken.
        cycle = [i for i, r in enumerate(rounds[:-1]) if abs(wi_next - r[0]) <= 5e-3 * wi_next]
        if not cycle:
            raise ValueError("the PID design did not settle on an integral corner")
        wi, k, td, tau, margins = max(rounds[cycle[-1]:], key=lambda r: r[4].wgc_rad_s)
    kp, ki, kd = k, k * wi, k * td
    aw = settings.aw_gain if settings.aw_gain is not None else ki / (kp * settings.aw_tracking_ratio)
    # The margins of the last scaling are these gains' (the anti-windup gain does not enter them).
    return PIDGains(float(kp), float(ki), float(kd), float(tau), float(aw)), margins


def _shape_grid(plant: LinearisedPlant, settings: TuningSettings) -> np.ndarray:
    """Candidate derivative shapes ``(kd/kp [s], τ [rad/s])``, rows, scaled to the plant's
    time ``θ = td + M``; no derivative at all among them."""
    theta = plant.td_s + plant.M
    td = _log_grid(0.03, 1.5, 12) * theta
    tau = np.unique(np.minimum(_log_grid(3.0, 30.0, 5) / theta, settings.tau_max_rad_s))
    g = np.array(np.meshgrid(td, tau, indexing="ij")).reshape(2, -1).T
    return np.vstack(([0.0, tau[-1]], g))


@lru_cache(maxsize=8)
def _log_grid(lo: float, hi: float, n: int) -> np.ndarray:
    """``np.geomspace(lo, hi, n)``, read-only: the design's grids scale these to each plant."""
    g = np.geomspace(lo, hi, n)
    g.flags.writeable = False
    return g


@dataclass(frozen=True)
class _Scan:
    """A plant on a log grid, for the design's curves: frequencies ``w`` (rad/s), ``s = jω``,
    the plant's response ``p`` and its continuous phase ``p_phase`` (rad); for the shape search
    also the candidate ``shapes`` and their filtered derivatives ``td·s/(s/τ + 1)`` (a row each).
    None of it depends on the integral corner that the design's rounds change."""

    w: np.ndarray
    s: np.ndarray
    p: np.ndarray
    p_phase: np.ndarray
    shapes: np.ndarray | None = None
    derivative: np.ndarray | None = None


@lru_cache(maxsize=64)
def _scan(plant: LinearisedPlant, n: int, settings: TuningSettings | None = None) -> _Scan:
    """``plant`` on ``n`` frequencies from 0.01/θ to 20/θ (θ = td + M); with ``settings`` the shape grid too."""
    theta = plant.td_s + plant.M
    w = _log_grid(0.01, 20.0, n) / theta
    s = 1j * w
    p = plant.frequency_response(w)
    p_phase = np.unwrap(np.angle(p))
    if settings is None:
        scan = _Scan(w, s, p, p_phase)
    else:
        shapes = _shape_grid(plant, settings)
        td, tau = shapes[:, :1], shapes[:, 1:]
        scan = _Scan(w, s, p, p_phase, shapes, td * s / (s / tau + 1.0))
    for a in (scan.w, scan.s, scan.p, scan.p_phase, scan.shapes, scan.derivative):
        if a is not None:
            a.flags.writeable = False  # cached: shared by every design on the plant
    return scan


def _best_shape(plant: LinearisedPlant, wi: float, gm_min_db: float, pm_min_deg: float,
                settings: TuningSettings) -> tuple[float, float] | None:
    """The grid's derivative shape whose admissible crossover is the highest with the integral
    corner ``wi`` (rad/s), or None if none is admissible.

    For a shape (kp = 1) the phase does not depend on the scale: a grid frequency is an
    admissible crossover when the phase there leaves the phase margin, the magnitude there is
    the gain margin above the magnitude at the first phase crossover, and the crossover would
    be the only one (the magnitude below all before it and above all after).
    """
    scan = _scan(plant, 500, settings)
    best_j = _highest_admissible(wi, scan.s, scan.derivative, scan.p, scan.p_phase,
                                 np.radians(-180.0 + pm_min_deg), 10.0 ** (gm_min_db / 20.0))
    if best_j.max() < 0:
        return None
    i = int(np.argmax(best_j))
    return float(scan.shapes[i, 0]), float(scan.shapes[i, 1])


@numba.njit(cache=True, inline="always")
def _tan_at_least(angle):
    """``t`` with ``atan(x) ≥ angle ⇔ x ≥ t`` (rad): ``tan(angle)`` within ±90°, ∓inf beyond."""
    if angle >= 0.5 * np.pi:
        return np.inf
    if angle <= -0.5 * np.pi:
        return -np.inf
    return np.tan(angle)


@numba.njit(cache=True)
def _highest_admissible(wi, s, derivative, p, p_phase, margin_rad, gm_factor):
    """For each shape (row ``i``), the highest grid index admissible as its crossover, −1 if none.

    On the grid ``C = 1 + wi/s + derivative[i]``, ``L = C·p``, and the loop's phase is
    ``atan(Im C/Re C) + p_phase`` (:func:`_loop_phase_deg`), compared with −180° and with
    ``margin_rad`` through tangents (no arctangent per grid point). The first fall under −180°
    is the phase crossover the gain margin is read at; a shape already under −180° at the
    bottom of the grid is conditionally stable: out. Admissible below that crossover: ``|L|``
    not above any earlier value, below every later one, the phase margin kept and ``|L|`` at
    least ``gm_factor`` times its value at the crossover. NaN propagates as through numpy's
    accumulations.
    """
    n_shapes, n = derivative.shape
    a = np.empty(n, dtype=np.complex128)
    below_tan = np.empty(n)
    margin_tan = np.empty(n)
    for j in range(n):
        a[j] = 1.0 + wi / s[j]
        below_tan[j] = _tan_at_least(-np.pi - p_phase[j])
        margin_tan[j] = _tan_at_least(margin_rad - p_phase[j])
    best = np.full(n_shapes, -1, dtype=np.int64)
    mag = np.empty(n)
    lowest = np.empty(n, dtype=np.bool_)
    margin_kept = np.empty(n, dtype=np.bool_)
    for i in range(n_shapes):
        first_pc = -1
        running_min = np.inf
        for j in range(n):
            c = a[j] + derivative[i, j]
            L = c * p[j]
            m = math.sqrt(L.real * L.real + L.imag * L.imag)  # |L| on a moderate range: no hypot needed
            tan_c = c.imag / c.real
            mag[j] = m
            if math.isnan(m) or m < running_min:
                running_min = m
            lowest[j] = m <= running_min
            margin_kept[j] = tan_c >= margin_tan[j]
            if first_pc < 0 and not tan_c >= below_tan[j]:
                first_pc = j
        if first_pc == 0:
            continue
        if first_pc < 0:
            first_pc = n - 1
        floor = mag[first_pc] * gm_factor
        after = 0.0
        for j in range(n - 1, -1, -1):
            m = mag[j]
            if j < first_pc and lowest[j] and after < m and margin_kept[j] and m >= floor:
                best[i] = j
                break
            if math.isnan(m) or m > after:
                after = m
    return best


def _loop_phase_deg(c: np.ndarray, p_phase: np.ndarray) -> np.ndarray:
    """Phase (deg) of ``C·P`` along the frequency axis (``c`` a PID with kp = 1 on the plant's
    grid), continuous from the bottom of the grid, where it lies within ±180° of −180° (a
    type-2 loop starts near −180°).

    ``arg C`` needs no unwrapping: the integral term is imaginary and the filtered derivative's
    real part is non-negative, so ``Re C ≥ 1`` and ``arg C = atan(Im C/Re C) ∈ (−90°, 90°)``.
    The plant's continuous phase ``p_phase`` (rad) starts just below −90° (a positive gain, the
    integrator, a lag at a hundredth of the plant's corner), so the sum starts in (−180°, 0°).
    """
    return np.degrees(np.arctan(c.imag / c.real) + p_phase)


def _largest_scale(unit: PIDGains, plant: LinearisedPlant, gm_min_db: float, pm_min_deg: float,
                   T: float) -> tuple[float, Margins]:
    """The largest ``kp`` scaling ``unit`` (kp = 1) that meets both margins (exact delay), and
    the margins it has."""
    gm1 = worst_gain_margin_db(unit, plant, "exact", T)
    k_gm = 10.0 ** ((gm1 - gm_min_db) / 20.0) if np.isfinite(gm1) else np.inf

    unit_loop = loop_parameters(unit, plant, "exact", T)

    # The phase margin a crossover at w would have rises from ~0 at low frequency to a peak and
    # falls to 0 at the first phase crossover: put the crossover where, past the peak, it
    # meets the limit.
    scan = _scan(plant, 2000)
    w = scan.w
    pm_curve = 180.0 + _loop_phase_deg(unit.response(scan.s), scan.p_phase)
    under = np.flatnonzero(pm_curve < 0.0)
    end = int(under[0]) if under.size else len(w)
    peak = int(np.argmax(pm_curve[:end]))
    after = np.flatnonzero(pm_curve[peak:end] < pm_min_deg)
    if after.size:
        if after[0] == 0:
            raise ValueError("the PID shape's phase margin stays below the limit at every crossover")
        j = peak + int(after[0])
        w_star = crossing(unit_loop, PHASE_DEG, w[j - 1], w[j], pm_min_deg, xtol=1e-10, rtol=4 * EPS)
        k_pm = 1.0 / abs(loop_at(unit_loop, w_star))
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
