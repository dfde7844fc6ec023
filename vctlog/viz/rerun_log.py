"""One recording → Rerun: its channels, window fits, maps, parameters, drift and replays.

:func:`log_recording` writes everything of one recording, with its default blueprint
(:mod:`vctlog.viz.blueprint`), to a sink: an ``.rrd`` file (:class:`RrdFile`, written under a
temporary name and renamed into place when complete) or a running viewer
(:class:`LiveViewer`, Rerun's gRPC proxy URL). Each call uses its own
:class:`rerun.RecordingStream`, so one process can log many recordings, one after another or
from several threads. Names of timelines and entities: :mod:`vctlog.viz.paths`.

An ``.rrd`` that lands beside its recording's channels file leaves the channels' series to it
(they are most of the bytes, and the channels file holds them already): :func:`log_channels`
sends them into the same recording when the file is viewed (:func:`vctlog.viz.view`), and
:func:`left_channels` tells which file that is.

The channels are gone through once, in pieces (:meth:`vctlog.channels.Channels.pieces`, the
same for a file opened with :func:`vctlog.channels.open_channels`), and the replay traces in
batches: each piece's series are sent as they come, each window's plots as soon as the channels
have passed its end, and the blueprint last (it depends on what the channels hold; a live
viewer also gets one of what the first piece shows before its data). What is
held at a time is a piece and a window's ticks, whatever the recording's length, and the file's
content does not depend on the source or the pieces' length.

What is drawn, and from what:

- time series over ``recording_time``: the crank-event readings, the Kalman position and
  velocity with bands of ±``band_sigmas``·σ, the reference, the duty, the engine channels —
  every crank event, and every tick but those inside a run of equal rows, which the line
  between the run's ends draws exactly (:class:`~vctlog.viz.columns.Runs`); to
  :data:`~vctlog.viz.columns.CHANNEL_BITS` significant bits (far below any sensor's
  resolution; see :mod:`vctlog.viz.columns`);
- per window (at its end ``t_end_s``, on ``wall_clock`` too, and at its index on ``window``):
  the parameter estimates
  with ±``band_sigmas``·σ bands and drift markers, the fits, the drift alarm, a text log of
  status notes and drift alarms, the replay metrics;
- 2D plots of the *current* window (the latest one ending at or before the time cursor),
  over the time since its start, on that window's ranges (its Kalman velocity and position,
  its residual): Kalman and model velocity and position, the identification
  part (first ``train_fraction`` of its ticks) and the validation part in two colours, the
  velocity residual, the closed-loop replay; and its step replays;
- the static map ``f`` of every window over duty, coloured by the window's oil temperature
  (blue cold → red hot), the current window's map highlighted.

Rerun's plots draw scalars against a timeline only, so the curves over the time within a
window or a step and over duty are line strips on a :class:`~vctlog.viz.canvas.Canvas`. Each of
them has a legend (a dot of every colour it uses with its name), each strip its name (shown on
hover), each view its units in its name; a curve leaving the plot's range runs along its border.

The window plots are the one place where samples are dropped, for display only: a curve
across a whole plot keeps at most ``window_plot_points`` samples, the lowest and the highest of
each run of consecutive ones and the first and last (:func:`vctlog.viz.canvas.thinned`; at
most 1000 of a 100 s window's 10 000 ticks: 477 runs of 210 ms, about one per pixel of a plot
on screen, so every peak of a step's velocity stays, which every 7th tick of 1500 missed when
it lasted less than 70 ms; a gap keeps its NaN), and a curve over part of it as many for its
part (the validation part, a fifth of the window, 200). Overlapping windows repeat every tick
(twice with the default 100 s windows every 50 s; five times with a 20 s hop, where at full
resolution they doubled the file and the time to write it). ``window_plot_points=None`` keeps
every tick.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TypeVar

import numpy as np
import polars as pl
import rerun as rr
from rerun.error_utils import catch_and_log_exceptions

from vctlog import ACTUATORS
from vctlog.atomic import atomic_path
from vctlog.channels import PIECE_S, Channels, ChannelSource, reading_column, window_slicer
from vctlog.model import UNITS
from vctlog.viz import paths
from vctlog.viz.blueprint import default_blueprint
from vctlog.viz.canvas import Canvas, padded_range, thinned
from vctlog.viz.columns import (
    CHANNEL_BITS,
    Runs,
    Times,
    WindowRows,
    band_variances,
    end_scalars,
    end_ticks,
    line_strips,
    send_measurements,
    send_scalars,
    send_ticks,
)
from vctlog.viz.inputs import checked_fits, checked_replay, checked_traces, significant, streamed_traces, trace_keys
from vctlog.viz.layout import (
    CLOSED_LOOP,
    ENGINE_NAMES,
    KALMAN,
    REFERENCE,
    STEP_METRICS,
    TICK_SERIES,
    ActuatorLayout,
    ChannelFacts,
    Layout,
    recording_layout,
)
from vctlog.viz.settings import LogSettings
from vctlog.viz.windows import (
    duty_grid,
    sorted_windows,
    temperature_colors,
    window_fits,
    window_model,
)

APPLICATION_ID = "vctlog"
PROPERTY = "vctlog"
"""The recording property that holds the channels file's metadata record (``/__properties/vctlog``)."""
CHANNELS_FILE_PROPERTY = "channels_file"
"""The key of :data:`PROPERTY` naming the channels file an ``.rrd`` left the channels' series to."""
BAND_SIGMAS_PROPERTY = "channels_band_sigmas"
"""The key of :data:`PROPERTY` with the ``band_sigmas`` those series are to be drawn with."""
DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
LIVE_FLUSH_TIMEOUT_S = 60.0

