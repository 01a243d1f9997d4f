"""Impedance controllers behind one interface: FONTSM-DOB, FONTSM and PD-LESO.

Every controller runs the same outer loop (the impedance filter, eq. (12)) and differs in the
inner loop that makes the gripper track the impedance-shaped reference X_r. The inner loop
gives a task acceleration command ``a_cmd``; then, for the redundant arm (J is 2x3)::

    u   = M_x a_cmd                                   the paper's Cartesian control (eq. 28)
    tau = J^T u + (I - J^T Jbar^T) tau_0,  Jbar = M_c^-1 J^T M_x    (dynamically consistent)
    tau_0 = K_n (q_ref - q) - D_n qd                  null-space posture task

``u = J^T tau`` in the paper is read as ``tau = J^T u`` (the torque that produces the force
u); the null-space torque does not disturb the task because J M_c^-1 (I - J^T Jbar^T) = 0.

The inner loops, with e = X_r - X and the task model Xdd = a_u - w (see observer.py):

* FONTSM-DOB (eqs. 24-28): s = e' + k D^(r-1) sig(e)^beta,
  a_cmd = Xdd_r + k D^r sig(e)^beta + w_hat + eta sign(s) + h s. The D^(r-1) term is the
  Riemann-Liouville integral of order 1 - r (where Caputo and RL agree); D^r is Caputo by
  default (docs/decisions.md), computed as the backward difference of that same integral
  of sig(e)^beta - sig(e(0))^beta.
* FONTSM: the same with w_hat = 0 (the paper's "FONTSM" baseline, k and gains of its own).
* PD-LESO: a_cmd = Xdd_r + w_c^2 (X_r - z1) + 2 w_c (Xd_r - z2) - z3 with a third-order LESO.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uam_control import kernels as kn
from uam_control.config import Config
from uam_control.fractional import FractionalIntegral
from uam_control.observer import ImpedanceFilter, LinearESO, NominalModel


@dataclass
class Reference:
    """The planner's output at one tick: desired gripper motion and the joint posture."""

    X_d: np.ndarray      # (2,) m
    Xd_d: np.ndarray     # (2,) m/s
    Xdd_d: np.ndarray    # (2,) m/s^2
    q_d: np.ndarray      # (3,) rad, the null-space posture reference


def _checked(items) -> list[np.ndarray]:
    """``items`` = [(name, value, length)]: the values as float arrays, or ValueError naming the
    first one with a wrong length or a non-finite entry (one combined finiteness test: this
    runs at 1 kHz)."""
    arrs = []
    for name, v, n in items:
        # a fresh, writable, contiguous float64 copy: the compiled kernel sees one array type
        # whatever the caller holds (a read-only message buffer would compile another variant)
        a = np.array(v, dtype=float)
        if a.shape != (n,):
            raise ValueError(f"{name} must have {n} elements, got shape {a.shape}")
        arrs.append(a)
    if not np.isfinite(np.concatenate(arrs)).all():
        for (name, _, _), a in zip(items, arrs):
            if not np.isfinite(a).all():
                raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return arrs


