"""Planar 3-link arm of the cable-driven aerial manipulator: kinematics and rigid dynamics.

Frames and conventions (body frame of the hovering quadrotor, see docs/decisions.md):

* task axes ``[x, z]``: x forward, z down; gravity is ``+9.81`` along z;
* joint angles are measured in the x-z plane from body x toward +z (joint axis = body -y),
  so link i points along ``u(phi_i) = [cos phi_i, sin phi_i]``, ``phi_i = q_1 + ... + q_i``;
* this is the DH chain of Table 1 (a_i = 0.12 m, alpha_i = d_i = 0) between a base
  transform (joint 1 at ``base_position``) and a tool transform (the gripper point lies
  ``tool_length`` beyond the end of link 3, along link 3), eq. (3): T_e^B = T_1^B T_3^1(q) T_e^3.

Bodies: link i has mass m_i, centre of mass at ``link_com[i] * a_i`` along the link, inertia
I_i about it; the gripper is a point mass at the gripper point.

Dynamics, eq. (10): ``M(q) qdd + C(q, qd) qd + G(q) = tau - J(q)^T F_e`` with F_e the force
the gripper exerts on the environment. C is the factorisation C = sum_b m_b J_b^T Jdot_b, for
which Mdot - 2C is skew-symmetric. The recursive Newton-Euler routine
:meth:`ArmModel.inverse_dynamics` is an independent computation of the same equation.
"""
from __future__ import annotations

import math

import numpy as np

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from uam_control.config import ArmParams


def _rot(v: np.ndarray) -> np.ndarray:
    """Rotate a planar vector by +90 degrees in the (x, z) plane: [x, z] -> [-z, x]."""
    return np.array([-v[1], v[0]])


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    """Planar cross product (the y-axis moment in our angle convention)."""
    return float(a[0] * b[1] - a[1] * b[0])


