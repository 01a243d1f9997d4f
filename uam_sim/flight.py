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
The state is the true one (no estimator yet: odometry and its noise are a later step).

Rotors (quad X, PX4's numbering): 1 front right, 2 rear left, 3 front left, 4 rear right, at
(+-a, +-a) with a = arm_length / sqrt 2; 1 and 2 turn counter-clockwise seen from above
(reaction torque +k_m T about body z, down), 3 and 4 clockwise.
"""
from __future__ import annotations

import math

import numpy as np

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


def _clamp(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


class FlightController:
    """The cascade above for one vehicle: ``reset(p_sp, trim)``, then ``step(k, p, quat, v, w, out)``
    every control period k, writing the four rotor thrust commands (N) into ``out``.

    ``mass`` (kg) and ``inertia`` (3,) kg m^2 are the autopilot's model of the vehicle (with the
    arm); ``g`` (3,) the world gravity. In mode 'off' the rotors keep the thrusts of ``reset``.
    """

    def __init__(self, cfg: Config, mass: float, inertia, g):
        fc, v = cfg.flight_controller, cfg.vehicle
        self.mode = fc.mode
        self.dt = cfg.simulation.dt
        n = 1.0 / (self.dt * fc.position_rate)
        self.every = int(round(n))
        if self.every < 1 or abs(n - self.every) > 1e-9 * n:
            raise ConfigError(f"flight_controller.position_rate = {fc.position_rate}: must divide the control "
                              f"rate 1/simulation.dt = {1.0 / self.dt:g} Hz into whole periods")
        self.dt_pos = self.every * self.dt
        self.m = float(mass)
        self.I = [float(x) for x in inertia]
        self.g = [float(x) for x in g]
        self.kp = (fc.position_p[0], fc.position_p[0], fc.position_p[1])
        self.kv = (fc.velocity_p[0], fc.velocity_p[0], fc.velocity_p[1])
        self.ki = (fc.velocity_i[0], fc.velocity_i[0], fc.velocity_i[1])
        self.kd = (fc.velocity_d[0], fc.velocity_d[0], fc.velocity_d[1])
        self.vmax = fc.velocity_max
        self.tan_tilt = math.tan(fc.tilt_max)
        self.katt = tuple(fc.attitude_p)
        self.wmax = tuple(fc.rate_max)
        self.kr, self.kri, self.krd = tuple(fc.rate_p), tuple(fc.rate_i), tuple(fc.rate_d)
        self.rlim = tuple(fc.rate_integral_limit)
        gn = math.sqrt(sum(x * x for x in self.g))
        #: bounds of the velocity integrators' acceleration: the tilt limit's horizontally, g vertically
        self.alim = (gn * self.tan_tilt, gn * self.tan_tilt, gn)
        self.Ainv = np.linalg.inv(allocation(cfg)).tolist()
        self.tmin, self.tmax = v.thrust_min, v.thrust_max
        self.reset(np.zeros(3), np.zeros(4), np.zeros(3))

    def reset(self, p_sp, thrusts, alpha_trim) -> None:
        """Hold ``p_sp`` (3,) with yaw 0; the rotors start at ``thrusts`` (4,) (mode 'off':
        stay there); the rate integrators start at ``alpha_trim`` (3,) rad/s^2 (the trim of a
        vehicle that hovered before t = 0; zeros for one that did not)."""
        self.p_sp = [float(x) for x in p_sp]
        self.hold = [float(x) for x in thrusts]
        self.iv = [0.0, 0.0, 0.0]
        # the integrators hold int(e); their contribution is K_ri int(e) (or the trim itself where K_ri = 0)
        self.ir = [float(a) / k if k > 0.0 else float(a) for a, k in zip(alpha_trim, self.kri)]
        self.v_prev = None
        self.w_prev = None
        self.F = [-self.m * x for x in self.g]     # the hover thrust vector until the first position step
        self.T = math.sqrt(sum(x * x for x in self.F))
        self.tau = [0.0, 0.0, 0.0]

    # ------------------------------------------------------------------ loops
    def _position(self, p, v) -> None:
        vsp = [self.kp[i] * (self.p_sp[i] - p[i]) for i in range(3)]
        h = math.hypot(vsp[0], vsp[1])
        if h > self.vmax[0]:
            vsp[0] *= self.vmax[0] / h
            vsp[1] *= self.vmax[0] / h
        vsp[2] = _clamp(vsp[2], -self.vmax[1], self.vmax[1])
        a = [0.0, 0.0, 0.0]
        vp = self.v_prev
        for i in range(3):
            e = vsp[i] - v[i]
            if self.ki[i] > 0.0:
                lim = self.alim[i] / self.ki[i]
                self.iv[i] = _clamp(self.iv[i] + e * self.dt_pos, -lim, lim)
            dv = 0.0 if vp is None else (v[i] - vp[i]) / self.dt_pos
            a[i] = self.kv[i] * e + self.ki[i] * self.iv[i] - self.kd[i] * dv
        self.v_prev = list(v)
        F = [self.m * (a[i] - self.g[i]) for i in range(3)]
        # thrust must point up (-z); the horizontal part limited by the tilt
        Fz = min(F[2], -0.1 * self.m * self.g[2]) if self.g[2] > 0 else F[2]
        h = math.hypot(F[0], F[1])
        hmax = abs(Fz) * self.tan_tilt
        if h > hmax:
            F[0] *= hmax / h
            F[1] *= hmax / h
        F[2] = Fz
        self.F = F

    def step(self, k: int, p, quat, v, w, out) -> None:
        """Rotor thrust commands (4,) of tick ``k`` into ``out`` from the vehicle's position
        ``p``, attitude ``quat`` (w, x, y, z; body to world), velocity ``v`` (world) and body
        rate ``w`` (body)."""
        if self.mode == 'off':
            out[:] = self.hold
            return
        if k % self.every == 0:
            self._position(p, v)
        F = self.F
        qw, qx, qy, qz = quat
        # current body z axis (third column of R)
        r13 = 2.0 * (qx * qz + qw * qy)
        r23 = 2.0 * (qy * qz - qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        T = -(F[0] * r13 + F[1] * r23 + F[2] * r33)
        # attitude setpoint: b3 = -F/|F|, heading x_c = world x (yaw 0)
        n = math.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
        b3 = (-F[0] / n, -F[1] / n, -F[2] / n)
        # b2 = b3 x x_c / |.|, x_c = (1, 0, 0)
        b2 = (0.0, b3[2], -b3[1])
        nb2 = math.hypot(b2[1], b2[2])
        b2 = (0.0, b2[1] / nb2, b2[2] / nb2)
        b1 = (b2[1] * b3[2] - b2[2] * b3[1], b2[2] * b3[0] - b2[0] * b3[2], b2[0] * b3[1] - b2[1] * b3[0])
        sw, sx, sy, sz = _quat_of(b1, b2, b3)
        # q_e = q^-1 q_sp
        ew = qw * sw + qx * sx + qy * sy + qz * sz
        ex = qw * sx - qx * sw - qy * sz + qz * sy
        ey = qw * sy + qx * sz - qy * sw - qz * sx
        ez = qw * sz - qx * sy + qy * sx - qz * sw
        sgn = 2.0 if ew >= 0.0 else -2.0
        wsp = (_clamp(sgn * self.katt[0] * ex, -self.wmax[0], self.wmax[0]),
               _clamp(sgn * self.katt[1] * ey, -self.wmax[1], self.wmax[1]),
               _clamp(sgn * self.katt[2] * ez, -self.wmax[2], self.wmax[2]))
        wp = self.w_prev
        alpha = [0.0, 0.0, 0.0]
        for i in range(3):
            e = wsp[i] - w[i]
            if self.kri[i] > 0.0:
                lim = self.rlim[i] / self.kri[i]
                self.ir[i] = _clamp(self.ir[i] + e * self.dt, -lim, lim)
                ii = self.kri[i] * self.ir[i]
            else:
                ii = self.ir[i]
            dw = 0.0 if wp is None else (w[i] - wp[i]) / self.dt
            alpha[i] = self.kr[i] * e + ii - self.krd[i] * dw
        self.w_prev = (w[0], w[1], w[2])
        I = self.I
        Iw = (I[0] * w[0], I[1] * w[1], I[2] * w[2])
        tau = (I[0] * alpha[0] + w[1] * Iw[2] - w[2] * Iw[1],
               I[1] * alpha[1] + w[2] * Iw[0] - w[0] * Iw[2],
               I[2] * alpha[2] + w[0] * Iw[1] - w[1] * Iw[0])
        self.T, self.tau = T, tau
        # mixer, yaw last (PX4's priority): thrust, roll and pitch first, then as much of the yaw
        # torque as keeps every rotor within its limits, then the limits
        A = self.Ainv
        lo, hi = self.tmin, self.tmax
        u = [A[j][0] * T + A[j][1] * tau[0] + A[j][2] * tau[1] for j in range(4)]
        lam = 1.0
        for j in range(4):
            y = A[j][3] * tau[2]
            if y > 0.0 and u[j] + y > hi:
                lam = min(lam, max(hi - u[j], 0.0) / y)
            elif y < 0.0 and u[j] + y < lo:
                lam = min(lam, max(u[j] - lo, 0.0) / -y)
        for j in range(4):
            out[j] = _clamp(u[j] + lam * A[j][3] * tau[2], lo, hi)


def _quat_of(b1, b2, b3):
    """The unit quaternion (w, x, y, z) of the rotation matrix with columns b1, b2, b3."""
    r11, r21, r31 = b1
    r12, r22, r32 = b2
    r13, r23, r33 = b3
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
