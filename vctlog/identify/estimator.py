"""Identification of one window: the simplified model (7)–(9) from closed-loop bench data.

:class:`ActuatorIdentifier` is configured once (:class:`IdentifySettings`) and ``fit`` turns
one window of channels into a :class:`FitResult`:

1. usable samples: valid, off the end stops, past the first ``max_delay`` samples (whose
   delayed duty lies before the window); the first ``train_fraction`` identifies, the rest
   validates;
2. excitation checks (:mod:`vctlog.identify.excitation`): no fit on data without information;
3. the input: the applied duty (``direct``) or its projection on the reference
   (``projection``, :mod:`vctlog.identify.closed_loop`);
4. the delay's initial value from the impulse response reference → velocity
   (:mod:`vctlog.identify.delay`), or the warm start's; the integer delay is then searched
   around it, each candidate fitted by variable projection (:mod:`vctlog.identify.separable`);
   a cold start first scans a coarse grid of ``(u0, M)`` and of the limits;
5. with the actuator's crank-event readings (``readings``): the fit is refined on them
   (:mod:`vctlog.identify.readings`) — the delay searched again around the velocity fit's,
   each candidate started from its optimum. The Kalman velocity's smoothing otherwise leaves
   the delay a sample short and ``M`` long. When the readings fit predicts the validation
   velocity clearly worse than the velocity fit (``readings_max_loss_pct``), the velocity fit
   is kept; otherwise steps 6–8 work on the readings. The fitted null is then combined with the duty the
   loop rests at, a measurement of the null that does not depend on the map's shape, and the
   fit repeated with the null held there when that moves it (the note says when the two
   disagree: the map's shape around the null is not (7)'s);
6. saturation limits the duty never clearly reached are pinned to the observed duty range
   and reported without σ;
7. one-σ of every estimated parameter (:mod:`vctlog.identify.uncertainty`), of the delay from
   its cost profile;
8. the linear model ``K·(u − u0)`` of the same structure fitted to the same data by output
   error on the velocity (with readings, at the nonlinear model's delay), and the NRMSE fits
   of both on velocity — always simulated from the applied duty, whatever the method, so that
   the figures compare.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import polars as pl

from vctlog.identify.channels import ActuatorChannels, end_stop_mask
from vctlog.identify.closed_loop import project_duty
from vctlog.identify.diagnostics import ResidualDiagnostics, residual_diagnostics
from vctlog.identify.delay import estimate_delay
from vctlog.identify.errors import FitFailed, numerical_failure
from vctlog.identify.excitation import (
    ExcitationReport,
    check_excitation,
    limit_evidence,
)
from vctlog.identify.readings import (
    CrankReadings,
    ReadingData,
    ReadingProblem,
    reading_covariance,
    reading_data,
    reading_residual,
)
from vctlog.identify.scores import nrmse_fit_pct
from vctlog.identify.separable import (
    LINEAR,
    MIN_BRANCH,
    QUADRATIC,
    OEData,
    OEFit,
    OEProblem,
    simulate_oe,
)
from vctlog.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from vctlog.identify.status import FitStatus
from vctlog.identify.uncertainty import (
    ParameterCovariance,
    long_run_factor,
    parameter_covariance,
)
from vctlog.model import ActuatorModel

@dataclass(frozen=True, kw_only=True)
class FitResult:
    """One window's identification.

    ``model``/``linear_model`` are None unless ``status`` is ``ok``. ``parameters`` holds the
    estimated parameters' values and covariance (``u_lo``/``u_hi`` only when identified).
    ``duty_range``: the range of the fitted input (the applied duty, or its projection) over
    the usable identification samples, where limits that were not identified are pinned; for a
    window that is not ``ok``, the applied duty's range. Fits in %,
    ``position_drift_deg``: how far the free-run model's position drifts from the measured one
    over the validation part (the integral of the velocity error over its usable samples,
    signed: positive when the model runs ahead). ``cost``: the identification SSR (10) with
    the method's input — of the velocity (deg²/s²), or of the readings (deg²) when the fit was
    made on them; ``n_readings``: the crank-event readings it was made on (0: on the velocity).
    """

    status: FitStatus
    method: str
    note: str
    model: ActuatorModel | None = None
    linear_model: ActuatorModel | None = None
    parameters: ParameterCovariance | None = None
    td_std_s: float = float("nan")
    fit_train_pct: float = float("nan")
    fit_valid_pct: float = float("nan")
    fit_train_linear_pct: float = float("nan")
    fit_valid_linear_pct: float = float("nan")
    position_drift_deg: float = float("nan")
    cost: float = float("nan")
    n_train: int = 0
    n_valid: int = 0
    duty_range: tuple[float, float] = (float("nan"), float("nan"))
    limits_identified: tuple[bool, bool] = (False, False)
    excitation: ExcitationReport | None = None
    n_readings: int = 0
    diagnostics: ResidualDiagnostics | None = None
    """The validation residual's whiteness and duty-independence tests (None: too few samples)."""

    def std(self, name: str) -> float:
        """One-σ of parameter ``name`` (``td_s`` included); NaN when not estimated."""
        if name == "td_s":
            return self.td_std_s
        return self.parameters.std_of(name) if self.parameters is not None else float("nan")


