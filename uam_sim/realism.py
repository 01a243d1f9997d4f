"""The gap between the model and the robot: model error, sensors, actuators (docs/decisions.md §18).

Three parts of the simulated world, each drawn per run from its own random stream seeded by
``disturbance.seed`` (so one seed fixes a whole run, and switching one part on does not change
the draws of another):

* :func:`true_config`: the plant's true parameters, the nominal ones of the config times
  (1 + e), e uniform in [-a, a] per parameter (``model_error``); the controller and the
  observer keep the nominal ones;
* :class:`Sensors`: encoders (resolution, noise), velocities differentiated from the measured
  angles, the wrist force sensor (noise, a per-run bias), the accelerometer (``sensing``);
* :func:`actuation`: the torque-constant error per joint and the command delay
  (``actuation``), applied by :class:`Actuators` (:func:`uam_sim.kernels.actuate`);
* :class:`VehicleSensors`: the coupled engine's odometry and IMU (``sensing.odometry_*``,
  ``sensing.imu_*``).

All zero (the shipped config): the true parameters are the nominal ones, the sensors exact,
the actuators ideal, and every run is the same as without this module, bit for bit.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from uam_control import base_motion
from uam_control.config import Config
from uam_sim import kernels as kn

STREAM_MODEL, STREAM_SENSING, STREAM_ACTUATION, STREAM_VEHICLE = 1, 2, 3, 4
#: Noise rows drawn at a time by a node's sensors (the in-process loop draws a run at once;
#: numpy's generators give the same sequence either way).
NOISE_BLOCK = 4096


def stream(cfg: Config, which: int) -> np.random.Generator:
    """The random stream ``which`` of the run: numpy's default generator on [seed, which]."""
    return np.random.default_rng([cfg.disturbance.seed, which])


def _scaled(values, factors):
    return tuple(float(v) * float(f) for v, f in zip(values, factors))


def true_config(cfg: Config) -> Config:
    """The configuration of the plant's true parameters (``cfg`` itself when there is no model
    error).

    Draw order (fixed, whatever is switched on): 13 inertial errors (link masses 3, link
    inertias 3, centres of mass 3, gripper mass 1, motor inertias 3), then 7 compliance errors
    (cable stiffness 3, cable damping 3, tether stiffness 1), each uniform in [-1, 1] and
    scaled by ``model_error.inertial`` or ``.compliance``. The ``*_factor`` parameters then
    multiply their parameter's true values (the gripper's mass with the links' masses).
    """
    me = cfg.model_error
    factors = (me.link_mass_factor, me.link_inertia_factor, me.motor_inertia_factor,
               me.cable_stiffness_factor, me.cable_damping_factor, me.target_stiffness_factor)
    if me.inertial == 0.0 and me.compliance == 0.0 and all(f == 1.0 for f in factors):
        return cfg
    u = stream(cfg, STREAM_MODEL).uniform(-1.0, 1.0, size=20)
    fi = 1.0 + me.inertial * u[:13]
    fc = 1.0 + me.compliance * u[13:]
    fi[0:3] *= me.link_mass_factor
    fi[9] *= me.link_mass_factor
    fi[3:6] *= me.link_inertia_factor
    fi[10:13] *= me.motor_inertia_factor
    fc[0:3] *= me.cable_stiffness_factor
    fc[3:6] *= me.cable_damping_factor
    fc[6] *= me.target_stiffness_factor
    arm, tr, tg = cfg.arm, cfg.transmission, cfg.target
    arm = dataclasses.replace(arm, link_masses=_scaled(arm.link_masses, fi[0:3]),
                              link_inertias=_scaled(arm.link_inertias, fi[3:6]),
                              link_com=_scaled(arm.link_com, fi[6:9]),
                              gripper_mass=float(arm.gripper_mass * fi[9]))
    tr = dataclasses.replace(tr, motor_inertia=_scaled(tr.motor_inertia, fi[10:13]),
                             cable_stiffness=_scaled(tr.cable_stiffness, fc[0:3]),
                             cable_damping=_scaled(tr.cable_damping, fc[3:6]))
    tg = dataclasses.replace(tg, stiffness=float(tg.stiffness * fc[6]))
    return dataclasses.replace(cfg, arm=arm, transmission=tr, target=tg)


def actuation(cfg: Config) -> tuple[int, np.ndarray]:
    """(delay in ticks, torque-constant factors 1 + e_j (3,)) of the run."""
    a = cfg.actuation
    e = stream(cfg, STREAM_ACTUATION).standard_normal(3) * a.torque_constant_error
    k = cfg.model_error.torque_constant_factor
    return int(a.delay), (1.0 + e) if k == 1.0 else k * (1.0 + e)


