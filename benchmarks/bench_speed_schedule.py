"""Would a speed-scheduled map earn its keep? Accuracy of map (7) with and without a speed term.

The phaser's valve flow follows the oil pressure, which rises with engine speed: over a
1000 → 3000 rpm sweep the gains about double, so one map (7) cannot describe a window that spans
it (the identifier reports such windows ``unidentifiable``). A map scheduled on speed,
``f(u, n) = f0(u) + x·f1(u)`` with ``x = (n − n̄)/n̄`` and ``f0``, ``f1`` both of (7)'s shape around
the same null, stays linear in its coefficients. On one 100 s sweep window of the physical
phaser per actuator, both maps are fitted by least squares on the Kalman velocity over the first
80 %, at the identified window's own null, delay and time constant, and scored on the last 20 %
(the fastest part of the sweep: the schedule is extrapolated there) against the measured and
the true velocity. The baseline, in the same process, is the plain map fitted the same way.

    PYTHONPATH=. python benchmarks/bench_speed_schedule.py [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from vctlog.identify import IdentifySettings, identify_windows
from vctlog.identify.scores import nrmse_fit_pct
from vctlog.ingest import channel_frames
from vctlog.model import ActuatorModel, StaticMap, velocity_recursion
from vctlog.sim import PHASERS, SimConfig, simulate

SWEEP_RPM = (1000.0, 3000.0)


def _model(row: dict) -> ActuatorModel:
    f = StaticMap(*(row[k] for k in ("u0", "a1", "a2", "b1", "b2", "u_lo", "u_hi")))
    return ActuatorModel(f, row["M"], round(row["td_s"] / 0.01))


def scores(seed: int, actuator: str) -> dict[str, float]:
    sim = simulate(SimConfig(plant="physics", seed=seed, rpm=SWEEP_RPM))
    channels = channel_frames(sim.recording)
    table = identify_windows(channels.actuators[actuator], channels.engine, recording="sweep", engine_id=None,
                             actuator=actuator, crank=channels.crank,
                             settings=IdentifySettings(max_speed_ratio=None))
    model = _model(table.row(0, named=True))
    frame = channels.actuators[actuator]
    duty, measured = frame["duty"].to_numpy(), frame["velocity_deg_s"].to_numpy()
    rpm = channels.engine["engine_speed_rpm"].fill_null(np.nan).to_numpy()
    rpm = np.where(np.isfinite(rpm), rpm, np.nanmean(rpm))
    true_v = sim.truth.frame[f"{actuator}_velocity_deg_s"].to_numpy()
    true_y = sim.truth.frame[f"{actuator}_position_deg"].to_numpy()
    travel = PHASERS[actuator].travel_deg
    free = (true_y > 1e-6) & (true_y < travel - 1e-6) & np.isfinite(measured) & np.isfinite(duty)
    reset = free & ~np.concatenate(([False], free[:-1]))
    n = len(duty)
    train = free & (np.arange(n) < round(0.8 * n))
    valid = free & (np.arange(n) >= round(0.8 * n))
    x = model.delayed((rpm - rpm.mean()) / rpm.mean())
    columns = []
    for j in range(4):
        unit = np.eye(4)[j]
        basis = replace(model.f, a1=unit[0], a2=unit[1], b1=unit[2], b2=unit[3])
        fx = np.asarray(basis(model.delayed(duty)), dtype=float)
        columns += [velocity_recursion(fx, model.pole, reset, np.zeros(n)),
                    velocity_recursion(fx * x, model.pole, reset, np.zeros(n))]
    X = np.column_stack(columns)
    out = {}
    for name, keep in (("plain", [0, 2, 4, 6]), ("scheduled", list(range(8)))):
        coef, *_ = np.linalg.lstsq(X[train][:, keep], measured[train], rcond=None)
        predicted = X[:, keep] @ coef
        out[f"{name}_valid"] = nrmse_fit_pct(measured[valid], predicted[valid])
        out[f"{name}_truth"] = nrmse_fit_pct(true_v[valid], predicted[valid])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    print(f"{'seed':>4} {'actuator':8s} {'plain valid':>11} {'sched valid':>11} {'plain truth':>11}"
          f" {'sched truth':>11} {'gain (points)':>13}")
    gains = []
    for seed in args.seeds:
        for actuator in ("inlet", "exhaust"):
            s = scores(seed, actuator)
            gains.append(s["scheduled_truth"] - s["plain_truth"])
            print(f"{seed:4d} {actuator:8s} {s['plain_valid']:10.1f}% {s['scheduled_valid']:10.1f}%"
                  f" {s['plain_truth']:10.1f}% {s['scheduled_truth']:10.1f}% {gains[-1]:+13.1f}")
    print(f"truth fit gained by the schedule: {min(gains):+.1f} … {max(gains):+.1f} points")


if __name__ == "__main__":
    main()
