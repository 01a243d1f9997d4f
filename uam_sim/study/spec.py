"""A study spec: parsing and validation (no runs here; no ROS).

A *study spec* (YAML, see ``config/study_smoke.yaml``) names the gain profile, the cases, the
controllers, the seeds, an optional duration and a list of *scenarios*. A scenario is a name
plus dotted configuration overrides (any key of ``config/uam.yaml``); it may *sweep*: each
axis of ``sweep`` is either a dotted key with a list of values or a mapping of labels to
override sets, and the scenario expands to every combination (a grid, e.g. disturbance level
x band for the ranking map). An optional ``tune`` section (:func:`parse_tune`; the tuning
itself is :mod:`uam_sim.study.tune`) first tunes every controller with the same budget.

:func:`parse_study` refuses a spec with a :class:`StudyError` naming the first problem; each
scenario's configuration is built once here, so a bad override fails before any run.
"""
from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml

from uam_control import registry
from uam_control.config import CASES, CONTROLLERS, PAPER_CASES, PROFILES, ConfigError, load_config


class StudyError(ValueError):
    """A study spec that cannot run (an ordinary user mistake): one line, exit status 2."""


_TOP_KEYS = {"name", "description", "profile", "cases", "controllers", "seeds", "duration",
             "batch", "overrides", "scenarios", "saturation_failure", "tune"}
_SCENARIO_KEYS = {"name", "description", "overrides", "sweep", "seeds", "cases", "engine"}
#: A scenario's ``engine``: the plant's dynamics (uam_sim.plant.ENGINES; 'uam' = the aircraft).
_ENGINES = ("builtin", "mujoco", "uam")
_SEED_KEYS = {"first", "count"}


@dataclass(frozen=True)
class Scenario:
    """One expanded scenario: ``name``, the group it came from, its sweep coordinates
    ``axes`` ((axis, label), ...) and its overrides (dotted key -> value)."""

    name: str
    group: str
    axes: tuple
    overrides: Mapping[str, Any]
    seeds: tuple | None = None     # None: the study's
    cases: tuple | None = None
    engine: str = "builtin"


@dataclass
class Study:
    name: str
    description: str
    profile: str
    cases: tuple
    controllers: tuple
    seeds: tuple
    duration: float | None
    batch: int | None
    saturation_failure: float
    overrides: dict
    scenarios: list = field(default_factory=list)   # [Scenario]
    sweeps: dict = field(default_factory=dict)      # group -> [axis names]
    tune: dict | None = None
    source: str = ""


def _unknown(what: str, got: Iterable[str], known: set) -> None:
    bad = sorted(set(got) - known)
    if bad:
        raise StudyError(f"{what}: unknown key {bad[0]!r} (known: {', '.join(sorted(known))})")


def _mapping(what: str, v: Any) -> dict:
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise StudyError(f"{what}: must be a mapping, got {v!r}")
    return {str(k): val for k, val in v.items()}


def parse_seeds(what: str, v: Any) -> tuple:
    """``[s, ...]`` or ``{first: F, count: N}`` -> a tuple of distinct seeds >= 0."""
    if isinstance(v, Mapping):
        _unknown(what, v, _SEED_KEYS)
        first, count = v.get("first", 0), v.get("count")
        for n, x, lo in (("first", first, 0), ("count", count, 1)):
            if isinstance(x, bool) or not isinstance(x, int) or x < lo:
                raise StudyError(f"{what}.{n} = {x!r}: must be an integer >= {lo}")
        return tuple(range(first, first + count))
    if isinstance(v, (list, tuple)) and v:
        for x in v:
            if isinstance(x, bool) or not isinstance(x, int) or x < 0:
                raise StudyError(f"{what}: seed {x!r} must be an integer >= 0")
        if len(set(v)) != len(v):
            raise StudyError(f"{what}: seeds repeat")
        return tuple(v)
    raise StudyError(f"{what} = {v!r}: must be a non-empty list of seeds or {{first: F, count: N}}")


def _choices(what: str, v: Any, allowed: Sequence[str], kind: str) -> tuple:
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, (list, tuple)) or not v:
        raise StudyError(f"{what} = {v!r}: must be a non-empty list of {kind}s")
    for x in v:
        if x not in allowed:
            raise StudyError(f"{what}: unknown {kind} {x!r} (known: {', '.join(allowed)})")
    if len(set(v)) != len(v):
        raise StudyError(f"{what}: a {kind} repeats")
    return tuple(v)


