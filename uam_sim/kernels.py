"""Compiled per-tick equations of the simulated world, and the whole closed loop in one kernel.

The built-in engine of the plant (:class:`uam_sim.engine.BuiltinEngine`: :func:`plant_rhs`,
:func:`plant_step`, :func:`plant_measure`), the plant's sensors (:func:`sense`) and actuators
(:func:`actuate`), and the in-process simulation (:func:`uam_sim.simulate.simulate`,
:mod:`uam_sim.batch`) call these kernels; the closed loop calls the robot side's kernels
(:mod:`uam_control.kernels`) exactly as the nodes do, so a run over topics in lockstep equals
the in-process run bit for bit. The world's forces (the disturbance, the grasp) are
:mod:`uam_sim.world`'s, shared with the MuJoCo engine.

State x (16,): q (3), qd (3), theta (3), thetad (3), p_o (2), v_o (2) (see uam_sim.plant).
"""
from __future__ import annotations

import math

import numpy as np

from uam_control.jit import alive, borrowed, kernel
from uam_control.kernels import (IN_PHIHAT, IN_S, IN_U, IN_XR, arm_terms, observer_command,
                                 observer_step, saturate, solve_spd3)
from uam_sim.world import disturbance_at, disturbance_stages, gripper_forces

#: Plant parameter vector (see :func:`uam_sim.engine.parameter_vector`).
PP_K, PP_DC, PP_JM, PP_DM, PP_DQ, PP_TAUMAX = 0, 3, 6, 9, 12, 15
PP_ME, PP_KE, PP_BE, PP_KG, PP_BG, PP_ANCHOR, PP_G, PP_DT, PP_SUB = 18, 19, 20, 21, 22, 23, 25, 27, 28
PP_DELAY, PP_KAPPA = 29, 30            # actuation: delay (ticks), torque-constant factors 1 + e_j
PP_SIZE = 33

#: Outputs of :func:`plant_rhs` / :func:`plant_measure`: Xdd, F_e, X, Xd (2 each).
MS_XDD, MS_FE, MS_X, MS_XD = 0, 2, 4, 6
MS_SIZE = 8


@kernel
def plant_rhs(pp, arm, x, ua, d, dx, ms):
    """State derivative dx (16,) of the flexible-joint arm holding the tethered target.

        M(q) qdd + C qd + G(q, g - a_base) + D_q qd = tau_c - J^T F_e + J^T F_d
        J_m thetadd + D_m thetad + tau_c = delta(tau)
        tau_c = K (theta - q) + D_c (thetad - qd)                      cable torque
        m_e v_o' = F_e - K_e (p_o - p_anchor) - B_e v_o
        F_e = k_g (X - p_o) + b_g (Xd - v_o)                           grasp force

    ``ua`` (3,) the applied (saturated) motor torque, ``d`` (4,) the disturbance
    [F_d, a_base] (a_base enters as the change of gravity g - a_base). ``ms`` (8,) receives
    Xdd, F_e, X, Xd (MS_* layout).
    """
    q0, q1, q2 = x[0], x[1], x[2]
    w0, w1, w2 = x[3], x[4], x[5]
    px, pz, vx, vz = x[12], x[13], x[14], x[15]
    Mv, h, X, Xd, J, Jdqd = arm_terms(arm, q0, q1, q2, w0, w1, w2,
                                      pp[PP_G] - d[2], pp[PP_G + 1] - d[3])
    # the world's forces at the gripper (uam_sim.world): F_e on the target, F_d - F_e on the arm
    Fx, Fz, ex, ez = gripper_forces(pp[PP_KG], pp[PP_BG], X[0], X[1], Xd[0], Xd[1], px, pz, vx, vz, d)
    # cable torques tau_c = K (theta - q) + D_c (thetad - qd)
    c0 = pp[PP_K] * (x[6] - q0) + pp[PP_DC] * (x[9] - w0)
    c1 = pp[PP_K + 1] * (x[7] - q1) + pp[PP_DC + 1] * (x[10] - w1)
    c2 = pp[PP_K + 2] * (x[8] - q2) + pp[PP_DC + 2] * (x[11] - w2)
    jx0, jx1, jx2, jz0, jz1, jz2 = J
    a0, a1, a2 = solve_spd3(Mv,
                            c0 - pp[PP_DQ] * w0 - h[0] + jx0 * ex + jz0 * ez,
                            c1 - pp[PP_DQ + 1] * w1 - h[1] + jx1 * ex + jz1 * ez,
                            c2 - pp[PP_DQ + 2] * w2 - h[2] + jx2 * ex + jz2 * ez)
    dx[0], dx[1], dx[2] = w0, w1, w2
    dx[3], dx[4], dx[5] = a0, a1, a2
    dx[6], dx[7], dx[8] = x[9], x[10], x[11]
    dx[9] = (ua[0] - pp[PP_DM] * x[9] - c0) / pp[PP_JM]
    dx[10] = (ua[1] - pp[PP_DM + 1] * x[10] - c1) / pp[PP_JM + 1]
    dx[11] = (ua[2] - pp[PP_DM + 2] * x[11] - c2) / pp[PP_JM + 2]
    dx[12], dx[13] = vx, vz
    me, Ke, Be = pp[PP_ME], pp[PP_KE], pp[PP_BE]
    dx[14] = (Fx - Ke * (px - pp[PP_ANCHOR]) - Be * vx) / me
    dx[15] = (Fz - Ke * (pz - pp[PP_ANCHOR + 1]) - Be * vz) / me
    ms[MS_XDD] = jx0 * a0 + jx1 * a1 + jx2 * a2 + Jdqd[0]
    ms[MS_XDD + 1] = jz0 * a0 + jz1 * a1 + jz2 * a2 + Jdqd[1]
    ms[MS_FE], ms[MS_FE + 1] = Fx, Fz
    ms[MS_X], ms[MS_X + 1] = X
    ms[MS_XD], ms[MS_XD + 1] = Xd


