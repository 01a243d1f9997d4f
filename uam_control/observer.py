"""Disturbance observers and the impedance filter (ROS-free).

Task-space model used by every controller (the paper's eqs. (14) and (16), written for both
axes at once, M_x(X) = (J M_c^-1 J^T)^-1 with M_c = M(q) + J_m the rigid-joint limit of
eq. (11))::

    Xdd = M_x^-1 (u_a - Phi) = a_u - w,     a_u = J M_c^-1 delta(tau),   w = M_x^-1 Phi

``a_u`` is the task acceleration the applied (saturated) torque would give on the nominal
model; ``w`` is the lumped disturbance in acceleration units: Coriolis and gravity terms,
the contact force, the cable dynamics, the quadrotor's hover motion, and the external
disturbance. The paper writes the observer for Phi in force units; we estimate w, for which
the estimation error obeys e' = -l e exactly even though M_x(X) changes with the pose, and
report Phi_hat = M_x w_hat.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from uam_sim.arm import ArmModel, FastArm, solve_sym3


def task_inertia(M: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Cartesian inertia M_x = (J M^-1 J^T)^-1, (2, 2) kg (eq. (13), for the redundant arm)."""
    return np.linalg.inv(J @ np.linalg.solve(M, J.T))


class NominalModel:
    """The controller's model of the arm: rigid links plus reflected motor inertia."""

    def __init__(self, arm_params, motor_inertia):
        self.arm = ArmModel(arm_params, extra_joint_inertia=motor_inertia)
        self._fast = FastArm(self.arm)
        self._last = (None, None)

    def evaluate(self, q, qd) -> dict:
        """Everything a controller or observer needs at (q, qd), one pass: M (3, 3), J (2, 3),
        Lam = M_x (2, 2), JMinv = J M^-1 (2, 3), X (2,), Xd (2,).

        The last evaluation is kept: an observer and a controller that share this model
        (in-process simulation) evaluate the same (q, qd) once per tick. The arrays of the
        returned dict are shared with the next caller at the same (q, qd): read them only."""
        q0, q1, q2 = (float(v) for v in q)
        w0, w1, w2 = (float(v) for v in qd)
        key = (q0, q1, q2, w0, w1, w2)
        if self._last[0] == key:
            return self._last[1]
        Mv, _, X, Xd, Jv, _ = self._fast.terms(q0, q1, q2, w0, w1, w2, 0.0, 0.0)
        M = np.array([[Mv[0], Mv[1], Mv[2]], [Mv[1], Mv[3], Mv[4]], [Mv[2], Mv[4], Mv[5]]])
        J = np.array([Jv[:3], Jv[3:]])
        JMinv = np.array([solve_sym3(Mv, *Jv[:3]), solve_sym3(Mv, *Jv[3:])])  # rows of J M^-1
        A = JMinv @ J.T                                  # J M^-1 J^T, symmetric 2x2
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        Lam = np.array([[A[1, 1], -A[0, 1]], [-A[1, 0], A[0, 0]]]) / det
        ev = {"M": M, "J": J, "Lam": Lam, "JMinv": JMinv, "X": np.array(X), "Xd": np.array(Xd)}
        self._last = (key, ev)
        return ev

    def applied_acceleration(self, q, tau_applied) -> np.ndarray:
        """a_u = J M_c^-1 tau (2,), the task acceleration of a torque on the nominal model."""
        return self.arm.jacobian(q) @ np.linalg.solve(self.arm.mass_matrix(q), tau_applied)


