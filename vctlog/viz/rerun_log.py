"""One recording → Rerun: its channels, window fits, maps, parameters, drift and replays.

:func:`log_recording` writes everything of one recording, with its default blueprint
(:mod:`vctlog.viz.blueprint`), to a sink: an ``.rrd`` file (:class:`RrdFile`, written under a
temporary name and renamed into place when complete) or a running viewer
(:class:`LiveViewer`, Rerun's gRPC proxy URL). Each call uses its own
:class:`rerun.RecordingStream`, so one process can log many recordings, one after another or
from several threads. Names of timelines and entities: :mod:`vctlog.viz.paths`.

What is drawn, and from what:

- time series over ``recording_time``: the crank-event readings, the Kalman position and
  velocity with bands of ±``band_sigmas``·σ, the reference, the duty, the engine channels —
  every tick and every crank event, to :data:`~vctlog.viz.columns.CHANNEL_BITS` significant
  bits (far below any sensor's resolution; see :mod:`vctlog.viz.columns`);
- per window (at its end ``t_end_s``, on ``wall_clock`` too, and at its index on ``window``):
  the parameter estimates
  with ±``band_sigmas``·σ bands and drift markers, the fits, the drift alarm, a text log of
  status notes and drift alarms, the replay metrics;
- 2D plots of the *current* window (the latest one ending at or before the time cursor),
  over the time since its start: Kalman and model velocity and position, the identification
  part (first ``train_fraction`` of its ticks) and the validation part in two colours, the
  velocity residual, the closed-loop replay; and its step replays;
- the static map ``f`` of every window over duty, coloured by the window's oil temperature
  (blue cold → red hot), the current window's map highlighted.

Rerun's plots draw scalars against a timeline only, so the curves over the time within a
window or a step and over duty are line strips on a :class:`~vctlog.viz.canvas.Canvas`. Each of
them has a legend (a dot of every colour it uses with its name), each strip its name (shown on
hover), each view its units in its name; a curve leaving the plot's range runs along its border.

The window plots are the one place where samples are dropped, for display only: each of their
curves keeps at most ``window_plot_points`` samples, every k-th one and the last
(:func:`vctlog.viz.canvas.thinned`; 1500 of a 100 s window's 10 000 ticks: every 7th, 70 ms
apart, about three per pixel of a plot on screen). Overlapping windows repeat every tick
(twice with the default 100 s windows every 50 s; five times with a 20 s hop, where at full
resolution they doubled the file and the time to write it). ``window_plot_points=None`` keeps
every tick.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import polars as pl
import rerun as rr
from rerun.error_utils import catch_and_log_exceptions

from vctlog import ACTUATORS
from vctlog.atomic import atomic_path
from vctlog.channels import Channels
from vctlog.model import UNITS
from vctlog.viz import paths
from vctlog.viz.blueprint import default_blueprint
from vctlog.viz.canvas import Canvas, padded_range, thinned
from vctlog.viz.columns import CHANNEL_BITS, Times, line_strips, send_measurements, send_scalars
from vctlog.viz.inputs import checked_fits, checked_replay, checked_traces, trace_blocks
from vctlog.viz.layout import (
    CLOSED_LOOP,
    ENGINE_NAMES,
    STEP_METRICS,
    ActuatorLayout,
    Layout,
    recording_layout,
)
from vctlog.viz.windows import (
    WindowFit,
    duty_grid,
    sorted_windows,
    temperature_colors,
    window_fits,
    window_model,
)

APPLICATION_ID = "vctlog"
DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
LIVE_FLUSH_TIMEOUT_S = 60.0

KALMAN = (80, 160, 255)
MEASURED = (255, 200, 40)
REFERENCE = (190, 190, 190)
DUTY = (120, 220, 120)
TRAIN = (255, 140, 0)
VALID = (230, 60, 210)
CLOSED = (60, 220, 200)
DRIFT = (255, 50, 50)
HIGHLIGHT = (250, 225, 60)
"""The current window's map and captions (pure white draws broken in the 0.41 web viewer)."""
CONTROLLER_COLORS = {"pid": (100, 180, 255), "nli_pid": (255, 120, 60), CLOSED_LOOP: CLOSED}
OTHER_CONTROLLER = (200, 200, 120)



