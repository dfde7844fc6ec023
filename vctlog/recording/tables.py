"""Bench recordings as a Parquet or CSV pair, plus the pair's optional ``meta.json``.

``<stem>.crank.<ext>`` and ``<stem>.ctrl.<ext>`` each hold ``time_s`` (float64 s) and their
raster's channels, named as a channel map says (vctlog's own names without one). Parquet carries
no units, so its channels are in vctlog's units (duty a fraction) unless the map's ``[units]``
says otherwise. A CSV is UTF-8, comma-separated with a decimal point and one header row, unless
the map's ``[csv]`` table gives another dialect (separator, decimal comma, a units row under the
header, an encoding); a byte-order mark and CRLF line ends are read as they come.
``<stem>.meta.json`` is an object with ``engine_id``, ``bench_id`` (strings) and ``started_at``
(ISO 8601 with a UTC offset), each optional or null.
"""

from __future__ import annotations

import codecs
import io
import json
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import BinaryIO

import numba
import numpy as np
import polars as pl
from polars.exceptions import PanicException

from vctlog.errors import BadRecording
from vctlog.recording.channel_map import (
    NO_MAP,
    ChannelMap,
    CsvDialect,
    contract_values,
    missing_channels_error,
    same_channel_error,
    several_channels_error,
)
from vctlog.recording.channels import CRANK_CHANNELS, CTRL_CHANNELS
from vctlog.recording.locate import Form, RecordingFiles
from vctlog.recording.names import FileChannel, matching_names
from vctlog.recording.raw import Header, RawRecording, exception_summary
from vctlog.recording.stored import FrameColumns, StoredFrame

_FORM_NAMES = {"parquet": "Parquet", "csv": "CSV"}
_BOMS = ((codecs.BOM_UTF8, "utf-8-sig"), (codecs.BOM_UTF16_LE, "utf-16"), (codecs.BOM_UTF16_BE, "utf-16"))
_SEPARATORS = (",", ";", "\t", "|")


def read_pair(
    files: RecordingFiles, crank_data: bytes | Path, ctrl_data: bytes | Path, channel_map: ChannelMap = NO_MAP,
    store: Path | None = None,
) -> RawRecording:
    """The rasters of the pair ``files`` (file contents given; a Parquet file's may be its path,
    to be read a column at a time), its channels named as ``channel_map`` says, and its
    meta.json, if any. With ``store`` (a folder), the rasters are
    :class:`~vctlog.recording.stored.StoredFrame` in its ``raw_crank`` and ``raw_ctrl``."""
    assert files.ctrl is not None and files.meta is not None
    notes: list[str] = []
    crank, crank_found = read_table(files.source, crank_data, files.form, CRANK_CHANNELS, channel_map, notes,
                                    store=None if store is None else store / "raw_crank")
    ctrl, ctrl_found = read_table(files.ctrl, ctrl_data, files.form, CTRL_CHANNELS, channel_map, notes,
                                  store=None if store is None else store / "raw_ctrl")
    header = read_meta_json(files.meta) if files.meta.is_file() else Header()
    return RawRecording(
        crank=crank,
        ctrl=ctrl,
        crank_file=files.source,
        ctrl_file=files.ctrl,
        header=header,
        notes=tuple(notes),
        crank_found=crank_found,
        ctrl_found=ctrl_found,
    )


