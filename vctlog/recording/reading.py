"""Reading a bench recording, whatever its form, into the validated in-memory Recording."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TypeVar

from vctlog.errors import BadRecording
from vctlog.recording.channel_map import NO_MAP, ChannelMap
from vctlog.recording.locate import RecordingFiles, combined_digest, file_sha256, recording_files, source_digest
from vctlog.recording.raw import exception_summary
from vctlog.recording.tables import read_pair
from vctlog.recording.types import Recording, RecordingMeta, recording_stem
from vctlog.recording.validate import ValidationSettings, validated

_DEFAULT_SETTINGS = ValidationSettings()
T = TypeVar("T")


def read_recording(
    path: str | Path,
    settings: ValidationSettings = _DEFAULT_SETTINGS,
    channel_map: ChannelMap | None = None,
    store: str | Path | None = None,
) -> Recording:
    """The recording ``path`` names (an ``.mf4``, either file of a pair, or a pair's stem), its
    channels named, scaled and identified as ``channel_map`` says (vctlog's own names when None).

    Without a ``store`` each file is read once: its bytes are both parsed and digested, so
    ``meta.sha256`` is the digest of exactly what was read. With ``store`` (a folder, which the
    caller removes), the rasters are kept in a new folder inside it
    (:class:`~vctlog.recording.stored.StoredFrame`) rather than in memory, each column written
    as it is checked. A Parquet pair or an ``.mf4`` is then read twice, a block at a time to
    digest it and a column at a time to parse it, and refused when a file changed in between
    (its size, modification or change time, or inode). Raises
    BadRecording (the file and one reason) when the recording cannot be used, and
    ChannelMapError (the map file and the problem) where the map does not fit it.
    """
    channel_map = NO_MAP if channel_map is None else channel_map
    files = recording_files(path)
    if store is None:
        return _read(files, settings, channel_map, None)
    Path(store).mkdir(parents=True, exist_ok=True)
    kept = Path(tempfile.mkdtemp(dir=store, prefix="recording-"))
    try:
        return _read(files, settings, channel_map, kept)
    finally:
        # the columns as read, before their checks: only the checked ones are kept
        for raw in ("raw_crank", "raw_ctrl"):
            shutil.rmtree(kept / raw, ignore_errors=True)


def _read(files: RecordingFiles, settings: ValidationSettings, channel_map: ChannelMap,
          store: Path | None) -> Recording:
    # (CSV is parsed from its bytes, however it is read)
    streamed = store is not None and files.form in ("parquet", "mf4")
    if streamed:
        before = tuple(_stat(p) for p in files.data_files)
        sha256 = combined_digest(tuple(_readable(p, file_sha256) for p in files.data_files))
        contents: tuple[bytes | Path, ...] = files.data_files
    else:
        contents = tuple(_readable(p, Path.read_bytes) for p in files.data_files)
        sha256 = source_digest(contents)
    if files.form == "mf4":
        # asammdf (and the pandas it imports) costs ~1 s and ~150 MB: only MDF4 input pays it.
        from vctlog.recording.mdf import read_mdf

        raw = read_mdf(files.source, contents[0], channel_map, store=store)
    else:
        raw = read_pair(files, *contents, channel_map, store=store)
    del contents  # as large as the file: validation and what follows need not hold it
    if streamed:
        for p, stat in zip(files.data_files, before):
            if _stat(p) != stat:
                raise BadRecording(p, "the file changed while it was being read (still being copied?)")
    header, notes = channel_map.identified(raw.header, recording_stem(files.source.name))
    meta = RecordingMeta(
        source=files.source,
        sha256=sha256,
        engine_id=header.engine_id,
        bench_id=header.bench_id,
        started_at=header.started_at,
    )
    return validated(replace(raw, notes=raw.notes + notes), meta, settings, channel_map, store=store)


def _stat(path: Path) -> tuple[int, ...]:
    stat = _readable(path, Path.stat)
    return stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns, stat.st_ino, stat.st_dev


def _readable(path: Path, read: Callable[[Path], T]) -> T:
    """``read(path)``, an OSError made the file's one line."""
    try:
        return read(path)
    except OSError as exc:
        raise BadRecording(path, f"cannot read the file ({exception_summary(exc)})") from None
