"""Reading a 1 h bench recording (180k crank events, 360k ctrl ticks) in each form.

Prints the time of ``read_recording`` (read + validate + bridge) against the bare library read of
the same files in the same process (asammdf open + select; polars read_parquet / read_csv), and
the time to write each form. Then the same hour in a wide export, as a test cell writes it: each
10 ms channel followed by ``OTHERS`` channels vctlog does not read, its ``read_recording`` against
the narrow pair's and against the bare read of every column (what reading had cost when it
parsed them all).
"""

from __future__ import annotations

import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np
import polars as pl
from asammdf import MDF

from vctlog.recording import Recording, RecordingMeta, read_recording, write_recording
from vctlog.recording.channels import CRANK_CHANNELS, CTRL_CHANNELS

DURATION_S = 3600.0
REPEATS = 3
OTHERS = 8
"""Channels vctlog does not read after each of its own in the wide export (48 on the 10 ms raster)."""


def one_hour() -> Recording:
    rng = np.random.default_rng(1)
    tc = np.arange(round(DURATION_S / 0.02)) * 0.02
    tt = np.arange(round(DURATION_S / 0.01)) * 0.01
    crank = pl.DataFrame(
        {
            "time_s": tc,
            "crank_deg": 180.0 * np.arange(tc.size),
            "engine_speed_rpm": 1500.0 + rng.normal(0, 2, tc.size),
            "ivo_deg": 25 + 15 * np.sin(tc / 3),
            "evo_deg": 30 + 10 * np.cos(tc / 5),
        }
    )
    ctrl = pl.DataFrame(
        {
            "time_s": tt,
            "ivo_ref_deg": 25 + 15 * np.sign(np.sin(tt / 3)),
            "evo_ref_deg": 30 + 10 * np.sign(np.cos(tt / 5)),
            "ivo_duty": 0.5 + 0.3 * np.sin(tt),
            "evo_duty": 0.5 + 0.3 * np.cos(tt),
            "map_kpa": 95 + rng.normal(0, 1, tt.size),
            "oil_temp_c": 60 + 30 * (1 - np.exp(-tt / 900)),
        }
    )
    return Recording(crank=crank, ctrl=ctrl, meta=RecordingMeta(source=Path("bench"), sha256=""))


def best_of(fn) -> float:
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def bare_mdf(files: list[Path]) -> None:
    with MDF(files[0]) as mdf:
        db = mdf.channels_db
        mdf.select([(n, g, i) for n in CRANK_CHANNELS + CTRL_CHANNELS for g, i in db[n]])


BARE_READS = {
    "mf4": bare_mdf,
    "parquet": lambda files: [pl.read_parquet(f) for f in files],
    "csv": lambda files: [pl.read_csv(f) for f in files],
}


def main() -> None:
    rec = one_hour()
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in ("mf4", "parquet", "csv"):
            stem = Path(tmp) / f"hour_{fmt}"
            write_s = best_of(partial(write_recording, rec, stem, fmt))
            files = write_recording(rec, stem, fmt)
            size_mb = sum(f.stat().st_size for f in files) / 1e6
            bare = best_of(partial(BARE_READS[fmt], files[:2]))
            ours = best_of(partial(read_recording, files[0]))
            print(
                f"{fmt:8s} {size_mb:6.1f} MB  write {write_s:6.3f} s  read_recording {ours:6.3f} s  "
                f"bare library read {bare:6.3f} s  ratio {ours / bare:5.2f}"
            )
            if fmt != "mf4":
                wide(rec, Path(tmp) / f"wide_{fmt}", fmt, ours)


def wide(rec: Recording, stem: Path, fmt: str, narrow_s: float) -> None:
    """The wide export of ``rec`` in ``fmt``, read: its figures against the narrow pair's."""
    rng = np.random.default_rng(2)
    files = []
    for raster in ("crank", "ctrl"):
        frame = getattr(rec, raster)
        columns = {}
        for c in frame.columns:
            columns[c] = frame[c]
            if c != "time_s":
                columns.update({f"{c}_other{k}": rng.normal(0, 1, frame.height) for k in range(OTHERS)})
        path = stem.with_name(f"{stem.name}.{raster}.{fmt}")
        frame = pl.DataFrame(columns)
        frame.write_parquet(path) if fmt == "parquet" else frame.write_csv(path)
        files.append(path)
    size_mb = sum(f.stat().st_size for f in files) / 1e6
    bare = best_of(partial(BARE_READS[fmt], files))
    ours = best_of(partial(read_recording, files[0]))
    every = sum(f.estimated_size() for f in BARE_READS[fmt](files)) / 1e6
    print(
        f"  wide {fmt:8s} {size_mb:6.1f} MB  read_recording {ours:6.3f} s ({ours / narrow_s:4.2f}× the narrow "
        f"pair's)  bare read of every column {bare:6.3f} s ({every:5.0f} MB parsed), ratio {ours / bare:5.2f}"
    )


if __name__ == "__main__":
    main()
