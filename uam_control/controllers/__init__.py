"""Impedance controllers: the shared frame (:mod:`.base`), the built-ins (FONTSM-DOB, FONTSM,
PD-LESO, one module each) and :func:`make_controller`, which builds any controller the
registry (:mod:`uam_control.registry`) knows, plugins included."""
from __future__ import annotations

from typing import TYPE_CHECKING

from uam_control import registry
from uam_control.controllers.base import (Frame, FrameState, ImpedanceController, Inputs, Outputs,
                                          Reference)

if TYPE_CHECKING:  # pragma: no cover
    from uam_control.config import Config

__all__ = ["Frame", "FrameState", "ImpedanceController", "Inputs", "Outputs", "Reference", "make_controller"]


def make_controller(cfg: "Config", algorithm: str | None = None) -> ImpedanceController:
    """The controller named by ``cfg.controller.algorithm`` (or ``algorithm``)."""
    spec = registry.get(algorithm or cfg.controller.algorithm)
    ctrl = spec.factory(cfg)
    ctrl.uses_observer = spec.uses_observer
    ctrl.name = spec.name
    return ctrl
