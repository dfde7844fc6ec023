"""The morning report: what it shows, in which order, self-contained, and that a browser renders it.

The data are synthetic and known: engine E1's inlet over two nights, the first night the
reference, the second with two windows drifting in ``u0`` and ``M``; one recording failed.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import html
import json
import re
import shlex
import shutil
import subprocess
import urllib.parse
from datetime import UTC, date, datetime

import numpy as np
import polars as pl
import plotly.graph_objects as go
import plotly.io as pio
import pytest
from plotly.offline import get_plotlyjs

from vctlog.report import (
    PARAMETERS,
    UNITS,
    RecordingRow,
    ReportData,
    ReportSettings,
    StepCurve,
    VelocityOverlay,
    _recording_time,
    render_report,
    velocity_overlays,
    write_report,
)
from vctlog.control.tuning import TuningSettings
from vctlog.model import T_CTRL
from vctlog.viz.windows import window_model

WINDOWS = 5
ALARMED = (3, 4)
"""Windows of the second night that drift (in u0 and M)."""


def _fits(recording: str, night: date, started: datetime, drifting: bool) -> pl.DataFrame:
    rng = np.random.default_rng(len(recording))
    n = WINDOWS
    rows = {
        "recording": [recording] * n, "engine_id": ["E1"] * n, "actuator": ["inlet"] * n,
        "t_start_s": 20.0 * np.arange(n), "t_end_s": 20.0 * np.arange(n) + 100.0,
        "oil_temp_c": 85.0 + rng.normal(0, 2, n),
        "u0": 0.5 + rng.normal(0, 0.002, n), "a1": 150 + rng.normal(0, 5, n), "a2": 300 + rng.normal(0, 20, n),
        "b1": 140 + rng.normal(0, 5, n), "b2": -280 + rng.normal(0, 20, n),
        "u_lo": 0.2 + rng.normal(0, 0.005, n), "u_hi": 0.8 + rng.normal(0, 0.005, n),
        "M": 0.02 + rng.normal(0, 0.001, n), "b": [1.0] * n, "td_s": [0.02] * n,
        **{f"{p}_std": np.full(n, s) for p, s in (("u0", 0.002), ("a1", 5.0), ("a2", 20.0), ("b1", 5.0),
                                                   ("b2", 20.0), ("u_lo", 0.005), ("u_hi", 0.005),
                                                   ("M", 0.001), ("td_s", 0.005))},
        "fit_train_pct": [90.0] * n, "fit_valid_pct": [88.0 - i for i in range(n)],
        "fit_valid_linear_pct": [60.0] * n, "resid_white": [True] * (n - 2) + [False, None],
        "duty_resid_independent": [True] * (n - 1) + [None],
        "param_corr_max": [0.5, -0.97, 0.3, 0.2, None], "param_corr_pair": ["a1,b1", "u0,M", "a1,a2", "a1,a2", None], "status": ["ok"] * (n - 1) + ["unidentifiable"],
        "drift_alarm": [False] * n, "drift_params": [""] * n, "drift_score": [0.1] * n,
        "night": [night] * n, "started_at": [started] * n, "drift_reference": [not drifting] * (n - 1) + [False],
    }
    frame = pl.DataFrame(rows)
    if drifting:
        alarm = pl.Series(np.isin(np.arange(n), ALARMED))
        frame = frame.with_columns(
            pl.when(alarm).then(pl.col("u0") + 0.05).otherwise(pl.col("u0")).alias("u0"),
            pl.when(alarm).then(pl.col("M") * 2).otherwise(pl.col("M")).alias("M"),
            pl.Series("status", ["ok"] * n),
            pl.Series("drift_alarm", alarm),
            pl.Series("drift_params", ["M,u0" if a else "" for a in alarm]),
            pl.Series("drift_score", [3.5 if a else 0.2 for a in alarm]),
        )
    return frame


PID_GAINS, NLI_GAINS, TAU = (0.05, 0.2, 0.001), (12.0, 30.0, 0.05), 100.0
"""The designs' kp, ki, kd (the PID's in duty per deg, the NLI-PID's per deg/s) and derivative corner (rad/s)."""


