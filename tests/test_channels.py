"""The channels file (CONTRACT §2): what write_channels writes, and what read_channels gives back."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone
from pathlib import Path

import jsonschema
import numpy as np
import polars as pl
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from polars.testing import assert_frame_equal

import vctlog
import vctlog.channels as channels
from vctlog.channels import (
    METADATA_KEYS,
    METADATA_NAME,
    SCHEMA_FILES,
    TOPIC_CRANK,
    TOPIC_ENGINE,
    TOPIC_EXHAUST,
    TOPIC_INLET,
    Channels,
    message_schema,
    open_channels,
    read_channels,
    read_stretches,
    recording_metadata,
    recording_start_ns,
    write_channel_pieces,
    write_channels,
)
from vctlog.errors import BadRecording
from vctlog.recording.types import RecordingMeta
from vctlog.resources import resource_dir

START_NS = 1_767_225_600_123_456_789
DURATION_S = 3.0
CONTRACT_FIELDS = {
    TOPIC_INLET: (
        "t_s",
        "position_deg",
        "velocity_deg_s",
        "velocity_std_deg_s",
        "measured_deg",
        "reference_deg",
        "duty",
        "valid",
    ),
    TOPIC_ENGINE: ("t_s", "engine_speed_rpm", "map_kpa", "oil_temp_c"),
    TOPIC_CRANK: ("t_s", "crank_deg", "engine_speed_rpm", "ivo_deg", "evo_deg"),
}
# Floats whose shortest decimal form is long or extreme: JSON must carry them exactly.
AWKWARD = [0.1 + 0.2, 1e-300, 5e-324, 123456789.123456789, -0.0, 1e22, 2.0**-1074 * 3, 1 / 3]


def actuator_frame(rng: np.random.Generator, n: int, extras: bool) -> pl.DataFrame:
    t = np.arange(n) / 100.0
    position = 20.0 + np.cumsum(rng.normal(0, 0.1, n))
    position[: len(AWKWARD)] = AWKWARD
    measured = position + rng.normal(0, 0.3, n)
    measured[rng.random(n) < 0.4] = np.nan
    frame = pl.DataFrame(
        {
            "t_s": t,
            "valid": rng.random(n) > 0.2,  # deliberately not in schema order
            "position_deg": position,
            "velocity_deg_s": rng.normal(0, 40, n),
            "velocity_std_deg_s": rng.random(n),
            "measured_deg": measured,
            "reference_deg": np.round(position),
            "duty": rng.random(n),
        }
    ).with_columns(pl.col("measured_deg").fill_nan(None))
    if extras:
        frame = frame.with_columns(
            position_std_deg=pl.Series(rng.random(n)), at_stop=pl.Series(rng.random(n) < 0.1)
        )
    return frame


def engine_frame(rng: np.random.Generator, n: int) -> pl.DataFrame:
    rpm = 1500.0 + rng.normal(0, 5, n)
    rpm[:3] = np.nan  # before the first crank event
    return pl.DataFrame(
        {
            "t_s": np.arange(n) / 100.0,
            "engine_speed_rpm": rpm,
            "map_kpa": 60 + rng.normal(0, 1, n),
            "oil_temp_c": np.linspace(20, 21, n),
        }
    ).with_columns(pl.col("engine_speed_rpm").fill_nan(None))


def crank_frame(rng: np.random.Generator, actuators: tuple[str, ...], duration_s: float = DURATION_S) -> pl.DataFrame:
    t = np.cumsum(rng.uniform(0.015, 0.025, int(duration_s / 0.02) - 5))  # irregular in time
    frame = {
        "t_s": t,
        "crank_deg": np.arange(t.size) * 180.0,
        "engine_speed_rpm": 1500 + rng.normal(0, 5, t.size),
    }
    for actuator in actuators:
        reading = rng.normal(20, 2, t.size)
        reading[rng.random(t.size) < 0.1] = np.nan
        frame[f"{vctlog.ACTUATORS[actuator]}_deg"] = reading
    return pl.DataFrame(frame).fill_nan(None)


def synthetic(seed: int, actuators: tuple[str, ...], extras: bool = False, duration_s: float = DURATION_S):
    rng = np.random.default_rng(seed)
    n = round(duration_s * 100)
    return (
        {a: actuator_frame(rng, n, extras) for a in actuators},
        engine_frame(rng, n),
        crank_frame(rng, actuators, duration_s),
    )


METADATA = {
    "source": "bench_042.mf4",
    "sha256": "ab" * 32,
    "engine_id": "EA888",
    "bench_id": "P3",
    "started_at": "2026-01-01T00:00:00.123457+00:00",
    "estimator_settings": json.dumps({"q_velocity": 50.0, "r_position": 0.09}),
}


def written(tmp_path: Path, actuators, engine, crank, name: str = "channels.mcap") -> Path:
    write_channels(
        tmp_path / name, actuators=actuators, engine=engine, crank=crank, metadata=METADATA, start_ns=START_NS
    )
    return tmp_path / name


def raw_messages(path: Path) -> dict[str, list]:
    """Every message of the file, per topic, as the mcap library's own reader gives them."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages(
            log_time_order=False
        ):
            out.setdefault(channel.topic, []).append((schema, channel, message))
    return out


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    frames = synthetic(1, ("inlet", "exhaust"), extras=True)
    return written(tmp_path_factory.mktemp("both"), *frames), frames