@kernel
def plant_step(pp, arm, weight, omega, phase, rot_c, rot_s, x, ua, t0, wk, D):
    """Advance x over one control period [t0, t0 + dt) with ``ua`` held (zero-order hold):
    classical RK4 with ``substeps`` equal sub-steps. ``wk`` (6, 16) scratch; ``D``
    (2 substeps + 1, 4) receives the disturbance at the stage times, t0 + j dt / (2 substeps)
    (:func:`disturbance_stages`; rot_c, rot_s = cos/sin of omega dt / (2 substeps)). Returns
    whether the new state is finite (if not, ``x`` is left unchanged)."""
    n = int(pp[PP_SUB])
    hs = pp[PP_DT] / n
    h2 = 0.5 * hs
    h6 = hs / 6.0
    disturbance_stages(weight, omega, phase, t0, 0.5 * hs, rot_c, rot_s, D)
    k1, k2, k3, k4, xt, xs = wk[0], wk[1], wk[2], wk[3], wk[4], wk[5]
    ms = np.empty(MS_SIZE)
    xs[:] = x
    for i in range(n):
        plant_rhs(pp, arm, xs, ua, D[2 * i], k1, ms)
        for m in range(16):
            xt[m] = xs[m] + h2 * k1[m]
        plant_rhs(pp, arm, xt, ua, D[2 * i + 1], k2, ms)
        for m in range(16):
            xt[m] = xs[m] + h2 * k2[m]
        plant_rhs(pp, arm, xt, ua, D[2 * i + 1], k3, ms)
        for m in range(16):
            xt[m] = xs[m] + hs * k3[m]
        plant_rhs(pp, arm, xt, ua, D[2 * i + 2], k4, ms)
        for m in range(16):
            xs[m] = xs[m] + h6 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
    for m in range(16):
        if not math.isfinite(xs[m]):
            return False
    x[:] = xs
    return True


@kernel
def plant_measure(pp, arm, weight, omega, phase, x, ua, t, d, ms):
    """What the sensors report at time t: the disturbance into d (4,), and Xdd (the left
    limit under the torque last applied), F_e, X, Xd into ms (MS_* layout)."""
    disturbance_at(weight, omega, phase, t, d)
    dx = np.empty(16)
    plant_rhs(pp, arm, x, ua, d, dx, ms)