def _replays(recording: str, started: datetime) -> pl.DataFrame:
    rows = []
    for k in range(WINDOWS):
        for controller, gm, pm, (kp, ki, kd) in (("pid", 3.2, 36.0, PID_GAINS), ("nli_pid", 8.1, 49.5, NLI_GAINS)):
            for step in (10.0, -10.0):
                rows.append({"recording": recording, "engine_id": "E1", "actuator": "inlet",
                             "t_start_s": 20.0 * k, "t_end_s": 20.0 * k + 100, "controller": controller,
                             "plant": "model", "step_deg": step, "kp": kp, "ki": ki, "kd": kd,
                             "tau": TAU, "aw_gain": 1.0,
                             "gm_db": gm + 0.1 * k, "pm_deg": pm, "wc_rad_s": 20.0, "overshoot_pct": 5.0,
                             "settling_s": 0.4, "rise_s": 0.1, "fit_closed_loop_pct": None})
        rows.append({"recording": recording, "engine_id": "E1", "actuator": "inlet", "t_start_s": 20.0 * k,
                     "t_end_s": 20.0 * k + 100, "controller": "bench_pi", "plant": "model", "step_deg": None,
                     "kp": 0.02, "ki": 0.04, "kd": 0.0, "tau": None, "aw_gain": None, "gm_db": 11.0, "pm_deg": 50.0, "wc_rad_s": 8.0,
                     "overshoot_pct": None, "settling_s": None, "rise_s": None, "fit_closed_loop_pct": 86.0})
    return pl.DataFrame(rows).with_columns(pl.lit(started).alias("started_at"))


def _steps() -> tuple[StepCurve, ...]:
    t = np.arange(200) * 0.01
    out = []
    for controller, tau in (("pid", 0.08), ("nli_pid", 0.12)):
        for step in (10.0, -10.0, 40.0, -40.0):
            y = 30.0 + step * (1 - np.exp(-t / tau))
            out.append(StepCurve("E1", "inlet", "night2", 40.0, controller, step, 30.0, t, y))
    return tuple(out)


N1 = datetime(2026, 3, 1, 22, 0, tzinfo=UTC)
N2 = datetime(2026, 3, 2, 22, 0, tzinfo=UTC)


def _data(stem: str = "night2") -> ReportData:
    history = pl.concat([_fits("night1", N1.date(), N1, False), _fits(stem, N2.date(), N2, True)])
    recordings = (
        RecordingRow(stem, f"{stem}.mf4", "ok", engine_id="E1", started_at=N2.isoformat(), duration_s=200.0,
                     notes=("bridged 2 dropouts",), rrd=f"{stem}/{stem}.rrd"),
        RecordingRow("cut", "cut.mf4", "failed", reason="ingest: truncated MDF4 (block at 4096 ends past the file)"),
    )
    return ReportData(recordings=recordings, history=history, replays=_replays(stem, N2), steps=_steps(),
                      references={"E1": "first night 2026-03-01"})


def _figures(text: str) -> list[dict]:
    """Every Plotly figure of the page: its div id, traces and layout, as the page hands them to plotly.js."""
    decoder = json.JSONDecoder()
    out = []
    for m in re.finditer(r'Plotly\.newPlot\(\s*"([^"]+)",\s*', text):
        data, end = decoder.raw_decode(text, m.end())
        layout, _ = decoder.raw_decode(text, re.compile(r",\s*").match(text, end).end())
        out.append({"id": m.group(1), "data": data, "layout": layout})
    return out


def _values(v) -> np.ndarray:
    """A trace's array as Plotly serialises it: a list, or a typed array (dtype + base64 bytes)."""
    if isinstance(v, dict):
        return np.frombuffer(base64.b64decode(v["bdata"]), dtype=np.dtype(v["dtype"]))
    return np.asarray(v, dtype=float)


def _axes(figure: dict) -> dict[str, dict]:
    return {k: v for k, v in figure["layout"].items() if re.fullmatch(r"[xy]axis\d*", k)}


