"""The channels file: a recording's estimated states as an MCAP, written and read back.

One MCAP holds, on the bench controller's 10 ms ticks, ``/vct/inlet`` and ``/vct/exhaust``
(whichever actuators the recording has) and ``/engine``, plus ``/crank/events`` with one message
per raw crank event, and a metadata record ``recording``. Messages are JSON (``json``) described
by the JSON Schemas shipped in ``schemas/`` (``jsonschema``); chunks are zstd-compressed and
CRC-checked, and a summary section (chunk indexes with their time spans, statistics) lets
readers seek.

``log_time`` (and ``publish_time``) of every message is ``start_ns + round(t_s · 1e9)``: the
recording's start in ns since the Unix epoch (0 when unknown) plus the message's own ``t_s``.

Frames go in and come out with one column per message field, named as in the schema (the time
column is ``t_s`` on every topic, the crank raster's ``time_s`` included). Numbers are Float64,
flags Boolean, and JSON encoding round-trips every float exactly. A topic without messages is
not in the file (the MCAP writer creates channels on their first message), so reading returns an
empty ``/engine`` or ``/crank/events`` frame for it and leaves an actuator without ticks out.
"""

from __future__ import annotations

import io
import json
import operator
import struct
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from functools import cache
from itertools import chain
from pathlib import Path
from typing import Any, BinaryIO, Literal, cast

import foxglove
import numba
import numpy as np
import polars as pl
import zstandard
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, make_reader
from mcap.records import Chunk, ChunkIndex, Footer
from mcap.stream_reader import MAGIC_SIZE, get_chunk_data_stream, read_magic
from mcap.summary import Summary

import vctlog
from vctlog import ACTUATORS
from vctlog.atomic import atomic_path
from vctlog.errors import BadRecording
from vctlog.recording.stored import StoredColumn
from vctlog.recording.types import RecordingMeta
from vctlog.resources import resource_dir

TOPIC_INLET = "/vct/inlet"
TOPIC_EXHAUST = "/vct/exhaust"
TOPIC_ENGINE = "/engine"
TOPIC_CRANK = "/crank/events"
VCT_TOPICS = {"inlet": TOPIC_INLET, "exhaust": TOPIC_EXHAUST}
"""Actuator name → its topic, inlet first."""

def reading_column(actuator: str) -> str:
    """The ``/crank/events`` column of an actuator's crank-event readings (``ivo_deg``/``evo_deg``)."""
    return f"{ACTUATORS.get(actuator, actuator)}_deg"


SCHEMA_FILES = {
    TOPIC_INLET: "vctlog.VctState.v1.json",
    TOPIC_EXHAUST: "vctlog.VctState.v1.json",
    TOPIC_ENGINE: "vctlog.Engine.v1.json",
    TOPIC_CRANK: "vctlog.CrankEvent.v1.json",
}
"""Topic → the file in ``schemas/`` that describes its messages."""

METADATA_NAME = "recording"
METADATA_KEYS = ("source", "sha256", "engine_id", "bench_id", "started_at", "estimator_settings")
"""Keys the caller gives the ``recording`` metadata record (see :func:`recording_metadata`).
:func:`write_channels` adds ``vctlog_version`` and ``start_ns`` (the ``start_ns`` it was given)."""

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

_WRITE_OPTIONS = {
    "compression": MCAPCompression.Zstd,
    # Level 1 measured faster than zstd's default (3) on these messages and no larger; level 9
    # is 7 % smaller for 3× the time, level 19 15 % for 40×; 4 MiB chunks gain nothing.
    "compression_level": 1,
    # Compress on the calling thread: the ingest budget is one core.
    "compression_threads": 0,
    # Readers find messages by walking the chunks (see _chunk_frames); seeking by time goes
    # through the chunk indexes. A message index costs 16 uncompressed bytes per message, as
    # much as the compressed messages themselves.
    "emit_message_indexes": False,
    "calculate_chunk_crcs": True,
    "calculate_data_section_crc": True,
    "calculate_summary_section_crc": True,
}
_SLAB = 1 << 16
"""Messages (about) encoded as JSON and turned into Python objects at a time while writing: the
memory this takes does not grow with the recording."""

PIECE_S = 600.0
"""Seconds of recording in a piece (:meth:`Channels.pieces`): about 11 MB of channels for two
actuators, so that a stage going through a recording piece by piece holds a few tens of MB
whatever the recording's length."""


_MESSAGE_HEAD = 1 + 8 + 2 + 4 + 8 + 8
"""Bytes before a Message record's data: opcode, length, channel id, sequence, two times."""
_DATA_END_SIZE = 1 + 8 + 4


@dataclass(frozen=True)
class Field:
    """One message field as its JSON Schema declares it."""

    name: str
    kind: Literal["number", "boolean"]
    nullable: bool
    required: bool
    minimum: float | None = None
    maximum: float | None = None

    @property
    def dtype(self) -> type[pl.DataType]:
        return pl.Float64 if self.kind == "number" else pl.Boolean


@dataclass(frozen=True)
class MessageSchema:
    """A message type: its MCAP schema name (the JSON Schema's title), ``$id``, bytes and fields."""

    name: str
    id: str
    data: bytes
    fields: tuple[Field, ...]
    """In the schema's order, which is the order of the keys in every message."""

    @property
    def required(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields if f.required)

    @property
    def polars_schema(self) -> dict[str, type[pl.DataType]]:
        return {f.name: f.dtype for f in self.fields}


