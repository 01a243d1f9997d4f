"""Inverse kinematics (paper eqs. 4-9) and the Monte Carlo workspace (eq. 35)."""
import dataclasses

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from uam_control.config import load_config
from uam_control.kinematics import (UnreachableTargetError, inner_radius, solve_ik, solve_ik_info,
                                    workspace_monte_carlo)
from uam_control.arm import ArmModel

pytestmark = pytest.mark.unit

CFG = load_config()
ARM = ArmModel(CFG.arm)
SEED = np.array(CFG.case2.ik_seed)
LO, HI = ARM.q_lower, ARM.q_upper
PAPER_TARGETS = [(0.4, 0.3), (0.482, 0.160), (0.312, 0.384)]  # Case 1 goal, Case 2 start and goal


def _segments(params):
    """Joint-to-joint lengths, the last one to the gripper point (the tool lies along link 3)."""
    a = list(params.link_lengths)
    return np.array(a[:2] + [a[2] + params.tool_length])


def _unit_fraction(n):
    """Hypothesis strategy: n numbers in [0, 1]."""
    return st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n).map(np.array)


# ----------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("target", PAPER_TARGETS)
def test_paper_targets_round_trip(target):
    q = solve_ik(ARM, target, SEED)
    assert q.shape == (3,)
    np.testing.assert_allclose(ARM.fk(q), target, rtol=0, atol=1e-9)
    assert np.all(q >= LO) and np.all(q <= HI)


def test_case_chain_stays_on_branch():
    # Case 2: goal seeded from the start solution; both reached, and the goal solution is no
    # farther from q0 (its rest posture) than the one found from the generic seed.
    q0 = solve_ik(ARM, CFG.case2.start, CFG.case2.ik_seed)
    qT = solve_ik(ARM, CFG.case2.goal, q0)
    np.testing.assert_allclose(ARM.fk(q0), CFG.case2.start, atol=1e-9)
    np.testing.assert_allclose(ARM.fk(qT), CFG.case2.goal, atol=1e-9)
    qT_generic = solve_ik(ARM, CFG.case2.goal, SEED)
    assert np.linalg.norm(qT - q0) <= np.linalg.norm(qT_generic - q0) + 1e-9


@given(frac=_unit_fraction(3), dseed=st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3))
@settings(max_examples=60, deadline=None)
def test_random_reachable_targets_rest_at_true_solution(frac, dseed):
    # q drawn within the limits; target = fk(q); solve from a perturbed seed with q as the
    # rest posture: q is the closest point of the self-motion manifold to itself, so the
    # redundancy resolution must return q.
    q_true = LO + (HI - LO) * frac
    target = ARM.fk(q_true)
    # keep off the outer boundary, where J loses rank and the solution is a single point
    assume(np.linalg.norm(target - ARM.base) < 0.97 * ARM.reach)
    q = solve_ik(ARM, target, q_true + np.array(dseed), q_rest=q_true)
    np.testing.assert_allclose(ARM.fk(q), target, rtol=0, atol=1e-9)
    np.testing.assert_allclose(q, q_true, atol=1e-6)


@given(frac=_unit_fraction(3), dseed=st.lists(st.floats(-0.15, 0.15), min_size=3, max_size=3))
@settings(max_examples=60, deadline=None)
def test_random_reachable_targets_default_rest(frac, dseed):
    # Rest posture = seed (the default). q is drawn 0.5 rad inside the limits so that the
    # solution nearest the seed (within |q_seed - q_true| of it) also lies within the limits.
    margin = 0.5
    q_true = LO + margin + (HI - LO - 2 * margin) * frac
    target = ARM.fk(q_true)
    assume(np.linalg.norm(target - ARM.base) < 0.97 * ARM.reach)
    seed = q_true + np.array(dseed)
    res = solve_ik_info(ARM, target, seed)
    np.testing.assert_allclose(ARM.fk(res.q), target, rtol=0, atol=1e-9)
    assert res.residual <= 1e-10
    assert np.linalg.norm(res.q - seed) <= np.linalg.norm(q_true - seed) + 1e-9


# ----------------------------------------------------------------------------- redundancy

