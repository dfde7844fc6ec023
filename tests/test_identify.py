"""Closed-loop identification of the simplified model, scored against known truth.

Data come from tests/closedloop_data.py: the plant is exactly the simplified model
(u0 = 0.47, a1 = 250, a2 = 900, b1 = 220, b2 = −700, limits 0.15/0.85, M = 40 ms, td = 4
samples) in a loop with a detuned PI, random 2 s steps over a 0–60° travel with end stops,
and velocity noise like a Kalman estimate's (3 deg/s white + 8 deg/s AR(1) at pole 0.8).
"""

import dataclasses

import numpy as np
import polars as pl
import pytest
from closedloop_data import (
    TRUE_MAP,
    TRUE_MODEL,
    Drift,
    Loop,
    Noise,
    closed_loop,
    map_error_pct,
    truth_fit_pct,
)

from vctlog.errors import UsageError
from vctlog.identify import (
    FITS_SCHEMA,
    ActuatorChannels,
    ActuatorIdentifier,
    CrankReadings,
    IdentifySettings,
    detect_drift,
    identify_windows,
)
from vctlog.identify import estimator as estimator_module
from vctlog.identify import excitation as excitation_module
from vctlog.identify import readings as readings_module
from vctlog.identify import separable as separable_module
from vctlog.identify.delay import estimate_delay
from vctlog.identify.drift import window_overlaps
from vctlog.identify.errors import FitFailed
from vctlog.identify.readings import ReadingProblem, reading_residual
from vctlog.identify.separable import QUADRATIC, OEProblem, branch_design_columns, map_constants, map_terms
from vctlog.identify.uncertainty import ParameterCovariance, sandwich_covariance
from vctlog.model import ActuatorModel, StaticMap

NAMES = ("u0", "a1", "a2", "b1", "b2", "u_lo", "u_hi", "M")


def _frame_with(frame: pl.DataFrame, **columns) -> pl.DataFrame:
    return frame.with_columns(**{k: pl.Series(k, v) for k, v in columns.items()})


def _value(model: ActuatorModel, name: str) -> float:
    return model.M if name == "M" else getattr(model.f, name)


@pytest.fixture(scope="module")
def runs():
    """Three 100 s closed-loop windows and their direct fits."""
    out = []
    for seed in (0, 1, 2):
        data = closed_loop(100.0, seed)
        out.append((data, ActuatorIdentifier().fit(data.frame)))
    return out


# -- delay -----------------------------------------------------------------------------------

def test_impulse_response_delay_estimate_finds_the_transport_delay(runs):
    """The duty of a reference step's tick first drives the velocity 1 + td ticks later."""
    for data, _ in runs:
        f = data.frame
        est = estimate_delay(f["reference_deg"].to_numpy(), f["velocity_deg_s"].to_numpy(),
                             ~f["at_stop"].to_numpy())
        assert est.steps == TRUE_MODEL.td_steps + 1
        assert np.all(np.abs(est.response[est.lags < est.steps]) <= est.noise_floor)


def test_delay_estimate_is_none_without_a_reference_step():
    n = 5000
    rng = np.random.default_rng(0)
    est = estimate_delay(np.full(n, 30.0), rng.standard_normal(n) * 10, np.ones(n, bool))
    assert est.steps is None


# -- accuracy against truth ------------------------------------------------------------------

def test_direct_fit_meets_the_accuracy_floors(runs):
    for data, r in runs:
        assert r.status == "ok", r.note
        m = r.model
        duty = data.frame["duty"].to_numpy()
        assert m.td_steps == TRUE_MODEL.td_steps
        assert abs(m.f.u0 - TRUE_MAP.u0) < 0.005
        assert map_error_pct(m.f, TRUE_MAP, duty) <= 3.0
        assert m.f.is_monotonic()
        for name in NAMES:
            z = (_value(m, name) - _value(TRUE_MODEL, name)) / r.std(name)
            assert abs(z) < 3.0, (name, z)
        assert truth_fit_pct(m, data, start=int(0.8 * len(duty))) >= 95.0
        assert m.b == 1.0 and r.method == "direct"
        assert 0 < r.std("td_s") < 0.01  # the delay profile pins td to well under a sample


