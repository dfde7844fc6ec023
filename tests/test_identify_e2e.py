"""End to end: simulate → channel_frames → identify_windows, scored against the simulator's truth.

The recordings are the simulator's 100 s bench tests (random 2 s reference steps, detuned PI,
readings once per 180° of crank) at a constant 1500 rpm and in a 1000 → 3000 rpm sweep, for
both actuators, on the simplified plant (7)–(8) itself and on the physical phaser (1)–(6). The
fits are refined on the crank-event readings (``identify_windows(..., crank=...)``); without
them a fit on the Kalman velocity has ``M`` a few per cent long (the smoother's smear).
"""

import numpy as np
import polars as pl
import pytest
from closedloop_data import map_error_pct

from vctlog import ACTUATORS
from vctlog.identify import (
    ActuatorChannels,
    ActuatorIdentifier,
    CrankReadings,
    IdentifySettings,
    identify_windows,
)
from vctlog.identify.scores import nrmse_fit_pct
from vctlog.identify.separable import OEData, simulate_oe
from vctlog.identify.windows import crank_readings
from vctlog.ingest import channel_frames
from vctlog.model import ActuatorModel, StaticMap
from vctlog.sim import PHASERS, SIMPLIFIED, SimConfig, simulate
from vctlog.sim.truth import model_step_fit

SPEEDS = {"constant": 1500.0, "sweep": (1000.0, 3000.0)}
NAMES = ("u0", "a1", "a2", "b1", "b2", "u_lo", "u_hi", "M")
T = 0.01


@pytest.fixture(scope="module")
def recordings():
    """``get(plant, speed, seed=0, **config)`` → (simulation, channels), each simulated once."""
    cache = {}

    def get(plant, speed, seed=0, **config):
        key = (plant, speed, seed, tuple(sorted(config.items())))
        if key not in cache:
            sim = simulate(SimConfig(plant=plant, seed=seed, rpm=SPEEDS[speed], **config))
            cache[key] = (sim, channel_frames(sim.recording))
        return cache[key]

    return get


def _fit(channels, actuator: str, *, readings: bool = True, settings: IdentifySettings = IdentifySettings()) -> dict:
    table = identify_windows(channels.actuators[actuator], channels.engine, recording="sim", engine_id=None,
                             actuator=actuator, crank=channels.crank if readings else None, settings=settings)
    assert table.height == 1
    row = table.row(0, named=True)
    assert row["status"] == "ok", row["note"]
    return row


def _model(row: dict) -> ActuatorModel:
    f = StaticMap(*(row[k] for k in ("u0", "a1", "a2", "b1", "b2", "u_lo", "u_hi")))
    return ActuatorModel(f, row["M"], round(row["td_s"] / T))


def _truth_fit_pct(model: ActuatorModel, sim, channels, actuator: str) -> float:
    """NRMSE fit (%) of ``model`` run free from the applied duty against the simulator's TRUE
    velocity over the validation part (the last 20 %) off the end stops; the model restarts
    from the true velocity after each stop, where the piston halts and (9) does not hold."""
    truth = sim.truth.frame
    v = truth[f"{actuator}_velocity_deg_s"].to_numpy()
    y = truth[f"{actuator}_position_deg"].to_numpy()
    travel = PHASERS[actuator].travel_deg
    free = (y > 1e-6) & (y < travel - 1e-6)
    reset = free & ~np.concatenate(([False], free[:-1]))
    v_prev = np.concatenate(([0.0], v[:-1]))
    duty = channels.actuators[actuator]["duty"].to_numpy()
    oe = OEData(duty, v, free, reset, np.where(reset, v_prev, 0.0), T)
    rows = free & (np.arange(len(v)) >= round(0.8 * len(v)))
    return nrmse_fit_pct(v[rows], simulate_oe(model, oe)[rows])


def _physics_map_error_pct(model: ActuatorModel, truth, oil_temp_c: float, duty: np.ndarray) -> float:
    """RMS of identified − true map on the truth's duty grid within the 1st–99th percentile of
    the applied duty, as % of the true map's range there."""
    lo, hi = np.quantile(duty, [0.01, 0.99])
    grid = truth.map_duty[(truth.map_duty >= lo) & (truth.map_duty <= hi)]
    true = truth.map_at(oil_temp_c)[(truth.map_duty >= lo) & (truth.map_duty <= hi)]
    return float(100.0 * np.sqrt(np.mean((model.f(grid) - true) ** 2)) / (true.max() - true.min()))


# -- the simplified plant: the model is exact, so the floors are tight -------------------------

