"""In-process closed loop: the reference every ROS run is checked against.

One tick k (t_k = k dt), in the same order as the node stack in lockstep mode:

1. the plant reports its state at t_k (joint states, contact force, acceleration);
2. the observer updates with it (and the torque commanded at tick k-1) and reports Phi_hat_k;
3. the planner's reference at t_k and the measurements go to the controller, which returns
   tau_k;
4. the plant applies delta(tau_k) over [t_k, t_k+1).

:func:`simulate` runs the built-in plant's loop as one compiled kernel; :func:`simulate_ticks`
runs the same loop tick by tick in Python over the objects' APIs (the plant's
measure/actuate/advance, the observer's and the controller's step), for a plant the kernel
cannot call: ``engine='mujoco'`` (:class:`uam_sim.mujoco_plant.MujocoPlant`).
"""
from __future__ import annotations

import sys
import time
from typing import Callable

import numpy as np

from uam_control.config import Config, load_config
from uam_control.controllers import make_controller
from uam_control.observer import make_observer  # noqa: F401 - re-exported, as before
from uam_control.result import SimResult
from uam_control.trajectory import case_plan, n_ticks  # noqa: F401 - n_ticks re-exported
from uam_sim import kernels as kn
from uam_sim.plant import Plant, make_plant

#: Why closed_loop stopped early, by its status code.
FAILURES = {1: "singular arm configuration at the controller (M_x not finite)",
            2: "singular arm configuration at the observer (M_x not finite)",
            3: "non-finite torque command", 4: "non-finite plant state"}


class RunDiverged(FloatingPointError):
    """A closed-loop run stopped before its end: a singular pose or a non-finite value."""

    def __init__(self, reason: str, tick: int, result: SimResult):
        super().__init__(f"{reason} at tick {tick} (t = {tick * result.dt if len(result.t) > 1 else 0:.3f} s)")
        self.reason, self.tick, self.result = reason, tick, result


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
    engine : 'builtin' or 'mujoco'
        The plant's dynamics; 'mujoco' runs :func:`simulate_ticks` (a Python loop).

    Returns
    -------
    SimResult
        Every signal at every tick (N = duration/dt + 1 samples).

    Raises
    ------
    RunDiverged
        The run stopped early; its ``result`` holds the ticks before the failure.
    """
    cfg = cfg or load_config()
    if engine != 'builtin':
        return simulate_ticks(cfg, case=case, controller=controller, duration=duration, engine=engine)
    case = case or cfg.case
    algorithm = controller or cfg.controller.algorithm
    dt = cfg.simulation.dt
    N = n_ticks(cfg, case, duration)

    plan = case_plan(cfg, case)
    plant = Plant(cfg, plan.q_start)
    ctrl = make_controller(cfg, algorithm)
    ctrl.reset()
    obs = make_observer(cfg, ctrl.model)
    grid = plan.sample_grid(dt, (N - 1) * dt)   # the planner node publishes this same grid
    rec = np.zeros((N, kn.REC_SIZE))
    if progress is not None:
        progress(0, N)
    t_wall = time.perf_counter()
    status, tick = run_kernel(ctrl, obs, plant, grid, rec)
    wall = time.perf_counter() - t_wall
    if progress is not None:
        progress(N - 1, N)
    meta = {"case": case, "controller": algorithm, "dt": dt, "seed": cfg.disturbance.seed,
            "torque_limit": list(cfg.transmission.torque_limit), "wall_time": wall,
            "sim_time": (N - 1) * dt}
    n = N if status == 0 else tick
    result = result_from_record(rec[:n], case, algorithm, dt, meta)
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
    from uam_control.controllers import Reference
    cfg = cfg or load_config()
    case = case or cfg.case
    algorithm = controller or cfg.controller.algorithm
    dt = cfg.simulation.dt
    N = n_ticks(cfg, case, duration)
    plan = case_plan(cfg, case)
    plant = make_plant(cfg, plan.q_start, engine)
    ctrl = make_controller(cfg, algorithm)
    ctrl.reset()
    obs = make_observer(cfg, ctrl.model) if ctrl.uses_observer else None
    grid = plan.sample_grid(dt, (N - 1) * dt)
    rec = np.zeros((N, kn.REC_SIZE))
    meta = {"case": case, "controller": algorithm, "dt": dt, "seed": cfg.disturbance.seed,
            "torque_limit": list(cfg.transmission.torque_limit), "engine": engine,
            "sim_time": (N - 1) * dt}
    t_wall = time.perf_counter()
    k, status = 0, 0
    try:
        for k in range(N):
            m = plant.measure()
            phi = None
            if obs is not None:
                try:
                    _, phi = obs.step(m["q"], m["qd"], m["Xdd"])
                except ValueError:
                    status = 2
                    break
            ref = Reference(grid.X_d[k], grid.Xd_d[k], grid.Xdd_d[k], grid.q_d[k])
            try:
                tau = ctrl.step(m["q"], m["qd"], m["F_e"], ref, phi_hat=phi)
            except ValueError:
                status = 1 if np.isfinite(m["q"]).all() else 3
                break
            if not np.isfinite(tau).all():
                status = 3
                break
            if obs is not None:
                obs.command(tau)
            info = ctrl.info
            ua = plant.actuate(tau)
            d = m["disturbance"]
            r = rec[k]
            for name, value in (("X", m["X"]), ("Xdot", m["Xd"]), ("Xd", grid.X_d[k]), ("Xr", info["X_r"]),
                                ("u", info["u"]), ("tau", tau), ("tau_applied", ua), ("F_e", m["F_e_true"]),
                                ("q", m["q_true"]), ("qdot", m["qd_true"]), ("theta", m["theta_true"]),
                                ("q_ref", grid.q_d[k]), ("disturbance", d[0:2]), ("base_accel", d[2:4]),
                                ("phi_hat", phi if phi is not None else info["phi_hat"]), ("s", info["s"]),
                                ("q_meas", m["q"]), ("qdot_meas", m["qd"]), ("F_e_meas", m["F_e"])):
                at = _REC_AT[name]
                r[at:at + len(value)] = value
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
    result = result_from_record(rec[:n], case, algorithm, dt, meta)
    if status != 0:
        raise RunDiverged(FAILURES[status], k, result)
    return result


#: Column of each field in a closed_loop record.
_REC_AT = {}
_at = 0
for _name, _width in kn.REC_COLUMNS:
    _REC_AT[_name] = _at
    _at += _width
del _at


def run_kernel(ctrl, obs, plant, grid, rec):
    """One compiled closed loop over len(rec) ticks from the objects' current states; returns
    (status, tick) of :func:`uam_sim.kernels.closed_loop` (the objects' states advance)."""
    d = plant.dist
    ua = np.array(plant.tau_applied, dtype=float)
    sens = plant.sensors
    return kn.closed_loop(ctrl.ALG, plant.pp, plant.arm_vec, d.weight, d._omega, d.phase, plant.rot_c,
                          plant.rot_s, plant.x, ua,
                          plant.abuf, sens.sp, sens.ss, sens.noise(rec.shape[0]),
                          obs.model.vector, obs.gamma, obs.dt, obs.form == "paper", obs._limit, obs.state,
                          *ctrl.kernel_args()[1:],
                          np.ascontiguousarray(grid.X_d), np.ascontiguousarray(grid.Xd_d),
                          np.ascontiguousarray(grid.Xdd_d), np.ascontiguousarray(grid.q_d), rec)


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
