"""The engine bench around an actuator: references, the bench's PI, crank-angle sampling.

The bench controller runs every 10 ms on the latest crank-event reading (the cam sensor is read
only once per 180° of crank), and its duty reaches the valve after the transport delay. The
plant is pluggable — the physical phaser (1)–(6) or the paper's simplified model (7)–(8) — and so
is the controller, so that later replays can drive the physical simulator with their own PIDs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from vctlog.model import ActuatorModel, interval_weights
from vctlog.sim.engine import EngineProfile
from vctlog.sim.physics import Conditions, PhaserParams, advance, initial_state
from vctlog.sim.truth import DT_TRUTH

TICK_S = 0.01
"""The bench controller's task period (s)."""

FINE_PER_TICK = 10
"""Phase samples per tick kept for the truth (1 ms apart)."""


@dataclass(frozen=True)
class SensorSpec:
    """Cam-timing sensor: white noise (deg, 1σ) on the reading, then quantisation (deg)."""

    noise_deg: float = 0.2
    quant_deg: float = 0.1

    def read(self, true_deg: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return np.round((true_deg + self.noise_deg * noise) / self.quant_deg) * self.quant_deg


class Controller(Protocol):
    """A 10 ms position controller: duty from the reference and the latest reading."""

    def reset(self, duty0: float) -> None: ...

    def update(self, reference_deg: float, measured_deg: float) -> float: ...


@dataclass
class BenchPI:
    """The bench's detuned PI with back-calculation anti-windup (paper §3).

    ``duty = sat(kp·e + I)``, ``I += T·(ki·e + k_aw·(duty − (kp·e + I)))``, ``e = r − y`` (deg).
    The gains are low on purpose: the loop's crossover stays below ~20 rad/s so the test
    excites the actuator in the band the model is for, and the integrator finds the null duty.
    """

    kp: float = 0.020
    """Proportional gain (duty per deg)."""
    ki: float = 0.040
    """Integral gain (duty per deg·s)."""
    k_aw: float = 4.0
    """Anti-windup back-calculation gain (1/s)."""
    T: float = TICK_S
    _i: float = 0.5

    def reset(self, duty0: float) -> None:
        self._i = duty0

    def update(self, reference_deg: float, measured_deg: float) -> float:
        e = reference_deg - measured_deg
        raw = self.kp * e + self._i
        duty = min(max(raw, 0.0), 1.0)
        self._i += self.T * (self.ki * e + self.k_aw * (duty - raw))
        return duty


class Plant(Protocol):
    """One actuator's dynamics between two controller ticks of an :class:`EngineProfile`."""

    transport_delay_s: float

    def position(self) -> float: ...

    def velocity(self) -> float: ...

    def advance(self, k: int, u_before: float, u_after: float, t_switch: float,
                event_t: np.ndarray, out: np.ndarray) -> None:
        """Move from tick ``k`` to ``k+1`` (valve command ``u_before`` until ``t_switch``, then
        ``u_after``) and write the true phase at the crank events ``event_t`` of that interval
        into ``out``."""
        ...

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        """True position (deg) and velocity (deg/s) at every tick run so far."""
        ...


class PhysicalPlant:
    """The phaser of :mod:`vctlog.sim.physics` at the engine's conditions."""

    def __init__(self, params: PhaserParams, profile: EngineProfile, y0: float = 0.0):
        self.params = params
        self.transport_delay_s = params.transport_delay_s
        self._pr = params.as_array()
        # Conditions move over seconds: one coefficient set per distinct rounded condition,
        # looked up per tick, instead of recomputing them 100 times a second.
        keys = np.column_stack([np.round(profile.rpm, 0), np.round(profile.oil_temp_c, 1),
                                np.round(profile.coil_temp_c, 1)])
        uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
        conds = [Conditions(*row) for row in uniq]
        self._coeffs = [c.as_array(params) for c in conds]
        self._tick_coeff = inverse.ravel().tolist()
        self._t0 = profile.t_s.tolist()
        self._crank0 = profile.crank_deg.tolist()
        self._rate = profile.crank_rate_deg_s.tolist()
        self._s = initial_state(y0, params, conds[self._tick_coeff[0]])
        self._y0 = y0
        self._rpm = profile.rpm
        self._fine = np.empty((len(profile.t_s), FINE_PER_TICK))

    def position(self) -> float:
        return float(self._s[0])

    def velocity(self) -> float:
        return float(self._s[1])

    def advance(self, k, u_before, u_after, t_switch, event_t, out):
        t0 = self._t0[k]
        advance(self._s, t0, t0 + TICK_S, u_before, u_after, t_switch, self._crank0[k],
                self._rate[k], self._pr, self._coeffs[self._tick_coeff[k]], DT_TRUTH, event_t, out,
                self._fine[k])

    def truth(self):
        """The mean motion at each tick: position and velocity averaged over one firing period
        centred on the tick. The cam-torque pulsation shakes the vane at firing frequency; the
        model (8) — and any velocity estimate from once-per-firing readings — is about the
        motion underneath it, so that is what results are scored against."""
        t_ticks = np.asarray(self._t0)
        n = len(t_ticks)
        t_fine = np.concatenate([[t_ticks[0]], (t_ticks[:, None] + TICK_S * np.arange(1, FINE_PER_TICK + 1)
                                                / FINE_PER_TICK).ravel()])
        y_fine = np.concatenate([[self._y0], self._fine.ravel()])
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (y_fine[1:] + y_fine[:-1]) * np.diff(t_fine))])
        half = 0.5 * 180.0 / (6.0 * self._rpm[:n])
        lo = np.clip(t_ticks - half, t_fine[0], t_fine[-1])
        hi = np.clip(t_ticks + half, t_fine[0], t_fine[-1])
        span = hi - lo
        position = (np.interp(hi, t_fine, integral) - np.interp(lo, t_fine, integral)) / span
        velocity = (np.interp(hi, t_fine, y_fine) - np.interp(lo, t_fine, y_fine)) / span
        return position, velocity


