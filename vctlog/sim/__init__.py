"""The VCT bench simulator: physical phasers (1)–(6) or the simplified model (7)–(8) in the
bench's closed loop, sampled as a bench samples them, with the truth that scores vctlog."""

from vctlog import lazy_exports

_EXPORTS = {
    "PHASERS": "vctlog.sim.scenario",
    "SIMPLIFIED": "vctlog.sim.scenario",
    "ActuatorTruth": "vctlog.sim.scenario",
    "SimConfig": "vctlog.sim.scenario",
    "Simulation": "vctlog.sim.scenario",
    "Truth": "vctlog.sim.scenario",
    "simulate": "vctlog.sim.scenario",
    "write_simulation": "vctlog.sim.scenario",
}
"""Name → the module it is imported from on first use (scipy is loaded only by what simulates)."""

__all__ = [*_EXPORTS]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
