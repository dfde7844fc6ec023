"""Rerun output: one ``.rrd`` per recording with its default blueprint, and the viewer.

- :func:`log_recording` (:mod:`vctlog.viz.rerun_log`): a recording's channels, fits, replays
  → an ``.rrd`` file (:class:`RrdFile`) or a running viewer (:class:`LiveViewer`);
- :func:`log_channels`: only the channels' series, which an ``.rrd`` beside its channels file
  leaves to that file (:func:`left_channels`);
- :func:`view` (:mod:`vctlog.viz.viewer`): open an ``.rrd`` in the desktop viewer, or serve the
  web viewer on 127.0.0.1, with the channels it left to its channels file.

Timelines and entity paths: :mod:`vctlog.viz.paths`; the replay-trace frame:
:mod:`vctlog.viz.inputs`; the layout: :mod:`vctlog.viz.blueprint`.
"""

from vctlog import lazy_exports

_EXPORTS = {
    "REPLAY_TRACE_SCHEMA": "vctlog.viz.inputs",
    "Layout": "vctlog.viz.layout",
    "DEFAULT_VIEWER_URL": "vctlog.viz.rerun_log",
    "LiveViewer": "vctlog.viz.rerun_log",
    "LogSettings": "vctlog.viz.settings",
    "RrdFile": "vctlog.viz.rerun_log",
    "Sink": "vctlog.viz.rerun_log",
    "LeftChannels": "vctlog.viz.rerun_log",
    "left_channels": "vctlog.viz.rerun_log",
    "log_channels": "vctlog.viz.rerun_log",
    "log_recording": "vctlog.viz.rerun_log",
    "find_rrd": "vctlog.viz.viewer",
    "serve_web": "vctlog.viz.viewer",
    "view": "vctlog.viz.viewer",
}
"""Name → the module it is imported from on first use (rerun is loaded only by what logs or views)."""

__all__ = [
    "DEFAULT_VIEWER_URL",
    "REPLAY_TRACE_SCHEMA",
    "Layout",
    "LeftChannels",
    "LiveViewer",
    "LogSettings",
    "RrdFile",
    "Sink",
    "left_channels",
    "find_rrd",
    "log_channels",
    "log_recording",
    "serve_web",
    "view",
]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
