"""The coupled engine's passive forces (``engine='uam'``): one kernel, a compiled or a Python caller.

The same mechanism as the hovering MuJoCo engine's (:mod:`uam_sim.mujoco_callback`, whose
ctypes helpers are reused): MuJoCo calls ``mjcb_passive`` at every RK4 stage, the callback adds
to ``qfrc_passive`` the forces MJCF cannot state, from MuJoCo's kinematics at that stage::

    F_e   = k_g (x_g - p_o) + b_g (v_g - v_o)         grasp, 3-D, world frame: -F_e on the
                                                        gripper, +F_e on the target's slides
    F_d   = R [F_d,x(t), 0, F_d,z(t)]                  the config's disturbance force at the
                                                        gripper, in the body frame (it turns
                                                        with the vehicle)
    F_air = -rho/2 R (C_dA o |v_r| R^T v_r),  v_r = v - v_wind   drag on the airframe at its
                                                        centre of mass, wind held over a tick
    qfrc += J_g^T (F_d - F_e) + [F_air, 0]  (free joint: world force on its linear dofs)

with x_g, J_g the gripper site's position and Jacobian (``mj_jacSite``), R the vehicle's
orientation (``xmat``), v its velocity (the free joint's linear qvel, world frame). The hover
acceleration of the hovering model is not applied: the vehicle's own motion is the base's.

The grasp is the hovering engines' spring-damper between the gripper point and a point-mass
target: its damping b_g (v_g - v_o) is not along x_g - p_o, so the pair (-F_e at x_g, +F_e at
p_o) has a couple -(x_g - p_o) x F_e and the angular momentum of arm + target is not conserved
by it (a few 1e-4 N m s over 2 s of fast arm motion: test_coupled.py lets go of the target for
its conservation check).

Its kernel is compiled without numba's on-disk cache (``cache=False``): a cached kernel of
this package is keyed on every kernel source (:data:`uam_control.jit.KERNEL_SOURCES`) and
adding one more file there would recompile them all on every change of it; compiled once a
process instead, with the cfunc (about a second).
"""
from __future__ import annotations

import ctypes
import functools
import math

import mujoco
import numpy as np
from numba import carray, cfunc, njit, types
from numba.core.errors import NumbaError

from uam_control.kernels import arm_terms
from uam_sim.kernels import MS_FE as kn_MS_FE, MS_X as kn_MS_X, MS_XD as kn_MS_XD, MS_XDD as kn_MS_XDD
from uam_sim.mujoco_callback import _f64ptr, _function, _library, _stack, _voidptr
from uam_sim.world import D_SIZE, disturbance_at

#: userdata layout (float64 words): tag; k_g, b_g; rho/2; C_dA x, y, z; the target's three dof
#: indices and their three qpos indices (the free joint makes them differ); the gripper site; nv; disturbance components; then addresses: the disturbance
#: weight, omega, phase tables, the output (OUT_SIZE,), the Jacobian scratch (3, nv), the wind
#: (3,), and this data's qpos, qvel, qfrc_passive, the gripper's site_xpos row, the vehicle's xmat row.
(UD_TAG, UD_KG, UD_BG, UD_RHO2, UD_CDX, UD_CDY, UD_CDZ, UD_TX, UD_TY, UD_TZ, UD_PX, UD_PY, UD_PZ,
 UD_SITE, UD_NV, UD_NCOMP) = range(16)
(UD_WEIGHT, UD_OMEGA, UD_PHASE, UD_OUT, UD_JP, UD_WIND, UD_QPOS, UD_QVEL, UD_QFRC, UD_SITEX,
 UD_XMAT) = range(16, 27)
UD_SIZE = 27
TAG = 2.718281828459045e7     # this is one of the coupled engine's data

#: Output: F_e (3, world), gripper position (3) and velocity (3, world), drag (3, world),
#: then the disturbance d (4,) [F_d body x, z; 0, 0].
OUT_FE, OUT_X, OUT_V, OUT_DRAG, OUT_D = 0, 3, 6, 9, 12
OUT_SIZE = 12 + D_SIZE

