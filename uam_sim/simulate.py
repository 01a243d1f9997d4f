"""In-process closed loop: the reference every ROS run is checked against.

One tick k (t_k = k dt), in the same order as the node stack in lockstep mode:

1. the plant reports its state at t_k (joint states, contact force, acceleration);
2. the observer updates with it (and the torque commanded at tick k-1) and reports Phi_hat_k;
3. the planner's reference at t_k and the measurements go to the controller, which returns
   tau_k;
4. the plant applies delta(tau_k) over [t_k, t_k+1).

:func:`simulate` runs the built-in plant's loop as one compiled kernel
(:func:`uam_sim.kernels.closed_loop`); :func:`simulate_ticks` runs the same ticks from Python for
a plant the kernel cannot call (``engine='mujoco'``): the plant's measure/actuate/advance, and
the robot side of each tick through the same compiled :func:`uam_sim.kernels.robot_tick` and
:func:`~uam_sim.kernels.record_tick` as the compiled loop. The controller's step enters both as
a first-class function (docs/decisions.md §26).
"""
from __future__ import annotations

import pickle
import re
import sys
import time
import warnings
from collections import namedtuple
from types import FunctionType as pyfunctype
from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np
from numba import types

from uam_control import base_motion, registry
from uam_control.config import Config, load_config
from uam_control.controllers import ImpedanceController, Inputs, make_controller
from uam_control.controllers.base import cached_typeof, new_outputs
from uam_control.observer import DisturbanceObserver, make_observer
from uam_control.result import SimResult
from uam_control.trajectory import case_plan, n_ticks  # noqa: F401 - n_ticks re-exported
from uam_sim import kernels as kn
from uam_sim.plant import Plant, make_plant

#: Why closed_loop stopped early, by its status code.
FAILURES = {1: "singular arm configuration at the controller (M_x not finite)",
            2: "singular arm configuration at the observer (M_x not finite)",
            3: "non-finite torque command", 4: "non-finite plant state"}

#: The named records the compiled loop takes (uam_sim.kernels.closed_loop).
PlantRec = namedtuple("PlantRec", "pp arm weight omega phase rot_c rot_s")
PlantState = namedtuple("PlantState", "x ua abuf")
SensRec = namedtuple("SensRec", "sp ss noise")
ObsRec = namedtuple("ObsRec", "arm gamma dt paper tau_max st")
Grid = namedtuple("Grid", "X_d Xd_d Xdd_d q_d")


class RunDiverged(FloatingPointError):
    """A closed-loop run stopped before its end: a singular pose or a non-finite value."""

    def __init__(self, reason: str, tick: int, result: SimResult):
        dt = result.meta.get("dt") or result.dt     # (a record of one row has no spacing)
        super().__init__(f"{reason} at tick {tick} (t = {tick * dt:.3f} s)")
        self.reason, self.tick, self.result = reason, tick, result


@dataclass
class RunSetup:
    """Everything of a run but its plant: the configuration, the plan and its sampled reference
    (the grid the planner node publishes), the controller and the observer, reset."""

    cfg: Config
    case: str
    algorithm: str
    N: int
    plan: object
    grid: Grid
    ctrl: ImpedanceController
    obs: DisturbanceObserver

    @property
    def dt(self) -> float:
        return self.cfg.simulation.dt

    def reset(self) -> None:
        self.ctrl.reset()
        self.obs.reset()

    def meta(self, **extra) -> dict:
        return {"case": self.case, "controller": self.algorithm, "dt": self.dt, "seed": self.cfg.disturbance.seed,
                "torque_limit": list(self.cfg.transmission.torque_limit), "sim_time": (self.N - 1) * self.dt,
                **extra}


