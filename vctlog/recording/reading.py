"""Reading a bench recording, whatever its form, into the validated in-memory Recording."""

from __future__ import annotations

from pathlib import Path

from vctlog.errors import BadRecording
from vctlog.recording.locate import recording_files, source_digest
from vctlog.recording.mdf import read_mdf
from vctlog.recording.raw import exception_summary
from vctlog.recording.tables import read_pair
from vctlog.recording.types import Recording, RecordingMeta
from vctlog.recording.validate import ValidationSettings, validated

_DEFAULT_SETTINGS = ValidationSettings()


def read_recording(path: str | Path, settings: ValidationSettings = _DEFAULT_SETTINGS) -> Recording:
    """The recording ``path`` names (an ``.mf4``, either file of a pair, or a pair's stem).

    Each file is read once: its bytes are both parsed and digested, so ``meta.sha256`` is the
    digest of exactly what was read. Raises BadRecording (the file and one reason) when the
    recording cannot be used.
    """
    files = recording_files(path)
    contents = tuple(_read_bytes(p) for p in files.data_files)
    if files.form == "mf4":
        raw = read_mdf(files.source, contents[0])
    else:
        raw = read_pair(files, *contents)
    meta = RecordingMeta(
        source=files.source,
        sha256=source_digest(contents),
        engine_id=raw.header.engine_id,
        bench_id=raw.header.bench_id,
        started_at=raw.header.started_at,
    )
    return validated(raw, meta, settings)


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise BadRecording(path, f"cannot read the file ({exception_summary(exc)})") from None
