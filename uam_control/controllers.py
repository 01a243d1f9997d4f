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
        a = np.asarray(v, dtype=float)
        if a.shape != (n,):
            raise ValueError(f"{name} must have {n} elements, got shape {a.shape}")
        arrs.append(a)
    if not np.isfinite(np.concatenate(arrs)).all():
        for (name, _, _), a in zip(items, arrs):
            if not np.isfinite(a).all():
                raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return arrs


def _sig(x, beta):
    return np.sign(x) * np.abs(x) ** beta


def _switch(s, phi, layer=None):
    """sign(s), or sat(s/phi) inside a boundary layer phi > 0. ``layer``: the result of
    :func:`_switch_layer` for this ``phi``, computed once (the controller's phi is constant)."""
    m, any_m, phi_safe = _switch_layer(phi) if layer is None else layer
    out = np.sign(s)
    if any_m:
        out = np.where(m, np.clip(s / phi_safe, -1.0, 1.0), out)
    return out


def _switch_layer(phi):
    """(mask phi > 0, whether any, phi with 1 where there is no layer) for :func:`_switch`."""
    m = phi > 0
    return m, bool(np.any(m)), np.where(m, phi, 1.0)


class ImpedanceController:
    """Common part: nominal model, impedance filter, redundancy resolution, outputs.

    ``step(q, qd, F_e, ref, phi_hat=None)`` returns the motor torque command (3,) and keeps the
    last internals in ``self.info`` (X_r, u, a_cmd, s, phi_hat ...).
    """

    name = "base"
    uses_observer = False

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
        self.info: dict = {}
        self.k = 0

    def reset(self) -> None:
        self.impedance.reset()
        self.k = 0
        self.info = {}
        self._reset_inner()

    def _reset_inner(self) -> None:  # pragma: no cover - overridden
        pass

    def step(self, q, qd, F_e, ref: Reference, phi_hat=None) -> np.ndarray:
        """One control period. Every input is checked before any state changes: a bad input
        (NaN, Inf, wrong length) raises ValueError and leaves the controller exactly as it was,
        so the caller can hold its last command and go on with the next good sample."""
        items = [("q", q, 3), ("qd", qd, 3), ("F_e", F_e, 2), ("X_d", ref.X_d, 2),
                 ("Xd_d", ref.Xd_d, 2), ("Xdd_d", ref.Xdd_d, 2), ("q_d", ref.q_d, 3)]
        if phi_hat is not None:
            items.append(("phi_hat", phi_hat, 2))
        arrs = _checked(items)
        q, qd, F_e = arrs[:3]
        ref = Reference(*arrs[3:7])
        if phi_hat is not None:
            phi_hat = arrs[7]
        ev = self.model.evaluate(q, qd)
        if not np.all(np.isfinite(ev["Lam"])):
            raise ValueError(f"singular arm configuration q = {q.tolist()}: M_x is not finite")
        J, Lam = ev["J"], ev["Lam"]
        X, Xd = ev["X"], ev["Xd"]
        dX, dXd, dXdd = self.impedance.step(F_e)
        X_r = ref.X_d - dX
        Xd_r = ref.Xd_d - dXd
        Xdd_r = ref.Xdd_d - dXdd
        a_cmd = self._inner(X, Xd, X_r, Xd_r, Xdd_r, ev, phi_hat)
        u = Lam @ a_cmd
        JbarT = Lam @ ev["JMinv"]                       # Jbar^T = M_x J M_c^-1, (2, 3)
        tau0 = self.Kn * (ref.q_d - q) - self.Dn * qd
        tau = J.T @ u + tau0 - J.T @ (JbarT @ tau0)
        self.info.update(X=X, Xd=Xd, X_r=X_r, Xd_r=Xd_r, u=u, a_cmd=a_cmd, tau=tau)
        self._after(q, tau, ev)
        self.k += 1
        return tau

    def _after(self, q, tau, ev) -> None:
        pass

    def _inner(self, X, Xd, X_r, Xd_r, Xdd_r, ev, phi_hat):  # pragma: no cover
        raise NotImplementedError


