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
    _time_axis,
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
        "fit_train_pct": [90.0] * n, "fit_valid_pct": [88.0] * n, "status": ["ok"] * (n - 1) + ["unidentifiable"],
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
    morning = N1.replace(hour=6).timestamp()
    t = _time_axis(np.array([morning, morning + 3 * 3600]))
    assert all(re.fullmatch(r"\d\d:\d\d", label) for label in t.labels) and t.title == "time (UTC, 2026-03-01)"
    night = _time_axis(np.array([N1.timestamp(), N1.timestamp() + 3 * 3600]))  # across midnight
    assert all(re.fullmatch(r"\d\d-\d\d \d\d:\d\d", label) for label in night.labels)
    days = _time_axis(np.array([N1.timestamp(), N1.timestamp() + 10 * 86400]))
    assert all(re.fullmatch(r"\d\d-\d\d", label) for label in days.labels) and days.title == "date (UTC, 2026)"
    assert 2 <= len(days.ticks) <= 5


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
