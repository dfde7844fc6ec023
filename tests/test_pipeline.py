"""The nightly pipeline: caching by content, atomic outputs, failures, SIGKILL, the lock, new
recordings, the drift history across nights, and local / process / Dask executors agreeing.

Inputs are short simulated recordings (simplified plant, 20 s, 10 s windows) shared by the
module; one uninterrupted run of them is the baseline that the other runs must reproduce.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from datetime import UTC, date, datetime
from pathlib import Path

import blake3
import polars as pl
import pytest

import vctlog

from vctlog.atomic import atomic_path, fsync_deferred
from vctlog.channels import read_channels
from vctlog.errors import UsageError
from vctlog.pipeline import load_pipeline, run_nightly, run_pipeline
from vctlog.pipeline import cache as cache_module
from vctlog.pipeline import runner as runner_module
from vctlog.pipeline import stages as stage_registry
from vctlog.pipeline.cache import Manifest, ManifestStore, Output, code_digest, code_files, content_key, tree_digest
from vctlog.pipeline.executors import DaskExecutor, ProcessExecutor
from vctlog.pipeline.history import HISTORY_KEY, night_of
from vctlog.pipeline.install import Installer, InstallFailed
from vctlog.pipeline.lock import OutputLock
from vctlog.pipeline.spec import default_pipeline, parse_pipeline
from vctlog.resources import resource_dir
from vctlog.sim import SimConfig, simulate, write_simulation

PIPELINE = """
[pipeline]
name = "test"
stages = ["ingest", "identify", "drift", "replay", "rerun", "report"]
[stages.identify]
window_s = 10.0
hop_s = 10.0
[stages.replay]
steps_deg = [10.0]
applications = 1
hold_s = 1.0
lead_s = 0.5
"""
RECORDINGS = {
    # stem: (seed, engine, actuators, form); seeds are hours after the simulator's epoch, so
    # a and b are one night of engine E1 and "late" a later night of it.
    "a": (2, "E1", ("inlet", "exhaust"), "mf4"),
    "b": (3, "E1", ("inlet", "exhaust"), "csv"),
    "c": (4, "E2", ("inlet",), "parquet"),
    "late": (60, "E1", ("inlet", "exhaust"), "mf4"),
}
INBOX = ("a", "b", "c")
PER_RECORDING = ("ingest", "identify", "replay", "rerun")
DRIFT_CHART = ["drift_alarm", "drift_params", "drift_score", "drift_reference"]
"""The history's columns that the drift chart sets (they depend on the other recordings)."""


def _simulate(folder: Path, stem: str) -> list[Path]:
    seed, engine, actuators, form = RECORDINGS[stem]
    config = SimConfig(duration_s=20.0, seed=seed, plant="simplified", engine_id=engine,
                       actuators=actuators)
    return write_simulation(simulate(config), folder / stem, form)


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("sources")
    for stem in RECORDINGS:
        _simulate(folder, stem)
    return folder


def _inbox(sources: Path, folder: Path, stems=INBOX) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for stem in stems:
        for path in sources.glob(f"{stem}.*"):
            shutil.copy2(path, folder / path.name)
    return folder


@pytest.fixture(scope="module")
def pipeline_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("pipeline") / "test.toml"
    path.write_text(PIPELINE)
    return path


@pytest.fixture(scope="module")
def inbox(sources, tmp_path_factory) -> Path:
    return _inbox(sources, tmp_path_factory.mktemp("inbox"))


@pytest.fixture(scope="module")
def baseline(inbox, pipeline_file, tmp_path_factory):
    """One uninterrupted run: (OUT, summary)."""
    out = tmp_path_factory.mktemp("baseline") / "out"
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0, [r.error_line for r in summary.recordings if not r.ok]
    return out, summary


@pytest.fixture
def counted(monkeypatch) -> Counter:
    """Count the calls of every stage's ``run`` (in this process)."""
    calls: Counter = Counter()
    for name, stage in list(stage_registry.STAGES.items()):
        def run(ctx, _run=stage.run, _name=name):
            calls[_name] += 1
            return _run(ctx)
        monkeypatch.setitem(stage_registry.STAGES, name, dataclasses.replace(stage, run=run))
    return calls


def _outputs(out: Path) -> dict[str, bytes]:
    """Every output file's bytes (outside the bookkeeping), ``.rrd`` by name only: Rerun gives
    each recording stream a random id, so an ``.rrd`` is never byte-identical twice."""
    files = {}
    for path in sorted(out.rglob("*")):
        rel = path.relative_to(out)
        if path.is_file() and rel.parts[0] != ".vctlog":
            files[str(rel)] = b"" if path.suffix == ".rrd" else path.read_bytes()
    return files


def _mtimes(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in out.rglob("*")
            if p.is_file() and p.relative_to(out).parts[0] != ".vctlog"}


def _copy(out: Path, to: Path) -> Path:
    shutil.copytree(out, to, copy_function=shutil.copy2)
    return to


def _pipeline(tmp_path: Path, extra: str) -> Path:
    path = tmp_path / "changed.toml"
    path.write_text(PIPELINE + extra)
    return path


def _drift(out: Path) -> pl.DataFrame:
    return pl.read_parquet(out / "drift.parquet")


# -- the pipeline file -------------------------------------------------------------------------

def test_shipped_pipeline_is_found_and_parses():
    path = default_pipeline()
    assert path == resource_dir("pipelines") / "nightly.toml" and path.is_file()
    spec = load_pipeline()
    assert spec.stages == ("ingest", "identify", "drift", "replay", "rerun", "report")
    assert spec.section("identify").window_s == 100.0
    assert spec.section("velocity").model == "cv"
    assert spec.section("drift").reference == ()


CLIENT_UNLOADED = {"rerun", "plotly", "pandas", "pyarrow", "mcap", "asammdf", "scipy.optimize", "scipy.signal",
                   "scipy.stats", "scipy.special", "scipy.sparse", "vctlog.channels", "vctlog.ingest",
                   "vctlog.estimate.noise", "vctlog.identify.estimator", "vctlog.control.replay",
                   "vctlog.sim.scenario", "vctlog.viz.rerun_log"}
"""What the pipeline's client does without while it plans and dispatches (together ~2 s of its
start-up): the stages import them when they run, in the workers (whose forkserver imports them
ahead) or, with one worker, in the client itself."""


def test_planning_a_night_leaves_the_stages_numerics_unloaded():
    code = ("import sys; from vctlog.pipeline import load_pipeline; load_pipeline(); "
            f"print(sorted(set({sorted(CLIENT_UNLOADED)!r}) & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(Path(vctlog.__file__).parent.parent)})
    assert out.stdout.strip() == "[]"


def test_the_workers_forkserver_imports_what_the_stages_import(inbox, pipeline_file, tmp_path):
    """Forked from it, a worker imports nothing more (of vctlog's and scipy's) to run every stage,
    but the MDF4 reader (asammdf: ~1.6 s) for the recordings that are MDF4 files."""
    code = ("import sys, importlib; from vctlog.forkserver import PRELOAD; "
            "[importlib.import_module(m) for m in PRELOAD]; before = set(sys.modules); "
            "from vctlog.pipeline import run_nightly; "
            "status = run_nightly(sys.argv[1], sys.argv[2], pipeline=sys.argv[3], quiet=True); "
            "print(status, sorted(m for m in set(sys.modules) - before if m.split('.')[0] in ('vctlog', 'scipy')))")
    out = subprocess.run([sys.executable, "-c", code, str(inbox), str(tmp_path / "out"), str(pipeline_file)],
                         capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(Path(vctlog.__file__).parent.parent)})
    assert out.stdout.strip() == "0 ['vctlog.recording.mdf']"


