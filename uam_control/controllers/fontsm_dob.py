"""FONTSM-DOB: FONTSM with the disturbance observer's estimate added to u_eq (eq. 26), the
paper's controller. Same surface and reaching law as :mod:`uam_control.controllers.fontsm`
(parameters of its own, ``controller.fontsm_dob.*``); the observer is ``controller.dob``."""
from __future__ import annotations

from uam_control.controllers.fontsm import TUNING, FONTSM, FontsmParams
from uam_control.registry import ControllerSpec


class FONTSM_DOB(FONTSM):
    """FONTSM with the disturbance observer estimate added to u_eq (eq. 26)."""

    name = "fontsm_dob"
    uses_observer = True


CONTROLLERS = (ControllerSpec(
    name="fontsm_dob", label="FONTSM-DOB", params=FontsmParams, factory=FONTSM_DOB, uses_observer=True,
    color="#d62728",
    tuning={**{f"controller.fontsm_dob.{k}": v for k, v in TUNING.items()}, "controller.dob.gain": (20.0, 600.0)},
    summary="FONTSM with the nonlinear disturbance observer (the paper's controller)"),)