@dataclass(frozen=True)
class RrdFile:
    """Write to an ``.rrd`` file at ``path``: it appears complete or not at all."""

    path: Path


@dataclass(frozen=True)
class LiveViewer:
    """Stream to a running viewer: ``url`` is its gRPC proxy (``rerun+http://HOST:PORT/proxy``)."""

    url: str = DEFAULT_VIEWER_URL


Sink = RrdFile | LiveViewer


@dataclass(frozen=True)
class LogSettings:
    """``train_fraction``: share of each window's ticks that identified its model (the rest
    validates it; the identifier's setting). ``map_points``: duties the maps are drawn at.
    ``band_sigmas``: half-width of the uncertainty bands, in σ. ``window_plot_points``: most
    samples a curve of a window plot keeps (None: all; see the module docstring)."""

    train_fraction: float = 0.8
    map_points: int = 101
    band_sigmas: float = 2.0
    window_plot_points: int | None = 1500

    def __post_init__(self) -> None:
        if not 0.0 < self.train_fraction < 1.0:
            raise ValueError(f"train_fraction must lie strictly between 0 and 1, got {self.train_fraction}")
        if self.map_points < 2 or not self.band_sigmas > 0.0:
            raise ValueError("map_points must be ≥ 2 and band_sigmas > 0")
        if self.window_plot_points is not None and self.window_plot_points < 2:
            raise ValueError("window_plot_points must be ≥ 2 (or None: every tick)")


def log_recording(
    sink: Sink,
    channels: Channels,
    fits: pl.DataFrame | None = None,
    replay: pl.DataFrame | None = None,
    replay_traces: pl.DataFrame | None = None,
    *,
    name: str | None = None,
    settings: LogSettings = LogSettings(),
) -> Layout:
    """Log one recording to ``sink`` and return the layout of what was logged.

    ``channels``: the recording's channels (:func:`vctlog.channels.read_channels`); ``fits``,
    ``replay``: its fits and replay tables (docs/formats.md) or None; ``replay_traces``: the replay
    time series (:mod:`vctlog.viz.inputs`) or None. ``name``: shown in the viewer (default: the
    source file's stem). Tables are checked before anything is written (``ValueError``).
    A live viewer that cannot be reached, or does not take the data within a minute, raises
    ``ConnectionError`` (after the SDK's few seconds of retrying).
    """
    fits = checked_fits(fits) if fits is not None else None
    replay = checked_replay(replay) if replay is not None else None
    traces = checked_traces(replay_traces) if replay_traces is not None else None
    blocks = list(trace_blocks(traces)) if traces is not None else None
    layout = recording_layout(channels, fits, replay, [key for key, _ in blocks] if blocks else None)
    recording = _Recording(channels, fits, replay, traces, blocks or [], settings)
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    title = name or Path(channels.metadata.get("source", "")).stem or "recording"
    if isinstance(sink, RrdFile):
        with atomic_path(sink.path) as tmp:
            stream.save(tmp)
            try:
                _log(stream, layout, title, recording)
                stream.flush()
            finally:
                # closes the file and writes its footer: only then may it be renamed into place
                stream.disconnect()
    else:
        stream.connect_grpc(sink.url)
        try:
            _log(stream, layout, title, recording)
            stream.flush(timeout_sec=LIVE_FLUSH_TIMEOUT_S)
        except RuntimeError as e:  # what the SDK raises when the data cannot be delivered
            raise ConnectionError(f"the viewer at {sink.url} did not take the data: {e}") from e
        finally:
            stream.disconnect()
    return layout


@dataclass(frozen=True)
class _Recording:
    """The checked inputs of one :func:`log_recording` call; ``blocks``: the replay traces'
    ``(key, rows)`` (see :func:`~vctlog.viz.inputs.trace_blocks`)."""

    channels: Channels
    fits: pl.DataFrame | None
    replay: pl.DataFrame | None
    traces: pl.DataFrame | None
    blocks: list[tuple[tuple, slice]]
    settings: LogSettings

    @cached_property
    def trace_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The traces' ``t_s``, ``reference_deg``, ``position_deg``, ``duty``."""
        return tuple(self.traces[c].to_numpy() for c in ("t_s", "reference_deg", "position_deg", "duty"))


