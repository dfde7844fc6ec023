"""The simplified model (7)–(8): the map, its inverse, the exact sampling, the linearisation."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vctlog.model import ActuatorModel, LinearisedPlant, StaticMap, delayed_duty, interval_weights

F = StaticMap(u0=0.47, a1=250.0, a2=900.0, b1=220.0, b2=-700.0, u_lo=0.15, u_hi=0.85)


def test_map_values_branches_and_clipping():
    assert F(0.47) == 0.0
    d = 0.1
    assert F(0.47 + d) == pytest.approx(250 * d + 900 * d * d)
    assert F(0.47 - d) == pytest.approx(-220 * d - 700 * d * d)
    # clipped outside the saturation limits, vectorised
    v = F(np.array([0.0, 0.15, 0.85, 1.0]))
    assert v[0] == v[1] == pytest.approx(-220 * 0.32 - 700 * 0.32**2)
    assert v[2] == v[3] == pytest.approx(250 * 0.38 + 900 * 0.38**2)


def test_map_is_monotonic_and_detects_bending_back():
    assert F.is_monotonic()
    u = np.linspace(0, 1, 2001)
    assert np.all(np.diff(F(u)) >= 0)
    # a free quadratic that bends back across the band below u0
    bent = StaticMap(0.47, 250.0, 900.0, 220.0, 400.0, 0.05, 0.85)
    assert not bent.is_monotonic()
    assert np.any(np.diff(bent(u)) < 0)


def test_edge_slope_parametrisation_round_trips():
    g = StaticMap.from_edge_slopes(F.u0, *F.edge_slopes, F.u_lo, F.u_hi)
    for name in ("u0", "a1", "a2", "b1", "b2", "u_lo", "u_hi"):
        assert getattr(g, name) == pytest.approx(getattr(F, name))
    assert F.edge_slopes == pytest.approx((250.0, 250 + 2 * 900 * 0.38, 220.0, 220 + 2 * 700 * 0.32))


def test_slope_matches_finite_differences_and_is_zero_when_clipped():
    u = np.array([0.2, 0.4, 0.5, 0.8])
    h = 1e-6
    assert F.slope(u) == pytest.approx((F(u + h) - F(u - h)) / (2 * h), rel=1e-5)
    assert F.slope(0.95) == 0.0 and F.slope(0.05) == 0.0
    assert F.slope(0.47) == 250.0  # right derivative at the null



def test_slope_at_a_null_on_a_limit_is_that_of_the_branch_the_map_has():
    h = 1e-7
    # null at the upper limit: flat above it, so the slope there is the lower branch's b1
    top = StaticMap(0.85, 250.0, 900.0, 220.0, -700.0, 0.15, 0.85)
    assert top.slope(0.85) == 220.0 and top.slope(np.array([0.85, 0.9])).tolist() == [220.0, 0.0]
    assert top.slope(0.85) == pytest.approx((top(0.85) - top(0.85 - h)) / h, rel=1e-5)
    assert ActuatorModel(top, M=0.05, td_steps=3).linearise(0.85).gain == 220.0
    # null at the lower limit: the upper branch's a1, as at any null
    bottom = StaticMap(0.15, 250.0, 900.0, 220.0, -700.0, 0.15, 0.85)
    assert bottom.slope(0.15) == 250.0 and bottom.slope(np.array([0.1, 0.15])).tolist() == [0.0, 250.0]
    assert bottom.slope(0.15) == pytest.approx((bottom(0.15 + h) - bottom(0.15)) / h, rel=1e-5)


def test_inverse_both_branches_clips_and_survives_a_flat_null():
    v = np.linspace(F(0.15), F(0.85), 501)
    assert F(F.inverse(v)) == pytest.approx(v, abs=1e-9)
    assert F.inverse(1e4) == 0.85 and F.inverse(-1e4) == 0.15
    assert F.inverse(0.0) == 0.47
    # zero slope at the null (the overlap band): the cancellation-free root stays finite
    flat = StaticMap(0.5, 0.0, 2000.0, 0.0, -1500.0, 0.2, 0.8)
    assert flat.is_monotonic()
    w = np.array([1e-12, 1e-6, 1.0, -1e-6, -1.0])
    u = flat.inverse(w)
    assert np.all(np.isfinite(u))
    assert flat(u) == pytest.approx(w, rel=1e-9, abs=1e-15)


def test_map_rejects_unordered_limits():
    with pytest.raises(ValueError):
        StaticMap(0.9, 1, 0, 1, 0, 0.1, 0.8)


def _ode_velocity(model: ActuatorModel, u: np.ndarray, v0: float) -> np.ndarray:
    """Independent truth: ``M·dv/dt = −v + f(u(t − td))`` integrated by scipy, the duty held
    over each tick from the tick it was computed at (before the start: ``u[0]``), sampled at
    the ticks ``t_k = k·T``; ``v(−T) = v0``."""
    T, td = model.T, model.td_s

    def duty_at(t):
        k = int(np.floor((t - td) / T + 1e-9))
        return u[min(max(k, 0), len(u) - 1)]

    out, v = np.empty(len(u)), v0
    for k in range(len(u)):
        # over (t_{k−1}, t_k] the delayed duty is one constant: integrate the interval on its own
        x = float(F(duty_at(0.5 * ((k - 1) * T + k * T))))
        sol = solve_ivp(lambda t, y: (x - y) / model.M, ((k - 1) * T, k * T), [v], rtol=1e-11, atol=1e-12)
        v = sol.y[0, -1]
        out[k] = v
    return out


@pytest.mark.parametrize("td_steps", [0, 3])
def test_simulate_velocity_samples_equation_8_exactly(td_steps):
    """The velocity at each tick is that of the continuous (8) with the duty held over each tick."""
    m = ActuatorModel(F, M=0.04, td_steps=td_steps)
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 1, 120)
    v = m.simulate_velocity(u, 12.0)
    assert v == pytest.approx(_ode_velocity(m, u, 12.0), rel=1e-8, abs=1e-8)
    assert m.pole == pytest.approx(np.exp(-0.01 / 0.04), rel=1e-15)
    assert m.step_velocity(v[9], m.delayed(u)[10]) == pytest.approx(v[10], rel=1e-12)
    assert m.b == 1.0 and m.td_s == pytest.approx(0.01 * td_steps)


def test_delayed_duty_is_the_one_held_over_the_interval_before_each_tick():
    u = np.arange(10.0)
    assert delayed_duty(u, 0).tolist() == [0, 0, 1, 2, 3, 4, 5, 6, 7, 8]
    assert delayed_duty(u, 2).tolist() == [0, 0, 0, 0, 1, 2, 3, 4, 5, 6]
    assert delayed_duty(u[:2], 4).tolist() == [0, 0]


def test_steady_state_velocity_is_the_map_and_M_the_time_constant():
    m = ActuatorModel(F, M=0.05, td_steps=2)
    u = np.concatenate((np.full(10, F.u0), np.full(400, 0.7)))
    v = m.simulate_velocity(u)
    assert v[-1] == pytest.approx(F(0.7), rel=1e-9)
    # the step at tick 10 reaches the valve 2 ticks later; 5 ticks (one M) on: 1 − e⁻¹ exactly
    assert v[12] == 0.0
    assert v[12 + 5] / F(0.7) == pytest.approx(1 - np.exp(-1), rel=1e-12)


def test_position_is_the_trapezoid_and_readings_see_a_linear_velocity():
    m = ActuatorModel(F, M=0.04, td_steps=2)
    u = np.concatenate((np.full(50, 0.47), np.full(100, 0.7), np.full(50, 0.3)))
    v = m.simulate_velocity(u, 5.0)
    y = m.simulate_position(u, y0=10.0, v0=5.0)
    assert y[0] == 10.0
    assert np.diff(y) == pytest.approx(0.01 * 0.5 * (v[1:] + v[:-1]), rel=1e-12)
    # a velocity moving linearly from v0 to v1 over the interval: its integral up to w·T
    w = np.linspace(0.0, 1.0, 11)
    c_prev, c_next = interval_weights(w)
    v0, v1 = 3.0, 7.0
    exact = v0 * w + (v1 - v0) * w**2 / 2  # ∫₀ʷ (v0 + (v1 − v0)·s) ds, in units of T
    assert c_prev * v0 + c_next * v1 == pytest.approx(exact, rel=1e-12, abs=1e-15)
    assert (c_prev[-1], c_next[-1]) == (0.5, 0.5)


def test_linearise_gives_slope_delay_and_integrator():
    m = ActuatorModel(F, M=0.04, td_steps=4)
    lin = m.linearise(0.82)
    assert isinstance(lin, LinearisedPlant)
    assert lin.gain == pytest.approx(250 + 2 * 900 * (0.82 - 0.47))
    w = np.array([1.0, 10.0, 100.0])
    h = lin.frequency_response(w)
    assert np.abs(h) == pytest.approx(lin.gain / (w * np.sqrt(1 + (0.04 * w) ** 2)))
    assert np.angle(h * np.exp(1j * w * 0.04)) == pytest.approx(-np.pi / 2 - np.arctan(0.04 * w))


def test_model_rejects_bad_parameters():
    with pytest.raises(ValueError):
        ActuatorModel(F, M=0.0, td_steps=1)
    with pytest.raises(ValueError):
        ActuatorModel(F, M=0.04, td_steps=-1)


def test_the_parameter_table_names_the_maps_fields_and_the_dynamics():
    import dataclasses

    from vctlog.model import MAP_PARAMETERS, PARAMETER_TABLE, PARAMETERS, UNITS

    assert MAP_PARAMETERS == tuple(f.name for f in dataclasses.fields(StaticMap))
    assert PARAMETERS == (*MAP_PARAMETERS, "M", "td_s")
    m = ActuatorModel(F, M=0.02, td_steps=2)
    assert {p: UNITS[p] for p in ("u0", "u_lo", "u_hi")} == dict.fromkeys(("u0", "u_lo", "u_hi"), "duty")
    assert UNITS["M"] == UNITS["td_s"] == "s" and m.td_s == pytest.approx(0.02)
    assert all(p.meaning for p in PARAMETER_TABLE)