MEASURED = (255, 200, 40)
TRAIN = (255, 140, 0)
VALID = (230, 60, 210)
CLOSED = (60, 220, 200)
DRIFT = (255, 50, 50)
HIGHLIGHT = (250, 225, 60)
"""The current window's map and captions (pure white draws broken in the 0.41 web viewer)."""
CONTROLLER_COLORS = {"pid": (100, 180, 255), "nli_pid": (255, 120, 60), CLOSED_LOOP: CLOSED}
OTHER_CONTROLLER = (200, 200, 120)
_T = TypeVar("_T")
TRACES_SENT_TOGETHER = 256
"""Replay traces whose rows are sent together (:class:`~vctlog.viz.columns.WindowRows`): their
thinned strips take a few MB, and fewer would make smaller chunks, each with its own schema."""



@dataclass(frozen=True)
class RrdFile:
    """Write to an ``.rrd`` file at ``path``: it appears complete or not at all."""

    path: Path


@dataclass(frozen=True)
class LiveViewer:
    """Stream to a running viewer: ``url`` is its gRPC proxy (``rerun+http://HOST:PORT/proxy``)."""

    url: str = DEFAULT_VIEWER_URL


Sink = RrdFile | LiveViewer


def log_recording(
    sink: Sink,
    channels: ChannelSource,
    fits: pl.DataFrame | None = None,
    replay: pl.DataFrame | None = None,
    replay_traces: pl.DataFrame | pl.LazyFrame | None = None,
    *,
    name: str | None = None,
    settings: LogSettings = LogSettings(),
    piece_s: float = PIECE_S,
    channels_file: str | None = None,
) -> Layout:
    """Log one recording to ``sink`` and return the layout of what was logged.

    ``channels``: the recording's channels, in memory (:func:`vctlog.channels.read_channels`)
    or in their file (:func:`vctlog.channels.open_channels`), gone through once in pieces of
    ``piece_s`` (s): what is held at a time does not grow with the recording, and the file's
    content is the same whichever the source and the piece length. ``channels_file``: the name
    of a channels file in the ``.rrd``'s folder that holds these channels; the ``.rrd`` then
    leaves the channels' series to it (unless ``settings.channels_in_file``; a live viewer
    gets them anyway): its ``vctlog`` property names the file (:data:`CHANNELS_FILE_PROPERTY`)
    and :func:`log_channels` adds them, as ``vctlog view`` does. ``fits``, ``replay``: its
    fits and replay tables (docs/formats.md) or None; ``replay_traces``: the replay time series
    (:mod:`vctlog.viz.inputs`), a frame or a lazy one read in batches (``pl.scan_parquet``), or
    None. ``name``: shown in the viewer (default: the source file's stem). Tables are checked
    before anything is written (``ValueError``; the traces' order as they are read, and then
    nothing is left behind). A live viewer that cannot be reached, or does not take the data
    within a minute, raises ``ConnectionError`` (after the SDK's few seconds of retrying).
    """
    fits = checked_fits(fits) if fits is not None else None
    replay = checked_replay(replay) if replay is not None else None
    traces = checked_traces(replay_traces.lazy()) if replay_traces is not None else None
    keys = trace_keys(traces) if traces is not None else None
    left_to = channels_file if isinstance(sink, RrdFile) and not settings.channels_in_file else None
    recording = _Recording(channels, fits, replay, traces, keys or None, settings, piece_s, left_to)
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    title = name or Path(channels.metadata.get("source", "")).stem or "recording"
    return _logged(stream, sink, lambda live: _log_all(stream, title, recording, live))


