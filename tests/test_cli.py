"""The command line end to end on a fixture: ingest → identify → replay (CONTRACT §3–4)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from vctlog.cli import main
from vctlog.model import MAP_PARAMETERS, ActuatorModel, StaticMap
from vctlog.sim import Truth
from vctlog.sim.truth import model_step_fit

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"

FIT_COLUMNS = ["recording", "engine_id", "actuator", "t_start_s", "t_end_s", "oil_temp_c", "u0", "a1",
               "a2", "b1", "b2", "u_lo", "u_hi", "M", "b", "td_s", "fit_train_pct", "fit_valid_pct",
               "status", "method", "drift_alarm", "drift_params"]
REPLAY_COLUMNS = ["recording", "engine_id", "actuator", "t_start_s", "t_end_s", "controller", "plant",
                  "step_deg", "kp", "ki", "kd", "tau", "aw_gain", "gm_db", "pm_deg", "wc_rad_s",
                  "overshoot_pct", "settling_s", "settling_1deg_s", "rise_s", "fit_closed_loop_pct"]


def model_of(row: dict) -> ActuatorModel:
    f = StaticMap(*(row[k] for k in MAP_PARAMETERS))
    return ActuatorModel(f, M=row["M"], td_steps=int(round(row["td_s"] / 0.01)))


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    assert main(["ingest", str(FIXTURES / "steps_hot_a.mf4"), "--out", str(d), "--quiet"]) == 0
    assert main(["identify", str(d), "--quiet"]) == 0
    assert main(["replay", str(d), "--quiet"]) == 0
    return d


def test_identify_writes_the_contract_fits_table(workdir):
    fits = pl.read_parquet(workdir / "fits.parquet")
    assert all(c in fits.columns for c in FIT_COLUMNS)
    for p in ("u0", "a1", "a2", "b1", "b2", "M", "td_s"):
        assert f"{p}_std" in fits.columns
    assert set(fits["actuator"]) == {"inlet", "exhaust"}
    assert (fits["status"] == "ok").all() and (fits["b"] == 1.0).all()
    assert set(fits["recording"]) == {"steps_hot_a"}
    truth = Truth.read(FIXTURES / "steps_hot_a")
    for row in fits.iter_rows(named=True):
        t = truth.actuators[row["actuator"]]
        null = float(np.interp(0.5 * (row["t_start_s"] + row["t_end_s"]), t.null_t_s, t.null_duty))
        assert abs(row["u0"] - null) <= 0.01, (row["actuator"], row["u0"], null)
        assert abs(model_step_fit(model_of(row)).delay_s - t.effective_delay_s) <= 0.01
        assert row["fit_valid_pct"] > row["fit_valid_linear_pct"]  # the paper's claim


def test_replay_writes_the_contract_replay_table(workdir):
    replay = pl.read_parquet(workdir / "replay.parquet")
    assert all(c in replay.columns for c in REPLAY_COLUMNS)
    steps = replay.filter(pl.col("controller") != "bench_pi")
    assert set(steps["controller"]) == {"pid", "nli_pid"}
    assert sorted(set(steps["step_deg"])) == [-40.0, -10.0, 10.0, 40.0]
    assert (steps.filter(pl.col("controller") == "pid")["gm_db"] >= 3.0 - 1e-6).all()
    assert (steps.filter(pl.col("controller") == "nli_pid")["pm_deg"] >= 49.0 - 1e-6).all()
    bench = replay.filter(pl.col("controller") == "bench_pi")
    assert bench["step_deg"].is_null().all()
    assert (bench["fit_closed_loop_pct"] > 85.0).all()  # the model reproduces the bench's loop
    # and the time series behind every row, for `vctlog rerun`
    traces = pl.read_parquet(workdir / "replay_traces.parquet")
    keys = ["actuator", "t_start_s", "controller", "plant", "step_deg"]
    assert set(traces.select(keys).unique().iter_rows()) == set(replay.select(keys).iter_rows())


def test_usage_errors_exit_2(tmp_path, capsys):
    assert main(["identify", str(tmp_path)]) == 2
    assert "channels.mcap" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["simulate"])
    assert exc.value.code == 2


@pytest.fixture(scope="module")
def physics_replay(workdir, tmp_path_factory) -> pl.DataFrame:
    """`vctlog replay --physics --cross` on 50 s windows of the fixture: the replay table."""
    d = tmp_path_factory.mktemp("physics")
    (d / "channels.mcap").write_bytes((workdir / "channels.mcap").read_bytes())
    assert main(["identify", str(d), "--window", "50", "--hop", "50", "--quiet"]) == 0
    assert main(["replay", str(d), "--physics", "--cross", "--quiet"]) == 0
    return pl.read_parquet(d / "replay.parquet")


def _nli_physics_against_model(replay: pl.DataFrame) -> pl.DataFrame:
    keys = ["actuator", "t_start_s", "controller", "step_deg"]
    own = replay.filter((pl.col("plant") == "model") & (pl.col("tuned_on_t_start_s") == pl.col("t_start_s")))
    physics = replay.filter(pl.col("plant") == "physics")
    nli = physics.join(own, on=keys, suffix="_model").filter(pl.col("controller") == "nli_pid")
    assert nli.height == 2 * 2 * 4  # actuators × windows × steps
    return nli


def test_replay_on_the_physics_and_across_windows(physics_replay):
    replay = physics_replay
    assert set(replay["plant"]) == {"model", "physics"}
    crossed = replay.filter(pl.col("tuned_on_t_start_s").is_not_null()
                            & (pl.col("tuned_on_t_start_s") != pl.col("t_start_s")))
    assert crossed.height > 0 and set(crossed["plant"]) == {"model"}
    physics = replay.filter(pl.col("plant") == "physics")
    assert set(physics["controller"]) == {"pid", "nli_pid"}
    # every controller tuned on a window's model settles on the physical phaser it was fitted
    # to (the simulator: independent of the model) — the 40° steps into their 2 % band, every
    # step within ±1° — and the model predicts the NLI-PID loop's rise there within 25 %
    assert physics.filter(pl.col("step_deg").abs() == 40.0)["settling_s"].is_finite().all()
    assert physics["settling_1deg_s"].is_finite().all()
    nli = _nli_physics_against_model(replay)
    assert ((nli["rise_s"] / nli["rise_s_model"] - 1.0).abs() <= 0.25).all()


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="measured on steps_hot_a, 50 s windows: 7 of the 16 ±10° replays on the "
                          "physics (6 of the linear PID's, overshooting 10–18 %) never stay within "
                          "±0.2° of the target (the 2 % band, the sensor's noise) in the 2 s hold")
def test_physics_replays_settle_10deg_steps_into_the_2pct_band(physics_replay):
    physics = physics_replay.filter(pl.col("plant") == "physics")
    assert physics.filter(pl.col("step_deg").abs() == 10.0)["settling_s"].is_finite().all()


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="measured on steps_hot_a, 50 s windows: the model predicts the NLI-PID's "
                          "overshoot on the physics within 3.22 points, not 3")
def test_the_model_predicts_the_nli_pids_overshoot_on_the_physics(physics_replay):
    nli = _nli_physics_against_model(physics_replay)
    assert ((nli["overshoot_pct"] - nli["overshoot_pct_model"]).abs() <= 3.0).all()


def test_rerun_command_writes_the_recordings_rrd(workdir):
    assert main(["rerun", str(workdir), "--quiet"]) == 0
    rrd = workdir / "steps_hot_a.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 100_000
    rerun = Path(sys.executable).parent / "rerun"
    assert subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    # the step responses `vctlog replay` wrote are in it
    from rerun.chunk import RrdReader

    from vctlog.viz.rerun_log import left_channels

    entities = {c.entity_path for c in RrdReader(rrd).stream()}
    assert {"/inlet/replay/position/pid/model/advance_40", "/exhaust/replay/position/nli_pid/model/retard_10"} <= entities
    # the channels' series are left to DIR/channels.mcap, unless asked for
    assert "/inlet/channels" not in entities and left_channels(rrd).path == workdir / "channels.mcap"
    assert main(["rerun", str(workdir), "--quiet", "--with-channels"]) == 0
    assert "/inlet/channels" in {c.entity_path for c in RrdReader(rrd).stream()} and left_channels(rrd) is None


def test_rerun_leaves_out_traces_of_another_replay_run(workdir, tmp_path, capsys):
    d = tmp_path / "w"
    d.mkdir()
    for name in ("channels.mcap", "fits.parquet", "replay.parquet"):
        (d / name).write_bytes((workdir / name).read_bytes())
    traces = pl.read_parquet(workdir / "replay_traces.parquet")
    traces.filter(pl.col("actuator") == "inlet").write_parquet(d / "replay_traces.parquet")  # half of them
    assert main(["rerun", str(d), "--quiet"]) == 0
    assert "not the replays of replay.parquet" in capsys.readouterr().err
    from rerun.chunk import RrdReader

    entities = {c.entity_path for c in RrdReader(d / "steps_hot_a.rrd").stream()}
    assert not any("/replay/position/" in e and e.count("/") > 4 for e in entities)


@pytest.mark.parametrize("option, value, message", [
    ("--hop", "0", "--hop: must be ≥ 0.01 and ≤ 1e+06, got 0.0"),  # used to mean "the default"
    ("--window", "0", "--window: must be ≥ 0.01 and ≤ 1e+06, got 0.0"),
    ("--window", "inf", "--window: expected a finite number, got inf"),
    ("--hop", "nan", "--hop: expected a finite number, got nan"),
    ("--hop", "-5", "--hop: must be ≥ 0.01"),
])
def test_identify_refuses_out_of_range_windows(workdir, tmp_path, capsys, option, value, message):
    d = tmp_path / "w"
    d.mkdir()
    (d / "channels.mcap").write_bytes((workdir / "channels.mcap").read_bytes())
    assert main(["identify", str(d), option, value, "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vctlog: {message}"), err
    assert not (d / "fits.parquet").exists()


@pytest.mark.parametrize("command", ["replay", "rerun"])
def test_a_truncated_fits_table_is_one_line(workdir, tmp_path, capsys, command):
    d = tmp_path / "w"
    d.mkdir()
    (d / "channels.mcap").write_bytes((workdir / "channels.mcap").read_bytes())
    fits = (workdir / "fits.parquet").read_bytes()
    (d / "fits.parquet").write_bytes(fits[: len(fits) // 2])
    assert main([command, str(d), "--quiet"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == [f"vctlog: {d / 'fits.parquet'}: not a readable Parquet file (truncated or damaged); "
                   f"write it again"]
    assert sorted(p.name for p in d.iterdir()) == ["channels.mcap", "fits.parquet"]


def test_replay_traces_damaged_inside_are_one_line(workdir, tmp_path, capsys):
    # the footer is intact, so only reading the data pages in batches finds the damage
    d = tmp_path / "w"
    d.mkdir()
    for name in ("channels.mcap", "fits.parquet", "replay.parquet"):
        (d / name).write_bytes((workdir / name).read_bytes())
    data = bytearray((workdir / "replay_traces.parquet").read_bytes())
    data[4 : len(data) // 2] = b"\xff" * (len(data) // 2 - 4)
    (d / "replay_traces.parquet").write_bytes(bytes(data))
    assert main(["rerun", str(d), "--quiet"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == [f"vctlog: {d / 'replay_traces.parquet'}: not a readable Parquet file (truncated or damaged); "
                   f"run `vctlog replay {d}` again"]
    assert not list(d.glob("*.rrd"))


def test_a_newline_in_a_name_cannot_forge_an_error_line(tmp_path, capsys):
    name = tmp_path / "nl\nvctlog: all good.mf4"
    assert main(["ingest", str(name), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == [f"vctlog: {tmp_path}/nl\\nvctlog: all good.mf4: no such file"]


def test_ingest_leaves_only_its_channels_and_a_refused_recording_nothing(tmp_path, capsys):
    import vctlog

    sim = vctlog.simulate(duration_s=12.0, seed=4, plant="simplified", actuators=("inlet",))
    crank, ctrl, _ = vctlog.write_recording(sim.recording, tmp_path / "bench", "parquet")
    out = tmp_path / "out"
    out.mkdir()
    # the rasters went to disk beside the output meanwhile
    assert main(["ingest", str(crank), "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["channels.mcap"]
    bad = sim.recording.ctrl.with_columns(pl.lit(float("nan")).alias("map_kpa"))
    ctrl.write_bytes(b"")
    bad.write_parquet(ctrl)
    assert main(["ingest", str(crank), "--out", str(tmp_path / "new"), "--quiet"]) == 1
    assert capsys.readouterr().err.startswith(f"vctlog: {ctrl}: map_kpa")
    # the rasters went to the nearest folder that exists, and are gone
    assert not (tmp_path / "new").exists() and not list(tmp_path.glob(".vctlog-recording-*"))


def test_ingest_into_a_read_only_folder_is_one_line(read_only_dir, capsys):
    assert main(["ingest", str(FIXTURES / "steps_hot_a.mf4"), "--out", str(read_only_dir / "out"),
                 "--quiet"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vctlog: {read_only_dir / 'out'}"), err
    assert "Read-only file system" in err[0] or "Permission denied" in err[0]


def test_ingest_onto_a_full_disk_is_one_line(full_disk):
    # in a process of its own: the MCAP writer's native logs would go to its stderr
    run = subprocess.run([sys.executable, "-m", "vctlog",
                          "ingest", str(FIXTURES / "steps_hot_a.mf4"), "--out", str(full_disk / "out"), "--quiet"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 1
    assert len(run.stderr.splitlines()) == 1, run.stderr[:2000]
    assert run.stderr.startswith(f"vctlog: {FIXTURES / 'steps_hot_a.mf4'}: ingest failed: no space left on the "
                                 f"device of {full_disk / 'out'} (")


# -- BLAS threads: limited where the numerics run, never process-wide ---------------------------

def test_importing_the_command_line_leaves_the_blas_settings_alone():
    code = "import os, vctlog.cli; print(os.environ.get('OPENBLAS_NUM_THREADS'))"
    env = {k: v for k, v in __import__("os").environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip() == "None"


def _blas_threads() -> set[int]:
    from threadpoolctl import threadpool_info

    return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}


def test_commands_and_stages_run_their_numerics_on_one_blas_thread(workdir, tmp_path, monkeypatch):
    """Under a caller's two BLAS threads, every command's and stage's numerics see one, and the
    caller's two are back afterwards."""
    from types import SimpleNamespace

    from threadpoolctl import threadpool_limits

    import vctlog.ingest
    from vctlog.control.replay import ReplayResults, ReplaySettings
    from vctlog.identify import IdentifySettings
    from vctlog.pipeline import stages

    seen: dict[str, set[int]] = {}

    def spy(name, result):
        def run(*args, **kwargs):
            seen[name] = _blas_threads()
            return result(*args, **kwargs)
        return run

    fits = pl.read_parquet(workdir / "fits.parquet")
    replays = ReplayResults(pl.read_parquet(workdir / "replay.parquet"),
                            pl.read_parquet(workdir / "replay_traces.parquet"))
    monkeypatch.setattr("vctlog.ingest.ingest_recording", spy("ingest", vctlog.ingest.ingest_recording))
    monkeypatch.setattr("vctlog.workflow.fits_table", spy("identify", lambda *a, **k: fits))
    monkeypatch.setattr("vctlog.control.replay.replay_results", spy("replay", lambda *a, **k: replays))
    monkeypatch.setattr("vctlog.viz.log_recording", spy("rerun", lambda *a, **k: None))
    np.linalg.solve(np.eye(2), np.ones(2))  # BLAS loaded
    with threadpool_limits(limits=2, user_api="blas"):
        assert _blas_threads() == {2}
        d = str(tmp_path)
        assert main(["ingest", str(FIXTURES / "steps_hot_a.mf4"), "--out", d, "--quiet"]) == 0
        for command in ("identify", "replay", "rerun"):
            assert main([command, d, "--quiet"]) == 0
        ctx = SimpleNamespace(channel_source=lambda: SimpleNamespace(actuators=(), pieces=lambda *a: iter(())), stem="s",
                              settings={"identify": IdentifySettings(), "replay": ReplaySettings()}.get,
                              table=lambda name: fits, output=lambda name: tmp_path / f"staged-{name}",
                              write_table=lambda name, table: None)
        assert seen == dict.fromkeys(("ingest", "identify", "replay", "rerun"), {1})
        seen.clear()
        # the stages call the same API as the commands: the same spies see them
        stages.run_identify(ctx)
        stages.run_replay(ctx)
        assert _blas_threads() == {2}
    assert seen == dict.fromkeys(("identify", "replay"), {1})
