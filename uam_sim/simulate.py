"""In-process closed loop: the reference every ROS run is checked against.

One tick k (t_k = k dt), in the same order as the node stack in lockstep mode:

1. the plant reports its state at t_k (joint states, contact force, acceleration);
2. the observer updates with it (and the torque commanded at tick k-1) and reports Phi_hat_k;
3. the planner's reference at t_k and the measurements go to the controller, which returns
   tau_k;
4. the plant applies delta(tau_k) over [t_k, t_k+1).
"""
from __future__ import annotations

import sys
import time
from typing import Callable

import numpy as np

from uam_control.config import Config, load_config
from uam_control.controllers import Reference, make_controller
from uam_control.observer import DisturbanceObserver, NominalModel
from uam_control.result import SimResult
from uam_control.trajectory import plan_case
from uam_sim.arm import ArmModel
from uam_sim.plant import Plant


def make_observer(cfg: Config, model: NominalModel | None = None) -> DisturbanceObserver:
    """The observer of ``cfg``; ``model`` (the controller's, the same nominal model) is shared
    when given, so that its evaluation at the tick's (q, qd) is done once for both."""
    model = model or NominalModel(cfg.arm, cfg.transmission.motor_inertia)
    d = cfg.controller.dob
    return DisturbanceObserver(model, d.gain, cfg.simulation.dt, d.form, cfg.transmission.torque_limit)


def n_ticks(cfg: Config, case: str, duration: float | None = None) -> int:
    """Number of samples of a run: ticks 0..round(duration/dt), inclusive."""
    T = cfg.case_params(case).duration if duration is None else duration
    return int(round(T / cfg.simulation.dt)) + 1


def simulate(cfg: Config | None = None, *, case: str | None = None, controller: str | None = None,
             duration: float | None = None,
             progress: Callable[[int, int], None] | None = None) -> SimResult:
    """Run one case with one controller in-process.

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
        Called every 500 ticks.

    Returns
    -------
    SimResult
        Every signal at every tick (N = duration/dt + 1 samples).
    """
    cfg = cfg or load_config()
    case = case or cfg.case
    algorithm = controller or cfg.controller.algorithm
    cp = cfg.case_params(case)
    dt = cfg.simulation.dt
    N = n_ticks(cfg, case, duration)

    plan = plan_case(ArmModel(cfg.arm), cp, name=case)
    plant = Plant(cfg, plan.q_start)
    ctrl = make_controller(cfg, algorithm)
    ctrl.reset()
    obs = make_observer(cfg, ctrl.model)

    rec = {k: np.zeros((N, n)) for k, n in (
        ("X", 2), ("Xdot", 2), ("Xd", 2), ("Xr", 2), ("u", 2), ("tau", 3), ("tau_applied", 3),
        ("F_e", 2), ("q", 3), ("qdot", 3), ("theta", 3), ("q_ref", 3), ("disturbance", 2),
        ("base_accel", 2), ("phi_hat", 2), ("s", 2))}
    t_wall = time.perf_counter()
    grid = plan.sample_grid(dt, (N - 1) * dt)   # the planner node publishes this same grid
    for k in range(N):
        m = plant.measure()
        _, phi_hat = obs.step(m["q"], m["qd"], m["Xdd"])
        ref = Reference(grid.X_d[k], grid.Xd_d[k], grid.Xdd_d[k], grid.q_d[k])
        tau = ctrl.step(m["q"], m["qd"], m["F_e"], ref, phi_hat=phi_hat)
        obs.command(tau)
        info = ctrl.info
        rec["X"][k] = m["X"]
        rec["Xdot"][k] = m["Xd"]
        rec["Xd"][k] = ref.X_d
        rec["Xr"][k] = info["X_r"]
        rec["u"][k] = info["u"]
        rec["tau"][k] = tau
        rec["F_e"][k] = m["F_e"]
        rec["q"][k] = m["q"]
        rec["qdot"][k] = m["qd"]
        rec["theta"][k] = m["theta"]
        rec["q_ref"][k] = ref.q_d
        rec["disturbance"][k] = m["disturbance"][:2]
        rec["base_accel"][k] = m["disturbance"][2:]
        rec["phi_hat"][k] = phi_hat if ctrl.uses_observer else info.get("phi_hat", np.zeros(2))
        rec["s"][k] = info.get("s", np.zeros(2))
        if k < N - 1:
            plant.step(tau)
            rec["tau_applied"][k] = plant.tau_applied
        else:
            rec["tau_applied"][k] = plant.tau_max * np.tanh(tau / plant.tau_max)
        if progress is not None and (k % 500 == 0 or k == N - 1):
            progress(k, N)
    wall = time.perf_counter() - t_wall
    meta = {"case": case, "controller": algorithm, "dt": dt, "seed": cfg.disturbance.seed,
            "torque_limit": list(cfg.transmission.torque_limit), "wall_time": wall,
            "sim_time": (N - 1) * dt}
    return SimResult(case=case, controller=algorithm, t=np.arange(N) * dt, meta=meta, **rec)


def print_progress(k: int, n: int) -> None:  # pragma: no cover - cosmetic
    sys.stderr.write(f"\r  tick {k + 1}/{n}")
    if k == n - 1:
        sys.stderr.write("\n")
