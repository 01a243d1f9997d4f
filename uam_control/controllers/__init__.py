"""Impedance controllers: the shared frame (:mod:`.base`), the built-ins (FONTSM-DOB, FONTSM,
PD-LESO, one module each) and :func:`make_controller`, which builds any controller the
registry (:mod:`uam_control.registry`) knows, plugins included."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from uam_control import kernels as kn
from uam_control import registry
from uam_control.controllers.base import (Frame, FrameState, ImpedanceController, Inputs, Outputs,
                                          Reference, _blank_inputs, _copy_record)
from uam_control.params import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from uam_control.config import Config

__all__ = ["Frame", "FrameState", "ImpedanceController", "Inputs", "Outputs", "Reference", "make_controller"]


def make_controller(cfg: "Config", algorithm: str | None = None) -> ImpedanceController:
    """The controller named by ``cfg.controller.algorithm`` (or ``algorithm``)."""
    spec = registry.get(algorithm or cfg.controller.algorithm)
    ctrl = spec.factory(cfg) if registry.is_builtin(spec.name) else _plugin_controller(spec, cfg)
    ctrl.uses_observer = spec.uses_observer
    ctrl.name = spec.name
    return ctrl


#: Plugins whose first step passed :func:`_probe` in this process.
_PROBED: set[str] = set()


def _plugin_controller(spec, cfg) -> ImpedanceController:
    """A plugin's controller, its declaration checked where the registry cannot (it needs a
    configuration): the factory builds an ImpedanceController with a compiled step of the
    signature ``step(P, S, inp, out) -> int``, and the first step (once per process, on copies
    of the state at a regular pose) returns 0 and fills tau (3,) and info with finite values.
    Anything else refuses the plugin (:func:`uam_control.registry.refuse`) with one line."""
    try:
        ctrl = spec.factory(cfg)
        if not isinstance(ctrl, ImpedanceController):
            raise registry.PluginError(f"factory returned a {type(ctrl).__name__}, not an ImpedanceController")
        if ctrl._entry is None:
            raise registry.PluginError("its controller did not call bind() (no compiled step)")
        if spec.name not in _PROBED:
            _probe(ctrl)
            _PROBED.add(spec.name)
        return ctrl
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - a plugin's factory or step can raise anything
        raise registry.PluginError(registry.refuse(spec.name, _reason(exc))) from None


def _reason(exc: Exception) -> str:
    if isinstance(exc, registry.PluginError):
        return str(exc)
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    if type(exc).__module__.startswith("numba"):
        # numba's first line is the pipeline stage; the next one says what is wrong
        lines = [ln for ln in lines if not ln.startswith("Failed in ")] or lines
        what = lines[0] if lines else type(exc).__name__
        return f"its step does not compile as step(P, S, inp, out) -> int: {what[:240]}"
    return f"{type(exc).__name__}: {lines[0][:240] if lines else ''}".rstrip(": ")


def _probe(ctrl: ImpedanceController) -> None:
    out = Outputs(np.full(3, np.nan), np.full(32, np.nan), np.empty(32), np.empty(kn.WORK_SIZE))
    status = ctrl._entry(_copy_record(ctrl.P), _copy_record(ctrl.S), _blank_inputs(), out)
    if status != 0:
        raise registry.PluginError(f"its step returned {status} at a regular pose (0, or 1 only at a singular one)")
    if not np.isfinite(out.tau).all():
        raise registry.PluginError(f"its step left tau (3,) non-finite or unwritten: {out.tau.tolist()}")
    bad = [i for i in range(kn.IN_SIZE) if not np.isfinite(out.info[i])]
    if bad:
        raise registry.PluginError(f"its step left info[{bad[0]}] (IN_* layout, {kn.IN_SIZE} entries) "
                                   "non-finite or unwritten")
