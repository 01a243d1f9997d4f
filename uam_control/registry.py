"""The controllers the stack knows: the three built-ins and every installed plugin.

A controller is one module that declares a :class:`ControllerSpec`: its name and label, its
parameters (a frozen dataclass of :func:`uam_control.params.param` fields, each with unit and
range), whether it needs the disturbance observer, its tuning space and its factory (a
:class:`uam_control.controllers.ImpedanceController` subclass whose per-tick step is a compiled
kernel, or its ``"module:attr"`` name, imported when the first controller is built). The
built-ins are declared in :data:`BUILTINS` (:mod:`uam_control.builtin_controllers`, which
imports none of their kernels); anything else enters through the entry-point group
``uam_impedance.controllers`` of an installed distribution::

    [project.entry-points."uam_impedance.controllers"]
    admittance = "uam_admittance:CONTROLLER"

Everything that names controllers (the config and its validation, ``make_controller``, the
closed loop, the nodes, the launcher, metrics, plots and their colours, the study and its
tuning) reads this registry. A plugin whose declaration is wrong is refused with one line
naming it and the problem (:func:`refused`, and a warning once per process); the built-ins
and the other plugins keep working.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import math
import re
import sys
import warnings
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from typing import Any, Callable, Mapping

from uam_control.params import Range, resolve_check

#: The entry-point group a plugin registers its ControllerSpec under.
ENTRY_POINT_GROUP = "uam_impedance.controllers"
#: The modules declaring the built-in controllers (their CONTROLLERS, in the order of every
#: table and legend). Reading them imports no kernel: their factories are named, not imported.
BUILTINS = ("uam_control.builtin_controllers",)
#: Config sections that are not a controller's own (a plugin may not take these names).
RESERVED = ("algorithm", "dob", "nullspace")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
#: Colours given to plugins that declare none (matplotlib's tab10 after the built-ins').
_SPARE_COLORS = ("#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")


class PluginError(ValueError):
    """A controller declaration the stack cannot use."""


@dataclass(frozen=True)
class ControllerSpec:
    """All the stack needs to know of one controller.

    Parameters
    ----------
    name : str
        ``controller.algorithm`` value and config section (``controller.<name>.*``):
        lower case, digits and ``_``.
    label : str
        In figures, tables and the report (``"FONTSM-DOB"``).
    params : type
        A frozen dataclass whose fields are made with :func:`uam_control.params.param`, each
        with a range (``check``) or ``choices``; a plugin's fields carry their defaults too.
    factory : callable(Config) -> ImpedanceController, or str
        Builds the controller for one run. A ``"module:attr"`` string names it instead; it is
        imported at the first call (a :class:`NamedFactory`), so that reading the registry
        does not load the controller's kernels.
    uses_observer : bool
        Needs the disturbance observer's estimate (``controller.dob``) each tick.
    tuning : mapping
        The gain search space: dotted config key -> (low, high), searched log-uniformly by the
        study's fair tuning (``controller.<name>.<field>`` or a shared one such as
        ``controller.dob.gain``); a key whose field is an array sets every element.
    color : str
        One matplotlib colour for this controller in every figure; empty: a spare one.
    section : str
        The config section of its parameters, if not ``name`` (two controllers may share a
        parameter class, never a section).
    summary : str
        One line for ``--help`` and docs.
    """

    name: str
    label: str
    params: type
    factory: Callable[..., Any]
    uses_observer: bool = False
    tuning: Mapping[str, tuple] = field(default_factory=dict)
    color: str = ""
    section: str = ""
    summary: str = ""

    def __post_init__(self):
        if isinstance(self.factory, str):
            object.__setattr__(self, "factory", NamedFactory(self.factory))

    @property
    def config_section(self) -> str:
        return self.section or self.name

    def defaults(self) -> dict[str, Any]:
        """The parameters' declared defaults ({} for a built-in: they live in config/uam.yaml)."""
        out = {}
        for f in fields(self.params):
            if f.default is not MISSING:
                out[f.name] = list(f.default) if isinstance(f.default, tuple) else f.default
        return out


_TARGET = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


