"""Ingest end to end on a 1 h two-actuator recording: read → estimate → MCAP, one core.

Targets (issue Ingest): ≤ 10 s, peak memory ≤ 1 GB; prints the real-time factor. The
recording is simulated with the simplified plant (the ingest cost does not depend on the
plant) and written as Parquet and MDF4 pairs first.
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("POLARS_MAX_THREADS", "1")

from vctlog.ingest import ingest  # noqa: E402
from vctlog.sim import SimConfig, simulate, write_simulation  # noqa: E402

DURATION_S = 3600.0


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        sim = simulate(SimConfig(duration_s=DURATION_S, seed=1, plant="simplified"))
        for fmt in ("parquet", "mf4"):
            write_simulation(sim, folder / f"rec_{fmt}", fmt)
        del sim
        ingest(folder / "rec_parquet", folder / "warm")  # compile/load the kernels once
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        for fmt in ("parquet", "mf4"):
            t0 = time.perf_counter()
            out = ingest(folder / f"rec_{fmt}", folder / f"out_{fmt}")
            s = time.perf_counter() - t0
            print(f"ingest 1 h ({fmt:7s}): {s:5.2f} s, real-time factor {DURATION_S / s:6.0f}x, "
                  f"channels {out.stat().st_size / 1e6:5.1f} MB")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(f"peak RSS {peak / 1024:6.0f} MB (before the timed runs: {base / 1024:.0f} MB)")


if __name__ == "__main__":
    main()
