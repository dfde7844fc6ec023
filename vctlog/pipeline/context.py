"""What a stage sees when it runs: its recording or batch, settings, inputs and temporary outputs.

The runner builds a context for every stage it runs; the stage reads through it (each input
loaded once per task) and writes every declared output to the temporary path it gives.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import polars as pl

from vctlog.outputs import CHANNELS
from vctlog.recording import ChannelMap

if TYPE_CHECKING:
    from vctlog.channels import ChannelSource
    from vctlog.pipeline.cache import Manifest
    from vctlog.pipeline.runner import RecordingOutcome
    from vctlog.pipeline.spec import PipelineSpec



@dataclass(frozen=True)
class RecordingContext:
    """What a per-recording stage sees: its recording, settings, inputs and temporary outputs."""

    stem: str
    source: Path
    source_sha256: str
    """Digest of the source as planned: the one in ``ingest``'s key."""
    side_inputs: Mapping[str, str | None]
    """Digests of the side inputs as planned (name → digest, None when absent): also in
    ``ingest``'s key (:func:`vctlog.pipeline.stages.side_inputs`)."""
    spec: PipelineSpec
    out_dir: Path
    """``OUT/<stem>``: where the completed outputs of this recording's stages are."""
    staged: Mapping[str, Path]
    """This stage's output name → the temporary path to write it to."""
    facts: Mapping[str, Mapping[str, Any]]
    """Facts of the stages already done for this recording (stage name → facts)."""
    memo: dict[str, Any] = field(default_factory=dict)
    """Inputs already loaded by an earlier stage of the same task (shared between contexts)."""
    settle: Callable[[], None] = lambda: None
    """Waits until the outputs of this task's earlier stages are installed (the runner installs
    them in the background)."""
    channel_map: ChannelMap | None = None
    """The map naming the recording's channels (None: vctlog's own names)."""
    scratch: Path | None = None
    """A folder of this task's, removed when it ends: what its stages hand each other on disk."""

    def settings(self, section: str) -> Any:
        return self.spec.section(section)

    def output(self, name: str) -> Path:
        return self.staged[name]

    def input(self, name: str) -> Path:
        self.settle()
        return self.out_dir / name

    def loaded(self, name: str, value: Any) -> None:
        """Hand the later stages of this task an output of this stage as they would load it
        (a failed stage ends its task, and the memo with it)."""
        if name not in self.staged:
            raise ValueError(f"{name} is not an output of this stage")
        self.memo[name] = value

    def write_table(self, name: str, table: pl.DataFrame) -> None:
        """Write the Parquet output ``name`` and hand it to the later stages of this task, as
        :meth:`table` would read it back (Parquet keeps these tables' values and dtypes)."""
        table.write_parquet(self.output(name))
        self.loaded(name, table)

    def channel_source(self) -> ChannelSource:
        """The recording's channels as an earlier stage of this task left them (in memory, or
        spilled in :attr:`scratch`), else the channels file opened to go through piece by piece."""
        from vctlog.channels import open_channels

        return self.memo[CHANNELS] if CHANNELS in self.memo else open_channels(self.input(CHANNELS))

    def table(self, name: str) -> pl.DataFrame:
        """A Parquet output of an earlier stage, read once per task."""
        if name not in self.memo:
            self.memo[name] = pl.read_parquet(self.input(name))
        return self.memo[name]

    def lazy_table(self, name: str) -> pl.LazyFrame:
        """A Parquet output of an earlier stage, scanned from its file to be read in batches."""
        return pl.scan_parquet(self.input(name))


@dataclass(frozen=True)
class BatchContext:
    """What a batch stage sees: every recording's outcome, the previous manifest, its outputs."""

    out: Path
    spec: PipelineSpec
    recordings: tuple[RecordingOutcome, ...]
    previous: Manifest | None
    """This stage's manifest from the last run that completed it, when its outputs are in place
    as that run wrote them (else None)."""
    staged: Mapping[str, Path]
    upstream: Mapping[str, str]
    """Content keys of the batch stages done in this pass (stage name → key)."""
    upstream_facts: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    problems: tuple[str, ...] = ()
    """Why earlier batch stages of this pass failed."""
    notify: Callable[[str], None] = lambda line: None
    """Tells the user one line (on stderr), e.g. that a damaged output was rebuilt."""
    changed: tuple[str, ...] = ()
    """This stage's outputs (relative to OUT) found changed since they were written, which the
    runner has named already."""

    def settings(self, section: str) -> Any:
        return self.spec.section(section)

    def output(self, name: str) -> Path:
        return self.staged[name]

    def facts_of(self, stage: str) -> Mapping[str, Any]:
        """Facts of a batch stage done in this pass (empty when it is not)."""
        return self.upstream_facts.get(stage, {})