def _nullspace_residual(q, q_rest):
    J = ARM.jacobian(q)
    Jp = J.T @ np.linalg.inv(J @ J.T)
    return (np.eye(3) - Jp @ J) @ (q_rest - q)


def test_nullspace_rest_posture_changes_solution():
    target = np.array(PAPER_TARGETS[0])
    rest_a = np.array([0.0, 0.9, 0.9])
    rest_b = np.array([0.6, 0.3, 0.2])
    qa = solve_ik(ARM, target, SEED, q_rest=rest_a)
    qb = solve_ik(ARM, target, SEED, q_rest=rest_b)
    np.testing.assert_allclose(ARM.fk(qa), target, atol=1e-9)
    np.testing.assert_allclose(ARM.fk(qb), target, atol=1e-9)
    assert np.linalg.norm(qa - qb) > 1e-2
    # each is stationary for |q - q_rest|^2 on the self-motion manifold: the projected pull vanishes
    assert np.linalg.norm(_nullspace_residual(qa, rest_a)) < 1e-8
    assert np.linalg.norm(_nullspace_residual(qb, rest_b)) < 1e-8
    # and each is closer to its own rest posture than the other solution is
    assert np.linalg.norm(qa - rest_a) < np.linalg.norm(qb - rest_a)
    assert np.linalg.norm(qb - rest_b) < np.linalg.norm(qa - rest_b)


def test_zero_nullspace_gain_is_pure_pseudo_inverse():
    target = np.array(PAPER_TARGETS[1])
    res = solve_ik_info(ARM, target, SEED, nullspace_gain=0.0)
    np.testing.assert_allclose(ARM.fk(res.q), target, atol=1e-9)
    # the plain Newton/pseudo-inverse iteration converges quadratically: a handful of steps
    assert res.iterations <= 10


def test_damped_least_squares_converges():
    target = np.array(PAPER_TARGETS[2])
    q = solve_ik(ARM, target, SEED, damping=1e-3)
    np.testing.assert_allclose(ARM.fk(q), target, atol=1e-9)
    # the damping changes the path, not the redundancy resolution: same rest-posture solution
    np.testing.assert_allclose(q, solve_ik(ARM, target, SEED), atol=1e-7)


@pytest.mark.parametrize("q_true", [[0.3, 0.02, 0.01], [1.2, 0.05, 0.0], [0.3, 0.1, 0.05]])
def test_near_outer_boundary_converges(q_true):
    # nearly stretched out (99.8-99.99 % of reach): small, strongly curved self-motion manifold,
    # rest posture far away; the safeguards must still deliver the rest-posture solution
    target = ARM.fk(q_true)
    assert np.linalg.norm(target - ARM.base) > 0.998 * ARM.reach
    res = solve_ik_info(ARM, target, SEED)
    np.testing.assert_allclose(ARM.fk(res.q), target, rtol=0, atol=1e-9)
    assert res.nullspace_settled
    assert np.linalg.norm(_nullspace_residual(res.q, SEED)) < 1e-7


def test_converges_from_poor_seed():
    # the step limit and backtracking keep the iteration stable from a far-off seed
    q = solve_ik(ARM, PAPER_TARGETS[0], [1.5, 0.0, 0.0], q_rest=SEED)
    np.testing.assert_allclose(ARM.fk(q), PAPER_TARGETS[0], atol=1e-9)


# ----------------------------------------------------------------------------- errors

def test_beyond_reach_raises_with_distance():
    target = np.array([1.0, 0.0])
    dist = np.linalg.norm(target - np.array(CFG.arm.base_position))
    reach = _segments(CFG.arm).sum()
    with pytest.raises(UnreachableTargetError) as exc:
        solve_ik(ARM, target, SEED)
    msg = str(exc.value)
    assert f"{dist:.4f}" in msg and f"{reach:.4f}" in msg and "reach" in msg


def test_inner_radius_of_shipped_chain_is_zero():
    # segments 0.12, 0.12, 0.22: the longest is shorter than the other two together
    L = _segments(CFG.arm)
    assert L.max() < L.sum() - L.max()
    assert inner_radius(ARM) == 0.0


