"""vctlog: bench logs of hydraulic VCT actuators → channels, identified models, replays."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vctlog")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+src"

ACTUATORS = {"inlet": "ivo", "exhaust": "evo"}
"""Actuator name → channel prefix in bench recordings (CONTRACT §1)."""
