"""Compiled per-tick equations of the robot side: arm terms, saturation, fractional operator,
impedance filter, disturbance observer, LESO and the three control laws.

Each equation is written once, here, in the symbols of docs/decisions.md and the paper, and
compiled by numba (:func:`uam_control.jit.kernel`). The Python classes (``ArmModel`` as the
independent numpy reference, ``FractionalIntegral``, ``DisturbanceObserver``, the
controllers) build the parameter arrays and hold the state arrays; the kernels read the
former and update the latter in place. The in-process loop (``uam_sim.kernels``) calls the
very same kernels, so a node and the in-process simulation compute the same bits.

Array layouts are named by the index constants below; every kernel unpacks them into the
paper's symbols on its first lines.
"""
from __future__ import annotations

import math

import numpy as np

from uam_control.jit import kernel

# ----------------------------------------------------------------------------- arm parameters
#: Arm parameter vector (see :func:`uam_control.arm.arm_vector`). Per link i, the three
#: moments of its point bodies: mass m_i, first moment s_i = sum m d, second moment plus the
#: link's own inertia i_i = I_i + sum m d^2 (d: distance along the link from its joint).
ARM_BX, ARM_BZ, ARM_A0, ARM_A1, ARM_TIP = 0, 1, 2, 3, 4
ARM_M0, ARM_S0, ARM_I0, ARM_M1, ARM_S1, ARM_I1, ARM_M2, ARM_S2, ARM_I2 = range(5, 14)
ARM_E0, ARM_E1, ARM_E2 = 14, 15, 16          # extra diagonal inertia (reflected motors)
ARM_SIZE = 17


@kernel
def saturate(tau, tau_max):
    """Smooth input saturation of eq. (15), one joint: ``delta(tau) = tau_max tanh(tau / tau_max)``."""
    return tau_max * math.tanh(tau / tau_max)


@kernel
def saturate_rows(tau, tau_max, out):
    """:func:`saturate` of every row of ``tau`` (n, m) with the limits ``tau_max`` (m,)."""
    for r in range(tau.shape[0]):
        for j in range(tau.shape[1]):
            out[r, j] = saturate(tau[r, j], tau_max[j])


