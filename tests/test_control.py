"""Controller design and replays (issue: Controller design and replays, 'Tested')."""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import polars as pl
import pytest
from scipy.signal import lfilter

from vctlog.control.inversion import NLIPID
from vctlog.control.margins import (
    LOOP_FORMS,
    inverted_plant,
    loop_at,
    loop_margins,
    loop_parameters,
    loop_response,
)
from vctlog.control.model_loop import ModelPhaser, loop_law, model_loop
from vctlog.control.pid import PID, DiscretePID, PIDGains
from vctlog.control.replay import (
    REPLAY_SCHEMA,
    ModelPlant,
    PhysicsPlant,
    ReplaySettings,
    closed_loop_fit,
    cross_replays,
    fitted_windows,
    replay_results,
    replay_steps,
    replay_windows,
)
from vctlog.control.stepinfo import step_metrics
from vctlog.control.truth_model import physics_model
from vctlog.control.tuning import TuningSettings, analyse, tune
from vctlog.errors import UsageError
from vctlog.model import ActuatorModel, LinearisedPlant, StaticMap
from vctlog.sim import PHASERS, SIMPLIFIED, SimConfig, simulate
from vctlog.sim.bench import (
    TICK_S,
    BenchPI,
    LoopRecord,
    SensorSpec,
    run_loop,
)
from vctlog.sim.engine import EngineProfile, engine_profile
from vctlog.sim.physics import INLET

T = 0.01

# The paper's two controllers with its sign reversed (vctlog's plant gain is positive).
PAPER_PID = PIDGains(0.0161, 0.0385, 4.47e-4, 93.49, 4.5)
PAPER_NLI = PIDGains(0.06, 0.015, 0.002, 30.0, 0.2)
# Plants with the paper's delay (5 samples) whose gain K and time constant M make the paper's
# crossover and phase margin come out with the Padé delay: 18.067 rad/s and 34.9° for the PID,
# 8.25 rad/s and 49° for the NLI-PID (M is not in the paper; the gain margins then come out at
# 4.59 dB and 9.35 dB where the paper prints 3.35 dB and 8 dB).
PAPER_PID_PLANT = LinearisedPlant(1072.0190429647828, 0.02498089375360249, 0.05)
PAPER_NLI_PLANT = LinearisedPlant(144.55485793886905, 0.06880976328271407, 0.05)


def _pc_pid(g: PIDGains):
    s = control.tf("s")
    return g.kp + g.ki / s + g.kd * s / (s / g.tau + 1)


def _pc_plant(p: LinearisedPlant, pade_order: int):
    s = control.tf("s")
    num, den = control.pade(p.td_s, pade_order)
    return p.gain / (s * (p.M * s + 1)) * control.tf(num, den)


def _pc_sampled(g: PIDGains, p: LinearisedPlant):
    """The sampled loop from python-control's own discretisations: the duty held over the tick
    (zero-order hold of the velocity lag), the delay in whole ticks, the trapezoid position
    (Tustin of the integrator); the controller's integral backward Euler, its filter Tustin."""
    s = control.tf("s")
    z = control.tf([1, 0], [1], T)
    tt = g.tau * T
    c = g.kp + g.ki * T * z / (z - 1) + 2 * g.kd * g.tau * (z - 1) / ((2 + tt) * z - (2 - tt))
    lag = control.c2d(p.gain / (p.M * s + 1), T, "zoh")
    position = control.c2d(1 / s, T, "tustin")
    return c * lag * position / z ** round(p.td_s / T)


def _assert_margins_equal(ours, theirs, tol=1e-3):
    gm, pm, _, wpc, wgc, _ = theirs
    assert ours.gm_db == pytest.approx(20 * np.log10(gm), abs=tol)
    assert ours.pm_deg == pytest.approx(pm, abs=tol)
    assert ours.wgc_rad_s == pytest.approx(wgc, abs=tol)
    assert ours.wpc_rad_s == pytest.approx(wpc, abs=tol)


# -- PID law ------------------------------------------------------------------------------------

def test_discrete_pid_is_its_stated_transfer_function():
    """Backward-Euler integral + Tustin derivative filter, checked against lfilter of C(z)."""
    g = PAPER_PID
    e = np.random.default_rng(1).standard_normal(300)
    law = DiscretePID(g, T)
    law.reset(0.0)
    law.output(0.0)  # a zero error first, so the derivative's history starts at 0 as lfilter's does
    out = np.array([law.output(x) for x in e])
    tt = g.tau * T
    integral = lfilter([g.ki * T], [1, -1], e)
    deriv = lfilter([2 * g.kd * g.tau / (2 + tt), -2 * g.kd * g.tau / (2 + tt)], [1, -(2 - tt) / (2 + tt)], e)
    np.testing.assert_allclose(out, g.kp * e + integral + deriv, rtol=1e-12, atol=1e-12)
    # and the discrete response the sampled margins use is that same law
    w = np.array([1.0, 18.0, 100.0])
    z = np.exp(1j * w * T)
    expect = g.kp + g.ki * T * z / (z - 1) + 2 * g.kd * g.tau * (z - 1) / ((2 + tt) * z - (2 - tt))
    np.testing.assert_allclose(g.discrete_response(w, T), expect)
    # close to the continuous (11) at the paper's crossover
    assert abs(g.discrete_response(18.067, T) / g.response(1j * 18.067) - 1) < 0.05


def test_pid_saturates_the_duty_and_back_calculates():
    g = PIDGains(kp=0.1, ki=0.5, kd=0.0, tau=100.0, aw_gain=4.0)
    pid = PID(g)
    pid.reset(0.5)
    duty = pid.update(reference_deg=20.0, measured_deg=0.0)  # raw 0.5 + 2 + 0.1 = 2.6
    assert duty == 1.0
    assert pid.integral == pytest.approx(0.5 + T * 0.5 * 20 + T * 4.0 * (1.0 - 2.6))
    p2 = PID(g)
    p2.reset(0.5)
    assert p2.update(-50.0, 0.0) == 0.0


# -- inversion ----------------------------------------------------------------------------------