def _log(stream: rr.RecordingStream, layout: Layout, title: str, rec: _Recording) -> None:
    # strict (in this thread only): a call the SDK cannot log raises instead of warning, so a
    # file is complete or not written at all
    with catch_and_log_exceptions("vctlog.viz.log_recording", strict=True):
        _log_all(stream, layout, title, rec)


def _log_all(stream: rr.RecordingStream, layout: Layout, title: str, rec: _Recording) -> None:
    channels = rec.channels
    stream.send_blueprint(default_blueprint(layout, UNITS), make_active=True, make_default=True)
    stream.send_recording_name(title)
    if channels.start_ns:
        stream.send_recording_start_time_nanos(channels.start_ns)
    stream.send_property("vctlog", rr.AnyValues(**channels.metadata))
    # channels first: the SDK encodes and writes them on its own threads while the window
    # models below are simulated
    for a in layout.actuators:
        _log_channels(stream, a, channels, rec.settings)
    _log_engine(stream, layout, channels.engine)
    for a in layout.actuators:
        if rec.fits is None or not a.windows:
            continue
        windows = sorted_windows(rec.fits, a.name)
        rows = Times(_column(windows, "t_end_s"), channels.start_ns, np.arange(windows.height))
        fitted = window_fits(channels.actuators[a.name], windows, rec.settings.train_fraction)
        _log_window_table(stream, a, windows, rows, rec.settings)
        window_position = _log_window_plots(stream, a, channels.actuators[a.name], fitted, rows, rec.settings)
        _log_maps(stream, a, windows, rows, rec.settings)
        index = {t: i for i, t in enumerate(windows["t_start_s"].to_list())}
        if rec.traces is not None:
            _log_traces(stream, a, rec, index, rows, window_position)
        if rec.replay is not None:
            _log_metrics(stream, a, rec.replay.filter(pl.col("actuator") == a.name), index, rows)


# -- channels ---------------------------------------------------------------------------------

def _log_channels(stream: rr.RecordingStream, a: ActuatorLayout, channels: Channels,
                  settings: LogSettings) -> None:
    frame = channels.actuators[a.name]
    band = f" ±{settings.band_sigmas:g}σ"
    # recording_time only: a second timeline would double the index bytes, a third of the file;
    # wall_clock is on the per-window rows, where it tells when a window was recorded
    ticks = Times(frame["t_s"].to_numpy(), 0)

    if a.measured:
        crank = channels.crank.select("t_s", pl.col(f"{ACTUATORS[a.name]}_deg").alias("v")).drop_nulls()
        path = paths.position(a.name, "measured")
        stream.log(path, rr.SeriesPoints(names="crank-event reading", colors=[MEASURED], marker_sizes=1.5),
                   static=True)
        send_scalars(stream, path, Times(crank["t_s"].to_numpy(), 0), crank["v"].to_numpy(), CHANNEL_BITS)

    # the Kalman position and the reference as two series of one entity: they share the ticks,
    # whose time, row id and list offset are most of a row's bytes (a tenth of the file)
    path = paths.position(a.name, "tracking")
    stream.log(path, rr.Measurements.from_fields(names=["Kalman" + (band if a.position_band else ""), "reference"],
                                                 colors=[KALMAN, REFERENCE], units=["deg", "deg"]), static=True)
    tracking = np.column_stack((frame["position_deg"].to_numpy(), frame["reference_deg"].to_numpy()))
    sigma = (np.column_stack((frame["position_std_deg"].to_numpy(), np.full(frame.height, np.nan)))
             if a.position_band else None)
    send_measurements(stream, path, ticks, tracking, sigma, settings.band_sigmas, CHANNEL_BITS)

    path = paths.velocity(a.name)
    stream.log(path, rr.Measurements.from_fields(names=["Kalman" + band], colors=[KALMAN], units=["deg/s"]),
               static=True)
    send_measurements(stream, path, ticks, frame["velocity_deg_s"].to_numpy(),
                      frame["velocity_std_deg_s"].to_numpy(), settings.band_sigmas, CHANNEL_BITS)

    path = paths.duty(a.name)
    stream.log(path, rr.SeriesLines(names="duty", colors=[DUTY]), static=True)
    send_scalars(stream, path, ticks, frame["duty"].to_numpy(), CHANNEL_BITS)


