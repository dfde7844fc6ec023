"""Rerun output: one ``.rrd`` per recording with its default blueprint, and the viewer.

- :func:`log_recording` (:mod:`vctlog.viz.rerun_log`): a recording's channels, fits, replays
  → an ``.rrd`` file (:class:`RrdFile`) or a running viewer (:class:`LiveViewer`);
- :func:`view` (:mod:`vctlog.viz.viewer`): open an ``.rrd`` in the desktop viewer, or serve the
  web viewer on 127.0.0.1.

Timelines and entity paths: :mod:`vctlog.viz.paths`; the replay-trace frame:
:mod:`vctlog.viz.inputs`; the layout: :mod:`vctlog.viz.blueprint`.
"""

from vctlog.viz.inputs import REPLAY_TRACE_SCHEMA
from vctlog.viz.layout import Layout
from vctlog.viz.rerun_log import (
    DEFAULT_VIEWER_URL,
    LiveViewer,
    LogSettings,
    RrdFile,
    Sink,
    log_recording,
)
from vctlog.viz.viewer import find_rrd, serve_web, view

__all__ = [
    "DEFAULT_VIEWER_URL",
    "REPLAY_TRACE_SCHEMA",
    "Layout",
    "LiveViewer",
    "LogSettings",
    "RrdFile",
    "Sink",
    "find_rrd",
    "log_recording",
    "serve_web",
    "view",
]