class FONTSM(ImpedanceController):
    """Fractional-order nonsingular terminal sliding mode, without observer."""

    name = "fontsm"
    section = "fontsm"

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
        self._layer = _switch_layer(self.phi)
        self.caputo = p.fractional_derivative == "caputo"
        # one operator per axis: the orders may differ between x and z
        self.frac = [FractionalIntegral(1.0 - r, self.dt) for r in self.r]
        self._reset_inner()

    def _reset_inner(self) -> None:
        for f in self.frac:
            f.reset()

    def _disturbance(self, ev, phi_hat):
        return np.zeros(2)

    def _inner(self, X, Xd, X_r, Xd_r, Xdd_r, ev, phi_hat):
        e = X_r - X
        ed = Xd_r - Xd
        g = _sig(e, self.beta)
        I = np.empty(2)
        D = np.empty(2)
        for i, f in enumerate(self.frac):
            I[i] = f.step(g[i:i + 1])[0]          # shape (1,): the operator's own shape
            D[i] = f.derivative_caputo()[0] if self.caputo else f.derivative_rl()[0]
        s = ed + self.kf * I                                        # eq. (24)
        w_hat = self._disturbance(ev, phi_hat)
        a_eq = Xdd_r + self.kf * D + w_hat                          # eq. (26) / M_x
        a_sw = self.eta * _switch(s, self.phi, self._layer) + self.h * s         # eq. (27) / M_x
        self.info.update(s=s, e=e, w_hat=w_hat, phi_hat=ev["Lam"] @ w_hat)
        return a_eq + a_sw


class FONTSM_DOB(FONTSM):
    """FONTSM with the disturbance observer estimate added to u_eq (eq. 26)."""

    name = "fontsm_dob"
    section = "fontsm_dob"
    uses_observer = True

    def _disturbance(self, ev, phi_hat):
        if phi_hat is None:
            raise ValueError("FONTSM-DOB needs the observer's estimate phi_hat")
        # Phi_hat arrives in force units (N); the inner loop works in accelerations.
        return np.linalg.solve(ev["Lam"], np.asarray(phi_hat, dtype=float))


class PDLESO(ImpedanceController):
    """PD control on LESO states with disturbance cancellation (bandwidth parametrisation)."""

    name = "pd_leso"

    def __init__(self, cfg: Config):
        super().__init__(cfg)
        p = cfg.controller.pd_leso
        self.wc = np.array(p.omega_c)
        self.leso = LinearESO(p.omega_o, self.dt)
        self._reset_inner()

    def _reset_inner(self) -> None:
        self._a_prev = np.zeros(2)
        self._started = False

    def _inner(self, X, Xd, X_r, Xd_r, Xdd_r, ev, phi_hat):
        if not self._started:
            self.leso.reset(X)
            z = self.leso.z.copy()
            self._started = True
        else:
            z = self.leso.step(X, self._a_prev)
        kp, kd = self.wc ** 2, 2 * self.wc
        a = Xdd_r + kp * (X_r - z[:, 0]) + kd * (Xd_r - z[:, 1]) - z[:, 2]
        w_hat = -z[:, 2]
        self.info.update(s=np.zeros(2), e=X_r - X, w_hat=w_hat, phi_hat=ev["Lam"] @ w_hat)
        return a

    def _after(self, q, tau, ev) -> None:
        sat = self.tau_max * np.tanh(tau / self.tau_max)
        self._a_prev = ev["JMinv"] @ sat


ALGORITHMS = {"fontsm_dob": FONTSM_DOB, "fontsm": FONTSM, "pd_leso": PDLESO}


def make_controller(cfg: Config, algorithm: str | None = None) -> ImpedanceController:
    """The controller named by ``cfg.controller.algorithm`` (or ``algorithm``)."""
    name = algorithm or cfg.controller.algorithm
    try:
        cls = ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"controller.algorithm = {name!r}: must be one of {', '.join(ALGORITHMS)}") from None
    return cls(cfg)
