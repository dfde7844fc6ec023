"""Sliding windows over a recording's channels → the fits table (docs/formats.md)."""

from __future__ import annotations

import numpy as np
import polars as pl

from vctlog import ACTUATORS
from vctlog.channels import window_slicer
from vctlog.identify.channels import ActuatorChannels
from vctlog.identify.diagnostics import DIAGNOSTIC_SCHEMA, parameter_correlation
from vctlog.identify.drift import detect_drift
from vctlog.identify.estimator import ActuatorIdentifier, FitResult
from vctlog.identify.readings import CrankReadings
from vctlog.identify.settings import DEFAULT_SETTINGS, IdentifySettings
from vctlog.identify.status import FitStatus
from vctlog.model import CONTINUOUS_PARAMETERS, MAP_PARAMETERS, PARAMETERS, ActuatorModel

FITS_SCHEMA: dict[str, pl.DataType] = {
    "recording": pl.Utf8, "engine_id": pl.Utf8, "actuator": pl.Utf8,
    "t_start_s": pl.Float64, "t_end_s": pl.Float64, "oil_temp_c": pl.Float64,
    **{p: pl.Float64 for p in CONTINUOUS_PARAMETERS}, "b": pl.Float64, "td_s": pl.Float64,
    **{f"{p}_std": pl.Float64 for p in PARAMETERS},
    "fit_train_pct": pl.Float64, "fit_valid_pct": pl.Float64,
    "fit_train_linear_pct": pl.Float64, "fit_valid_linear_pct": pl.Float64,
    "position_drift_deg": pl.Float64,
    "status": pl.Utf8, "method": pl.Utf8, "note": pl.Utf8,
    "n_samples": pl.Int64, "n_valid_samples": pl.Int64,
    "drift_alarm": pl.Boolean, "drift_params": pl.Utf8, "drift_score": pl.Float64,
    **DIAGNOSTIC_SCHEMA,
}
"""Columns of the fits table, in order. Units: duty fractions (u0, limits), deg/s per duty
(a1, b1) and per duty² (a2, b2), s (M, td_s), °C, %, deg. ``n_samples``: usable identification
samples; ``n_valid_samples``: usable validation samples. Extra columns beyond those
docs/formats.md lists as stable: the linear model's fits, the validation position drift, the
note, the drift score and the identification diagnostics (:data:`vctlog.identify.diagnostics.DIAGNOSTIC_SCHEMA`)."""


