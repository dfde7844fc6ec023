"""The runner: every recording of an inbox through a pipeline's stages, once, safely.

It owns, for all stages alike:

- **caching** — each stage's content key (:mod:`vctlog.pipeline.cache`) is compared with the
  key in its manifest; a stage whose outputs are in place with the same key and the digests
  its manifest recorded is skipped, so a second run redoes nothing and a changed setting redoes
  only the stages downstream of it. An output changed since it was written (damaged, or
  swapped for another) is named in one line and its stage redone;
- **atomic writes** — a stage writes into a fresh temporary folder under ``OUT/.vctlog/tmp/``;
  the runner fsyncs each output and renames it into place, and writes the manifest last
  (:mod:`vctlog.pipeline.install`: in the background, in stage order, while the next stage
  computes; a recording is reported only once its installs are done). A run killed at any
  point (SIGKILL included) leaves every file either complete or absent, and a manifest only
  behind complete outputs: the next run redoes exactly what was not recorded;
- **parallelism** — recordings run as independent tasks on an executor
  (:mod:`vctlog.pipeline.executors`), each task running the recording's stages in order; the
  batch stages (drift, report) then run once in this process;
- **progress** — a bar over the recordings on a terminal, nothing when not one or when quiet;
- **errors** — a recording whose stage raises is failed with one line naming the file and the
  reason (on stderr as it happens, and in the report); the other recordings go on. The full
  traceback of an unexpected error goes to ``OUT/.vctlog/logs/<stem>.log``.

Only one run at a time may write an OUT (:mod:`vctlog.pipeline.lock`).
"""

from __future__ import annotations

import shutil
import sys
import time
import traceback
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from tqdm import tqdm

from vctlog.atomic import fsync_deferred
from vctlog.errors import BadRecording, UsageError, one_line, out_of_space
from vctlog.pipeline.cache import (
    STATE_DIR,
    Manifest,
    ManifestStore,
    Verdict,
    canonical,
    content_key,
)
from vctlog.pipeline.context import BatchContext, RecordingContext
from vctlog.pipeline.executors import Completed, Executor, InlineExecutor
from vctlog.pipeline.install import (
    Installer,
    InstallFailed,
    install,
    new_staging,
    staging,
)
from vctlog.pipeline.lock import OutputLock
from vctlog.pipeline.spec import PipelineSpec
from vctlog.pipeline.stages import (
    BATCH_ORDER,
    RECORDING_ORDER,
    STAGES,
    BatchStage,
    RecordingStage,
    side_inputs,
)
from vctlog.recording import ChannelMap, find_recordings, recording_sha256
from vctlog.recording.locate import inbox_recording
from vctlog.recording.types import RecordingMeta

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
OK, FAILED = "ok", "failed"


@dataclass(frozen=True)
class RecordingTask:
    """One recording to take through the pipeline's per-recording stages."""

    source: Path
    stem: str
    sha256: str
    side_inputs: Mapping[str, str | None]
    """The recording's side inputs (name → digest, None when absent): see :func:`side_inputs`."""
    out: Path
    spec: PipelineSpec
    verified: Mapping[str, Manifest] = field(default_factory=dict)
    """The manifests of the stages the plan found done (outputs checked against their
    digests): the task takes their facts and does not read the outputs again."""
    channel_map: ChannelMap | None = None
    """The map naming the recording's channels (None: vctlog's own names)."""


@dataclass(frozen=True)
class RecordingOutcome:
    """Where one recording stands after a run.

    ``keys``/``facts``: the content key and facts of every stage whose outputs are in place for
    it (done now or before). ``ran``: the stages run in this pass. For a failed recording,
    ``failed_stage`` and ``reason`` say where and why, ``error_path`` the file to blame.
    """

    stem: str
    source: Path
    status: str
    keys: Mapping[str, str] = field(default_factory=dict)
    facts: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    ran: tuple[str, ...] = ()
    seconds: Mapping[str, float] = field(default_factory=dict)
    """Wall time of each stage run in this pass; its install runs in the background, beside
    the next stage, and is not counted."""
    failed_stage: str | None = None
    reason: str = ""
    error_path: Path | None = None

    @property
    def ok(self) -> bool:
        return self.status == OK

    @property
    def error_line(self) -> str:
        return f"{self.error_path or self.source}: {self.reason}"