def test_nli_sends_the_inverse_of_the_map_and_full_duty_beyond_its_reach():
    f = SIMPLIFIED["inlet"].f
    g = PIDGains(kp=2.0, ki=0.0, kd=0.0, tau=100.0, aw_gain=3.0)
    c = NLIPID(g, f, hold_integral=False)
    for err, expect_v in [(10.0, 20.0), (-10.0, -20.0), (0.5, 1.0), (-0.05, -0.1)]:
        c.reset(f.u0)
        u = c.update(err, 0.0)
        assert f(u) == pytest.approx(expect_v, rel=1e-9)  # f(f^-1(v)) = v: the plant sees v
        assert c.integral == pytest.approx(0.0, abs=1e-9)  # inside the reach: no back-calculation
    c.reset(f.u0)
    assert c.update(200.0, 0.0) == 1.0  # beyond f(u_hi): the valve's full duty
    assert c.integral == pytest.approx(T * 3.0 * (f(f.u_hi) - 400.0))  # back-calculated on f(u_hi)
    c.reset(f.u0)
    assert c.update(-200.0, 0.0) == 0.0
    # holding instead: a saturated tick leaves the integrator where it was, an unsaturated one integrates
    held = NLIPID(dataclasses.replace(g, ki=5.0), f)
    held.reset(f.u0)
    assert held.update(200.0, 0.0) == 1.0 and held.integral == 0.0
    held.update(1.0, 0.0)
    assert held.integral == pytest.approx(T * 5.0 * 1.0)


def test_nli_inverts_a_map_flat_at_its_null():
    flat = StaticMap(u0=0.5, a1=0.0, a2=2000.0, b1=0.0, b2=-1500.0, u_lo=0.2, u_hi=0.8)
    c = NLIPID(PIDGains(1.0, 0.0, 0.0, 100.0, 1.0), flat)
    c.reset(0.5)
    u = c.update(0.5, 0.0)  # 0.5 deg/s: d = sqrt(0.5/2000)
    assert u == pytest.approx(0.5 + np.sqrt(0.5 / 2000.0), rel=1e-9)
    c.reset(0.5)
    assert c.update(0.0, 0.0) == pytest.approx(0.5)


def test_the_map_on_one_float_is_the_array_path_exactly():
    """The controllers evaluate f and f⁻¹ on plain floats every tick: that path must give the
    array path's numbers to the bit, at the null, the limits, beyond them, and on a flat null."""
    rng = np.random.default_rng(4)
    flat = StaticMap(u0=0.5, a1=0.0, a2=2000.0, b1=0.0, b2=-1500.0, u_lo=0.2, u_hi=0.8)
    for f in (SIMPLIFIED["inlet"].f, SIMPLIFIED["exhaust"].f, flat):
        u = np.concatenate((rng.uniform(-0.2, 1.2, 2000), [f.u0, f.u_lo, f.u_hi, 0.0, 1.0, -np.inf, np.inf]))
        reach = max(-f(f.u_lo), f(f.u_hi))
        v = np.concatenate((rng.uniform(-1.5, 1.5, 2000) * reach, rng.uniform(-1e-3, 1e-3, 200),
                            [0.0, f(f.u_lo), f(f.u_hi), -np.inf, np.inf]))
        assert [f(float(x)) for x in u] == f(u).tolist()
        assert [f.inverse(float(x)) for x in v] == f.inverse(v).tolist()
        assert type(f(0.5)) is float and type(f.inverse(1.0)) is float
    assert np.isnan(flat.inverse(float("nan"))) and np.isnan(flat(float("nan")))


# -- margins ------------------------------------------------------------------------------------

@pytest.mark.parametrize("gains, plant", [(PAPER_PID, PAPER_PID_PLANT), (PAPER_NLI, PAPER_NLI_PLANT)])
def test_margins_agree_with_python_control(gains, plant):
    pade = loop_margins(gains, plant, "pade")
    _assert_margins_equal(pade, control.stability_margins(_pc_pid(gains) * _pc_plant(plant, 1)))
    # the exact delay against a high-order Padé (indistinguishable from e^{-sT} up to ~100 rad/s)
    exact = loop_margins(gains, plant, "exact")
    _assert_margins_equal(exact, control.stability_margins(_pc_pid(gains) * _pc_plant(plant, 8)))
    sampled = loop_margins(gains, plant, "sampled")
    _assert_margins_equal(sampled, control.stability_margins(_pc_sampled(gains, plant), method="poly"))
    # the stated plant reproduces the paper's crossover and phase margin
    assert pade.wgc_rad_s == pytest.approx(18.067 if gains is PAPER_PID else 8.25, abs=1e-3)
    assert pade.pm_deg == pytest.approx(34.9 if gains is PAPER_PID else 49.0, abs=1e-3)
    # Padé overstates the gain margin (less phase lag than the delay above 1/td)
    assert exact.gm_db < pade.gm_db - 0.5


@pytest.mark.parametrize("form", LOOP_FORMS)
def test_the_loop_at_one_frequency_is_the_loop_on_a_grid(form):
    """Root finders refine crossings with the scalar twin of the vectorised loop response."""
    w = np.geomspace(0.1, 300.0, 50)
    for gains, plant in ((PAPER_PID, PAPER_PID_PLANT), (PAPER_NLI, PAPER_NLI_PLANT)):
        p = loop_parameters(gains, plant, form)
        np.testing.assert_allclose([loop_at(p, float(x)) for x in w], loop_response(gains, plant, w, form), rtol=1e-13)


@pytest.mark.parametrize("form", LOOP_FORMS)
def test_crossings_are_those_of_scipys_brent(form):
    """The compiled Brent refinement is scipy's brentq step for step; no sign change: an error."""
    from scipy.optimize import brentq

    from vctlog.control.margins import LOG_MAG, PHASE_DEG, SIN_ARG, crossing

    p = loop_parameters(PAPER_PID, PAPER_PID_PLANT, form)

    def at(w):
        return complex(loop_at(p, float(w)))
    values = {SIN_ARG: lambda w: at(w).imag / abs(at(w)), LOG_MAG: lambda w: np.log(abs(at(w))),
              PHASE_DEG: lambda w: np.degrees(np.angle(at(w))) % 360.0 - 180.0}
    w = np.geomspace(0.5, 300.0, 400)
    found = 0
    for kind, value in values.items():
        target = 30.0 if kind == PHASE_DEG else 0.0
        v = np.array([value(x) - target for x in w])
        for i in np.flatnonzero(v[:-1] * v[1:] < 0.0)[:3]:
            # Both stop within xtol of the root; compiled and numpy arithmetic may round differently.
            assert crossing(p, kind, w[i], w[i + 1], target) == pytest.approx(brentq(
                lambda x, value=value, target=target: value(x) - target, w[i], w[i + 1], xtol=1e-12, rtol=1e-13),
                rel=1e-12, abs=4e-12)
            found += 1
        with pytest.raises(ValueError, match="no crossing"):
            crossing(p, kind, w[0], w[0] * 1.0001, target)
    assert found >= 3


