"""The simulated world (uam_sim.plant): equilibrium, integration accuracy, energy, the
saturation, the disturbance, the sensors and input checking.

Every expected value is derived from the documented equations (plant.py docstring):

    M(q) qdd + C(q, qd) qd + G(q, g_eff) + D_q qd = tau_c - J^T F_e + J^T F_d(t)
    J_m thetadd + D_m thetad + tau_c = delta(tau),   delta(tau) = tau_max tanh(tau / tau_max)
    tau_c = K (theta - q) + D_c (thetad - qd)
    m_e v_o' = F_e - K_e (p_o - anchor) - B_e v_o,   F_e = k_g (X - p_o) + b_g (Xd - v_o)
    g_eff = g - a_base(t)

computed here with ArmModel (numpy, independent of the compiled path the plant runs).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from uam_control.config import load_config
from uam_control.trajectory import plan_case
from uam_control.arm import ArmModel
from uam_sim.disturbance import Disturbance
from uam_sim.plant import SL_PO, SL_Q, SL_QD, SL_TH, SL_THD, SL_VO, STATE_SIZE, Plant, saturate

pytestmark = pytest.mark.unit

CFG = load_config()
ARM = ArmModel(CFG.arm)
TAU_MAX = np.array(CFG.transmission.torque_limit)
DT = CFG.simulation.dt
# The Case 2 start posture (IK of the paper's initial point): a realistic, non-singular pose.
Q0 = plan_case(ARM, CFG.case2).q_start
ANGLES = np.r_[SL_Q.start:SL_Q.stop, SL_TH.start:SL_TH.stop]     # q and theta, rad

NO_DISTURBANCE = {"disturbance.force_amplitude": [0.0, 0.0],
                  "disturbance.base_accel_amplitude": [0.0, 0.0]}
NO_DAMPING = {"arm.joint_damping": [0.0] * 3, "transmission.motor_damping": [0.0] * 3,
              "transmission.cable_damping": [0.0] * 3, "target.grasp_damping": 0.0,
              "target.damping": 0.0}


def holding_torque(q):
    """The command whose saturated value is the gravity torque: delta(tau) = G(q).

    At rest (qd = thetad = 0, cylinder at the gripper, no disturbance) the link equation
    needs tau_c = K (theta - q) = G(q), and the motor equation then needs delta(tau) = tau_c.
    Commanding G itself is not enough: delta(G) = tau_max tanh(G / tau_max) != G.
    """
    return TAU_MAX * np.arctanh(ARM.gravity(q) / TAU_MAX)


def ref_run(plant: Plant, taus, rtol=1e-11, atol=1e-13):
    """Reference solution: DOP853 on Plant.derivatives, the torque saturated and held (ZOH)
    over each period, the disturbance evaluated at the solver's own times."""
    x = plant.x.copy()
    for k, tau in enumerate(taus):
        ua = saturate(tau, TAU_MAX)
        sol = solve_ivp(lambda t, y: plant.derivatives(t, y, ua)[0], (k * DT, (k + 1) * DT), x,
                        method="DOP853", rtol=rtol, atol=atol)
        assert sol.success
        x = sol.y[:, -1]
    return x


def model_derivatives(cfg, x, t, tau_applied, anchor):
    """State derivative from the documented equations, with ArmModel (numpy)."""
    arm = ArmModel(cfg.arm)
    tr, tg = cfg.transmission, cfg.target
    q, qd, th, thd, po, vo = x[SL_Q], x[SL_QD], x[SL_TH], x[SL_THD], x[SL_PO], x[SL_VO]
    d = Disturbance(cfg.disturbance).evaluate(t)
    F_d, a_base = d[:2], d[2:]
    J = arm.jacobian(q)
    X, Xd = arm.fk(q), J @ qd
    F_e = tg.grasp_stiffness * (X - po) + tg.grasp_damping * (Xd - vo)
    tau_c = np.multiply(tr.cable_stiffness, th - q) + np.multiply(tr.cable_damping, thd - qd)
    rhs = (tau_c - arm.coriolis_matrix(q, qd) @ qd - arm.gravity(q, arm.g - a_base)
           - np.multiply(cfg.arm.joint_damping, qd) + J.T @ (F_d - F_e))
    qdd = np.linalg.solve(arm.mass_matrix(q), rhs)
    thdd = (tau_applied - np.multiply(tr.motor_damping, thd) - tau_c) / np.array(tr.motor_inertia)
    vod = (F_e - tg.stiffness * (po - anchor) - tg.damping * vo) / tg.mass
    Xdd = J @ qdd + arm.jacobian_dot(q, qd) @ qd
    return np.concatenate([qd, qdd, thd, thdd, vo, vod]), Xdd, F_e


