"""Which plotting library the morning report is built with: the same figures in four of them.

One night of 20 fifteen-minute recordings (17 windows each, so 340 windows of one actuator),
drawn as the report draws them: the parameter grid against time (9 panels, ±2σ bars, the
drifting windows in red), the static maps of every window (340 curves of 101 duties), a
measured-vs-model velocity overlay of two windows (2 × 2 curves of 2000 samples) and a Bode
plot (2 designs × 400 frequencies). Per library: the time to build the figures and write one
page (best of up to 3, this process), the page's size and how much of it is inline script,
whether it is self-contained (no ``src`` or ``href`` to anything outside the file) and whether
it zooms and hovers without a server.

    python benchmarks/bench_report.py          (needs matplotlib, altair + vl-convert-python,
                                               plotly and bokeh; the ones missing are skipped)

The baseline is the report's former hand-written inline SVG (``baseline``: the same data as SVG
paths, no interactivity), built here in a few lines of the same shape.

Measured 2026-12-22 on the 2-core shared machine (matplotlib 3.11, altair 6.4 + vl-convert 1.9,
plotly 7.2, bokeh 3.9; build s / page MB, all four self-contained):

    baseline 0.19 / 0.59 · matplotlib SVG 5.1 / 1.8 (static) · Vega-Lite 24 / 3.6 ·
    Plotly 0.41 / 6.0 · Bokeh 2.4 / 2.2

Plotly builds fastest (its figures are JSON handed to one inline bundle, 4.8 MB of the 6.0; Bokeh's is 1.3 MB) and
zooms and hovers out of the box; Bokeh makes the smallest interactive page; Vega-Lite's Python
side (row-wise JSON) is far too slow for a night of maps; matplotlib is static and slower
than both. For the report: Plotly (build time and the least code per figure), at 6 MB a page.
"""

from __future__ import annotations

import importlib.util
import io
import json
import re
import time
from collections.abc import Callable

import numpy as np

from vctlog.model import PARAMETERS, UNITS

RECORDINGS, WINDOWS = 20, 17
REPEATS, BUDGET_S = 3, 10.0
"""Best of up to REPEATS builds, fewer once a library has used BUDGET_S (the slowest takes ~20 s
a build here, and the whole comparison should stay near a minute)."""
PANEL_LABELS = {p: f"{p} ({UNITS[p]})" for p in PARAMETERS}
"""Each parameter panel's label, as the report heads its panels: name and unit from the model's table."""
MAP_LABEL = f"f(u) ({UNITS['a1'].removesuffix(' per duty')})"
"""The maps' axis: ``f = a1·(u − u0)`` near the null, so its unit is ``a1``'s times a duty."""
DUTIES = np.linspace(0.2, 0.8, 101)


def night(recordings: int = RECORDINGS) -> dict:
    rng = np.random.default_rng(0)
    n = recordings * WINDOWS
    t = np.repeat(np.arange(recordings) * 1200.0, WINDOWS) + np.tile(np.arange(WINDOWS) * 50.0 + 50.0, recordings)
    values = {p: rng.normal(1.0, 0.05, n) for p in PARAMETERS}
    stds = {p: np.full(n, 0.02) for p in PARAMETERS}
    alarm = rng.random(n) < 0.05
    maps = [900.0 * (DUTIES - 0.5) * (1 + 0.1 * rng.normal()) for _ in range(n)]
    tw = np.arange(2000) * 0.01
    velocity = [(np.sin(tw * k) * 50, np.sin(tw * k + 0.05) * 50) for k in (1.0, 1.3)]
    omega = np.geomspace(0.1, 300, 400)
    bode = [(20 * np.log10(30 / omega), -90 - omega * 3) for _ in range(2)]
    return {"t": t, "values": values, "stds": stds, "alarm": alarm, "maps": maps, "tw": tw,
            "velocity": velocity, "omega": omega, "bode": bode}


# -- the four libraries -----------------------------------------------------------------------------

