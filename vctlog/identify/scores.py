"""Goodness-of-fit figures reported with every identified window."""

from __future__ import annotations

import numpy as np


def nrmse_fit_pct(measured: np.ndarray, model: np.ndarray) -> float:
    """NRMSE fit ``100·(1 − ‖y − ŷ‖/‖y − ȳ‖)`` (%): 100 perfect, 0 no better than the mean.

    NaN when there are fewer than two samples or the measurement is constant.
    """
    y = np.asarray(measured, dtype=float)
    yh = np.asarray(model, dtype=float)
    if y.size < 2:
        return float("nan")
    den = float(np.linalg.norm(y - y.mean()))
    if den == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - yh)) / den)