def log_channels(sink: Sink, channels: ChannelSource, recording_id: str, *,
                 settings: LogSettings = LogSettings(), piece_s: float = PIECE_S) -> None:
    """Log only the channels' series of a recording into the recording ``recording_id`` (of the
    ``vctlog`` application), as :func:`log_recording` logs them: what an ``.rrd`` that left them
    to its channels file (:func:`left_channels`, whose ``settings`` they take) lacks, sent to
    the viewer that shows it. ``sink`` and its errors as there."""
    # no properties of its own: the SDK's would replace the recording's start time with now
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, send_properties=False)

    def log(live: bool) -> None:
        series = _ChannelSeries(stream, channels.actuators, settings, _Styles(stream))
        for piece in channels.pieces(piece_s):
            series.add(piece)
        series.end()

    _logged(stream, sink, log)


@dataclass(frozen=True)
class LeftChannels:
    """What an ``.rrd`` says of the channels' series it left to its channels file
    (:func:`left_channels`): the recording they join, the file (in the ``.rrd``'s folder; it
    may be missing), the metadata record of the channels the ``.rrd`` was made from (the file
    must still hold those) and the settings their series are drawn with."""

    recording_id: str
    path: Path
    metadata: dict[str, str]
    settings: LogSettings

    def matches(self, channels: ChannelSource) -> bool:
        """Whether ``channels`` are those the ``.rrd`` was made from (their metadata record)."""
        return channels.metadata == self.metadata


def left_channels(rrd: Path) -> LeftChannels | None:
    """What the ``.rrd`` at ``rrd`` left to its channels file (see :func:`log_recording`), or
    None when it holds its channels. Reads the file's manifest and properties only;
    ``ValueError`` for a file whose properties cannot be read."""
    from rerun.chunk import RrdReader

    try:
        reader = RrdReader(rrd)
        recordings = reader.recordings()
        if not recordings:
            raise ValueError("no recording in this file")
        store = reader.store(store=recordings[0])
        chunks = store.stream().filter(content=f"/__properties/{PROPERTY}", is_static=True).to_chunks()
    except (RuntimeError, OSError) as e:  # what the SDK raises for a file it cannot read
        raise ValueError(str(e)) from None
    fields: dict[str, object] = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        fields.update({n: batch.column(n).to_pylist()[-1][0] for n in batch.schema.names if not n.startswith("rerun.")})
    name = fields.pop(CHANNELS_FILE_PROPERTY, None)
    if name is None:
        return None
    settings = LogSettings(band_sigmas=float(fields.pop(BAND_SIGMAS_PROPERTY)))
    return LeftChannels(recordings[0].recording_id, rrd.parent / str(name),
                        {k: str(v) for k, v in fields.items()}, settings)