@pytest.fixture(scope="module")
def inlet_only(tmp_path_factory):
    frames = synthetic(2, ("inlet",))
    return written(tmp_path_factory.mktemp("inlet"), *frames), frames


def test_read_back_equals_what_was_written(both):
    path, (actuators, engine, crank) = both
    back = read_channels(path)
    assert set(back.actuators) == {"inlet", "exhaust"}
    for name, frame in actuators.items():
        assert_frame_equal(back.actuators[name], frame, check_column_order=False, check_exact=True)
        assert back.actuators[name]["measured_deg"].null_count() == frame["measured_deg"].null_count() > 0
        assert back.actuators[name]["valid"].dtype == pl.Boolean
    assert_frame_equal(back.engine, engine, check_column_order=False, check_exact=True)
    assert_frame_equal(back.crank, crank, check_column_order=False, check_exact=True)
    assert back.start_ns == START_NS
    assert back.actuators["inlet"]["position_deg"].head(len(AWKWARD)).to_list() == AWKWARD
    # -0.0 == 0.0 for ==; the sign must survive too
    assert np.signbit(back.actuators["inlet"]["position_deg"].to_numpy()[AWKWARD.index(-0.0)])


@pytest.mark.parametrize("span", [(0.0, 0.5), (3.3, 17.01), (None, 9.0), (12.0, None), (40.0, 50.0)])
def test_a_stretch_reads_back_the_whole_files_rows_in_it(tmp_path_factory, span):
    """Across chunk seams (the file has several chunks) and at the ends of the recording."""
    path = written(tmp_path_factory.mktemp("long"), *synthetic(3, ("inlet", "exhaust"), extras=True, duration_s=45.0))
    assert len(_summary(path).chunk_indexes) > 3
    whole, part = read_channels(path), read_channels(path, start_s=span[0], end_s=span[1])
    lo, hi = (-np.inf if span[0] is None else span[0]), (np.inf if span[1] is None else span[1])
    for get in (lambda c: c.actuators["inlet"], lambda c: c.actuators["exhaust"], lambda c: c.engine,
                lambda c: c.crank):
        expected = get(whole).filter((pl.col("t_s") >= lo) & (pl.col("t_s") < hi))
        assert_frame_equal(get(part), expected, check_exact=True)
    assert part.metadata == whole.metadata and part.start_ns == whole.start_ns


