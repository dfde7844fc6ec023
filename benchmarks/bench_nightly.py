"""Nightly pipeline throughput: the real-time factor of one long recording, and worker scaling.

1. A 1 h two-actuator recording (physical simulator, steps scenario) through the shipped
   ``pipelines/nightly.toml`` on one worker: real-time factor = recording seconds per
   processing second (floor 600×, goal 1000×), with each stage's share. A warm-up run on a
   short recording first loads every module and the JIT caches in this process, so that the
   figure is the pipeline's, not a first start's.
2. 20 recordings (one recording under 20 names: equal work each) on 2 workers vs 1
   (target ≥ 1.8× on a 2-core machine), each run the way a nightly job runs it: ``vctlog
   nightly`` in a fresh process, its start-up (imports, JIT caches, worker processes)
   included. By default with 1 h recordings (part 1's length, a night of a bench's logs) and
   15 min ones, the target's two cases; ``--lengths 60`` shows short ones, where the fixed ~3 s
   of start-up and finish that no worker count shortens weighs most.

``--hours H`` shortens or lengthens part 1 (e.g. ``--hours 0.1`` for a quick look);
``--lengths 60,300`` sets part 2's recording lengths in seconds.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from vctlog.pipeline import load_pipeline, run_pipeline
from vctlog.pipeline.executors import make_executor
from vctlog.sim import SimConfig, simulate, write_simulation

FLOOR, GOAL = 600.0, 1000.0
SPEEDUP_TARGET = 1.8
MANY_LENGTHS_S = (3600.0, 900.0)


def recording(folder: Path, stem: str, duration_s: float, seed: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return write_simulation(simulate(SimConfig(duration_s=duration_s, seed=seed)), folder / stem, "mf4")[0]


def timed_run(inbox: Path, out: Path, workers: int):
    spec = load_pipeline()
    start = time.perf_counter()
    summary = run_pipeline(spec, inbox, out, make_executor(workers))
    elapsed = time.perf_counter() - start
    failed = [r.error_line for r in summary.recordings if not r.ok]
    if failed:
        raise SystemExit("benchmark run failed:\n" + "\n".join(failed))
    return elapsed, summary


def cli_run(inbox: Path, out: Path, workers: int) -> float:
    """Wall time of ``vctlog nightly INBOX --out OUT --workers N`` in a fresh process."""
    start = time.perf_counter()
    vctlog = Path(sys.executable).parent / "vctlog"  # the console script of this environment
    subprocess.run([str(vctlog), "nightly", str(inbox), "--out", str(out),
                    "--workers", str(workers), "--quiet"], check=True)
    return time.perf_counter() - start


def stage_seconds(summary) -> dict[str, float]:
    seconds: dict[str, float] = defaultdict(float)
    for r in summary.recordings:
        for stage, s in r.seconds.items():
            seconds[stage] += s
    for b in summary.batch:
        seconds[b.stage] += b.seconds
    return dict(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--lengths", type=lambda text: tuple(float(x) for x in text.split(",")),
                        default=MANY_LENGTHS_S, help="part 2's recording lengths (s), comma-separated")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_nightly.") as tmp:
        root = Path(tmp)
        print("simulating the inputs (not timed) ...", flush=True)
        warm = root / "warm"
        recording(warm, "warm", 120.0, seed=1)
        long_inbox = root / "long"
        duration = 3600.0 * args.hours
        recording(long_inbox, "long", duration, seed=2)
        inboxes = {}
        for length in args.lengths:
            source = recording(root / f"one_{length:g}", "one", length, seed=3)
            inboxes[length] = root / f"many_{length:g}"
            inboxes[length].mkdir()
            for i in range(20):
                shutil.copy2(source, inboxes[length] / f"rec_{i:02d}.mf4")

        timed_run(warm, root / "out_warm", 1)

        elapsed, summary = timed_run(long_inbox, root / "out_long", 1)
        rtf = duration / elapsed
        verdict = "meets the goal" if rtf >= GOAL else ("meets the floor" if rtf >= FLOOR else "BELOW THE FLOOR")
        print(f"\nload average before the runs: {_load()} (2 cores; other work on the machine slows both parts)")
        print(f"\n1. {duration / 3600:g} h two-actuator recording, 1 worker: {elapsed:.1f} s "
              f"→ real-time factor {rtf:.0f}× (floor {FLOOR:.0f}×, goal {GOAL:.0f}×: {verdict})")
        for stage, s in stage_seconds(summary).items():
            print(f"   {stage:9s} {s:7.2f} s  {100 * s / elapsed:5.1f} %  ({duration / s:8.0f}× alone)")

        print("\n2. 20 recordings, `vctlog nightly` on 2 workers vs 1 (fresh processes, start-up included):")
        for length, many in inboxes.items():
            t1 = cli_run(many, root / f"cli_{length:g}_1", 1)
            t2 = cli_run(many, root / f"cli_{length:g}_2", 2)
            speedup = t1 / t2
            print(f"   20 × {length:g} s: 1 worker {t1:.1f} s, 2 workers {t2:.1f} s → speedup {speedup:.2f}× "
                  f"(target ≥ {SPEEDUP_TARGET}×: {'met' if speedup >= SPEEDUP_TARGET else 'NOT met'}); "
                  f"{20 * length / t1:.0f}× / {20 * length / t2:.0f}× real time")
        print(f"\nload average after the runs: {_load()}")


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


if __name__ == "__main__":
    main()
