"""The public API: its doctests, that it gives what the command line gives, and a clean package."""

from __future__ import annotations

import doctest
import importlib
import inspect
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

import vctlog
from vctlog import api
from vctlog.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"

# A fits table read back from parquet and one made in memory hold the same float64 values;
# the tolerance only absorbs a last-digit difference from the channels' JSON round trip.
RTOL, ATOL = 1e-9, 1e-12


def assert_same_fits(a: pl.DataFrame, b: pl.DataFrame) -> None:
    assert a.columns == b.columns
    assert a.height == b.height > 0
    for name in a.columns:
        x, y = a[name], b[name]
        if x.dtype.is_float():
            xa, ya = x.to_numpy(), y.to_numpy()
            np.testing.assert_allclose(xa, ya, rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=name)
        else:
            assert x.to_list() == y.to_list(), name


@pytest.mark.slow
def test_doctests_of_the_api_run():
    result = doctest.testmod(api, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 40  # every public function's Examples, not an empty module
    assert result.failed == 0


def _sections(value) -> set[str]:
    """The numpydoc section headings of ``value``'s docstring."""
    lines = inspect.getdoc(value).splitlines()
    return {a for a, b in zip(lines, lines[1:]) if a and b == "-" * len(a)}


def test_every_public_name_resolves_and_is_documented():
    for name in vctlog.__all__:
        value = getattr(vctlog, name)
        if not callable(value):  # ACTUATORS, __version__
            continue
        sections = _sections(value)
        assert "Examples" in sections, name
        if isinstance(value, type):
            assert sections & {"Parameters", "Attributes"}, name
        else:
            assert "Parameters" in sections, name


# The modules of the exported classes, whose docstrings hold their Examples.
_CLASS_MODULES = ("vctlog.model", "vctlog.errors", "vctlog.channels", "vctlog.recording.types",
                  "vctlog.recording.validate", "vctlog.recording.channel_map", "vctlog.estimate.cam",
                  "vctlog.identify.settings", "vctlog.identify.drift", "vctlog.control.tuning",
                  "vctlog.control.settings", "vctlog.control.replay")


def test_doctests_of_the_exported_classes_run():
    attempted = 0
    for name in _CLASS_MODULES:
        result = doctest.testmod(importlib.import_module(name),
                                 optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
        assert result.failed == 0, name
        attempted += result.attempted
    assert attempted >= 110  # the Examples of every exported class, not empty modules


def test_import_vctlog_leaves_the_heavy_modules_unloaded():
    code = "import sys, vctlog; print(sorted({'polars', 'numba', 'rerun', 'scipy'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(ROOT)})
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_api_gives_the_cli_fits_table(tmp_path):
    """`vctlog ingest` + `vctlog identify` on a bundled fixture, and the API in memory."""
    source = FIXTURES / "steps_hot_b.crank.csv"
    assert cli_main(["ingest", str(source), "--out", str(tmp_path), "--quiet"]) == 0
    assert cli_main(["identify", str(tmp_path), "--quiet"]) == 0
    from_cli = pl.read_parquet(tmp_path / "fits.parquet")

    ident = vctlog.identify_recording(vctlog.read_recording(source))
    assert_same_fits(ident.fits, from_cli)
    assert set(from_cli["status"]) == {"ok"}
    assert {(a, t) for a, t in ident.models} == set(zip(from_cli["actuator"], from_cli["t_start_s"]))
    # The models are the table's: the first inlet window's map sits where the table says.
    row = from_cli.filter(pl.col("actuator") == "inlet").row(0, named=True)
    model = ident.model("inlet", row["t_start_s"])
    assert model.f.u0 == pytest.approx(row["u0"], rel=1e-12)
    assert model.td_s == pytest.approx(row["td_s"], abs=1e-12)


@pytest.mark.slow
def test_a_recording_from_frames_gives_the_file_fits_table():
    source = FIXTURES / "steps_hot_a.mf4"
    rec = vctlog.read_recording(source)
    again = vctlog.recording_from_frames(rec.crank, rec.ctrl, name=rec.meta.stem,
                                         engine_id=rec.meta.engine_id, bench_id=rec.meta.bench_id,
                                         started_at=rec.meta.started_at)
    assert again.actuators == rec.actuators
    assert_same_fits(vctlog.identify_recording(again).fits, vctlog.identify_recording(rec).fits)


@pytest.mark.slow
def test_log_rerun_writes_fits_and_replays_into_the_rrd(tmp_path):
    rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
    ident = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0, train_fraction=0.7)
    bare = vctlog.log_rerun(ident.channels, tmp_path / "bare.rrd")
    full = vctlog.log_rerun(ident, tmp_path / "full.rrd", replay=vctlog.replay(ident))
    assert full == tmp_path / "full.rrd"
    # The windows, their fits and the step responses add to the channels alone (measured 2.2×).
    assert full.stat().st_size > 1.5 * bare.stat().st_size
    with pytest.raises(ValueError):
        vctlog.log_rerun(ident)


def test_frames_missing_a_channel_are_refused_in_one_line():
    sim = vctlog.simulate(duration_s=10.0, seed=3, plant="simplified", actuators=("inlet",))
    with pytest.raises(vctlog.VctlogError) as err:
        vctlog.recording_from_frames(sim.recording.crank.drop("engine_speed_rpm"), sim.recording.ctrl,
                                     name="bench_01")
    message = str(err.value)
    assert "\n" not in message and "engine_speed_rpm" in message and "bench_01" in message


def test_the_numerics_run_on_one_blas_thread_and_leave_the_setting_as_found(monkeypatch):
    from threadpoolctl import threadpool_info

    def blas_threads():
        return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}

    def by_library():
        return {p["filepath"]: p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}

    np.linalg.solve(np.eye(2), np.ones(2))  # BLAS loaded
    before = by_library()
    seen = []
    monkeypatch.setattr("vctlog.workflow.fits_table", lambda *a, **k: seen.append(blas_threads()) or
                        pl.DataFrame(schema=vctlog.identify.FITS_SCHEMA))
    channels = vctlog.estimate_channels(vctlog.simulate(duration_s=10.0, seed=3, plant="simplified",
                                                        actuators=("inlet",)).recording)
    vctlog.identify_recording(channels)
    assert seen == [{1}]
    after = by_library()
    assert {lib: after[lib] for lib in before} == before


