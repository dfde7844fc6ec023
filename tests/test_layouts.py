"""The Foxglove and PlotJuggler layouts shipped in layouts/: what they plot exists in a channels.mcap.

A small channels file is written with both actuators, the engine and crank events; its topics
and each topic's message fields are read back from the MCAP itself (channels and their JSON
Schemas), and every series of both layouts must name one of them — or a derived series (the
Foxglove user script, a PlotJuggler math snippet) built only from them.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from mcap.reader import make_reader

from vctlog.channels import TOPIC_CRANK, TOPIC_ENGINE, VCT_TOPICS, write_channels
from vctlog.viz.mcap_layouts import FOXGLOVE_FILE, PLOTJUGGLER_FILE, foxglove_layout, plotjuggler_layout

LAYOUTS = Path(__file__).resolve().parent.parent / "layouts"
METADATA = {"source": "x.mf4", "sha256": "0" * 64, "engine_id": "E1", "bench_id": "", "started_at": "",
            "estimator_settings": "{}"}


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict[str, set[str]]:
    """Topic → the message fields its schema declares, as read from a written channels.mcap."""
    n = 50
    t = np.arange(n) * 0.01
    vct = pl.DataFrame({"t_s": t, "position_deg": t, "position_std_deg": np.full(n, 0.1), "velocity_deg_s": t,
                        "velocity_std_deg_s": np.full(n, 2.0), "measured_deg": np.full(n, np.nan),
                        "reference_deg": t, "duty": np.full(n, 0.5), "valid": np.ones(n, dtype=bool)})
    engine = pl.DataFrame({"t_s": t, "engine_speed_rpm": np.full(n, 2000.0), "map_kpa": np.full(n, 60.0),
                           "oil_temp_c": np.full(n, 80.0)})
    crank = pl.DataFrame({"t_s": t[::5], "crank_deg": 180.0 * np.arange(10), "engine_speed_rpm": np.full(10, 2000.0),
                          "ivo_deg": np.full(10, 20.0), "evo_deg": np.full(10, -20.0)})
    path = tmp_path_factory.mktemp("mcap") / "channels.mcap"
    write_channels(path, actuators={"inlet": vct, "exhaust": vct}, engine=engine, crank=crank, metadata=METADATA)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    fields = {}
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "jsonschema"
        fields[channel.topic] = set(json.loads(schema.data)["properties"])
    return fields


def test_the_shipped_layouts_are_the_generated_ones():
    # regenerate with: python -m vctlog.viz.mcap_layouts layouts
    assert (LAYOUTS / FOXGLOVE_FILE).read_text(encoding="utf-8") == foxglove_layout() + "\n"
    assert (LAYOUTS / PLOTJUGGLER_FILE).read_text(encoding="utf-8") == plotjuggler_layout()


def _foxglove_series(node) -> list[str]:
    if isinstance(node, dict):
        found = [node["value"]] if "value" in node and "timestampMethod" in node else []
        return found + [v for child in node.values() for v in _foxglove_series(child)]
    if isinstance(node, list):
        return [v for child in node for v in _foxglove_series(child)]
    return []


def test_foxglove_layout_plots_only_what_the_file_holds(written):
    layout = json.loads((LAYOUTS / FOXGLOVE_FILE).read_text(encoding="utf-8"))
    # a user script's output topic: its fields are what it returns, built from its inputs' fields
    derived = {}
    for script in layout["userScripts"].values():
        code = script["sourceCode"]
        [inputs] = re.findall(r"export const inputs = \[([^\]]*)\]", code)
        [output] = re.findall(r'export const output = "([^"]+)"', code)
        for topic in re.findall(r'"([^"]+)"', inputs):
            assert topic in written
            assert set(re.findall(r"\bm\.(\w+)", code)) <= written[topic]
        [returned] = re.findall(r"type Output = \{([^}]*)\}", code)
        derived[output] = set(re.findall(r"(\w+):", returned))
    series = _foxglove_series(layout["content"])
    plotted = set()
    for path in series:
        topic, field = path.rsplit(".", 1)
        assert field in {**written, **derived}.get(topic, set()), path
        plotted.add(topic)
    # every actuator's position, reference, velocity, duty and the engine are there
    for topic in VCT_TOPICS.values():
        assert {f"{topic}.{f}" for f in ("position_deg", "reference_deg", "velocity_deg_s", "duty")} <= set(series)
    assert {f"{TOPIC_ENGINE}.{f}" for f in ("engine_speed_rpm", "map_kpa", "oil_temp_c")} <= set(series)
    assert plotted - set(derived) == set(written) - {TOPIC_CRANK}


def test_plotjuggler_layout_plots_only_what_the_file_holds(written):
    root = ET.parse(LAYOUTS / PLOTJUGGLER_FILE).getroot()
    raw = {f"{topic}/{field}" for topic, fields in written.items() for field in fields}
    snippets = {}
    for s in root.iter("snippet"):
        sources = [s.findtext("linked_source")] + [v.text for v in s.find("additional_sources")]
        assert set(sources) <= raw, s.get("name")
        snippets[s.get("name")] = s.findtext("function")
    curves = [c.get("name") for c in root.iter("curve")]
    assert curves and set(curves) <= raw | set(snippets)
    assert set(snippets) <= set(curves)  # no equation defined for nothing
    for topic in VCT_TOPICS.values():
        assert {f"{topic}/{f}" for f in ("position_deg", "reference_deg", "velocity_deg_s", "duty")} <= set(curves)
        assert snippets[f"{topic}/velocity_lo"] == "return value - 2 * v1"
        assert snippets[f"{topic}/velocity_hi"] == "return value + 2 * v1"
    assert {f"{TOPIC_ENGINE}/{f}" for f in ("engine_speed_rpm", "map_kpa", "oil_temp_c")} <= set(curves)
    assert [p.get("ID") for p in root.iter("plugin")] == ["DataLoad MCAP"]