@dataclass(frozen=True)
class Channels:
    """A channels file read back: one polars frame per topic, columns named as the message fields.

    What :func:`vctlog.estimate_channels` returns and :func:`vctlog.read_channels` reads back
    from a ``channels.mcap``: the Kalman estimates of each actuator on the controller's 10 ms
    ticks, the engine channels on the same ticks and the raw crank events. Every frame's time
    column is ``t_s`` (s since the recording's start).

    Parameters
    ----------
    actuators : dict of str to polars.DataFrame
        ``inlet``/``exhaust`` → its ``/vct/*`` frame, for the actuators the file holds:
        ``t_s``, ``position_deg`` and ``position_std_deg`` (deg), ``velocity_deg_s`` and
        ``velocity_std_deg_s`` (deg/s), ``measured_deg``, ``reference_deg`` (deg), ``duty``
        (fraction 0–1), ``valid`` and ``at_stop`` (bool).
    engine : polars.DataFrame
        ``/engine`` on the ticks: ``t_s``, ``engine_speed_rpm``, ``map_kpa``, ``oil_temp_c`` (°C).
    crank : polars.DataFrame
        ``/crank/events``, one row per crank event: ``t_s``, ``crank_deg``,
        ``engine_speed_rpm`` and the readings ``ivo_deg``/``evo_deg`` (deg).
    metadata : dict of str to str
        The ``recording`` metadata record: source, sha256, ids, start and the estimator's
        settings (JSON).
    start_ns : int
        Recording start, ns since the Unix epoch (0 when unknown): ``log_time − t_s·1e9``.

    Examples
    --------
    >>> import polars as pl
    >>> from vctlog.channels import Channels
    >>> inlet = pl.DataFrame({"t_s": [0.0, 0.01, 0.02], "position_deg": [10.0, 10.2, 10.4]})
    >>> ch = Channels(actuators={"inlet": inlet}, engine=pl.DataFrame({"t_s": [0.0, 0.01, 0.02]}),
    ...               crank=pl.DataFrame({"t_s": [0.0, 0.02]}), metadata={"source": "bench_01.mf4"},
    ...               start_ns=0)
    >>> list(ch.actuators), ch.actuators["inlet"].height
    (['inlet'], 3)
    """

    actuators: dict[str, pl.DataFrame]
    """``inlet``/``exhaust`` → its ``/vct/*`` frame, for the actuators the file holds."""
    engine: pl.DataFrame
    crank: pl.DataFrame
    metadata: dict[str, str]
    """The ``recording`` metadata record."""
    start_ns: int
    """Recording start, ns since the Unix epoch (0 when unknown): ``log_time − t_s·1e9``."""

    @property
    def ticks(self) -> dict[str, int]:
        """Actuator → its number of ticks (as :attr:`ChannelsFile.ticks`)."""
        return {a: f.height for a, f in self.actuators.items()}

    def pieces(self, piece_s: float = PIECE_S) -> Iterator[Channels]:
        """These channels in consecutive stretches of ``piece_s`` (s), as
        :meth:`ChannelsFile.pieces` reads them from a file: see there."""
        frames = [*self.actuators.values(), self.engine, self.crank]
        for bounds in piece_bounds([f["t_s"].to_numpy() for f in frames], piece_s):
            yield self._with([f.slice(i, j - i) for f, (i, j) in zip(frames, bounds, strict=True)])

    def _with(self, parts: list[pl.DataFrame]) -> Channels:
        """These channels' metadata with ``parts`` (one per actuator, then engine and crank)."""
        *actuators, engine, crank = parts
        return Channels(actuators=dict(zip(self.actuators, actuators, strict=True)), engine=engine,
                        crank=crank, metadata=self.metadata, start_ns=self.start_ns)


def piece_bounds(times: list[np.ndarray | StoredColumn], piece_s: float) -> Iterator[list[tuple[int, int]]]:
    """Where the pieces of a recording's topics lie: for each piece k (``k·piece_s <= t_s <
    (k+1)·piece_s``), the row range (start, end) of every topic, given each topic's ``t_s``
    (s, sorted; an array or a column left in its file); pieces without any rows are skipped."""
    if not piece_s > 0:
        raise ValueError(f"piece_s must be > 0 s, got {piece_s}")
    firsts = [t[0] for t in times if t.size]
    if not firsts:
        return
    last = max(t[-1] for t in times if t.size)
    for k in range(int(np.floor(min(firsts) / piece_s)), int(np.floor(last / piece_s)) + 1):
        bounds = [t.searchsorted([k * piece_s, (k + 1) * piece_s], side="left") for t in times]
        if any(j > i for i, j in bounds):
            yield [(int(i), int(j)) for i, j in bounds]


def window_slicer(frame: pl.DataFrame) -> Callable[[float, float], pl.DataFrame]:
    """The rows of ``frame`` with ``t0 <= t_s < t1``, as a function of ``(t0, t1)`` (s): found
    by bisection when ``t_s`` is sorted (a recording's ticks are), by a filter otherwise."""
    t = frame["t_s"].cast(pl.Float64).to_numpy()
    if np.all(t[1:] >= t[:-1]) and not np.isnan(t[:1]).any():
        def part(t0: float, t1: float) -> pl.DataFrame:
            i, j = np.searchsorted(t, [t0, t1], side="left")
            return frame.slice(int(i), int(j - i))
    else:
        def part(t0: float, t1: float) -> pl.DataFrame:
            return frame.filter((pl.col("t_s") >= t0) & (pl.col("t_s") < t1))
    return part


@cache
def message_schema(file_name: str) -> MessageSchema:
    """The message type described by ``schemas/<file_name>``."""
    data = (resource_dir("schemas") / file_name).read_bytes()
    doc = json.loads(data)
    required = set(doc["required"])
    return MessageSchema(
        name=doc["title"],
        id=doc["$id"],
        data=data,
        fields=tuple(_field(name, spec, name in required) for name, spec in doc["properties"].items()),
    )


def _field(name: str, spec: Mapping[str, object], required: bool) -> Field:
    types = spec["type"] if isinstance(spec["type"], list) else [spec["type"]]
    kinds = [t for t in types if t != "null"]
    if len(kinds) != 1 or kinds[0] not in ("number", "boolean"):
        raise ValueError(f"schema field {name}: type {spec['type']!r} is not number/boolean (or null)")
    return Field(
        name=name,
        kind=kinds[0],
        nullable="null" in types,
        required=required,
        minimum=spec.get("minimum"),
        maximum=spec.get("maximum"),
    )


def recording_start_ns(meta: RecordingMeta) -> int:
    """The recording's start in whole ns since the Unix epoch, or 0 when the file does not say."""
    if meta.started_at is None:
        return 0
    # Integer arithmetic: datetime.timestamp() is a float and loses sub-µs digits at epoch scale.
    return (meta.started_at - datetime(1970, 1, 1, tzinfo=UTC)) // timedelta(microseconds=1) * 1000


def recording_metadata(meta: RecordingMeta, estimator_settings: Mapping[str, object]) -> dict[str, str]:
    """The ``recording`` metadata record for a recording and the estimator settings used on it.

    Missing ids and start time are empty strings; the settings are JSON text (sorted keys).
    """
    return {
        "source": meta.source.name,
        "sha256": meta.sha256,
        "engine_id": meta.engine_id or "",
        "bench_id": meta.bench_id or "",
        "started_at": meta.started_at.isoformat() if meta.started_at else "",
        "estimator_settings": json.dumps(dict(estimator_settings), sort_keys=True),
    }