STATE_SIG = int(mujoco.mjtState.mjSTATE_TIME) | int(mujoco.mjtState.mjSTATE_USERDATA)
STATE_SIZE = 1 + UD_SIZE


@njit(cache=False, error_model='numpy', nogil=True)
def coupled_forces(ud, t, qpos, qvel, site_x, R, jp, weight, omega, phase, wind, qfrc, out):
    """Add the grasp, the disturbance force and the airframe drag to ``qfrc`` (module doc);
    ``R`` (9,) the vehicle's xmat row, ``jp`` (3, nv) the gripper site's Jacobian."""
    d = out[OUT_D:OUT_D + D_SIZE]
    disturbance_at(weight, omega, phase, t, d)
    d[2] = 0.0
    d[3] = 0.0
    nv = qvel.shape[0]
    tx, ty, tz = int(ud[UD_TX]), int(ud[UD_TY]), int(ud[UD_TZ])
    px, py, pz = int(ud[UD_PX]), int(ud[UD_PY]), int(ud[UD_PZ])
    kg, bg = ud[UD_KG], ud[UD_BG]
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    for j in range(nv):
        v0 += jp[0, j] * qvel[j]
        v1 += jp[1, j] * qvel[j]
        v2 += jp[2, j] * qvel[j]
    f0 = kg * (site_x[0] - qpos[px]) + bg * (v0 - qvel[tx])
    f1 = kg * (site_x[1] - qpos[py]) + bg * (v1 - qvel[ty])
    f2 = kg * (site_x[2] - qpos[pz]) + bg * (v2 - qvel[tz])
    # F_d in the body frame [x, 0, z] -> world
    fdx, fdz = d[0], d[1]
    g0 = R[0] * fdx + R[2] * fdz - f0
    g1 = R[3] * fdx + R[5] * fdz - f1
    g2 = R[6] * fdx + R[8] * fdz - f2
    for j in range(nv):
        qfrc[j] += jp[0, j] * g0 + jp[1, j] * g1 + jp[2, j] * g2
    qfrc[tx] += f0
    qfrc[ty] += f1
    qfrc[tz] += f2
    # drag on the airframe: the free joint's linear dofs are 0..2 (world frame)
    r0, r1, r2 = qvel[0] - wind[0], qvel[1] - wind[1], qvel[2] - wind[2]
    sp = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    b0 = R[0] * r0 + R[3] * r1 + R[6] * r2
    b1 = R[1] * r0 + R[4] * r1 + R[7] * r2
    b2 = R[2] * r0 + R[5] * r1 + R[8] * r2
    c = -ud[UD_RHO2] * sp
    b0 *= c * ud[UD_CDX]
    b1 *= c * ud[UD_CDY]
    b2 *= c * ud[UD_CDZ]
    a0 = R[0] * b0 + R[1] * b1 + R[2] * b2
    a1 = R[3] * b0 + R[4] * b1 + R[5] * b2
    a2 = R[6] * b0 + R[7] * b1 + R[8] * b2
    qfrc[0] += a0
    qfrc[1] += a1
    qfrc[2] += a2
    out[OUT_FE], out[OUT_FE + 1], out[OUT_FE + 2] = f0, f1, f2
    out[OUT_X], out[OUT_X + 1], out[OUT_X + 2] = site_x[0], site_x[1], site_x[2]
    out[OUT_V], out[OUT_V + 1], out[OUT_V + 2] = v0, v1, v2
    out[OUT_DRAG], out[OUT_DRAG + 1], out[OUT_DRAG + 2] = a0, a1, a2