@dataclass(frozen=True)
class BatchOutcome:
    """A batch stage's result: its key (done now or before), whether it ran, its failure."""

    stage: str
    key: str | None
    ran: bool
    reason: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.reason


@dataclass(frozen=True)
class RunSummary:
    """What a run did: the recordings' outcomes (sorted by stem) and the batch stages'."""

    out: Path
    recordings: tuple[RecordingOutcome, ...]
    batch: tuple[BatchOutcome, ...]

    @property
    def exit_status(self) -> int:
        ok = all(r.ok for r in self.recordings) and all(b.ok for b in self.batch)
        return EXIT_OK if ok else EXIT_FAILED

    @property
    def ran(self) -> dict[str, int]:
        """Stage name → how many times it ran in this pass."""
        counts: dict[str, int] = {}
        for r in self.recordings:
            for s in r.ran:
                counts[s] = counts.get(s, 0) + 1
        for b in self.batch:
            if b.ran:
                counts[b.stage] = counts.get(b.stage, 0) + 1
        return counts


# -- keys -------------------------------------------------------------------------------------

def stage_settings(stage: RecordingStage | BatchStage, spec: PipelineSpec) -> dict[str, Any]:
    return {section: spec.section(section) for section in stage.sections}


def recording_key(stage: RecordingStage, spec: PipelineSpec, sha256: str,
                  side: Mapping[str, str | None], keys: Mapping[str, str]) -> str:
    """Content key of ``stage`` for a recording with source digest ``sha256``, side inputs
    ``side`` (:func:`~vctlog.pipeline.stages.side_inputs`) and upstream ``keys`` (which must
    hold every ``needs`` and every ``uses`` the pipeline runs)."""
    if not stage.needs:
        inputs: dict[str, Any] = {"source_sha256": sha256, "side_inputs": dict(side)}
    else:
        inputs = {n: keys[n] for n in (*stage.needs, *stage.uses) if spec.has(n)}
    return content_key(stage.name, stage_settings(stage, spec), inputs)


def _output_paths(stage: RecordingStage, stem: str) -> tuple[str, ...]:
    """``stage``'s outputs for ``stem``, relative to OUT (as its manifest records them)."""
    return tuple(f"{stem}/{name}" for name in stage.outputs(stem))


def recording_stages(spec: PipelineSpec) -> list[RecordingStage]:
    return [STAGES[n] for n in RECORDING_ORDER if spec.has(n)]


# -- one recording (runs on a worker) -----------------------------------------------------------

def run_recording(task: RecordingTask) -> RecordingOutcome:
    """Take one recording through the per-recording stages not yet done; never raises for the
    recording's own problems (they make a failed outcome)."""
    store = ManifestStore(task.out)
    keys: dict[str, str] = {}
    facts: dict[str, Mapping[str, Any]] = {}
    ran: list[str] = []
    seconds: dict[str, float] = {}
    with Installer() as installer:
        try:
            outcome = _run_stages(task, store, installer, keys, facts, ran, seconds)
            installer.settle()  # the outcome vouches for outputs in place
        except InstallFailed as exc:  # the recording fails there, whatever ran after it
            _log_traceback(task, exc.stage)
            order = [s.name for s in recording_stages(task.spec)]
            before = set(order[: order.index(exc.stage)])

            def kept(d: Mapping[str, Any]) -> dict[str, Any]:
                return {k: v for k, v in d.items() if k in before}

            reason = f"{exc.stage} failed: {type(exc.error).__name__}: {exc.error}"
            return _failed(task, exc.stage, reason, kept(keys), kept(facts), [r for r in ran if r in before],
                           kept(seconds), None)
    return outcome