def test_stretches_read_in_one_pass_are_the_whole_files_rows_in_each(tmp_path_factory, monkeypatch):
    """Overlapping, nested, in one chunk, across seams, out of order: each chunk decoded once."""
    path = written(tmp_path_factory.mktemp("long"), *synthetic(3, ("inlet", "exhaust"), extras=True, duration_s=45.0))
    spans = [(30.0, 44.0), (0.0, 0.5), (3.3, 17.01), (5.0, 6.0), (-np.inf, 2.0), (40.0, np.inf), (44.5, 46.0)]
    whole = read_channels(path)
    decoded = []
    real = channels._chunk_messages
    monkeypatch.setattr(channels, "_chunk_messages", lambda raw, *a: decoded.append(raw.tobytes()) or real(raw, *a))
    for lo, hi in spans:
        read_channels(path, start_s=lo, end_s=hi)
    each_alone, decoded[:] = list(decoded), []
    stretches = read_stretches(path, spans)
    # every chunk that holds one of them, each once
    assert sorted(decoded) == sorted(set(each_alone)) and len(decoded) < len(each_alone)
    for (lo, hi), part in zip(spans, stretches, strict=True):
        for get in (lambda c: c.actuators["inlet"], lambda c: c.actuators["exhaust"], lambda c: c.engine,
                    lambda c: c.crank):
            assert_frame_equal(get(part), get(whole).filter((pl.col("t_s") >= lo) & (pl.col("t_s") < hi)),
                               check_exact=True)
        assert part.metadata == whole.metadata and part.start_ns == whole.start_ns


@pytest.mark.parametrize("piece_s", [7.3, 10.0, 45.0, 600.0])
def test_pieces_of_a_file_are_the_whole_files_rows_in_consecutive_stretches(tmp_path_factory, piece_s):
    """Read in one pass across chunk seams (pieces smaller and larger than a chunk), the
    pieces tile the file: joined they are what reading it whole gives, and each holds exactly
    its stretch, as the pieces of the channels in memory do."""
    path = written(tmp_path_factory.mktemp("long"), *synthetic(3, ("inlet", "exhaust"), extras=True, duration_s=45.0))
    assert len(_summary(path).chunk_indexes) > 3
    whole, opened = read_channels(path), open_channels(path)
    assert opened.actuators == ("inlet", "exhaust")
    assert opened.metadata == whole.metadata and opened.start_ns == whole.start_ns
    pieces = list(opened.pieces(piece_s))
    assert len(pieces) == int(np.ceil(whole.crank["t_s"].max() / piece_s))
    in_memory = list(whole.pieces(piece_s))
    assert len(in_memory) == len(pieces)
    for get in (lambda c: c.actuators["inlet"], lambda c: c.actuators["exhaust"], lambda c: c.engine,
                lambda c: c.crank):
        assert_frame_equal(pl.concat([get(p) for p in pieces]), get(whole), check_exact=True)
        for k, (piece, same) in enumerate(zip(pieces, in_memory, strict=True)):
            t = get(piece)["t_s"]
            assert t.is_empty() or (t.min() >= k * piece_s and t.max() < (k + 1) * piece_s)
            assert_frame_equal(get(piece), get(same), check_exact=True)