def test_end_stops_are_found_without_the_at_stop_column(runs):
    data, _ = runs[0]
    r = ActuatorIdentifier().fit(data.frame.drop("at_stop"))
    assert r.status == "ok", r.note
    duty = data.frame["duty"].to_numpy()
    assert r.model.td_steps == 4 and abs(r.model.f.u0 - 0.47) < 0.005
    assert map_error_pct(r.model.f, TRUE_MAP, duty) <= 3.0
    for name in NAMES:
        assert abs(_value(r.model, name) - _value(TRUE_MODEL, name)) < 3 * r.std(name), name


def test_invalid_stretches_are_left_out_but_simulated_through(runs):
    data, r_all = runs[2]
    n = data.frame.height
    stop = data.frame["at_stop"].to_numpy()

    def clear(start, length):  # first stretch from ``start`` well away from the stops
        return next(i for i in range(start, n) if not stop[i - 10:i + length + 10].any())

    bad = np.zeros(n, dtype=bool)
    i = clear(2000, 300)
    bad[i:i + 300] = True  # 3 s of lost estimates in the identification part
    j = clear(8200, 100)
    bad[j:j + 100] = True  # 1 s in the validation part
    v = data.frame["velocity_deg_s"].to_numpy().copy()
    v[bad] = np.nan
    frame = _frame_with(data.frame, valid=~bad, velocity_deg_s=v)
    r = ActuatorIdentifier().fit(frame)
    assert r.status == "ok", r.note
    assert (r.n_train, r.n_valid) == (r_all.n_train - 300, r_all.n_valid - 100)
    assert r.model.td_steps == 4 and abs(r.model.f.u0 - 0.47) < 0.005
    assert map_error_pct(r.model.f, TRUE_MAP, data.frame["duty"].to_numpy()) <= 3.0
    assert np.isfinite(r.fit_valid_pct) and r.fit_valid_pct > 60.0


def test_nonlinear_model_validates_better_than_the_linear_one(runs):
    for _, r in runs:
        # paper §3: the linear model around the single equilibrium is a poor representation
        assert r.fit_valid_pct > r.fit_valid_linear_pct + 2.0, (r.fit_valid_pct, r.fit_valid_linear_pct)
        assert r.fit_train_pct > r.fit_train_linear_pct
        lin = r.linear_model.f
        assert lin.a1 == lin.b1 and lin.a2 == 0.0 and lin.b2 == 0.0


def test_fit_scores_and_position_drift_are_consistent(runs):
    data, r = runs[0]
    v = data.frame["velocity_deg_s"].to_numpy()
    # ~8.5 deg/s noise on a ~40 deg/s signal bounds the fit on measured velocity
    assert 60.0 < r.fit_train_pct < 90.0 and 60.0 < r.fit_valid_pct < 90.0
    assert r.n_train + r.n_valid <= len(v) and r.n_valid > 0.1 * len(v)
    assert abs(r.position_drift_deg) < 20.0  # the paper's drift: slow, small against the travel


def test_warm_start_converges_to_the_same_optimum(runs):
    data, r = runs[1]
    w = ActuatorIdentifier().fit(data.frame, warm_start=r.model)
    for name in NAMES:
        assert _value(w.model, name) == pytest.approx(_value(r.model, name), abs=0.05 * r.std(name))


@pytest.mark.slow
def test_sigma_calibration_over_many_windows():
    """Monte Carlo: standardised errors (θ − θ₀)/σ over 40 windows.

    Measured on this data: RMS z 1.1–1.5 per parameter (a2 and u_lo highest), |z| > 3 in
    ≤ 5 % of the windows; the HAC σ is somewhat optimistic (linearisation of the limits and
    curvatures), not grossly so.
    """
    zs = []
    for seed in range(40):
        r = ActuatorIdentifier().fit(closed_loop(100.0, 1000 + seed).frame)
        if r.status == "ok" and all(r.limits_identified):
            zs.append([(_value(r.model, n) - _value(TRUE_MODEL, n)) / r.std(n) for n in NAMES])
    z = np.array(zs)
    assert len(z) >= 25
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all(rms < 1.7), dict(zip(NAMES, rms.round(2)))
    assert np.all(np.mean(np.abs(z) > 3, axis=0) <= 0.1)