def perturbed_state(seed=3):
    """A state away from equilibrium (everything moving), reproducible."""
    rng = np.random.default_rng(seed)
    p = Plant(CFG, Q0)
    x = p.x.copy()
    x[SL_Q] += rng.uniform(-0.1, 0.1, 3)
    x[SL_QD] = rng.uniform(-1, 1, 3)
    x[SL_TH] += rng.uniform(-0.01, 0.01, 3)
    x[SL_THD] = rng.uniform(-1, 1, 3)
    x[SL_PO] += rng.uniform(-0.003, 0.003, 2)
    x[SL_VO] = rng.uniform(-0.2, 0.2, 2)
    return x


def open_loop_torques(n, amp=0.2, freq=7.0):
    """Holding torque plus a small sinusoid per joint (phase-shifted), n periods."""
    hold = holding_torque(Q0)
    return [hold + amp * np.sin(2 * np.pi * freq * k * DT + np.arange(3)) for k in range(n)]


# ----------------------------------------------------------------------------- equations

def test_derivatives_match_documented_equations():
    # At a moving state, with the disturbance on and a torque in the saturating range.
    p = Plant(CFG, Q0)
    x = perturbed_state()
    ua = saturate(np.array([7.0, -1.0, 0.4]), TAU_MAX)
    t = 0.3137
    dx, qdd, Xdd, F_e = p.derivatives(t, x, ua)
    want_dx, want_Xdd, want_F = model_derivatives(CFG, x, t, ua, p.anchor)
    np.testing.assert_allclose(dx, want_dx, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(qdd, want_dx[SL_QD], rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(Xdd, want_Xdd, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(F_e, want_F, rtol=1e-12, atol=1e-12)


def test_initial_state_is_documented_equilibrium():
    # theta0 = q0 + K^-1 G(q0), at rest, cylinder at the gripper, anchor = X0 + offset.
    cfg = CFG.with_overrides({"target.anchor_offset": [0.01, -0.02]})
    p = Plant(cfg, Q0)
    X0 = ARM.fk(Q0)
    np.testing.assert_array_equal(p.x[SL_Q], Q0)
    np.testing.assert_allclose(p.x[SL_TH], Q0 + ARM.gravity(Q0) / np.array(CFG.transmission.cable_stiffness),
                               rtol=0, atol=1e-15)
    assert np.all(p.x[SL_QD] == 0) and np.all(p.x[SL_THD] == 0) and np.all(p.x[SL_VO] == 0)
    np.testing.assert_allclose(p.x[SL_PO], X0, atol=1e-15)
    np.testing.assert_allclose(p.anchor, X0 + [0.01, -0.02], atol=1e-15)
    assert p.x.shape == (STATE_SIZE,) and p.k == 0 and p.t == 0.0


# ----------------------------------------------------------------------------- (a) rest

@pytest.mark.closed_loop
def test_static_equilibrium_holds_for_half_a_second():
    cfg = CFG.with_overrides({**NO_DISTURBANCE, "target.anchor_offset": [0.0, 0.0]})
    p = Plant(cfg, Q0)
    x0 = p.x.copy()
    hold = holding_torque(Q0)
    np.testing.assert_allclose(saturate(hold, TAU_MAX), ARM.gravity(Q0), rtol=1e-14)
    n = int(round(0.5 / DT))
    for _ in range(n):
        p.step(hold)
    # The initial state is an exact equilibrium: only rounding moves it.
    assert np.abs(p.x - x0).max() < 1e-9
    assert p.k == n and p.t == pytest.approx(0.5)


@pytest.mark.closed_loop
def test_commanding_raw_gravity_torque_does_not_hold():
    # Counter-check of the above (and of the saturation in the loop): delta(G) != G, the motor
    # side sees a torque deficit G - delta(G) and the arm sags.
    cfg = CFG.with_overrides({**NO_DISTURBANCE, "target.anchor_offset": [0.0, 0.0]})
    G = ARM.gravity(Q0)
    assert np.abs(G - saturate(G, TAU_MAX)).max() > 1e-4
    p = Plant(cfg, Q0)
    x0 = p.x.copy()
    for _ in range(100):
        p.step(G)
    assert np.abs(p.x[ANGLES] - x0[ANGLES]).max() > 1e-4


def test_reset_tau_applied_is_the_equilibrium_torque():
    cfg = CFG.with_overrides({**NO_DISTURBANCE, "target.anchor_offset": [0.0, 0.0]})
    p = Plant(cfg, Q0)
    dx = p.derivatives(0.0, p.x, p.tau_applied)[0]
    # All accelerations vanish at an equilibrium under the applied torque.
    assert np.abs(dx).max() < 1e-8, dx   # rounding alone: ~4e-10 (K ~ 4000 times 1e-16 rad)


# ----------------------------------------------------------------------------- (b) step size

def chattering_torques(n, seed=0):
    """Worst case for the stiff modes: a new random torque in [-tau_max, tau_max] every
    period (what a sliding-mode controller at its limits commands)."""
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.0, 1.0, 3) * TAU_MAX for _ in range(n)]


@pytest.mark.closed_loop
@pytest.mark.parametrize("sequence", ["smooth", "chattering"])
def test_rk4_step_size_study(sequence):
    """Open-loop torque sequence, disturbance on, 0.3 s; error of the RK4 plant for
    substeps 1..16 against DOP853 (rtol 1e-11) on the same ZOH equations.

    Classical RK4 has global error O(h^4): halving h divides it by ~16 once h is small
    compared to the fastest mode. The fastest eigenvalue of the linearisation (the stiff cable
    and grasp modes) sets where that starts; RK4 is unstable for h |lambda| above ~2.8.
    'smooth': holding torque + 0.2 N m sinusoid; 'chattering': a full-range random torque
    every period, which excites the cable modes at every step.
    """
    n = int(round(0.3 / DT))
    taus = open_loop_torques(n) if sequence == "smooth" else chattering_torques(n)
    ref = ref_run(Plant(CFG, Q0), taus)

    # Fastest mode at the initial state (central differences of the derivative).
    p0 = Plant(CFG, Q0)
    ua = saturate(taus[0], TAU_MAX)
    eps = 1e-7
    A = np.column_stack([(p0.derivatives(0, p0.x + eps * e, ua)[0] - p0.derivatives(0, p0.x - eps * e, ua)[0])
                         / (2 * eps) for e in np.eye(STATE_SIZE)])
    lam_max = np.abs(np.linalg.eigvals(A)).max()

    rows = []
    for sub in (1, 2, 4, 8, 16):
        p = Plant(CFG.with_overrides({"simulation.substeps": sub}), Q0)
        with np.errstate(all="ignore"):
            try:
                for tau in taus:
                    p.step(tau)
                err_ang = np.abs(p.x[ANGLES] - ref[ANGLES]).max()
                err_all = np.abs(p.x - ref).max()
            except (ValueError, OverflowError, FloatingPointError):
                err_ang = err_all = np.inf
        if not np.isfinite(err_ang):
            err_ang = err_all = np.inf
        rows.append((sub, DT / sub * lam_max, err_ang, err_all))

    print(f"\nRK4 step-size study ({sequence} torque), 0.3 s open loop, fastest mode |lambda| = {lam_max:.0f} 1/s")
    print(" substeps  h|lambda|  max err q,theta (rad)  max err state  ratio (angles)")
    prev = None
    ratios = {}
    for sub, hl, ea, es in rows:
        r = prev / ea if prev is not None and np.isfinite(prev) and ea > 0 else float("nan")
        ratios[sub] = r
        print(f" {sub:8d}  {hl:9.3f}  {ea:21.3e}  {es:13.3e}  {r:8.1f}")
        prev = ea

    # Asymptotic range: well inside RK4's stability region (h |lambda| < 2).
    asym = [sub for sub, hl, ea, es in rows if hl < 2.0 and np.isfinite(ea)]
    pairs = [s for s in asym if s // 2 in asym]
    assert len(pairs) >= 2, rows
    for s in pairs:
        assert ratios[s] > 8.0, (s, ratios[s], rows)     # ~16 for a 4th-order method
    # The shipped setting: accurate to 1e-6 rad, and inside the stability region with margin.
    shipped = CFG.simulation.substeps
    p = Plant(CFG, Q0)
    for tau in taus:
        p.step(tau)
    assert np.abs(p.x[ANGLES] - ref[ANGLES]).max() < 1e-6
    assert DT / shipped * lam_max < 2.0


# ----------------------------------------------------------------------------- (c) energy

def _energy(cfg, plant: Plant, tau_applied):
    """Kinetic + potential energy of the undamped system under a constant applied torque.

    A constant motor torque is conservative with potential -delta(tau) . theta, so
    E = T + V - delta(tau) . theta is conserved (the plain T + V for tau = 0).
    """
    arm = ArmModel(cfg.arm)          # the plant's arm: no reflected motor inertia in M
    tr, tg = cfg.transmission, cfg.target
    x = plant.x
    q, qd, th, thd, po, vo = x[SL_Q], x[SL_QD], x[SL_TH], x[SL_THD], x[SL_PO], x[SL_VO]
    T = (arm.kinetic_energy(q, qd) + 0.5 * np.sum(np.multiply(tr.motor_inertia, thd ** 2))
         + 0.5 * tg.mass * float(vo @ vo))
    V = (arm.potential_energy(q) + 0.5 * np.sum(np.multiply(tr.cable_stiffness, (th - q) ** 2))
         + 0.5 * tg.grasp_stiffness * float(np.sum((arm.fk(q) - po) ** 2))
         + 0.5 * tg.stiffness * float(np.sum((po - plant.anchor) ** 2))
         - float(np.asarray(tau_applied) @ th))
    return T, V


def _energy_run(cfg, tau_cmd, duration=0.5):
    p = Plant(cfg, Q0)
    ua = saturate(tau_cmd, TAU_MAX)
    T0, V0 = _energy(cfg, p, ua)
    E, T = [T0 + V0], [T0]
    for _ in range(int(round(duration / DT))):
        p.step(tau_cmd)
        t_, v_ = _energy(cfg, p, ua)
        E.append(t_ + v_)
        T.append(t_)
    return np.array(E), np.array(T), p


@pytest.mark.closed_loop
@pytest.mark.parametrize("tau", [np.zeros(3), np.array([0.5, -0.3, 0.2])], ids=["zero", "constant"])
def test_energy_conserved_without_damping(tau):
    # No damping anywhere, no disturbance: the system is conservative. tau = 0 lets the
    # pre-loaded cables and gravity swing the arm from its equilibrium pose. The relative
    # error is measured against the energy that changes form (the peak kinetic energy),
    # not against E itself, whose zero (the potential reference) is arbitrary.
    cfg = CFG.with_overrides({**NO_DISTURBANCE, **NO_DAMPING, "simulation.substeps": 8})
    E, T, p = _energy_run(cfg, tau)
    assert T.max() > 0.05                      # it really moves
    drift = np.abs(E - E[0]).max() / T.max()
    print(f"\nenergy drift / peak kinetic energy = {drift:.2e} (tau = {tau})")
    assert drift < 1e-6


@pytest.mark.closed_loop
def test_energy_decreases_with_damping():
    # Shipped damping, no disturbance, tau = 0: dE/dt = -(dissipated power) <= 0 at all times,
    # so the sampled energy never increases (beyond the RK4 error) and ends well below E0.
    cfg = CFG.with_overrides({**NO_DISTURBANCE, "simulation.substeps": 8})
    E, T, _ = _energy_run(cfg, np.zeros(3))
    scale = T.max()
    assert np.all(np.diff(E) <= 1e-7 * scale)
    assert E[0] - E[-1] > 0.1 * scale


# ----------------------------------------------------------------------------- (d) saturation

def test_saturate_properties():
    x = np.linspace(-50, 50, 20001)
    for tm in (0.5, 2.5, 6.0):
        y = saturate(x, tm)
        np.testing.assert_array_equal(saturate(-x, tm), -y)            # odd
        assert np.all(np.abs(y) <= tm)                                  # bounded by tau_max
        assert np.all(np.diff(y) >= 0)                                  # monotone
        core = np.abs(x) <= 5 * tm                                      # (tanh not yet rounded to 1)
        assert np.all(np.diff(y[core]) > 0)
        eps = 1e-6
        assert (saturate(eps, tm) - saturate(-eps, tm)) / (2 * eps) == pytest.approx(1.0, abs=1e-9)  # slope 1
        assert saturate(1e6, tm) == pytest.approx(tm, rel=1e-15)        # tends to tau_max
        assert saturate(0.01 * tm, tm) == pytest.approx(0.01 * tm, rel=1e-4)  # ~identity for small tau
    # Per joint, with the joint's own limit.
    np.testing.assert_allclose(saturate([100.0, -100.0, 0.0], TAU_MAX), [TAU_MAX[0], -TAU_MAX[1], 0.0])


def test_plant_applies_the_saturated_torque():
    tau = np.array([2.0, -1.5, 3.0]) * TAU_MAX         # deep in saturation
    # Fine sub-steps, so that the RK4 error (~1e-6 rad for this 5 N m jump at the shipped
    # setting, see the study above) is far below the effect looked for (~1e-3 rad).
    p = Plant(CFG.with_overrides({"simulation.substeps": 32}), Q0)
    x0 = p.x.copy()
    p.step(tau)
    np.testing.assert_allclose(p.tau_applied, saturate(tau, TAU_MAX), rtol=1e-15)
    # The state is the solution with delta(tau), not with tau.
    q = Plant(CFG, Q0)
    ref_sat = ref_run(q, [tau])
    np.testing.assert_allclose(p.x[ANGLES], ref_sat[ANGLES], atol=1e-9)
    x_unsat = x0.copy()
    sol = solve_ivp(lambda t, y: q.derivatives(t, y, tau)[0], (0, DT), x_unsat, method="DOP853",
                    rtol=1e-11, atol=1e-13)
    assert np.abs(sol.y[ANGLES, -1] - p.x[ANGLES]).max() > 1e-4


# ----------------------------------------------------------------------------- (e) disturbance

def test_disturbance_reproducible_for_a_seed():
    t = np.linspace(0, 10, 1001)
    a = Disturbance(CFG.disturbance).series(t)
    b = Disturbance(CFG.disturbance).series(t)
    np.testing.assert_array_equal(a, b)
    other = CFG.with_overrides({"disturbance.seed": CFG.disturbance.seed + 1}).disturbance
    c = Disturbance(other).series(t)
    assert np.abs(a - c).max() > 0.1 * max(CFG.disturbance.force_amplitude)
    # evaluate() and series() are the same function of time.
    np.testing.assert_allclose(Disturbance(CFG.disturbance).evaluate(t[137]), a[137], rtol=1e-13, atol=1e-15)


def test_plant_uses_the_configured_disturbance():
    p = Plant(CFG, Q0)
    d = Disturbance(CFG.disturbance)
    for _ in range(7):
        p.step(holding_torque(Q0))
    np.testing.assert_allclose(p.measure()["disturbance"], d.evaluate(7 * DT), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("seed", [0, 2024, 99991])
def test_disturbance_rms_matches_configuration(seed):
    # Long window (>> 1 / frequency_min and >> 1 / spacing of typical component pairs): the
    # cross terms of the sum of sinusoids average out and the mean square is sum w^2 / 2.
    force, accel = [0.3, 0.7], [1.1, 0.2]
    params = CFG.with_overrides({"disturbance.seed": seed, "disturbance.force_amplitude": force,
                                 "disturbance.base_accel_amplitude": accel}).disturbance
    d = Disturbance(params)
    fs = 10 * params.frequency_max                         # well above Nyquist
    t = np.arange(0.0, 1000.0, 1.0 / fs)
    rms = np.sqrt(np.mean(d.series(t) ** 2, axis=0))
    np.testing.assert_allclose(rms, force + accel, rtol=0.10)


def test_zero_amplitude_disturbance_is_zero():
    d = Disturbance(CFG.with_overrides(NO_DISTURBANCE).disturbance)
    assert np.all(d.series(np.linspace(0, 5, 501)) == 0.0)


# ----------------------------------------------------------------------------- (f) sensors

def test_measure_recomputes_from_state():
    p = Plant(CFG, Q0)
    for tau in open_loop_torques(40, amp=0.5):
        p.step(tau)
    m = p.measure()
    x = p.x
    q, qd = x[SL_Q], x[SL_QD]
    J = ARM.jacobian(q)
    tg = CFG.target
    np.testing.assert_array_equal(m["q"], q)
    np.testing.assert_array_equal(m["qd"], qd)
    np.testing.assert_array_equal(m["theta"], x[SL_TH])
    np.testing.assert_array_equal(m["thetad"], x[SL_THD])
    np.testing.assert_allclose(m["X"], ARM.fk(q), rtol=0, atol=1e-15)
    np.testing.assert_allclose(m["Xd"], J @ qd, rtol=0, atol=1e-14)
    F_e = tg.grasp_stiffness * (ARM.fk(q) - x[SL_PO]) + tg.grasp_damping * (J @ qd - x[SL_VO])
    np.testing.assert_allclose(m["F_e"], F_e, rtol=1e-12, atol=1e-12)
    assert np.abs(F_e).max() > 1e-3                       # the check is not vacuous
    # Accelerometer: J qdd + Jdot qd under the torque last applied, at this instant.
    _, want_Xdd, _ = model_derivatives(CFG, x, p.t, p.tau_applied, p.anchor)
    np.testing.assert_allclose(m["Xdd"], want_Xdd, rtol=1e-9, atol=1e-9)
    assert m["t"] == pytest.approx(40 * DT) and m["k"] == 40
    # The returned arrays are copies: editing them does not touch the plant.
    m["q"][:] = 0.0
    assert np.all(p.x[SL_Q] == q)


def test_reset_restores_initial_state():
    p = Plant(CFG, Q0)
    x0 = p.x.copy()
    for tau in open_loop_torques(20, amp=1.0):
        p.step(tau)
    assert np.abs(p.x - x0).max() > 1e-6
    p.reset()
    np.testing.assert_array_equal(p.x, x0)
    assert p.k == 0 and p.t == 0.0


# ----------------------------------------------------------------------------- (g) bad input

@pytest.mark.parametrize("tau", [
    [np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0, -np.inf],
    [1.0, 2.0], [1.0, 2.0, 3.0, 4.0], [[1.0, 2.0, 3.0]], [],
], ids=["nan", "inf", "-inf", "len2", "len4", "2d", "empty"])
def test_bad_torque_raises(tau):
    p = Plant(CFG, Q0)
    x0 = p.x.copy()
    with pytest.raises(ValueError, match="tau_cmd"):
        p.step(tau)
    # Nothing happened: the state and the clock are unchanged.
    np.testing.assert_array_equal(p.x, x0)
    assert p.k == 0