def test_worst_margins_catch_a_crossover_beyond_a_phase_crossing():
    """An aggressive gain puts |L| > 1 at the first phase crossing: the worst GM is negative even
    though python-control's 'closest to 0 dB' choice may pick a later, harmless crossing."""
    g = dataclasses.replace(PAPER_PID, kp=PAPER_PID.kp * 4, ki=PAPER_PID.ki * 4, kd=PAPER_PID.kd * 4)
    m = loop_margins(g, PAPER_PID_PLANT, "exact")
    assert m.gm_worst_db < 0.0
    assert not m.meets(3.0, 35.0)


# -- tuning -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def physics_hot() -> ActuatorModel:
    return physics_model(INLET, 90.0)


@pytest.mark.parametrize("which", ["inlet", "exhaust", "physics"])
def test_tuned_controllers_meet_their_margins_and_sit_on_them(which, physics_hot):
    model = physics_hot if which == "physics" else SIMPLIFIED[which]
    s = TuningSettings()
    for kind in ("pid", "nli_pid"):
        gm, pm, ratio = s.targets(kind)
        d = tune(kind, model, s)
        assert d.margins.meets(gm, pm), (kind, d.margins)
        # as fast as possible: 2 % more gain breaks a constraint
        g = d.gains
        hotter = dataclasses.replace(g, kp=g.kp * 1.02, ki=g.ki * 1.02, kd=g.kd * 1.02)
        assert not loop_margins(hotter, d.plant, "exact").meets(gm, pm)
        # the structure: the paper's integral corner below crossover, tracking time half of T_i
        assert g.ki / g.kp == pytest.approx(d.margins.wgc_rad_s / ratio, rel=0.01)
        # the inversion holds its integrator instead of back-calculating (no gain)
        assert g.aw_gain == (pytest.approx(2.0 * g.ki / g.kp) if kind == "pid" else 0.0)
        assert 0.0 < g.tau <= s.tau_max_rad_s
    nli = tune("nli_pid", model, s)
    assert nli.plant == dataclasses.replace(inverted_plant(model), td_s=s.loop_delay_s(model))


@pytest.mark.parametrize("kind", ["pid", "nli_pid"])
@pytest.mark.parametrize("which", ["inlet", "exhaust"])
def test_designs_sit_on_their_margins_by_python_controls_reckoning(which, kind):
    """The design's loop, built by python-control (delay: 12th-order Padé, within 1e-6 rad of
    the exact phase up to ten times the crossover), meets both margins and sits on one of them."""
    s = TuningSettings()
    gm_min, pm_min, _ = s.targets(kind)
    d = tune(kind, SIMPLIFIED[which], s)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(_pc_pid(d.gains) * _pc_plant(d.plant, 12), returnall=True)
    gm_db = 20 * np.log10(np.min(gm[wpc > 0]))
    pm_deg = np.min(pm)
    assert gm_db >= gm_min - 0.01 and pm_deg >= pm_min - 0.01
    assert min(gm_db - gm_min, pm_deg - pm_min) < 0.01
    assert np.max(wgc) == pytest.approx(d.margins.wgc_rad_s, rel=1e-3)


# Identified-looking inlet models (the demo fixture's inlet map, perturbed) on which the design's
# corner iteration cycles between two grid shapes instead of settling: (u0, a1, a2, b1, b2,
# u_lo, u_hi), M (s), delay (ticks), and the controller that cycles.
CYCLING = [
    ((0.5426180575973475, 69.10795995982575, 2872.827123396319, 91.38592866034554, -1458.0474211263092,
      0.22878238840358092, 0.8520375230534739), 0.021560205062459814, 3, "pid"),
]


def _corner_rounds(kind: str, model: ActuatorModel, n: int) -> list[float]:
    """The integral corners (rad/s) of ``n`` bare rounds of the design iteration."""
    from vctlog.control import tuning

    s = TuningSettings()
    _, own = tuning._design_plant(kind, model, s)
    plant = dataclasses.replace(own, td_s=s.loop_delay_s(model))
    gm, pm, ratio = s.targets(kind)
    wi, out = 0.0, []
    for _ in range(n):
        td, tau = tuning._best_shape(plant, wi, gm, pm, s)
        _, m = tuning._largest_scale(PIDGains(1.0, wi, td, tau, 0.0), plant, gm, pm, s.T)
        wi = m.wgc_rad_s / ratio
        out.append(wi)
    return out


@pytest.mark.parametrize("f, M, td_steps, cycling", CYCLING)
def test_a_design_iteration_that_cycles_gives_the_cycles_fastest_design(f, M, td_steps, cycling):
    model = ActuatorModel(StaticMap(*f), M=M, td_steps=td_steps, T=T)
    corners = np.array(_corner_rounds(cycling, model, 20))
    assert (np.abs(np.diff(corners[-6:])) > 5e-3 * corners[-5:]).all()  # it never settles
    s = TuningSettings()
    for kind in ("pid", "nli_pid"):
        gm, pm, ratio = s.targets(kind)
        d = tune(kind, model, s)
        assert d.margins.meets(gm, pm), (kind, d.margins)
        g = d.gains
        hotter = dataclasses.replace(g, kp=g.kp * 1.02, ki=g.ki * 1.02, kd=g.kd * 1.02)
        assert not loop_margins(hotter, d.plant, "exact").meets(gm, pm)
        # the corner of a cycle's round is within the cycle's spread of a fifth of the crossover
        assert g.ki / g.kp == pytest.approx(d.margins.wgc_rad_s / ratio, rel=0.05)
        assert tune(kind, model, s).gains == g  # deterministic
    # the fastest round of the cycle: no later round crosses over higher
    wc = tune(cycling, model, s).margins.wgc_rad_s
    assert wc == pytest.approx(corners[-6:].max() * s.targets(cycling)[2], rel=1e-3)


