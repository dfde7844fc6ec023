"""The VCT bench simulator: physical phasers (1)–(6) or the simplified model (7)–(8) in the
bench's closed loop, sampled as a bench samples them, with the truth that scores vctlog."""

from vctlog.sim.scenario import (
    PHASERS,
    SIMPLIFIED,
    ActuatorTruth,
    SimConfig,
    Simulation,
    Truth,
    simulate,
    write_simulation,
)

__all__ = ["PHASERS", "SIMPLIFIED", "ActuatorTruth", "SimConfig", "Simulation", "Truth", "simulate",
           "write_simulation"]