#: Sensing parameter vector (uam_sim.realism.Sensors): resolutions (0 = exact), noise RMS,
#: the differentiator's low-pass coefficient (negative: exact velocities), the per-run
#: force bias.
SP_QLSB, SP_QSIG, SP_TLSB, SP_TSIG, SP_ALPHA, SP_FSIG, SP_FBIAS, SP_ASIG = 0, 1, 2, 3, 4, 5, 7, 9
SP_SIZE = 11
#: Sensing state: last measured q and theta, filtered velocities, started flag.
SS_Q, SS_QD, SS_T, SS_TD, SS_STARTED = 0, 3, 6, 9, 12
SS_SIZE = 13
#: Standard normal draws a tick uses: q (3), theta (3), F_e (2), Xdd (2).
NOISE_COLUMNS = 10
#: Measured outputs of :func:`sense`: q, qd, theta, thetad (3 each), F_e, Xdd (2 each).
SN_Q, SN_QD, SN_T, SN_TD, SN_FE, SN_XDD = 0, 3, 6, 9, 12, 14
SN_SIZE = 16


@kernel
def _quantise(v, lsb):
    """An encoder reading: the nearest multiple of its resolution (``lsb`` = 0: exact)."""
    if lsb > 0.0:
        return lsb * math.floor(v / lsb + 0.5)
    return v


@kernel
def sense(sp, ss, dt, x, ms, noise, out):
    """What the robot side measures at this tick, from the true state x and outputs ms.

        q_m = Q(q + s_q n),  theta_m = Q(theta + s_t n)         encoders (Q: resolution)
        qd_m = a qd_m' + (1 - a) (q_m - q_m') / dt               differentiator + low-pass
        F_m = F_e + b_F + s_F n,  Xdd_m = Xdd + s_a n            wrist F/T sensor, accelerometer

    with n the tick's standard normal draws (``noise``, NOISE_COLUMNS), b_F the run's force
    bias and a = exp(-2 pi f_c dt) (``sp[SP_ALPHA]``; negative: the plant's exact
    velocities). At the first tick the differentiator starts at rest (the arm does).
    Writes ``out`` (SN_* layout) and updates the sensing state ``ss``.
    """
    alpha = sp[SP_ALPHA]
    started = ss[SS_STARTED] != 0.0
    for j in range(3):
        qm = _quantise(x[j] + sp[SP_QSIG] * noise[j], sp[SP_QLSB])
        tm = _quantise(x[6 + j] + sp[SP_TSIG] * noise[3 + j], sp[SP_TLSB])
        if alpha < 0.0:
            out[SN_QD + j] = x[3 + j]
            out[SN_TD + j] = x[9 + j]
        else:
            if started:
                ss[SS_QD + j] = alpha * ss[SS_QD + j] + (1.0 - alpha) * (qm - ss[SS_Q + j]) / dt
                ss[SS_TD + j] = alpha * ss[SS_TD + j] + (1.0 - alpha) * (tm - ss[SS_T + j]) / dt
            else:
                ss[SS_QD + j] = 0.0
                ss[SS_TD + j] = 0.0
            out[SN_QD + j] = ss[SS_QD + j]
            out[SN_TD + j] = ss[SS_TD + j]
        ss[SS_Q + j] = qm
        ss[SS_T + j] = tm
        out[SN_Q + j] = qm
        out[SN_T + j] = tm
    for i in range(2):
        out[SN_FE + i] = ms[MS_FE + i] + sp[SP_FBIAS + i] + sp[SP_FSIG + i] * noise[6 + i]
        out[SN_XDD + i] = ms[MS_XDD + i] + sp[SP_ASIG + i] * noise[8 + i]
    ss[SS_STARTED] = 1.0


@kernel
def actuate(pp, tau, buf, k, ua):
    """The torque the motors apply over [t_k, t_k+1) for the command tau_k, into ``ua`` (3,):

        u_k = (1 + e_j) delta(tau_j)    (torque-constant error e_j, the saturation of eq. 15)

    applied ``delay`` = n periods late: ua = u_{k-n}, from the ring buffer ``buf`` (n, 3), which
    starts filled with the torque that held the arm at rest."""
    n = int(pp[PP_DELAY])
    for j in range(3):
        u = pp[PP_KAPPA + j] * saturate(tau[j], pp[PP_TAUMAX + j])
        if n == 0:
            ua[j] = u
        else:
            slot = k % n
            ua[j] = buf[slot, j]
            buf[slot, j] = u


#: Columns of the record of a run, one row per tick (:func:`record_tick` writes them,
#: uam_sim.simulate names them): the one table of their order and widths.
REC_COLUMNS = (("X", 2), ("Xdot", 2), ("Xd", 2), ("Xr", 2), ("u", 2), ("tau", 3), ("tau_applied", 3),
               ("F_e", 2), ("q", 3), ("qdot", 3), ("theta", 3), ("q_ref", 3), ("disturbance", 2),
               ("base_accel", 2), ("phi_hat", 2), ("s", 2),
               ("q_meas", 3), ("qdot_meas", 3), ("F_e_meas", 2))