def setup_run(cfg: Config, case: str | None = None, controller: str | None = None,
              duration: float | None = None) -> RunSetup:
    """The one set-up of a run (simulate, simulate_ticks, the batch runner)."""
    case = case or cfg.case
    algorithm = controller or cfg.controller.algorithm
    N = n_ticks(cfg, case, duration)
    plan = case_plan(cfg, case)
    ctrl = make_controller(cfg, algorithm)
    ctrl.reset()
    obs = make_observer(cfg, ctrl.model)
    g = plan.sample_grid(cfg.simulation.dt, (N - 1) * cfg.simulation.dt)
    grid = Grid(*(np.ascontiguousarray(a) for a in (g.X_d, g.Xd_d, g.Xdd_d, g.q_d)))
    return RunSetup(cfg, case, algorithm, N, plan, grid, ctrl, obs)


_DISPATCH_CHECKED = False


def _check_numpy_dispatch() -> None:
    """Once per process: a warning if numpy runs its AVX-512 kernels (see uam_control)."""
    global _DISPATCH_CHECKED
    if not _DISPATCH_CHECKED:
        _DISPATCH_CHECKED = True
        import uam_control
        problem = uam_control.numpy_dispatch_problem()
        if problem:
            import warnings
            warnings.warn(problem, RuntimeWarning, stacklevel=3)


def simulate(cfg: Config | None = None, *, case: str | None = None, controller: str | None = None,
             duration: float | None = None,
             progress: Callable[[int, int], None] | None = None, engine: str = 'builtin') -> SimResult:
    """Run one case with one controller in-process.

    The whole loop is one compiled kernel (:func:`uam_sim.kernels.closed_loop`) calling the
    same per-tick kernels as the nodes.

    Parameters
    ----------
    cfg : Config, optional
        Defaults to :func:`load_config` (shipped defaults and the tuned profile).
    case : 'case1' or 'case2', optional
        Defaults to ``cfg.case``.
    controller : 'fontsm_dob', 'fontsm' or 'pd_leso', optional
        Defaults to ``cfg.controller.algorithm``.
    duration : s, optional
        Overrides the case duration.
    progress : callable(k, n), optional
        Called at the start and at the end (the run is one compiled call).
    engine : 'builtin', 'mujoco' or 'uam'
        The plant's dynamics; 'mujoco' (the hovering arm in MuJoCo) runs :func:`simulate_ticks`
        (a Python loop), 'uam' (the whole aircraft: uam_sim.uam_engine; the vehicle's state at
        every tick in ``meta['vehicle']``) :func:`simulate_coupled` (a compiled loop around
        MuJoCo, the same bits).

    Returns
    -------
    SimResult
        Every signal at every tick (N = duration/dt + 1 samples).

    Raises
    ------
    RunDiverged
        The run stopped early; its ``result`` holds the ticks before the failure.
    """
    _check_numpy_dispatch()
    cfg = cfg or load_config()
    base_motion.check_frame(cfg, engine)
    if engine == 'uam':
        return simulate_coupled(cfg, case=case, controller=controller, duration=duration)
    if engine != 'builtin':
        return simulate_ticks(cfg, case=case, controller=controller, duration=duration, engine=engine)
    run = setup_run(cfg, case, controller, duration)
    N = run.N
    plant = Plant(cfg, run.plan.q_start)
    rec = np.zeros((N, kn.REC_SIZE))
    if progress is not None:
        progress(0, N)
    t_wall = time.perf_counter()
    status, tick = run_kernel(run.ctrl, run.obs, plant, run.grid, rec)
    wall = time.perf_counter() - t_wall
    if progress is not None:
        progress(N - 1, N)
    n = N if status == 0 else tick
    result = result_from_record(rec[:n], run.case, run.algorithm, run.dt, run.meta(wall_time=wall))
    if status != 0:
        raise RunDiverged(FAILURES[status], tick, result)
    return result


