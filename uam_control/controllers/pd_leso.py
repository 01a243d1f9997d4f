"""PD-LESO: PD control on the states of a linear extended state observer, with disturbance
cancellation (Gao's bandwidth parametrisation), the paper's first baseline::

    a_cmd = Xdd_r + w_c^2 (X_r - z1) + 2 w_c (Xd_r - z2) - z3

z = [position, velocity, total disturbance] per axis from a third-order LESO of bandwidth w_o
(uam_control.observer.LinearESO), driven by the measured gripper position and the task
acceleration a_u = J M^-1 delta(tau) of the last command. The paper's w_o = 500 below
w_c = 800 is the reverse of the usual rule of thumb; it is reproduced as given.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from uam_control import kernels as kn
from uam_control.builtin_controllers import LesoParams  # noqa: F401 (its parameters)
from uam_control.controllers.base import ImpedanceController
from uam_control.jit import kernel
from uam_control.observer import LinearESO


#: Parameters: the frame, w_c (2,), the LESO's exact discretisation (Phi (2, 3, 3), G_a, G_y0,
#: G_dy (2, 3): uam_control.kernels.leso_step).
LesoP = namedtuple("LesoP", "frame wc Phi Ga Gy0 Gdy")
#: State: the frame's, z (2, 3), the last position y (2,), a_u of the last command (2,) and
#: started (1,).
LesoS = namedtuple("LesoS", "frame z y_prev a_prev started")


@kernel
def pd_leso_step(P, S, inp, out):
    """One period of PD-LESO: frame_begin, the LESO and the PD law per axis, frame_end, then the
    LESO's input of the next period."""
    ev, work = out.ev, out.work
    ok, Xr, Xdr, Xddr = kn.frame_begin(P.frame, S.frame, inp, ev, work)
    if not ok:
        return 1
    X0, X1 = ev[kn.EV_X], ev[kn.EV_X + 1]
    a_cmd = work[8:10]
    s = work[10:12]
    w_hat = work[12:14]
    s[0] = s[1] = w_hat[0] = w_hat[1] = 0.0
    z, y_prev = S.z, S.y_prev
    if S.started[0] == 0.0:
        for i in range(2):
            z[i, 0] = X0 if i == 0 else X1
            z[i, 1] = 0.0
            z[i, 2] = 0.0
            y_prev[i] = z[i, 0]
        S.started[0] = 1.0
    else:
        kn.leso_step(P.Phi, P.Ga, P.Gy0, P.Gdy, z, y_prev, ev[kn.EV_X:kn.EV_X + 2], S.a_prev)
    for i in range(2):
        wc = P.wc[i]
        a_cmd[i] = Xddr[i] + wc * wc * (Xr[i] - z[i, 0]) + 2.0 * wc * (Xdr[i] - z[i, 1]) - z[i, 2]
        w_hat[i] = -z[i, 2]
    kn.frame_end(P.frame, S.frame, inp, ev, a_cmd, s, w_hat, Xr, Xdr, out)
    # the LESO's input of the next period: a_u = J M^-1 delta(tau)
    tau, tmax = out.tau, P.frame.tau_max
    Jm = ev[kn.EV_JMINV:kn.EV_JMINV + 6]
    d0 = kn.saturate(tau[0], tmax[0])
    d1 = kn.saturate(tau[1], tmax[1])
    d2 = kn.saturate(tau[2], tmax[2])
    S.a_prev[0] = Jm[0] * d0 + Jm[1] * d1 + Jm[2] * d2
    S.a_prev[1] = Jm[3] * d0 + Jm[4] * d1 + Jm[5] * d2
    return 0


class PDLESO(ImpedanceController):
    """PD control on LESO states with disturbance cancellation (bandwidth parametrisation)."""

    name = "pd_leso"
    kernel = pd_leso_step

    def __init__(self, cfg):
        super().__init__(cfg)
        p = cfg.controller.pd_leso
        self.wc = np.array(p.omega_c)
        self.leso = LinearESO(p.omega_o, self.dt)
        # the controller's LESO state is the LinearESO's own
        self.P = LesoP(frame=self.frame, wc=self.wc, Phi=self.leso.Phi, Ga=self.leso.G_a, Gy0=self.leso.G_y0,
                       Gdy=self.leso.G_dy)
        self.S = LesoS(frame=self.frame_state, z=self.leso.z, y_prev=self.leso.y_prev, a_prev=np.zeros(2),
                       started=np.zeros(1))
        self.bind()

    def reset_state(self) -> None:
        for a in (self.S.z, self.S.y_prev, self.S.a_prev, self.S.started):
            a[:] = 0.0
