"""Disturbance observer (both forms), linear ESO and impedance filter (uam_control.observer).

Model of every observer (observer.py): task velocity x2 = J qd, Xdd = a_u - w with
a_u = J M_c^-1 delta(tau) on the nominal model (M_c = M(q) + J_m). The expected values
below are derived in the comments from the discrete laws the docstrings state, with
gamma = 1 - exp(-l dt):

    paper      w_k = (1 - gamma) w_{k-1} + gamma (a_{k-1} - Xdd_k)
    auxiliary  z_k = z_{k-1} + gamma (a_{k-1} - w_{k-1}),   w_k = z_k - (gamma / dt) x2_k
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from uam_control.config import load_config
from uam_control.controllers import Reference, make_controller
from uam_control.observer import (DisturbanceObserver, ImpedanceFilter, LinearESO, NominalModel,
                                  task_inertia)
from uam_control.trajectory import plan_case
from uam_control.arm import ArmModel
from uam_sim.plant import Plant, saturate
from uam_sim.simulate import make_observer, simulate

pytestmark = pytest.mark.unit

CFG = load_config()
DT = CFG.simulation.dt
TAU_MAX = np.array(CFG.transmission.torque_limit)
MODEL = NominalModel(CFG.arm, CFG.transmission.motor_inertia)
# Independent numpy evaluation of the nominal model (ArmModel with the motor inertia on the
# diagonal), not the compiled path the observer uses.
ARM_C = ArmModel(CFG.arm, extra_joint_inertia=CFG.transmission.motor_inertia)
Q = plan_case(ArmModel(CFG.arm), CFG.case2).q_start      # a realistic fixed pose
GAINS = np.array([50.0, 200.0])                            # a different rate per axis


def nominal_accel(q, tau_cmd):
    """a = J M_c^-1 delta(tau), from ArmModel."""
    return ARM_C.jacobian(q) @ np.linalg.solve(ARM_C.mass_matrix(q), saturate(tau_cmd, TAU_MAX))


def torque_sequence(n, seed=1):
    # Partly beyond the limits (up to 1.5 tau_max), so the observer's own saturation model
    # matters: an observer that used the raw command would not reproduce the rates below.
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.5, 1.5, 3) * TAU_MAX for _ in range(n)]


def run_synthetic(form, w_of_t, n, gains=GAINS, exact_increment=None):
    """Drive an observer at the fixed pose Q with synthetic measurements.

    The task velocity obeys x2_k = x2_{k-1} + dt (a_{k-1} - w) (exact for a disturbance w held
    over the period; ``exact_increment(k)`` overrides the increment) and the joint rates fed
    to the observer are qd = J^+ x2, so that J qd = x2. For the paper form the accelerometer
    reads Xdd_k = a_{k-1} - w(t_k). Returns (w_hat (n, 2), Phi_hat (n, 2), x2 (n, 2)).
    """
    obs = DisturbanceObserver(MODEL, gains, DT, form, TAU_MAX)
    J = ARM_C.jacobian(Q)
    Jp = np.linalg.pinv(J)
    x2 = np.array([0.05, -0.02])
    a_prev = None
    W, P, V = [], [], []
    for k, tau in enumerate(torque_sequence(n)):
        if a_prev is not None:
            inc = exact_increment(k, a_prev) if exact_increment else DT * (a_prev - w_of_t(k * DT))
            x2 = x2 + inc
        Xdd = None if a_prev is None else a_prev - w_of_t(k * DT)
        w_hat, phi_hat = obs.step(Q, Jp @ x2, Xdd)
        obs.command(tau)
        a_prev = nominal_accel(Q, tau)
        W.append(w_hat)
        P.append(phi_hat)
        V.append(x2)
    return np.array(W), np.array(P), np.array(V)


# ----------------------------------------------------------------------------- model

def test_nominal_model_matches_arm_model():
    ev = MODEL.evaluate(Q, [0.3, -0.2, 0.5])
    M_c, J = ARM_C.mass_matrix(Q), ARM_C.jacobian(Q)
    np.testing.assert_allclose(ev["M"], M_c, rtol=1e-12)
    np.testing.assert_allclose(ev["J"], J, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ev["JMinv"], J @ np.linalg.inv(M_c), rtol=1e-10)
    np.testing.assert_allclose(ev["Lam"], task_inertia(M_c, J), rtol=1e-10)
    tau = np.array([0.4, -0.2, 0.1])
    np.testing.assert_allclose(MODEL.applied_acceleration(Q, tau), J @ np.linalg.solve(M_c, tau), rtol=1e-12)


# ----------------------------------------------------------------------------- (a), (b) constant w

@pytest.mark.parametrize("form", ["auxiliary", "paper"])
def test_constant_disturbance_error_decays_at_exact_rate(form):
    # Derivation, constant w, e_k = w_hat_k - w.
    #   auxiliary: w_k - w_{k-1} = gamma (a_{k-1} - w_{k-1}) - (gamma/dt)(x2_k - x2_{k-1})
    #              = gamma (a_{k-1} - w_{k-1}) - gamma (a_{k-1} - w) = -gamma e_{k-1}
    #   paper:     w_k = (1 - gamma) w_{k-1} + gamma (a_{k-1} - (a_{k-1} - w))
    # both: e_k = (1 - gamma) e_{k-1} = exp(-l dt) e_{k-1}. The start is w_hat_0 = 0 (and
    # z_0 = (gamma/dt) x2_0 so that the auxiliary form also starts at 0), so e_0 = -w and
    # e_k = -w exp(-l k dt): per axis, at its own rate.
    w = np.array([3.0, -2.0])
    n = 200
    W, P, _ = run_synthetic(form, lambda t: w, n)
    k = np.arange(n)[:, None]
    expected = w - w * np.exp(-GAINS * k * DT)
    np.testing.assert_allclose(W, expected, rtol=0, atol=1e-9)
    # Each axis at its own rate: after 0.02 s the x error is exp(-1) e_0, the z error exp(-4) e_0.
    e = W[20] - w
    np.testing.assert_allclose(e / -w, np.exp(-GAINS * 0.02), rtol=1e-8)    # [e^-1, e^-4]
    # Phi_hat is the estimate in force units: M_x w_hat, M_x = (J M_c^-1 J^T)^-1.
    Lam = task_inertia(ARM_C.mass_matrix(Q), ARM_C.jacobian(Q))
    np.testing.assert_allclose(P, W @ Lam.T, rtol=1e-9, atol=1e-12)


def test_observer_uses_its_own_saturation_model():
    # Same data, but the observer told the limits are 10x larger: it then computes a from an
    # (almost) unsaturated torque and the estimate is visibly wrong.
    w = np.array([3.0, -2.0])
    obs = DisturbanceObserver(MODEL, GAINS, DT, "paper", 10 * TAU_MAX)
    a_prev = None
    for k, tau in enumerate(torque_sequence(100)):
        Xdd = None if a_prev is None else a_prev - w
        w_hat, _ = obs.step(Q, np.zeros(3), Xdd)
        obs.command(tau)
        a_prev = nominal_accel(Q, tau)
    assert np.abs(w_hat - w).max() > 0.1


def test_paper_form_needs_the_acceleration():
    obs = DisturbanceObserver(MODEL, GAINS, DT, "paper", TAU_MAX)
    obs.step(Q, np.zeros(3))              # first tick: nothing to update yet
    obs.command(np.zeros(3))
    with pytest.raises(ValueError, match="acceleration"):
        obs.step(Q, np.zeros(3))


def test_unknown_form_rejected():
    with pytest.raises(ValueError, match="form"):
        DisturbanceObserver(MODEL, GAINS, DT, "magic", TAU_MAX)


def test_reset_restarts_from_zero():
    w = np.array([3.0, -2.0])
    obs = DisturbanceObserver(MODEL, GAINS, DT, "paper", TAU_MAX)
    obs.step(Q, np.zeros(3))
    obs.command(np.zeros(3))
    w_hat, _ = obs.step(Q, np.zeros(3), nominal_accel(Q, np.zeros(3)) - w)
    assert np.abs(w_hat).max() > 0.1
    obs.reset()
    w_hat, _ = obs.step(Q, np.zeros(3))
    assert np.all(w_hat == 0.0)


# ----------------------------------------------------------------------------- (c) ramp

def test_ramp_disturbance_steady_lag_auxiliary():
    # w(t) = c t. The exact velocity increment over [t_{k-1}, t_k] with a held:
    #   x2_k - x2_{k-1} = dt a_{k-1} - c (t_k^2 - t_{k-1}^2)/2 = dt (a_{k-1} - w(t_{k-1} + dt/2)).
    # Then w_hat_k = w_hat_{k-1} + gamma (w(t_{k-1} + dt/2) - w_hat_{k-1}) and, with
    # e_k = w_hat_k - c t_k:  e_k = (1 - gamma) e_{k-1} - c dt (1 - gamma/2),  e_0 = 0, so
    #   e_k = e_inf (1 - (1 - gamma)^k),   e_inf = -c dt (1 - gamma/2) / gamma.
    # For l dt -> 0, e_inf -> -c/l: the continuous observer's lag (e' = -l e - c).
    c = np.array([40.0, -25.0])
    n = 600
    W, _, _ = run_synthetic("auxiliary", lambda t: c * t, n,
                            exact_increment=lambda k, a: DT * (a - c * ((k - 1) * DT + DT / 2)))
    g = 1 - np.exp(-GAINS * DT)
    e_inf = -c * DT * (1 - g / 2) / g
    k = np.arange(n)[:, None]
    np.testing.assert_allclose(W - c * k * DT, e_inf * (1 - (1 - g) ** k), rtol=0, atol=1e-9)
    # e_inf / (-c/l) = (l dt)(1 - gamma/2)/gamma = 1 + (l dt)^2/12 + O((l dt)^4): within 1 %
    # for l dt <= 0.2 (here 0.05 and 0.2).
    np.testing.assert_allclose(e_inf, -c / GAINS, rtol=0.01)
    np.testing.assert_allclose(e_inf / (-c / GAINS), 1 + (GAINS * DT) ** 2 / 12, rtol=1e-4)


def test_ramp_disturbance_steady_lag_paper():
    # The paper form samples the accelerometer at t_k: Xdd_k = a_{k-1} - c t_k, so
    # w_hat_k = (1 - gamma) w_hat_{k-1} + gamma c t_k and e_k = (1 - gamma)(e_{k-1} - c dt),
    # e_inf = -c dt (1 - gamma)/gamma = -(c/l)(1 - l dt/2 + O((l dt)^2)): half a period less lag.
    c = np.array([40.0, -25.0])
    n = 600
    W, _, _ = run_synthetic("paper", lambda t: c * t, n)
    g = 1 - np.exp(-GAINS * DT)
    e_inf = -c * DT * (1 - g) / g
    k = np.arange(n)[:, None]
    np.testing.assert_allclose(W - c * k * DT, e_inf * (1 - (1 - g) ** k), rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- (d) closed loop

def _closed_loop(cfg, duration):
    """The loop of uam_sim.simulate.simulate (fontsm_dob, case2), recording what the observer
    saw. A paper-form observer runs alongside on the same measurements (it does not act)."""
    dt = cfg.simulation.dt
    plan = plan_case(ArmModel(cfg.arm), cfg.case2)
    plant = Plant(cfg, plan.q_start)
    ctrl = make_controller(cfg, "fontsm_dob")
    ctrl.reset()
    obs = make_observer(cfg)
    d = cfg.controller.dob
    paper = DisturbanceObserver(NominalModel(cfg.arm, cfg.transmission.motor_inertia), d.gain, dt,
                                "paper", cfg.transmission.torque_limit)
    n = int(round(duration / dt)) + 1
    rec = {k: [] for k in ("w_hat", "w_paper", "phi_hat", "Xd", "Xdd", "a", "x", "ua")}
    for k in range(n):
        m = plant.measure()
        w_hat, phi_hat = obs.step(m["q"], m["qd"], m["Xdd"])
        w_p, _ = paper.step(m["q"], m["qd"], m["Xdd"])
        s = plan.sample(k * dt)
        tau = ctrl.step(m["q"], m["qd"], m["F_e"], Reference(s["X_d"], s["Xd_d"], s["Xdd_d"], s["q_d"]),
                        phi_hat=phi_hat)
        obs.command(tau)
        paper.command(tau)
        ua = saturate(tau, TAU_MAX)
        for key, val in (("w_hat", w_hat), ("w_paper", w_p), ("phi_hat", phi_hat), ("Xd", m["Xd"]),
                         ("Xdd", m["Xdd"]), ("a", nominal_accel(m["q"], tau)), ("x", plant.x.copy()),
                         ("ua", ua)):
            rec[key].append(val)
        if k < n - 1:
            plant.step(tau)
    return plant, {k: np.array(v) for k, v in rec.items()}


def _filter(u, g):
    """Exact-rate first-order low-pass at the samples: y_0 = 0, y_k = (1-g) y_{k-1} + g u_k."""
    y = np.zeros_like(u)
    for k in range(1, len(u)):
        y[k] = (1 - g) * y[k - 1] + g * u[k]
    return y


CL_DURATION = 0.5


@pytest.fixture(scope="module")
def closed_loop_run():
    """FONTSM-DOB, Case 2, 0.5 s, the shipped configuration (disturbance on, saturation, the
    flexible joints and the contact all inside the lumped disturbance)."""
    return _closed_loop(CFG, CL_DURATION)


@pytest.mark.closed_loop
def test_observer_is_a_low_pass_of_the_true_disturbance(closed_loop_run):
    """The true lumped disturbance is w(t) = a_u(t) - Xdd(t), with a_u = J M_c^-1 delta(tau)
    and Xdd the plant's gripper acceleration. On the closed-loop data:

    1. paper form = exact-rate low-pass (time constant 1/l) of the accelerometer samples
       w_k = a_{k-1} - Xdd_k (its law, on real data), to rounding;
    2. auxiliary form = exact-rate low-pass of the period-mean disturbance
       wbar_k = a_{k-1} - (x2_k - x2_{k-1})/dt, x2 the plant's true task velocity, to rounding
       (from the module docstring: w_k - w_{k-1} = g (a_{k-1} - w_{k-1}) - (g/dt)(x2_k - x2_{k-1})
       = g (wbar_k - w_{k-1})).
    The continuous-time comparison is test_observer_matches_continuous_filter (slow).
    """
    _, r = closed_loop_run
    l = np.array(CFG.controller.dob.gain)
    g = 1 - np.exp(-l * DT)
    n = len(r["w_hat"])

    # The loop of _closed_loop is simulate()'s loop: the same estimate reaches the controller.
    res = simulate(CFG, case="case2", controller="fontsm_dob", duration=CL_DURATION)
    assert len(res.t) == n
    np.testing.assert_allclose(res.phi_hat, r["phi_hat"], rtol=0, atol=1e-12)

    scale = max(1.0, np.abs(r["w_hat"]).max())
    w_samp = np.zeros((n, 2))
    w_samp[1:] = r["a"][:-1] - r["Xdd"][1:]
    np.testing.assert_allclose(r["w_paper"], _filter(w_samp, g), rtol=0, atol=1e-10 * scale)
    w_bar = np.zeros((n, 2))
    w_bar[1:] = r["a"][:-1] - np.diff(r["Xd"], axis=0) / DT
    np.testing.assert_allclose(r["w_hat"], _filter(w_bar, g), rtol=0, atol=1e-10 * scale)
    # Not vacuous: the disturbance is large and varied (cable modes, contact, the input).
    assert np.all(np.std(w_bar[1:], axis=0) > 0.1)


@pytest.mark.closed_loop
@pytest.mark.slow
def test_observer_matches_continuous_filter(closed_loop_run):
    """Auxiliary form vs the continuous first-order filter w_c' = l (w(t) - w_c) of the
    continuous w(t) = a_u(q(t)) - Xdd(t), integrated alongside the plant (DOP853 per period
    from the plant's state, the torque held).

    Per period the two laws differ by
        rho_k = int_0^dt l e^{-l(dt-u)} (a_{k-1} - a_u(u)) du
              + int_0^dt (l e^{-l(dt-u)} - g/dt) (Xdd(u) - c_k) du
    (the two kernels have the same integral g, so any constant c_k can be subtracted), so
        |rho_k| <= g max|a_u - a_{k-1}| + kappa max|Xdd - c_k|,
        kappa = int_0^dt |l e^{-l v} - g/dt| dv = 2 (1 - g/(l dt) - g v*/dt),
        v* = ln(l dt / g) / l (where the kernels cross),
    and D_k = w_hat_k - w_c(t_k) obeys D_k = (1-g) D_{k-1} + rho_k: |D_k| <= B_k with
    B_k = (1-g) B_{k-1} + bound(rho_k). The maxima over each period are taken on 11 points of
    the dense output, so the bound is inflated by 1.5 for the points in between.
    """
    plant, r = closed_loop_run
    l = np.array(CFG.controller.dob.gain)
    g = 1 - np.exp(-l * DT)
    n = len(r["w_hat"])
    scale = max(1.0, np.abs(r["w_hat"]).max())
    # a_u from the nominal model's fast path (equal to ArmModel's to rounding:
    # test_nominal_model_matches_arm_model), for speed.
    v_star = np.log(l * DT / g) / l
    kappa = 2 * (1 - g / (l * DT) - g * v_star / DT)
    w_c = np.zeros((n, 2))
    bound = np.zeros((n, 2))
    for k in range(1, n):
        ua, a_prev = r["ua"][k - 1], r["a"][k - 1]
        t0 = (k - 1) * DT

        def rhs(t, y):
            dx, _, Xdd, _ = plant.derivatives(t, y[:16], ua)
            a_u = MODEL.evaluate(y[:3], y[3:6])["JMinv"] @ ua
            return np.concatenate([dx, l * (a_u - Xdd - y[16:])])

        sol = solve_ivp(rhs, (t0, t0 + DT), np.concatenate([r["x"][k - 1], w_c[k - 1]]),
                        method="DOP853", rtol=1e-9, atol=1e-10, dense_output=True)
        assert sol.success
        w_c[k] = sol.y[16:, -1]
        ts = t0 + np.linspace(0, DT, 11)
        Y = sol.sol(ts)
        Xdd = np.array([plant.derivatives(t, Y[:16, i], ua)[2] for i, t in enumerate(ts)])
        a_u = np.array([MODEL.evaluate(Y[:3, i], Y[3:6, i])["JMinv"] @ ua for i in range(len(ts))])
        half_range = 0.5 * (Xdd.max(axis=0) - Xdd.min(axis=0))
        rho = g * np.abs(a_u - a_prev).max(axis=0) + kappa * half_range
        bound[k] = (1 - g) * bound[k - 1] + 1.5 * rho
    diff = np.abs(r["w_hat"] - w_c)
    rms_w = np.sqrt(np.mean(w_c ** 2, axis=0))
    print(f"\nclosed loop: max|w_hat - w_c| = {diff.max(axis=0)}, bound max = {bound.max(axis=0)}, "
          f"rms w_c = {rms_w}")
    assert np.all(diff <= bound + 1e-9 * scale)
    # And the estimate is close to the filtered truth, not just within a loose bound: the
    # deviation is a small fraction of the disturbance it estimates.
    assert np.all(diff.max(axis=0) < 0.1 * rms_w)


# ----------------------------------------------------------------------------- (e) LESO

def _double_integrator(eso, f, a_of_k, n, x0, v0):
    """x'' = a + f, a held over each period: exact samples x_k, v_k; ESO fed y_k = x_k."""
    x, v = np.array(x0, float), np.array(v0, float)
    eso.reset(x, v)
    Z, X, V = [], [], []
    for k in range(n):
        a = a_of_k(k)
        acc = a + f
        x = x + DT * v + 0.5 * DT ** 2 * acc
        v = v + DT * acc
        Z.append(eso.step(x, a))
        X.append(x)
        V.append(v)
    return np.array(Z), np.array(X), np.array(V)


WO = np.array([500.0, 150.0])
F_CONST = np.array([3.0, -2.0])


def test_leso_triple_pole_transient_exact():
    # With a = -f the true motion has zero acceleration: y is linear between samples, which is
    # exactly the ESO's first-order hold, so the sampled ESO is the continuous one.
    # Estimation error e = [x, x', f] - z obeys e' = A_e e, det(sI - A_e) = (s + w)^3 (the
    # bandwidth gains 3w, 3w^2, w^3). Starting from z = [x0, v0, 0], e(0) = [0, 0, f]:
    #   E3 = f (s^2 + 3ws + 3w^2)/(s+w)^3 -> e3 = f e^{-tau} (1 + tau + tau^2/2)
    #   E2 = f (s + 3w)/(s+w)^3          -> e2 = f e^{-tau} (tau + tau^2) / w
    #   E1 = f / (s+w)^3                  -> e1 = f tau^2 e^{-tau} / (2 w^2),  tau = w t.
    n = 200
    eso = LinearESO(WO, DT)
    Z, X, V = _double_integrator(eso, F_CONST, lambda k: -F_CONST, n, [0.1, 0.2], [0.5, -0.3])
    tau = np.outer(np.arange(1, n + 1) * DT, WO)
    e3 = F_CONST * np.exp(-tau) * (1 + tau + tau ** 2 / 2)
    e2 = F_CONST * np.exp(-tau) * (tau + tau ** 2) / WO
    e1 = F_CONST * tau ** 2 * np.exp(-tau) / (2 * WO ** 2)
    np.testing.assert_allclose(F_CONST - Z[:, :, 2], e3, rtol=0, atol=1e-9)
    np.testing.assert_allclose(V - Z[:, :, 1], e2, rtol=0, atol=1e-11)
    np.testing.assert_allclose(X - Z[:, :, 0], e1, rtol=0, atol=1e-12)


@pytest.mark.parametrize("accel", ["constant", "sine"])
def test_leso_converges_after_ten_time_constants(accel):
    # General input: y is not linear between samples any more, the first-order hold of y
    # deviates from it by delta = -(c/2) s (s - dt) (c = a + f, s = time into the period),
    # a periodic signal with Fourier series (c dt^2/2)[1/6 - sum_n cos(2 pi n s/dt)/(pi n)^2].
    # The mean goes to z1 only (DC gain of y -> z3 is 0). The harmonics reach z3 through
    # H3(s) = w^3 s^2/(s + w)^3, |H3(j omega)| <= w^3/omega, so the steady bias is at most
    #   B3 = sum_n (w^3 dt/(2 pi n)) c dt^2/(2 pi^2 n^2) = zeta(3) c w^3 dt^3 / (4 pi^3).
    # After t = 10/w the initial-condition transient is at most |f| e^{-10} (1 + 10 + 50)
    # = 2.8e-3 |f| (triple pole, above). Bound: transient + 2 B3 (the factor 2 covers the slow
    # variation of c for the sine input and the transient of the forced part).
    n = int(round(40 / WO.min() / DT))
    if accel == "constant":
        a_of_k = lambda k: np.array([1.0, 1.5])                            # noqa: E731
    else:
        a_of_k = lambda k: 5.0 * np.sin(2 * np.pi * 3.0 * k * DT) * np.ones(2)  # noqa: E731
    eso = LinearESO(WO, DT)
    Z, X, V = _double_integrator(eso, F_CONST, a_of_k, n, [0.1, 0.2], [0.5, -0.3])
    c_max = np.max([np.abs(a_of_k(k) + F_CONST) for k in range(n)], axis=0)
    zeta3 = 1.2020569031595942
    B3 = zeta3 * c_max * (WO * DT) ** 3 / (4 * math.pi ** 3)
    t = np.arange(1, n + 1) * DT
    for i, w in enumerate(WO):
        after = t >= 10 / w
        tau = w * t[after]
        transient = abs(F_CONST[i]) * np.exp(-tau) * (1 + tau + tau ** 2 / 2)
        err = np.abs(Z[after, i, 2] - F_CONST[i])
        assert np.all(err <= transient + 2 * B3[i]), (i, err.max(), B3[i])
        # Position and velocity: far below the quantities they estimate.
        assert np.abs(Z[after, i, 0] - X[after, i]).max() < c_max[i] * DT ** 2
        assert np.abs(Z[after, i, 1] - V[after, i]).max() < 1e-3 * np.abs(V[:, i]).max()
    # At the end (t >= 40/w), only the bias remains.
    assert np.all(np.abs(Z[-1, :, 2] - F_CONST) <= 2 * B3)


# ----------------------------------------------------------------------------- (f) impedance

def _step_response(m, b, k, F, t):
    """dX, dX', dX'' of m x'' + b x' + k x = F (step at t = 0, from rest).

    Roots p1, p2 of m s^2 + b s + k. Distinct: x = F/k [1 + (p2 e^{p1 t} - p1 e^{p2 t})/(p1 - p2)]
    (x(0) = 0, x'(0) = 0); repeated p = -w: x = F/k [1 - (1 + w t) e^{-w t}].
    """
    disc = b * b - 4 * m * k
    if abs(disc) <= 1e-12 * b * b:
        w = b / (2 * m)
        e = np.exp(-w * t)
        return (F / k * (1 - (1 + w * t) * e), F / k * w * w * t * e, F / k * w * w * (1 - w * t) * e)
    sq = np.sqrt(complex(disc))
    p1, p2 = (-b + sq) / (2 * m), (-b - sq) / (2 * m)
    e1, e2 = np.exp(p1 * t), np.exp(p2 * t)
    x = F / k * (1 + (p2 * e1 - p1 * e2) / (p1 - p2))
    xd = F / k * (p1 * p2) * (e1 - e2) / (p1 - p2)
    xdd = F / k * (p1 * p2) * (p1 * e1 - p2 * e2) / (p1 - p2)
    return x.real, xd.real, xdd.real


@pytest.mark.parametrize("params", [
    "shipped",
    ((2.0, 0.5), (4.0, 30.0), (50.0, 100.0)),     # x under-damped (zeta 0.2), z over-damped (2.1)
], ids=["shipped", "under_over"])
def test_impedance_step_response_exact(params):
    if params == "shipped":
        imp = CFG.impedance
        m, b, k = np.array(imp.mass), np.array(imp.damping), np.array(imp.stiffness)
    else:
        m, b, k = (np.array(p) for p in params)
    F = np.array([2.0, -3.0])
    filt = ImpedanceFilter(m, b, k, DT)
    n = 800
    out = np.array([filt.step(F) for _ in range(n)])          # (n, 3, 2): dX, dXd, dXdd
    t = np.arange(n) * DT
    # The force measured at tick j is held over [t_j, t_{j+1}): a step at t = 0 from rest is
    # the continuous step response, sampled exactly (matrix exponential) at every tick.
    for i in range(2):
        x, xd, xdd = _step_response(m[i], b[i], k[i], F[i], t)
        scale = abs(F[i]) / k[i]
        np.testing.assert_allclose(out[:, 0, i], x, rtol=0, atol=1e-12 * max(scale, 1))
        np.testing.assert_allclose(out[:, 1, i], xd, rtol=0, atol=1e-11 * max(scale, 1))
        np.testing.assert_allclose(out[:, 2, i], xdd, rtol=0, atol=1e-10 * max(abs(F[i]) / m[i], 1))


def test_impedance_constant_force_steady_state():
    # Eq. (12) at rest: K_x (X_d - X) = F_e, i.e. X = X_r = X_d - dX with dX = F/K_x.
    imp = CFG.impedance
    K = np.array(imp.stiffness)
    F = np.array([2.0, -3.0])
    filt = ImpedanceFilter(imp.mass, imp.damping, imp.stiffness, DT)
    for _ in range(int(round(5.0 / DT))):
        dX, dXd, dXdd = filt.step(F)
    np.testing.assert_allclose(dX, F / K, rtol=1e-9)
    np.testing.assert_allclose(dXd, 0.0, atol=1e-9)
    np.testing.assert_allclose(dXdd, 0.0, atol=1e-7)
    X_d = np.array([0.3, 0.2])
    np.testing.assert_allclose(K * (X_d - (X_d - dX)), F, rtol=1e-9)
    filt.reset()
    dX, dXd, _ = filt.step(F)
    assert np.all(dX == 0.0) and np.all(dXd == 0.0)      # starts at rest after reset


def test_impedance_uses_force_of_this_tick_for_acceleration():
    # dX'' at tick k uses F_k (the state is advanced with F_{k-1}): at tick 0, dX'' = F_0/M_x.
    imp = CFG.impedance
    filt = ImpedanceFilter(imp.mass, imp.damping, imp.stiffness, DT)
    _, _, dXdd = filt.step([1.0, 2.0])
    np.testing.assert_allclose(dXdd, np.array([1.0, 2.0]) / np.array(imp.mass), rtol=1e-15)