def _run_stages(task: RecordingTask, store: ManifestStore, installer: Installer, keys: dict[str, str],
                facts: dict[str, Mapping[str, Any]], ran: list[str], seconds: dict[str, float]) -> RecordingOutcome:
    memo: dict[str, Any] = {}
    # what the task's stages hand each other on disk (ingest's spilled channels), gone with it
    with staging(task.out, f"{task.stem}.task") as scratch:
        for stage in recording_stages(task.spec):
            installer.check()  # a failed install ends the task: no point computing what follows
            key = recording_key(stage, task.spec, task.sha256, task.side_inputs, keys)
            done = task.verified.get(stage.name)
            if done is None or done.key != key:
                start = time.perf_counter()
                try:
                    facts[stage.name] = _run_recording_stage(stage, task, key, facts, memo, scratch, store, installer)
                except BadRecording as exc:
                    return _failed(task, stage.name, exc.reason, keys, facts, ran, seconds, exc.path)
                except InstallFailed:
                    raise
                except OutOfSpace as exc:
                    return _failed(task, stage.name, str(exc), keys, facts, ran, seconds, None)
                except Exception as exc:  # a stage's bug must not take the batch down
                    _log_traceback(task, stage.name)
                    reason = f"{stage.name} failed: {type(exc).__name__}: {exc}"
                    return _failed(task, stage.name, reason, keys, facts, ran, seconds, None)
                seconds[stage.name] = time.perf_counter() - start
                ran.append(stage.name)
            else:
                facts[stage.name] = done.facts
            keys[stage.name] = key
        return RecordingOutcome(task.stem, task.source, OK, dict(keys), dict(facts), tuple(ran), dict(seconds))


def _run_recording_stage(stage: RecordingStage, task: RecordingTask, key: str,
                         facts: Mapping[str, Mapping[str, Any]], memo: dict[str, Any], scratch: Path,
                         store: ManifestStore, installer: Installer) -> Mapping[str, Any]:
    """Run ``stage`` into a staging folder and queue the install of its outputs and manifest."""
    out_dir = task.out / task.stem
    names = stage.outputs(task.stem)
    for n in names:
        memo.pop(n, None)  # the stage replaces them: what was loaded before is stale
    tmp = new_staging(task.out, f"{task.stem}.{stage.name}")
    ctx = RecordingContext(
        stem=task.stem, source=task.source, source_sha256=task.sha256, side_inputs=task.side_inputs,
        spec=task.spec,
        out_dir=out_dir, staged={n: tmp / n for n in names}, facts=dict(facts), memo=memo,
        settle=installer.settle, channel_map=task.channel_map, scratch=scratch,
    )
    try:
        with fsync_deferred():  # install() makes the staged files durable
            result = dict(stage.run(ctx))
    except Exception as exc:
        # (the disk is checked before the staged files go: a writer's error need not say why)
        full = None if isinstance(exc, BadRecording) else out_of_space(task.out, exc)
        shutil.rmtree(tmp, ignore_errors=True)
        if full is not None:
            raise OutOfSpace(f"{stage.name} failed: {full}") from exc
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    recorded = canonical(result)  # as it is now: later stages share the dict

    def install_and_vouch() -> None:
        written = install(ctx.staged, out_dir, task.out)
        store.save(Manifest(stage.name, key, written, recorded), task.stem)

    installer.submit(stage.name, tmp, install_and_vouch)
    return result


class OutOfSpace(Exception):
    """A stage failed because the device of OUT is full (its message says so, in one line)."""


def _failed(task, stage, reason, keys, facts, ran, seconds, path) -> RecordingOutcome:
    return RecordingOutcome(task.stem, task.source, FAILED, dict(keys), dict(facts), tuple(ran),
                            dict(seconds), stage, reason, path)


def _log_traceback(task: RecordingTask, stage: str) -> None:
    _append_traceback(task.out / STATE_DIR / "logs" / f"{task.stem}.log", f"{task.source} · stage {stage}")


def _append_traceback(log: Path, header: str) -> None:
    """The exception being handled, under ``--- header``, appended to the file ``log``."""
    try:
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(f"--- {header}\n{traceback.format_exc()}\n")
    except OSError:
        pass  # the error line still reaches stderr and the report


# -- the whole run ------------------------------------------------------------------------------