class ArmModel:
    """Kinematics and rigid-body dynamics of the planar 3-link arm.

    Parameters
    ----------
    params : ArmParams
        Geometry and inertia (SI units).
    extra_joint_inertia : array_like (3,), optional
        Added to the diagonal of M (kg m^2). The controller's nominal model uses the
        motor inertia here: the rigid-joint limit of eq. (11).

    All methods take and return numpy arrays in SI units: q (3,) rad, qd (3,) rad/s,
    positions (2,) m in the body frame [x, z].
    """

    n = 3

    def __init__(self, params: ArmParams, extra_joint_inertia=None):
        self.params = params
        self.a = np.array(params.link_lengths, dtype=float)
        self.base = np.array(params.base_position, dtype=float)
        self.tool = float(params.tool_length)
        self.g = np.array(params.gravity, dtype=float)
        self.link_mass = np.array(params.link_masses, dtype=float)
        self.link_inertia = np.array(params.link_inertias, dtype=float)
        self.extra = np.zeros(3) if extra_joint_inertia is None else np.asarray(extra_joint_inertia, float)
        # Point bodies: (link index, offset along that link, mass). The three link centres of
        # mass and the gripper point mass on link 3.
        self.bodies = [(i, params.link_com[i] * self.a[i], self.link_mass[i]) for i in range(3)]
        if params.gripper_mass > 0:
            self.bodies.append((2, self.a[2] + self.tool, float(params.gripper_mass)))
        # Rotational inertia: link i turns at phi_i' = sum_{j<=i} qd_j.
        A = np.tril(np.ones((3, 3)))  # row i = a_i^T, a_i = [1]*(i+1) + [0]*(2-i)
        self._M_rot = sum(self.link_inertia[i] * np.outer(A[i], A[i]) for i in range(3))
        self.reach = float(self.a.sum() + self.tool)
        self.q_lower = np.array(params.joint_lower, dtype=float)
        self.q_upper = np.array(params.joint_upper, dtype=float)

    # ------------------------------------------------------------------ kinematics
    @staticmethod
    def _angles(q):
        phi = np.cumsum(q)
        return phi, np.cos(phi), np.sin(phi)

    def _point_jac(self, link: int, offset: float, c, s):
        """Position (2,) and Jacobian (2, 3) of the point ``offset`` along link ``link``."""
        lever = np.zeros(3)
        lever[:link] = self.a[:link]
        lever[link] = offset
        # column j = sum_{k=j}^{link} lever_k * u'(phi_k), u' = [-sin, cos]
        wx = -lever * s
        wz = lever * c
        J = np.vstack([np.cumsum(wx[::-1])[::-1], np.cumsum(wz[::-1])[::-1]])
        J[:, link + 1:] = 0.0
        p = self.base + np.array([np.dot(lever, c), np.dot(lever, s)])
        return p, J

    def _point_jdot(self, link: int, offset: float, c, s, phid):
        lever = np.zeros(3)
        lever[:link] = self.a[:link]
        lever[link] = offset
        # d/dt u'(phi_k) = -u(phi_k) phid_k
        wx = -lever * c * phid
        wz = -lever * s * phid
        Jd = np.vstack([np.cumsum(wx[::-1])[::-1], np.cumsum(wz[::-1])[::-1]])
        Jd[:, link + 1:] = 0.0
        return Jd

    def fk(self, q) -> np.ndarray:
        """Gripper position [x, z] in the body frame, eq. (3)."""
        q = np.asarray(q, dtype=float)
        _, c, s = self._angles(q)
        return self._point_jac(2, self.a[2] + self.tool, c, s)[0]

    def joint_positions(self, q) -> np.ndarray:
        """(5, 2): base, joints 2 and 3, end of link 3, gripper point (for drawing)."""
        q = np.asarray(q, dtype=float)
        _, c, s = self._angles(q)
        u = np.stack([c, s], axis=1)
        pts = [self.base]
        for i in range(3):
            pts.append(pts[-1] + self.a[i] * u[i])
        pts.append(pts[-1] + self.tool * u[2])
        return np.array(pts)

    def jacobian(self, q) -> np.ndarray:
        """J(q), (2, 3): gripper linear velocity in [x, z] per joint rate, eq. (4)."""
        q = np.asarray(q, dtype=float)
        _, c, s = self._angles(q)
        return self._point_jac(2, self.a[2] + self.tool, c, s)[1]

    def jacobian_dot(self, q, qd) -> np.ndarray:
        """dJ/dt, (2, 3), along the motion (q, qd)."""
        q = np.asarray(q, dtype=float)
        _, c, s = self._angles(q)
        return self._point_jdot(2, self.a[2] + self.tool, c, s, np.cumsum(qd))

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q) -> np.ndarray:
        """M(q), (3, 3), symmetric positive definite (kg m^2)."""
        q = np.asarray(q, dtype=float)
        _, c, s = self._angles(q)
        M = self._M_rot + np.diag(self.extra)
        for link, off, m in self.bodies:
            _, J = self._point_jac(link, off, c, s)
            M = M + m * (J.T @ J)
        return M

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """C(q, qd), (3, 3), with C qd the Coriolis/centripetal torque and Mdot - 2C skew."""
        q = np.asarray(q, dtype=float)
        _, c, s = self._angles(q)
        phid = np.cumsum(qd)
        C = np.zeros((3, 3))
        for link, off, m in self.bodies:
            _, J = self._point_jac(link, off, c, s)
            C += m * (J.T @ self._point_jdot(link, off, c, s, phid))
        return C

    def mass_matrix_dot(self, q, qd) -> np.ndarray:
        """dM/dt = C + C^T for this factorisation."""
        C = self.coriolis_matrix(q, qd)
        return C + C.T

    def gravity(self, q, g=None) -> np.ndarray:
        """G(q), (3,) N m, the gravity term on the left of eq. (10): G = -sum m J^T g.

        ``g`` overrides the gravity vector [x, z] (the plant passes g minus the base
        acceleration of the hovering quadrotor)."""
        q = np.asarray(q, dtype=float)
        gv = self.g if g is None else np.asarray(g, dtype=float)
        _, c, s = self._angles(q)
        G = np.zeros(3)
        for link, off, m in self.bodies:
            _, J = self._point_jac(link, off, c, s)
            G -= m * (J.T @ gv)
        return G

    def terms(self, q, qd, g=None):
        """Everything the plant needs in one pass.

        Returns
        -------
        M : (3, 3), h : (3,) = C qd + G, X : (2,), Xd : (2,), J : (2, 3), Jd_qd : (2,)
        """
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        gv = self.g if g is None else g
        _, c, s = self._angles(q)
        phid = np.cumsum(qd)
        M = self._M_rot + np.diag(self.extra)
        h = np.zeros(3)
        for link, off, m in self.bodies:
            p, Jb = self._point_jac(link, off, c, s)
            Jdb = self._point_jdot(link, off, c, s, phid)
            M = M + m * (Jb.T @ Jb)
            h += m * (Jb.T @ (Jdb @ qd - gv))
        # the gripper point is the last body when it has mass; compute it explicitly anyway
        X, J = self._point_jac(2, self.a[2] + self.tool, c, s)
        Jd = self._point_jdot(2, self.a[2] + self.tool, c, s, phid)
        return M, h, X, J @ qd, J, Jd @ qd

    def kinetic_energy(self, q, qd) -> float:
        qd = np.asarray(qd, dtype=float)
        return 0.5 * float(qd @ self.mass_matrix(q) @ qd)

    def potential_energy(self, q, g=None) -> float:
        """V(q) = -sum m g . p (zero at the body origin)."""
        gv = self.g if g is None else np.asarray(g, dtype=float)
        q = np.asarray(q, dtype=float)
        _, c, s = self._angles(q)
        return -sum(m * float(gv @ self._point_jac(link, off, c, s)[0]) for link, off, m in self.bodies)

    def inverse_dynamics(self, q, qd, qdd, f_tip=None, g=None) -> np.ndarray:
        """Recursive Newton-Euler: tau = M qdd + C qd + G + J^T f_tip.

        An independent computation (outward velocity/acceleration recursion, inward
        force/moment recursion) for checking :meth:`mass_matrix` and friends.

        Parameters
        ----------
        f_tip : (2,) N, optional
            Force the gripper exerts on the environment.
        """
        q, qd, qdd = (np.asarray(v, dtype=float) for v in (q, qd, qdd))
        gv = self.g if g is None else np.asarray(g, dtype=float)
        phi = np.cumsum(q)
        w = np.cumsum(qd)
        al = np.cumsum(qdd)
        u = [np.array([math.cos(p), math.sin(p)]) for p in phi]
        # outward: position and acceleration of each joint origin
        origin = [self.base]
        acc = [np.zeros(2)]  # the base is fixed in the body frame (hover handled through g)
        for i in range(3):
            r = self.a[i] * u[i]
            origin.append(origin[i] + r)
            acc.append(acc[i] + al[i] * _rot(r) - w[i] ** 2 * r)
        # inward
        f_next = np.zeros(2) if f_tip is None else np.asarray(f_tip, dtype=float).copy()
        n_next = 0.0
        tip_arm = (self.a[2] + self.tool) * u[2]  # joint 3 -> gripper point
        tau = np.zeros(3)
        for i in (2, 1, 0):
            f_i = f_next.copy()
            n_i = 0.0
            if i == 2:
                n_i += _cross(tip_arm, f_next)  # the external force acts at the gripper point
            else:
                n_i += n_next + _cross(self.a[i] * u[i], f_next)
            for link, off, m in self.bodies:
                if link != i:
                    continue
                r = off * u[i]
                a_b = acc[i] + al[i] * _rot(r) - w[i] ** 2 * r
                fb = m * (a_b - gv)
                f_i = f_i + fb
                n_i += _cross(r, fb)
            n_i += self.link_inertia[i] * al[i]
            # reflected motor inertia acts on its own joint only (it sits on the base)
            tau[i] = n_i + self.extra[i] * qdd[i]
            f_next, n_next = f_i, n_i
        return tau