def fill_userdata(d, *, kg, bg, rho, cda, target_dofs, target_qpos, site, body, weight, omega, phase, out, jp, wind) -> None:
    """The engine's parameters and the addresses of its arrays into ``d.userdata`` (UD_*);
    the arrays must stay alive as long as the data is stepped."""
    ud = d.userdata
    if ud.shape != (UD_SIZE,):
        raise ValueError(f'the model has nuserdata = {ud.shape[0]}, the coupled callbacks need {UD_SIZE}')
    arrays = {UD_WEIGHT: weight, UD_OMEGA: omega, UD_PHASE: phase, UD_OUT: out, UD_JP: jp, UD_WIND: wind,
              UD_QPOS: d.qpos, UD_QVEL: d.qvel, UD_QFRC: d.qfrc_passive, UD_SITEX: d.site_xpos[site],
              UD_XMAT: d.xmat[body]}
    for a in arrays.values():
        if a.dtype != np.float64 or not a.flags.c_contiguous:
            raise ValueError('the callbacks read contiguous float64 arrays')
    if jp.shape != (3, d.qvel.shape[0]):
        raise ValueError('the Jacobian scratch array must be (3, nv)')
    ud[:] = 0.0
    ud[UD_TAG] = TAG
    ud[UD_KG], ud[UD_BG], ud[UD_RHO2] = kg, bg, 0.5 * rho
    ud[UD_CDX], ud[UD_CDY], ud[UD_CDZ] = cda
    ud[UD_TX], ud[UD_TY], ud[UD_TZ] = target_dofs
    ud[UD_PX], ud[UD_PY], ud[UD_PZ] = target_qpos
    ud[UD_SITE], ud[UD_NV], ud[UD_NCOMP] = site, d.qvel.shape[0], weight.shape[1]
    for at, a in arrays.items():
        ud[at] = a.ctypes.data


def python_callback(jp, weight, omega, phase, wind, out, body: int):
    """The passive callback in Python: MuJoCo's site Jacobian, then :func:`coupled_forces`
    (``body``: the vehicle's body id)."""
    def passive(m, d):
        ud = d.userdata
        if ud.shape[0] != UD_SIZE or ud[UD_TAG] != TAG:
            return
        site = int(ud[UD_SITE])
        mujoco.mj_jacSite(m, d, jp, None, site)
        coupled_forces(ud, d.time, d.qpos, d.qvel, d.site_xpos[site], d.xmat[body], jp, weight, omega, phase,
                       wind, d.qfrc_passive, out)
    return passive


def _compile(lib):
    """The cfunc, with MuJoCo's functions of ``lib`` (their addresses are constants of it)."""
    cvp, ci32 = ctypes.c_void_p, ctypes.c_int
    state_size = _function(lib, 'mj_stateSize', ci32, cvp, ci32)
    get_state = _function(lib, 'mj_getState', None, cvp, cvp, cvp, ci32)
    jac_site = _function(lib, 'mj_jacSite', None, cvp, cvp, cvp, cvp, ci32)
    SIG, N = STATE_SIG, STATE_SIZE

    @cfunc(types.void(types.voidptr, types.voidptr), nopython=True)
    def passive(m, d):
        if state_size(m, SIG) != N:      # not a model of this engine (another nuserdata)
            return
        buf = _stack(STATE_SIZE)
        get_state(m, d, buf, SIG)
        s = carray(_f64ptr(buf), (N,))
        ud = s[1:]
        if ud[UD_TAG] != TAG:
            return
        nv, nc, site = int(ud[UD_NV]), int(ud[UD_NCOMP]), int(ud[UD_SITE])
        jp_p = _voidptr(int(ud[UD_JP]))
        jac_site(m, d, jp_p, _voidptr(0), site)

        def arr(at, shape):
            return carray(_f64ptr(_voidptr(int(ud[at]))), shape)
        coupled_forces(ud, s[0], arr(UD_QPOS, (nv + 1,)), arr(UD_QVEL, (nv,)), arr(UD_SITEX, (3,)),
                       arr(UD_XMAT, (9,)), carray(_f64ptr(jp_p), (3, nv)),
                       arr(UD_WEIGHT, (4, nc)), arr(UD_OMEGA, (4, nc)), arr(UD_PHASE, (4, nc)),
                       arr(UD_WIND, (3,)), arr(UD_QFRC, (nv,)), arr(UD_OUT, (OUT_SIZE,)))

    return passive.ctypes