REC_SIZE = sum(n for _, n in REC_COLUMNS)
#: Column of each field in a record row.
REC_AT = {}
for _name, _width in REC_COLUMNS:
    REC_AT[_name] = sum(n for m, n in REC_COLUMNS[:len(REC_AT)])
del _name, _width
# the offsets as plain globals: numba compiles them in as constants
R_X, R_XDOT, R_XD, R_XR, R_U = REC_AT["X"], REC_AT["Xdot"], REC_AT["Xd"], REC_AT["Xr"], REC_AT["u"]
R_TAU, R_TAUA, R_FE, R_Q, R_QD = REC_AT["tau"], REC_AT["tau_applied"], REC_AT["F_e"], REC_AT["q"], REC_AT["qdot"]
R_TH, R_QREF, R_DIST, R_BASE = REC_AT["theta"], REC_AT["q_ref"], REC_AT["disturbance"], REC_AT["base_accel"]
R_PHI, R_S, R_QM, R_QDM, R_FEM = REC_AT["phi_hat"], REC_AT["s"], REC_AT["q_meas"], REC_AT["qdot_meas"], REC_AT["F_e_meas"]


@kernel(inline="always")
def call_step(step, P, S, inp, out):
    """The controller's step as the loops call it: through its first-class function, compiled
    apart (a plugin's). The loops of a built-in call :func:`call_builtin_step` in its place."""
    return step(P, S, inp, out)


def call_builtin_step(step, P, S, inp, out):
    """The step of a built-in, called as a known function (``BUILTIN_STEP``, a global of the
    copy of this function that :func:`uam_sim.simulate.loop_variant` makes per built-in), so
    that it is compiled into the loop with everything else; ``step`` is not used."""
    return BUILTIN_STEP(P, S, inp, out)  # noqa: F821 - set in each copy's globals


# inlined where it is called (numba IR): a call that takes records costs a pair of reference
# counts per array in them (see uam_control.jit, borrowed)
@kernel(inline="always")
def robot_tick(k, step, P, S, uses_observer, ob, meas, grid, inp, out, ob_out):
    """The robot side of tick k, in the order of the node stack: the observer updates with the
    measurements (and the torque of tick k-1) and gives Phi_hat_k; the controller's ``step``
    computes tau_k (into ``out.tau``) from the measurements and the reference of tick k; the
    observer takes tau_k for its next update.

    ``meas`` (SN_* layout) what the sensors report; ``ob`` the observer's record (arm gamma dt
    paper tau_max st: uam_control.kernels.observer_step); ``grid`` the plan's X_d, Xd_d, Xdd_d
    (N, 2) and q_d (N, 3); ``inp`` the step's Inputs, filled here. Returns 0, or 1 a singular
    configuration at the controller, 2 at the observer, 3 a non-finite command.
    """
    q, qd, F_e, phi = inp.q, inp.qd, inp.F_e, inp.phi_hat
    for j in range(3):
        q[j] = meas[SN_Q + j]
        qd[j] = meas[SN_QD + j]
        inp.q_d[j] = grid.q_d[k, j]
    for i in range(2):
        F_e[i] = meas[SN_FE + i]
        inp.X_d[i] = grid.X_d[k, i]
        inp.Xd_d[i] = grid.Xd_d[k, i]
        inp.Xdd_d[i] = grid.Xdd_d[k, i]
    if uses_observer:
        if not observer_step(ob.arm, ob.gamma, ob.dt, ob.paper, ob.st, q, qd, meas[SN_XDD:SN_XDD + 2],
                             out.ev, ob_out):
            return 2
        phi[0], phi[1] = ob_out[2], ob_out[3]
    if call_step(step, P, S, inp, out) != 0:
        return 1
    tau = out.tau
    for j in range(3):
        if not math.isfinite(tau[j]):
            return 3
    if uses_observer:
        observer_command(ob.tau_max, ob.st, tau)
    return 0