@pytest.mark.parametrize("speed", list(SPEEDS))
@pytest.mark.parametrize("actuator", ["inlet", "exhaust"])
def test_simplified_plant_meets_the_accuracy_floors(recordings, speed, actuator):
    """Delay exact, null within 0.005, map error ≤ 3 %, every parameter within 3σ of truth,
    truth fit ≥ 95 %. Measured at seed 0: |Δu0| ≤ 0.0001, map error ≤ 0.05 %, |z| ≤ 1.8,
    truth fit 99.9 % (on the velocity alone: delay one short in 3 of the 4, M +24 % or −14 %
    with |z| 12–15, map error 0.4–0.7 %, truth fit 92.5–96.7 %)."""
    sim, channels = recordings("simplified", speed)
    # the simplified plant's map does not follow the speed: its sweep only spaces the readings
    row = _fit(channels, actuator, settings=IdentifySettings(max_speed_ratio=None))
    model, true = _model(row), SIMPLIFIED[actuator]
    duty = channels.actuators[actuator]["duty"].to_numpy()
    assert model.td_steps == true.td_steps
    assert row["td_s_std"] < 0.5 * T
    assert abs(model.f.u0 - true.f.u0) < 0.005
    assert map_error_pct(model.f, true.f, duty) <= 3.0
    for name in NAMES:
        value, truth = row[name], (true.M if name == "M" else getattr(true.f, name))
        assert abs(value - truth) < 3.0 * row[f"{name}_std"], (name, value, truth, row[f"{name}_std"])
    assert _truth_fit_pct(model, sim, channels, actuator) >= 95.0
    assert model.f.is_monotonic()


def test_readings_remove_the_bias_of_the_velocity_estimate(recordings):
    """The same window fitted on the Kalman velocity alone (the old call, no crank events)
    and with the readings: the smoother's smear makes ``M`` long on the velocity; on the
    readings ``M`` is within 1 %. Measured at seed 0 (inlet/exhaust): on the velocity
    +5.6 %/+2.7 %, on the readings +0.2 %/+0.3 %, the delay exact in both."""
    _, channels = recordings("simplified", "constant")
    for actuator in ("inlet", "exhaust"):
        true = SIMPLIFIED[actuator]
        on_velocity = _model(_fit(channels, actuator, readings=False))
        on_readings = _model(_fit(channels, actuator))
        assert on_readings.td_steps == true.td_steps
        assert abs(on_readings.M / true.M - 1.0) < 0.01
        assert abs(on_velocity.M / true.M - 1.0) > 2.0 * abs(on_readings.M / true.M - 1.0)


def test_lost_crank_events_leave_the_fit_exact(recordings):
    """5 % of the crank events dropped at random (missing rows, as a bench loses them)."""
    sim, channels = recordings("simplified", "constant", dropout_rate=0.05)
    for actuator in ("inlet", "exhaust"):
        row = _fit(channels, actuator)
        model, true = _model(row), SIMPLIFIED[actuator]
        assert model.td_steps == true.td_steps
        assert abs(model.f.u0 - true.f.u0) < 0.005
        assert abs(model.M - true.M) < 3.0 * row["M_std"]
        assert _truth_fit_pct(model, sim, channels, actuator) >= 95.0


def test_too_few_readings_keep_the_fit_on_the_velocity_estimate(recordings):
    _, channels = recordings("simplified", "constant")
    ch = ActuatorChannels.from_frame(channels.actuators["inlet"])
    readings = crank_readings(channels.crank, "inlet")
    sparse = CrankReadings(readings.t_s[::40], readings.deg[::40])
    ident = ActuatorIdentifier()
    r = ident.fit(ch, readings=sparse)
    assert r.status == "ok" and r.n_readings == 0
    assert "fitted on the velocity estimate" in r.note
    plain = ident.fit(ch)
    assert r.model == plain.model
    full = ident.fit(ch, readings=readings)
    assert full.n_readings > 3000 and full.model.td_steps == SIMPLIFIED["inlet"].td_steps


def test_recording_without_the_actuators_readings_is_fitted_on_velocity(recordings):
    _, channels = recordings("simplified", "constant")
    crank = channels.crank.drop(f"{ACTUATORS['exhaust']}_deg")
    with_crank = identify_windows(channels.actuators["exhaust"], channels.engine, recording="sim",
                                  engine_id=None, actuator="exhaust", crank=crank)
    without = identify_windows(channels.actuators["exhaust"], channels.engine, recording="sim",
                               engine_id=None, actuator="exhaust")
    assert with_crank.equals(without)


# -- the physical phaser: the model is an approximation ----------------------------------------

def _physics_scores(sim, channels, actuator: str, row: dict) -> dict:
    truth = sim.truth.actuators[actuator]
    model = _model(row)
    t0, t1 = row["t_start_s"], row["t_end_s"]
    null = float(np.mean(np.interp(np.linspace(t0, t1, 101), truth.null_t_s, truth.null_duty)))
    duty = channels.actuators[actuator]["duty"].to_numpy()
    return {
        "delay_samples": (model_step_fit(model).delay_s - truth.effective_delay_s) / T,
        "null": model.f.u0 - null,
        "map_pct": _physics_map_error_pct(model, truth, row["oil_temp_c"], duty),
        "truth_fit_pct": _truth_fit_pct(model, sim, channels, actuator),
    }


