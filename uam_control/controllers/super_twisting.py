"""Super-twisting sliding mode (Levant's second-order sliding mode), the chattering-free
sliding-mode baseline of the benchmark (not of the paper)::

    s     = e' + lambda e,                    e = X_r - X
    a_cmd = Xdd_r + lambda e' + k_1 |s|^(1/2) sign(s) + v
    v'    = k_2 sign(s)                       (v_0 = 0; forward Euler at the control period)

With the task model Xdd = a_u - w (uam_control.observer) and a_u = a_cmd, the surface obeys
s' = -k_1 |s|^(1/2) sign(s) - v + w: the super-twisting algorithm, in which v converges to
the lumped disturbance w (reported as w_hat) when |w'| <= L and the gains follow Levant's
rule k_1 = 1.5 sqrt(L), k_2 = 1.1 L. The command is continuous in s (the discontinuity sits
under the integral), so no boundary layer is needed. No disturbance observer, no model terms.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from uam_control import kernels as kn
from uam_control.builtin_controllers import SuperTwistingParams  # noqa: F401 (its parameters)
from uam_control.controllers.base import ImpedanceController
from uam_control.jit import kernel


#: Parameters: the frame, lambda, k_1, k_2 (2,).
StaP = namedtuple("StaP", "frame lam k1 k2")
#: State: the frame's and the integral term v (2,).
StaS = namedtuple("StaS", "frame v")


@kernel
def super_twisting_step(P, S, inp, out):
    """One period: frame_begin, the surface and the super-twisting law per axis, frame_end."""
    ev, work = out.ev, out.work
    ok, Xr, Xdr, Xddr = kn.frame_begin(P.frame, S.frame, inp, ev, work)
    if not ok:
        return 1
    a_cmd = work[8:10]
    s = work[10:12]
    w_hat = work[12:14]
    v = S.v
    dt = P.frame.dt
    for i in range(2):
        e = Xr[i] - ev[kn.EV_X + i]
        ed = Xdr[i] - ev[kn.EV_XD + i]
        si = ed + P.lam[i] * e
        sg = 1.0 if si > 0.0 else (-1.0 if si < 0.0 else 0.0)
        s[i] = si
        w_hat[i] = v[i]
        a_cmd[i] = Xddr[i] + P.lam[i] * ed + P.k1[i] * math.sqrt(abs(si)) * sg + v[i]
        v[i] += dt * P.k2[i] * sg
    kn.frame_end(P.frame, S.frame, inp, ev, a_cmd, s, w_hat, Xr, Xdr, out)
    return 0


class SuperTwisting(ImpedanceController):
    """Super-twisting sliding mode on the impedance reference."""

    name = "super_twisting"
    kernel = super_twisting_step

    def __init__(self, cfg):
        super().__init__(cfg)
        p = cfg.controller.super_twisting
        self.P = StaP(frame=self.frame, lam=np.array(p.lam, dtype=float), k1=np.array(p.k1, dtype=float),
                      k2=np.array(p.k2, dtype=float))
        self.S = StaS(frame=self.frame_state, v=np.zeros(2))
        self.bind()

    def reset_state(self) -> None:
        self.S.v[:] = 0.0