def _logged(stream: rr.RecordingStream, sink: Sink, log: Callable[[bool], _T]) -> _T:
    """``log(live)`` run on ``stream`` connected to ``sink``: a file appears complete or not at
    all; a live viewer that does not take the data raises ``ConnectionError``."""
    if isinstance(sink, RrdFile):
        with atomic_path(sink.path) as tmp:
            stream.save(tmp)
            try:
                done = _strictly(log, False)
                stream.flush()
            finally:
                # closes the file and writes its footer: only then may it be renamed into place
                stream.disconnect()
        return done
    try:
        stream.connect_grpc(sink.url)
        done = _strictly(log, True)
        stream.flush(timeout_sec=LIVE_FLUSH_TIMEOUT_S)
    except RuntimeError as e:  # what the SDK raises when the data cannot be delivered
        raise ConnectionError(f"the viewer at {sink.url} did not take the data: {e}") from e
    finally:
        stream.disconnect()
    return done


@dataclass(frozen=True)
class _Recording:
    """The checked inputs of one :func:`log_recording` call; ``trace_keys``: every replay
    trace's key (see :func:`~vctlog.viz.inputs.trace_keys`), None without any."""

    channels: ChannelSource
    fits: pl.DataFrame | None
    replay: pl.DataFrame | None
    traces: pl.LazyFrame | None
    trace_keys: list[tuple] | None
    settings: LogSettings
    piece_s: float
    channels_file: str | None
    """The channels file (in the ``.rrd``'s folder) the channels' series are left to, or None."""

    def layout(self, channels: ChannelFacts) -> Layout:
        return recording_layout(channels, self.fits, self.replay, self.trace_keys)


@dataclass(frozen=True)
class _Styles:
    """An entity's static style, logged with its first data (an entity without data has none)."""

    stream: rr.RecordingStream
    logged: set[str] = field(default_factory=set)

    def __call__(self, path: str, *archetypes: rr.AsComponents) -> None:
        if path not in self.logged:
            self.stream.log(path, *archetypes, static=True)
            self.logged.add(path)


def _strictly(log: Callable[[bool], _T], live: bool) -> _T:
    # strict (in this thread only): a call the SDK cannot log raises instead of warning, so a
    # file is complete or not written at all
    with catch_and_log_exceptions("vctlog.viz.log_recording", strict=True):
        return log(live)


def _log_all(stream: rr.RecordingStream, title: str, rec: _Recording, live: bool) -> Layout:
    channels = rec.channels
    stream.send_recording_name(title)
    if channels.start_ns:
        stream.send_recording_start_time_nanos(channels.start_ns)
    left_to = ({CHANNELS_FILE_PROPERTY: rec.channels_file, BAND_SIGMAS_PROPERTY: rec.settings.band_sigmas}
               if rec.channels_file else {})
    stream.send_property(PROPERTY, rr.AnyValues(**channels.metadata, **left_to))
    facts = ChannelFacts(tuple(channels.actuators))
    # what the tables say is known now; what the channels hold, once they have been through
    layout = rec.layout(facts)
    style = _Styles(stream)
    series = None if rec.channels_file else _ChannelSeries(stream, channels.actuators, rec.settings, style)
    out = WindowRows(stream)
    plots = {a.name: _WindowPlots(out, style, a, sorted_windows(rec.fits, a.name), channels.start_ns,
                                  rec.settings)
             for a in layout.actuators if rec.fits is not None and a.windows}
    for n, piece in enumerate(channels.pieces(rec.piece_s)):
        facts = facts.seen(piece)
        if live and n == 0:
            # a viewer plots the ticks' fields only as the layout says: a live one gets the layout
            # of what the first piece shows before its data, and the final one at the end
            _send_layout(stream, rec, facts, final=False)
        if series is not None:
            series.add(piece)
        for a in layout.actuators:
            if a.name in plots:
                plots[a.name].add(piece.actuators[a.name])
    if series is not None:
        series.end()
    for a in layout.actuators:
        if a.name not in plots:
            continue
        plot = plots[a.name]
        plot.finish()
        _log_window_table(stream, a, plot.windows, plot.rows, rec.settings)
        _log_maps(stream, style, a, plot.windows, plot.rows, rec.settings)
        if rec.replay is not None:
            _log_metrics(stream, a, rec.replay.filter(pl.col("actuator") == a.name), plot.index, plot.rows)
    if rec.traces is not None:
        _log_traces(stream, out, style, layout, plots, rec)
    # sent last: it depends on what the channels held
    return _send_layout(stream, rec, facts, final=True)


