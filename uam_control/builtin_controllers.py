"""The built-in controllers' declarations, apart from their compiled kernels.

What the registry (:mod:`uam_control.registry`) and the configuration need of a built-in: its
name, label, parameters (the frozen dataclasses below), tuning space, colour and its factory,
named as ``"module:Class"`` and imported when the first controller is built. Reading the
registry therefore imports no numba and no kernel: a node declares its parameters and creates
its topics first, and loads its kernels while DDS discovery runs (docs/decisions.md, section
36). Each controller's law and compiled step are in its own module of
:mod:`uam_control.controllers`, which takes its parameter class from here.
"""
from __future__ import annotations

from dataclasses import dataclass

from uam_control.params import param
from uam_control.registry import ControllerSpec


@dataclass(frozen=True)
class FontsmParams:
    """Surface eq. (24) s = e' + k D^(r-1) sig(e)^beta, reaching law eq. (27)."""

    k: tuple = param("1/s^(1+r) m^(1-beta)", "k, fractional term gain [x, z]", check="pos", length=2)
    r: tuple = param("1", "r (gamma in Table 2), fractional order, 0 < r < 1", check="unit_open", length=2)
    beta: tuple = param("1", "beta, sig exponent, 0 < beta < 1", check="unit_open", length=2)
    eta: tuple = param("m/s^2", "eta, switching gain of the reaching law", check="nonneg", length=2)
    h: tuple = param("1/s", "h, proportional gain of the reaching law", check="nonneg", length=2)
    boundary_layer: tuple = param("m/s", "phi: sign(s) is replaced by sat(s/phi); 0 = pure sign",
                                  check="nonneg", length=2)
    fractional_derivative: str = param("", "D^r in u_eq", choices=("caputo", "riemann_liouville"))
    fractional_difference: str = param("", "D^r at t_k from the integral: bdf2 (second order at t_k) or "
                                       "backward (first order; exact at t_k - dt/2)", choices=("bdf2", "backward"))


@dataclass(frozen=True)
class LesoParams:
    """PD-LESO in the bandwidth form (Gao): observer omega_o, controller omega_c."""

    omega_o: tuple = param("rad/s", "observer bandwidth [x, z]", check="pos", length=2)
    omega_c: tuple = param("rad/s", "controller bandwidth [x, z]", check="pos", length=2)


@dataclass(frozen=True)
class ComputedTorqueParams:
    """The PD of the inner loop as a second-order error dynamics per axis."""

    omega: tuple = param("rad/s", "omega, natural frequency of the error dynamics [x, z]", check="pos", length=2)
    zeta: tuple = param("1", "zeta, damping ratio of the error dynamics [x, z]", check="pos", length=2)


@dataclass(frozen=True)
class SuperTwistingParams:
    """Surface s = e' + lambda e; the super-twisting gains."""

    lam: tuple = param("1/s", "lambda, slope of the sliding surface [x, z]", check="pos", length=2)
    k1: tuple = param("m^(1/2)/s^(3/2)", "k_1, gain of |s|^(1/2) sign(s)", check="pos", length=2)
    k2: tuple = param("m/s^3", "k_2, gain of the integrated sign(s)", check="pos", length=2)


#: The search spaces of the fair tuning (log-uniform; x and z equal).
FONTSM_TUNING = {"k": (3.0, 300.0), "eta": (0.3, 30.0), "h": (10.0, 1000.0)}
#: Computed torque: the bandwidth only, with zeta at 1 (critical damping), the parametrisation
#: of PD-LESO's controller (K_p = w_c^2, K_d = 2 w_c). With zeta free, a tracking-error
#: objective drives it to the edge of any range (0.33 of [0.3, 3], 0.12 of [0.1, 3]): a lightly
#: damped loop, which the benchmark should not call the baseline.
COMPUTED_TORQUE_TUNING = {"omega": (5.0, 1000.0)}
#: Super-twisting: lambda reaches 3000 1/s; with [3, 300] the optimum sat at the edge (239).
SUPER_TWISTING_TUNING = {"lam": (3.0, 3000.0), "k1": (1.0, 300.0), "k2": (10.0, 30000.0)}
#: The observer's gain, searched with the controllers that use it.
DOB_TUNING = {"controller.dob.gain": (20.0, 600.0)}


def _own(section: str, space: dict) -> dict:
    return {f"controller.{section}.{k}": v for k, v in space.items()}


_C = "uam_control.controllers."

#: In the order of every table and legend.
CONTROLLERS = (
    ControllerSpec(
        name="fontsm_dob", label="FONTSM-DOB", params=FontsmParams, factory=_C + "fontsm_dob:FONTSM_DOB",
        uses_observer=True, color="#d62728", tuning={**_own("fontsm_dob", FONTSM_TUNING), **DOB_TUNING},
        summary="FONTSM with the nonlinear disturbance observer (the paper's controller)"),
    ControllerSpec(
        name="fontsm", label="FONTSM", params=FontsmParams, factory=_C + "fontsm:FONTSM", color="#2ca02c",
        tuning=_own("fontsm", FONTSM_TUNING),
        summary="fractional-order nonsingular terminal sliding mode, no observer (the paper's baseline)"),
    ControllerSpec(
        name="pd_leso", label="PD-LESO", params=LesoParams, factory=_C + "pd_leso:PDLESO", color="#1f77b4",
        tuning={"controller.pd_leso.omega_c": (10.0, 800.0), "controller.pd_leso.omega_o": (30.0, 3000.0)},
        summary="PD on a linear extended state observer with disturbance cancellation (the paper's baseline)"),
    ControllerSpec(
        name="computed_torque", label="CT", params=ComputedTorqueParams,
        factory=_C + "computed_torque:ComputedTorque", color="#ff7f0e",
        tuning=_own("computed_torque", COMPUTED_TORQUE_TUNING),
        summary="computed-torque impedance: inverse dynamics on the nominal model and a PD (a benchmark baseline)"),
    ControllerSpec(
        name="computed_torque_dob", label="CT-DOB", params=ComputedTorqueParams,
        factory=_C + "computed_torque:ComputedTorqueDOB", uses_observer=True, color="#ad494a",
        tuning={**_own("computed_torque_dob", COMPUTED_TORQUE_TUNING), **DOB_TUNING},
        summary="computed-torque impedance with the disturbance observer's estimate (a benchmark baseline)"),
    ControllerSpec(
        name="super_twisting", label="STA", params=SuperTwistingParams,
        factory=_C + "super_twisting:SuperTwisting", color="#7b4173",
        tuning=_own("super_twisting", SUPER_TWISTING_TUNING),
        summary="super-twisting (second-order) sliding mode, no observer (a benchmark baseline)"),
)