def write_channels(
    path: Path,
    *,
    actuators: Mapping[str, pl.DataFrame],
    engine: pl.DataFrame,
    crank: pl.DataFrame,
    metadata: Mapping[str, str],
    start_ns: int = 0,
) -> Channels:
    """Write a channels file at ``path``; return its content as :func:`read_channels` gives it.

    ``actuators``: ``inlet``/``exhaust`` (those present) → one row per 10 ms tick with the
    ``vctlog.VctState`` fields (``t_s`` s, ``position_deg``, ``velocity_deg_s``,
    ``velocity_std_deg_s``, ``measured_deg`` (null/NaN where there is none), ``reference_deg``,
    ``duty``, ``valid``, optionally ``position_std_deg`` and ``at_stop``). ``engine``: one row per
    tick with ``t_s``, ``engine_speed_rpm``, ``map_kpa``, ``oil_temp_c``. ``crank``: one row per
    crank event with ``t_s`` (the recording's ``time_s``), ``crank_deg``, ``engine_speed_rpm``,
    ``ivo_deg``, ``evo_deg``; the timing column of an actuator not in ``actuators`` may be left
    out and is written null. Columns outside a topic's schema are refused; in nullable fields NaN
    and inf are written as null. ``metadata`` holds :data:`METADATA_KEYS`. ``start_ns``: recording
    start, ns since the Unix epoch (0 when unknown).

    Raises ``ValueError`` for frames or metadata the schemas do not allow, before touching disk.
    The file appears whole or not at all: it is written under a temporary name in the same
    folder and renamed over ``path`` only once complete.
    """
    channels = Channels(actuators=dict(actuators), engine=engine, crank=crank, metadata=dict(metadata),
                        start_ns=start_ns)
    return cast(Channels, write_channel_pieces(path, [channels], actuators=tuple(actuators),
                                               metadata=metadata, start_ns=start_ns, keep=True))


def write_channel_pieces(path: Path, pieces: Iterable[Channels], *, actuators: Sequence[str],
                         metadata: Mapping[str, str], start_ns: int, keep: bool,
                         spill: Path | None = None) -> Channels | SpilledChannels | None:
    """Write a channels file at ``path`` from ``pieces``: consecutive stretches of the
    recording's topics in time order (as :meth:`Channels.pieces` cuts them), each holding the
    frames :func:`write_channels` takes for ``actuators``, conformed and written as it comes,
    so that memory holds one piece. ``metadata`` and ``start_ns`` as there. With ``keep``,
    return the channels as :func:`write_channels` does (the pieces joined); with ``spill`` (an
    existing folder), write them there too and return them as :class:`SpilledChannels`; else
    None.

    Raises ``ValueError`` for metadata or a piece the schemas do not allow, or a piece that
    starts before the one before it ended (for the metadata and the first piece, before the
    file is begun); the file appears whole or not at all.
    """
    path = Path(path)
    unknown = sorted(set(actuators) - set(VCT_TOPICS))
    if unknown:
        raise ValueError(f"unknown actuators {unknown}; expected some of {list(VCT_TOPICS)}")
    if start_ns < 0:
        raise ValueError(f"start_ns must be ≥ 0 (ns since the Unix epoch), got {start_ns}")
    if keep and spill is not None:
        raise ValueError("keep the channels or spill them, not both")
    record = _recording_record(metadata, start_ns)
    topics = _topics(actuators)
    kept: dict[str, list[pl.DataFrame]] = {t: [] for t in topics}
    last_s = -np.inf
    spilled = _Spill(Path(spill), topics) if spill is not None else None

    def ordered(piece: Channels) -> list[pl.DataFrame]:
        nonlocal last_s
        frames = {VCT_TOPICS[a]: piece.actuators[a] for a in VCT_TOPICS if a in actuators}
        frames[TOPIC_ENGINE] = piece.engine
        frames[TOPIC_CRANK] = _with_absent_timings(piece.crank, actuators)
        fields = {t: _conformed(t, frames[t], message_schema(SCHEMA_FILES[t])) for t in topics}
        for topic, f in fields.items():
            _check_log_times(topic, f, start_ns)
        # The messages' JSON holds each float's shortest round-trip form, so the conformed frames
        # are what a reader decodes — in the file's (log time) order: the next stage can start
        # from them instead of the file.
        out = [_in_file_order(fields[t], start_ns) for t in topics]
        spans = [(f["t_s"][0], f["t_s"][-1]) for f in out if f.height]
        if spans and min(a for a, _ in spans) < last_s:
            raise ValueError(f"a piece starts at t_s={min(a for a, _ in spans)} s, before the one "
                             f"before it ended ({last_s} s): pieces go in time order")
        last_s = max([last_s, *(b for _, b in spans)])
        if keep:
            for t, f in zip(topics, out, strict=True):
                kept[t].append(f)
        if spilled is not None:
            spilled.add(out)
        return out

    conformed = map(ordered, pieces)
    # (the spill's files are closed whatever happens, the first piece's error included)
    with spilled or nullcontext():
        first = next(conformed, None)
        with atomic_path(path) as tmp:
            parts = conformed if first is None else chain([first], conformed)
            slabs = (slab for part in parts for slab in _message_slabs(part, start_ns))
            _write_mcap(tmp, topics, slabs, record)
    if spilled is not None:
        ticks = {a: spilled.rows[VCT_TOPICS[a]] for a in VCT_TOPICS if VCT_TOPICS[a] in spilled.rows}
        return SpilledChannels(folder=Path(spill), actuators=tuple(a for a, n in ticks.items() if n),
                               metadata=record, start_ns=start_ns, ticks={a: n for a, n in ticks.items() if n},
                               rows=dict(spilled.rows))
    if not keep:
        return None
    joined = {t: pl.concat(kept[t]) if kept[t] else _empty(t) for t in topics}
    as_read = {t: f if f.height else _empty(t) for t, f in joined.items()}
    return Channels(
        actuators={a: as_read[t] for a, t in VCT_TOPICS.items() if t in as_read and as_read[t].height},
        engine=as_read[TOPIC_ENGINE],
        crank=as_read[TOPIC_CRANK],
        metadata=record,
        start_ns=start_ns,
    )


