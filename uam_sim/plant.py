"""The simulated world: cable-driven flexible-joint arm, grasped target, disturbances.

State (16,), in this order::

    q (3)      link-side joint angles (rad)          qd (3)      their rates
    theta (3)  motor-side angles (rad)               thetad (3)  their rates
    p_o (2)    grasped cylinder position [x, z] (m)  v_o (2)     its velocity

Equations (Spong flexible-joint model, the two lines eq. (11) of the paper merges)::

    M(q) qdd + C(q, qd) qd + G(q, g_eff) + D_q qd = tau_c - J^T F_e + J^T F_d(t)
    J_m thetadd + D_m thetad + tau_c = delta(tau),   delta(tau) = tau_max tanh(tau / tau_max)
    tau_c = K (theta - q) + D_c (thetad - qd)      cable torque (spring with internal damping)
    m_e v_o' = F_e - K_e (p_o - p_anchor) - B_e v_o
    F_e = k_g (X - p_o) + b_g (Xd - v_o)          force of the gripper on the cylinder
    g_eff = g - a_base(t)                          hover perturbation of the quadrotor

The motor torque is held over each control period (zero-order hold) and the state is
advanced by classical RK4 with ``substeps`` equal sub-steps per period. The cylinder's
weight is carried by its tether (the anchor spring is at rest under gravity), so only the
spring-damper and inertial forces reach the gripper.
"""
from __future__ import annotations

import math

import numpy as np

from uam_control.arm import ArmModel, arm_vector
from uam_control.config import Config
from uam_control.kernels import saturate_array as saturate  # noqa: F401 - the plant's eq. (15)
from uam_sim import kernels as kn
from uam_sim.disturbance import Disturbance

STATE_SIZE = 16
SL_Q, SL_QD, SL_TH, SL_THD, SL_PO, SL_VO = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                                            slice(12, 14), slice(14, 16))


def measurement(t: float, k: int, mv, xa, ms, disturbance) -> dict:
    """The dict :meth:`Plant.measure` returns (either engine's): the sensors' readings
    ``mv`` (kernels SN_ layout), the true state ``xa`` and outputs ``ms`` (MS_ layout)."""
    return {
        "t": t, "k": k,
        "q": mv[kn.SN_Q:kn.SN_Q + 3].copy(), "qd": mv[kn.SN_QD:kn.SN_QD + 3].copy(),
        "theta": mv[kn.SN_T:kn.SN_T + 3].copy(), "thetad": mv[kn.SN_TD:kn.SN_TD + 3].copy(),
        "F_e": mv[kn.SN_FE:kn.SN_FE + 2].copy(), "Xdd": mv[kn.SN_XDD:kn.SN_XDD + 2].copy(),
        "q_true": xa[SL_Q].copy(), "qd_true": xa[SL_QD].copy(), "theta_true": xa[SL_TH].copy(),
        "thetad_true": xa[SL_THD].copy(), "F_e_true": ms[kn.MS_FE:kn.MS_FE + 2].copy(),
        "Xdd_true": ms[kn.MS_XDD:kn.MS_XDD + 2].copy(),
        "X": ms[kn.MS_X:kn.MS_X + 2].copy(), "Xd": ms[kn.MS_XD:kn.MS_XD + 2].copy(),
        "disturbance": disturbance,
    }


