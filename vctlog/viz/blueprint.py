"""The default blueprint of a vctlog ``.rrd``: the viewer's layout, saved in the file.

One set of tabs per actuator, then the engine:

- ``<a> · signals & window fit``: on the left, time series over the recording — position
  (crank-event readings, Kalman ±2σ, reference), velocity (Kalman ±2σ), duty; on the right,
  the current window (the latest one ending at or before the time cursor): Kalman vs model
  velocity and position over the window, training (identification) part and validation part
  in two colours (with the closed-loop replay on the position), and the velocity residual.
- ``<a> · model & drift``: the static maps of all windows over duty, coloured by oil
  temperature, the current one highlighted; a grid of parameter trajectories (±2σ, drift
  markers), the fits and the drift alarm; the log of status notes and alarms.
- ``<a> · replays`` (with replays): the current window's step responses and duties, and a grid
  of replay metrics per window.
- ``engine``: speed, manifold pressure, oil temperature.

Every view's name gives its units (for the 2D plots: y vs x); every colour of a 2D plot is in
its legend, under the x axis.

The time panel opens on ``recording_time`` with the cursor at the end (the last window shown);
scrub it, or switch to ``window`` to step through the windows. Time series open on all the
data. Side panels start collapsed.
"""

from __future__ import annotations

from collections.abc import Mapping

import rerun as rr
import rerun.blueprint as rrb
from rerun.blueprint.encodings import ComponentSourceKind, VisualizerComponentMapping

from vctlog.viz import paths
from vctlog.viz.canvas import view_bounds, view_name
from vctlog.viz.layout import (
    ENGINE_NAMES,
    METRIC_NAMES,
    PLOT_AXES,
    TICK_SERIES,
    TICK_VIEWS,
    ActuatorLayout,
    Layout,
)

FULL = rrb.TimeAxis(view_range=rr.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                            end=rrb.TimeRangeBoundary.infinite()))
"""Time axes open on all the data, on whichever timeline is active (the viewer's default is a
minute around the cursor; axes linked across views would get that default back)."""


def default_blueprint(layout: Layout, parameter_units: Mapping[str, str], band_sigmas: float) -> rrb.Blueprint:
    """The layout above for what ``layout`` says the file holds; every view's name says its
    units (``parameter_units``: each parameter's), every band's name its half-width
    (``band_sigmas``, in σ)."""
    tabs: list[rrb.Container] = []
    for a in layout.actuators:
        tabs.extend(_actuator_tabs(a, parameter_units, band_sigmas))
    if layout.engine:
        tabs.append(rrb.Vertical(
            *(rrb.TimeSeriesView(origin=paths.engine(paths.ENGINE_SERIES[c]),
                                 name="{} ({})".format(*ENGINE_NAMES[c][:2]), axis_x=FULL)
              for c in layout.engine),
            name="engine",
        ))
    return rrb.Blueprint(
        rrb.Tabs(*tabs, name="vctlog"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline=paths.RECORDING_TIME, play_state="following"),
        auto_layout=False,
        auto_views=False,
    )


def _plot(canvas: str, what: str, plot: str) -> rrb.Spatial2DView:
    """A 2D plot of the canvas entity ``canvas`` (its series, axes and transform), named
    ``what`` and its axes :data:`~vctlog.viz.layout.PLOT_AXES` ``[plot]``."""
    parent = canvas.rsplit("/", 1)[0] or "/"
    return rrb.Spatial2DView(origin=parent, contents=f"{canvas}/**", name=view_name(what, PLOT_AXES[plot]),
                             visual_bounds=view_bounds())


def _mapped(target: rr.ComponentDescriptor, field: str) -> VisualizerComponentMapping:
    """``target`` of a visualizer read from the field ``field`` of the ticks' struct."""
    return VisualizerComponentMapping(target=target.component, source_kind=ComponentSourceKind.SourceComponent,
                                      source_component=paths.TICK, selector=f".{field}")