class ImpedanceController:
    """Common part: nominal model, impedance filter, redundancy resolution, outputs.

    ``step(q, qd, F_e, ref, phi_hat=None)`` returns the motor torque command (3,) and keeps the
    last internals in ``self.info`` (X_r, u, a_cmd, s, phi_hat ...). The control law is the
    compiled :func:`uam_control.kernels.controller_step`; this class validates the inputs,
    builds the parameter arrays once and holds the state arrays (:meth:`kernel_args`).
    """

    name = "base"
    uses_observer = False
    ALG = -1

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.dt = cfg.simulation.dt
        self.model = NominalModel(cfg.arm, cfg.transmission.motor_inertia)
        imp = cfg.impedance
        self.impedance = ImpedanceFilter(imp.mass, imp.damping, imp.stiffness, self.dt)
        ns = cfg.controller.nullspace
        self.Kn = np.array(ns.stiffness)
        self.Dn = np.array(ns.damping)
        self.tau_max = np.array(cfg.transmission.torque_limit)
        cp = np.zeros(kn.CP_SIZE)
        cp[kn.CP_KN:kn.CP_KN + 3] = self.Kn
        cp[kn.CP_DN:kn.CP_DN + 3] = self.Dn
        cp[kn.CP_TAUMAX:kn.CP_TAUMAX + 3] = self.tau_max
        cp[kn.CP_DT] = self.dt
        cp[kn.CP_IMP_M:kn.CP_IMP_M + 2] = self.impedance.m
        cp[kn.CP_IMP_B:kn.CP_IMP_B + 2] = self.impedance.b
        cp[kn.CP_IMP_K:kn.CP_IMP_K + 2] = self.impedance.k
        cp[kn.CP_DORDER] = 1
        self.cp = cp
        self.cs = np.zeros(kn.CS_SIZE)
        # arrays of the inner loops a controller does not have keep their shapes (one
        # compiled kernel for all three)
        self.fr = dict(E=np.zeros((2, 1)), F=np.zeros((2, 1)), B=np.zeros((2, 1)), wss=np.zeros((2, 3)),
                       wst=np.zeros((2, 1, 3)), L=1, X=np.zeros((2, 3, 1)), hist=np.zeros((2, 4)))
        self.leso_arrays = (np.zeros((2, 3, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)))
        self.leso_z = np.zeros((2, 3))
        self.leso_y = np.zeros(2)
        self._ev = np.empty(32)
        self._work = np.empty(kn.WORK_SIZE)
        self._info = np.zeros(32)
        self._tau = np.empty(3)
        self._nophi = np.zeros(2)

    def _prime(self) -> None:
        """One step on scratch copies of the state: numba loads (or compiles) the control law
        now, at start-up, not in the first tick of a run. Called by each controller's
        constructor once its arrays are built."""
        args = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in self.kernel_args())
        q = np.array([0.0, 0.9, 0.9])
        z2, z3 = np.zeros(2), np.zeros(3)
        kn.controller_step(self.ALG, *args, q, z3, z2, z2, z2, z2, q, z2, np.empty(32), np.empty(kn.WORK_SIZE),
                           np.empty(32), np.empty(3))

    @property
    def k(self) -> int:
        """Ticks computed since the last reset."""
        return int(self.cs[kn.CS_K])

    def reset(self) -> None:
        self.impedance.reset()
        self.cs[:] = 0.0
        self.fr["X"][:] = 0.0
        self.fr["hist"][:] = 0.0
        self.leso_z[:] = 0.0
        self.leso_y[:] = 0.0
        self._info[:] = 0.0

    def kernel_args(self) -> tuple:
        """Parameters and state in the order of :func:`uam_control.kernels.controller_step`
        (after ``alg``, up to the inputs). The state arrays are this controller's own: a
        kernel call with them advances this controller."""
        fr, imp = self.fr, self.impedance
        return (self.model.vector, self.cp, imp.Ad, imp.Bd, fr["E"], fr["F"], fr["B"], fr["wss"],
                fr["wst"], fr["L"], *self.leso_arrays,
                self.cs, imp.state, imp.F_prev, fr["X"], fr["hist"], self.leso_z, self.leso_y)

    def state_snapshot(self) -> list[np.ndarray]:
        """Copies of every array that evolves inside the controller (for tests)."""
        imp = self.impedance
        return [a.copy() for a in (self.cs, imp.state, imp.F_prev, self.fr["X"],
                                   self.fr["hist"], self.leso_z, self.leso_y)]

    def step(self, q, qd, F_e, ref: Reference, phi_hat=None) -> np.ndarray:
        """One control period. Every input is checked before any state changes: a bad input
        (NaN, Inf, wrong length) raises ValueError and leaves the controller exactly as it was,
        so the caller can hold its last command and go on with the next good sample."""
        items = [("q", q, 3), ("qd", qd, 3), ("F_e", F_e, 2), ("X_d", ref.X_d, 2),
                 ("Xd_d", ref.Xd_d, 2), ("Xdd_d", ref.Xdd_d, 2), ("q_d", ref.q_d, 3)]
        if phi_hat is not None:
            items.append(("phi_hat", phi_hat, 2))
        elif self.uses_observer:
            raise ValueError(f"{self.name}: needs the observer's estimate phi_hat")
        arrs = _checked(items)
        phi = arrs[7] if phi_hat is not None else self._nophi
        status = kn.controller_step(self.ALG, *self.kernel_args(), *arrs[:7], phi, self._ev, self._work,
                                    self._info, self._tau)
        if status != 0:
            raise ValueError(f"singular arm configuration q = {arrs[0].tolist()}: M_x is not finite")
        return self._tau.copy()

    @property
    def info(self) -> dict:
        """The internals of the last step: X, Xd, X_r, Xd_r, u, a_cmd, s, e, w_hat, phi_hat (2,),
        tau (3,)."""
        i = self._info
        if self.k == 0:
            return {}
        names = (("X", kn.IN_X, 2), ("Xd", kn.IN_XD, 2), ("X_r", kn.IN_XR, 2), ("Xd_r", kn.IN_XDR, 2),
                 ("u", kn.IN_U, 2), ("a_cmd", kn.IN_ACMD, 2), ("tau", kn.IN_TAU, 3), ("s", kn.IN_S, 2),
                 ("e", kn.IN_E, 2), ("w_hat", kn.IN_WHAT, 2), ("phi_hat", kn.IN_PHIHAT, 2))
        return {n: i[o:o + m].copy() for n, o, m in names}


