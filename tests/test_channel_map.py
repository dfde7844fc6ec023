"""Bench files in a test cell's own names: the channel map, units, rasters, identity, CSV dialects.

The files are laid out as the cells export them (tests/bench_exports.py) from one simulated
recording; what vctlog reads from them is checked against the values written, not shapes.
"""

from __future__ import annotations

import math
import re
import struct
import sys
from pathlib import Path

import numpy as np
import pint
import polars as pl
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_exports import (  # noqa: E402
    CSV_NAMES,
    INCA_NAMES,
    SLOW_EVERY,
    fair_twin,
    write_canape_mf4,
    write_inca_mf4,
    write_puma_csv,
)

from vctlog.cli import main  # noqa: E402
from vctlog.errors import BadRecording, ChannelMapError, UsageError  # noqa: E402
from vctlog.recording import load_channel_map, read_recording, write_recording  # noqa: E402
from vctlog.recording.channel_map import ChannelMap, Identity, parse_channel_map  # noqa: E402
from vctlog.recording.names import matching_names  # noqa: E402
from vctlog.recording.raw import Header  # noqa: E402
from vctlog.recording.units import UnitError, conversion, converted  # noqa: E402
from vctlog.sim import SimConfig, simulate  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

# What the writers' unit changes may cost: one rounding of a product/quotient per value.
REL = 1e-12


@pytest.fixture(scope="module")
def sim():
    return simulate(SimConfig(seed=3, duration_s=20.0, plant="simplified"))


@pytest.fixture(scope="module")
def twin(sim):
    return fair_twin(sim)


