"""How a fit fails numerically: its own exception, so that nothing else is mistaken for one."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np


class FitFailed(Exception):
    """The numbers of one window's fit broke down (a singular system, a rank-deficient
    Jacobian, a non-finite cost): the window is reported as ``failed`` with this reason.

    Anything else raised while fitting is a defect and propagates.
    """


@contextmanager
def numerical_failure(what: str) -> Iterator[None]:
    """Within: a singular or non-converging linear-algebra step of ``what`` becomes a
    :class:`FitFailed` naming it (numpy's and numba's ``LinAlgError`` are only ever numerical)."""
    try:
        yield
    except np.linalg.LinAlgError as exc:
        raise FitFailed(f"{what}: {exc}") from exc