def test_inside_inner_radius_raises_with_distance():
    # a long tool (0.30 m): segments 0.12, 0.12, 0.42, inner radius 0.42 - 0.24 = 0.18 m
    params = dataclasses.replace(CFG.arm, tool_length=0.30)
    arm = ArmModel(params)
    L = _segments(params)
    r_in = 2 * L.max() - L.sum()
    assert inner_radius(arm) == pytest.approx(r_in, abs=1e-15)
    assert r_in == pytest.approx(0.18, abs=1e-12)
    target = np.array(params.base_position) + [0.1, 0.0]
    with pytest.raises(UnreachableTargetError) as exc:
        solve_ik(arm, target, SEED)
    assert "0.1000" in str(exc.value) and "inner radius" in str(exc.value)


def test_target_outside_joint_limits_raises_naming_joint():
    # joint 1 itself is within the annulus (inner radius 0) but folding back onto it needs
    # joint 3 beyond its 2.4 rad limit
    with pytest.raises(UnreachableTargetError) as exc:
        solve_ik(ARM, ARM.base, SEED)
    msg = str(exc.value)
    assert "outside its limits" in msg and "joint" in msg


def test_non_convergence_message():
    with pytest.raises(UnreachableTargetError) as exc:
        solve_ik(ARM, PAPER_TARGETS[0], [1.5, 0.0, 0.0], max_iter=1)
    msg = str(exc.value)
    assert "did not converge" in msg and "max_iter = 1" in msg and "residual" in msg


@pytest.mark.parametrize("target, seed", [
    ([np.nan, 0.3], SEED), ([0.4, np.inf], SEED), ([0.4, 0.3], [0.0, np.nan, 0.9])])
def test_non_finite_input_raises_value_error(target, seed):
    with pytest.raises(ValueError, match="finite"):
        solve_ik(ARM, target, seed)


def test_bad_shapes_and_options():
    with pytest.raises(ValueError):
        solve_ik(ARM, [0.4, 0.3, 0.0], SEED)
    with pytest.raises(ValueError):
        solve_ik(ARM, [0.4, 0.3], SEED[:2])
    with pytest.raises(ValueError):
        solve_ik(ARM, [0.4, 0.3], SEED, tol=0.0)
    with pytest.raises(ValueError):
        solve_ik(ARM, [0.4, 0.3], SEED, damping=-1.0)


# ----------------------------------------------------------------------------- workspace

def test_workspace_points_in_annulus_and_joints_in_limits():
    pts, q = workspace_monte_carlo(ARM, n=2000, seed=1)
    assert pts.shape == (2000, 2) and q.shape == (2000, 3)
    assert np.all(q >= LO) and np.all(q <= HI)
    L = _segments(CFG.arm)
    r = np.linalg.norm(pts - np.array(CFG.arm.base_position), axis=1)
    assert np.all(r <= L.sum() + 1e-12)
    assert np.all(r >= max(0.0, 2 * L.max() - L.sum()) - 1e-12)
    # the points are the forward kinematics of the joint samples
    for k in range(0, 2000, 97):
        np.testing.assert_allclose(pts[k], ARM.fk(q[k]), atol=1e-15)


def test_workspace_uniform_sampling_covers_limits():
    # decision on eq. (35): uniform in [q_min, q_max], not randn
    _, q = workspace_monte_carlo(ARM, n=5000, seed=3)
    frac = (q - LO) / (HI - LO)
    np.testing.assert_allclose(frac.mean(axis=0), 0.5, atol=0.03)
    np.testing.assert_allclose(frac.var(axis=0), 1 / 12, atol=0.01)
    assert np.all(frac.min(axis=0) < 0.01) and np.all(frac.max(axis=0) > 0.99)


def test_workspace_reproducible():
    p1, q1 = workspace_monte_carlo(ARM, n=300, seed=7)
    p2, q2 = workspace_monte_carlo(ARM, n=300, seed=7)
    p3, _ = workspace_monte_carlo(ARM, n=300, seed=8)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(q1, q2)
    assert not np.array_equal(p1, p3)


def test_paper_targets_inside_sampled_workspace():
    pts, _ = workspace_monte_carlo(ARM, n=5000, seed=0)
    for target in PAPER_TARGETS:
        assert np.min(np.linalg.norm(pts - np.array(target), axis=1)) < 0.02, target
