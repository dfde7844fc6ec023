"""The paper's simplified actuator model, equations (7)–(9): the one place they live.

Velocity ``ẏ`` (deg/s) follows ``M·dẏ/dt = −b·ẏ + f(u(t − td))`` and position (deg) is its
integral. ``M``, ``b`` and the scale of ``f`` are not separately identifiable (multiplying all
three by a constant changes nothing observable), so vctlog declares the normalisation
**b = 1**: ``f(u)`` is then the steady-state velocity in deg/s at duty ``u`` and ``M`` is the
velocity time constant in seconds. (The paper's (8) prints ``−b·y``; it means the velocity, as
its discretisation (9) in ``ỹ = ẏ`` shows.)

``f`` is (7) with the input saturation read as clipping of the duty to ``[u_lo, u_hi]``, a
quadratic on each side of the null duty ``u0``. It is monotonic increasing over the clipping
range: duty above the null advances the actuator (positive velocity).

Sampling, on ticks ``t_k = k·T``. The duty ``u[k]`` is the one the controller computed at
``t_k`` and is held until ``t_{k+1}``; ``v[k]`` is the velocity *at* ``t_k`` (the instant a
velocity estimate on the ticks describes); the delay ``td`` is a whole number of ticks. Over
``(t_{k−1}, t_k]`` the valve then sees the constant duty ``u[k − 1 − td]``, and (8) sampled
exactly is

    ``v[k] = α·v[k−1] + (1 − α)·f(u[k − 1 − td])``,  ``α = exp(−T/M)``.

The paper's (9) is the same recursion with the backward-Euler pole ``M/(M + T)`` and the duty
``u[k − td]``: read with the convention above it reports ``M`` short by about ``T/2`` and the
delay long by one tick. Between ticks the velocity is taken to move linearly from ``v[k−1]`` to
``v[k]``, so position is the trapezoid ``y[k] = y[k−1] + T·(v[k−1] + v[k])/2`` and a reading at
fraction ``w`` of the interval sees ``y[k−1] + T·(w − w²/2)·v[k−1] + T·(w²/2)·v[k]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

T_CTRL = 0.01
"""Sampling period of the controller task and of the model (s)."""


@dataclass(frozen=True)
class Parameter:
    """One parameter of the model as the fits table, the report and the viewers show it."""

    name: str
    unit: str
    meaning: str


PARAMETER_TABLE: tuple[Parameter, ...] = (
    Parameter("u0", "duty", "null duty: the duty that holds the cam still"),
    Parameter("a1", "deg/s per duty", "steady-state velocity per duty above the null (linear term)"),
    Parameter("a2", "deg/s per duty²", "steady-state velocity per duty² above the null (quadratic term)"),
    Parameter("b1", "deg/s per duty", "steady-state velocity per duty below the null (linear term)"),
    Parameter("b2", "deg/s per duty²", "steady-state velocity per duty² below the null (quadratic term)"),
    Parameter("u_lo", "duty",
              "duty below which the velocity no longer changes (the valve is fully open one way)"),
    Parameter("u_hi", "duty",
              "duty above which the velocity no longer changes (fully open the other way)"),
    Parameter("M", "s", "time constant of the velocity's response to the duty"),
    Parameter("td_s", "s", "dead time between a duty change and the first movement"),
)
"""The identified parameters, in the fits table's order: the static map ``f`` (duty as a
fraction 0–1), then the dynamics. ``b`` is left out: the normalisation fixes it to 1."""

PARAMETERS: tuple[str, ...] = tuple(p.name for p in PARAMETER_TABLE)
"""Names of :data:`PARAMETER_TABLE`, in order."""
MAP_PARAMETERS: tuple[str, ...] = PARAMETERS[:7]
"""The coefficients of :class:`StaticMap`, in its constructor's order."""
CONTINUOUS_PARAMETERS: tuple[str, ...] = PARAMETERS[:8]
"""The parameters estimated on a continuum (the delay is a whole number of ticks)."""
UNITS: dict[str, str] = {p.name: p.unit for p in PARAMETER_TABLE}
MEANINGS: dict[str, str] = {p.name: p.meaning for p in PARAMETER_TABLE}


@numba.njit(cache=True)
def velocity_pole(M, T):
    """The velocity pole ``α = exp(−T/M)`` of the exactly sampled (8): ``M`` and ``T`` in s."""
    return math.exp(-T / M)