class SimplifiedPlant:
    """The paper's simplified model (7)–(8) itself, sampled exactly (:mod:`vctlog.model`), with
    end stops.

    The loop is handed the model's delay ``td·T``: over the interval after tick ``k`` the valve
    holds the duty logged ``td`` ticks earlier, and the velocity at the next tick is
    ``v[k+1] = α·v[k] + (1 − α)·f(u[k − td])``. Position moves by the trapezoid; a crank event
    between the ticks sees it with the velocity moving linearly
    (:func:`vctlog.model.interval_weights`). At a stop the vane halts (velocity 0); such
    stretches are not the model and fits leave them out.
    """

    def __init__(self, model: ActuatorModel, travel_deg: float, profile: EngineProfile, y0: float = 0.0):
        self.model = model
        self.travel_deg = travel_deg
        self.transport_delay_s = model.td_s
        self._t0 = profile.t_s
        self._y = y0
        self._v = 0.0
        self._ys: list[float] = []
        self._vs: list[float] = []

    def position(self) -> float:
        return self._y

    def velocity(self) -> float:
        return self._v

    def truth(self):
        """The model's own state at each tick."""
        return np.array(self._ys), np.array(self._vs)

    def advance(self, k, u_before, u_after, t_switch, event_t, out):
        self._ys.append(self._y)
        self._vs.append(self._v)
        T = self.model.T
        v0, y0 = self._v, self._y
        v1 = self.model.step_velocity(v0, u_after)
        c_prev, c_next = interval_weights((event_t - self._t0[k]) / T)
        out[:] = np.clip(y0 + T * (c_prev * v0 + c_next * v1), 0.0, self.travel_deg)
        y1 = y0 + 0.5 * T * (v0 + v1)
        if y1 <= 0.0 or y1 >= self.travel_deg:
            y1 = min(max(y1, 0.0), self.travel_deg)
            v1 = 0.0
        self._y, self._v = y1, v1


