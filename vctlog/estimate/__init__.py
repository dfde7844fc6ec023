"""Kalman estimation of cam position and velocity on the controller's 10 ms clock."""

from vctlog.estimate.cam import CamEstimate, InnovationStats, KalmanSettings, estimate_cam

__all__ = ["CamEstimate", "InnovationStats", "KalmanSettings", "estimate_cam"]
