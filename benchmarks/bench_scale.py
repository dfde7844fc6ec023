"""Ingest against the recording's length: peak RSS, channels.mcap bytes per hour, real-time factor.

Each case is simulated (simplified plant, Parquet) and ingested in a subprocess of its own, so
that each peak RSS is that of ingest alone (imports included). Figures are printed as ratios
against the 30 min case of the same run, never asserted. ``--long`` adds a 24 h recording.

    PYTHONPATH=. python benchmarks/bench_scale.py [--long]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

_CHILD_ENV = {**os.environ, "NUMBA_NUM_THREADS": "1", "POLARS_MAX_THREADS": "1"}

_SIMULATE = """
import sys
from pathlib import Path
from vctlog.sim import SimConfig, simulate, write_simulation
write_simulation(simulate(SimConfig(duration_s=float(sys.argv[1]), seed=1, plant="simplified")),
                 Path(sys.argv[2]), "parquet")
"""

_INGEST = """
import json, resource, sys, time
from pathlib import Path
from vctlog.ingest import ingest
t0 = time.perf_counter()
out = ingest(Path(sys.argv[1]), Path(sys.argv[2]))
print(json.dumps({"wall_s": time.perf_counter() - t0, "mcap_bytes": out.stat().st_size,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _run(code: str, *args: str) -> str:
    return subprocess.run([sys.executable, "-c", code, *args], env=_CHILD_ENV, check=True,
                          capture_output=True, text=True).stdout


def measure(duration_s: float, folder: Path) -> dict[str, float]:
    stem = folder / f"rec_{int(duration_s)}"
    _run(_SIMULATE, str(duration_s), str(stem))
    inputs = sum(p.stat().st_size for p in folder.glob(f"{stem.name}.c*.parquet"))
    figures = json.loads(_run(_INGEST, str(stem), str(folder / f"out_{int(duration_s)}")))
    for p in folder.glob(f"{stem.name}*"):
        p.unlink()
    hours = duration_s / 3600.0
    return {
        **figures,
        "input_bytes": inputs,
        "mcap_mb_per_h": figures["mcap_bytes"] / 1e6 / hours,
        "mcap_over_input": figures["mcap_bytes"] / inputs,
        "real_time_factor": duration_s / figures["wall_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--long", action="store_true", help="add a 24 h recording (minutes, GBs of disk)")
    args = parser.parse_args()
    durations = [1800.0, 4 * 3600.0] + ([24 * 3600.0] if args.long else [])
    with tempfile.TemporaryDirectory() as tmp:
        measure(60.0, Path(tmp))  # fills the compiled kernels' cache, which the first ingest would pay for
        rows = {d: measure(d, Path(tmp)) for d in durations}
    base = rows[durations[0]]
    print(f"{'recording':>9} {'peak RSS':>9} {'×30min':>7} {'wall':>7} {'RTF':>6} {'×30min':>7}"
          f" {'mcap MB/h':>9} {'mcap/input':>10}")
    for d, r in rows.items():
        print(f"{d / 3600:8.1f}h {r['peak_rss_mb']:7.0f}MB {r['peak_rss_mb'] / base['peak_rss_mb']:7.2f}"
              f" {r['wall_s']:6.1f}s {r['real_time_factor']:5.0f}× "
              f"{r['real_time_factor'] / base['real_time_factor']:7.2f} {r['mcap_mb_per_h']:9.1f}"
              f" {r['mcap_over_input']:9.2f}×")


if __name__ == "__main__":
    main()
