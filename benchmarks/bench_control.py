"""Controller design and replays: how long each step takes, and the paper's comparison table.

Prints, each against a baseline:

- margins of one loop (exact delay, Padé, sampled) against python-control's ``stability_margins``
  on the same loop with the Padé delay (same process);
- tuning one model (PID, NLI-PID) against one margins evaluation (same process);
- step replays (simulated seconds per wall second) of the PID and the NLI-PID on an identified
  model, compiled (:mod:`vctlog.control.model_loop`) against the same controllers run tick by
  tick by the Python objects in the same process, and on the physical simulator (Python loop),
  against the bench's own PI in the same loop;
- the closed-loop validation of a 100 s window;
- :func:`vctlog.control.replay.replay_windows` per window on a recording whose 100 s windows
  (every 50 s, the default of IdentifySettings and pipelines/nightly.toml; both actuators,
  each window its own slightly different model) are replayed as the nightly pipeline does:
  ms per window (wall, best of 3, and CPU), the share of the tuning, and the estimate for a
  1 h two-actuator recording (142 windows; 352 with the 20 s hop of figures before
  2026-12-13), against the recorded figure of the pure-Python replays before compilation,
  1 s per window (target ≤ 20 ms).

With ``--table``: the paper-style comparison (both controllers, 10° and 40° steps averaged over
4 applications per direction, margins and crossovers) on the simplified-model truth and on the
physical simulator hot (90 °C) and cold (25 °C), the controllers tuned on the simulator's own
simplified model (:func:`vctlog.control.truth_model.physics_model`).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time

import control
import numpy as np
import polars as pl

from vctlog.control.margins import loop_margins
from vctlog.control.pid import PIDGains
from vctlog.control.replay import (
    ModelPlant,
    PhysicsPlant,
    ReplaySettings,
    closed_loop_fit,
    fitted_windows,
    replay_steps,
    replay_windows,
    tune_window,
)
from vctlog.control.truth_model import physics_model
from vctlog.control.tuning import tune
from vctlog.identify import IdentifySettings
from vctlog.identify.windows import window_starts
from vctlog.model import T_CTRL, LinearisedPlant
from vctlog.sim import PHASERS, SIMPLIFIED, SimConfig, simulate
from vctlog.sim.bench import BenchPI

PAPER_PID = PIDGains(0.0161, 0.0385, 4.47e-4, 93.49, 4.5)
PAPER_PLANT = LinearisedPlant(1072.0190429647828, 0.02498089375360249, 0.05)
RECORDED_S_PER_WINDOW = 1.0
"""replay_windows per window before the replays were compiled (Python loops; the brief's figure)."""
WINDOW_S, HOP_S = IdentifySettings().window_s, IdentifySettings().hop_s
WINDOWS_PER_HOUR = 2 * len(window_starts(round(3600.0 / T_CTRL), round(WINDOW_S / T_CTRL), round(HOP_S / T_CTRL)))
"""The default windows (100 s every 50 s) over 1 h, two actuators."""


def best_of(fn, repeats: int = 5) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


class _InPython:
    """A controller the compiled loop does not know: replays run it tick by tick in Python."""

    def __init__(self, controller):
        self.controller = controller

    def reset(self, duty0: float) -> None:
        self.controller.reset(duty0)

    def update(self, reference_deg: float, measured_deg: float) -> float:
        return self.controller.update(reference_deg, measured_deg)


def bench_margins() -> None:
    s = control.tf("s")
    g = PAPER_PID
    num, den = control.pade(PAPER_PLANT.td_s, 1)
    loop = (g.kp + g.ki / s + g.kd * s / (s / g.tau + 1)) * PAPER_PLANT.gain / (s * (PAPER_PLANT.M * s + 1)) \
        * control.tf(num, den)
    base = best_of(lambda: control.stability_margins(loop), 20)
    print(f"margins, python-control (Padé TF)   {base * 1e3:7.2f} ms")
    for form in ("exact", "pade", "sampled"):
        t = best_of(lambda form=form: loop_margins(g, PAPER_PLANT, form), 20)
        print(f"margins, vctlog {form:8s}            {t * 1e3:7.2f} ms   ×{t / base:5.2f}")


def bench_tuning() -> None:
    model = SIMPLIFIED["inlet"]
    one = best_of(lambda: loop_margins(PAPER_PID, model.linearise(0.65), "exact"), 20)
    # Each repetition on a model of its own: tuning caches what it computes per plant.
    fresh = (dataclasses.replace(model, M=model.M * (1.0 + 1e-9 * i)) for i in itertools.count())
    for kind in ("pid", "nli_pid"):
        t = best_of(lambda kind=kind: tune(kind, next(fresh)), 5)
        print(f"tune {kind:7s} (simplified inlet)     {t * 1e3:7.1f} ms   = {t / one:5.1f} margins evaluations")


def bench_replays() -> None:
    settings = ReplaySettings(steps_deg=(40.0,), applications=2)
    sim_s = settings.lead_s + 2 * settings.applications * settings.hold_s
    model = SIMPLIFIED["inlet"]
    designs = {kind: tune(kind, model) for kind in ("pid", "nli_pid")}
    plant = ModelPlant(model)
    for kind, d in designs.items():
        python = best_of(lambda d=d: replay_steps(lambda: _InPython(d.build()), plant, duty0=model.f.u0,
                                                  settings=settings), 2)
        compiled = best_of(lambda d=d: replay_steps(d.build, plant, duty0=model.f.u0, settings=settings), 5)
        print(f"replay on model  : {kind:8s}  {sim_s / compiled:9.0f} simulated s per s compiled, "
              f"{sim_s / python:7.0f} in Python   ×{python / compiled:6.1f}")
    plant = PhysicsPlant(PHASERS["inlet"], 90.0)
    base = best_of(lambda: replay_steps(BenchPI, plant, duty0=model.f.u0, settings=settings), 2)
    print(f"replay on physics: bench PI  {sim_s / base:9.1f} simulated s per s")
    for kind, d in designs.items():
        t = best_of(lambda d=d: replay_steps(d.build, plant, duty0=model.f.u0, settings=settings), 2)
        print(f"replay on physics: {kind:8s}  {sim_s / t:9.1f} simulated s per s   ×{t / base:5.2f}")


def _channels(sim, actuators: tuple[str, ...] = ("inlet", "exhaust")) -> dict[str, pl.DataFrame]:
    """A simulation's 10 ms channels per actuator, the true position standing in for the estimate."""
    ctrl, truth = sim.recording.ctrl, sim.truth.frame
    short = {"inlet": "ivo", "exhaust": "evo"}
    return {name: pl.DataFrame({"t_s": ctrl["time_s"], "position_deg": truth[f"{name}_position_deg"],
                                "reference_deg": ctrl[f"{short[name]}_ref_deg"], "duty": ctrl[f"{short[name]}_duty"],
                                "valid": True})
            for name in actuators}


def bench_closed_loop() -> None:
    sim = simulate(SimConfig(plant="simplified", duration_s=100.0, seed=2, actuators=("inlet",)))
    frame = _channels(sim, ("inlet",))["inlet"]
    t = best_of(lambda: closed_loop_fit(SIMPLIFIED["inlet"], frame), 5)
    fit = closed_loop_fit(SIMPLIFIED["inlet"], frame).fit_pct
    print(f"closed-loop validation, 100 s window  {t * 1e3:7.2f} ms   (fit {fit:.1f} %)")


def drifting_fits(duration_s: float, seed: int = 0) -> pl.DataFrame:
    """A fits table of the default windows for both actuators, each window's model its
    actuator's simplified truth with a few per cent of independent scatter on every
    parameter (windows of one recording differ little, but each is tuned afresh)."""
    rng = np.random.default_rng(seed)
    rows = []
    for actuator in ("inlet", "exhaust"):
        m = SIMPLIFIED[actuator]
        f = m.f
        for t0 in np.arange(0.0, duration_s - WINDOW_S + 1e-9, HOP_S):
            s = 1.0 + 0.03 * rng.standard_normal(6)
            rows.append({"recording": "bench", "engine_id": "E1", "actuator": actuator, "t_start_s": float(t0),
                         "t_end_s": float(t0) + WINDOW_S, "oil_temp_c": 90.0, "u0": f.u0 * s[0], "a1": f.a1 * s[1],
                         "a2": f.a2 * s[2], "b1": f.b1 * s[3], "b2": f.b2 * s[4], "u_lo": f.u_lo, "u_hi": f.u_hi,
                         "M": m.M * s[5], "b": 1.0, "td_s": m.td_s, "status": "ok"})
    return pl.DataFrame(rows)


def bench_windows(duration_s: float = 300.0) -> None:
    channels = _channels(simulate(SimConfig(plant="simplified", duration_s=duration_s, seed=2)))
    runs = [drifting_fits(duration_s, seed) for seed in range(3)]  # fresh models each run: no cache hits
    n = runs[0].height
    replay_windows(drifting_fits(duration_s, 99)[:2], [channels])  # warm: imports and JIT caches
    wall, cpu = [], []
    for fits in runs:
        w0, c0 = time.perf_counter(), time.process_time()
        table = replay_windows(fits, [channels])
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    per_window = min(wall) / n
    windows = fitted_windows(drifting_fits(duration_s, 7))
    t0 = time.perf_counter()
    for w in windows:
        tune_window(w, ReplaySettings())
    tuning = (time.perf_counter() - t0) / len(windows)
    print(f"replay_windows, {n} windows of 100 s ({table.height} rows): "
          f"{per_window * 1e3:6.1f} ms per window (wall, best of {len(runs)}; CPU {min(cpu) / n * 1e3:.1f} ms), "
          f"tuning {tuning * 1e3:.1f} ms of it")
    print(f"replay_windows, 1 h two-actuator recording ({WINDOWS_PER_HOUR} windows): "
          f"{per_window * WINDOWS_PER_HOUR:6.1f} s, against {RECORDED_S_PER_WINDOW * WINDOWS_PER_HOUR:.0f} s "
          f"recorded before compilation   ×{RECORDED_S_PER_WINDOW / per_window:5.0f} "
          f"(target ≤ 20 ms per window: {'met' if per_window <= 0.020 else 'NOT met'})")


def paper_table() -> None:
    cases = [(f"simplified {n}", SIMPLIFIED[n], ModelPlant(SIMPLIFIED[n])) for n in ("inlet", "exhaust")]
    for oil in (90.0, 25.0):
        for n in ("inlet", "exhaust"):
            cases.append((f"physics {oil:.0f}°C {n}", physics_model(PHASERS[n], oil), PhysicsPlant(PHASERS[n], oil)))
    print()
    print("| plant | controller | ω_c rad/s | GM dB (Padé) | PM ° (Padé) | OS 10° % (+/−) | t_s 10° s (+/−) "
          "| OS 40° % (+/−) | t_s 40° s (+/−) | t_±1° 40° s (+/−) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, model, plant in cases:
        for kind in ("pid", "nli_pid"):
            d = tune(kind, model)
            m = {r.step_deg: r.metrics for r in replay_steps(d.build, plant, duty0=model.f.u0)}

            def pair(attr, size, fmt, m=m):
                return f"{format(getattr(m[size], attr), fmt)}/{format(getattr(m[-size], attr), fmt)}"

            print(f"| {label} | {kind} | {d.margins.wgc_rad_s:.1f} | {d.margins.gm_db:.1f} ({d.margins_pade.gm_db:.1f}) "
                  f"| {d.margins.pm_deg:.1f} ({d.margins_pade.pm_deg:.1f}) | {pair('overshoot_pct', 10.0, '.1f')} "
                  f"| {pair('settling_s', 10.0, '.2f')} | {pair('overshoot_pct', 40.0, '.1f')} "
                  f"| {pair('settling_s', 40.0, '.2f')} | {pair('settling_1deg_s', 40.0, '.2f')} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", action="store_true", help="also print the paper-style comparison table")
    args = ap.parse_args()
    bench_margins()
    bench_tuning()
    bench_replays()
    bench_closed_loop()
    bench_windows()
    if args.table:
        paper_table()


if __name__ == "__main__":
    main()
