"""Identification speed, against baselines run in the same process.

1. One 100 s window at a fixed delay: the variable-projection fit (`OEProblem.optimise`) vs a
   straightforward `scipy.optimize.least_squares` over all eight parameters with finite
   differences, from the same start and with the same cost (10) — cost reached and time.
2. Sliding windows (the defaults: 100 s every 50 s) over a 1 h two-actuator recording: `identify_windows`
   (warm starts) vs cold-starting every window.

Data: the simplified model in closed loop (tests/closedloop_data.py). Times are wall clock
and, in brackets, this process's CPU time (the difference shows a shared machine's load).
Run: ``.venv/bin/python benchmarks/bench_identify.py``.
"""

from __future__ import annotations

import os

# one core, as the speed goals say (and a threaded BLAS only adds thread contention on the
# baseline's side); set before numpy loads
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from closedloop_data import TRUE_MODEL, closed_loop

from vctlog.identify import (
    ActuatorChannels,
    ActuatorIdentifier,
    IdentifySettings,
    identify_windows,
)
from vctlog.identify.separable import QUADRATIC, OEProblem, simulate_oe
from vctlog.model import T_CTRL, ActuatorModel, StaticMap

EXHAUST = ActuatorModel(StaticMap(0.45, 180.0, 700.0, 260.0, -500.0, 0.12, 0.80), M=0.055, td_steps=5)


def best_of(fn, repeat: int):
    """(fastest wall time in s, last result) over ``repeat`` calls."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def timed(fn):
    """(wall s, CPU s, result) of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w0, time.process_time() - c0, out


def bench_single_window() -> None:
    data = closed_loop(100.0, 0)
    ch = ActuatorChannels.from_frame(data.frame)
    ident = ActuatorIdentifier()
    ident.fit(ch)  # compile / load the kernels
    w = ident._window(ch)
    d = w.data
    problem = OEProblem(d, TRUE_MODEL.td_steps, QUADRATIC)
    duty = d.duty[d.fit]
    rest = float(np.median(duty))
    ranges = ((rest - 0.1, rest + 0.1), (float(duty.min()), rest - 0.12), (rest + 0.12, float(duty.max())))
    lb, ub = problem.bounds(*ranges)
    x0 = problem.pack(rest, 0.1, float(np.quantile(duty, 0.02)), float(np.quantile(duty, 0.98)))

    t_vp, fit = best_of(lambda: problem.optimise(x0, lb, ub), 5)

    # baseline: all parameters at once, finite differences, same start (inner coefficients
    # of the start solved, as the projected problem sees it), same bounds on u0/M/limits
    start = problem.model_at(x0)
    f0 = start.f
    p0 = np.array([f0.u0, f0.a1, f0.a2, f0.b1, f0.b2, f0.u_lo, f0.u_hi, np.log(start.M)])
    inf = np.inf
    lo_b = np.array([lb[0], -inf, -inf, -inf, -inf, lb[2], lb[3], lb[1]])
    hi_b = np.array([ub[0], inf, inf, inf, inf, ub[2], ub[3], ub[1]])
    rows = d.fit

    def residual(p):
        m = ActuatorModel(StaticMap(p[0], p[1], p[2], p[3], p[4], p[5], p[6]), float(np.exp(p[7])),
                          TRUE_MODEL.td_steps, d.T)
        return d.velocity[rows] - simulate_oe(m, d)[rows]

    t_ls, sol = best_of(lambda: least_squares(residual, p0, bounds=(lo_b, hi_b), method="trf",
                                              x_scale="jac"), 2)
    cost_ls = float(sol.fun @ sol.fun)

    t_full, _ = best_of(lambda: ident.fit(ch), 5)
    t_warm, _ = best_of(lambda: ident.fit(ch, warm_start=fit.model), 5)

    print("1. one 100 s window, delay fixed at 4 samples, same start")
    print(f"   variable projection : cost {fit.ssr:12.1f} deg²/s²  {1e3 * t_vp:8.1f} ms"
          f"  ({fit.nfev} projected evaluations)")
    print(f"   least_squares (FD)  : cost {cost_ls:12.1f} deg²/s²  {1e3 * t_ls:8.1f} ms"
          f"  ({sol.nfev} evaluations + FD Jacobians)")
    print(f"   cost ratio VP/LS {fit.ssr / cost_ls:.6f}   speed-up {t_ls / t_vp:.0f}×")
    print(f"   whole fit() (delay search, limits test, σ, linear model): cold {1e3 * t_full:.1f} ms,"
          f" warm {1e3 * t_warm:.1f} ms")


def bench_sliding_windows() -> None:
    inlet = closed_loop(3600.0, 1)
    exhaust = closed_loop(3600.0, 2, model=EXHAUST)
    settings = IdentifySettings()
    kw = {"recording": "bench", "engine_id": "E1", "settings": settings}

    def run_all():
        return [identify_windows(inlet.frame, inlet.engine, actuator="inlet", **kw),
                identify_windows(exhaust.frame, exhaust.engine, actuator="exhaust", **kw)]

    t_warm, c_warm, tables = timed(run_all)
    n = sum(t.height for t in tables)
    ok = sum((t["status"] == "ok").sum() for t in tables)
    alarms = sum(int(t["drift_alarm"].sum()) for t in tables)

    # baseline: windows from a cold start (grid scan, wide delay search) — the first 40 of each
    # actuator, enough for a per-window figure
    ident = ActuatorIdentifier(settings)
    n_cold = 40
    window, hop = round(settings.window_s / T_CTRL), round(settings.hop_s / T_CTRL)

    def run_cold():
        for data in (inlet, exhaust):
            ch = ActuatorChannels.from_frame(data.frame)
            for i in range(n_cold):
                ident.fit(ch.slice(hop * i, hop * i + window))

    t_cold, c_cold, _ = timed(run_cold)
    per_cold, cpu_cold = t_cold / (2 * n_cold), c_cold / (2 * n_cold)

    print(f"2. sliding windows ({settings.window_s:.0f} s / {settings.hop_s:.0f} s) over a 1 h two-actuator recording")
    print(f"   identify_windows (warm starts): {t_warm:6.2f} s [{c_warm:.2f} s CPU] for {n} windows"
          f" ({1e3 * t_warm / n:.1f} [{1e3 * c_warm / n:.1f}] ms/window), {ok} ok, drift alarms {alarms}")
    print(f"   cold start every window       : {1e3 * per_cold:.1f} [{1e3 * cpu_cold:.1f}] ms/window"
          f" → {per_cold * n:.1f} [{cpu_cold * n:.1f}] s for all; warm starts {per_cold * n / t_warm:.1f}×"
          f" faster")
    for t, m in zip(tables, (TRUE_MODEL, EXHAUST)):
        ok_t = t.filter(t["status"] == "ok")
        print(f"   {t['actuator'][0]:8s} u0 {ok_t['u0'].mean():.4f} (true {m.f.u0})  M {ok_t['M'].mean():.4f}"
              f" (true {m.M})  td {ok_t['td_s'].mean():.3f} s (true {m.td_s:.3f})"
              f"  fit_valid {ok_t['fit_valid_pct'].mean():.1f} % vs linear {ok_t['fit_valid_linear_pct'].mean():.1f} %")


if __name__ == "__main__":
    bench_single_window()
    bench_sliding_windows()
