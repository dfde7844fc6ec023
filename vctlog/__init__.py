"""vctlog: bench logs of hydraulic VCT actuators → channels, identified models, replays.

The public API is flat (see ``docs/api.md``)::

    import vctlog
    rec = vctlog.read_recording("bench_01.mf4")      # or vctlog.recording_from_frames(crank, ctrl)
    ident = vctlog.identify_recording(rec)   # fits table + an ActuatorModel per window
    designs = vctlog.design_controllers(ident.model("inlet"))
    results = vctlog.replay(ident)                   # PID and NLI-PID replays per window
    vctlog.log_rerun(ident, "bench_01.rrd", replay=results)

Names are imported on first use, so ``import vctlog`` itself stays fast.
"""

import os
import sys
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import Any

# polars' allocator (jemalloc) keeps freed pages for ten seconds by default: a long
# recording's columns, read and checked one after another, then all stay in memory (a 24 h
# ingest held some 220 MB more after reading). One second lets them go; returning every page
# at once cost rerun a fifth more time. Set before polars first allocates, so only where
# vctlog is imported first; a caller's own setting wins.
os.environ.setdefault("_RJEM_MALLOC_CONF", "dirty_decay_ms:1000,muzzy_decay_ms:0")

try:
    __version__ = version("vctlog")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+src"

ACTUATORS = {"inlet": "ivo", "exhaust": "evo"}
"""Actuator name → channel prefix in bench recordings."""

_EXPORTS = {
    "read_recording": "vctlog.api",
    "recording_from_frames": "vctlog.api",
    "write_recording": "vctlog.api",
    "simulate": "vctlog.api",
    "estimate_channels": "vctlog.api",
    "ingest_recording": "vctlog.api",
    "read_channels": "vctlog.api",
    "open_channels": "vctlog.api",
    "write_channels": "vctlog.api",
    "identify_recording": "vctlog.api",
    "Identification": "vctlog.api",
    "design_controllers": "vctlog.api",
    "step_responses": "vctlog.api",
    "replay": "vctlog.api",
    "log_rerun": "vctlog.api",
    "run_nightly": "vctlog.api",
    "Recording": "vctlog.recording",
    "ValidationSettings": "vctlog.recording",
    "ChannelMap": "vctlog.recording",
    "Channels": "vctlog.channels",
    "ChannelsFile": "vctlog.channels",
    "SpilledChannels": "vctlog.channels",
    "KalmanSettings": "vctlog.estimate",
    "IdentifySettings": "vctlog.identify",
    "DriftSettings": "vctlog.identify",
    "detect_drift": "vctlog.identify",
    "ActuatorModel": "vctlog.model",
    "StaticMap": "vctlog.model",
    "TuningSettings": "vctlog.control.tuning",
    "ReplaySettings": "vctlog.control.settings",
    "ReplayResults": "vctlog.control.replay",
    "VctlogError": "vctlog.errors",
    "BadRecording": "vctlog.errors",
    "UsageError": "vctlog.errors",
}

__all__ = ["ACTUATORS", "__version__", *_EXPORTS]


def lazy_exports(package: str, exports: dict[str, str]):
    """The module ``__getattr__`` and ``__dir__`` of a package whose names (``exports``: name →
    module) are imported on first use, so that importing the package, or one light module of
    it, does not load the numerics of the others."""

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(import_module(module), name)
        setattr(sys.modules[package], name, value)  # later lookups skip this hook
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