@kernel
def arm_terms(arm, q0, q1, q2, w0, w1, w2, gx, gz):
    """M(q), h = C(q, qd) qd + G(q, g), and the gripper point's X, Xd, J, Jdot qd, eq. (10).

    Link i points along u_i = [cos phi_i, sin phi_i], phi_i = q_0 + .. + q_i, and turns at
    f_i = w_0 + .. + w_i; u'_i = [-sin phi_i, cos phi_i]. A point at distance d along link i
    has the Jacobian P_i + d Q_i, with P_i the levers of the links before it and Q_i = u'_i
    in columns <= i, so that per link (m_i, s_i, i_i its three moments)::

        M = sum_i m_i P_i^T P_i + s_i (P_i^T Q_i + Q_i^T P_i) + i_i Q_i^T Q_i
        h = sum_i P_i^T (m_i e_i + s_i c_i) + s_i Q_i^T e_i

    where e_i = b_i - g, b_i = -sum_{k<i} a_k u_k f_k^2 the centripetal acceleration of the
    joint of link i, and c_i = -u_i f_i^2 (Q_i^T c_i = 0 since u' is orthogonal to u).

    Returns
    -------
    (m00, m01, m02, m11, m12, m22), (h0, h1, h2), (X_x, X_z), (Xd_x, Xd_z),
    (jx0, jx1, jx2, jz0, jz1, jz2), (Jdqd_x, Jdqd_z)
    """
    a0, a1, tip = arm[ARM_A0], arm[ARM_A1], arm[ARM_TIP]
    m_0, s_0, i_0 = arm[ARM_M0], arm[ARM_S0], arm[ARM_I0]
    m_1, s_1, i_1 = arm[ARM_M1], arm[ARM_S1], arm[ARM_I1]
    m_2, s_2, i_2 = arm[ARM_M2], arm[ARM_S2], arm[ARM_I2]
    p1 = q0 + q1
    p2 = p1 + q2
    c0, s0 = math.cos(q0), math.sin(q0)
    c1, s1 = math.cos(p1), math.sin(p1)
    c2, s2 = math.cos(p2), math.sin(p2)
    f0 = w0
    f1 = w0 + w1
    f2 = f1 + w2
    # u'_k . u'_l = cos(phi_k - phi_l)
    c01 = c0 * c1 + s0 * s1
    c12 = c1 * c2 + s1 * s2
    c02 = c0 * c2 + s0 * s2
    # M. Link 0: P = 0, Q = [u'_0, 0, 0]
    m00 = i_0 + arm[ARM_E0]
    m01 = 0.0
    m02 = 0.0
    m11 = arm[ARM_E1]
    m12 = 0.0
    m22 = arm[ARM_E2]
    # link 1: P = [a0 u'_0, 0, 0], Q = [u'_1, u'_1, 0]
    pq = a0 * c01
    m00 += m_1 * a0 * a0 + 2.0 * s_1 * pq + i_1
    m01 += s_1 * pq + i_1
    m11 += i_1
    # link 2: P = [a0 u'_0 + a1 u'_1, a1 u'_1, 0], Q = [u'_2, u'_2, u'_2]
    P0P0 = a0 * a0 + a1 * a1 + 2.0 * a0 * a1 * c01
    P0P1 = a1 * a1 + a0 * a1 * c01
    P0Q = a0 * c02 + a1 * c12
    P1Q = a1 * c12
    m00 += m_2 * P0P0 + 2.0 * s_2 * P0Q + i_2
    m01 += m_2 * P0P1 + s_2 * (P0Q + P1Q) + i_2
    m02 += s_2 * P0Q + i_2
    m11 += m_2 * a1 * a1 + 2.0 * s_2 * P1Q + i_2
    m12 += s_2 * P1Q + i_2
    m22 += i_2
    # h. e_i = b_i - g
    f0s, f1s, f2s = f0 * f0, f1 * f1, f2 * f2
    e0x, e0z = -gx, -gz
    b1x, b1z = -a0 * c0 * f0s, -a0 * s0 * f0s
    e1x, e1z = b1x - gx, b1z - gz
    b2x, b2z = b1x - a1 * c1 * f1s, b1z - a1 * s1 * f1s
    e2x, e2z = b2x - gx, b2z - gz
    c1x, c1z = -c1 * f1s, -s1 * f1s
    c2x, c2z = -c2 * f2s, -s2 * f2s
    h0 = s_0 * (-s0 * e0x + c0 * e0z)                       # link 0: s_0 Q^T e_0
    vx, vz = m_1 * e1x + s_1 * c1x, m_1 * e1z + s_1 * c1z    # link 1
    qe = s_1 * (-s1 * e1x + c1 * e1z)
    h0 += a0 * (-s0 * vx + c0 * vz) + qe
    h1 = qe
    vx, vz = m_2 * e2x + s_2 * c2x, m_2 * e2z + s_2 * c2z    # link 2
    P0x, P0z = -a0 * s0 - a1 * s1, a0 * c0 + a1 * c1
    P1x, P1z = -a1 * s1, a1 * c1
    qe = s_2 * (-s2 * e2x + c2 * e2z)
    h0 += P0x * vx + P0z * vz + qe
    h1 += P1x * vx + P1z * vz + qe
    h2 = qe
    # the gripper point, ``tip`` along link 2: J = P_2 + tip Q_2, eq. (4)
    jx2, jz2 = -tip * s2, tip * c2
    jx1, jz1 = jx2 + P1x, jz2 + P1z
    jx0, jz0 = jx2 + P0x, jz2 + P0z
    X = (arm[ARM_BX] + a0 * c0 + a1 * c1 + tip * c2, arm[ARM_BZ] + a0 * s0 + a1 * s1 + tip * s2)
    Xd = (jx0 * w0 + jx1 * w1 + jx2 * w2, jz0 * w0 + jz1 * w1 + jz2 * w2)
    Jdqd = (b2x - tip * c2 * f2s, b2z - tip * s2 * f2s)
    return ((m00, m01, m02, m11, m12, m22), (h0, h1, h2), X, Xd,
            (jx0, jx1, jx2, jz0, jz1, jz2), Jdqd)