@pytest.mark.parametrize("piece_s", [7.3, 45.0, 600.0])
def test_channels_spilled_while_written_are_the_files_pieces(tmp_path, piece_s):
    """What ingest hands the nightly's later stages for a long recording: the pieces of the
    spill are the file's, frame for frame, whatever the pieces' length against the spill's."""
    actuators, engine, crank = synthetic(4, ("inlet", "exhaust"), extras=True, duration_s=45.0)
    # the engine (and the crank events) start late: the first pieces have none of them; and
    # every topic stops for 13 s: a piece of 7.3 s there has nothing and is skipped
    engine, crank = engine.filter(pl.col("t_s") >= 12.0), crank.filter(pl.col("t_s") >= 12.5)
    gap = (pl.col("t_s") < 20.0) | (pl.col("t_s") >= 33.0)
    actuators, engine, crank = {a: f.filter(gap) for a, f in actuators.items()}, engine.filter(gap), crank.filter(gap)
    whole = Channels(actuators=actuators, engine=engine, crank=crank, metadata=METADATA, start_ns=START_NS)
    (tmp_path / "spill").mkdir()
    spilled = write_channel_pieces(tmp_path / "channels.mcap", whole.pieces(10.0), actuators=("inlet", "exhaust"),
                                   metadata=METADATA, start_ns=START_NS, keep=False, spill=tmp_path / "spill")
    opened = open_channels(tmp_path / "channels.mcap")
    assert (spilled.actuators, spilled.ticks, spilled.start_ns) == (opened.actuators, opened.ticks, opened.start_ns)
    assert spilled.metadata == opened.metadata
    mine, theirs = list(spilled.pieces(piece_s)), list(opened.pieces(piece_s))
    assert len(mine) == len(theirs) == len(list(whole.pieces(piece_s)))
    assert len(mine) == {7.3: 6, 45.0: 1, 600.0: 1}[piece_s]  # (7.3: the 4th of 7 skipped)
    for a, b in zip(mine, theirs, strict=True):
        for get in (lambda c: c.actuators["inlet"], lambda c: c.actuators["exhaust"], lambda c: c.engine,
                    lambda c: c.crank):
            if get(b).height:
                assert_frame_equal(get(a), get(b), check_exact=True)
            else:
                assert get(a).height == 0
    with pytest.raises(ValueError, match="not both"):
        write_channel_pieces(tmp_path / "x.mcap", whole.pieces(10.0), actuators=("inlet",), metadata=METADATA,
                             start_ns=START_NS, keep=True, spill=tmp_path / "spill")


def test_an_actuator_without_ticks_is_not_spilled(tmp_path):
    actuators, engine, crank = synthetic(6, ("inlet", "exhaust"), duration_s=12.0)
    whole = Channels(actuators={"inlet": actuators["inlet"], "exhaust": actuators["exhaust"].clear()}, engine=engine,
                     crank=crank, metadata=METADATA, start_ns=START_NS)
    spilled = write_channel_pieces(tmp_path / "channels.mcap", [whole], actuators=("inlet", "exhaust"),
                                   metadata=METADATA, start_ns=START_NS, keep=False, spill=tmp_path)
    assert spilled.actuators == open_channels(tmp_path / "channels.mcap").actuators == ("inlet",)
    [piece] = spilled.pieces()
    assert list(piece.actuators) == ["inlet"] and piece.actuators["inlet"].height == 1200


def test_a_stretch_without_messages_is_no_piece(tmp_path):
    actuators, engine, crank = synthetic(5, ("inlet",), duration_s=30.0)
    gap = lambda f: f.filter((pl.col("t_s") < 8.0) | (pl.col("t_s") >= 21.0))  # noqa: E731
    path = written(tmp_path, {"inlet": gap(actuators["inlet"])}, gap(engine), gap(crank))
    starts = [p.actuators["inlet"]["t_s"].min() for p in open_channels(path).pieces(5.0)]
    assert starts == pytest.approx([0.0, 5.0, 21.0, 25.0])


def test_a_corrupt_file_read_in_pieces_gives_bad_recording_naming_it(inlet_only, tmp_path):
    path, _ = inlet_only
    data = bytearray(path.read_bytes())
    chunk = _summary(path).chunk_indexes[-1]
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    with pytest.raises(BadRecording, match="bad.mcap"):
        list(open_channels(tmp_path / "bad.mcap").pieces(1.0))
    with pytest.raises(BadRecording, match="nothing.mcap"):
        open_channels(tmp_path / "nothing.mcap")


