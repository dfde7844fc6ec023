"""Identify and replay going through a recording piece by piece: the same tables, bit for bit,
whether the channels are in memory or in their file, and however they are cut; the replays'
traces written to their file as they are made, in the fits table's order."""

from __future__ import annotations

from types import SimpleNamespace

import polars as pl
import pyarrow.parquet as pq
import pytest
from polars.testing import assert_frame_equal

import vctlog
from vctlog.channels import PIECE_S, Channels, open_channels, read_channels, window_slicer
from vctlog.control.replay import (
    ReplaySettings,
    _window_replays,
    fitted_windows,
    replay_results,
    trace_frame,
    traces_file,
)
from vctlog.outputs import CHANNELS, FITS, REPLAY, REPLAY_TRACES
from vctlog.pipeline.context import RecordingContext
from vctlog.pipeline.stages import run_replay
from vctlog.identify import IdentifySettings, identify_windows
from vctlog.identify.windows import PERIOD_TICKS
from vctlog.workflow import fits_table, window_count

SETTINGS = IdentifySettings()
SHORT_PIECE_S = 37.0
"""Shorter than a window (100 s), and no divisor of the hop: windows straddle pieces."""


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 330 s recording of both actuators (5 windows each, more ticks than PERIOD_TICKS), its
    channels as read back from their file, and the file."""
    sim = vctlog.simulate(duration_s=330.0, seed=3, plant="simplified")
    folder = tmp_path_factory.mktemp("pieces")
    vctlog.write_channels(vctlog.estimate_channels(sim.recording), folder)
    path = folder / "channels.mcap"
    channels = read_channels(path)
    assert all(f.height > PERIOD_TICKS for f in channels.actuators.values())
    return channels, path


@pytest.fixture(scope="module")
def whole(recording):
    """Each actuator's fits on its whole channels at once, the ``identify_windows`` of one
    frame, joined as the fits table joins them."""
    channels, _ = recording
    engine_id = channels.metadata["engine_id"]
    return pl.concat([
        identify_windows(frame, channels.engine, recording="r", engine_id=engine_id, actuator=actuator,
                         settings=SETTINGS, crank=channels.crank)
        for actuator, frame in channels.actuators.items()
    ])


def test_the_recording_has_both_actuators_and_several_windows_each(whole):
    assert sorted(set(whole["actuator"])) == ["exhaust", "inlet"]
    assert whole.group_by("actuator").len()["len"].min() >= 4
    assert (whole["status"] == "ok").sum() >= 8


@pytest.mark.parametrize("in_file", [False, True], ids=["memory", "file"])
@pytest.mark.parametrize("piece_s", [SHORT_PIECE_S, PIECE_S], ids=["37s", "default"])
@pytest.mark.parametrize("period_ticks", [PERIOD_TICKS, 1000], ids=["5min", "10s"])
def test_fits_are_the_same_however_the_channels_come(recording, whole, in_file, piece_s, period_ticks,
                                                    monkeypatch):
    # with the tick period known after 10 s, windows are fitted (and what they read let go) as
    # the pieces come, not all at the period's 300 s
    monkeypatch.setattr("vctlog.identify.windows.PERIOD_TICKS", period_ticks)
    channels, path = recording
    source = open_channels(path) if in_file else channels
    done = []
    fits = fits_table(source, SETTINGS, recording="r", progress=done.append, piece_s=piece_s)
    assert fits.equals(whole)
    assert sum(done) == fits.height == window_count(source, SETTINGS)


def test_a_file_counts_its_windows_without_reading_its_messages(recording):
    channels, path = recording
    opened = open_channels(path)
    assert opened.ticks == channels.ticks == {a: f.height for a, f in channels.actuators.items()}


@pytest.fixture(scope="module")
def replays(recording, whole):
    """The replays of every fitted window, on the channels in memory as a single piece."""
    channels, _ = recording
    return replay_results(whole, [channels.actuators])


def test_the_replays_cover_every_window_with_the_bench_validation(replays, whole):
    ok = whole.filter(pl.col("status") == "ok")
    bench = replays.table.filter(pl.col("controller") == "bench_pi")
    assert bench.select("actuator", "t_start_s").sort(["actuator", "t_start_s"]).equals(
        ok.select("actuator", "t_start_s").sort(["actuator", "t_start_s"]))
    assert replays.traces.height > 0


@pytest.mark.parametrize("in_file", [False, True], ids=["memory", "file"])
@pytest.mark.parametrize("piece_s", [SHORT_PIECE_S, PIECE_S], ids=["37s", "default"])
def test_replays_are_the_same_however_the_channels_come(recording, whole, replays, in_file, piece_s):
    channels, path = recording
    source = open_channels(path) if in_file else channels
    results = replay_results(whole, (piece.actuators for piece in source.pieces(piece_s)))
    assert results.table.equals(replays.table)
    assert results.traces.equals(replays.traces)


def test_the_api_replays_an_identification_of_the_file_as_of_the_channels(recording, replays):
    channels, path = recording
    ident = vctlog.identify_recording(open_channels(path), SETTINGS, name="r")
    assert ident.fits.equals(vctlog.identify_recording(channels, SETTINGS, name="r").fits)
    results = vctlog.replay(ident)
    assert results.table.equals(replays.table)
    assert results.traces.equals(replays.traces)


@pytest.fixture(scope="module")
def all_at_once(recording, whole):
    """The traces as the replays had joined them before they were written as they come: every
    window's, on its actuator's whole channels, in the fits table's order, as one frame."""
    channels, _ = recording
    slicers = {name: window_slicer(frame) for name, frame in channels.actuators.items()}
    return trace_frame([t for w in fitted_windows(whole)
                        for t in _window_replays(w, slicers[w.actuator], ReplaySettings(), None)[1]])