@numba.njit(cache=True)
def pole_log_sensitivity(a):
    """``dα/d(log M) = α·T/M = −α·ln α`` of the pole ``α`` of :func:`velocity_pole`."""
    return -a * math.log(a)


def delayed_duty(u: np.ndarray, td_steps: int) -> np.ndarray:
    """The duty that drives ``v[k]``: ``u[k − 1 − td]``, the duty held over ``(t_{k−1}, t_k]``
    after the delay; before the start it is ``u[0]`` (the loop was resting there)."""
    u = np.asarray(u, dtype=float)
    lag = td_steps + 1
    if u.size == 0:
        return u
    return np.concatenate((np.full(min(lag, u.size), u[0]), u[: max(u.size - lag, 0)]))


def interval_weights(w: np.ndarray | float) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Weights ``(c_prev, c_next)`` of ``T·v[k−1]`` and ``T·v[k]`` in the position gained from
    ``t_{k−1}`` to ``t_{k−1} + w·T`` (``w`` in [0, 1]) when the velocity moves linearly from
    ``v[k−1]`` to ``v[k]``: ``w − w²/2`` and ``w²/2`` (their sum at ``w = 1`` is the trapezoid)."""
    half_sq = 0.5 * w * w
    return w - half_sq, half_sq


def position_from_velocity(v: np.ndarray, y0: float, T: float) -> np.ndarray:
    """Position (deg) at every tick from the velocities at the ticks (deg/s; rows are ticks,
    columns allowed): ``y[0] = y0``, then the trapezoid ``y[k] = y[k−1] + T·(v[k−1] + v[k])/2``."""
    v = np.asarray(v, dtype=float)
    y = np.empty_like(v)
    if len(v):
        y[0] = y0
        y[1:] = y0 + T * np.cumsum(0.5 * (v[1:] + v[:-1]), axis=0)
    return y


@numba.njit(cache=True)
def velocity_recursion(x, a, reset, v_init):
    """The velocity recursion on a sequence of map values ``x[k] = f(u[k − 1 − td])``:
    ``v[k] = a·v[k−1] + (1 − a)·x[k]`` (deg/s) with the pole ``a`` of :func:`velocity_pole`,
    the state ``v[k−1]`` taken as ``v_init[k]`` at the resets and at ``k = 0``."""
    n = x.shape[0]
    y = np.empty(n)
    b = 1.0 - a
    prev = 0.0
    for k in range(n):
        if reset[k] or k == 0:
            prev = v_init[k]
        prev = a * prev + b * x[k]
        y[k] = prev
    return y


@dataclass(frozen=True)
class StaticMap:
    """Steady-state velocity map ``f``: duty (fraction 0–1) → velocity (deg/s), equation (7).

    ``f(u) = a1·d + a2·d²`` for ``d = clip(u, u_lo, u_hi) − u0 ≥ 0`` and ``b1·d + b2·d²`` below,
    so ``f(u0) = 0`` and ``f`` is flat outside ``[u_lo, u_hi]``. Calling the map gives the
    velocity at a duty (float or array); the NLI-PID uses :meth:`inverse` to turn a velocity
    command into a duty. Names, units and meanings of the coefficients are those of
    :data:`PARAMETER_TABLE`, in the order of :data:`MAP_PARAMETERS`.

    Parameters
    ----------
    u0 : float
        Null duty (fraction 0–1): the duty that holds the cam still, ``f(u0) = 0``.
    a1 : float
        Linear coefficient above the null, deg/s per unit duty (the slope at ``u0⁺``).
    a2 : float
        Quadratic coefficient above the null, deg/s per unit duty².
    b1 : float
        Linear coefficient below the null, deg/s per unit duty (the slope at ``u0⁻``).
    b2 : float
        Quadratic coefficient below the null, deg/s per unit duty².
    u_lo, u_hi : float
        Saturation limits (duty): ``f`` is constant below ``u_lo`` and above ``u_hi``. The
        constructor raises ValueError unless ``u_lo <= u0 <= u_hi`` and ``u_lo < u_hi``.

    Examples
    --------
    >>> from vctlog.model import StaticMap
    >>> f = StaticMap(u0=0.5, a1=400.0, a2=200.0, b1=300.0, b2=-100.0, u_lo=0.2, u_hi=0.8)
    >>> round(f(0.6), 4), round(f(0.4), 4), round(f(0.5), 4)
    (42.0, -31.0, 0.0)
    >>> round(f(0.95), 4) == round(f(0.8), 4)  # flat beyond the limit
    True
    >>> round(f.inverse(42.0), 4), f.is_monotonic()
    (0.6, True)
    """

    u0: float
    a1: float
    a2: float
    b1: float
    b2: float
    u_lo: float
    u_hi: float

    def __post_init__(self) -> None:
        if not (self.u_lo <= self.u0 <= self.u_hi and self.u_lo < self.u_hi):
            raise ValueError(
                f"StaticMap needs u_lo <= u0 <= u_hi and u_lo < u_hi, got "
                f"u_lo={self.u_lo}, u0={self.u0}, u_hi={self.u_hi}"
            )

    @classmethod
    def from_edge_slopes(
        cls,
        u0: float,
        slope_hi_null: float,
        slope_hi_limit: float,
        slope_lo_null: float,
        slope_lo_limit: float,
        u_lo: float,
        u_hi: float,
    ) -> StaticMap:
        """The map whose branches have the given slopes (deg/s per duty) at ``u0`` and at their limit.

        A quadratic's slope is linear in ``u``, so a branch is monotonic exactly when both its
        edge slopes are ≥ 0: this is the parametrisation the identifier constrains.

        Parameters
        ----------
        u0 : float
            Null duty.
        slope_hi_null, slope_hi_limit : float
            Slopes of the upper branch at ``u0⁺`` and at ``u_hi`` (deg/s per unit duty).
        slope_lo_null, slope_lo_limit : float
            Slopes of the lower branch at ``u0⁻`` and at ``u_lo`` (deg/s per unit duty).
        u_lo, u_hi : float
            Saturation limits (duty).

        Returns
        -------
        StaticMap
            Its :attr:`edge_slopes` are the four slopes given (a branch of zero width gets
            ``a2`` or ``b2`` = 0).

        Examples
        --------
        >>> from vctlog.model import StaticMap
        >>> f = StaticMap.from_edge_slopes(0.5, 400.0, 520.0, 300.0, 360.0, u_lo=0.2, u_hi=0.8)
        >>> round(f.a2, 4), round(f.b2, 4)
        (200.0, -100.0)
        >>> [round(s, 4) for s in f.edge_slopes]
        [400.0, 520.0, 300.0, 360.0]
        """
        d_hi = u_hi - u0
        d_lo = u0 - u_lo
        a2 = (slope_hi_limit - slope_hi_null) / (2.0 * d_hi) if d_hi > 0 else 0.0
        b2 = (slope_lo_null - slope_lo_limit) / (2.0 * d_lo) if d_lo > 0 else 0.0
        return cls(u0, slope_hi_null, a2, slope_lo_null, b2, u_lo, u_hi)

    @property
    def edge_slopes(self) -> tuple[float, float, float, float]:
        """Slopes (deg/s per unit duty) at ``u0⁺``, at ``u_hi``, at ``u0⁻`` and at ``u_lo``.

        Returns
        -------
        tuple of 4 float
            The arguments of :meth:`from_edge_slopes` that give this map.
        """
        return (
            self.a1,
            self.a1 + 2.0 * self.a2 * (self.u_hi - self.u0),
            self.b1,
            self.b1 + 2.0 * self.b2 * (self.u_lo - self.u0),
        )

    def __call__(self, u: np.ndarray | float) -> np.ndarray | float:
        """Steady-state velocity (deg/s) at duty ``u`` (vectorised)."""
        if isinstance(u, (float, int)):
            # Controllers call this once per tick: plain floats, the same operations as below.
            d = min(max(u, self.u_lo), self.u_hi) - self.u0
            return float((self.a1 + self.a2 * d) * d if d >= 0.0 else (self.b1 + self.b2 * d) * d)
        d = np.clip(u, self.u_lo, self.u_hi) - self.u0
        out = np.where(d >= 0.0, (self.a1 + self.a2 * d) * d, (self.b1 + self.b2 * d) * d)
        return out if np.ndim(out) else float(out)

    def slope(self, u: np.ndarray | float) -> np.ndarray | float:
        """df/du (deg/s per unit duty): the branch slope on ``[u_lo, u_hi]``, 0 outside.

        At ``u0`` itself the upper branch's slope ``a1`` is returned (right derivative), unless
        that branch has no width (``u0 == u_hi``, the map flat above the null): then the lower
        branch's ``b1``. At the limits, as at such a null, the slope is the one inside
        ``[u_lo, u_hi]``.

        Parameters
        ----------
        u : float or numpy.ndarray
            Duty (fraction 0–1).

        Returns
        -------
        float or numpy.ndarray
            The slope at each duty, a float for a scalar ``u``.

        Examples
        --------
        >>> from vctlog.model import StaticMap
        >>> f = StaticMap(u0=0.5, a1=400.0, a2=200.0, b1=300.0, b2=-100.0, u_lo=0.2, u_hi=0.8)
        >>> round(f.slope(0.6), 4), round(f.slope(0.4), 4), f.slope(0.9)
        (440.0, 320.0, 0.0)
        """
        u = np.asarray(u, dtype=float)
        d = u - self.u0
        inside = (u >= self.u_lo) & (u <= self.u_hi)
        upper = d >= 0.0 if self.u_hi > self.u0 else d > 0.0
        s = np.where(upper, self.a1 + 2.0 * self.a2 * d, self.b1 + 2.0 * self.b2 * d)
        out = np.where(inside, s, 0.0)
        return out if out.ndim else float(out)

    def inverse(self, v: np.ndarray | float) -> np.ndarray | float:
        """The duty in ``[u_lo, u_hi]`` at which ``f`` gives velocity ``v`` (deg/s), vectorised.

        Velocities at or beyond ``f(u_lo)``/``f(u_hi)`` give the limits, zero gives ``u0``
        (also where a branch is flat). Each branch is solved with
        the cancellation-free root ``d = 2w / (s0 + sqrt(s0² + 4·c·w))``, which stays finite
        where the slope at ``u0`` vanishes (the flat overlap band) and needs the map to be
        monotonic (see :meth:`is_monotonic`).

        Parameters
        ----------
        v : float or numpy.ndarray
            Velocity (deg/s).

        Returns
        -------
        float or numpy.ndarray
            Duty (fraction 0–1) in ``[u_lo, u_hi]``, a float for a scalar ``v``; NaN stays NaN.

        Examples
        --------
        >>> import numpy as np
        >>> from vctlog.model import StaticMap
        >>> f = StaticMap(u0=0.5, a1=400.0, a2=200.0, b1=300.0, b2=-100.0, u_lo=0.2, u_hi=0.8)
        >>> np.round(f.inverse(np.array([-31.0, 0.0, 42.0, 1e4])), 4)
        array([0.4, 0.5, 0.6, 0.8])
        """
        v_lo, v_hi = self(self.u_lo), self(self.u_hi)
        if isinstance(v, (float, int)):
            return self._inverse_scalar(float(v), v_lo, v_hi)
        v = np.clip(np.asarray(v, dtype=float), v_lo, v_hi)
        w = np.abs(v)
        # Above u0: a1·d + a2·d² = w. Below, with e = u0 − u: b1·e − b2·e² = w.
        s0 = np.where(v >= 0.0, self.a1, self.b1)
        c = np.where(v >= 0.0, self.a2, -self.b2)
        disc = np.maximum(s0 * s0 + 4.0 * c * w, 0.0)
        den = s0 + np.sqrt(disc)
        with np.errstate(divide="ignore", invalid="ignore"):
            mag = np.where(den > 0.0, 2.0 * w / den, 0.0)
        u = np.clip(self.u0 + np.sign(v) * mag, self.u_lo, self.u_hi)
        u = np.where(v >= v_hi, self.u_hi, np.where(v <= v_lo, self.u_lo, u))
        u = np.where(v == 0.0, self.u0, u)
        return u if u.ndim else float(u)

    def _inverse_scalar(self, v: float, v_lo: float, v_hi: float) -> float:
        """:meth:`inverse` of one float, with the array path's operations in the same order."""
        if math.isnan(v):
            return v
        v = min(max(v, v_lo), v_hi)
        if v == 0.0:
            return float(self.u0)
        if v >= v_hi:
            return float(self.u_hi)
        if v <= v_lo:
            return float(self.u_lo)
        w = abs(v)
        s0, c = (self.a1, self.a2) if v >= 0.0 else (self.b1, -self.b2)
        den = s0 + math.sqrt(max(s0 * s0 + 4.0 * c * w, 0.0))
        mag = 2.0 * w / den if den > 0.0 else 0.0
        return float(min(max(self.u0 + mag if v > 0.0 else self.u0 - mag, self.u_lo), self.u_hi))

    def is_monotonic(self) -> bool:
        """True when ``f`` never decreases over ``[u_lo, u_hi]`` (all four edge slopes ≥ 0).

        Returns
        -------
        bool
            Whether :meth:`inverse` is well defined for this map.
        """
        return all(s >= 0.0 for s in self.edge_slopes)


