"""The vehicle's motion as the arm's side sees it: its odometry, and a world-frame reference
mapped into the arm's frame B (base compensation, ``reference.frame: world``).

Frames (uam_sim.uam_engine): the world W is the arm's frame B at t = 0, fixed; the vehicle's
body frame (FRD, origin at its centre of mass) has orientation R (body -> W) and position p in
W; B is fixed to the body at ``vehicle.arm_mount`` m = [m_x, 0, m_z], its axes the body's.
The odometry is what nav_msgs/Odometry carries (REP 105): p and R in W, the linear velocity
v_b = R^T v and the body rate w in the body frame.

A reference point planned in W (the planner's plan: at t = 0 B and W coincide, so the plan is
the paper's) is held in the world by giving the arm's controller, at every tick,

    r   = R^T (X_W - p) - m                              the point in B
    r'  = R^T X_W' - v_b - w x (m + r)                   its velocity relative to B, in B
    r'' = R^T X_W''                                      (see below)

with X_W = [X_x, 0, X_z] (the arm's plane is B's x-z plane; the out-of-plane component of r
is not the arm's to follow and is dropped). The acceleration feed-forward rotates the plan's
and leaves out the vehicle's acceleration and the rotating-frame terms (2 w x r', w' x r,
w x (w x r)): the odometry carries no acceleration, an IMU-derived one would put its noise
into the command, and what the base's acceleration does to the arm is the lumped disturbance
the observers estimate anyway (docs/decisions.md §35). With the vehicle at rest at its start
(p = -m, R = I) the map is the identity: a world-frame reference on a still base is the
paper's.

Band-limited compensation (``reference.compensation_time_constant`` tau > 0): the pose the
map uses is not the odometry's but its first-order low-pass (:class:`PoseFilter`), so the arm
follows the vehicle's slow drift and lets its fast motion through, as a body-frame reference
does. Holding the gripper still in W against the attitude loop's own motion feeds the arm's
reaction back into that loop (docs/decisions.md §35: with tau = 0 most runs fail); below the
loop's band the arm and the autopilot do not fight.

ROS-free: the plant (uam_sim.plant) builds its odometry with :func:`odometry`, the messages
(uam_control.ros.messages) carry exactly those numbers, and the in-process loop and the
controller node call :func:`to_body` on the same arrays, so lockstep equals in-process.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class Odometry(NamedTuple):
    """The vehicle's odometry: position (3,) in W, quaternion (4,) w x y z (body -> W),
    linear velocity (3,) in the body frame, body rate (3,) in the body frame."""

    position: np.ndarray
    quaternion: np.ndarray
    velocity: np.ndarray
    rate: np.ndarray


def check_frame(cfg, engine: str) -> None:
    """ConfigError if the run's reference frame needs what its plant does not have: a
    world-frame reference (``reference.frame: world``) is mapped into the arm's frame from the
    vehicle's odometry, which only the coupled engine has (simulate, the batch runner and
    uam-case call this before they start anything)."""
    if cfg.reference.frame == 'world' and engine != 'uam':
        from uam_control.config import ConfigError
        raise ConfigError(f"reference.frame = 'world' needs the vehicle's odometry: engine 'uam' "
                          f"(uam-case --engine uam), not {engine!r} (on the hovering plant the base does not move)")


def rotation(q) -> np.ndarray:
    """R (3, 3), body -> W, of the unit quaternion ``q`` = (w, x, y, z)."""
    qw, qx, qy, qz = (float(v) for v in q)
    return np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                     [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
                     [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])


def odometry(position, quaternion, velocity_world, rate_body) -> Odometry:
    """The odometry of a vehicle state: the velocity given in W is reported in the body frame."""
    q = np.array(quaternion, dtype=float)
    v = rotation(q).T @ np.asarray(velocity_world, dtype=float)
    return Odometry(np.array(position, dtype=float), q, v, np.array(rate_body, dtype=float))


def mount_vector(mount) -> np.ndarray:
    """B's origin in the body frame, (3,), from ``vehicle.arm_mount`` [x, z]."""
    m = np.asarray(mount, dtype=float)
    if m.shape != (2,):
        raise ValueError(f'arm_mount must be [x, z], got {m.tolist()}')
    return np.array([m[0], 0.0, m[1]])


