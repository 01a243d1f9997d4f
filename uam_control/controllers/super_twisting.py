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
from dataclasses import dataclass

import numpy as np

from uam_control import kernels as kn
from uam_control.controllers.base import ImpedanceController
from uam_control.jit import kernel
from uam_control.params import param
from uam_control.registry import ControllerSpec


@dataclass(frozen=True)
class SuperTwistingParams:
    """Surface s = e' + lambda e; the super-twisting gains."""

    lam: tuple = param("1/s", "lambda, slope of the sliding surface [x, z]", check="pos", length=2)
    k1: tuple = param("m^(1/2)/s^(3/2)", "k_1, gain of |s|^(1/2) sign(s)", check="pos", length=2)
    k2: tuple = param("m/s^3", "k_2, gain of the integrated sign(s)", check="pos", length=2)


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


#: The search space of the fair tuning (log-uniform; x and z equal). lambda reaches 3000 1/s:
#: with [3, 300] the optimum sat at the edge (239).
TUNING = {"lam": (3.0, 3000.0), "k1": (1.0, 300.0), "k2": (10.0, 30000.0)}

CONTROLLERS = (ControllerSpec(
    name="super_twisting", label="STA", params=SuperTwistingParams, factory=SuperTwisting, color="#7b4173",
    tuning={f"controller.super_twisting.{k}": v for k, v in TUNING.items()},
    summary="super-twisting (second-order) sliding mode, no observer (a benchmark baseline)"),)
