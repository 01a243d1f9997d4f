"""Arm model: kinematics and dynamics invariants (numpy only)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from uam_control.config import load_config
from uam_control.arm import ArmModel

pytestmark = pytest.mark.unit

CFG = load_config()
ARM = ArmModel(CFG.arm)
ARM_M = ArmModel(CFG.arm, extra_joint_inertia=CFG.transmission.motor_inertia)

angles = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array)
rates = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).map(np.array)


def test_fk_known_poses():
    # Straight out along body x: base + (a1 + a2 + a3 + tool) [1, 0].
    a = CFG.arm
    reach = sum(a.link_lengths) + a.tool_length
    np.testing.assert_allclose(ARM.fk([0, 0, 0]), np.add(a.base_position, [reach, 0.0]), atol=1e-15)
    # Joint 1 at +90 degrees turns the arm toward +z (down): the joint axis is body -y.
    np.testing.assert_allclose(ARM.fk([np.pi / 2, 0, 0]), np.add(a.base_position, [0.0, reach]), atol=1e-15)
    # Elbow folded back at 180 degrees: link 1 out, link 2 back, link 3 + tool out again.
    l1, l2, l3 = a.link_lengths
    np.testing.assert_allclose(ARM.fk([0, np.pi, np.pi]), np.add(a.base_position, [l1 - l2 + l3 + a.tool_length, 0]),
                               atol=1e-15)


@given(angles)
@settings(max_examples=50, deadline=None)
def test_jacobian_matches_finite_differences(q):
    eps = 1e-6
    J_fd = np.column_stack([(ARM.fk(q + eps * e) - ARM.fk(q - eps * e)) / (2 * eps) for e in np.eye(3)])
    np.testing.assert_allclose(ARM.jacobian(q), J_fd, atol=1e-8)


@given(angles, rates)
@settings(max_examples=50, deadline=None)
def test_jacobian_dot_matches_finite_differences(q, qd):
    eps = 1e-6
    Jd_fd = (ARM.jacobian(q + eps * qd) - ARM.jacobian(q - eps * qd)) / (2 * eps)
    np.testing.assert_allclose(ARM.jacobian_dot(q, qd), Jd_fd, atol=1e-7)


@given(angles)
@settings(max_examples=50, deadline=None)
def test_mass_matrix_symmetric_positive_definite(q):
    M = ARM.mass_matrix(q)
    np.testing.assert_allclose(M, M.T, atol=1e-15)
    assert np.linalg.eigvalsh(M).min() > 0


@given(angles, rates)
@settings(max_examples=50, deadline=None)
def test_mdot_minus_2c_is_skew(q, qd):
    # Mdot from finite differences along qd, not from C: an independent check.
    eps = 1e-6
    Mdot = (ARM_M.mass_matrix(q + eps * qd) - ARM_M.mass_matrix(q - eps * qd)) / (2 * eps)
    S = Mdot - 2 * ARM_M.coriolis_matrix(q, qd)
    np.testing.assert_allclose(S, -S.T, atol=1e-7)


@given(angles)
@settings(max_examples=30, deadline=None)
def test_gravity_is_gradient_of_potential(q):
    eps = 1e-6
    G_fd = np.array([(ARM.potential_energy(q + eps * e) - ARM.potential_energy(q - eps * e)) / (2 * eps)
                     for e in np.eye(3)])
    np.testing.assert_allclose(ARM.gravity(q), G_fd, atol=1e-8)


@given(angles, rates, rates, st.lists(st.floats(-10, 10), min_size=2, max_size=2).map(np.array))
@settings(max_examples=50, deadline=None)
def test_recursive_newton_euler_agrees_with_lagrangian_terms(q, qd, qdd, f):
    for model in (ARM, ARM_M):
        expected = (model.mass_matrix(q) @ qdd + model.coriolis_matrix(q, qd) @ qd + model.gravity(q)
                    + model.jacobian(q).T @ f)
        np.testing.assert_allclose(model.inverse_dynamics(q, qd, qdd, f_tip=f), expected, atol=1e-10)


def test_terms_matches_individual_methods():
    rng = np.random.default_rng(1)
    q, qd = rng.normal(size=3), rng.normal(size=3)
    M, h, X, Xd, J, Jdqd = ARM_M.terms(q, qd)
    np.testing.assert_allclose(M, ARM_M.mass_matrix(q), atol=1e-15)
    np.testing.assert_allclose(h, ARM_M.coriolis_matrix(q, qd) @ qd + ARM_M.gravity(q), atol=1e-14)
    np.testing.assert_allclose(X, ARM_M.fk(q), atol=1e-15)
    np.testing.assert_allclose(Xd, ARM_M.jacobian(q) @ qd, atol=1e-14)
    np.testing.assert_allclose(Jdqd, ARM_M.jacobian_dot(q, qd) @ qd, atol=1e-14)


def test_energy_conserved_by_unforced_undamped_arm():
    # qdd = M^-1 (-C qd - G): the total energy T + V is a constant of motion.
    def f(t, x):
        q, qd = x[:3], x[3:]
        M, h, *_ = ARM.terms(q, qd)
        return np.concatenate([qd, np.linalg.solve(M, -h)])

    x0 = np.array([0.3, 0.8, -0.5, 1.0, -2.0, 3.0])
    sol = solve_ivp(f, (0, 2.0), x0, rtol=1e-11, atol=1e-12, dense_output=True)
    E = [ARM.kinetic_energy(x[:3], x[3:]) + ARM.potential_energy(x[:3]) for x in sol.y.T]
    E0 = E[0]
    assert max(abs(e - E0) for e in E) < 1e-8 * max(1.0, abs(E0))
    # and the motion is not trivial: the kinetic energy changed a lot along the way
    T = [ARM.kinetic_energy(x[:3], x[3:]) for x in sol.y.T]
    assert max(T) - min(T) > 0.1 * max(T)


def test_paper_targets_are_reachable():
    # The three targets of the paper lie about 0.40 m from joint 1, below the 0.46 m reach.
    base = np.array(CFG.arm.base_position)
    for p in ([0.4, 0.3], [0.482, 0.160], [0.312, 0.384]):
        d = np.linalg.norm(np.subtract(p, base))
        assert 0.35 < d < 0.9 * ARM.reach


def _close(a, b, rel, atol=0.0):
    """|a - b| <= rel * max|b| + atol (relative to the size of the quantity, as rigid-body
    libraries state their tolerances: entries that vanish carry no relative precision)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    err = np.abs(a - b).max()
    assert err <= rel * np.abs(b).max() + atol, (err, a, b)