def _in_file_order(fields: pl.DataFrame, start_ns: int) -> pl.DataFrame:
    """``fields`` as a reader gets them back: stably sorted by log time (already so when
    ``t_s`` increases, as a recording's does)."""
    if fields["t_s"].is_sorted():
        return fields
    return fields.sort(_log_time(start_ns), maintain_order=True)


def _log_time(start_ns: int) -> pl.Expr:
    """A message's ``log_time`` (ns): ``start_ns + round(t_s·1e9)``."""
    return (pl.col("t_s") * 1e9).round().cast(pl.Int64) + start_ns


def _with_absent_timings(crank: pl.DataFrame, actuators: Mapping[str, object]) -> pl.DataFrame:
    absent = [
        f"{prefix}_deg"
        for actuator, prefix in ACTUATORS.items()
        if actuator not in actuators and f"{prefix}_deg" not in crank.columns
    ]
    return crank.with_columns(pl.lit(None, pl.Float64).alias(c) for c in absent)


def _recording_record(metadata: Mapping[str, str], start_ns: int) -> dict[str, str]:
    missing = [k for k in METADATA_KEYS if k not in metadata]
    if missing:
        raise ValueError(f"recording metadata lacks {missing}")
    not_text = sorted(k for k, v in metadata.items() if not isinstance(k, str) or not isinstance(v, str))
    if not_text:
        raise ValueError(f"MCAP metadata values are strings; {not_text} are not")
    return {**metadata, "vctlog_version": vctlog.__version__, "start_ns": str(start_ns)}


def _check_log_times(topic: str, fields: pl.DataFrame, start_ns: int) -> None:
    if fields.height and not (
        0 <= round(fields["t_s"].min() * 1e9) + start_ns
        and round(fields["t_s"].max() * 1e9) + start_ns < 2**63
    ):
        raise ValueError(f"{topic}: start_ns + t_s·1e9 must lie in 0 … 2⁶³ ns (MCAP log times are unsigned)")