def run_pipeline(spec: PipelineSpec, inbox: Path, out: Path, executor: Executor | None = None, *,
                 progress: bool = False, err: TextIO | None = None,
                 channel_map: ChannelMap | None = None) -> RunSummary:
    """Run ``spec`` on every recording in ``inbox`` into ``out``, their channels named as
    ``channel_map`` says (vctlog's own names when None).

    Failures are written to ``err`` (stderr by default) as they happen, one line each, and so
    are outputs found changed since they were written (they are redone). Raises UsageError
    when the inbox is not a folder, ``out`` cannot be written or another run holds it.
    """
    err = sys.stderr if err is None else err
    executor = InlineExecutor() if executor is None else executor
    inbox, out = Path(inbox), Path(out)
    sources = find_recordings(inbox)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: --out must be a folder, and this is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from None
    with OutputLock(out), executor:
        shutil.rmtree(out / STATE_DIR / "tmp", ignore_errors=True)  # a killed run's leftovers
        store = ManifestStore(out)
        planned = list(_plan(spec, sources, inbox, out, store, lambda line: _say(line, err), channel_map))
        tasks = [p for p in planned if isinstance(p, RecordingTask)]
        outcomes = [p for p in planned if isinstance(p, RecordingOutcome)]
        for o in outcomes:
            if not o.ok:
                _say(o.error_line, err)
        bar = tqdm(total=len(tasks), desc="nightly", unit="rec", disable=not progress, leave=False,
                   dynamic_ncols=True, file=sys.stderr)
        with bar:
            for done in executor.map_unordered(run_recording, tasks):
                outcome = _outcome(done)
                outcomes.append(outcome)
                bar.update(1)
                bar.set_postfix_str(one_line(outcome.stem), refresh=False)
                if not outcome.ok:
                    bar.write(f"vctlog: {one_line(outcome.error_line)}", file=err)
        recordings = tuple(sorted(outcomes, key=lambda o: (o.stem, str(o.source))))
        batch = _run_batch(spec, out, recordings, store, err)
    return RunSummary(out, recordings, batch)


def _say(line: str, err: TextIO) -> None:
    print(f"vctlog: {one_line(line)}", file=err)


def _outcome(done: Completed[RecordingTask]) -> RecordingOutcome:
    if done.crash is None:
        return done.result
    t = done.item
    return RecordingOutcome(t.stem, t.source, FAILED, failed_stage="worker", reason=done.crash)


def reserved_stems() -> frozenset[str]:
    """Stems that ``OUT/<stem>/`` would collide with (the batch stages' outputs, the bookkeeping
    folder), casefolded: on a case-insensitive file system ``Report.html`` is ``report.html``."""
    names = {STATE_DIR, *(o for s in STAGES.values() if isinstance(s, BatchStage) for o in s.outputs)}
    return frozenset(n.casefold() for n in names)


def _changed_line(out: Path, changed: tuple[str, ...], stage: str) -> str:
    names = ", ".join(str(out / rel) for rel in changed)
    return f"{names}: changed since this vctlog wrote it (its digest differs from the manifest's); {stage} is redone"