# -- the separable problem -------------------------------------------------------------------

def test_variable_projection_gradient_matches_finite_differences(runs):
    data, _ = runs[0]
    ident = ActuatorIdentifier()
    w = ident._window(ActuatorChannels.from_frame(data.frame))
    problem = OEProblem(w.data, 4, QUADRATIC)
    x = problem.pack(0.465, 0.05, 0.17, 0.83)
    _, g = problem.gauss_newton(x)
    h = 1e-6
    fd = [(problem.cost(x + h * e) - problem.cost(x - h * e)) / (4 * h) for e in np.eye(len(x))]
    assert g == pytest.approx(fd, rel=1e-5)


def test_flat_null_band_is_fitted_monotonic():
    """A valve with a dead band at the null (zero slope there): the fit keeps f monotonic."""
    flat = ActuatorModel(StaticMap(0.5, 0.0, 1500.0, 0.0, -1200.0, 0.18, 0.82), M=0.04, td_steps=4)
    data = closed_loop(100.0, 3, model=flat)
    r = ActuatorIdentifier().fit(data.frame)
    assert r.status == "ok", r.note
    assert r.model.f.is_monotonic()
    assert min(r.model.f.edge_slopes) >= 0.0
    assert abs(r.model.f.u0 - 0.5) < 0.01
    assert map_error_pct(r.model.f, flat.f, data.frame["duty"].to_numpy()) <= 3.0


# -- honest failure --------------------------------------------------------------------------

def test_rest_medians_are_numpys_median_of_each_rest():
    """The rests' medians come from one sort of all of them: each must be np.median of its
    own stretch, odd and even lengths alike, NaN where a stretch holds one."""
    rng = np.random.default_rng(5)
    u = np.round(0.47 + 0.01 * rng.standard_normal(400), 4)  # ties, as a quantised duty has
    u[333] = np.nan
    starts = np.array([0, 9, 40, 41, 100, 250, 330])
    ends = np.array([7, 21, 41, 60, 180, 251, 340])
    expected = [np.median(u[a:b]) for a, b in zip(starts, ends)]
    np.testing.assert_array_equal(excitation_module._stretch_medians(u, starts, ends), expected)


def test_window_without_excitation_is_unidentifiable():
    data = closed_loop(100.0, 4, loop=Loop(margin_deg=30.0, park_probability=0.0))  # reference held at 30°
    r = ActuatorIdentifier().fit(data.frame)
    assert r.status == "unidentifiable"
    assert "no excitation" in r.note
    assert r.model is None and r.parameters is None
    duty = data.frame["duty"].to_numpy()
    assert r.duty_range[0] >= duty.min() and r.duty_range[1] <= duty.max()


def test_window_stuck_at_an_end_stop_is_unidentifiable():
    data = closed_loop(100.0, 5, loop=Loop(park_probability=1.0))  # parked on the stop throughout
    r = ActuatorIdentifier().fit(data.frame)
    assert r.status == "unidentifiable"
    assert "end stop" in r.note


def test_duty_that_never_saturates_pins_the_limits_and_reports_the_rest():
    data = closed_loop(100.0, 6, loop=Loop(margin_deg=22.0, park_probability=0.0))  # steps ≤ 16°
    duty = data.frame["duty"].to_numpy()
    assert duty.max() < TRUE_MAP.u_hi and duty.min() > TRUE_MAP.u_lo
    r = ActuatorIdentifier().fit(data.frame)
    assert r.status == "ok", r.note
    assert r.limits_identified == (False, False)
    assert "not reached" in r.note
    assert np.isnan(r.std("u_lo")) and np.isnan(r.std("u_hi"))
    assert (r.model.f.u_lo, r.model.f.u_hi) == pytest.approx(r.duty_range)
    assert r.model.td_steps == 4 and abs(r.model.f.u0 - 0.47) < 0.005
    for name in ("u0", "a1", "b1", "M"):
        assert abs(_value(r.model, name) - _value(TRUE_MODEL, name)) < 3 * r.std(name), name