class Plant:
    """Flexible-joint arm in contact with a grasped spring-mass-damper target.

    Parameters
    ----------
    cfg : Config
        Full configuration (arm, transmission, target, disturbance, simulation, and the
        realism sections sensing, actuation, model_error: :mod:`uam_sim.realism`).
    q0 : (3,) rad
        Initial joint angles. The arm starts at rest in static equilibrium: cables pre-loaded
        by gravity, ``theta0 = q0 + K^-1 G(q0)``, the cylinder at the gripper and its tether
        anchor at the gripper point plus ``target.anchor_offset``.

    ``engine`` names the dynamics: 'builtin' here, 'mujoco' in the subclass
    :class:`uam_sim.mujoco_plant.MujocoPlant`. The equations are the compiled kernels of
    :mod:`uam_sim.kernels`; this class holds their parameter vector (:meth:`parameter_vector`)
    and the state. Its dynamics use the true parameters (``truth``, the config's with the
    run's model error); :meth:`measure` reports through the sensors and :meth:`actuate`
    applies a command through the actuators.
    """

    engine = 'builtin'

    def __init__(self, cfg: Config, q0):
        from uam_sim.realism import Sensors, actuation, true_config
        self.cfg = cfg
        self.truth = true_config(cfg)
        self.arm = ArmModel(self.truth.arm)
        self.arm_vec = arm_vector(self.arm)
        tr = self.truth.transmission
        self.K = np.array(tr.cable_stiffness)
        self.tau_max = np.array(tr.torque_limit)
        self.dist = Disturbance(cfg.disturbance)
        self.dt = cfg.simulation.dt
        self.substeps = cfg.simulation.substeps
        self.delay, self.kappa = actuation(cfg)
        self.sensors = Sensors(cfg)
        self.q0 = np.asarray(q0, dtype=float).copy()
        self._wk = np.zeros((6, STATE_SIZE))
        self._D = np.zeros((2 * self.substeps + 1, 4))
        self._ms = np.zeros(kn.MS_SIZE)
        self._meas = np.zeros(kn.SN_SIZE)
        # the disturbance's rotation from one RK4 stage time to the next (kernels.disturbance_stages)
        step = 0.5 * self.dt / self.substeps
        self.rot_c = np.cos(self.dist._omega * step)
        self.rot_s = np.sin(self.dist._omega * step)
        self.reset()
        self._prime()

    def _prime(self) -> None:
        """Call each kernel of a tick once, on scratch copies: numba loads (or compiles) it
        now, at start-up, not in the first tick of a run."""
        x, d = self.x.copy(), self.dist
        ms = np.empty(kn.MS_SIZE)
        kn.plant_measure(self.pp, self.arm_vec, d.weight, d._omega, d.phase, x,
                         np.array(self.tau_applied, dtype=float), 0.0, np.empty(4), ms)
        kn.sense(self.sensors.sp, self.sensors.ss.copy(), self.dt, x, ms, np.zeros(kn.NOISE_COLUMNS),
                 np.empty(kn.SN_SIZE))
        ua = np.empty(3)
        kn.actuate(self.pp, np.zeros(3), self.abuf.copy(), 0, ua)
        kn.plant_step(self.pp, self.arm_vec, d.weight, d._omega, d.phase, self.rot_c, self.rot_s, x, ua, 0.0,
                      self._wk, self._D)

    def parameter_vector(self) -> np.ndarray:
        """The plant's (true) parameters as the kernels read them (``uam_sim.kernels.PP_*``)."""
        cfg = self.truth
        tr, tg = cfg.transmission, cfg.target
        pp = np.zeros(kn.PP_SIZE)
        pp[kn.PP_K:kn.PP_K + 3] = tr.cable_stiffness
        pp[kn.PP_DC:kn.PP_DC + 3] = tr.cable_damping
        pp[kn.PP_JM:kn.PP_JM + 3] = tr.motor_inertia
        pp[kn.PP_DM:kn.PP_DM + 3] = tr.motor_damping
        pp[kn.PP_DQ:kn.PP_DQ + 3] = cfg.arm.joint_damping
        pp[kn.PP_TAUMAX:kn.PP_TAUMAX + 3] = tr.torque_limit
        pp[kn.PP_ME], pp[kn.PP_KE], pp[kn.PP_BE] = tg.mass, tg.stiffness, tg.damping
        pp[kn.PP_KG], pp[kn.PP_BG] = tg.grasp_stiffness, tg.grasp_damping
        pp[kn.PP_ANCHOR:kn.PP_ANCHOR + 2] = self.anchor
        pp[kn.PP_G:kn.PP_G + 2] = self.arm.g
        pp[kn.PP_DT] = self.dt
        pp[kn.PP_SUB] = self.substeps
        pp[kn.PP_DELAY] = self.delay
        pp[kn.PP_KAPPA:kn.PP_KAPPA + 3] = self.kappa
        return pp

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        q0 = self.q0
        x = np.zeros(STATE_SIZE)
        x[SL_Q] = q0
        x[SL_TH] = q0 + self.arm.gravity(q0) / self.K
        X0 = self.arm.fk(q0)
        x[SL_PO] = X0
        self.anchor = X0 + np.array(self.cfg.target.anchor_offset)
        self.pp = self.parameter_vector()
        self.x = x
        self.k = 0
        self.t = 0.0
        # the applied torque that held it at rest: K(theta0 - q0)
        self.tau_applied = np.array(self.arm.gravity(q0), dtype=float)
        # commands in flight (actuation.delay): the holding torque until the first arrives
        self.abuf = np.tile(self.tau_applied, (max(self.delay, 1), 1))
        self.sensors.reset()

    # ------------------------------------------------------------------ dynamics
    def derivatives(self, t: float, x, tau_applied):
        """State derivative (16,) and (qdd (3,), Xdd (2,), F_e (2,)) at time t, numpy arrays."""
        d = np.zeros(4)
        dx = np.zeros(STATE_SIZE)
        ms = np.zeros(kn.MS_SIZE)
        kn.disturbance_at(self.dist.weight, self.dist._omega, self.dist.phase, float(t), d)
        kn.plant_rhs(self.pp, self.arm_vec, np.array(x, dtype=float), np.array(tau_applied, dtype=float),
                     d, dx, ms)
        return dx, dx[3:6].copy(), ms[kn.MS_XDD:kn.MS_XDD + 2].copy(), ms[kn.MS_FE:kn.MS_FE + 2].copy()

    def actuate(self, tau_cmd) -> np.ndarray:
        """The command of this tick through the actuators (saturation of eq. 15, torque-constant
        error, delay): sets and returns ``tau_applied``, the torque of the period [t_k, t_k+1)."""
        tau_cmd = np.array(tau_cmd, dtype=float)
        if tau_cmd.shape != (3,) or not all(map(math.isfinite, tau_cmd.tolist())):
            raise ValueError(f"tau_cmd must be 3 finite numbers, got {tau_cmd!r}")
        ua = np.empty(3)
        kn.actuate(self.pp, tau_cmd, self.abuf, self.k, ua)
        self.tau_applied = ua
        return ua

    def advance(self) -> None:
        """Advance the state over one control period with ``tau_applied`` held (RK4)."""
        d = self.dist
        ua = self.tau_applied
        if not kn.plant_step(self.pp, self.arm_vec, d.weight, d._omega, d.phase, self.rot_c, self.rot_s,
                             self.x, ua, self.k * self.dt, self._wk, self._D):
            raise FloatingPointError(f"the plant state is not finite after tick {self.k} "
                                     f"(applied torque {ua.tolist()})")
        self.k += 1
        self.t = self.k * self.dt

    def step(self, tau_cmd) -> None:
        """Apply ``tau_cmd`` (3,) N m through the actuators for one control period (RK4)."""
        self.actuate(tau_cmd)
        self.advance()

    # ------------------------------------------------------------------ outputs
    def measure(self) -> dict:
        """What the sensors report at the current tick, and the truth.

        Returns a dict with, as measured (``sensing``; exact by default): q, qd, theta,
        thetad (3,), F_e (2,) (wrist force sensor), Xdd (2,) (the gripper acceleration under
        the torque last applied, the left limit at this tick; an accelerometer); true:
        q_true, qd_true, theta_true, thetad_true, F_e_true, Xdd_true, X, Xd (2,) the
        gripper's position and velocity, disturbance (4,); and t, k. Call once per tick,
        in order (the sensors' differentiator and noise stream advance with it).
        """
        dist = self.dist
        d = np.empty(4)
        ms = self._ms
        xa = self.x
        kn.plant_measure(self.pp, self.arm_vec, dist.weight, dist._omega, dist.phase, xa,
                         np.array(self.tau_applied, dtype=float), self.t, d, ms)
        mv = self._meas
        self.sensors.read(self.k, xa, ms, self.dt, mv)
        return measurement(self.t, self.k, mv, xa, ms, d)


#: The plant's engines: the built-in equations (:class:`Plant`) or MuJoCo's dynamics
#: (:class:`uam_sim.mujoco_plant.MujocoPlant`, docs/decisions.md §25).
ENGINES = ('builtin', 'mujoco')


def make_plant(cfg: Config, q0, engine: str = 'builtin') -> Plant:
    """The plant of ``engine`` ('builtin' or 'mujoco'; the same API, the same world)."""
    if engine == 'builtin':
        return Plant(cfg, q0)
    if engine == 'mujoco':
        from uam_sim.mujoco_plant import MujocoPlant   # imports mujoco only when used
        return MujocoPlant(cfg, q0)
    raise ValueError(f"engine = {engine!r}: must be one of {', '.join(ENGINES)}")
