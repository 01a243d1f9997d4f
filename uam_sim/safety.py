"""The plant's safe torque: what the motors do when no valid command has come for a while.

A cable-driven arm under a hovering quadrotor must neither drop (zero torque lets it fall
under gravity, and a swinging arm disturbs the vehicle) nor keep a torque computed for a
state long gone (the last command held for ever). The plant node's command watchdog
(realtime mode, ``command_watchdog``) switches to a joint-space hold of the posture where
the watchdog expired, ``q_hold``:

    tau_safe = G(q) + K_s (q_hold - q) - D_s * thetadot

gravity compensation at the measured joint angles (the static torque that holds the arm
through the cables: at rest K (theta - q) = G(q)), a stiffness K_s pulling back to q_hold
and viscous damping on the motor velocities. It needs only the plant's own sensors and
no model of the contact. The plant saturates it like any command (tau_max tanh).

Under the default disturbance (1 N at the gripper, 0.5 m/s^2 of the base), starting at
rest, the gripper stays within 19 mm of where it was over 3 s, against 138 mm with zero
torque and 70 mm with gravity compensation alone; the torque stays below 90 % of tau_max
(test_safety.py pins it).
"""
from __future__ import annotations

import numpy as np

#: K_s (N m/rad per joint) and D_s (N m s/rad per motor) of the safe torque.
SAFE_STIFFNESS = (20.0, 15.0, 10.0)
SAFE_DAMPING = (0.5, 0.4, 0.25)


def _vec3(name, v) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f'{name} must have 3 elements, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite, got {a.tolist()}')
    return a


def safe_torque(arm, q, thetad, q_hold, stiffness=SAFE_STIFFNESS,
                damping=SAFE_DAMPING) -> np.ndarray:
    """``G(q) + K_s (q_hold - q) - D_s thetadot`` (N m, before saturation) for ``arm``."""
    q, thetad, q_hold = _vec3('q', q), _vec3('thetad', thetad), _vec3('q_hold', q_hold)
    k, d = _vec3('stiffness', stiffness), _vec3('damping', damping)
    if np.any(k < 0) or np.any(d < 0):
        raise ValueError(f'stiffness and damping must be >= 0, got {k.tolist()}, {d.tolist()}')
    return arm.gravity(q) + k * (q_hold - q) - d * thetad