def _nan_to_none(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def fit_row(result: FitResult, *, recording: str, engine_id: str | None, actuator: str,
            t_start_s: float, t_end_s: float, oil_temp_c: float | None) -> dict:
    """One fits-table row (drift columns still unset) from a window's result."""
    row = {"recording": recording, "engine_id": engine_id, "actuator": actuator,
           "t_start_s": t_start_s, "t_end_s": t_end_s, "oil_temp_c": oil_temp_c,
           "b": 1.0, "status": result.status, "method": result.method, "note": result.note,
           "n_samples": result.n_train, "n_valid_samples": result.n_valid}
    m = result.model
    if result.status == FitStatus.OK and m is not None:
        f = m.f
        values = {**{p: getattr(f, p) for p in MAP_PARAMETERS}, "M": m.M, "td_s": m.td_s}
        row.update({k: float(v) for k, v in values.items()})
        row.update({f"{k}_std": _nan_to_none(result.std(k)) for k in PARAMETERS})
        row.update({
            "fit_train_pct": _nan_to_none(result.fit_train_pct),
            "fit_valid_pct": _nan_to_none(result.fit_valid_pct),
            "fit_train_linear_pct": _nan_to_none(result.fit_train_linear_pct),
            "fit_valid_linear_pct": _nan_to_none(result.fit_valid_linear_pct),
            "position_drift_deg": _nan_to_none(result.position_drift_deg),
        })
        if result.diagnostics is not None:
            row.update(result.diagnostics.columns())
        if result.parameters is not None:
            row.update(parameter_correlation(result.parameters.names, result.parameters.covariance).columns())
    else:
        lo, hi = result.duty_range
        row.update({"u_lo": _nan_to_none(lo), "u_hi": _nan_to_none(hi)})
    return row


def crank_readings(crank: pl.DataFrame | None, actuator: str) -> CrankReadings | None:
    """The actuator's readings from the ``/crank/events`` channels, None when there are none."""
    column = f"{ACTUATORS.get(actuator, actuator)}_deg"
    if crank is None or column not in crank.columns or "t_s" not in crank.columns or crank.height < 2:
        return None
    t = crank["t_s"].cast(pl.Float64).to_numpy()
    deg = crank[column].cast(pl.Float64).fill_null(np.nan).to_numpy()
    if not np.isfinite(deg).any():
        return None
    return CrankReadings(t, deg)


def _engine_channel(engine_frame: pl.DataFrame | None, name: str):
    """A window slicer over one ``/engine`` channel, None when the recording has none."""
    if engine_frame is None or name not in engine_frame.columns or not engine_frame.height:
        return None
    return window_slicer(engine_frame.select("t_s", pl.col(name).cast(pl.Float64)))


def _speed_sweep_note(window: pl.DataFrame, max_ratio: float) -> str | None:
    """Why a window whose engine speed spans more than ``max_ratio`` (95th over 5th
    percentile) is not one model, or None when it does not."""
    rpm = window["engine_speed_rpm"].fill_null(np.nan).to_numpy()
    rpm = rpm[np.isfinite(rpm) & (rpm > 0.0)]
    if rpm.size < 2:
        return None
    lo, hi = np.quantile(rpm, [0.05, 0.95])
    if hi <= max_ratio * lo:
        return None
    return (f"engine speed {lo:.0f}–{hi:.0f} rpm in the window: the valve's flow gain follows the "
            f"oil pressure, which rises with speed, so one static map cannot describe it "
            f"(more than ×{max_ratio:g}); fit shorter windows")


def window_starts(n: int, window: int, hop: int) -> list[int]:
    """First sample of each window: every ``hop`` samples while a whole window fits; a
    recording shorter than one window is a single window."""
    if n <= window:
        return [0]
    return list(range(0, n - window + 1, hop))


def identify_windows(
    actuator_frame: pl.DataFrame | ActuatorChannels,
    engine_frame: pl.DataFrame | None,
    *,
    recording: str,
    engine_id: str | None,
    actuator: str,
    settings: IdentifySettings = DEFAULT_SETTINGS,
    reference: pl.DataFrame | None = None,
    crank: pl.DataFrame | None = None,
    progress=None,
) -> pl.DataFrame:
    """The fits table of one actuator of one recording (schema :data:`FITS_SCHEMA`).

    ``actuator_frame``: the actuator's 10 ms channels (the fields of its channels.mcap topic, optionally
    ``at_stop``); ``engine_frame``: the ``/engine`` channels (for the window's mean oil
    temperature; None leaves it null). Windows of ``settings.window_s`` every
    ``settings.hop_s``, each warm-started from the last identified window. Drift
    (:func:`vctlog.identify.drift.detect_drift`) is charted against ``reference`` (earlier fits
    of this engine) or, without one, against the recording's first windows. ``crank``: the
    ``/crank/events`` channels (``t_s`` and the actuator's ``ivo_deg``/``evo_deg``); with them
    every window's fit is refined on the raw readings (:mod:`vctlog.identify.readings`), without
    them it stays on the velocity estimate. ``progress``, when given, is called with the number
    of windows done after each window.
    """
    ch = (actuator_frame if isinstance(actuator_frame, ActuatorChannels)
          else ActuatorChannels.from_frame(actuator_frame))
    identifier = ActuatorIdentifier(settings)
    readings = crank_readings(crank, actuator)
    rows = []
    n = len(ch)
    if n >= 2:
        T = ch.sample_period_s
        window = round(settings.window_s / T)
        hop = max(1, round(settings.hop_s / T))
        oil = _engine_channel(engine_frame, "oil_temp_c")
        speed = _engine_channel(engine_frame, "engine_speed_rpm") if settings.max_speed_ratio else None
        warm: ActuatorModel | None = None
        for i0 in window_starts(n, window, hop):
            i1 = min(i0 + window, n)
            t0, t1 = float(ch.t_s[i0]), float(ch.t_s[i1 - 1] + T)
            window_readings = None if readings is None else readings.between(t0 - T, t1 - T)
            swept = None if speed is None else _speed_sweep_note(speed(t0, t1), settings.max_speed_ratio)
            if swept is not None:
                result = FitResult(status=FitStatus.UNIDENTIFIABLE, method=settings.method, note=swept)
            else:
                result = identifier.fit(ch.slice(i0, i1), warm_start=warm, readings=window_readings)
            if result.status == FitStatus.OK:
                warm = result.model
            temp = None
            if oil is not None:
                seg = oil(t0, t1)["oil_temp_c"].fill_null(np.nan).to_numpy()
                seg = seg[np.isfinite(seg)]
                temp = float(seg.mean()) if seg.size else None
            rows.append(fit_row(result, recording=recording, engine_id=engine_id, actuator=actuator,
                                t_start_s=t0, t_end_s=t1, oil_temp_c=temp))
            if progress is not None:
                progress(1)
    schema_wo_drift = {k: v for k, v in FITS_SCHEMA.items()
                       if k not in ("drift_alarm", "drift_params", "drift_score")}
    table = pl.DataFrame(rows, schema=schema_wo_drift) if rows else pl.DataFrame(schema=schema_wo_drift)
    table = detect_drift(table, reference, settings.drift)
    return table.select(list(FITS_SCHEMA))