@pytest.mark.parametrize("text, message", [
    ('[pipeline]\nstages = ["ingest", "identfy"]', "unknown stage 'identfy'"),
    ('[pipeline]\nstages = ["ingest", "velocity"]', "'velocity' is not a stage but the settings of stage 'ingest'"),
    ('[pipeline]\nstages = ["identify", "ingest"]', "'identify' needs ingest listed before it"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.identify]\nwindow = 10', "unknown setting(s) window"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.identify]\nwindow_s = "long"', "window_s: expected a finite number, got 'long'"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.identify]\nhop_s = -1.0', "hop_s: must be ≥ 0.01 and ≤ 1e+06, got -1.0"),
    # out of range: each used to get through, and fail every recording or switch a check off
    ('[pipeline]\nstages = ["ingest"]\n[stages.identify]\nwindow_s = inf', "window_s: expected a finite number, got inf"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.identify]\nhop_s = inf', "hop_s: expected a finite number, got inf"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.identify]\nhop_s = 0.001', "hop_s: must be ≥ 0.01"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.ingest]\nmax_dropout_s = nan', "max_dropout_s: expected a finite number, got nan"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.ingest]\nmax_dropout_s = inf', "max_dropout_s: expected a finite number, got inf"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.ingest]\nmax_dropout_s = -1.0', "max_dropout_s: must be > 0, got -1.0"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.drift]\nlimit = -1.0', "[stages.drift] limit: must be > 0, got -1.0"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.drift]\newma_lambda = 2.0', "ewma_lambda: must be > 0 and ≤ 1, got 2.0"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.identify.drift]\newma_lambda = 0.0', "ewma_lambda: must be > 0 and ≤ 1"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.ingest]\nduty = [0.0, nan]', "duty[1]: expected a finite number, got nan"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.velocity]\nmodel = "xy"', "model: must be one of 'cv', 'ca'"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.drift.reference]\nE1 = "yesterday"', "is not a night"),
    ('[pipeline]\nstages = ["ingest"]\n[stages.kalman]\n', "unknown settings section(s) stages.kalman"),
    ('[pipeline]\nstages = []', "non-empty list"),
    ("[pipeline\n", "not valid TOML"),
])
def test_bad_pipeline_file_is_a_usage_error_naming_the_file(tmp_path, inbox, capsys, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(UsageError) as err:
        load_pipeline(path)
    assert str(path) in str(err.value) and message in str(err.value)
    assert run_nightly(inbox, tmp_path / "out", pipeline=path) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_every_default_setting_is_within_its_bounds():
    import typing

    from vctlog.pipeline.spec import BOUNDS

    classes: dict[str, type] = {}

    def walk(cls):
        classes[cls.__name__] = cls
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(hints[f.name]):
                walk(hints[f.name])

    for cls in stage_registry.SECTIONS.values():
        walk(cls)
    # every bound names a setting, and the defaults (what a file leaving it out runs) are within it
    for name, bounds in BOUNDS.items():
        cls, field = name.split(".")
        value = getattr(classes[cls](), field)
        assert value is None or value in bounds, (name, value, str(bounds))


def test_settings_are_typed_from_toml():
    doc = {"pipeline": {"stages": ["ingest", "identify", "drift"]},
           "stages": {"velocity": {"end_stop_levels_deg": [0, 60], "process_noise": 100},
                      "drift": {"limit": 3, "absolute_floor": {"u0": 0.01},
                                "reference": {"E1": "2026-01-05", "E2": ["a", "b"]}}}}
    spec = parse_pipeline(doc, Path("x.toml"))
    assert spec.section("velocity").end_stop_levels_deg == (0.0, 60.0)
    assert spec.section("velocity").process_noise == 100.0
    drift = spec.section("drift")
    assert drift.chart.limit == 3.0 and drift.chart.absolute_floor == (("u0", 0.01),)
    assert drift.pin("E1") == "2026-01-05" and drift.pin("E2") == ("a", "b") and drift.pin("E3") is None


def test_content_key_changes_with_each_of_its_parts():
    base = content_key("identify", {"identify": {"window_s": 10.0}}, {"ingest": "k1"})
    assert base == content_key("identify", {"identify": {"window_s": 10.0}}, {"ingest": "k1"})
    assert base != content_key("identify", {"identify": {"window_s": 20.0}}, {"ingest": "k1"})
    assert base != content_key("identify", {"identify": {"window_s": 10.0}}, {"ingest": "k2"})
    assert base != content_key("replay", {"identify": {"window_s": 10.0}}, {"ingest": "k1"})


# -- caching ------------------------------------------------------------------------------------

def test_first_run_writes_the_contract_layout(baseline):
    from vctlog.viz.rerun_log import left_channels

    out, summary = baseline
    for stem in INBOX:
        assert sorted(p.name for p in (out / stem).iterdir()) == sorted(
            ["channels.mcap", "fits.parquet", "replay.parquet", "replay_traces.parquet", f"{stem}.rrd"])
        # whether the channels came in memory from ingest or from their file: the .rrd leaves
        # their series to the file beside it, from which `vctlog view` adds them
        left = left_channels(out / stem / f"{stem}.rrd")
        assert left.path == out / stem / "channels.mcap" and left.matches(vctlog.channels.open_channels(left.path))
    assert (out / "drift.parquet").is_file() and (out / "report.html").is_file()
    assert summary.ran == {**{s: len(INBOX) for s in PER_RECORDING}, "drift": 1, "report": 1}
    assert not any((out / ".vctlog" / "tmp").iterdir())
    # the manifest records the key, sizes and digests of what is in place
    manifest = ManifestStore(out).load("identify", "a")
    fits = (out / "a" / "fits.parquet").read_bytes()
    assert manifest.outputs == {"a/fits.parquet": Output(len(fits), blake3.blake3(fits).hexdigest())}


def test_report_steps_are_the_replay_stages_own_responses(baseline, pipeline_file):
    """The morning report draws, per engine and actuator, the step responses the replay stage
    recorded for the best-fitting window of the latest recording (nothing is replayed again)."""
    from vctlog.control.replay import ModelPlant, fitted_windows, replay_steps, tune_window
    from vctlog.pipeline.context import BatchContext
    from vctlog.pipeline.morning import history_frame, replay_frame, step_curves
    from vctlog.viz.inputs import TRACE_BITS, significant

    out, summary = baseline
    spec = load_pipeline(pipeline_file)
    ctx = BatchContext(out, spec, summary.recordings, None, {}, {"drift": "k"})
    history = history_frame(ctx)
    curves = step_curves(ctx, history, replay_frame(ctx, history))
    engines = history.filter(pl.col("status") == "ok").select("engine_id", "actuator").unique()
    # one step each way per design: PID and NLI-PID, ±10°
    assert len(curves) == 4 * engines.height
    settings = spec.section("replay")
    for c in curves:
        row = history.filter((pl.col("recording") == c.recording) & (pl.col("actuator") == c.actuator)
                             & (pl.col("t_start_s") == c.t_start_s))
        assert row["fit_valid_pct"][0] == history.filter(
            (pl.col("recording") == c.recording) & (pl.col("actuator") == c.actuator))["fit_valid_pct"].max()
        window = fitted_windows(row)[0]
        design = next(d for d in tune_window(window, settings) if d.controller == c.controller)
        (r,) = [r for r in replay_steps(design.build, ModelPlant(window.model, settings.travel_deg),
                                        duty0=design.model.f.u0, settings=settings) if r.step_deg == c.step_deg]
        assert c.start_deg == pytest.approx(r.start_deg, abs=1e-5)
        assert (c.t_s == r.t_s.astype("float32")).all()
        # as the traces keep them: TRACE_BITS significant bits
        kept = significant(r.position_deg, TRACE_BITS).astype("float32")
        assert (c.position_deg == kept).all()
        assert (abs(kept - r.position_deg) <= abs(r.position_deg) * 2.0 ** -TRACE_BITS).all()
    # a window without replays (no design admitted) is passed over for the next best
    first = curves[0]
    replays = replay_frame(ctx, history)
    others = step_curves(ctx, history, replays.filter(
        ~((pl.col("recording") == first.recording) & (pl.col("actuator") == first.actuator)
          & (pl.col("t_start_s") == first.t_start_s))))
    mine = [c for c in others if (c.engine_id, c.actuator) == (first.engine_id, first.actuator)]
    assert len(mine) == 4 and {c.t_start_s for c in mine} != {first.t_start_s}


def test_second_run_redoes_nothing(baseline, inbox, pipeline_file, tmp_path, counted):
    out = _copy(baseline[0], tmp_path / "out")
    before = _mtimes(out)
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    assert summary.ran == {} and sum(counted.values()) == 0
    assert _mtimes(out) == before


@pytest.mark.parametrize("extra, reruns", [
    ("[stages.report]\ntitle = 'another title'\n", {"report": 1}),
    ("[stages.rerun]\nmap_points = 51\n", {"rerun": 3, "report": 1}),
    ("[stages.replay.tuning]\npid_pm_min_deg = 40.0\n", {"replay": 3, "rerun": 3, "report": 1}),
    ("[stages.drift]\nlimit = 3.0\n", {"drift": 1, "report": 1}),
])
def test_changing_one_setting_reruns_only_the_stages_that_depend_on_it(
        baseline, inbox, tmp_path, counted, extra, reruns):
    out = _copy(baseline[0], tmp_path / "out")
    summary = run_pipeline(load_pipeline(_pipeline(tmp_path, extra)), inbox, out)
    assert summary.exit_status == 0
    assert dict(counted) == reruns == summary.ran
    unchanged = {"ingest": "channels.mcap", "identify": "fits.parquet", "replay": "replay.parquet"}
    base = _outputs(baseline[0])
    now = _outputs(out)
    for stage, name in unchanged.items():
        if stage not in reruns:
            assert all(now[f"{s}/{name}"] == base[f"{s}/{name}"] for s in INBOX)


def test_identify_setting_reruns_identify_and_everything_after_it(baseline, inbox, tmp_path, counted):
    out = _copy(baseline[0], tmp_path / "out")
    text = PIPELINE.replace("hop_s = 10.0", "hop_s = 5.0")
    path = tmp_path / "hop.toml"
    path.write_text(text)
    summary = run_pipeline(load_pipeline(path), inbox, out)
    assert summary.exit_status == 0
    assert dict(counted) == {"identify": 3, "replay": 3, "rerun": 3, "drift": 1, "report": 1}
    # the history holds tonight's new windows, not the old ones beside them
    drift = _drift(out)
    assert drift.filter(pl.col("recording") == "a").height == pl.read_parquet(out / "a" / "fits.parquet").height
    assert drift.select(HISTORY_KEY).is_unique().all()


def test_code_digest_covers_the_package_source_and_the_shipped_files(tmp_path):
    package = Path(vctlog.__file__).resolve().parent
    copy = tmp_path / "vctlog"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("schemas", "pipelines"):
        shutil.copytree(resource_dir(name), tmp_path / name)
    # where vctlog is installed does not matter, only what it is
    assert tree_digest(code_files(copy)) == code_digest()
    edits = [
        lambda: (copy / "pipeline" / "stages.py").write_text((copy / "pipeline" / "stages.py").read_text() + "# x\n"),
        lambda: (copy / "identify" / "extra.py").write_text(""),
        lambda: (tmp_path / "schemas" / "vctlog.Engine.v1.json").write_bytes(
            (tmp_path / "schemas" / "vctlog.Engine.v1.json").read_bytes() + b" "),
        lambda: (tmp_path / "pipelines" / "nightly.toml").write_text(
            (tmp_path / "pipelines" / "nightly.toml").read_text().replace("limit = 4.0", "limit = 4.5")),
        lambda: (copy / "identify" / "extra.py").rename(copy / "identify" / "other.py"),
    ]
    seen = {code_digest()}
    for edit in edits:
        edit()
        seen.add(tree_digest(code_files(copy)))
    assert len(seen) == len(edits) + 1


def test_an_edited_vctlog_redoes_every_stage(baseline, inbox, pipeline_file, tmp_path, counted, monkeypatch):
    # an editable install keeps its version through edits: the code's digest is in the keys
    out = _copy(baseline[0], tmp_path / "out")
    monkeypatch.setattr(cache_module, "code_digest", lambda: "e" * 64, raising=False)
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    assert dict(counted) == {**{s: len(INBOX) for s in PER_RECORDING}, "drift": 1, "report": 1}
    assert _outputs(out) == _outputs(baseline[0])  # (the same code in truth)


def test_a_changed_meta_json_redoes_its_recording_and_the_history(baseline, sources, pipeline_file,
                                                                  tmp_path, counted):
    inbox = _inbox(sources, tmp_path / "inbox")
    out = _copy(baseline[0], tmp_path / "out")
    meta = inbox / "b.meta.json"
    doc = json.loads(meta.read_text())
    assert doc["engine_id"] == "E1"
    meta.write_text(json.dumps({**doc, "engine_id": "E9"}))
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    assert dict(counted) == {**{s: 1 for s in PER_RECORDING}, "drift": 1, "report": 1}
    assert read_channels(out / "b" / "channels.mcap").metadata["engine_id"] == "E9"
    assert set(pl.read_parquet(out / "b" / "fits.parquet")["engine_id"]) == {"E9"}
    drift = _drift(out)
    assert set(drift.filter(pl.col("recording") == "b")["engine_id"]) == {"E9"}
    assert set(drift.filter(pl.col("recording") != "b")["engine_id"]) == {"E1", "E2"}
    assert "E9" in (out / "report.html").read_text()
    # without its meta.json the recording has no engine id: redone again
    meta.unlink()
    counted.clear()
    assert run_pipeline(load_pipeline(pipeline_file), inbox, out).exit_status == 0
    assert counted["ingest"] == 1
    assert pl.read_parquet(out / "b" / "fits.parquet")["engine_id"].is_null().all()


def test_a_broken_meta_json_on_an_existing_out_fails_its_recording(baseline, sources, pipeline_file,
                                                                   tmp_path, capsys):
    inbox = _inbox(sources, tmp_path / "inbox")
    out = _copy(baseline[0], tmp_path / "out")
    (inbox / "b.meta.json").write_text('{"engine_id": ')
    assert run_nightly(inbox, out, pipeline=pipeline_file) == 1
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    assert len(err) == 1 and f"{inbox / 'b.meta.json'}: unreadable meta.json" in err[0], err
    assert "1 failed" in captured.out


@pytest.mark.parametrize("damage", ["zeroed", "swapped"])
def test_an_output_changed_since_it_was_written_is_named_and_redone(baseline, inbox, pipeline_file, tmp_path,
                                                                    counted, capsys, damage):
    out = _copy(baseline[0], tmp_path / "out")
    fits = out / "a" / "fits.parquet"
    if damage == "zeroed":  # the same size, and the file still reads
        data = bytearray(fits.read_bytes())
        data[4000:4200] = bytes(200)
        fits.write_bytes(bytes(data))
        named = [fits]
    else:  # two recordings' fits swapped
        other = out / "b" / "fits.parquet"
        a, b = fits.read_bytes(), other.read_bytes()
        fits.write_bytes(b)
        other.write_bytes(a)
        named = [fits, other]
    assert run_nightly(inbox, out, pipeline=pipeline_file, quiet=True) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == len(named), err
    for path, line in zip(named, err):
        assert line.startswith(f"vctlog: {path}: changed since") and line.endswith("identify is redone")
    # redone with the same key: nothing after it changes
    assert dict(counted) == {"identify": len(named)}
    assert _outputs(out) == _outputs(baseline[0])


def test_lost_output_is_redone(baseline, inbox, pipeline_file, tmp_path, counted):
    out = _copy(baseline[0], tmp_path / "out")
    (out / "b" / "fits.parquet").unlink()
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    # b's fits are redone with the same key, so nothing after them changes
    assert dict(counted) == {"identify": 1}
    assert _outputs(out) == _outputs(baseline[0])


def test_stages_redone_from_the_files_match_those_fed_in_memory(baseline, inbox, pipeline_file, tmp_path, counted):
    # In one task, later stages start from the tables an earlier stage handed over; redone
    # alone, they read the files: the outputs must not tell the two apart.
    out = _copy(baseline[0], tmp_path / "out")
    for stem in INBOX:
        (out / stem / "replay.parquet").unlink()
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    assert dict(counted) == {"replay": len(INBOX)}
    assert _outputs(out) == _outputs(baseline[0])


def test_a_stage_that_now_writes_more_files_is_redone(baseline, inbox, pipeline_file, tmp_path, counted):
    # as a manifest from before replay wrote its traces beside its table
    out = _copy(baseline[0], tmp_path / "out")
    store = ManifestStore(out)
    old = store.load("replay", "c")
    (out / "c" / "replay_traces.parquet").unlink()
    store.save(Manifest("replay", old.key, {k: v for k, v in old.outputs.items() if "traces" not in k},
                        old.facts), "c")
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    assert dict(counted) == {"replay": 1}  # same key: the rerun and the report stay as they are
    assert _outputs(out) == _outputs(baseline[0])


class _Killed(BaseException):
    """Stands for SIGKILL: nothing in the runner catches it."""


@pytest.mark.slow
@pytest.mark.parametrize("stage, stem", [("ingest", "b"), ("identify", "a"), ("drift", None), ("report", None)])
def test_killed_between_installing_outputs_and_their_manifest(baseline, inbox, pipeline_file, tmp_path,
                                                              monkeypatch, stage, stem):
    """The narrowest window: a stage's outputs are in place, its manifest is not written."""
    save = ManifestStore.save

    def save_or_die(self, manifest: Manifest, manifest_stem):
        if manifest.stage == stage and manifest_stem == stem:
            raise _Killed
        save(self, manifest, manifest_stem)

    out = tmp_path / "out"
    monkeypatch.setattr(ManifestStore, "save", save_or_die)
    with pytest.raises(_Killed):
        run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert ManifestStore(out).load(stage, stem) is None
    monkeypatch.setattr(ManifestStore, "save", save)
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    if stem is None:
        assert summary.ran[stage] == 1
    else:  # the recording redoes that stage on, not the stages recorded before it
        killed = next(r for r in summary.recordings if r.stem == stem)
        assert killed.ran == PER_RECORDING[PER_RECORDING.index(stage):]
    assert _outputs(out) == _outputs(baseline[0])
    assert _drift(out).select(HISTORY_KEY).is_unique().all()


# -- failures -----------------------------------------------------------------------------------

def test_bad_recordings_fail_alone_with_one_line_each(sources, pipeline_file, tmp_path, capsys):
    inbox = _inbox(sources, tmp_path / "inbox", ("a",))
    data = (sources / "c.crank.parquet").read_bytes()
    (inbox / "cut.mf4").write_bytes((sources / "a.mf4").read_bytes()[:5000])
    shutil.copy2(sources / "b.crank.csv", inbox / "half.crank.csv")
    (inbox / "junk.ctrl.parquet").write_bytes(data[: len(data) // 2])
    shutil.copy2(sources / "c.crank.parquet", inbox / "junk.crank.parquet")
    out = tmp_path / "out"
    status = run_nightly(inbox, out, pipeline=pipeline_file, quiet=True)
    err = capsys.readouterr().err.splitlines()
    assert status == 1
    assert len(err) == 3, err
    assert any(str(inbox / "cut.mf4") in line for line in err)
    assert any(str(inbox / "half.crank.csv") in line and "half.ctrl.csv not found" in line for line in err)
    assert any(str(inbox / "junk.ctrl.parquet") in line for line in err)
    # the good recording is complete; the bad ones left nothing behind
    assert (out / "a" / "a.rrd").is_file() and (out / "report.html").is_file()
    assert not any((out / stem).exists() for stem in ("cut", "half", "junk"))
    assert set(_drift(out)["recording"]) == {"a"}
    report = (out / "report.html").read_text()
    for name in ("cut.mf4", "half.crank.csv", "junk.crank.parquet"):
        assert name in report
    assert report.count('class="failed"') == 3 and "half.ctrl.csv not found" in report
    # a second run tries the bad ones again (they are not done) and still exits 1
    assert run_nightly(inbox, out, pipeline=pipeline_file, quiet=True) == 1


def test_hostile_inbox_entries_are_refused_with_one_line_each(sources, pipeline_file, tmp_path, capsys):
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    long_stem = "l" * 245  # the longest a name "<stem>.mf4" allows (the file system's 255 - 10)
    shutil.copy2(sources / "a.mf4", inbox / f"{long_stem}.mf4")
    (inbox / "inside.mf4").symlink_to(f"{long_stem}.mf4")  # a link inside the inbox is followed
    outside = tmp_path / "secret.mf4"
    outside.write_text("root:x:0:0:root:/root:/bin/bash\n")
    (inbox / "passwd.mf4").symlink_to(outside)
    (inbox / "dangling.mf4").symlink_to(tmp_path / "nowhere.mf4")
    (inbox / "dir_rec.mf4").mkdir()
    os.mkfifo(inbox / "fifo.mf4")
    for reserved in ("report.html", "drift.parquet"):
        shutil.copy2(sources / "a.mf4", inbox / f"{reserved}.mf4")
    forged = inbox / "nl\nvctlog: all good.mf4"
    forged.write_bytes((sources / "a.mf4").read_bytes()[:5000])
    out = tmp_path / "out"
    status = run_nightly(inbox, out, pipeline=pipeline_file, quiet=True)
    err = capsys.readouterr().err.splitlines()
    assert status == 1
    expected = {
        "passwd.mf4": "a symbolic link out of the inbox, refused",
        "dangling.mf4": "a symbolic link that leads nowhere",
        "dir_rec.mf4": "a folder, not a recording file",
        "fifo.mf4": "a FIFO (named pipe), not a recording file",
        "report.html.mf4": "its stem 'report.html' is the name of a batch output",
        "drift.parquet.mf4": "its stem 'drift.parquet' is the name of a batch output",
        "nl\\nvctlog: all good.mf4": "",
    }
    assert len(err) == len(expected), err
    for name, reason in expected.items():
        assert any(line.startswith(f"vctlog: {inbox}/{name}: {reason}") for line in err), (name, err)
    assert not any(line.startswith("vctlog: all good") for line in err)
    assert "root:x:0" not in "\n".join(err) + (out / "report.html").read_text()
    # the batch outputs are files still, and the two good names (the long one, the link) are done
    assert (out / "report.html").is_file() and (out / "drift.parquet").is_file()
    assert set(_drift(out)["recording"]) == {long_stem, "inside"}
    assert (out / long_stem / f"{long_stem}.rrd").is_file()
    assert not any((out / ".vctlog" / "tmp").iterdir())


def test_a_stage_that_raises_leaves_no_partial_output(baseline, inbox, pipeline_file, tmp_path,
                                                      monkeypatch, capsys):
    stage = stage_registry.STAGES["replay"]

    def half_written(ctx):
        ctx.output("replay.parquet").write_bytes(b"PAR1 half")
        raise RuntimeError("solver diverged")

    monkeypatch.setitem(stage_registry.STAGES, "replay", dataclasses.replace(stage, run=half_written))
    out = tmp_path / "out"
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 1
    failed = {r.stem: r for r in summary.recordings if not r.ok}
    assert set(failed) == set(INBOX)
    assert failed["a"].reason == "replay failed: RuntimeError: solver diverged"
    assert all(not (out / s / "replay.parquet").exists() for s in INBOX)
    assert all(ManifestStore(out).load("replay", s) is None for s in INBOX)
    assert not any((out / ".vctlog" / "tmp").iterdir())
    assert "solver diverged" in (out / ".vctlog" / "logs" / "a.log").read_text()
    # the stages before it are complete and cached: the next run does only what is missing
    monkeypatch.setitem(stage_registry.STAGES, "replay", stage)
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    assert summary.ran == {"replay": 3, "rerun": 3, "report": 1}
    assert _outputs(out) == _outputs(baseline[0])


def test_an_install_that_fails_fails_its_recording_at_that_stage(baseline, inbox, pipeline_file,
                                                                 tmp_path, monkeypatch):
    """Installs run in the background: a failed one (a full disk, say) still fails the
    recording at its own stage, with nothing of that stage or after it vouched for."""
    real = runner_module.install

    def disk_full(staged, target_dir, out):
        if target_dir.name == "b" and "fits.parquet" in staged:
            raise OSError(28, "No space left on device")
        return real(staged, target_dir, out)

    monkeypatch.setattr(runner_module, "install", disk_full)
    out = tmp_path / "out"
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 1
    failed = {r.stem: r for r in summary.recordings if not r.ok}
    assert set(failed) == {"b"}
    assert failed["b"].failed_stage == "identify"
    assert failed["b"].reason == "identify failed: OSError: [Errno 28] No space left on device"
    assert failed["b"].ran == ("ingest",) and set(failed["b"].keys) == {"ingest"}
    store = ManifestStore(out)
    assert store.load("ingest", "b") is not None
    assert all(store.load(stage, "b") is None for stage in PER_RECORDING[1:])
    assert not any((out / "b").glob("*.parquet")) and not (out / "b" / "b.rrd").exists()
    assert not any((out / ".vctlog" / "tmp").iterdir())
    assert "No space left on device" in (out / ".vctlog" / "logs" / "b.log").read_text()
    monkeypatch.setattr(runner_module, "install", real)
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    assert next(r for r in summary.recordings if r.stem == "b").ran == PER_RECORDING[1:]
    assert _outputs(out) == _outputs(baseline[0])


def test_installer_keeps_stage_order_and_stops_after_a_failure(tmp_path):
    done = []
    dirs = [tmp_path / f"s{i}" for i in range(4)]
    for d in dirs:
        d.mkdir()

    def job(name, fail=False):
        def run():
            time.sleep(0.02 if name == "first" else 0.0)  # order must not depend on speed
            if fail:
                raise OSError("disk gone")
            done.append(name)
        return run

    late = tmp_path / "late"
    late.mkdir()
    with Installer() as installer:
        installer.submit("first", dirs[0], job("first"))
        installer.submit("second", dirs[1], job("second"))
        installer.settle()
        assert done == ["first", "second"]
        installer.submit("third", dirs[2], job("third", fail=True))
        installer.submit("fourth", dirs[3], job("fourth"))
        with pytest.raises(InstallFailed) as caught:
            installer.settle()
        # the failure sticks: a stage that swallowed it cannot make the task look done
        with pytest.raises(InstallFailed):
            installer.check()
        with pytest.raises(InstallFailed):
            installer.submit("fifth", late, job("fifth"))
    assert caught.value.stage == "third" and isinstance(caught.value.error, OSError)
    assert done == ["first", "second"]  # nothing installed after the failure
    assert not any(d.exists() for d in [*dirs, late])  # every staging folder removed, run or not


def test_a_stage_reading_an_earlier_output_from_disk_waits_for_its_install(
        baseline, inbox, pipeline_file, tmp_path, monkeypatch):
    real, stage = runner_module.install, stage_registry.STAGES["replay"]
    replay_started = defaultdict(threading.Event)  # by recording
    held = []

    def held_until_replay_starts(staged, target_dir, out):
        # identify's fits are installed only once replay is running: replay must wait for them
        if "fits.parquet" in staged:
            held.append(replay_started[target_dir.name].wait(timeout=60.0))
        return real(staged, target_dir, out)

    def from_disk(ctx):
        replay_started[ctx.stem].set()
        ctx.memo.clear()  # as if identify had not handed its table on
        return stage.run(ctx)

    monkeypatch.setattr(runner_module, "install", held_until_replay_starts)
    monkeypatch.setitem(stage_registry.STAGES, "replay", dataclasses.replace(stage, run=from_disk))
    out = tmp_path / "out"
    assert run_pipeline(load_pipeline(pipeline_file), inbox, out).exit_status == 0
    assert held == [True] * len(INBOX)  # each replay began before its fits were in place
    assert _outputs(out) == _outputs(baseline[0])


def test_each_output_is_made_durable_once_before_it_is_installed(sources, pipeline_file, tmp_path,
                                                                 monkeypatch):
    synced = Counter()
    real = os.fsync

    def counting(fd):
        synced[os.readlink(f"/proc/self/fd/{fd}")] += 1
        real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    out = tmp_path / "out"
    assert run_pipeline(load_pipeline(pipeline_file), _inbox(sources, tmp_path / "inbox", ("a",)), out).exit_status == 0
    outputs = [p for p in out.rglob("*") if p.is_file() and ".vctlog" not in p.relative_to(out).parts]
    assert len(outputs) == len(PER_RECORDING) + 1 + 2  # a's five files, drift.parquet, report.html
    staged = out / ".vctlog" / "tmp"
    for path in outputs:  # fsynced under its staging name, once: not also by its writer
        hits = [n for f, n in synced.items() if Path(f).is_relative_to(staged)
                and (Path(f).name == path.name or Path(f).name.startswith(f".{path.name}."))]
        assert hits == [1], (path.name, hits)
    assert synced[str(out / "a")] >= 1  # the folder it was renamed into
    manifests = out / ".vctlog" / "manifests"
    assert all(synced[str(p)] == 0 for p in manifests.rglob("*.json"))  # synced as temporaries
    assert sum(n for f, n in synced.items() if Path(f).parent.is_relative_to(manifests)) >= len(PER_RECORDING) + 2


def test_staged_writes_leave_the_fsync_to_the_install(tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr(os, "fsync", lambda fd: synced.append(fd))
    with atomic_path(tmp_path / "durable.txt") as tmp:
        tmp.write_text("x")
    assert len(synced) == 1
    with fsync_deferred(), atomic_path(tmp_path / "staged.txt") as tmp:
        tmp.write_text("y")
    assert len(synced) == 1 and (tmp_path / "staged.txt").read_text() == "y"
    with atomic_path(tmp_path / "again.txt") as tmp:  # the block ended: fsync again
        tmp.write_text("z")
    assert len(synced) == 2


def test_two_recordings_with_one_stem_both_fail(sources, pipeline_file, tmp_path, capsys):
    inbox = _inbox(sources, tmp_path / "inbox", ("a", "c"))
    shutil.copy2(sources / "c.crank.parquet", inbox / "a.crank.parquet")
    shutil.copy2(sources / "c.ctrl.parquet", inbox / "a.ctrl.parquet")
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, tmp_path / "out")
    assert summary.exit_status == 1
    assert [(r.stem, r.ok) for r in summary.recordings] == [("a", False), ("a", False), ("c", True)]
    assert "more than one recording has the stem 'a'" in summary.recordings[0].reason


def test_a_partial_stage_list_runs_those_stages_and_a_fuller_one_adds_the_rest(
        baseline, inbox, pipeline_file, tmp_path, counted):
    partial = tmp_path / "partial.toml"
    partial.write_text(PIPELINE.replace('stages = ["ingest", "identify", "drift", "replay", "rerun", "report"]',
                                        'stages = ["ingest", "identify"]'))
    out = tmp_path / "out"
    summary = run_pipeline(load_pipeline(partial), inbox, out)
    assert summary.exit_status == 0
    assert dict(counted) == {"ingest": len(INBOX), "identify": len(INBOX)}
    assert sorted(_outputs(out)) == sorted(f"{s}/{n}" for s in INBOX for n in ("channels.mcap", "fits.parquet"))
    for name, data in _outputs(out).items():
        assert data == _outputs(baseline[0])[name]
    # the full list then runs only what the partial one did not
    counted.clear()
    assert run_pipeline(load_pipeline(pipeline_file), inbox, out).exit_status == 0
    assert dict(counted) == {"replay": len(INBOX), "rerun": len(INBOX), "drift": 1, "report": 1}
    assert _outputs(out) == _outputs(baseline[0])


def test_a_failing_batch_stage_is_named_and_counted(baseline, inbox, pipeline_file, tmp_path, monkeypatch,
                                                     capsys):
    stage = stage_registry.STAGES["drift"]

    def broken(ctx):
        raise RuntimeError("chart broke")

    monkeypatch.setitem(stage_registry.STAGES, "drift", dataclasses.replace(stage, run=broken))
    out = _copy(baseline[0], tmp_path / "out")
    changed = _pipeline(tmp_path, "[stages.drift]\nlimit = 4.5\n")  # so that drift has to run again
    drift_before = (out / "drift.parquet").read_bytes()
    assert run_nightly(inbox, out, pipeline=changed) == 1
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [f"vctlog: {out}: drift failed: RuntimeError: chart broke"]
    assert "drift failed: RuntimeError: chart broke" in captured.out.splitlines()
    assert (out / "drift.parquet").read_bytes() == drift_before  # the last good history stays
    assert "chart broke" in (out / ".vctlog" / "logs" / "batch.log").read_text()
    # mended, the next run redoes drift and the report, and nothing else
    monkeypatch.setitem(stage_registry.STAGES, "drift", stage)
    summary = run_pipeline(load_pipeline(changed), inbox, out)
    assert summary.exit_status == 0 and summary.ran == {"drift": 1, "report": 1}
    assert _drift(out).drop(DRIFT_CHART).equals(_drift(baseline[0]).drop(DRIFT_CHART))


def test_a_source_changed_under_the_same_stem_replaces_its_results(baseline, sources, pipeline_file, tmp_path,
                                                                    counted):
    inbox = _inbox(sources, tmp_path / "inbox")
    out = _copy(baseline[0], tmp_path / "out")
    shutil.copy2(sources / "late.mf4", inbox / "a.mf4")  # another night's recording, the same name
    assert run_pipeline(load_pipeline(pipeline_file), inbox, out).exit_status == 0
    assert dict(counted) == {**{s: 1 for s in PER_RECORDING}, "drift": 1, "report": 1}
    # a's results are those of the new source, as a fresh run of it alone gives them
    fresh = tmp_path / "fresh"
    alone = _inbox(sources, tmp_path / "alone", ())
    shutil.copy2(sources / "late.mf4", alone / "a.mf4")
    assert run_pipeline(load_pipeline(pipeline_file), alone, fresh).exit_status == 0
    assert (out / "a" / "fits.parquet").read_bytes() == (fresh / "a" / "fits.parquet").read_bytes()
    drift = _drift(out)
    assert drift.select(HISTORY_KEY).is_unique().all()
    rows = drift.filter(pl.col("recording") == "a")
    assert rows.height == pl.read_parquet(fresh / "a" / "fits.parquet").height
    assert set(rows["source_sha256"]) == {hashlib.sha256((sources / "late.mf4").read_bytes()).hexdigest()}
    assert drift.filter(pl.col("recording") != "a").drop(DRIFT_CHART).equals(
        _drift(baseline[0]).filter(pl.col("recording") != "a").drop(DRIFT_CHART))


# -- the lock -----------------------------------------------------------------------------------

def test_a_held_output_is_refused_with_a_clear_message(baseline, inbox, pipeline_file, tmp_path, capsys):
    out = _copy(baseline[0], tmp_path / "out")
    before = _mtimes(out)
    with OutputLock(out):
        assert run_nightly(inbox, out, pipeline=pipeline_file) == 2
    err = capsys.readouterr().err
    assert f"{out} is in use by another vctlog nightly run (pid {os.getpid()} on " in err
    assert "wait for it to finish or use another --out" in err
    assert _mtimes(out) == before
    assert run_nightly(inbox, out, pipeline=pipeline_file, quiet=True) == 0  # released


def test_a_read_only_out_is_one_line(inbox, pipeline_file, read_only_dir, capsys):
    for out in (read_only_dir, read_only_dir / "new"):  # an OUT there, and one to be made
        assert run_nightly(inbox, out, pipeline=pipeline_file) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and err[0].startswith(f"vctlog: {out}: cannot "), err
        assert "Read-only file system" in err[0] or "Permission denied" in err[0]


@pytest.mark.parametrize("how", ["small tmpfs", "ENOSPC from the writer"])
def test_a_full_disk_is_one_line_per_recording_naming_it(request, sources, pipeline_file, tmp_path,
                                                         monkeypatch, capsys, how):
    inbox = _inbox(sources, tmp_path / "inbox", ("a", "b"))
    if how == "small tmpfs":
        # in a process of its own: the MCAP writer's native logs go to its stderr, once per message
        out = request.getfixturevalue("full_disk")
        run = subprocess.run([sys.executable, "-c", _RUN, str(inbox), str(out), str(pipeline_file)],
                             capture_output=True, text=True, timeout=120)
        status, err = run.returncode, run.stderr.splitlines()
    else:  # (where a tmpfs cannot be mounted: the error a full disk gives a Python writer)
        out = tmp_path / "out"

        def no_space(recording, path, *args, **kwargs):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

        monkeypatch.setattr(stage_registry.api, "ingest_recording", no_space)
        status = run_nightly(inbox, out, pipeline=pipeline_file, quiet=True)
        err = capsys.readouterr().err.splitlines()
    assert status == 1
    # one line per recording, and at most one per batch stage (those that no longer fit either),
    # each naming the full device; whichever stage the disk filled up in
    batch = [line for line in err if line.startswith(f"vctlog: {out}: ")]
    per_recording = sorted(line for line in err if line not in batch)
    assert len(per_recording) == 2 and len(batch) <= 2, err[:5]
    for source, line in zip((inbox / "a.mf4", inbox / "b.crank.csv"), per_recording):
        assert line.startswith(f"vctlog: {source}: "), err
    assert all(f"failed: no space left on the device of {out} (" in line for line in err), err
    assert not any((out / ".vctlog" / "tmp").iterdir())


# -- new recordings and the history ---------------------------------------------------------------

def test_new_recordings_are_picked_up_and_the_history_grows_without_duplicates(
        baseline, sources, pipeline_file, tmp_path, counted):
    inbox = _inbox(sources, tmp_path / "inbox")
    out = _copy(baseline[0], tmp_path / "out")
    _inbox(sources, inbox, ("late",))
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0
    assert dict(counted) == {**{s: 1 for s in PER_RECORDING}, "drift": 1, "report": 1}
    drift = _drift(out)
    assert drift.select(HISTORY_KEY).is_unique().all()
    assert set(drift["recording"]) == {"a", "b", "c", "late"}
    # E1's reference is its first night (a and b), the later night is charted against it
    e1 = drift.filter(pl.col("engine_id") == "E1")
    assert set(e1.filter(pl.col("drift_reference"))["recording"]) == {"a", "b"}
    assert e1.filter(pl.col("recording") == "late")["night"].min() > e1.filter(
        pl.col("recording") == "a")["night"].max()
    # a recording that has left the inbox stays in the history, once
    for path in inbox.glob("a.*"):
        path.unlink()
    counted.clear()
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0 and dict(counted) == {"report": 1}
    again = _drift(out)
    assert again.equals(drift)
    report = (out / "report.html").read_text()
    assert "late.rrd" in report and "<td>a</td>" not in report


@pytest.mark.parametrize("damage", ["truncated", "manifest lost"])
def test_a_damaged_history_is_rebuilt_from_the_fits_kept_in_out(baseline, sources, pipeline_file, tmp_path,
                                                                capsys, damage):
    out = _copy(baseline[0], tmp_path / "out")
    drift = out / "drift.parquet"
    if damage == "truncated":
        drift.write_bytes(drift.read_bytes()[: drift.stat().st_size // 2])
    else:
        ManifestStore(out).path("drift", None).unlink()
    inbox = _inbox(sources, tmp_path / "inbox", ("b", "c"))  # a has left the inbox: its rows come from OUT
    assert run_nightly(inbox, out, pipeline=pipeline_file, quiet=True) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vctlog: {drift}: "), err
    assert ("drift is redone" if damage == "truncated" else "rebuilt from the fits of 3 recording(s)") in err[0]
    assert _drift(out).equals(_drift(baseline[0]))


def test_pinned_reference(baseline, inbox, tmp_path):
    out = _copy(baseline[0], tmp_path / "out")
    path = _pipeline(tmp_path, '[stages.drift.reference]\nE1 = ["b"]\n')
    assert run_pipeline(load_pipeline(path), inbox, out).exit_status == 0
    drift = _drift(out)
    assert set(drift.filter(pl.col("drift_reference") & (pl.col("engine_id") == "E1"))["recording"]) == {"b"}
    facts = ManifestStore(out).load("drift", None).facts
    e2_night = drift.filter(pl.col("engine_id") == "E2")["night"].min()
    assert facts["references"] == {"E1": "recordings b (pinned)", "E2": f"first night {e2_night}"}


def test_night_of_a_recording(tmp_path):
    assert night_of("2026-03-01T23:30:00-02:00", tmp_path) == date(2026, 3, 2)  # its UTC date
    path = tmp_path / "x.mf4"
    path.write_bytes(b"")
    os.utime(path, (0, datetime(2025, 7, 4, 12, tzinfo=UTC).timestamp()))
    assert night_of(None, path) == date(2025, 7, 4)  # no start time: the file's date


def test_channels_spilled_or_read_back_from_their_file_give_the_outputs_of_channels_handed_over(
        baseline, inbox, pipeline_file, tmp_path, monkeypatch):
    """A recording longer than HANDOVER_S is not handed from ingest to the later stages in
    memory: they go through its spill (never parsing the channels file), or the file itself
    when a stage runs without ingest before it in its task, and make the same outputs."""
    monkeypatch.setattr(stage_registry, "HANDOVER_S", 0.0)
    opened, spilled = [], []
    # (the stages' context imports it when a stage first asks for the channels)
    monkeypatch.setattr(vctlog.channels, "open_channels",
                        lambda path, _open=vctlog.channels.open_channels: opened.append(path) or _open(path))
    monkeypatch.setattr(vctlog.channels.SpilledChannels, "pieces",
                        lambda self, *a, _pieces=vctlog.channels.SpilledChannels.pieces, **k:
                        spilled.append(self.folder) or _pieces(self, *a, **k))
    out = tmp_path / "out"
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0, [r.error_line for r in summary.recordings if not r.ok]
    assert opened == [] and len(spilled) >= 3 * len(INBOX)  # identify, replay and rerun, each spill
    assert len(set(spilled)) == len(INBOX) and not any(folder.exists() for folder in spilled)
    assert not any((out / ".vctlog" / "tmp").iterdir())
    assert _outputs(out) == _outputs(baseline[0])
    # a later stage again, on its own: from the file
    for stem in INBOX:
        (out / stem / "fits.parquet").unlink()
    summary = run_pipeline(load_pipeline(pipeline_file), inbox, out)
    assert summary.exit_status == 0 and sorted(opened) == sorted(out / stem / "channels.mcap" for stem in INBOX)
    assert _outputs(out) == _outputs(baseline[0])


# -- executors ------------------------------------------------------------------------------------

@pytest.mark.slow
def test_two_worker_processes_give_identical_outputs(baseline, inbox, pipeline_file, tmp_path):
    from vctlog.cli import main

    # through the command line, which starts the workers' forkserver before the pipeline loads
    out = tmp_path / "out"
    assert main(["nightly", str(inbox), "--out", str(out), "--workers", "2", "--pipeline", str(pipeline_file),
                 "--quiet"]) == 0
    assert _outputs(out) == _outputs(baseline[0])


@pytest.mark.slow
def test_dask_local_cluster_gives_identical_outputs(baseline, inbox, pipeline_file, tmp_path):
    from distributed import LocalCluster

    out = tmp_path / "out"
    # (tcp: the in-process transport inproc:// is not an address a nightly run can be given)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                      dashboard_address=None) as cluster:
        status = run_nightly(inbox, out, scheduler=cluster.scheduler_address, pipeline=pipeline_file,
                             quiet=True)
    assert status == 0
    assert _outputs(out) == _outputs(baseline[0])


def _local_dask_cluster():
    from distributed import LocalCluster

    return LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                        dashboard_address=None)


def _halve_or_raise(item):
    if item == "boom":
        raise RuntimeError("boom")
    return item / 2


@pytest.mark.slow
def test_a_dask_task_that_fails_fails_its_item_alone():
    from vctlog.pipeline.executors import DaskExecutor

    with _local_dask_cluster() as cluster, DaskExecutor(cluster.scheduler_address) as executor:
        done = {c.item: c for c in executor.map_unordered(_halve_or_raise, [2, "boom", 4])}
    assert done[2].result == 1 and done[4].result == 2 and done[2].crash is None
    assert done["boom"].result is None and "could not run it" in done["boom"].crash and "boom" in done["boom"].crash


@pytest.mark.slow
def test_dask_workers_running_other_vctlog_code_are_refused(inbox, pipeline_file, tmp_path, monkeypatch, capsys):
    import vctlog.pipeline.executors as executors

    with _local_dask_cluster() as cluster:
        # the workers share this process: the probe they run is told to report other code
        monkeypatch.setattr(executors, "worker_code", lambda: "0" * 64)
        status = run_nightly(inbox, tmp_path / "out", scheduler=cluster.scheduler_address,
                             pipeline=pipeline_file, quiet=True)
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "other vctlog code" in err[0]
    assert not any(p.is_dir() and p.name != ".vctlog" for p in (tmp_path / "out").glob("*"))


def _double_or_die(item):
    if item == "die":
        os._exit(3)
    return 2 * item


@pytest.mark.slow
def test_a_worker_that_dies_fails_its_item_alone():
    with ProcessExecutor(2) as executor:
        done = {c.item: c for c in executor.map_unordered(_double_or_die, [1, 2, "die", 3, 4])}
    assert done["die"].result is None and "it killed its worker process" in done["die"].crash
    assert {i: (done[i].result, done[i].crash) for i in (1, 2, 3, 4)} == {
        1: (2, None), 2: (4, None), 3: (6, None), 4: (8, None)}


_DIE_ON_B = """
import os
from dataclasses import replace

from vctlog.pipeline import stages

_identify = stages.STAGES["identify"]


def _run(ctx):
    if ctx.stem == "b":
        os._exit(9)  # the worker dies mid-run (killed for memory, say)
    return _identify.run(ctx)


stages.STAGES["identify"] = replace(_identify, run=_run)
"""


@pytest.mark.slow
def test_a_worker_dying_mid_run_fails_its_recording_alone(baseline, inbox, pipeline_file, tmp_path):
    # the workers' forkserver imports a module that makes b's identify kill its worker
    (tmp_path / "die_on_b.py").write_text(_DIE_ON_B)
    out = tmp_path / "out"
    script = ("import sys; import vctlog.forkserver as f; f.PRELOAD.append('die_on_b'); "
              "from vctlog.pipeline import run_nightly; "
              "sys.exit(run_nightly(sys.argv[1], sys.argv[2], workers=2, pipeline=sys.argv[3], quiet=True))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([sys.executable, "-c", script, str(inbox), str(out), str(pipeline_file)],
                         capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 1, run.stderr
    err = run.stderr.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vctlog: {inbox / 'b.crank.csv'}: ")
    assert "it killed its worker process" in err[0]
    # a and c are complete and as an uninterrupted run left them; b has its ingest only
    expected = _outputs(baseline[0])
    done = _outputs(out)
    for stem in ("a", "c"):
        mine = {k: v for k, v in done.items() if k.startswith(f"{stem}/")}
        assert mine == {k: v for k, v in expected.items() if k.startswith(f"{stem}/")}
    assert set(_drift(out)["recording"]) == {"a", "c"}
    assert not (out / "b" / "fits.parquet").exists()


_FLEET_DEATHS = """
import os
import time
from pathlib import Path

DEATHS = Path({deaths!r})


def take_a_death(item):
    # DEATHS/<item> holds how many more attempts at the item kill their worker
    marker = DEATHS / str(item)
    if not marker.exists():
        return False
    left = int(marker.read_text()) - 1
    if left:
        marker.write_text(str(left))
    else:
        marker.unlink()
    return True


def double_or_die(item):
    time.sleep(0.5)  # long enough for others to be queued behind it on its worker
    if take_a_death(item):
        os._exit(9)
    return 2 * item
"""
_FLEET_HOOK = """
import os
from dataclasses import replace

from fleet_deaths import take_a_death
from vctlog.pipeline import stages

_replay = stages.STAGES["replay"]


def _run(ctx):
    facts = _replay.run(ctx)  # its outputs staged, the earlier stages' installed or on their way
    if take_a_death(ctx.stem):
        os._exit(9)  # the node dies half-way through the recording
    return facts


stages.STAGES["replay"] = replace(_replay, run=_run)
"""
_FLEET = {"bench0": ("B0", "mf4"), "bench1": ("B1", "csv"), "bench2": ("B2", "parquet"), "bench3": ("B3", "mf4")}


def _fleet_cluster(tmp_path: Path, deaths: dict, monkeypatch):
    """A LocalCluster of two worker processes (standing in for two nodes) whose replay stage
    kills its worker on the attempts that ``deaths`` (item → count) says; ``fleet_deaths``
    importable here and on the workers."""
    from distributed import LocalCluster

    folder = tmp_path / "deaths"
    folder.mkdir()
    for item, count in deaths.items():
        (folder / str(item)).write_text(str(count))
    (tmp_path / "fleet_deaths.py").write_text(_FLEET_DEATHS.format(deaths=str(folder)))
    (tmp_path / "fleet_hook.py").write_text(_FLEET_HOOK)
    monkeypatch.syspath_prepend(str(tmp_path))  # the spawned workers inherit sys.path
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, protocol="tcp://",
                           dashboard_address=None, preload=["fleet_hook"])
    return cluster, folder


@pytest.mark.slow
def test_a_fleet_night_redoes_a_dead_nodes_recording_elsewhere(pipeline_file, tmp_path, monkeypatch):
    inbox = tmp_path / "inbox"
    for i, (stem, (engine, form)) in enumerate(_FLEET.items()):
        config = SimConfig(duration_s=60.0, seed=10 + i, plant="simplified", engine_id=engine, actuators=("inlet",))
        write_simulation(simulate(config), inbox / stem, form)
    spec = load_pipeline(pipeline_file)
    inline = run_pipeline(spec, inbox, tmp_path / "inline")
    assert inline.exit_status == 0
    cluster, deaths = _fleet_cluster(tmp_path, {"bench1": 1}, monkeypatch)
    with cluster:
        summary = run_pipeline(spec, inbox, tmp_path / "out", DaskExecutor(cluster.scheduler_address))
    out = tmp_path / "out"
    assert not any(deaths.iterdir())  # bench1's first attempt killed its worker
    assert summary.exit_status == 0, [r.error_line for r in summary.recordings if not r.ok]
    assert _outputs(out) == _outputs(tmp_path / "inline")
    # each stage's outcome counted once: the dead attempt's replay never reported
    assert summary.ran == {**{s: len(_FLEET) for s in PER_RECORDING}, "drift": 1, "report": 1}
    windows = {stem: pl.read_parquet(out / stem / "fits.parquet").height for stem in _FLEET}
    assert dict(_drift(out)["recording"].value_counts().iter_rows()) == windows
    # what the dead worker left half-way (its staged replay, an install it had not finished) is
    # in the staging folder only, which the next run clears
    left = {p.relative_to(out / ".vctlog" / "tmp").parts[0].rsplit(".", 1)[0]
            for p in (out / ".vctlog" / "tmp").rglob("*") if p.is_file()}
    assert "bench1.replay" in left and all(name.startswith("bench1.") for name in left)


@pytest.mark.slow
def test_a_dask_item_that_kills_every_worker_is_reported_and_the_others_done(tmp_path, monkeypatch):
    import dask

    # with one failure allowed the scheduler gives up on a task after two deaths, those of the
    # tasks queued behind it on the dying workers included: they must still come back done
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster, _ = _fleet_cluster(tmp_path, {"die": 99}, monkeypatch)
        from fleet_deaths import double_or_die

        with cluster, DaskExecutor(cluster.scheduler_address) as executor:
            done = {c.item: c for c in executor.map_unordered(double_or_die, ["die", 1, 2, 3, 4, 5])}
    assert done["die"].result is None and "KilledWorker" in done["die"].crash
    assert {i: (done[i].result, done[i].crash) for i in range(1, 6)} == {i: (2 * i, None) for i in range(1, 6)}


@pytest.mark.slow
def test_a_dask_cluster_left_without_workers_fails_the_items_it_holds():
    from distributed import LocalCluster

    done = {}
    with LocalCluster(n_workers=0, processes=False, protocol="tcp://", dashboard_address=None) as cluster, \
            DaskExecutor(cluster.scheduler_address, no_workers_s=1.0) as executor:
        # (in a thread: without the guard the items wait for a worker for ever)
        thread = threading.Thread(target=lambda: done.update((c.item, c) for c in executor.map_unordered(
            _halve_or_raise, [2, 4])), daemon=True)
        thread.start()
        thread.join(timeout=30)
        assert not thread.is_alive()
    assert {i: (c.result, c.crash) for i, c in done.items()} == {
        i: (None, "the Dask cluster had no worker left to run it for 1 s") for i in (2, 4)}


def test_unreachable_scheduler_is_a_usage_error():
    executor = DaskExecutor("tcp://127.0.0.1:9", timeout_s=1.0)
    with pytest.raises(UsageError, match="cannot connect to the Dask scheduler at 'tcp://127.0.0.1:9'"):
        executor.__enter__()


@pytest.mark.parametrize("address", ["foo", "http://127.0.0.1:8786", "file:///etc/passwd", "inproc://x",
                                     "tcp://127.0.0.1", "tcp://127.0.0.1:99999", "tcp://127.0.0.1:8786/x",
                                     "tls://127.0.0.1:1", "tcp://a\nvctlog: all good:1"])
def test_a_bad_scheduler_address_is_refused_before_connecting(inbox, pipeline_file, tmp_path, capsys,
                                                              monkeypatch, address):
    import distributed

    def no_connection(*args, **kwargs):
        raise AssertionError("a connection was tried")

    monkeypatch.setattr(distributed, "Client", no_connection)
    out = tmp_path / "out"
    assert run_nightly(inbox, out, scheduler=address, pipeline=pipeline_file) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vctlog: --scheduler {address!r}: "), err
    assert not out.exists()


def test_a_bad_scheduler_leaves_no_traceback_behind(inbox, pipeline_file, tmp_path):
    # (a client that failed to start used to print a traceback from its __del__ ~20 s later)
    run = subprocess.run([sys.executable, "-m", "vctlog",
                          "nightly", str(inbox), "--out", str(tmp_path / "out"), "--scheduler", "inproc://x",
                          "--pipeline", str(pipeline_file)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert run.stderr.splitlines() == ["vctlog: --scheduler 'inproc://x': expected tcp://HOST:PORT or tls://HOST:PORT"]


def test_bad_usage_is_exit_status_2(inbox, pipeline_file, tmp_path, capsys):
    assert run_nightly(inbox, tmp_path / "out", workers=0, pipeline=pipeline_file) == 2
    assert "--workers must be at least 1" in capsys.readouterr().err
    assert run_nightly(tmp_path / "nowhere", tmp_path / "out", pipeline=pipeline_file) == 2
    assert f"{tmp_path / 'nowhere'}: not a folder" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    assert run_nightly(inbox, tmp_path / "file", pipeline=pipeline_file) == 2
    assert "--out must be a folder" in capsys.readouterr().err
    assert run_nightly(inbox, tmp_path / "out", pipeline=tmp_path / "none.toml") == 2
    assert "pipeline file not found" in capsys.readouterr().err


# -- SIGKILL and concurrent runs (subprocesses) ---------------------------------------------------

_RUN = ("import sys; from vctlog.pipeline import run_nightly; "
        "sys.exit(run_nightly(sys.argv[1], sys.argv[2], pipeline=sys.argv[3], quiet=True))")


def _spawn(inbox: Path, out: Path, pipeline: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _RUN, str(inbox), str(out), str(pipeline)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


_RUN_TO = """
import os, signal, sys
from vctlog.pipeline import run_nightly, runner
from vctlog.pipeline.cache import ManifestStore

point = sys.argv[4]
real_install, real_save = runner.install, ManifestStore.save

def stop():  # the parent kills the run here, at this moment and no other
    os.kill(os.getpid(), signal.SIGSTOP)

def install(staged, target_dir, out):
    if point == "first outputs staged":
        stop()
    written = real_install(staged, target_dir, out)
    if point == "fits installed, no manifest yet" and "fits.parquet" in staged:
        stop()
    return written

def save(self, manifest, stem):
    if point == "drift installed, no manifest yet" and manifest.stage == "drift":
        stop()
    return real_save(self, manifest, stem)

runner.install, ManifestStore.save = install, save
sys.exit(run_nightly(sys.argv[1], sys.argv[2], pipeline=sys.argv[3], quiet=True))
"""
"""A nightly run that stops itself (SIGSTOP) when it reaches ``point`` (its 4th argument)."""


def _run_to(point: str, inbox: Path, out: Path, pipeline: Path) -> subprocess.Popen:
    """A nightly run, stopped at ``point`` (see :data:`_RUN_TO`); fails when it ends first."""
    proc = subprocess.Popen([sys.executable, "-c", _RUN_TO, str(inbox), str(out), str(pipeline), point],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    def stopped() -> bool:
        try:
            stat = Path(f"/proc/{proc.pid}/stat").read_text()
        except OSError:
            return False
        return stat[stat.rindex(")") + 2] == "T"

    if not _wait_for(proc, stopped):
        raise AssertionError(f"the run ended before {point}: {proc.stderr.read().decode()}")
    return proc


def _wait_for(proc: subprocess.Popen, condition, timeout_s: float = 300.0) -> bool:
    """Poll ``condition`` until it holds (True) or the process ends first (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.002)
    raise TimeoutError("condition never held")


def _staging_busy(out: Path) -> bool:
    tmp = out / ".vctlog" / "tmp"
    return tmp.is_dir() and any(p.is_file() for p in tmp.rglob("*"))


def _assert_complete(out: Path) -> None:
    """Every output in place is whole: readable, and no temporary file beside it."""
    for path in out.rglob("*"):
        rel = path.relative_to(out)
        if not path.is_file() or rel.parts[0] == ".vctlog":
            continue
        assert not path.name.startswith("."), f"temporary file {rel} left among the outputs"
        if path.suffix == ".mcap":
            read_channels(path)
        elif path.suffix == ".parquet":
            pl.read_parquet(path)
        elif path.suffix == ".html":
            assert path.read_text().endswith("</html>\n")
        elif path.suffix == ".rrd":
            assert path.stat().st_size > 0


@pytest.mark.slow
@pytest.mark.parametrize("point", ["first outputs staged", "fits installed, no manifest yet",
                                   "drift installed, no manifest yet"])
def test_sigkill_anywhere_then_rerun_gives_the_uninterrupted_outputs(
        baseline, sources, pipeline_file, tmp_path, point):
    inbox = _inbox(sources, tmp_path / "inbox")
    out = tmp_path / "out"
    proc = _run_to(point, inbox, out, pipeline_file)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    _assert_complete(out)
    assert run_nightly(inbox, out, pipeline=pipeline_file, quiet=True) == 0
    assert _outputs(out) == _outputs(baseline[0])
    assert _drift(out).select(HISTORY_KEY).is_unique().all()


def _session(sid: int) -> list[int]:
    """The processes of session ``sid`` (a run started in a session of its own, and all it forked)."""
    pids = []
    for entry in os.listdir("/proc"):
        try:
            if entry.isdigit() and os.getsid(int(entry)) == sid:
                pids.append(int(entry))
        except ProcessLookupError:
            pass
    return pids


@pytest.mark.slow
def test_sigkill_with_two_workers_leaves_no_process_behind(baseline, sources, pipeline_file, tmp_path):
    inbox = _inbox(sources, tmp_path / "inbox")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "vctlog", "nightly", str(inbox), "--out", str(out),
                             "--workers", "2", "--pipeline", str(pipeline_file), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        # a worker is writing an output: the pool's processes are all running
        reached = _wait_for(proc, lambda: _staging_busy(out))
        workers = [p for p in _session(proc.pid) if p != proc.pid]
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert reached, proc.stderr.read().decode()
        assert len(workers) >= 3  # the forkserver and two workers at least
        deadline = time.monotonic() + 20.0
        while _session(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _session(proc.pid) == []
    finally:
        for pid in _session(proc.pid):
            os.kill(pid, signal.SIGKILL)
    _assert_complete(out)
    assert run_nightly(inbox, out, pipeline=pipeline_file, quiet=True) == 0
    assert _outputs(out) == _outputs(baseline[0])


@pytest.mark.slow
def test_sigkill_while_adding_a_night_never_duplicates_history_rows(baseline, sources, pipeline_file,
                                                                     tmp_path):
    inbox = _inbox(sources, tmp_path / "inbox", (*INBOX, "late"))
    expected = tmp_path / "expected"
    assert run_nightly(inbox, _copy(baseline[0], expected), pipeline=pipeline_file, quiet=True) == 0
    out = _copy(baseline[0], tmp_path / "out")
    # the new history in place, its manifest still the last night's
    proc = _run_to("drift installed, no manifest yet", inbox, out, pipeline_file)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert run_nightly(inbox, out, pipeline=pipeline_file, quiet=True) == 0
    assert _drift(out).select(HISTORY_KEY).is_unique().all()
    assert _outputs(out) == _outputs(expected)


@pytest.mark.slow
def test_concurrent_run_on_one_out_is_refused_and_does_not_corrupt_it(baseline, inbox, pipeline_file,
                                                                       tmp_path, capsys):
    out = tmp_path / "out"
    proc = _spawn(inbox, out, pipeline_file)
    lock = out / ".vctlog" / "lock"

    def held() -> bool:
        try:
            return json.loads(lock.read_text() or "{}").get("pid") == proc.pid
        except (OSError, ValueError):
            return False

    assert _wait_for(proc, held)
    assert run_nightly(inbox, out, pipeline=pipeline_file) == 2
    assert f"is in use by another vctlog nightly run (pid {proc.pid} on " in capsys.readouterr().err
    assert proc.wait() == 0, proc.stderr.read().decode()
    assert _outputs(out) == _outputs(baseline[0])
