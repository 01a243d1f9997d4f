"""FONTSM-DOB: FONTSM with the disturbance observer's estimate added to u_eq (eq. 26), the
paper's controller. Same surface and reaching law as :mod:`uam_control.controllers.fontsm`
(parameters of its own, ``controller.fontsm_dob.*``); the observer is ``controller.dob``."""
from __future__ import annotations

from uam_control.controllers.fontsm import FONTSM


class FONTSM_DOB(FONTSM):
    """FONTSM with the disturbance observer estimate added to u_eq (eq. 26)."""

    name = "fontsm_dob"
    uses_observer = True
