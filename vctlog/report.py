"""The morning report: one self-contained HTML page of a nightly run.

Alarms first, then the recordings (ok, or failed with the reason), then per engine and actuator
the identified parameters against time and against oil temperature (each window's estimate with
its ±kσ bar, the engine's reference as a shaded ±kσ band, drifting windows in red), the static
maps ``f(u)`` of tonight's windows coloured by oil temperature, measured against model
velocity over tonight's best and worst window, the replayed step responses of the designs on a
representative window, the designs' margins, and a Bode plot of their loops with the margins
marked. The figures are Plotly's (zoom, pan, hover on every point): each one a
div of JSON, drawn by one copy of plotly.js inlined in the page's head, so that the file opens
anywhere, offline, with nothing fetched. Of the libraries measured for a night of 20 recordings
(``benchmarks/bench_report.py``), Plotly built the page fastest; its price is the 4.8 MB of
plotly.js in every page that has a figure.

:func:`render_report` is pure (data in, HTML text out) and deterministic: the same data give the
same bytes (no dates, no random ids).
"""

from __future__ import annotations

import copy
import hashlib
import html
import math
import shlex
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path, PurePosixPath
from urllib.parse import quote

import numpy as np
import polars as pl

from vctlog import ACTUATORS
from vctlog.atomic import atomic_path
from vctlog.control.margins import loop_response
from vctlog.control.pid import PIDGains
from vctlog.control.tuning import TuningSettings, analyse
from vctlog.identify.status import FitStatus
from vctlog.model import MAP_PARAMETERS, MEANINGS, PARAMETERS, UNITS, StaticMap
from vctlog.viz.windows import WindowFit, window_fits, window_model

GAIN_UNITS = {
    "pid": {"kp": "duty/deg", "ki": "duty/(deg·s)", "kd": "duty·s/deg"},
    "bench_pi": {"kp": "duty/deg", "ki": "duty/(deg·s)", "kd": "duty·s/deg"},
    "nli_pid": {"kp": "1/s", "ki": "1/s²", "kd": "dimensionless"},
}
"""Units of kp, ki, kd: the PID acts on duty; the NLI-PID asks for a velocity (deg/s per deg of
error), which the inverted map turns into duty — so its gains are not comparable to the PID's."""
MIN_WINDOWS_FOR_PANELS = 3
"""Fewer ok windows than this: the parameters are listed in a table, not drawn as near-empty panels."""
CONTROLLER_NAMES = {"pid": "PID", "nli_pid": "NLI-PID", "bench_pi": "bench PI"}
CONTROLLER_COLOURS = {"pid": "#1f77b4", "nli_pid": "#ff7f0e"}
OK_COLOUR, REF_COLOUR, ALARM_COLOUR = "#1f77b4", "#8c8c8c", "#d62728"


@dataclass(frozen=True)
class ReportSettings:
    """``[stages.report]``.

    ``band_sigma``: half-width of the bars and bands, in standard deviations. ``parameters``:
    those plotted against time and oil temperature. ``step_responses``: plot, per engine and
    actuator, the step responses the replay stage recorded for one window's designs.
    """

    title: str = "vctlog nightly report"
    band_sigma: float = 2.0
    parameters: tuple[str, ...] = PARAMETERS
    step_responses: bool = True

    def __post_init__(self) -> None:
        if not self.band_sigma > 0:
            raise ValueError("band_sigma must be positive")
        unknown = set(self.parameters) - set(PARAMETERS)
        if unknown:
            raise ValueError(f"unknown parameter(s) {', '.join(sorted(unknown))} "
                             f"(known: {', '.join(PARAMETERS)})")


@dataclass(frozen=True)
class RecordingRow:
    """One recording of the run as the report lists it."""

    stem: str
    source: str
    """The source file's name."""
    status: str
    """``ok`` or ``failed``."""
    reason: str = ""
    """Why it failed (with the stage); empty when ok."""
    engine_id: str | None = None
    started_at: str | None = None
    duration_s: float | None = None
    notes: tuple[str, ...] = ()
    rrd: str | None = None
    """Path of its ``.rrd`` relative to the report, when written."""


@dataclass(frozen=True)
class StepCurve:
    """A replayed step response: one design on one window's model, one signed step (deg)."""

    engine_id: str | None
    actuator: str
    recording: str
    t_start_s: float
    controller: str
    step_deg: float
    start_deg: float
    t_s: np.ndarray
    position_deg: np.ndarray


@dataclass(frozen=True)
class VelocityOverlay:
    """Measured against model velocity over one window: tonight's best or worst of one actuator
    by validation fit."""

    engine_id: str | None
    actuator: str
    recording: str
    rank: str
    """``best`` or ``worst``."""
    fit_valid_pct: float
    window: WindowFit


@dataclass(frozen=True)
class ReportData:
    """Everything the report shows.

    ``history``: the drift history (``drift.parquet``; or tonight's fits when the pipeline has no
    drift stage): fits-table columns, with ``night``/``started_at``/``drift_reference`` when
    known. ``replays``: tonight's replay tables. ``references``: engine → how its reference was
    chosen. ``problems``: run-level failures (a batch stage that failed).
    """

    recordings: tuple[RecordingRow, ...]
    history: pl.DataFrame
    replays: pl.DataFrame
    steps: tuple[StepCurve, ...] = ()
    overlays: tuple[VelocityOverlay, ...] = ()
    tuning: TuningSettings = field(default_factory=TuningSettings)
    """The settings the designs were tuned with (their loop's delay), for the Bode plots."""
    references: Mapping[str, str] = field(default_factory=dict)
    problems: tuple[str, ...] = ()


