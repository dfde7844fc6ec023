"""The engine around the actuators: speed profile, crank events, oil and coil temperatures."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CRANK_EVENT_DEG = 180.0
"""A four-cylinder engine fires — and the cam sensor is read — every 180° of crank."""


@dataclass(frozen=True)
class EngineProfile:
    """Operating conditions on the controller's 10 ms clock.

    ``t_s`` tick times (s), ``rpm`` engine speed, ``crank_deg`` cumulative crank angle at each
    tick, ``oil_temp_c`` and ``coil_temp_c`` (°C), ``map_kpa`` manifold pressure.
    """

    t_s: np.ndarray
    rpm: np.ndarray
    crank_deg: np.ndarray
    oil_temp_c: np.ndarray
    coil_temp_c: np.ndarray
    map_kpa: np.ndarray

    @property
    def crank_rate_deg_s(self) -> np.ndarray:
        """Crank speed over each tick interval (deg/s), constant within the interval."""
        return self.rpm * 6.0

    def crank_events(self, first_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Times (s) and cumulative angles (deg) of every 180° crank event after the first tick.

        The crank turns at a constant rate within each tick, so an event's time is exact to
        that piecewise-linear angle."""
        last = self.crank_deg[-1]
        k0 = int(np.floor((self.crank_deg[0] - first_deg) / CRANK_EVENT_DEG)) + 1
        angles = first_deg + CRANK_EVENT_DEG * np.arange(k0, int(np.floor((last - first_deg) / CRANK_EVENT_DEG)) + 1)
        i = np.searchsorted(self.crank_deg, angles, side="right") - 1
        i = np.clip(i, 0, len(self.t_s) - 1)
        times = self.t_s[i] + (angles - self.crank_deg[i]) / self.crank_rate_deg_s[i]
        return times, angles


COIL_ABOVE_OIL_K = 15.0
"""The valve solenoid sits this far above the oil around it (self-heating at typical duty)."""


def engine_profile(
    duration_s: float,
    *,
    dt: float,
    rng: np.random.Generator,
    rpm: float | tuple[float, float],
    oil_temp_c: float | tuple[float, float],
) -> EngineProfile:
    """Conditions for a test of ``duration_s``.

    ``rpm``: a constant speed (with a small bounded wander, as a bench's speed control holds
    it), or ``(start, end)`` for a linear sweep. ``oil_temp_c``: a constant (hot soak, ±0.5 °C
    wander), or ``(start, end)`` for a warm-up that approaches ``end`` exponentially with a time
    constant of a third of the test, as an engine's oil does under steady load.
    """
    t = np.arange(int(round(duration_s / dt))) * dt
    n = len(t)
    if isinstance(rpm, tuple):
        speed = np.linspace(rpm[0], rpm[1], n)
    else:
        wander = np.cumsum(rng.normal(0.0, 0.4, n))
        wander -= np.linspace(wander[0], wander[-1], n)  # bounded: a bridge, not a drift
        speed = rpm + np.clip(wander, -20.0, 20.0)
    if isinstance(oil_temp_c, tuple):
        start, end = oil_temp_c
        oil = end - (end - start) * np.exp(-t / (duration_s / 3.0))
    else:
        oil = oil_temp_c + 0.5 * np.sin(2 * np.pi * t / max(duration_s, 1.0))
    crank = np.concatenate([[0.0], np.cumsum(speed[:-1] * 6.0 * dt)])
    map_kpa = 45.0 + 0.01 * (speed - 1500.0) + rng.normal(0.0, 0.3, n)
    return EngineProfile(
        t_s=t,
        rpm=speed,
        crank_deg=crank,
        oil_temp_c=oil,
        coil_temp_c=oil + COIL_ABOVE_OIL_K,
        map_kpa=map_kpa,
    )
