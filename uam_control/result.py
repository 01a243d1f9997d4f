"""Time series produced by one closed-loop run (in-process or from a recording).

Every array has the time axis first; N samples at the control period ``dt``.
Cartesian quantities are in the body frame, task axes ``[x, z]`` (x forward,
z down, metres / newtons). Joint quantities have three columns, joints 1..3.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class SimResult:
    """Signals of one run, the ones the paper plots and a few more.

    Attributes
    ----------
    case, controller : str
        Case name (``case1``, ``case2``) and algorithm (``fontsm_dob``,
        ``fontsm``, ``pd_leso``).
    t : (N,) s
        Sample times, t[0] = 0.
    X : (N, 2) m
        Measured end-effector (gripper) position.
    Xdot : (N, 2) m/s
        Measured end-effector velocity.
    Xd : (N, 2) m
        Planned (desired) end-effector position from the planner.
    Xr : (N, 2) m
        Impedance-shaped reference the inner loop tracks (eq. 12 applied to
        the measured contact force). Tracking error is ``Xr - X``.
    u : (N, 2) N
        Cartesian control force of the paper (``u = M_x a_cmd``).
    tau : (N, 3) N m
        Commanded motor torque, before saturation.
    tau_applied : (N, 3) N m
        Motor torque after the smooth saturation ``tau_max tanh(tau/tau_max)``.
    F_e : (N, 2) N
        Contact force, exerted by the gripper on the target (wrist sensor).
    q, qdot : (N, 3) rad, rad/s
        Link-side joint positions and velocities.
    theta : (N, 3) rad
        Motor-side positions (cable-driven transmission).
    q_ref : (N, 3) rad
        Planned joint trajectory (null-space posture reference).
    disturbance : (N, 2) N
        Lumped external disturbance force applied at the gripper.
    base_accel : (N, 2) m/s^2
        Hover perturbation of the quadrotor (base acceleration).
    phi_hat : (N, 2) N
        Disturbance estimate of the controller (DOB or LESO) in force units;
        zeros for FONTSM without observer.
    s : (N, 2)
        Sliding variable (FONTSM family) or zeros.
    meta : dict
        Free-form metadata (parameters, seed, version).
    q_meas, qdot_meas : (N, 3), F_e_meas : (N, 2), optional
        What the sensors reported (config ``sensing``), where it differs from the truth
        above: the controller and the observer saw these; every other field is the plant's
        true signal (X, q, F_e ...) or the controller's own (Xr, u, tau ...). None when not
        recorded.
    """

    case: str
    controller: str
    t: np.ndarray
    X: np.ndarray
    Xdot: np.ndarray
    Xd: np.ndarray
    Xr: np.ndarray
    u: np.ndarray
    tau: np.ndarray
    tau_applied: np.ndarray
    F_e: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    theta: np.ndarray
    q_ref: np.ndarray
    disturbance: np.ndarray
    base_accel: np.ndarray
    phi_hat: np.ndarray
    s: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    q_meas: np.ndarray | None = None
    qdot_meas: np.ndarray | None = None
    F_e_meas: np.ndarray | None = None

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def tracking_error(self) -> np.ndarray:
        """Inner-loop tracking error ``Xr - X``, (N, 2) m."""
        return self.Xr - self.X

    ARRAY_FIELDS = (
        "t", "X", "Xdot", "Xd", "Xr", "u", "tau", "tau_applied", "F_e", "q",
        "qdot", "theta", "q_ref", "disturbance", "base_accel", "phi_hat", "s",
    )

    MEASURED_FIELDS = ("q_meas", "qdot_meas", "F_e_meas")

    def slice(self, start: int, stop: int | None = None) -> "SimResult":
        """A copy restricted to samples ``start:stop``."""
        kw = {k: getattr(self, k)[start:stop] for k in self.ARRAY_FIELDS}
        for k in self.MEASURED_FIELDS:
            v = getattr(self, k)
            kw[k] = None if v is None else v[start:stop]
        return SimResult(case=self.case, controller=self.controller, meta=dict(self.meta), **kw)
