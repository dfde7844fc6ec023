"""End stops of the cam actuator, found from the readings alone.

A hydraulic phaser driven into its travel limit stops dead: the position saturates and
the velocity falls to zero within one crank event, which no smooth motion model follows
(a constant-velocity filter overshoots past the stop and its smoother rounds the corner
into the samples before impact). The rule, kept deliberately simple:

* **Levels.** The stop levels are given, or taken from the recording: the lowest and the
  highest value of the running median of the readings over ``min_events`` events (a
  running median ignores isolated spikes), each refined to the median of the readings
  within ``2·tol`` of it. A recording whose two levels lie within ``4·tol`` of each other
  never travelled and has no stops.
* **At stop.** A reading is at a stop when it lies within ``tol`` of a level and belongs to
  a run of at least ``min_events`` consecutive such readings (NaN readings are skipped,
  not counted). :func:`vctlog.estimate.estimate_cam` uses ``tol`` = 4·sqrt(R).
* **Impact.** The first reading of each run is an impact: on the step into it the estimator
  adds a large kick to the velocity (and acceleration) variance, leaving the position
  continuous, so the still readings at the stop do not drag down the velocity before the
  impact and the fast approach does not carry past the stop.

Position alone cannot tell a stop from a controlled hold at the recording's extreme
position; when the travel limits are known, pass them (``end_stop_levels_deg`` of
:class:`vctlog.estimate.KalmanSettings`), or switch the detection off there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


_MEDIAN_BLOCK = 1 << 16
"""Windows whose running median is taken at once (and readings compared with a stop level at once)."""


@dataclass(frozen=True)
class EndStops:
    """End-stop classification of the valid (non-NaN) readings, in their order.

    ``levels_deg``: (low, high) stop levels used (deg), None when the recording has none;
    ``at_stop``: reading sits at a stop; ``impact``: first reading of a run at a stop.
    """

    levels_deg: tuple[float, float] | None
    at_stop: np.ndarray
    impact: np.ndarray


def true_runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the runs of True in the boolean ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8, copy=False), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def stop_levels(readings_deg: np.ndarray, tol_deg: float, min_events: int) -> tuple[float, float] | None:
    """Low and high stop levels (deg) of valid readings, or None if the recording never travelled."""
    z = np.asarray(readings_deg, dtype=np.float64)
    if z.size < min_events:
        return None
    # the running median's extremes, a block of windows at a time: the median copies each
    # window, min_events times the readings at once
    low, high = math.inf, -math.inf
    for start in range(0, z.size - min_events + 1, _MEDIAN_BLOCK):
        block = z[start : start + _MEDIAN_BLOCK + min_events - 1]
        running = np.median(sliding_window_view(block, min_events), axis=1)
        low, high = min(low, float(running.min())), max(high, float(running.max()))

    def refine(rough: float) -> float:
        return float(np.median(z[_near(z, rough, 2.0 * tol_deg)]))

    lo, hi = refine(low), refine(high)
    return (lo, hi) if hi - lo > 4.0 * tol_deg else None


def _near(z: np.ndarray, level: float, tol_deg: float) -> np.ndarray:
    """``|z - level| <= tol_deg``, a block of readings at a time (whole, the differences of a
    day's readings were tens of MB)."""
    near = np.empty(z.size, dtype=bool)
    for a in range(0, z.size, _MEDIAN_BLOCK):
        np.less_equal(np.abs(z[a : a + _MEDIAN_BLOCK] - level), tol_deg, out=near[a : a + _MEDIAN_BLOCK])
    return near


def detect_end_stops(
    readings_deg: np.ndarray,
    tol_deg: float,
    min_events: int,
    levels_deg: tuple[float, float] | None = None,
) -> EndStops:
    """Classify valid readings (deg, no NaN) as at a stop, with impacts (see module docstring).

    ``levels_deg`` None → levels from the readings (:func:`stop_levels`).
    """
    z = np.asarray(readings_deg, dtype=np.float64)
    levels = stop_levels(z, tol_deg, min_events) if levels_deg is None else levels_deg
    at_stop = np.zeros(z.size, dtype=bool)
    impact = np.zeros(z.size, dtype=bool)
    if levels is None:
        return EndStops(None, at_stop, impact)
    for level in levels:
        starts, ends = true_runs(_near(z, level, tol_deg))
        long_enough = ends - starts >= min_events
        for s, e in zip(starts[long_enough], ends[long_enough], strict=True):
            at_stop[s:e] = True
            impact[s] = True
    return EndStops((float(levels[0]), float(levels[1])), at_stop, impact)
