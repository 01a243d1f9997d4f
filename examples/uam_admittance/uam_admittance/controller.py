"""Admittance control, in the scheme of ros2_controllers' ``admittance_controller``: the measured
wrench makes the reference compliant, and a stiff joint-space position loop tracks it.

Three stages per tick (dt the period, all per task axis i = x, z unless said otherwise):

1. **Admittance filter** (task space). The contact force F_e drives a virtual mass-spring-damper
   whose displacement x is subtracted from the planner's point, as the stack's impedance frame
   does (same sign convention: the gripper gives way to the force it exerts)::

       M_a x'' + D_a x' + K_a x = F_e,     X_c = X_d - x,   Xd_c = Xd_d - x'

   advanced exactly over the period with F_e held (``uam_control.kernels.impedance_step`` with
   this controller's own M_a, D_a, K_a and state).

2. **Differential IK** (task -> joint space, closed loop on the reference's own pose, not on the
   measured one). The joint reference q_r is integrated; J_r, X(q_r) are the nominal model's at
   q_r, J_r^+ = J_r^T (J_r J_r^T)^-1 its pseudo-inverse::

       qd_r = J_r^+ (Xd_c + k_ik (X_c - X(q_r))) + (I - J_r^+ J_r) k_post (q_d - q_r)
       q_r <- q_r + qd_r dt                                        (after the command)

   the null-space term keeps the redundant arm near the planner's posture q_d. q_r starts at
   the measured q of the first tick (bumpless).

3. **Joint-space PD with gravity compensation** through the nominal model::

       tau = K_p (q_r - q) + K_d (qd_r - qd) + G(q)

   G(q) = h of ``uam_control.kernels.arm_terms`` at qd = 0 with the arm's gravity: the motor
   torque command (the cables pass it to the links in steady state).

ros2_controllers integrates the admittance in joint space (joint_acc = J^+ x'', then
joint_vel, joint_pos) and leaves tracking to a downstream joint controller; here the task-space
filter is exact and the joint reference comes from the closed-loop differential IK above, the
PD + G(q) being that downstream controller. A singular q_r (det(J_r J_r^T) below
``SINGULAR``) or a non-finite nominal model at the measured q returns 1, nothing changed.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numba
import numpy as np

from uam_control import kernels as kn
from uam_control.controllers import ImpedanceController
from uam_control.observer import ImpedanceFilter
from uam_control.params import Range, param
from uam_control.registry import ControllerSpec

#: det(J J^T) (m^4) below which the reference pose counts as singular.
SINGULAR = 1e-10


@dataclass(frozen=True)
class AdmittanceParams:
    """Admittance filter (M_a, D_a, K_a per task axis), differential IK and joint PD gains."""

    mass: tuple = param("kg", "admittance mass M_a [x, z]", check=Range(1e-3, 1e3), length=2,
                        default=(1.0, 1.0))
    damping: tuple = param("N s/m", "admittance damping D_a [x, z]", check=Range(0.0, 1e5), length=2,
                           default=(40.0, 40.0))
    stiffness: tuple = param("N/m", "admittance stiffness K_a [x, z]", check=Range(0.0, 1e6), length=2,
                             default=(400.0, 400.0))
    kp: tuple = param("N m/rad", "joint PD stiffness K_p", check=Range(0.0, 1e4), length=3,
                      default=(1200.0, 900.0, 450.0))
    kd: tuple = param("N m s/rad", "joint PD damping K_d", check=Range(0.0, 1e3), length=3,
                      default=(4.0, 3.0, 1.5))
    ik_gain: float = param("1/s", "differential IK position gain k_ik", check=Range(0.0, 1e4),
                           default=200.0)
    posture_gain: float = param("1/s", "null-space pull of q_r toward the posture q_d", check=Range(0.0, 1e3),
                                default=5.0)


#: Parameters: the nominal arm vector, the admittance filter's discretisation (Ad (2, 2, 2),
#: Bd (2, 2)), M_a, D_a, K_a (2,), K_p, K_d (3,), k_ik, k_post, gravity (2,), dt.
AdmP = namedtuple("AdmP", "arm Ad Bd m d k kp kd k_ik k_post g dt")
#: State: the frame's (its tick counter), the filter's [x, x'] per axis (2, 2), the force of the
#: last tick (2,), q_r, qd_r (3,), started (1,).
AdmS = namedtuple("AdmS", "frame filt F_prev q_r qd_r started")


@numba.njit(cache=True, error_model="numpy", nogil=True)
def admittance_step(P, S, inp, out):
    """One period: the checks, the admittance filter, the differential IK at q_r, PD + G(q)."""
    ev, work, info, tau = out.ev, out.work, out.info, out.tau
    q, qd = inp.q, inp.qd
    # the measured pose (for X, Xd in info; a singular one refuses the tick)
    if not kn.nominal_eval(P.arm, q, qd, ev):
        return 1
    q_r, qd_r = S.q_r, S.qd_r
    first = S.started[0] == 0.0
    r0 = q[0] if first else q_r[0]
    r1 = q[1] if first else q_r[1]
    r2 = q[2] if first else q_r[2]
    # the nominal model at the reference pose: X(q_r), J_r
    _, _, Xq, _, J, _ = kn.arm_terms(P.arm, r0, r1, r2, 0.0, 0.0, 0.0, 0.0, 0.0)
    a00 = J[0] * J[0] + J[1] * J[1] + J[2] * J[2]
    a01 = J[0] * J[3] + J[1] * J[4] + J[2] * J[5]
    a11 = J[3] * J[3] + J[4] * J[4] + J[5] * J[5]
    det = a00 * a11 - a01 * a01
    if not (math.isfinite(det) and det > SINGULAR):
        return 1
    # ---- from here on the state changes
    if first:
        q_r[0], q_r[1], q_r[2] = r0, r1, r2
        qd_r[:] = 0.0
        S.started[0] = 1.0
    # 1. admittance filter: M_a x'' + D_a x' + K_a x = F_e, X_c = X_d - x
    kn.impedance_step(P.Ad, P.Bd, P.m, P.d, P.k, S.filt, S.F_prev, not first, inp.F_e, work)
    Xc0, Xc1 = inp.X_d[0] - work[0], inp.X_d[1] - work[1]
    Xdc0, Xdc1 = inp.Xd_d[0] - work[2], inp.Xd_d[1] - work[3]
    # 2. differential IK: qd_r = J^+ (Xd_c + k_ik (X_c - X(q_r))) + (I - J^+ J) k_post (q_d - q_r)
    i00, i01, i11 = a11 / det, -a01 / det, a00 / det          # (J J^T)^-1, symmetric
    v0 = Xdc0 + P.k_ik * (Xc0 - Xq[0])
    v1 = Xdc1 + P.k_ik * (Xc1 - Xq[1])
    z = work[8:11]
    for j in range(3):
        z[j] = P.k_post * (inp.q_d[j] - q_r[j])
    # the task part of z, J z, is taken out: z - J^+ J z
    jz0 = J[0] * z[0] + J[1] * z[1] + J[2] * z[2]
    jz1 = J[3] * z[0] + J[4] * z[1] + J[5] * z[2]
    w0 = v0 - jz0
    w1 = v1 - jz1
    y0 = i00 * w0 + i01 * w1
    y1 = i01 * w0 + i11 * w1
    for j in range(3):
        qd_r[j] = J[j] * y0 + J[3 + j] * y1 + z[j]
    # 3. joint PD + gravity compensation through the nominal model
    _, G, _, _, _, _ = kn.arm_terms(P.arm, q[0], q[1], q[2], 0.0, 0.0, 0.0, P.g[0], P.g[1])
    for j in range(3):
        tau[j] = P.kp[j] * (q_r[j] - q[j]) + P.kd[j] * (qd_r[j] - qd[j]) + G[j]
    # info (uam_control.kernels IN_* layout): no task force, sliding variable or estimate
    info[:kn.IN_SIZE] = 0.0
    X0, X1 = ev[kn.EV_X], ev[kn.EV_X + 1]
    info[kn.IN_X], info[kn.IN_X + 1] = X0, X1
    info[kn.IN_XD], info[kn.IN_XD + 1] = ev[kn.EV_XD], ev[kn.EV_XD + 1]
    info[kn.IN_XR], info[kn.IN_XR + 1] = Xc0, Xc1
    info[kn.IN_XDR], info[kn.IN_XDR + 1] = Xdc0, Xdc1
    for j in range(3):
        info[kn.IN_TAU + j] = tau[j]
    info[kn.IN_E], info[kn.IN_E + 1] = Xc0 - X0, Xc1 - X1
    S.frame.flags[kn.FL_TICK] += 1.0
    # the reference pose of the next tick
    for j in range(3):
        q_r[j] += qd_r[j] * P.dt
    return 0


class Admittance(ImpedanceController):
    """Admittance filter -> differential IK -> joint PD + G(q) (no impedance inner loop)."""

    name = "admittance"
    kernel = admittance_step

    def __init__(self, cfg):
        super().__init__(cfg)
        p = cfg.controller.admittance
        self.filter = ImpedanceFilter(p.mass, p.damping, p.stiffness, self.dt)
        f = self.filter
        self.P = AdmP(arm=self.model.vector, Ad=f.Ad, Bd=f.Bd, m=f.m.copy(), d=f.b.copy(), k=f.k.copy(),
                      kp=np.array(p.kp, dtype=float), kd=np.array(p.kd, dtype=float), k_ik=float(p.ik_gain),
                      k_post=float(p.posture_gain), g=np.array(cfg.arm.gravity, dtype=float), dt=float(self.dt))
        self.S = AdmS(frame=self.frame_state, filt=f.state, F_prev=f.F_prev, q_r=np.zeros(3), qd_r=np.zeros(3),
                      started=np.zeros(1))
        self.bind()

    def reset_state(self) -> None:
        self.filter.reset()
        for a in (self.S.q_r, self.S.qd_r, self.S.started):
            a[:] = 0.0


CONTROLLER = ControllerSpec(
    name="admittance", label="Admittance", params=AdmittanceParams, factory=Admittance, color="#9467bd",
    tuning={"controller.admittance.kp": (20.0, 2000.0), "controller.admittance.kd": (0.2, 20.0),
            "controller.admittance.ik_gain": (10.0, 1000.0)},
    summary="admittance filter -> differential IK -> joint PD + gravity (ros2_controllers' scheme)")