def test_rank_deficient_jacobian_is_a_fit_failure():
    J = np.column_stack((np.arange(50.0), 2.0 * np.arange(50.0)))  # two columns, one direction
    with pytest.raises(FitFailed, match="rank-deficient"):
        sandwich_covariance(J, np.ones(50), ("a1", "b1"), np.zeros(2), 5)


def test_numerical_failure_is_reported_as_failed(runs, monkeypatch):
    def singular(*args, **kwargs):
        raise FitFailed("Jacobian rank-deficient: u0 not all determined")

    monkeypatch.setattr(estimator_module, "parameter_covariance", singular)
    r = ActuatorIdentifier().fit(runs[0][0].frame)
    assert r.status == "failed" and "rank-deficient" in r.note and r.model is None


@pytest.mark.parametrize("module, name, message, note", [
    (separable_module, "_lm_step", "Matrix is singular to machine precision.", "singular"),
    (estimator_module, "estimate_delay", "Singular matrix", "window fit: Singular matrix"),
], ids=["inside the optimiser", "in the delay estimate"])
def test_singular_linear_algebra_is_a_fit_failure(runs, monkeypatch, module, name, message, note):
    def singular(*args, **kwargs):
        raise np.linalg.LinAlgError(message)

    monkeypatch.setattr(module, name, singular)
    r = ActuatorIdentifier().fit(runs[0][0].frame)
    assert r.status == "failed" and note in r.note and r.model is None


def test_an_error_that_is_not_numerical_propagates(runs, monkeypatch):
    """A defect (here a shape error inside the fit) must not vanish into a 'failed' row."""
    def broken(*args, **kwargs):
        raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")

    monkeypatch.setattr(estimator_module, "parameter_covariance", broken)
    with pytest.raises(ValueError, match="broadcast"):
        ActuatorIdentifier().fit(runs[0][0].frame)


# -- closed loop: direct vs projection -------------------------------------------------------

LINEAR_PLANT = ActuatorModel(StaticMap(0.47, 300.0, 0.0, 300.0, 0.0, 0.0, 1.0), M=0.04, td_steps=4)
FED_BACK = Noise(feedback=15.0, feedback_pole=0.97)
"""Coloured output noise in the readings the PI acts on: 15 deg/s AR(1) (pole 0.97) in the
velocity, its leaky integral in the position."""


def test_projection_removes_the_feedback_bias_of_the_direct_method_on_a_linear_loop():
    """The textbook case (Forssell & Ljung): linear plant, coloured noise fed back by the PI.

    Measured over these 8 windows: the direct OE fit's linear gain K is biased by −15 % (its
    quadratic model's M by +41 %); the projection method's K by +1 % (M +14 %).
    """
    loop = Loop(park_probability=0.0, travel_deg=1000.0, margin_deg=480.0)  # no stops, no saturation
    bias = {"direct": [], "projection": []}
    for seed in range(8):
        frame = closed_loop(100.0, 200 + seed, model=LINEAR_PLANT, loop=loop, noise=FED_BACK).frame
        for method, values in bias.items():
            r = ActuatorIdentifier(IdentifySettings(method=method)).fit(frame)
            assert r.status == "ok", r.note
            values.append(r.linear_model.f.a1 / 300.0 - 1.0)
    direct, projection = np.mean(bias["direct"]), np.mean(bias["projection"])
    assert direct < -0.08, direct
    assert abs(projection) < 0.05, projection
    assert abs(projection) < abs(direct) / 3