def write_map(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def assert_same_rasters(got, twin):
    """Every channel of ``got`` equals the twin's (values written by the cell's tool)."""
    for raster in ("crank", "ctrl"):
        mine, theirs = getattr(got, raster), getattr(twin, raster)
        assert mine.columns == theirs.columns, raster
        assert mine.height == theirs.height, raster
        for name in mine.columns:
            if name == "bridged":
                assert not mine[name].any()
                continue
            a, b = mine[name].to_numpy(), theirs[name].to_numpy()
            scale = max(1.0, float(np.max(np.abs(b))))
            np.testing.assert_allclose(a, b, rtol=0, atol=REL * scale * 10, err_msg=f"{raster}.{name}")


# ------------------------------------------------------------------------------ whole exports


def test_inca_mf4_through_its_map_reads_the_values_written(sim, twin, tmp_path):
    path = write_inca_mf4(sim, tmp_path / "E17_steps_0412.mf4")
    got = read_recording(path, channel_map=load_channel_map(EXAMPLES / "channels_inca.toml"))
    assert_same_rasters(got, twin)
    assert (got.meta.engine_id, got.meta.bench_id) == ("E17", "VCT-CELL-3")
    assert got.meta.started_at == sim.recording.meta.started_at
    # the slow channels really were logged every 100 ms: held, they step every 10th tick only
    oil = got.ctrl["oil_temp_c"].to_numpy()
    changes = np.flatnonzero(np.diff(oil) != 0) + 1
    assert changes.size > 0 and np.all(changes % SLOW_EVERY == 0)


def test_canape_mf4_through_its_map_reads_the_values_written(sim, twin, tmp_path):
    path = write_canape_mf4(sim, tmp_path / "run_0815.mf4", engine_id="CH-2")
    got = read_recording(path, channel_map=load_channel_map(EXAMPLES / "channels_canape.toml"))
    assert_same_rasters(got, twin)
    # the header's engine id; the bench id it lacks from the map's fixed value
    assert (got.meta.engine_id, got.meta.bench_id) == ("CH-2", "CHAIN-BENCH-1")
    assert any("map_kpa (MAP::XCP) converted from mbar to kPa" == n for n in got.notes)


PUMA_MAP = EXAMPLES / "channels_puma.toml"


def test_puma_csv_pair_in_its_dialect_reads_the_values_written(twin, tmp_path):
    files = write_puma_csv(twin, tmp_path / "P7-warmup")
    raw = files[0].read_bytes()
    assert raw.startswith(b"\xef\xbb\xbf") and b"\r\n" in raw and b";" in raw  # as PUMA writes
    got = read_recording(files[0], channel_map=load_channel_map(PUMA_MAP))
    assert_same_rasters(got, twin)
    assert got.meta.engine_id == "P7"


def test_a_csv_export_with_many_other_channels_reads_its_own(twin, tmp_path):
    """Only the mapped columns are parsed: the others (text among them) sit between them."""
    files = write_puma_csv(twin, tmp_path / "P7-warmup", others=4)
    got = read_recording(files[0], channel_map=load_channel_map(PUMA_MAP))
    assert_same_rasters(got, twin)


@pytest.mark.parametrize(("first", "reason"), [
    ("a", "CSV line 3 has 5 fields, its header 4"),
    ('"a,b"', "unreadable CSV"),  # quoted: its lines are not counted, polars reads every column
])
def test_a_csv_row_with_a_field_too_many_is_refused_where_the_field_is_not_read(tmp_path, first, reason):
    """Its cells would shift by one column from the extra field on: a channel not read, or one
    too many at the line's end, is no reason to read the others wrong."""
    from vctlog.recording.channels import CRANK_CHANNELS
    from vctlog.recording.tables import read_table

    data = f"time_s,crank_deg,engine_speed_rpm,other\n0,1,100,{first}\n1,22,3,300,b\n2,4,400,c\n".encode()
    with pytest.raises(BadRecording, match=re.escape(f"x.csv: {reason}")):
        read_table(tmp_path / "x.csv", data, "csv", CRANK_CHANNELS)


@pytest.mark.parametrize("others", [0, 5])
def test_parquet_pair_under_foreign_names(twin, tmp_path, others):
    stem = tmp_path / "foreign"
    for raster in ("crank", "ctrl"):
        frame = getattr(twin, raster).drop("bridged")
        frame = frame.rename({c: CSV_NAMES[c] for c in frame.columns})
        # channels vctlog does not read, of other types, between and after its own
        extra = {f"Kanal{k}": (pl.Series([f"Zustand {i % 5}" for i in range(frame.height)]) if k % 2
                               else pl.Series(np.arange(frame.height) % 7, dtype=pl.Int16)) for k in range(others)}
        frame = pl.concat([frame.select(frame.columns[:2]), pl.DataFrame(extra),
                           frame.select(frame.columns[2:])], how="horizontal") if others else frame
        frame.write_parquet(f"{stem}.{raster}.parquet")
    got = read_recording(f"{stem}.crank.parquet",
                         channel_map=parse_channel_map(PUMA_MAP.read_text().split("\n[csv]")[0], tmp_path / "m.toml"))
    assert_same_rasters(got, twin)


def test_unmapped_groups_are_not_read(sim, twin, tmp_path):
    """The CAN group is never read: a record count in it that no data could hold (which a read
    would refuse, see test_recording) goes unnoticed."""
    path = write_inca_mf4(sim, tmp_path / "E17_can.mf4")
    data = bytearray(path.read_bytes())
    can_group = [m.start() for m in re.finditer(b"##CG", data)][-1]
    struct.pack_into("<Q", data, can_group + 80, 10**12)
    path.write_bytes(bytes(data))
    got = read_recording(path, channel_map=load_channel_map(EXAMPLES / "channels_inca.toml"))
    assert_same_rasters(got, twin)


# ---------------------------------------------------------------------------- names and globs


@pytest.mark.parametrize("name", ["nEng\\ETK:1", "nEng\\CCP:1", "nEng::Device", "nEng"])
def test_device_suffixes_need_no_care(name):
    assert matching_names([name, "nEngine\\ETK:1", "xnEng"], "nEng") == [name]


def test_a_glob_matching_no_channel_lists_the_closest(sim, tmp_path):
    path = write_inca_mf4(sim, tmp_path / "E17_a.mf4")
    text = (EXAMPLES / "channels_inca.toml").read_text().replace('"T_Oil"', '"T_Oel*"')
    map_path = write_map(tmp_path / "bad.toml", text)
    with pytest.raises(ChannelMapError) as info:
        read_recording(path, channel_map=load_channel_map(map_path))
    err = info.value
    assert err.path == map_path and "\n" not in str(err)
    assert err.reason.startswith("for E17_a.mf4: oil_temp_c = 'T_Oel*' matches no channel (closest: T_Oil\\ETK:1 [°C]")


def test_a_glob_matching_several_channels_lists_them(sim, tmp_path):
    path = write_inca_mf4(sim, tmp_path / "E17_a.mf4")
    text = (EXAMPLES / "channels_inca.toml").read_text().replace('"CamPhaseIn" ', '"CamPhaseIn*" ')
    with pytest.raises(ChannelMapError) as info:
        read_recording(path, channel_map=load_channel_map(write_map(tmp_path / "m.toml", text)))
    assert info.value.reason == (
        "ivo_deg = 'CamPhaseIn*' matches 2 channels of E17_a.mf4: "
        "CamPhaseIn\\ETK:1 (channel group 0 (180 °CA)), CamPhaseIn_Sp\\ETK:1 (channel group 1 (10ms)); "
        "it must match exactly one"
    )


def test_two_contract_channels_on_one_file_channel_are_refused(sim, tmp_path):
    path = write_inca_mf4(sim, tmp_path / "E17_a.mf4")
    text = (EXAMPLES / "channels_inca.toml").read_text().replace('"CamPhaseEx" ', '"CamPhaseIn" ')
    with pytest.raises(ChannelMapError, match=r"ivo_deg and evo_deg both name the channel CamPhaseIn\\ETK:1"):
        read_recording(path, channel_map=load_channel_map(write_map(tmp_path / "m.toml", text)))


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("[channels]\noil_temp = 'T_Oil'", "[channels] oil_temp: not one of vctlog's channels"),
        ("[chanels]\n", "unknown table(s) chanels"),
        ("[units]\nmap_kpa = 'V'", "[units] map_kpa = 'V': 'V' does not convert to kPa"),
        ("[csv]\nseparator = ';;'", "[csv] separator: expected one character"),
        ("[csv]\ndecimal = ','\nseparator = ','", "[csv] decimal and separator are both ','"),
        ("[identity]\nengine_id_from_filename = '^(?P<engine>E\\d+)'", "has no group (?P<engine_id>…)"),
        ("[identity]\nengine_id_from_filename = '('", "[identity] engine_id_from_filename: bad regex"),
        ("channels = 3", "channels must be a table"),
        ("[channels]\nivo_duty = ''", "[channels] ivo_duty: expected a non-empty string, got ''"),
        ("[csv]\nquote = '\"'", "[csv] unknown key(s) quote (known: separator, decimal, units_row, encoding)"),
        ("[csv]\nunits_row = 'yes'", "[csv] units_row: expected true or false, got 'yes'"),
        ("[csv]\nencoding = 'klingon'", "[csv] encoding: 'klingon' is not a text encoding"),
        ("[identity]\nengine_id = 17", "[identity] engine_id: expected a non-empty string, got 17"),
        ("[channels\n", "not valid TOML"),
    ],
)
def test_bad_map_is_a_usage_error_naming_it(tmp_path, text, problem):
    path = write_map(tmp_path / "m.toml", text)
    with pytest.raises(UsageError) as info:
        load_channel_map(path)
    assert str(info.value).startswith(f"{path}: ") and problem in str(info.value)
    assert "\n" not in str(info.value)


