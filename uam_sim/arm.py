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


class FastArm:
    """Scalar (pure-float) evaluation of the same model, for the plant's hot loop.

    Equal to :meth:`ArmModel.terms` to rounding (test_arm checks it). Point masses on one link
    enter only through three moments of that link: a point at distance d along link i has the
    Jacobian P_i + d Q_i (P_i from the links before it, Q_i = u'(phi_i) in columns <= i), so

        M   = sum_i  m_i P_i^T P_i + s_i (P_i^T Q_i + Q_i^T P_i) + (I_i + sum m d^2) Q_i^T Q_i
        h   = sum_i  P_i^T (m_i (b_i - g) + s_i c_i) + s_i Q_i^T (b_i - g)

    with m_i the link's mass, s_i = sum m d its first moment, b_i = -sum_{k<i} a_k u_k phid_k^2,
    c_i = -u_i phid_i^2, and Q_i^T c_i = 0 (u' is orthogonal to u).
    """

    def __init__(self, model: ArmModel):
        self.bx, self.bz = float(model.base[0]), float(model.base[1])
        self.a0, self.a1, self.a2 = (float(v) for v in model.a)
        mom = [[0.0, 0.0, 0.0] for _ in range(3)]   # per link: mass, first, second moment
        for link, off, m in model.bodies:
            mom[link][0] += float(m)
            mom[link][1] += float(m) * float(off)
            mom[link][2] += float(m) * float(off) ** 2
        for i in range(3):
            mom[i][2] += float(model.link_inertia[i])
        self.mom = mom
        self.tip = float(model.a[2] + model.tool)
        self.extra = [float(v) for v in model.extra]

    def terms(self, q0, q1, q2, w0, w1, w2, gx, gz):
        """Returns (M as 6 floats m00 m01 m02 m11 m12 m22, h (3 floats), X (2), Xd (2),
        J (2x3 as 6 floats jx0 jx1 jx2 jz0 jz1 jz2), Jdqd (2)) of the gripper point."""
        p1 = q0 + q1
        p2 = p1 + q2
        c0, s0 = math.cos(q0), math.sin(q0)
        c1, s1 = math.cos(p1), math.sin(p1)
        c2, s2 = math.cos(p2), math.sin(p2)
        f0 = w0
        f1 = w0 + w1
        f2 = f1 + w2
        a0, a1 = self.a0, self.a1
        (m_0, s_0, i_0), (m_1, s_1, i_1), (m_2, s_2, i_2) = self.mom
        # unit vectors u_k and u'_k = [-sin, cos]
        # link 0: P = 0, Q = [u'_0, 0, 0]
        # link 1: P = [a0 u'_0, 0, 0], Q = [u'_1, u'_1, 0]
        # link 2: P = [a0 u'_0 + a1 u'_1, a1 u'_1, 0], Q = [u'_2, u'_2, u'_2]
        # dot products of u' vectors: u'_k . u'_l = cos(phi_k - phi_l)
        c01 = c0 * c1 + s0 * s1
        c12 = c1 * c2 + s1 * s2
        c02 = c0 * c2 + s0 * s2
        # M from link 0: i_0 Q^T Q (only the (0,0) entry)
        m00 = i_0 + self.extra[0]
        m01 = 0.0
        m02 = 0.0
        m11 = self.extra[1]
        m12 = 0.0
        m22 = self.extra[2]
        # link 1: P col0 = a0 u'_0; Q cols 0,1 = u'_1
        pp = a0 * a0
        pq = a0 * c01
        m00 += m_1 * pp + 2.0 * s_1 * pq + i_1
        m01 += s_1 * pq + i_1
        m11 += i_1
        # link 2: P col0 = a0 u'_0 + a1 u'_1, col1 = a1 u'_1; Q cols 0..2 = u'_2
        P0P0 = a0 * a0 + a1 * a1 + 2.0 * a0 * a1 * c01
        P0P1 = a1 * a1 + a0 * a1 * c01
        P1P1 = a1 * a1
        P0Q = a0 * c02 + a1 * c12
        P1Q = a1 * c12
        m00 += m_2 * P0P0 + 2.0 * s_2 * P0Q + i_2
        m01 += m_2 * P0P1 + s_2 * (P0Q + P1Q) + i_2
        m02 += s_2 * P0Q + i_2
        m11 += m_2 * P1P1 + 2.0 * s_2 * P1Q + i_2
        m12 += s_2 * P1Q + i_2
        m22 += i_2
        # h: velocity-product and gravity terms
        f0s, f1s, f2s = f0 * f0, f1 * f1, f2 * f2
        # e_i = b_i - g, with b_0 = 0, b_1 = -a0 u_0 f0^2, b_2 = b_1 - a1 u_1 f1^2
        e0x, e0z = -gx, -gz
        b1x, b1z = -a0 * c0 * f0s, -a0 * s0 * f0s
        e1x, e1z = b1x - gx, b1z - gz
        b2x, b2z = b1x - a1 * c1 * f1s, b1z - a1 * s1 * f1s
        e2x, e2z = b2x - gx, b2z - gz
        # c_i = -u_i f_i^2
        c1x, c1z = -c1 * f1s, -s1 * f1s
        c2x, c2z = -c2 * f2s, -s2 * f2s
        # link 0: s_0 Q^T e_0 (column 0 only)
        h0 = s_0 * (-s0 * e0x + c0 * e0z)
        # link 1: P^T (m e + s c) (column 0) + s Q^T e (columns 0, 1)
        vx, vz = m_1 * e1x + s_1 * c1x, m_1 * e1z + s_1 * c1z
        qe = s_1 * (-s1 * e1x + c1 * e1z)
        h0 += a0 * (-s0 * vx + c0 * vz) + qe
        h1 = qe
        # link 2
        vx, vz = m_2 * e2x + s_2 * c2x, m_2 * e2z + s_2 * c2z
        P0x, P0z = -a0 * s0 - a1 * s1, a0 * c0 + a1 * c1
        P1x, P1z = -a1 * s1, a1 * c1
        qe = s_2 * (-s2 * e2x + c2 * e2z)
        h0 += P0x * vx + P0z * vz + qe
        h1 += P1x * vx + P1z * vz + qe
        h2 = qe
        # the gripper point: P of link 2 plus tip * u'_2
        r2 = self.tip
        jx2, jz2 = -r2 * s2, r2 * c2
        jx1, jz1 = jx2 + P1x, jz2 + P1z
        jx0, jz0 = jx2 + P0x, jz2 + P0z
        X = (self.bx + a0 * c0 + a1 * c1 + r2 * c2, self.bz + a0 * s0 + a1 * s1 + r2 * s2)
        Xd = (jx0 * w0 + jx1 * w1 + jx2 * w2, jz0 * w0 + jz1 * w1 + jz2 * w2)
        Jdqd = (b2x - r2 * c2 * f2s, b2z - r2 * s2 * f2s)
        return ((m00, m01, m02, m11, m12, m22), (h0, h1, h2), X, Xd, (jx0, jx1, jx2, jz0, jz1, jz2), Jdqd)


def solve_sym3(Mv, b0, b1, b2):
    """Solve M x = b for a symmetric positive definite 3x3 M given as (m00 m01 m02 m11 m12 m22)
    by an unrolled Cholesky factorisation."""
    m00, m01, m02, m11, m12, m22 = Mv
    l00 = math.sqrt(m00)
    l10 = m01 / l00
    l20 = m02 / l00
    l11 = math.sqrt(m11 - l10 * l10)
    l21 = (m12 - l20 * l10) / l11
    l22 = math.sqrt(m22 - l20 * l20 - l21 * l21)
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    y2 = (b2 - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - l10 * x1 - l20 * x2) / l00
    return x0, x1, x2
