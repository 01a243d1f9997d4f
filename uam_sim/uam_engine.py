"""The whole aircraft in MuJoCo: :class:`UamEngine` (``engine='uam'``), an engine of :class:`uam_sim.plant.Plant`.

The hovering engines ('builtin', 'mujoco') hold the arm's base fixed and inject the hover
acceleration a_base(t). Here the base is a quadrotor (:mod:`uam_sim.uam_mjcf`: a rigid body on
a free joint, the arm mounted below it in the body x-z plane, four rotors with first-order
thrust dynamics and limits) flown by its own flight controller (:mod:`uam_sim.flight`, a
PX4-style cascade, part of the vehicle), in the wind (:mod:`uam_sim.wind`, Dryden); the
grasped cylinder is tethered to an anchor fixed in the world, not in the body. The arm's
cable transmission, flexible joints and actuators are the hovering model's.

The protocol is :class:`uam_sim.engine.Engine`'s, with the state x (16,) of the engine layout:

* q, qd, theta, thetad: the arm's joints and motors, relative to the vehicle, as before;
* p_o, v_o: the target's position and velocity in the world frame W [x, z] (W = the arm frame
  B at t = 0, fixed in the world; the target's y, out of the arm's plane, is the engine's own).

What the engine reports (``outputs``) is what the arm's sensors see, in the arm's frame B: the
gripper X and Xd relative to B, the wrist force F_e = R^T F_e,world ([x, z]: the component out
of the arm's plane is not sensed), Xdd the gripper's acceleration relative to B
(J qdd + Jdot qd, the arm's closed forms). The disturbance d = [F_d, a_base]: F_d is the
config's force at the gripper, applied in B (it turns with the vehicle); a_base is not
injected (the vehicle's motion is the base motion) and d[2:4] reports instead the true
acceleration of B's origin in B, recorded as ``base_accel``.

Unlike the hovering engines, this one holds state of the run beside x: the vehicle (free
joint), the rotors' thrusts (MuJoCo's actuator activations), the flight controller and the
wind; ``reset()`` returns them to the start and ``step`` advances them with x. The vehicle
starts at rest, level, at -arm_mount in W, in ``start='trim'`` (default: hovering before t = 0,
the rotors at the thrusts that hold the vehicle and the arm at rest, the rate integrators at
that trim) or ``start='level'`` (equal thrusts, total = weight, integrators empty).
:meth:`vehicle_record` gives the vehicle's state at every tick.

Reference frame of the arm's controllers: the body frame B, as in the paper (they see only
q, theta, F_e), or (``reference.frame: world``) the world's plan mapped into B at each tick
from the vehicle's odometry (:mod:`uam_control.base_motion`; the plant's
:meth:`uam_sim.plant.Plant.vehicle_measure`).
"""
from __future__ import annotations

import mujoco
import numpy as np

from uam_sim.engine import SL_PO, SL_Q, SL_QD, SL_TH, SL_THD, SL_VO, World, finite
from uam_sim.flight import FlightController, allocation
from uam_sim.mjcf import JOINTS, MOTORS
from uam_sim.mujoco_engine import _Forces
from uam_sim.uam_callback import (OUT_SIZE, TAG, UD_TAG, arm_outputs, compiled_callback, fill_userdata,
                                  python_callback)
from uam_sim.uam_mjcf import TARGET_JOINTS, THRUSTERS, VEHICLE, make_uam_mjcf
from uam_sim.wind import DrydenWind
from uam_sim.world import D_SIZE

#: Columns of :meth:`UamEngine.vehicle_record`, (name, width).
VEHICLE_COLUMNS = (("position", 3), ("quaternion", 4), ("velocity", 3), ("body_rate", 3),
                   ("thrust", 4), ("thrust_cmd", 4), ("wind", 3))
VEHICLE_SIZE = sum(w for _, w in VEHICLE_COLUMNS)


def vehicle_columns(a: np.ndarray) -> dict:
    """Rows (N, VEHICLE_SIZE) of the vehicle record as {column: (N, w)} (views of ``a``)."""
    out, at = {}, 0
    for name, w in VEHICLE_COLUMNS:
        out[name] = a[:, at:at + w]
        at += w
    return out


