"""Speed of the cam Kalman estimator on an hour of crank events, against filterpy.

Data: an actuator following random 2 s position steps (slew-limited, first-order velocity
lag, end stops at 0/60°), read at every 180° of crank at 1500, 3000 and 4500 rpm (180k,
360k and 540k events), readings + N(0, 0.2²) quantised to 0.1°, 360k ticks of 10 ms.

1. Filter + smoother with fixed settings (constant q), ours vs filterpy's
   ``KalmanFilter.predict/update`` loop and ``rts_smoother`` over the same node sequence
   (readings and ticks in time order, the same F/Q per step from
   ``filterpy.common.Q_continuous_white_noise``, same R, prior and covariance). filterpy
   runs on the first 10 minutes only (an hour takes minutes) and its time is scaled ×6;
   both results are compared on those 10 minutes.
2. ``estimate_cam`` end to end with every noise setting from the data (default adaptive cv,
   constant-q cv, adaptive ca) on the full hour.

Run: ``.venv/bin/python benchmarks/bench_kalman.py``
"""

from __future__ import annotations

import time

import numba
import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter, rts_smoother

from vctlog.estimate import KalmanSettings, estimate_cam
from vctlog.estimate.cam import PRIOR_DERIVATIVE_STD

HOUR_S = 3600.0
FILTERPY_S = 600.0
FINE_DT = 1e-3


@numba.njit(cache=True)
def _actuator(ref, dt, gain, lag_s, slew, lo, hi):
    n = ref.size
    y = np.empty(n)
    yy, vv = 30.0, 0.0
    for k in range(n):
        command = min(max(gain * (ref[k] - yy), -slew), slew)
        vv += (command - vv) * dt / lag_s
        yy += vv * dt
        if yy <= lo:
            yy, vv = lo, max(vv, 0.0)
        elif yy >= hi:
            yy, vv = hi, min(vv, 0.0)
        y[k] = yy
    return y


def recording(rpm: float, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(event times s, readings deg, tick times s) of one hour at a constant speed."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, HOUR_S, FINE_DT)
    steps = rng.uniform(-8.0, 68.0, int(HOUR_S / 2.0) + 1)
    y = _actuator(steps[(t // 2.0).astype(np.int64)], FINE_DT, 8.0, 0.04, 250.0, 0.0, 60.0)
    event_t = np.arange(rng.uniform(0.0, 0.5) / rpm * 60.0, HOUR_S, 30.0 / rpm)
    reading = np.round((np.interp(event_t, t, y) + rng.normal(0.0, 0.2, event_t.size)) / 0.1) * 0.1
    return event_t, reading, np.arange(0.003, HOUR_S, 0.01)


def best_of(repeats: int, fn, *args):
    """Shortest wall time (s) of ``repeats`` calls ``fn(*args)``, and the last result."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        times.append(time.perf_counter() - t0)
    return min(times), out


def filterpy_reference(event_t, reading, tick_t, settings: KalmanSettings):
    """filterpy's predict/update loop and RTS smoother over readings and ticks in time order;
    returns the smoothed (position, velocity) at the ticks."""
    ticks = tick_t[(tick_t >= event_t[0]) & (tick_t <= event_t[-1])]
    kind = np.concatenate([np.zeros(event_t.size), np.ones(ticks.size)])
    times = np.concatenate([event_t, ticks])
    values = np.concatenate([reading, np.full(ticks.size, np.nan)])
    order = np.lexsort((kind, times))
    times, values, kind = times[order], values[order], kind[order]
    R = settings.meas_var_deg2
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.array([values[0], 0.0])
    kf.P = np.diag([R, PRIOR_DERIVATIVE_STD[0] ** 2])
    kf.R = np.array([[R]])
    kf.H = np.array([[1.0, 0.0]])
    xs, Ps, Fs, Qs = [kf.x.copy()], [kf.P.copy()], [], []
    for k in range(1, times.size):
        dt = times[k] - times[k - 1]
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = Q_continuous_white_noise(2, dt, settings.process_noise)
        kf.predict(F=F, Q=Q)
        if not np.isnan(values[k]):
            kf.update(values[k])
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
        Fs.append(F)
        Qs.append(Q)
    Fs.append(np.eye(2))
    Qs.append(np.zeros((2, 2)))
    x, _, _, _ = rts_smoother(np.array(xs), np.array(Ps), Fs, Qs)
    return x[kind == 1]


def main() -> None:
    print(f"numba {numba.__version__}; filterpy on the first {FILTERPY_S:.0f} s, scaled to the hour")
    for rpm in (1500.0, 3000.0, 4500.0):
        event_t, reading, tick_t = recording(rpm)
        print(f"\n{rpm:.0f} rpm: {event_t.size} events, {tick_t.size} ticks")

        t0 = time.perf_counter()
        estimate_cam(event_t[:500], reading[:500], tick_t[:1000])
        print(f"  first call (numba cache load): {time.perf_counter() - t0:.2f} s")

        fixed = KalmanSettings(sensor_std_deg=0.2, quant_deg=0.1, process_noise=2.0e4, end_stops=False)
        ours_s, _ = best_of(3, estimate_cam, event_t, reading, tick_t, fixed)
        print(f"  ours, filter+smoother, fixed settings, 1 h: {ours_s:.3f} s")

        if rpm == 1500.0:
            part = event_t < FILTERPY_S
            part_ticks = tick_t < FILTERPY_S
            t0 = time.perf_counter()
            ref = filterpy_reference(event_t[part], reading[part], tick_t[part_ticks], fixed)
            fp_s = (time.perf_counter() - t0) * HOUR_S / FILTERPY_S
            short = estimate_cam(event_t[part], reading[part], tick_t[part_ticks], fixed)
            inside = np.isfinite(short.position_deg)
            dev_pos = np.abs(short.position_deg[inside] - ref[:, 0]).max()
            dev_vel = np.abs(short.velocity_deg_s[inside] - ref[:, 1]).max()
            verdict = "identical to 1e-9" if max(dev_pos, dev_vel) <= 1e-9 else "DIFFERENT"
            print(f"  filterpy, scaled to 1 h: {fp_s:.1f} s  →  ours is {fp_s / ours_s:.0f}× faster")
            print(
                f"  ours vs filterpy on {FILTERPY_S:.0f} s: max |Δposition| {dev_pos:.1e} deg, "
                f"max |Δvelocity| {dev_vel:.1e} deg/s ({verdict})"
            )

        for label, settings in (
            ("default (cv, adaptive noise)", KalmanSettings()),
            ("cv, constant q by ML", KalmanSettings(adaptive_noise=False)),
            ("ca, adaptive noise", KalmanSettings(model="ca")),
        ):
            s, est = best_of(1, estimate_cam, event_t, reading, tick_t, settings)
            print(
                f"  estimate_cam end to end, {label}: {s:.2f} s "
                f"(q = {est.settings.process_noise:.3g}, σ_sensor = {est.settings.sensor_std_deg:.3f} deg, "
                f"mean NIS {est.innovations.mean_nis:.3f})"
            )


if __name__ == "__main__":
    main()