def test_linear_pid_is_linearised_off_the_flat_null():
    model = SIMPLIFIED["inlet"]
    d = tune("pid", model)
    f = model.f
    # halfway along the branch of the larger mean slope, where the quadratic's slope is that mean
    up, down = f(f.u_hi) / (f.u_hi - f.u0), -f(f.u_lo) / (f.u0 - f.u_lo)
    limit = f.u_hi if up >= down else f.u_lo
    assert d.u_op == pytest.approx(0.5 * (f.u0 + limit), abs=1e-12)
    assert d.plant.gain == pytest.approx(max(up, down), rel=1e-9)
    assert d.plant.gain == pytest.approx(f.slope(d.u_op))
    assert d.plant.gain > 2.0 * max(f.a1, f.b1)
    fixed = analyse("pid", model, PAPER_PID, TuningSettings(u_op=0.7))
    assert fixed.u_op == 0.7 and fixed.gains == PAPER_PID
    # analysed with the loop's delay: the transport delay, half a tick of hold, half a reading period
    s = TuningSettings()
    loop_delay = model.td_s + 0.5 * T + 0.5 * s.reading_period_s
    assert fixed.plant == dataclasses.replace(model.linearise(0.7), td_s=loop_delay)
    assert s.reading_period_s == pytest.approx(0.02)  # one reading per 180° of crank at 1500 rpm
    assert fixed.margins == loop_margins(PAPER_PID, fixed.plant, "exact")


def test_targets_refuse_a_controller_they_do_not_know():
    s = TuningSettings()
    assert s.targets("nli_pid") == (s.nli_gm_min_db, s.nli_pm_min_deg, s.nli_integral_ratio)
    for name in ("PID", "nli", ""):
        with pytest.raises(UsageError, match=r"controller must be one of \('pid', 'nli_pid'\)"):
            s.targets(name)


@pytest.mark.parametrize("field", ["pid_gm_min_db", "nli_gm_min_db"])
@pytest.mark.parametrize("value", [0.0, -3.0, float("nan"), float("inf")])
def test_gain_margins_must_be_positive_finite_decibels(field, value):
    with pytest.raises(UsageError, match="tuning gain margins"):
        TuningSettings(**{field: value})


# -- step metrics --------------------------------------------------------------------------------

def test_step_metrics_on_a_hand_made_upward_response_from_a_non_zero_start():
    t = np.arange(0, 2.0, 0.01)
    # from 20 to 30 deg: linear ramp to 32 at 0.4 s (20 % overshoot), back to 30 at 0.6 s
    y = np.interp(t, [0.0, 0.4, 0.6, 2.0], [20.0, 32.0, 30.0, 30.0])
    m = step_metrics(t, y, y_start=20.0, step_deg=10.0)
    assert m.overshoot_pct == pytest.approx(20.0)
    assert m.rise_s == pytest.approx(0.4 * 0.8 / 1.2)  # 10 % → 90 % of 10° on a 30 deg/s ramp
    assert m.settling_s == pytest.approx(0.4 + 0.2 * (2.0 - 0.2) / 2.0)  # |e| ≤ 0.2° from then on
    assert m.settling_1deg_s == pytest.approx(0.5)


def test_step_metrics_on_a_downward_step_read_overshoot_in_its_direction():
    t = np.arange(0, 2.0, 0.01)
    y = np.interp(t, [0.0, 0.3, 0.5, 2.0], [50.0, 8.0, 10.0, 10.0])  # 50 → 10, 2° past it
    m = step_metrics(t, y, y_start=50.0, step_deg=-40.0)
    assert m.overshoot_pct == pytest.approx(5.0)
    assert m.rise_s == pytest.approx(0.3 * 32.0 / 42.0)
    assert m.settling_1deg_s == pytest.approx(0.4)
    # an undershooting approach has no overshoot at all
    slow = np.interp(t, [0.0, 1.0, 2.0], [50.0, 10.5, 10.0])
    assert step_metrics(t, slow, y_start=50.0, step_deg=-40.0).overshoot_pct == 0.0


def test_step_metrics_report_never_settling_responses_as_inf():
    t = np.arange(0, 1.0, 0.01)
    ringing = 30.0 + 3.0 * np.cos(2 * np.pi * 5 * t)  # oscillates around the target, outside at the end
    m = step_metrics(t, ringing, y_start=20.0, step_deg=10.0)
    assert m.settling_s == np.inf and m.settling_1deg_s == np.inf
    stuck = np.full_like(t, 25.0)  # halfway, never further
    m = step_metrics(t, stuck, y_start=20.0, step_deg=10.0)
    assert m.rise_s == np.inf and m.settling_s == np.inf and m.overshoot_pct == 0.0
    assert np.isnan(step_metrics(t, np.full_like(t, np.nan), y_start=20.0, step_deg=10.0).settling_s)
    with pytest.raises(ValueError):
        step_metrics(t, stuck, y_start=20.0, step_deg=0.0)


# -- replays: the paper's comparison -------------------------------------------------------------

def _by_step(responses):
    return {r.step_deg: r.metrics for r in responses}


def _replays(model, plant):
    return {kind: _by_step(replay_steps(tune(kind, model).build, plant, duty0=model.f.u0))
            for kind in ("pid", "nli_pid")}


def _mean(metrics, size, attr):
    return 0.5 * (getattr(metrics[size], attr) + getattr(metrics[-size], attr))


@pytest.fixture(scope="module")
def simplified_replays():
    model = SIMPLIFIED["inlet"]
    return _replays(model, ModelPlant(model))


@pytest.fixture(scope="module")
def physics_replays(physics_hot):
    return _replays(physics_hot, PhysicsPlant(PHASERS["inlet"], 90.0))


_INLET = SIMPLIFIED["inlet"]
# The held-out inlet's identified map has no slope at its null: the simplified inlet made so.
_FLAT_NULL = dataclasses.replace(_INLET, f=dataclasses.replace(_INLET.f, a1=0.0, b1=0.0))


@pytest.mark.parametrize("model", [
    pytest.param(_INLET, id="paper-shaped"),
    pytest.param(SIMPLIFIED["exhaust"], id="exhaust"),
    pytest.param(_FLAT_NULL, id="flat-null", marks=pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
        "measured 0.64: on a map without slope at the null the linear PID's +40° overshoot (1.3 %) "
        "stays inside the 2 % band, so its slow return through the low-gain null never counts: "
        "0.57 s (-40°: 1.12 s) against the NLI-PID's 0.56 s and 0.51 s"))),
    pytest.param(dataclasses.replace(_FLAT_NULL, M=0.008), id="flat-null-8ms", marks=pytest.mark.xfail(
        strict=True, raises=AssertionError, reason=(
            "measured 0.86: the held-out inlet's fit (flat null, M = 8 ms); the linear PID comes off "
            "its saturated slew overshooting under 1 %, inside the 2 % band, and settles +-40° in "
            "0.67 s / 0.38 s; the NLI-PID, overshooting 2 %, in 0.47 s / 0.44 s"))),
])
def test_nli_settles_40pct_faster_on_40deg_steps_from_several_starts(model):
    """The paper's result on plants with its map shape (steep away from the null, a fraction of
    that slope at it): mean 2 % settling of ±40° steps from three mid positions (25°, 30°, 35°;
    further out the steps end on a stop)."""
    designs = {k: tune(k, model) for k in ("pid", "nli_pid")}
    settling = {k: [] for k in designs}
    for centre in (25.0, 30.0, 35.0):
        settings = ReplaySettings(steps_deg=(40.0,), centre_deg=centre)
        for kind, d in designs.items():
            settling[kind] += [r.metrics.settling_s for r in replay_steps(d.build, ModelPlant(model),
                                                                           duty0=model.f.u0, settings=settings)]
    assert np.mean(settling["nli_pid"]) <= 0.6 * np.mean(settling["pid"])