def _axis_titles(figure: dict) -> set[str]:
    return {a.get("title", {}).get("text", "") for a in _axes(figure).values()}


def _find(text: str, axis_title: str) -> dict:
    return next(f for f in _figures(text) if axis_title in _axis_titles(f))


def _traces_on(figure: dict, axis: str) -> list[dict]:
    """The traces drawn against the x axis ``axis`` (``x``, ``x2``, …)."""
    return [t for t in figure["data"] if t.get("xaxis", "x") == axis]


def test_alarms_come_first_then_the_recordings_then_the_plots():
    text = render_report(_data())
    alarms, recordings, inlet = text.index('id="alarms"'), text.index('id="recordings"'), text.index("inlet · engine E1")
    assert alarms < recordings < inlet
    section = text[alarms:recordings]
    # the drifting actuator, its share of windows, the parameters, the worst score
    assert "<td>E1</td><td>night2</td><td>inlet</td><td>2/5</td><td>M, u0</td><td>60 s</td><td>3.50</td>" in section
    # the failed recording, named with its reason, among the alarms and in the table
    assert "cut.mf4" in section and "truncated MDF4 (block at 4096 ends past the file)" in section
    table = text[recordings:inlet]
    assert '<tr class="failed"><td>cut</td>' in table and '<tr class="ok"><td>night2</td>' in table
    assert "<td>5/5</td><td>2</td>" in table  # windows ok, alarmed windows
    assert "reference: first night 2026-03-01" in text


def test_plotly_js_is_inlined_once_and_nothing_is_fetched():
    text = render_report(_data())
    figures = _figures(text)
    # parameters against time, against oil; tonight's maps; steps; Bode; margins
    assert len(figures) == 6 and len({f["id"] for f in figures}) == 6
    scripts = re.findall(r"<script\b[^>]*>", text)
    assert text.count(get_plotlyjs()) == 1 and len(scripts) == 1 + len(figures)
    assert all("src=" not in s for s in scripts) and "<link" not in text and "<img" not in text
    assert re.findall(r'(?:src|href)="(?!\./night2/night2\.rrd)', text.replace(get_plotlyjs(), "")) == []


def test_every_figure_has_axis_titles_with_units_and_a_legend_when_it_has_several_traces():
    figures = _figures(render_report(_data()))
    for f in figures:
        for name, axis in _axes(f).items():
            title = axis.get("title", {}).get("text", "")
            assert re.search(r"\(.+\)", title), (name, title)  # a unit in parentheses
        names = {t["name"] for t in f["data"] if t.get("showlegend", True) is not False and t.get("name")}
        if len(f["data"]) > 1:
            assert len(names) >= 2, f["layout"].get("title")
    steps = _find(render_report(_data()), "position change (deg)")
    assert {t["name"] for t in steps["data"]} == {"PID", "NLI-PID", "the step"}


def test_parameter_panels_draw_every_ok_window_and_flag_the_drifting_ones_in_red():
    text = render_report(_data())
    time = _find(text, "u0 (duty)")
    u0_axis = next(k for k, v in _axes(time).items() if v.get("title", {}).get("text") == "u0 (duty)")
    u0 = _traces_on(time, "x" + u0_axis[5:])
    counts = {t["name"]: len(_values(t["x"])) for t in u0 if t.get("mode") == "markers"}
    # night1: 4 ok reference windows (grey); night2: 5 ok, 2 of them drifting in u0 (red)
    assert counts == {"reference window": 4, "window ±2σ": 3, "drifting": 2}
    assert {t["name"]: t["marker"]["color"] for t in u0 if t.get("mode") == "markers"} == {
        "reference window": "#8c8c8c", "window ±2σ": "#1f77b4", "drifting": "#d62728"}
    # the ±2σ bars: twice each window's σ (0.002)
    assert np.allclose(_values(next(t for t in u0 if t["name"] == "window ±2σ")["error_y"]["array"]), 0.004)
    td_axis = next(k for k, v in _axes(time).items() if v.get("title", {}).get("text") == "td_s (s)")
    assert "drifting" not in {t["name"] for t in _traces_on(time, "x" + td_axis[5:])}  # td_s does not drift
    # the reference band is drawn: a filled trace around the reference windows' median
    [band] = [t for t in u0 if t.get("fill") == "toself"]
    reference = _data().history.filter(pl.col("recording") == "night1", pl.col("status") == "ok")["u0"]
    assert _values(band["y"]).min() < reference.median() < _values(band["y"]).max()


