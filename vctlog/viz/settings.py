"""The settings of the Rerun files (``[stages.rerun]``), apart from the code that writes them:
the pipeline reads its settings without loading rerun (see :mod:`vctlog.viz.rerun_log`)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LogSettings:
    """``train_fraction``: share of each window's ticks that identified its model (the rest
    validates it; the identifier's setting). ``map_points``: duties the maps are drawn at.
    ``band_sigmas``: half-width of the uncertainty bands, in σ. ``window_plot_points``: most
    samples a curve across a window plot keeps, a curve over part of it as many for its part
    (None: all; see :mod:`vctlog.viz.rerun_log`).
    ``channels_in_file``: whether an ``.rrd`` written beside the channels file of its recording
    holds the channels too (a self-contained file, about five times larger) or names that
    file, from which ``vctlog view`` adds them when it opens the ``.rrd`` (an ``.rrd``
    elsewhere always holds them; a live viewer always gets them)."""

    train_fraction: float = 0.8
    map_points: int = 101
    band_sigmas: float = 2.0
    window_plot_points: int | None = 1000
    channels_in_file: bool = False

    def __post_init__(self) -> None:
        if not 0.0 < self.train_fraction < 1.0:
            raise ValueError(f"train_fraction must lie strictly between 0 and 1, got {self.train_fraction}")
        if self.map_points < 2 or not self.band_sigmas > 0.0:
            raise ValueError("map_points must be ≥ 2 and band_sigmas > 0")
        if self.window_plot_points is not None and self.window_plot_points < 4:
            raise ValueError("window_plot_points must be ≥ 4 (or None: every tick)")
