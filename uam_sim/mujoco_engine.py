"""The simulated world in MuJoCo: :class:`MujocoEngine`, an engine of :class:`uam_sim.plant.Plant`.

The same world as the built-in engine (its equations: :mod:`uam_sim.plant`), with the
dynamics of another code: MuJoCo (PyPI ``mujoco``) builds the model from the MJCF of
:func:`uam_sim.mjcf.make_mjcf` (generated from the config, like the URDF) and integrates it
with its own RK4 (``integrator="RK4"``, timestep dt / substeps). MuJoCo computes the arm's
mass matrix, Coriolis and gravity terms (its recursive algorithms, not our closed forms),
the rotors, the cable tendons, the tether (joint springs of the target) and the joint
damping. What MJCF cannot state is applied as passive forces by a callback
(``mjcb_passive``) evaluated at every RK4 stage from MuJoCo's state at that stage, with
MuJoCo's own kinematics of the gripper site (``mj_jacSite``) and of the arm's centre of
mass (``mj_jacSubtreeCom``):

* the grasp spring-damper between the gripper point and the target,
  F_e = k_g (X - p_o) + b_g (Xd - v_o), on both (it is not a spring along a line: its
  damping acts on the whole relative velocity);
* the disturbance force F_d(t) at the gripper;
* the hover acceleration a_base(t) of the quadrotor, as the change of gravity on every link,
  -m_i a_base at each centre of mass: -M J_com^T a_base for the subtree of link 1.

The forces are :mod:`uam_sim.world`'s, the built-in engine's own. The disturbance is
evaluated at each stage's time (MuJoCo sets ``d.time`` for the stages), as the built-in
engine does. Everything around the dynamics is the plant's, the same for both engines
(:class:`uam_sim.plant.Plant`): the actuators (saturation of eq. 15, torque-constant error,
delay: :class:`uam_sim.realism.Actuators`), the sensors (:class:`uam_sim.realism.Sensors`),
the world (:class:`uam_sim.engine.World`: the true parameters of a run with model error, from
which the MJCF is generated, and the initial state, equilibrium with the cables pre-loaded).

MuJoCo's callbacks are process-wide: the passive callback is installed only around the
engine's own MuJoCo calls (the one before restored after), and acts only on the data of an
engine (a tag in its ``userdata``), so other MuJoCo models of the process see no force from it.
"""
from __future__ import annotations

import mujoco
import numpy as np

from uam_sim import kernels as kn
from uam_sim.engine import SL_PO, SL_Q, SL_QD, SL_TH, SL_THD, SL_VO, World, finite
from uam_sim.mjcf import JOINTS, MOTORS, TARGET_JOINTS, make_mjcf
from uam_sim.mujoco_callback import PO_D, PO_SIZE, TAG, UD_TAG, compiled_callback, fill_userdata, python_callback
from uam_sim.world import D_SIZE


class _Forces:
    """``with _Forces(cb):`` the passive callback ``cb`` is installed for the MuJoCo calls
    inside, and the one before (normally none) restored after; MuJoCo calls the callback
    from elsewhere too (compiling a model runs its forward dynamics, for a model that has no
    Python object yet), so it is installed only around the engine's own steps."""

    def __init__(self, cb):
        self.cb = cb

    def __enter__(self):
        self.prev = mujoco.get_mjcb_passive()
        mujoco.set_mjcb_passive(self.cb)

    def __exit__(self, *exc):
        mujoco.set_mjcb_passive(self.prev)