def velocity_overlays(tonight: pl.DataFrame,
                      actuator_stretches: Callable[[str, list[tuple[str, float, float]]], list[pl.DataFrame | None]],
                      train_fraction: float) -> tuple[VelocityOverlay, ...]:
    """Per engine and actuator, tonight's ok windows of the highest and the lowest validation fit
    (``tonight``: tonight's fits rows), each with its model run over it on the actuator's channels
    as the identifier split it. ``actuator_stretches(recording, wanted)`` gives, for each
    ``(actuator, t_start_s, t_end_s)`` of ``wanted``, at least the ticks of that stretch of the
    recording's actuator (None when not at hand): it is asked once per recording, for all the
    stretches drawn from it."""
    ok = tonight.filter((pl.col("status") == FitStatus.OK) & pl.col("fit_valid_pct").is_not_null()
                        & pl.col("fit_valid_pct").is_finite()) if tonight.height else tonight
    picks = []
    for (engine, actuator), rows in (ok.group_by(["engine_id", "actuator"], maintain_order=True) if ok.height else ()):
        ordered = rows.sort(["fit_valid_pct", "recording", "t_start_s"], descending=[True, False, False])
        picks += [(engine, actuator, rank, row) for rank, row in
                  [("best", ordered.head(1))] + ([("worst", ordered.tail(1))] if ordered.height > 1 else [])]
    wanted: dict[str, list[tuple[str, float, float]]] = {}
    for _, actuator, _, row in picks:
        wanted.setdefault(row["recording"][0], []).append((actuator, row["t_start_s"][0], row["t_end_s"][0]))
    frames = {recording: iter(actuator_stretches(recording, spans)) for recording, spans in wanted.items()}
    out = []
    for engine, actuator, rank, row in picks:
        frame = next(frames[row["recording"][0]])
        if frame is None:
            continue
        [window] = window_fits(frame, row, train_fraction)
        out.append(VelocityOverlay(engine, actuator, row["recording"][0], rank,
                                   float(row["fit_valid_pct"][0]), window))
    return tuple(out)


def write_report(path: Path, data: ReportData, settings: ReportSettings = ReportSettings()) -> Path:
    """Render the report and write it to ``path`` atomically."""
    text = render_report(data, settings)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def render_report(data: ReportData, settings: ReportSettings = ReportSettings()) -> str:
    """The report's HTML text."""
    tonight = [r.stem for r in data.recordings]
    history = data.history
    current = history.filter(pl.col("recording").is_in(tonight)) if history.height else history
    body = [
        _header(data, settings),
        _alarms(data, current),
        _recordings(data, current),
        *_actuator_sections(data, history, current, settings),
        _glossary(data),
        _viewing(data),
    ]
    text = "\n".join(b for b in body if b)
    script = f"<script>{_plotly_js()}</script>" if "plotly-graph-div" in text else ""
    return _PAGE.format(title=_e(settings.title), style=_CSS, script=script, body=text)


@lru_cache(maxsize=1)
def _plotly_js() -> str:
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


# -- sections -----------------------------------------------------------------------------------

def _header(data: ReportData, settings: ReportSettings) -> str:
    n_ok = sum(r.status == "ok" for r in data.recordings)
    n_failed = len(data.recordings) - n_ok
    nights = ""
    if data.history.height and "night" in data.history.columns:
        first, last = data.history["night"].min(), data.history["night"].max()
        nights = f" · drift history {first} → {last}" if first != last else f" · drift history {first}"
    failed = f' · <span class="bad">{n_failed} failed</span>' if n_failed else ""
    return (f"<h1>{_e(settings.title)}</h1>\n<p class=\"summary\">{len(data.recordings)} recording(s): "
            f"{n_ok} ok{failed}{nights}</p>")


def _alarms(data: ReportData, current: pl.DataFrame) -> str:
    items = [f'<li class="bad">{_e(p)}</li>' for p in data.problems]
    failed = [r for r in data.recordings if r.status != "ok"]
    if failed:
        items.append(f'<li class="bad">{len(failed)} recording(s) failed: '
                     + "; ".join(f"<b>{_e(r.source)}</b> — {_e(r.reason)}" for r in failed) + "</li>")
    rows = []
    if current.height and "drift_alarm" in current.columns:
        flagged = current.filter(pl.col("drift_alarm").fill_null(False))
        for (engine, rec, act), g in flagged.group_by(["engine_id", "recording", "actuator"],
                                                      maintain_order=True):
            total = current.filter((pl.col("recording") == rec) & (pl.col("actuator") == act)).height
            params = sorted({p for s in g["drift_params"].to_list() if s for p in s.split(",")})
            score = g["drift_score"].max() if "drift_score" in g.columns else None
            rows.append((score or 0.0, engine, rec, act, g.height, total, params,
                         float(g["t_start_s"].min())))
    rows.sort(key=lambda r: (-r[0], str(r[1]), r[2], r[3]))
    table = ""
    if rows:
        items.insert(0, f'<li class="bad">drift alarms on {len(rows)} actuator(s) of tonight\'s recordings</li>')
        lines = "".join(
            f"<tr><td>{_e(engine or '–')}</td><td>{_e(rec)}</td><td>{_e(act)}</td><td>{n}/{total}</td>"
            f"<td>{_e(', '.join(params))}</td><td>{t0:.0f} s</td><td>{score:.2f}</td></tr>"
            for score, engine, rec, act, n, total, params, t0 in rows)
        table = ("<table class=\"alarms\"><tr><th>engine</th><th>recording</th><th>actuator</th>"
                 "<th>windows alarmed</th><th>drifting parameters</th><th>first alarm at</th>"
                 f"<th>drift score</th></tr>{lines}</table><p class=\"legend\">{DRIFT_SCORE_TEXT}</p>")
    if not items:
        items.append('<li class="good">no drift alarms; every recording processed</li>')
    return f'<section id="alarms"><h2>Alarms</h2><ul>{"".join(items)}</ul>{table}</section>'


DRIFT_SCORE_TEXT = (
    "Drift score: how far a window's parameters have moved from the engine's reference, as a "
    "share of the alarm limit. Each window's parameter is compared with the reference median in "
    "standard deviations (the window's and the reference's uncertainty together); these deviations "
    "are smoothed window after window (EWMA), and the score is the largest smoothed deviation over "
    "the parameters divided by the alarm limit (4 standard deviations of the smoothed value by "
    "default). Below 1: within the limit; 1 or more: that parameter alarms (the reference's own "
    "windows never do). A score of 2 is twice as far as the limit allows.")


