"""The drift history ``OUT/drift.parquet``: every night's fits, charted per engine.

One row per recording × actuator × window (key :data:`HISTORY_KEY`): the fits-table columns
plus ``night`` (the recording's date: its start time's UTC date, or the file's modification
date when the recording does not say; decided when it is ingested), ``started_at``,
``source_sha256`` and ``drift_reference`` (the row is one of its engine's reference windows). A
run replaces all rows of the recordings it has fits for and keeps every other row, so re-runs
never duplicate a row and earlier nights stay when their recordings have left the inbox.

Every recording's fits stay in ``OUT/<stem>/fits.parquet``, so a history that is not in place
as the last run wrote it (truncated, deleted, its manifest lost) is rebuilt from them: the
rows of every recording whose fits are in OUT, which is what the history held.

Drift is charted per engine and actuator (:func:`vctlog.identify.drift.detect_drift`, which sets
``drift_alarm``, ``drift_params`` and ``drift_score``) in time order, against the engine's
reference: its first night, or what ``[stages.drift.reference]`` pins for it — a night
(``"2026-01-06"``) or a list of recording stems.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, date, datetime
from pathlib import Path
from typing import Any

import polars as pl

from vctlog.errors import UsageError
from vctlog.identify.drift import DriftSettings, detect_drift
from vctlog.identify.status import FitStatus
from vctlog.pipeline.cache import ManifestStore
from vctlog.outputs import DRIFT, FITS
from vctlog.pipeline.context import BatchContext

HISTORY_KEY = ("recording", "actuator", "t_start_s")
ORDER = ("engine_id", "actuator", "night", "started_at", "recording", "t_start_s")
"""Row order of the history: per engine and actuator, chronological (the chart's order)."""
ADDED_COLUMNS = {"night": pl.Date, "started_at": pl.Datetime("us", "UTC"), "source_sha256": pl.String}

ReferencePin = str | tuple[str, ...]


@dataclass(frozen=True)
class HistorySettings:
    """``[stages.drift]``: the chart's settings (:class:`DriftSettings` keys) and the pinned
    references (``[stages.drift.reference]``: engine id → night ``YYYY-MM-DD`` or stems)."""

    chart: DriftSettings = field(default_factory=DriftSettings)
    reference: tuple[tuple[str, ReferencePin], ...] = ()

    @classmethod
    def from_table(cls, table: Mapping[str, Any], build, where: str) -> HistorySettings:
        table = dict(table)
        pins = table.pop("reference", {})
        if not isinstance(pins, dict):
            raise UsageError("reference must be a table: engine id = night or list of recordings")
        reference = []
        for engine, pin in sorted(pins.items()):
            if isinstance(pin, str):
                _night(pin, f"reference {engine}")
            elif not (isinstance(pin, list) and pin and all(isinstance(p, str) for p in pin)):
                raise UsageError(f"reference {engine}: expected a night \"YYYY-MM-DD\" or a list of "
                                 f"recording stems, got {pin!r}")
            reference.append((engine, pin if isinstance(pin, str) else tuple(pin)))
        return cls(chart=build(DriftSettings, table, where), reference=tuple(reference))

    def pin(self, engine_id: str | None) -> ReferencePin | None:
        return dict(self.reference).get(engine_id) if engine_id is not None else None


def _night(text: str, where: str) -> date:
    try:
        return date.fromisoformat(text)
    except ValueError:
        raise UsageError(f"{where}: {text!r} is not a night (YYYY-MM-DD)") from None


def night_of(started_at: str | None, source: Path) -> date:
    """The night a recording belongs to: its start's UTC date, else its file's mtime's."""
    if started_at:
        return datetime.fromisoformat(started_at).astimezone(UTC).date()
    try:
        return datetime.fromtimestamp(source.stat().st_mtime, UTC).date()
    except OSError:
        return datetime.now(UTC).date()


def history_entries(ctx: BatchContext) -> dict[str, Any]:
    """Recording → [identify key, night] of every recording the history will hold: the last
    history's entries (those of every recording with fits in OUT when the last history is not in
    place: :func:`kept_entries`), with tonight's recordings (those with fits) put over them."""
    entries = dict(ctx.previous.facts.get("history", {})) if ctx.previous is not None else kept_entries(ctx.out)
    for o in ctx.recordings:
        if "identify" in o.keys:
            entries[o.stem] = [o.keys["identify"], o.facts["ingest"]["night"]]
    return dict(sorted(entries.items()))


def kept_entries(out: Path) -> dict[str, Any]:
    """Recording → [identify key, night] of every recording whose fits are in OUT as its
    identify stage wrote them."""
    store = ManifestStore(out)
    entries = {}
    for stem in store.stems():
        ingest, identify = store.load("ingest", stem), store.load("identify", stem)
        if ingest is not None and identify is not None and identify.verdict(out).manifest is not None:
            entries[stem] = [identify.key, ingest.facts["night"]]
    return entries


def recording_rows(out: Path, stem: str, ingest: Mapping[str, Any]) -> pl.DataFrame:
    """A recording's fits (``OUT/<stem>/fits.parquet``) with the history's added columns, from
    its ingest stage's facts."""
    started = ingest.get("started_at")
    return pl.read_parquet(out / stem / FITS).with_columns(
        pl.lit(stem).alias("recording"),
        pl.lit(date.fromisoformat(ingest["night"]), dtype=pl.Date).alias("night"),
        pl.lit(datetime.fromisoformat(started).astimezone(UTC) if started else None,
               dtype=ADDED_COLUMNS["started_at"]).alias("started_at"),
        pl.lit(ingest["sha256"], dtype=pl.String).alias("source_sha256"),
    )


def tonight_rows(ctx: BatchContext) -> list[pl.DataFrame]:
    """Each recording's fits with the history's added columns, for the recordings with fits."""
    return [recording_rows(ctx.out, o.stem, o.facts["ingest"]) for o in ctx.recordings if "identify" in o.keys]


def previous_history(ctx: BatchContext) -> pl.DataFrame | None:
    """The history the last run left, or, when it is not in place as that run wrote it, the one
    rebuilt from the fits kept in OUT (said in one line, unless the runner has already named
    the damaged file); None on a first run."""
    current = ctx.out / DRIFT
    if ctx.previous is not None:
        return pl.read_parquet(current)
    stored = ManifestStore(ctx.out)
    had_history = current.exists() or stored.path("drift", None).exists()
    tonight = {o.stem for o in ctx.recordings if "identify" in o.keys}
    kept = {stem: stored.load("ingest", stem) for stem in kept_entries(ctx.out) if stem not in tonight}
    if had_history and not ctx.changed:
        ctx.notify(f"{current}: not as the last run left it (missing, or its manifest lost); rebuilt "
                   f"from the fits of {len(kept) + len(tonight)} recording(s) kept in {ctx.out}")
    frames = [recording_rows(ctx.out, stem, m.facts) for stem, m in kept.items()]
    return pl.concat(frames, how="diagonal_relaxed") if frames else None


def merged_history(previous: pl.DataFrame | None, tonight: list[pl.DataFrame]) -> pl.DataFrame:
    """``previous`` without the recordings in ``tonight``, plus ``tonight``, in :data:`ORDER`."""
    stems = [f["recording"][0] for f in tonight if f.height]
    frames = [f for f in tonight if f.height]
    if previous is not None and previous.height:
        frames.insert(0, previous.filter(~pl.col("recording").is_in(stems)))
    if not frames:
        return pl.DataFrame(schema={"recording": pl.String, "engine_id": pl.String,
                                    "actuator": pl.String, "t_start_s": pl.Float64, **ADDED_COLUMNS})
    return pl.concat(frames, how="diagonal_relaxed").sort(ORDER, nulls_last=True)


def reference_mask(rows: pl.DataFrame, engine_id: str | None,
                   settings: HistorySettings) -> tuple[pl.Series, str]:
    """Which of an engine's rows form its reference, and how the reference was chosen."""
    pin = settings.pin(engine_id)
    if isinstance(pin, str):
        mask, how = rows["night"] == _night(pin, "reference"), f"night {pin} (pinned)"
    elif pin:
        mask, how = rows["recording"].is_in(list(pin)), f"recordings {', '.join(pin)} (pinned)"
    else:
        mask, how = None, ""
    if mask is not None and not mask.any():
        mask, how = None, f"pinned reference {pin!r} has no windows; "
    if mask is None:
        first = rows["night"].min()
        mask, how = rows["night"] == first, f"{how}first night {first}"
    return mask & (rows["status"] == FitStatus.OK), how


def chart_history(history: pl.DataFrame, settings: HistorySettings) -> tuple[pl.DataFrame, dict[str, str]]:
    """The history with each engine's drift charted against its reference, and per engine how
    its reference was chosen."""
    if history.height == 0:
        return history, {}
    parts: list[pl.DataFrame] = []
    how: dict[str, str] = {}
    for (engine,), rows in history.group_by("engine_id", maintain_order=True):
        mask, how[str(engine)] = reference_mask(rows, engine, settings)
        charted = detect_drift(rows, reference=rows.filter(mask), settings=settings.chart)
        parts.append(charted.with_columns(mask.alias("drift_reference")))
    return pl.concat(parts, how="diagonal_relaxed").sort(ORDER, nulls_last=True), how


def update_history(ctx: BatchContext, target: Path) -> dict[str, Any]:
    """Write the new history to ``target``; returns the drift stage's facts."""
    history = merged_history(previous_history(ctx), tonight_rows(ctx))
    charted, references = chart_history(history, ctx.settings("drift"))
    charted.write_parquet(target)
    alarms = charted.filter(pl.col("drift_alarm")) if "drift_alarm" in charted.columns else charted.clear()
    return {
        "history": history_entries(ctx),
        "references": references,
        "rows": charted.height,
        "alarm_windows": alarms.height,
    }
