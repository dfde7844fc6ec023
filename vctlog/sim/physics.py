"""The physical cam-phaser model, the paper's equations (1)–(6), integrated in time.

State of one actuator: phase ``y`` (crank deg, 0 at the park stop), its rate ``v`` (crank deg/s),
chamber pressures ``p1`` (advance chamber) and ``p2`` (retard chamber) in Pa, and the spool
position ``x`` (normalised, −1…1). Everything else (speed, oil and coil temperature, the valve
command) is an input held over one integration interval.

- (1) vane dynamics: ``J·dv/dt = −c·v − k·(y − y_k) + D·(p1 − p2) − T_cam``, with ``D`` the
  displacement (m³ per crank deg, so ``D·Δp`` is a torque in J per crank deg) and ``T_cam`` the
  mean cam friction plus its pulsation at firing frequency (twice per crank revolution on a
  four-cylinder engine).
- (2)–(4) chambers: ``dp1/dt = β/V1·(Q1 − D·v − Q_x)``, ``dp2/dt = β/V2·(Q2 + D·v + Q_x)``, with
  ``V1 = V0 + D·y`` and ``V2 = V0 + D·(y_t − y)`` (``V0``: passages and dead volume, which keep
  the volumes finite at the stops) and ``Q_x`` the vane-tip leakage from chamber 1 to 2.
  The effective bulk modulus ``β`` falls with entrained air at low pressure.
- (5)–(6) orifice flows through the spool valve: for ``x > overlap`` supply → chamber 1 and
  chamber 2 → return, mirrored for ``x < −overlap``; opening ``max(±x − overlap, 0)``, so that
  in the overlap band only laminar leakage flows (an underlapped spool, ``overlap < 0``, has
  both port pairs open around the centre), and notched lands open the port area progressively
  (the flat region of the static map near the null);
  each flow passes a laminar passage resistance in series (``Δp = R·μ·Q``), which is what makes
  cold, viscous oil slow.
- The spool follows the solenoid command through a first-order lag that slows with viscosity;
  the command is the PWM duty scaled by the coil's relative conductance (a warm coil draws less
  current, so the null duty rises as it warms), about the valve's mechanical centre.
- End stops at ``0`` and ``y_t``: inelastic (the vane stops; it can leave the stop only by
  moving away from it).

Integration is classic RK4 at a fixed step (0.1 ms by default, well inside the stability limit
set by the oil stiffness), compiled with numba: an hour of two actuators takes seconds.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass

import numba
import numpy as np

DEG_PER_REV = 360.0
P_ATM = 1.0e5
"""Pa; pressures in the model are absolute, the return line sits at atmospheric pressure."""


@dataclass(frozen=True)
class PhaserParams:
    """Physical parameters of one cam phaser, its valve and its oil supply.

    Units: angles in crank deg, pressures in Pa, volumes in m³, flows in m³/s, torques in
    J per crank deg (``D·Δp``), viscosity in Pa·s, temperatures in °C, time in s.
    """

    travel_deg: float = 60.0
    """Stroke between the park stop (0) and the far stop ``y_t`` (crank deg)."""
    inertia: float = 1.5e-7
    """Rotor + camshaft inertia seen at the phase angle (J·s²/deg²)."""
    damping_hot: float = 2.0e-5
    """Viscous vane friction at 90 °C (J·s/deg²); scales with viscosity."""
    spring: float = 0.0
    """Return-spring rate (J/deg²); the paper found it negligible on the inlet."""
    spring_zero_deg: float = 0.0
    """Spring rest angle (crank deg)."""
    displacement: float = 2.6e-7
    """Chamber volume swept per crank degree (m³/deg)."""
    dead_volume: float = 1.8e-5
    """Oil in the passages on each side, beyond the swept volume (m³)."""
    bulk_modulus: float = 1.2e9
    """Bulk modulus of air-free oil (Pa)."""
    air_fraction: float = 0.01
    """Entrained air by volume at atmospheric pressure; lowers the effective bulk modulus."""
    flow_gain: float = 2.2e-7
    """Orifice coefficient at full opening, ``Q = K·g(x)·√Δp`` (m³/s/√Pa)."""
    overlap: float = 0.08
    """Spool overlap as a fraction of its travel: the dead band around the null; negative for
    an underlapped spool (both port pairs open at the centre). Not 0."""
    passage_resistance: float = 4.0e10
    """Laminar passage resistance per unit viscosity (Pa·s/m³ per Pa·s) in series with each orifice."""
    spool_leak: float = 3.0e-12
    """Laminar leakage conductance of a spool land at full overlap, 90 °C (m³/s/Pa); scales with
    1/μ and with 1/(sealing length) as the land nears its edge."""
    vane_leak: float = 4.0e-14
    """Vane-tip leakage conductance between the chambers at 90 °C (m³/s/Pa), scales with 1/μ."""
    friction_torque_hot: float = 0.012
    """Mean cam drag torque at 90 °C (J/deg), retarding; grows with viscosity."""
    cam_torque_amp: float = 0.012
    """Cam-torque pulsation amplitude at firing frequency (J/deg)."""
    cam_torque_phase: float = 0.0
    """Phase of the pulsation against the crank events (rad)."""
    valve_centre_duty: float = 0.50
    """Duty that puts the spool at its mechanical centre with a coil at 20 °C."""
    valve_half_span: float = 0.30
    """Duty from the centre to a fully open spool (the saturation of the map)."""
    spool_tau_hot: float = 0.020
    """Spool lag time constant at 90 °C (s); grows with viscosity to the power 0.3."""
    coil_tempco: float = 0.0009
    """Relative loss of solenoid current per kelvin of coil warming (1/K): the driver regulates
    voltage, not current, so a warm coil needs more duty for the same spool force."""
    transport_delay_s: float = 0.025
    """Delay from the controller's duty to the valve driver (s)."""
    supply_per_krpm: float = 1.6e5
    """Pump pressure per 1000 rpm above atmospheric at 90 °C (Pa)."""
    relief_pressure: float = 5.5e5
    """Relief-valve limit of the supply pressure above atmospheric (Pa)."""

    def as_array(self) -> np.ndarray:
        return np.array(astuple(self), dtype=np.float64)


