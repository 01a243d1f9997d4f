"""The simulated world: cable-driven flexible-joint arm, grasped target, disturbances.

State (16,), in this order::

    q (3)      link-side joint angles (rad)          qd (3)      their rates
    theta (3)  motor-side angles (rad)               thetad (3)  their rates
    p_o (2)    grasped cylinder position [x, z] (m)  v_o (2)     its velocity

Equations (Spong flexible-joint model, the two lines eq. (11) of the paper merges)::

    M(q) qdd + C(q, qd) qd + G(q, g_eff) + D_q qd = tau_c - J^T F_e + J^T F_d(t)
    J_m thetadd + D_m thetad + tau_c = delta(tau),   delta(tau) = tau_max tanh(tau / tau_max)
    tau_c = K (theta - q) + D_c (thetad - qd)      cable torque (spring with internal damping)
    m_e v_o' = F_e - K_e (p_o - p_anchor) - B_e v_o
    F_e = k_g (X - p_o) + b_g (Xd - v_o)          force of the gripper on the cylinder
    g_eff = g - a_base(t)                          hover perturbation of the quadrotor

The motor torque is held over each control period (zero-order hold) and the state is
advanced by classical RK4 with ``substeps`` equal sub-steps per period. The cylinder's
weight is carried by its tether (the anchor spring is at rest under gravity), so only the
spring-damper and inertial forces reach the gripper.
"""
from __future__ import annotations

import math

import numpy as np

from uam_control.config import Config
from uam_sim.arm import ArmModel, FastArm, solve_sym3
from uam_sim.disturbance import Disturbance

STATE_SIZE = 16
SL_Q, SL_QD, SL_TH, SL_THD, SL_PO, SL_VO = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                                            slice(12, 14), slice(14, 16))


def saturate(tau, tau_max):
    """Smooth input saturation of eq. (15): ``tau_max * tanh(tau / tau_max)``, per joint."""
    tau_max = np.asarray(tau_max, dtype=float)
    return tau_max * np.tanh(np.asarray(tau, dtype=float) / tau_max)


