"""The benchmark's baseline controllers (computed-torque impedance, with and without the
observer, and super-twisting) do what docs/controllers.md writes, checked against the arm's
Python model (uam_control.arm.ArmModel), not the compiled terms the steps use."""
import numpy as np
import pytest

from uam_control import kernels as kn
from uam_control.config import load_config
from uam_control.controllers import Reference, make_controller
from uam_control.observer import NominalModel
from uam_sim.simulate import simulate

pytestmark = pytest.mark.unit

CFG = load_config()
RNG = np.random.default_rng(7)


def _states(n):
    """Poses around the Case 2 start, with joint rates, and a reference near the gripper."""
    for _ in range(n):
        q = np.array([-0.47, 0.56, 0.70]) + RNG.uniform(-0.3, 0.3, 3)
        qd = RNG.uniform(-2.0, 2.0, 3)
        X_d = np.array([0.48, 0.16]) + RNG.uniform(-0.02, 0.02, 2)
        ref = Reference(X_d, RNG.uniform(-0.2, 0.2, 2), RNG.uniform(-1.0, 1.0, 2), q.copy())
        yield q, qd, ref, RNG.uniform(-15.0, 15.0, 2)


def _model_terms(q, qd):
    """M_c, J, Jdot qd and h = C qd + G (gravity arm.gravity) of the nominal model, in numpy."""
    arm = NominalModel(CFG.arm, CFG.transmission.motor_inertia).arm
    M = arm.mass_matrix(q)
    J = arm.jacobian(q)
    h = arm.coriolis_matrix(q, qd) @ qd + arm.gravity(q, np.array(CFG.arm.gravity))
    return M, J, arm.jacobian_dot(q, qd) @ qd, h


def _pd(ctrl, info, ref, q, qd):
    """K_p e + K_d e' + Xdd_r of the first tick (no force yet: X_r = X_d, Xdd_r = Xdd_d)."""
    p = getattr(CFG.controller, ctrl.name)
    w, z = np.array(p.omega), np.array(p.zeta)
    arm = NominalModel(CFG.arm, CFG.transmission.motor_inertia).arm
    X, Xd = arm.fk(q), arm.jacobian(q) @ qd
    return ref.Xdd_d + 2 * z * w * (ref.Xd_d - Xd) + w * w * (ref.X_d - X)


def test_computed_torque_cancels_the_nominal_models_part_of_the_disturbance():
    for q, qd, ref, _ in _states(20):
        c = make_controller(CFG, "computed_torque")
        c.step(q, qd, np.zeros(2), ref)
        info = c.out.info
        M, J, jdqd, h = _model_terms(q, qd)
        w_model = J @ np.linalg.solve(M, h) - jdqd
        np.testing.assert_allclose(info[kn.IN_WHAT:kn.IN_WHAT + 2], w_model, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(info[kn.IN_ACMD:kn.IN_ACMD + 2], _pd(c, info, ref, q, qd) + w_model,
                                   rtol=1e-9, atol=1e-9)
        # u = M_x a_cmd: inverse dynamics in task space
        Mx = np.linalg.inv(J @ np.linalg.solve(M, J.T))
        np.testing.assert_allclose(info[kn.IN_U:kn.IN_U + 2], Mx @ info[kn.IN_ACMD:kn.IN_ACMD + 2],
                                   rtol=1e-9, atol=1e-9)


def test_computed_torque_with_the_observer_takes_its_estimate_instead_of_the_model():
    for q, qd, ref, phi in _states(20):
        c = make_controller(CFG, "computed_torque_dob")
        c.step(q, qd, np.zeros(2), ref, phi_hat=phi)
        info = c.out.info
        M, J, _, _ = _model_terms(q, qd)
        w_hat = J @ np.linalg.solve(M, J.T) @ phi            # M_x^-1 Phi_hat
        np.testing.assert_allclose(info[kn.IN_WHAT:kn.IN_WHAT + 2], w_hat, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(info[kn.IN_ACMD:kn.IN_ACMD + 2], _pd(c, info, ref, q, qd) + w_hat,
                                   rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(info[kn.IN_PHIHAT:kn.IN_PHIHAT + 2], phi, rtol=1e-9, atol=1e-9)


def test_super_twisting_law_and_its_integral_term():
    p = CFG.controller.super_twisting
    lam, k1, k2 = (np.array(v) for v in (p.lam, p.k1, p.k2))
    dt = CFG.simulation.dt
    arm = NominalModel(CFG.arm, CFG.transmission.motor_inertia).arm
    c = make_controller(CFG, "super_twisting")
    v = np.zeros(2)
    for q, qd, ref, _ in _states(30):      # one controller, 30 ticks: v carries over
        c.step(q, qd, np.zeros(2), ref)
        info = c.out.info
        Xr, Xdr = info[kn.IN_XR:kn.IN_XR + 2], info[kn.IN_XDR:kn.IN_XDR + 2]
        e = Xr - arm.fk(q)
        ed = Xdr - arm.jacobian(q) @ qd
        s = ed + lam * e
        np.testing.assert_allclose(info[kn.IN_S:kn.IN_S + 2], s, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(info[kn.IN_WHAT:kn.IN_WHAT + 2], v, rtol=1e-12, atol=1e-12)
        # X_dd_r: the filter's acceleration is not in info; with F_e = 0 throughout the
        # filter stays at rest, so X_dd_r = X_dd_d
        a = ref.Xdd_d + lam * ed + k1 * np.sqrt(np.abs(s)) * np.sign(s) + v
        np.testing.assert_allclose(info[kn.IN_ACMD:kn.IN_ACMD + 2], a, rtol=1e-9, atol=1e-9)
        v = v + dt * k2 * np.sign(s)
    c.reset()
    assert np.all(c.S.v == 0.0)


def test_super_twistings_integral_term_finds_the_lumped_disturbance():
    """On Case 2 the plant's lumped w (gravity, cables, hover motion, the external
    disturbance) is what v converges to: after the first second, M_x v (reported as Phi_hat)
    stays within 10 % of the size of the disturbance observer's estimate of the same plant's
    w (the FONTSM-DOB run), on average over the run."""
    r = simulate(CFG, case="case2", controller="super_twisting")
    fo = simulate(CFG, case="case2", controller="fontsm_dob")
    late = r.t > 1.0
    # FONTSM-DOB's observer estimate of the same plant's w, in force units; v times M_x is
    # what super-twisting reports as Phi_hat
    err = np.abs(r.phi_hat[late] - fo.phi_hat[late])
    scale = np.abs(fo.phi_hat[late]).max(axis=0)
    assert np.all(scale > 1.0)                      # a disturbance worth finding
    assert np.all(err.mean(axis=0) < 0.1 * scale), (err.mean(axis=0), scale)
