"""Quintic joint trajectory (eq. 36) and the Case 1 / Case 2 plans."""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uam_control.config import load_config
from uam_control.trajectory import CartesianPlan, PlanSample, QuinticTrajectory, plan_case
from uam_control.arm import ArmModel

pytestmark = pytest.mark.unit

CFG = load_config()
ARM = ArmModel(CFG.arm)

vec4 = st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4).map(np.array)


def _quintic_by_linear_solve(q0, qT, T, v0, vT, a0, aT):
    """Coefficients from the 6 x 6 system of boundary conditions (independent of the closed form)."""
    A = np.array([
        [1, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 0],
        [0, 0, 2, 0, 0, 0],
        [1, T, T ** 2, T ** 3, T ** 4, T ** 5],
        [0, 1, 2 * T, 3 * T ** 2, 4 * T ** 3, 5 * T ** 4],
        [0, 0, 2, 6 * T, 12 * T ** 2, 20 * T ** 3],
    ], dtype=float)
    return np.linalg.solve(A, np.vstack([q0, v0, a0, qT, vT, aT]))


# ----------------------------------------------------------------------------- quintic

@given(q0=vec4, qT=vec4, v0=vec4, vT=vec4, a0=vec4, aT=vec4, T=st.floats(0.2, 10.0))
@settings(max_examples=40, deadline=None)
def test_boundary_conditions_general(q0, qT, v0, vT, a0, aT, T):
    tr = QuinticTrajectory(q0, qT, T, v0=v0, vT=vT, a0=a0, aT=aT)
    assert tr.coefficients.shape == (6, 4)
    for t, want in ((0.0, (q0, v0, a0)), (T, (qT, vT, aT))):
        got = tr.sample(t)
        for g, w in zip(got, want):
            assert g.shape == (4,)
            np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tr.coefficients, _quintic_by_linear_solve(q0, qT, T, v0, vT, a0, aT),
                               rtol=1e-8, atol=1e-8)


def test_rest_to_rest_analytic_profile_and_peak_velocity():
    q0 = np.array([-0.4, 0.2, 1.0])
    qT = np.array([0.3, 0.9, -0.5])
    T = 5.0
    tr = QuinticTrajectory(q0, qT, T)
    t = np.linspace(0.0, T, 1001)
    s = t / T
    shape = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    q, qd, qdd = tr.sample(t)
    assert q.shape == (1001, 3)
    np.testing.assert_allclose(q, q0 + np.outer(shape, qT - q0), atol=1e-12)
    # shape' = 30 s^2 (1 - s)^2 / T, maximal at s = 1/2: 15/8 (qT - q0) / T
    np.testing.assert_allclose(qd, np.outer(30 * s ** 2 * (1 - s) ** 2 / T, qT - q0), atol=1e-12)
    peak = 15 / 8 * (qT - q0) / T
    np.testing.assert_allclose(tr.sample(T / 2)[1], peak, atol=1e-12)
    np.testing.assert_allclose(np.max(np.abs(qd), axis=0), np.abs(peak), atol=1e-12)
    np.testing.assert_allclose(qdd[[0, -1]], 0.0, atol=1e-12)


def test_derivatives_match_numerical_differentiation():
    tr = QuinticTrajectory([0.1, -1.0], [1.2, 0.4], 2.0, v0=[0.5, -0.3], vT=[0.2, 0.0],
                           a0=[1.0, 0.0], aT=[-2.0, 0.5])
    t = np.linspace(0.0, 2.0, 20001)
    q, qd, qdd = tr.sample(t)
    np.testing.assert_allclose(np.gradient(q, t, axis=0, edge_order=2), qd, atol=1e-6)
    np.testing.assert_allclose(np.gradient(qd, t, axis=0, edge_order=2), qdd, atol=1e-6)


def test_hold_outside_interval():
    q0, qT, v0, vT, a0, aT = [0.0, 1.0], [2.0, -1.0], [0.1, 0.2], [0.3, 0.4], [0.5, 0.6], [0.7, 0.8]
    tr = QuinticTrajectory(q0, qT, 3.0, v0=v0, vT=vT, a0=a0, aT=aT)
    for t, want in ((-1.0, (q0, v0, a0)), (-1e-9, (q0, v0, a0)), (3.5, (qT, vT, aT)), (100.0, (qT, vT, aT))):
        for g, w in zip(tr.sample(t), want):
            np.testing.assert_allclose(g, w, atol=1e-8)
    # rest to rest: a rest on both sides
    rest = QuinticTrajectory(q0, qT, 3.0)
    q, qd, qdd = rest.sample(np.array([-2.0, 4.0, 7.0]))
    np.testing.assert_array_equal(q, [q0, qT, qT])
    np.testing.assert_array_equal(qd, np.zeros((3, 2)))
    np.testing.assert_array_equal(qdd, np.zeros((3, 2)))