@kernel
def solve_spd3(Mv, b0, b1, b2):
    """x = M^-1 b for a symmetric positive definite 3x3 M = (m00 m01 m02 m11 m12 m22), by an
    unrolled Cholesky factorisation M = L L^T."""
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


@kernel
def task_motion(arm, q, qd, qdd, X, Xd, Xdd):
    """The gripper motion of a joint motion, row by row: X = fk(q), Xd = J qd,
    Xdd = J qdd + Jdot qd (the planner's task reference, eq. 4)."""
    for k in range(q.shape[0]):
        _, _, Xk, Xdk, Jv, Jdqd = arm_terms(arm, q[k, 0], q[k, 1], q[k, 2], qd[k, 0], qd[k, 1], qd[k, 2],
                                            0.0, 0.0)
        a0, a1, a2 = qdd[k, 0], qdd[k, 1], qdd[k, 2]
        X[k, 0], X[k, 1] = Xk
        Xd[k, 0], Xd[k, 1] = Xdk
        Xdd[k, 0] = Jv[0] * a0 + Jv[1] * a1 + Jv[2] * a2 + Jdqd[0]
        Xdd[k, 1] = Jv[3] * a0 + Jv[4] * a1 + Jv[5] * a2 + Jdqd[1]


def saturate_array(tau, tau_max):
    """:func:`saturate` elementwise over the last axis of ``tau`` (numpy in, numpy out)."""
    tau = np.asarray(tau, dtype=float)
    # writable contiguous copies: the compiled kernel sees one array type
    lim = np.array(np.broadcast_to(np.asarray(tau_max, dtype=float), tau.shape[-1:] if tau.ndim else (1,)))
    rows = np.array(tau.reshape(-1, lim.shape[0]))
    out = np.empty(rows.shape)
    saturate_rows(rows, lim, out)
    return out.reshape(tau.shape)


# ----------------------------------------------------------------------------- nominal model
#: Layout of a nominal-model evaluation (:func:`nominal_eval`), 26 floats.
EV_M, EV_J, EV_LAM, EV_JMINV, EV_X, EV_XD, EV_A = 0, 6, 12, 16, 22, 24, 26
EV_SIZE = 30


@kernel
def nominal_eval(arm, q, qd, ev):
    """The controller's model at (q, qd), eq. (13) for the redundant arm, into ``ev``:

    M (6, upper triangle), J (2x3 row-major), Lam = M_x = (J M^-1 J^T)^-1 (2x2 row-major),
    JMinv = J M^-1 (2x3), X, Xd (2 each), A = J M^-1 J^T (2x2). Returns whether M_x is finite
    (False at a singular configuration).
    """
    Mv, _, X, Xd, Jv, _ = arm_terms(arm, q[0], q[1], q[2], qd[0], qd[1], qd[2], 0.0, 0.0)
    for i in range(6):
        ev[EV_M + i] = Mv[i]
        ev[EV_J + i] = Jv[i]
    r0 = solve_spd3(Mv, Jv[0], Jv[1], Jv[2])        # rows of J M^-1 (M symmetric)
    r1 = solve_spd3(Mv, Jv[3], Jv[4], Jv[5])
    for i in range(3):
        ev[EV_JMINV + i] = r0[i]
        ev[EV_JMINV + 3 + i] = r1[i]
    a00 = r0[0] * Jv[0] + r0[1] * Jv[1] + r0[2] * Jv[2]
    a01 = r0[0] * Jv[3] + r0[1] * Jv[4] + r0[2] * Jv[5]
    a10 = r1[0] * Jv[0] + r1[1] * Jv[1] + r1[2] * Jv[2]
    a11 = r1[0] * Jv[3] + r1[1] * Jv[4] + r1[2] * Jv[5]
    det = a00 * a11 - a01 * a10
    ev[EV_LAM + 0] = a11 / det
    ev[EV_LAM + 1] = -a01 / det
    ev[EV_LAM + 2] = -a10 / det
    ev[EV_LAM + 3] = a00 / det
    ev[EV_A + 0], ev[EV_A + 1], ev[EV_A + 2], ev[EV_A + 3] = a00, a01, a10, a11
    ev[EV_X], ev[EV_X + 1] = X
    ev[EV_XD], ev[EV_XD + 1] = Xd
    ok = True
    for i in range(4):
        ok = ok and math.isfinite(ev[EV_LAM + i])
    return ok