class MujocoEngine:
    """MuJoCo's dynamics of the :class:`uam_sim.engine.World` (the engine protocol,
    :class:`uam_sim.engine.Engine`).

    ``model`` / ``data`` are MuJoCo's; ``mjcf`` the XML it was built from (the world's true
    parameters, q0 and anchor). The state stays the plant's (``x`` in the engine layout):
    it is written into ``data`` before every MuJoCo call and read back after a step.
    ``callback``: 'compiled' (default; where it cannot be had, the Python one) or 'python',
    the two callers of :func:`uam_sim.mujoco_callback.passive_forces`; the one in use is
    ``self.callback``.
    """

    name = 'mujoco'

    def __init__(self, world: World, callback: str = 'compiled'):
        if callback not in ('compiled', 'python'):
            raise ValueError(f"callback = {callback!r}: must be 'compiled' or 'python'")
        self.world = world
        self.substeps = world.substeps
        self.mjcf = make_mjcf(world.truth, q0=world.q0, anchor=world.anchor)
        m = self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.data = mujoco.MjData(m)
        names = JOINTS + MOTORS + TARGET_JOINTS
        self._qadr = np.array([int(m.joint(n).qposadr[0]) for n in names])
        self._vadr = np.array([int(m.joint(n).dofadr[0]) for n in names])
        if m.nq != m.nv or list(self._qadr) != list(self._vadr):
            raise ValueError('the MJCF must have one-dof joints only (qpos index = dof index)')
        self._site = m.site('gripper').id
        self._link1 = m.body('link_1').id
        # the callbacks' parameters (uam_sim.mujoco_callback: userdata) and arrays
        tg = world.truth.target
        self._par = {'kg': tg.grasp_stiffness, 'bg': tg.grasp_damping,
                     'mass': float(m.body_subtreemass[self._link1]), 'tx': int(self._vadr[6]),
                     'tz': int(self._vadr[7]), 'site': self._site, 'body': self._link1}
        self._tables = tuple(np.ascontiguousarray(a, dtype=float)
                             for a in (world.dist.weight, world.dist.omega, world.dist.phase))
        self._po = np.zeros(PO_SIZE)
        self._cjp = np.zeros((3, m.nv))
        self._cjs = np.zeros((3, m.nv))
        # Xdd = J qacc + Jdot qvel, after a forward pass
        self._jp = np.zeros((3, m.nv))
        self._jd = np.zeros((3, m.nv))
        cb = compiled_callback() if callback == 'compiled' else None
        self.callback = 'compiled' if cb is not None else 'python'
        self._cb = cb if cb is not None else python_callback(self._cjp, self._cjs, *self._tables, self._po)
        self.reset()
        self._prime()

    def _fill(self, d) -> None:
        """The parameters and arrays the callbacks read from ``d.userdata``."""
        w, om, ph = self._tables
        fill_userdata(d, **self._par, weight=w, omega=om, phase=ph, out=self._po, jp=self._cjp, js=self._cjs)

    def _prime(self) -> None:
        """One MuJoCo step on a scratch copy of the data: the callback's kernel loads (or
        compiles) now, not in the first tick of a run."""
        d = mujoco.MjData(self.model)
        self._fill(d)
        self._put(self.world.x0, d)
        d.ctrl[:] = self.world.hold
        with _Forces(self._cb):
            mujoco.mj_step(self.model, d)

    def _put(self, x, d) -> None:
        d.qpos[self._qadr[0:3]] = x[SL_Q]
        d.qpos[self._qadr[3:6]] = x[SL_TH]
        d.qpos[self._qadr[6:8]] = x[SL_PO]
        d.qvel[self._vadr[0:3]] = x[SL_QD]
        d.qvel[self._vadr[3:6]] = x[SL_THD]
        d.qvel[self._vadr[6:8]] = x[SL_VO]

    def _get(self, d, x) -> None:
        x[SL_Q] = d.qpos[self._qadr[0:3]]
        x[SL_TH] = d.qpos[self._qadr[3:6]]
        x[SL_PO] = d.qpos[self._qadr[6:8]]
        x[SL_QD] = d.qvel[self._vadr[0:3]]
        x[SL_THD] = d.qvel[self._vadr[3:6]]
        x[SL_VO] = d.qvel[self._vadr[6:8]]

    # ------------------------------------------------------------------ the protocol
    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self._fill(self.data)
        self._put(self.world.x0, self.data)
        self.data.time = 0.0

    def _forward(self, t: float, x, ua) -> None:
        """MuJoCo's forward dynamics at (t, x) under ``ua``: the passive callback fills F_e,
        X, Xd and the disturbance (``_po``); returns Xdd (2,) = J qacc + Jdot qvel."""
        d = self.data
        self._put(x, d)
        d.time = t
        d.ctrl[:] = ua
        with _Forces(self._cb):
            mujoco.mj_forward(self.model, d)
        jp, jd = self._jp, self._jd
        mujoco.mj_jacSite(self.model, d, jp, None, self._site)
        mujoco.mj_jacDot(self.model, d, jd, None, d.site_xpos[self._site], self.model.site_bodyid[self._site])
        return (jp @ d.qacc + jd @ d.qvel)[[0, 2]]

    def outputs(self, t, x, ua, d, ms) -> None:
        Xdd = self._forward(t, x, ua)
        po = self._po
        ms[:] = po[:kn.MS_SIZE]
        ms[kn.MS_XDD:kn.MS_XDD + 2] = Xdd
        d[:] = po[PO_D:PO_D + D_SIZE]

    def derivatives(self, t, x, ua, dx, ms) -> None:
        self.outputs(t, x, ua, np.empty(D_SIZE), ms)
        d = self.data
        dx[SL_Q] = d.qvel[self._vadr[0:3]]
        dx[SL_TH] = d.qvel[self._vadr[3:6]]
        dx[SL_PO] = d.qvel[self._vadr[6:8]]
        dx[SL_QD] = d.qacc[self._vadr[0:3]]
        dx[SL_THD] = d.qacc[self._vadr[3:6]]
        dx[SL_VO] = d.qacc[self._vadr[6:8]]

    def step(self, x, ua, t0) -> bool:
        """MuJoCo's RK4, ``substeps`` steps of dt / substeps, from (t0, x) with ``ua`` held."""
        d = self.data
        self._put(x, d)
        d.time = t0
        d.ctrl[:] = ua
        with _Forces(self._cb):
            mujoco.mj_step(self.model, d, self.substeps)
        xn = np.empty_like(x)
        self._get(d, xn)
        bad = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        # MuJoCo resets the data for a bad position, velocity or acceleration (and zeroes its
        # userdata): the state it leaves is finite, but not this run's
        if not finite(xn) or bad.number or d.userdata[UD_TAG] != TAG:
            bad.number = 0
            return False
        x[:] = xn
        return True