def test_shapes_scalar_and_one_dimensional():
    tr = QuinticTrajectory(0.0, 1.0, 1.0)  # a scalar is a 1-vector
    assert tr.coefficients.shape == (6, 1)
    assert tr.sample(0.5)[0].shape == (1,)
    assert tr.sample([0.1, 0.2, 0.3])[0].shape == (3, 1)
    np.testing.assert_allclose(tr.sample(0.5)[0], [0.5], atol=1e-15)


@pytest.mark.parametrize("kwargs", [
    dict(q0=[0, 0], qT=[1, 1], T=0.0),
    dict(q0=[0, 0], qT=[1, 1], T=-1.0),
    dict(q0=[0, 0], qT=[1, 1], T=float("nan")),
    dict(q0=[0, 0], qT=[1, 1], T=float("inf")),
    dict(q0=[0, np.nan], qT=[1, 1], T=1.0),
    dict(q0=[0, 0], qT=[1, 1, 1], T=1.0),
    dict(q0=[0, 0], qT=[1, 1], T=1.0, v0=[1, 2, 3]),
    dict(q0=[0, 0], qT=[1, 1], T=1.0, aT=[np.inf, 0]),
])
def test_invalid_inputs(kwargs):
    with pytest.raises(ValueError):
        QuinticTrajectory(**kwargs)


def test_nan_time_rejected():
    with pytest.raises(ValueError):
        QuinticTrajectory([0.0], [1.0], 1.0).sample(np.nan)


# ----------------------------------------------------------------------------- plans

@pytest.fixture(scope="module")
def plan2():
    return plan_case(ARM, CFG.case2)


@pytest.fixture(scope="module")
def grid2(plan2):
    return plan2.sample_grid(1e-3)


def test_case2_plan_end_points(plan2):
    c = CFG.case2
    assert plan2.kind == "quintic" and plan2.duration == c.duration
    np.testing.assert_allclose(ARM.fk(plan2.q_start), c.start, atol=1e-9)
    np.testing.assert_allclose(ARM.fk(plan2.q_goal), c.goal, atol=1e-9)
    s0, sT = plan2.sample(0.0), plan2.sample(c.move_time)
    np.testing.assert_allclose(s0.X_d, c.start, atol=1e-9)
    np.testing.assert_allclose(sT.X_d, c.goal, atol=1e-9)
    np.testing.assert_allclose(s0.q_d, plan2.q_start, atol=1e-15)
    np.testing.assert_allclose(sT.q_d, plan2.q_goal, atol=1e-12)
    for s in (s0, sT, plan2.sample(c.move_time + 1.0)):
        np.testing.assert_allclose(s.Xd_d, 0.0, atol=1e-12)
        np.testing.assert_allclose(s.Xdd_d, 0.0, atol=1e-12)
    assert s0.X_d.shape == (2,) and s0.q_d.shape == (3,)


def test_case2_task_derivatives_match_finite_differences(grid2):
    # second-order differences err by about h^2/3 times the third derivative at the ends
    # (h = 1 ms; for the joints |q'''| <= 60 |qT - q0| / T^3 ~ 0.3 rad/s^3: ~1e-7 rad/s)
    t = grid2.t
    np.testing.assert_allclose(np.gradient(grid2.X_d, t, axis=0, edge_order=2), grid2.Xd_d, atol=1e-7)
    np.testing.assert_allclose(np.gradient(grid2.Xd_d, t, axis=0, edge_order=2), grid2.Xdd_d, atol=1e-7)
    np.testing.assert_allclose(np.gradient(grid2.q_d, t, axis=0, edge_order=2), grid2.qd_d, atol=1e-6)