def simulate_ticks(cfg: Config | None = None, *, case: str | None = None, controller: str | None = None,
                   duration: float | None = None, engine: str = 'builtin') -> SimResult:
    """:func:`simulate` tick by tick in Python, on the plant of ``engine`` (uam_sim.plant.make_plant).

    The order of a tick and the record are those of :func:`uam_sim.kernels.closed_loop`; on
    the built-in plant the result equals :func:`simulate`'s bit for bit (the same kernels, called
    one by one: test_mujoco_plant.py). About 10x slower than the compiled loop on the
    built-in plant; a MuJoCo run of case 2 (5 s) takes about a second.

    Raises
    ------
    RunDiverged
        As :func:`simulate` (a singular pose or a non-finite value).
    """
    cfg = cfg or load_config()
    base_motion.check_frame(cfg, engine)
    run = setup_run(cfg, case, controller, duration)
    N, grid, ctrl, obs = run.N, run.grid, run.ctrl, run.obs
    plant = make_plant(cfg, run.plan.q_start, engine)
    rec = np.zeros((N, kn.REC_SIZE))
    meta = run.meta(engine=engine)
    world = cfg.reference.frame == 'world'
    if world:
        # the plan is the world's; each tick's row of the controller's grid is it mapped into
        # the arm's frame at the vehicle's odometry (uam_control.base_motion, as the node does)
        mount3 = base_motion.mount_vector(cfg.vehicle.arm_mount)
        pose = base_motion.PoseFilter(cfg.reference.compensation_time_constant, cfg.simulation.dt)
        plan_w, grid = grid, Grid(*(a.copy() for a in grid))
    tick = _tick_entry(ctrl, obs, grid)
    ob = _observer_record(obs)
    inp, out, ob_out = _blank_inputs(), new_outputs(), np.empty(4)
    meas = np.zeros(kn.SN_SIZE)
    uses = ctrl.uses_observer
    t_wall = time.perf_counter()
    k, status = 0, 0
    try:
        for k in range(N):
            m = plant.measure()
            meas[kn.SN_Q:kn.SN_Q + 3] = m["q"]
            meas[kn.SN_QD:kn.SN_QD + 3] = m["qd"]
            meas[kn.SN_FE:kn.SN_FE + 2] = m["F_e"]
            meas[kn.SN_XDD:kn.SN_XDD + 2] = m["Xdd"]
            if world:
                odo, _ = plant.vehicle_measure()
                grid.X_d[k], grid.Xd_d[k], grid.Xdd_d[k] = base_motion.to_body(
                    plan_w.X_d[k], plan_w.Xd_d[k], plan_w.Xdd_d[k], pose(k, odo), mount3)
            status = tick(k, ctrl.step_fn, ctrl.P, ctrl.S, uses, ob, meas, grid, inp, out, ob_out)
            if status != 0:
                break
            ua = plant.actuate(out.tau)
            ms = np.zeros(kn.MS_SIZE)
            ms[kn.MS_X:kn.MS_X + 2], ms[kn.MS_XD:kn.MS_XD + 2] = m["X"], m["Xd"]
            ms[kn.MS_FE:kn.MS_FE + 2] = m["F_e_true"]
            x = np.zeros(12)
            x[0:3], x[3:6], x[6:9] = m["q_true"], m["qd_true"], m["theta_true"]
            kn.record_tick(rec[k], k, grid, ms, np.asarray(m["disturbance"], dtype=float), x, meas, inp, out,
                           np.asarray(ua, dtype=float), uses)
            if k < N - 1:
                try:
                    plant.advance()
                except FloatingPointError:
                    status = 4
                    break
    finally:
        wall = time.perf_counter() - t_wall
    meta["wall_time"] = wall
    n = N if status == 0 else k
    if hasattr(plant.dynamics, "vehicle_record"):
        # the coupled engine's vehicle at every tick ({column: (n, w)}, uam_sim.uam_engine)
        meta["vehicle"] = plant.dynamics.vehicle_record(n)
        meta["reference_frame"] = cfg.reference.frame
        meta["arm_mount"] = list(cfg.vehicle.arm_mount)
        # the world's plan (with a body-frame reference the recorded X_d is the plan itself)
        meta["plan_world"] = (plan_w if world else grid).X_d[:n].copy()
    result = result_from_record(rec[:n], run.case, run.algorithm, run.dt, meta)
    if status != 0:
        raise RunDiverged(FAILURES[status], k, result)
    return result