def test_on_the_nonlinear_loop_the_projection_trades_feedback_bias_for_nonlinearity_bias():
    """The projected duty is the best reference-explained duty, but f(û) ≠ f(u) for a
    saturating, asymmetric map: on the nonlinear loop, with the same kind of fed-back noise
    (10 deg/s, pole 0.9), the projection method's map is the worse one.

    Measured over these 6 windows: map error 1.2 % (direct) vs 3.7 % (projection). Mean
    errors, direct: u0 +0.006, M +6 %, b1 −26 %; projection: u0 −0.001, M +16 %, b1 +51 %.
    Neither is unbiased here; the direct method's map is the closer one.
    """
    noise = Noise(feedback=10.0, feedback_pole=0.9)
    err = {"direct": [], "projection": []}
    for seed in range(6):
        data = closed_loop(100.0, 100 + seed, noise=noise)
        duty = data.frame["duty"].to_numpy()
        for method, values in err.items():
            r = ActuatorIdentifier(IdentifySettings(method=method)).fit(data.frame)
            assert r.status == "ok", r.note
            values.append(map_error_pct(r.model.f, TRUE_MAP, duty))
    direct, projection = np.mean(err["direct"]), np.mean(err["projection"])
    assert direct < 2.0 and projection > 2.0 and direct < projection, (direct, projection)


# -- windows and drift -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def stationary():
    data = closed_loop(600.0, 7)
    table = identify_windows(data.frame, data.engine, recording="night1", engine_id="E1",
                             actuator="inlet")
    return data, table


def test_fits_table_has_the_contract_columns(stationary):
    _, table = stationary
    assert table.columns == list(FITS_SCHEMA)
    assert dict(table.schema) == FITS_SCHEMA
    required = ["recording", "engine_id", "actuator", "t_start_s", "t_end_s", "oil_temp_c", "u0", "a1",
                "a2", "b1", "b2", "u_lo", "u_hi", "M", "b", "td_s", "fit_train_pct", "fit_valid_pct",
                "status", "method", "drift_alarm", "drift_params"]
    assert set(required) <= set(table.columns)
    estimated = ("u0", "a1", "a2", "b1", "b2", "u_lo", "u_hi", "M", "td_s")
    assert {f"{p}_std" for p in estimated} <= set(table.columns)
    assert table.height == (600 - 100) // 50 + 1
    assert table["t_start_s"].to_list() == pytest.approx([50.0 * i for i in range(table.height)])
    assert (table["t_end_s"] - table["t_start_s"]).to_list() == pytest.approx([100.0] * table.height)
    assert table["oil_temp_c"].to_list() == pytest.approx([90.0] * table.height)


def test_sliding_windows_identify_every_window(stationary):
    _, table = stationary
    ok = table.filter(pl.col("status") == "ok")
    assert ok.height == table.height
    assert (ok["td_s"] == 0.04).all() and (ok["b"] == 1.0).all()
    assert ((ok["u0"] - 0.47).abs() < 0.006).all()
    assert (ok["fit_valid_pct"] > ok["fit_valid_linear_pct"]).mean() >= 0.9
    assert (ok["method"] == "direct").all()


def test_no_drift_on_a_stationary_recording(stationary):
    _, table = stationary
    assert not table["drift_alarm"].any()
    assert (table["drift_params"] == "").all()
    assert table["drift_score"].max() < 1.0


def test_warm_up_drift_is_flagged():
    """The smallest warm-up of the brief: the null duty moves by 0.02 (and the gains by −15 %)
    over 15 minutes."""
    data = closed_loop(900.0, 8, drift=Drift(u0_shift=0.02, gain_factor_end=0.85))
    table = identify_windows(data.frame, data.engine, recording="warm", engine_id="E1", actuator="inlet")
    assert not table["drift_alarm"][:5].any()  # the baseline
    assert table["drift_alarm"][-1]
    assert "u0" in table["drift_params"][-1].split(",")
    first = int(np.argmax(table["drift_alarm"].to_numpy()))
    assert table["t_end_s"][first] <= 840.0  # by the 14th minute of the 15-minute ramp


@pytest.fixture(scope="module")
def calibration_recordings():
    """Six stationary 15-minute recordings and six with the brief's smallest warm-up."""
    stationary = [closed_loop(900.0, 300 + seed) for seed in range(6)]
    warm = [closed_loop(900.0, 400 + seed, drift=Drift(u0_shift=0.02, gain_factor_end=0.85))
            for seed in range(6)]
    return stationary, warm