def test_the_collected_traces_are_those_joined_at_once(replays, all_at_once):
    assert_frame_equal(replays.traces, all_at_once, check_exact=True)


@pytest.mark.parametrize("in_file", [False, True], ids=["memory", "file"])
@pytest.mark.parametrize("piece_s", [SHORT_PIECE_S, PIECE_S], ids=["37s", "default"])
def test_the_traces_file_holds_the_traces_in_the_fits_order(recording, whole, replays, all_at_once, in_file,
                                                            piece_s, tmp_path, monkeypatch):
    # batches of ~2 windows: several row groups, and the exhaust's windows (replayed between
    # the inlet's, listed after them) wait in the spill file
    monkeypatch.setattr("vctlog.control.replay.TRACE_SINK_ROWS", 20_000)
    channels, path = recording
    source = open_channels(path) if in_file else channels
    with traces_file(tmp_path / REPLAY_TRACES) as sink:
        results = replay_results(whole, (piece.actuators for piece in source.pieces(piece_s)), traces=sink,
                                 spill_dir=tmp_path)
    assert results.traces is None
    assert results.table.equals(replays.table)
    back = pl.read_parquet(tmp_path / REPLAY_TRACES)
    assert_frame_equal(back, replays.traces, check_exact=True)
    assert_frame_equal(back, all_at_once, check_exact=True)
    assert pq.ParquetFile(tmp_path / REPLAY_TRACES).metadata.num_row_groups >= 4
    assert sorted(p.name for p in tmp_path.iterdir()) == [REPLAY_TRACES]  # the spill file is gone


def test_a_traces_file_without_windows_has_the_schema(recording, whole, tmp_path):
    channels, _ = recording
    with traces_file(tmp_path / REPLAY_TRACES) as sink:
        replay_results(whole.clear(), [channels.actuators], traces=sink)
    back = pl.read_parquet(tmp_path / REPLAY_TRACES)
    assert back.height == 0 and back.schema == trace_frame([]).schema


def test_the_stage_writes_the_traces_the_api_returns_and_leaves_them_out_of_memory(recording, whole, tmp_path):
    channels, path = recording
    out = tmp_path / "r"
    out.mkdir()
    (out / CHANNELS).write_bytes(path.read_bytes())
    whole.write_parquet(out / FITS)
    staged = {name: tmp_path / f"staged-{name}" for name in (REPLAY, REPLAY_TRACES)}
    ctx = RecordingContext(stem="r", source=path, source_sha256="", side_inputs={}, facts={},
                           spec=SimpleNamespace(section=lambda name: ReplaySettings()), out_dir=out, staged=staged)
    facts = run_replay(ctx)
    api = vctlog.replay(vctlog.Identification.from_fits(whole, channels))
    assert_frame_equal(pl.read_parquet(staged[REPLAY_TRACES]), api.traces, check_exact=True)
    assert_frame_equal(pl.read_parquet(staged[REPLAY]), api.table, check_exact=True)
    assert facts == {"rows": api.table.height}
    assert REPLAY_TRACES not in ctx.memo  # the rerun stage reads them from the file


def test_windows_before_an_actuators_first_reading_wait_for_it(recording, monkeypatch):
    # whether an actuator has readings at all is known only once one comes in: the inlet's
    # first windows, before it, are fitted as on the whole recording (on readings, none of them
    # in the window), not on the velocity alone. (The tick period known after 10 s, so that
    # the windows are due before the first reading.)
    monkeypatch.setattr("vctlog.identify.windows.PERIOD_TICKS", 1000)
    channels, _ = recording
    late = pl.when(pl.col("t_s") >= 160.0).then(pl.col("ivo_deg"))
    cut = Channels(actuators=channels.actuators, engine=channels.engine,
                   crank=channels.crank.with_columns(late.alias("ivo_deg")),
                   metadata=channels.metadata, start_ns=channels.start_ns)
    expected = identify_windows(cut.actuators["inlet"], cut.engine, recording="r",
                                engine_id=cut.metadata["engine_id"], actuator="inlet",
                                settings=SETTINGS, crank=cut.crank)
    assert "crank-event readings" in (expected.row(0, named=True)["note"] or "")
    fits = fits_table(cut, SETTINGS, recording="r", piece_s=SHORT_PIECE_S)
    assert fits.filter(pl.col("actuator") == "inlet").equals(expected)