def simulate_coupled(cfg: Config | None = None, *, case: str | None = None, controller: str | None = None,
                     duration: float | None = None) -> SimResult:
    """:func:`simulate_ticks` on the coupled engine (``engine='uam'``), its ticks in one compiled
    kernel around MuJoCo's C functions (:func:`uam_sim.uam_loop.uam_loop`): the same result,
    bit for bit, in about half the time. Where that loop cannot run (a world-frame reference,
    whose odometry compensation is Python; no compiled passive callback or no MuJoCo C library
    to call) it is :func:`simulate_ticks` itself.

    Raises
    ------
    RunDiverged
        As :func:`simulate`.
    """
    from uam_sim import uam_loop as ul
    from uam_sim.uam_callback import compiled_callback
    from uam_sim.uam_engine import VEHICLE_SIZE, vehicle_columns
    cfg = cfg or load_config()
    base_motion.check_frame(cfg, 'uam')
    calls = ul.mujoco_calls()
    if cfg.reference.frame == 'world' or calls is None or compiled_callback() is None:
        return simulate_ticks(cfg, case=case, controller=controller, duration=duration, engine='uam')
    run = setup_run(cfg, case, controller, duration)
    N, ctrl, obs = run.N, run.ctrl, run.obs
    plant = make_plant(cfg, run.plan.q_start, 'uam')
    eng = plant.dynamics
    rec = np.zeros((N, kn.REC_SIZE))
    vrec = np.zeros((N, VEHICLE_SIZE))
    sens = plant.sensors
    args = (ctrl.step_fn, ctrl.P, ctrl.S, ctrl.uses_observer, calls, ul.engine_record(eng, eng.wind.series(N)),
            plant.pp, plant.x, np.array(plant.tau_applied, dtype=float), plant.abuf,
            SensRec(sens.sp, sens.ss, sens.noise(N)), _observer_record(obs), run.grid, _blank_inputs(),
            new_outputs(), rec, vrec)
    entry = _entry(ul.uam_loop, ctrl, args, fixed={4: types.NamedTuple(ul.MJ_TYPES, ul.MjCalls)})
    eng._install()
    t_wall = time.perf_counter()
    status, tick = entry(*args)
    wall = time.perf_counter() - t_wall
    n = N if status == 0 else tick
    meta = run.meta(engine='uam', wall_time=wall)
    meta["vehicle"] = vehicle_columns(vrec[:n])
    meta["reference_frame"] = cfg.reference.frame
    meta["arm_mount"] = list(cfg.vehicle.arm_mount)
    meta["plan_world"] = run.grid.X_d[:n].copy()
    result = result_from_record(rec[:n], run.case, run.algorithm, run.dt, meta)
    if status != 0:
        raise RunDiverged(FAILURES[status], tick, result)
    return result


def _blank_inputs():
    return Inputs(*(np.zeros(n) for n in (3, 3, 2, 2, 2, 2, 3, 2)))


def _observer_record(obs: DisturbanceObserver) -> ObsRec:
    return ObsRec(obs.model.vector, obs.gamma, float(obs.dt), obs.form == "paper", obs.limit, obs.state)


#: Compiled entry points of closed_loop / robot_tick by argument types (one per controller's
#: record types; numba keeps each in its on-disk cache).
_ENTRIES: dict = {}