def test_map_digest_is_its_content_not_its_layout(tmp_path):
    a = parse_channel_map("[channels]\nivo_duty = 'D'\nmap_kpa = 'P'\n", tmp_path / "a.toml")
    b = parse_channel_map("# cell 3\n[channels]\nmap_kpa   = 'P'   # 100 ms\nivo_duty = 'D'\n", tmp_path / "b.toml")
    c = parse_channel_map("[channels]\nivo_duty = 'D'\nmap_kpa = 'P2'\n", tmp_path / "a.toml")
    d = parse_channel_map("[channels]\nivo_duty = 'D'\nmap_kpa = 'P'\n[units]\nmap_kpa = 'hPa'\n", tmp_path / "a.toml")
    assert a.digest == b.digest
    assert len({a.digest, c.digest, d.digest}) == 3


# ------------------------------------------------------------------------------------------ units

UREG = pint.UnitRegistry()


@pytest.mark.parametrize(
    ("text", "target", "value", "expected"),
    [
        # the bench spellings, against their definitions
        ("°CA", "deg", 540.0, 540.0),
        ("degCA", "deg", 90.0, 90.0),
        ("°KW", "deg", 180.0, 180.0),
        ("1/min", "rpm", 1500.0, 1500.0),
        ("min^-1", "rpm", 1500.0, 1500.0),
        ("U/min", "rpm", 2000.0, 2000.0),
        ("1/s", "rpm", 25.0, 1500.0),
        ("%", "1", 42.0, 0.42),
        ("-", "1", 0.42, 0.42),
        ("°C", "degC", 80.0, 80.0),
        # the rest against pint's own conversion of pint's spelling
        ("hPa", "kPa", 1013.25, UREG.Quantity(1013.25, "hPa").to("kPa").magnitude),
        ("bar", "kPa", 1.2, UREG.Quantity(1.2, "bar").to("kPa").magnitude),
        ("mbar", "kPa", 950.0, UREG.Quantity(950.0, "mbar").to("kPa").magnitude),
        ("Pa", "kPa", 101325.0, UREG.Quantity(101325.0, "Pa").to("kPa").magnitude),
        ("psi", "kPa", 14.7, UREG.Quantity(14.7, "psi").to("kPa").magnitude),
        ("K", "degC", 353.15, UREG.Quantity(353.15, "K").to("degC").magnitude),
        ("degF", "degC", 176.0, UREG.Quantity(176.0, "degF").to("degC").magnitude),
        ("ms", "s", 10.0, 0.01),
        ("µs", "s", 10000.0, 0.01),
        ("rad", "deg", math.pi, 180.0),
    ],
)
def test_unit_conversions(text, target, value, expected):
    got = converted(np.array([value]), text, target)[0]
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize(
    ("text", "target"),
    [("V", "kPa"), ("deg", "1"), ("%", "deg"), ("kg", "degC"), ("rpm", "deg"), ("m", "s"), ("bananas", "s"),
     ("kW", "deg")],  # kilowatts, not the German crank degrees "°KW"
)
def test_unconvertible_units_are_refused(text, target):
    with pytest.raises(UnitError, match=re.escape(repr(text))):
        conversion(text, target)