@pytest.mark.slow
@pytest.mark.parametrize("hop_s", [50.0, 20.0])
def test_drift_chart_calibration(calibration_recordings, hop_s):
    """DriftSettings' calibration: the stationary recordings stay clear of the limit, the
    warm-ups are all flagged on the null duty by the 14th minute of their 15-minute ramp,
    whether the windows overlap by half (the default) or by four fifths."""
    settings = dataclasses.replace(IdentifySettings(), hop_s=hop_s)
    def table(data):
        return identify_windows(data.frame, data.engine, recording="r", engine_id="E1",
                                actuator="inlet", settings=settings)
    stationary, warm = calibration_recordings
    scores = [table(data)["drift_score"].max() for data in stationary]
    assert max(scores) < 0.9, scores
    for seed, data in enumerate(warm):
        t = table(data)
        alarms = t["drift_alarm"].to_numpy()
        assert alarms.any(), seed
        first = int(np.argmax(alarms))
        assert "u0" in t["drift_params"][first].split(","), (seed, t["drift_params"][first])
        assert t["t_end_s"][first] <= 840.0, (seed, t["t_end_s"][first])


def test_drift_chart_takes_each_windows_overlap_from_its_own_recording(stationary):
    """Short recordings are one window each, all starting at 0: they do not overlap one another,
    and they chart as non-overlapping windows of one recording would. Before, one overlap per
    chart came from the median step between rows (0 here: 'full overlap'), which widened the
    limit 2.6-fold. A history mixing hops gives each window its own recording's overlap."""
    _, table = stationary
    ok = table.filter(pl.col("status") == "ok").drop("drift_alarm", "drift_params", "drift_score")
    rows = ok.gather_every(2)  # every 100 s: windows that share no data
    as_one = rows.with_columns(t_start_s=pl.Series(np.arange(rows.height) * 100.0),
                               t_end_s=pl.Series(np.arange(rows.height) * 100.0 + 100.0))
    as_many = as_one.with_columns(recording=pl.Series([f"short_{i:02d}" for i in range(rows.height)]),
                                  t_start_s=pl.lit(0.0), t_end_s=pl.lit(100.0))
    assert window_overlaps(as_one).tolist() == window_overlaps(as_many).tolist() == [0.0] * rows.height
    one, many = detect_drift(as_one), detect_drift(as_many)
    assert many["drift_score"].to_list() == pytest.approx(one["drift_score"].to_list(), rel=1e-12)
    # a night fitted every 50 s after one fitted every 20 s: each keeps its own overlap
    night20 = ok.with_columns(t_start_s=pl.col("t_start_s") * 0.4, t_end_s=pl.col("t_start_s") * 0.4 + 100.0)
    mixed = pl.concat([night20, ok.with_columns(recording=pl.lit("night2"))])
    assert window_overlaps(mixed).tolist() == [0.8] * ok.height + [0.5] * ok.height


def test_drift_against_an_earlier_night(stationary):
    _, night1 = stationary
    same = closed_loop(300.0, 9)
    moved = closed_loop(300.0, 10, model=dataclasses.replace(
        TRUE_MODEL, f=dataclasses.replace(TRUE_MAP, u0=0.50)))
    kw = {"engine_id": "E1", "actuator": "inlet", "reference": night1}
    t_same = identify_windows(same.frame, same.engine, recording="night2", **kw)
    t_moved = identify_windows(moved.frame, moved.engine, recording="night3", **kw)
    assert not t_same["drift_alarm"].any()
    assert t_moved["drift_alarm"][-1] and "u0" in t_moved["drift_params"][-1]
    # charting again is a pure function of the table
    again = detect_drift(t_moved.drop("drift_alarm", "drift_params", "drift_score"), night1)
    assert again["drift_alarm"].to_list() == t_moved["drift_alarm"].to_list()


def test_short_recording_is_one_window():
    data = closed_loop(60.0, 11)
    table = identify_windows(data.frame, None, recording="short", engine_id=None, actuator="exhaust")
    assert table.height == 1
    assert table["t_end_s"][0] == pytest.approx(60.0)
    assert table["oil_temp_c"][0] is None and table["actuator"][0] == "exhaust"


