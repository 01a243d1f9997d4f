"""FONTSM: fractional-order nonsingular terminal sliding mode, the paper's inner loop (eqs. 24-28).

With e = X_r - X and the task model Xdd = a_u - w (uam_control.observer)::

    s     = e' + k D^(r-1) sig(e)^beta                                   eq. (24)
    a_cmd = Xdd_r + k D^r sig(e)^beta + w_hat + eta sw(s) + h s           eqs. (26)-(27) / M_x

The D^(r-1) term is the Riemann-Liouville integral of order 1 - r (where Caputo and RL agree);
D^r is Caputo by default (docs/decisions.md), computed as the backward difference of that same
integral of sig(e)^beta - sig(e(0))^beta. ``sw`` is sign(s), or sat(s/phi) in a boundary
layer phi. FONTSM has w_hat = 0; FONTSM-DOB (:mod:`uam_control.controllers.fontsm_dob`) adds the
observer's estimate, w_hat = M_x^-1 Phi_hat.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from uam_control import kernels as kn
from uam_control.builtin_controllers import FontsmParams  # noqa: F401 (its parameters)
from uam_control.controllers.base import FrameState, ImpedanceController
from uam_control.fractional import FractionalIntegral
from uam_control.jit import kernel


#: Parameters of the compiled step: the frame, whether the observer's estimate enters (dob),
#: the gains per axis (2,), the D^r options, and the fractional operators of both axes
#: (E, F, B (2, K), wss (2, N), wst (2, L, N), L: uam_control.kernels.frac_step; mu, cap_scale (2,)).
FontsmP = namedtuple("FontsmP", "frame dob k beta eta h phi caputo order mu cap_scale E F B wss wst L")
#: State: the frame's, the operators' (X (2, N, 1)) and per axis [g_0, I_k, I_k-1, I_k-2] (2, 4).
FontsmS = namedtuple("FontsmS", "frame X hist")


@kernel
def fontsm_step(P, S, inp, out):
    """One period of FONTSM(-DOB): frame_begin, the surface and reaching law per axis, frame_end."""
    ev, work = out.ev, out.work
    ok, Xr, Xdr, Xddr = kn.frame_begin(P.frame, S.frame, inp, ev, work)
    if not ok:
        return 1
    X0, X1 = ev[kn.EV_X], ev[kn.EV_X + 1]
    Xd0, Xd1 = ev[kn.EV_XD], ev[kn.EV_XD + 1]
    e = (Xr[0] - X0, Xr[1] - X1)
    a_cmd = work[8:10]
    s = work[10:12]
    w_hat = work[12:14]
    s[0] = s[1] = w_hat[0] = w_hat[1] = 0.0
    k = int(S.frame.flags[kn.FL_TICK])
    if P.dob:
        # Phi_hat arrives in force units (N); w_hat = M_x^-1 Phi_hat = A Phi_hat
        phi_hat = inp.phi_hat
        w_hat[0] = ev[kn.EV_A] * phi_hat[0] + ev[kn.EV_A + 1] * phi_hat[1]
        w_hat[1] = ev[kn.EV_A + 2] * phi_hat[0] + ev[kn.EV_A + 3] * phi_hat[1]
    ed = (Xdr[0] - Xd0, Xdr[1] - Xd1)
    g = work[14:15]
    Ik = work[15:16]
    hist = S.hist
    for i in range(2):
        g[0] = kn.sig_pow(e[i], P.beta[i])
        g0 = hist[i, 0:1]
        if k == 0:
            g0[0] = g[0]
        kn.frac_step(S.X[i], P.E[i], P.F[i], P.B[i], P.wss[i], P.wst[i], P.L, k, g, g0, Ik)
        hist[i, 3] = hist[i, 2]
        hist[i, 2] = hist[i, 1]
        hist[i, 1] = Ik[0]
        D = kn.frac_derivative(hist[i, 1], hist[i, 2], hist[i, 3], hist[i, 0],
                               P.mu[i], P.frame.dt, P.cap_scale[i], k, P.caputo, P.order)
        kf = P.k[i]
        s[i] = ed[i] + kf * Ik[0]                                        # eq. (24)
        a_eq = Xddr[i] + kf * D + w_hat[i]                               # eq. (26) / M_x
        a_sw = P.eta[i] * kn.switching(s[i], P.phi[i]) + P.h[i] * s[i]   # eq. (27) / M_x
        a_cmd[i] = a_eq + a_sw
    kn.frame_end(P.frame, S.frame, inp, ev, a_cmd, s, w_hat, Xr, Xdr, out)
    return 0


class FONTSM(ImpedanceController):
    """Fractional-order nonsingular terminal sliding mode, without observer."""

    name = "fontsm"
    kernel = fontsm_step

    def __init__(self, cfg):
        super().__init__(cfg)
        p = getattr(cfg.controller, self.name)
        self.p = p
        self.r = np.array(p.r)
        self.caputo = p.fractional_derivative == "caputo"
        # one operator per axis: the orders may differ between x and z; the compiled step
        # runs on one state layout for both (the shorter exponential sum padded with zeros)
        self.frac = [FractionalIntegral(1.0 - r, self.dt) for r in self.r]
        K = max(f.n_terms for f in self.frac)
        parts = [f.kernel_arrays(K) for f in self.frac]
        E, F, B, wss, wst = (np.ascontiguousarray(np.stack(a)) for a in zip(*parts))
        self.P = FontsmP(frame=self.frame, dob=self.uses_observer, k=np.array(p.k), beta=np.array(p.beta),
                         eta=np.array(p.eta), h=np.array(p.h), phi=np.array(p.boundary_layer),
                         caputo=self.caputo, order=2 if p.fractional_difference == "bdf2" else 1,
                         mu=np.array([f.order for f in self.frac]),
                         cap_scale=np.array([f.cap_scale for f in self.frac]),
                         E=E, F=F, B=B, wss=wss, wst=wst, L=int(self.frac[0].window_steps))
        self.S = FontsmS(frame=self.frame_state, X=np.zeros((2, wss.shape[1], 1)), hist=np.zeros((2, 4)))
        self.bind()

    def reset_state(self) -> None:
        self.S.X[:] = 0.0
        self.S.hist[:] = 0.0