def _tick_visualizers(a: ActuatorLayout, view: str, band_sigmas: float) -> list[rrb.Visualizer]:
    """The series of ``/<a>/channels`` that the time-series view ``view`` draws (those of
    :data:`~vctlog.viz.layout.TICK_SERIES` for it), each from its field of the ticks, with its
    name, colour, unit and band."""
    out = []
    for s in TICK_SERIES:
        if s.view != view:
            continue
        if s.unit is None:
            out.append(rr.SeriesLines(names=s.name, colors=[s.color]).visualizer(
                mappings=[_mapped(rr.Scalars.descriptor_scalars(), s.column)]))
            continue
        # without a variance mapped (the entity has no Measurements:variances) no band is drawn
        banded = a.banded(s)
        mappings = [_mapped(rr.Measurements.descriptor_values(), s.column)]
        if banded:
            mappings.append(_mapped(rr.Measurements.descriptor_variances(), s.band))
        name = f"{s.name} ±{band_sigmas:g}σ" if banded else s.name
        out.append(rr.Measurements.from_fields(names=[name], colors=[s.color], units=[s.unit]).visualizer(
            mappings=mappings))
    return out


def _actuator_tabs(a: ActuatorLayout, parameter_units: Mapping[str, str], band_sigmas: float) -> list[rrb.Container]:
    n = a.name
    ticks = paths.channels(n)

    def series(view: str, **kwargs: object) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=f"{n} {TICK_VIEWS[view]}", axis_x=FULL,
                                  overrides={ticks: _tick_visualizers(a, view, band_sigmas)}, **kwargs)

    signals = rrb.Vertical(
        # the crank-event readings are an entity of their own: they come at other times
        series("position", origin=f"/{n}/position", contents=["$origin/**", ticks]),
        series("velocity", origin=ticks),
        series("duty", origin=ticks),
        row_shares=[2.0, 2.0, 1.0],
    )
    if not a.windows:
        return [rrb.Horizontal(signals, name=f"{n} · signals")]
    window = rrb.Vertical(
        _plot(paths.model_canvas(n, "velocity"), "window fit", "velocity"),
        _plot(paths.model_canvas(n, "position"), "window fit", "position"),
        _plot(paths.model_canvas(n, "residual"), "window residual", "residual"),
    )
    tabs: list[rrb.Container] = [rrb.Horizontal(signals, window, column_shares=[3.0, 2.0],
                                                name=f"{n} · signals & window fit")]
    trends = [rrb.TimeSeriesView(origin=paths.param(n, p), name=f"{p} ({parameter_units[p]})", axis_x=FULL)
              for p in a.parameters]
    if a.fit:
        trends.append(rrb.TimeSeriesView(origin=f"/{n}/fit", name="fit (%)", axis_x=FULL))
    if a.drift:
        trends.append(rrb.TimeSeriesView(origin=f"/{n}/drift", name="drift alarm (1: alarm, 0: none)", axis_x=FULL))
    log = rrb.TextLogView(origin=paths.text_log(n), name="status & drift log")
    left = (rrb.Vertical(_plot(paths.map_canvas(n), "static maps by oil temperature", "map"), log,
                         row_shares=[3.0, 1.0])
            if a.models else log)
    tabs.append(rrb.Horizontal(left, rrb.Grid(*trends, grid_columns=3), column_shares=[2.0, 3.0],
                               name=f"{n} · model & drift") if trends else
                rrb.Horizontal(left, name=f"{n} · model & drift"))
    if a.traces or a.metrics:
        replays: list[rrb.View | rrb.Container] = []
        if a.traces:
            replays.append(rrb.Vertical(
                _plot(paths.replay_canvas(n, "position"), "window's step replays", "replay_position"),
                _plot(paths.replay_canvas(n, "duty"), "window's step replays", "replay_duty"),
            ))
        if a.metrics:
            replays.append(rrb.Grid(
                *(rrb.TimeSeriesView(origin=f"/{n}/replay/metrics/{metric}", name=METRIC_NAMES[metric], axis_x=FULL)
                  for metric in a.metrics),
                grid_columns=2,
            ))
        tabs.append(rrb.Horizontal(*replays, name=f"{n} · replays"))
    return tabs