@pytest.mark.parametrize("which", ["inlet", "exhaust"])
def test_the_linear_pid_settles_at_a_fraction_of_its_design_loop_gain(which):
    """The paper's explanation: designed at a high-gain duty, the linear PID has its design loop
    gain while the duty is far from ``u0``; once the actuator is within 1° of a 40° step's
    target the duty is back near the null, where the map's slope is under half the design's."""
    model = SIMPLIFIED[which]
    design = tune("pid", model)
    settings = ReplaySettings(steps_deg=(40.0,), applications=1)
    for r in replay_steps(design.build, ModelPlant(model), duty0=model.f.u0, settings=settings):
        near = int(np.argmax(np.abs(r.position_deg - (r.start_deg + r.step_deg)) < 1.0))
        gain = np.array([model.f.slope(u) for u in r.duty[near:near + 50]]) / design.plant.gain
        assert np.mean(gain) < 0.5, (r.step_deg, np.mean(gain))


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "On the simplified truth the NLI-PID overshoots ±10° steps by 16.7 % on average, the linear "
    "PID by 10.2 %: inverted, the loop is the linear design itself (PM 49°, about the 16-20 % a "
    "second-order loop with that margin overshoots), while the linear PID's 10° transient saturates the valve and settles through the "
    "low-gain null, which damps it."))
def test_nli_overshoots_less_on_10deg_steps_on_the_simplified_truth(simplified_replays):
    lin, nli = simplified_replays["pid"], simplified_replays["nli_pid"]
    assert _mean(nli, 10.0, "overshoot_pct") < _mean(lin, 10.0, "overshoot_pct")


def test_nli_settles_40pct_faster_on_40deg_steps_on_the_hot_physics(physics_replays):
    lin, nli = physics_replays["pid"], physics_replays["nli_pid"]
    assert _mean(nli, 40.0, "settling_s") <= 0.6 * _mean(lin, 40.0, "settling_s")


def test_nli_overshoots_less_on_10deg_steps_on_the_hot_physics(physics_replays):
    lin, nli = physics_replays["pid"], physics_replays["nli_pid"]
    assert _mean(nli, 10.0, "overshoot_pct") < _mean(lin, 10.0, "overshoot_pct")


@pytest.mark.parametrize("kind", ["pid", "nli_pid"])
def test_anti_windup_bounds_the_overshoot_of_a_40deg_step(kind):
    model = SIMPLIFIED["inlet"]
    plant = ModelPlant(model)
    settings = ReplaySettings(steps_deg=(40.0,), applications=1)
    design = tune(kind, model)
    if kind == "pid":
        def none():
            return PID(dataclasses.replace(design.gains, aw_gain=0.0))
    else:
        assert design.gains.aw_gain == 0.0 and design.build().hold_integral

        def none():
            return NLIPID(design.gains, model.f, hold_integral=False)
    with_aw = _by_step(replay_steps(design.build, plant, duty0=model.f.u0, settings=settings))
    wound = _by_step(replay_steps(none, plant, duty0=model.f.u0, settings=settings))
    for step in (40.0, -40.0):
        assert with_aw[step].overshoot_pct < 15.0
        if kind == "pid":  # the wound-up integral carries the PID past the target
            assert wound[step].overshoot_pct > with_aw[step].overshoot_pct + 8.0
        else:  # the inverted loop's slow integrator, wound up, creeps back onto the target
            assert wound[step].settling_s > 2.0 * with_aw[step].settling_s


def test_the_inversion_holding_its_integrator_settles_40deg_steps_faster_than_back_calculating():
    """Back-calculation in the velocity domain drives the NLI-PID's slow integrator against the
    motion through a saturated slew; holding it instead settles 40° steps without the creep."""
    model = SIMPLIFIED["inlet"]
    settings = ReplaySettings(steps_deg=(40.0,), applications=1)
    g = tune("nli_pid", model).gains
    for k_aw in (0.2, 0.5 * g.ki / g.kp, 2.0 * g.ki / g.kp):  # the paper's, and around T_t = T_i/2
        def back_calculating():
            return NLIPID(dataclasses.replace(g, aw_gain=k_aw), model.f, hold_integral=False)
        held = _by_step(replay_steps(tune("nli_pid", model).build, ModelPlant(model), duty0=model.f.u0,
                                     settings=settings))
        bc = _by_step(replay_steps(back_calculating, ModelPlant(model), duty0=model.f.u0, settings=settings))
        assert held[40.0].settling_s + held[-40.0].settling_s < 0.9 * (bc[40.0].settling_s + bc[-40.0].settling_s)


# -- the compiled loop ----------------------------------------------------------------------------

class _Sequence:
    """An open-loop controller: the duties of ``duty`` tick by tick, whatever it reads."""

    def __init__(self, duty: np.ndarray):
        self.duty, self.k = duty, 0

    def reset(self, duty0: float) -> None:
        self.k = 0

    def update(self, reference_deg: float, measured_deg: float) -> float:
        self.k += 1
        return float(self.duty[self.k - 1])


