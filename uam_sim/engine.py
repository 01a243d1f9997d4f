"""The plant's engines: what advances the world's state, behind one protocol.

A plant (:class:`uam_sim.plant.Plant`) is an engine composed with the sensors
(:class:`uam_sim.realism.Sensors`) and the actuators (:class:`uam_sim.realism.Actuators`),
all built from one :class:`World` (the run's true parameters, disturbance and initial state).
An engine knows nothing of sensors, actuators or ticks: given the state x (16,) in the layout
below and the applied motor torque u held over a control period, it reports the true outputs
at (t, x, u) and advances x over one period. Two engines:

* :class:`BuiltinEngine`: the equations of :mod:`uam_sim.plant`, compiled
  (:mod:`uam_sim.kernels`: ``plant_rhs``, ``plant_measure``, ``plant_step``), RK4;
* :class:`uam_sim.mujoco_engine.MujocoEngine`: MuJoCo's dynamics of the same world
  (docs/decisions.md §25).

Both apply the world's forces (the grasp, the disturbance) of :mod:`uam_sim.world`, written
once.

State x (16,), in this order::

    q (3)      link-side joint angles (rad)          qd (3)      their rates
    theta (3)  motor-side angles (rad)               thetad (3)  their rates
    p_o (2)    grasped cylinder position [x, z] (m)  v_o (2)     its velocity
"""
from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import numpy as np

from uam_control.arm import ArmModel, arm_vector
from uam_control.config import Config
from uam_sim import kernels as kn
from uam_sim.disturbance import Disturbance
from uam_sim.realism import actuation, true_config
from uam_sim.world import D_SIZE, disturbance_at

STATE_SIZE = 16
SL_Q, SL_QD, SL_TH, SL_THD, SL_PO, SL_VO = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                                            slice(12, 14), slice(14, 16))


def parameter_vector(truth: Config, anchor, g, delay: int, kappa) -> np.ndarray:
    """The plant's (true) parameters as the kernels read them (``uam_sim.kernels.PP_*``): the
    dynamics', the tether's ``anchor`` [x, z], gravity ``g`` [x, z], the actuators' (torque
    limit, ``delay`` in ticks, torque-constant factors ``kappa`` (3,))."""
    tr, tg, sim = truth.transmission, truth.target, truth.simulation
    pp = np.zeros(kn.PP_SIZE)
    pp[kn.PP_K:kn.PP_K + 3] = tr.cable_stiffness
    pp[kn.PP_DC:kn.PP_DC + 3] = tr.cable_damping
    pp[kn.PP_JM:kn.PP_JM + 3] = tr.motor_inertia
    pp[kn.PP_DM:kn.PP_DM + 3] = tr.motor_damping
    pp[kn.PP_DQ:kn.PP_DQ + 3] = truth.arm.joint_damping
    pp[kn.PP_TAUMAX:kn.PP_TAUMAX + 3] = tr.torque_limit
    pp[kn.PP_ME], pp[kn.PP_KE], pp[kn.PP_BE] = tg.mass, tg.stiffness, tg.damping
    pp[kn.PP_KG], pp[kn.PP_BG] = tg.grasp_stiffness, tg.grasp_damping
    pp[kn.PP_ANCHOR:kn.PP_ANCHOR + 2] = anchor
    pp[kn.PP_G:kn.PP_G + 2] = g
    pp[kn.PP_DT] = sim.dt
    pp[kn.PP_SUB] = sim.substeps
    pp[kn.PP_DELAY] = delay
    pp[kn.PP_KAPPA:kn.PP_KAPPA + 3] = kappa
    return pp


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """What every engine, and the plant around it, is built from: one run's world.

    Attributes
    ----------
    cfg, truth : Config
        The configuration, and the plant's true parameters (``cfg`` with the run's model
        error: :func:`uam_sim.realism.true_config`).
    arm : ArmModel
        The true arm; ``arm_vec`` its kernel vector (:func:`uam_control.arm.arm_vector`).
    dist : Disturbance
        The run's disturbance (``weight``, ``omega``, ``phase`` tables: uam_sim.world).
    pp : (PP_SIZE,)
        The kernels' parameter vector (:func:`parameter_vector`), dynamics and actuators.
    q0, x0, anchor, hold
        Initial joint angles, the initial state (16,) (at rest in static equilibrium:
        cables pre-loaded by gravity, theta0 = q0 + K^-1 G(q0), the cylinder at the gripper),
        the tether's anchor (the gripper point plus ``target.anchor_offset``) and the motor
        torque that holds that state, G(q0).
    rot_c, rot_s : (4, n)
        cos/sin of omega dt / (2 substeps): the disturbance's rotation from one RK4 stage
        time to the next (:func:`uam_sim.world.disturbance_stages`).
    """

    cfg: Config
    truth: Config
    arm: ArmModel
    arm_vec: np.ndarray
    dist: Disturbance
    pp: np.ndarray
    q0: np.ndarray
    x0: np.ndarray
    anchor: np.ndarray
    hold: np.ndarray
    rot_c: np.ndarray
    rot_s: np.ndarray

    @property
    def dt(self) -> float:
        return self.cfg.simulation.dt

    @property
    def substeps(self) -> int:
        return self.cfg.simulation.substeps

    @classmethod
    def of(cls, cfg: Config, q0) -> World:
        """The world of ``cfg`` with the arm starting at rest at joint angles ``q0`` (3,)."""
        truth = true_config(cfg)
        arm = ArmModel(truth.arm)
        q0 = np.asarray(q0, dtype=float).copy()
        G0 = arm.gravity(q0)
        x0 = np.zeros(STATE_SIZE)
        x0[SL_Q] = q0
        x0[SL_TH] = q0 + G0 / np.array(truth.transmission.cable_stiffness)
        X0 = arm.fk(q0)
        x0[SL_PO] = X0
        anchor = X0 + np.array(cfg.target.anchor_offset)
        delay, kappa = actuation(cfg)
        dist = Disturbance(cfg.disturbance)
        step = 0.5 * cfg.simulation.dt / cfg.simulation.substeps
        return cls(cfg=cfg, truth=truth, arm=arm, arm_vec=arm_vector(arm), dist=dist,
                   pp=parameter_vector(truth, anchor, arm.g, delay, kappa), q0=q0, x0=x0, anchor=anchor,
                   hold=np.array(G0, dtype=float), rot_c=np.cos(dist.omega * step),
                   rot_s=np.sin(dist.omega * step))