# Field indices into PhaserParams.as_array() for the numba kernels (dataclass field order).
_F = {name: i for i, name in enumerate(PhaserParams.__dataclass_fields__)}
I_TRAVEL, I_J, I_C, I_K, I_K0, I_D, I_V0, I_BETA, I_AIR, I_KV, I_OV, I_RP, I_GS, I_GV, I_TF, I_TA, \
    I_TPH, I_UC, I_UW, I_TAUV, I_ALPHA, I_TD, I_PSK, I_PRL = range(len(_F))
assert _F["relief_pressure"] == I_PRL, "kernel indices out of step with PhaserParams"


INLET = PhaserParams()
"""The inlet phaser: no spring, drag retards it, so it advances slower than it retards."""

EXHAUST = PhaserParams(
    spring=1.6e-4,
    spring_zero_deg=80.0,
    displacement=2.3e-7,
    flow_gain=2.0e-7,
    overlap=0.12,
    friction_torque_hot=0.009,
    cam_torque_amp=0.015,
    cam_torque_phase=1.3,
    valve_centre_duty=0.47,
    valve_half_span=0.32,
    spool_tau_hot=0.025,
    transport_delay_s=0.035,
    spool_leak=4.0e-12,
)
"""The exhaust phaser: an assist spring pulls it toward the far stop against the cam drag,
a wider overlap and a longer delay — its nonlinearity differs from the inlet's (paper §3)."""


def oil_viscosity(temp_c: float | np.ndarray) -> float | np.ndarray:
    """Dynamic viscosity of a 5W-30 engine oil (Pa·s), Andrade's law through 62 mPa·s at 20 °C
    and 9.5 mPa·s at 90 °C."""
    return 9.5e-3 * np.exp(2850.0 * (1.0 / (np.asarray(temp_c) + 273.15) - 1.0 / 363.15))


def supply_pressure(rpm: float, oil_temp_c: float, p: PhaserParams) -> float:
    """Gauge supply pressure (Pa): the pump's pressure rises with speed and with viscous cold
    oil until the relief valve caps it."""
    visc_ratio = float(oil_viscosity(oil_temp_c)) / float(oil_viscosity(90.0))
    return min(p.supply_per_krpm * rpm / 1000.0 * visc_ratio**0.25, p.relief_pressure)


