"""What every impedance controller shares, built-in or plugin: the named records that cross into
compiled code, the impedance frame (nominal model, outer loop, redundancy resolution) and the
Python class that validates inputs and calls the compiled step.

Every controller runs the same outer loop (the impedance filter, eq. (12)) and differs in the
inner loop that makes the gripper track the impedance-shaped reference X_r. The inner loop
gives a task acceleration command ``a_cmd``; then, for the redundant arm (J is 2x3)::

    u   = M_x a_cmd                                   the paper's Cartesian control (eq. 28)
    tau = J^T u + (I - J^T Jbar^T) tau_0,  Jbar = M_c^-1 J^T M_x    (dynamically consistent)
    tau_0 = K_n (q_ref - q) - D_n qd                  null-space posture task

``u = J^T tau`` in the paper is read as ``tau = J^T u`` (the torque that produces the force
u); the null-space torque does not disturb the task because J M_c^-1 (I - J^T Jbar^T) = 0.
:func:`uam_control.kernels.frame_begin` and :func:`~uam_control.kernels.frame_end` are those
two halves; a controller's compiled step calls them around its inner loop. A controller that
is no impedance law (the admittance plugin of examples/) still fills ``out.tau`` and
``out.info`` in the same layout.

The compiled step of a controller is ``step(P, S, inp, out) -> int`` (0, or 1 at a singular
configuration, having changed nothing), a numba function over four named records:

* ``P`` its parameters and ``S`` its state: namedtuples of the controller's own (their field
  types fix the compiled variant; arrays in ``S`` are updated in place);
* ``inp`` an :data:`Inputs`: the measurements, the reference of the tick and the observer's
  estimate;
* ``out`` an :data:`Outputs`: the torque, the info record and scratch.
"""
from __future__ import annotations

import inspect
from collections import namedtuple
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import typeof, types
from numba.core.dispatcher import Dispatcher
from numba.core.types import CompileResultWAP

from uam_control import kernels as kn
from uam_control.observer import ImpedanceFilter, NominalModel

if TYPE_CHECKING:  # pragma: no cover
    from uam_control.config import Config

#: The measurements and the reference of one tick, all float64 arrays: q, qd (3,), F_e (2,),
#: X_d, Xd_d, Xdd_d (2,), q_d (3,), phi_hat (2,; zeros for a controller without observer).
Inputs = namedtuple("Inputs", "q qd F_e X_d Xd_d Xdd_d q_d phi_hat")
#: What a step writes: tau (3,) the motor torque command; info (IN_SIZE,) its internals
#: (uam_control.kernels IN_* layout); ev (EV_SIZE,) and work (WORK_SIZE,) scratch.
Outputs = namedtuple("Outputs", "tau info ev work")
#: The impedance frame's parameters: the nominal arm vector, the impedance filter's
#: discretisation (Ad (2, 2, 2), Bd (2, 2)) and M_x, B_x, K_x (2,), the null-space gains
#: K_n, D_n (3,), the torque limits (3,) and the period dt (s).
Frame = namedtuple("Frame", "arm Ad Bd m b k kn dn tau_max dt")
#: The frame's state: the filter's [dX, dX'] per axis (2, 2), the force of the last tick (2,),
#: flags (FL_SIZE,: ticks computed, started).
FrameState = namedtuple("FrameState", "filt F_prev flags")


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


def _copy_record(rec):
    """A deep copy of a namedtuple record (arrays copied, nested records too)."""
    vals = []
    for v in rec:
        if isinstance(v, np.ndarray):
            vals.append(v.copy())
        elif isinstance(v, tuple) and hasattr(v, "_fields"):
            vals.append(_copy_record(v))
        else:
            vals.append(v)
    return type(rec)(*vals)