class NamedFactory:
    """A factory given as ``"module:attr"``: imported at its first call, then called."""

    __slots__ = ("target", "_resolved")

    def __init__(self, target: str):
        self.target = target
        self._resolved = None

    def resolve(self) -> Callable[..., Any]:
        if self._resolved is None:
            mod, _, attr = self.target.partition(":")
            obj = getattr(importlib.import_module(mod), attr)
            if not callable(obj):
                raise PluginError(f"factory {self.target!r} is a {type(obj).__name__}, not callable")
            self._resolved = obj
        return self._resolved

    def __call__(self, *args, **kwargs):
        return self.resolve()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"NamedFactory({self.target!r})"


def _check_spec(spec: Any, where: str, builtin: bool, taken: Mapping[str, str]) -> ControllerSpec:
    """``spec`` as a ControllerSpec, or PluginError with the first problem in one line."""
    if not isinstance(spec, ControllerSpec):
        raise PluginError(f"is a {type(spec).__name__}, not a uam_control.registry.ControllerSpec")
    if not isinstance(spec.name, str) or not _NAME.match(spec.name):
        raise PluginError(f"name {spec.name!r} must be lower case letters, digits and _ (a config section)")
    for n in (spec.name, spec.config_section):
        if n in RESERVED:
            raise PluginError(f"name {n!r} is reserved (controller.{n} is not a controller's section)")
        if n in taken:
            raise PluginError(f"name {n!r} clashes with {taken[n]}")
    if not isinstance(spec.label, str) or not spec.label.strip():
        raise PluginError("label must be a non-empty string")
    if isinstance(spec.factory, NamedFactory):
        if not _TARGET.match(spec.factory.target):
            raise PluginError(f"factory {spec.factory.target!r} must be 'module:attr' (a dotted module, "
                              "a name in it)")
    elif not callable(spec.factory):
        raise PluginError(f"factory {spec.factory!r} is not callable")
    if not (isinstance(spec.params, type) and is_dataclass(spec.params)
            and getattr(spec.params, "__dataclass_params__").frozen):
        raise PluginError("params must be a frozen dataclass of uam_control.params.param fields")
    for f in fields(spec.params):
        md = f.metadata
        if "unit" not in md or "desc" not in md:
            raise PluginError(f"parameter {f.name!r} is not declared with uam_control.params.param "
                              "(unit, description, range)")
        if md.get("choices") is None and md.get("check") is None:
            raise PluginError(f"parameter {f.name!r} has no range: give param(..., check=Range(lo, hi)) "
                              "or choices")
        if md.get("check") is not None:
            try:
                rng = resolve_check(md["check"])
            except KeyError:
                raise PluginError(f"parameter {f.name!r}: unknown check {md['check']!r}") from None
            if not builtin:
                _check_default(f, rng)
        elif not builtin and f.default not in md["choices"]:
            raise PluginError(f"parameter {f.name!r}: default {f.default!r} is not one of {md['choices']}")
    for key, bounds in dict(spec.tuning).items():
        try:
            lo, hi = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise PluginError(f"tuning {key!r}: bounds must be (low, high), got {bounds!r}") from None
        if not (0 < lo < hi and math.isfinite(hi)):
            raise PluginError(f"tuning {key!r}: bounds must satisfy 0 < low < high (log-uniform), got {bounds!r}")
        own = f"controller.{spec.config_section}."
        if not builtin and not (key.startswith(own) or key == "controller.dob.gain"):
            raise PluginError(f"tuning {key!r}: a plugin tunes its own parameters ({own}*) or controller.dob.gain")
    return spec


def _check_default(f, rng: Range) -> None:
    if f.default is MISSING:
        raise PluginError(f"parameter {f.name!r} has no default (a plugin's defaults are its own)")
    vals = f.default if isinstance(f.default, tuple) else (f.default,)
    if f.metadata.get("length") is not None and len(vals) != f.metadata["length"]:
        raise PluginError(f"parameter {f.name!r}: default {f.default!r} must have {f.metadata['length']} elements")
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not rng(v):
            raise PluginError(f"parameter {f.name!r}: default {f.default!r} is outside its range ({rng.text})")


