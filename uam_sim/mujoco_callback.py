"""The MuJoCo plant's passive forces as a compiled C callback (a numba ``cfunc``).

The same forces as :func:`uam_sim.mujoco_engine.passive_forces` (the grasp, the disturbance
force at the gripper, the hover acceleration), computed in machine code that MuJoCo calls
directly at every RK4 stage, with no Python in between: a Python callback costs about
4 us a stage (16 a tick), more than MuJoCo's own step on this model.

MuJoCo hands a C callback only its ``mjModel*`` and ``mjData*``. The callback reads two
fields of the mjData struct: the simulation time and the ``userdata`` pointer, at offsets
that :func:`callback` finds once per process by scanning a live mjData for a time value
set for the purpose and for the address of its userdata (the struct's layout is fixed for
a MuJoCo build; checked again on every plant's data, else the Python callback is used).
The data's ``userdata`` holds the rest (UD_* layout; the first word a tag, so data of other
models get no force): the plant's parameters and the addresses of the arrays it reads and
writes (this data's qpos, qvel, qfrc_passive, xanchor, xaxis, site_xpos, subtree_com; the
plant's disturbance tables and output), exact in a double below 2^53. The Jacobians are MuJoCo's kinematics read out: for a hinge j, the gripper
point's column is axis_j x (X - anchor_j) and the arm's mass-weighted centre-of-mass column
is M_j axis_j x (c_j - anchor_j), with M_j, c_j the mass and centre of mass of the subtree
of joint j's body (what mj_jacSite and mj_jacSubtreeCom compute).
"""
from __future__ import annotations

import ctypes

import numpy as np

#: userdata layout (float64 words): tag, grasp k_g and b_g, the target's two dof indices,
#: the gripper site, number of disturbance components, addresses of the disturbance
#: weight, omega, phase tables (4, n) and of the output (PO_SIZE,), then per arm joint j
#: (joint index = dof index = j) the body and its subtree mass.
UD_TAG, UD_KG, UD_BG, UD_TX, UD_TZ, UD_SITE, UD_NCOMP = 0, 1, 2, 3, 4, 5, 6
UD_WEIGHT, UD_OMEGA, UD_PHASE, UD_OUT, UD_BODY, UD_MSUB = 7, 8, 9, 10, 11, 14
#: then the addresses of this data's arrays the callback reads and writes
UD_ARRAYS = 17
ARRAYS = ('qpos', 'qvel', 'qfrc_passive', 'xanchor', 'xaxis', 'site_xpos', 'subtree_com')
UD_SIZE = UD_ARRAYS + len(ARRAYS)
TAG = 1.4142135623730951e7     # an unlikely value: this is one of the plant's data

_FIELDS = ('userdata',)
_CACHE: dict = {}


def _scan_offsets(d) -> dict | None:
    """Word offsets of ``time`` and of the ``userdata`` pointer in the mjData struct at
    ``d._address``, or None when not found. The time must be found exactly once (a value
    set for the purpose); the pointer may appear twice (an empty array of the struct shares
    the address of the next one: either reads the same memory), the first is taken, and
    :func:`offsets_hold` checks it on every data the callback is given."""
    base = d._address
    want = {name: getattr(d, name).ctypes.data for name in _FIELDS}
    saved = d.time
    probe = 7.389056098930650e5   # a time nobody sets
    d.time = probe
    try:
        found: dict[str, int] = {}
        n, chunk, limit = 0, 4096, 1 << 20
        words = np.zeros(0, dtype=np.int64)
        while len(found) < len(want) and n < limit:
            block = np.frombuffer(ctypes.string_at(base + 8 * n, 8 * chunk), dtype=np.int64)
            words = np.concatenate([words, block])
            for name, addr in want.items():
                if name not in found:
                    hit = np.nonzero(words == addr)[0]
                    if hit.size:
                        found[name] = int(hit[0])
            n += chunk
        if len(found) < len(want):
            return None
        end = max(found.values()) + 1
        words = words[:end]
        hit = np.nonzero(words.view(np.float64) == probe)[0]
        if hit.size != 1:
            return None
        found['time'] = int(hit[0])
        return found
    finally:
        d.time = saved


def offsets_hold(off: dict, d) -> bool:
    """Whether the offsets ``off`` point at this data's arrays and time."""
    w = np.frombuffer(ctypes.string_at(d._address, 8 * (max(off.values()) + 1)), dtype=np.int64)
    if any(int(w[off[n]]) != getattr(d, n).ctypes.data for n in _FIELDS):
        return False
    return float(w[off['time']:off['time'] + 1].view(np.float64)[0]) == float(d.time)


def callback(d):
    """The compiled callback (a ctypes function pointer for ``mujoco.set_mjcb_passive``),
    compiled once per process; None if numba or the struct scan cannot provide it."""
    if 'cb' in _CACHE:
        cb, off = _CACHE['cb'], _CACHE['off']
        return cb if cb is not None and offsets_hold(off, d) else None
    try:
        off = _scan_offsets(d)
        cb = _compile(off) if off is not None else None
    except Exception:  # noqa: BLE001 - any failure: the Python callback is used instead
        off, cb = None, None
    _CACHE['cb'], _CACHE['off'] = cb, off
    return cb


