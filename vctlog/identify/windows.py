"""Sliding windows over a recording's channels → the fits table (docs/formats.md)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import polars as pl

from vctlog.channels import reading_column, window_slicer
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
    column = reading_column(actuator)
    if crank is None or column not in crank.columns or "t_s" not in crank.columns or crank.height < 2:
        return None
    readings = _readings(crank, column)
    return readings if np.isfinite(readings.deg).any() else None


def _readings(crank: pl.DataFrame, column: str) -> CrankReadings:
    t = crank["t_s"].cast(pl.Float64).to_numpy()
    deg = crank[column].cast(pl.Float64).fill_null(np.nan).to_numpy()
    return CrankReadings(t, deg)


Slicer = Callable[[float, float], pl.DataFrame]
"""A frame's rows with ``t0 <= t_s < t1``, as :func:`vctlog.channels.window_slicer` gives them."""


def _engine_channel(engine_frame: pl.DataFrame | None, name: str) -> Slicer | None:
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


PERIOD_TICKS = 30_000
"""Ticks whose median spacing is an actuator's tick period, which sets its windows' length in
ticks (5 min at 10 ms): the period must be known before the first window is fitted, whatever
the recording's length, and a recording's ticks keep their spacing."""


class RecordingWindows:
    """The sliding-window fits of every actuator of one recording, each window fitted as soon
    as the recording's pieces (:meth:`vctlog.channels.Channels.pieces`) have brought in what
    it reads.

    :meth:`add` takes the pieces in order; :meth:`tables` fits the windows left and returns the
    fits tables. Between pieces only what the windows still to fit may read is kept: each
    actuator's ticks from its next window's first, and the ``/engine`` and ``/crank/events``
    rows from two ticks before the earliest of them (a window reads the readings from a tick
    before its start). A window is fitted once all of a piece's
    topics have reached its end: pieces cut every topic at the same times, so every row up to
    the latest time seen is in. The fits are those of :func:`identify_windows` on the whole
    recording, however it is cut.

    Parameters
    ----------
    actuators : sequence of str
        The actuators to fit, in the order of :meth:`tables`.
    recording, engine_id : str, str or None
        The fits table's ``recording`` and ``engine_id``.
    settings : IdentifySettings
        The identifier's settings (window length and hop in s).
    progress : callable, optional
        Called with 1 after each window is fitted.
    """

    def __init__(self, actuators: Sequence[str], *, recording: str, engine_id: str | None,
                 settings: IdentifySettings = DEFAULT_SETTINGS,
                 progress: Callable[[int], None] | None = None) -> None:
        self._settings = settings
        self._progress = progress
        self._ticks = {a: _ActuatorWindows(a, settings, recording=recording, engine_id=engine_id)
                       for a in actuators}
        self._engine: pl.DataFrame | None = None
        self._crank: pl.DataFrame | None = None
        self._crank_rows = 0
        self._crank_columns: list[str] | None = None
        self._finite = dict.fromkeys(actuators, False)
        """Actuator → a finite reading of it has been seen."""
        self._seen_s = -np.inf
        """Every row of every topic up to this time (s) has been added."""

    def add(self, ticks: Mapping[str, pl.DataFrame | ActuatorChannels], engine: pl.DataFrame | None,
            crank: pl.DataFrame | None) -> None:
        """The next piece: actuator → its ticks (frame or channels; actuators not fitted are
        ignored), the ``/engine`` rows and the ``/crank/events`` rows of the same stretch; then
        fit the windows it completes."""
        latest = [self._seen_s]
        for actuator, frame in ticks.items():
            if actuator not in self._ticks or not len(frame):
                continue
            ch = frame if isinstance(frame, ActuatorChannels) else ActuatorChannels.from_frame(frame)
            self._ticks[actuator].add(ch)
            latest.append(np.nanmax(ch.t_s))
        if engine is not None and engine.height:
            self._engine = _appended(self._engine, engine)
            latest.append(engine["t_s"].max())
        if crank is not None and crank.height:
            self._crank = _appended(self._crank, crank)
            self._crank_rows += crank.height
            self._crank_columns = crank.columns
            for actuator in self._finite:
                column = reading_column(actuator)
                if column in crank.columns and crank[column].cast(pl.Float64).is_finite().any():
                    self._finite[actuator] = True
            latest.append(crank["t_s"].max())
        self._seen_s = max((float(t) for t in latest if t is not None and np.isfinite(t)), default=self._seen_s)
        self._fit(finished=False)
        self._trim()

    def tables(self, reference: pl.DataFrame | None = None) -> dict[str, pl.DataFrame]:
        """Actuator → its fits table (schema :data:`FITS_SCHEMA`), once every piece is added:
        the windows left are fitted, then drift (:func:`vctlog.identify.drift.detect_drift`)
        is charted against ``reference`` (earlier fits of this engine) or, without one, against
        the recording's first windows."""
        self._fit(finished=True)
        return {a: w.table(reference) for a, w in self._ticks.items()}

    def _readings(self, actuator: str, finished: bool) -> CrankReadings | None | bool:
        """The actuator's readings as :func:`crank_readings` gives them on the whole recording,
        or False while the pieces so far cannot tell (whether there are any depends on all)."""
        column = reading_column(actuator)
        if self._crank_columns is not None and (column not in self._crank_columns or "t_s" not in self._crank_columns):
            return None
        if self._crank_rows >= 2 and self._finite[actuator]:
            return _readings(self._crank, column)
        return None if finished else False

    def _fit(self, finished: bool) -> None:
        for actuator, windows in self._ticks.items():
            due = windows.due(self._seen_s, finished)
            if not due:
                continue
            readings = self._readings(actuator, finished)
            if readings is False:
                continue
            oil = _engine_channel(self._engine, "oil_temp_c")
            speed = _engine_channel(self._engine, "engine_speed_rpm") if self._settings.max_speed_ratio else None
            for i0, i1 in due:
                windows.fit(i0, i1, oil, speed, readings)
                if self._progress is not None:
                    self._progress(1)

    def _trim(self) -> None:
        keep_s = min((w.keep_s() for w in self._ticks.values()), default=np.inf)
        for w in self._ticks.values():
            w.trim()
        if keep_s == -np.inf:
            return
        if self._engine is not None:
            self._engine = self._engine.filter(pl.col("t_s") >= keep_s)
        if self._crank is not None:
            self._crank = self._crank.filter(pl.col("t_s") >= keep_s)