def _label(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_label(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _expand_sweep(what: str, sweep: Any) -> tuple[list[str], list[tuple[tuple, dict]]]:
    """The grid of a sweep: axis names and [(((axis, label), ...), overrides), ...]."""
    sweep = _mapping(what, sweep)
    if not sweep:
        raise StudyError(f"{what}: a sweep needs at least one axis")
    axes, levels = [], []
    for axis, vals in sweep.items():
        if isinstance(vals, Mapping):       # label -> overrides
            opts = []
            for lab, over in vals.items():
                opts.append((str(lab), _mapping(f"{what}.{axis}.{lab}", over)))
        elif isinstance(vals, (list, tuple)):   # dotted key -> values
            if "." not in axis:
                raise StudyError(f"{what}.{axis}: a list of values needs a dotted parameter "
                                 "name as the axis (or map labels to overrides)")
            opts = [(_label(x), {axis: x}) for x in vals]
        else:
            raise StudyError(f"{what}.{axis} = {vals!r}: must be a list of values or a mapping "
                             "of labels to overrides")
        if not opts:
            raise StudyError(f"{what}.{axis}: no values")
        axes.append(axis)
        levels.append(opts)
    grid = []
    for combo in itertools.product(*levels):
        coords = tuple((ax, lab) for ax, (lab, _) in zip(axes, combo))
        over: dict = {}
        for _, o in combo:
            over.update(o)
        grid.append((coords, over))
    return axes, grid


def _check_config(what: str, profile: str, overrides: Mapping[str, Any]):
    try:
        return load_profile(profile, overrides)
    except ConfigError as exc:
        raise StudyError(f"{what}: {exc}") from None


def load_profile(profile: str, overrides: Mapping[str, Any]):
    """The configuration of ``profile`` (a name of PROFILES or a params file) with ``overrides``."""
    if profile in PROFILES:
        return load_config(profile=profile, overrides=dict(overrides))
    return load_config(profile, profile=None, overrides=dict(overrides))


def parse_study(data: Any, source: str = "spec", *, base_dir: Path | None = None) -> Study:
    """Validate a spec mapping into a :class:`Study`; a :class:`StudyError` names the first
    problem (an unknown key, a bad value or range, an unknown controller or case). Each
    scenario's configuration is built once here, so a bad override fails before any run."""
    if not isinstance(data, Mapping):
        raise StudyError(f"{source}: top level must be a mapping")
    _unknown(source, data, _TOP_KEYS)
    if "scenarios" not in data:
        raise StudyError(f"{source}: missing key 'scenarios'")
    name = str(data.get("name", Path(source).stem))
    profile = data.get("profile", "tuned")
    if not isinstance(profile, str):
        raise StudyError(f"profile = {profile!r}: must be {', '.join(PROFILES)} or a file")
    if profile not in PROFILES:
        p = Path(profile)
        if not p.is_absolute() and base_dir is not None and not p.is_file():
            p = base_dir / p
        if not p.is_file():
            raise StudyError(f"profile = {profile!r}: must be {', '.join(PROFILES)} or an "
                             "existing params file")
        profile = str(p.resolve())
    cases = _choices("cases", data.get("cases", list(PAPER_CASES)), CASES, "case")
    controllers = _choices("controllers", data.get("controllers", list(CONTROLLERS)),
                           CONTROLLERS, "controller")
    seeds = parse_seeds("seeds", data.get("seeds", {"first": 0, "count": 1}))
    duration = data.get("duration")
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                 or not math.isfinite(duration) or duration <= 0):
        raise StudyError(f"duration = {duration!r}: must be a number > 0 (s) or null")
    batch = data.get("batch", "auto")
    if batch == "auto":
        batch = None
    elif isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise StudyError(f"batch = {batch!r}: must be an integer >= 1 or auto")
    satf = data.get("saturation_failure", 0.5)
    if isinstance(satf, bool) or not isinstance(satf, (int, float)) or not 0 < satf <= 1:
        raise StudyError(f"saturation_failure = {satf!r}: must be in (0, 1]")
    common = _mapping("overrides", data.get("overrides"))
    st = Study(name=name, description=str(data.get("description", "")), profile=profile,
               cases=cases, controllers=controllers, seeds=seeds,
               duration=None if duration is None else float(duration), batch=batch,
               saturation_failure=float(satf), overrides=common, source=source)
    scen = data["scenarios"]
    if not isinstance(scen, list) or not scen:
        raise StudyError("scenarios: must be a non-empty list")
    seen: set = set()
    for i, s in enumerate(scen):
        if not isinstance(s, Mapping) or "name" not in s:
            raise StudyError(f"scenarios[{i}]: must be a mapping with a 'name'")
        gname = str(s["name"])
        what = f"scenario {gname!r}"
        _unknown(what, s, _SCENARIO_KEYS)
        over = dict(common)
        over.update(_mapping(f"{what}.overrides", s.get("overrides")))
        sc_seeds = parse_seeds(f"{what}.seeds", s["seeds"]) if "seeds" in s else None
        sc_cases = _choices(f"{what}.cases", s["cases"], CASES, "case") if "cases" in s else None
        engine = s.get("engine", "builtin")
        if engine not in _ENGINES:
            raise StudyError(f"{what}.engine = {engine!r}: must be one of {', '.join(_ENGINES)}")
        if "sweep" in s:
            axes, grid = _expand_sweep(f"{what}.sweep", s["sweep"])
            st.sweeps[gname] = axes
            expanded = [(f"{gname}[" + ", ".join(f"{a}={lab}" for a, lab in coords) + "]",
                         coords, {**over, **o}) for coords, o in grid]
        else:
            expanded = [(gname, (), over)]
        for sname, coords, o in expanded:
            if sname in seen:
                raise StudyError(f"{what}: the name {sname!r} repeats")
            seen.add(sname)
            _check_config(f"scenario {sname!r}", profile, o)
            st.scenarios.append(Scenario(sname, gname, coords, o, sc_seeds, sc_cases, engine))
    if "tune" in data:
        st.tune = parse_tune(data["tune"], st)
    return st


def load_study(path: str | os.PathLike) -> Study:
    p = Path(path)
    if not p.is_file():
        raise StudyError(f"{p}: no such study spec")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise StudyError(f"{p}: not valid YAML: {str(exc).splitlines()[0]}") from None
    return parse_study(data, str(p), base_dir=p.parent)


# ----------------------------------------------------------------------------- tune section

#: log-uniform ranges per controller (dotted key: [low, high]; x and z equal): each
#: controller's declared tuning space (uam_control.registry.ControllerSpec.tuning).
SPACES = {n: dict(s.tuning) for n, s in registry.controllers().items()}

_TUNE_KEYS = {"budget", "seeds", "scenarios", "cases", "duration", "max_saturation",
              "max_effort", "spaces", "validation"}
_VALIDATION_KEYS = {"seeds", "top"}


def parse_tune(data: Any, st: Study) -> dict:
    """Validate the ``tune`` section of ``st``'s spec (see :mod:`uam_sim.study.tune`)."""
    data = _mapping("tune", data)
    _unknown("tune", data, _TUNE_KEYS)
    budget = data.get("budget", 32)
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise StudyError(f"tune.budget = {budget!r}: must be an integer >= 1")
    seeds = parse_seeds("tune.seeds", data.get("seeds", {"first": 1000, "count": 3}))
    used = set(st.seeds).union(*(set(sc.seeds or ()) for sc in st.scenarios))
    common = sorted(set(seeds) & used)
    if common:
        raise StudyError(f"tune.seeds: seed {common[0]} is also a study seed (tuning must be "
                         "judged on held-out seeds)")
    names = [s.name for s in st.scenarios]
    scen = data.get("scenarios", [names[0]])
    if isinstance(scen, str):
        scen = [scen]
    if not isinstance(scen, list) or not scen:
        raise StudyError(f"tune.scenarios = {scen!r}: must be a non-empty list of scenario names")
    for s in scen:
        if s not in names:
            raise StudyError(f"tune.scenarios: unknown scenario {s!r} (known: {', '.join(names)})")
    cases = _choices("tune.cases", data.get("cases", list(st.cases)), CASES, "case")
    duration = data.get("duration", st.duration)
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                 or not duration > 0):
        raise StudyError(f"tune.duration = {duration!r}: must be a number > 0 (s) or null")
    lim = {}
    for k, default in (("max_saturation", 0.01), ("max_effort", 150.0)):
        v = data.get(k, default)
        if v is None and k == "max_effort":      # no effort limit: the Pareto front says the rest
            lim[k] = math.inf
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise StudyError(f"tune.{k} = {v!r}: must be a number > 0"
                             + (" or null (no limit)" if k == "max_effort" else ""))
        lim[k] = float(v)
    validation = None
    if data.get("validation") is not None:
        val = _mapping("tune.validation", data["validation"])
        _unknown("tune.validation", val, _VALIDATION_KEYS)
        vseeds = parse_seeds("tune.validation.seeds", val.get("seeds"))
        for other, what in ((seeds, "a training seed"), (used, "a study seed")):
            common = sorted(set(vseeds) & set(other))
            if common:
                raise StudyError(f"tune.validation.seeds: seed {common[0]} is also {what} (training, "
                                 "validation and test seeds must be disjoint)")
        top = val.get("top", 5)
        if isinstance(top, bool) or not isinstance(top, int) or top < 1:
            raise StudyError(f"tune.validation.top = {top!r}: must be an integer >= 1")
        validation = {"seeds": vseeds, "top": top}
    spaces = {c: dict(SPACES[c]) for c in st.controllers}
    for c, sp in _mapping("tune.spaces", data.get("spaces")).items():
        if c not in st.controllers:
            raise StudyError(f"tune.spaces: unknown controller {c!r} (this study's: "
                             f"{', '.join(st.controllers)})")
        sp = _mapping(f"tune.spaces.{c}", sp)
        if not sp:
            raise StudyError(f"tune.spaces.{c}: no gains")
        for key, rng in sp.items():
            if (not isinstance(rng, (list, tuple)) or len(rng) != 2
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in rng)
                    or not 0 < rng[0] < rng[1]):
                raise StudyError(f"tune.spaces.{c}.{key} = {rng!r}: must be [low, high] with "
                                 "0 < low < high")
            _check_config(f"tune.spaces.{c}.{key}", st.profile, {key: [rng[0], rng[0]]})
        spaces[c] = {k: (float(a), float(b)) for k, (a, b) in sp.items()}
    return {"budget": budget, "seeds": seeds, "scenarios": list(scen), "cases": cases,
            "duration": None if duration is None else float(duration), "spaces": spaces,
            "validation": validation, **lim}