def to_body(X_w, Xd_w, Xdd_w, odo: Odometry, mount3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The world-frame reference point (X_w, its velocity and acceleration, each [x, z]) in the
    arm's frame B at the vehicle's pose ``odo`` (module doc); ``mount3`` from
    :func:`mount_vector`. Returns (X, Xd, Xdd), each (2,)."""
    R = rotation(odo.quaternion)
    Rt = R.T
    xw = np.array([X_w[0], 0.0, X_w[1]])
    vw = np.array([Xd_w[0], 0.0, Xd_w[1]])
    aw = np.array([Xdd_w[0], 0.0, Xdd_w[1]])
    r = Rt @ (xw - odo.position) - mount3
    rd = Rt @ vw - odo.velocity - np.cross(odo.rate, mount3 + r)
    rdd = Rt @ aw
    return r[[0, 2]], rd[[0, 2]], rdd[[0, 2]]


class PoseFilter:
    """The pose of the band-limited compensation (module doc): ``f(k, odo)`` returns the
    odometry of tick k's low-passed pose, for :func:`to_body`.

    Position p_f and quaternion q_f (normalised after each update, its sign kept on q_f's side)
    follow p and q through a first-order low-pass of time constant ``tau`` (s), stepped exactly
    over the ticks since the last call (a real-time controller that skips ticks passes its
    tick numbers): x_f += (1 - exp(-n dt / tau)) (x - x_f). The filtered frame's velocity is
    the filter's own derivative, p_f' = (p - p_f) / tau in W (reported in the frame, as the
    odometry), and its body rate w_f = 2 vec(conj(q_f) (x) q_f') with q_f' = (q - q_f) / tau
    projected onto the unit sphere. It starts at the first pose it is given. ``tau = 0``: the
    odometry itself, unchanged (full compensation, the same floats as without a filter).
    """

    def __init__(self, tau: float, dt: float):
        tau, dt = float(tau), float(dt)
        if not (math.isfinite(tau) and tau >= 0.0) or not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f'PoseFilter needs tau >= 0 and dt > 0, got tau = {tau!r}, dt = {dt!r}')
        self.tau, self.dt = tau, dt
        self.reset()

    def reset(self) -> None:
        self._k = None
        self._p = None
        self._q = None

    def __call__(self, k: int, odo: Odometry) -> Odometry:
        if self.tau == 0.0:
            return odo
        p = np.asarray(odo.position, dtype=float)
        q = np.asarray(odo.quaternion, dtype=float)
        if self._k is None:
            self._k, self._p, self._q = int(k), p.copy(), q / np.linalg.norm(q)
        else:
            n = int(k) - self._k
            if n > 0:
                if float(q @ self._q) < 0.0:
                    q = -q
                a = -math.expm1(-n * self.dt / self.tau)
                self._p = self._p + a * (p - self._p)
                qf = self._q + a * (q - self._q)
                self._q = qf / np.linalg.norm(qf)
                self._k = int(k)
        if float(q @ self._q) < 0.0:
            q = -q
        pdot = (p - self._p) / self.tau
        qdot = (q - self._q) / self.tau
        qdot = qdot - float(qdot @ self._q) * self._q
        w, x, y, z = self._q
        dw, dx, dy, dz = qdot
        # 2 vec(conj(q_f) (x) q_f')
        rate = 2.0 * np.array([w * dx - x * dw - y * dz + z * dy,
                               w * dy + x * dz - y * dw - z * dx,
                               w * dz - x * dy + y * dx - z * dw])
        return Odometry(self._p.copy(), self._q.copy(), rotation(self._q).T @ pdot, rate)


def from_body(X_b, odo: Odometry, mount3) -> np.ndarray:
    """A point [x, z] of B in W at the pose ``odo``: [x, z] of p + R (m + X_b), (2,)."""
    xb = np.array([X_b[0], 0.0, X_b[1]])
    w = odo.position + rotation(odo.quaternion) @ (mount3 + xb)
    return w[[0, 2]]


def rotations(Q) -> np.ndarray:
    """R (N, 3, 3) of unit quaternions ``Q`` (N, 4) w x y z (:func:`rotation`, vectorised)."""
    qw, qx, qy, qz = np.asarray(Q, dtype=float).T
    return np.stack([np.stack([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)], -1),
                     np.stack([2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)], -1),
                     np.stack([2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)], -1)],
                    -2)


def gripper_in_world(X_b, position, quaternion, mount3) -> np.ndarray:
    """The gripper's path [x, z] in W, (N, 2), from its path X_b (N, 2) in B and the vehicle's
    position (N, 3) and quaternion (N, 4) (:func:`from_body` at every row)."""
    xb = np.asarray(X_b, dtype=float)
    b = np.column_stack([xb[:, 0], np.zeros(len(xb)), xb[:, 1]]) + mount3
    w = np.asarray(position, dtype=float) + np.einsum('nij,nj->ni', rotations(quaternion), b)
    return w[:, [0, 2]]
