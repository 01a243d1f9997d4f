"""The vehicle's flight controller: a PX4-style multicopter cascade, part of the coupled plant.

It belongs to the vehicle, as an autopilot does: the coupled engine (:mod:`uam_sim.uam_engine`)
runs it every control period on the vehicle's state, and nothing of the arm's controllers
reaches it. Structure of PX4's ``mc_pos_control`` / ``mc_att_control`` / ``mc_rate_control``
(the cascade, not its code), the ``flight_controller`` section::

    position P        v_sp  = K_p (p_sp - p), limited to velocity_max        [position_rate]
    velocity PID      a_sp  = K_v (v_sp - v) + K_i int(v_sp - v) - K_d dv/dt   [position_rate]
    thrust vector     F_sp  = m (a_sp - g), tilt limited to tilt_max; the attitude setpoint has
                      its body z axis along -F_sp and yaw 0; the collective thrust is F_sp
                      projected on the current thrust axis                       [every tick]
    attitude P        w_sp  = 2 K_att sign(q_e0) q_e[1:4], q_e = q^-1 q_sp, limited to rate_max
    rate PID          alpha = K_r (w_sp - w) + K_ri int(w_sp - w) - K_rd dw/dt
                      tau   = I alpha + w x I w                                  [every tick]
    mixer             thrusts = A^-1 [T, tau]: thrust, roll and pitch first, then as much of the
                      yaw torque as the rotors' limits leave (PX4's priority), clipped to
                      [thrust_min, thrust_max]

Frames: world x forward, y right, z down (gravity +z); body FRD; the quaternion maps body to
world. m and I are the vehicle's with the arm at its start pose (the free joint's block of
MuJoCo's mass matrix there: what a tuned autopilot with a converged hover-thrust estimate
knows); gains are in acceleration units, so a vehicle 10^6 times heavier is flown the same way.
The state is the true one (no estimator: the odometry's noise, ``sensing.odometry_*``, is
what the arm's side sees, not what the autopilot flies on).

Rotors (quad X, PX4's numbering): 1 front right, 2 rear left, 3 front left, 4 rear right, at
(+-a, +-a) with a = arm_length / sqrt 2; 1 and 2 turn counter-clockwise seen from above
(reaction torque +k_m T about body z, down), 3 and 4 clockwise.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from uam_control.config import Config
from uam_control.params import ConfigError

#: Rotor positions (unit arm, x forward, y right) and spin signs, PX4 quad X order.
ROTOR_XY = ((1.0, 1.0), (-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0))
ROTOR_SPIN = (1.0, 1.0, -1.0, -1.0)


def rotor_layout(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """(positions (4, 2) [x, y] in the body frame (m), spin signs (4,))."""
    a = cfg.vehicle.arm_length / math.sqrt(2.0)
    return np.array(ROTOR_XY) * a, np.array(ROTOR_SPIN)


def allocation(cfg: Config) -> np.ndarray:
    """A (4, 4): [T, tau_x, tau_y, tau_z] = A @ thrusts (body FRD, about the centre of mass)."""
    xy, spin = rotor_layout(cfg)
    km = cfg.vehicle.moment_coefficient
    return np.array([np.ones(4), -xy[:, 1], xy[:, 0], spin * km])


# The cascade's parameters (one float vector) and state (another), for the compiled step.
(P_M, P_I, P_G, P_KP, P_KV, P_KI, P_KD, P_VMAX, P_TAN, P_KATT, P_WMAX, P_KR, P_KRI, P_KRD, P_RLIM, P_ALIM,
 P_AINV, P_TMIN, P_TMAX, P_DT, P_DTPOS, P_EVERY, P_OFF) = (0, 1, 4, 7, 10, 13, 16, 19, 21, 22, 25, 28, 31, 34, 37,
                                                          40, 43, 59, 60, 61, 62, 63, 64)
P_SIZE = 65
(S_PSP, S_HOLD, S_IV, S_IR, S_VPREV, S_HAVEV, S_WPREV, S_HAVEW, S_F, S_T, S_TAU) = (0, 3, 7, 10, 13, 16, 17, 20, 21,
                                                                                  24, 25)
S_SIZE = 28


class FlightController:
    """The cascade above for one vehicle: ``reset(p_sp, trim)``, then ``step(k, p, quat, v, w, out)``
    every control period k, writing the four rotor thrust commands (N) into ``out``.

    ``mass`` (kg) and ``inertia`` (3,) kg m^2 are the autopilot's model of the vehicle (with the
    arm); ``g`` (3,) the world gravity. In mode 'off' the rotors keep the thrusts of ``reset``.
    The step is one compiled kernel (:func:`flight_step`) on the parameter vector ``par`` and
    the state vector ``state``; ``p_sp``, ``T`` (the collective thrust of the last step) and
    ``tau`` (its body torque) read the state.
    """

    def __init__(self, cfg: Config, mass: float, inertia, g):
        fc, v = cfg.flight_controller, cfg.vehicle
        self.mode = fc.mode
        dt = cfg.simulation.dt
        n = 1.0 / (dt * fc.position_rate)
        every = int(round(n))
        if every < 1 or abs(n - every) > 1e-9 * n:
            raise ConfigError(f"flight_controller.position_rate = {fc.position_rate}: must divide the control "
                              f"rate 1/simulation.dt = {1.0 / dt:g} Hz into whole periods")
        P = np.zeros(P_SIZE)
        P[P_M] = float(mass)
        P[P_I:P_I + 3] = [float(x) for x in inertia]
        P[P_G:P_G + 3] = [float(x) for x in g]
        P[P_KP:P_KP + 3] = (fc.position_p[0], fc.position_p[0], fc.position_p[1])
        P[P_KV:P_KV + 3] = (fc.velocity_p[0], fc.velocity_p[0], fc.velocity_p[1])
        P[P_KI:P_KI + 3] = (fc.velocity_i[0], fc.velocity_i[0], fc.velocity_i[1])
        P[P_KD:P_KD + 3] = (fc.velocity_d[0], fc.velocity_d[0], fc.velocity_d[1])
        P[P_VMAX:P_VMAX + 2] = fc.velocity_max
        tan_tilt = math.tan(fc.tilt_max)
        P[P_TAN] = tan_tilt
        P[P_KATT:P_KATT + 3] = fc.attitude_p
        P[P_WMAX:P_WMAX + 3] = fc.rate_max
        P[P_KR:P_KR + 3], P[P_KRI:P_KRI + 3], P[P_KRD:P_KRD + 3] = fc.rate_p, fc.rate_i, fc.rate_d
        P[P_RLIM:P_RLIM + 3] = fc.rate_integral_limit
        gn = math.sqrt(sum(float(x) * float(x) for x in g))
        #: bounds of the velocity integrators' acceleration: the tilt limit's horizontally, g vertically
        P[P_ALIM:P_ALIM + 3] = (gn * tan_tilt, gn * tan_tilt, gn)
        P[P_AINV:P_AINV + 16] = np.linalg.inv(allocation(cfg)).ravel()
        P[P_TMIN], P[P_TMAX] = v.thrust_min, v.thrust_max
        P[P_DT], P[P_DTPOS], P[P_EVERY] = dt, every * dt, every
        P[P_OFF] = 1.0 if self.mode == 'off' else 0.0
        self.par = P
        self.state = np.zeros(S_SIZE)
        self.reset(np.zeros(3), np.zeros(4), np.zeros(3))
        self._prime()

    def _prime(self) -> None:
        """One step on scratch copies: numba loads (or compiles) the kernel now."""
        flight_step(self.par, self.state.copy(), 0, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                    np.zeros(3), np.zeros(4))

    def reset(self, p_sp, thrusts, alpha_trim) -> None:
        """Hold ``p_sp`` (3,) with yaw 0; the rotors start at ``thrusts`` (4,) (mode 'off':
        stay there); the rate integrators start at ``alpha_trim`` (3,) rad/s^2 (the trim of a
        vehicle that hovered before t = 0; zeros for one that did not)."""
        P, S = self.par, self.state
        S[:] = 0.0
        S[S_PSP:S_PSP + 3] = [float(x) for x in p_sp]
        S[S_HOLD:S_HOLD + 4] = [float(x) for x in thrusts]
        # the integrators hold int(e); their contribution is K_ri int(e) (or the trim itself where K_ri = 0)
        for i in range(3):
            k = P[P_KRI + i]
            S[S_IR + i] = float(alpha_trim[i]) / k if k > 0.0 else float(alpha_trim[i])
        F = [-P[P_M] * x for x in P[P_G:P_G + 3].tolist()]   # the hover thrust vector until the first position step
        S[S_F:S_F + 3] = F
        S[S_T] = math.sqrt(sum(x * x for x in F))

    @property
    def p_sp(self) -> list:
        return self.state[S_PSP:S_PSP + 3].tolist()

    @property
    def T(self) -> float:
        return float(self.state[S_T])

    @property
    def tau(self) -> tuple:
        return tuple(self.state[S_TAU:S_TAU + 3].tolist())

    def step(self, k: int, p, quat, v, w, out) -> None:
        """Rotor thrust commands (4,) of tick ``k`` into ``out`` from the vehicle's position
        ``p``, attitude ``quat`` (w, x, y, z; body to world), velocity ``v`` (world) and body
        rate ``w`` (body)."""
        flight_step(self.par, self.state, k, p, quat, v, w, out)


@njit(cache=True, error_model='numpy', nogil=True)
def _clampf(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@njit(cache=True, error_model='numpy', nogil=True)
def _position(P, S, p, v):
    vsp0 = P[P_KP] * (S[S_PSP] - p[0])
    vsp1 = P[P_KP + 1] * (S[S_PSP + 1] - p[1])
    vsp2 = P[P_KP + 2] * (S[S_PSP + 2] - p[2])
    h = math.hypot(vsp0, vsp1)
    if h > P[P_VMAX]:
        vsp0 *= P[P_VMAX] / h
        vsp1 *= P[P_VMAX] / h
    vsp2 = _clampf(vsp2, -P[P_VMAX + 1], P[P_VMAX + 1])
    vsp = (vsp0, vsp1, vsp2)
    F = np.empty(3)
    have = S[S_HAVEV] != 0.0
    for i in range(3):
        e = vsp[i] - v[i]
        ki = P[P_KI + i]
        if ki > 0.0:
            lim = P[P_ALIM + i] / ki
            S[S_IV + i] = _clampf(S[S_IV + i] + e * P[P_DTPOS], -lim, lim)
        dv = (v[i] - S[S_VPREV + i]) / P[P_DTPOS] if have else 0.0
        a = P[P_KV + i] * e + ki * S[S_IV + i] - P[P_KD + i] * dv
        F[i] = P[P_M] * (a - P[P_G + i])
    for i in range(3):
        S[S_VPREV + i] = v[i]
    S[S_HAVEV] = 1.0
    # thrust must point up (-z); the horizontal part limited by the tilt
    Fz = min(F[2], -0.1 * P[P_M] * P[P_G + 2]) if P[P_G + 2] > 0 else F[2]
    h = math.hypot(F[0], F[1])
    hmax = abs(Fz) * P[P_TAN]
    if h > hmax:
        F[0] *= hmax / h
        F[1] *= hmax / h
    S[S_F] = F[0]
    S[S_F + 1] = F[1]
    S[S_F + 2] = Fz


@njit(cache=True, error_model='numpy', nogil=True)
def flight_step(P, S, k, p, quat, v, w, out):
    """One step of the cascade (module doc) on parameters ``P`` and state ``S`` (the layouts
    P_*, S_*): the rotor thrust commands (4,) of tick ``k`` into ``out``."""
    if P[P_OFF] != 0.0:
        for j in range(4):
            out[j] = S[S_HOLD + j]
        return
    if k % int(P[P_EVERY]) == 0:
        _position(P, S, p, v)
    F0, F1, F2 = S[S_F], S[S_F + 1], S[S_F + 2]
    qw, qx, qy, qz = quat[0], quat[1], quat[2], quat[3]
    # current body z axis (third column of R)
    r13 = 2.0 * (qx * qz + qw * qy)
    r23 = 2.0 * (qy * qz - qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
    T = -(F0 * r13 + F1 * r23 + F2 * r33)
    # attitude setpoint: b3 = -F/|F|, heading x_c = world x (yaw 0)
    n = math.sqrt(F0 * F0 + F1 * F1 + F2 * F2)
    b30, b31, b32 = -F0 / n, -F1 / n, -F2 / n
    # b2 = b3 x x_c / |.|, x_c = (1, 0, 0)
    nb2 = math.hypot(b32, -b31)
    b20, b21, b22 = 0.0, b32 / nb2, -b31 / nb2
    b10 = b21 * b32 - b22 * b31
    b11 = b22 * b30 - b20 * b32
    b12 = b20 * b31 - b21 * b30
    sw, sx, sy, sz = _quat_of_f(b10, b11, b12, b20, b21, b22, b30, b31, b32)
    # q_e = q^-1 q_sp
    ew = qw * sw + qx * sx + qy * sy + qz * sz
    ex = qw * sx - qx * sw - qy * sz + qz * sy
    ey = qw * sy + qx * sz - qy * sw - qz * sx
    ez = qw * sz - qx * sy + qy * sx - qz * sw
    sgn = 2.0 if ew >= 0.0 else -2.0
    wsp = (_clampf(sgn * P[P_KATT] * ex, -P[P_WMAX], P[P_WMAX]),
           _clampf(sgn * P[P_KATT + 1] * ey, -P[P_WMAX + 1], P[P_WMAX + 1]),
           _clampf(sgn * P[P_KATT + 2] * ez, -P[P_WMAX + 2], P[P_WMAX + 2]))
    have = S[S_HAVEW] != 0.0
    alpha = np.empty(3)
    for i in range(3):
        e = wsp[i] - w[i]
        kri = P[P_KRI + i]
        if kri > 0.0:
            lim = P[P_RLIM + i] / kri
            S[S_IR + i] = _clampf(S[S_IR + i] + e * P[P_DT], -lim, lim)
            ii = kri * S[S_IR + i]
        else:
            ii = S[S_IR + i]
        dw = (w[i] - S[S_WPREV + i]) / P[P_DT] if have else 0.0
        alpha[i] = P[P_KR + i] * e + ii - P[P_KRD + i] * dw
    for i in range(3):
        S[S_WPREV + i] = w[i]
    S[S_HAVEW] = 1.0
    I0, I1, I2 = P[P_I], P[P_I + 1], P[P_I + 2]
    Iw0, Iw1, Iw2 = I0 * w[0], I1 * w[1], I2 * w[2]
    t0 = I0 * alpha[0] + w[1] * Iw2 - w[2] * Iw1
    t1 = I1 * alpha[1] + w[2] * Iw0 - w[0] * Iw2
    t2 = I2 * alpha[2] + w[0] * Iw1 - w[1] * Iw0
    S[S_T] = T
    S[S_TAU] = t0
    S[S_TAU + 1] = t1
    S[S_TAU + 2] = t2
    # mixer, yaw last (PX4's priority): thrust, roll and pitch first, then as much of the yaw
    # torque as keeps every rotor within its limits, then the limits
    lo, hi = P[P_TMIN], P[P_TMAX]
    u = np.empty(4)
    for j in range(4):
        a = P_AINV + 4 * j
        u[j] = P[a] * T + P[a + 1] * t0 + P[a + 2] * t1
    lam = 1.0
    for j in range(4):
        y = P[P_AINV + 4 * j + 3] * t2
        if y > 0.0 and u[j] + y > hi:
            lam = min(lam, max(hi - u[j], 0.0) / y)
        elif y < 0.0 and u[j] + y < lo:
            lam = min(lam, max(u[j] - lo, 0.0) / -y)
    for j in range(4):
        out[j] = _clampf(u[j] + lam * P[P_AINV + 4 * j + 3] * t2, lo, hi)


@njit(cache=True, error_model='numpy', nogil=True)
def _quat_of_f(r11, r21, r31, r12, r22, r32, r13, r23, r33):
    """The unit quaternion (w, x, y, z) of the rotation matrix with columns b1 = (r11, r21, r31),
    b2 = (r12, r22, r32), b3 = (r13, r23, r33)."""
    tr = r11 + r22 + r33
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return 0.25 * s, (r32 - r23) / s, (r13 - r31) / s, (r21 - r12) / s
    if r11 > r22 and r11 > r33:
        s = 2.0 * math.sqrt(1.0 + r11 - r22 - r33)
        return (r32 - r23) / s, 0.25 * s, (r12 + r21) / s, (r13 + r31) / s
    if r22 > r33:
        s = 2.0 * math.sqrt(1.0 + r22 - r11 - r33)
        return (r13 - r31) / s, (r12 + r21) / s, 0.25 * s, (r23 + r32) / s
    s = 2.0 * math.sqrt(1.0 + r33 - r11 - r22)
    return (r21 - r12) / s, (r13 + r31) / s, (r23 + r32) / s, 0.25 * s
