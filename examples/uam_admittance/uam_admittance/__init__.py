"""uam_admittance: an admittance controller plugin for uam_impedance (docs/controllers.md).

The stack finds it through the entry point ``admittance = "uam_admittance:CONTROLLER"`` of the
group ``uam_impedance.controllers``."""
from uam_admittance.controller import CONTROLLER, Admittance, AdmittanceParams, admittance_step

__all__ = ["CONTROLLER", "Admittance", "AdmittanceParams", "admittance_step"]
