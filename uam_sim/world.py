"""The world's forces on the arm, compiled once for every engine of the plant.

What acts on the arm from outside its own mechanics (the paper's disturbances and the grasped
target), written here once and called by both engines (:mod:`uam_sim.engine`): the built-in
equations' right-hand side (:func:`uam_sim.kernels.plant_rhs`) and MuJoCo's passive-force
callbacks (:mod:`uam_sim.mujoco_callback`, the compiled and the Python one)::

    d(t) = [F_d(t), a_base(t)]               the lumped disturbance (uam_sim.disturbance)
    F_e  = k_g (X - p_o) + b_g (Xd - v_o)    grasp: the force of the gripper on the target
    F_g  = F_d(t) - F_e                      the net outside force on the gripper point

F_e acts on the target (+F_e) and on the gripper (-F_e); F_d acts on the gripper. The hover
acceleration a_base(t) of the quadrotor acts on every mass of the arm as -m a_base, a change
of gravity g_eff = g - a_base in the body frame: the built-in equations put g_eff into
G(q, g_eff); MuJoCo, whose gravity is the constant g of the model, adds the difference
-(sum_i m_i J_ci)^T a_base. Each engine applies these through its own kinematics (the
gripper's X, Xd and Jacobian J: closed forms, or MuJoCo's), so the numbers agree to
rounding, not bit for bit (docs/decisions.md §25).

Kernels of this module are listed in :data:`uam_control.jit.KERNEL_SOURCES` (the kernels
that call them are cached on its text).
"""
from __future__ import annotations

import math

from uam_control.jit import kernel

#: The disturbance vector d (4,): force at the gripper [x, z] (N), base acceleration [x, z] (m/s^2).
D_FORCE, D_ACCEL = 0, 2
D_SIZE = 4


@kernel
def disturbance_at(weight, omega, phase, t, d):
    """The lumped disturbance at time t into d (4,): [F_x, F_z, a_x, a_z],
    each channel sum_j w_j sin(omega_j t + p_j) (uam_sim.disturbance)."""
    for c in range(4):
        acc = 0.0
        for j in range(weight.shape[1]):
            acc += weight[c, j] * math.sin(omega[c, j] * t + phase[c, j])
        d[c] = acc


@kernel
def disturbance_stages(weight, omega, phase, t0, step, cos_step, sin_step, D):
    """The disturbance at the RK4 stage times t0 + j step, j = 0 .. len(D) - 1, into D.

    Each component sin(omega t + p) is evaluated once, at t0, and carried to the next stage
    time by the angle-addition rotation with cos_step, sin_step = cos/sin(omega step):
    (s, c) <- (s cos + c sin, c cos - s sin). It agrees with :func:`disturbance_at` at each
    stage to the rounding of the latter's own argument omega t + p (1.8e-14 of the amplitude
    at t = 4.3 s here: the recurrence adds a few ulps per stage), at a quarter of the cost
    of 2 substeps + 1 sine evaluations per component.
    """
    for j in range(D.shape[0]):
        for c in range(4):
            D[j, c] = 0.0
    for c in range(4):
        for i in range(weight.shape[1]):
            arg = omega[c, i] * t0 + phase[c, i]
            s, co = math.sin(arg), math.cos(arg)
            cs, sn, w = cos_step[c, i], sin_step[c, i], weight[c, i]
            for j in range(D.shape[0]):
                D[j, c] += w * s
                s, co = s * cs + co * sn, co * cs - s * sn


@kernel
def gripper_forces(kg, bg, X, Z, Xd, Zd, px, pz, vx, vz, d):
    """The grasp force and the net outside force on the gripper point:

        F_e = k_g (X - p_o) + b_g (Xd - v_o)     on the target (+F_e) and the gripper (-F_e)
        F_g = F_d - F_e                          on the gripper, with F_d = d[0:2]

    from the gripper's position (X, Z) and velocity (Xd, Zd), the target's p_o = (px, pz)
    and v_o = (vx, vz), and the disturbance d (4,). Returns (F_e,x, F_e,z, F_g,x, F_g,z).
    """
    fx = kg * (X - px) + bg * (Xd - vx)
    fz = kg * (Z - pz) + bg * (Zd - vz)
    return fx, fz, d[D_FORCE] - fx, d[D_FORCE + 1] - fz
