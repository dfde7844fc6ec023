"""Kalman estimation of cam position and velocity on the controller's 10 ms clock."""

from vctlog import lazy_exports

_EXPORTS = {
    "CamEstimate": "vctlog.estimate.cam",
    "InnovationStats": "vctlog.estimate.cam",
    "KalmanSettings": "vctlog.estimate.cam",
    "estimate_cam": "vctlog.estimate.cam",
}
"""Name → the module it is imported from on first use."""

__all__ = [*_EXPORTS]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