def read_table(
    path: Path,
    data: bytes | Path,
    form: Form,
    channels: tuple[str, ...],
    channel_map: ChannelMap = NO_MAP,
    notes: list[str] | None = None,
    store: Path | None = None,
) -> tuple[pl.DataFrame | StoredFrame, tuple[FileChannel, ...]]:
    """``time_s`` and those of ``channels`` the table has, as Float64 in vctlog's units and
    under vctlog's names (other columns dropped), in memory or, with ``store``, written there a
    column at a time (:class:`~vctlog.recording.stored.FrameStore`); and every column the file
    has, as it names them. Unit conversions are noted in ``notes``. ``data`` is the file's
    contents, or for Parquet its path."""
    notes = [] if notes is None else notes
    if form == "csv":
        data = _csv_text(path, data, channel_map.csv)
        names, units = _csv_header(path, data, channel_map.csv)
    else:
        schema, units = _parquet_schema(path, data), {}
        names = list(schema)
    found = tuple(FileChannel(c, units.get(c, "")) for c in names)
    chosen = _chosen_columns(names, ("time_s",) + channels, channel_map, path, found)
    # Only the chosen columns are read where it can be done safely: a test cell's export holds
    # hundreds of channels, and reading them all would cost their memory and time.
    if form == "csv":
        cells = _csv_cells(path, data, channel_map.csv, names, list(chosen.values()))
        table = _parsed_csv(cells.select([pl.col(c).alias(n) for n, c in chosen.items()]), path,
                            channel_map.csv.decimal)
        dtypes = table.schema

        def column(name: str) -> np.ndarray:
            return table.get_column(name).cast(pl.Float64).to_numpy()
    else:
        # A column at a time, and each a stretch of rows at a time into its array: polars keeps
        # a parse's buffers for its reader threads once they are freed, so a whole table and its
        # arrays held at once cost twice the table (a 24 h ctrl file, 460 MB as a table: 950 MB
        # read whole, 550 MB a column at a time, 450 MB in stretches).
        dtypes = {name: schema[c] for name, c in chosen.items()}
        height = _read_parquet(path, lambda source: pl.scan_parquet(source).select(pl.len()).collect().item(), data)

        def column(name: str) -> np.ndarray:
            return _parquet_column(path, data, names.index(chosen[name]), chosen[name], height)

    for name, dtype in dtypes.items():
        stated = channel_map.stated_unit(name, units.get(chosen[name], ""))
        if name == "time_s" and dtype != pl.Float64 and not stated:
            raise BadRecording(path, f"time_s must be float64 seconds, not {dtype}")
        if not dtype.is_numeric():
            raise BadRecording(path, f"{name} is not numeric ({dtype})")
    columns = FrameColumns(store)
    for name, label in chosen.items():
        values = contract_values(
            name,
            column(name),
            channel_map.stated_unit(name, units.get(label, "")),
            path,
            notes,
            label=label,
            units_stated=form == "csv" and channel_map.csv.units_row,
        )
        columns.add(name, values)
    return columns.frame(), found


def _parquet_schema(path: Path, data: bytes | Path) -> pl.Schema:
    """The Parquet file's column names and types, from its footer."""
    return _read_parquet(path, pl.read_parquet_schema, data)


_PARQUET_ROWS = 1 << 20
"""Rows of a Parquet column read at a time."""


def _parquet_column(path: Path, data: bytes | Path, index: int, label: str, height: int) -> np.ndarray:
    """The Parquet file's column number ``index``, named ``label`` (of ``height`` rows), as
    float64, null as NaN. (Taken by its place: polars reads a name like ``^…$`` as a pattern.)"""
    values = np.empty(height)
    for start in range(0, height, _PARQUET_ROWS):
        def read(source, start=start):
            return pl.scan_parquet(source).select(pl.nth(index)).slice(start, _PARQUET_ROWS).collect()

        part = _read_parquet(path, read, data).to_series().cast(pl.Float64).to_numpy()
        if part.size != min(_PARQUET_ROWS, height - start):
            raise BadRecording(path, f"unreadable Parquet ({label} has fewer rows than the file)")
        values[start : start + part.size] = part
    return values


def _read_parquet(path: Path, read: Callable, data: bytes | Path, **options):
    try:
        return read(io.BytesIO(data) if isinstance(data, bytes) else data, **options)
    except (Exception, PanicException) as exc:  # damaged files raise many kinds, even panics
        raise BadRecording(path, f"unreadable Parquet ({exception_summary(exc, path.name)})") from None


def _csv_text(path: Path, data: bytes, dialect: CsvDialect) -> bytes:
    """The CSV as UTF-8 text, its header row checked."""
    utf8 = _utf8(path, data, dialect.encoding)
    if utf8 and not utf8.endswith(b"\n"):
        # A CSV has no footer: an incomplete last line is the one sign of a cut-off file.
        raise BadRecording(path, "truncated CSV (the last line has no line end)")
    _check_header(path, utf8.split(b"\n", 1)[0].decode("utf-8").rstrip("\r"), dialect)
    return utf8


def _csv_header(path: Path, utf8: bytes, dialect: CsvDialect) -> tuple[list[str], dict[str, str]]:
    """The CSV's column names (as polars names them: a repeated name gets a suffix), and the
    unit of each column its units row states."""
    head = _read_csv(path, utf8, dialect, n_rows=1 if dialect.units_row else 0)
    units: dict[str, str] = {}
    if dialect.units_row:
        if head.height == 0:
            raise BadRecording(path, "CSV ends before its units row (the map's [csv] units_row)")
        units = {c: (u or "").strip() for c, u in head.row(0, named=True).items()}
    return head.columns, units


