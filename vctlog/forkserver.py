"""The forkserver that local worker processes (``--workers N``) are forked from.

Workers are forked from a fresh forkserver process rather than from the main one: forking a
process whose thread pools (polars, numba) are running can deadlock the child. The forkserver
imports the pipeline's stages once, so that every worker starts with them loaded.

This module is light on purpose: the command line starts the forkserver before it imports
the pipeline itself, so that the two imports (seconds each: scipy, numba, polars, rerun,
asammdf) run side by side on two cores instead of one after the other.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.context
import multiprocessing.forkserver

PRELOAD = ["vctlog.pipeline.runner"]
"""What the forkserver imports (and through the runner every stage)."""


def forkserver_context() -> multiprocessing.context.BaseContext:
    """The forkserver start method with :data:`PRELOAD`, its server started (a no-op when it
    runs already)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    multiprocessing.forkserver.ensure_running()
    return ctx
