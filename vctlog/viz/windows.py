"""What the plots show of each identified window: its data, its model's response, its map.

Pure numerics on the fits table (docs/formats.md) and an actuator's channels; no Rerun here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl

from vctlog.model import MAP_PARAMETERS, PARAMETERS, T_CTRL, ActuatorModel, StaticMap, position_from_velocity


@dataclass(frozen=True)
class WindowFit:
    """One window of one actuator, with its model simulated over it.

    ``index``: the window's place among the actuator's windows in ``t_start_s`` order. Arrays
    hold the window's ticks ``t_start_s ≤ t_s < t_end_s``: ``t_s`` (s, recording time), the
    Kalman ``velocity_deg_s`` and ``position_deg``, and — when the window has a model
    (``status`` ok) — ``model_velocity_deg_s`` and ``model_position_deg``: the model run free
    from the window's first tick (velocity and position starting at the Kalman ones there)
    on the applied duty. The first ``n_train`` ticks identified the model, the rest validate it.

    The identification part is ``[:n_train]``, the validation part ``[n_train − 1:]`` (both
    hold the last identification tick, so that their curves join).
    """

    index: int
    t_start_s: float
    t_end_s: float
    status: str
    t_s: np.ndarray
    velocity_deg_s: np.ndarray
    position_deg: np.ndarray
    n_train: int
    model_velocity_deg_s: np.ndarray | None
    model_position_deg: np.ndarray | None

    @property
    def train(self) -> slice:
        return slice(0, self.n_train)

    @property
    def valid(self) -> slice:
        return slice(max(self.n_train - 1, 0), len(self.t_s))

    @property
    def validation_position_deg(self) -> np.ndarray | None:
        """The model position over the validation part, restarted from the Kalman position at
        its first tick: the free-running position integrates every velocity error and has
        drifted away by then, so this shows the drift over the validation part alone (the
        identifier's ``position_drift_deg``). None without a model."""
        if self.model_position_deg is None:
            return None
        part = self.model_position_deg[self.valid]
        return part - part[0] + self.position_deg[self.valid][0] if part.size else part

    @property
    def residual_deg_s(self) -> np.ndarray | None:
        """Kalman − model velocity (deg/s); None without a model."""
        if self.model_velocity_deg_s is None:
            return None
        return self.velocity_deg_s - self.model_velocity_deg_s


def sorted_windows(fits: pl.DataFrame, actuator: str) -> pl.DataFrame:
    """The fits rows of ``actuator`` in ``t_start_s`` order (their row number is the window index)."""
    return fits.filter(pl.col("actuator") == actuator).sort("t_start_s", maintain_order=True)


def window_model(row: dict[str, object], sample_period_s: float = T_CTRL) -> ActuatorModel | None:
    """The model of a fits row, or None when its status is not ``ok`` or a parameter is missing."""
    if row.get("status") != "ok":
        return None
    values = [row.get(name) for name in PARAMETERS]
    if any(v is None or not np.isfinite(v) for v in values):
        return None
    p = dict(zip(PARAMETERS, (float(v) for v in values), strict=True))
    f = StaticMap(*(p[name] for name in MAP_PARAMETERS))
    return ActuatorModel(f, p["M"], round(p["td_s"] / sample_period_s), sample_period_s)


def window_fits(frame: pl.DataFrame, windows: pl.DataFrame, train_fraction: float) -> tuple[WindowFit, ...]:
    """Every window of ``windows`` (one actuator's fits rows, see :func:`sorted_windows`) over
    that actuator's channels ``frame`` (columns ``t_s``, ``position_deg``, ``velocity_deg_s``,
    ``duty``); ``train_fraction`` of each window's ticks (rounded) identified its model."""
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train_fraction must lie strictly between 0 and 1, got {train_fraction}")
    # the channels schema makes these four columns non-null and finite
    t, v, y, u = (frame[c].cast(pl.Float64).to_numpy() for c in ("t_s", "velocity_deg_s", "position_deg", "duty"))
    period = round(float(np.median(np.diff(t))), 6) if t.size > 1 else T_CTRL
    out = []
    for i, row in enumerate(windows.iter_rows(named=True)):
        lo, hi = np.searchsorted(t, [row["t_start_s"], row["t_end_s"]], side="left")
        n_train = round(train_fraction * (hi - lo))
        model = window_model(row, period)
        vw, yw = v[lo:hi], y[lo:hi]
        mv = my = None
        if model is not None and hi > lo:
            mv = model.simulate_velocity(u[lo:hi], float(vw[0]))
            # from the velocity at hand: simulate_position would simulate it a second time
            my = position_from_velocity(mv, float(yw[0]), model.T)
        out.append(WindowFit(
            index=i, t_start_s=float(row["t_start_s"]), t_end_s=float(row["t_end_s"]),
            status=str(row.get("status")), t_s=t[lo:hi], velocity_deg_s=vw, position_deg=yw,
            n_train=n_train, model_velocity_deg_s=mv, model_position_deg=my,
        ))
    return tuple(out)


def duty_grid(windows: pl.DataFrame, points: int) -> np.ndarray:
    """``points`` duties spanning every window's ``[u_lo, u_hi]`` (the union), for the maps."""
    lo = windows["u_lo"].cast(pl.Float64).min()
    hi = windows["u_hi"].cast(pl.Float64).max()
    if lo is None or hi is None or not np.isfinite(lo) or not np.isfinite(hi) or not lo < hi:
        lo, hi = 0.0, 1.0
    return np.linspace(lo, hi, points)


def temperature_colors(temp_c: np.ndarray, lo_c: float, hi_c: float) -> np.ndarray:
    """RGB (uint8, one row per temperature): blue at ``lo_c`` and below, through grey, to red
    at ``hi_c`` and above (a diverging cold → hot scale); NaN is mid grey."""
    anchors = np.array([[59, 76, 192], [221, 221, 221], [180, 4, 38]], dtype=float)
    span = hi_c - lo_c if hi_c > lo_c else 1.0
    x = np.clip((np.asarray(temp_c, dtype=float) - lo_c) / span, 0.0, 1.0) * 2.0
    x = np.where(np.isfinite(x), x, 1.0)
    rgb = np.stack([np.interp(x, [0.0, 1.0, 2.0], anchors[:, c]) for c in range(3)], axis=-1)
    return np.round(rgb).astype(np.uint8)