def _csv_cells(path: Path, utf8: bytes, dialect: CsvDialect, names: list[str], wanted: list[str]) -> pl.DataFrame:
    """The cells of the CSV's ``wanted`` columns (of ``names``, the header's) as text, without
    the units row.

    Reading some of the columns, polars does not check a row's field count, and a row with a
    field too many would shift the cells after it into the wrong columns. So the columns are
    picked only where the lines can be checked first, without a quote in the file (a quoted
    field may hold separators and line ends); else every column is split, and polars refuses
    such a row itself.
    """
    separator = dialect.separator.encode("utf-8")
    if b'"' in utf8 or len(separator) != 1:
        table = _read_csv(path, utf8, dialect).select(wanted)
    else:
        line, count = _first_long_line(np.frombuffer(utf8, dtype=np.uint8), separator[0], len(names))
        if line >= 0:
            raise BadRecording(path, f"CSV line {line + 1} has {count} fields, its header {len(names)}")
        table = _read_csv(path, utf8, dialect, columns=[names.index(c) for c in wanted])
    return table.slice(1) if dialect.units_row else table


@numba.njit(cache=True)
def _first_long_line(text: np.ndarray, separator: int, fields: int) -> tuple[int, int]:
    """The first line (0: the header) of ``text`` (bytes, without quotes) that has more than
    ``fields`` fields, and its count of fields; (-1, 0) when none has."""
    line, count = 0, 1
    for byte in text:
        if byte == separator:
            count += 1
        elif byte == 10:  # "\n"
            if count > fields:
                return line, count
            line, count = line + 1, 1
    return -1, 0


def _read_csv(path: Path, utf8: bytes, dialect: CsvDialect, **options) -> pl.DataFrame:
    try:
        return pl.read_csv(io.BytesIO(utf8), separator=dialect.separator, infer_schema=False, **options)
    except (Exception, PanicException) as exc:
        raise BadRecording(path, f"unreadable CSV ({exception_summary(exc, path.name)})") from None


def _utf8(path: Path, data: bytes, encoding: str) -> bytes:
    """``data`` as UTF-8 without a byte-order mark: decoded by its byte-order mark if it has
    one, else as ``encoding``."""
    for bom, codec in _BOMS:
        if data.startswith(bom):
            encoding = codec
            break
    else:
        if codecs.lookup(encoding).name == "utf-8" and b"\x00" in data[:4096]:
            raise BadRecording(
                path,
                "CSV holds NUL bytes: UTF-16 without a byte-order mark? (set encoding = "
                '"utf-16-le" in the channel map\'s [csv])',
            )
    try:
        text = data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise BadRecording(
            path,
            f"CSV is not {encoding} text (byte 0x{data[exc.start]:02x} at offset {exc.start}; "
            "set its encoding in the channel map's [csv])",
        ) from None
    return data if encoding == "utf-8" else text.encode("utf-8")


def _check_header(path: Path, first: str, dialect: CsvDialect) -> None:
    """Refuse a first line that is no header of this dialect, saying why."""
    sep = dialect.separator
    if not first.strip():
        return  # an empty file: polars says so
    if sep not in first:
        for other in _SEPARATORS:
            if other != sep and other in first:
                raise BadRecording(
                    path,
                    f"CSV columns are separated by {other!r}, not {sep!r} (set separator = "
                    f"{json.dumps(other)} in the channel map's [csv])",
                )
    cells = [c.strip().replace(dialect.decimal, ".") for c in first.split(sep)]
    if all(_is_number(c) for c in cells):
        raise BadRecording(
            path, f"CSV has no header row: its first line is numbers ({first[:40]!r}), not column names"
        )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _chosen_columns(
    columns: list[str],
    names: tuple[str, ...],
    channel_map: ChannelMap,
    path: Path,
    found: tuple[FileChannel, ...],
) -> dict[str, str]:
    """vctlog name → the file's column, for each of ``names`` the file has."""
    chosen: dict[str, str] = {}
    for name in names:
        hits = matching_names(columns, channel_map.pattern(name))
        if not hits:
            if channel_map.is_mapped(name):
                raise missing_channels_error(channel_map, [name], path, found)
            continue
        if len(hits) > 1:
            raise several_channels_error(channel_map, name, path, hits)
        other = next((n for n, c in chosen.items() if c == hits[0]), None)
        if other is not None:
            raise same_channel_error(channel_map, other, name, hits[0], path)
        chosen[name] = hits[0]
    return chosen


def _parsed_csv(table: pl.DataFrame, path: Path, decimal: str) -> pl.DataFrame:
    text = table.with_columns(pl.all().str.strip_chars())
    numbers = text
    if decimal != ".":
        numbers = text.with_columns(pl.all().str.replace(decimal, ".", literal=True))
    parsed = numbers.cast(pl.Float64, strict=False)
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