def _send_layout(stream: rr.RecordingStream, rec: _Recording, facts: ChannelFacts, final: bool) -> Layout:
    """The blueprint of what ``facts`` show, made active (and the default, the one a reset of the
    layout goes back to, if ``final``); its layout."""
    layout = rec.layout(facts)
    stream.send_blueprint(default_blueprint(layout, UNITS, rec.settings.band_sigmas), make_active=True,
                          make_default=final)
    return layout


# -- channels ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class _ChannelRuns:
    """The :class:`~vctlog.viz.columns.Runs` of every line of the channels (not of the crank
    events: their points are each drawn), by entity, and the fields of its ticks (None: scalars)."""

    lines: dict[str, tuple[Runs, list[str] | None]] = field(default_factory=dict)

    def __call__(self, path: str, fields: list[str] | None = None) -> Runs:
        return self.lines.setdefault(path, (Runs(), fields))[0]

    def end(self, stream: rr.RecordingStream) -> None:
        """Send every line's last row: the channels have ended."""
        for path, (runs, fields) in self.lines.items():
            if fields is None:
                end_scalars(stream, path, runs)
            else:
                end_ticks(stream, path, runs, fields)


class _ChannelSeries:
    """The channels' series of a recording's ``actuators`` (any order), logged piece by piece
    (:meth:`add`) and ended (:meth:`end`)."""

    def __init__(self, stream: rr.RecordingStream, actuators: Sequence[str], settings: LogSettings,
                 style: _Styles):
        self.stream, self.settings, self.style = stream, settings, style
        self.actuators = [a for a in ACTUATORS if a in actuators]
        self.runs = _ChannelRuns()

    def add(self, piece: Channels) -> None:
        for a in self.actuators:
            _log_channels(self.stream, self.style, self.runs, a, piece, self.settings)
        _log_engine(self.stream, self.style, self.runs, piece.engine)

    def end(self) -> None:
        self.runs.end(self.stream)


def _log_channels(stream: rr.RecordingStream, style: _Styles, runs: _ChannelRuns, a: str, piece: Channels,
                  settings: LogSettings) -> None:
    """One piece of an actuator's channels."""
    frame = piece.actuators[a]
    # recording_time only: a second timeline would double the index bytes, a third of the file;
    # wall_clock is on the per-window rows, where it tells when a window was recorded
    ticks = Times(frame["t_s"].to_numpy(), 0)

    reading = reading_column(a)
    if reading in piece.crank.columns:
        crank = piece.crank.select("t_s", pl.col(reading).alias("v")).drop_nulls()
        path = paths.position(a, "measured")
        if crank.height:
            style(path, rr.SeriesPoints(names="crank-event reading", colors=[MEASURED], marker_sizes=1.5))
        send_scalars(stream, path, Times(crank["t_s"].to_numpy(), 0), crank["v"].to_numpy(), CHANNEL_BITS)
    if not frame.height:
        return

    # every series of the tick in one row: a row's time, row id and list offset took more bytes
    # than its values. Their names, colours and units are in the blueprint, which maps each
    # view to its fields; a σ not in the channels (the position's is optional) is a band of 0
    fields = {}
    for series in TICK_SERIES:
        fields[series.column] = significant(frame[series.column].to_numpy(), CHANNEL_BITS)
        if series.band is not None:
            sigma = frame[series.sigma].to_numpy() if series.sigma in frame.columns else np.zeros(frame.height)
            fields[series.band] = band_variances(sigma, settings.band_sigmas, CHANNEL_BITS)
    path = paths.channels(a)
    send_ticks(stream, path, ticks, fields, runs(path, list(fields)))


