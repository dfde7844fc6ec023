"""The forkserver that local worker processes (``--workers N``) are forked from.

Workers are forked from a fresh forkserver process rather than from the main one: forking a
process whose thread pools (polars, numba) are running can deadlock the child. The forkserver
imports the pipeline's stages and their numerics once, so that every worker starts with them
loaded.

This module is light on purpose: the command line starts the forkserver before it imports
the pipeline itself, so that the forkserver's imports (seconds: scipy, numba, polars, rerun)
run while the command plans the batch, on the other core.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import multiprocessing.context
import multiprocessing.forkserver
import os
import select
import signal
import threading
import time

PRELOAD = ["vctlog.pipeline.runner", "vctlog.ingest", "vctlog.estimate.noise", "vctlog.workflow",
           "vctlog.control.replay", "vctlog.viz.rerun_log"]
"""What the forkserver imports: the runner with the stages' registry, and the numerics that the
per-recording stages import when they first run (the client, which only plans and runs the
batch stages, does without them)."""


def forkserver_context(workers: int) -> multiprocessing.context.BaseContext:
    """The forkserver start method with :data:`PRELOAD`, its server started for ``workers``
    workers (a no-op when it runs already).

    polars sizes its thread pool to the machine in every process: N workers would each run
    one and contend for the cores the workers already fill. So the server, whose environment
    the workers inherit, gets ``POLARS_MAX_THREADS`` = a worker's share of the cores (unless
    the user set it); the calling process keeps its own.
    """
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    own = os.environ.get("POLARS_MAX_THREADS")
    if own is None:
        os.environ["POLARS_MAX_THREADS"] = str(max(1, len(os.sched_getaffinity(0)) // workers))
    try:
        multiprocessing.forkserver.ensure_running()
    finally:
        if own is None:
            del os.environ["POLARS_MAX_THREADS"]
    return ctx


_PR_SET_PDEATHSIG = 1
"""``prctl`` option (linux/prctl.h): the signal the kernel sends a process when its parent dies."""


def die_with(pid: int) -> None:
    """Make this worker process die with the process ``pid`` that started its pool (a pool's
    initializer). A worker's parent is the forkserver, not that process, and a worker whose
    pool's owner is gone would wait on its queue forever, so there are two ties:

    - the parent-death signal (SIGKILL): the forkserver exits as soon as its owner is gone,
      and the kernel then kills the worker at once, whatever it runs (native code included);
    - a watchdog thread that waits on a pidfd of ``pid`` and kills the worker when it ends,
      in case the forkserver outlives its owner.
    """
    prctl = getattr(ctypes.CDLL(None, use_errno=True), "prctl", None)  # Linux only
    if prctl is not None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    try:
        watch, args = _kill_self_when_done, (os.pidfd_open(pid),)
    except ProcessLookupError:  # gone already, before the tie was made
        os._exit(1)
    except (AttributeError, OSError):  # no pidfds (Linux before 5.3, other systems): polled
        watch, args = _kill_self_when_gone, (pid,)
    threading.Thread(target=watch, args=args, name="vctlog-die-with-parent", daemon=True).start()


def _kill_self_when_done(pidfd: int) -> None:
    select.select([pidfd], [], [])  # readable once the process has ended
    os.kill(os.getpid(), signal.SIGKILL)


def _kill_self_when_gone(pid: int, every_s: float = 0.5) -> None:
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(every_s)
