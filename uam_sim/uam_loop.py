"""The coupled aircraft's closed loop as one compiled kernel (``simulate(engine='uam')``).

:func:`uam_sim.simulate.simulate_ticks` runs the coupled engine tick by tick from Python: the
plant's measure, the robot side, the actuators, the record, the engine's step (flight
controller, wind, MuJoCo). :func:`uam_loop` runs the same ticks, in the same order and with
the same kernels, in one call: MuJoCo's ``mj_forward`` and ``mj_step`` are called through
their C functions (passed as first-class functions, so that the loop is cached on disk like
every kernel: an address compiled in would not be), on the engine's own ``mjData``, whose
arrays (qpos, qvel, qacc, ctrl, act, userdata, the vehicle's xmat row) the kernel reads and
writes in place, with the engine's passive callback installed. The result is the Python
loop's, bit for bit (test_coupled.py); the Python loop stays the reference, and runs what
this one does not: a world-frame reference (the odometry compensation is Python) and the
engine's Python callback.

One difference, a fix of both: the Python step looked for MuJoCo's bad-acceleration warning
only, and an automatic reset of the data for a bad position or velocity went unseen (the run
went on from the model's reference pose). Both loops now take any reset (the data's
userdata, which MuJoCo zeroes, no longer carries the engine's tag) for a non-finite state.
"""
from __future__ import annotations

import ctypes
import functools
import math
from collections import namedtuple

import numpy as np
from numba import carray, types

from uam_control.jit import kernel
from uam_sim.flight import flight_step
from uam_sim.kernels import MS_SIZE, SN_SIZE, actuate, record_tick, robot_tick, sense
from uam_sim.mujoco_callback import _f64ptr, _function, _library, _stack, _voidptr
from uam_sim.uam_callback import TAG, UD_TAG, arm_outputs

#: mjSTATE_TIME of mj_setState (the time alone).
STATE_TIME = 1

#: The engine's arrays and parameters the loop takes (:func:`engine_record`).
UamRec = namedtuple("UamRec", "m d qpos qvel qacc ctrl act act_idx userdata xmat arm mount out jp vj "
                              "d_pos x_pos d_vel x_vel wind wind_series fc_par fc_state cmd substeps dt")
#: MuJoCo's C functions the loop calls (:func:`mujoco_calls`).
MjCalls = namedtuple("MjCalls", "forward step set_state")

_SIG_DATA = types.void(types.voidptr, types.voidptr)
_SIG_STATE = types.void(types.voidptr, types.voidptr, types.voidptr, types.int32)
#: The numba types of :data:`MjCalls`' fields: first-class functions of these signatures.
MJ_TYPES = (types.FunctionType(_SIG_DATA), types.FunctionType(_SIG_DATA), types.FunctionType(_SIG_STATE))


class CFunction:
    """A C function (ctypes) as numba takes a first-class function: by its address (numba's
    wrapper address protocol), typed by the kernel's signature (:data:`MJ_TYPES`)."""

    def __init__(self, f):
        self.function = f
        self.address = ctypes.cast(f, ctypes.c_void_p).value

    def __wrapper_address__(self) -> int:
        return self.address


@functools.lru_cache(maxsize=1)
def mujoco_calls() -> MjCalls | None:
    """mj_forward, mj_step and mj_setState of the C library the bindings call (ctypes), or
    None where it cannot be had (the Python loop runs instead)."""
    try:
        lib = _library()
    except OSError:
        return None
    if lib is None:
        return None
    vp, i32 = ctypes.c_void_p, ctypes.c_int
    try:
        return MjCalls(CFunction(_function(lib, "mj_forward", None, vp, vp)),
                       CFunction(_function(lib, "mj_step", None, vp, vp)),
                       CFunction(_function(lib, "mj_setState", None, vp, vp, vp, i32)))
    except AttributeError:
        return None


def engine_record(eng, wind_series: np.ndarray) -> UamRec:
    """The :class:`uam_sim.uam_engine.UamEngine`'s arrays for :func:`uam_loop`: views of its
    ``mjData`` (written in place), its scratch arrays (those its userdata points at), its
    flight controller's records and the run's wind (N, 3)."""
    m, d = eng.model, eng.data
    i = lambda a: np.ascontiguousarray(a, dtype=np.int64)   # noqa: E731
    return UamRec(int(m._address), int(d._address), d.qpos, d.qvel, d.qacc, d.ctrl, d.act, i(eng._act),
                  d.userdata, d.xmat[eng._body], eng.world.arm_vec, eng.mount, eng._out, eng._jp, i(eng._vj),
                  i(eng._d_pos), i(eng._x_pos), i(eng._d_vel), i(eng._x_vel), eng._wind,
                  np.ascontiguousarray(wind_series, dtype=float), eng.fc.par, eng.fc.state, eng._cmd,
                  int(eng.substeps), float(eng.dt))


