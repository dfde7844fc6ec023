"""A fleet night on Dask: many benches' recordings on a cluster of worker processes vs one worker.

Simulates ``--benches`` recordings of ``--minutes`` each (simplified plant, Parquet, one engine
per bench) and runs the shipped ``pipelines/nightly.toml`` over them, in this process:

1. **inline**, one worker (``--workers 1``): the baseline, and the CPU cost of a recorded hour;
2. on a **LocalCluster** of ``--workers`` worker processes (standing in for nodes) through
   ``--scheduler``: wall, real-time factor, speedup over the inline run, how many
   recordings each worker ran (from the scheduler's task stream), and the scheduler's own cost
   of a task (tasks that do nothing);
3. with ``--kill-one``, the same night on the cluster with one worker process killed
   (SIGKILL) while it runs a recording, once a quarter of the night is done: its recording is
   redone on another worker, and the extra wall time is what the redo cost;
4. the batch stages (drift, report), which run once in the client over every window of the
   night, at the whole fleet and at half of it (inline runs): how their time grows with the
   windows, and the drift history's bytes per window.

The LocalCluster's scheduler runs in this process, beside the client and its batch stages.

Before the timed runs, a short recording goes through inline and on the cluster, so that every
process has loaded the stages and the JIT caches: the figures are the night's, not a first
start's. The cluster starts (its workers import vctlog) before the timing too.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import polars as pl
from distributed import Client, LocalCluster

from vctlog.pipeline import load_pipeline, run_pipeline
from vctlog.pipeline.executors import DaskExecutor, InlineExecutor
from vctlog.sim import SimConfig, simulate, write_simulation

TASK = "run_recording"
"""The key prefix of the per-recording tasks (the runner's task function)."""


def simulate_fleet(inbox: Path, benches: int, duration_s: float) -> None:
    for i in range(benches):
        config = SimConfig(duration_s=duration_s, seed=100 + i, plant="simplified", engine_id=f"BENCH-{i:03d}")
        write_simulation(simulate(config), inbox / f"bench{i:03d}", "parquet")


def timed_run(inbox: Path, out: Path, executor):
    """(wall s, this process's CPU s, summary) of one nightly run."""
    start, cpu = time.perf_counter(), time.process_time()
    summary = run_pipeline(load_pipeline(), inbox, out, executor)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    failed = [r.error_line for r in summary.recordings if not r.ok]
    if failed:
        raise SystemExit("benchmark run failed:\n" + "\n".join(failed))
    return elapsed, cpu, summary


def workers_cpu_s(client) -> float:
    """The CPU seconds the cluster's worker processes have used so far."""
    return sum(client.run(time.process_time).values())


def batch_seconds(summary) -> dict[str, float]:
    return {b.stage: b.seconds for b in summary.batch}


def output_bytes(out: Path) -> int:
    return sum(p.stat().st_size for p in out.rglob("*") if p.is_file() and p.relative_to(out).parts[0] != ".vctlog")


def tasks_per_worker(client, since: float) -> Counter:
    return Counter(t["worker"] for t in client.get_task_stream(start=since) if t["key"].startswith(TASK))


def task_overhead_s(client, n: int = 200) -> float:
    """Seconds per task of ``n`` tasks that do nothing: the scheduler's own cost of a task."""
    start = time.perf_counter()
    client.gather(client.map(_nothing, range(n), pure=False))
    return (time.perf_counter() - start) / n


def _nothing(i: int) -> int:
    return i


def _executing(dask_worker) -> int:
    return dask_worker.state.executing_count


def kill_a_busy_worker(client, out: Path, after: int, killed: list, stop: threading.Event) -> None:
    """Once ``after`` recordings are done in ``out``, SIGKILL a worker process that is running
    one; appends (address, seconds since the call) to ``killed``."""
    start = time.perf_counter()
    done = out / ".vctlog" / "manifests" / "recordings"
    while not stop.wait(0.05):
        if len(list(done.glob("*/rerun.json"))) < after:
            continue
        busy = [addr for addr, n in client.run(_executing).items() if n]
        if busy:
            pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append((busy[0], time.perf_counter() - start))
            return


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--benches", type=int, default=12, help="recordings in the night (one per bench)")
    parser.add_argument("--minutes", type=float, default=5.0, help="length of each recording")
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the cluster")
    parser.add_argument("--kill-one", action="store_true", help="also run the night with one worker killed")
    args = parser.parse_args()
    if args.benches < 2 or args.minutes <= 0 or args.workers < 1:
        parser.error("--benches must be at least 2, --minutes positive, --workers at least 1")

    duration = 60.0 * args.minutes
    load_before = _load()
    hours = args.benches * duration / 3600.0
    with tempfile.TemporaryDirectory(prefix="bench_fleet.") as tmp:
        root = Path(tmp)
        print(f"simulating {args.benches} × {args.minutes:g} min (not timed) ...", flush=True)
        warm = root / "warm"
        write_simulation(simulate(SimConfig(duration_s=60.0, seed=1, plant="simplified")), warm / "warm", "parquet")
        inbox = root / "inbox"
        simulate_fleet(inbox, args.benches, duration)
        half = root / "half"
        half.mkdir()
        for i in range(args.benches // 2):
            for path in inbox.glob(f"bench{i:03d}.*"):
                shutil.copy2(path, half / path.name)

        timed_run(warm, root / "out_warm", InlineExecutor())
        t_inline, cpu_inline, inline = timed_run(inbox, root / "out_inline", InlineExecutor())
        _, _, half_night = timed_run(half, root / "out_half", InlineExecutor())

        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, protocol="tcp://",
                          dashboard_address=None) as cluster, Client(cluster) as client:
            address = cluster.scheduler_address
            timed_run(warm, root / "out_warm_dask", DaskExecutor(address))
            client.get_task_stream()  # starts the scheduler's record of tasks
            since, cpu_workers = time.time(), workers_cpu_s(client)
            t_dask, cpu_client, dask_night = timed_run(inbox, root / "out_dask", DaskExecutor(address))
            cpu_workers = workers_cpu_s(client) - cpu_workers
            spread = tasks_per_worker(client, since)
            per_task = task_overhead_s(client)
            if args.kill_one:
                killed: list = []
                stop = threading.Event()
                out_kill = root / "out_kill"
                killer = threading.Thread(target=kill_a_busy_worker,
                                          args=(client, out_kill, max(1, args.benches // 4), killed, stop))
                since = time.time()
                killer.start()
                try:
                    t_kill, _, _ = timed_run(inbox, out_kill, DaskExecutor(address))
                finally:
                    stop.set()
                    killer.join()
                spread_kill = tasks_per_worker(client, since)

        print(f"\nload average before the runs: {load_before} ({os.cpu_count()} cores; other work slows every figure)")
        print(f"\n{args.benches} benches × {args.minutes:g} min = {hours:.2f} recorded hours, shipped nightly.toml")
        print(f"1. inline, 1 worker:        {t_inline:7.1f} s  {3600 * hours / t_inline:6.0f}× real time  "
              f"({t_inline / hours:.0f} s per recorded hour)")
        print(f"2. LocalCluster, {args.workers} workers: {t_dask:7.1f} s  {3600 * hours / t_dask:6.0f}× real time  "
              f"speedup {t_inline / t_dask:.2f}×")
        print(f"   CPU: inline {cpu_inline:.1f} s; on the cluster {cpu_workers:.1f} s in the workers "
              f"+ {cpu_client:.1f} s in this process (batch stages, client, scheduler)")
        for worker, n in sorted(spread.items()):
            print(f"   {worker}: {n} recordings")
        print(f"   the scheduler's own cost of a task: {1e3 * per_task:.1f} ms (200 tasks that do nothing)")
        if args.kill_one:
            if killed:
                addr, at = killed[0]
                print(f"3. one worker killed at {at:.1f} s ({addr}): {t_kill:7.1f} s, "
                      f"the redo cost {t_kill - t_dask:+.1f} s against run 2")
            else:
                print(f"3. no worker was killed (the night ended first): {t_kill:.1f} s")
            for worker, n in sorted(spread_kill.items()):
                print(f"   {worker}: {n} recordings")
        out_mb = output_bytes(root / "out_dask") / 1e6
        print(f"\noutputs: {out_mb:.1f} MB, {out_mb / hours:.1f} MB per recorded hour")
        print("\n4. batch stages in the client (inline runs):")
        for label, summary, out in (("half", half_night, root / "out_half"), ("whole", inline, root / "out_inline")):
            windows = pl.read_parquet(out / "drift.parquet").height
            s = batch_seconds(summary)
            print(f"   {label:5s} {len(summary.recordings):4d} recordings {windows:6d} windows: drift {s['drift']:6.2f} s, "
                  f"report {s['report']:6.2f} s ({1e3 * (s['drift'] + s['report']) / windows:.2f} ms per window); "
                  f"drift.parquet {(out / 'drift.parquet').stat().st_size / windows:.0f} B per window")
        dask_batch = batch_seconds(dask_night)
        print(f"   on the cluster run: drift {dask_batch['drift']:.2f} s, report {dask_batch['report']:.2f} s")
        print(f"\nload average after the runs: {_load()}")


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


if __name__ == "__main__":
    main()
