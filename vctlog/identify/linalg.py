"""Cross products of tall, narrow matrices without threaded BLAS.

``XᵀX`` for a window's n × p design (n ~ 10⁴, p ≲ 60) is a few million flops, yet a
multi-threaded BLAS spends far longer than that synchronising its threads when the machine's
cores are busy (measured: 0.3 s instead of 3 ms on a loaded 2-core host) — and identification
runs beside other work. These single-threaded numba loops cost the flops and nothing else.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _cross(X, Y):
    n, p = X.shape
    q = Y.shape[1]
    out = np.zeros((p, q))
    for k in range(n):
        for i in range(p):
            xi = X[k, i]
            if xi != 0.0:
                for j in range(q):
                    out[i, j] += xi * Y[k, j]
    return out


def cross(X: np.ndarray, Y: np.ndarray | None = None) -> np.ndarray:
    """``XᵀY`` (``XᵀX`` when ``Y`` is None) for row-major ``X`` (n × p) and ``Y`` (n × q or n)."""
    X = np.ascontiguousarray(X, dtype=float)
    if Y is None:
        return _cross(X, X)
    Y = np.ascontiguousarray(Y, dtype=float)
    if Y.ndim == 1:
        return _cross(X, Y[:, None])[:, 0]
    return _cross(X, Y)
