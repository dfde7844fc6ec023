"""Controller design and replays: how long each step takes, and the paper's comparison table.

Prints, each against a baseline run in the same process:

- margins of one loop (exact delay, Padé, sampled) against python-control's ``stability_margins``
  on the same loop with the Padé delay;
- tuning one model (PID, NLI-PID) against one margins evaluation;
- step replays (simulated seconds per wall second) of the PID and the NLI-PID on an identified
  model and on the physical simulator, against the bench's own PI in the same loop;
- the closed-loop validation of a 100 s window.

With ``--table``: the paper-style comparison (both controllers, 10° and 40° steps averaged over
4 applications per direction, margins and crossovers) on the simplified-model truth and on the
physical simulator hot (90 °C) and cold (25 °C), the controllers tuned on the simulator's own
simplified model (:func:`vctlog.control.truth_model.physics_model`).
"""

from __future__ import annotations

import argparse
import time

import control
import numpy as np
import polars as pl

from vctlog.control.margins import loop_margins
from vctlog.control.pid import PIDGains
from vctlog.control.replay import ModelPlant, PhysicsPlant, ReplaySettings, closed_loop_fit, replay_steps
from vctlog.control.truth_model import physics_model
from vctlog.control.tuning import tune
from vctlog.model import LinearisedPlant
from vctlog.sim import PHASERS, SIMPLIFIED, SimConfig, simulate
from vctlog.sim.bench import BenchPI

PAPER_PID = PIDGains(0.0161, 0.0385, 4.47e-4, 93.49, 4.5)
PAPER_PLANT = LinearisedPlant(1072.0190429647828, 0.02498089375360249, 0.05)


def best_of(fn, repeats: int = 5) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_margins() -> None:
    s = control.tf("s")
    g = PAPER_PID
    num, den = control.pade(PAPER_PLANT.td_s, 1)
    loop = (g.kp + g.ki / s + g.kd * s / (s / g.tau + 1)) * PAPER_PLANT.gain / (s * (PAPER_PLANT.M * s + 1)) \
        * control.tf(num, den)
    base = best_of(lambda: control.stability_margins(loop), 20)
    print(f"margins, python-control (Padé TF)   {base * 1e3:7.2f} ms")
    for form in ("exact", "pade", "sampled"):
        t = best_of(lambda: loop_margins(g, PAPER_PLANT, form), 20)
        print(f"margins, vctlog {form:8s}            {t * 1e3:7.2f} ms   ×{t / base:5.2f}")


def bench_tuning() -> None:
    model = SIMPLIFIED["inlet"]
    one = best_of(lambda: loop_margins(PAPER_PID, model.linearise(0.65), "exact"), 20)
    for kind in ("pid", "nli_pid"):
        t = best_of(lambda: tune(kind, model), 5)
        print(f"tune {kind:7s} (simplified inlet)     {t * 1e3:7.1f} ms   = {t / one:5.1f} margins evaluations")


def bench_replays() -> None:
    settings = ReplaySettings(steps_deg=(40.0,), applications=2)
    sim_s = settings.lead_s + 2 * settings.applications * settings.hold_s
    model = SIMPLIFIED["inlet"]
    for plant in (ModelPlant(model), PhysicsPlant(PHASERS["inlet"], 90.0)):
        base = best_of(lambda: replay_steps(BenchPI, plant, duty0=model.f.u0, settings=settings), 2)
        print(f"replay on {plant.kind:7s}: bench PI  {sim_s / base:7.1f} simulated s per s")
        for kind in ("pid", "nli_pid"):
            d = tune(kind, model)
            t = best_of(lambda: replay_steps(d.build, plant, duty0=model.f.u0, settings=settings), 2)
            print(f"replay on {plant.kind:7s}: {kind:8s}  {sim_s / t:7.1f} simulated s per s   ×{t / base:5.2f}")


def bench_closed_loop() -> None:
    sim = simulate(SimConfig(plant="simplified", duration_s=100.0, seed=2, actuators=("inlet",)))
    ctrl, truth = sim.recording.ctrl, sim.truth.frame
    frame = pl.DataFrame({"t_s": ctrl["time_s"], "position_deg": truth["inlet_position_deg"],
                          "reference_deg": ctrl["ivo_ref_deg"], "duty": ctrl["ivo_duty"], "valid": True})
    t = best_of(lambda: closed_loop_fit(SIMPLIFIED["inlet"], frame), 2)
    fit = closed_loop_fit(SIMPLIFIED["inlet"], frame).fit_pct
    print(f"closed-loop validation, 100 s window  {t:7.2f} s   (fit {fit:.1f} %)")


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

            def pair(attr, size, fmt):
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
    if args.table:
        paper_table()


if __name__ == "__main__":
    main()
