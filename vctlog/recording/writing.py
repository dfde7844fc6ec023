"""Writing a Recording as a bench recording file (MDF4, or a Parquet/CSV pair + meta.json).

Every file is first written under a hidden temporary name in its destination folder, flushed to
disk, and only renamed into place once all of a recording's files are complete, so a failure
leaves neither partial files nor temporaries behind.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, Literal

from vctlog.recording.locate import mdf_file, pair_files
from vctlog.recording.raw import Header
from vctlog.recording.tables import meta_json_bytes, write_table
from vctlog.recording.types import Recording

if TYPE_CHECKING:
    from vctlog.recording.mdf import DutyUnit

Writer = Callable[[BinaryIO], None]


def write_recording(
    rec: Recording,
    out: str | Path,
    fmt: Literal["mf4", "parquet", "csv"],
    *,
    duty_unit: DutyUnit = "1",
) -> list[Path]:
    """Write ``rec`` at the stem ``out`` (e.g. ``dir/steps_001``); returns the files written.

    ``mf4`` writes ``<out>.mf4`` (header: start time and ids); ``parquet``/``csv`` write
    ``<out>.crank.<fmt>`` + ``<out>.ctrl.<fmt>``, and ``<out>.meta.json`` when any header field
    is set (a meta.json left from an earlier recording at this stem is removed otherwise).
    ``duty_unit`` "%" writes MDF4 duty in percent; Parquet/CSV carry no units, so duty there is
    always a fraction. The ``bridged`` column is not written. Values are written as they are:
    writing does not validate.
    """
    out = Path(out)
    if fmt == "mf4":
        # asammdf is imported only where an MDF4 file is written (see reading.py).
        from vctlog.recording.mdf import write_mdf

        targets: list[tuple[Path, Writer]] = [
            (mdf_file(out).source, lambda f: write_mdf(rec, f, duty_unit))
        ]
        stale = None
    elif fmt in ("parquet", "csv"):
        if duty_unit != "1":
            raise ValueError(f"{fmt} has no units: duty is written as a fraction")
        files = pair_files(out, fmt)
        assert files.ctrl is not None and files.meta is not None
        targets = [
            (files.source, lambda f: write_table(rec.crank, f, fmt)),
            (files.ctrl, lambda f: write_table(rec.ctrl, f, fmt)),
        ]
        meta = rec.meta
        header = Header(
            engine_id=meta.engine_id, bench_id=meta.bench_id, started_at=meta.started_at
        )
        if header != Header():
            contents = meta_json_bytes(header)
            targets.append((files.meta, lambda f: f.write(contents)))
            stale = None
        else:
            stale = files.meta
    else:
        raise ValueError(f"unknown recording format {fmt!r} (mf4, parquet or csv)")
    written = _write_atomically(targets)
    if stale is not None:
        stale.unlink(missing_ok=True)
    return written


def _write_atomically(targets: list[tuple[Path, Writer]]) -> list[Path]:
    temporaries: list[Path] = []
    try:
        for target, write in targets:
            target.parent.mkdir(parents=True, exist_ok=True)
            temporary = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
            # open(…, "xb") rather than mkstemp: the file gets the usual umask permissions, not 0600.
            with open(temporary, "xb") as f:
                temporaries.append(temporary)
                write(f)
                f.flush()
                os.fsync(f.fileno())
        for temporary, (target, _) in zip(temporaries, targets):
            os.replace(temporary, target)
    except BaseException:
        for temporary in temporaries:
            temporary.unlink(missing_ok=True)
        raise
    return [target for target, _ in targets]