@dataclass(frozen=True)
class _Window:
    """The arrays of one window, prepared once."""

    data: OEData  # the applied duty; fit = usable identification rows
    valid_rows: np.ndarray
    at_stop: np.ndarray
    usable: np.ndarray
    n_train: int


@dataclass(frozen=True)
class _VelocityProblems:
    """The fits on the velocity estimate of one window (:mod:`vctlog.identify.separable`)."""

    data: OEData

    def problem(self, td: int, kind: str, fixed_lo, fixed_hi) -> OEProblem:
        return OEProblem(self.data, td, kind, fixed_lo=fixed_lo, fixed_hi=fixed_hi)

    def residual(self, model: ActuatorModel) -> np.ndarray:
        """Velocity residual (deg/s) on the fit rows."""
        d = self.data
        return d.velocity[d.fit] - simulate_oe(model, d)[d.fit]

    def hac_lag(self, seconds: float) -> int:
        return max(1, round(seconds / self.data.T))

    def covariance(self, model: ActuatorModel, names: tuple[str, ...], lag: int) -> ParameterCovariance:
        return parameter_covariance(model, self.data, names, lag)


@dataclass(frozen=True)
class _ReadingProblems:
    """The fits on the crank-event readings of one window (:mod:`vctlog.identify.readings`)."""

    data: ReadingData
    reading_period_s: float

    def problem(self, td: int, kind: str, fixed_lo, fixed_hi) -> ReadingProblem:
        return ReadingProblem(self.data, td, kind, fixed_lo=fixed_lo, fixed_hi=fixed_hi)

    def residual(self, model: ActuatorModel) -> np.ndarray:
        """Position residual (deg) at the fitted readings, segment nuisances removed."""
        return reading_residual(model, self.data)

    def hac_lag(self, seconds: float) -> int:
        return max(1, round(seconds / self.reading_period_s))

    def covariance(self, model: ActuatorModel, names: tuple[str, ...], lag: int) -> ParameterCovariance:
        return reading_covariance(model, self.data, names, lag)


_Problems = _VelocityProblems | _ReadingProblems
_Ranges = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
"""The searched ranges of ``(u0, u_lo, u_hi)``."""


class _Unidentifiable(Exception):
    """A step found that the window's data cannot determine the model; the message says why."""


@dataclass(frozen=True)
class _Bounds:
    """The searched ranges, the limits held at the input's extreme where
    there is no room to search them, and the fitted input over the identification rows."""

    ranges: _Ranges
    fixed_lo: float | None
    fixed_hi: float | None
    duty_range: tuple[float, float]
    u_fit: np.ndarray


@dataclass(frozen=True)
class _MapFit:
    """The nonlinear fit at its best delay with the null settled: the delay's cost profile,
    the ranges searched (the null's collapsed when it is held), the null combined with the
    rest duty (None: the fitted ``u0`` stands), the residual's long-run variance and HAC lag."""

    best: OEFit
    profile: dict[int, float]
    ranges: _Ranges
    null: _Null | None
    noise_var: float
    lag: int
    notes: tuple[str, ...]


@dataclass(frozen=True)
class _Pinned:
    """The fit with the limits lacking evidence pinned (``pin_lo``/``pin_hi``; None: identified)."""

    best: OEFit
    pin_lo: float | None
    pin_hi: float | None
    duty_range: tuple[float, float]
    notes: tuple[str, ...]

    @property
    def limits_identified(self) -> tuple[bool, bool]:
        return self.pin_lo is None, self.pin_hi is None


