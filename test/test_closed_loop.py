"""Closed-loop behaviour of the built-in controllers through the in-process simulator."""
import math

import numpy as np
import pytest

from uam_control import registry
from uam_control.config import load_config
from uam_control.controllers import Reference, make_controller
from uam_control.controllers.fontsm import FONTSM
from uam_control.metrics import rmse, saturation_fraction
from uam_control.observer import NominalModel
from uam_sim.simulate import simulate

pytestmark = pytest.mark.closed_loop

CFG = load_config()
CONTROLLERS = tuple(n for n in registry.names() if registry.is_builtin(n))


@pytest.fixture(scope="module")
def full_runs():
    """Both cases, all controllers, the documented (tuned) profile, full 5 s."""
    return {(case, c): simulate(CFG, case=case, controller=c) for case in ("case1", "case2") for c in CONTROLLERS}


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case1", "case2"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_runs_finite_and_without_sustained_saturation(full_runs, case, controller):
    r = full_runs[(case, controller)]
    for name in r.ARRAY_FIELDS:
        assert np.all(np.isfinite(getattr(r, name))), name
    # Sustained saturation: commanded torque at 95% of its limit after the first 0.5 s.
    late = r.t >= 0.5
    sat = saturation_fraction(r.tau[late], np.array(CFG.transmission.torque_limit))
    assert np.all(sat < 0.01), sat


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_case2_tracks_the_impedance_reference(full_runs, controller):
    r = full_runs[("case2", controller)]
    # The path is 0.28 m long; every controller keeps the inner-loop error well below 1 mm.
    assert np.all(rmse(r.tracking_error) < 1e-3)
    assert np.all(np.abs(r.tracking_error[-1]) < 1e-3)
    # The gripper ends at the goal displaced by the impedance: the contact force is real.
    assert np.linalg.norm(r.F_e[-1]) > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_case1_settles_at_the_impedance_equilibrium(full_runs, controller):
    # Eq. (12) at rest: K_x (X_d - X) = F_e, so X = X_d - F_e / K_x. The contact force comes from
    # the tether, F_e = K_e (X - anchor) at rest, a second, independent relation.
    r = full_runs[("case1", controller)]
    K = np.array(CFG.impedance.stiffness)
    X_end = r.X[-500:].mean(axis=0)
    F_end = r.F_e[-500:].mean(axis=0)
    np.testing.assert_allclose(X_end, r.Xd[-1] - F_end / K, atol=1e-3)
    anchor = r.X[0] + np.array(CFG.target.anchor_offset)
    np.testing.assert_allclose(F_end, CFG.target.stiffness * (X_end - anchor), atol=0.1)


def test_same_inputs_same_outputs():
    a = simulate(CFG, case="case2", controller="fontsm_dob", duration=0.2)
    b = simulate(CFG, case="case2", controller="fontsm_dob", duration=0.2)
    for name in a.ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_another_seed_gives_another_disturbance():
    a = simulate(CFG, case="case2", controller="fontsm", duration=0.1)
    b = simulate(CFG.with_overrides({"disturbance.seed": CFG.disturbance.seed + 1}), case="case2",
                 controller="fontsm", duration=0.1)
    assert np.max(np.abs(a.disturbance - b.disturbance)) > 0.05


def test_the_observer_cuts_the_error_of_a_disturbance_inside_its_bandwidth():
    # Same surface and reaching-law gains with and without the DOB, a 3 N RMS force disturbance in
    # 2-5 Hz (12-31 rad/s): well inside the observer bandwidth l (~90 rad/s, tuned profile), so the
    # estimate follows it with a small lag and u_eq cancels most of it; FONTSM alone must reject it
    # with its reaching law. (Very slow disturbances are rejected by the fractional integral term
    # of the surface anyway, so a constant push would not show the observer's benefit.)
    over = {"disturbance.force_amplitude": [3.0, 3.0], "disturbance.base_accel_amplitude": [0.0, 0.0],
            "disturbance.frequency_min": 2.0, "disturbance.frequency_max": 5.0}
    cfg = CFG.with_overrides(over)
    assert min(cfg.controller.dob.gain) > 2 * np.pi * 5.0 * 2
    same = {f"controller.fontsm.{k}": list(getattr(cfg.controller.fontsm_dob, k)) for k in ("k", "eta", "h")}
    cfg = cfg.with_overrides(same)
    with_dob = simulate(cfg, case="case2", controller="fontsm_dob", duration=1.0)
    without = simulate(cfg, case="case2", controller="fontsm", duration=1.0)
    assert np.all(rmse(with_dob.tracking_error[200:]) < rmse(without.tracking_error[200:]) / 3)