class Plant:
    """Flexible-joint arm in contact with a grasped spring-mass-damper target.

    Parameters
    ----------
    cfg : Config
        Full configuration (arm, transmission, target, disturbance, simulation).
    q0 : (3,) rad
        Initial joint angles. The arm starts at rest in static equilibrium: cables pre-loaded
        by gravity, ``theta0 = q0 + K^-1 G(q0)``, the cylinder at the gripper and its tether
        anchor at the gripper point plus ``target.anchor_offset``.
    """

    def __init__(self, cfg: Config, q0):
        self.cfg = cfg
        self.arm = ArmModel(cfg.arm)
        tr = cfg.transmission
        self.K = np.array(tr.cable_stiffness)
        self.Dc = np.array(tr.cable_damping)
        self.Jm = np.array(tr.motor_inertia)
        self.Dm = np.array(tr.motor_damping)
        self.Dq = np.array(cfg.arm.joint_damping)
        self.tau_max = np.array(tr.torque_limit)
        tg = cfg.target
        self.m_e, self.K_e, self.B_e = tg.mass, tg.stiffness, tg.damping
        self.k_g, self.b_g = tg.grasp_stiffness, tg.grasp_damping
        self.dist = Disturbance(cfg.disturbance)
        self.dt = cfg.simulation.dt
        self.substeps = cfg.simulation.substeps
        self.q0 = np.asarray(q0, dtype=float).copy()
        self._fast = FastArm(self.arm)
        self._gx, self._gz = (float(v) for v in self.arm.g)
        self.K_l = [float(v) for v in self.K]
        self.Dc_l = [float(v) for v in self.Dc]
        self.Dq_l = [float(v) for v in self.Dq]
        self.Dm_l = [float(v) for v in self.Dm]
        self.Jm_l = [float(v) for v in self.Jm]
        self._stage_offsets = None
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        q0 = self.q0
        x = np.zeros(STATE_SIZE)
        x[SL_Q] = q0
        x[SL_TH] = q0 + self.arm.gravity(q0) / self.K
        X0 = self.arm.fk(q0)
        x[SL_PO] = X0
        self.anchor = X0 + np.array(self.cfg.target.anchor_offset)
        self._ax, self._az = (float(v) for v in self.anchor)
        self.x = x
        self.k = 0
        self.t = 0.0
        self.tau_applied = self.arm.gravity(q0)  # the applied torque that held it at rest: K(theta0 - q0)

    # ------------------------------------------------------------------ dynamics
    def _rhs(self, x, ua, d):
        """State derivative as a list of 16 floats, plus (Xdd, F_e, X, Xd) as float pairs.

        ``d`` = [F_x, F_z, a_x, a_z] of the disturbance at this instant. Pure-float code
        (FastArm): this is the innermost loop of every simulation.
        """
        q0, q1, q2, w0, w1, w2, t0, t1, t2, v0, v1, v2, px, pz, vx, vz = x
        Mv, h, X, Xd, J, Jdqd = self._fast.terms(q0, q1, q2, w0, w1, w2, self._gx - d[2], self._gz - d[3])
        Fx = self.k_g * (X[0] - px) + self.b_g * (Xd[0] - vx)
        Fz = self.k_g * (X[1] - pz) + self.b_g * (Xd[1] - vz)
        K, Dc, Dq, Dm, Jm = self.K_l, self.Dc_l, self.Dq_l, self.Dm_l, self.Jm_l
        c0 = K[0] * (t0 - q0) + Dc[0] * (v0 - w0)
        c1 = K[1] * (t1 - q1) + Dc[1] * (v1 - w1)
        c2 = K[2] * (t2 - q2) + Dc[2] * (v2 - w2)
        ex, ez = d[0] - Fx, d[1] - Fz
        jx0, jx1, jx2, jz0, jz1, jz2 = J
        a0, a1, a2 = solve_sym3(Mv,
                                c0 - Dq[0] * w0 - h[0] + jx0 * ex + jz0 * ez,
                                c1 - Dq[1] * w1 - h[1] + jx1 * ex + jz1 * ez,
                                c2 - Dq[2] * w2 - h[2] + jx2 * ex + jz2 * ez)
        dx = [w0, w1, w2, a0, a1, a2, v0, v1, v2,
              (ua[0] - Dm[0] * v0 - c0) / Jm[0], (ua[1] - Dm[1] * v1 - c1) / Jm[1],
              (ua[2] - Dm[2] * v2 - c2) / Jm[2],
              vx, vz,
              (Fx - self.K_e * (px - self._ax) - self.B_e * vx) / self.m_e,
              (Fz - self.K_e * (pz - self._az) - self.B_e * vz) / self.m_e]
        Xdd = (jx0 * a0 + jx1 * a1 + jx2 * a2 + Jdqd[0], jz0 * a0 + jz1 * a1 + jz2 * a2 + Jdqd[1])
        return dx, Xdd, (Fx, Fz), X, Xd

    def derivatives(self, t: float, x, tau_applied):
        """State derivative (16,) and (qdd (3,), Xdd (2,), F_e (2,)) at time t, numpy arrays."""
        dx, Xdd, F, _, _ = self._rhs([float(v) for v in x], [float(v) for v in tau_applied],
                                     [float(v) for v in self.dist.evaluate(t)])
        return np.array(dx), np.array(dx[3:6]), np.array(Xdd), np.array(F)

    def step(self, tau_cmd) -> None:
        """Apply ``tau_cmd`` (3,) N m through the saturation for one control period (RK4)."""
        tau_cmd = np.asarray(tau_cmd, dtype=float)
        if tau_cmd.shape != (3,) or not all(map(math.isfinite, tau_cmd.tolist())):
            raise ValueError(f"tau_cmd must be 3 finite numbers, got {tau_cmd!r}")
        ua_arr = saturate(tau_cmd, self.tau_max)
        self.tau_applied = ua_arr
        ua = ua_arr.tolist()
        n = self.substeps
        hs = self.dt / n
        h2 = 0.5 * hs          # the same products as x + 0.5 * hs * k, evaluated left to right
        h6 = hs / 6.0
        t0 = self.k * self.dt
        # the disturbance at every RK4 stage time of this period, in one vectorised call
        if self._stage_offsets is None or self._stage_offsets[0] != hs:
            self._stage_offsets = (hs, hs * 0.5 * np.arange(2 * n + 1))
        D = self.dist.series(t0 + self._stage_offsets[1]).tolist()
        x = self.x.tolist()
        rhs = self._rhs
        for i in range(n):
            d0, dm, d1 = D[2 * i], D[2 * i + 1], D[2 * i + 2]
            k1 = rhs(x, ua, d0)[0]
            k2 = rhs([a + h2 * b for a, b in zip(x, k1)], ua, dm)[0]
            k3 = rhs([a + h2 * b for a, b in zip(x, k2)], ua, dm)[0]
            k4 = rhs([a + hs * b for a, b in zip(x, k3)], ua, d1)[0]
            x = [a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
        self.x = np.array(x)
        self.k += 1
        self.t = self.k * self.dt

    # ------------------------------------------------------------------ outputs
    def measure(self) -> dict:
        """What the sensors report at the current tick.

        Returns a dict with q, qd, theta, thetad (3,), X, Xd (2,) from the kinematics, F_e (2,)
        (wrist force sensor), Xdd (2,) the gripper acceleration under the torque last applied
        (an accelerometer; the left limit at this tick), disturbance (4,) and t.
        """
        d = self.dist.evaluate(self.t)
        # X and Xd do not depend on gravity: the ones of the model evaluation in _rhs
        _, Xdd, F_e, X, Xd = self._rhs(self.x.tolist(), np.asarray(self.tau_applied, dtype=float).tolist(),
                                       d.tolist())
        xa = self.x
        return {
            "t": self.t, "k": self.k,
            "q": xa[SL_Q].copy(), "qd": xa[SL_QD].copy(), "theta": xa[SL_TH].copy(),
            "thetad": xa[SL_THD].copy(), "X": np.array(X), "Xd": np.array(Xd), "Xdd": np.array(Xdd),
            "F_e": np.array(F_e),
            "disturbance": d,
        }