def test_units_override_corrects_a_wrong_unit(sim, twin, tmp_path):
    """The INCA file says °C, but the oil channel is really in °F: [units] says so."""
    path = write_inca_mf4(sim, tmp_path / "E17_f.mf4")
    text = (EXAMPLES / "channels_inca.toml").read_text().replace('# oil_temp_c = "degF"', 'oil_temp_c = "degF"')
    got = read_recording(path, channel_map=load_channel_map(write_map(tmp_path / "m.toml", text)))
    expected = (twin.ctrl["oil_temp_c"].to_numpy() - 32.0) * 5.0 / 9.0
    np.testing.assert_allclose(got.ctrl["oil_temp_c"].to_numpy(), expected, rtol=1e-12)


def test_unconvertible_unit_in_a_file_names_channel_and_unit(sim, tmp_path):
    text = (EXAMPLES / "channels_inca.toml").read_text().replace('"p_Intake"', '"Lambda"')
    path = write_inca_mf4(sim, tmp_path / "E17_l.mf4")
    with pytest.raises(BadRecording) as info:
        read_recording(path, channel_map=load_channel_map(write_map(tmp_path / "m.toml", text)))
    # "-" is a plain number: no pressure
    assert info.value.path == path
    assert info.value.reason.startswith("map_kpa (Lambda\\ETK:1) has unit '-', which does not convert to kPa")


# ---------------------------------------------------------------------------------------- rasters


def test_slow_ctrl_channel_is_held_onto_the_duty_ticks(twin, tmp_path):
    """Oil temperature logged every 100 ms, at 5 ms past each 100 ms, as a ramp: each 10 ms tick
    holds the latest sample at or before it (the first sample before the first)."""
    from asammdf import MDF, Signal

    crank, ctrl = twin.crank, twin.ctrl
    tt = ctrl["time_s"].to_numpy()
    t_slow = np.arange(tt[0] + 0.005, tt[-1] + 0.1, 0.1)
    oil_slow = 60.0 + 2.0 * t_slow
    mdf = MDF(version="4.10")
    mdf.append([Signal(crank[c].to_numpy(), crank["time_s"].to_numpy(), name=c, unit="deg")
                for c in ("crank_deg", "ivo_deg", "evo_deg")]
               + [Signal(crank["engine_speed_rpm"].to_numpy(), crank["time_s"].to_numpy(),
                         name="engine_speed_rpm", unit="rpm")], common_timebase=True)
    mdf.append([Signal(ctrl[c].to_numpy(), tt, name=c, unit="1" if c.endswith("duty") else "")
                for c in ctrl.columns if c not in ("time_s", "bridged", "oil_temp_c")],
               common_timebase=True)
    mdf.append([Signal(oil_slow, t_slow, name="oil_temp_c", unit="degC")], common_timebase=True)
    path = tmp_path / "slow.mf4"
    mdf.save(path)
    mdf.close()
    got = read_recording(path)
    k = np.maximum(np.floor((tt - t_slow[0]) / 0.1 + 1e-9).astype(int), 0)  # latest at or before
    np.testing.assert_allclose(got.ctrl["oil_temp_c"].to_numpy(), 60.0 + 2.0 * t_slow[k], rtol=1e-12)
    assert any("oil_temp_c from channel group 2 (every 100 ms), held onto the ctrl ticks" == n for n in got.notes)