def test_bode_of_each_design_with_its_margins_where_the_loop_crosses():
    text = render_report(_data())
    bode = _find(text, "|L| (dB)")
    # tonight's best window by validation fit: night2's first (88 %)
    best = _data().history.filter(pl.col("recording") == "night2", pl.col("t_start_s") == 0.0).row(0, named=True)
    assert "window from 0 s (validation fit 88.0 %)" in text
    for controller, (kp, ki, kd) in (("PID", PID_GAINS), ("NLI-PID", NLI_GAINS)):
        mag, phase = (next(t for t in bode["data"] if t["name"] == controller and t.get("yaxis", "y") == axis)
                      for axis in ("y", "y2"))
        w = _values(mag["x"])
        # the loop by hand: K·e^{−sτd}/(s(Ms + 1)) · (kp + ki/s + kd·s/(s/τ + 1)), at the
        # linear PID's operating duty (halfway to u_hi on the steeper branch), or K = 1 inverted
        u0, a1, a2, u_hi, u_lo = best["u0"], best["a1"], best["a2"], best["u_hi"], best["u_lo"]
        s = 1j * w
        if controller == "PID":
            up = (a1 * (u_hi - u0) + a2 * (u_hi - u0) ** 2) / (u_hi - u0)
            down = (best["b1"] * (u0 - u_lo) - best["b2"] * (u0 - u_lo) ** 2) / (u0 - u_lo)
            assert up >= down
            gain = a1 + 2 * a2 * (0.5 * (u0 + u_hi) - u0)
        else:
            gain = 1.0
        loop = (gain / (s * (best["M"] * s + 1)) * (kp + ki / s + kd * s / (s / TAU + 1)))
        # (the delay only turns the phase; its magnitude is 1)
        assert np.allclose(_values(mag["y"]), 20 * np.log10(np.abs(loop)), atol=1e-6)
        gm = next(t for t in bode["data"] if t["name"].startswith(f"{controller} gain margin"))
        pm = next(t for t in bode["data"] if t["name"].startswith(f"{controller} phase margin"))
        # the marks stand where the drawn curves cross 0 dB and −180°, as long as the margins
        w_pc, w_gc = _values(gm["x"])[0], _values(pm["x"])[0]
        ph = _values(phase["y"])
        assert np.interp(np.log(w_pc), np.log(w), ph) == pytest.approx(-180.0, abs=1.0)
        assert np.interp(np.log(w_gc), np.log(w), _values(mag["y"])) == pytest.approx(0.0, abs=0.1)
        gm_db = -np.interp(np.log(w_pc), np.log(w), _values(mag["y"]))
        assert _values(gm["y"])[0] == pytest.approx(-gm_db, abs=0.1)
        assert _values(pm["y"])[1] - _values(pm["y"])[0] == pytest.approx(
            np.interp(np.log(w_gc), np.log(w), ph) + 180.0, abs=1.0)


TRAIN_FRACTION = 0.7


def _overlays() -> tuple[VelocityOverlay, ...]:
    """Tonight's best and worst inlet window over channels that night2's best window's model made."""
    tonight = _data().history.filter(pl.col("recording") == "night2")
    truth = window_model(tonight.filter(pl.col("t_start_s") == 0.0).row(0, named=True))
    t = np.arange(0.0, 200.0, T_CTRL)
    duty = 0.5 + 0.12 * np.sin(2 * np.pi * t / 3.0)
    frame = pl.DataFrame({"t_s": t, "duty": duty, "velocity_deg_s": truth.simulate_velocity(duty),
                          "position_deg": np.zeros_like(t)})
    return velocity_overlays(tonight, lambda recording, wanted: [frame if actuator == "inlet" else None
                                                                 for actuator, _, _ in wanted],
                             TRAIN_FRACTION)