def _recordings(data: ReportData, current: pl.DataFrame) -> str:
    lines = []
    for r in data.recordings:
        mine = current.filter(pl.col("recording") == r.stem) if current.height else current
        windows = f"{int((mine['status'] == FitStatus.OK).sum())}/{mine.height}" if mine.height else "–"
        alarms = (int(mine["drift_alarm"].fill_null(False).sum())
                  if mine.height and "drift_alarm" in mine.columns else 0)
        status = ('<span class="good">ok</span>' if r.status == "ok"
                  else f'<span class="bad">failed</span> — {_e(r.reason)}')
        rrd = (f'<a href="{_e(_relative_link(r.rrd))}">{_e(Path(r.rrd).name)}</a>'
               f"<br><code>vctlog view {_e(shlex.quote(r.rrd))}</code>"
               if r.rrd else "–")
        notes = "<br>".join(_e(n) for n in r.notes)
        lines.append(
            f'<tr class="{_e(r.status)}"><td>{_e(r.stem)}</td><td>{status}</td><td>{_e(r.source)}</td>'
            f"<td>{_e(r.engine_id or '–')}</td><td>{_e(r.started_at or '–')}</td>"
            f"<td>{_duration(r.duration_s)}</td><td>{windows}</td><td>{alarms}</td><td>{rrd}</td>"
            f'<td class="notes">{notes}</td></tr>')
    return ('<section id="recordings"><h2>Recordings</h2><table><tr><th>recording</th><th>status</th>'
            "<th>source</th><th>engine</th><th>started</th><th>duration</th><th>windows ok</th>"
            f"<th>alarmed windows</th><th>Rerun</th><th>notes</th></tr>{''.join(lines)}</table></section>")


def _actuator_sections(data: ReportData, history: pl.DataFrame, current: pl.DataFrame,
                       settings: ReportSettings) -> list[str]:
    if not history.height:
        return []
    out = []
    for actuator in ACTUATORS:
        mine = history.filter(pl.col("actuator") == actuator)
        for engine in sorted(mine["engine_id"].unique().to_list(), key=lambda e: (e is None, e or "")):
            rows = mine.filter(_is(pl.col("engine_id"), engine))
            now = current.filter((pl.col("actuator") == actuator) & _is(pl.col("engine_id"), engine))
            replays = data.replays
            if replays.height:
                replays = replays.filter((pl.col("actuator") == actuator) & _is(pl.col("engine_id"), engine))
            steps = [s for s in data.steps if s.actuator == actuator and s.engine_id == engine]
            overlays = [o for o in data.overlays if o.actuator == actuator and o.engine_id == engine]
            out.append(_actuator_section(actuator, engine, rows, now, replays, steps, overlays,
                                         data.references.get(str(engine), ""), data.tuning, settings))
    return out


def _actuator_section(actuator: str, engine: str | None, rows: pl.DataFrame, now: pl.DataFrame,
                      replays: pl.DataFrame, steps: list[StepCurve], overlays: list[VelocityOverlay],
                      reference: str, tuning: TuningSettings, settings: ReportSettings) -> str:
    ok = rows.filter(pl.col("status") == FitStatus.OK)
    k = settings.band_sigma
    parts = [f'<section class="actuator"><h2>{_e(actuator)} · engine {_e(engine or "unknown")}</h2>',
             f"<p>{ok.height} ok window(s) of {rows.height} in the history"
             + (f"; reference: {_e(reference)}" if reference else "") + "</p>"]
    if now.height:
        parts.append(_quality_table(now))
    if "drift_score" in now.columns and now["drift_score"].drop_nulls().len():
        worst = float(now["drift_score"].drop_nulls().max())
        verdict = "at or past the alarm limit" if worst >= 1.0 else f"{worst:.0%} of the alarm limit"
        parts.append(f"<p>Largest drift score tonight: <b>{worst:.2f}</b> — {verdict} "
                     "(see the alarms for what the score means).</p>")
    if 0 < ok.height < MIN_WINDOWS_FOR_PANELS:
        parts.append("<h3>Parameters</h3>" + _parameter_table(ok, settings))
    elif ok.height:
        legend = (f"dots: windows, bars ±{k:g}σ; grey band: the reference ±{k:g}σ; "
                  "grey dots: reference windows; red: drifting")
        parts.append("<h3>Parameters against recording time</h3><p class=\"legend\">"
                     f"{legend}; each night on its own stretch of the axis (ticks: its date and its first "
                     "recording's start, UTC), gaps between recordings left out</p>")
        parts.append(_parameter_grid(ok, "time", settings))
        oil = ok["oil_temp_c"].cast(pl.Float64).drop_nulls() if "oil_temp_c" in ok.columns else pl.Series([])
        oil = oil.filter(oil.is_finite()) if oil.len() else oil
        if oil.len() and float(oil.max()) - float(oil.min()) >= MIN_OIL_SPAN_C:
            parts.append(f"<h3>Parameters against oil temperature</h3><p class=\"legend\">{legend}</p>")
            parts.append(_parameter_grid(ok, "oil", settings))
    now_ok = now.filter(pl.col("status") == FitStatus.OK)
    if now_ok.height:
        parts.append("<h3>Static maps of tonight's windows</h3>")
        parts.append(_static_map_plot(now_ok, ok))
    if overlays:
        parts.append("<h3>Measured and model velocity, tonight's best and worst window</h3>"
                     "<p class=\"legend\">the model run free over the window on the applied duty, from "
                     "the measured (Kalman) velocity at its first tick; the dotted line ends the part "
                     "that identified it, the validation part follows</p>")
        parts.append(_overlay_plot(overlays))
    if steps:
        s = steps[0]
        parts.append(f"<h3>Replayed step responses</h3><p class=\"legend\">designs tuned on "
                     f"{_e(s.recording)}, window from {s.t_start_s:.0f} s, replayed on its model; "
                     f"dashed: the step</p>")
        parts.append(_step_plots(steps))
    if replays.height:
        parts.append("<h3>Designs and margins</h3>")
        parts.append(_margin_table(replays))
        parts.append(_bode_plot(replays.filter(pl.col("plant") == "model") if "plant" in replays.columns
                                else replays, now, tuning))
        designs = replays.filter(pl.col("controller").is_in(["pid", "nli_pid"]))
        # a trend of margins needs windows to trend over; the table above has the few
        if designs.unique(["recording", "t_start_s"]).height >= MIN_WINDOWS_FOR_PANELS:
            parts.append(_margin_plots(designs))
    parts.append("</section>")
    return "\n".join(parts)


MIN_OIL_SPAN_C = 1.0
"""Oil temperatures spanning less than this: no panels against the oil temperature (one column of dots)."""
QUALITY_COLUMNS = (
    ("fit_train_pct", "fit, training (%)"), ("fit_valid_pct", "fit, validation (%)"),
    ("fit_valid_linear_pct", "linear model's validation fit (%)"),
)


