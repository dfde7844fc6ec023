"""The stage registry: what each pipeline stage reads, writes and which settings key it.

Stages are thin adapters over the product's functions; the runner (:mod:`vctlog.pipeline.runner`)
owns everything around them: content keys, skipping, temporary outputs and their atomic
installation, parallelism, progress and errors. A stage's ``run`` reads its inputs through the
context, writes each declared output to the temporary path the context gives it, and returns its
"facts" (small JSON-able data kept in its manifest for later stages and the report).

Per-recording stages (``ingest`` → ``identify`` → ``replay`` → ``rerun``) write into
``OUT/<stem>/``; batch stages (``drift``, ``report``) run once after them and write into ``OUT/``.
The Kalman velocity estimate is computed by ``ingest`` as it writes the channels, so its settings
(``[stages.velocity]``) are part of ingest's key rather than a stage of their own.

This module imports the stages' settings classes, not their numerics: each adapter imports what
computes when it runs (through :mod:`vctlog.api`, whose functions import what they call), so that
the client plans and dispatches without waiting for scipy, rerun or plotly. The local workers'
forkserver imports them ahead (:data:`vctlog.forkserver.PRELOAD`).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from vctlog import api
from vctlog.api import single_blas_thread
from vctlog.control.settings import ReplaySettings
from vctlog.errors import BadRecording, quiet_native_logs
from vctlog.estimate import KalmanSettings
from vctlog.identify import FitStatus, IdentifySettings
from vctlog.outputs import CHANNELS, DRIFT, FITS, REPLAY, REPLAY_TRACES, REPORT, rrd_name
from vctlog.pipeline.context import BatchContext, RecordingContext
from vctlog.pipeline.history import HistorySettings, history_entries, night_of, update_history
from vctlog.pipeline.morning import report_inputs, write_morning_report
from vctlog.recording import ChannelMap, ValidationSettings, recording_files
from vctlog.recording.locate import RecordingFiles, side_digests
from vctlog.report import ReportSettings
from vctlog.viz.settings import LogSettings

# (at import: every process that runs stages imports this first, the worker processes included)
quiet_native_logs()

SECTIONS: Mapping[str, type] = {
    "ingest": ValidationSettings,
    "velocity": KalmanSettings,
    "identify": IdentifySettings,
    "drift": HistorySettings,
    "replay": ReplaySettings,
    "rerun": LogSettings,
    "report": ReportSettings,
}
"""Settings section (``[stages.<name>]``) → the frozen dataclass that holds it."""


@dataclass(frozen=True)
class RecordingStage:
    """A stage run once per recording, into ``OUT/<stem>/``.

    Its key's inputs are the source digest (``needs`` empty) or the keys of ``needs`` and of
    whichever ``uses`` the pipeline runs.
    """

    name: str
    needs: tuple[str, ...]
    uses: tuple[str, ...]
    sections: tuple[str, ...]
    outputs: Callable[[str], tuple[str, ...]]
    """Output file names in ``OUT/<stem>/``, given the stem."""
    run: Callable[[RecordingContext], Mapping[str, Any]]


@dataclass(frozen=True)
class BatchStage:
    """A stage run once per batch, into ``OUT/``; its key's inputs come from ``key_inputs``."""

    name: str
    needs: tuple[str, ...]
    uses: tuple[str, ...]
    sections: tuple[str, ...]
    outputs: tuple[str, ...]
    key_inputs: Callable[[BatchContext], Mapping[str, Any]]
    run: Callable[[BatchContext], Mapping[str, Any]]


# -- per-recording adapters -------------------------------------------------------------------

def side_inputs(files: RecordingFiles, channel_map: ChannelMap | None = None) -> dict[str, str | None]:
    """What besides its data files a recording's ingest depends on, name → digest (None when
    absent): its side files (a pair's ``meta.json``) and the channel map it is read with. Each
    joins ingest's key, and so every key after it."""
    return {**side_digests(files), "channel_map": None if channel_map is None else channel_map.digest}


HANDOVER_S = 3600.0
"""Recordings up to this long (s) go from ingest to the next stages of the same task in memory
(~70 MB an hour); longer ones are spilled beside the outputs (Arrow IPC, about the channels
file's size) and read back piece by piece, so that the memory the later stages hold does not
grow with the recording, nor does each of them parse the channels file's JSON."""