def test_velocity_overlay_of_the_best_and_the_worst_window():
    best, worst = _overlays()
    # validation fits 88, 87, 86, 85, 84 at windows from 0, 20, …, 80 s
    assert (best.rank, best.window.t_start_s, best.fit_valid_pct) == ("best", 0.0, 88.0)
    assert (worst.rank, worst.window.t_start_s, worst.fit_valid_pct) == ("worst", 80.0, 84.0)
    # the data were made by the best window's model: it follows them, the drifted worst one does not
    def misfit(o: VelocityOverlay) -> float:
        w = o.window
        return float(np.abs(w.model_velocity_deg_s - w.velocity_deg_s).max() / np.ptp(w.velocity_deg_s))
    assert misfit(best) < 0.01 and misfit(worst) > 0.1
    text = render_report(dataclasses.replace(_data(), overlays=_overlays()))
    figure = _find(text, "velocity (deg/s)")
    titles = [a["text"] for a in figure["layout"]["annotations"]]
    assert titles == ["best: night2, 0 s, validation fit 88.0 %", "worst: night2, 80 s, validation fit 84.0 %"]
    for o, axis in ((best, "x"), (worst, "x2")):
        traces = {t["name"]: t for t in _traces_on(figure, axis)}
        assert set(traces) == {"measured (Kalman)", "model", "end of the identification part"}
        assert np.allclose(_values(traces["measured (Kalman)"]["y"]), o.window.velocity_deg_s)
        assert np.allclose(_values(traces["model"]["y"]), o.window.model_velocity_deg_s)
        n = len(o.window.t_s)
        assert n == round(100.0 / T_CTRL)
        split = _values(traces["end of the identification part"]["x"])
        assert split[0] == pytest.approx(o.window.t_start_s + (round(TRAIN_FRACTION * n) - 1) * T_CTRL, abs=1e-9)


def test_bode_margins_are_of_the_loop_delay_the_designs_were_tuned_for():
    def margins(data: ReportData) -> dict[str, tuple[float, float]]:
        bode = _find(render_report(data), "|L| (dB)")
        return {t["name"].split(" phase")[0]: (_values(t["x"])[0], _values(t["y"])[1] - _values(t["y"])[0])
                for t in bode["data"] if " phase margin " in t["name"]}
    default = TuningSettings()
    slower = dataclasses.replace(default, reading_period_s=default.reading_period_s + 0.01)
    before, after = margins(_data()), margins(dataclasses.replace(_data(), tuning=slower))
    for controller in ("PID", "NLI-PID"):
        (w_gc, pm), (w_gc2, pm2) = before[controller], after[controller]
        # 5 ms more delay (half the reading period) leaves |L| as it is and turns the phase by ω·5 ms
        assert w_gc2 == pytest.approx(w_gc, rel=1e-6)
        assert pm - pm2 == pytest.approx(np.degrees(w_gc * 0.005), rel=1e-3)


def test_rrd_links_and_how_to_open_them():
    text = render_report(_data())
    assert '<a href="./night2/night2.rrd">night2.rrd</a>' in text
    assert "<code>vctlog view night2/night2.rrd</code>" in text
    assert "vctlog view --serve STEM/STEM.rrd" in text


@pytest.mark.parametrize("stem", ["javascript:alert(1)%2f%2f", "data:text,<b>x</b>",
                                  "a b#c?d", "-rf", "it's"])
def test_hostile_names_give_relative_links_and_quoted_view_hints(stem):
    text = render_report(_data(stem=stem)).replace(get_plotlyjs(), "")
    rrd = f"{stem}/{stem}.rrd"
    [href] = re.findall(r'<a href="([^"]*)"', text)
    target = urllib.parse.urlsplit(html.unescape(href))
    # a relative path (no scheme, host, query or fragment) that decodes back to the file
    assert (target.scheme, target.netloc, target.query, target.fragment) == ("", "", "", "")
    assert urllib.parse.unquote(target.path) == f"./{rrd}"
    hint = re.findall(r"<code>vctlog view ([^<]*)</code>", text)[0]  # the recordings table's
    assert shlex.split(html.unescape(hint)) == [rrd]