# ----------------------------------------------------------------------------- fractional
@kernel
def frac_step(X, E, F, B, wss, wst, L, n, g, g0, out):
    """One step of the streaming product-trapezoid I^mu (uam_control.fractional), every channel.

    ``X`` (K + L + 1, C): rows 0..K-1 the shifted exponential states Hs_k, rows K..K+L the
    window samples g_{n-L}..g_n. One step::

        Hs_k <- e^(-s_k dt) Hs_k + F_k g_{n-L}      (the sample leaving the window)
        window shifts by one; the newest row := g_n
        Hs_k := -B_k g_0                             at n = L (the history starts)
        I_n = wss . X  (n >= L),   I_n = wst[n] . X  (n < L)

    with E, F, B (K,) and the output weights wss (K + L + 1,), wst (L, K + L + 1).
    """
    N = X.shape[0]
    K = N - L - 1
    for c in range(X.shape[1]):
        old = X[K, c]
        for k in range(K):
            X[k, c] = E[k] * X[k, c] + F[k] * old
        for i in range(K, N - 1):
            X[i, c] = X[i + 1, c]
        X[N - 1, c] = g[c]
        acc = 0.0
        if n >= L:
            if n == L:
                for k in range(K):
                    X[k, c] = -B[k] * g0[c]
            for j in range(N):
                acc += wss[j] * X[j, c]
        else:
            for j in range(N):
                acc += wst[n, j] * X[j, c]
        out[c] = acc


@kernel
def power_step(mu, k):
    """``k^mu - (k-1)^mu`` for an integer k >= 1 without cancellation."""
    if k <= 1:
        return 1.0 if k == 1 else 0.0
    return -(k ** mu) * math.expm1(mu * math.log1p(-1.0 / k))


@kernel
def frac_derivative(I0, I1, I2, g0, mu, dt, cap_scale, k, caputo, order):
    """D^r of g from the last three integrals I_k, I_{k-1}, I_{k-2} of g (r = 1 - mu).

    ``order`` 1: the backward difference (I_k - I_{k-1}) / dt, exact for the piecewise-linear
    g at t_k - dt/2, first order at t_k. ``order`` 2: the second-order backward difference
    (3 I_k - 4 I_{k-1} + I_{k-2}) / (2 dt) at t_k (from k = 2; first order at k = 1).
    Caputo (``caputo``): the same difference of I^mu (g - g_0), the constant part removed
    exactly: g_0 t^mu / Gamma(1 + mu) differenced the same way (``cap_scale`` =
    dt^mu / (Gamma(1 + mu) dt)). Zero at k = 0.
    """
    if k < 1:
        return 0.0
    if order == 2 and k >= 2:
        d = (3.0 * I0 - 4.0 * I1 + I2) / (2.0 * dt)
        if caputo:
            # (3 t_k^mu - 4 t_{k-1}^mu + t_{k-2}^mu) / 2 in units of dt^mu, without cancellation
            d -= g0 * cap_scale * 0.5 * (3.0 * power_step(mu, k) - power_step(mu, k - 1))
        return d
    d = (I0 - I1) / dt
    if caputo:
        d -= g0 * cap_scale * power_step(mu, k)
    return d


