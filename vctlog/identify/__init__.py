"""Closed-loop identification of the simplified actuator model (paper §3) and its drift.

- :class:`ActuatorIdentifier` (+ :class:`IdentifySettings`): one window → :class:`FitResult`,
  refined on the crank-event readings (:class:`CrankReadings`) when given.
- :func:`identify_windows`: sliding windows over a recording → the fits table (docs/formats.md);
  pass the ``/crank/events`` frame as ``crank`` for the fits on the readings.
- :func:`detect_drift` (+ :class:`DriftSettings`): the EWMA drift chart over a fits table.
"""

from vctlog import lazy_exports

_EXPORTS = {
    "ActuatorChannels": "vctlog.identify.channels",
    "DriftSettings": "vctlog.identify.drift",
    "detect_drift": "vctlog.identify.drift",
    "ActuatorIdentifier": "vctlog.identify.estimator",
    "FitResult": "vctlog.identify.estimator",
    "CrankReadings": "vctlog.identify.readings",
    "METHODS": "vctlog.identify.settings",
    "IdentifySettings": "vctlog.identify.settings",
    "FitStatus": "vctlog.identify.status",
    "FITS_SCHEMA": "vctlog.identify.windows",
    "identify_windows": "vctlog.identify.windows",
}
"""Name → the module it is imported from on first use: the settings and the status stay light
for the pipeline's planning, which needs them and not the estimator."""

__all__ = [*_EXPORTS]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