def test_case2_grid_consistent_with_sample(plan2, grid2):
    n = int(round(CFG.case2.duration / 1e-3)) + 1
    assert grid2.t.shape == (n,) and grid2.X_d.shape == (n, 2) and grid2.qdd_d.shape == (n, 3)
    assert grid2.t[0] == 0.0 and grid2.t[-1] == pytest.approx(CFG.case2.duration, abs=1e-12)
    for k in (0, 1234, n // 2, n - 1):
        s = plan2.sample(grid2.t[k])
        for name in PlanSample.keys():
            np.testing.assert_allclose(grid2[name][k], s[name], atol=1e-14)
        # the task reference is the image of the joint reference
        np.testing.assert_allclose(s.X_d, ARM.fk(s.q_d), atol=1e-15)
    # the joint path stays within the joint limits
    assert np.all(grid2.q_d >= ARM.q_lower) and np.all(grid2.q_d <= ARM.q_upper)
    # a vector of times gives stacked fields
    s = plan2.sample(np.array([0.0, 2.5]))
    assert s.X_d.shape == (2, 2) and s.q_d.shape == (2, 3)


def test_plans_are_still_after_their_motion(plan2):
    """Past ``still_after`` every sample is the same numbers bit for bit (the planner samples
    the plan once there); before it, a quintic still moves."""
    T = plan2.still_after
    assert T == CFG.case2.move_time
    late = plan2.sample(np.array([T + 1e-9, T + 1e-3, T + 7.25, 1e4]))
    for name in PlanSample.keys():
        if name != "t":
            assert np.all(getattr(late, name) == getattr(late, name)[0]), name
    assert not np.array_equal(plan2.sample(T - 1e-3).X_d, late.X_d[0])
    for case in ("case1", "hover"):
        plan = plan_case(ARM, CFG.case_params(case))
        assert plan.still_after == 0.0
        a, b = plan.sample(1e-3), plan.sample(123.4)
        for name in PlanSample.keys():
            if name != "t":
                assert np.array_equal(getattr(a, name), getattr(b, name)), (case, name)


def test_grid_tick_count():
    plan = plan_case(ARM, CFG.case2)
    assert plan.sample_grid(0.002, 1.0).t.shape == (501,)
    assert plan.sample_grid(0.1).t.shape == (int(round(CFG.case2.duration / 0.1)) + 1,)
    with pytest.raises(ValueError):
        plan.sample_grid(0.0)


def test_case1_step_plan():
    c = CFG.case1
    plan = plan_case(ARM, c)
    assert plan.kind == "step" and plan.duration == c.duration
    np.testing.assert_allclose(ARM.fk(plan.q_start), c.start, atol=1e-9)
    np.testing.assert_allclose(ARM.fk(plan.q_goal), c.goal, atol=1e-9)
    g = plan.sample_grid(0.01)
    np.testing.assert_array_equal(g.X_d, np.tile(c.goal, (g.t.size, 1)))
    np.testing.assert_array_equal(g.Xd_d, 0.0)
    np.testing.assert_array_equal(g.Xdd_d, 0.0)
    np.testing.assert_array_equal(g.q_d, np.tile(plan.q_goal, (g.t.size, 1)))
    np.testing.assert_array_equal(g.qd_d, 0.0)
    np.testing.assert_array_equal(g.qdd_d, 0.0)
    s = plan.sample(0.0)
    np.testing.assert_array_equal(s["X_d"], c.goal)
    assert s["q_d"].shape == (3,)


def test_hover_plan_holds_the_start_point_and_ignores_its_goal():
    c = CFG.hover
    plan = plan_case(ARM, c)
    assert plan.kind == "hold" and plan.duration == c.duration
    np.testing.assert_allclose(ARM.fk(plan.q_start), c.start, atol=1e-9)
    np.testing.assert_array_equal(plan.q_goal, plan.q_start)
    g = plan.sample_grid(0.01)
    # the reference is where the plant starts, exactly: no error at t = 0
    np.testing.assert_array_equal(g.X_d, np.tile(ARM.fk(plan.q_start), (g.t.size, 1)))
    np.testing.assert_array_equal(g.q_d, np.tile(plan.q_start, (g.t.size, 1)))
    for a in (g.Xd_d, g.Xdd_d, g.qd_d, g.qdd_d):
        np.testing.assert_array_equal(a, 0.0)
    # its goal is not solved: an unreachable one changes nothing
    far = dataclasses.replace(c, goal=(5.0, 5.0))
    np.testing.assert_array_equal(plan_case(ARM, far).sample_grid(0.01).X_d, g.X_d)


def test_plan_rejects_unknown_kind():
    with pytest.raises(ValueError):
        CartesianPlan(ARM, "sine", np.zeros(3), np.zeros(3), 5.0, move_time=5.0)