def type_key(v) -> object:
    """What numba's ``typeof(v)`` depends on, as a hashable key, at a fraction of its cost
    (numba types a tuple of records field by field in Python: about 0.25 ms for a
    controller's records, paid at every run's set-up): the class of a tuple and the keys of
    its fields; an array's dtype, dimensions, layout, writability and alignment; a float's,
    a bool's or an int64's type. Equal keys give equal numba types. Anything else (a numba
    typed container, an object of a plugin's) raises :class:`KeyError`: type it with typeof.
    """
    if isinstance(v, np.ndarray):
        f = v.flags
        return (v.dtype.str, v.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    if isinstance(v, tuple):
        return (type(v), tuple(type_key(e) for e in v))
    t = type(v)
    if t is float or t is bool or t in _NP_SCALARS or (t is int and -2**63 <= v < 2**63):
        return t
    raise KeyError(t)


_NP_SCALARS = (np.float64, np.float32, np.int64, np.int32, np.bool_)


_TYPES: dict = {}


def cached_typeof(v):
    """``numba.typeof(v)``, kept by :func:`type_key` (records are typed once per process)."""
    try:
        key = type_key(v)
    except KeyError:
        return typeof(v)
    t = _TYPES.get(key)
    if t is None:
        t = _TYPES[key] = typeof(v)
    return t


def step_signature(P, S):
    """numba signature ``int(P, S, Inputs, Outputs)`` of a step over these records."""
    return types.intp(cached_typeof(P), cached_typeof(S), INPUTS_TYPE, OUTPUTS_TYPE)


def _blank_inputs() -> tuple:
    z2, z3 = np.zeros(2), np.zeros(3)
    return Inputs(np.array([0.0, 0.9, 0.9]), z3.copy(), z2.copy(), z2.copy(), z2.copy(), z2.copy(),
                  np.array([0.0, 0.9, 0.9]), z2.copy())


def new_outputs() -> tuple:
    return Outputs(np.empty(3), np.zeros(32), np.empty(32), np.empty(kn.WORK_SIZE))


INPUTS_TYPE = typeof(_blank_inputs())
OUTPUTS_TYPE = typeof(new_outputs())


class ImpedanceController:
    """A controller of the stack: the impedance frame and one compiled ``kernel``.

    A subclass sets ``kernel`` (its compiled step, class attribute), builds its parameter and
    state records in ``__init__`` (``self.P``, ``self.S``; use :attr:`frame` and
    :attr:`frame_state` in them) and calls :meth:`bind`. ``step(q, qd, F_e, ref, phi_hat)``
    returns the motor torque command (3,) and keeps the last internals in :attr:`info`.
    :meth:`reset` zeroes the state (override :meth:`reset_state` for state of your own).
    """

    name = "base"
    uses_observer = False
    kernel = None

    def __init__(self, cfg: "Config"):
        self.cfg = cfg
        self.dt = cfg.simulation.dt
        self.model = NominalModel(cfg.arm, cfg.transmission.motor_inertia)
        imp = cfg.impedance
        self.impedance = ImpedanceFilter(imp.mass, imp.damping, imp.stiffness, self.dt)
        ns = cfg.controller.nullspace
        self.Kn = np.array(ns.stiffness)
        self.Dn = np.array(ns.damping)
        self.tau_max = np.array(cfg.transmission.torque_limit)
        f = self.impedance
        self.frame = Frame(arm=self.model.vector, Ad=f.Ad, Bd=f.Bd, m=f.m.copy(), b=f.b.copy(), k=f.k.copy(),
                           kn=self.Kn, dn=self.Dn, tau_max=self.tau_max, dt=float(self.dt))
        self.frame_state = FrameState(filt=f.state, F_prev=f.F_prev, flags=np.zeros(kn.FL_SIZE))
        self.out = new_outputs()
        self._nophi = np.zeros(2)
        self.P = self.S = None
        self._entry = None

    # ------------------------------------------------------------------ compiled step
    def bind(self) -> None:
        """Compile (or load from numba's cache) ``kernel`` for this controller's records and run
        it once on copies of the state, so that the first tick of a run pays nothing."""
        # the class attribute as it is: a numba dispatcher is a descriptor, and ``self.kernel``
        # would be a new bound method at every access; kept on the instance from here on
        kern = inspect.getattr_static(type(self), "kernel", None)
        if not isinstance(kern, Dispatcher):
            raise TypeError(f"{type(self).__name__}.kernel must be a numba-compiled step function "
                            f"(numba.njit), got {kern!r}")
        self.kernel = kern
        self.signature = step_signature(self.P, self.S)
        self._entry = self.kernel.compile(self.signature)
        #: the step as a first-class function (numba's wrapper address protocol, its address
        #: looked up once): what the compiled loops take, at no conversion cost per call
        self.step_fn = CompileResultWAP(self.kernel.overloads[self.signature.args])
        self._entry(_copy_record(self.P), _copy_record(self.S), _blank_inputs(), new_outputs())

    @property
    def k(self) -> int:
        """Ticks computed since the last reset."""
        return int(self.frame_state.flags[kn.FL_TICK])

    def reset(self) -> None:
        self.impedance.reset()
        self.frame_state.flags[:] = 0.0
        self.out.info[:] = 0.0
        self.reset_state()

    def reset_state(self) -> None:
        """Zero the controller's own state (the frame's is done by :meth:`reset`)."""

    def state_snapshot(self) -> list[np.ndarray]:
        """Copies of every array that evolves inside the controller (for tests)."""
        arrs = []

        def walk(rec):
            for v in rec:
                if isinstance(v, np.ndarray):
                    arrs.append(v.copy())
                elif isinstance(v, tuple) and hasattr(v, "_fields"):
                    walk(v)
        walk(self.S)
        return arrs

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
        status = self._entry(self.P, self.S, Inputs(*arrs[:7], phi), self.out)
        if status != 0:
            raise ValueError(f"singular arm configuration q = {arrs[0].tolist()}: M_x is not finite")
        return self.out.tau.copy()

    @property
    def info(self) -> dict:
        """The internals of the last step: X, Xd, X_r, Xd_r, u, a_cmd, s, e, w_hat, phi_hat (2,),
        tau (3,)."""
        i = self.out.info
        if self.k == 0:
            return {}
        names = (("X", kn.IN_X, 2), ("Xd", kn.IN_XD, 2), ("X_r", kn.IN_XR, 2), ("Xd_r", kn.IN_XDR, 2),
                 ("u", kn.IN_U, 2), ("a_cmd", kn.IN_ACMD, 2), ("tau", kn.IN_TAU, 3), ("s", kn.IN_S, 2),
                 ("e", kn.IN_E, 2), ("w_hat", kn.IN_WHAT, 2), ("phi_hat", kn.IN_PHIHAT, 2))
        return {n: i[o:o + m].copy() for n, o, m in names}