def with_matplotlib(d: dict) -> str:
    import matplotlib

    matplotlib.use("svg")
    import matplotlib.pyplot as plt

    svgs = []

    def emit(fig) -> None:
        buf = io.StringIO()
        fig.savefig(buf, format="svg")
        plt.close(fig)
        svgs.append(buf.getvalue())

    fig, axes = plt.subplots(3, 3, figsize=(11, 7))
    for ax, p in zip(axes.flat, PARAMETERS, strict=True):
        ok = ~d["alarm"]
        ax.errorbar(d["t"][ok], d["values"][p][ok], 2 * d["stds"][p][ok], fmt="o", ms=2, lw=0.5)
        ax.plot(d["t"][~ok], d["values"][p][~ok], "o", color="red", ms=3)
        ax.set(xlabel="time (s)", ylabel=PANEL_LABELS[p])
    emit(fig)
    fig, ax = plt.subplots(figsize=(7, 4))
    for m in d["maps"]:
        ax.plot(DUTIES, m, lw=0.5)
    ax.set(xlabel="duty", ylabel=MAP_LABEL)
    emit(fig)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3))
    for ax, (v, vm) in zip(axes, d["velocity"], strict=True):
        ax.plot(d["tw"], v, lw=0.6)
        ax.plot(d["tw"], vm, lw=0.6)
        ax.set(xlabel="time (s)", ylabel="velocity (deg/s)")
    emit(fig)
    fig, axes = plt.subplots(2, 1, figsize=(7, 5))
    for mag, ph in d["bode"]:
        axes[0].semilogx(d["omega"], mag)
        axes[1].semilogx(d["omega"], ph)
    emit(fig)
    return "<html><body>" + "".join(svgs) + "</body></html>"


def with_altair(d: dict) -> str:
    import altair as alt
    import vl_convert

    alt.data_transformers.disable_max_rows()
    rows = [{"t": float(t), "p": PANEL_LABELS[p], "v": float(d["values"][p][i]), "lo": float(d["values"][p][i] - 2 * d["stds"][p][i]),
             "hi": float(d["values"][p][i] + 2 * d["stds"][p][i]), "alarm": bool(d["alarm"][i])}
            for p in PARAMETERS for i, t in enumerate(d["t"])]
    base = alt.Chart(alt.Data(values=rows))
    grid = alt.layer(base.mark_rule().encode(x="t:Q", y="lo:Q", y2="hi:Q"),
                     base.mark_point().encode(x=alt.X("t:Q", title="time (s)"), y=alt.Y("v:Q", title=None),
                                              color="alarm:N", tooltip=["t:Q", "v:Q"]),
                     ).properties(width=220, height=130).facet(facet="p:N", columns=3).resolve_scale(y="independent")
    maps = alt.Chart(alt.Data(values=[{"u": float(u), "f": float(f), "w": k} for k, m in enumerate(d["maps"])
                                      for u, f in zip(DUTIES, m, strict=True)])).mark_line(strokeWidth=0.7).encode(
        x=alt.X("u:Q", title="duty"), y=alt.Y("f:Q", title=MAP_LABEL), detail="w:N").interactive()
    vel = alt.Chart(alt.Data(values=[{"t": float(t), "v": float(a), "m": float(b), "w": k}
                                     for k, (v, vm) in enumerate(d["velocity"])
                                     for t, a, b in zip(d["tw"], v, vm, strict=True)])).transform_fold(
        ["v", "m"]).mark_line().encode(x="t:Q", y="value:Q", color="key:N").properties(width=400).facet(
        column="w:N")
    bode = alt.Chart(alt.Data(values=[{"w": float(w), "mag": float(m), "k": k} for k, (mag, _) in enumerate(d["bode"])
                                      for w, m in zip(d["omega"], mag, strict=True)])).mark_line().encode(
        x=alt.X("w:Q", scale=alt.Scale(type="log")), y="mag:Q", color="k:N").interactive()
    # validation of the whole spec, inline data included, costs seconds: the specs are built by
    # code and checked by the tests
    specs = [c.to_dict(validate=False) for c in (grid, maps, vel, bode)]
    divs = "".join(f'<div id="c{i}"></div>' for i in range(len(specs)))
    calls = "".join(f"vegaEmbed('#c{i}', {json.dumps(s)}, {{renderer: 'svg', actions: false}});"
                    for i, s in enumerate(specs))
    return (f"<html><head><script>{vl_convert.javascript_bundle()}</script></head><body>{divs}"
            f"<script>{calls}</script></body></html>")