@given(angles, rates, st.lists(st.floats(-20, 20), min_size=2, max_size=2).map(np.array))
@settings(max_examples=200, deadline=None)
def test_compiled_terms_equal_numpy_reference(q, qd, g):
    # The compiled kernel (uam_control.kernels.arm_terms, the path every simulation and
    # controller runs) against the independent numpy ArmModel, term by term: M, C qd (h at
    # g = 0), G (h at qd = 0), J, X, Jdot qd, to 1e-12 of each quantity's size.
    from uam_control.arm import FastArm
    from uam_control.kernels import solve_spd3
    for model in (ARM, ARM_M):
        fast = FastArm(model)
        Mv, h, Xf, Xdf, Jf, Jdf = fast.terms(*q, *qd, *g)
        Mf = np.array([[Mv[0], Mv[1], Mv[2]], [Mv[1], Mv[3], Mv[4]], [Mv[2], Mv[4], Mv[5]]])
        _close(Mf, model.mass_matrix(q), 1e-12)
        # C qd vanishes for some motions (one joint turning alone): its rounding is that of
        # the centripetal terms, about eps * M * |qd|^2, hence the absolute floor
        cq_floor = 1e-15 * (1.0 + float(qd @ qd))
        _close(fast.terms(*q, *qd, 0.0, 0.0)[1], model.coriolis_matrix(q, qd) @ qd, 1e-12, cq_floor)
        _close(fast.terms(*q, 0.0, 0.0, 0.0, *g)[1], model.gravity(q, g), 1e-12, 1e-16 * (1.0 + np.abs(g).max()))
        _close(h, model.coriolis_matrix(q, qd) @ qd + model.gravity(q, g), 1e-12, cq_floor)
        _close(np.reshape(Jf, (2, 3)), model.jacobian(q), 1e-12)
        _close(Xf, model.fk(q), 1e-12)
        _close(Xdf, model.jacobian(q) @ qd, 1e-12, 1e-16 * (1.0 + np.abs(qd).max()))
        _close(Jdf, model.jacobian_dot(q, qd) @ qd, 1e-12, 1e-16 * (1.0 + float(qd @ qd)))
        b = np.array([0.3, -1.2, 2.0])
        _close(solve_spd3(Mv, *b), np.linalg.solve(model.mass_matrix(q), b), 1e-10)
        # the kernel's M equals Newton-Euler's joint torque for a unit acceleration
        for j in range(3):
            e = np.eye(3)[j]
            _close(Mf @ e, model.inverse_dynamics(q, np.zeros(3), e, g=np.zeros(2)), 1e-12)