def _compile(off: dict):
    from llvmlite import ir
    from numba import carray, cfunc, types
    from numba.extending import intrinsic

    from uam_sim.world import disturbance_at, gripper_forces

    @intrinsic
    def _f64p(typingctx, addr):
        sig = types.CPointer(types.float64)(addr)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))
        return sig, codegen

    @intrinsic
    def _i64p(typingctx, addr):
        sig = types.CPointer(types.int64)(addr)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.int64)))
        return sig, codegen

    @intrinsic
    def _addr(typingctx, p):
        sig = types.int64(p)

        def codegen(context, builder, signature, args):
            return builder.ptrtoint(args[0], ir.IntType(64))
        return sig, codegen

    T, UD = off['time'], off['userdata']
    NW = max(off.values()) + 1
    A = UD_ARRAYS

    @cfunc(types.void(types.voidptr, types.voidptr), nopython=True)
    def passive(m, dp):
        w = carray(_i64p(_addr(dp)), (NW,))
        ud = carray(_f64p(w[UD]), (UD_SIZE,))
        if ud[UD_TAG] != TAG:
            return
        t = carray(_f64p(_addr(dp)), (NW,))[T]
        tx, tz, site, nc = int(ud[UD_TX]), int(ud[UD_TZ]), int(ud[UD_SITE]), int(ud[UD_NCOMP])
        qpos = carray(_f64p(int(ud[A])), (tz + 1,))
        qvel = carray(_f64p(int(ud[A + 1])), (tz + 1,))
        qfrc = carray(_f64p(int(ud[A + 2])), (tz + 1,))
        anchor = carray(_f64p(int(ud[A + 3])), (3, 3))
        axis = carray(_f64p(int(ud[A + 4])), (3, 3))
        sx = carray(_f64p(int(ud[A + 5])), (site + 1, 3))
        body_max = int(max(ud[UD_BODY], ud[UD_BODY + 1], ud[UD_BODY + 2]))
        sc = carray(_f64p(int(ud[A + 6])), (body_max + 1, 3))
        out = carray(_f64p(int(ud[UD_OUT])), (12,))
        weight = carray(_f64p(int(ud[UD_WEIGHT])), (4, nc))
        omega = carray(_f64p(int(ud[UD_OMEGA])), (4, nc))
        phase = carray(_f64p(int(ud[UD_PHASE])), (4, nc))
        d = out[8:12]
        disturbance_at(weight, omega, phase, t, d)
        X, Y, Z = sx[site, 0], sx[site, 1], sx[site, 2]
        xd = 0.0
        zd = 0.0
        for j in range(3):     # the gripper's velocity, J qd (columns axis_j x (X - anchor_j))
            ax, ay, az = axis[j, 0], axis[j, 1], axis[j, 2]
            rx, ry, rz = X - anchor[j, 0], Y - anchor[j, 1], Z - anchor[j, 2]
            xd += (ay * rz - az * ry) * qvel[j]
            zd += (ax * ry - ay * rx) * qvel[j]
        fx, fz, gx, gz = gripper_forces(ud[UD_KG], ud[UD_BG], X, Z, xd, zd, qpos[tx], qpos[tz], qvel[tx],
                                        qvel[tz], d)
        for j in range(3):     # J^T (F_d - F_e) - (sum_i m_i J_ci)^T a_base
            ax, ay, az = axis[j, 0], axis[j, 1], axis[j, 2]
            rx, ry, rz = X - anchor[j, 0], Y - anchor[j, 1], Z - anchor[j, 2]
            b = int(ud[UD_BODY + j])
            ms = ud[UD_MSUB + j]
            px, py, pz = sc[b, 0] - anchor[j, 0], sc[b, 1] - anchor[j, 1], sc[b, 2] - anchor[j, 2]
            qfrc[j] += ((ay * rz - az * ry) * gx + (ax * ry - ay * rx) * gz
                        - ms * (ay * pz - az * py) * d[2] - ms * (ax * py - ay * px) * d[3])
        qfrc[tx] += fx
        qfrc[tz] += fz
        out[2], out[3] = fx, fz
        out[4], out[5] = X, Z
        out[6], out[7] = xd, zd

    return passive.ctypes


def fill_userdata(d, *, kg, bg, tx, tz, site, bodies, subtree_mass, weight, omega, phase, out) -> None:
    """Write the plant's parameters and table addresses into ``d.userdata`` (UD_* layout);
    the arrays must stay alive (the plant holds them) as long as the data is stepped."""
    ud = d.userdata
    arrays = [getattr(d, name) for name in ARRAYS]
    for a in [weight, omega, phase, out] + arrays:
        if a.dtype != np.float64 or not a.flags.c_contiguous:
            raise ValueError('the callback reads contiguous float64 arrays')
        if a.ctypes.data >= 2 ** 53:   # pragma: no cover - addresses are exact in a double
            raise ValueError('address beyond 2^53')
    ud[UD_TAG] = TAG
    ud[UD_KG], ud[UD_BG], ud[UD_TX], ud[UD_TZ], ud[UD_SITE] = kg, bg, tx, tz, site
    ud[UD_NCOMP] = weight.shape[1]
    ud[UD_WEIGHT], ud[UD_OMEGA], ud[UD_PHASE] = weight.ctypes.data, omega.ctypes.data, phase.ctypes.data
    ud[UD_OUT] = out.ctypes.data
    ud[UD_BODY:UD_BODY + 3] = bodies
    ud[UD_MSUB:UD_MSUB + 3] = subtree_mass
    ud[UD_ARRAYS:UD_ARRAYS + len(ARRAYS)] = [a.ctypes.data for a in arrays]