class FONTSM(ImpedanceController):
    """Fractional-order nonsingular terminal sliding mode, without observer."""

    name = "fontsm"
    section = "fontsm"
    ALG = kn.ALG_FONTSM

    def __init__(self, cfg: Config):
        super().__init__(cfg)
        p = getattr(cfg.controller, self.section)
        self.p = p
        self.kf = np.array(p.k)
        self.r = np.array(p.r)
        self.beta = np.array(p.beta)
        self.eta = np.array(p.eta)
        self.h = np.array(p.h)
        self.phi = np.array(p.boundary_layer)
        self.caputo = p.fractional_derivative == "caputo"
        # one operator per axis: the orders may differ between x and z; the compiled step
        # runs on one state layout for both (the shorter exponential sum padded with zeros)
        self.frac = [FractionalIntegral(1.0 - r, self.dt) for r in self.r]
        K = max(f.n_terms for f in self.frac)
        parts = [f.kernel_arrays(K) for f in self.frac]
        E, F, B, wss, wst = (np.ascontiguousarray(np.stack(a)) for a in zip(*parts))
        L = self.frac[0].window_steps
        self.fr = dict(E=E, F=F, B=B, wss=wss, wst=wst, L=L, X=np.zeros((2, wss.shape[1], 1)),
                       hist=np.zeros((2, 4)))
        cp = self.cp
        cp[kn.CP_K:kn.CP_K + 2] = self.kf
        cp[kn.CP_BETA:kn.CP_BETA + 2] = self.beta
        cp[kn.CP_ETA:kn.CP_ETA + 2] = self.eta
        cp[kn.CP_H:kn.CP_H + 2] = self.h
        cp[kn.CP_PHI:kn.CP_PHI + 2] = self.phi
        cp[kn.CP_CAPUTO] = 1.0 if self.caputo else 0.0
        cp[kn.CP_DORDER] = 2 if p.fractional_difference == "bdf2" else 1
        self._prime()
        cp[kn.CP_MU:kn.CP_MU + 2] = [f.order for f in self.frac]
        cp[kn.CP_CAPSCALE:kn.CP_CAPSCALE + 2] = [f._cap_scale for f in self.frac]


class FONTSM_DOB(FONTSM):
    """FONTSM with the disturbance observer estimate added to u_eq (eq. 26)."""

    name = "fontsm_dob"
    section = "fontsm_dob"
    uses_observer = True
    ALG = kn.ALG_FONTSM_DOB


class PDLESO(ImpedanceController):
    """PD control on LESO states with disturbance cancellation (bandwidth parametrisation)."""

    name = "pd_leso"
    ALG = kn.ALG_PD_LESO

    def __init__(self, cfg: Config):
        super().__init__(cfg)
        p = cfg.controller.pd_leso
        self.wc = np.array(p.omega_c)
        self.leso = LinearESO(p.omega_o, self.dt)
        self.leso_arrays = (self.leso.Phi, self.leso.G_a, self.leso.G_y0, self.leso.G_dy)
        # the controller's LESO state is the LinearESO's own
        self.leso_z = self.leso.z
        self.leso_y = self.leso._y_prev
        self.cp[kn.CP_WC:kn.CP_WC + 2] = self.wc
        self._prime()


ALGORITHMS = {"fontsm_dob": FONTSM_DOB, "fontsm": FONTSM, "pd_leso": PDLESO}


def make_controller(cfg: Config, algorithm: str | None = None) -> ImpedanceController:
    """The controller named by ``cfg.controller.algorithm`` (or ``algorithm``)."""
    name = algorithm or cfg.controller.algorithm
    try:
        cls = ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"controller.algorithm = {name!r}: must be one of {', '.join(ALGORITHMS)}") from None
    return cls(cfg)
