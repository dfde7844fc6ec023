"""The report stage's adapter: gathers a run's outcomes and outputs into :class:`ReportData`.

The report's key covers what it shows: every recording's status, reason and stage keys, and the
drift stage's key. Links and commands in the page are relative to the report's folder, so that a
report does not depend on where OUT is.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import polars as pl

from vctlog.control.tuning import TuningSettings
from vctlog.identify.status import FitStatus
from vctlog.outputs import CHANNELS, DRIFT, FITS, REPLAY, REPLAY_TRACES, rrd_name
from vctlog.pipeline.context import BatchContext
from vctlog.report import RecordingRow, ReportData, StepCurve, velocity_overlays, write_report


def report_inputs(ctx: BatchContext) -> dict[str, Any]:
    return {
        "recordings": [
            {"stem": o.stem, "source": o.source.name, "status": o.status, "stage": o.failed_stage,
             "reason": o.reason, "keys": dict(o.keys)}
            for o in ctx.recordings
        ],
        "batch": dict(ctx.upstream),
    }


def recording_rows(ctx: BatchContext) -> tuple[RecordingRow, ...]:
    rows = []
    for o in ctx.recordings:
        ingest: Mapping[str, Any] = o.facts.get("ingest", {})
        reason = ""
        if not o.ok:
            named = o.failed_stage is None or o.reason.startswith(o.failed_stage)
            reason = o.reason if named else f"{o.failed_stage}: {o.reason}"
        if not o.ok and o.error_path is not None and o.error_path.name != o.source.name:
            reason = f"{reason} ({o.error_path.name})"
        rows.append(RecordingRow(
            stem=o.stem, source=o.source.name, status=o.status, reason=reason,
            engine_id=ingest.get("engine_id"), started_at=ingest.get("started_at"),
            duration_s=ingest.get("duration_s"), notes=tuple(ingest.get("notes", ())),
            rrd=f"{o.stem}/{rrd_name(o.stem)}" if "rerun" in o.keys else None,
        ))
    return tuple(rows)


def history_frame(ctx: BatchContext) -> pl.DataFrame:
    """The drift history when the drift stage ran, else tonight's fits."""
    if "drift" in ctx.upstream:
        return pl.read_parquet(ctx.out / DRIFT)
    frames = [pl.read_parquet(ctx.out / o.stem / FITS).with_columns(pl.lit(o.stem).alias("recording"))
              for o in ctx.recordings if "identify" in o.keys]
    return pl.concat(frames, how="diagonal_relaxed") if frames else pl.DataFrame()


def replay_frame(ctx: BatchContext, history: pl.DataFrame) -> pl.DataFrame:
    """Tonight's replay tables, with each recording's start time (for plotting against time)."""
    frames = [pl.read_parquet(ctx.out / o.stem / REPLAY) for o in ctx.recordings if "replay" in o.keys]
    frames = [f for f in frames if f.height]
    if not frames:
        return pl.DataFrame()
    replays = pl.concat(frames, how="diagonal_relaxed")
    if history.height and "started_at" in history.columns:
        starts = history.select("recording", "started_at", "night").unique("recording", keep="first")
        replays = replays.join(starts, on="recording", how="left")
    return replays


def step_curves(ctx: BatchContext, history: pl.DataFrame, replays: pl.DataFrame) -> tuple[StepCurve, ...]:
    """Per engine and actuator, the step responses of the designs of tonight's latest
    recording's best-fitting window on its model (of the windows that have them: ``replays``,
    tonight's replay tables), as the replay stage recorded them (its ``replay_traces.parquet``)."""
    tonight = [o.stem for o in ctx.recordings if "replay" in o.keys]
    if not tonight or not history.height or not replays.height:
        return ()
    ok = history.filter(pl.col("recording").is_in(tonight) & (pl.col("status") == FitStatus.OK))
    model_steps = (pl.col("plant") == "model") & pl.col("step_deg").is_not_null()
    on_model = replays.filter(model_steps)
    curves: list[StepCurve] = []
    for (engine, actuator), rows in ok.group_by(["engine_id", "actuator"], maintain_order=True):
        order = [c for c in ("night", "started_at") if c in rows.columns]
        latest = rows.sort([*order, "recording"], nulls_last=True)["recording"][-1]
        replayed = on_model.filter((pl.col("recording") == latest) & (pl.col("actuator") == actuator))["t_start_s"]
        best = (rows.filter((pl.col("recording") == latest) & pl.col("t_start_s").is_in(replayed.to_list()))
                .sort(["fit_valid_pct", "t_start_s"], descending=[True, False], nulls_last=True).head(1))
        if not best.height:
            continue  # no window of it admitted a design
        t_start = best["t_start_s"][0]
        # (the traces are in window order: the file's statistics let the scan read only its part)
        steps = pl.scan_parquet(ctx.out / latest / REPLAY_TRACES).filter(
            (pl.col("actuator") == actuator) & (pl.col("t_start_s") == t_start) & model_steps).collect()
        for (controller, step), trace in steps.group_by(["controller", "step_deg"], maintain_order=True):
            # a step's reference is its target throughout: where it started from is that less the step
            start = float(trace["reference_deg"][0]) - step
            curves.append(StepCurve(engine, actuator, latest, t_start, str(controller), step, start,
                                    trace["t_s"].to_numpy(), trace["position_deg"].to_numpy()))
    return tuple(sorted(curves, key=lambda c: (str(c.engine_id), c.actuator, c.controller, c.step_deg)))


def write_morning_report(ctx: BatchContext, target: Path) -> dict[str, Any]:
    settings = ctx.settings("report")
    history = history_frame(ctx)
    drift = ctx.facts_of("drift")
    replays = replay_frame(ctx, history)
    steps = step_curves(ctx, history, replays) if settings.step_responses and ctx.spec.has("replay") else ()
    overlays = ()
    if ctx.spec.has("identify") and history.height:
        from vctlog.channels import read_stretches

        def stretches(stem: str, wanted: list[tuple[str, float, float]]) -> list[pl.DataFrame | None]:
            # each window's stretch alone, all of a recording's in one pass over its file: a
            # night of long recordings is never read whole here
            read = read_stretches(ctx.out / stem / CHANNELS, [(t0, t1) for _, t0, t1 in wanted])
            return [channels.actuators.get(actuator) for channels, (actuator, _, _) in zip(read, wanted)]

        tonight = history.filter(pl.col("recording").is_in([o.stem for o in ctx.recordings if "identify" in o.keys]))
        overlays = velocity_overlays(tonight, stretches, ctx.settings("identify").train_fraction)
    data = ReportData(
        recordings=recording_rows(ctx),
        history=history,
        replays=replays,
        steps=steps,
        overlays=overlays,
        tuning=ctx.settings("replay").loop_tuning if ctx.spec.has("replay") else TuningSettings(),
        references=drift.get("references", {}),
        problems=tuple(ctx.problems),
    )
    write_report(target, data, settings)
    return {"recordings": len(data.recordings), "failed": sum(r.status != "ok" for r in data.recordings)}
