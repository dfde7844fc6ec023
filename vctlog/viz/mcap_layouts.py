"""Foxglove and PlotJuggler layouts for a recording's ``channels.mcap``.

One tab per actuator — position against its reference, velocity with its ±2σ band, duty — and
one for the engine (speed, manifold pressure, oil temperature). The files ship in the
repository's ``layouts/`` folder; this module is where they come from
(``python -m vctlog.viz.mcap_layouts layouts`` rewrites them).

- Foxglove: built with the SDK's own layout types (:mod:`foxglove.layouts`); the band is a user
  script saved in the layout (Foxglove's message paths do no arithmetic).
- PlotJuggler: its XML layout, the band as two custom math series; curve names are PlotJuggler's
  for JSON messages, ``TOPIC/FIELD``.
"""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import foxglove.layouts as fl

from vctlog.channels import TOPIC_ENGINE, VCT_TOPICS

BAND_SIGMAS = 2.0
FOXGLOVE_FILE = "vctlog_channels.foxglove.json"
PLOTJUGGLER_FILE = "vctlog_channels.plotjuggler.xml"
BLUE, RED, GREY, GREEN = "#1f77b4", "#d62728", "#8c8c8c", "#2ca02c"
ENGINE_FIELDS = (("engine_speed_rpm", "engine speed (rpm)"), ("map_kpa", "manifold pressure (kPa)"),
                 ("oil_temp_c", "oil temperature (°C)"))

_BAND_SCRIPT = """\
// velocity ± {k:g}σ of {topic}: Foxglove plots message fields, not sums of them
import {{ Input }} from "./types";

export const inputs = ["{topic}"];
export const output = "{output}";

type Output = {{ lo: number; hi: number }};

export default function script(event: Input<"{topic}">): Output {{
  const m = event.message;
  return {{ lo: m.velocity_deg_s - {k:g} * m.velocity_std_deg_s, hi: m.velocity_deg_s + {k:g} * m.velocity_std_deg_s }};
}}
"""


def band_topic(actuator: str) -> str:
    """The topic the Foxglove user script publishes an actuator's velocity band on."""
    return f"/foxglove_script/vct/{actuator}/velocity_band"


def _plot(title: str, y_label: str, series: list[fl.PlotSeries]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=series, show_legend=True, legend_display="top", show_x_axis_labels=True, show_y_axis_labels=True,
        is_synced=True, x_axis_val="timestamp", y_axis_label=y_label))


def _series(path: str, label: str, colour: str, dashed: bool = False) -> fl.PlotSeries:
    return fl.PlotSeries(value=path, label=label, color=colour, enabled=True, timestamp_method="receiveTime",
                         line_style="dashed" if dashed else None)


def foxglove_layout() -> str:
    """The Foxglove layout (JSON text)."""
    tabs, scripts = [], {}
    for actuator, topic in VCT_TOPICS.items():
        band = band_topic(actuator)
        scripts[f"{actuator}_velocity_band"] = fl.UserScript(
            name=f"{actuator} velocity ±{BAND_SIGMAS:g}σ",
            source_code=_BAND_SCRIPT.format(topic=topic, output=band, k=BAND_SIGMAS))
        panels = [
            _plot("position vs reference", "deg", [_series(f"{topic}.position_deg", "position (estimate)", BLUE),
                                                   _series(f"{topic}.reference_deg", "reference", RED, dashed=True),
                                                   _series(f"{topic}.measured_deg", "measured (crank events)", GREY)]),
            _plot(f"velocity ±{BAND_SIGMAS:g}σ", "deg/s",
                  [_series(f"{topic}.velocity_deg_s", "velocity (estimate)", BLUE),
                   _series(f"{band}.lo", f"−{BAND_SIGMAS:g}σ", GREY, dashed=True),
                   _series(f"{band}.hi", f"+{BAND_SIGMAS:g}σ", GREY, dashed=True)]),
            _plot("duty", "duty (0–1)", [_series(f"{topic}.duty", "duty", GREEN)]),
        ]
        tabs.append(fl.TabItem(title=actuator, content=fl.SplitContainer(
            direction="column", items=[fl.SplitItem(content=p) for p in panels])))
    engine = [_plot(label, label.split(" (")[1].rstrip(")"), [_series(f"{TOPIC_ENGINE}.{field}", label, BLUE)])
              for field, label in ENGINE_FIELDS]
    tabs.append(fl.TabItem(title="engine", content=fl.SplitContainer(
        direction="column", items=[fl.SplitItem(content=p) for p in engine])))
    layout = fl.Layout(content=fl.TabContainer(tabs=tabs), user_scripts=scripts).to_json()
    return json.dumps(json.loads(layout), indent=2, ensure_ascii=False)  # a file to read and diff