def _log_engine(stream: rr.RecordingStream, style: _Styles, runs: _ChannelRuns, engine: pl.DataFrame) -> None:
    """One piece of the engine channels."""
    if not engine.height:
        return
    ticks = Times(engine["t_s"].to_numpy(), 0)  # recording_time only, as the actuators' channels
    for column in paths.ENGINE_SERIES:
        if column not in engine.columns:
            continue
        label, unit, color = ENGINE_NAMES[column]
        path = paths.engine(paths.ENGINE_SERIES[column])
        style(path, rr.SeriesLines(names=f"{label} ({unit})", colors=[color]))
        send_scalars(stream, path, ticks, _column(engine, column), CHANNEL_BITS, runs(path))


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

def _strips_style(style: _Styles, path: str, colors: Sequence[tuple[int, int, int]], labels: Sequence[str],
                  width_pt: float = 1.0, draw_order: float = 10.0) -> None:
    """Colours and names per strip of a row (the names show on hover: drawn, they would sit in
    the middle of the plot)."""
    if path in style.logged:
        return  # (made only once: the SDK takes a while to make one)
    style(path, rr.LineStrips2D.from_fields(colors=list(colors), labels=list(labels), show_labels=False,
                                            radii=rr.Radius.ui_points(width_pt), draw_order=draw_order))