class ActuatorIdentifier:
    """Estimator of the simplified model from one window of closed-loop channels."""

    def __init__(self, settings: IdentifySettings = DEFAULT_SETTINGS):
        self.settings = settings

    # -- public -------------------------------------------------------------------------------
    def fit(self, channels: ActuatorChannels | pl.DataFrame,
            warm_start: ActuatorModel | None = None,
            readings: CrankReadings | None = None) -> FitResult:
        """Identify the model on ``channels`` (the whole window: identification + validation).

        ``warm_start``: a previous window's model (its delay, null, time constant and limits
        start the search: no grid scan, narrower delay search). ``readings``: the actuator's
        crank-event readings over the window; with them the fit is refined on the readings
        (:mod:`vctlog.identify.readings`), which removes the velocity estimate's delay bias.
        """
        ch = channels if isinstance(channels, ActuatorChannels) else ActuatorChannels.from_frame(channels)
        w = self._window(ch)
        report = self._excitation(ch, w)
        if not report.identifiable:
            return self._not_fitted(FitStatus.UNIDENTIFIABLE, report.note, w, report)
        try:
            # the delay estimate and the duty projection solve their own small systems
            with numerical_failure("window fit"):
                return self._identify(ch, w, report, warm_start, readings)
        except _Unidentifiable as exc:
            return self._not_fitted(FitStatus.UNIDENTIFIABLE, str(exc), w, report)
        except FitFailed as exc:
            return self._not_fitted(FitStatus.FAILED, f"numerical failure: {exc}", w, report)

    def _not_fitted(self, status: FitStatus, note: str, w: _Window, report: ExcitationReport) -> FitResult:
        return FitResult(status=status, method=self.settings.method, note=note,
                         duty_range=report.duty_range, n_train=int(w.data.fit.sum()),
                         n_valid=int(w.valid_rows.sum()), excitation=report)

    # -- steps --------------------------------------------------------------------------------
    def _window(self, ch: ActuatorChannels) -> _Window:
        """Step 1: the usable samples, split into identification and validation rows."""
        s = self.settings
        T = ch.sample_period_s
        n = len(ch)
        v = ch.velocity_deg_s
        stop = end_stop_mask(ch, s.stop_tolerance_deg, round(s.stop_release_s / T))
        usable = ch.valid & ~stop & np.isfinite(v) & np.isfinite(ch.duty)
        usable[: min(s.max_delay_steps + 1, n)] = False
        n_train = round(s.train_fraction * n)
        k = np.arange(n)
        fit = usable & (k < n_train)
        valid_rows = usable & (k >= n_train)
        reset = usable & ~np.concatenate(([False], usable[:-1]))
        v_prev = np.concatenate(([np.nan], v[:-1]))
        v_init = np.where(reset, np.where(np.isfinite(v_prev), v_prev, v), 0.0)
        v_init = np.where(np.isfinite(v_init), v_init, 0.0)
        duty = np.where(np.isfinite(ch.duty), ch.duty, np.nanmedian(ch.duty))
        data = OEData(duty, np.where(np.isfinite(v), v, 0.0), fit, reset, v_init, T)
        return _Window(data, valid_rows, stop, usable, n_train)

    def _excitation(self, ch: ActuatorChannels, w: _Window) -> ExcitationReport:
        """Step 2: whether the identification rows carry the information for a fit."""
        s = self.settings
        train = slice(0, w.n_train)
        return check_excitation(
            ch.velocity_deg_s[train], ch.velocity_std_deg_s[train], ch.reference_deg[train],
            ch.duty[train], w.usable[train], w.at_stop[train],
            min_usable_fraction=s.min_usable_fraction, min_reference_span_deg=s.min_reference_span_deg,
            min_velocity_snr=s.min_velocity_snr, min_branch_fraction=s.min_branch_fraction,
        )

    def _identify(self, ch: ActuatorChannels, w: _Window, report: ExcitationReport,
                  warm: ActuatorModel | None, readings: CrankReadings | None) -> FitResult:
        """Steps 3–8 of the module's recipe on a window that passed the excitation checks."""
        data = self._input(ch, w)
        td0, width = self._delay_start(ch, w, warm)
        bounds = self._bounds(data, report)
        on_velocity = _VelocityProblems(data)
        on_readings, readings_notes = self._reading_problems(ch, w, data, readings)
        best, profile, on_readings, kept_note = self._search_map(w, on_velocity, on_readings, td0, width,
                                                                 warm, bounds)
        readings_notes += kept_note
        final = on_velocity if on_readings is None else on_readings
        fit = self._hold_null(final, best, profile, report, bounds)
        pinned = self._pin_limits(final, data, fit, bounds)
        cov, td_std, bound_notes = self._uncertainty(final, data, fit, pinned)
        lin = self._linear(on_velocity, on_readings, pinned, fit.ranges)
        return self._scored(w, report, pinned, lin, cov, td_std,
                            n_readings=0 if on_readings is None else on_readings.data.n_fit,
                            notes=(*readings_notes, *fit.notes, *pinned.notes, *bound_notes))

    def _input(self, ch: ActuatorChannels, w: _Window) -> OEData:
        """Step 3: the window's data with the fitted input — the applied duty, or its projection."""
        s = self.settings
        applied = w.data
        if s.method != "projection":
            return applied
        T = applied.T
        u_hat = project_duty(ch.reference_deg, applied.duty, applied.fit,
                             lags_before=round(s.projection_lags_s[0] / T),
                             lags_after=round(s.projection_lags_s[1] / T),
                             order=s.projection_order)
        return replace(applied, duty=u_hat)

    def _delay_start(self, ch: ActuatorChannels, w: _Window, warm: ActuatorModel | None) -> tuple[int, int]:
        """Step 4's start: the integer delay the search starts from and its half-width."""
        s = self.settings
        if warm is not None:
            td0, width = warm.td_steps, 1
        else:
            est = estimate_delay(ch.reference_deg, ch.velocity_deg_s, w.usable,
                                 max_lag=s.max_delay_steps)
            if est.steps is None:
                # a reference that does not drive the duty (open loop, feedforward): the duty's
                # own impulse response still shows where the velocity starts to respond
                est = estimate_delay(ch.duty, ch.velocity_deg_s, w.usable, increments=False,
                                     max_lag=s.max_delay_steps)
            if est.steps is None:
                raise _Unidentifiable("no velocity response to the reference or the duty above the noise "
                                      "(impulse-response estimate)")
            # the duty of tick j first drives the velocity at tick j + 1 + td
            td0, width = est.steps - 1, s.delay_search
        return int(np.clip(td0, 0, s.max_delay_steps)), width

    def _bounds(self, data: OEData, report: ExcitationReport) -> _Bounds:
        """The ranges of the searched null and limits, from the fitted input's range."""
        s = self.settings
        u_fit = data.duty[data.fit]
        dmin, dmax = float(u_fit.min()), float(u_fit.max())
        rest = report.rest_duty
        u0_rng = (max(rest - s.null_halfwidth, dmin + MIN_BRANCH),
                  min(rest + s.null_halfwidth, dmax - MIN_BRANCH))
        if not u0_rng[0] < u0_rng[1]:
            raise _Unidentifiable("duty range too narrow around its rest value")
        lo_rng = (dmin, u0_rng[0] - MIN_BRANCH)
        hi_rng = (u0_rng[1] + MIN_BRANCH, dmax)
        return _Bounds(ranges=(u0_rng, lo_rng, hi_rng),
                       fixed_lo=None if lo_rng[0] < lo_rng[1] else dmin,
                       fixed_hi=None if hi_rng[0] < hi_rng[1] else dmax,
                       duty_range=(dmin, dmax), u_fit=u_fit)

    def _reading_problems(self, ch: ActuatorChannels, w: _Window, data: OEData,
                          readings: CrankReadings | None) -> tuple[_ReadingProblems | None, tuple[str, ...]]:
        """Step 5's data: the fits on the readings, None (with a note when too few) to stay on the velocity."""
        s = self.settings
        if readings is None or not s.fit_readings:
            return None, ()
        rd = reading_data(data, w.usable, ch.t_s, ch.velocity_deg_s, readings, s.reading_segment_s)
        if rd.n_fit < s.min_fitted_readings:
            return None, (f"only {rd.n_fit} crank-event readings to fit on: fitted on the velocity "
                          f"estimate",)
        return _ReadingProblems(rd, float(np.median(np.diff(readings.t_s)))), ()

    def _search_map(self, w: _Window, on_velocity: _VelocityProblems, on_readings: _ReadingProblems | None,
                    td0: int, width: int, warm: ActuatorModel | None, bounds: _Bounds
                    ) -> tuple[OEFit, dict[int, float], _ReadingProblems | None, tuple[str, ...]]:
        """Steps 4–5: the nonlinear model's delay search, each delay by variable projection — on
        the velocity estimate, then (when there are readings) on the readings from its optimum.

        Returns the fit, its delay profile, the readings' problems (None when the fit stays on
        the velocity) and a note when the readings fit was set aside: one that predicts the
        validation velocity more than ``readings_max_loss_pct`` points worse than the velocity
        fit, the paper's criterion, has traded the map for dynamics the model does not have
        (measured on the phaser family: an underlapped spool's slope at the null a third of the
        truth's, the inverting controller then oscillating)."""
        ranges, fixed_lo, fixed_hi = bounds.ranges, bounds.fixed_lo, bounds.fixed_hi
        x_start = self._start(on_velocity, td0, warm, ranges, fixed_lo, fixed_hi, bounds.u_fit)
        best, profile = self._delay_search(on_velocity, QUADRATIC, td0, width, x_start, ranges,
                                           fixed_lo, fixed_hi)
        if on_readings is None:
            return best, profile, None, ()
        refined, refined_profile = self._delay_search(on_readings, QUADRATIC, best.td, 1, best.outer, ranges,
                                                      fixed_lo, fixed_hi)
        max_loss = self.settings.readings_max_loss_pct
        if max_loss is None:
            return refined, refined_profile, on_readings, ()
        v, va = w.data.velocity, w.valid_rows
        on_v, on_r = (nrmse_fit_pct(v[va], simulate_oe(f.model, w.data)[va]) for f in (best, refined))
        if not on_r < on_v - max_loss:
            return refined, refined_profile, on_readings, ()
        return best, profile, None, (
            f"the fit on the readings predicted the validation velocity {on_v - on_r:.1f} points worse "
            f"({on_r:.1f} % against {on_v:.1f} %): kept the fit on the velocity",)

    def _hold_null(self, final: _Problems, best: OEFit, profile: dict[int, float],
                   report: ExcitationReport, bounds: _Bounds) -> _MapFit:
        """Step 5's end: the map's fitted u0 combined with the duty the loop rests at, a
        measurement of the null that does not rely on the map's shape, and the fit repeated
        with the null held there when that moves it."""
        s = self.settings
        ranges, fixed_lo, fixed_hi = bounds.ranges, bounds.fixed_lo, bounds.fixed_hi
        resid = final.residual(best.model)
        lag = final.hac_lag(s.hac_lag_s)
        noise_var = float(resid @ resid) / max(best.n - 8, 1) * long_run_factor(resid, lag)
        null = self._null_from_rest(final, best, report, ranges, fixed_lo, fixed_hi, noise_var)
        if null is None:
            return _MapFit(best=best, profile=profile, ranges=ranges, null=None, noise_var=noise_var,
                           lag=lag, notes=())
        ranges = ((null.u0, null.u0), ranges[1], ranges[2])
        x_pin = final.problem(best.td, QUADRATIC, fixed_lo, fixed_hi).pack(
            null.u0, best.model.M, best.model.f.u_lo, best.model.f.u_hi)
        best, profile = self._delay_search(final, QUADRATIC, best.td, 1, x_pin, ranges,
                                           fixed_lo, fixed_hi)
        notes: tuple[str, ...] = ()
        if null.z > s.null_consistency_z:
            notes = (f"the map's branches put the null at {null.u0_fit:.4f}, {null.z:.1f}σ from the "
                     f"duty the loop rests at ({report.rest_duty:.4f} ± {report.rest_duty_std:.4f}): "
                     f"(7) does not describe this map's shape around the null",)
        resid = final.residual(best.model)
        noise_var = float(resid @ resid) / max(best.n - 7, 1) * long_run_factor(resid, lag)
        return _MapFit(best=best, profile=profile, ranges=ranges, null=null, noise_var=noise_var,
                       lag=lag, notes=notes)

    def _pin_limits(self, final: _Problems, data: OEData, fit: _MapFit, bounds: _Bounds) -> _Pinned:
        """Step 6: saturation limits identified only with clear evidence, the others pinned to
        the observed duty range and the fit repeated."""
        s = self.settings
        best, ranges = fit.best, fit.ranges
        fixed_lo, fixed_hi = bounds.fixed_lo, bounds.fixed_hi
        dmin, dmax = bounds.duty_range
        problem = final.problem(best.td, QUADRATIC, fixed_lo, fixed_hi)
        pin_lo, pin_hi = fixed_lo, fixed_hi
        for which, observed in (("u_lo", dmin), ("u_hi", dmax)):
            if (which == "u_lo" and fixed_lo is not None) or (which == "u_hi" and fixed_hi is not None):
                continue
            limit = getattr(best.model.f, which)
            ud = problem.ud[data.fit]
            beyond = int(np.sum(ud < limit)) if which == "u_lo" else int(np.sum(ud > limit))
            ev = limit_evidence(problem, best, which, observed, fit.noise_var) if beyond >= 3 else 0.0
            if ev < s.limit_evidence:
                if which == "u_lo":
                    pin_lo = dmin
                else:
                    pin_hi = dmax
        if (pin_lo, pin_hi) != (fixed_lo, fixed_hi):
            problem = final.problem(best.td, QUADRATIC, pin_lo, pin_hi)
            f = best.model.f
            lb, ub = problem.bounds(*ranges)
            best = problem.optimise(problem.pack(f.u0, best.model.M, f.u_lo, f.u_hi), lb, ub)
        notes = tuple(f"{which} saturation limit not reached by the duty: set to the observed duty "
                      f"range, no σ" for pin, which in ((pin_lo, "lower"), (pin_hi, "upper"))
                      if pin is not None)
        return _Pinned(best=best, pin_lo=pin_lo, pin_hi=pin_hi, duty_range=(dmin, dmax), notes=notes)

    def _uncertainty(self, final: _Problems, data: OEData, fit: _MapFit,
                     pinned: _Pinned) -> tuple[ParameterCovariance, float, tuple[str, ...]]:
        """Step 7: the estimated parameters' covariance, the delay's σ (s), and a note naming
        the coefficients a monotonicity bound fixed."""
        model = pinned.best.model
        # an edge slope held at 0 by the monotonicity bound fixes one coefficient (a1 or b1 at
        # the null, a2 or b2 given the rest at a limit): it is no longer estimated, has no σ
        edge = ("slope at u0+", "slope at u_hi", "slope at u0-", "slope at u_lo")
        bound_fixed = ("a1", "a2", "b1", "b2")
        held = [i for i, v in enumerate(model.f.edge_slopes) if v <= 0.0]
        notes: tuple[str, ...] = ()
        if held:
            notes = (f"monotonicity bound active: {', '.join(edge[i] for i in held)} = 0, no σ for "
                     f"{', '.join(bound_fixed[i] for i in held)}",)
        lo_id, hi_id = pinned.limits_identified
        names = tuple(n for i, n in enumerate(bound_fixed) if i not in held)
        names = (*(("u0",) if fit.null is None else ()), *names, *(("u_lo",) if lo_id else ()),
                 *(("u_hi",) if hi_id else ()), "M")
        cov = final.covariance(model, names, fit.lag)
        if fit.null is not None:
            cov = cov.with_independent("u0", fit.null.u0, fit.null.std)
        td_std = _delay_std(fit.profile, pinned.best.td, fit.noise_var) * data.T
        return cov, td_std, notes

    def _linear(self, on_velocity: _VelocityProblems, on_readings: _ReadingProblems | None,
                pinned: _Pinned, ranges: _Ranges) -> ActuatorModel:
        """Step 8's yardstick: the linear model of the same structure.

        Scored on the velocity as the paper compares the two, so fitted there, by output error
        on the velocity (10). With readings, at the nonlinear model's delay only (the delay the
        readings pin is the one the better model finds). On the readings themselves its cost is
        nearly flat along M and Levenberg–Marquardt crawls (20–40 steps, as long as the model's
        own fit, moving its fit scores by points); on the velocity it converges in ~5. Its
        training score is then the one it minimised, which favours it in the comparison.
        """
        model, td = pinned.best.model, pinned.best.td
        lin_problem = on_velocity.problem(td, LINEAR, pinned.pin_lo, pinned.pin_hi)
        lin_start = lin_problem.pack(model.f.u0, model.M, model.f.u_lo, model.f.u_hi)
        if on_readings is None:
            lin, _ = self._delay_search(on_velocity, LINEAR, td, 1, lin_start, ranges,
                                        pinned.pin_lo, pinned.pin_hi)
        else:
            lin = lin_problem.optimise(lin_start, *lin_problem.bounds(*ranges))
        return lin.model

    def _scored(self, w: _Window, report: ExcitationReport, pinned: _Pinned, linear: ActuatorModel,
                cov: ParameterCovariance, td_std: float, n_readings: int,
                notes: tuple[str, ...]) -> FitResult:
        """Step 8's scores, always simulated from the applied duty, and the window's result."""
        applied, model = w.data, pinned.best.model
        v = applied.velocity
        v_hat = simulate_oe(model, applied)
        v_lin = simulate_oe(linear, applied)
        tr, va = applied.fit, w.valid_rows
        return FitResult(
            status=FitStatus.OK, method=self.settings.method, note="; ".join(notes), model=model, linear_model=linear,
            parameters=cov, td_std_s=td_std,
            fit_train_pct=nrmse_fit_pct(v[tr], v_hat[tr]), fit_valid_pct=nrmse_fit_pct(v[va], v_hat[va]),
            fit_train_linear_pct=nrmse_fit_pct(v[tr], v_lin[tr]),
            fit_valid_linear_pct=nrmse_fit_pct(v[va], v_lin[va]),
            position_drift_deg=float(applied.T * np.sum(v_hat[va] - v[va])), cost=pinned.best.ssr,
            n_train=int(tr.sum()), n_valid=int(va.sum()), duty_range=pinned.duty_range,
            limits_identified=pinned.limits_identified, excitation=report, n_readings=n_readings,
            diagnostics=residual_diagnostics(applied.duty[va], v[va] - v_hat[va]),
        )

    def _null_from_rest(self, problems: _Problems, best: OEFit, report: ExcitationReport, ranges,
                        fixed_lo, fixed_hi, noise_var: float) -> _Null | None:
        """The null as the inverse-variance mean of the fitted ``u0`` and the loop's rest duty,
        or None when that moves ``u0`` by less than a quarter of its σ (or there is no rest
        duty's σ, or ``null_consistency_z`` is None).

        The rest duty measures the null without the map's shape; the fitted ``u0`` is where
        the map's two quadratic branches meet, and when their shape does not match the
        phaser's (a map flat or kinked at the null, an underlapped spool) the fit trades the
        null for the far branches, where the velocities are large — with a cost that hardly
        changes. The fitted ``u0``'s σ is taken from that cost, holding ``u0`` at the rest
        duty (the profile likelihood: ``Δχ² = (Δu0/σ)²``), which costs one fit at the best
        delay; the linearised σ is optimistic along such a valley.
        """
        s = self.settings
        rest, rest_std = report.rest_duty, report.rest_duty_std
        u0_rng = ranges[0]
        if s.null_consistency_z is None or not np.isfinite(rest_std) or not u0_rng[0] <= rest <= u0_rng[1]:
            return None
        f = best.model.f
        problem = problems.problem(best.td, QUADRATIC, fixed_lo, fixed_hi)
        lb, ub = problem.bounds((rest, rest), *ranges[1:])
        held = problem.optimise(problem.pack(rest, best.model.M, f.u_lo, f.u_hi), lb, ub)
        dchi2 = (held.ssr - best.ssr) / noise_var
        if dchi2 <= 0.0:
            # no worse at the rest duty: the data do not tell the two apart, take the direct one
            return _Null(rest, rest_std, f.u0, 0.0)
        var_fit = (f.u0 - rest) ** 2 / dchi2
        w = rest_std ** 2 / (var_fit + rest_std ** 2)
        u0 = rest + w * (f.u0 - rest)
        std = float(np.sqrt(w * var_fit))
        if abs(u0 - f.u0) < 0.25 * std:
            return None
        return _Null(float(u0), std, f.u0, float(abs(f.u0 - rest) / np.sqrt(var_fit + rest_std ** 2)))

    def _start(self, problems: _Problems, td: int, warm: ActuatorModel | None, ranges, fixed_lo,
               fixed_hi, u_fit: np.ndarray) -> np.ndarray:
        """Outer start: the warm start's values, else a coarse grid over ``(u0, M)``.

        Saturation limits start from a small grid of upper/lower duty quantiles (a limit
        started at the data's extreme sees no gradient: nothing is clipped there) — or from
        the warm start's limit when it lies inside this window's duty range.
        """
        u0_rng, lo_rng, hi_rng = ranges
        problem = problems.problem(td, QUADRATIC, fixed_lo, fixed_hi)

        def candidates(rng, fixed, warm_value, qs):
            if fixed is not None:
                return np.array([fixed])
            if warm_value is not None and rng[0] < warm_value < rng[1]:
                return np.array([warm_value])
            return np.unique(np.clip(np.quantile(u_fit, qs), *rng))

        lo_c = candidates(lo_rng, fixed_lo, None if warm is None else warm.f.u_lo, [0.0, 0.005, 0.02, 0.05])
        hi_c = candidates(hi_rng, fixed_hi, None if warm is None else warm.f.u_hi, [1.0, 0.995, 0.98, 0.95])
        if warm is not None:
            u0, M = float(np.clip(warm.f.u0, *u0_rng)), warm.M
        else:
            lo0, hi0 = lo_c[len(lo_c) // 2], hi_c[len(hi_c) // 2]
            mid = 0.5 * (u0_rng[0] + u0_rng[1])
            u0_grid = np.clip(mid + np.array([-0.02, -0.01, 0.0, 0.01, 0.02]), *u0_rng)
            M_grid = np.geomspace(0.005, 0.3, 8)
            _, u0, M = min((problem.cost(problem.pack(a, m, lo0, hi0)), a, m)
                           for a in u0_grid for m in M_grid)
        if len(lo_c) * len(hi_c) == 1:
            return problem.pack(u0, M, float(lo_c[0]), float(hi_c[0]))
        _, lo, hi = min((problem.cost(problem.pack(u0, M, lo, hi)), lo, hi) for lo in lo_c for hi in hi_c)
        return problem.pack(u0, M, lo, hi)

    def _delay_search(self, problems: _Problems, kind: str, td0: int, width: int, x0: np.ndarray,
                      ranges, fixed_lo, fixed_hi) -> tuple[OEFit, dict[int, float]]:
        """Best fit over integer delays ``td0 ± width`` (extended while the best lies at an edge).

        Each delay is fitted from the best outer parameters found so far, M shifted by the delay
        change (see below). Returns the best fit and the cost profile ``{td: SSR}``.

        A fit at one delay can stall in a local minimum of the output-error cost (on a map
        flat at the null the null hardly moves the cost), and then looks worse than its
        neighbour although it is not: the best delay's neighbours are therefore fitted again
        from the best delay's optimum until neither improves on it.
        """
        s = self.settings
        fits: dict[int, OEFit] = {}
        origin: dict[int, int] = {}  # the delay whose optimum each fit started from
        x_best, td_best = x0, td0

        def run(td: int) -> None:
            nonlocal x_best, td_best
            problem = problems.problem(td, kind, fixed_lo, fixed_hi)
            lb, ub = problem.bounds(*ranges)
            # A sample more of delay takes about as much off the lag: the step response's
            # delay + time constant is what the data pin, so start from the same sum.
            u0, M, lo, hi = problem.unpack(x_best)
            M = max(M + (td_best - td) * problem.data.T, 0.5 * M)
            fit = problem.optimise(problem.pack(u0, M, lo, hi), lb, ub)
            origin[td] = td_best
            if td not in fits or fit.ssr < fits[td].ssr:
                fits[td] = fit
            if fits[td].ssr <= min(f.ssr for f in fits.values()):
                x_best, td_best = fits[td].outer, td

        run(td0)
        for d in range(1, width + 1):
            for td in (td0 - d, td0 + d):
                if 0 <= td <= s.max_delay_steps:
                    run(td)
        while True:
            best_td = min(fits, key=lambda t: fits[t].ssr)
            nxt = [t for t in (best_td - 1, best_td + 1)
                   if 0 <= t <= s.max_delay_steps and (t not in fits or origin[t] != best_td)]
            if not nxt:
                break
            for t in nxt:
                run(t)
        best_td = min(fits, key=lambda t: fits[t].ssr)
        return fits[best_td], {t: f.ssr for t, f in fits.items()}


@dataclass(frozen=True)
class _Null:
    """The null combined from the map fit and the rest duty: its value and σ, the fitted
    ``u0`` it replaces, and how many σ of their difference the two lay apart."""

    u0: float
    std: float
    u0_fit: float
    z: float


def _delay_std(profile: dict[int, float], td: int, noise_var: float) -> float:
    """One-σ of the delay (samples) from the curvature of its cost profile.

    The delay is an integer, so this is only a measure of how sharply the data pin it:
    ``σ² = 2/D₂`` with ``D₂`` the second difference of SSR/σ²_long-run around the optimum
    (one-sided when only one neighbour was fitted); inf when the profile does not rise.
    """
    up, dn = profile.get(td + 1), profile.get(td - 1)
    here = profile[td]
    rises = [(c - here) / noise_var for c in (up, dn) if c is not None]
    if not rises:
        return float("nan")
    d2 = sum(rises) * (2.0 / len(rises))
    return float(np.sqrt(2.0 / d2)) if d2 > 0 else float("inf")