def _quality_table(now: pl.DataFrame) -> str:
    """How well tonight's windows were identified, per recording: fit % on the training and the
    validation part (100 % = every sample explained; the linear model's fit is the yardstick the
    nonlinear one must beat), and the residual tests of the validation part."""
    lines = []
    for (rec,), g in now.group_by(["recording"], maintain_order=True):
        ok = g.filter(pl.col("status") == FitStatus.OK)
        cells = [f"<td>{_e(rec)}</td><td>{ok.height}/{g.height}</td>"]
        for c, _ in QUALITY_COLUMNS:
            v = ok[c].cast(pl.Float64).drop_nulls() if c in ok.columns else pl.Series([], dtype=pl.Float64)
            v = v.filter(v.is_finite())
            cells.append(f"<td>{v.median():.1f} (worst {v.min():.1f})</td>" if v.len() else "<td>–</td>")
        cells.append(_verdict_cell(ok, "resid_white", "white", "not white"))
        cells.append(_verdict_cell(ok, "duty_resid_independent", "independent", "correlated"))
        if "param_corr_max" in ok.columns and ok["param_corr_max"].drop_nulls().len():
            i = int(ok["param_corr_max"].abs().arg_max())
            pair = (ok["param_corr_pair"][i] or "").replace(",", "–")
            cells.append(f"<td>{_e(pair)} {ok['param_corr_max'][i]:+.2f}</td>")
        else:
            cells.append("<td>–</td>")
        lines.append(f"<tr>{''.join(cells)}</tr>")
    head = "".join(f"<th>{t}</th>" for _, t in QUALITY_COLUMNS)
    return ("<h3>Identification quality (tonight)</h3><p class=\"legend\">fit %: 100·(1 − ‖y − ŷ‖/‖y − ȳ‖) "
            "of the velocity, median over the ok windows (and the worst); residual white: the validation "
            "residual's autocorrelation stays within its 99 % band (Ljung–Box), windows passing / tested; "
            "duty independent: no duty→residual cross-correlation outside its 99 % band; parameter "
            "correlation: the most correlated pair of estimates (near ±1: the data cannot tell them "
            "apart)</p><table><tr><th>recording</th><th>windows ok</th>"
            f"{head}<th>residual white</th><th>duty independent</th><th>strongest parameter correlation</th>"
            f"</tr>{''.join(lines)}</table>")


def _verdict_cell(ok: pl.DataFrame, column: str, good: str, bad: str) -> str:
    if column not in ok.columns or not ok[column].drop_nulls().len():
        return "<td>–</td>"
    v = ok[column].drop_nulls()
    passed, tested = int(v.sum()), v.len()
    cls = "good" if passed == tested else "bad"
    return f'<td class="{cls}">{passed}/{tested} {good if passed == tested else bad}</td>'


def _parameter_table(ok: pl.DataFrame, settings: ReportSettings) -> str:
    k = settings.band_sigma
    present = [p for p in settings.parameters if p in ok.columns and ok[p].drop_nulls().len()]
    head = "".join(f"<th>{p} ({UNITS[p]})</th>" for p in present)
    lines = []
    for row in ok.iter_rows(named=True):
        cells = []
        for p in present:
            std = row.get(f"{p}_std")
            cells.append(f"<td>{row[p]:.4g}" + (f" ± {k * std:.2g}" if std is not None and math.isfinite(std)
                                                 else "") + "</td>")
        night = f"{row['night']} · " if row.get("night") is not None else ""
        lines.append(f"<tr><td>{_e(night)}{_e(row['recording'])}</td><td>{row['t_start_s']:.0f} s</td>"
                     f"{''.join(cells)}</tr>")
    return (f"<p class=\"legend\">too few windows for plots: each window's estimate ±{k:g}σ</p>"
            f"<table><tr><th>night · recording</th><th>window from</th>{head}</tr>{''.join(lines)}</table>")


def _glossary(data: ReportData) -> str:
    if not data.history.height:
        return ""
    params = "".join(f"<tr><td>{p}</td><td>{_e(UNITS[p])}</td><td>{_e(MEANINGS[p])}</td></tr>" for p in PARAMETERS)
    gains = "".join(f"<tr><td>{CONTROLLER_NAMES[c]}</td>" + "".join(f"<td>{GAIN_UNITS[c][g]}</td>" for g in ("kp", "ki", "kd")) + "</tr>"
                    for c in ("pid", "nli_pid", "bench_pi"))
    return ('<section id="glossary"><h2>Glossary</h2><p>The identified model: the cam velocity follows '
            "the steady-state velocity f(u) of the duty u with the time constant M, after the dead time "
            "td_s; f is two quadratics joined at the null u0, flat outside [u_lo, u_hi].</p>"
            f"<table><tr><th>parameter</th><th>unit</th><th>meaning</th></tr>{params}</table>"
            "<p>Controller gains (kp, ki, kd) act on the position error in deg. The PID and the bench PI "
            "command the duty; the NLI-PID commands a velocity that the inverted map f⁻¹ turns into duty, "
            "so its gains are in other units and not comparable with the PID's.</p>"
            f"<table><tr><th>controller</th><th>kp</th><th>ki</th><th>kd</th></tr>{gains}</table>"
            f"<p>{DRIFT_SCORE_TEXT}</p></section>")


def _viewing(data: ReportData) -> str:
    if not any(r.rrd for r in data.recordings):
        return ""
    return ('<section id="viewing"><h2>Opening a recording in Rerun</h2><p>Each recording\'s '
            "<code>.rrd</code> holds its channels, fits and replays. From the folder of this report, "
            "<code>vctlog view STEM/STEM.rrd</code> opens it in the Rerun viewer, "
            "<code>vctlog view --serve STEM/STEM.rrd</code> in the web viewer on localhost.</p></section>")


MARGIN_HEADERS = {
    "kp": "kp", "ki": "ki", "kd": "kd", "gm_db": "gain margin (dB)", "pm_deg": "phase margin (°)",
    "wc_rad_s": "crossover (rad/s)", "overshoot_pct": "overshoot (%)", "settling_s": "settling (s)",
    "rise_s": "rise (s)", "fit_closed_loop_pct": "closed-loop fit (%)",
}


