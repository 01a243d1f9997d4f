"""The MuJoCo engine's passive forces: one kernel, called by a compiled C callback or from Python.

MuJoCo calls its passive-force callback (``mjcb_passive``) at every stage of its RK4, after
its own springs and dampers and before the accelerations; the callback adds to
``mjData.qfrc_passive`` the forces MJCF cannot state, mapped to joint space through the
Jacobians (MuJoCo's documented use of it: docs APIglobals, ``mjcb_passive``).
:func:`passive_forces` is those forces, the world's (:mod:`uam_sim.world`)::

    d(t) = [F_d, a_base]                      at the stage's time
    F_e = k_g (X - p_o) + b_g (Xd - v_o)      +F_e on the target's slides
    qfrc += J^T (F_d - F_e) - (M J_com)^T a_base

with X, Xd = J qvel and J the gripper site's (``mj_jacSite``), J_com the Jacobian of the
arm's centre of mass (``mj_jacSubtreeCom`` of link 1) and M the arm's mass.

Two callers of the same kernel, with the same inputs:

* the compiled callback (:func:`compiled_callback`): a numba ``cfunc`` that MuJoCo calls as C,
  installed through ctypes as the Python bindings document it (docs python.rst,
  "Callbacks": a ctypes function pointer is assigned to the raw callback, the GIL is not
  taken). It reads the mjData it is given only through MuJoCo's documented C API, called
  through ctypes from MuJoCo's own library (the one the package ships): ``mj_stateSize`` and
  ``mj_getState`` (``mjSTATE_TIME | mjSTATE_USERDATA``: the stage's time and the data's
  ``userdata``, which MuJoCo leaves to the user, "for example ... by callbacks"), and
  ``mj_jacSite``, ``mj_jacSubtreeCom``. No offset into the mjData struct is used;
* the Python callback (:func:`python_callback`): the same calls from Python, about 4 us a
  stage more (the bindings take the GIL for each call, 16 stages a tick).

The ``userdata`` of an engine's data (UD_* layout, float64 words; the first word a tag, so
data of other models get no force) holds the engine's parameters and the addresses of the
arrays the kernel reads and writes: this data's ``qpos``, ``qvel``, ``qfrc_passive`` and the
gripper's row of ``site_xpos`` (the bindings' NumPy views are MuJoCo's memory, "without
copying or buffering", docs python.rst "Structs"; fixed for the life of an MjData), the
engine's disturbance tables, output and Jacobian scratch. Addresses are exact in a double
below 2^53.
"""
from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import mujoco
import numpy as np
from llvmlite import ir
from numba import carray, cfunc, types
from numba.core import cgutils
from numba.core.errors import NumbaError
from numba.extending import intrinsic

from uam_control.jit import kernel
from uam_sim import kernels as kn
from uam_sim.world import D_ACCEL, D_SIZE, disturbance_at, gripper_forces

#: userdata layout (float64 words): tag; grasp k_g, b_g; the arm's mass (subtree of link 1);
#: the target's two dof indices; the gripper site and link 1's body; nv; number of
#: disturbance components; then addresses: the disturbance weight, omega, phase tables
#: (4, n), the output (PO_SIZE,), the Jacobian scratch (3, nv) of the site and of the centre
#: of mass, and this data's qpos, qvel, qfrc_passive and gripper row of site_xpos.
UD_TAG, UD_KG, UD_BG, UD_MASS, UD_TX, UD_TZ, UD_SITE, UD_BODY, UD_NV, UD_NCOMP = range(10)
UD_WEIGHT, UD_OMEGA, UD_PHASE, UD_OUT, UD_JP, UD_JS, UD_QPOS, UD_QVEL, UD_QFRC, UD_SITEX = range(10, 20)
UD_SIZE = 20
TAG = 1.4142135623730951e7     # an unlikely value: this is one of the engine's data

#: Outputs of :func:`passive_forces`: F_e, X, Xd as in kernels.MS_* (at 2, 4, 6), then the
#: disturbance (4,) at 8.
PO_D = kn.MS_SIZE
PO_SIZE = kn.MS_SIZE + D_SIZE

#: What the compiled callback reads with mj_getState: the time, then userdata.
STATE_SIG = int(mujoco.mjtState.mjSTATE_TIME) | int(mujoco.mjtState.mjSTATE_USERDATA)
STATE_SIZE = 1 + UD_SIZE