class _WindowPlots:
    """One actuator's window plots, each window's drawn as soon as the channels have come by
    its end (:meth:`add`, then :meth:`finish`): only the ticks since the start of the first
    window not drawn yet are held, a window's worth and a piece.

    Each window's plots have their own ranges, those of its Kalman velocity and position and of
    its residual: a range over the whole recording would have to wait for its end.
    """

    def __init__(self, out: WindowRows, style: _Styles, a: ActuatorLayout, windows: pl.DataFrame,
                 start_ns: int, settings: LogSettings):
        self.out, self.style, self.a, self.windows, self.settings = out, style, a, windows, settings
        self.rows = Times(_column(windows, "t_end_s"), start_ns, np.arange(windows.height))
        self.index = {t: i for i, t in enumerate(windows["t_start_s"].to_list())}
        """Window start ``t_start_s`` → the window's index."""
        self.position: dict[int, Canvas] = {}
        """Window index → its position plot (the closed-loop replay joins it)."""
        self._starts, self._ends = _column(windows, "t_start_s"), _column(windows, "t_end_s")
        self._next = 0
        self._held: pl.DataFrame | None = None

    def add(self, frame: pl.DataFrame) -> None:
        """The actuator's next piece of channels: draws every window it completes."""
        held = frame if self._held is None else pl.concat([self._held, frame])
        if held.height:
            while self._next < len(self.rows) and self._ends[self._next] <= held["t_s"][-1]:
                self._draw(self._next, held)
                self._next += 1
        first = self._starts[self._next] if self._next < len(self.rows) else np.inf
        self._held = held.slice(int(np.searchsorted(held["t_s"].to_numpy(), first, side="left")))
        self.out.send()

    def finish(self) -> None:
        """The channels have ended: the windows left are drawn with what there is of them."""
        held = self._held if self._held is not None else pl.DataFrame(schema={"t_s": pl.Float64})
        for i in range(self._next, len(self.rows)):
            self._draw(i, held)
        self._next, self._held = len(self.rows), None
        self.out.send()

    def _draw(self, i: int, held: pl.DataFrame) -> None:
        row = self.windows.slice(i, 1)
        ticks = window_slicer(held)(float(self._starts[i]), float(self._ends[i])) if held.height else held
        [w] = window_fits(_window_frame(ticks), row, self.settings.train_fraction)
        w = replace(w, index=i)
        out, a, points = self.out, self.a, self.settings.window_plot_points
        x = w.t_s - w.t_start_s
        length = w.t_end_s - w.t_start_s
        residual = w.residual_deg_s
        scale = float(np.percentile(np.abs(residual[::10]), 99.5)) if residual is not None and residual.size else 1.0
        scale = scale if np.isfinite(scale) and scale > 0.0 else 1.0
        velocity = Canvas((0.0, length), padded_range(w.velocity_deg_s))
        position = self.position[i] = Canvas((0.0, length), padded_range(w.position_deg))
        m, mp = w.model_velocity_deg_s, w.model_position_deg
        train, valid = ("model, training", TRAIN), ("model, validation", VALID)
        closed = [("closed-loop replay", CLOSED)] if a.closed_loop else []
        for plot, canvas, kalman, parts, legend in (
            ("velocity", velocity, w.velocity_deg_s, None if m is None else (m[w.train], m[w.valid]),
             [("Kalman", KALMAN), train, valid]),
            ("position", position, w.position_deg, None if mp is None else (mp[w.train], w.validation_position_deg),
             [("Kalman", KALMAN), train, valid, *closed]),
            ("residual", Canvas((0.0, length), (-1.2 * scale, 1.2 * scale)), None,
             None if residual is None else (residual[w.train], residual[w.valid]),
             [("training part", TRAIN), ("validation part", VALID)]),
        ):
            def strip(xs: np.ndarray, y: np.ndarray | None, canvas: Canvas = canvas) -> list[tuple[np.ndarray, np.ndarray]]:
                return [] if y is None or y.size < 2 else [thinned(xs, canvas.clip(y), _share(points, xs, length))]

            for path, archetypes in canvas.parts(paths.model_canvas(a.name, plot), legend):
                out.archetypes(path, self.rows, i, archetypes)
            names = {color: name for name, color in legend}
            curves = [] if kalman is None else [("kalman", KALMAN, 1.0, strip(x, kalman))]
            curves += [(series, color, 1.5, [] if parts is None else strip(x[part], parts[k]))
                       for k, (series, color, part) in enumerate((("train", TRAIN, w.train),
                                                                  ("valid", VALID, w.valid)))]
            for series, color, width, strips in curves:
                path = paths.model_series(a.name, plot, series)
                if strips:
                    _strips_style(self.style, path, [color], [names[color]], width)
                out.strips(path, self.rows, i, strips)
            if plot == "velocity":
                path = paths.caption(paths.model_canvas(a.name, plot))
                self.style(path, rr.Points2D.from_fields(colors=[HIGHLIGHT], radii=rr.Radius.ui_points(0.1),
                                                         show_labels=True))
                out.archetypes(path, self.rows, i, [rr.Points2D(
                    np.float32([canvas.header]), labels=[f"window {i}: {w.t_start_s:g}–{w.t_end_s:g} s, {w.status}"])])


def _share(points: int | None, xs: np.ndarray, length: float) -> int | None:
    """The samples a window plot's curve over ``xs`` keeps, of ``points`` for one across the
    plot's whole ``length`` (s): the validation part, a fifth of the window, is drawn as densely
    as the rest with a fifth of them."""
    if points is None or not length > 0.0:
        return points
    return max(4, math.ceil(points * float(xs[-1] - xs[0]) / length))


def _window_frame(ticks: pl.DataFrame) -> pl.DataFrame:
    """A window's ticks with the columns :func:`~vctlog.viz.windows.window_fits` reads (none at all
    after the channels' end)."""
    columns = ("t_s", "velocity_deg_s", "position_deg", "duty")
    return ticks if all(c in ticks.columns for c in columns) else pl.DataFrame(schema=dict.fromkeys(columns, pl.Float64))


def _log_maps(stream: rr.RecordingStream, style: _Styles, a: ActuatorLayout, windows: pl.DataFrame,
              rows: Times, settings: LogSettings) -> None:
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
    _strips_style(style, paths.map_current(a.name), [HIGHLIGHT], ["current window"], 2.5, 20.0)
    # a window without a model clears the previous window's map
    stream.send_columns(paths.map_current(a.name), indexes=rows.indexes(),
                        columns=[line_strips([[(grid, m)] if m is not None else [] for m in maps])])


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