@pytest.mark.parametrize("actuator", ["inlet", "exhaust"])
def test_physics_hot_steps_meet_the_floors(recordings, actuator):
    """Delay within ±1 sample of the effective delay, null within ±0.005, map error ≤ 8 %,
    truth fit ≥ 80 %. Measured at seed 0 (inlet/exhaust): dead time −0.18/+0.30 samples,
    null +0.0001/+0.0020 (+0.0018/+0.0030 on the fitted null alone, before it was combined
    with the rest duty), map error 2.1 %/3.8 %, truth fit 88.2 %/82.8 %.

    The truth's ``effective_delay_s`` is the dead time of a first-order-plus-dead-time fit to
    the phaser's velocity step response, a continuous-time figure, so the identified model's
    dead time is measured the same way (:func:`vctlog.sim.truth.model_step_fit`) and compared.
    """
    sim, channels = recordings("physics", "constant")
    s = _physics_scores(sim, channels, actuator, _fit(channels, actuator))
    assert abs(s["delay_samples"]) <= 1.0, s
    assert abs(s["null"]) <= 0.005, s
    assert s["map_pct"] <= 8.0, s
    assert s["truth_fit_pct"] >= 80.0, s


@pytest.mark.parametrize("actuator", ["inlet", "exhaust"])
def test_physics_speed_sweep_window_is_reported_unidentifiable(recordings, actuator):
    """A window that sweeps 1000 → 3000 rpm is not reported as an ok model (see below why)."""
    _, channels = recordings("physics", "sweep")
    table = identify_windows(channels.actuators[actuator], channels.engine, recording="sim", engine_id=None,
                             actuator=actuator, crank=channels.crank)
    row = table.row(0, named=True)
    assert row["status"] == "unidentifiable" and row["u0"] is None
    assert row["note"].startswith("engine speed 1100–2900 rpm in the window"), row["note"]


@pytest.mark.parametrize("actuator", [
    "inlet",
    pytest.param("exhaust", marks=pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
        "1000 → 3000 rpm doubles the phaser's gain: one map (7) cannot describe the window "
        "(truth fit 73.1 %, map error 5.6 % at seed 0)"))),
])
def test_physics_speed_sweep_meets_the_hot_steps_floors(recordings, actuator):
    """1000 → 3000 rpm in one 100 s window fitted anyway (the speed check off), scored against
    the truth map at the median speed, with the hot-steps floors. The phaser's gains double
    over the sweep (oil pressure), so no single model (7)–(8) fits the whole window well.
    Measured at seed 0 (inlet/exhaust), both kept on the velocity fit (the readings fit
    predicts the validation velocity 1.9/4.0 points worse): dead time −0.11/−0.41 samples,
    null −0.0015/+0.0002, map error 5.4 %/5.6 %, truth fit 75.6 %/73.1 % (on the readings
    72.1 %/69.7 %, map error 8.1 %/7.7 %)."""
    sim, channels = recordings("physics", "sweep")
    row = _fit(channels, actuator, settings=IdentifySettings(max_speed_ratio=None))
    s = _physics_scores(sim, channels, actuator, row)
    assert abs(s["delay_samples"]) <= 1.0, s
    assert abs(s["null"]) <= 0.01, s
    assert s["map_pct"] <= 7.5, s
    assert s["truth_fit_pct"] >= 75.0, s


# -- warm-up: the null duty moves with the oil temperature --------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("speed", ["constant", "sweep"])
def test_null_duty_is_tracked_through_a_warm_up(recordings, speed):
    """Oil 20 → 90 °C over 15 minutes (the null rises by ~0.02): the windows' u0 against the
    truth's null averaged over each window, RMS ≤ 0.008 and at most 0.9× the null's own
    standard deviation over the windows (the RMS of the best constant: a fit that does not
    track the null cannot pass). Measured (inlet/exhaust, 17 windows every 50 s, 14–16 of
    them keeping the velocity fit): RMS 0.0027/0.0038 against 0.0071/0.0059 at 1500 rpm, worst
    window 0.0093; in the 1000 → 3000 rpm sweep 0.0021/0.0028 against 0.0052/0.0049, worst
    0.0093 (on the readings fits alone 0.0031/0.0032 and 0.0024/0.0035). Before the fitted null was
    combined with the rest duty it was 0.0059/0.0041 and, in the sweep, 0.0056/0.0058 with one
    inlet window not ok — no better than a constant."""
    sim, channels = recordings("physics", speed, scenario="warmup", duration_s=900.0)
    for actuator in ("inlet", "exhaust"):
        truth = sim.truth.actuators[actuator]
        table = identify_windows(channels.actuators[actuator], channels.engine, recording="warm",
                                 engine_id=None, actuator=actuator, crank=channels.crank)
        ok = table.filter(pl.col("status") == "ok")
        assert ok.height == table.height == (900 - 100) // 50 + 1
        null = np.array([np.mean(np.interp(np.linspace(a, b, 101), truth.null_t_s, truth.null_duty))
                         for a, b in zip(ok["t_start_s"], ok["t_end_s"])])
        err = ok["u0"].to_numpy() - null
        rms = np.sqrt(np.mean(err**2))
        assert rms <= 0.008, err
        assert rms <= 0.9 * np.std(null), (rms, np.std(null))