@functools.lru_cache(maxsize=1)
def compiled_callback():
    """The compiled callback (ctypes function pointer), once a process; None where it cannot
    be had (the engine then uses :func:`python_callback`)."""
    try:
        lib = _library()
        return _compile(lib) if lib is not None else None
    except (OSError, AttributeError, NumbaError):
        return None


@njit(cache=False, error_model='numpy', nogil=True)
def arm_outputs(arm, R, p_v, mount, out, jp, vj, q, qd, qvel, qacc, ms, dd):
    """What the arm's sensors see, in its frame B, after a forward pass (UamEngine.outputs):
    X = R^T (x_g - p_B), Xd = R^T J_g,arm qd, F_e = R^T F_e,world ([x, z] of each), Xdd =
    J qdd + Jdot qd (the arm's closed forms, ``arm`` its kernel vector), and d = [F_d, a_B]
    with a_B the acceleration of B's origin p_B = p_v + R mount, in B."""
    pb0 = p_v[0] + R[0] * mount[0] + R[1] * mount[1] + R[2] * mount[2]
    pb1 = p_v[1] + R[3] * mount[0] + R[4] * mount[1] + R[5] * mount[2]
    pb2 = p_v[2] + R[6] * mount[0] + R[7] * mount[1] + R[8] * mount[2]
    r0, r1, r2 = out[OUT_X] - pb0, out[OUT_X + 1] - pb1, out[OUT_X + 2] - pb2
    ms[kn_MS_X] = R[0] * r0 + R[3] * r1 + R[6] * r2
    ms[kn_MS_X + 1] = R[2] * r0 + R[5] * r1 + R[8] * r2
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    for i in range(3):
        j = vj[i]
        v0 += jp[0, j] * qd[i]
        v1 += jp[1, j] * qd[i]
        v2 += jp[2, j] * qd[i]
    ms[kn_MS_XD] = R[0] * v0 + R[3] * v1 + R[6] * v2
    ms[kn_MS_XD + 1] = R[2] * v0 + R[5] * v1 + R[8] * v2
    f0, f1, f2 = out[OUT_FE], out[OUT_FE + 1], out[OUT_FE + 2]
    ms[kn_MS_FE] = R[0] * f0 + R[3] * f1 + R[6] * f2
    ms[kn_MS_FE + 1] = R[2] * f0 + R[5] * f1 + R[8] * f2
    _, _, _, _, Jv, Jdqd = arm_terms(arm, q[0], q[1], q[2], qd[0], qd[1], qd[2], 0.0, 0.0)
    a0, a1, a2 = qacc[vj[0]], qacc[vj[1]], qacc[vj[2]]
    ms[kn_MS_XDD] = Jv[0] * a0 + Jv[1] * a1 + Jv[2] * a2 + Jdqd[0]
    ms[kn_MS_XDD + 1] = Jv[3] * a0 + Jv[4] * a1 + Jv[5] * a2 + Jdqd[1]
    # a_B = a_v + R (alpha x m + w x (w x m)); w, alpha in the body frame (free joint dofs 3..5)
    w0, w1, w2 = qvel[3], qvel[4], qvel[5]
    al0, al1, al2 = qacc[3], qacc[4], qacc[5]
    m0, m1, m2 = mount[0], mount[1], mount[2]
    c0, c1, c2 = w1 * m2 - w2 * m1, w2 * m0 - w0 * m2, w0 * m1 - w1 * m0
    b0 = al1 * m2 - al2 * m1 + w1 * c2 - w2 * c1
    b2 = al0 * m1 - al1 * m0 + w0 * c1 - w1 * c0
    # in B: R^T a_v + b
    av0, av1, av2 = qacc[0], qacc[1], qacc[2]
    dd[0] = out[OUT_D]
    dd[1] = out[OUT_D + 1]
    dd[2] = R[0] * av0 + R[3] * av1 + R[6] * av2 + b0
    dd[3] = R[2] * av0 + R[5] * av1 + R[8] * av2 + b2
