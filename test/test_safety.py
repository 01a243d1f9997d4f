"""The plant's safe torque (uam_sim.safety): what the command watchdog applies."""
from __future__ import annotations

import numpy as np
import pytest

from uam_control.config import load_config
from uam_control.trajectory import plan_case
from uam_control.arm import ArmModel
from uam_sim.plant import Plant
from uam_sim.safety import SAFE_DAMPING, SAFE_STIFFNESS, safe_torque

pytestmark = pytest.mark.unit


def _drift(policy, seconds=3.0):
    """Largest distance (m) of the gripper from its start, and the largest |tau|/tau_max,
    over ``seconds`` of ``policy(plant, m, q_hold)`` under the default disturbance."""
    cfg = load_config()
    plan = plan_case(ArmModel(cfg.arm), cfg.case_params('case2'), name='case2')
    p = Plant(cfg, plan.q_start)
    m = p.measure()
    X0, q_hold = m['X'].copy(), m['q'].copy()
    tau_max = np.asarray(cfg.transmission.torque_limit)
    drift = share = 0.0
    for _ in range(int(round(seconds / cfg.simulation.dt))):
        m = p.measure()
        tau = policy(p, m, q_hold)
        share = max(share, float(np.max(np.abs(tau) / tau_max)))
        p.step(tau)
        assert np.all(np.isfinite(m['q']))
        drift = max(drift, float(np.linalg.norm(m['X'] - X0)))
    return drift, share


def test_safe_torque_holds_the_arm_where_the_fault_found_it():
    safe, share = _drift(lambda p, m, qh: safe_torque(p.arm, m['q'], m['thetad'], qh))
    zero, _ = _drift(lambda p, m, qh: np.zeros(3))
    gravity_only, _ = _drift(lambda p, m, qh: p.arm.gravity(m['q']))
    # the documented figures: 19 mm, 138 mm, 70 mm
    assert safe < 0.025, safe
    assert safe < 0.2 * zero and safe < 0.4 * gravity_only, (safe, zero, gravity_only)
    assert share < 0.9, share    # never at the torque limit


def test_safe_torque_is_gravity_at_the_hold_posture_at_rest():
    arm = ArmModel(load_config().arm)
    q = np.array([0.3, 1.0, 0.8])
    np.testing.assert_array_equal(safe_torque(arm, q, np.zeros(3), q), arm.gravity(q))
    tau = safe_torque(arm, q, np.array([1.0, -2.0, 0.5]), q + 0.01)
    expected = arm.gravity(q) + np.array(SAFE_STIFFNESS) * 0.01 \
        - np.array(SAFE_DAMPING) * np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize('kwargs, match', [
    (dict(q=[0.0, np.nan, 0.0]), 'q must be finite'),
    (dict(thetad=[0.0, 0.0]), 'thetad must have 3'),
    (dict(damping=[-1.0, 0.0, 0.0]), 'must be >= 0'),
])
def test_safe_torque_refuses_bad_input(kwargs, match):
    arm = ArmModel(load_config().arm)
    args = dict(q=np.zeros(3), thetad=np.zeros(3), q_hold=np.zeros(3))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        safe_torque(arm, **args)
