"""Where a recording's files are: resolving a REC argument, listing an inbox, the source digest.

A recording is one ``.mf4`` file or a Parquet/CSV pair ``<stem>.crank.<ext>`` +
``<stem>.ctrl.<ext>`` with an optional ``<stem>.meta.json`` (CONTRACT §1). A REC argument names
the ``.mf4``, either file of a pair, or the pair's stem; every form resolves to one canonical
source file: the ``.mf4`` or the pair's ``.crank.*`` file.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from vctlog.errors import BadRecording, UsageError

Form = Literal["mf4", "parquet", "csv"]
PAIR_FORMS: tuple[Form, ...] = ("parquet", "csv")
RASTERS = ("crank", "ctrl")


@dataclass(frozen=True)
class RecordingFiles:
    """The files of one recording on disk (the pair's files need not all exist yet)."""

    form: Form
    source: Path
    """The canonical file: the ``.mf4``, or the pair's ``.crank.*`` file."""
    ctrl: Path | None = None
    """The pair's ``.ctrl.*`` file (None for MDF4)."""
    meta: Path | None = None
    """Where the pair's optional ``.meta.json`` lives (None for MDF4, whose header holds it)."""

    @property
    def data_files(self) -> tuple[Path, ...]:
        """The files whose bytes make up the recording (the digest covers exactly these)."""
        return (self.source,) if self.ctrl is None else (self.source, self.ctrl)


def pair_files(stem: Path, form: Form) -> RecordingFiles:
    """The pair layout for ``stem`` (e.g. ``dir/steps_001``) in ``form`` (parquet or csv)."""
    return RecordingFiles(
        form=form,
        source=_with_suffix(stem, f".crank.{form}"),
        ctrl=_with_suffix(stem, f".ctrl.{form}"),
        meta=_with_suffix(stem, ".meta.json"),
    )


def mdf_file(stem: Path) -> RecordingFiles:
    """The MDF4 layout for ``stem``."""
    return RecordingFiles(form="mf4", source=_with_suffix(stem, ".mf4"))


def recording_files(path: str | Path) -> RecordingFiles:
    """The recording that ``path`` names (an ``.mf4``, either file of a pair, or a pair's stem).

    Raises BadRecording when ``path`` names no recording, names one ambiguously (a stem with more
    than one form beside it) or names a pair whose other half is missing.
    """
    path = Path(path)
    parsed = _parse_name(path)
    if parsed is None:
        return _files_at_stem(path)
    stem, form, _ = parsed
    if form == "mf4":
        if not path.is_file():
            raise BadRecording(path, "no such file")
        return RecordingFiles(form="mf4", source=path)
    files = pair_files(stem, form)
    _require_both_halves(files, given=path)
    return files


def resolve_recording(path: str | Path) -> Path:
    """The canonical source file of the recording ``path`` names (see ``recording_files``)."""
    return recording_files(path).source


def find_recordings(inbox: str | Path) -> list[Path]:
    """Every recording in the folder ``inbox`` (not its subfolders), each once, sorted.

    Each is listed by its canonical source file. A lone half of a pair is listed too (as the file
    that is there), so that reading it reports the missing half instead of skipping it silently.
    Hidden files (names starting with ``.``, e.g. half-written temporary files) are ignored.
    """
    inbox = Path(inbox)
    if not inbox.is_dir():
        raise UsageError(f"{inbox}: not a folder")
    found: set[Path] = set()
    for path in inbox.iterdir():
        if path.name.startswith(".") or not path.is_file():
            continue
        parsed = _parse_name(path)
        if parsed is None:
            continue
        stem, form, raster = parsed
        if raster == "ctrl":
            crank = pair_files(stem, form).source
            found.add(crank if crank.is_file() else path)
        else:
            found.add(path)
    return sorted(found)


def recording_sha256(path: str | Path) -> str:
    """sha256 (hex) identifying the recording ``path`` names.

    For an ``.mf4`` it is the digest of the file's bytes. For a pair it is the digest of the two
    files' digests — the 32 raw bytes of sha256(crank file) followed by those of
    sha256(ctrl file) — so it changes whenever either half changes. ``meta.json`` is not covered.
    """
    files = recording_files(path)
    return source_digest(tuple(p.read_bytes() for p in files.data_files))


def source_digest(contents: tuple[bytes, ...]) -> str:
    """The digest rule of ``recording_sha256`` applied to file contents already in memory."""
    if len(contents) == 1:
        return hashlib.sha256(contents[0]).hexdigest()
    combined = hashlib.sha256()
    for data in contents:
        combined.update(hashlib.sha256(data).digest())
    return combined.hexdigest()


def _with_suffix(stem: Path, suffix: str) -> Path:
    # Path.with_suffix would eat a dot inside the stem (``steps_001.v2``), so append instead.
    return stem.with_name(stem.name + suffix)


def _parse_name(path: Path) -> tuple[Path, Form, str | None] | None:
    """(stem, form, raster) when ``path``'s name is a recording file name, else None."""
    name = path.name
    if name.lower().endswith(".mf4") and len(name) > 4:
        return path.with_name(name[:-4]), "mf4", None
    for form in PAIR_FORMS:
        for raster in RASTERS:
            suffix = f".{raster}.{form}"
            if name.endswith(suffix) and len(name) > len(suffix):
                return path.with_name(name[: -len(suffix)]), form, raster
    return None


def _require_both_halves(files: RecordingFiles, given: Path) -> None:
    assert files.ctrl is not None
    for half, other in ((files.source, files.ctrl), (files.ctrl, files.source)):
        if not half.is_file():
            if other.is_file():
                raise BadRecording(other, f"half of the pair is missing: {half.name} not found")
            raise BadRecording(given, "no such file")


def _files_at_stem(stem: Path) -> RecordingFiles:
    candidates = [mdf_file(stem)] + [pair_files(stem, form) for form in PAIR_FORMS]
    present = [c for c in candidates if any(p.is_file() for p in c.data_files)]
    if len(present) > 1:
        names = ", ".join(p.name for c in present for p in c.data_files if p.is_file())
        raise BadRecording(stem, f"more than one recording has this stem ({names}): name the file")
    if not present:
        if stem.is_dir():
            raise BadRecording(stem, "is a folder, not a recording")
        if stem.exists():
            raise BadRecording(
                stem, "not a recording (expected .mf4, .crank/.ctrl.parquet, .crank/.ctrl.csv)"
            )
        raise BadRecording(
            stem, "no recording found (looked for .mf4, .crank/.ctrl.parquet, .crank/.ctrl.csv)"
        )
    files = present[0]
    if files.ctrl is not None:
        _require_both_halves(files, given=stem)
    return files