def _log_engine(stream: rr.RecordingStream, layout: Layout, engine: pl.DataFrame) -> None:
    if not layout.engine:
        return
    ticks = Times(engine["t_s"].to_numpy(), 0)  # recording_time only, as the actuators' channels
    for column in layout.engine:
        label, unit, color = ENGINE_NAMES[column]
        path = paths.engine(paths.ENGINE_SERIES[column])
        stream.log(path, rr.SeriesLines(names=f"{label} ({unit})", colors=[color]), static=True)
        send_scalars(stream, path, ticks, _column(engine, column), CHANNEL_BITS)


# -- per-window table values ----------------------------------------------------------------

def _window_outcome(row: dict) -> str:
    """What happened to one window, in words: its status, fit % and residual verdict."""
    if row["status"] != "ok":
        return row["status"]
    said = ["identified"]
    fits = [(w, row.get(c)) for w, c in (("training", "fit_train_pct"), ("validation", "fit_valid_pct"))]
    fits = [f"{v:.0f} % {w}" for w, v in fits if v is not None and np.isfinite(v)]
    if fits:
        said.append("fit " + ", ".join(fits))
    if row.get("resid_white") is not None:
        said.append("residual white" if row["resid_white"] else "residual not white")
    return "; ".join(said)


def _column(frame: pl.DataFrame, name: str) -> np.ndarray:
    return frame[name].cast(pl.Float64).fill_null(np.nan).to_numpy()


def _log_window_table(stream: rr.RecordingStream, a: ActuatorLayout, windows: pl.DataFrame, rows: Times,
                      settings: LogSettings) -> None:
    drifting = [set(filter(None, (s or "").split(","))) for s in windows["drift_params"].to_list()]

    for p in a.parameters:
        path = paths.param(a.name, p)
        stream.log(path, rr.Measurements.from_fields(names=[f"{p} ±{settings.band_sigmas:g}σ"],
                                                     colors=[KALMAN], units=[UNITS[p]]),
                   static=True)
        values = _column(windows, p)
        sigma = _column(windows, f"{p}_std") if f"{p}_std" in windows.columns else None
        send_measurements(stream, path, rows, values, sigma, settings.band_sigmas)
        flagged = np.array([p in d for d in drifting]) & np.isfinite(values)
        if flagged.any():
            path = paths.param_drift(a.name, p)
            stream.log(path, rr.SeriesPoints(names=f"{p} drifting", colors=[DRIFT], marker_sizes=5.0),
                       static=True)
            send_scalars(stream, path, rows, np.where(flagged, values, np.nan))

    # views without data would be empty panels: fit % and drift verdicts only where there are some
    if a.fit:
        for part, column, color in (("train_pct", "fit_train_pct", TRAIN), ("valid_pct", "fit_valid_pct", VALID)):
            path = paths.fit(a.name, part)
            stream.log(path, rr.SeriesLines(names=f"fit {part.removesuffix('_pct')} (%)", colors=[color]),
                       static=True)
            send_scalars(stream, path, rows, _column(windows, column))
    if a.drift:
        path = paths.drift_alarm(a.name)
        stream.log(path, rr.SeriesPoints(names="drift alarm", colors=[DRIFT], marker_sizes=3.0), static=True)
        send_scalars(stream, path, rows, _column(windows, "drift_alarm"))

    notes, levels, at = [], [], []
    for i, row in enumerate(windows.iter_rows(named=True)):
        span = f"window {i} ({row['t_start_s']:g}–{row['t_end_s']:g} s)"
        notes.append(f"{span}: {_window_outcome(row)}")
        levels.append(rr.TextLogLevel.INFO if row["status"] == "ok" else rr.TextLogLevel.WARN)
        at.append(i)
        if row["drift_alarm"]:
            notes.append(f"{span}: drift alarm on {', '.join(sorted(drifting[i])) or 'unnamed parameters'}")
            levels.append(rr.TextLogLevel.ERROR)
            at.append(i)
    if notes:
        stream.send_columns(paths.text_log(a.name), indexes=rows.indexes(np.array(at)),
                            columns=rr.TextLog.columns(text=notes, level=levels))


