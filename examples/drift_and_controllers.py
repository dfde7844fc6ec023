# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Drift across a warm-up, and both controllers designed on the model
#
# As the oil warms, its viscosity falls and the phaser's null duty and speed change: a model
# identified cold no longer describes the hot actuator. This walkthrough simulates a short
# warm-up (oil 20 → 90 °C over 4 minutes, the inlet actuator only), identifies it on sliding
# windows, follows the null duty against the simulator's truth and the drift chart's alarms,
# and designs the linear PID and the NLI-PID (a PID on the inverted static map) on the cold
# and on the hot model.

# %%
import numpy as np
import polars as pl

import vctlog

sim = vctlog.simulate(scenario="warmup", duration_s=240.0, seed=4, actuators=("inlet",))
truth = sim.truth.to_json()["actuators"]["inlet"]

# %% [markdown]
# ## Identify on sliding windows
# 40 s windows every 20 s. The fits table carries the drift chart: each window is compared
# with the recording's first windows and `drift_alarm` is raised where a parameter moved
# beyond its control limits.

# %%
ident = vctlog.identify_recording(sim.recording, window_s=40.0, hop_s=20.0)
windows = ident.fits.select("t_start_s", "t_end_s", "oil_temp_c", "status", "u0", "M", "td_s",
                            "fit_valid_pct", "drift_alarm", "drift_params")
print(windows)

# %% [markdown]
# ## The null duty against the truth
# The simulator logs the true null duty every 10 s; its mean over each window is what the
# window's `u0` estimates.

# %%
null_t, null_duty = np.asarray(truth["null_duty"]["t_s"]), np.asarray(truth["null_duty"]["duty"])
true_u0 = [float(np.mean(np.interp(np.linspace(t0, t1, 101), null_t, null_duty)))
           for t0, t1 in zip(ident.fits["t_start_s"], ident.fits["t_end_s"])]
null_track = ident.fits.select("t_start_s", "oil_temp_c", "u0").with_columns(
    true_u0=pl.Series(true_u0), error=pl.col("u0") - pl.Series(true_u0))
print(null_track)

# %% [markdown]
# ## Both controllers on the cold and on the hot model
# `design_controllers` tunes each controller to the fastest gains that keep the gain and
# phase margins of `TuningSettings` with the loop's whole delay; `step_responses` replays a
# design's ±10° and ±40° step tests on its model, crank-sampled as on the bench.

# %%
starts = sorted(t for _, t in ident.models)
cold, hot = ident.model("inlet", starts[0]), ident.model("inlet", starts[-1])
designs = {"cold": vctlog.design_controllers(cold), "hot": vctlog.design_controllers(hot)}
steps = {}
rows = []
for when, by_controller in designs.items():
    for controller, design in by_controller.items():
        responses = vctlog.step_responses(design)
        steps[(when, controller)] = responses
        for r in responses:
            rows.append({"model": when, "controller": controller, "step_deg": r.step_deg,
                         "kp": design.gains.kp, "gm_db": design.margins.gm_db,
                         "pm_deg": design.margins.pm_deg, "rise_s": r.metrics.rise_s,
                         "settling_s": r.metrics.settling_s,
                         "overshoot_pct": r.metrics.overshoot_pct})
print(pl.DataFrame(rows))

# %% [markdown]
# The NLI-PID inverts the identified map, so one design holds over both branches of it: it
# ends every step within a fraction of a degree. The linear PID is designed at one operating
# duty; on the cold model it is still more than a degree short of the −40° step when the
# next step comes. Re-identifying as the oil warms keeps both designs on the actuator the
# engine has now.