# ----------------------------------------------------------------------------- filters, observers
@kernel
def impedance_step(Ad, Bd, m, b, kx, state, F_prev, started, F, out):
    """Outer loop, eq. (12) in deviation form, per axis: M_x dX'' + B_x dX' + K_x dX = F_e.

    ``state`` (2, 2) per axis [dX, dX'] is advanced exactly over the period with the force of
    the last tick held (Ad, Bd: the zero-order-hold discretisation), then
    dX'' = (F_e - B_x dX' - K_x dX) / M_x with this tick's force. ``out`` (6,) = dX, dX', dX''.
    """
    for i in range(2):
        if started:
            s0 = Ad[i, 0, 0] * state[i, 0] + Ad[i, 0, 1] * state[i, 1] + Bd[i, 0] * F_prev[i]
            s1 = Ad[i, 1, 0] * state[i, 0] + Ad[i, 1, 1] * state[i, 1] + Bd[i, 1] * F_prev[i]
            state[i, 0] = s0
            state[i, 1] = s1
        F_prev[i] = F[i]
        out[i] = state[i, 0]
        out[2 + i] = state[i, 1]
        out[4 + i] = (F[i] - b[i] * state[i, 1] - kx[i] * state[i, 0]) / m[i]


#: Observer state layout: w_hat (2), z (2), a_prev (2), JMinv of the last step (6), flags.
OB_W, OB_Z, OB_A, OB_JMINV, OB_HAS_A, OB_HAS_Z = 0, 2, 4, 6, 12, 13
OB_SIZE = 14


@kernel
def observer_step(arm, gamma, dt, paper_form, st, q, qd, Xdd, ev, out):
    """Disturbance observer, eqs. (17)-(19), exact-rate discretisation (gamma = 1 - e^(-l dt)):

        auxiliary  z_k = z_{k-1} + gamma (a_{k-1} - w_{k-1}),   w_k = z_k - (gamma/dt) x2_k
        paper      w_k = (1 - gamma) w_{k-1} + gamma (a_{k-1} - Xdd_k)

    x2 = Xd the task velocity, a_{k-1} = J M^-1 delta(tau_{k-1}) (:func:`observer_command`).
    ``out`` (4,) = w_hat (m/s^2), Phi_hat = M_x w_hat (N). Returns False at a singular pose.
    """
    if not nominal_eval(arm, q, qd, ev):
        return False
    x2x, x2z = ev[EV_XD], ev[EV_XD + 1]
    has_a = st[OB_HAS_A] != 0.0
    for i in range(2):
        g = gamma[i]
        x2 = x2x if i == 0 else x2z
        if has_a:
            if paper_form:
                st[OB_W + i] = (1.0 - g) * st[OB_W + i] + g * (st[OB_A + i] - Xdd[i])
            else:
                st[OB_Z + i] = st[OB_Z + i] + g * (st[OB_A + i] - st[OB_W + i])
                st[OB_W + i] = st[OB_Z + i] - (g / dt) * x2
        if st[OB_HAS_Z] == 0.0 or not has_a:
            st[OB_Z + i] = st[OB_W + i] + (g / dt) * x2
    st[OB_HAS_Z] = 1.0
    for i in range(6):
        st[OB_JMINV + i] = ev[EV_JMINV + i]
    w0, w1 = st[OB_W], st[OB_W + 1]
    out[0], out[1] = w0, w1
    out[2] = ev[EV_LAM + 0] * w0 + ev[EV_LAM + 1] * w1
    out[3] = ev[EV_LAM + 2] * w0 + ev[EV_LAM + 3] * w1
    return True