@kernel(inline="always")
def _vehicle_row(r, e):
    """Row of the vehicle record (uam_sim.uam_engine.VEHICLE_COLUMNS) at the data's state."""
    for i in range(7):
        r[i] = e.qpos[i]
    for i in range(6):
        r[7 + i] = e.qvel[i]
    for j in range(4):
        r[13 + j] = e.act[e.act_idx[j]]
        r[17 + j] = e.cmd[j]
    for i in range(3):
        r[21 + i] = e.wind[i]


@kernel(inline="always")
def _put(e, x, tbuf, t, calls):
    """The state x into the data (the arm's and the target's coordinates) and its time t."""
    for i in range(e.d_pos.shape[0]):
        e.qpos[e.d_pos[i]] = x[e.x_pos[i]]
        e.qvel[e.d_vel[i]] = x[e.x_vel[i]]
    carray(_f64ptr(tbuf), (1,))[0] = t
    calls.set_state(_voidptr(e.m), _voidptr(e.d), tbuf, np.int32(STATE_TIME))


@kernel
def uam_loop(step, P, S, uses_observer, calls, e, pp, x, ua, abuf, sens, ob, grid, inp, out, rec, vrec):
    """The whole run on the coupled engine, the ticks of :func:`uam_sim.simulate.simulate_ticks`
    (module doc). ``calls`` MuJoCo's functions (:data:`MjCalls`), ``e`` the engine's record
    (:data:`UamRec`), ``pp`` the plant's vector (the actuators'), ``x`` (16,), ``ua`` (3,) and
    ``abuf`` the plant's state, ``sens`` (sp ss noise) the sensors'. Fills ``rec`` (N, REC_SIZE)
    and ``vrec`` (N, VEHICLE_SIZE). Returns (status, tick) as :func:`uam_sim.kernels.closed_loop`.
    """
    N = rec.shape[0]
    dt = e.dt
    d = np.empty(4)
    ms = np.empty(MS_SIZE)
    ob_out = np.empty(4)
    meas = np.zeros(SN_SIZE)
    xn = np.empty(x.shape[0])
    tbuf = _stack(1)
    m_p, d_p = _voidptr(e.m), _voidptr(e.d)
    for k in range(N):
        t = k * dt
        # the plant's outputs at t_k (UamEngine.outputs), through its sensors
        _put(e, x, tbuf, t, calls)
        for j in range(3):
            e.ctrl[j] = ua[j]
        calls.forward(m_p, d_p)
        arm_outputs(e.arm, e.xmat, e.qpos, e.mount, e.out, e.jp, e.vj, x[0:3], x[3:6], e.qvel, e.qacc, ms, d)
        sense(sens.sp, sens.ss, dt, x, ms, sens.noise[k], meas)
        status = robot_tick(k, step, P, S, uses_observer, ob, meas, grid, inp, out, ob_out)
        if status != 0:
            return status, k
        actuate(pp, out.tau, abuf, k, ua)
        record_tick(rec[k], k, grid, ms, d, x, meas, inp, out, ua, uses_observer)
        if k < N - 1:
            # UamEngine.step: the wind and the flight controller's commands of this tick, then
            # MuJoCo's RK4 sub-steps with them and ua held
            for i in range(3):
                e.wind[i] = e.wind_series[k, i]
            flight_step(e.fc_par, e.fc_state, k, e.qpos[0:3], e.qpos[3:7], e.qvel[0:3], e.qvel[3:6], e.cmd)
            _vehicle_row(vrec[k], e)
            _put(e, x, tbuf, t, calls)
            for j in range(3):
                e.ctrl[j] = ua[j]
            for j in range(4):
                e.ctrl[3 + j] = e.cmd[j]
            for _ in range(e.substeps):
                calls.step(m_p, d_p)
            for i in range(e.d_pos.shape[0]):
                xn[e.x_pos[i]] = e.qpos[e.d_pos[i]]
                xn[e.x_vel[i]] = e.qvel[e.d_vel[i]]
            if e.userdata[UD_TAG] != TAG:       # MuJoCo reset the data: a bad state
                return 4, k
            for i in range(xn.shape[0]):
                if not math.isfinite(xn[i]):
                    return 4, k
            for i in range(7):
                if not math.isfinite(e.qpos[i]):
                    return 4, k
            for i in range(xn.shape[0]):
                x[i] = xn[i]
    _vehicle_row(vrec[N - 1], e)
    return 0, N
