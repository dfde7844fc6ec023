"""What one recording's ``.rrd`` holds, decided from its tables before anything is logged.

The writer logs what a :class:`Layout` lists and the blueprint lays out the same list, so the
two cannot disagree (and the blueprint can be sent first, for a viewer that is watching live).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import polars as pl

from vctlog import ACTUATORS
from vctlog.channels import Channels, reading_column
from vctlog.viz import paths

CLOSED_LOOP = "bench_pi"
"""The controller whose replay is the closed-loop validation over the whole window."""

STEP_METRICS = ("overshoot_pct", "settling_s", "settling_1deg_s", "rise_s")
"""Replay metrics of one step; the others (margins, closed-loop fit) are one per controller."""

METRIC_NAMES = {"overshoot_pct": "overshoot (%)", "settling_s": "settling time, 2 % band (s)",
                "settling_1deg_s": "settling time, ±1° (s)", "rise_s": "rise time, 10–90 % (s)",
                "gm_db": "gain margin (dB)", "pm_deg": "phase margin (deg)",
                "fit_closed_loop_pct": "closed-loop fit (%)"}
"""Replay metric → its name with its unit, as the viewer shows it."""

ENGINE_NAMES = {"engine_speed_rpm": ("engine speed", "rpm", (230, 230, 90)),
                "map_kpa": ("manifold pressure", "kPa", (120, 200, 255)),
                "oil_temp_c": ("oil temperature", "°C", (255, 140, 90))}
"""``/engine`` frame column → its name, unit and colour."""

KALMAN = (80, 160, 255)
REFERENCE = (190, 190, 190)
DUTY = (120, 220, 120)


@dataclass(frozen=True)
class TickSeries:
    """One series of an actuator's ticks (``/<a>/channels``), drawn in the time-series view
    ``view`` (``position``, ``velocity`` or ``duty``) as ``name`` in ``color``, in ``unit``
    (None: a plain line without a unit, as the duty's has always been).

    ``column`` is the channels frame's column and the tick's field; ``sigma`` the frame's σ of
    the series and ``band`` the tick's field with its band's variance (None: no band).
    """

    column: str
    sigma: str | None
    band: str | None
    name: str
    unit: str | None
    color: tuple[int, int, int]
    view: str


TICK_SERIES = (
    TickSeries("position_deg", "position_std_deg", "position_band_var", "Kalman", "deg", KALMAN, "position"),
    TickSeries("reference_deg", None, None, "reference", "deg", REFERENCE, "position"),
    TickSeries("velocity_deg_s", "velocity_std_deg_s", "velocity_band_var", "Kalman", "deg/s", KALMAN, "velocity"),
    TickSeries("duty", None, None, "duty", None, DUTY, "duty"),
)
"""The series of an actuator's ticks, in the order of the tick's fields (each band's variance
after its series)."""

TICK_VIEWS = {"position": "position (deg)", "velocity": "velocity (deg/s)", "duty": "duty (fraction)"}
"""Each time-series view of an actuator's ticks → its name after the actuator's, with its unit."""

PLOT_AXES = {"velocity": ("time in window (s)", "velocity (deg/s)"),
             "position": ("time in window (s)", "position (deg)"),
             "residual": ("time in window (s)", "Kalman − model velocity (deg/s)"),
             "map": ("duty (fraction)", "f(u): steady-state velocity (deg/s)"),
             "replay_position": ("time since step (s)", "position (deg)"),
             "replay_duty": ("time since step (s)", "duty (fraction)")}
"""Each 2D plot's x and y titles, with their units."""


@dataclass(frozen=True)
class ReplayTrace:
    """One charted replay: controller, plant and step (``step`` is the entity name, e.g. ``advance_40``)."""

    controller: str
    plant: str
    step_deg: float
    step: str


@dataclass(frozen=True)
class ActuatorLayout:
    """What is logged of one actuator.

    ``position_band``: the channels carry ``position_std_deg``. ``measured``: the crank raster
    carries this actuator's readings. ``windows``: number of fits rows; ``models``: any of them
    with a model (status ok). ``parameters``: charted parameters (some finite value).
    ``traces``: step replays with traces; ``closed_loop``: plants with a ``bench_pi`` trace.
    ``metrics``: the replay metrics with some finite value. ``fit``: some window has a finite
    fit %; ``drift``: some window has a drift verdict (none without a drift stage).
    """

    name: str
    position_band: bool
    measured: bool
    windows: int
    models: bool
    parameters: tuple[str, ...]
    traces: tuple[ReplayTrace, ...]
    closed_loop: tuple[str, ...]
    metrics: tuple[str, ...]
    fit: bool = False
    drift: bool = False

    def banded(self, series: TickSeries) -> bool:
        """Whether ``series`` is drawn with its band: it has one, and its σ is in the channels
        (the position's is optional)."""
        return series.band is not None and (series.sigma != "position_std_deg" or self.position_band)


@dataclass(frozen=True)
class ChannelFacts:
    """What the layout needs to know of a recording's channels, gathered piece by piece
    (:meth:`seen`) as they are logged: ``actuators`` the source names (any order),
    ``position_band`` those whose frames carry ``position_std_deg``, ``measured`` those with a
    crank-event reading, ``engine`` the ``/engine`` columns with rows."""

    actuators: tuple[str, ...]
    position_band: frozenset[str] = frozenset()
    measured: frozenset[str] = frozenset()
    engine: frozenset[str] = frozenset()

    def seen(self, piece: Channels) -> ChannelFacts:
        """These facts and what ``piece`` shows."""
        band = {a for a, f in piece.actuators.items() if "position_std_deg" in f.columns}
        measured = {a for a in self.actuators if (reading := reading_column(a)) in piece.crank.columns
                    and piece.crank[reading].is_not_null().any()}
        engine = {c for c in paths.ENGINE_SERIES if c in piece.engine.columns and piece.engine.height}
        return replace(self, position_band=self.position_band | band, measured=self.measured | measured,
                       engine=self.engine | engine)


@dataclass(frozen=True)
class Layout:
    """What is logged of one recording: its actuators (inlet first) and the ``/engine``
    frame columns present."""

    actuators: tuple[ActuatorLayout, ...]
    engine: tuple[str, ...]


def recording_layout(channels: ChannelFacts, fits: pl.DataFrame | None, replay: pl.DataFrame | None,
                     trace_keys: list[tuple] | None) -> Layout:
    """The layout of a recording's ``.rrd`` from what its channels showed and its (checked)
    tables; ``trace_keys``: the :data:`~vctlog.viz.inputs.TRACE_KEYS` values of every replay
    trace (or None)."""
    actuators = []
    for a in ACTUATORS:
        if a not in channels.actuators:
            continue
        windows = fits.filter(pl.col("actuator") == a) if fits is not None else None
        n = windows.height if windows is not None else 0
        # replays are drawn per window: without the fits there is nowhere to put them
        actuators.append(ActuatorLayout(
            name=a,
            position_band=a in channels.position_band,
            measured=a in channels.measured,
            windows=n,
            models=n > 0 and bool((windows["status"] == "ok").any()),
            parameters=_charted_parameters(windows),
            traces=_traces(trace_keys, a) if n else (),
            closed_loop=_closed_loop(trace_keys, a) if n else (),
            metrics=_metrics(replay, a) if n else (),
            fit=n > 0 and any(windows[c].cast(pl.Float64).is_finite().any() for c in ("fit_train_pct", "fit_valid_pct")),
            drift=n > 0 and windows["drift_alarm"].is_not_null().any(),
        ))
    return Layout(tuple(actuators), tuple(c for c in paths.ENGINE_SERIES if c in channels.engine))


def _charted_parameters(windows: pl.DataFrame | None) -> tuple[str, ...]:
    if windows is None or windows.is_empty():
        return ()
    return tuple(
        p for p in paths.PARAMETERS
        if p in windows.columns and np.isfinite(windows[p].cast(pl.Float64).fill_null(np.nan).to_numpy()).any()
    )


def _traces(trace_keys: list[tuple] | None, a: str) -> tuple[ReplayTrace, ...]:
    if not trace_keys:
        return ()
    found = {(c, p, step) for actuator, _, c, p, step in trace_keys
             if actuator == a and c != CLOSED_LOOP and step is not None}
    return tuple(ReplayTrace(c, p, step, paths.step_name(step)) for c, p, step in sorted(found))


def _closed_loop(trace_keys: list[tuple] | None, a: str) -> tuple[str, ...]:
    if not trace_keys:
        return ()
    return tuple(sorted({p for actuator, _, c, p, _ in trace_keys if actuator == a and c == CLOSED_LOOP}))


def _metrics(replay: pl.DataFrame | None, a: str) -> tuple[str, ...]:
    if replay is None:
        return ()
    rows = replay.filter(pl.col("actuator") == a)
    return tuple(m for m in paths.METRICS if m in rows.columns and rows[m].cast(pl.Float64).is_finite().any())