def plotjuggler_layout() -> str:
    """The PlotJuggler layout (XML text)."""
    root = ET.Element("root")
    tabbed = ET.SubElement(root, "tabbed_widget", name="Main Window", parent="main_window")
    equations = ET.Element("customMathEquations")
    for actuator, topic in VCT_TOPICS.items():
        velocity = f"{topic}/velocity_deg_s"
        for sign, name in ((-1, "lo"), (1, "hi")):
            snippet = ET.SubElement(equations, "snippet", name=f"{topic}/velocity_{name}")
            ET.SubElement(snippet, "global")
            ET.SubElement(snippet, "function").text = f"return value {'+' if sign > 0 else '-'} {BAND_SIGMAS:g} * v1"
            ET.SubElement(snippet, "linked_source").text = velocity
            ET.SubElement(ET.SubElement(snippet, "additional_sources"), "v1").text = f"{topic}/velocity_std_deg_s"
        _pj_tab(tabbed, actuator, [
            ("position vs reference", [(f"{topic}/position_deg", BLUE), (f"{topic}/reference_deg", RED),
                                       (f"{topic}/measured_deg", GREY)]),
            (f"velocity ±{BAND_SIGMAS:g}σ", [(velocity, BLUE), (f"{topic}/velocity_lo", GREY),
                                             (f"{topic}/velocity_hi", GREY)]),
            ("duty", [(f"{topic}/duty", GREEN)]),
        ])
    _pj_tab(tabbed, "engine", [(label, [(f"{TOPIC_ENGINE}/{field}", BLUE)]) for field, label in ENGINE_FIELDS])
    ET.SubElement(tabbed, "currentTabIndex", index="0")
    ET.SubElement(root, "use_relative_time_offset", enabled="1")
    plugins = ET.SubElement(root, "Plugins")
    ET.SubElement(plugins, "plugin", ID="DataLoad MCAP")
    root.append(equations)
    ET.indent(root, space=" ")
    return "<?xml version='1.0' encoding='UTF-8'?>\n" + ET.tostring(root, encoding="unicode") + "\n"


def _pj_tab(parent: ET.Element, title: str, plots: list[tuple[str, list[tuple[str, str]]]]) -> None:
    tab = ET.SubElement(parent, "Tab", tab_name=title, containers="1")
    splitter = ET.SubElement(ET.SubElement(tab, "Container"), "DockSplitter", orientation="-",
                             sizes=";".join([f"{1 / len(plots):.6f}"] * len(plots)), count=str(len(plots)))
    for name, curves in plots:
        plot = ET.SubElement(ET.SubElement(splitter, "DockArea", name=name), "plot", mode="TimeSeries",
                             style="Lines", flip_x="false", flip_y="false")
        ET.SubElement(plot, "limitY")
        for curve, colour in curves:
            ET.SubElement(plot, "curve", name=curve, color=colour)


def write_layouts(folder: str | Path) -> tuple[Path, Path]:
    """Write both layouts into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fox, pj = folder / FOXGLOVE_FILE, folder / PLOTJUGGLER_FILE
    fox.write_text(foxglove_layout() + "\n", encoding="utf-8")
    pj.write_text(plotjuggler_layout(), encoding="utf-8")
    return fox, pj


if __name__ == "__main__":
    for written in write_layouts(sys.argv[1] if len(sys.argv) > 1 else "layouts"):
        print(written)