def test_settings_as_keywords_and_as_dataclass_agree():
    settings = vctlog.IdentifySettings(window_s=20.0, hop_s=10.0)
    assert api._settings(vctlog.IdentifySettings, None, {"window_s": 20.0, "hop_s": 10.0}) == settings
    assert api._settings(vctlog.IdentifySettings, settings, {}) is settings
    with pytest.raises(TypeError):
        api._settings(vctlog.IdentifySettings, vctlog.ReplaySettings(), {})


# -- nothing about how the project is worked on stays in the package ----------------------------

# a machine path starts a path: OUT/.vctlog/tmp/ is a folder of the output, not of a machine
_FORBIDDEN = re.compile(r"CONTRACT §|(?<![\w.])/(?:work|home|tmp)/")


def _offending(paths) -> list[str]:
    return sorted(str(p.relative_to(ROOT)) for p in paths if _FORBIDDEN.search(p.read_text(encoding="utf-8")))


_PACKAGE_AND_DOCS = [*(ROOT / "vctlog").rglob("*.py"), *(ROOT / "docs").glob("*.md"), ROOT / "README.md"]


def test_no_contract_citation_or_machine_path_remains_in_the_package():
    assert _offending(_PACKAGE_AND_DOCS) == []


@pytest.mark.slow
def test_the_units_a_user_sees_come_from_the_models_parameter_table(tmp_path, monkeypatch):
    """The report's parameter table and glossary and the .rrd's parameter plots show the units
    of :data:`vctlog.model.PARAMETER_TABLE`; one changed there changes in both."""
    from rerun.chunk import RrdReader

    from vctlog.model import PARAMETERS, UNITS
    from vctlog.report import RecordingRow, ReportData, render_report
    from vctlog.viz import paths

    assert UNITS["a1"] == UNITS["b1"] == "deg/s per duty" and UNITS["a2"] == UNITS["b2"] == "deg/s per duty²"
    monkeypatch.setitem(UNITS, "M", "s (per table)")
    rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",)).recording
    ident = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0)
    rrd = vctlog.log_rerun(ident, tmp_path / "b.rrd")

    shown = {}
    for chunk in RrdReader(rrd).stream():
        name = chunk.entity_path.rsplit("/", 1)[-1]
        if chunk.is_static and chunk.entity_path == paths.param("inlet", name):
            batch = chunk.to_record_batch()
            units = [c for c in batch.schema.names if c.endswith(":units")]
            shown[name] = batch.column(units[0]).to_pylist()[-1][0]
    assert shown == {p: UNITS[p] for p in PARAMETERS}

    page = render_report(ReportData(recordings=(RecordingRow("b", "b.parquet", "ok", engine_id="E1"),),
                                    history=ident.fits, replays=vctlog.replay(ident).table))
    glossary = page[page.index('id="glossary"'):]
    for p in PARAMETERS:
        assert f"<tr><td>{p}</td><td>{UNITS[p]}</td>" in glossary
    # Two windows: the parameters are tabled, headed by their units.
    assert "<th>M (s (per table))</th>" in page and "<th>a2 (deg/s per duty²)</th>" in page


def test_fit_statuses_are_the_fits_tables_strings():
    from vctlog.identify import FitStatus, status

    result = doctest.testmod(status)
    assert result.attempted >= 3 and result.failed == 0
    assert [s.value for s in FitStatus] == ["ok", "unidentifiable", "failed"]
    assert all(isinstance(s, str) and f"{s}" == str(s) == s.value for s in FitStatus)
    # a speed sweep is unidentifiable: the status windows.py writes itself, not the estimator's
    rec = vctlog.simulate(duration_s=30.0, seed=2, plant="simplified", actuators=("inlet",),
                          rpm=(1000.0, 4000.0)).recording
    fits = vctlog.identify_recording(rec, window_s=20.0, hop_s=10.0).fits
    assert fits["status"].dtype == pl.String
    assert fits["status"].to_list() == [FitStatus.UNIDENTIFIABLE] * 2 == ["unidentifiable"] * 2
    assert all("speed" in note for note in fits["note"])


def test_every_link_of_the_docs_resolves_inside_the_repository():
    pages = [ROOT / "README.md", ROOT / "layouts" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    assert len(pages) > 10
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if re.match(r"[a-z]+:", target) or not (page.parent / target).resolve().is_relative_to(ROOT) \
                    or not (page.parent / target).exists():
                broken.append((page.relative_to(ROOT).as_posix(), target))
    assert not broken