class _Registry:
    def __init__(self):
        self.specs: dict[str, ControllerSpec] | None = None
        self.refused: dict[str, str] = {}
        self.builtin: list[str] = []
        self.where: dict[str, str] = {}

    def load(self) -> dict[str, ControllerSpec]:
        if self.specs is not None:
            return self.specs
        specs: dict[str, ControllerSpec] = {}
        taken: dict[str, str] = {}
        for mod in BUILTINS:
            for spec in importlib.import_module(mod).CONTROLLERS:
                _check_spec(spec, mod, True, taken)
                specs[spec.name] = spec
                self.builtin.append(spec.name)
                taken[spec.name] = taken[spec.config_section] = f"the built-in {spec.name}"
        for ep in sorted(_entry_points(), key=lambda e: e.name):
            where = f"controller plugin {ep.name!r} ({ep.value})"
            try:
                spec = ep.load()
                _check_spec(spec, where, False, taken)
            except Exception as exc:  # noqa: BLE001 - a plugin's import can raise anything
                reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                if not isinstance(exc, PluginError):
                    reason = f"cannot be loaded: {type(exc).__name__}: {reason}"
                self.refused[ep.name] = f"{where} refused: {reason}"
                warnings.warn(self.refused[ep.name], RuntimeWarning, stacklevel=3)
                continue
            specs[spec.name] = spec
            self.where[spec.name] = where
            taken[spec.name] = taken[spec.config_section] = f"{where}"
        self.specs = specs
        return specs


def _entry_points():
    try:
        return list(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))
    except Exception as exc:  # noqa: BLE001 - broken distribution metadata
        print(f"uam_control.registry: cannot read entry points: {exc}", file=sys.stderr)
        return []


_REGISTRY = _Registry()


def controllers() -> dict[str, ControllerSpec]:
    """Every usable controller, name -> spec: the built-ins first, then plugins by name."""
    return dict(_REGISTRY.load())


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY.load())


def refused() -> dict[str, str]:
    """Plugins that were refused: entry-point name -> the one-line reason."""
    _REGISTRY.load()
    return dict(_REGISTRY.refused)


def is_builtin(name: str) -> bool:
    _REGISTRY.load()
    return name in _REGISTRY.builtin


def refuse(name: str, reason: str) -> str:
    """Refuse a loaded plugin after the fact (make_controller: its factory or first step failed
    the checks); it leaves :func:`controllers` and :func:`get` names the reason from then on.
    Returns the one line, ``controller plugin 'name' (module:attr) refused: reason``."""
    specs = _REGISTRY.load()
    where = _REGISTRY.where.get(name, f"controller plugin {name!r}")
    line = f"{where} refused: {reason}"
    specs.pop(name, None)
    _REGISTRY.refused[name] = line
    return line


def get(name: str) -> ControllerSpec:
    """The spec of ``name``, or ValueError naming the known controllers (or why a plugin of that
    name was refused)."""
    specs = _REGISTRY.load()
    if name in specs:
        return specs[name]
    if name in _REGISTRY.refused:
        raise ValueError(_REGISTRY.refused[name])
    raise ValueError(f"controller.algorithm = {name!r}: must be one of {', '.join(specs)}")


def label(name: str) -> str:
    """The controller's label, or the name itself for one the registry does not know (an old
    recording of a controller no longer installed)."""
    spec = _REGISTRY.load().get(name)
    return spec.label if spec else name


def color(name: str) -> str:
    """One colour per controller everywhere: the declared one, else a spare one by position."""
    specs = _REGISTRY.load()
    spec = specs.get(name)
    if spec is not None and spec.color:
        return spec.color
    order = [n for n, s in specs.items() if not s.color]
    i = order.index(name) if name in order else len(order) + sum(map(ord, name))
    return _SPARE_COLORS[i % len(_SPARE_COLORS)]


def uses_observer(name: str) -> bool:
    return get(name).uses_observer


def reset() -> None:
    """Forget what was loaded (tests that install or remove a plugin in-process)."""
    _REGISTRY.specs = None
    _REGISTRY.refused = {}
    _REGISTRY.builtin = []
    _REGISTRY.where = {}
