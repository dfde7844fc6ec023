"""Closed-loop identification of the simplified actuator model (paper §3) and its drift.

- :class:`ActuatorIdentifier` (+ :class:`IdentifySettings`): one window → :class:`FitResult`,
  refined on the crank-event readings (:class:`CrankReadings`) when given.
- :func:`identify_windows`: sliding windows over a recording → the fits table (docs/formats.md);
  pass the ``/crank/events`` frame as ``crank`` for the fits on the readings.
- :func:`detect_drift` (+ :class:`DriftSettings`): the EWMA drift chart over a fits table.
"""

from vctlog.identify.channels import ActuatorChannels
from vctlog.identify.drift import DriftSettings, detect_drift
from vctlog.identify.estimator import ActuatorIdentifier, FitResult
from vctlog.identify.readings import CrankReadings
from vctlog.identify.settings import METHODS, IdentifySettings
from vctlog.identify.status import FitStatus
from vctlog.identify.windows import FITS_SCHEMA, identify_windows

__all__ = [
    "FITS_SCHEMA",
    "METHODS",
    "ActuatorChannels",
    "ActuatorIdentifier",
    "CrankReadings",
    "DriftSettings",
    "FitResult",
    "FitStatus",
    "IdentifySettings",
    "detect_drift",
    "identify_windows",
]