@dataclass(frozen=True)
class LinearisedPlant:
    """Small-signal position plant at an operating duty: ``K·e^{−s·td} / (s·(M·s + 1))``.

    ``gain`` K in deg/s per unit duty, ``M`` and ``td_s`` in seconds; duty in, position (deg) out.
    """

    gain: float
    M: float
    td_s: float

    def frequency_response(self, omega: np.ndarray | float) -> np.ndarray:
        """Complex response at angular frequencies ``omega`` (rad/s, > 0)."""
        s = 1j * np.asarray(omega, dtype=float)
        return self.gain * np.exp(-s * self.td_s) / (s * (self.M * s + 1.0))


@dataclass(frozen=True)
class ActuatorModel:
    """The simplified actuator: map ``f``, time constant ``M`` (s), delay ``td_steps`` samples of ``T``.

    The model of equations (7)–(9) as the module docstring samples it: the velocity relaxes with
    time constant ``M`` towards ``f`` of the duty applied ``td_steps`` ticks earlier, and the
    position is its integral. Identification gives one per window
    (:meth:`vctlog.api.Identification.model`); the controllers are designed on it
    (:func:`vctlog.design_controllers`). Units and meanings of the identified parameters:
    :data:`PARAMETER_TABLE`.

    Parameters
    ----------
    f : StaticMap
        Steady-state velocity (deg/s) as a function of the duty (fraction 0–1).
    M : float
        Time constant of the velocity's response to the duty (s), > 0.
    td_steps : int
        Transport delay in whole ticks of ``T`` (≥ 0); :attr:`td_s` gives it in seconds.
    T : float, default ``T_CTRL`` (0.01)
        Sampling period (s): the controller's tick.

    Examples
    --------
    >>> import numpy as np
    >>> from vctlog.model import ActuatorModel, StaticMap
    >>> f = StaticMap(u0=0.5, a1=400.0, a2=200.0, b1=300.0, b2=-100.0, u_lo=0.2, u_hi=0.8)
    >>> model = ActuatorModel(f, M=0.05, td_steps=3)
    >>> round(model.td_s, 4), round(model.pole, 4)
    (0.03, 0.8187)
    >>> round(model.step_velocity(0.0, 0.6), 4)  # one tick towards f(0.6) = 42 deg/s
    7.6133
    >>> u = np.r_[0.5, 0.5, np.full(8, 0.6)]  # a duty step at tick 2
    >>> np.round(model.simulate_velocity(u), 2)  # moves 1 + td ticks after the step
    array([ 0.  ,  0.  ,  0.  ,  0.  ,  0.  ,  0.  ,  7.61, 13.85, 18.95, 23.13])
    >>> round(model.linearise(0.6).gain, 4)
    440.0
    """

    f: StaticMap
    M: float
    td_steps: int
    T: float = T_CTRL

    def __post_init__(self) -> None:
        if not self.M > 0.0 or self.td_steps < 0 or not self.T > 0.0:
            raise ValueError(f"ActuatorModel needs M > 0, td_steps >= 0, T > 0 (got {self})")

    @property
    def b(self) -> float:
        """Damping, fixed to 1 by the normalisation that makes ``f`` a velocity (module docstring).

        Returns
        -------
        float
            Always 1.0.
        """
        return 1.0

    @property
    def td_s(self) -> float:
        """Transport delay (s): ``td_steps · T``.

        Returns
        -------
        float
            The delay in seconds, as the fits table's ``td_s``.
        """
        return self.td_steps * self.T

    @property
    def pole(self) -> float:
        """Velocity pole ``α = exp(−T/M)`` (module docstring).

        Returns
        -------
        float
            The factor in (0, 1) by which the velocity's distance to ``f`` shrinks each tick.
        """
        return velocity_pole(self.M, self.T)

    def delayed(self, u: np.ndarray) -> np.ndarray:
        """The duty that drives each ``v[k]``: ``u[k − 1 − td]`` (:func:`delayed_duty`).

        Parameters
        ----------
        u : numpy.ndarray
            Duty (fraction 0–1) at each tick.

        Returns
        -------
        numpy.ndarray
            ``u`` shifted by ``1 + td_steps`` ticks, the start padded with ``u[0]``.

        Examples
        --------
        >>> import numpy as np
        >>> from vctlog.model import ActuatorModel, StaticMap
        >>> f = StaticMap(u0=0.5, a1=400.0, a2=200.0, b1=300.0, b2=-100.0, u_lo=0.2, u_hi=0.8)
        >>> ActuatorModel(f, M=0.05, td_steps=1).delayed(np.array([0.5, 0.6, 0.7, 0.8]))
        array([0.5, 0.5, 0.5, 0.6])
        """
        return delayed_duty(u, self.td_steps)

    def step_velocity(self, v_prev: float, u_delayed: float) -> float:
        """Velocity (deg/s) one tick on from ``v_prev``, the valve holding ``u_delayed`` over
        that tick (the duty logged ``1 + td`` ticks before its end).

        Parameters
        ----------
        v_prev : float
            Velocity at the start of the tick (deg/s).
        u_delayed : float
            Duty (fraction 0–1) the valve holds over the tick, already delayed.

        Returns
        -------
        float
            ``α·v_prev + (1 − α)·f(u_delayed)`` (deg/s), ``α`` the :attr:`pole`.
        """
        a = self.pole
        return a * v_prev + (1.0 - a) * float(self.f(u_delayed))

    def simulate_velocity(self, u: np.ndarray, v0: float = 0.0) -> np.ndarray:
        """Velocity (deg/s) at each tick of the duty sequence ``u``, the sampled (8) exactly.

        ``v[k] = α·v[k−1] + (1 − α)·f(u[k − 1 − td])`` with ``v[−1] = v0``; duty before the
        start is the first value ``u[0]`` (the loop was resting there).

        Parameters
        ----------
        u : numpy.ndarray
            Duty (fraction 0–1) at each tick.
        v0 : float, default 0.0
            Velocity before the first tick (deg/s).

        Returns
        -------
        numpy.ndarray
            Velocity (deg/s) at each tick, as long as ``u``.
        """
        x = np.atleast_1d(np.asarray(self.f(self.delayed(u)), dtype=float))
        return velocity_recursion(x, self.pole, np.zeros(x.size, dtype=np.bool_), np.full(x.size, float(v0)))

    def simulate_position(self, u: np.ndarray, y0: float = 0.0, v0: float = 0.0) -> np.ndarray:
        """Position (deg) at each tick: ``y[0] = y0`` and the trapezoid
        ``y[k] = y[k−1] + T·(v[k−1] + v[k])/2`` (:func:`position_from_velocity`), ``v`` from
        :meth:`simulate_velocity` with ``v0``. No end stops: this is the free-running model.

        Parameters
        ----------
        u : numpy.ndarray
            Duty (fraction 0–1) at each tick.
        y0 : float, default 0.0
            Position at the first tick (deg).
        v0 : float, default 0.0
            Velocity before the first tick (deg/s).

        Returns
        -------
        numpy.ndarray
            Position (deg) at each tick, as long as ``u``.

        Examples
        --------
        >>> import numpy as np
        >>> from vctlog.model import ActuatorModel, StaticMap
        >>> f = StaticMap(u0=0.5, a1=400.0, a2=200.0, b1=300.0, b2=-100.0, u_lo=0.2, u_hi=0.8)
        >>> y = ActuatorModel(f, M=0.05, td_steps=3).simulate_position(np.full(200, 0.6), y0=10.0)
        >>> round(float(y[-1] - y[-2]) / 0.01, 2)  # the velocity has settled at f(0.6)
        42.0
        """
        return position_from_velocity(self.simulate_velocity(u, v0), y0, self.T)

    def linearise(self, u_op: float) -> LinearisedPlant:
        """Small-signal plant at duty ``u_op``: gain ``K = f'(u_op)`` (deg/s per unit duty).

        Parameters
        ----------
        u_op : float
            Operating duty (fraction 0–1).

        Returns
        -------
        LinearisedPlant
            ``K·e^{−s·td}/(s·(M·s + 1))`` with this model's ``M`` and :attr:`td_s`; ``K`` is 0
            outside ``[u_lo, u_hi]`` (see :meth:`StaticMap.slope`).
        """
        return LinearisedPlant(gain=float(self.f.slope(u_op)), M=self.M, td_s=self.td_s)