@kernel
def passive_forces(ud, t, qpos, qvel, site_x, jp, js, weight, omega, phase, qfrc, out):
    """Add the world's forces to ``qfrc`` (MuJoCo's qfrc_passive, nv):

        grasp       F_e = k_g (X - p_o) + b_g (Xd - v_o): -F_e at the gripper, +F_e on the target
        disturbance F_d(t) at the gripper, a_base(t) as -m a_base at the arm's centre of mass

    with the parameters of ``ud`` (UD_* layout), from the gripper site's position ``site_x``
    (3,) and Jacobian ``jp`` (3, nv), and the Jacobian of the arm's centre of mass ``js``
    (3, nv) (world x, z = rows 0, 2). Writes F_e, X, Xd and the disturbance into ``out``
    (PO_* layout)."""
    d = out[PO_D:PO_D + D_SIZE]
    disturbance_at(weight, omega, phase, t, d)
    nv = qvel.shape[0]
    xd = 0.0
    zd = 0.0
    for j in range(nv):
        xd += jp[0, j] * qvel[j]
        zd += jp[2, j] * qvel[j]
    tx, tz = int(ud[UD_TX]), int(ud[UD_TZ])
    X, Z = site_x[0], site_x[2]
    fx, fz, gx, gz = gripper_forces(ud[UD_KG], ud[UD_BG], X, Z, xd, zd, qpos[tx], qpos[tz], qvel[tx], qvel[tz], d)
    mx, mz = -ud[UD_MASS] * d[D_ACCEL], -ud[UD_MASS] * d[D_ACCEL + 1]
    for j in range(nv):
        qfrc[j] += jp[0, j] * gx + jp[2, j] * gz + js[0, j] * mx + js[2, j] * mz
    qfrc[tx] += fx
    qfrc[tz] += fz
    out[kn.MS_FE], out[kn.MS_FE + 1] = fx, fz
    out[kn.MS_X], out[kn.MS_X + 1] = X, Z
    out[kn.MS_XD], out[kn.MS_XD + 1] = xd, zd


def fill_userdata(d, *, kg, bg, mass, tx, tz, site, body, weight, omega, phase, out, jp, js) -> None:
    """Write the engine's parameters and the addresses of the arrays into ``d.userdata``
    (UD_* layout); the engine's arrays must stay alive as long as the data is stepped."""
    ud = d.userdata
    if ud.shape != (UD_SIZE,):
        raise ValueError(f'the model has nuserdata = {ud.shape[0]}, the callbacks need {UD_SIZE}')
    arrays = {UD_WEIGHT: weight, UD_OMEGA: omega, UD_PHASE: phase, UD_OUT: out, UD_JP: jp, UD_JS: js,
              UD_QPOS: d.qpos, UD_QVEL: d.qvel, UD_QFRC: d.qfrc_passive, UD_SITEX: d.site_xpos[site]}
    for a in arrays.values():
        if a.dtype != np.float64 or not a.flags.c_contiguous:
            raise ValueError('the callbacks read contiguous float64 arrays')
        if a.ctypes.data >= 2 ** 53:   # pragma: no cover - addresses are exact in a double
            raise ValueError('address beyond 2^53')
    if jp.shape != (3, d.qvel.shape[0]) or js.shape != jp.shape:
        raise ValueError('the Jacobian scratch arrays must be (3, nv)')
    ud[:] = 0.0
    ud[UD_TAG] = TAG
    ud[UD_KG], ud[UD_BG], ud[UD_MASS], ud[UD_TX], ud[UD_TZ] = kg, bg, mass, tx, tz
    ud[UD_SITE], ud[UD_BODY], ud[UD_NV], ud[UD_NCOMP] = site, body, d.qvel.shape[0], weight.shape[1]
    for at, a in arrays.items():
        ud[at] = a.ctypes.data


def python_callback(jp, js, weight, omega, phase, out):
    """The passive callback in Python (for ``mujoco.set_mjcb_passive``) of an engine whose
    arrays are these: MuJoCo's Jacobians, then :func:`passive_forces`, on the data of an
    engine only (the tag)."""
    def passive(m, d):
        ud = d.userdata
        if ud.shape[0] != UD_SIZE or ud[UD_TAG] != TAG:
            return
        site = int(ud[UD_SITE])
        mujoco.mj_jacSite(m, d, jp, None, site)
        mujoco.mj_jacSubtreeCom(m, d, js, int(ud[UD_BODY]))
        passive_forces(ud, d.time, d.qpos, d.qvel, d.site_xpos[site], jp, js, weight, omega, phase,
                       d.qfrc_passive, out)
    return passive