def test_slow_raster_skipping_samples_is_refused(sim, tmp_path):
    """A 100 ms raster without samples for 0.3 s: like a NaN run that long, refused."""
    from asammdf import MDF

    path = write_inca_mf4(sim, tmp_path / "E17_gap.mf4")
    with MDF(path) as mdf:
        group = [i for i, g in enumerate(mdf.groups) if g.channel_group.acq_name == "100ms"][0]
        signals = mdf.select([("p_Intake\\ETK:1", group, None), ("T_Oil\\ETK:1", group, None)])
        out = MDF(version="4.10")
        out.header.comment = mdf.header.comment
        for g in range(len(mdf.groups)):
            if g == group:
                keep = np.ones(signals[0].timestamps.size, dtype=bool)
                keep[50:53] = False
                out.append([s.__class__(s.samples[keep], s.timestamps[keep], name=s.name, unit=s.unit)
                            for s in signals], acq_name="100ms", common_timebase=True)
            elif g != len(mdf.groups) - 1:  # the CAN group is none of this test's business
                names = [c.name for i, c in enumerate(mdf.groups[g].channels) if i != mdf.masters_db[g]]
                out.append(mdf.select([(n, g, None) for n in names]), acq_name=mdf.groups[g].channel_group.acq_name,
                           common_timebase=True)
        cut = tmp_path / "E17_cut.mf4"
        out.save(cut)
        out.close()
    with pytest.raises(BadRecording) as info:
        read_recording(cut, channel_map=load_channel_map(EXAMPLES / "channels_inca.toml"))
    assert info.value.reason.startswith("map_kpa (channel group 2 (100ms)) has no sample for 0.40 s after t=4.90 s")


# ---------------------------------------------------------------------------------------- identity


def test_identity_order_header_then_file_name_then_fixed_value(sim, tmp_path):
    text = "[identity]\nengine_id = 'FALLBACK'\nengine_id_from_filename = '^(?P<engine_id>E\\d+)_'\n"
    channel_map = parse_channel_map(
        (EXAMPLES / "channels_inca.toml").read_text().split("\n[identity]")[0] + text, tmp_path / "m.toml")
    named = read_recording(write_inca_mf4(sim, tmp_path / "E23_x.mf4"), channel_map=channel_map)
    unnamed = read_recording(write_inca_mf4(sim, tmp_path / "night_x.mf4"), channel_map=channel_map)
    assert (named.meta.engine_id, unnamed.meta.engine_id) == ("E23", "FALLBACK")
    assert "engine_id 'E23' from the file name" in named.notes
    canape_map = parse_channel_map(
        (EXAMPLES / "channels_canape.toml").read_text().split("\n[identity]")[0] + text,
        tmp_path / "c.toml")
    header = read_recording(write_canape_mf4(sim, tmp_path / "E99_y.mf4", engine_id="HDR-1"),
                            channel_map=canape_map)
    assert header.meta.engine_id == "HDR-1"


def test_meta_json_comes_before_the_map(twin, tmp_path):
    files = write_recording(twin, tmp_path / "E5_run", "parquet")
    assert files[-1].name == "E5_run.meta.json"
    m = parse_channel_map("[identity]\nengine_id_from_filename = '^(?P<engine_id>E\\d+)_'\n", tmp_path / "m.toml")
    assert read_recording(files[0], channel_map=m).meta.engine_id == twin.meta.engine_id
    files[-1].write_text('{"engine_id": null}')
    assert read_recording(files[0], channel_map=m).meta.engine_id == "E5"


def test_file_name_the_regex_does_not_match_is_refused(sim, tmp_path):
    path = write_inca_mf4(sim, tmp_path / "steps_0412.mf4")
    with pytest.raises(ChannelMapError) as info:
        read_recording(path, channel_map=load_channel_map(EXAMPLES / "channels_inca.toml"))
    assert info.value.path == EXAMPLES / "channels_inca.toml"
    assert info.value.reason == (
        "engine_id_from_filename '^(?P<engine_id>E\\\\d+)_' does not match the file name 'steps_0412'"
    )


def test_a_map_built_in_code_without_a_file_still_refuses_with_its_own_error():
    cell = ChannelMap(identity=Identity(engine_id_from_filename=r"^(?P<engine_id>E\d+)_"))
    with pytest.raises(ChannelMapError) as info:
        cell.identified(Header(), "steps_0412")
    assert info.value.reason == (
        "engine_id_from_filename '^(?P<engine_id>E\\\\d+)_' does not match the file name 'steps_0412'"
    )
    assert str(info.value).startswith("<channel map>: ")