def _entry(dispatcher, ctrl: ImpedanceController, args: tuple, through_pointer: bool = False,
           fixed: dict | None = None):
    """The compiled variant of ``dispatcher`` (closed_loop, robot_tick or uam_loop) for this
    controller's step and these arguments (:func:`loop_variant`), the step typed as a
    first-class function of its signature (so that the variant is cached on disk: a
    Dispatcher-typed argument would not be). ``through_pointer``: a built-in's loop as a
    plugin's is, calling the step through its function pointer (bench/plugin_cost.py).
    ``fixed``: the numba types of some arguments, by position (C functions passed as
    first-class functions: typed from the object, their address would be compiled in)."""
    fixed = fixed or {}
    sig = tuple(fixed[i] if i in fixed else
                types.FunctionType(ctrl.signature) if a is ctrl.step_fn else cached_typeof(a)
                for i, a in enumerate(args))
    key = (dispatcher, sig, through_pointer)
    e = _ENTRIES.get(key)
    if e is None:
        tag, builtin = _variant_of(ctrl, through_pointer)
        if registry.is_builtin(ctrl.name):
            e = loop_variant(dispatcher, tag, builtin=builtin).compile(sig)
        else:
            try:
                e = loop_variant(dispatcher, tag).compile(sig)
            except (ImportError, AttributeError, EOFError, pickle.UnpicklingError) as exc:
                # its cache index holds types this process cannot load (the plugin's
                # module changed under the same names): compiled afresh, not cached
                warnings.warn(f"{ctrl.name}: the cached closed loop of this plugin cannot be "
                              f"loaded ({type(exc).__name__}: {exc}); compiling it without "
                              "the cache", RuntimeWarning, stacklevel=2)
                e = loop_variant(dispatcher, tag, cache=False).compile(sig)
        _ENTRIES[key] = e
    return e


def _variant_of(ctrl: ImpedanceController, through_pointer: bool = False) -> tuple:
    """(tag, builtin) of :func:`loop_variant` for this controller: a built-in's step compiled
    into its loop, a plugin's (or, ``through_pointer``, a built-in's) called through its
    function pointer."""
    if not registry.is_builtin(ctrl.name):
        return f"plugin_{ctrl.name}__{type(ctrl).__module__}", None
    if through_pointer:
        return f"pointer_{ctrl.name}", None
    return f"builtin_{ctrl.name}", ctrl.kernel


_VARIANTS: dict = {}


def loop_variant(dispatcher, tag: str, cache: bool = True, builtin=None):
    """closed_loop or robot_tick for one controller: a copy of the kernel under a name of its
    own (``closed_loop__<tag>``; ``cache`` False: one never written to disk), down to the
    kernels that take the controller's records (closed_loop calls robot_tick), compiled into a
    cache index of its own beside the kernel's.

    ``builtin``: the compiled step of a built-in (tag ``builtin_<name>``): the copy calls it as
    a known function (:func:`uam_sim.kernels.call_builtin_step`), compiled into the loop, and
    ignores the first-class function it is passed. Otherwise (a plugin: tag
    ``plugin_<name>__<module>``) the loop calls the step through its function pointer, and
    what the variant compiles is the loop around it for the record types in its signature:
    the package's kernel sources key it (uam_control.jit), the plugin's step source needs not
    (a plugin whose records change gets another signature).

    Not into the kernel's own index: numba pickles the argument types into a cache index, and
    a plugin's record types are classes of the plugin's module, so every later process that
    cannot import the plugin (uninstalled, another venv on the same install) would fail to
    load the index of closed_loop at all. An index of the plugin's own is opened only by a
    process that compiles for that plugin, which has it."""
    tag = re.sub(r'\W', '_', tag)
    key = (dispatcher, tag, cache)
    d = _VARIANTS.get(key)
    if d is None:
        f = dispatcher.py_func
        glb = dict(f.__globals__)
        if dispatcher is not kn.robot_tick and "robot_tick" in f.__code__.co_names:
            # a loop (closed_loop, uam_loop): the tick of this controller in it
            glb["robot_tick"] = loop_variant(kn.robot_tick, tag, cache, builtin)
        elif builtin is not None:
            glb["call_step"] = _builtin_call(builtin)
        d = _VARIANTS[key] = _copy(dispatcher, glb, tag, cache=cache)
    return d


def _clone(f, glb: dict, tag: str):
    """The Python function ``f`` under the name ``<name>__<tag>`` with globals ``glb``."""
    clone = pyfunctype(f.__code__, glb, f"{f.__name__}__{tag}", f.__defaults__, f.__closure__)
    clone.__qualname__ = f"{f.__qualname__}__{tag}"
    clone.__module__ = f.__module__
    return clone


