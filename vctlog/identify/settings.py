"""Configuration of the identifier (frozen: one value per run, recorded with the results)."""

from __future__ import annotations

from dataclasses import dataclass, field

from vctlog.errors import UsageError
from vctlog.identify.drift import DriftSettings

METHODS = ("direct", "projection")
"""``direct``: the paper's output-error fit with the applied duty. ``projection``: Forssell &
Ljung's projection method (stage 1: non-causal FIR reference → duty; stage 2: the fit with the
projected, noise-free duty)."""


@dataclass(frozen=True)
class IdentifySettings:
    """How windows are cut and fitted. Times in seconds, duty as a fraction, angles in deg.

    The settings of :func:`vctlog.identify_recording` (and of ``vctlog identify`` and the
    nightly's ``[identify]`` section): how a recording is cut into sliding windows, which
    windows carry enough information to fit, and how each is fitted. Frozen, and recorded with
    the results (:attr:`vctlog.api.Identification.settings`). The constructor raises
    :class:`vctlog.UsageError` for a value out of range.

    Parameters
    ----------
    window_s : float, default 100.0
        Length of each window (s).
    hop_s : float, default 50.0
        Time between the starts of consecutive windows (s): half the window, so each sample
        is fitted twice; a finer hop fits the same data again and, on the drift chart's
        calibration recordings, did not flag warm-ups sooner on average.
    train_fraction : float, default 0.8
        First part of each window that fits the model; the rest validates it (paper: 80 s / 20 s).
    method : {"direct", "projection"}, default "direct"
        The paper's output-error fit with the applied duty, or Forssell & Ljung's projection
        method (:data:`vctlog.identify.settings.METHODS`).
    delay_search : int, default 2
        Delays tried: ± this many ticks around the impulse-response estimate (± 1 around a warm
        start's delay).
    max_delay_steps : int, default 30
        Longest delay considered (ticks); a window's first ``max_delay_steps + 1`` samples,
        whose delayed duty lies before it, are not fitted.
    null_halfwidth : float, default 0.1
        The null duty ``u0`` is searched within ± this (duty) of the duty where the loop rests.
    null_consistency_z : float or None, default 3.0
        The null is the inverse-variance mean of the fitted ``u0`` and the rest duty; when
        they lie further apart than this many σ, the fit's note says the map's shape around
        the null is not (7)'s. None: the fitted ``u0`` alone.
    stop_tolerance_deg : float, default 0.5
        Without the estimator's ``at_stop`` flag, samples within this (deg) of the window's
        extreme positions count as at an end stop and are left out.
    stop_release_s : float, default 0.05
        Left out after a stop stretch, while the piston breaks away (s).
    min_usable_fraction : float, default 0.3
        Fewest share of valid samples off the end stops for a window to be fitted.
    min_reference_span_deg : float, default 2.0
        Least span of the reference over the window (deg).
    min_velocity_snr : float, default 4.0
        Least ratio of the velocity's 99th percentile to its noise.
    min_branch_fraction : float, default 0.01
        Least share of samples with the duty on each side of its rest value (both branches of
        the map seen).
    limit_evidence : float, default 25.0
        Δχ² (long-run variance units) a saturation limit needs to count as identified; below
        it the limit is pinned to the observed duty range and reported without σ.
    fit_readings : bool, default True
        Refine each fit on the crank-event readings when they are at hand
        (:mod:`vctlog.identify.readings`).
    readings_max_loss_pct : float or None, default 1.0
        Points of validation fit on the velocity the fit on the readings may lose against the
        fit on the velocity before the velocity fit is kept instead. None: always the readings.
    reading_segment_s : float, default 10.0
        Length of the segments over which model and readings are compared (s).
    min_fitted_readings : int, default 200
        With fewer readings in a window, its fit stays on the velocity estimate.
    hac_lag_s : float, default 0.5
        Last lag of the Newey–West window for the parameter covariance (s).
    projection_lags_s : (float, float), default (0.3, 1.5)
        Non-causal and causal FIR length of the projection method's first stage (s).
    projection_order : int, default 3
        Channels of reference increments the projection's FIR regresses on (1–5).
    max_speed_ratio : float or None, default 1.5
        A window whose engine speed (95th over 5th percentile) spans more than this is reported
        ``unidentifiable``, not fitted. None: fit every window.
    drift : DriftSettings, default DriftSettings()
        The drift chart run over the fits table.

    Examples
    --------
    >>> from vctlog import IdentifySettings
    >>> settings = IdentifySettings(window_s=20.0, hop_s=10.0, method="projection")
    >>> settings.train_fraction, settings.drift.limit
    (0.8, 4.0)
    >>> IdentifySettings(train_fraction=1.0)
    Traceback (most recent call last):
        ...
    vctlog.errors.UsageError: identify train_fraction must lie strictly between 0 and 1
    """

    window_s: float = 100.0
    hop_s: float = 50.0
    """Half the default window. A finer hop fits the same data again (five times over at 20 s)
    and, on the drift chart's calibration recordings, did not flag warm-ups sooner on average
    (:class:`vctlog.identify.drift.DriftSettings`)."""
    train_fraction: float = 0.8
    """First part of each window fits the model, the rest validates it (paper: 80 s / 20 s)."""
    method: str = "direct"
    delay_search: int = 2
    """Delays tried: ± this many samples around the impulse-response estimate (± 1 around a
    warm start's delay)."""
    max_delay_steps: int = 30
    null_halfwidth: float = 0.1
    """The null duty is searched within ± this of the duty where the loop rests; the saturation
    limits lie beyond that band."""
    null_consistency_z: float | None = 3.0
    """The null is the inverse-variance mean of the fitted ``u0`` and the duty the loop rests
    at; when the two lie further apart than this many σ of their difference, the fit's note
    says that the map's shape around the null is not (7)'s. None: the fitted ``u0`` alone."""
    stop_tolerance_deg: float = 0.5
    stop_release_s: float = 0.05
    """Left out after a stop stretch, while the piston breaks away."""
    min_usable_fraction: float = 0.3
    min_reference_span_deg: float = 2.0
    min_velocity_snr: float = 4.0
    min_branch_fraction: float = 0.01
    limit_evidence: float = 25.0
    """Δχ² (long-run variance units) a saturation limit needs to count as identified; below it
    the limit is pinned to the observed duty range and reported without σ."""
    fit_readings: bool = True
    """Refine each fit on the crank-event readings when the caller passes them (the velocity
    estimate's smoothing biases a fit on it: :mod:`vctlog.identify.readings`)."""
    readings_max_loss_pct: float | None = 1.0
    """The readings remove the velocity estimate's smear, which costs a fit on the velocity
    a fraction of a point of validation fit (at most 0.3 on the simplified plant); a readings
    fit that predicts the validation velocity worse than that by more than this (points) has
    traded the map for dynamics (8)–(9) do not have, and the velocity fit — the paper's
    criterion — is kept, with a note. None: always keep the readings fit."""
    reading_segment_s: float = 10.0
    """Length of the segments over which model and readings are compared (s): each has its own
    position offset and initial velocity, so the model's drift never builds up for longer;
    shorter segments bias the fit (:mod:`vctlog.identify.readings`)."""
    min_fitted_readings: int = 200
    """Fewer readings than this in a window's fit: it stays on the velocity estimate."""
    hac_lag_s: float = 0.5
    """Last lag of the Newey–West window for the parameter covariance."""
    projection_lags_s: tuple[float, float] = (0.3, 1.5)
    """Non-causal and causal FIR length of the projection method's stage 1."""
    projection_order: int = 3
    max_speed_ratio: float | None = 1.5
    """A window whose engine speed (95th over 5th percentile) spans more than this is reported
    ``unidentifiable``, not fitted: the phaser's gains follow the oil pressure (a 1000 → 3000 rpm
    sweep doubles them) and no single model (7)–(8) holds. None: fit every window."""
    drift: DriftSettings = field(default_factory=DriftSettings)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UsageError(f"identify method must be one of {', '.join(METHODS)}, not {self.method!r}")
        if not (self.window_s > 0 and self.hop_s > 0):
            raise UsageError("identify window and hop must be positive seconds")
        if not 0.0 < self.train_fraction < 1.0:
            raise UsageError("identify train_fraction must lie strictly between 0 and 1")
        if self.delay_search < 0 or self.max_delay_steps < 1:
            raise UsageError("identify delay_search must be >= 0 and max_delay_steps >= 1")
        if not self.reading_segment_s > 0:
            raise UsageError("identify reading_segment_s must be positive seconds")
        if self.max_speed_ratio is not None and not self.max_speed_ratio > 1.0:
            raise UsageError("identify max_speed_ratio must be above 1 (or None)")
        if self.readings_max_loss_pct is not None and not self.readings_max_loss_pct >= 0.0:
            raise UsageError("identify readings_max_loss_pct must be >= 0 (or None)")
        if self.null_consistency_z is not None and not self.null_consistency_z > 0.0:
            raise UsageError("identify null_consistency_z must be positive (or None)")
        if self.projection_order not in (1, 2, 3, 4, 5):
            raise UsageError("identify projection_order must be 1…5")


DEFAULT_SETTINGS = IdentifySettings()
"""The settings used when a caller gives none."""
