#!/usr/bin/env python3
"""The coupled aircraft's speed in-process: simulate(engine='uam') of Case 2, x real time.

    .venv/bin/python bench/bench_coupled.py [--controller NAME ...] [--repeat N] [--hover]
                                            [--json docs/data/coupled/NAME.json]

For each controller (default: every registered one) the best of ``--repeat`` runs (default 2,
taken round robin over the controllers and engines) of case 2 (5 s simulated): wall time of the closed loop (``meta['wall_time']``: the plant's
construction, MuJoCo's compile and the cfunc are before it) and simulated time / wall time.
``--hover`` adds the hovering MuJoCo engine's figure beside it, measured in the same process.
And MuJoCo's step alone, in each round: a tick's ``mj_step`` (the RK4 sub-steps, the passive
callback in place) of each engine, timed over ``--steps`` ticks from the start of case 2 with its
reset inputs held, the fastest over the rounds; 1 ms over it is the x real time a loop would reach if everything else took no time.
The load average is printed with the figures: timing on a machine shared with other work is
lower than on a quiet one (docs/benchmarks.md); compare figures from one run only.
``--json`` keeps every run's wall time with the machine, commit and load (benchlib), which
``bench/side_by_side.py`` renders into docs/benchmarks_coupled.md. Target: >= 10x real time.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(os.environ.get("UAM_CODE_ROOT", Path(__file__).resolve().parent.parent))))

import time  # noqa: E402

# uam_control before MuJoCo (which imports numpy): numpy's CPU dispatch as the package sets
# it, the kernels every run of the stack uses (docs/decisions.md, section 42)
from uam_control import registry  # noqa: E402

import mujoco  # noqa: E402

from benchlib import machine, write_json  # noqa: E402
from uam_control.config import load_config  # noqa: E402
from uam_sim.plant import make_plant  # noqa: E402
from uam_sim.simulate import setup_run, simulate  # noqa: E402


def walls(cfg, controller: str, engine: str, repeat: int) -> list[float]:
    """The closed-loop wall times (s) of ``repeat`` runs of case 2."""
    return [simulate(cfg, case="case2", controller=controller, engine=engine).meta["wall_time"]
            for _ in range(repeat)]


def mj_step_us(cfg, engine: str, steps: int) -> float:
    """Microseconds of one tick's ``mj_step`` of ``engine`` (its sub-steps and callback), the
    shortest of five blocks of ``steps // 5`` ticks from the start of case 2."""
    run = setup_run(cfg, "case2", "fontsm_dob", None)
    dyn = make_plant(cfg, run.plan.q_start, engine).dynamics
    dyn.reset()
    m, d, sub = dyn.model, dyn.data, dyn.substeps
    per = max(1, steps // 5)
    best = float("inf")
    prev = mujoco.get_mjcb_passive()
    mujoco.set_mjcb_passive(dyn._cb)      # the engine's callback, as in its own steps
    try:
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(per):
                mujoco.mj_step(m, d, sub)
            best = min(best, (time.perf_counter() - t0) / per)
    finally:
        mujoco.set_mjcb_passive(prev)
    return best * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", action="append", help="controller (repeatable; default: all registered)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--hover", action="store_true", help="also the hovering MuJoCo engine")
    ap.add_argument("--steps", type=int, default=5000, help="ticks of MuJoCo's step alone (default 5000)")
    ap.add_argument("--json", type=Path, help="write the figures here (docs/data/coupled/ keeps them)")
    a = ap.parse_args(argv)
    if a.repeat < 1:
        ap.error(f"--repeat {a.repeat}: must be at least 1")
    if a.steps < 5:
        ap.error(f"--steps {a.steps}: must be at least 5")
    cfg = load_config()
    sim_time = cfg.case2.duration
    names = a.controller or registry.names()
    for name in names:
        try:
            registry.get(name)  # an unknown name fails here, before any run
        except ValueError as exc:
            ap.error(str(exc))
    info = machine()
    rows = []
    print(f"case 2, {sim_time:g} s simulated; load average at start {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores")
    # round robin (every controller and engine once, then again): this machine runs a process
    # at one of a few speeds for seconds at a time, which would otherwise fall on all the runs
    # of one controller
    engines = ("uam", "mujoco") if a.hover else ("uam",)
    got = {(n, e): [] for n in names for e in engines}
    step = dict.fromkeys(engines, float("inf"))
    for _ in range(a.repeat):
        for name in names:
            for e in engines:
                got[name, e] += walls(cfg, name, e, 1)
        for e in engines:       # (in each round, the fastest kept)
            step[e] = min(step[e], mj_step_us(cfg, e, a.steps))
    for name in names:
        row = {"controller": name, "uam_s": got[name, "uam"]}
        w = min(row["uam_s"])
        line = f"  {name:12s} uam: {w:6.2f} s wall, {sim_time / w:5.2f} x real time"
        if a.hover:
            row["mujoco_s"] = got[name, "mujoco"]
            h = min(row["mujoco_s"])
            line += f"   (hovering mujoco: {h:6.2f} s, {sim_time / h:5.2f} x)"
        rows.append(row)
        print(line, flush=True)
    dt_us = cfg.simulation.dt * 1e6
    for e, us in step.items():
        print(f"  mj_step alone, {e}: {us:6.1f} us a tick, at most {dt_us / us:5.2f} x real time")
    print(f"load average at end {os.getloadavg()[0]:.1f}")
    if a.json:
        write_json(a.json, {"bench": "coupled", "machine": info, "loadavg_at_end": list(os.getloadavg()),
                            "case": "case2", "simulated_s": sim_time, "repeat": a.repeat,
                            "target_x_real_time": 10.0, "rows": rows, "dt_us": dt_us,
                            "substeps": cfg.simulation.substeps, "mj_step_ticks": a.steps,
                            "mj_step_us": step})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
