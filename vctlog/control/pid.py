"""The paper's PID (11) as the 10 ms bench task runs it: discretised, anti-windup, saturated.

``K(s) = kp + ki/s + kd·s/(s/τ + 1)`` acts on the error ``e = r − y`` (deg). Discretisation at
``T`` (10 ms):

- integral: backward Euler, ``I[k] = I[k−1] + T·ki·e[k]`` — the current error acts at once,
  with no extra sample of delay in the loop (forward Euler would add one; at a 20 rad/s
  crossover that is ~6° of phase the margins do not have to spare);
- derivative filter: Tustin, ``D(z) = 2·kd·τ·(z − 1) / ((2 + τT)·z − (2 − τT))``. At the paper's
  ``τ = 93.49 rad/s`` and ``T = 0.01 s``, ``τT ≈ 0.93``: backward Euler would put the filter
  pole at ``1/(1 + τT) = 0.52`` and lag the derivative by about ``ωT/2`` (5° at 18 rad/s), while
  Tustin keeps the continuous filter's phase to second order in ``ωT`` at crossover; its pole
  ``(2 − τT)/(2 + τT)`` is stable for every τ > 0 and non-negative (no sign-alternating
  ringing) while ``τT ≤ 2``, which the tuner respects (``τ ≤ 1/T``);
- anti-windup: back-calculation (Kothare et al., 1994), ``I[k] += T·k_aw·(u_sat[k] − u[k])``
  once the saturated output of this tick is known, so it acts from the next tick on; or
  conditional integration (:meth:`DiscretePID.hold`: a saturated tick does not integrate),
  which the PID with nonlinear inversion uses (:mod:`vctlog.control.inversion`).

The margins of :mod:`vctlog.control.margins` use the continuous (11) for the ``exact`` and
``pade`` forms (the paper's analysis) and this discrete law, :meth:`PIDGains.discrete_response`,
for the ``sampled`` form.

Sign: vctlog's duty above the null advances the actuator (``f`` increasing), so all gains are
positive. The paper's printed gains are negative because its plant gain had the opposite sign;
``K·C`` is what matters, and it is the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vctlog.model import T_CTRL


@dataclass(frozen=True)
class PIDGains:
    """Gains of (11) and the anti-windup gain.

    Units are those of the controller's output per deg of error: for the linear PID, duty per
    deg (``kp``), per deg·s (``ki``), duty·s per deg (``kd``); for the PID with nonlinear
    inversion the output is a velocity command, so deg/s per deg, etc. ``tau`` (rad/s) is the
    derivative filter's corner, ``aw_gain`` (1/s) the back-calculation gain.
    """

    kp: float
    ki: float
    kd: float
    tau: float
    aw_gain: float

    def __post_init__(self) -> None:
        if not self.tau > 0.0 or self.aw_gain < 0.0:
            raise ValueError(f"PIDGains needs tau > 0 and aw_gain >= 0 (got {self})")

    def response(self, s: np.ndarray | complex) -> np.ndarray:
        """The continuous controller (11) at complex frequencies ``s`` (rad/s)."""
        s = np.asarray(s, dtype=complex)
        return self.kp + self.ki / s + self.kd * s / (s / self.tau + 1.0)

    def discrete_response(self, omega: np.ndarray | float, T: float = T_CTRL) -> np.ndarray:
        """The discretised controller :class:`DiscretePID` at ``z = e^{jωT}``, ``omega`` in rad/s."""
        z = np.exp(1j * np.asarray(omega, dtype=float) * T)
        tt = self.tau * T
        return (self.kp + self.ki * T * z / (z - 1.0)
                + 2.0 * self.kd * self.tau * (z - 1.0) / ((2.0 + tt) * z - (2.0 - tt)))


class DiscretePID:
    """The discrete law of (11) with back-calculation, its output left unsaturated.

    The caller computes :meth:`output` for a tick, saturates it however its actuator does, and
    hands the saturated value back through :meth:`commit`: the difference drives the
    back-calculation. Splitting it so lets the PID with nonlinear inversion back-calculate in
    its own (velocity) domain.
    """

    def __init__(self, gains: PIDGains, T: float = T_CTRL):
        self.gains = gains
        self.T = T
        g = gains
        tt = g.tau * T
        self._d_pole = (2.0 - tt) / (2.0 + tt)
        self._d_gain = 2.0 * g.kd * g.tau / (2.0 + tt)
        self._i = 0.0
        self._d = 0.0
        self._e_prev: float | None = None
        self._raw = 0.0
        self._i_before = 0.0

    @property
    def integral(self) -> float:
        """The integrator state (output units)."""
        return self._i

    @property
    def derivative_pole(self) -> float:
        """The Tustin filter's pole ``(2 − τT)/(2 + τT)``."""
        return self._d_pole

    @property
    def derivative_gain(self) -> float:
        """The Tustin filter's gain on the difference of the error, ``2·kd·τ/(2 + τT)`` (output units per deg)."""
        return self._d_gain

    def reset(self, output0: float) -> None:
        """Rest at output ``output0``: integrator there, derivative idle, no previous error."""
        self._i = float(output0)
        self._d = 0.0
        self._e_prev = None
        self._raw = float(output0)

    def output(self, error: float) -> float:
        """Unsaturated output for this tick's error (deg). The first tick after a reset takes
        no derivative of the jump from nothing to its error."""
        g = self.gains
        de = 0.0 if self._e_prev is None else error - self._e_prev
        self._e_prev = error
        self._d = self._d_pole * self._d + self._d_gain * de
        self._i_before = self._i
        self._i += self.T * g.ki * error
        self._raw = g.kp * error + self._i + self._d
        return self._raw

    def commit(self, saturated: float) -> None:
        """Back-calculate from the saturated output of the tick just computed."""
        self._i += self.T * self.gains.aw_gain * (saturated - self._raw)

    def hold(self) -> None:
        """Conditional integration: undo the tick just computed's integration, for a caller
        whose output saturated (instead of :meth:`commit`)."""
        self._i = self._i_before


class PID:
    """The linear PID (11) driving the valve duty directly, saturated to ``[duty_min, duty_max]``.

    Satisfies :class:`vctlog.sim.bench.Controller`: ``reset(duty0)``, ``update(r, y) → duty``.
    """

    def __init__(self, gains: PIDGains, T: float = T_CTRL, duty_min: float = 0.0, duty_max: float = 1.0):
        self.gains = gains
        self.duty_min = duty_min
        self.duty_max = duty_max
        self._law = DiscretePID(gains, T)

    @property
    def integral(self) -> float:
        """The integrator state (duty)."""
        return self._law.integral

    @property
    def law(self) -> DiscretePID:
        """The discrete law (11) the duty comes from."""
        return self._law

    def reset(self, duty0: float) -> None:
        self._law.reset(duty0)

    def update(self, reference_deg: float, measured_deg: float) -> float:
        raw = self._law.output(reference_deg - measured_deg)
        duty = min(max(raw, self.duty_min), self.duty_max)
        self._law.commit(duty)
        return duty