class Engine(Protocol):
    """The dynamics of a plant. ``x`` is the state (16,) in this module's layout, ``ua`` (3,)
    the motor torque applied (after the actuators), ``d`` (4,) the disturbance
    [F_d, a_base] and ``ms`` (MS_SIZE,) the true outputs Xdd, F_e, X, Xd (``kernels.MS_*``)."""

    #: 'builtin', 'mujoco': the engine's name (the plant node's ``engine`` parameter)
    name: str

    def reset(self) -> None:
        """Back to the start of a run (an engine holds no state of the run but its own caches)."""

    def outputs(self, t: float, x: np.ndarray, ua: np.ndarray, d: np.ndarray, ms: np.ndarray) -> None:
        """The disturbance at t into ``d`` and the true outputs at (t, x) under ``ua`` into
        ``ms``; Xdd is the left limit at t under the torque of the period before."""

    def step(self, x: np.ndarray, ua: np.ndarray, t0: float) -> bool:
        """Advance ``x`` in place over the control period [t0, t0 + dt) with ``ua`` held;
        False (``x`` unchanged) if the new state would not be finite."""

    def derivatives(self, t: float, x: np.ndarray, ua: np.ndarray, dx: np.ndarray, ms: np.ndarray) -> None:
        """The state derivative at (t, x) under ``ua`` into ``dx`` (16,), the outputs into ``ms``."""


class BuiltinEngine:
    """The engine of the equations of :mod:`uam_sim.plant`: compiled kernels, classical RK4
    with ``substeps`` equal sub-steps a period, the disturbance at every stage's time."""

    name = 'builtin'

    def __init__(self, world: World):
        self.world = world
        self._wk = np.zeros((6, STATE_SIZE))
        self._D = np.zeros((2 * world.substeps + 1, D_SIZE))
        self._prime()

    def _prime(self) -> None:
        """Call each kernel once, on scratch copies: numba loads (or compiles) it now, at
        start-up, not in the first tick of a run."""
        w = self.world
        x, ua = w.x0.copy(), w.hold.copy()
        self.outputs(0.0, x, ua, np.empty(D_SIZE), np.empty(kn.MS_SIZE))
        self.step(x, ua, 0.0)

    def reset(self) -> None:
        pass

    def outputs(self, t, x, ua, d, ms) -> None:
        w = self.world
        kn.plant_measure(w.pp, w.arm_vec, w.dist.weight, w.dist.omega, w.dist.phase, x, ua, t, d, ms)

    def step(self, x, ua, t0) -> bool:
        w = self.world
        return kn.plant_step(w.pp, w.arm_vec, w.dist.weight, w.dist.omega, w.dist.phase, w.rot_c, w.rot_s,
                             x, ua, t0, self._wk, self._D)

    def derivatives(self, t, x, ua, dx, ms) -> None:
        w = self.world
        d = np.zeros(D_SIZE)
        disturbance_at(w.dist.weight, w.dist.omega, w.dist.phase, float(t), d)
        kn.plant_rhs(w.pp, w.arm_vec, x, ua, d, dx, ms)


def finite(x) -> bool:
    """Whether every element of ``x`` is finite (a plain loop: faster than numpy on 16 values)."""
    return all(map(math.isfinite, x.tolist()))