def _margin_table(replays: pl.DataFrame) -> str:
    cols = [("kp", "{:.4g}"), ("ki", "{:.4g}"), ("kd", "{:.4g}"), ("gm_db", "{:.1f}"),
            ("pm_deg", "{:.1f}"), ("wc_rad_s", "{:.2f}"), ("overshoot_pct", "{:.1f}"),
            ("settling_s", "{:.2f}"), ("rise_s", "{:.2f}"), ("fit_closed_loop_pct", "{:.1f}")]
    present = [(c, f) for c, f in cols if c in replays.columns]
    head = "".join(f"<th>{_e(MARGIN_HEADERS[c])}</th>" for c, _ in present)
    lines = []
    for controller in ("pid", "nli_pid", "bench_pi"):
        d = replays.filter(pl.col("controller") == controller)
        if not d.height:
            continue
        cells = []
        for c, fmt in present:
            v = d[c].cast(pl.Float64).drop_nulls()
            v = v.filter(v.is_finite())
            unit = GAIN_UNITS[controller].get(c, "dimensionless")
            unit = "" if unit == "dimensionless" else f" {unit}"
            cells.append(f"<td>{fmt.format(v.median())}{unit}</td>" if v.len() else "<td>–</td>")
        n = d.unique(["recording", "t_start_s"]).height
        lines.append(f"<tr><td>{CONTROLLER_NAMES[controller]}</td><td>{n}</td>{''.join(cells)}</tr>")
    return ("<p class=\"legend\">medians over tonight's windows (and steps)</p><table><tr><th>controller</th>"
            f"<th>windows</th>{head}</tr>{''.join(lines)}</table>")


# -- plots --------------------------------------------------------------------------------------
#
# The figures are built as plotly.js takes them, plain dicts of traces and layout: plotly's graph
# objects validate every property as it is set, which cost most of the report's time (~0.5 s of
# each engine × actuator section). Plotly itself still lays out the subplot grids (once per
# shape), encodes the arrays (its typed arrays) and writes the divs, so the figures are those
# its graph objects make of the same properties (tests/test_report.py compares them).

@dataclass(frozen=True)
class Axis:
    """A plot axis: its data range, tick positions and labels, and title."""

    lo: float
    hi: float
    ticks: tuple[float, ...]
    labels: tuple[str, ...]
    title: str


PLOT_CONFIG = {"displaylogo": False, "responsive": True}
COLUMNS = 3
"""Parameter panels per row."""
AXIS_STYLE = {"gridcolor": "#e6e6e6", "linecolor": "#999999", "zeroline": False}
"""A white plot with light grid lines, set on every axis (applying a whole template of one's own
costs more than building the figure)."""


def _scatter(**props) -> dict:
    """A scatter trace: ``props`` as plotly.js names them (nested dicts, no ``a_b`` shorthands)."""
    return {"type": "scatter", **props}


@lru_cache(maxsize=1)
def _template() -> dict:
    """Plotly's default template, as every figure of its graph objects carries it."""
    import plotly.graph_objects as go

    return go.Figure().to_dict()["layout"]["template"]


@lru_cache(maxsize=None)
def _grid_layout(rows: int, cols: int, titles: int, shared_xaxes: bool, horizontal_spacing: float | None,
                 vertical_spacing: float | None) -> dict:
    from plotly.subplots import make_subplots

    spacing = {k: v for k, v in (("horizontal_spacing", horizontal_spacing), ("vertical_spacing", vertical_spacing))
               if v is not None}
    layout = make_subplots(rows=rows, cols=cols, shared_xaxes=shared_xaxes,
                           subplot_titles=[str(i) for i in range(titles)] or None, **spacing).to_dict()["layout"]
    del layout["template"]
    return layout


def _grid(rows: int, cols: int, titles: Sequence[str] = (), shared_xaxes: bool = False,
          horizontal_spacing: float | None = None, vertical_spacing: float | None = None) -> dict:
    """The layout of a ``rows`` × ``cols`` grid of plots as ``plotly.subplots.make_subplots``
    lays it out, with the plots' ``titles``: a fresh copy, to be filled in."""
    layout = copy.deepcopy(_grid_layout(rows, cols, len(titles), shared_xaxes, horizontal_spacing,
                                        vertical_spacing))
    for note, title in zip(layout.get("annotations", ()), titles):
        note["text"] = title
    return layout


def _cell(cols: int, row: int, col: int) -> tuple[str, str]:
    """The x and y axis names (``x2``, ``y2``) of the plot at ``row``, ``col`` (from 1) of a grid
    of ``cols`` columns, numbered row by row from the top left as make_subplots numbers them."""
    k = (row - 1) * cols + col
    suffix = "" if k == 1 else str(k)
    return "x" + suffix, "y" + suffix


def _on(trace: dict, cell: tuple[str, str]) -> dict:
    trace["xaxis"], trace["yaxis"] = cell
    return trace


def _axis(layout: dict, name: str, **props) -> None:
    """Set ``props`` on the layout's axis ``name`` (``x2`` → ``xaxis2``)."""
    layout.setdefault(f"{name[0]}axis{name[1:]}", {}).update(props)


def _legend_once(trace: dict, shown: set[str]) -> dict:
    """``trace`` in the legend group of its name, in the legend only where the name first comes
    (``shown``: the names already in it, the trace's added)."""
    trace.update(legendgroup=trace["name"], showlegend=trace["name"] not in shown)
    shown.add(trace["name"])
    return trace


def _figure(data: list[dict], layout: dict, height: int) -> str:
    """The figure (traces ``data``, ``layout``) as a div that the page's one inline plotly.js
    draws. Its id is derived from its content, so that the same data give the same page."""
    import plotly.io as pio
    from _plotly_utils.utils import convert_to_base64

    # numpy arrays → plotly.js typed arrays, as plotly's to_dict() does; before the template
    # joins, which holds none and would be walked for each figure
    convert_to_base64({"data": data, "layout": layout})
    layout = {"template": _template(), **layout, "height": height, "font": {"size": 11},
              "plot_bgcolor": "#ffffff", "margin": {"l": 60, "r": 20, "t": 70, "b": 50},
              # the legend at the top of the figure, above the panels' own titles
              "legend": {"orientation": "h", "yref": "container", "y": 1.0, "yanchor": "top", "x": 0}}
    for key, value in layout.items():
        if key[1:5] == "axis" and key[0] in "xy":
            value.update(AXIS_STYLE)
    spec = {"data": data, "layout": layout}
    div_id = "fig-" + hashlib.sha1(pio.to_json(spec, validate=False).encode()).hexdigest()[:16]
    return pio.to_html(spec, validate=False, full_html=False, include_plotlyjs=False, div_id=div_id,
                       config=PLOT_CONFIG)