def with_plotly(d: dict) -> str:
    import plotly.graph_objects as go
    from plotly.offline import get_plotlyjs
    from plotly.subplots import make_subplots

    figs = []
    fig = make_subplots(3, 3, subplot_titles=[PANEL_LABELS[p] for p in PARAMETERS])
    for k, p in enumerate(PARAMETERS):
        ok = ~d["alarm"]
        r, c = divmod(k, 3)
        fig.add_trace(go.Scattergl(x=d["t"][ok], y=d["values"][p][ok], mode="markers",
                                   error_y={"array": 2 * d["stds"][p][ok]}), r + 1, c + 1)
        fig.add_trace(go.Scattergl(x=d["t"][~ok], y=d["values"][p][~ok], mode="markers",
                                   marker={"color": "red"}), r + 1, c + 1)
    figs.append(fig)
    fig = go.Figure()
    x = np.concatenate([np.append(DUTIES, np.nan) for _ in d["maps"]])
    y = np.concatenate([np.append(m, np.nan) for m in d["maps"]])
    fig.add_trace(go.Scatter(x=x, y=y, mode="lines", line={"width": 0.7}))
    figs.append(fig)
    fig = make_subplots(1, 2)
    for k, (v, vm) in enumerate(d["velocity"]):
        fig.add_trace(go.Scatter(x=d["tw"], y=v), 1, k + 1)
        fig.add_trace(go.Scatter(x=d["tw"], y=vm), 1, k + 1)
    figs.append(fig)
    fig = go.Figure([go.Scatter(x=d["omega"], y=mag) for mag, _ in d["bode"]])
    fig.update_xaxes(type="log")
    figs.append(fig)
    body = "".join(f.to_html(full_html=False, include_plotlyjs=False) for f in figs)
    return f"<html><head><script>{get_plotlyjs()}</script></head><body>{body}</body></html>"


def with_bokeh(d: dict) -> str:
    from bokeh.embed import components
    from bokeh.layouts import gridplot, row
    from bokeh.models import Whisker
    from bokeh.plotting import ColumnDataSource, figure
    from bokeh.resources import Resources

    panels = []
    for p in PARAMETERS:
        f = figure(width=260, height=170, title=PANEL_LABELS[p], x_axis_label="time (s)", tools="pan,wheel_zoom,box_zoom,reset,hover")
        src = ColumnDataSource({"t": d["t"], "v": d["values"][p], "lo": d["values"][p] - 2 * d["stds"][p],
                                "hi": d["values"][p] + 2 * d["stds"][p]})
        f.scatter("t", "v", source=src, size=3)
        f.add_layout(Whisker(source=src, base="t", lower="lo", upper="hi"))
        panels.append(f)
    grid = gridplot(panels, ncols=3)
    maps = figure(width=600, height=350, x_axis_label="duty", y_axis_label=MAP_LABEL)
    maps.multi_line([DUTIES] * len(d["maps"]), d["maps"], line_width=0.7)
    vel = []
    for v, vm in d["velocity"]:
        f = figure(width=450, height=250)
        f.line(d["tw"], v)
        f.line(d["tw"], vm, color="orange")
        vel.append(f)
    bode = figure(width=600, height=300, x_axis_type="log")
    for mag, _ in d["bode"]:
        bode.line(d["omega"], mag)
    script, divs = components((grid, maps, row(*vel), bode))
    # the core library only: no widgets, tables, WebGL or MathJax bundles
    inline = Resources(mode="inline", components=["bokeh"])
    return f"<html><head>{inline.render()}{script}</head><body>{''.join(divs)}</body></html>"


