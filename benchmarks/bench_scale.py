"""Every stage against the recording's length: peak RSS, bytes per hour of each output, real-time factor.

Each case is simulated (simplified plant, Parquet) and then put through ``vctlog ingest``,
``identify``, ``replay`` and ``rerun``, each stage in a process of its own, so that each peak RSS
is that stage's alone (imports included) and each wall time includes the stage's start-up, as a
command pays it. Figures are printed as ratios against the shortest case of the same run, never
asserted: peak RSS per stage, each output's bytes per recorded hour and over the input's, and the
real-time factor of the four commands together. ``--long`` adds an 8 h and a 24 h recording.
``--stages ingest`` measures ingest alone. ``--baseline REV`` also runs every recording with the
package as it was at the git revision REV, and prints this code's figures over that one's,
start-up included (``vctlog --help``, and the import of ingest, which a worker pays before its
first recording). ``--recordings DIR`` keeps the simulated recordings for the next run.

    PYTHONPATH=. python benchmarks/bench_scale.py [--long] [--durations S ...] [--baseline REV] [--recordings DIR]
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

_STAGE = """
import json, resource, sys, time
from vctlog.cli import main
t0 = time.perf_counter()
status = main(sys.argv[1:])
print(json.dumps({"status": status, "wall_s": time.perf_counter() - t0,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

STAGES = ("ingest", "identify", "replay", "rerun")
OUTPUTS = {"channels.mcap": "mcap", "fits.parquet": "fits", "replay.parquet": "replay",
           "replay_traces.parquet": "traces", ".rrd": "rrd"}
"""Output file (or suffix) → its short name in the table."""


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
    """The recording of ``duration_s`` in ``folder``, simulated unless it is there already."""
    stem = folder / f"rec_{int(duration_s)}"
    if not all((folder / f"{stem.name}.{part}.parquet").exists() for part in ("ctrl", "crank")):
        _run(_SIMULATE, str(duration_s), str(stem))
    return stem


def _stage_args(stage: str, stem: Path, out: Path) -> list[str]:
    return ["ingest", str(stem), "--out", str(out), "--quiet"] if stage == "ingest" else [stage, str(out), "--quiet"]


def _output_bytes(out: Path) -> dict[str, int]:
    sizes = {}
    for f in out.iterdir():
        key = next((name for pattern, name in OUTPUTS.items() if f.name == pattern or f.name.endswith(pattern)), None)
        if key is not None:
            sizes[key] = f.stat().st_size
    return sizes


def measure(duration_s: float, stem: Path, stages: tuple[str, ...], package: Path = _REPO,
            work: Path | None = None) -> dict:
    inputs = sum(p.stat().st_size for p in stem.parent.glob(f"{stem.name}.c*.parquet"))
    out = (stem.parent if work is None else work) / f"out_{int(duration_s)}_{package.name}"
    per_stage = {}
    for stage in stages:
        figures = json.loads(_run(_STAGE, *_stage_args(stage, stem, out), package=package))
        if figures["status"] != 0:
            raise SystemExit(f"bench_scale: {stage} exited with {figures['status']} on {stem}")
        per_stage[stage] = figures
    sizes = _output_bytes(out)
    for f in out.iterdir():
        f.unlink()
    out.rmdir()
    hours = duration_s / 3600.0
    wall = sum(f["wall_s"] for f in per_stage.values())
    return {
        "stages": per_stage,
        "input_bytes": inputs,
        "mb_per_h": {k: v / 1e6 / hours for k, v in sizes.items()},
        "over_input": {k: v / inputs for k, v in sizes.items()},
        "all_over_input": sum(sizes.values()) / inputs,
        "wall_s": wall,
        "real_time_factor": duration_s / wall,
        "peak_rss_mb": max(f["peak_rss_mb"] for f in per_stage.values()),
    }


def _table(rows: dict[float, dict]) -> None:
    base = rows[min(rows)]
    stages = list(base["stages"])
    outputs = [k for k in OUTPUTS.values() if k in base["mb_per_h"]]
    print(f"{'recording':>9} " + " ".join(f"{s + ' MB':>12}" for s in stages)
          + f" {'peak ×first':>11} {'wall':>7} {'RTF':>6}")
    for d, r in rows.items():
        print(f"{d / 3600:8.2f}h " + " ".join(f"{r['stages'][s]['peak_rss_mb']:12.0f}" for s in stages)
              + f" {r['peak_rss_mb'] / base['peak_rss_mb']:11.2f} {r['wall_s']:6.1f}s {r['real_time_factor']:5.0f}×")
    print(f"{'recording':>9} {'input MB/h':>10} " + " ".join(f"{o + ' MB/h':>12}" for o in outputs)
          + f" {'all/input':>9}")
    for d, r in rows.items():
        print(f"{d / 3600:8.2f}h {r['input_bytes'] / 1e6 / (d / 3600):10.1f} "
              + " ".join(f"{r['mb_per_h'].get(o, 0.0):12.1f}" for o in outputs) + f" {r['all_over_input']:8.2f}×")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--long", action="store_true", help="add 8 h and 24 h recordings (many minutes, GBs of disk)")
    parser.add_argument("--durations", type=float, nargs="+", metavar="S", default=[900.0, 3600.0, 4 * 3600.0],
                        help="recording lengths in seconds (default 15 min, 1 h and 4 h)")
    parser.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES),
                        help="the stages to run, in order (each needs the ones before it)")
    parser.add_argument("--baseline", metavar="REV", help="also run the package as it was at this git revision")
    parser.add_argument("--recordings", metavar="DIR", type=Path,
                        help="keep the simulated recordings in DIR and reuse those already there (a 24 h "
                             "one takes ~10 min to simulate)")
    args = parser.parse_args()
    stages = tuple(s for s in STAGES if s in args.stages)
    durations = sorted(args.durations + ([8 * 3600.0, 24 * 3600.0] if args.long else []))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        packages = {"this": _REPO}
        if args.baseline:
            packages[args.baseline] = _package_at(args.baseline, folder)
        warm = simulated(60.0, folder)
        for package in packages.values():  # fills each code's compiled-kernel cache
            measure(60.0, warm, stages, package)
        starts = {name: startup(package) for name, package in packages.items()}
        rows: dict[str, dict[float, dict]] = {name: {} for name in packages}
        kept = args.recordings
        if kept is not None:
            kept.mkdir(parents=True, exist_ok=True)
        for d in durations:
            stem = simulated(d, folder if kept is None else kept)
            for name, package in packages.items():
                rows[name][d] = measure(d, stem, stages, package, folder)
            if kept is None:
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
        print(f"{'recording':>9} " + " ".join(f"{st + ' RSS':>12}" for st in stages) + f" {'RTF':>6} {'all bytes':>9}")
        for d in durations:
            print(f"{d / 3600:8.2f}h " + " ".join(
                f"{this[d]['stages'][st]['peak_rss_mb'] / before[d]['stages'][st]['peak_rss_mb']:12.2f}"
                for st in stages)
                + f" {this[d]['real_time_factor'] / before[d]['real_time_factor']:6.2f}"
                + f" {this[d]['all_over_input'] / before[d]['all_over_input']:9.3f}")

if __name__ == "__main__":
    main()