# -- inputs and settings ---------------------------------------------------------------------

def test_settings_are_validated():
    with pytest.raises(UsageError):
        IdentifySettings(method="indirect")
    with pytest.raises(UsageError):
        IdentifySettings(train_fraction=1.0)
    with pytest.raises(UsageError, match="max_speed_ratio"):
        IdentifySettings(max_speed_ratio=1.0)


def test_frame_without_required_columns_is_rejected(runs):
    with pytest.raises(ValueError, match="duty"):
        ActuatorChannels.from_frame(runs[0][0].frame.drop("duty"))


# -- the sampling convention, on data written from it -----------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fit_on_readings_recovers_structure_exact_data(seed):
    """Data generated from the sampling convention itself (exact zero-order-hold velocity,
    trapezoid position, crank events at their own times; tests/closedloop_data.py): the fit on
    the readings must give the delay exactly, ``M`` within 1 % and the map close. A fit that
    integrated position by backward Euler would put ``M`` short by about T/2 (−12 %) and the
    delay one sample long."""
    data = closed_loop(100.0, seed)
    r = ActuatorIdentifier().fit(data.frame, readings=CrankReadings(data.crank["t_s"].to_numpy(),
                                                                    data.crank["ivo_deg"].to_numpy()))
    assert r.status == "ok", r.note
    assert r.n_readings > 3000
    m = r.model
    assert m.td_steps == TRUE_MODEL.td_steps
    assert abs(m.M / TRUE_MODEL.M - 1.0) < 0.01, m.M
    assert abs(m.f.u0 - TRUE_MAP.u0) < 0.002
    assert map_error_pct(m.f, TRUE_MAP, data.frame["duty"].to_numpy()) <= 0.5
    assert truth_fit_pct(m, data, start=int(0.8 * data.frame.height)) >= 99.0


def test_readings_passes_are_the_projected_products_and_their_gradient():
    """The readings fit's cost pass against its products formed another way — the regressors
    filtered through the velocity recursion at every tick, integrated by numpy to the readings
    and projected off each segment's nuisances — and its sensitivity pass against finite
    differences of the cost: both sum every segment's products in one pass over the readings,
    which these check term for term."""
    data = closed_loop(100.0, 0)
    ch = ActuatorChannels.from_frame(data.frame)
    ident = ActuatorIdentifier()
    w = ident._window(ch)
    readings = CrankReadings(data.crank["t_s"].to_numpy(), data.crank["ivo_deg"].to_numpy())
    rd = ident._reading_problems(ch, w, w.data, readings)[0].data
    problem = ReadingProblem(rd, TRUE_MODEL.td_steps, QUADRATIC)
    x = problem.pack(0.465, 0.05, 0.17, 0.83)
    u0, _, lo, hi = problem.unpack(x)
    model = problem.model_at(x)
    d = np.clip(problem.ud, lo, hi) - u0
    qp, qm = np.maximum(d, 0.0) ** 2 * (0.5 / (hi - u0)), np.minimum(d, 0.0) ** 2 * (0.5 / (u0 - lo))
    phi = np.column_stack([np.maximum(d, 0.0) - qp, qp, qm + np.minimum(d, 0.0), -qm])
    g = readings_module._free_position(model, rd)
    Y = readings_module._projected(
        readings_module._segment_positions(branch_design_columns(phi, model.pole, rd.ticks.reset), rd), g, rd)[0]
    z = readings_module._projected(rd.deg[rd.fit], g, rd)[0]
    cost, slopes, _, G, c, _ = problem._evaluate(x)
    assert problem.n_fit > 3000 and np.all(slopes > 0.0)
    np.testing.assert_allclose(G, Y.T @ Y, rtol=1e-9)
    np.testing.assert_allclose(c, Y.T @ z, rtol=1e-9)
    resid = reading_residual(model, rd)
    assert cost == pytest.approx(float(resid @ resid), rel=1e-9)
    _, grad = problem.gauss_newton(x)
    h = 1e-6
    fd = [(problem.cost(x + h * e) - problem.cost(x - h * e)) / (4 * h) for e in np.eye(len(x))]
    assert grad == pytest.approx(fd, rel=1e-4)
    # the sensitivities' own products (JᵀJ's part the gradient does not see): the recursions
    # tick by tick in Python on the map's derivatives, each segment from its initial velocity
    v0 = readings_module._initial_velocities(problem._evaluate(x)[5], slopes)
    b, ab = map_constants(model.pole, u0, lo, hi, slopes)[:2]
    a = model.pole
    D = np.zeros((len(problem.ud), 4))
    seg = -1
    for k, u in enumerate(problem.ud[: rd.tick[rd.fit][-1] + 1]):  # past the last fitted reading: unused
        f, fu, fl, fh = map_terms(u, u0, lo, hi, *map_constants(a, u0, lo, hi, slopes)[4:])
        if rd.ticks.reset[k] or k == 0:
            seg += 1
            v, ga, e = v0[seg], 0.0, np.zeros(3)
        ga = v + a * ga - f
        v = a * v + b * f
        e = a * e + b * np.array([fu, fl, fh])
        D[k] = e[0], ga * ab, e[1], e[2]
    S = readings_module._projected(readings_module._segment_positions(D, rd), g, rd)[0]
    products = problem._products(x, slopes, v0)[0]
    np.testing.assert_allclose(products[5:, 5:], S.T @ S, rtol=1e-9)
    np.testing.assert_allclose(products[5:, 1:5], S.T @ Y, rtol=1e-9)