class Sensors:
    """The plant's sensors for one run: parameters ``sp``, state ``ss`` and the noise stream.

    The noise of tick k is row k of the stream's standard normals (NOISE_COLUMNS per tick),
    drawn after the force bias; :meth:`row` serves a node tick by tick, :meth:`noise`
    a whole run for the in-process loop, the same values.
    """

    def __init__(self, cfg: Config):
        s = cfg.sensing
        sp = np.zeros(kn.SP_SIZE)
        sp[kn.SP_QLSB] = 2.0 * math.pi / 2 ** s.joint_encoder_bits if s.joint_encoder_bits else 0.0
        sp[kn.SP_QSIG] = s.joint_encoder_noise
        sp[kn.SP_TLSB] = 2.0 * math.pi / 2 ** s.motor_encoder_bits if s.motor_encoder_bits else 0.0
        sp[kn.SP_TSIG] = s.motor_encoder_noise
        dt = cfg.simulation.dt
        sp[kn.SP_ALPHA] = math.exp(-2.0 * math.pi * s.velocity_cutoff * dt) if s.velocity_cutoff > 0 else -1.0
        sp[kn.SP_FSIG:kn.SP_FSIG + 2] = s.force_noise
        sp[kn.SP_ASIG:kn.SP_ASIG + 2] = s.accel_noise
        self.noisy = any(v > 0 for v in (s.joint_encoder_noise, s.motor_encoder_noise, *s.force_noise,
                                         *s.accel_noise, *s.force_bias))
        self._cfg = cfg
        self.sp = sp
        self.ss = np.zeros(kn.SS_SIZE)
        self.exact = s.exact
        self.reset()

    def _generator(self):
        g = stream(self._cfg, STREAM_SENSING)
        bias = g.standard_normal(2) * np.asarray(self._cfg.sensing.force_bias)
        return g, bias

    def reset(self) -> None:
        self.ss[:] = 0.0
        self._gen, bias = self._generator()
        self.sp[kn.SP_FBIAS:kn.SP_FBIAS + 2] = bias
        self._block = np.zeros((NOISE_BLOCK, kn.NOISE_COLUMNS))
        self._block_start = None

    def row(self, k: int) -> np.ndarray:
        """The standard normal draws of tick k (ticks are read in order, from 0)."""
        if not self.noisy:
            return self._block[0]
        start = (k // NOISE_BLOCK) * NOISE_BLOCK
        if self._block_start != start:
            if self._block_start is not None and start != self._block_start + NOISE_BLOCK:
                raise ValueError(f"sensor noise is read in tick order; tick {k} after block {self._block_start}")
            if self._block_start is None and start != 0:
                raise ValueError(f"sensor noise is read from tick 0; got tick {k} first")
            self._block = self._gen.standard_normal((NOISE_BLOCK, kn.NOISE_COLUMNS))
            self._block_start = start
        return self._block[k - start]

    def noise(self, n: int) -> np.ndarray:
        """The draws of ticks 0..n-1 at once (n, NOISE_COLUMNS), from a fresh generator."""
        if not self.noisy:
            return np.zeros((n, kn.NOISE_COLUMNS))
        g, _ = self._generator()
        blocks = -(-n // NOISE_BLOCK)
        return np.ascontiguousarray(g.standard_normal((blocks * NOISE_BLOCK, kn.NOISE_COLUMNS))[:n])

    def read(self, k: int, x: np.ndarray, ms: np.ndarray, dt: float, out: np.ndarray) -> None:
        """The measurements of tick k from the true state ``x`` and outputs ``ms`` into ``out``."""
        kn.sense(self.sp, self.ss, dt, x, ms, self.row(k), out)


class Actuators:
    """The plant's motor drives for one run: the command of tick k through the saturation of
    eq. (15), the torque-constant error and the delay (:func:`uam_sim.kernels.actuate`, with
    the parameters of the plant's vector ``pp``: PP_TAUMAX, PP_KAPPA, PP_DELAY).

    ``buf`` (max(delay, 1), 3) holds the commands in flight; until the first command arrives
    the drives apply ``hold``, the torque that held the arm at rest.
    """

    def __init__(self, pp: np.ndarray, hold):
        self.pp = pp
        self.hold = np.array(hold, dtype=float)
        #: the run's delay (ticks), torque-constant factors 1 + e_j and torque limits (N m)
        self.delay = int(pp[kn.PP_DELAY])
        self.kappa = pp[kn.PP_KAPPA:kn.PP_KAPPA + 3].copy()
        self.tau_max = pp[kn.PP_TAUMAX:kn.PP_TAUMAX + 3].copy()
        self.reset()

    def reset(self) -> None:
        self.buf = np.tile(self.hold, (max(self.delay, 1), 1))

    def apply(self, tau: np.ndarray, k: int, ua: np.ndarray) -> None:
        """The torque applied over [t_k, t_k+1) for the command ``tau`` (3,) of tick k, into ``ua``."""
        kn.actuate(self.pp, tau, self.buf, k, ua)


#: Standard normals a tick of :class:`VehicleSensors`: position, attitude, velocity, rate (the
#: odometry), gyro, accelerometer (the IMU), 3 each.
VEHICLE_NOISE_COLUMNS = 18


class VehicleSensors:
    """The vehicle's odometry and IMU for one run (engine uam): the true state plus white
    Gaussian noise of ``sensing.odometry_*`` and ``sensing.imu_*``, from the stream
    STREAM_VEHICLE (switching it on changes no other draw; off, the readings are the truth).

    The noise of tick k is row k of the stream (VEHICLE_NOISE_COLUMNS normals a tick, drawn
    NOISE_BLOCK ticks at a time), so a reader that skips ticks (a node publishing only while
    anyone listens) reads the same noise at a tick as one that reads them all.
    """

    def __init__(self, cfg: Config):
        s = cfg.sensing
        self._cfg = cfg
        self.sigma = np.repeat([s.odometry_position_noise, s.odometry_attitude_noise, s.odometry_velocity_noise,
                                s.odometry_rate_noise, s.imu_gyro_noise, s.imu_accel_noise], 3)
        self.noisy = bool(np.any(self.sigma > 0))
        self.reset()

    def reset(self) -> None:
        self._gen = stream(self._cfg, STREAM_VEHICLE)
        self._block = np.zeros((NOISE_BLOCK, VEHICLE_NOISE_COLUMNS))
        self._block_start = None

    def row(self, k: int) -> np.ndarray:
        """The noise (VEHICLE_NOISE_COLUMNS,) of tick k, scaled by the sigmas (ticks in order;
        a skipped block is drawn and passed over)."""
        if not self.noisy:
            return self._block[0]
        start = (k // NOISE_BLOCK) * NOISE_BLOCK
        if self._block_start is not None and start < self._block_start:
            raise ValueError(f"vehicle sensor noise is read in tick order; tick {k} after block {self._block_start}")
        while self._block_start != start:
            self._block = self._gen.standard_normal((NOISE_BLOCK, VEHICLE_NOISE_COLUMNS)) * self.sigma
            self._block_start = 0 if self._block_start is None else self._block_start + NOISE_BLOCK
        return self._block[k - start]

    def read(self, k: int, position, quaternion, velocity_world, rate_body, specific_force):
        """(odometry, (gyro (3,), accelerometer (3,))) of tick k from the vehicle's true state:
        :class:`uam_control.base_motion.Odometry` and the IMU's body rate and specific force."""
        if not self.noisy:
            odo = base_motion.odometry(position, quaternion, velocity_world, rate_body)
            return odo, (odo.rate.copy(), np.array(specific_force, dtype=float))
        n = self.row(k)
        q = np.asarray(quaternion, dtype=float)
        half = 0.5 * n[3:6]           # a small rotation about the body axes: q (x) [1, d/2]
        dq = np.array([1.0, half[0], half[1], half[2]])
        qm = np.array([q[0] * dq[0] - q[1] * dq[1] - q[2] * dq[2] - q[3] * dq[3],
                       q[0] * dq[1] + q[1] * dq[0] + q[2] * dq[3] - q[3] * dq[2],
                       q[0] * dq[2] - q[1] * dq[3] + q[2] * dq[0] + q[3] * dq[1],
                       q[0] * dq[3] + q[1] * dq[2] - q[2] * dq[1] + q[3] * dq[0]])
        qm /= np.linalg.norm(qm)
        true = base_motion.odometry(position, q, velocity_world, rate_body)
        odo = base_motion.Odometry(true.position + n[0:3], qm, true.velocity + n[6:9], true.rate + n[9:12])
        return odo, (true.rate + n[12:15], np.asarray(specific_force, dtype=float) + n[15:18])