def test_one_actuator_recording(inlet_only):
    path, (actuators, engine, crank) = inlet_only
    back = read_channels(path)
    assert list(back.actuators) == ["inlet"]
    assert_frame_equal(
        back.actuators["inlet"], actuators["inlet"], check_column_order=False, check_exact=True
    )
    assert "position_std_deg" not in back.actuators["inlet"].columns  # optional fields not written stay out
    # /crank/events always carries both timings: the absent actuator's is null throughout
    assert back.crank["evo_deg"].null_count() == crank.height
    assert_frame_equal(back.crank.drop("evo_deg"), crank, check_column_order=False, check_exact=True)
    assert {c.topic for c in _summary(path).channels.values()} == {TOPIC_INLET, TOPIC_ENGINE, TOPIC_CRANK}


@pytest.mark.parametrize("case", ["both", "inlet_only"])
def test_every_message_validates_against_its_schema(case, request):
    path, (actuators, engine, crank) = request.getfixturevalue(case)
    expected = {TOPIC_ENGINE: engine, TOPIC_CRANK: crank}
    expected |= {channels.VCT_TOPICS[a]: f for a, f in actuators.items()}
    messages = raw_messages(path)
    assert set(messages) == set(expected)
    for topic, records in messages.items():
        shipped = (resource_dir("schemas") / SCHEMA_FILES[topic]).read_bytes()
        validator = jsonschema.Draft202012Validator(json.loads(shipped))
        rows = expected[topic].rows(named=True)
        assert len(records) == len(rows)
        for (schema, channel, message), row in zip(records, rows, strict=True):
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema" and schema.data == shipped
            assert schema.name == json.loads(shipped)["title"]
            decoded = json.loads(message.data)
            validator.validate(decoded)
            # the mcap library's reader sees the same values as read_channels
            assert {k: decoded.get(k) for k in row} == row
            assert message.log_time == message.publish_time


def test_log_time_is_start_plus_tick_time_in_integer_ns(both):
    path, (actuators, engine, crank) = both
    messages = raw_messages(path)
    # ticks are k/100 s: k·10⁷ ns exactly
    for topic in (TOPIC_INLET, TOPIC_EXHAUST, TOPIC_ENGINE):
        times = [m.log_time for _, _, m in messages[topic]]
        assert times == [START_NS + k * 10_000_000 for k in range(engine.height)]
    crank_times = [m.log_time for _, _, m in messages[TOPIC_CRANK]]
    assert crank_times == [START_NS + round(t * 1e9) for t in crank["t_s"].to_list()]


def test_chunks_are_zstd_with_crcs_and_summary_counts_messages(both):
    path, (actuators, engine, crank) = both
    summary = _summary(path)
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) == len(summary.chunk_indexes)
    assert all(c.compression == "zstd" and c.uncompressed_crc != 0 for c in chunks)
    counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
    assert counts == {
        TOPIC_INLET: actuators["inlet"].height,
        TOPIC_EXHAUST: actuators["exhaust"].height,
        TOPIC_ENGINE: engine.height,
        TOPIC_CRANK: crank.height,
    }
    assert summary.statistics.message_count == sum(counts.values())
    assert summary.statistics.message_start_time == START_NS


def test_recording_metadata_record(both):
    path, _ = both
    with open(path, "rb") as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == METADATA_NAME]
    assert len(records) == 1
    record = records[0].metadata
    assert {k: record[k] for k in METADATA_KEYS} == METADATA
    assert record["vctlog_version"] == vctlog.__version__
    assert int(record["start_ns"]) == START_NS
    assert read_channels(path).metadata == record


def test_recording_metadata_from_recording_meta():
    started = datetime(2026, 1, 1, 1, 0, 0, 123457, tzinfo=timezone(timedelta(hours=1)))
    meta = RecordingMeta(
        source=Path("/bench/in/run7.crank.parquet"), sha256="cd" * 32, engine_id="EA888", started_at=started
    )
    record = recording_metadata(meta, {"r_position": 0.09, "q_velocity": 50.0})
    assert record == {
        "source": "run7.crank.parquet",
        "sha256": "cd" * 32,
        "engine_id": "EA888",
        "bench_id": "",
        "started_at": "2026-01-01T01:00:00.123457+01:00",
        "estimator_settings": '{"q_velocity": 50.0, "r_position": 0.09}',
    }
    assert recording_start_ns(meta) == 1_767_225_600_123_457_000  # 00:00:00.123457 UTC, exact
    assert recording_start_ns(RecordingMeta(source=Path("x.mf4"), sha256="")) == 0


