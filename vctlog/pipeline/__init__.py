"""The nightly batch: every recording of an inbox through a pipeline file's stages.

``run_nightly`` is what ``vctlog nightly INBOX --out OUT`` runs. Layout of OUT::

    OUT/<stem>/channels.mcap   ingest (with the Kalman velocity)
    OUT/<stem>/fits.parquet    identify
    OUT/<stem>/replay.parquet  replay (and replay_traces.parquet: the time series behind it)
    OUT/<stem>/<stem>.rrd      rerun
    OUT/drift.parquet          drift history across nights
    OUT/report.html            the morning report
    OUT/.vctlog/               bookkeeping: manifests (content keys), lock, logs, temporary files

Exit status: 0 all done; 1 some recordings (or a batch stage) failed, the rest done, each
failure named on stderr and in the report; 2 bad usage or configuration — a bad pipeline file,
an INBOX that is not a folder, an unreachable scheduler, or another run holding OUT (then
nothing is done).
"""

from __future__ import annotations

import sys
from pathlib import Path

from vctlog.errors import UsageError, one_line
from vctlog.pipeline.executors import make_executor
from vctlog.pipeline.runner import EXIT_USAGE, RunSummary, run_pipeline
from vctlog.pipeline.spec import PipelineSpec, load_pipeline
from vctlog.recording import inbox_channel_map

__all__ = ["PipelineSpec", "RunSummary", "load_pipeline", "run_nightly", "run_pipeline"]


def run_nightly(inbox: Path, out: Path, *, workers: int = 1, scheduler: str | None = None,
                pipeline: Path | None = None, quiet: bool = False, channels: Path | None = None) -> int:
    """Run the pipeline (``pipeline``, or the shipped ``pipelines/nightly.toml``) on every
    recording in ``inbox`` into ``out``, on ``workers`` local processes or on the Dask scheduler
    at ``scheduler`` (which then decides the parallelism), their channels named by the channel
    map ``channels``, else by the inbox's own ``channels.toml`` if it has one. Returns the exit
    status."""
    try:
        spec = load_pipeline(pipeline)
        channel_map = inbox_channel_map(Path(inbox), channels)
        executor = make_executor(workers, scheduler)
        summary = run_pipeline(spec, Path(inbox), Path(out), executor,
                               progress=not quiet and sys.stderr.isatty(), channel_map=channel_map)
    except UsageError as exc:
        print(f"vctlog: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    if not quiet:
        print(summary_text(summary))
    return summary.exit_status


def summary_text(summary: RunSummary) -> str:
    """Short account of a run: counts, what ran, which batch stages failed, where the report is."""
    n = len(summary.recordings)
    failed = sum(not r.ok for r in summary.recordings)
    ran = summary.ran
    did = ", ".join(f"{stage} ×{count}" for stage, count in ran.items()) or "nothing (all up to date)"
    lines = [f"{n} recording(s): {n - failed} ok, {failed} failed; ran {did}"]
    lines += [one_line(b.reason) for b in summary.batch if not b.ok]
    report = summary.out / "report.html"
    if report.is_file():
        lines.append(f"report: {report}")
    return "\n".join(lines)
