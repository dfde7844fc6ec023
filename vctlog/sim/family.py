"""A family of physical phasers: seeded draws around the inlet and exhaust phasers.

The identification is meant to hold on phasers vctlog's own two were not tuned to. A draw
varies what distinguishes real actuators: spool overlap or underlap (and with a wide overlap a
flat map at the null), the leakage across the lands, asymmetric branches (cam drag, assist
spring, valve centre), the transport delay (2–6 ticks), the spool lag (5–25 ms), the cam-torque
pulsation, the sensor's noise (0.1–0.5°) and quantisation, and the engine speed (constant, or a
sweep). Each draw simulates with its own truth (:class:`vctlog.sim.scenario.ActuatorTruth`:
effective delay, null duty, static map) like any bench test.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from vctlog.sim.bench import SensorSpec
from vctlog.sim.physics import EXHAUST, INLET, PhaserParams
from vctlog.sim.scenario import SimConfig, Simulation, simulate

QUANT_STEPS_DEG = (0.05, 0.1, 0.2, 0.25)
"""Sensor resolutions drawn from (deg)."""

WIDE_OVERLAP = 0.14
"""Overlap beyond which the map is flat at the null (the land leakage alone moves the vane)."""


@dataclass(frozen=True)
class PhaserDraw:
    """One phaser of the family: its actuator name (whose phaser it varies), the physical
    parameters, the sensor and the engine speed of its bench test."""

    seed: int
    actuator: str
    params: PhaserParams
    sensor: SensorSpec
    rpm: float | tuple[float, float]

    @property
    def kind(self) -> str:
        """What sets the draw apart, for a report: the spool's lap and the speed."""
        ov = self.params.overlap
        lap = "underlap" if ov < 0.0 else ("flat null" if ov >= WIDE_OVERLAP else "overlap")
        return lap + (" sweep" if isinstance(self.rpm, tuple) else "")

    def config(self, **overrides) -> SimConfig:
        """The bench test of this phaser alone (hot ``steps`` unless overridden)."""
        return SimConfig(seed=self.seed, rpm=self.rpm, sensor=self.sensor, actuators=(self.actuator,),
                         phasers=((self.actuator, self.params),), **overrides)

    def simulate(self, **overrides) -> Simulation:
        return simulate(self.config(**overrides))


def draw_phaser(seed: int, *, sweep: bool = False) -> PhaserDraw:
    """The family's phaser number ``seed`` (even: around the inlet, odd: around the exhaust);
    at a constant speed of 1200–2800 rpm, or with ``sweep`` a 1000 → 3000 rpm sweep."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7A5E]))
    actuator = "inlet" if seed % 2 == 0 else "exhaust"
    base = INLET if actuator == "inlet" else EXHAUST
    if rng.random() < 0.25:
        overlap = rng.uniform(-0.06, -0.02)
    else:
        overlap = rng.uniform(0.03, 0.18)
    params = replace(
        base,
        overlap=float(overlap),
        spool_leak=float(base.spool_leak * np.exp(rng.uniform(np.log(0.3), np.log(3.0)))),
        friction_torque_hot=float(rng.uniform(0.004, 0.02)),
        spring=float(base.spring * rng.uniform(0.5, 1.5)),
        valve_centre_duty=float(rng.uniform(0.45, 0.55)),
        transport_delay_s=float(rng.uniform(0.02, 0.06)),
        spool_tau_hot=float(rng.uniform(0.005, 0.025)),
        cam_torque_amp=float(rng.uniform(0.004, 0.03)),
        cam_torque_phase=float(rng.uniform(0.0, 2.0 * np.pi)),
    )
    sensor = SensorSpec(noise_deg=float(rng.uniform(0.1, 0.5)),
                        quant_deg=float(QUANT_STEPS_DEG[rng.integers(len(QUANT_STEPS_DEG))]))
    rpm = (1000.0, 3000.0) if sweep else float(np.round(rng.uniform(1200.0, 2800.0), -1))
    return PhaserDraw(seed, actuator, params, sensor, rpm)


__all__ = ["PhaserDraw", "draw_phaser"]