def test_render_is_deterministic_and_escapes_names():
    data = _data(stem="a<b>&c")
    first = render_report(data, ReportSettings(title="night of <E1>"))
    assert first == render_report(data, ReportSettings(title="night of <E1>"))
    assert "a&lt;b&gt;&amp;c" in first and "a<b>" not in first
    assert "<title>night of &lt;E1&gt;</title>" in first


FIGURES_AS_GRAPH_OBJECTS_BUILT_THEM = [
    ("8ea00fe8f4bf6f40", "b28516973f4c275f"),
    ("3039155d48c60bea", "afca9ae03330ad23"),
    ("679164bc05aedf70", "430d7c70837c9604"),
    ("1843014cc4b415c3", "2b0e87b87c0a3538"),
    ("724cab2291bea24a", "614a92aaa02da89d"),
    ("5abe1e26124851a3", "bd7d26f728e6c465"),
    ("902c3f2f0d951305", "c0491a212490c534"),
]
"""Digests (layout, traces) of each figure of the test night's page (with its overlays) as the
report built them with plotly's graph objects, before it built them as plain data."""


def _digest(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def test_the_figures_are_those_the_graph_objects_made():
    """Titles, axes, traces and every x and y, bit for bit (this machine's floats)."""
    figures = _figures(render_report(dataclasses.replace(_data(), overlays=_overlays())))
    assert [(_digest(f["layout"]), _digest(f["data"])) for f in figures] == FIGURES_AS_GRAPH_OBJECTS_BUILT_THEM


def test_plotlys_graph_objects_leave_the_figures_as_they_are():
    """Validated and coerced by plotly (a colour scale named, a title as a bare string, a
    misspelt property would not survive), each figure comes back unchanged."""
    for f in _figures(render_report(dataclasses.replace(_data(), overlays=_overlays()))):
        again = json.loads(pio.to_json(go.Figure(data=f["data"], layout=f["layout"]), validate=False))
        assert (again["data"], again["layout"]) == (f["data"], f["layout"])


def test_an_empty_night_renders():
    text = render_report(ReportData(recordings=(), history=pl.DataFrame(), replays=pl.DataFrame()))
    assert "no drift alarms; every recording processed" in text
    assert _figures(text) == [] and "<script" not in text  # no figure, no plotly.js


def test_identification_quality_per_recording_tonight():
    text = render_report(_data())
    section = text[text.index("Identification quality (tonight)"):text.index("Largest drift score tonight")]
    # night2's 5 windows are all ok: validation fit 88, 87, 86, 85, 84 → median 86, worst 84
    row = re.search(r"<tr><td>night2</td>.*?</tr>", section)[0]
    assert "<td>5/5</td><td>90.0 (worst 90.0)</td><td>86.0 (worst 84.0)</td><td>60.0 (worst 60.0)</td>" in row
    # residual whiteness: 3 of the 4 tested windows pass; duty independence: all 4 tested
    assert '<td class="bad">3/4 not white</td><td class="good">4/4 independent</td>' in row
    assert "<td>u0–M -0.97</td>" in row


def test_glossary_units_and_gains_in_their_own_units():
    text = render_report(_data())
    glossary = text[text.index('id="glossary"'):]
    for p in PARAMETERS:
        assert f"<tr><td>{p}</td>" in glossary
    assert "<tr><td>M</td><td>s</td><td>time constant" in glossary
    assert "<tr><td>PID</td><td>duty/deg</td><td>duty/(deg·s)</td>" in glossary
    assert "<tr><td>NLI-PID</td><td>1/s</td><td>1/s²</td>" in glossary
    margins = text[text.index("Designs and margins"):text.index('id="glossary"')]
    assert "<th>gain margin (dB)</th>" in margins and "gm_db" not in margins
    pid = re.search(r"<tr><td>PID</td>.*?</tr>", margins)[0]
    nli = re.search(r"<tr><td>NLI-PID</td>.*?</tr>", margins)[0]
    assert " duty/deg</td>" in pid and " 1/s</td>" in nli


def test_the_drift_score_is_explained_in_words():
    text = render_report(_data())
    alarms = text[text.index('id="alarms"'):text.index('id="recordings"')]
    assert "<th>drift score</th>" in alarms and "share of the alarm limit" in alarms
    assert "Largest drift score tonight: <b>3.50</b> — at or past the alarm limit" in text


def test_panels_only_where_there_is_data():
    data = _data()
    # one ok window only: a table of estimates, no near-empty panels
    one = data.history.filter((pl.col("recording") == "night2") & (pl.col("t_start_s") == 0.0))
    text = render_report(ReportData(recordings=data.recordings[:1], history=one, replays=pl.DataFrame()))
    assert "too few windows for plots" in text
    [only] = _figures(text)  # tonight's map only
    assert "steady-state velocity f(u) (deg/s)" in _axis_titles(only)
    # td_s never estimated, one oil temperature: no td_s panel, nothing against the oil temperature
    flat = data.history.with_columns(pl.lit(None, dtype=pl.Float64).alias("td_s"), pl.lit(80.0).alias("oil_temp_c"))
    text = render_report(ReportData(recordings=data.recordings, history=flat, replays=pl.DataFrame()))
    assert "against oil temperature" not in text
    grid, maps = _figures(text)
    titles = _axis_titles(grid)
    assert "td_s (s)" not in titles and {f"{p} ({u})" for p, u in UNITS.items() if p != "td_s"} <= titles
    # designs of one window: their margins in the table, no trend panels of two dots
    first = data.replays.filter(pl.col("t_start_s") == data.replays["t_start_s"].min())
    text = render_report(ReportData(recordings=data.recordings, history=data.history, replays=first))
    assert "<th>gain margin (dB)</th>" in text
    assert not any("gain margin (dB)" in _axis_titles(f) for f in _figures(text))


def test_recording_time_puts_recordings_back_to_back_and_each_night_on_its_own_stretch():
    # night 1: a 1 h warm-up recording at 01:00 and a 0.5 h one at 09:00; night 2: 1 h at 02:00
    n1, n2 = date(2026, 3, 1), date(2026, 3, 2)
    rows = [("warm", n1, datetime(2026, 3, 1, 1, 0, tzinfo=UTC), 3600.0),
            ("late", n1, datetime(2026, 3, 1, 9, 0, tzinfo=UTC), 1800.0),
            ("next", n2, datetime(2026, 3, 2, 2, 0, tzinfo=UTC), 3600.0)]
    frame = pl.DataFrame([{"recording": r, "night": n, "started_at": st, "t_start_s": length - 100.0,
                           "t_end_s": length} for r, n, st, length in rows])
    x, axis = _recording_time(frame)
    gap_h = 0.04 * (3600 + 1800 + 3600) / 3600
    # each window's middle: 50 s before its recording's end, the recordings following one another
    expected = np.array([1.0, 1.5, 1.5 + gap_h + 1.0]) - 50.0 / 3600
    assert np.allclose(x, expected, atol=1e-9)
    assert np.allclose(axis.ticks, [0.0, 1.5 + gap_h], atol=1e-9)
    assert axis.labels == ("03-01 01:00", "03-02 02:00")
    assert axis.lo < 0.0 and axis.hi > x.max()


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="unknown parameter"):
        ReportSettings(parameters=("u0", "k9"))
    with pytest.raises(ValueError, match="band_sigma"):
        ReportSettings(band_sigma=0.0)


