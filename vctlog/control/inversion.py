"""PID with nonlinear inversion (NLI, paper §4): the PID commands a velocity, ``f⁻¹`` makes it a duty.

The PID (11) of :mod:`vctlog.control.pid` outputs a velocity command ``v_cmd`` (deg/s); the valve
gets ``u = clip(f⁻¹(v_cmd), duty_min, duty_max)`` with ``f`` the identified map (7). Seen from
the PID the plant is then ``e^{−s·td}/(s·(M·s + 1))`` (velocity command → position, unit gain)
wherever the map is right, whatever the operating point: the loop gain no longer collapses
near the null where ``f`` is flat.

Saturation happens after the inversion, at the map's reach: a command at or beyond
``f(u_hi)`` (``f(u_lo)``) gets the full duty ``duty_max`` (``duty_min``). On the model that is
the same velocity as ``u_hi`` (``f`` is flat beyond its limits), and on the valve it can only
be more — an identified limit the data never clearly reached is pinned to the duty seen, below
the valve's true one. Across the flat band near ``u0`` the inverse is steep but finite
(:meth:`vctlog.model.StaticMap.inverse`).

Anti-windup. By default the integrator holds while the command is beyond the map's reach
(conditional integration, ``hold_integral``). The integrator of the inverted loop only trims
the map's error (``f⁻¹(0) = u0`` finds the null by itself), so its corner sits far below
crossover; back-calculation in the velocity domain, ``I += T·k_aw·(f(u) − v_cmd)``, drives it
against the motion for the whole of a saturated slew (the proportional part alone asks for
several times the map's reach), and that slow integrator then creeps the actuator onto the
target for a second and more — what made the NLI-PID no faster than the linear PID on 40°
steps. With ``hold_integral`` False the gains' ``aw_gain`` back-calculates, the paper's scheme.
"""

from __future__ import annotations

from vctlog.control.pid import DiscretePID, PIDGains
from vctlog.model import T_CTRL, StaticMap


class NLIPID:
    """PID on a velocity command, then ``f⁻¹`` of the identified map, then the duty limits.

    ``gains`` are in velocity units (deg/s per deg of error, and so on). Satisfies
    :class:`vctlog.sim.bench.Controller`.
    """

    def __init__(self, gains: PIDGains, static_map: StaticMap, T: float = T_CTRL,
                 duty_min: float = 0.0, duty_max: float = 1.0, hold_integral: bool = True):
        self.gains = gains
        self.hold_integral = hold_integral
        self.static_map = static_map
        self.duty_min = duty_min
        self.duty_max = duty_max
        self._law = DiscretePID(gains, T)
        self._last_command = 0.0
        # The map's reach within the duty range: f of the duty range's ends (f clips to its limits).
        self._v_max = float(static_map(duty_max))
        self._v_min = float(static_map(duty_min))

    @property
    def integral(self) -> float:
        """The integrator state (deg/s)."""
        return self._law.integral

    @property
    def law(self) -> DiscretePID:
        """The discrete law (11) the velocity command comes from."""
        return self._law

    @property
    def reach(self) -> tuple[float, float]:
        """The map's velocities (deg/s) at the ends of the duty range, ``(f(duty_min), f(duty_max))``."""
        return self._v_min, self._v_max

    @property
    def last_command(self) -> float:
        """The velocity command (deg/s) of the last tick, before saturation."""
        return self._last_command

    def duty_for(self, velocity_deg_s: float) -> float:
        """The duty the inversion sends for a velocity command (deg/s): ``f⁻¹`` within the map's
        reach, the full duty range's end beyond it."""
        if velocity_deg_s >= self._v_max:
            return self.duty_max
        if velocity_deg_s <= self._v_min:
            return self.duty_min
        u = float(self.static_map.inverse(velocity_deg_s))
        return min(max(u, self.duty_min), self.duty_max)

    def reset(self, duty0: float) -> None:
        """Rest at duty ``duty0``: the integrator holds the velocity that duty gives on the map."""
        self._law.reset(float(self.static_map(min(max(duty0, self.duty_min), self.duty_max))))

    def update(self, reference_deg: float, measured_deg: float) -> float:
        v_cmd = self._law.output(reference_deg - measured_deg)
        self._last_command = v_cmd
        duty = self.duty_for(v_cmd)
        # f(duty) itself, without evaluating the map again: inside the reach the inverse is exact.
        v_sat = min(max(v_cmd, self._v_min), self._v_max)
        if self.hold_integral and v_sat != v_cmd:
            self._law.hold()
        else:
            self._law.commit(v_sat)
        return duty
