"""Channels recorded on another raster, brought onto the raster vctlog reads them on.

Bench files often log slow channels on slower rasters (oil temperature and manifold pressure
at 100 ms) and engine channels on the 10 ms task rather than on the crank events. vctlog brings
each such channel onto its own raster by one rule per raster:

- **ctrl channels → the duty's 10 ms ticks: hold.** Each tick takes the channel's latest sample
  at or before it, the value the controller's task had at that tick; ticks before the first
  sample take the first sample.
- **crank channels → the crank events: linear.** Each event takes the value interpolated
  linearly between the samples either side of it, the channel's value at the event's instant
  (events are irregular in time, so holding would lag by a varying amount); events before the
  first or after the last sample take that sample.

A NaN sample stays NaN where it is held or interpolated to, and is then a dropout like any
other. The other raster must not skip samples: a stretch without samples longer than its own
sample interval by ``max_dropout_s`` or more (counting the stretches before its first and after
its last sample, against the raster it is brought onto) is refused, as a NaN run that long is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def held(t_src: np.ndarray, x_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``x_src`` (sampled at the increasing times ``t_src``, s) held onto the times ``t``."""
    i = np.searchsorted(t_src, t, side="right") - 1
    return np.asarray(x_src, dtype=np.float64)[np.maximum(i, 0)]


def interpolated(t_src: np.ndarray, x_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``x_src`` (sampled at the increasing times ``t_src``, s) linearly interpolated at ``t``."""
    return np.interp(t, t_src, np.asarray(x_src, dtype=np.float64))


@dataclass(frozen=True)
class SampleGap:
    """The longest stretch without samples of a raster, measured against another raster's span."""

    after_s: float
    """Start of the stretch: the sample before it, or the other raster's start (s)."""
    length_s: float
    interval_s: float
    """The raster's own sample interval (the median step), s."""

    @property
    def skipped_s(self) -> float:
        """How much longer than one sample interval the stretch lasts, s."""
        return self.length_s - self.interval_s


def longest_gap(t_src: np.ndarray, t: np.ndarray) -> SampleGap:
    """The longest stretch without a sample of ``t_src`` (≥ 2 increasing times, s) over the span
    of ``t``: between samples, before the first sample and after the last."""
    starts = np.concatenate(([t[0]], t_src[:-1], [t_src[-1]]))
    ends = np.concatenate(([t_src[0]], t_src[1:], [t[-1]]))
    lengths = ends - starts
    worst = int(np.argmax(lengths))
    return SampleGap(
        after_s=float(starts[worst]),
        length_s=float(lengths[worst]),
        interval_s=float(np.median(np.diff(t_src))),
    )
