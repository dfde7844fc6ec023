"""The outcome of fitting one window: the fits table's ``status`` column."""

from __future__ import annotations

from enum import StrEnum


class FitStatus(StrEnum):
    """How a window's fit ended.

    A ``str`` subclass whose members are the fits table's strings, so a member compares equal
    to the column's value, formats as it and is written into the table unchanged.

    ``OK``: the model was identified. ``UNIDENTIFIABLE``: the window's data cannot determine it
    (too little excitation, the duty range too narrow, the engine speed swept); the note says
    why. ``FAILED``: a numerical failure inside the fit.

    Examples
    --------
    >>> import polars as pl
    >>> from vctlog.identify import FitStatus
    >>> fits = pl.DataFrame({"status": ["ok", "unidentifiable", "ok"]})
    >>> fits.filter(pl.col("status") == FitStatus.OK).height
    2
    >>> FitStatus("unidentifiable") is FitStatus.UNIDENTIFIABLE, f"{FitStatus.FAILED}"
    (True, 'failed')
    """

    OK = "ok"
    UNIDENTIFIABLE = "unidentifiable"
    FAILED = "failed"