class DisturbanceObserver:
    """Nonlinear disturbance observer, eqs. (17)-(19), two forms.

    Continuous time, per axis, with x2 the task velocity::

        paper form      w_hat' = l (a_u - x2' - w_hat)                   (needs x2' = Xdd)
        auxiliary form  z' = l (a_u - w_hat),  w_hat = z - l x2          (W.-H. Chen's form)

    Both give e' = -l e for e = w_hat - w and constant w. Sampled at dt with the torque held
    over each period, we use the exact-rate discretisation: with gamma = 1 - exp(-l dt)::

        paper      w_k = (1 - gamma) w_{k-1} + gamma (a_{k-1} - Xdd_k)
        auxiliary  z_k = z_{k-1} + gamma (a_{k-1} - w_{k-1}),   w_k = z_k - (gamma/dt) x2_k

    For constant w and an exact velocity increment x2_k - x2_{k-1} = dt (a_{k-1} - w), the
    auxiliary form gives e_k = exp(-l dt) e_{k-1}: the continuous rate at the samples. The
    auxiliary form needs only velocities (what a robot has); the paper form needs an
    accelerometer (the plant publishes the gripper acceleration).

    Parameters
    ----------
    model : NominalModel
    gain : (2,) 1/s, observer gain l per axis.
    dt : s
    form : 'auxiliary' or 'paper'
    tau_max : (3,) N m, the saturation the observer applies to the commanded torque.
    """

    def __init__(self, model: NominalModel, gain, dt: float, form: str = "auxiliary", tau_max=None):
        if form not in ("auxiliary", "paper"):
            raise ValueError(f"dob.form = {form!r}: must be 'auxiliary' or 'paper'")
        self.model = model
        self.l = np.asarray(gain, dtype=float)
        self.dt = float(dt)
        self.form = form
        self.tau_max = None if tau_max is None else np.asarray(tau_max, dtype=float)
        self.gamma = 1.0 - np.exp(-self.l * self.dt)
        self.reset()

    def reset(self) -> None:
        self.w_hat = np.zeros(2)
        self.z = None
        self._a_prev = None

    def saturate(self, tau):
        if self.tau_max is None:
            return np.asarray(tau, dtype=float)
        return self.tau_max * np.tanh(np.asarray(tau, dtype=float) / self.tau_max)

    def step(self, q, qd, Xdd=None):
        """Update with the measurement of this tick; returns (w_hat (2,) m/s^2, Phi_hat (2,) N).

        Call :meth:`command` after each control step with the torque commanded for the next
        period (the observer applies the saturation model itself).
        """
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        if q.shape != (3,) or qd.shape != (3,) or not all(map(math.isfinite, q.tolist() + qd.tolist())):
            raise ValueError(f"observer: q and qd must be 3 finite numbers, got {q.tolist()}, {qd.tolist()}")
        if self.form == "paper" and self._a_prev is not None:
            if Xdd is None or np.shape(Xdd) != (2,) or not np.all(np.isfinite(Xdd)):
                raise ValueError(f"observer: the paper form needs a finite acceleration Xdd (2,), got {Xdd!r}")
        ev = self.model.evaluate(q, qd)
        x2 = ev["Xd"]
        if self._a_prev is not None:
            g = self.gamma
            if self.form == "auxiliary":
                self.z = self.z + g * (self._a_prev - self.w_hat)
                self.w_hat = self.z - (g / self.dt) * x2
            else:
                if Xdd is None:
                    raise ValueError("the paper-form observer needs the measured acceleration Xdd")
                self.w_hat = (1.0 - g) * self.w_hat + g * (self._a_prev - np.asarray(Xdd, dtype=float))
        if self.z is None or self._a_prev is None:
            self.z = self.w_hat + (self.gamma / self.dt) * x2
        self._ev = ev
        return self.w_hat.copy(), ev["Lam"] @ self.w_hat

    def command(self, tau_cmd) -> None:
        """Record the torque commanded for the period that starts now (at the last state)."""
        tau_cmd = np.asarray(tau_cmd, dtype=float)
        if tau_cmd.shape != (3,) or not all(map(math.isfinite, tau_cmd.tolist())):
            raise ValueError(f"observer: tau must be 3 finite numbers, got {tau_cmd.tolist()}")
        ev = self._ev
        self._a_prev = ev["JMinv"] @ self.saturate(tau_cmd)


