"""A long recording through the nightly: the later stages going through ingest's spill, or
each parsing the channels file.

A recording longer than the nightly's handover (1 h) is not kept in memory between ingest and
the later stages of its task: ingest spills the channels it writes (Arrow IPC, beside the
outputs) and identify, replay and rerun go through the spill piece by piece. The baseline, in
the same process, is the same run with the spill turned off, where each of those stages parses
the channels file's JSON again. Both runs go through ``vctlog.pipeline.run_pipeline`` with
the shipped pipeline on one worker (inline), into fresh output folders, twice each (parsed,
spilled, spilled, parsed; the faster of each pair counts); the figures are each stage's
seconds, the four stages' total and its real-time factor, and the ratio of the two.

    PYTHONPATH=. python benchmarks/bench_spill.py [--duration S] [--recordings DIR]

``--recordings DIR`` reuses (or keeps) the simulated recording, as ``bench_scale.py`` does.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path
from unittest import mock

from bench_scale import simulated

from vctlog.pipeline import load_pipeline, run_pipeline
from vctlog.pipeline import stages as stage_registry

STAGES = ("ingest", "identify", "replay", "rerun")


def night(recording: Path, out: Path, spill: bool) -> dict[str, float]:
    """Seconds of each per-recording stage for ``recording`` alone in an inbox, into ``out``."""
    inbox = out / "inbox"
    inbox.mkdir(parents=True)
    for f in recording.parent.glob(f"{recording.name}.*"):
        if not f.name.endswith(("truth.json", "truth.parquet")):
            shutil.copy(f, inbox / f.name)  # (a link out of the inbox would be refused)
    ingest = stage_registry.api.ingest_recording

    def without_spill(*args, spill=None, **kwargs):
        return ingest(*args, **kwargs)

    with mock.patch.object(stage_registry.api, "ingest_recording", ingest if spill else without_spill):
        summary = run_pipeline(load_pipeline(), inbox, out / "out")
    [outcome] = summary.recordings
    assert outcome.ok, outcome.error_line
    return {s: outcome.seconds[s] for s in STAGES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4 * 3600.0, help="recording length (s; default 4 h)")
    parser.add_argument("--recordings", type=Path, default=None, help="keep the simulated recording here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.recordings or Path(tmp) / "recs"
        folder.mkdir(parents=True, exist_ok=True)
        recording = simulated(args.duration, folder)
        hours = args.duration / 3600.0
        # in the order parsed, spilled, spilled, parsed, each the faster of its two: the first
        # run pays the process's imports and compiled-kernel loads, and a trend in the
        # machine's load falls on both alike
        runs: dict[str, dict[str, float]] = {}
        for i, (name, spill) in enumerate((("parsed", False), ("spilled", True), ("spilled", True),
                                           ("parsed", False))):
            seconds = night(recording, Path(tmp) / f"{name}{i}", spill)
            shutil.rmtree(Path(tmp) / f"{name}{i}")
            if name not in runs or sum(seconds.values()) < sum(runs[name].values()):
                runs[name] = seconds
        print(f"{hours:g} h recording, one worker, seconds per stage:")
        print(f"{'stage':>10} {'parsed':>9} {'spilled':>9}")
        for s in STAGES:
            print(f"{s:>10} {runs['parsed'][s]:9.2f} {runs['spilled'][s]:9.2f}")
        total = {k: sum(v.values()) for k, v in runs.items()}
        print(f"{'all four':>10} {total['parsed']:9.2f} {total['spilled']:9.2f}   "
              f"({total['parsed'] / total['spilled']:.2f}× faster spilled; real time "
              f"{args.duration / total['parsed']:.0f}× → {args.duration / total['spilled']:.0f}×)")


if __name__ == "__main__":
    main()