def arm_vector(model: ArmModel) -> np.ndarray:
    """The parameter vector of the compiled arm terms (:func:`uam_control.kernels.arm_terms`).

    Point bodies on one link enter only through three moments of that link: its mass m_i,
    first moment s_i = sum m d and second moment plus the link's own inertia
    i_i = I_i + sum m d^2 (d: distance of the body along the link from its joint).
    """
    from uam_control import kernels as kn
    v = np.zeros(kn.ARM_SIZE)
    v[kn.ARM_BX], v[kn.ARM_BZ] = model.base
    v[kn.ARM_A0], v[kn.ARM_A1] = model.a[0], model.a[1]
    v[kn.ARM_TIP] = model.a[2] + model.tool
    for link, off, m in model.bodies:
        base = kn.ARM_M0 + 3 * link
        v[base] += float(m)
        v[base + 1] += float(m) * float(off)
        v[base + 2] += float(m) * float(off) ** 2
    for i in range(3):
        v[kn.ARM_I0 + 3 * i] += float(model.link_inertia[i])
    v[kn.ARM_E0:kn.ARM_E0 + 3] = model.extra
    return v


class FastArm:
    """The compiled arm terms (:func:`uam_control.kernels.arm_terms`) of one :class:`ArmModel`:
    the path the plant, the controllers and the planner run. Equal to :meth:`ArmModel.terms`
    to rounding (test_arm checks it to 1e-12 relative)."""

    def __init__(self, model: ArmModel):
        self.vector = arm_vector(model)

    def terms(self, q0, q1, q2, w0, w1, w2, gx, gz):
        """(M as 6 floats m00 m01 m02 m11 m12 m22, h (3), X (2), Xd (2),
        J (2x3 as 6 floats jx0 jx1 jx2 jz0 jz1 jz2), Jdqd (2)) of the gripper point."""
        from uam_control.kernels import arm_terms
        return arm_terms(self.vector, float(q0), float(q1), float(q2), float(w0), float(w1), float(w2),
                         float(gx), float(gz))
