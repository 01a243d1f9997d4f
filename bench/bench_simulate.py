#!/usr/bin/env python3
"""In-process simulate(): simulated seconds per wall-clock second, per controller and case,
and where the time of one tick goes.

    .venv/bin/python bench/bench_simulate.py [--repeat 3] [--json results/bench/simulate.json]

Speed: each figure is the best of ``--repeat`` runs of ``simulate()`` over the full 5 s case
(set-up included: planning, fractional kernel fit, observer matrices), so background load
inflates it least; all twelve figures come from one run of this script, interleaved
(controller after controller, then again), so that load hits them alike.

Breakdown: the loop of ``simulate()`` re-run with a timer around each of its parts (plant
measure, observer step and command, controller step, plant RK4 step, the recording into
arrays), per tick, best of ``--repeat``; plus the set-up (plan, grid, objects). The timers
add about 0.1 us per part per tick.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from benchlib import machine, write_json  # noqa: E402
from uam_control.config import CASES, CONTROLLERS, load_config  # noqa: E402
from uam_control.controllers import Reference, make_controller  # noqa: E402
from uam_control.trajectory import plan_case  # noqa: E402
from uam_sim.arm import ArmModel  # noqa: E402
from uam_sim.plant import Plant  # noqa: E402
from uam_sim.simulate import make_observer, n_ticks, simulate  # noqa: E402

TARGET = 20.0
PARTS = ("plant_measure", "observer_step", "controller_step", "observer_command", "plant_step",
         "record")


def breakdown(cfg, case: str, controller: str) -> dict:
    """Seconds per tick of each part of simulate()'s loop (one run), and the set-up."""
    pc = time.perf_counter
    dt = cfg.simulation.dt
    N = n_ticks(cfg, case)
    t0 = pc()
    plan = plan_case(ArmModel(cfg.arm), cfg.case_params(case), name=case)
    t1 = pc()
    grid = plan.sample_grid(dt, (N - 1) * dt)
    t2 = pc()
    plant = Plant(cfg, plan.q_start)
    ctrl = make_controller(cfg, controller)
    ctrl.reset()
    obs = make_observer(cfg, ctrl.model)     # as simulate(): one model evaluation per tick
    t3 = pc()
    acc = dict.fromkeys(PARTS, 0.0)
    rec = {k: np.zeros((N, n)) for k, n in (("X", 2), ("Xr", 2), ("tau", 3), ("q", 3),
                                             ("phi_hat", 2), ("s", 2), ("u", 2), ("F_e", 2))}
    for k in range(N):
        a = pc()
        m = plant.measure()
        b = pc()
        _, phi_hat = obs.step(m["q"], m["qd"], m["Xdd"])
        c = pc()
        ref = Reference(grid.X_d[k], grid.Xd_d[k], grid.Xdd_d[k], grid.q_d[k])
        tau = ctrl.step(m["q"], m["qd"], m["F_e"], ref, phi_hat=phi_hat)
        d = pc()
        obs.command(tau)
        e = pc()
        info = ctrl.info
        # a stand-in of simulate()'s 16 array writes per tick (8 here, doubled below)
        rec["X"][k] = m["X"]
        rec["Xr"][k] = info["X_r"]
        rec["tau"][k] = tau
        rec["q"][k] = m["q"]
        rec["phi_hat"][k] = phi_hat
        rec["s"][k] = info.get("s", np.zeros(2))
        rec["u"][k] = info["u"]
        rec["F_e"][k] = m["F_e"]
        f = pc()
        if k < N - 1:
            plant.step(tau)
        g = pc()
        acc["plant_measure"] += b - a
        acc["observer_step"] += c - b
        acc["controller_step"] += d - c
        acc["observer_command"] += e - d
        acc["record"] += 2 * (f - e)
        acc["plant_step"] += g - f
    per_tick = {p: v / N for p, v in acc.items()}
    per_tick["total"] = sum(per_tick.values())
    return {"per_tick_s": per_tick, "setup_s": {"plan": t1 - t0, "grid": t2 - t1, "objects": t3 - t2},
            "ticks": N}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "bench" / "simulate.json")
    args = ap.parse_args(argv)
    cfg = load_config()
    mach = machine()
    print(f"machine: {mach['cpu']}, {mach['cores']} cores, Python {mach['python']}, "
          f"load average {mach['loadavg_at_start']}")
    walls = {(case, c): [] for case in CASES for c in CONTROLLERS}
    sims = {}
    for _ in range(args.repeat):          # interleaved: load hits every row alike
        for case in CASES:
            for c in CONTROLLERS:
                t0 = time.perf_counter()
                r = simulate(cfg, case=case, controller=c)
                walls[(case, c)].append(time.perf_counter() - t0)
                sims[(case, c)] = r.meta["sim_time"]
    rows = []
    print(f"\n{'case':6s} {'controller':11s} {'sim s':>6s} {'wall s':>7s} {'x real time':>11s}  (target >= {TARGET:g})")
    for (case, c), w in walls.items():
        best = min(w)
        rows.append({"case": case, "controller": c, "sim_s": sims[(case, c)], "wall_s_best": best,
                     "wall_s_all": w, "realtime_factor": sims[(case, c)] / best})
        print(f"{case:6s} {c:11s} {sims[(case, c)]:6.1f} {best:7.2f} {sims[(case, c)] / best:11.2f}")

    print("\nper tick (us), best of", args.repeat)
    print(f"{'case':6s} {'controller':11s} " + " ".join(f"{p:>16s}" for p in PARTS + ("total",))
          + f" {'setup ms':>9s}")
    parts = []
    for case in CASES:
        for c in CONTROLLERS:
            runs = [breakdown(cfg, case, c) for _ in range(args.repeat)]
            best = min(runs, key=lambda r: r["per_tick_s"]["total"])
            best["case"], best["controller"] = case, c
            parts.append(best)
            pt = best["per_tick_s"]
            print(f"{case:6s} {c:11s} " + " ".join(f"{1e6 * pt[p]:16.1f}" for p in PARTS + ("total",))
                  + f" {1e3 * sum(best['setup_s'].values()):9.1f}")
    write_json(args.json, {"bench": "simulate", "machine": mach, "target": TARGET,
                           "repeat": args.repeat, "rows": rows, "breakdown": parts})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
