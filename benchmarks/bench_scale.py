"""Ingest against the recording's length: peak RSS, channels.mcap bytes per hour, real-time factor.

Each case is simulated (simplified plant, Parquet) and ingested in a subprocess of its own, so
that each peak RSS is that of ingest alone (imports included). Figures are printed as ratios
against the 30 min case of the same run, never asserted. ``--long`` adds a 24 h recording.
``--baseline REV`` also ingests every recording with the package as it was at the git revision
REV, and prints this code's figures over that one's, start-up included (``vctlog --help``, and
the import of ingest, which a worker pays before its first recording).

    PYTHONPATH=. python benchmarks/bench_scale.py [--long] [--baseline REV]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

_CHILD_ENV = {**os.environ, "NUMBA_NUM_THREADS": "1", "POLARS_MAX_THREADS": "1"}
_REPO = Path(__file__).resolve().parent.parent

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


_IMPORT = """
import json, resource, time
t0 = time.perf_counter()
import vctlog.ingest
print(json.dumps({"import_s": time.perf_counter() - t0,
                  "import_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _run(code: str, *args: str, package: Path = _REPO) -> str:
    # run in the package's folder too: ``-c`` puts the working folder ahead of PYTHONPATH
    env = {**_CHILD_ENV, "PYTHONPATH": str(package)}
    return subprocess.run([sys.executable, "-c", code, *args], env=env, cwd=package, check=True,
                          capture_output=True, text=True).stdout


def _package_at(rev: str, folder: Path) -> Path:
    """The package and its shipped folders as they were at ``rev``, extracted under ``folder``."""
    archive = subprocess.run(["git", "-C", str(_REPO), "archive", rev, "vctlog", "schemas", "pipelines"],
                             check=True, capture_output=True).stdout
    target = folder / f"at_{rev}"
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(target, filter="data")
    return target


def startup(package: Path) -> dict[str, float]:
    """Start-up of ``package``'s code: ``vctlog --help`` wall time, ingest's import time and RSS
    (the best of three, the machine being shared)."""
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "vctlog", "--help"], env={**_CHILD_ENV, "PYTHONPATH": str(package)},
                       cwd=package, check=True, capture_output=True)
        runs.append({"help_s": time.perf_counter() - t0, **json.loads(_run(_IMPORT, package=package))})
    return {k: min(r[k] for r in runs) for k in runs[0]}


def simulated(duration_s: float, folder: Path) -> Path:
    stem = folder / f"rec_{int(duration_s)}"
    _run(_SIMULATE, str(duration_s), str(stem))
    return stem


def measure(duration_s: float, stem: Path, package: Path = _REPO) -> dict[str, float]:
    inputs = sum(p.stat().st_size for p in stem.parent.glob(f"{stem.name}.c*.parquet"))
    out = stem.parent / f"out_{int(duration_s)}_{package.name}"
    figures = json.loads(_run(_INGEST, str(stem), str(out), package=package))
    (out / "channels.mcap").unlink()
    hours = duration_s / 3600.0
    return {
        **figures,
        "input_bytes": inputs,
        "mcap_mb_per_h": figures["mcap_bytes"] / 1e6 / hours,
        "mcap_over_input": figures["mcap_bytes"] / inputs,
        "real_time_factor": duration_s / figures["wall_s"],
    }


def _table(rows: dict[float, dict[str, float]]) -> None:
    base = rows[min(rows)]
    print(f"{'recording':>9} {'peak RSS':>9} {'×30min':>7} {'wall':>7} {'RTF':>6} {'×30min':>7}"
          f" {'mcap MB/h':>9} {'mcap/input':>10}")
    for d, r in rows.items():
        print(f"{d / 3600:8.1f}h {r['peak_rss_mb']:7.0f}MB {r['peak_rss_mb'] / base['peak_rss_mb']:7.2f}"
              f" {r['wall_s']:6.1f}s {r['real_time_factor']:5.0f}× "
              f"{r['real_time_factor'] / base['real_time_factor']:7.2f} {r['mcap_mb_per_h']:9.1f}"
              f" {r['mcap_over_input']:9.2f}×")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--long", action="store_true", help="add a 24 h recording (minutes, GBs of disk)")
    parser.add_argument("--durations", type=float, nargs="+", metavar="S", default=[1800.0, 4 * 3600.0],
                        help="recording lengths in seconds (default 30 min and 4 h)")
    parser.add_argument("--baseline", metavar="REV", help="also run the package as it was at this git revision")
    args = parser.parse_args()
    durations = sorted(args.durations + ([24 * 3600.0] if args.long else []))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        packages = {"this": _REPO}
        if args.baseline:
            packages[args.baseline] = _package_at(args.baseline, folder)
        warm = simulated(60.0, folder)
        for package in packages.values():  # fills each code's compiled-kernel cache
            measure(60.0, warm, package)
        starts = {name: startup(package) for name, package in packages.items()}
        rows: dict[str, dict[float, dict[str, float]]] = {name: {} for name in packages}
        for d in durations:
            stem = simulated(d, folder)
            for name, package in packages.items():
                rows[name][d] = measure(d, stem, package)
            for p in folder.glob(f"{stem.name}.*"):
                p.unlink()
    for name in packages:
        s = starts[name]
        print(f"\n{name}: vctlog --help {s['help_s']:.2f} s; import of ingest {s['import_s']:.2f} s,"
              f" {s['import_rss_mb']:.0f} MB")
        _table(rows[name])
    if args.baseline:
        this, before = rows["this"], rows[args.baseline]
        s, b = starts["this"], starts[args.baseline]
        print(f"\nthis / {args.baseline}: --help {s['help_s'] / b['help_s']:.2f}, import"
              f" {s['import_s'] / b['import_s']:.2f} (RSS {s['import_rss_mb'] / b['import_rss_mb']:.2f})")
        print(f"{'recording':>9} {'peak RSS':>9} {'RTF':>6} {'mcap bytes':>10}")
        for d in durations:
            print(f"{d / 3600:8.1f}h {this[d]['peak_rss_mb'] / before[d]['peak_rss_mb']:9.2f}"
                  f" {this[d]['real_time_factor'] / before[d]['real_time_factor']:6.2f}"
                  f" {this[d]['mcap_bytes'] / before[d]['mcap_bytes']:10.3f}")


if __name__ == "__main__":
    main()