class UamEngine:
    """MuJoCo's dynamics of the whole aircraft of the :class:`uam_sim.engine.World` (module doc).

    ``start``: 'trim' or 'level' (module doc); ``callback``: 'compiled' (default; the Python
    one where it cannot be had) or 'python'; ``grasp=False`` lets go of the target (no grasp
    force: the checks of momentum, test_coupled.py, which a world-tethered or grasped point-mass
    target would not conserve: module doc of uam_sim.uam_callback); ``record=False`` keeps no
    vehicle record (:meth:`vehicle_record`; the plant node's engine).
    """

    name = 'uam'

    def __init__(self, world: World, callback: str = 'compiled', start: str = 'trim', grasp: bool = True,
                 record: bool = True):
        if callback not in ('compiled', 'python'):
            raise ValueError(f"callback = {callback!r}: must be 'compiled' or 'python'")
        if start not in ('trim', 'level'):
            raise ValueError(f"start = {start!r}: must be 'trim' or 'level'")
        self.world = world
        self.start = start
        cfg = world.cfg
        truth = world.truth
        self.substeps = world.substeps
        self.dt = world.dt
        self.mjcf = make_uam_mjcf(truth, q0=world.q0, anchor=world.anchor)
        m = self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        d = self.data = mujoco.MjData(m)
        jq = lambda n: int(m.joint(n).qposadr[0])   # noqa: E731
        jv = lambda n: int(m.joint(n).dofadr[0])    # noqa: E731
        self._qj = np.array([jq(n) for n in JOINTS])
        self._vj = np.array([jv(n) for n in JOINTS])
        self._qm = np.array([jq(n) for n in MOTORS])
        self._vm = np.array([jv(n) for n in MOTORS])
        self._qt = np.array([jq(n) for n in TARGET_JOINTS])
        self._vt = np.array([jv(n) for n in TARGET_JOINTS])
        self._qxz = self._qt[[0, 2]]
        self._vxz = self._vt[[0, 2]]
        # the state x's positions (q, theta, p_o) and velocities (qd, thetad, v_o) at once
        xi = np.arange(16)
        self._x_pos = np.concatenate([xi[SL_Q], xi[SL_TH], xi[SL_PO]])
        self._x_vel = np.concatenate([xi[SL_QD], xi[SL_THD], xi[SL_VO]])
        self._d_pos = np.concatenate([self._qj, self._qm, self._qxz])
        self._d_vel = np.concatenate([self._vj, self._vm, self._vxz])
        self._qv, self._vv = jq(VEHICLE), jv(VEHICLE)
        if (self._qv, self._vv) != (0, 0):
            raise ValueError('the vehicle must be the first joint of the model')
        self._body = m.body(VEHICLE).id
        self._site = m.site('gripper').id
        self._thr = np.array([m.actuator(n).id for n in THRUSTERS])
        self._act = np.array([int(m.actuator_actadr[i]) for i in self._thr])
        self.mount = np.array([truth.vehicle.arm_mount[0], 0.0, truth.vehicle.arm_mount[1]])
        tg, veh = truth.target, truth.vehicle
        self._jp = np.zeros((3, m.nv))
        self._out = np.zeros(OUT_SIZE)
        self._wind = np.zeros(3)
        self._tables = tuple(np.ascontiguousarray(a, dtype=float)
                             for a in (world.dist.weight, world.dist.omega, world.dist.phase))
        self.grasp = bool(grasp)
        self._par = dict(kg=tg.grasp_stiffness if grasp else 0.0, bg=tg.grasp_damping if grasp else 0.0, rho=veh.air_density,
                         cda=tuple(veh.drag_area), target_dofs=tuple(int(i) for i in self._vt),
                         target_qpos=tuple(int(i) for i in self._qt),
                         site=self._site, body=self._body)
        cb = compiled_callback() if callback == 'compiled' else None
        self.callback = 'compiled' if cb is not None else 'python'
        self._cb = cb if cb is not None else python_callback(self._jp, *self._tables, self._wind, self._out,
                                                             self._body)
        self.wind = DrydenWind(cfg)
        self._g = np.array([truth.arm.gravity[0], 0.0, truth.arm.gravity[1]])
        # the autopilot's model and the trim: the free joint's block of the mass matrix and
        # the generalized force that holds the initial state at rest (gravity only)
        self._fill(d)
        self._put(world.x0, d)
        d.ctrl[:3] = world.hold
        with _Forces(None):     # gravity only (a coupled engine's callback may be installed)
            mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        self.fc_mass = float(M[0, 0])
        self.fc_inertia = np.diag(M[3:6, 3:6]).copy()
        need = d.qfrc_bias[0:6] - d.qfrc_passive[0:6]
        wrench = np.array([-need[2], need[3], need[4], need[5]])   # [T up, tau_x, tau_y, tau_z]
        self.trim = np.linalg.solve(allocation(truth), wrench)
        self.trim_wrench = wrench
        if start == 'level':
            self.thrust0 = np.full(4, wrench[0] / 4.0)
            self.alpha0 = np.zeros(3)
        else:
            self.thrust0 = self.trim.copy()
            self.alpha0 = wrench[1:] / self.fc_inertia
        self.fc = FlightController(truth, self.fc_mass, self.fc_inertia, self._g)
        self._cmd = np.zeros(4)
        # the vehicle's row of every tick stepped, in a float64 buffer that doubles when full
        # (no per-tick Python objects for the collector to walk: decisions §44); none with
        # record=False (the plant node's engine: its runs may last hours, and it reads none
        # of it, the vehicle goes out on /odometry and /imu)
        self.record = bool(record)
        self._rows = np.empty((1024 if self.record else 0, VEHICLE_SIZE))
        self._n_rows = 0
        self.reset()
        self._prime()

    def _fill(self, d) -> None:
        w, om, ph = self._tables
        fill_userdata(d, **self._par, weight=w, omega=om, phase=ph, out=self._out, jp=self._jp, wind=self._wind)

    def _prime(self) -> None:
        """One step on a scratch copy of the data: the callback compiles or loads now."""
        d = mujoco.MjData(self.model)
        self._fill(d)
        self._put(self.world.x0, d)
        d.ctrl[:3] = self.world.hold
        with _Forces(self._cb):
            mujoco.mj_step(self.model, d)
        self._fill(self.data)

    def _install(self) -> None:
        """This engine's passive callback in place for its MuJoCo calls. It is left installed
        afterwards (setting it costs about 2.5 us, a check 0.1 us; a tick makes two calls): it
        ignores every data but a coupled engine's (their userdata and tag), and an engine that
        needs another installs its own around its calls (:class:`uam_sim.mujoco_engine._Forces`)."""
        if mujoco.get_mjcb_passive() is not self._cb:
            mujoco.set_mjcb_passive(self._cb)

    def _put(self, x, d) -> None:
        d.qpos[self._d_pos] = x[self._x_pos]
        d.qvel[self._d_vel] = x[self._x_vel]

    def _get(self, d, x) -> None:
        x[self._x_pos] = d.qpos[self._d_pos]
        x[self._x_vel] = d.qvel[self._d_vel]

    # ------------------------------------------------------------------ the vehicle
    def vehicle_state(self):
        """(position (3,) of the centre of mass in W, quaternion (4,) w x y z body to W,
        velocity (3,) in W, body rate (3,) in the body frame) at the current state."""
        d = self.data
        return d.qpos[0:3].copy(), d.qpos[3:7].copy(), d.qvel[0:3].copy(), d.qvel[3:6].copy()

    def imu(self):
        """(body rate (3,), specific force (3,)) in the body frame at the state of the last
        :meth:`outputs` (what an IMU on the airframe reads): f = R^T (a - g), a the centre of
        mass's acceleration in W, g the model's gravity (hovering: f = [0, 0, -9.81] in FRD)."""
        d = self.data
        R = d.xmat[self._body].reshape(3, 3)
        return d.qvel[3:6].copy(), R.T @ (d.qacc[0:3] - self.model.opt.gravity)

    def thrust(self) -> np.ndarray:
        """The rotors' thrusts (4,) N (the actuators' activations)."""
        return self.data.act[self._act].copy()

    def vehicle_record(self, n: int | None = None) -> dict:
        """The vehicle at every tick stepped so far and the current one: {column: (N, w)}
        (:data:`VEHICLE_COLUMNS`), the first ``n`` rows if given. An engine made with
        ``record=False`` keeps none: RuntimeError."""
        if not self.record:
            raise RuntimeError('this coupled engine keeps no vehicle record (record=False)')
        rows = np.empty((self._n_rows + 1, VEHICLE_SIZE))
        rows[:-1] = self._rows[:self._n_rows]
        self._row(self.data, rows[-1])
        return vehicle_columns(rows[:n] if n is not None else rows)

    def _row(self, d, out) -> None:
        """The vehicle's row of now (:data:`VEHICLE_COLUMNS`) into ``out`` (VEHICLE_SIZE,)."""
        out[0:7] = d.qpos[0:7]
        out[7:13] = d.qvel[0:6]
        out[13:17] = d.act[self._act]
        out[17:21] = self._cmd
        out[21:24] = self._wind

    def _add_row(self, d) -> None:
        if self._n_rows == len(self._rows):
            grown = np.empty((2 * len(self._rows), VEHICLE_SIZE))
            grown[:self._n_rows] = self._rows
            self._rows = grown
        self._row(d, self._rows[self._n_rows])
        self._n_rows += 1

    # ------------------------------------------------------------------ the protocol
    def reset(self) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._badqacc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        self._fill(d)
        self._put(self.world.x0, d)
        d.act[self._act] = self.thrust0
        d.ctrl[:3] = self.world.hold
        d.time = 0.0
        self.wind.reset()
        self._wind[:] = self.wind.at(0)
        self.fc.reset(d.qpos[0:3].copy(), self.thrust0, self.alpha0)
        self._cmd[:] = self.thrust0
        d.ctrl[3:7] = self.thrust0
        self._n_rows = 0

    def _forward(self, t: float, x, ua) -> None:
        d = self.data
        self._put(x, d)
        d.time = t
        d.ctrl[:3] = ua
        self._install()
        mujoco.mj_forward(self.model, d)

    def outputs(self, t, x, ua, dd, ms) -> None:
        self._forward(t, x, ua)
        d = self.data
        arm_outputs(self.world.arm_vec, d.xmat[self._body], d.qpos, self.mount, self._out, self._jp, self._vj,
                    x[SL_Q], x[SL_QD], d.qvel, d.qacc, ms, dd)

    def derivatives(self, t, x, ua, dx, ms) -> None:
        self.outputs(t, x, ua, np.empty(D_SIZE), ms)
        d = self.data
        dx[SL_Q] = d.qvel[self._vj]
        dx[SL_TH] = d.qvel[self._vm]
        dx[SL_PO] = d.qvel[self._vxz]
        dx[SL_QD] = d.qacc[self._vj]
        dx[SL_THD] = d.qacc[self._vm]
        dx[SL_VO] = d.qacc[self._vxz]

    def step(self, x, ua, t0) -> bool:
        """The flight controller's commands and the wind of this tick, then MuJoCo's RK4
        (``substeps`` steps of dt / substeps) from (t0, x) with ``ua`` and them held."""
        d = self.data
        k = int(round(t0 / self.dt))
        self._wind[:] = self.wind.at(k)
        self.fc.step(k, d.qpos[0:3], d.qpos[3:7], d.qvel[0:3], d.qvel[3:6], self._cmd)
        if self.record:
            self._add_row(d)
        self._put(x, d)
        d.time = t0
        d.ctrl[:3] = ua
        d.ctrl[3:7] = self._cmd
        self._install()
        mujoco.mj_step(self.model, d, self.substeps)
        xn = np.empty_like(x)
        self._get(d, xn)
        bad = self._badqacc
        # MuJoCo resets the data for a bad position, velocity or acceleration (and zeroes its
        # userdata): the state it leaves is finite, but not this run's
        if bad.number or d.userdata[UD_TAG] != TAG or not finite(xn) or not finite(d.qpos[0:7]):
            bad.number = 0
            return False
        x[:] = xn
        return True
