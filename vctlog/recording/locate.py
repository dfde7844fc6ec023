"""Where a recording's files are: resolving a REC argument, listing an inbox, the digests.

A recording is one ``.mf4`` file or a Parquet/CSV pair ``<stem>.crank.<ext>`` +
``<stem>.ctrl.<ext>`` with an optional ``<stem>.meta.json``. A REC argument names the ``.mf4``,
either file of a pair, or the pair's stem; every form resolves to one canonical source file: the
``.mf4`` or the pair's ``.crank.*`` file.

In an inbox (:func:`find_recordings`, :func:`inbox_recording`) every file of a recording must be
a regular file, or a symbolic link that resolves to a regular file inside the inbox: links are
followed only while they stay in it, so that a link can rename a recording but cannot bring a
file from elsewhere (``passwd.mf4 -> /etc/passwd``) into the batch, its messages and its report.
Links that leave the inbox or lead nowhere, folders, FIFOs, sockets and devices with a
recording's name are refused with one line each, never skipped in silence (and a FIFO is never
opened: reading it would wait for a writer forever).
"""

from __future__ import annotations

import hashlib
import stat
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

    @property
    def side_files(self) -> dict[str, Path]:
        """Files beside the data that change what is read from it, by name (they need not
        exist): a pair's ``meta.json``."""
        return {} if self.meta is None else {"meta.json": self.meta}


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
    that is there), so that reading it reports the missing half instead of skipping it silently;
    so is every other entry with a recording's name (a folder, a FIFO, a dangling link: see
    :func:`inbox_recording`, which refuses them). Hidden files (names starting with ``.``, e.g.
    half-written temporary files) are ignored.
    """
    inbox = Path(inbox)
    if not inbox.is_dir():
        raise UsageError(f"{inbox}: not a folder")
    found: set[Path] = set()
    for path in inbox.iterdir():
        if path.name.startswith("."):
            continue
        parsed = _parse_name(path)
        if parsed is None:
            continue
        stem, form, raster = parsed
        if raster == "ctrl":
            crank = pair_files(stem, form).source
            found.add(crank if _entry_exists(crank) else path)
        else:
            found.add(path)
    return sorted(found)


def inbox_recording(path: Path, inbox: Path) -> RecordingFiles:
    """The files of the recording that :func:`find_recordings` listed as ``path`` in ``inbox``,
    held to the inbox's rules (module docstring). Raises BadRecording naming the file refused."""
    root = Path(inbox).resolve()
    parsed = _parse_name(path)
    if parsed is not None and parsed[1] != "mf4":
        layout = pair_files(parsed[0], parsed[1])
        own = (layout.source, layout.ctrl, layout.meta)
    else:
        own = (path,)
    for entry in own:
        if _entry_exists(entry):
            _inbox_entry_checked(entry, root)
    return recording_files(path)


def _entry_exists(path: Path) -> bool:
    """Something is at ``path`` (a dangling link included)."""
    return path.is_symlink() or path.exists()


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a device"), (stat.S_ISBLK, "a device"))


def _inbox_entry_checked(path: Path, root: Path) -> None:
    if path.is_symlink():
        try:
            target = path.resolve(strict=True)
        except (OSError, RuntimeError):
            raise BadRecording(path, "a symbolic link that leads nowhere (its target is missing)") from None
        if not target.is_relative_to(root):
            raise BadRecording(path, "a symbolic link out of the inbox, refused (links are followed "
                                     "only when they resolve inside the inbox)")
    mode = path.stat().st_mode
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _KINDS if test(mode)), "not a file")
        raise BadRecording(path, f"{kind}, not a recording file")


def recording_sha256(path: str | Path | RecordingFiles) -> str:
    """sha256 (hex) identifying the recording ``path`` names (or of the files given).

    For an ``.mf4`` it is the digest of the file's bytes. For a pair it is the digest of the two
    files' digests — the 32 raw bytes of sha256(crank file) followed by those of
    sha256(ctrl file) — so it changes whenever either half changes. ``meta.json`` is not covered
    (see :func:`side_digests`).
    """
    files = path if isinstance(path, RecordingFiles) else recording_files(path)
    return combined_digest(tuple(file_sha256(p) for p in files.data_files))


def side_digests(files: RecordingFiles) -> dict[str, str | None]:
    """sha256 (hex) of each of the recording's side files (:attr:`RecordingFiles.side_files`), by
    name; None for one that is absent (or not a regular file: the readers pass over it too)."""
    return {name: hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
            for name, p in files.side_files.items()}


def source_digest(contents: tuple[bytes, ...]) -> str:
    """The digest rule of ``recording_sha256`` applied to file contents already in memory."""
    return combined_digest(tuple(hashlib.sha256(data).digest() for data in contents))


def file_sha256(path: Path) -> bytes:
    """sha256 of the file ``path``, read a block at a time (a long recording's file is hundreds
    of MB)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").digest()


def combined_digest(digests: tuple[bytes, ...]) -> str:
    """The rule of ``recording_sha256`` on the files' own digests."""
    if len(digests) == 1:
        return digests[0].hex()
    return hashlib.sha256(b"".join(digests)).hexdigest()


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
