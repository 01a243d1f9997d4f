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

A :class:`Plant` is an engine (the dynamics, :mod:`uam_sim.engine`: these equations,
compiled, or MuJoCo's) composed with the sensors and the actuators
(:mod:`uam_sim.realism`), all built from one :class:`uam_sim.engine.World`; the world's
forces (F_e, F_d, a_base) are :mod:`uam_sim.world`'s, the same for both engines.
"""
from __future__ import annotations

import math

import numpy as np

from uam_control.config import Config
from uam_control.kernels import saturate_array as saturate  # noqa: F401 - the plant's eq. (15)
from uam_sim import ENGINES  # noqa: F401 - re-exported (declared where no kernel is imported)
from uam_sim import kernels as kn
from uam_sim.engine import (SL_PO, SL_Q, SL_QD, SL_TH, SL_THD, SL_VO, STATE_SIZE,  # noqa: F401 - re-exported
                            BuiltinEngine, Engine, World)
from uam_sim.realism import Actuators, Sensors, VehicleSensors
from uam_sim.world import D_SIZE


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


def make_engine(name: str, world: World, **options) -> Engine:
    """The engine ``name`` (one of :data:`ENGINES`) of ``world``; ``options`` go to its
    constructor (MuJoCo: ``callback``; uam: ``callback``, ``start``)."""
    if name == 'builtin':
        return BuiltinEngine(world, **options)
    if name == 'mujoco':
        # Imported here, not at the top: importing MuJoCo takes 0.3 s that the built-in plant
        # (the default, every in-process study and node) does not need. Not to break a cycle:
        # uam_sim.mujoco_engine imports nothing of this module.
        from uam_sim.mujoco_engine import MujocoEngine
        return MujocoEngine(world, **options)
    if name == 'uam':
        from uam_sim.uam_engine import UamEngine
        return UamEngine(world, **options)
    raise ValueError(f"engine = {name!r}: must be one of {', '.join(ENGINES)}")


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
    engine : 'builtin' or 'mujoco'
        The dynamics (:data:`ENGINES`): the equations above, compiled
        (:class:`uam_sim.engine.BuiltinEngine`), or MuJoCo's
        (:class:`uam_sim.mujoco_engine.MujocoEngine`).
    **options
        For the engine (MuJoCo: ``callback='compiled' | 'python'``).

    A plant is its engine (``dynamics``; ``engine`` its name) composed with the sensors
    (``sensors``: what :meth:`measure` reports) and the actuators (``actuators``: what
    :meth:`actuate` applies), all built from one :class:`uam_sim.engine.World` (``world``:
    the true parameters, ``truth``, the config's with the run's model error; the
    disturbance; the initial state). The plant holds the state of the run: ``x`` (16,), the
    tick ``k``, ``t`` = k dt and the torque applied over the current period,
    ``tau_applied``. ``pp``, ``arm_vec``, ``dist``, ``rot_c``/``rot_s``, ``abuf`` and
    ``sensors`` are the arrays the compiled closed loop (:func:`uam_sim.kernels.closed_loop`)
    takes from a built-in plant.
    """

    def __init__(self, cfg: Config, q0, engine: str = 'builtin', **options):
        self.cfg = cfg
        w = self.world = World.of(cfg, q0)
        self.truth, self.arm, self.arm_vec, self.dist, self.pp = w.truth, w.arm, w.arm_vec, w.dist, w.pp
        self.q0, self.anchor = w.q0, w.anchor
        self.rot_c, self.rot_s = w.rot_c, w.rot_s
        self.dt = w.dt
        self.substeps = w.substeps
        self.K = np.array(w.truth.transmission.cable_stiffness)
        self.sensors = Sensors(cfg)
        self.actuators = Actuators(w.pp, w.hold)
        self.delay, self.kappa, self.tau_max = self.actuators.delay, self.actuators.kappa, self.actuators.tau_max
        self.dynamics = make_engine(engine, w, **options)
        self.engine = self.dynamics.name
        #: the vehicle's odometry and IMU (engine uam: :meth:`vehicle_measure`), else None
        self.vehicle_sensors = VehicleSensors(cfg) if hasattr(self.dynamics, 'vehicle_state') else None
        self._ms = np.zeros(kn.MS_SIZE)
        self._meas = np.zeros(kn.SN_SIZE)
        self.reset()
        self._prime()

    def _prime(self) -> None:
        """Call the sensors' and actuators' kernels once, on scratch copies: numba loads (or
        compiles) them now, at start-up, not in the first tick of a run (each engine primes
        its own when it is built)."""
        ms = np.zeros(kn.MS_SIZE)
        kn.sense(self.sensors.sp, self.sensors.ss.copy(), self.dt, self.x.copy(), ms,
                 np.zeros(kn.NOISE_COLUMNS), np.empty(kn.SN_SIZE))
        kn.actuate(self.pp, np.zeros(3), self.abuf.copy(), 0, np.empty(3))

    @property
    def abuf(self) -> np.ndarray:
        """The actuators' commands in flight (``actuators.buf``)."""
        return self.actuators.buf

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the start of the run: the initial state, tick 0, the holding torque."""
        self.x = self.world.x0.copy()
        self.k = 0
        self.t = 0.0
        # the applied torque that held it at rest: K(theta0 - q0)
        self.tau_applied = self.world.hold.copy()
        self.actuators.reset()
        self.sensors.reset()
        if self.vehicle_sensors is not None:
            self.vehicle_sensors.reset()
        self.dynamics.reset()

    # ------------------------------------------------------------------ dynamics
    def derivatives(self, t: float, x, tau_applied):
        """State derivative (16,) and (qdd (3,), Xdd (2,), F_e (2,)) at time t, numpy arrays."""
        dx = np.zeros(STATE_SIZE)
        ms = np.zeros(kn.MS_SIZE)
        self.dynamics.derivatives(float(t), np.array(x, dtype=float), np.array(tau_applied, dtype=float), dx, ms)
        return dx, dx[SL_QD].copy(), ms[kn.MS_XDD:kn.MS_XDD + 2].copy(), ms[kn.MS_FE:kn.MS_FE + 2].copy()

    def actuate(self, tau_cmd) -> np.ndarray:
        """The command of this tick through the actuators (saturation of eq. 15, torque-constant
        error, delay): sets and returns ``tau_applied``, the torque of the period [t_k, t_k+1)."""
        tau_cmd = np.array(tau_cmd, dtype=float)
        if tau_cmd.shape != (3,) or not all(map(math.isfinite, tau_cmd.tolist())):
            raise ValueError(f"tau_cmd must be 3 finite numbers, got {tau_cmd!r}")
        ua = np.empty(3)
        self.actuators.apply(tau_cmd, self.k, ua)
        self.tau_applied = ua
        return ua

    def advance(self) -> None:
        """Advance the state over one control period with ``tau_applied`` held."""
        ua = self.tau_applied
        if not self.dynamics.step(self.x, ua, self.k * self.dt):
            raise FloatingPointError(f"the plant state is not finite after tick {self.k} "
                                     f"(applied torque {ua.tolist()})")
        self.k += 1
        self.t = self.k * self.dt

    def step(self, tau_cmd) -> None:
        """Apply ``tau_cmd`` (3,) N m through the actuators for one control period."""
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
        d = np.empty(D_SIZE)
        ms = self._ms
        xa = self.x
        self.dynamics.outputs(self.t, xa, np.array(self.tau_applied, dtype=float), d, ms)
        mv = self._meas
        self.sensors.read(self.k, xa, ms, self.dt, mv)
        return measurement(self.t, self.k, mv, xa, ms, d)

    def vehicle_measure(self):
        """What the vehicle's sensors report at the current tick (engine uam; call after
        :meth:`measure`, whose state it reads): (odometry, (gyro (3,), specific force (3,))),
        :class:`uam_control.base_motion.Odometry` and the IMU's readings in the body frame,
        with the noise of ``sensing.odometry_*`` / ``imu_*``. ValueError on a hovering plant."""
        if self.vehicle_sensors is None:
            raise ValueError(f"the {self.engine} plant has no vehicle: odometry needs engine 'uam'")
        dyn = self.dynamics
        pos, quat, vel, rate = dyn.vehicle_state()
        _, force = dyn.imu()
        return self.vehicle_sensors.read(self.k, pos, quat, vel, rate, force)


def make_plant(cfg: Config, q0, engine: str = 'builtin', **options) -> Plant:
    """The plant of ``engine`` ('builtin' or 'mujoco'; the same API, the same world)."""
    return Plant(cfg, q0, engine, **options)
