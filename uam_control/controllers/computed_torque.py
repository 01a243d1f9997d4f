"""Computed-torque impedance: inverse dynamics on the nominal model, a PD on the impedance
reference, and the disturbance observer as an option (a baseline of the benchmark, not of
the paper)::

    a_cmd = Xdd_r + K_d (Xd_r - Xd) + K_p (X_r - X) + w_hat,   K_p = omega^2, K_d = 2 zeta omega

With the task model Xdd = a_u - w (uam_control.observer), the nominal model knows the part
of w that comes from the arm itself, w_model = J M_c^-1 h(q, qd) - Jdot qd, with h the
Coriolis and gravity torques (``arm.gravity``); ``computed_torque`` cancels that part
(w_hat = w_model), the textbook inverse-dynamics law in task space (u = M_x a_cmd does the
rest). ``computed_torque_dob`` takes the observer's estimate of the whole w instead
(w_hat = M_x^-1 Phi_hat): it contains w_model as well as what the model does not know (the
cables, the contact, the base's motion, the external disturbance), so the two are not added.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from uam_control import kernels as kn
from uam_control.builtin_controllers import ComputedTorqueParams  # noqa: F401 (its parameters)
from uam_control.controllers.base import ImpedanceController
from uam_control.jit import kernel


#: Parameters: the frame, whether the observer's estimate enters (dob), K_p, K_d (2,) and the
#: gravity of the model [g_x, g_z] (2,).
CtP = namedtuple("CtP", "frame dob kp kd gravity")
#: State: the frame's only.
CtS = namedtuple("CtS", "frame")


@kernel
def computed_torque_step(P, S, inp, out):
    """One period: frame_begin, w_hat (the model's or the observer's), the PD law, frame_end."""
    ev, work = out.ev, out.work
    ok, Xr, Xdr, Xddr = kn.frame_begin(P.frame, S.frame, inp, ev, work)
    if not ok:
        return 1
    a_cmd = work[8:10]
    s = work[10:12]
    w_hat = work[12:14]
    s[0] = s[1] = 0.0
    if P.dob:
        phi_hat = inp.phi_hat
        w_hat[0] = ev[kn.EV_A] * phi_hat[0] + ev[kn.EV_A + 1] * phi_hat[1]
        w_hat[1] = ev[kn.EV_A + 2] * phi_hat[0] + ev[kn.EV_A + 3] * phi_hat[1]
    else:
        q, qd = inp.q, inp.qd
        _, h, _, _, _, jdqd = kn.arm_terms(P.frame.arm, q[0], q[1], q[2], qd[0], qd[1], qd[2],
                                           P.gravity[0], P.gravity[1])
        Jm = ev[kn.EV_JMINV:kn.EV_JMINV + 6]
        w_hat[0] = Jm[0] * h[0] + Jm[1] * h[1] + Jm[2] * h[2] - jdqd[0]
        w_hat[1] = Jm[3] * h[0] + Jm[4] * h[1] + Jm[5] * h[2] - jdqd[1]
    X0, X1 = ev[kn.EV_X], ev[kn.EV_X + 1]
    Xd0, Xd1 = ev[kn.EV_XD], ev[kn.EV_XD + 1]
    a_cmd[0] = Xddr[0] + P.kd[0] * (Xdr[0] - Xd0) + P.kp[0] * (Xr[0] - X0) + w_hat[0]
    a_cmd[1] = Xddr[1] + P.kd[1] * (Xdr[1] - Xd1) + P.kp[1] * (Xr[1] - X1) + w_hat[1]
    kn.frame_end(P.frame, S.frame, inp, ev, a_cmd, s, w_hat, Xr, Xdr, out)
    return 0


class ComputedTorque(ImpedanceController):
    """Computed-torque impedance on the nominal model (the model's w cancelled)."""

    name = "computed_torque"
    kernel = computed_torque_step

    def __init__(self, cfg):
        super().__init__(cfg)
        p = getattr(cfg.controller, self.name)
        w, z = np.array(p.omega, dtype=float), np.array(p.zeta, dtype=float)
        self.P = CtP(frame=self.frame, dob=self.uses_observer, kp=w * w, kd=2.0 * z * w,
                     gravity=np.array(cfg.arm.gravity, dtype=float))
        self.S = CtS(frame=self.frame_state)
        self.bind()


class ComputedTorqueDOB(ComputedTorque):
    """Computed-torque impedance with the observer's estimate of the lumped disturbance."""

    name = "computed_torque_dob"
    uses_observer = True