def test_nullspace_torque_gives_no_task_acceleration():
    # tau = J^T u + (I - J^T Jbar^T) tau0: the second part must not accelerate the gripper on the
    # nominal model, J M^-1 (I - J^T Jbar^T) = 0, for any pose.
    model = NominalModel(CFG.arm, CFG.transmission.motor_inertia)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-1, 1.5, size=3)
        ev = model.evaluate(q, np.zeros(3))
        JbarT = ev["Lam"] @ ev["JMinv"]
        P = np.eye(3) - ev["J"].T @ JbarT
        np.testing.assert_allclose(ev["JMinv"] @ P, 0.0, atol=1e-10)
        # and the task part gives exactly the commanded acceleration: J M^-1 J^T M_x a = a
        a = rng.normal(size=2)
        np.testing.assert_allclose(ev["JMinv"] @ ev["J"].T @ ev["Lam"] @ a, a, rtol=1e-10)


def test_unknown_controller_is_refused():
    with pytest.raises(ValueError, match="controller.algorithm"):
        make_controller(CFG, "pid")


@pytest.mark.parametrize("scheme", ["bdf2", "backward"])
def test_caputo_and_rl_differ_by_the_initial_value_term(scheme):
    # With e(0) != 0 (a step), D^r_RL g - D^r_C g = g(0) t^-r / Gamma(1 - r); in discrete time,
    # as we compute it, the difference at tick k is the same difference (backward, or BDF2
    # from k = 2) of I^mu applied to the constant g0, I^mu g0 = g0 t^mu / Gamma(1 + mu):
    #   backward  g0 (t_k^mu - t_{k-1}^mu) / (Gamma(1 + mu) dt)
    #   bdf2      g0 (3 t_k^mu - 4 t_{k-1}^mu + t_{k-2}^mu) / (2 Gamma(1 + mu) dt)
    # mu = 1 - r. Feed both variants the same constant error and compare their accelerations
    # a_cmd at each tick.
    def run(deriv):
        cfg = CFG.with_overrides({"controller.fontsm.fractional_derivative": deriv,
                                  "controller.fontsm.fractional_difference": scheme})
        c = FONTSM(cfg)
        c.reset()
        q = np.array([0.0, 0.9, 0.9])
        X = c.model.evaluate(q, np.zeros(3))["X"]
        e0 = np.array([0.04, -0.01])
        ref = Reference(X + e0, np.zeros(2), np.zeros(2), q)
        out = []
        for _ in range(6):
            c.step(q, np.zeros(3), np.zeros(2), ref)
            out.append(c.info["a_cmd"].copy())
        return np.array(out), c

    a_rl, c = run("riemann_liouville")
    a_c, _ = run("caputo")
    r = np.array(CFG.controller.fontsm.r)
    mu = 1 - r
    beta = np.array(CFG.controller.fontsm.beta)
    g0 = np.sign([0.04, -0.01]) * np.abs([0.04, -0.01]) ** beta
    dt = CFG.simulation.dt
    k_gain = np.array(CFG.controller.fontsm.k)
    gam = np.array([math.gamma(1 + m) for m in mu])
    for k in range(1, 6):
        t1, t0 = k * dt, (k - 1) * dt
        if scheme == "bdf2" and k >= 2:
            tm = (k - 2) * dt
            diff = (3 * t1 ** mu - 4 * t0 ** mu + tm ** mu) / 2
        else:
            diff = t1 ** mu - t0 ** mu
        expected = k_gain * g0 * diff / (gam * dt)
        np.testing.assert_allclose(a_rl[k] - a_c[k], expected, rtol=1e-6)
    # the term is large at the first tick: the reason Caputo is the default
    assert np.all(np.abs(a_rl[1] - a_c[1]) > 10 * np.abs(a_rl[5] - a_c[5]) / 3)


@pytest.mark.slow
def test_paper_gains_are_not_usable_at_1khz_on_this_model():
    # Table 2's h = 5000 gives h dt = 5 > 2: the discrete reaching law s+ = (1 - h dt) s is
    # unstable, so the paper profile either blows up or pins the torque at its limits.
    cfg = load_config(profile="paper")
    r = simulate(cfg, case="case2", controller="fontsm_dob", duration=0.5)
    sat = saturation_fraction(r.tau, np.array(cfg.transmission.torque_limit))
    tuned = simulate(CFG, case="case2", controller="fontsm_dob", duration=0.5)
    assert np.max(sat) > 0.2
    assert np.mean(rmse(r.tracking_error)) > 10 * np.mean(rmse(tuned.tracking_error))