def test_empty_crank_raster_reads_back_empty(tmp_path):
    actuators, engine, crank = synthetic(3, ("exhaust",))
    back = read_channels(written(tmp_path, actuators, engine, crank.clear()))
    assert back.crank.height == 0 and back.crank.columns == list(CONTRACT_FIELDS[TOPIC_CRANK])
    assert_frame_equal(back.engine, engine, check_exact=True)


@pytest.mark.parametrize("case", ["both", "one actuator", "empty crank", "nan and untyped nulls",
                                  "empty actuator", "shuffled"])
def test_the_writer_returns_exactly_what_a_reader_gets_back(case, tmp_path):
    # the pipeline's identify starts from ingest's returned channels instead of the file:
    # any difference would make a result depend on whether ingest ran in the same task
    actuators, engine, crank = synthetic(6, ("inlet",) if case != "both" else ("inlet", "exhaust"),
                                         extras=case == "both")
    if case == "empty crank":
        crank = crank.clear()
    if case == "nan and untyped nulls":
        actuators = {"inlet": actuators["inlet"].with_columns(pl.col("measured_deg").fill_null(float("nan")))}
        crank = crank.with_columns(evo_deg=pl.lit(None))
    if case == "empty actuator":
        actuators = {"inlet": actuators["inlet"].clear()}
    if case == "shuffled":
        actuators = {"inlet": actuators["inlet"].sample(fraction=1.0, shuffle=True, seed=1)}
        engine = engine.reverse()
    path = tmp_path / "channels.mcap"
    returned = write_channels(path, actuators=actuators, engine=engine, crank=crank, metadata=METADATA,
                              start_ns=START_NS)
    back = read_channels(path)
    assert returned.actuators.keys() == back.actuators.keys()
    for name in back.actuators:
        assert_frame_equal(returned.actuators[name], back.actuators[name], check_exact=True)
    assert_frame_equal(returned.engine, back.engine, check_exact=True)
    assert_frame_equal(returned.crank, back.crank, check_exact=True)
    assert returned.metadata == back.metadata and returned.start_ns == back.start_ns


def test_nan_and_untyped_nulls_in_nullable_fields_are_written_as_null(tmp_path):
    actuators, engine, crank = synthetic(4, ("inlet",))
    nan_measured = actuators["inlet"].with_columns(pl.col("measured_deg").fill_null(float("nan")))
    untyped_evo = crank.with_columns(evo_deg=pl.lit(None))  # dtype Null, as pl.DataFrame makes of [None, …]
    assert untyped_evo["evo_deg"].dtype == pl.Null
    back = read_channels(written(tmp_path, {"inlet": nan_measured}, engine, untyped_evo))
    assert_frame_equal(
        back.actuators["inlet"], actuators["inlet"], check_column_order=False, check_exact=True
    )
    assert back.crank["evo_deg"].dtype == pl.Float64 and back.crank["evo_deg"].null_count() == crank.height


def _bad_frames(kind: str):
    actuators, engine, crank = synthetic(5, ("inlet",))
    inlet = actuators["inlet"]
    metadata = dict(METADATA)
    if kind == "unknown column":
        inlet = inlet.with_columns(bridged=pl.lit(False))
    elif kind == "missing column":
        inlet = inlet.drop("velocity_std_deg_s")
    elif kind == "null estimate":
        inlet = inlet.with_columns(position_deg=pl.when(pl.col("t_s") > 1).then(pl.col("position_deg")))
    elif kind == "nan estimate":
        inlet = inlet.with_columns(velocity_deg_s=pl.lit(float("nan")))
    elif kind == "duty above 1":
        inlet = inlet.with_columns(duty=pl.col("duty") + 1)
    elif kind == "valid not boolean":
        inlet = inlet.with_columns(valid=pl.col("valid").cast(pl.Int8))
    elif kind == "crank timing of present actuator missing":
        crank = crank.drop("ivo_deg")
    elif kind == "metadata key missing":
        del metadata["sha256"]
    elif kind == "before the epoch":
        engine = engine.with_columns(pl.col("t_s") - 1e10)
    return {"inlet": inlet}, engine, crank, metadata


