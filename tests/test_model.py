"""The simplified model (7)–(9): the map, its inverse, the discretisation, the linearisation."""

import numpy as np
import pytest

from vctlog.model import ActuatorModel, LinearisedPlant, StaticMap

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


def test_simulate_velocity_is_equation_9_exactly():
    m = ActuatorModel(F, M=0.04, td_steps=3)
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 1, 300)
    v0 = 12.0
    v = m.simulate_velocity(u, v0)
    a = 0.04 / (0.04 + 1.0 * 0.01)
    ref = np.empty_like(u)
    prev = v0
    for k in range(len(u)):
        ud = u[k - 3] if k >= 3 else u[0]  # before the start: the first value
        prev = 0.04 / (0.04 + 0.01) * prev + 0.01 / (0.04 + 0.01) * F(ud)
        ref[k] = prev
    assert v == pytest.approx(ref, rel=1e-12, abs=1e-9)
    assert m.pole == pytest.approx(a)
    assert m.step_velocity(v[9], u[10 - 3]) == pytest.approx(v[10])
    assert m.b == 1.0 and m.td_s == pytest.approx(0.03)


def test_steady_state_velocity_is_the_map_and_M_the_time_constant():
    m = ActuatorModel(F, M=0.05, td_steps=0, T=0.001)
    u = np.full(2000, 0.7)
    v = m.simulate_velocity(u)
    assert v[-1] == pytest.approx(F(0.7), rel=1e-9)
    # one time constant after the step: 1 − e⁻¹ of the way (backward Euler at T ≪ M)
    assert v[49] / F(0.7) == pytest.approx(1 - np.exp(-1), abs=0.01)


def test_simulate_position_integrates_velocity():
    m = ActuatorModel(F, M=0.04, td_steps=2)
    u = np.concatenate((np.full(50, 0.47), np.full(100, 0.7), np.full(50, 0.3)))
    v = m.simulate_velocity(u, 5.0)
    y = m.simulate_position(u, y0=10.0, v0=5.0)
    assert y[0] == 10.0
    assert np.diff(y) == pytest.approx(0.01 * v[1:])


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