# ------------------------------------------------------------------------------------ CSV dialects


@pytest.mark.parametrize("bom, encoding", [(b"", "utf-8"), (b"\xef\xbb\xbf", "utf-8"), (b"\xff\xfe", "utf-16-le")])
@pytest.mark.parametrize("eol", ["\n", "\r\n"])
def test_csv_dialect_from_the_map(twin, tmp_path, bom, encoding, eol):
    stem = tmp_path / "r"
    for raster in ("crank", "ctrl"):
        frame = getattr(twin, raster).drop("bridged")
        lines = [";".join(frame.columns), ";".join("" for _ in frame.columns)]
        lines += [";".join(repr(float(x)).replace(".", ",") for x in row) for row in frame.iter_rows()]
        Path(f"{stem}.{raster}.csv").write_bytes(bom + (eol.join(lines) + eol).encode(encoding))
    m = parse_channel_map("[csv]\nseparator = ';'\ndecimal = ','\nunits_row = true\n", tmp_path / "m.toml")
    got = read_recording(f"{stem}.crank.csv", channel_map=m)
    assert_same_rasters(got, twin)


# -------------------------------------------------------------------------------- without a map


def test_foreign_file_without_a_map_lists_found_and_closest(sim, tmp_path):
    path = write_inca_mf4(sim, tmp_path / "E17_steps.mf4")
    with pytest.raises(BadRecording) as info:
        read_recording(path)
    reason = info.value.reason
    assert info.value.path == path and "\n" not in reason
    assert reason.startswith("not vctlog's channel names and no channel map (--channels MAP): missing crank_deg")
    assert "map_kpa (closest: p_Intake\\ETK:1 [hPa])" in reason
    assert "engine_speed_rpm (closest: nEng\\ETK:1 [1/min])" in reason
    assert "oil_temp_c (closest: T_Oil\\ETK:1 [°C]" in reason
    for name in INCA_NAMES.values():
        assert name in reason.split("found 15 channel(s): ")[1]


# -------------------------------------------------------------------------------------- the CLI


