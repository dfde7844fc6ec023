"""The morning report: what it shows, in which order, self-contained, and that a browser renders it.

The data are synthetic and known: engine E1's inlet over two nights, the first night the
reference, the second with two windows drifting in ``u0`` and ``M``; one recording failed.
"""

from __future__ import annotations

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
import pytest

from vctlog.report import (
    PARAMETERS,
    RecordingRow,
    ReportData,
    ReportSettings,
    StepCurve,
    _axis,
    _recording_time,
    render_report,
    write_report,
)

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


def _replays(recording: str, started: datetime) -> pl.DataFrame:
    rows = []
    for k in range(WINDOWS):
        for controller, gm, pm in (("pid", 3.2, 36.0), ("nli_pid", 8.1, 49.5)):
            for step in (10.0, -10.0):
                rows.append({"recording": recording, "engine_id": "E1", "actuator": "inlet",
                             "t_start_s": 20.0 * k, "t_end_s": 20.0 * k + 100, "controller": controller,
                             "plant": "model", "step_deg": step, "kp": 0.05, "ki": 0.2, "kd": 0.001,
                             "gm_db": gm + 0.1 * k, "pm_deg": pm, "wc_rad_s": 20.0, "overshoot_pct": 5.0,
                             "settling_s": 0.4, "rise_s": 0.1, "fit_closed_loop_pct": None})
        rows.append({"recording": recording, "engine_id": "E1", "actuator": "inlet", "t_start_s": 20.0 * k,
                     "t_end_s": 20.0 * k + 100, "controller": "bench_pi", "plant": "model", "step_deg": None,
                     "kp": 0.02, "ki": 0.04, "kd": 0.0, "gm_db": 11.0, "pm_deg": 50.0, "wc_rad_s": 8.0,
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


def _svgs(text: str) -> list[str]:
    return re.findall(r'<svg class="plot".*?</svg>', text, flags=re.DOTALL)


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


def test_every_plot_is_inline_svg_and_nothing_is_fetched():
    text = render_report(_data())
    params = len(PARAMETERS)
    assert len(_svgs(text)) == 2 * params + 1 + 4 + 2  # against time, oil; maps; steps ±10, ±40; margins
    assert "<script" not in text and "<link" not in text and "<img" not in text
    assert re.findall(r'(?:src|href)="(?!\./night2/night2\.rrd)', text) == []
    assert set(re.findall(r"https?://[^\"' ]+", text)) == {"http://www.w3.org/2000/svg"}


def test_parameter_panels_draw_every_ok_window_and_flag_the_drifting_ones_in_red():
    text = render_report(_data())
    u0_time = next(s for s in _svgs(text) if ">u0 (duty)<" in s)
    dots = re.findall(r'<path class="dots" d="([^"]*)" stroke="(#[0-9a-f]+)"', u0_time)
    counts = {colour: d.count("M") for d, colour in dots}
    # night1: 4 ok reference windows (grey); night2: 5 ok, 2 of them drifting in u0 (red)
    assert counts == {"#8c8c8c": 4, "#1f77b4": 3, "#d62728": 2}
    td = next(s for s in _svgs(text) if ">td_s (s)<" in s)
    assert "#d62728" not in td  # td_s is not among the drifting parameters
    # the reference band is drawn (one shaded rect besides the plot box)
    assert u0_time.count('fill-opacity="0.2"') == 1


def test_rrd_links_and_how_to_open_them():
    text = render_report(_data())
    assert '<a href="./night2/night2.rrd">night2.rrd</a>' in text
    assert "<code>vctlog view night2/night2.rrd</code>" in text
    assert "vctlog view --serve STEM/STEM.rrd" in text


@pytest.mark.parametrize("stem", ["javascript:alert(1)%2f%2f", "data:text,<b>x</b>",
                                  "a b#c?d", "-rf", "it's"])
def test_hostile_names_give_relative_links_and_quoted_view_hints(stem):
    text = render_report(_data(stem=stem))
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


def test_an_empty_night_renders():
    text = render_report(ReportData(recordings=(), history=pl.DataFrame(), replays=pl.DataFrame()))
    assert "no drift alarms; every recording processed" in text and "<svg" not in text


def test_axes_hold_their_data_with_round_ticks():
    axis = _axis(np.array([0.512, 0.547, 0.538]), "u0")
    assert axis.lo < 0.512 and axis.hi > 0.547
    assert all(axis.lo <= t <= axis.hi for t in axis.ticks) and 3 <= len(axis.ticks) <= 8
    steps = np.diff(axis.ticks)
    assert np.allclose(steps, 0.01) and axis.labels == tuple(f"{t:.2f}" for t in axis.ticks)
    flat = _axis(np.array([2.0, 2.0]), "")
    assert flat.lo < 2.0 < flat.hi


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
    assert [">steady-state velocity f(u)<" in svg for svg in _svgs(text)] == [True]  # tonight's map only
    # td_s never estimated, one oil temperature: no td_s panel, nothing against the oil temperature
    flat = data.history.with_columns(pl.lit(None, dtype=pl.Float64).alias("td_s"), pl.lit(80.0).alias("oil_temp_c"))
    text = render_report(ReportData(recordings=data.recordings, history=flat, replays=pl.DataFrame()))
    assert ">td_s (s)<" not in text and "against oil temperature" not in text
    assert len(_svgs(text)) == len(PARAMETERS) - 1 + 1  # against time; tonight's maps
    # designs of one window: their margins in the table, no trend panels of two dots
    first = data.replays.filter(pl.col("t_start_s") == data.replays["t_start_s"].min())
    text = render_report(ReportData(recordings=data.recordings, history=data.history, replays=first))
    assert "<th>gain margin (dB)</th>" in text and ">gain margin (dB)<" not in "".join(_svgs(text))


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

# Measures what the browser laid out: every plot's box and how many shapes it painted.
_MEASURE = """<script>
addEventListener("load", () => {
  const plots = [...document.querySelectorAll("svg.plot")].map(s => {
    const r = s.getBoundingClientRect();
    return {w: r.width, h: r.height, x: r.x, y: r.y + scrollY,
            shapes: s.querySelectorAll("path, rect").length,
            data: s.querySelectorAll("path.dots, path.line").length};
  });
  const out = document.createElement("pre");
  out.id = "measured";
  out.textContent = JSON.stringify({plots, right: document.body.getBoundingClientRect().right});
  document.body.append(out);
});
</script>"""


def _chromium(tmp_path, *args: str) -> str:
    profile = tmp_path / f"profile{len(list(tmp_path.iterdir()))}"
    run = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                         capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (CI: apt-get install -y chromium)")
def test_the_report_renders_in_headless_chromium_with_its_plots(tmp_path):
    report = write_report(tmp_path / "report.html", _data())
    probe = tmp_path / "probe.html"
    probe.write_text(report.read_text().replace("</body>", _MEASURE + "</body>"))
    window = "--window-size=1200,1400"
    dom = _chromium(tmp_path, window, "--dump-dom", probe.as_uri())
    measured = json.loads(re.search(r'<pre id="measured">(.*?)</pre>', dom, flags=re.DOTALL).group(1))
    plots = measured["plots"]
    assert len(plots) == len(_svgs(report.read_text()))
    for p in plots:
        assert p["w"] > 150 and p["h"] > 100 and p["shapes"] > 5 and p["data"] >= 1
        assert p["x"] + p["w"] <= measured["right"] + 1  # none sticks out of the page's column
    assert "Alarms" in dom and "night2.rrd" in dom

    # and it paints: the first plot's box holds the blue of its dots and the grey of its band
    from PIL import Image

    shot = tmp_path / "shot.png"
    _chromium(tmp_path, window, f"--screenshot={shot}", "--hide-scrollbars", probe.as_uri())
    image = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    first = plots[0]
    box = image[int(first["y"]):int(first["y"] + first["h"]), int(first["x"]):int(first["x"] + first["w"])]
    assert box.size and (box != 255).any(axis=2).mean() > 0.05
    blue = (np.abs(box - np.array([0x1f, 0x77, 0xb4])).sum(axis=2) < 60).sum()
    assert blue > 20