def _log_traces(stream: rr.RecordingStream, out: WindowRows, style: _Styles, layout: Layout,
                plots: dict[str, _WindowPlots], rec: _Recording) -> None:
    """The step replays and the closed-loop replays, trace by trace as they are read."""
    points = rec.settings.window_plot_points
    actuators = {a.name: a for a in layout.actuators if a.name in plots}
    steps = (rec.traces.filter(pl.col("controller") != CLOSED_LOOP).group_by("actuator")
             .agg(pl.col("t_s").max().alias("t"),
                  pl.min_horizontal(pl.col("reference_deg").min(), pl.col("position_deg").min()).alias("y0"),
                  pl.max_horizontal(pl.col("reference_deg").max(), pl.col("position_deg").max()).alias("y1"),
                  pl.col("duty").min().alias("u0"), pl.col("duty").max().alias("u1"))
             .collect(engine="streaming"))
    canvases: dict[str, tuple[Canvas, Canvas]] = {}
    for r in steps.iter_rows(named=True):
        if not (a := actuators.get(r["actuator"])) or not a.traces:
            continue
        t_max = max(float(r["t"]), 1e-3)
        position = Canvas((0.0, t_max), padded_range(np.array([r["y0"], r["y1"]], dtype=float)))
        duties = Canvas((0.0, t_max), padded_range(np.array([r["u0"], r["u1"]], dtype=float)))
        canvases[a.name] = position, duties
        # one entry per colour: the plants share their controller's
        legend = dict.fromkeys((_replay_name(tr.controller, tr.step_deg), _replay_color(tr.controller, tr.step_deg))
                               for tr in a.traces)
        position.log(stream, paths.replay_canvas(a.name, "position"), [("reference", REFERENCE), *legend])
        duties.log(stream, paths.replay_canvas(a.name, "duty"), list(legend))

    def strip(t: np.ndarray, y: np.ndarray, canvas: Canvas) -> tuple[np.ndarray, np.ndarray]:
        return thinned(t, canvas.clip(y), points)

    drawn: dict[tuple[str, str], set[int]] = {}
    """(actuator, entity) → the windows it has a row of."""
    for n, ((actuator, t_start, controller, plant, step), samples) in enumerate(streamed_traces(rec.traces)):
        if n % TRACES_SENT_TOGETHER == 0:
            out.send()
        if actuator not in actuators or (controller != CLOSED_LOOP and step is None):
            continue
        plot = plots[actuator]
        i = _window_of(plot.index, actuator, t_start)
        t, ref, pos, duty = (samples[c].to_numpy() for c in ("t_s", "reference_deg", "position_deg", "duty"))
        if controller == CLOSED_LOOP:
            path = paths.model_series(actuator, "position", f"closed_loop_{plant}")
            _strips_style(style, path, [CLOSED], [f"closed-loop replay ({plant})"], 1.5)
            out.strips(path, plot.rows, i, [strip(t, pos, plot.position[i])])
            drawn.setdefault((actuator, path), set()).add(i)
            continue
        color = _replay_color(controller, step)
        key = (controller, plant, paths.step_name(step))
        name = " ".join(key)
        position, duties = canvases[actuator]
        for part, strips, colors, labels in (
            ("position", [strip(t, ref, position), strip(t, pos, position)], [REFERENCE, color],
             [f"reference of {name}", name]),
            ("duty", [strip(t, duty, duties)], [color], [name]),
        ):
            path = paths.replay_trace(actuator, part, *key)
            _strips_style(style, path, colors, labels)
            out.strips(path, plot.rows, i, strips)
            drawn.setdefault((actuator, path), set()).add(i)
    # a window without a trace clears the previous window's
    for (actuator, path), windows in drawn.items():
        rows = plots[actuator].rows
        for i in np.setdiff1d(np.arange(len(rows)), sorted(windows)).tolist():
            out.strips(path, rows, i, [])
    out.send()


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