def test_a_parameter_estimated_apart_joins_the_covariance_uncorrelated():
    cov = ParameterCovariance(("a1", "M"), np.array([250.0, 0.04]), np.array([[4.0, 0.01], [0.01, 1e-6]]),
                              1.0, 1.0, 100)
    both = cov.with_independent("u0", 0.47, 0.002)
    assert both.names == ("u0", "a1", "M")
    np.testing.assert_allclose(both.values, [0.47, 250.0, 0.04])
    np.testing.assert_allclose(both.covariance, [[4e-6, 0, 0], [0, 4.0, 0.01], [0, 0.01, 1e-6]])
    assert both.std_of("u0") == pytest.approx(0.002, rel=1e-12)



def test_limits_started_at_the_duty_extremes_find_the_saturation_whatever_the_last_bits(runs):
    """A limit at the duty's extreme clips nothing, so its derivative is one-sided: the inward
    one must be computed, not the expansion's rounding — which once set the first step, so that
    inputs equal to 1e-14 ended on optima Δχ² ≈ 3 apart (or stalled at the extremes)."""
    data, _ = runs[0]
    w = ActuatorIdentifier()._window(ActuatorChannels.from_frame(data.frame))
    fits = []
    for scale in (1.0, 1.0 + 1e-14, 1.0 - 1e-14):
        problem = OEProblem(dataclasses.replace(w.data, duty=w.data.duty * scale), 4, QUADRATIC)
        ud = problem.ud[w.data.fit]
        lo, hi = float(ud.min()), float(ud.max())  # the start grid's extreme quantiles
        x = problem.pack(0.46, 0.04, lo, hi)
        _, g = problem.gauss_newton(x)
        h = 1e-7
        for i, inward in ((2, 1.0), (3, -1.0)):
            e = inward * h * np.eye(len(x))[i]
            assert g[i] == pytest.approx(inward * (problem.cost(x + e) - problem.cost(x)) / (2 * h), rel=1e-3)
        fits.append(problem.optimise(x, *problem.bounds((0.40, 0.54), (lo, 0.44), (0.56, hi))))
        fitted = problem.unpack(fits[-1].outer)
        assert fitted[2] == pytest.approx(TRUE_MAP.u_lo, abs=0.01)
        assert fitted[3] == pytest.approx(TRUE_MAP.u_hi, abs=0.01)
    for fit in fits[1:]:
        assert fit.ssr == pytest.approx(fits[0].ssr, rel=1e-9)
        np.testing.assert_allclose(fit.outer, fits[0].outer, rtol=1e-6)