# -- in a browser ---------------------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run")

# Records every error (script errors and console.error) from the start of the page, then
# measures what the browser drew: every figure's box, its plotted traces and axis titles.
_RECORD = """<script>
window.__errors = [];
addEventListener("error", e => __errors.push(String(e.message)));
const __consoleError = console.error;
console.error = (...a) => { __errors.push(a.join(" ")); __consoleError(...a); };
</script>"""
_MEASURE = """<script>
addEventListener("load", () => setTimeout(() => {
  const plots = [...document.querySelectorAll(".plotly-graph-div")].map(d => {
    const r = d.getBoundingClientRect();
    return {id: d.id, w: r.width, h: r.height, x: r.x, y: r.y + scrollY,
            traces: d.querySelectorAll(".scatterlayer .trace").length,
            titles: [...d.querySelectorAll("text")].filter(t => /^[xy]\\d*title$/.test(t.getAttribute("class")))
                                                  .map(t => t.textContent),
            legend: d.querySelectorAll(".legend .traces").length};
  });
  const out = document.createElement("pre");
  out.id = "measured";
  out.textContent = JSON.stringify({plots, errors: __errors, right: document.body.getBoundingClientRect().right});
  document.body.append(out);
}, 500));
</script>"""


def _chromium(tmp_path, *args: str) -> str:
    profile = tmp_path / f"profile{len(list(tmp_path.iterdir()))}"
    run = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                         capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (CI: apt-get install -y chromium)")