# ---------------------------------------------------------------------- the compiled callback
@intrinsic
def _voidptr(typingctx, addr):
    """An address (int64) as a void*."""
    sig = types.voidptr(addr)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], ir.IntType(8).as_pointer())
    return sig, codegen


@intrinsic
def _f64ptr(typingctx, p):
    """A void* as a double*."""
    sig = types.CPointer(types.float64)(p)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType().as_pointer())
    return sig, codegen


@intrinsic
def _stack(typingctx, n):
    """A buffer of ``n`` (a literal) doubles on the callback's stack, as a void*."""
    if not isinstance(n, types.IntegerLiteral):
        return None
    size = n.literal_value

    def codegen(context, builder, signature, args):
        p = cgutils.alloca_once(builder, ir.DoubleType(), size=size)
        return builder.bitcast(p, ir.IntType(8).as_pointer())
    return types.voidptr(n), codegen


def _library():
    """MuJoCo's C library as the package ships it (ctypes), the one its bindings call: the
    same version, else None."""
    here = Path(mujoco.__file__).resolve().parent
    for pattern in ('libmujoco.so*', 'libmujoco*.dylib', 'mujoco*.dll'):
        for path in sorted(here.glob(pattern)):
            lib = ctypes.CDLL(str(path))
            lib.mj_version.restype = ctypes.c_int
            if lib.mj_version() == mujoco.mj_version():
                return lib
    return None


def _function(lib, name, restype, *argtypes):
    f = getattr(lib, name)
    f.restype, f.argtypes = restype, list(argtypes)
    return f


def _compile(lib):
    """The cfunc, with MuJoCo's functions of ``lib`` (their addresses are constants of the
    machine code: compiled once a process, not cached)."""
    vp, i32 = ctypes.c_void_p, ctypes.c_int
    state_size = _function(lib, 'mj_stateSize', i32, vp, i32)
    get_state = _function(lib, 'mj_getState', None, vp, vp, vp, i32)
    jac_site = _function(lib, 'mj_jacSite', None, vp, vp, vp, vp, i32)
    jac_subtree_com = _function(lib, 'mj_jacSubtreeCom', None, vp, vp, vp, i32)
    SIG, N = STATE_SIG, STATE_SIZE

    @cfunc(types.void(types.voidptr, types.voidptr), nopython=True)
    def passive(m, d):
        if state_size(m, SIG) != N:      # not a model of the engine (another nuserdata)
            return
        buf = _stack(STATE_SIZE)
        get_state(m, d, buf, SIG)        # [time, userdata...]
        s = carray(_f64ptr(buf), (N,))
        ud = s[1:]
        if ud[UD_TAG] != TAG:
            return
        nv, nc, site = int(ud[UD_NV]), int(ud[UD_NCOMP]), int(ud[UD_SITE])
        jp_p, js_p = _voidptr(int(ud[UD_JP])), _voidptr(int(ud[UD_JS]))
        jac_site(m, d, jp_p, _voidptr(0), site)
        jac_subtree_com(m, d, js_p, int(ud[UD_BODY]))

        def arr(at, shape):
            return carray(_f64ptr(_voidptr(int(ud[at]))), shape)
        passive_forces(ud, s[0], arr(UD_QPOS, (nv,)), arr(UD_QVEL, (nv,)), arr(UD_SITEX, (3,)),
                       carray(_f64ptr(jp_p), (3, nv)), carray(_f64ptr(js_p), (3, nv)),
                       arr(UD_WEIGHT, (4, nc)), arr(UD_OMEGA, (4, nc)), arr(UD_PHASE, (4, nc)),
                       arr(UD_QFRC, (nv,)), arr(UD_OUT, (PO_SIZE,)))

    return passive.ctypes


@functools.lru_cache(maxsize=1)
def compiled_callback():
    """The compiled callback (a ctypes function pointer, for ``mujoco.set_mjcb_passive``),
    compiled once a process; None where it cannot be had (MuJoCo's library not found beside
    its bindings, numba failing): the engine then uses :func:`python_callback`."""
    try:
        lib = _library()
        return _compile(lib) if lib is not None else None
    except (OSError, AttributeError, NumbaError):
        return None