def _appended(held: pl.DataFrame | None, rows: pl.DataFrame) -> pl.DataFrame:
    return rows if held is None else pl.concat([held, rows])


class _ActuatorWindows:
    """One actuator's windows as its ticks come in: the ticks held (from the next window's
    first), the warm start and the rows fitted so far."""

    def __init__(self, actuator: str, settings: IdentifySettings, *, recording: str,
                 engine_id: str | None) -> None:
        self.settings = settings
        self.keys = {"recording": recording, "engine_id": engine_id, "actuator": actuator}
        self.identifier = ActuatorIdentifier(settings)
        self.held: ActuatorChannels | None = None
        self.first = 0
        """The recording's index of the first tick held."""
        self.n = 0
        """Ticks added."""
        self.last_t = -np.inf
        self.period: float | None = None
        """The tick period (s), once known; windows and hops are counted in ticks of it."""
        self.window = self.hop = 0
        self.next = 0
        """The next window's first tick."""
        self.warm: ActuatorModel | None = None
        self.rows: list[dict] = []

    def add(self, ch: ActuatorChannels) -> None:
        self.held = ch if self.held is None else ActuatorChannels.joined([self.held, ch])
        self.n += len(ch)
        self.last_t = float(ch.t_s[-1])
        if self.period is None and self.n >= PERIOD_TICKS:
            self._set_period(self.held.slice(0, PERIOD_TICKS).sample_period_s)

    def _set_period(self, T: float) -> None:
        self.period = T
        self.window = round(self.settings.window_s / T)
        self.hop = max(1, round(self.settings.hop_s / T))

    def due(self, seen_s: float, finished: bool) -> list[tuple[int, int]]:
        """The windows (first tick, end tick) whose ticks and time are all in, in order: those
        of :func:`window_starts` on the whole recording once ``finished``."""
        if self.n < 2:
            return []
        if self.period is None:
            if not finished:
                return []
            self._set_period(self.held.sample_period_s)
        T, window = self.period, self.window
        due = []
        for i0 in window_starts(self.n, window, self.hop):
            if i0 < self.next:
                continue
            i1 = min(i0 + window, self.n)
            if not finished and (i0 + window > self.n or self.held.t_s[i1 - 1 - self.first] + T > seen_s):
                break
            due.append((i0, i1))
        return due

    def fit(self, i0: int, i1: int, oil: Slicer | None, speed: Slicer | None,
            readings: CrankReadings | None) -> None:
        """Fit the window of ticks ``i0:i1`` (the recording's indices), with the ``/engine``
        channels' slicers (:func:`_engine_channel`) and the actuator's readings."""
        settings, T = self.settings, self.period
        ch = self.held.slice(i0 - self.first, i1 - self.first)
        t0, t1 = float(ch.t_s[0]), float(ch.t_s[-1] + T)
        window_readings = None if readings is None else readings.between(t0 - T, t1 - T)
        swept = None if speed is None else _speed_sweep_note(speed(t0, t1), settings.max_speed_ratio)
        if swept is not None:
            result = FitResult(status=FitStatus.UNIDENTIFIABLE, method=settings.method, note=swept)
        else:
            result = self.identifier.fit(ch, warm_start=self.warm, readings=window_readings)
        if result.status == FitStatus.OK:
            self.warm = result.model
        temp = None
        if oil is not None:
            seg = oil(t0, t1)["oil_temp_c"].fill_null(np.nan).to_numpy()
            seg = seg[np.isfinite(seg)]
            temp = float(seg.mean()) if seg.size else None
        self.rows.append(fit_row(result, **self.keys, t_start_s=t0, t_end_s=t1, oil_temp_c=temp))
        self.next = i0 + self.hop

    def keep_s(self) -> float:
        """From when (s) the windows still to fit may read ``/engine`` and ``/crank/events``
        rows (a crank reading up to a tick before the window's start)."""
        if self.period is None or self.n == 0:
            return -np.inf
        start = self.held.t_s[self.next - self.first] if self.next < self.n else self.last_t
        return float(start) - 2 * self.period

    def trim(self) -> None:
        """Let go of the ticks before the next window's first (copied: views would hold them)."""
        cut = min(self.next, self.n) - self.first
        if cut <= 0:
            return
        self.held = ActuatorChannels.joined([self.held.slice(cut, len(self.held))]) if cut < len(self.held) else None
        self.first += cut

    def table(self, reference: pl.DataFrame | None) -> pl.DataFrame:
        schema_wo_drift = {k: v for k, v in FITS_SCHEMA.items()
                           if k not in ("drift_alarm", "drift_params", "drift_score")}
        table = pl.DataFrame(self.rows, schema=schema_wo_drift) if self.rows else pl.DataFrame(schema=schema_wo_drift)
        table = detect_drift(table, reference, self.settings.drift)
        return table.select(list(FITS_SCHEMA))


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
    of windows done after each window. The channels are one piece of :class:`RecordingWindows`.
    """
    windows = RecordingWindows([actuator], recording=recording, engine_id=engine_id, settings=settings,
                               progress=progress)
    windows.add({actuator: actuator_frame}, engine_frame, crank)
    return windows.tables(reference)[actuator]
