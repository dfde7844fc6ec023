"""Ingest at scale: the compact channels file, checked against an independent writer."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import fastjsonschema
import numpy as np
import polars as pl
import pytest
from mcap.reader import make_reader

from vctlog import channels
from vctlog.channels import METADATA_KEYS, SCHEMA_FILES, read_channels, write_channel_pieces, write_channels
from vctlog.estimate import KalmanSettings, cam, estimate_cam, kalman, noise, stops
from vctlog.estimate.cam import KICK_STD, PRIOR_DERIVATIVE_STD, track_cam
from vctlog.estimate.kalman import STATE_DIM, NodeSequence, initial_state
from vctlog.ingest import estimated_channels, ingest
from vctlog.recording import Recording, read_recording
from vctlog.resources import resource_dir
from vctlog.sim import SimConfig, simulate, write_simulation


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("rec")
    sim = simulate(SimConfig(seed=3, duration_s=300.0, plant="simplified"))
    write_simulation(sim, folder / "r", "parquet")
    return folder / "r"


@pytest.fixture(scope="module")
def ingested(recording, tmp_path_factory) -> Path:
    return ingest(recording, tmp_path_factory.mktemp("out"))


def test_parquet_ingest_never_imports_asammdf_pandas_or_pint(recording, tmp_path):
    # together ~1.6 s and ~120 MB of every worker's start-up, for a format the recording is not
    # in and units it does not have
    code = ("import sys; from vctlog.ingest import ingest; ingest(sys.argv[1], sys.argv[2]);"
            "print(sorted({'asammdf', 'pandas', 'pint'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code, str(recording), str(tmp_path)], check=True,
                         capture_output=True, text=True).stdout
    assert out.strip() == "[]"
    assert (tmp_path / "channels.mcap").stat().st_size > 0


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="3.26x: the JSON of the recorded duty and MAP (float32's digits) and "
                          "the MCAP record of each message (its two 8-byte times, about a "
                          "quarter of the file)")
def test_channels_file_is_at_most_three_times_the_recording(recording, ingested):
    inputs = sum(p.stat().st_size for p in recording.parent.glob(f"{recording.name}.c*.parquet"))
    assert ingested.stat().st_size <= 3.0 * inputs, f"{ingested.stat().st_size / inputs:.2f}x"


def test_channels_file_is_at_most_five_times_the_recording(recording, ingested):
    # the floor for all of a recording's outputs; the channels file alone was 7.3x
    inputs = sum(p.stat().st_size for p in recording.parent.glob(f"{recording.name}.c*.parquet"))
    assert ingested.stat().st_size <= 5.0 * inputs


def test_every_message_still_validates_and_an_mcap_reader_reads_it(ingested):
    # compiled validators: jsonschema's took 20 s for these 100 000 messages. The schemas use
    # only keywords that mean the same in draft 7, which fastjsonschema implements, as in the
    # 2020-12 draft they declare (test_channels checks a small file with jsonschema's validator
    # of that draft)
    validators = {
        topic: fastjsonschema.compile(json.loads((resource_dir("schemas") / f).read_bytes()))
        for topic, f in SCHEMA_FILES.items()
    }
    counts: dict[str, int] = {}
    with open(ingested, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            validators[channel.topic](json.loads(message.data))
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    back = read_channels(ingested)
    assert counts == {
        "/vct/inlet": back.actuators["inlet"].height,
        "/vct/exhaust": back.actuators["exhaust"].height,
        "/engine": back.engine.height,
        "/crank/events": back.crank.height,
    }


@pytest.mark.parametrize("name", ["inlet", "exhaust"])
def test_rounding_loses_nothing_against_the_estimates_own_uncertainty(recording, ingested, name):
    rec = read_recording(recording)
    prefix = {"inlet": "ivo", "exhaust": "evo"}[name]
    full = estimate_cam(rec.crank["time_s"].to_numpy(), rec.crank[f"{prefix}_deg"].to_numpy(),
                        rec.ctrl["time_s"].to_numpy())
    stored = read_channels(ingested).actuators[name]
    inside = np.isfinite(full.position_deg)
    for column, exact, std in [
        ("position_deg", full.position_deg, full.position_std_deg),
        ("velocity_deg_s", full.velocity_deg_s, full.velocity_std_deg_s),
    ]:
        error = np.abs(stored[column].to_numpy()[inside] - exact[inside])
        # half a unit of the last decimal kept, and a hundredth of the estimate's own std
        assert error.max() <= 0.5 * 10.0 ** -{"position_deg": 4, "velocity_deg_s": 3}[column] * (1 + 1e-9)
        assert np.all(error <= 0.01 * std[inside])
    # the recorded ctrl channels are float32's value, in the fewest digits that give it back
    for column, recorded in [("reference_deg", f"{prefix}_ref_deg"), ("duty", f"{prefix}_duty")]:
        exact = rec.ctrl[recorded].to_numpy()
        assert np.array_equal(stored[column].to_numpy().astype(np.float32), exact.astype(np.float32))
        # float32 rounds to half its spacing, its shortest decimal within the other half
        np.testing.assert_allclose(stored[column].to_numpy(), exact, rtol=2.0**-23, atol=0)
        assert max(len(repr(v)) for v in stored[column].to_list()[::97]) <= len("-0.12345678e-05")
    # the crank events stay as recorded
    assert np.array_equal(read_channels(ingested).crank[f"{prefix}_deg"].to_numpy(),
                          rec.crank[f"{prefix}_deg"].to_numpy(), equal_nan=True)


def test_messages_written_slab_by_slab_give_the_same_file(ingested, tmp_path, monkeypatch):
    back = read_channels(ingested)
    kwargs = dict(actuators=back.actuators, engine=back.engine, crank=back.crank,
                  metadata={k: v for k, v in back.metadata.items() if k in METADATA_KEYS},
                  start_ns=back.start_ns)
    write_channels(tmp_path / "whole.mcap", **kwargs)
    # a seam every 1000 ticks: every message must still land in the same place, in the same order
    monkeypatch.setattr(channels, "_SLAB", 4000)
    write_channels(tmp_path / "slabs.mcap", **kwargs)
    assert back.engine.height > 20_000
    assert (tmp_path / "slabs.mcap").read_bytes() == (tmp_path / "whole.mcap").read_bytes()


def _one_pass(model, t, z, kick, q, x0, P0, R, kick_var, smooth=True):
    """The filter and the smoother over all nodes in one call of the compiled kernels each: the
    reference the chunked passes must equal, written without them."""
    forward, rts, _ = kalman._KERNELS[model]
    n, d = t.size, x0.size
    xf, Pf, nu, s = np.empty((n, d)), np.empty((n, d, d)), np.empty(n), np.empty(n)
    forward(t, z, kick, x0, P0, q, R, kick_var, xf, Pf, nu, s)
    if not smooth:
        return xf, Pf, nu, s, None, None
    xs, Ps, energy, mean_energy = np.empty_like(xf), np.empty_like(Pf), np.empty(n), np.empty(n)
    rts(t, kick, q, kick_var, xf, Pf, xs, Ps, energy, mean_energy)
    return xs, Ps, nu, s, energy, mean_energy


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_chunked_smoother_is_the_one_pass_over_all_nodes(model):
    rng = np.random.default_rng(5)
    n = 1000
    t = np.cumsum(rng.uniform(0.002, 0.02, n))
    t[500:503] = t[500]  # nodes at one instant, across a seam of the 500-node chunks
    truth = 10.0 * np.sin(t)
    z = truth + rng.normal(0.0, 0.05, n)
    z[rng.random(n) < 0.5] = np.nan  # prediction-only nodes, as the ticks are
    z[0] = truth[0]
    kick = rng.random(n) < 0.01
    d = STATE_DIM[model]
    x0, P0 = initial_state(model, z[0], 0.05**2, PRIOR_DERIVATIVE_STD)
    kick_var = np.square(KICK_STD[:d])
    nodes = NodeSequence(model, t, z, kick, x0, P0, 0.05**2, kick_var)
    q = rng.uniform(10.0, 1000.0, n)
    names = ("x", "P", "innovation", "innovation_var", "step_energy", "step_mean_energy")
    reference = _one_pass(model, nodes.t, nodes.z, nodes.kick, q, x0, P0, 0.05**2, kick_var)
    assert np.isfinite(reference[4][1:]).sum() > 900
    for chunk in (2, 37, 500, n - 1, n):
        chunked = nodes.run(q, smooth=True, chunk_nodes=chunk)
        for name, expected in zip(names, reference, strict=True):
            # the same arithmetic in the same order: the same numbers, bit for bit
            np.testing.assert_array_equal(getattr(chunked, name), expected, err_msg=f"{name}, chunks of {chunk}")
        energy, mean_energy = nodes.step_energies(q, chunk_nodes=chunk)
        np.testing.assert_array_equal(energy, reference[4])
        np.testing.assert_array_equal(mean_energy, reference[5])
    filtered = _one_pass(model, nodes.t, nodes.z, nodes.kick, q, x0, P0, 0.05**2, kick_var, smooth=False)
    np.testing.assert_array_equal(nodes.run(q, smooth=False, chunk_nodes=37).x, filtered[0])
    # the smoother did smooth: closer to the truth than the readings are
    assert np.sqrt(np.mean((reference[0][:, 0] - truth) ** 2)) < 0.05


@pytest.mark.parametrize("smoother", [True, False])
@pytest.mark.parametrize("model", ["cv", "ca"])
def test_a_track_in_chunks_is_the_one_pass_over_readings_and_ticks(model, smoother):
    # readings at ticks' instants (a reading goes before a tick at the same instant), a gap,
    # dropped readings, ticks before the first reading and after the last
    rng = np.random.default_rng(11)
    ticks = np.round(np.arange(-0.05, 30.0, 0.01), 6)
    reading_t = np.sort(np.concatenate([ticks[5:-5:2], rng.uniform(0.0, 29.9, 400)]))
    reading_t = reading_t[(reading_t < 12.0) | (reading_t > 12.4)]
    z = np.round(20.0 * np.sin(reading_t) + rng.normal(0.0, 0.2, reading_t.size), 1)
    z[rng.random(z.size) < 0.05] = np.nan
    settings = KalmanSettings(model=model, smoother=smoother, sensor_std_deg=0.2, quant_deg=0.1,
                              process_noise=3.0e4 if model == "cv" else 1.0e8, end_stops=False)
    ok = np.isfinite(z)
    ev_t, ev_z = reading_t[ok], z[ok]
    inside = (ticks >= ev_t[0]) & (ticks <= ev_t[-1])
    assert inside.sum() < ticks.size - 5 and np.isin(ticks[inside], ev_t).sum() > 1000
    # the reference: one stable sort of all nodes, readings first, then one pass
    times = np.concatenate([ev_t, ticks[inside]])
    order = np.argsort(times, kind="stable")
    node_z = np.concatenate([ev_z, np.full(inside.sum(), np.nan)])[order]
    d = STATE_DIM[model]
    x0, P0 = initial_state(model, ev_z[0], settings.meas_var_deg2, PRIOR_DERIVATIVE_STD)
    x, P, *_ = _one_pass(model, times[order], node_z, np.zeros(order.size, dtype=bool),
                         np.full(order.size, settings.process_noise), x0, P0, settings.meas_var_deg2,
                         np.square(KICK_STD[:d]), smoother)
    at_tick = np.argsort(order, kind="stable")[ev_t.size :]
    expected = np.full(ticks.size, np.nan)
    expected[inside] = x[at_tick, 1]
    expected_std = np.full(ticks.size, np.nan)
    expected_std[inside] = np.sqrt(P[at_tick, 0, 0])
    for chunk in (1, 7, 250, 10**6):
        with track_cam(reading_t, z, ticks, settings, chunk_ticks=chunk) as track:
            parts = [track.estimate(i, i + 333) for i in range(0, track.ticks, 333)]
        velocity = np.concatenate([p.velocity_deg_s for p in parts])
        np.testing.assert_array_equal(velocity, expected, err_msg=f"chunks of {chunk}")
        np.testing.assert_array_equal(np.concatenate([p.position_std_deg for p in parts]), expected_std)


def test_a_track_read_after_its_block_is_refused():
    t = np.arange(0.0, 1.0, 0.02)
    with track_cam(t, np.sin(t), t[::2]) as track:
        pass
    with pytest.raises(ValueError, match="block has ended"):
        track.estimate(0, 5)


_FIELDS = ("t_s", "position_deg", "velocity_deg_s", "position_std_deg", "velocity_std_deg_s", "valid",
           "at_stop", "noise_factor")


@pytest.mark.parametrize("smoother", [True, False])
def test_a_track_in_chunks_read_back_in_stretches_is_the_whole_estimate(recording, smoother):
    rec = read_recording(recording)
    t_ev, z = rec.crank["time_s"].to_numpy(), rec.crank["ivo_deg"].to_numpy()
    # ticks before the first reading and after the last, which have no estimate
    ticks = np.concatenate([[-0.5, -0.25], rec.ctrl["time_s"].to_numpy(), [t_ev[-1] + 0.5]])
    settings = KalmanSettings(smoother=smoother)
    whole = estimate_cam(t_ev, z, ticks, settings)
    assert np.isnan(whole.position_deg[:2]).all() and np.isnan(whole.position_deg[-1])
    assert np.isfinite(whole.position_deg).sum() > 0.99 * ticks.size
    for chunk in (1, 999, 10**6):
        with track_cam(t_ev, z, ticks, settings, chunk_ticks=chunk) as track:
            parts = [track.estimate(i, i + 1237) for i in range(0, track.ticks, 1237)]
            assert track.settings == whole.settings
            np.testing.assert_array_equal(track.innovations.nis, whole.innovations.nis)
        for name in _FIELDS:
            # the pass is the one over all nodes, only cut: the same numbers, bit for bit
            np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in parts]),
                                          getattr(whole, name), err_msg=f"{name}, chunks of {chunk}")


def test_a_track_worked_in_small_blocks_is_the_same_track(recording, monkeypatch):
    # the input checks, the noise rule's passes over the readings and the NIS laid out per
    # event go a block at a time, so that a day's readings are never copied whole: the blocks
    # cut where the work is done, not a number
    rec = read_recording(recording)
    t_ev, z = rec.crank["time_s"].to_numpy(), rec.crank["ivo_deg"].to_numpy().copy()
    z[5::97] = np.nan
    ticks = rec.ctrl["time_s"].to_numpy()
    whole = estimate_cam(t_ev, z, ticks)
    for module, name, size in ((noise, "_OP_BLOCK", 5), (noise, "_BLOCK", 11), (cam, "_EXPAND_BLOCK", 13),
                               (cam, "_CHECK_BLOCK", 17), (stops, "_MEDIAN_BLOCK", 7)):
        monkeypatch.setattr(module, name, size)
    small = estimate_cam(t_ev, z, ticks)
    assert small.settings == whole.settings
    assert whole.settings.end_stop_levels_deg is not None
    assert np.isnan(small.innovations.nis[5::97]).all()
    for name in ("nis", "count", "mean_nis", "log_likelihood"):
        np.testing.assert_array_equal(getattr(small.innovations, name), getattr(whole.innovations, name))
    for name in _FIELDS:
        np.testing.assert_array_equal(getattr(small, name), getattr(whole, name), err_msg=name)


@pytest.mark.parametrize("where", [16, 17, 18])
def test_a_track_checks_its_times_across_the_blocks_seams(monkeypatch, where):
    # (the checks go 17 values at a time here: a step back or a NaN on either side of a seam is
    # still seen, in the ticks and in the events)
    monkeypatch.setattr(cam, "_CHECK_BLOCK", 17)
    t = np.arange(60) * 0.01
    for broken, message in ((t.copy(), "strictly increasing"), (t.copy(), "finite")):
        broken[where] = broken[where - 1] if message == "strictly increasing" else np.nan
        with pytest.raises(ValueError, match=message):
            with track_cam(t, np.sin(t), broken):
                pass
        with pytest.raises(ValueError, match=message):
            with track_cam(broken, np.sin(t), t):
                pass


def _engine_started_late(rec: Recording) -> Recording:
    """``rec`` with no crank events in its first 100 s (the ctrl raster logging from 0 s), and
    an event moved to 0.2 ns before 111 s (a seam of 37 s pieces), whose time the channels
    round to 111 s."""
    crank = rec.crank.filter(pl.col("time_s") >= 100.0)
    t = crank["time_s"].to_numpy().copy()
    t[np.argmin(np.abs(t - 111.0))] = 111.0 - 2e-10
    return replace(rec, crank=crank.with_columns(pl.Series("time_s", t)))


@pytest.mark.parametrize("late", [False, True], ids=["as recorded", "engine started late"])
def test_channels_laid_out_piece_by_piece_are_the_whole_channels_cut(recording, tmp_path, late):
    rec = read_recording(recording)
    rec = _engine_started_late(rec) if late else rec
    with estimated_channels(rec) as est:
        whole = est.whole()
        pieces = list(est.pieces(37.0))
        write_channel_pieces(tmp_path / "pieces.mcap", est.pieces(37.0), actuators=est.actuators,
                             metadata=est.metadata, start_ns=est.start_ns, keep=False)
    cut = list(whole.pieces(37.0))
    assert len(pieces) == len(cut) > 5
    if late:
        assert whole.crank["t_s"].min() >= 100.0 and whole.actuators["inlet"]["t_s"].min() == 0.0
        assert 111.0 in whole.crank["t_s"].to_list()
    for mine, theirs in zip(pieces, cut, strict=True):
        for name, frame in theirs.actuators.items():
            assert mine.actuators[name].equals(frame)
        assert mine.engine.equals(theirs.engine) and mine.crank.equals(theirs.crank)
    # written as they come, the pieces make the very file the whole channels make
    write_channels(tmp_path / "whole.mcap", actuators=whole.actuators, engine=whole.engine,
                   crank=whole.crank, metadata=whole.metadata, start_ns=whole.start_ns)
    assert (tmp_path / "pieces.mcap").read_bytes() == (tmp_path / "whole.mcap").read_bytes()


def test_ingest_keeps_its_temporary_files_beside_the_output(recording, tmp_path, monkeypatch):
    # so that a full disk is the output's (named as such) and the nightly's staging holds them
    made = []
    real = tempfile.TemporaryFile

    def spy(*args, **kwargs):
        made.append(kwargs.get("dir"))
        return real(*args, **kwargs)

    monkeypatch.setattr(tempfile, "TemporaryFile", spy)
    out = tmp_path / "new" / "out"
    ingest(recording, out)
    # per actuator: the noise estimate's smoothing passes, the track's pass and its ticks
    assert len(made) >= 2 * 3 and set(made) == {out}


def test_ingest_in_small_kalman_chunks_gives_the_same_channels(recording, ingested, tmp_path, monkeypatch):
    monkeypatch.setattr(cam, "CHUNK_TICKS", 1000)
    monkeypatch.setattr(kalman, "CHUNK_NODES", 1000)
    # the chunks do the one pass's arithmetic in its order: the same estimates, the same file
    assert ingest(recording, tmp_path).read_bytes() == ingested.read_bytes()