def test_the_model_plant_is_the_fits_tables_sampled_model():
    """The fits table's convention: the duty held over the tick reaches the valve td later, the
    velocity at each tick is the continuous (8)'s exactly (here: scipy's lsim of the lag on a
    finely held input), position is the trapezoid of the ticks' velocities, a crank event between
    ticks sees the position of a velocity moving linearly across the tick."""
    from scipy.integrate import cumulative_trapezoid
    from scipy.signal import lsim

    model = SIMPLIFIED["inlet"]
    n = 300
    rng = np.random.default_rng(4)
    duty = np.repeat(model.f.u0 + rng.uniform(-0.12, 0.12, n // 20), 20)  # 200 ms holds
    profile = engine_profile(n * TICK_S, dt=TICK_S, rng=rng, rpm=1500.0, oil_temp_c=90.0)
    events, _ = profile.crank_events()
    rec = run_loop(ModelPhaser(model, 1e3, profile, 500.0), _Sequence(duty), np.zeros(n), profile, events,
                   SensorSpec(noise_deg=0.0, quant_deg=1e-9), np.zeros(len(events)), duty0=model.f.u0)
    delay = model.td_steps
    np.testing.assert_array_equal(rec.valve_duty[delay:], duty[:-delay])
    fine = 100
    t = np.arange(n * fine) * (TICK_S / fine)
    _, v, _ = lsim(([1.0], [model.M, 1.0]), np.repeat(model.f(rec.valve_duty), fine), t, interp=False)
    np.testing.assert_allclose(rec.velocity_deg_s, v[::fine], rtol=0, atol=1e-6 * np.abs(v).max())
    y = 500.0 + cumulative_trapezoid(rec.velocity_deg_s, dx=TICK_S, initial=0.0)
    np.testing.assert_allclose(rec.position_deg, y, rtol=0, atol=1e-9)
    inside = (events > profile.t_s[0]) & (events < profile.t_s[-2])
    k = np.searchsorted(profile.t_s, events[inside]) - 1
    dt = events[inside] - profile.t_s[k]
    v0, v1 = rec.velocity_deg_s[k], rec.velocity_deg_s[k + 1]
    expect = rec.position_deg[k] + dt * (v0 + 0.5 * (v1 - v0) * dt / TICK_S)
    np.testing.assert_allclose(rec.event_true_deg[inside], expect, rtol=0, atol=1e-9)


def _both_loops(model: ActuatorModel, make, reference: np.ndarray, *, duty0: float, seed: int = 3,
                sensor: SensorSpec | None = None) -> tuple[LoopRecord, LoopRecord]:
    """The bench loop of a fresh controller from ``make`` on ``model`` (travel 60°), run by the
    Python objects and compiled, on the same crank events and sensor noise."""
    sensor = sensor or SensorSpec()
    rng = np.random.default_rng(seed)
    profile = engine_profile(len(reference) * TICK_S, dt=TICK_S, rng=rng, rpm=1500.0, oil_temp_c=90.0)
    events, _ = profile.crank_events()
    noise = rng.standard_normal(len(events))
    y0 = float(reference[0])
    python = run_loop(ModelPhaser(model, 60.0, profile, y0), make(), reference, profile, events, sensor, noise,
                      duty0=duty0)
    compiled = model_loop(ModelPhaser(model, 60.0, profile, y0), loop_law(make(), duty0), reference, profile,
                          events, sensor, noise, duty0=duty0)
    return python, compiled


def _assert_same_record(a: LoopRecord, b: LoopRecord) -> None:
    for field in dataclasses.fields(LoopRecord):
        np.testing.assert_allclose(getattr(b, field.name), getattr(a, field.name), rtol=1e-12, atol=1e-9,
                                   err_msg=field.name)


# Steps across the travel, onto both end stops (below 0 and beyond 60°) and back, small and large.
STOP_REFERENCE = np.repeat([20.0, 50.0, 45.0, -5.0, 30.0, 70.0, 12.0, 14.0], 120)


@pytest.mark.parametrize("kind", ["pid", "nli_pid", "bench_pi"])
@pytest.mark.parametrize("td_steps", [1, 3, 6])
def test_the_compiled_loop_is_the_python_loop(kind, td_steps):
    """PID (11), NLI-PID and bench PI on (9) with delay, end stops, crank-angle sampling, sensor
    noise and quantisation: the compiled loop's record is the Python objects' one."""
    model = dataclasses.replace(SIMPLIFIED["inlet"], td_steps=td_steps)
    make = BenchPI if kind == "bench_pi" else tune(kind, model).build
    python, compiled = _both_loops(model, make, STOP_REFERENCE, duty0=model.f.u0)
    _assert_same_record(python, compiled)
    # the run went through what the kernel has to get right
    assert python.duty.min() == 0.0 and python.duty.max() == 1.0  # saturated both ways
    assert (python.position_deg == 0.0).any() and (python.position_deg == 60.0).any()  # both stops
    assert np.unique(python.reading_deg).size > 100  # noisy, quantised readings, one per two ticks
    assert 0.4 * len(STOP_REFERENCE) < len(python.event_true_deg) < 0.6 * len(STOP_REFERENCE)


def test_the_compiled_nli_inverts_a_flat_null_and_a_wound_up_pid_as_python_does():
    flat = StaticMap(u0=0.5, a1=0.0, a2=2000.0, b1=0.0, b2=-1500.0, u_lo=0.2, u_hi=0.8)
    model = ActuatorModel(flat, M=0.03, td_steps=2)
    ref = np.repeat([30.0, 31.0, 29.5, 45.0], 150)
    python, compiled = _both_loops(model, lambda: NLIPID(PIDGains(3.0, 2.0, 0.05, 60.0, 0.5), flat), ref,
                                   duty0=0.4, seed=8, sensor=SensorSpec(noise_deg=0.5, quant_deg=0.05))
    _assert_same_record(python, compiled)
    inside = (python.duty > flat.u_lo) & (python.duty < flat.u_hi) & (python.duty != flat.u0)
    assert inside.sum() > 100  # the inverse itself, on both sides of the null
    # the back-calculating inversion too, saturated both ways
    _assert_same_record(*_both_loops(model, lambda: NLIPID(PIDGains(3.0, 2.0, 0.05, 60.0, 0.5), flat,
                                                           hold_integral=False), STOP_REFERENCE, duty0=0.4))
    no_aw = PIDGains(0.2, 1.0, 0.002, 100.0, 0.0)
    _assert_same_record(*_both_loops(SIMPLIFIED["exhaust"], lambda: PID(no_aw), STOP_REFERENCE, duty0=0.9))


class _Counted:
    """A controller the compiled loop does not know: replays run it in Python."""

    def __init__(self, controller):
        self.controller = controller
        self.updates = 0

    def reset(self, duty0: float) -> None:
        self.controller.reset(duty0)

    def update(self, reference_deg: float, measured_deg: float) -> float:
        self.updates += 1
        return self.controller.update(reference_deg, measured_deg)


@pytest.mark.parametrize("kind", ["pid", "nli_pid"])
def test_step_replays_on_a_model_run_compiled_and_give_the_python_loops_responses(kind):
    model = SIMPLIFIED["exhaust"]
    settings = ReplaySettings(applications=2, hold_s=1.0)
    design = tune(kind, model)
    counted: list[_Counted] = []

    def in_python() -> _Counted:
        counted.append(_Counted(design.build()))
        return counted[-1]

    assert loop_law(in_python(), model.f.u0) is None
    counted.clear()
    python = replay_steps(in_python, ModelPlant(model), duty0=model.f.u0, settings=settings)
    assert sum(c.updates for c in counted) == 2 * (100 + 4 * 100)  # both sizes ran tick by tick
    compiled = replay_steps(design.build, ModelPlant(model), duty0=model.f.u0, settings=settings)
    for a, b in zip(python, compiled, strict=True):
        assert a.step_deg == b.step_deg and a.start_deg == b.start_deg
        np.testing.assert_allclose(b.position_deg, a.position_deg, rtol=1e-12, atol=1e-9)
        assert dataclasses.astuple(b.metrics) == pytest.approx(dataclasses.astuple(a.metrics), rel=1e-9, abs=1e-12)


class _ResumedBenchPI(BenchPI):
    """The bench PI picked up mid-record, as the Python closed-loop validation ran it: whatever
    the loop rests at, the integrator starts at ``state0``."""

    def __init__(self, state0: float, **gains):
        super().__init__(**gains)
        self.state0 = state0

    def reset(self, duty0: float) -> None:
        super().reset(self.state0)


# -- closed-loop validation and the replay table -------------------------------------------------

@pytest.fixture(scope="module")
def simplified_recording():
    sim = simulate(SimConfig(plant="simplified", duration_s=40.0, seed=1, actuators=("inlet",)))
    ctrl, truth = sim.recording.ctrl, sim.truth.frame
    return pl.DataFrame({
        "t_s": ctrl["time_s"], "position_deg": truth["inlet_position_deg"],
        "velocity_deg_s": truth["inlet_velocity_deg_s"], "measured_deg": truth["inlet_position_deg"],
        "reference_deg": ctrl["ivo_ref_deg"], "duty": ctrl["ivo_duty"], "valid": True,
    })


def test_closed_loop_validation_scores_the_true_model_high_and_a_wrong_one_lower(simplified_recording):
    true = SIMPLIFIED["inlet"]
    f = true.f
    wrong = dataclasses.replace(true, f=dataclasses.replace(f, a1=f.a1 / 2, a2=f.a2 / 2, b1=f.b1 / 2, b2=f.b2 / 2))
    good = closed_loop_fit(true, simplified_recording)
    bad = closed_loop_fit(wrong, simplified_recording)
    assert good.fit_pct > 90.0
    assert bad.fit_pct < good.fit_pct - 10.0


def test_closed_loop_validation_is_the_python_loop_of_the_bench_pi(simplified_recording):
    model = SIMPLIFIED["inlet"]
    frame = simplified_recording.slice(300, 1500)
    fit = closed_loop_fit(model, frame)
    t = frame["t_s"].to_numpy()
    ref, duty, meas = (frame[c].to_numpy() for c in ("reference_deg", "duty", "position_deg"))
    zeros = np.zeros_like(t)
    profile = EngineProfile(t - t[0], zeros, zeros, zeros, zeros, zeros)
    pi = _ResumedBenchPI(duty[0] - BenchPI.kp * (ref[0] - meas[0]))
    python = run_loop(ModelPhaser(model, 60.0, profile, float(meas[0])), pi, ref, profile, profile.t_s[1:],
                      SensorSpec(noise_deg=0.0, quant_deg=1e-9), np.zeros(len(t) - 1), duty0=float(duty[0]))
    np.testing.assert_allclose(fit.replayed_deg, python.position_deg, rtol=1e-12, atol=1e-9)
    assert np.ptp(python.position_deg) > 10.0 and fit.fit_pct > 90.0


def _fits_row(model: ActuatorModel, t0: float, t1: float, status: str = "ok") -> dict:
    f = model.f
    return {"recording": "rec", "engine_id": "E1", "actuator": "inlet", "t_start_s": t0, "t_end_s": t1,
            "oil_temp_c": 90.0, "u0": f.u0, "a1": f.a1, "a2": f.a2, "b1": f.b1, "b2": f.b2, "u_lo": f.u_lo,
            "u_hi": f.u_hi, "M": model.M, "b": 1.0, "td_s": model.td_s, "status": status}


def test_replay_windows_builds_the_replay_table(simplified_recording):
    true = SIMPLIFIED["inlet"]
    fits = pl.DataFrame([_fits_row(true, 0.0, 20.0), _fits_row(true, 20.0, 40.0, "unidentifiable")])
    settings = ReplaySettings(applications=1, hold_s=1.5)
    table = replay_windows(fits, [{"inlet": simplified_recording}], settings=settings)
    assert table.schema == pl.Schema(REPLAY_SCHEMA)
    assert table.height == 2 * 4 + 1  # one window: 2 controllers × ±10°/±40°, and the bench PI
    steps = table.filter(pl.col("controller") != "bench_pi")
    assert sorted(steps["step_deg"].unique().to_list()) == [-40.0, -10.0, 10.0, 40.0]
    assert steps["fit_closed_loop_pct"].is_null().all()
    assert (steps["plant"] == "model").all()
    assert steps.filter(pl.col("controller") == "nli_pid")["gm_db"].min() >= 8.0
    bench = table.filter(pl.col("controller") == "bench_pi").row(0, named=True)
    assert bench["step_deg"] is None and bench["fit_closed_loop_pct"] > 90.0
    assert bench["kp"] == 0.02 and bench["t_end_s"] == 20.0


def test_cross_replays_run_each_design_on_the_other_windows_model():
    true = SIMPLIFIED["inlet"]
    warm = dataclasses.replace(true, f=dataclasses.replace(true.f, u0=true.f.u0 + 0.02))
    fits = pl.DataFrame([_fits_row(true, 0.0, 20.0), _fits_row(warm, 20.0, 40.0)])
    windows = fitted_windows(fits)
    settings = ReplaySettings(applications=1, hold_s=1.5, steps_deg=(40.0,))
    table = cross_replays(windows, settings=settings)
    assert table.height == 2 * 2 * 2  # 2 ordered pairs × 2 controllers × ±40°
    assert (table["t_start_s"] != table["tuned_on_t_start_s"]).all()
    for plant_model, design_model, t_start in ((warm, true, 20.0), (true, warm, 0.0)):
        for kind in ("pid", "nli_pid"):
            rows = table.filter((pl.col("t_start_s") == t_start) & (pl.col("controller") == kind)).sort("step_deg")
            # the design is the other window's, replayed on this window's model
            design = tune(kind, design_model, settings.loop_tuning)
            assert rows["kp"].to_list() == pytest.approx([design.gains.kp] * 2, rel=1e-12)
            direct = sorted(replay_steps(design.build, ModelPlant(plant_model), duty0=design_model.f.u0,
                                         settings=settings), key=lambda r: r.step_deg)
            assert rows["settling_1deg_s"].to_list() == pytest.approx([r.metrics.settling_1deg_s for r in direct],
                                                                      rel=1e-9)
    # the inversion of a null 0.02 off sends a velocity offset its integrator has to trim: it
    # still ends within 1° of both targets well inside the hold
    crossed = table.filter((pl.col("t_start_s") == 20.0) & (pl.col("controller") == "nli_pid"))
    assert (crossed["settling_1deg_s"] < 0.5 * settings.hold_s).all()


def test_trace_keys_name_every_controller_and_plant_and_refuse_others():
    from vctlog.control.replay import ModelPlant, PhysicsPlant
    from vctlog.control.tuning import CONTROLLERS
    from vctlog.viz.inputs import REPLAY_TRACE_SCHEMA, checked_traces
    from vctlog.viz.layout import CLOSED_LOOP

    assert list(REPLAY_TRACE_SCHEMA["controller"].categories) == [*CONTROLLERS, CLOSED_LOOP]
    assert set(REPLAY_TRACE_SCHEMA["plant"].categories) == {ModelPlant.kind, PhysicsPlant.kind}
    row = {"actuator": "inlet", "t_start_s": 0.0, "controller": "pid", "plant": "model", "step_deg": 10.0,
           "t_s": 0.0, "reference_deg": 10.0, "position_deg": 0.0, "duty": 0.5}
    assert checked_traces(pl.DataFrame([row])).schema == pl.Schema(REPLAY_TRACE_SCHEMA)
    for bad in ({"controller": "lqr"}, {"actuator": 1}):
        with pytest.raises(ValueError, match="replay traces"):
            checked_traces(pl.DataFrame([{**row, **bad}]))


def test_replay_traces_are_the_responses_behind_the_table_and_go_into_the_rrd(simplified_recording, tmp_path):
    from vctlog.channels import Channels
    from vctlog.viz import RrdFile, log_recording
    from vctlog.viz.inputs import REPLAY_TRACE_SCHEMA, TRACE_BITS, checked_traces, significant, trace_blocks

    def stored(values: np.ndarray) -> np.ndarray:
        """``values`` as the traces keep them, checked to be within their stated resolution."""
        kept = significant(values, TRACE_BITS).astype(np.float32)
        np.testing.assert_allclose(kept, values, rtol=2.0 ** -TRACE_BITS, atol=0)
        return kept

    true = SIMPLIFIED["inlet"]
    extra = {"fit_train_pct": 95.0, "fit_valid_pct": 90.0, "drift_alarm": False, "drift_params": ""}
    fits = pl.DataFrame([{**_fits_row(true, 0.0, 20.0), **extra},
                         {**_fits_row(true, 20.0, 40.0, "unidentifiable"), **extra}])
    settings = ReplaySettings(applications=1, hold_s=1.5)
    results = replay_results(fits, [{"inlet": simplified_recording}], settings=settings)
    traces = results.traces
    assert results.table.equals(replay_windows(fits, [{"inlet": simplified_recording}], settings=settings))
    assert traces.schema == pl.Schema(REPLAY_TRACE_SCHEMA)
    blocks = dict(trace_blocks(checked_traces(traces)))
    hold = round(1.5 / TICK_S)
    expected = {("inlet", 0.0, c, "model", s) for c in ("pid", "nli_pid") for s in (10.0, -10.0, 40.0, -40.0)}
    assert set(blocks) == expected | {("inlet", 0.0, "bench_pi", "model", None)}
    # one trace per row of the table, keyed as the table is
    assert set(results.table.select("actuator", "t_start_s", "controller", "plant", "step_deg").iter_rows()) == set(blocks)
    design = tune("nli_pid", true)
    for r in replay_steps(design.build, ModelPlant(true), duty0=true.f.u0, settings=settings):
        tr = traces[blocks[("inlet", 0.0, "nli_pid", "model", r.step_deg)]]
        assert tr.height == hold and tr["t_s"][0] == 0.0
        # to TRACE_BITS significant bits: far finer than the .rrd draws
        np.testing.assert_array_equal(tr["position_deg"].to_numpy(), stored(r.position_deg))
        np.testing.assert_array_equal(tr["duty"].to_numpy(), stored(r.duty))
        # the step's target throughout, and the duty saturates open in the direction of a 40° step
        assert (tr["reference_deg"].to_numpy() == np.float32(r.start_deg + r.step_deg)).all()
        if abs(r.step_deg) == 40.0:
            assert tr["duty"][1] == (1.0 if r.step_deg > 0 else 0.0)
    bench = traces[blocks[("inlet", 0.0, "bench_pi", "model", None)]]
    window = simplified_recording.filter(pl.col("t_s") < 20.0)
    assert bench.height == window.height and bench["t_s"][0] == 0.0
    np.testing.assert_array_equal(bench["reference_deg"].to_numpy(), window["reference_deg"].to_numpy().astype(np.float32))
    fit = closed_loop_fit(true, window, settings=settings)
    np.testing.assert_array_equal(bench["position_deg"].to_numpy(), stored(fit.replayed_deg))
    assert np.corrcoef(bench["duty"].to_numpy(), window["duty"].to_numpy())[0, 1] > 0.9  # the bench's own PI

    zeros = pl.DataFrame({"t_s": window["t_s"], "engine_speed_rpm": 1500.0, "map_kpa": 60.0, "oil_temp_c": 90.0})
    crank = pl.DataFrame({"t_s": window["t_s"], "crank_deg": 0.0, "engine_speed_rpm": 1500.0,
                          "ivo_deg": window["position_deg"], "evo_deg": None})
    channels = Channels({"inlet": simplified_recording.with_columns(position_std_deg=0.1, velocity_std_deg_s=1.0)},
                        zeros, crank, {"source": "rec.mf4"}, 0)
    path = tmp_path / "rec.rrd"
    layout = log_recording(RrdFile(path), channels, fits, results.table, traces, name="rec")
    (inlet,) = layout.actuators
    assert {(t.controller, t.step_deg) for t in inlet.traces} == {(c, s) for _, _, c, _, s in expected}
    assert inlet.closed_loop == ("model",)
    assert path.stat().st_size > 0