@dataclass(frozen=True)
class LoopRecord:
    """What a closed-loop run produced, on the 10 ms ticks and at the crank events.

    ``duty`` is the controller's output at each tick (what the bench logs); ``valve_duty``
    what the valve saw over the tick after the delay; ``position_deg``/``velocity_deg_s`` the
    true state at each tick (:meth:`Plant.truth`); ``event_true_deg`` the true phase at each crank
    event and ``reading_deg`` the sensor's reading of it.
    """

    reference_deg: np.ndarray
    duty: np.ndarray
    valve_duty: np.ndarray
    position_deg: np.ndarray
    velocity_deg_s: np.ndarray
    event_true_deg: np.ndarray
    reading_deg: np.ndarray


def run_loop(
    plant: Plant,
    controller: Controller,
    reference_deg: np.ndarray,
    profile: EngineProfile,
    event_t: np.ndarray,
    sensor: SensorSpec,
    noise: np.ndarray,
    *,
    duty0: float = 0.5,
    progress=None,
) -> LoopRecord:
    """Run ``controller`` against ``plant`` on the ticks of ``profile``.

    At tick k the controller sees the latest reading taken at or before ``t_k`` and its duty
    is logged at ``t_k``; the valve gets it ``plant.transport_delay_s`` later, so within a
    tick interval the valve command switches once, at ``t_k + frac`` where the delay is
    ``n + frac`` ticks.
    """
    n = len(profile.t_s)
    delay_ticks = plant.transport_delay_s / TICK_S
    n_whole = int(np.floor(delay_ticks + 1e-9))
    frac = (delay_ticks - n_whole) * TICK_S
    duty = np.empty(n)
    valve = np.empty(n)
    ev_true = np.full(len(event_t), np.nan)
    bounds = np.searchsorted(event_t, profile.t_s, side="right")
    bounds = np.append(bounds, np.searchsorted(event_t, profile.t_s[-1] + TICK_S, side="right")).tolist()
    noise_deg = (sensor.noise_deg * noise).tolist()
    q = sensor.quant_deg
    t_ticks = profile.t_s.tolist()
    refs = np.asarray(reference_deg, dtype=float).tolist()
    controller.reset(duty0)
    latest = plant.position()
    for k in range(n):
        j = bounds[k]
        if j > 0:
            latest = round((ev_true[j - 1] + noise_deg[j - 1]) / q) * q
        u = controller.update(refs[k], latest)
        duty[k] = u
        u_before = duty[k - n_whole - 1] if k - n_whole - 1 >= 0 else duty0
        u_after = duty[k - n_whole] if k - n_whole >= 0 else duty0
        valve[k] = u_after
        j1 = bounds[k + 1]
        plant.advance(k, u_before, u_after, t_ticks[k] + frac, event_t[j:j1], ev_true[j:j1])
        if progress is not None and k % 1000 == 999:
            progress(1000)
    if progress is not None:
        progress(n % 1000)
    pos, vel = plant.truth()
    return LoopRecord(np.asarray(reference_deg, dtype=float), duty, valve, pos, vel, ev_true,
                      sensor.read(ev_true, noise))


def step_references(n: int, *, travel_deg: float, rng: np.random.Generator, hold_ticks: int = 200,
                    park_probability: float = 0.1) -> np.ndarray:
    """Random 2 s steps (paper §3): a new level every ``hold_ticks`` ticks, uniform over the
    travel less 5° at each end; now and then the park position (the stop at 0), as a bench
    test sequence returns there."""
    levels = rng.uniform(5.0, travel_deg - 5.0, n // hold_ticks + 1)
    park = rng.random(len(levels)) < park_probability
    levels[park] = -1.0  # below the stop: the loop pushes the vane onto it
    levels[0] = min(levels[0], 0.5 * travel_deg) if not park[0] else -1.0
    return np.repeat(levels, hold_ticks)[:n]