@kernel
def observer_command(tau_max, st, tau):
    """a_{k-1} for the next step: J M^-1 delta(tau) at the last evaluated pose."""
    u0 = saturate(tau[0], tau_max[0])
    u1 = saturate(tau[1], tau_max[1])
    u2 = saturate(tau[2], tau_max[2])
    j = OB_JMINV
    st[OB_A] = st[j] * u0 + st[j + 1] * u1 + st[j + 2] * u2
    st[OB_A + 1] = st[j + 3] * u0 + st[j + 4] * u1 + st[j + 5] * u2
    st[OB_HAS_A] = 1.0


@kernel
def leso_step(Phi, Ga, Gy0, Gdy, z, y_prev, y, a_prev):
    """Third-order linear ESO per axis (bandwidth form), exact for a_u held and y ramping:

        z <- Phi z + G_a a_u + G_y0 y_{k-1} + G_dy (y_k - y_{k-1})

    ``z`` (2, 3) = [position, velocity, total disturbance] per axis."""
    for i in range(2):
        n0 = Phi[i, 0, 0] * z[i, 0] + Phi[i, 0, 1] * z[i, 1] + Phi[i, 0, 2] * z[i, 2]
        n1 = Phi[i, 1, 0] * z[i, 0] + Phi[i, 1, 1] * z[i, 1] + Phi[i, 1, 2] * z[i, 2]
        n2 = Phi[i, 2, 0] * z[i, 0] + Phi[i, 2, 1] * z[i, 1] + Phi[i, 2, 2] * z[i, 2]
        dy = y[i] - y_prev[i]
        z[i, 0] = n0 + Ga[i, 0] * a_prev[i] + Gy0[i, 0] * y_prev[i] + Gdy[i, 0] * dy
        z[i, 1] = n1 + Ga[i, 1] * a_prev[i] + Gy0[i, 1] * y_prev[i] + Gdy[i, 1] * dy
        z[i, 2] = n2 + Ga[i, 2] * a_prev[i] + Gy0[i, 2] * y_prev[i] + Gdy[i, 2] * dy
        y_prev[i] = y[i]


# ----------------------------------------------------------------------------- the impedance frame
#: ``info`` layout every controller step writes (the controller node publishes it, the closed
#: loop records X_r, u, s and phi_hat from it).
IN_X, IN_XD, IN_XR, IN_XDR, IN_U, IN_ACMD, IN_TAU, IN_S, IN_E, IN_WHAT, IN_PHIHAT = (
    0, 2, 4, 6, 8, 10, 12, 15, 17, 19, 21)
IN_SIZE = 23
#: Scratch floats a step may use in ``out.work``: 0-5 the outer loop, 8-19 the inner loops.
WORK_SIZE = 20
#: The frame's scalar state (``FrameState.flags``): ticks computed, outer loop started.
FL_TICK, FL_STARTED = 0, 1
FL_SIZE = 2


@kernel
def sig_pow(x, beta):
    """sig(x)^beta = |x|^beta sign(x), never a power of a negative base."""
    if x > 0.0:
        return x ** beta
    if x < 0.0:
        return -((-x) ** beta)
    return 0.0


@kernel
def switching(s, phi):
    """sign(s), or sat(s / phi) inside a boundary layer phi > 0."""
    if phi > 0.0:
        v = s / phi
        return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
    if s > 0.0:
        return 1.0
    if s < 0.0:
        return -1.0
    return 0.0


# inlined where it is called (numba IR): a call that takes records costs a pair of reference
# counts per array in them (see uam_control.jit, borrowed)
@kernel(inline="always")
def frame_begin(F, FS, inp, ev, work):
    """The part every impedance controller shares before its inner loop.

    The nominal model at the measured (q, qd) into ``ev`` (:func:`nominal_eval`), then the outer
    loop, eq. (12): X_r = X_d - dX with the impedance filter driven by F_e (``work[0:6]``).
    ``F`` the frame's parameters (:class:`uam_control.controllers.base.Frame`), ``FS`` its state.

    Returns (ok, X_r, Xd_r, Xdd_r); ok False at a singular configuration (M_x not finite:
    nothing was changed).
    """
    if not nominal_eval(F.arm, inp.q, inp.qd, ev):
        return False, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
    impedance_step(F.Ad, F.Bd, F.m, F.b, F.k, FS.filt, FS.F_prev, FS.flags[FL_STARTED] != 0.0, inp.F_e, work)
    FS.flags[FL_STARTED] = 1.0
    X_d, Xd_d, Xdd_d = inp.X_d, inp.Xd_d, inp.Xdd_d
    Xr = (X_d[0] - work[0], X_d[1] - work[1])
    Xdr = (Xd_d[0] - work[2], Xd_d[1] - work[3])
    Xddr = (Xdd_d[0] - work[4], Xdd_d[1] - work[5])
    return True, Xr, Xdr, Xddr


