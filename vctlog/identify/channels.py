"""The 10 ms channels of one actuator, as the identifier reads them, and which samples it may use."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import polars as pl

from vctlog.model import T_CTRL

REQUIRED_COLUMNS = ("t_s", "position_deg", "velocity_deg_s", "reference_deg", "duty", "valid")
"""Columns of an actuator frame (the fields of its channels.mcap topic) that identification needs."""


@dataclass(frozen=True)
class ActuatorChannels:
    """One actuator's channels on uniform ticks (arrays of equal length).

    ``t_s`` (s), ``position_deg`` and ``velocity_deg_s`` (the estimator's position and velocity),
    ``reference_deg``, ``duty`` (what the controller sent, fraction 0–1), ``valid`` (the
    estimate may be used), ``velocity_std_deg_s`` (the estimate's one-σ, NaN when unknown) and
    ``at_stop`` (True at an end stop, or None when the caller does not know: then it is
    detected, see :func:`end_stop_mask`).
    """

    t_s: np.ndarray
    position_deg: np.ndarray
    velocity_deg_s: np.ndarray
    reference_deg: np.ndarray
    duty: np.ndarray
    valid: np.ndarray
    velocity_std_deg_s: np.ndarray
    at_stop: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.t_s)
        arrays = (self.position_deg, self.velocity_deg_s, self.reference_deg, self.duty, self.valid,
                  self.velocity_std_deg_s)
        if any(len(a) != n for a in arrays) or (self.at_stop is not None and len(self.at_stop) != n):
            raise ValueError("ActuatorChannels arrays must all have the same length")

    @classmethod
    def from_arrays(cls, t_s, position_deg, velocity_deg_s, reference_deg, duty, valid=None,
                    velocity_std_deg_s=None, at_stop=None) -> ActuatorChannels:
        """Channels from array-likes; ``valid`` defaults to finite velocity and duty."""
        v = np.asarray(velocity_deg_s, dtype=float)
        u = np.asarray(duty, dtype=float)
        ok = np.isfinite(v) & np.isfinite(u)
        valid = ok if valid is None else np.asarray(valid, dtype=bool) & ok
        std = (np.full(len(v), np.nan) if velocity_std_deg_s is None
               else np.asarray(velocity_std_deg_s, dtype=float))
        return cls(
            np.asarray(t_s, dtype=float), np.asarray(position_deg, dtype=float), v,
            np.asarray(reference_deg, dtype=float), u, valid, std,
            None if at_stop is None else np.asarray(at_stop, dtype=bool),
        )

    @classmethod
    def from_frame(cls, frame: pl.DataFrame) -> ActuatorChannels:
        """Channels from an actuator frame with the channels.mcap topic columns (+ optional ``at_stop``)."""
        missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
        if missing:
            raise ValueError(f"actuator frame lacks column(s) {', '.join(missing)}")

        def col(name: str) -> np.ndarray:
            return frame[name].cast(pl.Float64).fill_null(np.nan).to_numpy()

        std = col("velocity_std_deg_s") if "velocity_std_deg_s" in frame.columns else None
        stop = frame["at_stop"].fill_null(False).to_numpy() if "at_stop" in frame.columns else None
        return cls.from_arrays(
            col("t_s"), col("position_deg"), col("velocity_deg_s"), col("reference_deg"),
            col("duty"), frame["valid"].fill_null(False).to_numpy(), std, stop,
        )

    @classmethod
    def joined(cls, parts: Sequence[ActuatorChannels]) -> ActuatorChannels:
        """``parts`` one after the other, copied (so that a part's arrays can be let go); at
        least one part, all with ``at_stop`` or all without."""
        def cat(name: str) -> np.ndarray:
            return np.concatenate([getattr(p, name) for p in parts])

        return cls(cat("t_s"), cat("position_deg"), cat("velocity_deg_s"), cat("reference_deg"),
                   cat("duty"), cat("valid"), cat("velocity_std_deg_s"),
                   None if parts[0].at_stop is None else cat("at_stop"))

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def sample_period_s(self) -> float:
        """Tick period (s): the median spacing of ``t_s`` to the µs (10 ms on bench data)."""
        return round(float(np.median(np.diff(self.t_s))), 6) if len(self.t_s) > 1 else T_CTRL

    def slice(self, start: int, stop: int) -> ActuatorChannels:
        """Samples ``start:stop`` (views, no copy)."""
        s = np.s_[start:stop]
        return ActuatorChannels(
            self.t_s[s], self.position_deg[s], self.velocity_deg_s[s], self.reference_deg[s],
            self.duty[s], self.valid[s], self.velocity_std_deg_s[s],
            None if self.at_stop is None else self.at_stop[s],
        )


def end_stop_mask(ch: ActuatorChannels, tolerance_deg: float, release_steps: int) -> np.ndarray:
    """True where the actuator may be against an end stop (or just leaving one).

    Uses ``ch.at_stop`` when given. Otherwise a sample counts as at a stop when its position
    lies within ``tolerance_deg`` of the window's lowest or highest position: the stops are
    where travel ends, and the piston reaches them not only when the reference lies beyond
    them but also in overshoots. Where the window never touches a stop this leaves out a
    reference plateau at its extreme positions, which costs a few resting samples but biases
    nothing (the choice depends on position only, not on the velocity noise). The mask is
    extended by ``release_steps`` samples after each stretch, while the piston breaks away.
    """
    if ch.at_stop is not None:
        stop = ch.at_stop.copy()
    else:
        y = ch.position_deg
        finite = np.isfinite(y)
        if not finite.any():
            return np.zeros(len(ch), dtype=bool)
        lo, hi = float(np.min(y[finite])), float(np.max(y[finite]))
        with np.errstate(invalid="ignore"):
            stop = finite & ((y <= lo + tolerance_deg) | (y >= hi - tolerance_deg))
    if release_steps > 0 and stop.any():
        # forward dilation: a sample is masked when it or any of the release_steps before it is
        c = np.concatenate(([0], np.cumsum(stop)))
        k = np.arange(len(stop))
        stop = (c[k + 1] - c[np.maximum(k - release_steps, 0)]) > 0
    return stop