class LinearESO:
    """Third-order linear extended state observer per axis (bandwidth form, Gao 2003).

    Model ``x'' = a_u + f`` with f the total disturbance (f = -w above)::

        z1' = z2 + 3 w_o (y - z1)
        z2' = z3 + 3 w_o^2 (y - z1) + a_u
        z3' = w_o^3 (y - z1)

    Discretised exactly for a_u held over the period and y interpolated linearly between
    samples (first-order hold), so the estimate at tick k already uses the measurement y_k.
    """

    def __init__(self, omega_o, dt: float):
        self.wo = np.asarray(omega_o, dtype=float)
        self.dt = float(dt)
        self._mats = [self._discretise(w, self.dt) for w in self.wo]
        self.reset(np.zeros(2))

    @staticmethod
    def _discretise(wo, dt):
        L = np.array([3 * wo, 3 * wo ** 2, wo ** 3])
        A = np.array([[0.0, 1, 0], [0, 0, 1], [0, 0, 0]]) - np.outer(L, [1.0, 0, 0])
        B = np.column_stack([[0.0, 1, 0], L])  # inputs [a_u, y]
        # augmented matrix for ZOH on [a_u, y0] and a ramp on y: d/dt [z; u; dy] ...
        n = 3
        Aug = np.zeros((n + 3, n + 3))
        Aug[:n, :n] = A
        Aug[:n, n:n + 2] = B
        Aug[:n, n + 2] = L  # contribution of the ramp state r(t) = (y1 - y0) t/dt
        Aug[n + 2, n + 2] = 0.0
        # r' = (y1 - y0)/dt: model with an extra constant state c = (y1 - y0)/dt, r' = c
        Big = np.zeros((n + 4, n + 4))
        Big[:n + 3, :n + 3] = Aug
        Big[n + 2, n + 3] = 1.0
        E = expm(Big * dt)
        Phi = E[:n, :n]
        G_a = E[:n, n]
        G_y0 = E[:n, n + 1]
        G_c = E[:n, n + 3]  # multiplies c = (y1 - y0)/dt, with r(0) = 0
        return Phi, G_a, G_y0, G_c / dt

    def reset(self, y0, v0=None) -> None:
        y0 = np.asarray(y0, dtype=float)
        self.z = np.zeros((2, 3))
        self.z[:, 0] = y0
        if v0 is not None:
            self.z[:, 1] = v0
        self._y_prev = y0.copy()

    def step(self, y, a_prev) -> np.ndarray:
        """Advance one period with a_u = a_prev held and y moving from the last sample to ``y``.
        Returns z (2, 3): [position, velocity, total disturbance] per axis."""
        y = np.asarray(y, dtype=float)
        for i, (Phi, Ga, Gy0, Gdy) in enumerate(self._mats):
            self.z[i] = Phi @ self.z[i] + Ga * a_prev[i] + Gy0 * self._y_prev[i] + Gdy * (y[i] - self._y_prev[i])
        self._y_prev = y.copy()
        return self.z.copy()


class ImpedanceFilter:
    """Outer loop, eq. (12), in deviation form.

    The reference the inner loop tracks is X_r = X_d - dX with, per axis::

        M_x dX'' + B_x dX' + K_x dX = F_e

    so that X = X_r realises eq. (12), M_x (Xdd_d - Xdd) + B_x (Xd_d - Xd) + K_x (X_d - X) = F_e,
    exactly. dX starts at rest at zero; it is advanced exactly over each period with F_e held,
    and dX'' at tick k uses the force measured at tick k.
    """

    def __init__(self, mass, damping, stiffness, dt: float):
        self.m = np.asarray(mass, dtype=float)
        self.b = np.asarray(damping, dtype=float)
        self.k = np.asarray(stiffness, dtype=float)
        self.dt = float(dt)
        self._mats = []
        for m, b, k in zip(self.m, self.b, self.k):
            A = np.array([[0.0, 1.0, 0.0], [-k / m, -b / m, 1.0 / m], [0.0, 0.0, 0.0]])
            E = expm(A * dt)
            self._mats.append((E[:2, :2], E[:2, 2]))
        self.reset()

    def reset(self) -> None:
        self.state = np.zeros((2, 2))  # per axis [dX, dX']
        self._F_prev = None

    def step(self, F_e):
        """Returns (dX, dXd, dXdd), each (2,)."""
        F_e = np.asarray(F_e, dtype=float)
        if self._F_prev is not None:
            for i, (Ad, Bd) in enumerate(self._mats):
                self.state[i] = Ad @ self.state[i] + Bd * self._F_prev[i]
        self._F_prev = F_e.copy()
        dX, dXd = self.state[:, 0].copy(), self.state[:, 1].copy()
        dXdd = (F_e - self.b * dXd - self.k * dX) / self.m
        return dX, dXd, dXdd
