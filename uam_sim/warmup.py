"""Compile every kernel once, into numba's on-disk cache: ``python -m uam_sim.warmup``.

numba compiles a kernel the first time it is called with a given set of argument types and
keeps the machine code next to the sources (uam_control.jit). A process that finds it there
loads it in milliseconds; one that does not compiles it (seconds). ``make install`` runs this
module after installing, so that the nodes, the tests and a study start warm; a user who
installs with pip alone pays the compilation once, in the first run.

Every path calls the kernels exactly as the package does (same argument types): the
in-process closed loop for each controller and observer form, and the per-tick objects the
nodes use (plant, observer, controllers, fractional operator, planner, saturation).
"""
from __future__ import annotations

import sys
import time

import numpy as np


def warm(log=print) -> float:
    """Run every kernel once; returns the wall time (s)."""
    t0 = time.perf_counter()
    from uam_control.config import CONTROLLERS, load_config
    from uam_control.controllers import Reference, make_controller
    from uam_control.fractional import FractionalIntegral
    from uam_control.trajectory import case_plan
    from uam_sim.plant import Plant, saturate
    from uam_sim.simulate import make_observer, simulate
    cfg = load_config()
    for form in ("auxiliary", "paper"):
        c = cfg.with_overrides({"controller.dob.form": form})
        for alg in CONTROLLERS:
            simulate(c, case="case2", controller=alg, duration=0.01)
    plan = case_plan(cfg, "case2")
    plant = Plant(cfg, plan.q_start)
    for alg in CONTROLLERS:
        ctrl = make_controller(cfg, alg)
        ctrl.reset()
        for form in ("auxiliary", "paper"):
            obs = make_observer(cfg.with_overrides({"controller.dob.form": form}), ctrl.model)
            m = plant.measure()
            _, phi = obs.step(m["q"], m["qd"], m["Xdd"])
            s = plan.sample(0.0)
            tau = ctrl.step(m["q"], m["qd"], m["F_e"], Reference(s.X_d, s.Xd_d, s.Xdd_d, s.q_d), phi_hat=phi)
            obs.command(tau)
            _ = ctrl.info
        plant.step(tau)
    plant.derivatives(0.0, plant.x, plant.tau_applied)
    # the MuJoCo engine with its Python callback: the kernels both of its callbacks run
    mj = Plant(cfg, plan.q_start, engine='mujoco', callback='python')
    mj.measure()
    mj.step(mj.tau_applied)
    # the coupled engine's autopilot and its compiled loop for each controller (its passive
    # callback is compiled once a process, uncached)
    from uam_sim.flight import FlightController
    FlightController(cfg, 1.0, [1.0, 1.0, 1.0], [0.0, 0.0, 9.81])
    for alg in CONTROLLERS:
        simulate(cfg, case="case2", controller=alg, duration=0.01, engine="uam")
    saturate(np.zeros(3), cfg.transmission.torque_limit)
    f = FractionalIntegral(0.5, cfg.simulation.dt, channels=2)
    for _ in range(3):
        f.step([1.0, 2.0])
    f.derivative_caputo(order=2)
    f.derivative_rl()
    wall = time.perf_counter() - t0
    log(f"uam_sim.warmup: every kernel compiled or loaded from the cache in {wall:.1f} s")
    return wall


def main(argv=None) -> int:
    warm(log=lambda s: print(s, file=sys.stderr))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
