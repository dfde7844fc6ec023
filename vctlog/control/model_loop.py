"""The bench loop on an identified model, compiled: what replays spend their time in.

The model (7)–(8) runs sampled the way the fits table means it: the duty ``u[k]`` the controller
computes at tick ``t_k`` is held until the next tick and reaches the valve ``td = n·T`` later;
``v[k]`` is the velocity **at** ``t_k``, so over the tick from ``t_k`` the velocity relaxes exactly
(zero-order hold of the map) towards ``f`` of the duty the valve holds then,
``v[k+1] = α·v[k] + (1 − α)·f(u[k − n])`` with ``α = exp(−T/M)``; position is the trapezoid
``y[k+1] = y[k] + T·(v[k] + v[k+1])/2`` of a velocity moving linearly across the tick, and a crank
event inside the tick sees that position at its own time. At an end stop the vane halts
(velocity 0): such stretches are not (8), and fits leave them out. :func:`plant_step` is that
step, the one place it is written.

:func:`vctlog.sim.bench.run_loop` drives :class:`ModelPhaser` (the model as a bench plant) with
any controller; :func:`model_loop` is the same loop as one numba kernel for the controllers
vctlog replays — the PID (11) (:class:`vctlog.control.pid.PID`), the PID with nonlinear
inversion (:class:`vctlog.control.inversion.NLIPID`), the bench PI
(:class:`vctlog.sim.bench.BenchPI`) — with the Python objects' operations in the same order on
the same doubles, so the numbers are theirs (the tests hold the two to each other). Per tick it
takes the latest crank-event reading (noise and quantisation of the bench's sensor), runs the
controller's law and steps the model. Which crank events fall in each tick and the noise in
degrees are worked out before the loop. Other controllers have no compiled form
(:func:`loop_law` gives None): they run in the Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from vctlog.control.inversion import NLIPID
from vctlog.control.pid import PID, DiscretePID
from vctlog.model import ActuatorModel, StaticMap
from vctlog.sim.bench import TICK_S, BenchPI, LoopRecord, SensorSpec
from vctlog.sim.engine import EngineProfile

PID_LAW = 0
"""(11) on the duty: ``kp, T·ki, derivative pole, derivative gain, T·k_aw, duty_min, duty_max``."""
NLI_LAW = 1
"""(11) on a velocity command, then ``f⁻¹``: the PID's coefficients, the map's seven, ``v_min, v_max``,
and 1 when the integrator holds while saturated (0: back-calculation)."""
BENCH_LAW = 2
"""The bench PI: ``kp, ki, k_aw, T``."""


@dataclass(frozen=True)
class LoopLaw:
    """A controller as the kernel runs it: ``kind`` (:data:`PID_LAW`, :data:`NLI_LAW` or
    :data:`BENCH_LAW`), its ``coefficients`` in that kind's order, and ``integral0`` the
    integrator's state after the reset (output units: duty, or deg/s for the NLI-PID)."""

    kind: int
    coefficients: np.ndarray
    integral0: float


def _pid_coefficients(law: DiscretePID, duty_min: float, duty_max: float) -> list[float]:
    g = law.gains
    # T·ki and T·k_aw as DiscretePID forms them, left to right: (T·ki)·e, (T·k_aw)·(sat − raw).
    return [g.kp, law.T * g.ki, law.derivative_pole, law.derivative_gain, law.T * g.aw_gain,
            duty_min, duty_max]


def _map_coefficients(f: StaticMap) -> list[float]:
    return [f.u0, f.a1, f.a2, f.b1, f.b2, f.u_lo, f.u_hi]


def bench_law(kp: float, ki: float, k_aw: float, T: float, integral0: float) -> LoopLaw:
    """The bench PI (:class:`vctlog.sim.bench.BenchPI`) with its integrator at ``integral0`` (duty)."""
    return LoopLaw(BENCH_LAW, np.array([kp, ki, k_aw, T], dtype=float), float(integral0))