def _parameter_grid(ok: pl.DataFrame, against: str, settings: ReportSettings) -> str:
    k = settings.band_sigma
    if against == "time":
        x, axis = _recording_time(ok)
        x_axis = {"title": {"text": axis.title}, "range": [axis.lo, axis.hi], "tickvals": list(axis.ticks),
                  "ticktext": list(axis.labels)}
    else:
        x = ok["oil_temp_c"].cast(pl.Float64).fill_null(np.nan).to_numpy()
        x_axis = {"title": {"text": "oil temperature (°C)"}}
    ref = (ok["drift_reference"].fill_null(False).to_numpy() if "drift_reference" in ok.columns
           else np.zeros(ok.height, dtype=bool))
    flagged = ok["drift_params"].fill_null("").to_list() if "drift_params" in ok.columns else [""] * ok.height
    labels = [f"{_e(r)} · {t:.0f} s" for r, t in zip(ok["recording"].to_list(), ok["t_start_s"].to_list())]
    # not estimated anywhere (e.g. a pinned limit): no empty panel
    present = [p for p in settings.parameters
               if p in ok.columns and np.isfinite(ok[p].cast(pl.Float64).fill_null(np.nan).to_numpy()).any()]
    rows = math.ceil(len(present) / COLUMNS)
    layout = _grid(rows, COLUMNS, horizontal_spacing=0.09, vertical_spacing=0.5 / rows)
    data: list[dict] = []
    shown: set[str] = set()

    def add(trace: dict, cell: tuple[str, str]) -> None:
        data.append(_on(_legend_once(trace, shown), cell))

    for i, p in enumerate(present):
        cell = _cell(COLUMNS, i // COLUMNS + 1, i % COLUMNS + 1)
        y = ok[p].cast(pl.Float64).fill_null(np.nan).to_numpy()
        std = (ok[f"{p}_std"].cast(pl.Float64).fill_null(np.nan).to_numpy() if f"{p}_std" in ok.columns
               else np.full(ok.height, np.nan))
        bar = np.where(np.isfinite(std), k * std, 0.0)
        centre, spread = _reference_band(y[ref], std[ref]) if ref.any() else (math.nan, math.nan)
        if math.isfinite(centre):
            lo, hi = float(np.nanmin(x)), float(np.nanmax(x))
            add(_scatter(x=[lo, hi, hi, lo, lo], y=[centre - k * spread] * 2 + [centre + k * spread] * 2
                         + [centre - k * spread], fill="toself", mode="lines", line={"width": 0},
                         fillcolor="rgba(140,140,140,0.2)", name=f"reference ±{k:g}σ", hoverinfo="skip"),
                cell)
            add(_scatter(x=[lo, hi], y=[centre, centre], mode="lines", line={"color": REF_COLOUR, "width": 1},
                         name="reference median"), cell)
        alarm = np.array([p in f.split(",") for f in flagged], dtype=bool)
        for name, sel, colour in ((f"window ±{k:g}σ", ~alarm & ~ref, OK_COLOUR),
                                  ("reference window", ref & ~alarm, REF_COLOUR), ("drifting", alarm, ALARM_COLOUR)):
            if sel.any():
                add(_scatter(x=x[sel], y=y[sel], mode="markers", name=name,
                             text=[lab for lab, s in zip(labels, sel) if s],
                             marker={"color": colour, "size": 6 if name == "drifting" else 5},
                             error_y={"type": "data", "array": bar[sel], "thickness": 1, "width": 0, "color": colour}),
                    cell)
        _axis(layout, cell[1], title={"text": f"{p} ({UNITS[p]})"})
        _axis(layout, cell[0], **x_axis)
    return _figure(data, layout, 60 + 240 * rows)


def _reference_band(values: np.ndarray, stds: np.ndarray) -> tuple[float, float]:
    """Median of the reference windows and the σ of one window about it: the larger of their
    typical σ and their scatter (1.4826·MAD), as the drift chart takes it."""
    values = values[np.isfinite(values)]
    if values.size == 0:
        return math.nan, math.nan
    centre = float(np.median(values))
    scatter = 1.4826 * float(np.median(np.abs(values - centre))) if values.size >= 3 else 0.0
    stds = stds[np.isfinite(stds)]
    return centre, max(float(np.median(stds)) if stds.size else 0.0, scatter)


def _window_times(frame: pl.DataFrame) -> np.ndarray:
    """Each window's mid time, s since the Unix epoch: the recording's start (or its night's
    midnight, UTC, when unknown) plus the window's middle."""
    mids = ((frame["t_start_s"] + frame["t_end_s"]) / 2).to_numpy()
    starts = frame["started_at"].to_list() if "started_at" in frame.columns else [None] * frame.height
    nights = frame["night"].to_list() if "night" in frame.columns else [None] * frame.height
    base = []
    for start, night in zip(starts, nights):
        if start is None and night is not None:
            start = datetime(night.year, night.month, night.day, tzinfo=UTC)
        base.append(start.timestamp() if start is not None else 0.0)
    return np.asarray(base) + mids


def _recording_time(frame: pl.DataFrame) -> tuple[np.ndarray, Axis]:
    """Each window's middle on an axis of recording time (h) where the recordings follow one
    another in order of their start, without the hours between them, and each night begins
    after a gap of its own: a night of recordings at 01:00 and 09:00 gets an even axis, and
    several nights do not squash into one stretched clock. Ticks: each night's start, labelled
    with its date and its first recording's start (UTC)."""
    times = _window_times(frame)
    starts = times - ((frame["t_start_s"] + frame["t_end_s"]) / 2).to_numpy()
    nights = (frame["night"].to_list() if "night" in frame.columns else [None] * frame.height)
    recordings = frame["recording"].to_list()
    ends = frame["t_end_s"].cast(pl.Float64).to_numpy()
    keys = list(zip(map(str, nights), starts.tolist(), recordings))
    length: dict[tuple, float] = {}
    for key, end in zip(keys, ends.tolist()):
        length[key] = float(np.fmax(length.get(key, np.nan), end))
    order = sorted(length)
    total = sum(length.values())
    gap = 0.04 * total
    offset, ticks, labels, at, previous = {}, [], [], 0.0, None
    for key in order:
        night = key[0]
        if night != previous:
            if previous is not None:
                at += gap
            ticks.append(at / 3600.0)
            clock = datetime.fromtimestamp(key[1], UTC)
            labels.append(f"{clock:%m-%d %H:%M}")
            previous = night
        offset[key] = at
        at += length[key]
    x = np.array([(offset[key] + (t - key[1])) / 3600.0 for key, t in zip(keys, times.tolist())])
    span = max(at / 3600.0, 1e-3)
    axis = Axis(-0.03 * span, 1.03 * span, tuple(ticks), tuple(labels), "recording time (h), gaps left out")
    return x, axis


def _static_map_plot(now: pl.DataFrame, ok: pl.DataFrame) -> str:
    maps = [(m, r) for m, r in ((_static_map(r), r) for r in now.iter_rows(named=True)) if m]
    if not maps:
        return ""
    from plotly.colors import sample_colorscale

    u = np.linspace(min(m.u_lo for m, _ in maps) - 0.03, max(m.u_hi for m, _ in maps) + 0.03, 120)
    temps = np.array([np.nan if r.get("oil_temp_c") is None else float(r["oil_temp_c"]) for _, r in maps])
    t_lo, t_hi = (float(np.nanmin(temps)), float(np.nanmax(temps))) if np.isfinite(temps).any() else (0.0, 0.0)
    shade = np.where(np.isfinite(temps), (temps - t_lo) / (t_hi - t_lo), 0.5) if t_hi > t_lo else np.full(len(maps), 0.5)
    colours = sample_colorscale("Viridis", list(shade))
    data = []
    for i, ((m, r), colour) in enumerate(zip(maps, colours)):
        data.append(_scatter(x=u, y=m(u), mode="lines", line={"color": colour, "width": 1.1},
                             name="tonight's windows", legendgroup="windows", showlegend=i == 0,
                             hovertemplate=f"{_e(r['recording'])} · {r['t_start_s']:.0f} s · "
                             f"{temps[i]:.0f} °C<br>u %{{x:.3f}}, f %{{y:.1f}} deg/s<extra></extra>"))
    if t_hi > t_lo:
        # an invisible trace that carries the colour bar of the oil temperature
        data.append(_scatter(x=[u[0]], y=[float(maps[0][0](u[:1])[0])], mode="markers", showlegend=False,
                             hoverinfo="skip", marker={"size": 0.1, "color": [t_lo], "cmin": t_lo, "cmax": t_hi,
                                                       "colorscale": _viridis(), "showscale": True,
                                                       "colorbar": {"title": {"text": "oil (°C)"}, "thickness": 12}}))
    if "drift_reference" in ok.columns:
        ref = ok.filter(pl.col("drift_reference").fill_null(False))
        reference = _static_map({p: ref[p].cast(pl.Float64).median() for p in MAP_PARAMETERS}) if ref.height else None
        if reference is not None:
            data.append(_scatter(x=u, y=reference(u), mode="lines", name="reference's median map",
                                 line={"color": "#000000", "width": 1.6, "dash": "dash"}))
    layout = {"xaxis": {"title": {"text": "duty u (0–1)"}},
              "yaxis": {"title": {"text": "steady-state velocity f(u) (deg/s)"}}}
    return _figure(data, layout, 380)


@lru_cache(maxsize=1)
def _viridis() -> list:
    """The Viridis colour scale, spelt out as plotly's graph objects hand it to plotly.js."""
    import plotly.graph_objects as go

    return go.scatter.Marker(colorscale="Viridis").to_plotly_json()["colorscale"]


def _static_map(row: Mapping) -> StaticMap | None:
    try:
        return StaticMap(*(float(row[p]) for p in MAP_PARAMETERS))
    except (TypeError, ValueError, KeyError):
        return None


def _overlay_plot(overlays: Sequence[VelocityOverlay]) -> str:
    ranked = sorted(overlays, key=lambda o: o.rank != "best")
    layout = _grid(1, len(ranked), horizontal_spacing=0.08, titles=[
        f"{o.rank}: {_e(o.recording)}, {o.window.t_start_s:.0f} s, validation fit {o.fit_valid_pct:.1f} %"
        for o in ranked])
    data = []
    for col, o in enumerate(ranked, start=1):
        w = o.window
        cell = _cell(len(ranked), 1, col)
        traces = [_scatter(x=w.t_s, y=w.velocity_deg_s, mode="lines", name="measured (Kalman)",
                           line={"color": REF_COLOUR, "width": 1})]
        if w.model_velocity_deg_s is not None:
            traces.append(_scatter(x=w.t_s, y=w.model_velocity_deg_s, mode="lines", name="model",
                                   line={"color": OK_COLOUR, "width": 1.2}))
        if 0 < w.n_train < len(w.t_s):
            v = np.concatenate([w.velocity_deg_s, w.model_velocity_deg_s if w.model_velocity_deg_s is not None else []])
            split = float(w.t_s[w.n_train - 1])
            traces.append(_scatter(x=[split, split], y=[float(v.min()), float(v.max())], mode="lines",
                                   name="end of the identification part", hoverinfo="skip",
                                   line={"color": "#000000", "width": 1, "dash": "dot"}))
        for trace in traces:
            trace.update(legendgroup=trace["name"], showlegend=col == 1)
            data.append(_on(trace, cell))
        _axis(layout, cell[0], title={"text": "recording time (s)"})
        _axis(layout, cell[1], title={"text": "velocity (deg/s)"})
    return _figure(data, layout, 340)


def _step_plots(steps: Sequence[StepCurve]) -> str:
    sizes = sorted({s.step_deg for s in steps}, key=lambda v: (abs(v), -v))
    layout = _grid(1, len(sizes), titles=[f"step {size:+g}°" for size in sizes], horizontal_spacing=0.06)
    data = []
    shown: set[str] = set()
    for col, size in enumerate(sizes, start=1):
        cell = _cell(len(sizes), 1, col)
        mine = [s for s in steps if s.step_deg == size]
        t_end = max(float(s.t_s[-1]) for s in mine)
        traces = [_scatter(x=[0.0, t_end], y=[size, size], mode="lines", name="the step",
                           line={"color": "#000000", "width": 1, "dash": "dash"})]
        traces += [_scatter(x=s.t_s, y=s.position_deg - s.start_deg, mode="lines",
                            name=CONTROLLER_NAMES.get(s.controller, s.controller),
                            line={"color": CONTROLLER_COLOURS.get(s.controller, "#000000"), "width": 1.3})
                   for s in mine]
        for trace in traces:
            data.append(_on(_legend_once(trace, shown), cell))
        _axis(layout, cell[0], title={"text": "time from the step (s)"})
        _axis(layout, cell[1], title={"text": "position change (deg)"})
    return _figure(data, layout, 320)


BODE_POINTS = 400


def _bode_plot(designs: pl.DataFrame, fits: pl.DataFrame, tuning: TuningSettings) -> str:
    """Bode plot of the loop ``C·P`` of each design of one window (tonight's best-fitting window
    with designs), the exact delay, the margins marked where :mod:`vctlog.control.margins` finds
    them. The plant is the window's model linearised as the tuning did (``tuning``: its loop
    delay and operating duty)."""
    designed = designs.filter(pl.col("tau").is_not_null()) if "tau" in designs.columns else designs.clear()
    windows = fits.filter(pl.col("status") == FitStatus.OK).join(
        designed.select("recording", "t_start_s").unique(), on=["recording", "t_start_s"], how="semi")
    if not windows.height:
        return ""
    best = windows.sort(["fit_valid_pct", "t_start_s"], descending=[True, False], nulls_last=True).row(0, named=True)
    model = window_model(best)
    if model is None:
        return ""
    loops = []
    for controller, colour in CONTROLLER_COLOURS.items():
        rows = designed.filter((pl.col("recording") == best["recording"]) & (pl.col("t_start_s") == best["t_start_s"])
                               & (pl.col("controller") == controller))
        if rows.height:
            r = rows.row(0, named=True)
            gains = PIDGains(r["kp"], r["ki"], r["kd"], r["tau"], r.get("aw_gain") or 0.0)
            loops.append((controller, colour, analyse(controller, model, gains, tuning)))
    if not loops:
        return ""
    layout = _grid(2, 1, shared_xaxes=True, vertical_spacing=0.08)
    magnitude, phase = _cell(1, 1, 1), _cell(1, 2, 1)
    data = []
    crossings = [w for *_, d in loops for w in (d.margins.wgc_rad_s, d.margins.wpc_rad_s) if math.isfinite(w)]
    lo = 0.1 * min(crossings, default=1.0)
    omega = np.geomspace(lo, max(100 * lo, 3 * max(crossings, default=10.0)), BODE_POINTS)
    for controller, colour, d in loops:
        name = CONTROLLER_NAMES[controller]
        loop = loop_response(d.gains, d.plant, omega, "exact")
        data.append(_on(_scatter(x=omega, y=20 * np.log10(np.abs(loop)), mode="lines", name=name, legendgroup=name,
                                 line={"color": colour}), magnitude))
        data.append(_on(_scatter(x=omega, y=np.degrees(np.unwrap(np.angle(loop))), mode="lines", name=name,
                                 legendgroup=name, showlegend=False, line={"color": colour}), phase))
        m = d.margins
        if math.isfinite(m.gm_db) and math.isfinite(m.wpc_rad_s):
            data.append(_on(_scatter(x=[m.wpc_rad_s] * 2, y=[-m.gm_db, 0.0], mode="lines+markers",
                                     name=f"{name} gain margin {m.gm_db:.1f} dB at {m.wpc_rad_s:.3g} rad/s",
                                     line={"color": colour, "width": 3, "dash": "dot"}), magnitude))
        if math.isfinite(m.pm_deg) and math.isfinite(m.wgc_rad_s):
            data.append(_on(_scatter(x=[m.wgc_rad_s] * 2, y=[-180.0, m.pm_deg - 180.0], mode="lines+markers",
                                     name=f"{name} phase margin {m.pm_deg:.1f}° at {m.wgc_rad_s:.3g} rad/s",
                                     line={"color": colour, "width": 3, "dash": "dash"}), phase))
    for row, (cell, level, title) in enumerate(((magnitude, 0.0, "|L| (dB)"), (phase, -180.0, "phase of L (deg)")),
                                               start=1):
        data.append(_on(_scatter(x=[omega[0], omega[-1]], y=[level, level], mode="lines", hoverinfo="skip",
                                 name="0 dB and −180°", legendgroup="levels", showlegend=row == 1,
                                 line={"color": "#000000", "width": 1, "dash": "dash"}), cell))
        _axis(layout, cell[0], type="log", title={"text": "frequency ω (rad/s)"})
        _axis(layout, cell[1], title={"text": title})
    fit = best["fit_valid_pct"]
    quality = f" (validation fit {fit:.1f} %)" if fit is not None and math.isfinite(fit) else ""
    return (f"<p class=\"legend\">the loop L = C·P of each design of {_e(best['recording'])}, window from "
            f"{best['t_start_s']:.0f} s{quality}, on its model "
            "linearised with the loop's delay</p>" + _figure(data, layout, 560))


def _margin_plots(designs: pl.DataFrame) -> str:
    per_design = designs.unique(["recording", "t_start_s", "controller", "plant"], keep="first",
                                maintain_order=True)
    x, axis = _recording_time(per_design)
    layout = _grid(1, 2, horizontal_spacing=0.1)
    data = []
    for col, (column, title) in enumerate((("gm_db", "gain margin (dB)"), ("pm_deg", "phase margin (deg)")), start=1):
        cell = _cell(2, 1, col)
        y = per_design[column].cast(pl.Float64).fill_null(np.nan).to_numpy()
        for controller, colour in CONTROLLER_COLOURS.items():
            sel = (per_design["controller"] == controller).to_numpy()
            if sel.any():
                data.append(_on(_scatter(x=x[sel], y=y[sel], mode="markers", name=CONTROLLER_NAMES[controller],
                                         marker={"color": colour, "size": 6}, legendgroup=controller,
                                         showlegend=col == 1), cell))
        _axis(layout, cell[0], title={"text": axis.title}, range=[axis.lo, axis.hi], tickvals=list(axis.ticks),
              ticktext=list(axis.labels))
        _axis(layout, cell[1], title={"text": title})
    return _figure(data, layout, 320)


# -- helpers ------------------------------------------------------------------------------------

def _is(col: pl.Expr, value) -> pl.Expr:
    return col.is_null() if value is None else col == value


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "–"
    return f"{seconds / 60:.1f} min" if seconds >= 120 else f"{seconds:.0f} s"


def _relative_link(path: str) -> str:
    """``path`` (relative to the report) as a link that stays a relative path: every segment
    percent-encoded, so that a file name cannot become a scheme (``javascript:``), a query or a
    fragment, and led by ``./``."""
    return "./" + "/".join(quote(part, safe="") for part in PurePosixPath(path).parts)


def _e(value) -> str:
    return html.escape(str(value), quote=True)


_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1060px; color: #222; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; }
h3 { font-size: 1em; margin: 1.2em 0 0.3em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }
td, th { border: 1px solid #ddd; padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #f4f4f4; } .bad { color: #b00; font-weight: 600; } .good { color: #070; }
.notes, .legend { font-size: 0.85em; color: #555; } code { background: #f4f4f4; padding: 0 3px; }
"""

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>{style}</style>
{script}
</head>
<body>
{body}
</body>
</html>
"""