@pytest.mark.parametrize(
    "kind",
    [
        "unknown column",
        "missing column",
        "null estimate",
        "nan estimate",
        "duty above 1",
        "valid not boolean",
        "crank timing of present actuator missing",
        "metadata key missing",
        "before the epoch",
    ],
)
def test_frames_the_schema_does_not_allow_are_refused_before_touching_disk(tmp_path, kind):
    actuators, engine, crank, metadata = _bad_frames(kind)
    with pytest.raises(ValueError):
        write_channels(
            tmp_path / "channels.mcap",
            actuators=actuators,
            engine=engine,
            crank=crank,
            metadata=metadata,
            start_ns=START_NS,
        )
    assert list(tmp_path.iterdir()) == []


def test_write_is_atomic_and_replaces_only_on_success(tmp_path, monkeypatch):
    first = synthetic(6, ("inlet", "exhaust"))
    path = written(tmp_path, *first)
    assert [p.name for p in tmp_path.iterdir()] == ["channels.mcap"]  # no temporary left behind
    before = path.read_bytes()

    # a failure after the temporary file exists: the old output stays, the temporary goes
    def failing_channel(*args, **kwargs):
        assert any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
        raise OSError("disk went away")

    monkeypatch.setattr(channels.foxglove, "Channel", failing_channel)
    with pytest.raises(OSError, match="disk went away"):
        written(tmp_path, *synthetic(7, ("inlet",)))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["channels.mcap"]
    monkeypatch.undo()

    second = synthetic(7, ("inlet",))
    written(tmp_path, *second)
    assert list(read_channels(path).actuators) == ["inlet"]
    assert [p.name for p in tmp_path.iterdir()] == ["channels.mcap"]


def _corrupt_positions(size: int) -> list[int]:
    """Bytes to corrupt: the ends of the file, and positions spread over the rest."""
    return sorted(
        set(range(64)) | set(range(size - 64, size)) | set(np.linspace(0, size - 1, 150, dtype=int))
    )


def test_any_corrupt_byte_gives_bad_recording_naming_the_file(inlet_only, tmp_path):
    path, _ = inlet_only
    good = path.read_bytes()
    bad = tmp_path / "bad.mcap"
    for at in _corrupt_positions(len(good)):
        data = bytearray(good)
        data[at] ^= 0x5A
        bad.write_bytes(bytes(data))
        with pytest.raises(BadRecording) as caught:
            read_channels(bad)
        assert caught.value.path == bad and str(bad) in str(caught.value), at


def test_corrupt_byte_inside_a_chunk_gives_bad_recording(inlet_only, tmp_path):
    path, _ = inlet_only
    data = bytearray(path.read_bytes())
    chunk = _summary(path).chunk_indexes[0]
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    with pytest.raises(BadRecording, match="bad.mcap.*CRC"):
        read_channels(tmp_path / "bad.mcap")


def test_chunk_crc_is_checked_on_its_own(tmp_path, monkeypatch):
    # Without the data section CRC (and compression, so that the damage reaches the payload),
    # only the chunk's own CRC stands between a flipped byte and a wrong value.
    options = {**channels._WRITE_OPTIONS, "compression": None, "calculate_data_section_crc": False}
    monkeypatch.setattr(channels, "_WRITE_OPTIONS", options)
    path = written(tmp_path, *synthetic(8, ("inlet",)))
    data = bytearray(path.read_bytes())
    chunk = _summary(path).chunk_indexes[0]
    at = data.index(b'"position_deg":', chunk.chunk_start_offset) + len(b'"position_deg":') + 1
    data[at] = ord("9") if data[at] != ord("9") else ord("8")
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    with pytest.raises(BadRecording, match="crc validation failed in Chunk"):
        read_channels(tmp_path / "bad.mcap")