def test_the_report_renders_in_headless_chromium_with_its_figures(tmp_path):
    report = write_report(tmp_path / "report.html", dataclasses.replace(_data(), overlays=_overlays()))
    # the first figure is tonight's windows: they are drawn in plotly's first colour
    _check_rendered(tmp_path, report.read_text(), painted=(0x1f, 0x77, 0xb4))
    assert "night2.rrd" in report.read_text()


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (CI: apt-get install -y chromium)")
def test_the_demos_report_renders_in_headless_chromium(tmp_path, capsys):
    from vctlog import demo

    assert demo.main([str(tmp_path / "out")]) == 0
    capsys.readouterr()
    text = (tmp_path / "out" / "report.html").read_text()
    assert "steps_hot_a.rrd" in text and "steps_hot_b.rrd" in text
    _check_rendered(tmp_path, text)


def _check_rendered(tmp_path, text: str, painted: tuple[int, int, int] | None = None) -> None:
    """The page drawn by headless Chromium: no script error, every figure drawn with all its
    traces, axis titles and legend, none outside the page's column, and the first one painted
    (in the colour ``painted``, when given)."""
    probe = tmp_path / "probe.html"
    probe.write_text(text.replace("<head>", "<head>" + _RECORD, 1).replace("</body>", _MEASURE + "</body>"))
    window = "--window-size=1200,1400"
    dom = _chromium(tmp_path, window, "--virtual-time-budget=10000", "--dump-dom", probe.as_uri())
    measured = json.loads(html.unescape(re.search(r'<pre id="measured">(.*?)</pre>', dom, flags=re.DOTALL).group(1)))
    assert measured["errors"] == []
    plots = measured["plots"]
    figures = {f["id"]: f for f in _figures(text)}
    assert [p["id"] for p in plots] == list(figures)
    for p in plots:
        figure = figures[p["id"]]
        assert p["w"] > 300 and p["h"] > 200
        assert p["x"] + p["w"] <= measured["right"] + 1  # none sticks out of the page's column
        assert p["traces"] == len(figure["data"])  # every trace drawn
        assert set(p["titles"]) == _axis_titles(figure) and all(p["titles"])
        legend = {t["name"] for t in figure["data"] if t.get("showlegend", True) is not False}
        assert p["legend"] == (len(legend) if len(figure["data"]) > 1 else 0)
    assert "Alarms" in dom

    # and it paints: the first figure's box is not blank
    from PIL import Image

    shot = tmp_path / "shot.png"
    _chromium(tmp_path, window, "--virtual-time-budget=10000", f"--screenshot={shot}", "--hide-scrollbars",
              probe.as_uri())
    image = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    first = plots[0]
    box = image[int(first["y"]):int(first["y"] + first["h"]), int(first["x"]):int(first["x"] + first["w"])]
    assert box.size and (box != 255).any(axis=2).mean() > 0.02
    if painted is not None:
        assert (np.abs(box - np.array(painted)).sum(axis=2) < 60).sum() > 20
