# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Identify one recording: the nonlinear model against the linear one
#
# A bench recording holds, for each cam-timing actuator, the crank-angle readings of its
# position, the controller's reference and the duty it applied. vctlog estimates the
# position and velocity on the controller's 10 ms ticks (a Kalman filter), then fits the
# simplified model on sliding windows: a static map `f` from duty to velocity (two
# quadratic branches around the null duty `u0`, saturating at `u_lo`/`u_hi`), a time
# constant `M` and a transport delay `td`.
#
# This walkthrough reads one of the bundled recordings (`fixtures/steps_hot_a.mf4`, a
# simulated 100 s step test with hot oil), identifies it and compares the nonlinear map with
# the linear model fitted on the same data, and with what the simulator knows.

# %%
import json
from pathlib import Path

import numpy as np
import polars as pl

import vctlog
from vctlog.sim.truth import model_step_fit

try:
    HERE = Path(__file__).resolve().parent
except NameError:  # in Jupyter: the notebook's folder
    HERE = Path.cwd()
FIXTURE = HERE.parent / "fixtures" / "steps_hot_a.mf4"

# %% [markdown]
# ## Read and identify
# `identify_recording` estimates the channels and fits every window (100 s windows, 80 %
# fitting the model and 20 % validating it). Settings are keyword arguments or an
# `IdentifySettings`.

# %%
recording = vctlog.read_recording(FIXTURE)
ident = vctlog.identify_recording(recording)
print(recording.meta.stem, recording.actuators, f"{recording.duration_s:.0f} s")

# %% [markdown]
# ## Nonlinear against linear
# The fits table carries both validation fits (NRMSE, %): the model with the identified
# nonlinear map, and the model whose map is a straight line through the null duty.

# %%
comparison = ident.fits.select(
    "actuator", "t_start_s", "u0", "M", "td_s", "fit_valid_pct", "fit_valid_linear_pct"
)
print(comparison)

# %% [markdown]
# ## Against the simulator's truth
# The recording's `.truth.json` holds the null duty over time and the true static map at a
# few oil temperatures. The identified map is compared with it over the duties the test
# applied. The truth's delay and time constant are a first-order-plus-dead-time fit to the
# physics' velocity step response; the identified model's step response is fitted the same way
# (`model_step_fit`), so the two compare like for like, and so does their sum, the response's
# mean lag. (On 10 ms samples the split between delay and time constant is the less certain.)

# %%
truth = json.loads(FIXTURE.with_suffix(".truth.json").read_text())


def map_error_pct(model: vctlog.ActuatorModel, actuator: str, oil_temp_c: float) -> float:
    """RMS of identified − true map over the applied duty range, % of the true map's range."""
    t = truth["actuators"][actuator]["static_map"]
    true_rows = np.asarray(t["velocity_deg_s"])
    true_map = [np.interp(oil_temp_c, t["oil_temp_c"], col) for col in true_rows.T]
    duty = ident.channels.actuators[actuator]["duty"].to_numpy()
    lo, hi = np.quantile(duty, [0.01, 0.99])
    grid = np.linspace(lo, hi, 400)
    ft = np.interp(grid, t["duty"], true_map)
    return float(100.0 * np.sqrt(np.mean((model.f(grid) - ft) ** 2)) / (ft.max() - ft.min()))


results = {}
for row in ident.fits.iter_rows(named=True):
    actuator = row["actuator"]
    model = ident.model(actuator, row["t_start_s"])
    null = truth["actuators"][actuator]["null_duty"]
    step = model_step_fit(model)
    results[actuator] = {
        "u0": model.f.u0,
        "true_null_duty": float(np.mean(null["duty"])),
        "td_s": model.td_s,
        "M_s": model.M,
        "lag_s": step.delay_s + step.tau_s,
        "true_lag_s": (truth["actuators"][actuator]["effective_delay_s"]
                       + truth["actuators"][actuator]["time_constant_s"]),
        "map_error_pct": map_error_pct(model, actuator, row["oil_temp_c"]),
        "fit_valid_pct": row["fit_valid_pct"],
        "fit_valid_linear_pct": row["fit_valid_linear_pct"],
    }
print(pl.DataFrame([{"actuator": a, **r} for a, r in results.items()]))

# %% [markdown]
# The nonlinear map follows the truth within a few percent of its range and validates
# markedly better than the linear model: the phaser's velocity is not proportional to the
# duty's distance from the null.