@pytest.mark.parametrize("keep", [0, 7, 100, 0.5, -1, -8, -30])
def test_truncated_file_gives_bad_recording(inlet_only, tmp_path, keep):
    path, _ = inlet_only
    good = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good[: int(len(good) * keep) if isinstance(keep, float) else keep])
    with pytest.raises(BadRecording, match="cut.mcap"):
        read_channels(cut)


def test_missing_file_gives_bad_recording(tmp_path):
    with pytest.raises(BadRecording, match="nothing.mcap"):
        read_channels(tmp_path / "nothing.mcap")


def _foreign(path: Path, topics: list[str], *, schema_id: str | None = None, metadata: bool = True) -> Path:
    """An MCAP written with the mcap library's own writer, carrying one engine message per topic."""
    message = b'{"t_s":0.5,"engine_speed_rpm":1500.0,"map_kpa":60.0,"oil_temp_c":20.0}'
    schema = message_schema(SCHEMA_FILES[TOPIC_ENGINE])
    data = schema.data if schema_id is None else schema.data.replace(schema.id.encode(), schema_id.encode())
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD, enable_data_crcs=True)
        writer.start()
        schema_ref = writer.register_schema(schema.name, "jsonschema", data)
        for topic in topics:
            channel = writer.register_channel(topic, "json", schema_ref)
            writer.add_message(channel, 500_000_000, message, 500_000_000)
        if metadata:
            writer.add_metadata(METADATA_NAME, {**METADATA, "start_ns": "0"})
        writer.finish()
    return path


def test_reads_a_file_from_another_mcap_writer(tmp_path):
    back = read_channels(_foreign(tmp_path / "other.mcap", [TOPIC_ENGINE, "/something/else"]))
    assert back.engine.rows() == [(0.5, 1500.0, 60.0, 20.0)]
    assert back.actuators == {} and back.crank.height == 0 and back.start_ns == 0


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"topics": [TOPIC_ENGINE], "schema_id": "urn:vctlog:schema:vctlog.Engine.v2"}, "v2"),
        ({"topics": [TOPIC_ENGINE, TOPIC_ENGINE]}, "two channels"),
        ({"topics": [TOPIC_ENGINE], "metadata": False}, "metadata"),
        ({"topics": [TOPIC_INLET]}, "VctState"),
    ],
)
def test_foreign_files_are_refused_with_the_reason(tmp_path, kwargs, reason):
    path = _foreign(tmp_path / "other.mcap", **kwargs)
    with pytest.raises(BadRecording, match=reason):
        read_channels(path)


@pytest.mark.parametrize("file_name", sorted(set(SCHEMA_FILES.values())))
def test_shipped_schemas_are_valid_and_describe_the_contract_fields(file_name):
    path = resource_dir("schemas") / file_name
    doc = json.loads(path.read_text())
    jsonschema.Draft202012Validator.check_schema(doc)
    assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert doc["title"] and doc["description"] and doc["$id"].endswith(file_name.removesuffix(".json"))
    assert file_name == f"{doc['title']}.v1.json"
    assert all(spec.get("description") for spec in doc["properties"].values())
    topic = next(t for t, f in SCHEMA_FILES.items() if f == file_name)
    contract = CONTRACT_FIELDS.get(topic, CONTRACT_FIELDS[TOPIC_INLET])
    assert set(contract) <= set(doc["required"])
    assert set(doc["required"]) <= set(doc["properties"])
    schema = message_schema(file_name)
    assert schema.name == doc["title"] and schema.data == path.read_bytes()
    assert [f.name for f in schema.fields] == list(doc["properties"])


def _summary(path: Path):
    with open(path, "rb") as f:
        return make_reader(f, validate_crcs=True).get_summary()