@kernel(inline="always")
def record_tick(r, k, grid, ms, d, x, meas, inp, out, ua, uses_observer):
    """Row k of the record (REC_COLUMNS): the plant's true outputs ``ms`` and state ``x``, the
    disturbance ``d``, the reference, the controller's internals (``out.info``), the command and
    the applied torque ``ua``, what the sensors reported (``meas``) and the estimate used: the
    observer's Phi_hat as it reported it, or the controller's own (M_x w_hat)."""
    info, tau = out.info, out.tau
    for i in range(2):
        r[R_X + i] = ms[MS_X + i]
        r[R_XDOT + i] = ms[MS_XD + i]
        r[R_XD + i] = grid.X_d[k, i]
        r[R_XR + i] = info[IN_XR + i]
        r[R_U + i] = info[IN_U + i]
        r[R_FE + i] = ms[MS_FE + i]
        r[R_DIST + i] = d[i]
        r[R_BASE + i] = d[2 + i]
        r[R_PHI + i] = inp.phi_hat[i] if uses_observer else info[IN_PHIHAT + i]
        r[R_S + i] = info[IN_S + i]
        r[R_FEM + i] = meas[SN_FE + i]
    for j in range(3):
        r[R_TAU + j] = tau[j]
        r[R_TAUA + j] = ua[j]
        r[R_Q + j] = x[j]
        r[R_QD + j] = x[3 + j]
        r[R_TH + j] = x[6 + j]
        r[R_QREF + j] = grid.q_d[k, j]
        r[R_QM + j] = meas[SN_Q + j]
        r[R_QDM + j] = meas[SN_QD + j]


@kernel
def closed_loop(step, P, S, uses_observer, plant, pstate, sens, ob, grid, inp, out, rec):
    """The whole run, tick by tick in the order of the node stack in lockstep:

    1. the plant reports its state at t_k through its sensors (joint states, contact force,
       acceleration: :func:`sense`);
    2. the robot side (:func:`robot_tick`): the observer, the controller's ``step``;
    3. the plant applies its actuators' torque for tau_k (:func:`actuate`) over [t_k, t_k+1);
    4. the record row (:func:`record_tick`), then the plant advances.

    ``step`` is the controller's compiled step (passed as a first-class function: one compiled
    loop per controller's record types, cached like every kernel); ``P``, ``S`` its records.
    ``plant`` (pp arm weight omega phase rot_c rot_s) and ``pstate`` (x ua abuf) the plant's
    parameters and state, ``sens`` (sp ss noise) the sensors'. Fills ``rec`` (N, REC_SIZE).
    Returns (status, tick): status 0 when every tick ran; 1 a singular configuration at the
    controller, 2 at the observer, 3 a non-finite command, 4 a non-finite plant state, at ``tick``.
    """
    N = rec.shape[0]
    # views that own nothing, of the caller's arrays and of this loop's scratch (alive below):
    # no reference counting in the ticks (uam_control.jit.borrowed)
    P, S, plant, pstate, sens = borrowed(P), borrowed(S), borrowed(plant), borrowed(pstate), borrowed(sens)
    ob, grid, inp, out, rec = borrowed(ob), borrowed(grid), borrowed(inp), borrowed(out), borrowed(rec)
    pp = plant.pp
    dt = pp[PP_DT]
    x, ua = pstate.x, pstate.ua
    d = np.empty(4)
    ms = np.empty(MS_SIZE)
    ob_out = np.empty(4)
    meas = np.empty(SN_SIZE)
    wk = np.empty((6, 16))
    D = np.empty((2 * int(pp[PP_SUB]) + 1, 4))
    owners = (d, ms, ob_out, meas, wk, D)
    d, ms, ob_out, meas, wk, D = borrowed(owners)
    for k in range(N):
        t = k * dt
        plant_measure(pp, plant.arm, plant.weight, plant.omega, plant.phase, x, ua, t, d, ms)
        sense(sens.sp, sens.ss, dt, x, ms, sens.noise[k], meas)
        status = robot_tick(k, step, P, S, uses_observer, ob, meas, grid, inp, out, ob_out)
        if status != 0:
            return status, k
        actuate(pp, out.tau, pstate.abuf, k, ua)
        record_tick(rec[k], k, grid, ms, d, x, meas, inp, out, ua, uses_observer)
        if k < N - 1:
            if not plant_step(pp, plant.arm, plant.weight, plant.omega, plant.phase, plant.rot_c, plant.rot_s,
                              x, ua, t, wk, D):
                return 4, k
    alive(owners)
    return 0, N
