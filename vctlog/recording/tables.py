"""Bench recordings as a Parquet or CSV pair, plus the pair's optional ``meta.json``.

``<stem>.crank.<ext>`` and ``<stem>.ctrl.<ext>`` each hold ``time_s`` (float64 s) and their
raster's channels; these forms carry no units, so duty is a fraction. ``<stem>.meta.json`` is an
object with ``engine_id``, ``bench_id`` (strings) and ``started_at`` (ISO 8601 with a UTC
offset), each optional or null.
"""

from __future__ import annotations

import io
import json
from datetime import datetime
from pathlib import Path
from typing import BinaryIO

import polars as pl
from polars.exceptions import PanicException

from vctlog.errors import BadRecording
from vctlog.recording.channels import CRANK_CHANNELS, CTRL_CHANNELS
from vctlog.recording.locate import Form, RecordingFiles
from vctlog.recording.raw import Header, RawRecording, exception_summary

_FORM_NAMES = {"parquet": "Parquet", "csv": "CSV"}


def read_pair(files: RecordingFiles, crank_data: bytes, ctrl_data: bytes) -> RawRecording:
    """The rasters of the pair ``files`` (file contents given) and its meta.json, if any."""
    assert files.ctrl is not None and files.meta is not None
    crank = read_table(files.source, crank_data, files.form, CRANK_CHANNELS)
    ctrl = read_table(files.ctrl, ctrl_data, files.form, CTRL_CHANNELS)
    header = read_meta_json(files.meta) if files.meta.is_file() else Header()
    return RawRecording(
        crank=crank, ctrl=ctrl, crank_file=files.source, ctrl_file=files.ctrl, header=header
    )


def read_table(path: Path, data: bytes, form: Form, channels: tuple[str, ...]) -> pl.DataFrame:
    """``time_s`` and those of ``channels`` the table has, as Float64 (other columns dropped)."""
    if form == "csv" and data and not data.endswith(b"\n"):
        # A CSV has no footer: an incomplete last line is the one sign of a cut-off file.
        raise BadRecording(path, "truncated CSV (the last line has no line end)")
    try:
        if form == "parquet":
            table = pl.read_parquet(io.BytesIO(data))
        else:
            table = pl.read_csv(io.BytesIO(data), infer_schema=False)
    except (Exception, PanicException) as exc:  # damaged files raise many kinds, even panics
        raise BadRecording(
            path, f"unreadable {_FORM_NAMES[form]} ({exception_summary(exc)})"
        ) from None
    names = [c for c in ("time_s",) + channels if c in table.columns]
    table = table.select(names)
    if form == "csv":
        return _parsed_csv(table, path)
    for name, dtype in table.schema.items():
        if name == "time_s" and dtype != pl.Float64:
            raise BadRecording(path, f"time_s must be float64 seconds, not {dtype}")
        if not dtype.is_numeric():
            raise BadRecording(path, f"{name} is not numeric ({dtype})")
    return table.cast(pl.Float64)


def _parsed_csv(table: pl.DataFrame, path: Path) -> pl.DataFrame:
    text = table.with_columns(pl.all().str.strip_chars())
    parsed = text.cast(pl.Float64, strict=False)
    for name in parsed.columns:
        failed = (parsed[name].is_null() & text[name].is_not_null() & (text[name] != "")).arg_true()
        if failed.len():
            row = int(failed[0])
            raise BadRecording(
                path, f"{name} in data row {row + 1} is {text[name][row]!r}, not a number"
            )
    return parsed


def write_table(frame: pl.DataFrame, f: BinaryIO, form: Form) -> None:
    """Write a raster (every column but ``bridged``, as Float64) to the open binary file ``f``."""
    table = frame.select(pl.exclude("bridged")).cast(pl.Float64)
    if form == "parquet":
        table.write_parquet(f)
    else:
        table.write_csv(f)


def read_meta_json(path: Path) -> Header:
    """The header a pair's meta.json gives."""
    try:
        meta = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise BadRecording(path, f"unreadable meta.json ({exception_summary(exc)})") from None
    if not isinstance(meta, dict):
        raise BadRecording(path, "meta.json must hold a JSON object")
    for name in ("engine_id", "bench_id", "started_at"):
        if meta.get(name) is not None and not isinstance(meta[name], str):
            raise BadRecording(path, f"{name} must be a string or null, not {meta[name]!r}")
    return Header(
        engine_id=meta.get("engine_id"),
        bench_id=meta.get("bench_id"),
        started_at=_started_at(meta.get("started_at"), path),
    )


def meta_json_bytes(header: Header) -> bytes:
    """meta.json contents for ``header`` (started_at must be timezone-aware)."""
    started = header.started_at
    if started is not None and started.utcoffset() is None:
        raise ValueError("started_at must be timezone-aware to be written")
    meta = {
        "engine_id": header.engine_id,
        "bench_id": header.bench_id,
        "started_at": None if started is None else started.isoformat(),
    }
    return (json.dumps(meta, indent=2, ensure_ascii=False) + "\n").encode()


def _started_at(text: str | None, path: Path) -> datetime | None:
    if text is None:
        return None
    try:
        started = datetime.fromisoformat(text)
    except ValueError:
        raise BadRecording(path, f"started_at {text!r} is not an ISO 8601 time") from None
    if started.utcoffset() is None:
        raise BadRecording(
            path, f"started_at {text!r} has no UTC offset (add one, e.g. +02:00 or Z)"
        )
    return started