def _copy(dispatcher, glb: dict, tag: str, **options):
    """``dispatcher``'s function cloned (:func:`_clone`), compiled with its options (and
    ``options``)."""
    opts = {k: v for k, v in dispatcher.targetoptions.items() if k != "nopython"}
    opts.update(options)
    return numba.njit(**opts)(_clone(dispatcher.py_func, glb, tag))


def _builtin_call(step):
    f = kn.call_builtin_step
    return numba.njit(inline="always", error_model="numpy")(
        _clone(f, dict(f.__globals__, BUILTIN_STEP=step), "builtin"))


def closed_loop_of(controller: str, cfg: Config | None = None, engine: str = 'builtin'):
    """The compiled closed loop (a variant of :func:`uam_sim.kernels.closed_loop`, or with
    ``engine='uam'`` of :func:`uam_sim.uam_loop.uam_loop`) that :func:`simulate` runs for the
    registered ``controller`` (its cache statistics, for tests)."""
    tag, builtin = _variant_of(make_controller(cfg or load_config(), controller))
    if engine == 'uam':
        from uam_sim.uam_loop import uam_loop
        return loop_variant(uam_loop, tag, builtin=builtin)
    if engine != 'builtin':
        raise ValueError(f"engine = {engine!r}: only 'builtin' and 'uam' run a compiled loop")
    return loop_variant(kn.closed_loop, tag, builtin=builtin)


def _tick_entry(ctrl, obs, grid):
    args = (0, ctrl.step_fn, ctrl.P, ctrl.S, ctrl.uses_observer, _observer_record(obs), np.zeros(kn.SN_SIZE),
            grid, _blank_inputs(), new_outputs(), np.empty(4))
    return _entry(kn.robot_tick, ctrl, args)


def run_kernel(ctrl, obs, plant, grid, rec, through_pointer: bool = False):
    """One compiled closed loop over len(rec) ticks from the objects' current states; returns
    (status, tick) of :func:`uam_sim.kernels.closed_loop` (the objects' states advance).
    ``through_pointer``: the step called as a plugin's is, for a built-in too (see _entry)."""
    d = plant.dist
    sens = plant.sensors
    args = (ctrl.step_fn, ctrl.P, ctrl.S, ctrl.uses_observer,
            PlantRec(plant.pp, plant.arm_vec, d.weight, d.omega, d.phase, plant.rot_c, plant.rot_s),
            PlantState(plant.x, np.array(plant.tau_applied, dtype=float), plant.abuf),
            SensRec(sens.sp, sens.ss, sens.noise(rec.shape[0])), _observer_record(obs),
            grid if isinstance(grid, Grid) else Grid(*(np.ascontiguousarray(a) for a in
                                                       (grid.X_d, grid.Xd_d, grid.Xdd_d, grid.q_d))),
            _blank_inputs(), new_outputs(), rec)
    return _entry(kn.closed_loop, ctrl, args, through_pointer)(*args)


def result_from_record(rec: np.ndarray, case: str, controller: str, dt: float, meta: dict) -> SimResult:
    """SimResult of the rows of a closed_loop record (columns as kernels.REC_COLUMNS)."""
    cols, at = {}, 0
    for name, width in kn.REC_COLUMNS:
        cols[name] = np.ascontiguousarray(rec[:, at:at + width])
        at += width
    measured = {k: cols.pop(k) for k in ("q_meas", "qdot_meas", "F_e_meas")}
    return SimResult(case=case, controller=controller, t=np.arange(rec.shape[0]) * dt, meta=meta, **cols,
                     **measured)


def print_progress(k: int, n: int) -> None:  # pragma: no cover - cosmetic
    sys.stderr.write(f"\r  tick {k + 1}/{n}")
    if k == n - 1:
        sys.stderr.write("\n")