@kernel(inline="always")
def frame_end(F, FS, inp, ev, a_cmd, s, w_hat, Xr, Xdr, out):
    """The part every impedance controller shares after its inner loop: the torque of the task
    acceleration command ``a_cmd`` (2,), the tick count and ``out.info``.

    u = M_x a_cmd (eq. 28) and, for the redundant arm (dynamically consistent)::

        tau = J^T u + (I - J^T Jbar^T) tau_0,  Jbar^T = M_x J M^-1,  tau_0 = K_n (q_d - q) - D_n qd

    ``info`` receives X, Xd, X_r, Xd_r, u, a_cmd, tau, s, e, w_hat and Phi_hat = M_x w_hat
    (IN_* layout); ``s`` and ``w_hat`` (2,) are the inner loop's sliding variable and
    disturbance estimate (zeros where it has none).
    """
    Lam00, Lam01, Lam10, Lam11 = ev[EV_LAM], ev[EV_LAM + 1], ev[EV_LAM + 2], ev[EV_LAM + 3]
    q, qd, q_d = inp.q, inp.qd, inp.q_d
    tau = out.tau
    u0 = Lam00 * a_cmd[0] + Lam01 * a_cmd[1]
    u1 = Lam10 * a_cmd[0] + Lam11 * a_cmd[1]
    J = ev[EV_J:EV_J + 6]
    Jm = ev[EV_JMINV:EV_JMINV + 6]
    t0 = out.work[16:19]
    for j in range(3):
        t0[j] = F.kn[j] * (q_d[j] - q[j]) - F.dn[j] * qd[j]
    jm0 = Jm[0] * t0[0] + Jm[1] * t0[1] + Jm[2] * t0[2]     # J M^-1 tau_0
    jm1 = Jm[3] * t0[0] + Jm[4] * t0[1] + Jm[5] * t0[2]
    b0 = Lam00 * jm0 + Lam01 * jm1                           # Jbar^T tau_0
    b1 = Lam10 * jm0 + Lam11 * jm1
    for j in range(3):
        tau[j] = J[j] * u0 + J[3 + j] * u1 + t0[j] - (J[j] * b0 + J[3 + j] * b1)
    FS.flags[FL_TICK] += 1.0
    info = out.info
    X0, X1 = ev[EV_X], ev[EV_X + 1]
    info[IN_X], info[IN_X + 1] = X0, X1
    info[IN_XD], info[IN_XD + 1] = ev[EV_XD], ev[EV_XD + 1]
    info[IN_XR], info[IN_XR + 1] = Xr
    info[IN_XDR], info[IN_XDR + 1] = Xdr
    info[IN_U], info[IN_U + 1] = u0, u1
    info[IN_ACMD], info[IN_ACMD + 1] = a_cmd[0], a_cmd[1]
    for j in range(3):
        info[IN_TAU + j] = tau[j]
    info[IN_S], info[IN_S + 1] = s[0], s[1]
    info[IN_E], info[IN_E + 1] = Xr[0] - X0, Xr[1] - X1
    info[IN_WHAT], info[IN_WHAT + 1] = w_hat[0], w_hat[1]
    info[IN_PHIHAT] = Lam00 * w_hat[0] + Lam01 * w_hat[1]
    info[IN_PHIHAT + 1] = Lam10 * w_hat[0] + Lam11 * w_hat[1]