def baseline(d: dict) -> str:
    """The hand-written inline SVG the report had: one path per series."""

    def path(x, y) -> str:
        return "<path d=\"" + "".join(f"{'M' if i == 0 else 'L'}{a:.1f} {b:.1f}" for i, (a, b) in
                                       enumerate(zip(x, y, strict=True))) + "\"/>"

    parts = ["<html><body>"]
    for p in PARAMETERS:
        parts.append("<svg>" + "".join(f"<path d=\"M{t / 100:.1f} {v * 100:.1f}h0\"/>"
                                       for t, v in zip(d["t"], d["values"][p], strict=True)) + "</svg>")
    parts.append("<svg>" + "".join(path(DUTIES * 500, m) for m in d["maps"]) + "</svg>")
    parts.append("<svg>" + "".join(path(d["tw"] * 20, v) + path(d["tw"] * 20, vm) for v, vm in d["velocity"]) + "</svg>")
    parts.append("<svg>" + "".join(path(np.log10(d["omega"]) * 100, m) for m, _ in d["bode"]) + "</svg></body></html>")
    return "".join(parts)


LIBRARIES: dict[str, tuple[str | None, Callable[[dict], str], str]] = {
    "baseline (hand SVG)": (None, baseline, "no (browser zoom only)"),
    "matplotlib SVG": ("matplotlib", with_matplotlib, "no (static SVG)"),
    "Vega-Lite (Altair)": ("vl_convert", with_altair, "yes (scales bound to wheel/drag, tooltips)"),
    "Plotly": ("plotly", with_plotly, "yes (built-in)"),
    "Bokeh": ("bokeh", with_bokeh, "yes (tools)"),
}


def script_bytes(page: str) -> int:
    """Bytes of inline ``<script>`` text: the library's bundle, plus (for some) the data."""
    return sum(len(m.encode()) for m in re.findall(r"<script[^>]*>(.*?)</script>", page, flags=re.DOTALL))


def self_contained(page: str) -> bool:
    """No ``src``/``href`` attribute in the page's markup points outside it."""
    markup = re.sub(r"<script>.*?</script>", "", page, flags=re.DOTALL)
    return not re.search(r"""(?:src|href)\s*=\s*["']?(?:https?:|//)""", markup)


def main() -> None:
    data = night()
    print(f"one night: {RECORDINGS} recordings × {WINDOWS} windows = {RECORDINGS * WINDOWS} windows, "
          f"{len(data['maps'])} maps; best of up to {REPEATS} builds in this process\n")
    print(f"{'library':<22}{'build (s)':>10}{'× baseline':>12}{'page (MB)':>11}{'scripts (MB)':>14}  "
          f"{'offline':<9}interactive")
    base_time = None
    warm = night(recordings=1)
    for name, (module, build, interactive) in LIBRARIES.items():
        if module is not None and importlib.util.find_spec(module) is None:
            print(f"{name:<22}  (not installed)")
            continue
        build(warm)  # imports and first-use costs out of the timing
        times = []
        while len(times) < REPEATS and sum(times) < BUDGET_S:
            start = time.perf_counter()
            page = build(data)
            times.append(time.perf_counter() - start)
        best = min(times)
        base_time = base_time or best
        print(f"{name:<22}{best:>10.2f}{best / base_time:>12.1f}{len(page.encode()) / 1e6:>11.2f}"
              f"{script_bytes(page) / 1e6:>14.2f}  {'yes' if self_contained(page) else 'NO':<9}{interactive}"
              f"  ({len(times)} build{'s' if len(times) > 1 else ''})")


if __name__ == "__main__":
    main()