def loop_law(controller: object, duty0: float) -> LoopLaw | None:
    """The compiled form of ``controller`` once reset to ``duty0``, None when it has none."""
    if isinstance(controller, PID):
        return LoopLaw(PID_LAW, np.array(_pid_coefficients(controller.law, controller.duty_min,
                                                           controller.duty_max)), float(duty0))
    if isinstance(controller, NLIPID):
        f = controller.static_map
        # NLIPID.reset: the integrator holds the velocity the (clipped) duty gives on the map.
        v0 = float(f(min(max(duty0, controller.duty_min), controller.duty_max)))
        coefficients = (_pid_coefficients(controller.law, controller.duty_min, controller.duty_max)
                        + _map_coefficients(f) + list(controller.reach) + [float(controller.hold_integral)])
        return LoopLaw(NLI_LAW, np.array(coefficients), v0)
    if isinstance(controller, BenchPI):
        return bench_law(controller.kp, controller.ki, controller.k_aw, controller.T, duty0)
    return None


class ModelPhaser:
    """An identified model with end stops at 0 and ``travel_deg`` (deg) as a bench plant
    (:class:`vctlog.sim.bench.Plant`), stepped by :func:`plant_step`; it starts at rest at
    ``y0`` (deg). The valve gets the duty ``td_steps`` whole ticks after the controller."""

    def __init__(self, model: ActuatorModel, travel_deg: float, profile: EngineProfile, y0: float = 0.0):
        self.model = model
        self.travel_deg = float(travel_deg)
        self.transport_delay_s = model.td_steps * model.T
        self._map = np.array(_map_coefficients(model.f))
        self._alpha = model.pole
        self._t0 = profile.t_s
        self._state = np.array([float(y0), 0.0])
        self._ys: list[float] = []
        self._vs: list[float] = []

    def position(self) -> float:
        return float(self._state[0])

    def velocity(self) -> float:
        return float(self._state[1])

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        """The model's own position (deg) and velocity (deg/s) at each tick."""
        return np.array(self._ys), np.array(self._vs)

    def advance(self, k, u_before, u_after, t_switch, event_t, out):
        # The delay is whole ticks: the valve holds u_after over the whole interval.
        self._ys.append(float(self._state[0]))
        self._vs.append(float(self._state[1]))
        plant_step(self._state, self._map, self._alpha, self.model.T, self.travel_deg, float(u_after),
                   float(self._t0[k]), np.ascontiguousarray(event_t, dtype=float), 0, len(out), out)


def model_loop(plant: ModelPhaser, law: LoopLaw, reference_deg: np.ndarray, profile: EngineProfile,
               event_t: np.ndarray, sensor: SensorSpec, noise: np.ndarray, *, duty0: float) -> LoopRecord:
    """:func:`vctlog.sim.bench.run_loop` of ``law`` on ``plant``, compiled: the same arguments
    (the controller as its :class:`LoopLaw`) and the same record. ``plant`` gives the model,
    the end stop, the delay and the starting position; it is not advanced itself."""
    n = len(profile.t_s)
    t_ticks = np.ascontiguousarray(profile.t_s, dtype=float)
    event_t = np.ascontiguousarray(event_t, dtype=float)
    bounds = np.searchsorted(event_t, t_ticks, side="right")
    bounds = np.append(bounds, np.searchsorted(event_t, t_ticks[-1] + TICK_S, side="right"))
    noise = np.asarray(noise, dtype=float)
    model = plant.model
    duty, valve = np.empty(n), np.empty(n)
    position, velocity = np.empty(n), np.empty(n)
    ev_true = np.full(len(event_t), np.nan)
    _loop(law.kind, law.coefficients, law.integral0, np.array(_map_coefficients(model.f)), model.pole,
          model.T, plant.travel_deg, plant.position(), model.td_steps, float(duty0),
          np.ascontiguousarray(reference_deg, dtype=float), t_ticks, event_t, bounds,
          sensor.noise_deg * noise, float(sensor.quant_deg), duty, valve, position, velocity, ev_true)
    return LoopRecord(np.asarray(reference_deg, dtype=float), duty, valve, position, velocity, ev_true,
                      sensor.read(ev_true, noise))


@numba.njit(cache=True, inline="always")
def _map(fm, u):
    """:meth:`StaticMap.__call__` of ``u`` for the coefficients ``fm`` (u0, a1, a2, b1, b2, u_lo, u_hi)."""
    d = min(max(u, fm[5]), fm[6]) - fm[0]
    if d >= 0.0:
        return (fm[1] + fm[2] * d) * d
    return (fm[3] + fm[4] * d) * d


