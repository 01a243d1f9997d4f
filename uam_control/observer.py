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

from uam_control import kernels as kn
from uam_control.arm import ArmModel, arm_vector


def task_inertia(M: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Cartesian inertia M_x = (J M^-1 J^T)^-1, (2, 2) kg (eq. (13), for the redundant arm)."""
    return np.linalg.inv(J @ np.linalg.solve(M, J.T))


class NominalModel:
    """The controller's model of the arm: rigid links plus reflected motor inertia."""

    def __init__(self, arm_params, motor_inertia):
        self.arm = ArmModel(arm_params, extra_joint_inertia=motor_inertia)
        self.vector = arm_vector(self.arm)

    def evaluate(self, q, qd) -> dict:
        """Everything a controller or observer needs at (q, qd), one pass of the compiled
        :func:`uam_control.kernels.nominal_eval`: M (3, 3), J (2, 3), Lam = M_x (2, 2),
        JMinv = J M^-1 (2, 3), X (2,), Xd (2,)."""
        ev = np.empty(kn.EV_SIZE)
        kn.nominal_eval(self.vector, np.array(q, dtype=float), np.array(qd, dtype=float), ev)
        m = ev[kn.EV_M:kn.EV_M + 6]
        M = np.array([[m[0], m[1], m[2]], [m[1], m[3], m[4]], [m[2], m[4], m[5]]])
        return {"M": M, "J": ev[kn.EV_J:kn.EV_J + 6].reshape(2, 3).copy(),
                "Lam": ev[kn.EV_LAM:kn.EV_LAM + 4].reshape(2, 2).copy(),
                "JMinv": ev[kn.EV_JMINV:kn.EV_JMINV + 6].reshape(2, 3).copy(),
                "X": ev[kn.EV_X:kn.EV_X + 2].copy(), "Xd": ev[kn.EV_XD:kn.EV_XD + 2].copy()}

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
    accelerometer (the plant publishes the gripper acceleration). The update is the compiled
    :func:`uam_control.kernels.observer_step`; this class validates the samples and holds the
    state (``state``, layout ``kernels.OB_*``).

    Parameters
    ----------
    model : NominalModel
    gain : (2,) 1/s, observer gain l per axis.
    dt : s
    form : 'auxiliary' or 'paper'
    tau_max : (3,) N m, the saturation the observer applies to the commanded torque
        (None: the torque is taken as applied).
    """

    def __init__(self, model: NominalModel, gain, dt: float, form: str = "auxiliary", tau_max=None):
        if form not in ("auxiliary", "paper"):
            raise ValueError(f"dob.form = {form!r}: must be 'auxiliary' or 'paper'")
        self.model = model
        self.l = np.asarray(gain, dtype=float)
        self.dt = float(dt)
        self.form = form
        self.tau_max = None if tau_max is None else np.asarray(tau_max, dtype=float)
        # no saturation: a limit so large that tanh(tau / limit) = tau / limit to rounding
        self.limit = np.full(3, 1e150) if self.tau_max is None else self.tau_max.copy()
        self.gamma = 1.0 - np.exp(-self.l * self.dt)
        self.state = np.zeros(kn.OB_SIZE)
        self._ev = np.empty(kn.EV_SIZE)
        self._out = np.empty(4)
        self.reset()
        self._prime()

    def _prime(self) -> None:
        """Call the kernels once on scratch state: numba loads (or compiles) them now, at
        start-up, not in the first tick of a run."""
        st = self.state.copy()
        q = np.array([0.0, 0.9, 0.9])
        kn.observer_step(self.model.vector, self.gamma, self.dt, self.form == "paper", st, q, np.zeros(3),
                         np.zeros(2), self._ev, self._out)
        kn.observer_command(self.limit, st, np.zeros(3))

    def reset(self) -> None:
        self.state[:] = 0.0

    @property
    def w_hat(self) -> np.ndarray:
        return self.state[kn.OB_W:kn.OB_W + 2].copy()

    @property
    def z(self) -> np.ndarray:
        return self.state[kn.OB_Z:kn.OB_Z + 2].copy()

    @property
    def _a_prev(self):
        return self.state[kn.OB_A:kn.OB_A + 2].copy() if self.state[kn.OB_HAS_A] else None

    def step(self, q, qd, Xdd=None):
        """Update with the measurement of this tick; returns (w_hat (2,) m/s^2, Phi_hat (2,) N).

        Call :meth:`command` after each control step with the torque commanded for the next
        period (the observer applies the saturation model itself).
        """
        q = np.array(q, dtype=float)      # writable contiguous copies (one kernel variant)
        qd = np.array(qd, dtype=float)
        if q.shape != (3,) or qd.shape != (3,) or not all(map(math.isfinite, q.tolist() + qd.tolist())):
            raise ValueError(f"observer: q and qd must be 3 finite numbers, got {q.tolist()}, {qd.tolist()}")
        paper = self.form == "paper"
        if paper and self.state[kn.OB_HAS_A]:
            if Xdd is None or np.shape(Xdd) != (2,) or not np.all(np.isfinite(Xdd)):
                raise ValueError(f"observer: the paper form needs a finite acceleration Xdd (2,), got {Xdd!r}")
        xdd = np.zeros(2) if Xdd is None else np.array(Xdd, dtype=float)
        if not kn.observer_step(self.model.vector, self.gamma, self.dt, paper, self.state, q, qd, xdd,
                                self._ev, self._out):
            raise ValueError(f"observer: singular arm configuration q = {q.tolist()}: M_x is not finite")
        return self._out[0:2].copy(), self._out[2:4].copy()

    def command(self, tau_cmd) -> None:
        """Record the torque commanded for the period that starts now (at the last state)."""
        tau_cmd = np.array(tau_cmd, dtype=float)
        if tau_cmd.shape != (3,) or not all(map(math.isfinite, tau_cmd.tolist())):
            raise ValueError(f"observer: tau must be 3 finite numbers, got {tau_cmd.tolist()}")
        kn.observer_command(self.limit, self.state, tau_cmd)


def make_observer(cfg, model: NominalModel | None = None) -> DisturbanceObserver:
    """The observer of ``cfg`` (controller.dob) on the nominal model (``model``, or a new one)."""
    model = model or NominalModel(cfg.arm, cfg.transmission.motor_inertia)
    d = cfg.controller.dob
    return DisturbanceObserver(model, d.gain, cfg.simulation.dt, d.form, cfg.transmission.torque_limit)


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
        # stacked per axis for the compiled step (uam_control.kernels.leso_step)
        self.Phi, self.G_a, self.G_y0, self.G_dy = (np.ascontiguousarray(np.stack(m))
                                                    for m in zip(*self._mats))
        self.z = np.zeros((2, 3))
        self.y_prev = np.zeros(2)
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
        self.z[:] = 0.0
        self.z[:, 0] = y0
        if v0 is not None:
            self.z[:, 1] = v0
        self.y_prev[:] = y0

    def step(self, y, a_prev) -> np.ndarray:
        """Advance one period with a_u = a_prev held and y moving from the last sample to ``y``.
        Returns z (2, 3): [position, velocity, total disturbance] per axis."""
        kn.leso_step(self.Phi, self.G_a, self.G_y0, self.G_dy, self.z, self.y_prev,
                     np.array(y, dtype=float), np.array(a_prev, dtype=float))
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
        self.Ad = np.zeros((2, 2, 2))
        self.Bd = np.zeros((2, 2))
        for i, (m, b, k) in enumerate(zip(self.m, self.b, self.k)):
            A = np.array([[0.0, 1.0, 0.0], [-k / m, -b / m, 1.0 / m], [0.0, 0.0, 0.0]])
            E = expm(A * dt)
            self.Ad[i], self.Bd[i] = E[:2, :2], E[:2, 2]
        self.state = np.zeros((2, 2))  # per axis [dX, dX']
        self.F_prev = np.zeros(2)
        self.started = False
        self._out = np.empty(6)
        self.reset()

    def reset(self) -> None:
        self.state[:] = 0.0
        self.F_prev[:] = 0.0
        self.started = False

    def step(self, F_e):
        """Returns (dX, dXd, dXdd), each (2,) (the compiled :func:`uam_control.kernels.impedance_step`)."""
        o = self._out
        kn.impedance_step(self.Ad, self.Bd, self.m, self.b, self.k, self.state, self.F_prev, self.started,
                          np.array(F_e, dtype=float), o)
        self.started = True
        return o[0:2].copy(), o[2:4].copy(), o[4:6].copy()
