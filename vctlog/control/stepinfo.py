"""Step-response figures of a position loop: overshoot, settling, rise.

Unlike python-control's ``step_info`` (which takes the response to start from 0 and end at its
final value), these are read against the step actually commanded: from ``y_start`` to
``y_start + step_deg``, either direction, on an integrating plant whose response must reach the
reference itself. A response that has not settled (or risen) by its last sample reports
``inf``: it did not within the record, and no figure is invented for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepMetrics:
    """Figures of one step response (times in s from the step, overshoot in % of the step).

    ``overshoot_pct``: the largest excursion past the target in the step's direction;
    ``settling_s``: from when the response stays within ``band_fraction`` (2 %) of the step
    size around the target; ``settling_1deg_s``: the same within ±``band_deg`` (1°);
    ``rise_s``: from 10 % to 90 % of the way. ``inf`` when not reached in the record, NaN
    when the response holds non-finite samples.
    """

    step_deg: float
    overshoot_pct: float
    settling_s: float
    settling_1deg_s: float
    rise_s: float


def step_metrics(t_s: np.ndarray, y_deg: np.ndarray, *, y_start: float, step_deg: float,
                 band_fraction: float = 0.02, band_deg: float = 1.0) -> StepMetrics:
    """Figures of the response ``y_deg`` at times ``t_s`` (s since the step, increasing) to a
    step of the reference from ``y_start`` to ``y_start + step_deg`` (deg, signed)."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(y_deg, dtype=float)
    if step_deg == 0.0 or not np.isfinite(step_deg):
        raise ValueError(f"a step needs a finite non-zero size, got {step_deg}")
    if t.shape != y.shape or t.size < 2:
        raise ValueError("step_metrics needs matching t and y of at least two samples")
    if not (np.all(np.isfinite(y)) and np.isfinite(y_start)):
        nan = float("nan")
        return StepMetrics(step_deg, nan, nan, nan, nan)
    size = abs(step_deg)
    d = np.sign(step_deg)
    # Signed error past the target, positive beyond it in the step's direction.
    past = d * (y - (y_start + step_deg))
    overshoot = 100.0 * max(float(past.max()), 0.0) / size
    progress = d * (y - y_start) / size
    rise = _first_crossing(t, progress, 0.9) - _first_crossing(t, progress, 0.1)
    return StepMetrics(
        step_deg=float(step_deg),
        overshoot_pct=overshoot,
        settling_s=_settling_time(t, past, band_fraction * size),
        settling_1deg_s=_settling_time(t, past, band_deg),
        rise_s=float(rise),
    )


def _first_crossing(t: np.ndarray, progress: np.ndarray, level: float) -> float:
    """When ``progress`` first reaches ``level`` (linear between samples), inf if never."""
    hit = np.flatnonzero(progress >= level)
    if not hit.size:
        return float("inf")
    i = int(hit[0])
    if i == 0:
        return float(t[0])
    p0, p1 = progress[i - 1], progress[i]
    return float(t[i - 1] + (level - p0) / (p1 - p0) * (t[i] - t[i - 1]))


def _settling_time(t: np.ndarray, error: np.ndarray, band: float) -> float:
    """From when ``|error| ≤ band`` holds to the end (linear between the last sample outside
    and the first inside); inf when the last sample is outside."""
    outside = np.flatnonzero(np.abs(error) > band)
    if not outside.size:
        return float(t[0])
    i = int(outside[-1])
    if i == len(t) - 1:
        return float("inf")
    e0, e1 = error[i], error[i + 1]
    edge = band if e0 > 0 else -band
    return float(t[i] + (e0 - edge) / (e0 - e1) * (t[i + 1] - t[i]))