@numba.njit(cache=True, inline="always")
def _inverse(fm, v):
    """:meth:`StaticMap.inverse` of a finite ``v``, as its scalar path computes it."""
    v_lo, v_hi = _map(fm, fm[5]), _map(fm, fm[6])
    v = min(max(v, v_lo), v_hi)
    if v == 0.0:
        return fm[0]
    if v >= v_hi:
        return fm[6]
    if v <= v_lo:
        return fm[5]
    w = abs(v)
    if v >= 0.0:
        s0, c = fm[1], fm[2]
    else:
        s0, c = fm[3], -fm[4]
    den = s0 + np.sqrt(max(s0 * s0 + 4.0 * c * w, 0.0))
    mag = 2.0 * w / den if den > 0.0 else 0.0
    u = fm[0] + mag if v > 0.0 else fm[0] - mag
    return min(max(u, fm[5]), fm[6])


@numba.njit(cache=True)
def plant_step(state, fm, alpha, T, travel, u_valve, t0, event_t, lo, hi, event_out):
    """One tick of the model from ``state = [y, v]`` (deg and deg/s at the tick ``t0``, s; updated
    in place to the next tick's), the valve holding ``u_valve`` (duty) throughout;
    ``event_out[j]`` for ``lo ≤ j < hi`` gets the position at the crank event ``event_t[j]``
    (``t0 < event_t[j] ≤ t0 + T``), on the stroke ``[0, travel]``."""
    y, v = state[0], state[1]
    v1 = alpha * v + (1.0 - alpha) * _map(fm, u_valve)
    for j in range(lo, hi):
        dt = event_t[j] - t0
        event_out[j] = min(max(y + dt * (v + 0.5 * (v1 - v) * dt / T), 0.0), travel)
    y1 = y + 0.5 * T * (v + v1)
    if y1 <= 0.0 or y1 >= travel:
        y1 = min(max(y1, 0.0), travel)
        v1 = 0.0
    state[0] = y1
    state[1] = v1


@numba.njit(cache=True)
def _loop(kind, c, integral0, fm, alpha, T, travel, y0, n_delay, duty0, refs, t_ticks, ev_t, bounds,
          noise_deg, q, duty, valve, position, velocity, ev_true):
    """The loop of :func:`model_loop`; fills ``duty``, ``valve``, ``position``, ``velocity``
    (per tick) and ``ev_true`` (per crank event)."""
    i = integral0
    d = 0.0
    e_prev = 0.0
    first = True
    state = np.array([y0, 0.0])
    latest = y0
    law_map = c[7:14]
    for k in range(len(t_ticks)):
        j = bounds[k]
        if j > 0:
            latest = np.rint((ev_true[j - 1] + noise_deg[j - 1]) / q) * q
        e = refs[k] - latest
        if kind == BENCH_LAW:
            raw = c[0] * e + i
            u = min(max(raw, 0.0), 1.0)
            i += c[3] * (c[1] * e + c[2] * (u - raw))
        else:
            de = 0.0 if first else e - e_prev
            first = False
            e_prev = e
            d = c[2] * d + c[3] * de
            i_before = i
            i += c[1] * e
            raw = c[0] * e + i + d
            if kind == PID_LAW:
                u = min(max(raw, c[5]), c[6])
                i += c[4] * (u - raw)
            else:
                v_min, v_max = c[14], c[15]
                if raw >= v_max:
                    u = c[6]
                elif raw <= v_min:
                    u = c[5]
                else:
                    u = min(max(_inverse(law_map, raw), c[5]), c[6])
                v_sat = min(max(raw, v_min), v_max)
                if c[16] > 0.0 and v_sat != raw:
                    i = i_before
                else:
                    i += c[4] * (v_sat - raw)
        duty[k] = u
        valve[k] = duty[k - n_delay] if k >= n_delay else duty0
        position[k] = state[0]
        velocity[k] = state[1]
        plant_step(state, fm, alpha, T, travel, valve[k], t_ticks[k], ev_t, bounds[k], bounds[k + 1], ev_true)