# -- per-window plots ------------------------------------------------------------------------

def _send_strips(stream: rr.RecordingStream, path: str, rows: Times,
                 per_row: list[list[tuple[np.ndarray, np.ndarray]]],
                 colors: Sequence[tuple[int, int, int]], labels: Sequence[str], width_pt: float = 1.0,
                 draw_order: float = 10.0) -> None:
    """Line strips, ``per_row[i]`` being row i's strips (none: the row clears the previous
    window's, so a window without them shows none); colours and names per strip of a row (the
    names show on hover: drawn, they would sit in the middle of the plot)."""
    if not any(per_row):
        return
    stream.log(path, rr.LineStrips2D.from_fields(colors=list(colors), labels=list(labels), show_labels=False,
                                                 radii=rr.Radius.ui_points(width_pt), draw_order=draw_order),
               static=True)
    stream.send_columns(path, indexes=rows.indexes(), columns=[line_strips(per_row)])


def _log_window_plots(stream: rr.RecordingStream, a: ActuatorLayout, frame: pl.DataFrame,
                      fitted: tuple[WindowFit, ...], rows: Times, settings: LogSettings) -> Canvas:
    """Log the window plots; return the position plot's canvas (the closed-loop replay joins it)."""
    points = settings.window_plot_points

    length = max(w.t_end_s - w.t_start_s for w in fitted)
    x = [w.t_s - w.t_start_s for w in fitted]
    velocity = Canvas((0.0, length), padded_range(frame["velocity_deg_s"].to_numpy()))
    position = Canvas((0.0, length), padded_range(frame["position_deg"].to_numpy()))
    residuals = [w.residual_deg_s for w in fitted]
    sample = [r[::10] for r in residuals if r is not None]
    scale = float(np.percentile(np.abs(np.concatenate(sample)), 99.5)) if sample else 1.0
    scale = scale if np.isfinite(scale) and scale > 0.0 else 1.0
    residual = Canvas((0.0, length), (-1.2 * scale, 1.2 * scale))

    def velocity_parts(w: WindowFit, _: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        m = w.model_velocity_deg_s
        return (None, None) if m is None else (m[w.train], m[w.valid])

    def position_parts(w: WindowFit, _: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        m = w.model_position_deg
        return (None, None) if m is None else (m[w.train], w.validation_position_deg)

    def residual_parts(w: WindowFit, r: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        return (None, None) if r is None else (r[w.train], r[w.valid])

    train, valid = ("model, training", TRAIN), ("model, validation", VALID)
    closed = [("closed-loop replay", CLOSED)] if a.closed_loop else []
    for plot, canvas, kalman, model, legend in (
        ("velocity", velocity, [w.velocity_deg_s for w in fitted], velocity_parts,
         [("Kalman", KALMAN), train, valid]),
        ("position", position, [w.position_deg for w in fitted], position_parts,
         [("Kalman", KALMAN), train, valid, *closed]),
        ("residual", residual, None, residual_parts, [("training part", TRAIN), ("validation part", VALID)]),
    ):
        def strip(xs: np.ndarray, y: np.ndarray | None, canvas: Canvas = canvas) -> list[tuple[np.ndarray, np.ndarray]]:
            return [] if y is None or y.size < 2 else [thinned(xs, canvas.clip(y), points)]

        canvas.log(stream, paths.model_canvas(a.name, plot), legend)
        names = {color: name for name, color in legend}
        if kalman is not None:
            _send_strips(stream, paths.model_series(a.name, plot, "kalman"), rows,
                         [strip(xs, ys) for xs, ys in zip(x, kalman, strict=True)], [KALMAN], [names[KALMAN]])
        parts = [model(w, r) for w, r in zip(fitted, residuals, strict=True)]
        for k, (series, color) in enumerate((("train", TRAIN), ("valid", VALID))):
            _send_strips(stream, paths.model_series(a.name, plot, series), rows,
                         [strip(xs[w.train if k == 0 else w.valid], ys[k])
                          for w, xs, ys in zip(fitted, x, parts, strict=True)],
                         [color], [names[color]], 1.5)
    _send_captions(stream, paths.model_canvas(a.name, "velocity"), rows, velocity,
                   [f"window {w.index}: {w.t_start_s:g}–{w.t_end_s:g} s, {w.status}" for w in fitted])
    return position


def _send_captions(stream: rr.RecordingStream, canvas_path: str, rows: Times, canvas: Canvas,
                   labels: list[str]) -> None:
    """A caption per window above the canvas, naming the window shown."""
    path = paths.caption(canvas_path)
    stream.log(path, rr.Points2D.from_fields(colors=[HIGHLIGHT], radii=rr.Radius.ui_points(0.1),
                                             show_labels=True), static=True)
    stream.send_columns(path, indexes=rows.indexes(), columns=rr.Points2D.columns(
        positions=np.tile(np.float32(canvas.header), (len(labels), 1)), labels=labels))


def _log_maps(stream: rr.RecordingStream, a: ActuatorLayout, windows: pl.DataFrame, rows: Times,
              settings: LogSettings) -> None:
    grid = duty_grid(windows, settings.map_points)
    maps = [m.f(grid) if (m := window_model(row)) is not None else None for row in windows.iter_rows(named=True)]
    drawn = [m for m in maps if m is not None]
    if not drawn:
        return
    temp = _column(windows, "oil_temp_c")
    known = temp[np.isfinite(temp)]
    lo, hi = (float(known.min()), float(known.max())) if known.size else (0.0, 0.0)
    colors = temperature_colors(temp, lo, hi)
    canvas = Canvas((float(grid[0]), float(grid[-1])), padded_range(np.concatenate(drawn)))
    # the windows' colours run over a scale: the legend shows five points of it
    scale = np.linspace(lo, hi, 5) if hi > lo else np.array([lo])
    canvas.log(stream, paths.map_canvas(a.name),
               [("current window", HIGHLIGHT),
                *zip([f"{t:.0f} °C" for t in scale], map(tuple, temperature_colors(scale, lo, hi).tolist()))])
    shown = [i for i, m in enumerate(maps) if m is not None]
    # one entity, one strip per window: its instance number is the window's index
    stream.log(paths.map_windows(a.name),
               rr.LineStrips2D([np.column_stack((grid, maps[i])) for i in shown], colors=colors[shown],
                               labels=[f"window {i}, {temp[i]:.0f} °C" for i in shown], show_labels=False,
                               radii=rr.Radius.ui_points(1.0)),
               rr.AnyValues(window_index=np.array(shown, dtype=np.int64)), static=True)
    _send_strips(stream, paths.map_current(a.name), rows,
                 [[(grid, m)] if m is not None else [] for m in maps], [HIGHLIGHT], ["current window"], 2.5, 20.0)


# -- replays ---------------------------------------------------------------------------------

def _replay_color(controller: str, step_deg: float | None) -> tuple[int, int, int]:
    """The controller's colour; darker for a retarding (negative) step, to tell the two apart."""
    base = CONTROLLER_COLORS.get(controller, OTHER_CONTROLLER)
    return tuple(round(0.6 * c) for c in base) if step_deg is not None and step_deg < 0 else base


def _replay_name(controller: str, step_deg: float) -> str:
    """The legend's name of :func:`_replay_color`'s colour."""
    return f"{controller}, {'advance' if step_deg > 0 else 'retard'} steps"


def _window_of(index: dict[float, int], actuator: str, t_start_s: float) -> int:
    try:
        return index[t_start_s]
    except KeyError:
        raise ValueError(f"replay of {actuator} window t_start_s={t_start_s:g} has no row in the fits table") from None


def _log_traces(stream: rr.RecordingStream, a: ActuatorLayout, rec: _Recording, index: dict[float, int],
                rows: Times, window_position: Canvas) -> None:
    t, ref, pos, duty = rec.trace_arrays
    points = rec.settings.window_plot_points
    by_key: dict[tuple[str, str, float | None], dict[int, slice]] = {}
    for (actuator, t_start, controller, plant, step), block in rec.blocks:
        if actuator == a.name:
            by_key.setdefault((controller, plant, step), {})[_window_of(index, a.name, t_start)] = block

    def strip(b: slice, y: np.ndarray, canvas: Canvas) -> tuple[np.ndarray, np.ndarray]:
        return thinned(t[b], canvas.clip(y[b]), points)

    n = len(rows)
    if a.traces:
        steps = np.concatenate([np.arange(b.start, b.stop) for (c, _, _), per in by_key.items()
                                if c != CLOSED_LOOP for b in per.values()])
        t_max = max(float(t[steps].max()), 1e-3)
        position = Canvas((0.0, t_max), padded_range(np.concatenate((ref[steps], pos[steps]))))
        duties = Canvas((0.0, t_max), padded_range(duty[steps]))
        # one entry per colour: the plants share their controller's
        legend = dict.fromkeys((_replay_name(tr.controller, tr.step_deg), _replay_color(tr.controller, tr.step_deg))
                               for tr in a.traces)
        position.log(stream, paths.replay_canvas(a.name, "position"), [("reference", REFERENCE), *legend])
        duties.log(stream, paths.replay_canvas(a.name, "duty"), list(legend))
    for trace in a.traces:
        blocks = [by_key.get((trace.controller, trace.plant, trace.step_deg), {}).get(i) for i in range(n)]
        color = _replay_color(trace.controller, trace.step_deg)
        key = (trace.controller, trace.plant, trace.step)
        name = " ".join(key)
        _send_strips(stream, paths.replay_trace(a.name, "position", *key), rows,
                     [[strip(b, ref, position), strip(b, pos, position)] if b else [] for b in blocks],
                     [REFERENCE, color], [f"reference of {name}", name])
        _send_strips(stream, paths.replay_trace(a.name, "duty", *key), rows,
                     [[strip(b, duty, duties)] if b else [] for b in blocks], [color], [name])
    for plant in a.closed_loop:
        blocks = [by_key.get((CLOSED_LOOP, plant, None), {}).get(i) for i in range(n)]
        _send_strips(stream, paths.model_series(a.name, "position", f"closed_loop_{plant}"), rows,
                     [[strip(b, pos, window_position)] if b else [] for b in blocks], [CLOSED],
                     [f"closed-loop replay ({plant})"], 1.5)


def _log_metrics(stream: rr.RecordingStream, a: ActuatorLayout, replay: pl.DataFrame, index: dict[float, int],
                 rows: Times) -> None:
    for metric in a.metrics:
        per_step = metric in STEP_METRICS
        keys = ["controller", "plant", "step_deg"] if per_step else ["controller", "plant"]
        values = (replay.filter(pl.col(metric).cast(pl.Float64).is_finite())
                  .group_by([*keys, "t_start_s"], maintain_order=True)
                  .agg(pl.col(metric).cast(pl.Float64).first()))
        for key, group in values.partition_by(keys, as_dict=True, maintain_order=True).items():
            if per_step and key[2] is None:
                continue
            step = paths.step_name(key[2]) if per_step else None
            path = paths.replay_metric(a.name, metric, key[0], key[1], step)
            label = " ".join(filter(None, (key[0], key[1], step)))
            stream.log(path, rr.SeriesLines(names=label, colors=[_replay_color(key[0], key[2] if per_step else None)]),
                       static=True)
            per_window = np.full(len(rows), np.nan)  # a window without the figure has no row
            per_window[[_window_of(index, a.name, t) for t in group["t_start_s"].to_list()]] = group[metric].to_numpy()
            send_scalars(stream, path, rows, per_window)
