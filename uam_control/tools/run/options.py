"""The options of one ``uam-case`` run, checked once, and the run's plan.

:class:`RunOptions` holds the keywords of :func:`uam_control.tools.launcher.run_case`
(which documents each); building one checks every option and raises a one-line
:class:`~uam_control.config.ConfigError` naming the first bad one. :func:`plan_run` then
loads the configuration the options name and checks that the case can be planned (the
planner's IK), so a bad parameter or an unreachable goal stops a run before any process
starts or any file is written.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

from uam_control import base_motion, realtime, registry
from uam_control.config import (CASES, CONTROLLERS, PROFILES, ConfigError, config_dir,
                                load_config, profile_path)
from uam_control.ros.interface import INTERFACES, MODES

PROCESSES = ('separate', 'composed')
#: the plant node's engines (uam_sim.plant.ENGINES; not imported here: the launcher loads no kernels)
ENGINES = ('builtin', 'mujoco', 'uam')
#: the ROS_DOMAIN_IDs a run may be given (uam-case's --domain-id: 0..232, as ROS 2 allows
#: with Fast DDS's default ports)
DOMAIN_IDS = range(233)


def _seconds(name: str, value: Any) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(f'{name} = {value!r}: must be a number > 0 (s)')


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """The options of one run: the keywords of ``run_case``, which documents each.

    Checked when built, in the order below (so the same call fails with the same message):
    the choices, the ros2_control interface's mode, the profile, the time limits, the
    duration when given, the domain id when given, the real-time priority (0 off, else a
    SCHED_FIFO priority) and the CPUs. Normalised too: ``profile`` a shipped name or the
    absolute path of its file (the nodes run in other folders), ``params_files`` a tuple
    of absolute paths, ``out`` a Path, ``env`` a read-only copy, ``cpus`` a CPU list
    (``0-1,3``) or None.
    """

    case: str
    controller: str
    out: Path
    mode: str = 'lockstep'
    processes: str = 'separate'
    duration: float | None = None
    params_files: Sequence[Path] = ()
    profile: str = 'tuned'
    lockstep_timeout: float = 5.0
    startup_timeout: float = 30.0
    domain_id: int | None = None
    env: Mapping[str, str] | None = None
    progress: bool = True
    python: str | None = None
    interface: str = 'native'
    engine: str = 'builtin'
    rt_priority: int = 0
    cpus: str | None = None
    lock_memory: bool = True

    def __post_init__(self):
        for name, allowed in (('case', CASES), ('controller', CONTROLLERS), ('mode', MODES),
                              ('processes', PROCESSES), ('interface', INTERFACES),
                              ('engine', ENGINES)):
            value = getattr(self, name)
            if value not in allowed:
                raise ConfigError(f'{name} = {value!r}: must be one of {", ".join(allowed)}')
        if self.interface == 'ros2_control' and self.mode != 'realtime':
            raise ConfigError(f'interface = ros2_control needs mode = realtime (mode = {self.mode!r}): '
                              'its command array has no stamp, so lockstep cannot be had over it '
                              '(docs/decisions.md section 24)')
        # (a frozen dataclass: the normalised values are set through object.__setattr__)
        if self.profile not in PROFILES:   # a profile file (uam-study's tuning): absolute, for the nodes
            object.__setattr__(self, 'profile', str(profile_path(self.profile)))
        _seconds('lockstep_timeout', self.lockstep_timeout)
        _seconds('startup_timeout', self.startup_timeout)
        if self.duration is not None:
            _seconds('duration', self.duration)
        if self.domain_id is not None and (not isinstance(self.domain_id, int) or isinstance(
                self.domain_id, bool) or self.domain_id not in DOMAIN_IDS):
            raise ConfigError(f'domain_id = {self.domain_id!r}: must be an integer in '
                              f'{DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1}')
        object.__setattr__(self, 'rt_priority', realtime.check_priority(self.rt_priority,
                                                                       'rt_priority'))
        realtime.check_bool(self.lock_memory, 'lock_memory')
        cpus = realtime.parse_cpus(self.cpus, 'cpus')
        object.__setattr__(self, 'cpus', realtime.format_cpus(cpus) if cpus else None)
        object.__setattr__(self, 'params_files',
                           tuple(Path(p).resolve() for p in (self.params_files or ())))
        object.__setattr__(self, 'out', Path(self.out))
        if self.env is not None:
            object.__setattr__(self, 'env', MappingProxyType(dict(self.env)))

    @property
    def run_dir(self) -> Path:
        """``OUT/<case>_<controller>``, absolute: everything the run writes."""
        return self.out.resolve() / f'{self.case}_{self.controller}'

    @property
    def log_dir(self) -> Path:
        """The processes' stdout, stderr and end records."""
        return self.run_dir / 'logs'

    @property
    def recording(self) -> Path:
        return self.run_dir / 'session.mcap'

    @property
    def label(self) -> str:
        """How messages name the run: ``case2/fontsm (lockstep, separate)``, the engine added
        when it is not the builtin one."""
        return f'{self.case}/{self.controller} ({self.mode}, {self.processes}' + (
            f', {self.engine})' if self.engine != 'builtin' else ')')

    @property
    def main_process(self) -> str:
        """The process whose exit 0 means the run completed: the one hosting the plant."""
        return 'composed' if self.processes == 'composed' else 'plant'