@single_blas_thread
def run_ingest(ctx: RecordingContext) -> Mapping[str, Any]:
    """Recording → ``channels.mcap`` (with the Kalman velocity estimate)."""
    # the recording's rasters on disk in the task's scratch folder: what ingest holds in memory
    # then hardly grows with the recording's length
    store = None if ctx.scratch is None else ctx.scratch / "recording"
    try:
        rec = api.read_recording(ctx.source, channel_map=ctx.channel_map, validation=ctx.settings("ingest"),
                                 store=store)
        if rec.meta.sha256 != ctx.source_sha256:
            raise BadRecording(ctx.source, "the file changed while it was being read (still being "
                                           "copied?); it is retried on the next run")
        files = recording_files(ctx.source)
        # (read after the recording: a side file that changed since the plan, before or while
        # the reader read it, differs from the planned digest now)
        for name, digest in side_inputs(files, ctx.channel_map).items():
            if digest != ctx.side_inputs.get(name):
                raise BadRecording(files.side_files.get(name, ctx.source),
                                   "the file changed while the recording was being read; it is retried "
                                   "on the next run")
        duration_s = rec.duration_s
        handover = duration_s <= HANDOVER_S
        spill = ctx.scratch if not handover and ctx.scratch is not None else None
        written = api.ingest_recording(rec, ctx.output(CHANNELS), ctx.settings("velocity"), keep=handover, spill=spill)
        if written is not None:
            # what the file holds, so that the next stages skip parsing it
            ctx.loaded(CHANNELS, written)
    finally:
        if store is not None:  # (the later stages read the channels, not the recording)
            shutil.rmtree(store, ignore_errors=True)
    meta = rec.meta
    return {
        "source": meta.source.name,
        "sha256": meta.sha256,
        "engine_id": meta.engine_id,
        "bench_id": meta.bench_id,
        "started_at": meta.started_at.isoformat() if meta.started_at else None,
        "night": night_of(meta.started_at.isoformat() if meta.started_at else None, ctx.source).isoformat(),
        "duration_s": duration_s,
        "actuators": list(rec.actuators),
        "notes": list(rec.notes),
    }


@single_blas_thread
def run_identify(ctx: RecordingContext) -> Mapping[str, Any]:
    """Channels → ``fits.parquet`` (the fits table), every actuator's windows."""
    fits = api.identify_recording(ctx.channel_source(), ctx.settings("identify"), name=ctx.stem).fits
    ctx.write_table(FITS, fits)
    return {"windows": fits.height, "ok": int((fits["status"] == FitStatus.OK).sum())}


@single_blas_thread
def run_replay(ctx: RecordingContext) -> Mapping[str, Any]:
    """Fits + channels → ``replay.parquet`` (the replay table) and the time series
    behind it, ``replay_traces.parquet`` (for the Rerun file), written as the windows are
    replayed: the rerun stage reads them back from the file."""
    results = api.replay(api.Identification.from_fits(ctx.table(FITS), ctx.channel_source()), ctx.settings("replay"),
                         traces_path=ctx.output(REPLAY_TRACES))
    ctx.write_table(REPLAY, results.table)
    return {"rows": results.table.height}


@single_blas_thread
def run_rerun(ctx: RecordingContext) -> Mapping[str, Any]:
    """Channels (+ fits, replays and their traces when the pipeline has them) → ``<stem>.rrd``,
    the channels and the traces gone through piece by piece."""
    from vctlog.control.replay import ReplayResults

    channels = ctx.channel_source()
    what = (api.Identification.from_fits(ctx.table(FITS), channels, ctx.settings("identify"))
            if ctx.spec.has("identify") else channels)
    replay = (ReplayResults(ctx.table(REPLAY), ctx.lazy_table(REPLAY_TRACES)) if ctx.spec.has("replay") else None)
    # the .rrd is staged elsewhere, but lands beside the recording's channels file
    api.log_rerun(what, ctx.output(rrd_name(ctx.stem)), replay=replay, name=ctx.stem, settings=ctx.settings("rerun"),
                  channels_file=CHANNELS)
    return {}


# -- batch adapters -----------------------------------------------------------------------------

def drift_key_inputs(ctx: BatchContext) -> Mapping[str, Any]:
    """What the new history is made of: every recording's fits key and night (see history)."""
    return {"history": history_entries(ctx)}


def run_drift(ctx: BatchContext) -> Mapping[str, Any]:
    """Tonight's fits merged into ``drift.parquet``, charted per engine against its reference."""
    return update_history(ctx, ctx.output(DRIFT))


def run_report(ctx: BatchContext) -> Mapping[str, Any]:
    """Everything → the self-contained ``report.html``."""
    return write_morning_report(ctx, ctx.output(REPORT))


STAGES: Mapping[str, RecordingStage | BatchStage] = {
    s.name: s
    for s in (
        RecordingStage("ingest", (), (), ("ingest", "velocity"), lambda stem: (CHANNELS,), run_ingest),
        RecordingStage("identify", ("ingest",), (), ("identify",), lambda stem: (FITS,), run_identify),
        RecordingStage("replay", ("identify",), ("ingest",), ("replay",),
                       lambda stem: (REPLAY, REPLAY_TRACES), run_replay),
        RecordingStage("rerun", ("ingest",), ("identify", "replay"), ("rerun",),
                       lambda stem: (rrd_name(stem),), run_rerun),
        BatchStage("drift", ("identify",), (), ("drift",), (DRIFT,), drift_key_inputs, run_drift),
        BatchStage("report", ("ingest",), ("identify", "drift", "replay", "rerun"), ("report",),
                   (REPORT,), report_inputs, run_report),
    )
}
"""Every stage a pipeline file may name."""

RECORDING_ORDER = ("ingest", "identify", "replay", "rerun")
BATCH_ORDER = ("drift", "report")
