"""Names in a vctlog ``.rrd``: its timelines and entity paths, in one place.

Writer, blueprint and tests build every name from here, so that the layout is defined once.

Timelines:

- ``recording_time`` (duration): seconds since the recording's start, the channels' ``t_s``;
- ``wall_clock`` (timestamp): recording start + ``t_s``; only when the start is known;
- ``window`` (sequence): a window's index in its actuator's fits, in ``t_start_s`` order.

Entity tree (``<a>`` is ``inlet`` or ``exhaust``). Time series, on ``recording_time`` and
``wall_clock``::

    /<a>/position/measured          crank-event readings (``ivo_deg``/``evo_deg``, nulls left out)
    /<a>/channels                   one row per tick: a struct (component :data:`TICK`) with the
                                    Kalman position, the reference, the Kalman velocity, the duty
                                    and the variances of the two bands (fields:
                                    :data:`~vctlog.viz.layout.TICK_SERIES`); each view draws its
                                    fields through the blueprint's component mappings
    /engine/speed_rpm, map_kpa, oil_temp_c

One row per window, at its end ``t_end_s`` and at its index on ``window``::

    /<a>/params/<p>                 estimate of u0 a1 a2 b1 b2 u_lo u_hi M td_s, band ±2σ
    /<a>/params/<p>/drift           the estimate at the windows whose drift verdict names <p>
    /<a>/fit/train_pct, valid_pct   NRMSE fits
    /<a>/drift/alarm                1 at windows with a drift alarm, 0 at the others
    /<a>/log                        text: status notes (not ok) and drift alarms
    /<a>/replay/metrics/<m>/<c>_<p>_<s>   overshoot_pct, settling_s, settling_1deg_s, rise_s
    /<a>/replay/metrics/<m>/<c>_<p>       gm_db, pm_deg, fit_closed_loop_pct

2D plots of the current window (line strips, one row per window, on the same indexes; a
window without a curve has an empty row, which clears the previous one)::

    /<a>/model/velocity/{kalman,train,valid}    over the time since the window's start
    /<a>/model/velocity/caption                 which window is shown
    /<a>/model/position/{kalman,train,valid}, closed_loop_<p>
    /<a>/model/residual/{train,valid}           Kalman − model velocity
    /<a>/map/current                            the window's static map f, highlighted
    /<a>/replay/position/<c>/<p>/<s>            step response: reference and position strips
    /<a>/replay/duty/<c>/<p>/<s>                its duty

Static::

    /<a>/map/windows                the map f of every window with a model over duty, coloured
                                    by its oil temperature (strip k: window ``window_index[k]``)
    <canvas>/legend                 each colour of the plot with its name (the map's: the
                                    current window and the temperature colour scale)

``<c>`` controller (``pid``, ``nli_pid``, ``bench_pi``), ``<p>`` plant (``model``, ``physics``),
``<s>`` step: ``advance_40`` for ``step_deg`` +40, ``retard_40`` for −40. Each 2D plot is
drawn under its canvas entity (``/<a>/model/velocity``, ``/<a>/map``, ``/<a>/replay/position``
…), which holds the data → screen transform and, under ``<canvas>/axes``, the axes.
"""

from __future__ import annotations

from vctlog.model import PARAMETERS  # charted per window under /<a>/params, in this order

RECORDING_TIME = "recording_time"
WALL_CLOCK = "wall_clock"
WINDOW = "window"

ENGINE = "/engine"
ENGINE_SERIES = {
    "engine_speed_rpm": "speed_rpm",
    "map_kpa": "map_kpa",
    "oil_temp_c": "oil_temp_c",
}
"""``/engine`` frame column → entity name under ``/engine``."""

METRICS = ("overshoot_pct", "settling_s", "settling_1deg_s", "rise_s", "gm_db", "pm_deg",
           "fit_closed_loop_pct")
"""Replay-table columns charted per window."""


def actuator(a: str) -> str:
    return f"/{a}"


TICK_ARCHETYPE = "vctlog.Ticks"
TICK_FIELD = "tick"
TICK = f"{TICK_ARCHETYPE}:{TICK_FIELD}"
"""The component of ``/<a>/channels``: one struct per tick, a field per series."""


def position(a: str, series: str) -> str:
    """``series``: ``measured`` (the crank-event readings)."""
    return f"/{a}/position/{series}"


def channels(a: str) -> str:
    """The actuator's series on its ticks, one row per tick."""
    return f"/{a}/channels"


def param(a: str, name: str) -> str:
    return f"/{a}/params/{name}"


def param_drift(a: str, name: str) -> str:
    return f"/{a}/params/{name}/drift"


def fit(a: str, part: str) -> str:
    """``part``: ``train_pct`` or ``valid_pct``."""
    return f"/{a}/fit/{part}"


def drift_alarm(a: str) -> str:
    return f"/{a}/drift/alarm"


def text_log(a: str) -> str:
    return f"/{a}/log"


def model_canvas(a: str, plot: str) -> str:
    """``plot``: ``velocity``, ``position`` or ``residual``."""
    return f"/{a}/model/{plot}"


def model_series(a: str, plot: str, series: str) -> str:
    return f"/{a}/model/{plot}/{series}"


def map_canvas(a: str) -> str:
    return f"/{a}/map"


def map_windows(a: str) -> str:
    return f"/{a}/map/windows"


def map_current(a: str) -> str:
    return f"/{a}/map/current"


def replay_canvas(a: str, plot: str) -> str:
    """``plot``: ``position`` or ``duty``."""
    return f"/{a}/replay/{plot}"


def step_name(step_deg: float) -> str:
    """``advance_40`` for +40°, ``retard_12.5`` for −12.5° (entity-path safe: no sign)."""
    return f"{'advance' if step_deg > 0 else 'retard'}_{abs(step_deg):g}"


def replay_trace(a: str, plot: str, controller: str, plant: str, step: str) -> str:
    return f"/{a}/replay/{plot}/{controller}/{plant}/{step}"


def replay_metric(a: str, metric: str, controller: str, plant: str, step: str | None) -> str:
    """``step`` None for per-controller figures (margins, closed-loop fit)."""
    tail = f"{controller}_{plant}" if step is None else f"{controller}_{plant}_{step}"
    return f"/{a}/replay/metrics/{metric}/{tail}"


def axes(canvas: str) -> str:
    return f"{canvas}/axes"


def caption(canvas: str) -> str:
    return f"{canvas}/caption"


def legend(canvas: str) -> str:
    return f"{canvas}/legend"


def engine(series: str) -> str:
    return f"{ENGINE}/{series}"
