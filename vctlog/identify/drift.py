"""Drift of identified parameters: an EWMA control chart per actuator and parameter.

Each window's estimate ``θ`` is compared with a reference ``θ_ref`` at matching conditions —
the median over the reference windows closest to the window's oil temperature, from the first
ok windows of the actuator or from a reference table the caller passes (earlier nights of the
same engine) — as the standardised change ``z = (θ − θ_ref)/√(σ² + σ_ref²)``. An EWMA
``E_k = λ·z_k + (1 − λ)·E_{k−1}`` (``E = 0`` before the first window) is charted against
``±h·σ_E`` and a parameter drifts at window k when ``|E_k|`` lies beyond it. The score
``drift_score`` is the largest ``|E_k|/(h·σ_E)`` over the parameters: 1 is the alarm limit.

Matching conditions, because the map moves with the oil (the null duty rises and the gains
fall as it warms): a reference night that is a cold start spans 20–90 °C, and its median would
make every later hot night of the unchanged engine look drifted. A window is compared with the
``baseline_windows`` reference windows nearest to it in oil temperature; outside the
reference's range the nearest ones (its coldest or hottest) stand in. Windows or references
without a temperature use all reference windows.

Calibration, because windows are neither independent nor as precise as their Jacobian says:

- ``σ`` per window is the largest of its Jacobian σ, the scatter of the reference windows
  around ``θ_ref`` (1.4826·MAD: model mismatch makes estimates wander with the excitation
  more than noise does) and a floor per parameter (:class:`DriftSettings`).
- ``σ_ref`` is that σ over √n_eff, with ``n_eff`` the number of non-overlapping reference
  windows (overlapping windows share data: they do not count separately).
- Overlapping windows' z are correlated (``corr(m) = max(0, 1 − m·hop/window)`` for windows
  m apart, the share of common data), which inflates an EWMA's variance; ``σ_E`` is computed
  for exactly that correlation, not for independent z, with each window's recording's hop
  (a history may mix hops).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import math

import numpy as np
import polars as pl

from vctlog.errors import UsageError
from vctlog.identify.status import FitStatus
from vctlog.model import CONTINUOUS_PARAMETERS, PARAMETERS

CHARTED = CONTINUOUS_PARAMETERS
"""Charted by default: every parameter but the delay, whose whole ticks an EWMA cannot chart."""


@dataclass(frozen=True)
class DriftSettings:
    """EWMA chart settings.

    How :func:`detect_drift` charts each window's parameters against a reference at matching
    oil temperature (the module docstring gives the chart; ``docs/design.md`` how the defaults
    were calibrated). Pass them as :attr:`IdentifySettings.drift`. The constructor raises
    :class:`vctlog.UsageError` for a value out of range or a name that is no parameter.

    Parameters
    ----------
    parameters : tuple of str, default every parameter but ``td_s``
        The charted parameters, names of :data:`vctlog.model.PARAMETER_TABLE`.
    baseline_windows : int, default 5
        Ok windows that form the reference when the caller passes none, and the number of
        reference windows nearest in oil temperature each window is compared with.
    ewma_lambda : float, default 0.25
        EWMA weight λ of the newest window (0 < λ ≤ 1).
    limit : float, default 4.0
        Alarm limit ``h``, in σ of the EWMA (σ_E, > 0).
    absolute_floor : tuple of (str, float), default u0 0.003, u_lo and u_hi 0.01, M 0.002
        Per-parameter σ floors in the parameter's unit (duty for ``u0`` and the limits, s
        for ``M``).
    relative_floor : float, default 0.08
        σ floor of ``a1``, ``b1`` and ``M`` as a fraction of the reference value (for
        ``a2``/``b2``: of the branch's slope scale ``|a2| + |a1|/(u_hi − u0)``).

    Examples
    --------
    >>> from vctlog import DriftSettings
    >>> settings = DriftSettings(limit=3.0)
    >>> "td_s" in settings.parameters, settings.baseline_windows
    (False, 5)
    >>> ref = {"u0": 0.5, "a1": 400.0, "M": 0.05}
    >>> settings.floor("u0", ref), round(settings.floor("a1", ref), 4), settings.floor("M", ref)
    (0.003, 32.0, 0.004)
    """

    parameters: tuple[str, ...] = CHARTED
    baseline_windows: int = 5
    ewma_lambda: float = 0.25
    limit: float = 4.0
    absolute_floor: tuple[tuple[str, float], ...] = (("u0", 0.003), ("u_lo", 0.01), ("u_hi", 0.01),
                                                     ("M", 0.002))
    relative_floor: float = 0.08

    def __post_init__(self) -> None:
        # The chart looks each name up as a fits-table column (and its ``_std``): a typo would
        # fail only when the first chart runs, a floor's typo never.
        for what, names in (("parameters", self.parameters),
                            ("absolute_floor", [name for name, _ in self.absolute_floor])):
            unknown = [n for n in names if n not in PARAMETERS]
            if unknown:
                raise UsageError(f"drift {what}: {', '.join(map(repr, unknown))} not among the "
                                 f"parameters {', '.join(PARAMETERS)}")
        if self.baseline_windows < 1:
            raise UsageError("drift baseline_windows must be >= 1 (the reference needs a window)")
        # λ = 0 never moves the EWMA off 0 and gives σ_E = 0, which the limit is a multiple of.
        if not 0.0 < self.ewma_lambda <= 1.0:
            raise UsageError(f"drift ewma_lambda must lie in (0, 1], not {self.ewma_lambda}")
        if not (math.isfinite(self.limit) and self.limit > 0.0):
            raise UsageError(f"drift limit must be a positive finite number of σ_E, not {self.limit}")
        floors = [self.relative_floor, *(value for _, value in self.absolute_floor)]
        if not all(math.isfinite(v) and v >= 0.0 for v in floors):
            raise UsageError("drift relative_floor and absolute_floor values must be finite and >= 0")

    def floor(self, name: str, ref: dict[str, float]) -> float:
        """σ floor of parameter ``name`` given the reference values ``ref``.

        Parameters
        ----------
        name : str
            A charted parameter.
        ref : dict of str to float
            Reference values of the parameters (those of ``name``'s branch at least).

        Returns
        -------
        float
            The floor, in the parameter's unit: the larger of its absolute and its relative floor.
        """
        absolute = dict(self.absolute_floor).get(name, 0.0)
        if name in ("a1", "b1", "M"):
            return max(absolute, self.relative_floor * abs(ref[name]))
        if name in ("a2", "b2"):
            if name == "a2":
                lin, span = "a1", ref["u_hi"] - ref["u0"]
            else:
                lin, span = "b1", ref["u0"] - ref["u_lo"]
            scale = abs(ref[name]) + abs(ref[lin]) / max(span, 1e-3)
            return max(absolute, self.relative_floor * scale)
        return absolute


def ewma_sigma(lam: float, overlap: float, terms: int = 400) -> float:
    """Stationary σ of an EWMA of unit-variance z whose correlation at m windows apart is
    ``max(0, 1 − m·(1 − overlap))`` (overlap: the share of data two neighbours have in common)."""
    step = 1.0 - overlap
    m = np.arange(terms)
    corr = np.clip(1.0 - m * step, 0.0, None) if step > 0 else np.ones(terms)
    w = lam * (1.0 - lam) ** m
    # Var = Σ_i Σ_j w_i w_j corr(|i − j|)
    var = float(w @ w) + 2.0 * sum(float(w[:-k] @ w[k:]) * corr[k]
                                   for k in range(1, terms) if corr[k] > 0)
    return float(np.sqrt(var))


def _n_effective(frame: pl.DataFrame) -> float:
    """Independent windows in ``frame``: per recording, 1 + (n − 1)·(1 − overlap), with the
    overlap of :func:`window_overlaps` (overlapping windows share data)."""
    recording = frame["recording"].to_numpy()
    overlaps = window_overlaps(frame)
    total = 0.0
    for name in np.unique(recording):
        rows = recording == name
        total += 1.0 + (np.count_nonzero(rows) - 1) * (1.0 - overlaps[rows][0])
    return max(total, 1.0)


def window_overlaps(frame: pl.DataFrame) -> np.ndarray:
    """Per row: the share of data its window has in common with the next window of its
    recording (0 when they do not overlap, and for a recording's only window), from the
    recording's median window length and hop over its ok windows. Per recording, because a
    history holds nights fitted with different hops, and one-window recordings (all starting
    at 0) do not overlap each other."""
    out = np.zeros(frame.height)
    recording = frame["recording"].to_numpy()
    ok = (frame["status"] == FitStatus.OK).to_numpy()
    start, end = frame["t_start_s"].to_numpy(), frame["t_end_s"].to_numpy()
    for name in np.unique(recording):
        rows = recording == name
        used = rows & ok
        if used.sum() < 2:
            continue
        length = float(np.median(end[used] - start[used]))
        hop = float(np.median(np.diff(np.sort(start[used]))))
        out[rows] = np.clip(1.0 - hop / max(length, 1e-9), 0.0, 1.0)
    return out


def _ok(frame: pl.DataFrame) -> pl.DataFrame:
    return frame.filter(pl.col("status") == FitStatus.OK)


@dataclass(frozen=True)
class _Reference:
    """One parameter's reference: value, window-to-window spread and σ of the value."""

    value: float
    spread: float
    sigma: float


def _references(ref_frame: pl.DataFrame, settings: DriftSettings) -> dict[str, _Reference]:
    """Per charted parameter: median, 1.4826·MAD scatter and σ_ref over the reference windows
    where it was estimated (a pinned limit has no σ and is no reference)."""
    medians = {p: float(np.nanmedian(ref_frame[p].cast(pl.Float64).to_numpy())) for p in CHARTED}
    n_eff = _n_effective(ref_frame)
    out = {}
    for p in settings.parameters:
        vals = ref_frame[p].cast(pl.Float64).to_numpy()
        stds = ref_frame[f"{p}_std"].cast(pl.Float64).to_numpy()
        keep = np.isfinite(vals) & np.isfinite(stds)
        if not keep.any():
            continue
        value = float(np.median(vals[keep]))
        spread = 1.4826 * float(np.median(np.abs(vals[keep] - value))) if keep.sum() >= 3 else 0.0
        floor = settings.floor(p, {**medians, p: value})
        floor = floor if np.isfinite(floor) else 0.0
        sigma = max(float(np.median(stds[keep])), spread, floor) / np.sqrt(n_eff)
        out[p] = _Reference(value, max(spread, floor), sigma)
    return out


def detect_drift(fits: pl.DataFrame, reference: pl.DataFrame | None = None,
                 settings: DriftSettings = DriftSettings()) -> pl.DataFrame:
    """``fits`` with ``drift_alarm`` (bool), ``drift_params`` (comma-separated names, "" when
    none) and ``drift_score`` (largest ``|E|/(h·σ_E)`` over the charted parameters) set.

    Charts run per ``actuator`` (and ``engine_id``) in the rows' order; windows that are not
    ``ok`` carry the chart over and never alarm; nor do the baseline windows themselves. A
    reference table needs the fits-table columns; its ok rows of the same actuator (and
    engine, when it has rows of it) form ``θ_ref``.

    Parameters
    ----------
    fits : polars.DataFrame
        A fits table (:attr:`vctlog.api.Identification.fits`, or several nights of them): at
        least ``recording``, ``actuator``, ``status``, ``t_start_s``, ``t_end_s`` and each
        charted parameter with its ``<name>_std``; ``oil_temp_c`` and ``engine_id`` when known.
    reference : polars.DataFrame, optional
        Earlier fits of the same engines to compare with; None: each actuator's first
        ``settings.baseline_windows`` ok windows in ``fits``.
    settings : DriftSettings, default DriftSettings()
        The chart's settings.

    Returns
    -------
    polars.DataFrame
        ``fits`` with the three drift columns replaced or added; ``drift_score`` is NaN on
        rows no chart reached.

    Examples
    --------
    >>> import polars as pl
    >>> from vctlog import detect_drift
    >>> base = {"u0": 0.5, "a1": 400.0, "a2": 200.0, "b1": 300.0, "b2": -100.0,
    ...         "u_lo": 0.2, "u_hi": 0.8, "M": 0.05}
    >>> n = 10
    >>> cols = {"recording": ["night_1"] * n, "actuator": ["inlet"] * n, "status": ["ok"] * n,
    ...         "t_start_s": [50.0 * k for k in range(n)], "t_end_s": [50.0 * k + 100.0 for k in range(n)]}
    >>> for p, v in base.items():
    ...     cols[p], cols[f"{p}_std"] = [v] * n, [0.01 * abs(v)] * n
    >>> cols["u0"] = [0.5] * 6 + [0.53] * 4  # the null moves at window 6
    >>> out = detect_drift(pl.DataFrame(cols))
    >>> out["drift_alarm"].to_list()
    [False, False, False, False, False, False, False, True, True, True]
    >>> out["drift_params"][-1], out["drift_score"][-1] > 1.0
    ('u0', True)
    """
    n = fits.height
    alarm = np.zeros(n, dtype=bool)
    names = np.full(n, "", dtype=object)
    score = np.full(n, np.nan)
    keys = [k for k in ("engine_id", "actuator") if k in fits.columns]
    for _, group in fits.with_row_index("_row").group_by(keys, maintain_order=True):
        ok = (group["status"] == FitStatus.OK).to_numpy()
        ref_frame, baseline = _reference_rows(group, reference, settings)
        if not ok.any() or ref_frame.height == 0:
            continue
        matching = _matching_references(group, ref_frame, settings)
        overlaps = window_overlaps(group)
        sigma_e = {o: ewma_sigma(settings.ewma_lambda, o) for o in set(overlaps[ok].tolist())}
        params = [p for p in settings.parameters if p in group.columns]
        values = {p: group[p].cast(pl.Float64).fill_null(np.nan).to_numpy() for p in params}
        stds = {p: group[f"{p}_std"].cast(pl.Float64).fill_null(np.nan).to_numpy() for p in params}
        ewma = dict.fromkeys(params, 0.0)
        rows = group["_row"].to_numpy()
        for i in np.flatnonzero(ok):
            lim = settings.limit * sigma_e[overlaps[i]]
            flagged, worst = [], 0.0
            for p, ref in matching(i).items():
                theta, std = values[p][i], stds[p][i]
                if not (np.isfinite(theta) and np.isfinite(std)):
                    continue  # not estimated in this window (e.g. a pinned saturation limit)
                z = (theta - ref.value) / np.hypot(max(std, ref.spread), ref.sigma)
                ewma[p] = settings.ewma_lambda * z + (1.0 - settings.ewma_lambda) * ewma[p]
                worst = max(worst, abs(ewma[p]) / lim)
                if abs(ewma[p]) > lim and not baseline[i]:
                    flagged.append(p)
            score[rows[i]] = worst
            alarm[rows[i]] = bool(flagged)
            names[rows[i]] = ",".join(flagged)
    return fits.with_columns(
        pl.Series("drift_alarm", alarm, dtype=pl.Boolean),
        pl.Series("drift_params", names.tolist(), dtype=pl.Utf8),
        pl.Series("drift_score", score, dtype=pl.Float64),
    )


def _matching_references(group: pl.DataFrame, ref_frame: pl.DataFrame,
                         settings: DriftSettings) -> Callable[[int], dict[str, _Reference]]:
    """Per row of ``group``: the references from the ``baseline_windows`` rows of ``ref_frame``
    nearest to its oil temperature (all rows when either side has none)."""
    ref_temp = _oil_temps(ref_frame)
    temp = _oil_temps(group)
    cache: dict[tuple[int, ...], dict[str, _Reference]] = {}

    def at(i: int) -> dict[str, _Reference]:
        if np.isfinite(temp[i]) and np.isfinite(ref_temp).all():
            # stable: equally near windows are taken in the reference's order
            near = np.argsort(np.abs(ref_temp - temp[i]), kind="stable")[: settings.baseline_windows]
            key = tuple(sorted(near.tolist()))
        else:
            key = tuple(range(ref_frame.height))
        if key not in cache:
            cache[key] = _references(ref_frame[list(key)], settings)
        return cache[key]

    return at


def _oil_temps(frame: pl.DataFrame) -> np.ndarray:
    """Window mean oil temperatures (°C), NaN where unknown."""
    if "oil_temp_c" not in frame.columns:
        return np.full(frame.height, np.nan)
    return frame["oil_temp_c"].cast(pl.Float64).fill_null(np.nan).to_numpy()


def _reference_rows(group: pl.DataFrame, reference: pl.DataFrame | None,
                    settings: DriftSettings) -> tuple[pl.DataFrame, np.ndarray]:
    """The reference windows of one actuator and which of ``group``'s rows are its baseline."""
    baseline = np.zeros(group.height, dtype=bool)
    if reference is not None and reference.height:
        ref = _ok(reference).filter(pl.col("actuator") == group["actuator"][0])
        if "engine_id" in ref.columns and "engine_id" in group.columns:
            # eq_missing: recordings without an engine id are their own engine, not no match
            engine = pl.lit(group["engine_id"][0], dtype=ref.schema["engine_id"])
            same = ref.filter(pl.col("engine_id").eq_missing(engine))
            ref = same if same.height else ref
        if ref.height:
            return ref, baseline
    ok_rows = np.flatnonzero((group["status"] == FitStatus.OK).to_numpy())[: settings.baseline_windows]
    baseline[ok_rows] = True
    return group[ok_rows.tolist()], baseline
