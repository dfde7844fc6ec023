"""The bench loop on the simplified model, compiled: what replays spend their time in.

:func:`vctlog.sim.bench.run_loop` with a :class:`~vctlog.sim.bench.SimplifiedPlant` and one of
the controllers vctlog replays — the PID (11) (:class:`vctlog.control.pid.PID`), the PID with
nonlinear inversion (:class:`vctlog.control.inversion.NLIPID`), the bench PI
(:class:`vctlog.sim.bench.BenchPI`) — as one numba kernel. Per tick it takes the latest
crank-event reading (noise and quantisation of the bench's sensor), runs the controller's law
and steps (9) with the valve's delay and the end stops, then interpolates the true phase at the
tick's crank events: the Python objects' operations in the same order on the same doubles, so
the numbers are theirs (the tests hold the two to each other). Which crank events fall in each
tick and the noise in degrees are worked out before the loop. Other plants and controllers have
no compiled form (:func:`loop_law` gives None): they run in the Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from vctlog.control.inversion import NLIPID
from vctlog.control.pid import PID, DiscretePID
from vctlog.model import StaticMap
from vctlog.sim.bench import TICK_S, BenchPI, LoopRecord, SensorSpec, SimplifiedPlant
from vctlog.sim.engine import EngineProfile

PID_LAW = 0
"""(11) on the duty: ``kp, T·ki, derivative pole, derivative gain, T·k_aw, duty_min, duty_max``."""
NLI_LAW = 1
"""(11) on a velocity command, then ``f⁻¹``: the PID's coefficients, the map's seven, ``v_min, v_max``."""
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
                        + _map_coefficients(f) + list(controller.reach))
        return LoopLaw(NLI_LAW, np.array(coefficients), v0)
    if isinstance(controller, BenchPI):
        return bench_law(controller.kp, controller.ki, controller.k_aw, controller.T, duty0)
    return None


def model_loop(plant: SimplifiedPlant, law: LoopLaw, reference_deg: np.ndarray, profile: EngineProfile,
               event_t: np.ndarray, sensor: SensorSpec, noise: np.ndarray, *, duty0: float) -> LoopRecord:
    """:func:`vctlog.sim.bench.run_loop` of ``law`` on ``plant``, compiled: the same arguments
    (the controller as its :class:`LoopLaw`) and the same record. ``plant`` gives the model,
    the end stop, the delay and the starting position; it is not advanced itself."""
    n = len(profile.t_s)
    delay_ticks = plant.transport_delay_s / TICK_S
    n_whole = int(np.floor(delay_ticks + 1e-9))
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
          model.T, float(plant.travel_deg), float(plant.position()), n_whole, float(duty0),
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
def _loop(kind, c, integral0, fm, pole, T, travel, y0, n_whole, duty0, refs, t_ticks, ev_t, bounds,
          noise_deg, q, duty, valve, position, velocity, ev_true):
    """The loop of :func:`model_loop`; fills ``duty``, ``valve``, ``position``, ``velocity``
    (per tick) and ``ev_true`` (per crank event)."""
    i = integral0
    d = 0.0
    e_prev = 0.0
    first = True
    y = y0
    v = 0.0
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
                i += c[4] * (min(max(raw, v_min), v_max) - raw)
        duty[k] = u
        u_valve = duty[k - n_whole] if k >= n_whole else duty0
        valve[k] = u_valve
        position[k] = y
        velocity[k] = v
        v = pole * v + (1.0 - pole) * _map(fm, u_valve)
        y1 = y + T * v
        if y1 <= 0.0 or y1 >= travel:
            y1 = min(max(y1, 0.0), travel)
            v = 0.0
        for jj in range(bounds[k], bounds[k + 1]):
            ev_true[jj] = y + (ev_t[jj] - t_ticks[k]) / T * (y1 - y)
        y = y1