def _message_slabs(ordered: list[pl.DataFrame], start_ns: int) -> Iterator[pl.DataFrame]:
    """The messages of the topics' conformed fields (``ordered``: each in log-time order, one
    per topic) in file order, about :data:`_SLAB` at a time, so that their JSON is never all in
    memory: one row per message with ``channel`` (index into the topics), ``log_time`` (ns),
    ``data`` (JSON). Messages at the same log time go in topic order, then in their own order."""
    times = [f.select(_log_time(start_ns)).to_series().to_numpy() for f in ordered]
    step = max(_SLAB // len(ordered), 1)
    edges = max(times, key=len)[step::step]
    bounds = [np.concatenate([[0], np.searchsorted(t, edges, side="left"), [t.size]]) for t in times]
    for k in range(edges.size + 1):
        parts = []
        for channel, (f, b) in enumerate(zip(ordered, bounds, strict=True)):
            part = f.slice(int(b[k]), int(b[k + 1] - b[k]))
            parts.append(part.select(
                pl.lit(channel, pl.UInt8).alias("channel"),
                _log_time(start_ns).alias("log_time"),
                pl.struct(part.columns).struct.json_encode().cast(pl.Binary).alias("data"),
            ))
        yield pl.concat(parts).sort("log_time", maintain_order=True)


def _conformed(topic: str, frame: pl.DataFrame, schema: MessageSchema) -> pl.DataFrame:
    """``frame`` as the schema's columns, in its order and dtypes, after checking what it allows."""
    unknown = [c for c in frame.columns if c not in schema.polars_schema]
    if unknown:
        raise ValueError(f"{topic}: columns {unknown} are not fields of {schema.name}")
    missing = [c for c in schema.required if c not in frame.columns]
    if missing:
        raise ValueError(f"{topic}: {schema.name} needs columns {missing}")
    present = [f for f in schema.fields if f.name in frame.columns]
    columns = []
    for f in present:
        dtype = frame.schema[f.name]
        if f.kind == "boolean":
            if dtype != pl.Boolean:
                raise ValueError(f"{topic}: {f.name} must be Boolean, not {dtype}")
            columns.append(pl.col(f.name))
            continue
        if not (dtype.is_numeric() or (f.nullable and dtype == pl.Null)):
            raise ValueError(f"{topic}: {f.name} must be numeric, not {dtype}")
        column = pl.col(f.name).cast(pl.Float64)
        columns.append((pl.when(column.is_finite()).then(column) if f.nullable else column).alias(f.name))
    conformed = frame.select(columns)
    bad = conformed.select(_disallowed(f).sum().alias(f.name) for f in present).row(0, named=True)
    for f in present:
        if bad[f.name]:
            raise ValueError(f"{topic}: {f.name} must be {_allowed(f)}; {bad[f.name]} rows are not")
    return conformed


def _disallowed(f: Field) -> pl.Expr:
    column = pl.col(f.name)
    bad = pl.lit(False) if f.nullable else column.is_null()
    if f.kind == "number":
        bad = bad | (column.is_not_null() & ~column.is_finite()).fill_null(False)
        if f.minimum is not None:
            bad = bad | (column < f.minimum).fill_null(False)
        if f.maximum is not None:
            bad = bad | (column > f.maximum).fill_null(False)
    return bad


def _allowed(f: Field) -> str:
    text = "a finite number" if f.kind == "number" else "true or false"
    if f.minimum is not None:
        text += f" ≥ {f.minimum}"
    if f.maximum is not None:
        text += f" ≤ {f.maximum}"
    return text + (" or null" if f.nullable else "")


def _write_mcap(path: Path, topics: list[str], slabs: Iterable[pl.DataFrame], record: dict[str, str]) -> None:
    """Write the messages of ``slabs`` (from :func:`_message_slabs`) with the Rust MCAP writer."""
    # A context of our own: no other sink in the process sees these channels, nor ours theirs.
    context = foxglove.Context()
    options = MCAPWriteOptions(**_WRITE_OPTIONS)
    with foxglove.open_mcap(path, allow_overwrite=True, context=context, writer_options=options) as writer:
        writer.write_metadata(METADATA_NAME, record)
        channels = []
        for topic in topics:
            schema = message_schema(SCHEMA_FILES[topic])
            channels.append(
                foxglove.Channel(
                    topic,
                    schema=foxglove.Schema(name=schema.name, encoding=SCHEMA_ENCODING, data=schema.data),
                    message_encoding=MESSAGE_ENCODING,
                    context=context,
                )
            )
        # The bare channel's log takes bytes as they are (the wrapper's type checks cost ~20 %),
        # and map/deque run the per-message calls without a Python-level loop (~2x faster).
        log = [c.base.log for c in channels]
        for slab in slabs:
            calls = map(log.__getitem__, slab["channel"].to_list())
            deque(map(operator.call, calls, slab["data"].to_list(), slab["log_time"].to_list()), maxlen=0)
    # Leaving the block closed the writer, which raises any I/O error that log() could only report.
    for c in channels:
        c.close()


class _Unreadable(Exception):
    """Why a channels file cannot be read (turned into BadRecording with its path)."""


def read_channels(path: Path, *, start_s: float | None = None, end_s: float | None = None) -> Channels:
    """Read a channels file written by :func:`write_channels`, whole or a stretch of it.

    ``start_s``/``end_s`` (s since the recording's start, None: open): only the messages with
    ``start_s <= t_s < end_s``, found through the chunk indexes, so that reading a stretch
    touches only the chunks that hold it and memory follows the stretch, not the file.

    Every CRC is checked (chunks, data section, summary section): a corrupt, truncated or
    foreign file raises :class:`~vctlog.errors.BadRecording` naming it.
    """
    path = Path(path)
    if start_s is not None or end_s is not None:
        [stretch] = read_stretches(path, [(-np.inf if start_s is None else start_s,
                                           np.inf if end_s is None else end_s)])
        return stretch
    with _reading(path), path.open("rb") as f:
        head = _head(f)
        parts: dict[int, list[pl.DataFrame]] = {c: [] for c in head.topics}
        for _, frames in _chunk_frames(f, head, [(-np.inf, np.inf)]):
            for channel_id, frame in frames.items():
                parts[channel_id].append(frame)
        joined = {c: _joined(t, parts[c]) for c, t in head.topics.items()}
        _check_counts(head, {c: p.height for c, p in joined.items()})
        return head.channels(joined)


def read_stretches(path: Path, spans: Sequence[tuple[float, float]]) -> list[Channels]:
    """:func:`read_channels` of each stretch ``(start_s, end_s)`` of ``spans`` (s since the
    recording's start), read in one pass: the file's CRCs are checked once and each chunk that
    holds any of the stretches is decompressed and parsed once, however many of them it holds.

    Returns
    -------
    list of Channels
        One per span, in the order of ``spans``: the messages with ``start_s <= t_s < end_s``.
    """
    path = Path(path)
    with _reading(path), path.open("rb") as f:
        head = _head(f)
        bounds = [_ns_bounds(head, span) for span in spans]
        parts: list[dict[int, list[pl.DataFrame]]] = [{c: [] for c in head.topics} for _ in spans]
        for index, frames in _chunk_frames(f, head, spans):
            for mine, ns in zip(parts, bounds):
                if _meets(index, ns):
                    for channel_id, frame in frames.items():
                        mine[channel_id].append(frame)
        return [head.channels({c: _joined(t, mine[c]).filter((pl.col("t_s") >= lo) & (pl.col("t_s") < hi))
                               for c, t in head.topics.items()})
                for mine, (lo, hi) in zip(parts, spans)]


@dataclass(frozen=True)
class ChannelsFile:
    """A channels file opened for reading piece by piece (:func:`open_channels`): its metadata
    at once, its messages as they are needed.

    Parameters
    ----------
    path : Path
        The ``channels.mcap``.
    actuators : tuple of str
        The actuators it has ticks of, inlet first.
    metadata : dict of str to str
        The ``recording`` metadata record.
    start_ns : int
        Recording start, ns since the Unix epoch (0 when unknown).
    ticks : dict of str to int
        Actuator → its number of ticks (messages), from the summary's statistics.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> from vctlog.channels import open_channels
    >>> sim = vctlog.simulate(duration_s=25.0, plant="simplified", actuators=("inlet",))
    >>> folder = tempfile.mkdtemp()
    >>> _ = vctlog.write_channels(vctlog.estimate_channels(sim.recording), folder)
    >>> opened = open_channels(f"{folder}/channels.mcap")
    >>> opened.actuators, [p.actuators["inlet"].height for p in opened.pieces(10.0)]
    (('inlet',), [1000, 1000, 500])
    """

    path: Path
    actuators: tuple[str, ...]
    metadata: dict[str, str]
    start_ns: int
    ticks: dict[str, int]

    def pieces(self, piece_s: float = PIECE_S) -> Iterator[Channels]:
        """The file's channels in consecutive stretches of ``piece_s`` (s), read in one pass.

        Piece k holds every topic's messages with ``k·piece_s <= t_s < (k+1)·piece_s``; every
        message is in exactly one piece, in the file's order, and a stretch without any is
        skipped. Each piece is a :class:`Channels` with this file's actuators (a frame without
        rows where an actuator has no ticks), metadata and start; joined, the pieces are what
        :func:`read_channels` reads. Only the chunks of one piece (and the one that straddles
        its end) are held at a time. CRCs are checked as :func:`read_channels` does, the
        messages' count against the summary at the end: a bad file raises
        :class:`~vctlog.errors.BadRecording` naming it, possibly after some pieces.
        """
        if not piece_s > 0:
            raise ValueError(f"piece_s must be > 0 s, got {piece_s}")
        with _reading(self.path), self._open() as (f, head):
            held: dict[int, list[pl.DataFrame]] = {c: [] for c in head.topics}
            counts = dict.fromkeys(head.topics, 0)
            seen: dict[int, pl.DataFrame] = {}
            """Channel id → its messages' columns, without rows (a piece without any has them)."""
            k = None

            def cut(end_s: float) -> Channels:
                # the rows before end_s leave; the rest (a straddling chunk's) stay held
                out = {}
                for c, topic in head.topics.items():
                    joined = _joined(topic, held[c]) if held[c] else seen.get(c, _empty(topic))
                    n = int(np.searchsorted(joined["t_s"].to_numpy(), end_s, side="left"))
                    out[c] = joined.slice(0, n)
                    held[c] = [joined.slice(n)] if n < joined.height else []
                return head.channels(out)

            for index, frames in _chunk_frames(f, head, [(-np.inf, np.inf)]):
                first_s = (index.message_start_time - head.start_ns) / 1e9
                if k is None:
                    k = int(np.floor(first_s / piece_s))
                # a chunk that starts (a µs margin for the ns rounding of log times) past the
                # piece's end holds none of it: every piece before it is complete
                while first_s > (k + 1) * piece_s + 1e-6:
                    piece = cut((k + 1) * piece_s)
                    if _has_rows(piece):
                        yield piece
                    k += 1
                for c, frame in frames.items():
                    seen.setdefault(c, frame.clear())
                    held[c].append(frame)
                    counts[c] += frame.height
            _check_counts(head, counts)
            while any(held.values()):
                piece = cut((k + 1) * piece_s)
                if _has_rows(piece):
                    yield piece
                k += 1

    @contextmanager
    def _open(self) -> Iterator[tuple[BinaryIO, _Head]]:
        """The file open, its section CRCs checked, and what its summary says."""
        with self.path.open("rb") as f:
            yield f, _head(f)


@dataclass(frozen=True)
class SpilledChannels:
    """A channels file's content spilled beside it as it was written (:func:`write_channel_pieces`
    with ``spill``, :func:`vctlog.ingest_recording` with ``spill``): Arrow IPC files (lz4), one
    per topic, which the later steps of the same run go through piece by piece without parsing
    the file's JSON (the nightly's identify, replay and rerun: 2 to 3 s per recorded hour
    each). The files are the caller's to delete, with their folder.

    Parameters
    ----------
    folder : Path
        Where the spill files are.
    actuators : tuple of str
        The actuators with ticks, inlet first.
    metadata : dict of str to str
        The ``recording`` metadata record, as the channels file holds it.
    start_ns : int
        Recording start, ns since the Unix epoch (0 when unknown).
    ticks : dict of str to int
        Actuator → its number of ticks.
    rows : dict of str to int
        Topic → its number of messages.

    Examples
    --------
    >>> import tempfile, vctlog
    >>> from pathlib import Path
    >>> rec = vctlog.simulate(duration_s=25.0, plant="simplified", actuators=("inlet",)).recording
    >>> folder = Path(tempfile.mkdtemp())
    >>> spilled = vctlog.ingest_recording(rec, folder / "channels.mcap", spill=folder)
    >>> spilled.actuators, [p.actuators["inlet"].height for p in spilled.pieces(10.0)]
    (('inlet',), [1000, 1000, 500])
    """

    folder: Path
    actuators: tuple[str, ...]
    metadata: dict[str, str]
    start_ns: int
    ticks: dict[str, int]
    rows: dict[str, int]

    def pieces(self, piece_s: float = PIECE_S) -> Iterator[Channels]:
        """The channels in consecutive stretches of ``piece_s`` (s), as :meth:`ChannelsFile.pieces`
        reads them from the channels file (frame for frame equal where they hold rows; a frame
        without rows may carry more of the topic's columns); about two spilled pieces of each
        topic are held at a time."""
        if not piece_s > 0:
            raise ValueError(f"piece_s must be > 0 s, got {piece_s}")
        topics = _topics(self.actuators)
        with ExitStack() as stack:
            batches = {t: _spilled_frames(stack, self.folder / _spill_name(t)) if self.rows.get(t) else iter(())
                       for t in topics}
            held = {t: _empty(t) for t in topics}
            ended = dict.fromkeys(topics, False)

            def fill(t: str, end_s: float) -> None:
                # the topic's frames until one reaches end_s, or the last
                while not ended[t] and (not held[t].height or held[t]["t_s"][-1] < end_s):
                    frame = next(batches[t], None)
                    if frame is None:
                        ended[t] = True
                    else:
                        held[t] = frame if not held[t].height else pl.concat([held[t], frame], rechunk=False)

            def first_s() -> float | None:
                for t in topics:
                    fill(t, -np.inf)
                firsts = [held[t]["t_s"][0] for t in topics if held[t].height]
                return min(firsts) if firsts else None

            start = first_s()
            if start is None:
                return
            k = int(np.floor(start / piece_s))
            while True:
                end_s = (k + 1) * piece_s
                out = {}
                for t in topics:
                    fill(t, end_s)
                    n = int(np.searchsorted(held[t]["t_s"].to_numpy(), end_s, side="left"))
                    out[t], held[t] = held[t].slice(0, n), held[t].slice(n)
                piece = Channels(actuators={a: out[VCT_TOPICS[a]] for a in self.actuators},
                                 engine=out[TOPIC_ENGINE], crank=out[TOPIC_CRANK], metadata=self.metadata,
                                 start_ns=self.start_ns)
                if _has_rows(piece):
                    yield piece
                start = first_s()
                if start is None:
                    return
                k = max(k + 1, int(np.floor(start / piece_s)))


ChannelSource = Channels | ChannelsFile | SpilledChannels
"""Channels in memory, in a file or spilled beside it: what the stages go through piece by
piece (all have ``pieces(piece_s)``, ``metadata``, ``start_ns``, the names of their
``actuators`` and their ``ticks`` counts)."""


def _topics(actuators: Sequence[str]) -> list[str]:
    """The topics of a channels file with ``actuators``, in the file's order (inlet first)."""
    return [VCT_TOPICS[a] for a in VCT_TOPICS if a in actuators] + [TOPIC_ENGINE, TOPIC_CRANK]


def _spill_name(topic: str) -> str:
    return topic.strip("/").replace("/", "_") + ".arrow"


class _Spill:
    """The spill files of :func:`write_channel_pieces`: each piece's conformed frames appended
    to their topic's Arrow IPC file (lz4) as they come; a context manager that closes them."""

    def __init__(self, folder: Path, topics: Sequence[str]):
        self.folder, self.topics = folder, list(topics)
        self.rows = dict.fromkeys(self.topics, 0)
        self._writers: dict[str, Any] = {}

    def add(self, frames: Sequence[pl.DataFrame]) -> None:
        import pyarrow as pa  # (25 MB and 30 ms that only a spilling ingest needs)

        for topic, frame in zip(self.topics, frames, strict=True):
            if not frame.height:
                continue
            table = frame.to_arrow()
            if topic not in self._writers:
                self._writers[topic] = pa.ipc.new_file(
                    str(self.folder / _spill_name(topic)), table.schema,
                    options=pa.ipc.IpcWriteOptions(compression="lz4"))
            self._writers[topic].write_table(table)
            self.rows[topic] += frame.height

    def __enter__(self) -> _Spill:
        return self

    def __exit__(self, *exc: object) -> None:
        for writer in self._writers.values():
            writer.close()


def _spilled_frames(stack: ExitStack, path: Path) -> Iterator[pl.DataFrame]:
    """The frames of a spill file, one record batch at a time."""
    import pyarrow as pa

    reader = pa.ipc.open_file(stack.enter_context(pa.OSFile(str(path))))
    return (pl.from_arrow(reader.get_batch(i)) for i in range(reader.num_record_batches))


def open_channels(path: str | Path) -> ChannelsFile:
    """Open a channels file for reading piece by piece (:meth:`ChannelsFile.pieces`): its
    summary, metadata and CRCs are checked now, a bad file raises
    :class:`~vctlog.errors.BadRecording` naming it."""
    path = Path(path)
    with _reading(path), path.open("rb") as f:
        head = _head(f)
    counts = {t: head.summary.statistics.channel_message_counts.get(c, 0) for c, t in head.topics.items()}
    actuators = tuple(a for a, t in VCT_TOPICS.items() if t in counts)
    return ChannelsFile(path=path, actuators=actuators, metadata=head.record, start_ns=head.start_ns,
                        ticks={a: counts[VCT_TOPICS[a]] for a in actuators})


def _has_rows(channels: Channels) -> bool:
    return any(f.height for f in (*channels.actuators.values(), channels.engine, channels.crank))


@contextmanager
def _reading(path: Path) -> Iterator[None]:
    """Every way reading a channels file fails, as :class:`BadRecording` naming it."""
    try:
        yield
    except _Unreadable as e:
        raise BadRecording(path, str(e)) from None
    except OSError as e:
        raise BadRecording(path, f"cannot read the channels file: {e.strerror or e}") from e
    except (
        McapError,
        ValueError,
        KeyError,
        IndexError,
        struct.error,
        zstandard.ZstdError,
        pl.exceptions.PolarsError,
    ) as e:
        raise BadRecording(path, f"corrupt channels file ({type(e).__name__}: {e})") from e


@dataclass(frozen=True)
class _Head:
    """What a channels file's summary and metadata say."""

    summary: Summary
    record: dict[str, str]
    start_ns: int
    topics: dict[int, str]
    """Channel id → topic, for the channels of our topics."""

    def channels(self, frames: Mapping[int, pl.DataFrame]) -> Channels:
        """``frames`` (channel id → its messages) as :class:`Channels`."""
        by_topic = {t: frames[c] for c, t in self.topics.items()}
        return Channels(
            actuators={a: by_topic[t] for a, t in VCT_TOPICS.items() if t in by_topic},
            engine=by_topic.get(TOPIC_ENGINE, _empty(TOPIC_ENGINE)),
            crank=by_topic.get(TOPIC_CRANK, _empty(TOPIC_CRANK)),
            metadata=dict(self.record),
            start_ns=self.start_ns,
        )


def _head(f: BinaryIO) -> _Head:
    _check_section_crcs(f)
    reader = make_reader(f, validate_crcs=True)
    summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        raise _Unreadable("not a channels file: no summary section with statistics")
    record = next((m.metadata for m in reader.iter_metadata() if m.name == METADATA_NAME), None)
    if record is None:
        raise _Unreadable(f"not a channels file: no {METADATA_NAME!r} metadata record")
    if "start_ns" not in record:
        raise _Unreadable(f"not a channels file: its {METADATA_NAME!r} metadata record has no start_ns")
    return _Head(summary=summary, record=dict(record), start_ns=int(record["start_ns"]),
                 topics=_known_channels(summary))


def _check_counts(head: _Head, counts: Mapping[int, int]) -> None:
    for channel_id, topic in head.topics.items():
        expected = head.summary.statistics.channel_message_counts.get(channel_id, 0)
        if counts[channel_id] != expected:
            raise _Unreadable(
                f"corrupt channels file: {topic} has {counts[channel_id]} messages,"
                f" its summary says {expected}"
            )


_CRC_BLOCK = 1 << 23
"""Bytes read at a time while checking the section CRCs."""


def _crc32(f: BinaryIO, start: int, stop: int) -> int:
    crc = 0
    f.seek(start)
    for at in range(start, stop, _CRC_BLOCK):
        crc = zlib.crc32(f.read(min(_CRC_BLOCK, stop - at)), crc)
    return crc


def _check_section_crcs(f: BinaryIO) -> None:
    """Check the footer, the summary CRC and the data section CRC.

    The mcap reader that seeks (the only fast one) checks chunk CRCs but neither of these, and
    the one that streams checks the data section at Python speed per message; yet only these two
    cover the chunk indexes that the fast read relies on.
    """
    truncated = _Unreadable("truncated or not an MCAP file (no footer at its end)")
    size = f.seek(0, io.SEEK_END)
    if size < 2 * MAGIC_SIZE + FOOTER_SIZE:
        raise truncated
    f.seek(size - (FOOTER_SIZE + MAGIC_SIZE))
    tail = ReadDataStream(io.BytesIO(f.read(FOOTER_SIZE + MAGIC_SIZE)))
    if tail.read1() != Opcode.FOOTER:
        raise truncated
    tail.read8()
    footer = Footer.read(tail)
    read_magic(tail)
    start = footer.summary_start
    if start == 0 or start > size - FOOTER_SIZE - MAGIC_SIZE or start < _DATA_END_SIZE:
        raise _Unreadable("not a channels file: no summary section")
    if footer.summary_crc and _crc32(f, start, size - (MAGIC_SIZE + 4)) != footer.summary_crc:
        raise _Unreadable("corrupt channels file: summary section CRC mismatch")
    f.seek(start - _DATA_END_SIZE)
    opcode, length, data_crc = struct.unpack("<BQI", f.read(_DATA_END_SIZE))
    if opcode != Opcode.DATA_END or length != 4:
        raise _Unreadable("corrupt channels file: no data-end record before the summary section")
    if data_crc and _crc32(f, 0, start - _DATA_END_SIZE) != data_crc:
        raise _Unreadable("corrupt channels file: data section CRC mismatch")
    f.seek(0)


def _known_channels(summary: Summary) -> dict[int, str]:
    """Channel id → topic for the channels of our topics, after checking their encodings."""
    topics = {}
    for channel_id, channel in summary.channels.items():
        if channel.topic not in SCHEMA_FILES:
            continue
        expected = message_schema(SCHEMA_FILES[channel.topic])
        schema = summary.schemas.get(channel.schema_id)
        if (
            channel.message_encoding != MESSAGE_ENCODING
            or schema is None
            or schema.encoding != SCHEMA_ENCODING
            or schema.name != expected.name
        ):
            raise _Unreadable(
                f"not a channels file: {channel.topic} does not carry {expected.name} JSON messages"
            )
        found = json.loads(schema.data).get("$id")
        if found != expected.id:
            raise _Unreadable(
                f"unsupported channels file: {channel.topic} has schema {found};"
                f" this vctlog reads {expected.id}"
            )
        if channel.topic in topics.values():
            raise _Unreadable(f"not a channels file: {channel.topic} appears on two channels")
        topics[channel_id] = channel.topic
    return topics


def _ns_bounds(head: _Head, span: tuple[float, float]) -> tuple[float, float]:
    """``span`` (s since the start) as log times (ns), an open end as ∓inf."""
    lo = -np.inf if not np.isfinite(span[0]) else head.start_ns + span[0] * 1e9
    hi = np.inf if not np.isfinite(span[1]) else head.start_ns + span[1] * 1e9
    return lo, hi


def _meets(index: ChunkIndex, bounds: tuple[float, float]) -> bool:
    """Whether the chunk's time span (its bounds included) meets ``bounds`` (ns)."""
    return index.message_end_time >= bounds[0] and index.message_start_time < bounds[1]


def _chunk_frames(f: BinaryIO, head: _Head, spans: Sequence[tuple[float, float]]
                 ) -> Iterator[tuple[ChunkIndex, dict[int, pl.DataFrame]]]:
    """Each chunk whose time span meets one of ``spans`` (s since the start; the chunk's own
    bounds included), in file order, with its messages on our topics' channels (channel id →
    frame; channels without messages in the chunk left out).

    Each chunk (found through the chunk indexes) is read, decompressed, its CRC checked, and its
    records walked by a compiled loop: the files carry no message indexes (they would be a
    third of a compressed file), and the mcap reader builds a Python object per record, ~10 µs a
    message. A chunk's messages are parsed at once and dropped, so that the raw JSON of the
    whole file is never held.
    """
    bounds = [_ns_bounds(head, span) for span in spans]
    for index in sorted(head.summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if not any(_meets(index, ns) for ns in bounds):
            continue
        f.seek(index.chunk_start_offset)
        records = ReadDataStream(f)
        if records.read1() != Opcode.CHUNK:
            raise _Unreadable(f"corrupt channels file: no chunk at offset {index.chunk_start_offset}")
        records.read8()
        content, size = get_chunk_data_stream(Chunk.read(records), validate_crc=True)
        raw = np.frombuffer(content.read(size), np.uint8)
        channel, start, end, ok = _chunk_messages(raw, Opcode.MESSAGE, _MESSAGE_HEAD)
        if not ok:
            raise _Unreadable(
                f"corrupt channels file: a record overruns the chunk at offset {index.chunk_start_offset}"
            )
        frames = {}
        for channel_id in sorted(set(head.topics) & set(np.unique(channel).tolist())):
            mine = channel == channel_id
            lines = _newline_joined(raw, start[mine], end[mine]).tobytes()
            frames[channel_id] = _frame(head.topics[channel_id], lines)
        yield index, frames


@numba.njit(cache=True)
def _newline_joined(raw, start, end):
    """The messages ``raw[start[i]:end[i]]`` one after the other, a newline between each: a
    chunk's JSON lines for the parser (joined in Python, a slice per message, they took a
    tenth of a channels file's read)."""
    n = start.size
    out = np.empty(np.sum(end - start) + max(n - 1, 0), np.uint8)
    k = 0
    for i in range(n):
        if i:
            out[k] = 10
            k += 1
        length = end[i] - start[i]
        out[k : k + length] = raw[start[i] : end[i]]
        k += length
    return out


@numba.njit(cache=True)
def _chunk_messages(raw, message_opcode, message_head):
    """Channel id, data start and data end of each Message record in a chunk's records, and
    whether the records tile the chunk exactly."""
    n = raw.size
    channel = np.empty(n // message_head + 1, np.int64)
    start = np.empty_like(channel)
    end = np.empty_like(channel)
    k = 0
    pos = 0
    while pos + 9 <= n:
        length = 0
        for b in range(8):
            length |= np.int64(raw[pos + 1 + b]) << (8 * b)
        if length < 0 or length > n - pos - 9:
            return channel[:k], start[:k], end[:k], False
        if raw[pos] == message_opcode:
            if length < message_head - 9:
                return channel[:k], start[:k], end[:k], False
            channel[k] = np.int64(raw[pos + 9]) | (np.int64(raw[pos + 10]) << 8)
            start[k] = pos + message_head
            end[k] = pos + 9 + length
            k += 1
        pos += 9 + length
    return channel[:k], start[:k], end[:k], pos == n


def _frame(topic: str, lines: bytes) -> pl.DataFrame:
    """One chunk's messages of ``topic`` (newline-separated JSON) as a frame, with the columns
    the writer wrote (its first message's keys)."""
    schema = message_schema(SCHEMA_FILES[topic])
    keys = list(json.loads(lines[: lines.find(b"\n")] if b"\n" in lines else lines))
    if any(k not in schema.polars_schema for k in keys) or any(k not in keys for k in schema.required):
        raise _Unreadable(f"not a channels file: {topic} messages do not have the fields of {schema.name}")
    return pl.read_ndjson(lines, schema=schema.polars_schema).select(keys)


def _joined(topic: str, parts: list[pl.DataFrame]) -> pl.DataFrame:
    """A topic's chunk frames as one (all chunks of a file carry the same fields)."""
    if not parts:
        return _empty(topic)
    if any(p.columns != parts[0].columns for p in parts):
        raise _Unreadable(f"not a channels file: {topic} messages change their fields within the file")
    return pl.concat(parts, rechunk=False)


def _empty(topic: str) -> pl.DataFrame:
    schema = message_schema(SCHEMA_FILES[topic])
    return pl.DataFrame(schema={f.name: f.dtype for f in schema.fields if f.required})