def test_cli_ingest_with_channels(sim, tmp_path, capsys):
    from vctlog.channels import read_channels

    path = write_inca_mf4(sim, tmp_path / "E17_cli.mf4")
    out = tmp_path / "o"
    assert main(["ingest", str(path), "--out", str(out), "--quiet",
                 "--channels", str(EXAMPLES / "channels_inca.toml")]) == 0
    ch = read_channels(out / "channels.mcap")
    assert ch.metadata["engine_id"] == "E17"
    # (the channels file holds the recorded ctrl channels at float32's precision)
    np.testing.assert_allclose(ch.engine["map_kpa"].to_numpy(), fair_twin(sim).ctrl["map_kpa"].to_numpy(), rtol=2.0**-23)
    # a map that does not fit: one line naming the map, exit 2, nothing written
    bad = write_map(tmp_path / "bad.toml", "[channels]\nivo_duty = 'NoSuchDuty'\n")
    assert main(["ingest", str(path), "--out", str(tmp_path / "o2"), "--channels", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "NoSuchDuty" in err[0]
    assert not (tmp_path / "o2").exists() or not any((tmp_path / "o2").iterdir())


# ------------------------------------------------------------------------------- nightly inbox

NIGHTLY = """
[pipeline]
name = "maps"
stages = ["ingest", "identify", "drift"]
[stages.identify]
window_s = 10.0
hop_s = 10.0
"""
FIT_PARAMS = ("u0", "a1", "a2", "b1", "b2", "M", "td_s")


@pytest.mark.slow
def test_nightly_inbox_with_its_own_map_fits_as_the_twin_and_keeps_engines_apart(tmp_path):
    from vctlog.pipeline import run_nightly

    sims = {e: simulate(SimConfig(seed=s, duration_s=20.0, plant="simplified", engine_id=e))
            for e, s in (("E17", 2), ("E18", 3))}
    inbox, twins = tmp_path / "inbox", tmp_path / "twins"
    inbox.mkdir()
    twins.mkdir()
    for engine, s in sims.items():
        write_inca_mf4(s, inbox / f"{engine}_steps.mf4")
        write_recording(fair_twin(s), twins / f"{engine}_steps", "mf4")
    (inbox / "channels.toml").write_bytes((EXAMPLES / "channels_inca.toml").read_bytes())
    pipeline = write_map(tmp_path / "p.toml", NIGHTLY)
    assert run_nightly(inbox, tmp_path / "out", pipeline=pipeline, quiet=True) == 0
    assert run_nightly(twins, tmp_path / "out_twin", pipeline=pipeline, quiet=True) == 0
    for engine in sims:
        fits = pl.read_parquet(tmp_path / "out" / f"{engine}_steps" / "fits.parquet")
        twin_fits = pl.read_parquet(tmp_path / "out_twin" / f"{engine}_steps" / "fits.parquet")
        assert fits.height == twin_fits.height > 0
        assert set(fits["engine_id"]) == {engine}
        assert (fits["status"] == twin_fits["status"]).all()
        # lossless: the inputs differ by rounding (~1e-16), so the fits may differ only by the
        # optimiser's own noise, far below what the data can tell (1 % of a standard deviation)
        for name in FIT_PARAMS:
            diff = np.abs(fits[name].to_numpy() - twin_fits[name].to_numpy())
            std = twin_fits[f"{name}_std"].to_numpy()
            assert np.all(diff <= 0.01 * std + 1e-12), (name, diff, std)
    drift = pl.read_parquet(tmp_path / "out" / "drift.parquet")
    by_recording = drift.group_by("recording").agg(pl.col("engine_id").unique())
    assert {r: tuple(e) for r, e in by_recording.iter_rows()} == {"E17_steps": ("E17",), "E18_steps": ("E18",)}


def test_the_map_is_part_of_ingests_key_and_nightly_channels_overrides_the_inbox_map(sim, tmp_path):
    from vctlog.channels import read_channels

    inbox = tmp_path / "inbox"
    inbox.mkdir()
    write_inca_mf4(sim, inbox / "E17_steps.mf4")
    inca = (EXAMPLES / "channels_inca.toml").read_text()
    write_map(inbox / "channels.toml", inca)
    pipeline = write_map(tmp_path / "p.toml", '[pipeline]\nstages = ["ingest"]\n')
    out = tmp_path / "out"
    mcap = out / "E17_steps" / "channels.mcap"

    def nightly(*extra: str) -> dict[str, str]:
        assert main(["nightly", str(inbox), "--out", str(out), "--pipeline", str(pipeline), "--quiet", *extra]) == 0
        return read_channels(mcap).metadata

    assert nightly()["bench_id"] == "VCT-CELL-3"
    first = mcap.stat().st_mtime_ns
    write_map(inbox / "channels.toml", "# re-commented, same content\n" + inca)
    assert nightly()["bench_id"] == "VCT-CELL-3" and mcap.stat().st_mtime_ns == first
    write_map(inbox / "channels.toml", inca.replace('"VCT-CELL-3"', '"VCT-CELL-4"'))
    assert nightly()["bench_id"] == "VCT-CELL-4"
    other = write_map(tmp_path / "other.toml", inca.replace('"VCT-CELL-3"', '"CELL-9"'))
    assert nightly("--channels", str(other))["bench_id"] == "CELL-9"


@pytest.mark.parametrize("command", ["ingest", "nightly"])
@pytest.mark.parametrize("content", [None, "[channels\n"], ids=["missing", "not-toml"])
def test_unreadable_map_is_one_line_exit_2(sim, tmp_path, capsys, command, content):
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    rec = write_inca_mf4(sim, inbox / "E17_x.mf4")
    bad = tmp_path / "map.toml"
    if content is not None:
        bad.write_text(content)
    target = rec if command == "ingest" else inbox
    capsys.readouterr()
    assert main([command, str(target), "--out", str(tmp_path / "out"), "--channels", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0], err
    assert not (tmp_path / "out").exists()


def test_units_time_s_sets_the_unit_of_mdf4_time_masters(twin, tmp_path):
    """A tool that logs time in ms and states no unit: [units] time_s says so."""
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    for frame in (twin.crank, twin.ctrl):
        t_ms = frame["time_s"].to_numpy() * 1000.0
        mdf.append([Signal(frame[c].to_numpy(), t_ms, name=c, unit="1" if c.endswith("duty") else "")
                    for c in frame.columns if c not in ("time_s", "bridged")], common_timebase=True)
    for group in range(2):
        mdf.groups[group].channels[mdf.masters_db[group]].unit = ""
    path = tmp_path / "ms.mf4"
    mdf.save(path)
    mdf.close()
    with pytest.raises(BadRecording):  # read as seconds: 180° every 20 s is no engine
        read_recording(path)
    got = read_recording(path, channel_map=parse_channel_map("[units]\ntime_s = 'ms'\n", tmp_path / "m.toml"))
    assert_same_rasters(got, twin)


def _fits(source: Path, out: Path, *channels: str) -> pl.DataFrame:
    assert main(["ingest", str(source), "--out", str(out), "--quiet", *channels]) == 0
    assert main(["identify", str(out), "--window", "10", "--hop", "10", "--quiet"]) == 0
    return pl.read_parquet(out / "fits.parquet")


@pytest.mark.slow
def test_puma_csv_pair_identifies_as_its_contract_named_twin(twin, tmp_path):
    files = write_puma_csv(twin, tmp_path / "P7-warmup")
    theirs = _fits(write_recording(twin, tmp_path / "twin", "mf4")[0], tmp_path / "o_twin")
    mine = _fits(files[0], tmp_path / "o_puma", "--channels", str(PUMA_MAP))
    assert mine.height == theirs.height > 0 and (mine["status"] == "ok").all()
    assert set(mine["engine_id"]) == {"P7"}
    for name in FIT_PARAMS:  # lossless within the optimiser's noise (see the nightly test)
        diff = np.abs(mine[name].to_numpy() - theirs[name].to_numpy())
        assert np.all(diff <= 0.01 * theirs[f"{name}_std"].to_numpy() + 1e-12), (name, diff)


def test_a_map_that_does_not_fit_one_recording_fails_only_that_one(sim, tmp_path, capsys):
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    write_inca_mf4(sim, inbox / "E17_good.mf4")
    write_inca_mf4(sim, inbox / "steps_no_engine.mf4")  # the identity regex cannot match
    (inbox / "channels.toml").write_bytes((EXAMPLES / "channels_inca.toml").read_bytes())
    pipeline = write_map(tmp_path / "p.toml", '[pipeline]\nstages = ["ingest"]\n')
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["nightly", str(inbox), "--out", str(out), "--pipeline", str(pipeline), "--quiet"]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert str(inbox / "channels.toml") in lines[0] and "'steps_no_engine'" in lines[0]
    assert (out / "E17_good" / "channels.mcap").is_file() and not (out / "steps_no_engine").exists()


def test_reader_refusals_of_a_dialect_or_layout_name_file_and_cause(twin, tmp_path):
    from asammdf import MDF, Signal

    stem = tmp_path / "r"
    files = write_recording(twin, stem, "csv")
    m = parse_channel_map("[csv]\nunits_row = true\nencoding = 'cp1252'\n", tmp_path / "m.toml")
    files[0].write_bytes(files[0].read_bytes().split(b"\n")[0] + b"\n")
    with pytest.raises(BadRecording, match="CSV ends before its units row") as info:
        read_recording(files[0], channel_map=m)
    assert info.value.path == files[0]
    files[0].write_bytes(b"time_s,crank_deg\n\x81\x8d\n")
    m8 = parse_channel_map("[csv]\nunits_row = true\n", tmp_path / "m.toml")
    with pytest.raises(BadRecording, match=r"CSV is not utf-8 text \(byte 0x81 at offset 17"):
        read_recording(files[0], channel_map=m8)

    def mf4(name, groups, master_unit="s"):
        mdf = MDF(version="4.10")
        for frame in groups:
            mdf.append([Signal(frame[c].to_numpy(), frame["time_s"].to_numpy(), name=c,
                               unit="1" if c.endswith("duty") else "")
                        for c in frame.columns if c not in ("time_s", "bridged")], common_timebase=True)
        mdf.groups[1].channels[mdf.masters_db[1]].unit = master_unit
        mdf.save(tmp_path / name)
        mdf.close()
        return tmp_path / name

    crank, ctrl = twin.crank, twin.ctrl
    path = mf4("deg.mf4", [crank, ctrl], master_unit="deg")
    assert read_reason(path) == "the time master of channel group 1 has unit 'deg'; expected a time (s, ms, µs)"
    split = [crank, ctrl.drop("evo_duty"), ctrl.select("time_s", "evo_duty")]
    assert read_reason(mf4("split.mf4", split)) == (
        "duty channels lie in channel groups 1 and 2; expected one ctrl group")


def read_reason(path: Path) -> str:
    with pytest.raises(BadRecording) as info:
        read_recording(path)
    assert info.value.path == path
    return info.value.reason