def _plan(spec: PipelineSpec, sources: list[Path], inbox: Path, out: Path, store: ManifestStore, say,
          channel_map: ChannelMap | None = None):
    """Per recording: a task when some stage is not done, else its outcome from the manifests
    (and a failed outcome for a recording that cannot even be located or digested). Every
    stage's outputs are checked against their digests here, once; ``say`` names those changed."""
    by_stem: dict[str, list[Path]] = {}
    for source in sources:
        by_stem.setdefault(RecordingMeta(source=source, sha256="").stem, []).append(source)
    reserved = reserved_stems()
    for stem, group in sorted(by_stem.items()):
        if len(group) > 1:
            names = ", ".join(p.name for p in group)
            for source in group:
                yield RecordingOutcome(stem, source, FAILED, failed_stage="ingest",
                                       reason=f"more than one recording has the stem {stem!r} "
                                              f"({names}); rename all but one")
            continue
        source = group[0]
        if stem.casefold() in reserved:
            yield RecordingOutcome(stem, source, FAILED, failed_stage="ingest",
                                   reason=f"its stem {stem!r} is the name of a batch output or folder in "
                                          f"OUT (OUT/{stem}); rename the recording")
            continue
        try:
            files = inbox_recording(source, inbox)
            sha, side = recording_sha256(files), side_inputs(files, channel_map)
        except BadRecording as exc:
            yield RecordingOutcome(stem, source, FAILED, failed_stage="ingest", reason=exc.reason,
                                   error_path=exc.path)
            continue
        except OSError as exc:
            yield RecordingOutcome(stem, source, FAILED, failed_stage="ingest",
                                   reason=f"cannot read the file ({exc.strerror or exc})",
                                   error_path=Path(exc.filename) if exc.filename else None)
            continue
        keys: dict[str, str] = {}
        verified: dict[str, Manifest] = {}
        for stage in recording_stages(spec):
            keys[stage.name] = recording_key(stage, spec, sha, side, keys)
            verdict = store.verdict(stage.name, stem, keys[stage.name], _output_paths(stage, stem))
            if verdict.changed:
                say(_changed_line(out, verdict.changed, stage.name))
            if verdict.manifest is not None:
                verified[stage.name] = verdict.manifest
        if len(verified) == len(keys):
            yield RecordingOutcome(stem, source, OK, keys, {n: m.facts for n, m in verified.items()})
        else:
            yield RecordingTask(source, stem, sha, side, out, spec, verified, channel_map)


def _run_batch(spec: PipelineSpec, out: Path, recordings: tuple[RecordingOutcome, ...],
               store: ManifestStore, err: TextIO) -> tuple[BatchOutcome, ...]:
    results: list[BatchOutcome] = []
    keys: dict[str, str] = {}
    facts: dict[str, Mapping[str, Any]] = {}
    problems: list[str] = []
    for name in BATCH_ORDER:
        if not spec.has(name):
            continue
        stage: BatchStage = STAGES[name]
        lost = [n for n in stage.needs if n in BATCH_ORDER and n not in keys]
        if lost:
            results.append(BatchOutcome(name, None, False, f"{name} not run: {', '.join(lost)} failed"))
            continue
        start = time.perf_counter()
        previous = store.load(name, None)
        verdict = previous.verdict(out) if previous is not None else Verdict(None)
        if verdict.changed:
            _say(_changed_line(out, verdict.changed, name), err)
        ctx = BatchContext(out, spec, recordings, verdict.manifest, {}, dict(keys), dict(facts), tuple(problems),
                           notify=lambda line: _say(line, err), changed=verdict.changed)
        try:
            key = content_key(name, stage_settings(stage, spec), stage.key_inputs(ctx))
            if verdict.manifest is not None and verdict.manifest.key == key:
                ran, facts[name] = False, verdict.manifest.facts
            else:
                ran, facts[name] = True, _run_batch_stage(stage, ctx, key, store)
        except Exception as exc:  # a batch stage's bug: reported, the run goes on without it
            _log_batch_traceback(out, name)
            full = out_of_space(out, exc)
            reason = f"{name} failed: {full or f'{type(exc).__name__}: {exc}'}"
            _say(f"{out}: {reason}", err)
            problems.append(reason)
            results.append(BatchOutcome(name, None, False, reason, time.perf_counter() - start))
            continue
        keys[name] = key
        results.append(BatchOutcome(name, key, ran, "", time.perf_counter() - start))
    return tuple(results)


def _log_batch_traceback(out: Path, stage: str) -> None:
    _append_traceback(out / STATE_DIR / "logs" / "batch.log", f"stage {stage}")


def _run_batch_stage(stage: BatchStage, probe: BatchContext, key: str,
                     store: ManifestStore) -> Mapping[str, Any]:
    out = probe.out
    with staging(out, stage.name) as tmp:
        ctx = replace(probe, staged={n: tmp / n for n in stage.outputs})
        with fsync_deferred():
            result = dict(stage.run(ctx))
        written = install(ctx.staged, out, out)
    store.save(Manifest(stage.name, key, written, result), None)
    return result