@dataclass(frozen=True)
class Conditions:
    """Operating conditions held over one integration interval."""

    rpm: float
    oil_temp_c: float
    coil_temp_c: float

    def as_array(self, p: PhaserParams) -> np.ndarray:
        """The temperature- and speed-dependent coefficients, computed once per interval so
        the kernel does no powers: [ω_crank (deg/s), p_supply (Pa abs), coil conductance ratio,
        spool τ (s), mean cam drag (J/deg), passage resistance (Pa·s/m³), spool leak (m³/s/Pa),
        vane leak (m³/s/Pa), vane damping (J·s/deg²)]."""
        mu = float(oil_viscosity(self.oil_temp_c))
        mu_ratio = mu / float(oil_viscosity(90.0))
        return np.array(
            [
                self.rpm * DEG_PER_REV / 60.0,
                P_ATM + supply_pressure(self.rpm, self.oil_temp_c, p),
                1.0 / (1.0 + p.coil_tempco * (self.coil_temp_c - 20.0)),
                p.spool_tau_hot * mu_ratio**0.3,
                p.friction_torque_hot * mu_ratio**0.5,
                p.passage_resistance * mu,
                p.spool_leak / mu_ratio,
                p.vane_leak / mu_ratio,
                p.damping_hot * mu_ratio,
            ]
        )


METERING_EXPONENT = 1.6
"""Port area ∝ opening^1.6: notched spool lands meter gently just past the overlap."""

C_OMEGA, C_PSUP, C_RHO, C_TAUV, C_TF, C_RLAM, C_GS, C_GV, C_DAMP = range(9)


@numba.njit(cache=True)
def _orifice_flow(kv_open, dp, r_lam):
    """Flow through an orifice ``Q = kv·√Δp`` in series with a laminar resistance ``Δp = r·Q``:
    the positive root of ``Q²/kv² + r·Q = Δp`` (signed with Δp)."""
    if kv_open <= 0.0:
        return 0.0
    a = abs(dp)
    # Q = (−r + √(r² + 4a/kv²))·kv²/2, rewritten to stay exact when r·kv is small.
    q = 2.0 * a / (r_lam + np.sqrt(r_lam * r_lam + 4.0 * a / (kv_open * kv_open)))
    return q if dp >= 0.0 else -q


@numba.njit(cache=True)
def _bulk(pr, p_abs):
    """Effective bulk modulus with entrained air (isothermal gas): air shrinks as pressure rises."""
    beta = pr[I_BETA]
    air = pr[I_AIR] * P_ATM / max(p_abs, 2.0e4)
    return 1.0 / ((1.0 - air) / beta + air / max(p_abs, 2.0e4))


@numba.njit(cache=True)
def _rhs(s, u_cmd, crank_deg, pr, cond, out):
    """Time derivative of the state ``s = [y, v, p1, p2, x]`` (see module docstring)."""
    y, v, p1, p2, x = s[0], s[1], s[2], s[3], s[4]
    psup = cond[C_PSUP]
    # Spool: the command follows duty × coil conductance about the mechanical centre.
    x_cmd = (u_cmd * cond[C_RHO] - pr[I_UC]) / pr[I_UW]
    x_cmd = min(max(x_cmd, -1.0), 1.0)
    dx = (x_cmd - x) / cond[C_TAUV]

    ov = pr[I_OV]
    # Metering notches: the port area grows faster than linearly as the land uncovers it.
    # The lands for x > 0 (supply → 1, 2 → return) open past x = ov, those for x < 0 past
    # x = −ov; with underlap (ov < 0) both pairs are open around the centre.
    kv_pos = pr[I_KV] * (max(x - ov, 0.0) / (1.0 - ov)) ** METERING_EXPONENT
    kv_neg = pr[I_KV] * (max(-x - ov, 0.0) / (1.0 - ov)) ** METERING_EXPONENT
    r_lam = cond[C_RLAM]
    gs = cond[C_GS]
    q1 = _orifice_flow(kv_pos, psup - p1, r_lam) - _orifice_flow(kv_neg, p1 - P_ATM, r_lam)
    q2 = _orifice_flow(kv_neg, psup - p2, r_lam) - _orifice_flow(kv_pos, p2 - P_ATM, r_lam)
    # The lands leak from supply into each chamber and from each chamber to return, more
    # the shorter the land still sealing (conductance ∝ 1/sealing length): this is what gives
    # the static map a small but strictly positive slope across the overlap band.
    # The clearance at the land's edge keeps it finite and smooth once the land has opened.
    l_pos = max(ov - x, 0.0)   # sealing length of the lands that uncover for x > 0
    l_neg = max(ov + x, 0.0)   # and of those that uncover for x < 0
    lap = abs(ov)
    edge = 0.3 * lap
    g_open_pos = gs * lap / np.sqrt(l_pos * l_pos + edge * edge)
    g_open_neg = gs * lap / np.sqrt(l_neg * l_neg + edge * edge)
    q1 += g_open_pos * (psup - p1) - g_open_neg * (p1 - P_ATM)
    q2 += g_open_neg * (psup - p2) - g_open_pos * (p2 - P_ATM)
    qx = cond[C_GV] * (p1 - p2)

    d = pr[I_D]
    v1 = pr[I_V0] + d * y
    v2 = pr[I_V0] + d * (pr[I_TRAVEL] - y)
    dp1 = _bulk(pr, p1) / v1 * (q1 - d * v - qx)
    dp2 = _bulk(pr, p2) / v2 * (q2 + d * v + qx)

    fire = 2.0 * np.pi * crank_deg / 180.0 + pr[I_TPH]
    t_cam = cond[C_TF] + pr[I_TA] * np.sin(fire)
    torque = -cond[C_DAMP] * v - pr[I_K] * (y - pr[I_K0]) + d * (p1 - p2) - t_cam
    acc = torque / pr[I_J]
    # At a stop the vane only accelerates away from it.
    if (y <= 0.0 and acc < 0.0 and v <= 0.0) or (y >= pr[I_TRAVEL] and acc > 0.0 and v >= 0.0):
        acc = 0.0
    out[0] = v
    out[1] = acc
    out[2] = dp1
    out[3] = dp2
    out[4] = dx


