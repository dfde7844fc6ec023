"""Honest failure: whether a window can identify the model, and which saturation limits it shows.

A fit on data without information returns numbers that look like a fit. These checks run
before (is there excitation at all?) and after (did the duty ever reach a saturation limit?)
the fit, and say why in a note.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vctlog.estimate.stops import true_runs
from vctlog.identify.separable import OEFit, OEProblem


@dataclass(frozen=True)
class ExcitationReport:
    """Pre-fit verdict on one window.

    ``usable_fraction``: share of the identification part that is valid and off the stops;
    ``stop_fraction``: share at an end stop; ``reference_span_deg``: 1st–99th percentile span
    of the reference; ``velocity_snr``: 99th percentile of |velocity| over the noise level;
    ``duty_range``: min and max applied duty on usable samples; ``rest_duty``: median duty
    where the actuator rests (the null duty's initial value); ``rest_duty_std``: its standard
    error from the scatter between separate rests (NaN with fewer than three).
    """

    identifiable: bool
    note: str
    usable_fraction: float
    stop_fraction: float
    reference_span_deg: float
    velocity_snr: float
    duty_range: tuple[float, float]
    rest_duty: float
    rest_duty_std: float = float("nan")


def velocity_noise_level(velocity: np.ndarray, velocity_std: np.ndarray) -> float:
    """Noise level of the velocity estimate (deg/s): the estimator's median σ when it reports
    one, else the robust (MAD) scatter of successive differences / √2."""
    s = velocity_std[np.isfinite(velocity_std)]
    if s.size:
        return float(np.median(s))
    dv = np.diff(velocity[np.isfinite(velocity)])
    if dv.size == 0:
        return float("nan")
    return float(1.4826 * np.median(np.abs(dv - np.median(dv))) / np.sqrt(2.0))


def check_excitation(
    velocity: np.ndarray,
    velocity_std: np.ndarray,
    reference: np.ndarray,
    duty: np.ndarray,
    usable: np.ndarray,
    at_stop: np.ndarray,
    *,
    min_usable_fraction: float,
    min_reference_span_deg: float,
    min_velocity_snr: float,
    min_branch_fraction: float,
    branch_offset: float = 0.03,
) -> ExcitationReport:
    """Verdict on the identification part of a window (all arrays over that part).

    Unidentifiable when: too little of it is usable (invalid or at an end stop); the reference
    hardly moves; the velocity never rises clearly above its noise; or the duty stays on one
    side of the rest duty (one branch of the map never seen).
    """
    n = len(velocity)
    usable_fraction = float(usable.mean()) if n else 0.0
    stop_fraction = float(at_stop.mean()) if n else 0.0
    ref = reference[np.isfinite(reference)]
    span = float(np.subtract(*np.quantile(ref, [0.99, 0.01]))) if ref.size else 0.0
    v = velocity[usable]
    u = duty[usable]
    noise = velocity_noise_level(velocity[usable], velocity_std[usable])
    snr = float(np.quantile(np.abs(v), 0.99) / noise) if v.size and noise > 0 else 0.0
    duty_range = (float(u.min()), float(u.max())) if u.size else (float("nan"), float("nan"))
    calm = np.abs(v) < max(2.0 * noise, 1e-9) if np.isfinite(noise) else np.zeros(len(v), bool)
    rest = float(np.median(u[calm])) if calm.sum() > 10 else (float(np.median(u)) if u.size else float("nan"))
    rest_std = _rest_duty_std(u, calm)

    reasons = []
    if usable_fraction < min_usable_fraction:
        why = (f"stuck at an end stop {100 * stop_fraction:.0f}% of the time" if stop_fraction > 0.5
               else "too few valid samples off the end stops")
        reasons.append(f"{why} (usable {100 * usable_fraction:.0f}% < {100 * min_usable_fraction:.0f}%)")
    if span < min_reference_span_deg:
        reasons.append(f"no excitation: reference spans {span:.2f} deg < {min_reference_span_deg} deg")
    if snr < min_velocity_snr:
        reasons.append(f"no excitation: velocity peaks at {snr:.1f}× its noise < {min_velocity_snr}×")
    if u.size and np.isfinite(rest):
        above = float(np.mean(u > rest + branch_offset))
        below = float(np.mean(u < rest - branch_offset))
        if min(above, below) < min_branch_fraction:
            side = "above" if above < below else "below"
            reasons.append(f"duty hardly ever {side} its rest value {rest:.3f}: one branch of the map unseen")
    return ExcitationReport(not reasons, "; ".join(reasons), usable_fraction, stop_fraction, span, snr,
                            duty_range, rest, rest_std)


def _rest_duty_std(u: np.ndarray, calm: np.ndarray, min_samples: int = 5) -> float:
    """Standard error of the rest duty: the robust scatter of the median duty of each rest
    (a calm stretch of at least ``min_samples``) over √(number of rests). Within one rest the
    loop's duty is strongly autocorrelated, so the rests, not the samples, are the independent
    measurements of the null."""
    starts, ends = true_runs(calm)
    long = ends - starts >= min_samples
    if long.sum() < 3:
        return float("nan")
    r = _stretch_medians(u, starts[long], ends[long])
    return float(1.4826 * np.median(np.abs(r - np.median(r))) / np.sqrt(len(r)))


def _stretch_medians(u: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """``np.median(u[a:b])`` for every stretch ``a:b`` (non-empty, in order, not overlapping),
    from one sort of them all: a window has dozens of rests, and a median per call costs more
    in numpy's overhead than the sort. The middle two of an even count are averaged as
    ``np.median`` does; a stretch holding a NaN gives NaN."""
    lengths = ends - starts
    offsets = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    stretch = np.repeat(np.arange(len(starts)), lengths)
    values = u[np.arange(lengths.sum()) + np.repeat(starts - offsets, lengths)]
    ordered = values[np.lexsort((values, stretch))]
    lo, hi = ordered[offsets + (lengths - 1) // 2], ordered[offsets + lengths // 2]
    medians = np.where(lengths % 2 == 1, lo, (lo + hi) / 2.0)
    return np.where(np.add.reduceat(np.isnan(values), offsets) > 0, np.nan, medians)


def limit_evidence(problem: OEProblem, fit: OEFit, which: str, observed: float,
                   noise_variance: float) -> float:
    """Evidence (Δχ², in units of the long-run residual variance) that saturation limit
    ``which`` (``u_lo``/``u_hi``) lies inside the observed duty range.

    The cost rise when the limit is moved out to the observed extreme ``observed`` (all
    inner coefficients re-solved, other outer parameters held): close to zero when clipping
    the map explains nothing the quadratic does not.
    """
    u0, M, lo, hi = problem.unpack(fit.outer)
    x = problem.pack(u0, M, observed if which == "u_lo" else lo, observed if which == "u_hi" else hi)
    return (problem.cost(x) - fit.ssr) / noise_variance