@dataclass(frozen=True)
class RunPlan:
    """What follows from :class:`RunOptions` and the configuration they name (:func:`plan_run`).

    Attributes
    ----------
    options : RunOptions
    cfg : uam_control.config.Config
        The configuration every node loads (the same files, the same overrides).
    files : tuple of Path
        The nodes' params files, in order: config/uam.yaml, the profile, the options' files.
    duration : float
        s, whole ticks: ``(ticks - 1) dt``, what the nodes are given.
    ticks : int
    processes : tuple of str
        The processes to start, in order: ``('composed',)`` or the nodes, the plant last.
    hosted : tuple of str
        The nodes the plant waits for before tick 0 (``wait_for_nodes``).
    """

    options: RunOptions
    cfg: Any
    files: tuple[Path, ...]
    duration: float
    ticks: int
    processes: tuple[str, ...]
    hosted: tuple[str, ...]


# The functions below import the controllers, kinematics and trajectory where they need
# them: those compile their numba kernels on import (about 2 s), which uam-case --help, or a
# run refused on its arguments, should not wait for.

def _uses_observer(controller: str) -> bool:
    return registry.uses_observer(controller)


def _check_plan(cfg, case: str) -> None:
    """The case's start and goal must be reachable (the planner's IK), else a ConfigError
    naming the parameter, before any process starts."""
    from uam_control.kinematics import UnreachableTargetError
    from uam_control.trajectory import case_plan
    try:
        case_plan(cfg, case)
    except UnreachableTargetError as exc:
        raise ConfigError(str(exc)) from None


def plan_run(options: RunOptions) -> RunPlan:
    """Load the configuration of ``options``, check that its case can be planned and
    resolve the duration (default: the case's) to whole ticks.

    Raises
    ------
    ConfigError
        A bad parameter or params file, an unreachable start or goal, a bad case duration.
    """
    from uam_control.trajectory import n_ticks
    cfg = load_config(*options.params_files, profile=options.profile,
                      overrides={'case': options.case, 'controller.algorithm': options.controller})
    _check_plan(cfg, options.case)
    base_motion.check_frame(cfg, options.engine)
    duration = options.duration
    if duration is None:
        duration = cfg.case_params(options.case).duration
        _seconds('duration', duration)
    files = (config_dir() / 'uam.yaml', profile_path(options.profile)) + options.params_files
    ticks = n_ticks(cfg, options.case, duration)
    observer = ('observer',) if _uses_observer(options.controller) else ()
    if options.processes == 'composed':
        processes = ('composed',)
        hosted = ('planner',) + observer + ('controller',)
    else:
        processes = ('planner',) + observer + ('controller', 'plant')
        hosted = processes[:-1]
    return RunPlan(options=options, cfg=cfg, files=files,
                   duration=(ticks - 1) * cfg.simulation.dt, ticks=ticks,
                   processes=processes, hosted=hosted)