@numba.njit(cache=True)
def _clamp_stops(s, travel):
    if s[0] <= 0.0:
        s[0] = 0.0
        s[1] = max(s[1], 0.0)
    elif s[0] >= travel:
        s[0] = travel
        s[1] = min(s[1], 0.0)
    # Cavitation floor: oil cannot sustain tension.
    s[2] = max(s[2], 2.0e3)
    s[3] = max(s[3], 2.0e3)


@numba.njit(cache=True)
def advance(s, t0, t1, u_before, u_after, t_switch, crank0, crank_rate, pr, cond, dt,
            sample_t, sample_out, fine_out):
    """Integrate state ``s`` in place from ``t0`` to ``t1`` (s).

    The valve command is ``u_before`` until ``t_switch`` and ``u_after`` from then on (the
    transport delay puts a duty change mid-interval). The crank angle is
    ``crank0 + crank_rate·(t − t0)`` (deg). ``sample_t`` (sorted, inside [t0, t1]) are the crank
    events of the interval: the phase at each is written to ``sample_out`` (linear between RK4
    steps). ``fine_out`` (length m, m dividing the step count) receives the phase at the m
    equally spaced times ``t0 + (i+1)·(t1 − t0)/m``.
    """
    n = max(int(np.ceil((t1 - t0) / dt - 1e-9)), 1)
    h = (t1 - t0) / n
    k1 = np.empty(5)
    k2 = np.empty(5)
    k3 = np.empty(5)
    k4 = np.empty(5)
    tmp = np.empty(5)
    nf = fine_out.shape[0]
    every = n // nf if nf > 0 else 1
    j = 0
    ns = sample_t.shape[0]
    while j < ns and sample_t[j] <= t0:
        sample_out[j] = s[0]
        j += 1
    for i in range(n):
        t = t0 + i * h
        u = u_before if t + 0.5 * h < t_switch else u_after
        ca = crank0 + crank_rate * (t - t0)
        y_prev = s[0]
        _rhs(s, u, ca, pr, cond, k1)
        for m in range(5):
            tmp[m] = s[m] + 0.5 * h * k1[m]
        _rhs(tmp, u, ca + 0.5 * h * crank_rate, pr, cond, k2)
        for m in range(5):
            tmp[m] = s[m] + 0.5 * h * k2[m]
        _rhs(tmp, u, ca + 0.5 * h * crank_rate, pr, cond, k3)
        for m in range(5):
            tmp[m] = s[m] + h * k3[m]
        _rhs(tmp, u, ca + h * crank_rate, pr, cond, k4)
        for m in range(5):
            s[m] += h / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
        _clamp_stops(s, pr[I_TRAVEL])
        if nf > 0 and (i + 1) % every == 0:
            fine_out[(i + 1) // every - 1] = s[0]
        t_next = t + h
        while j < ns and sample_t[j] <= t_next:
            w = (sample_t[j] - t) / h
            sample_out[j] = y_prev + w * (s[0] - y_prev)
            j += 1
    while j < ns:
        sample_out[j] = s[0]
        j += 1


def initial_state(y0: float, p: PhaserParams, cond: Conditions) -> np.ndarray:
    """A resting state at phase ``y0``: spool centred, both chambers at half supply pressure."""
    psup = cond.as_array(p)[C_PSUP]
    mid = 0.5 * (psup + P_ATM)
    return np.array([y0, 0.0, mid, mid, 0.0])
