#!/usr/bin/env python3
"""The numeric core, side by side with the code before the compiled core (one run, one machine).

    .venv/bin/python bench/bench_simulate.py [--baseline e3e0e76] [--repeat 3] [--json ...]

Both codes run from this venv: the baseline is extracted with ``git archive`` into a
temporary folder and measured in child processes with that folder first on sys.path, the
current tree likewise, interleaved (baseline, current, baseline, current ...) so that
background load hits both alike. Figures, each the best of ``--repeat``:

* ``simulate()``: simulated seconds per wall second of the full 5 s case, set-up included
  (planning, reference grid, objects), per case and controller, in a process that ran one
  short case before (its one-off start-up is the figure below);
* per tick, the object path the nodes run (plant.measure, observer.step, controller.step,
  observer.command, plant.step; one Python call each, as a node makes them);
* many runs: 5 s case-2 runs per minute on 2 worker processes (FONTSM-DOB, PD-LESO, FONTSM
  in turn, a new seed each, metrics included): the current code's ``uam_sim.batch.run_many``,
  the baseline's ``simulate()`` loop (it has no batch function); and on 1 worker;
* start-up of each node's core (import of the node module with rclpy, the core objects,
  the first tick), in a fresh process with the compile cache warm;
* compile cost (current code): every kernel compiled into an empty cache
  (``NUMBA_CACHE_DIR``), then loaded from it by a second process.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
from benchlib import machine, write_json  # noqa: E402

BASELINE = "e3e0e76"
CASES = ("case1", "case2")
CONTROLLERS = ("fontsm_dob", "fontsm", "pd_leso")
NODES = ("plant", "planner", "observer", "controller")

# ----------------------------------------------------------------------------- child side


def _simulate_speed() -> dict:
    """x real time of each run, set-up included, after one short run that pays this process's
    one-off costs (imports; for the compiled core, loading its kernels: see start-up)."""
    from uam_control.config import load_config
    from uam_sim.simulate import simulate
    cfg = load_config()
    for c in CONTROLLERS:
        simulate(cfg, case="case2", controller=c, duration=0.01)
    out = {}
    for case in CASES:
        for c in CONTROLLERS:
            t0 = time.perf_counter()
            r = simulate(cfg, case=case, controller=c)
            out[f"{case}/{c}"] = r.meta["sim_time"] / (time.perf_counter() - t0)
    return out


def _object_path(ticks=2000) -> dict:
    """us per tick of each per-tick call the nodes make (case 2, FONTSM-DOB)."""
    import numpy as np

    from uam_control.config import load_config
    from uam_control.controllers import Reference, make_controller
    from uam_sim.plant import Plant
    from uam_sim.simulate import make_observer
    try:
        from uam_control.trajectory import case_plan
        plan_of = case_plan
    except ImportError:                      # the baseline
        from uam_control.trajectory import plan_case
        from uam_sim.arm import ArmModel
        plan_of = lambda cfg, case: plan_case(ArmModel(cfg.arm), cfg.case_params(case), name=case)  # noqa: E731
    cfg = load_config()
    plan = plan_of(cfg, "case2")
    grid = plan.sample_grid(cfg.simulation.dt, ticks * cfg.simulation.dt)
    plant = Plant(cfg, plan.q_start)
    ctrl = make_controller(cfg, "fontsm_dob")
    ctrl.reset()
    obs = make_observer(cfg, ctrl.model)
    acc = np.zeros(5)
    pc = time.perf_counter
    for k in range(ticks):
        a = pc()
        m = plant.measure()
        b = pc()
        _, phi = obs.step(m["q"], m["qd"], m["Xdd"])
        c = pc()
        tau = ctrl.step(m["q"], m["qd"], m["F_e"], Reference(grid.X_d[k], grid.Xd_d[k], grid.Xdd_d[k],
                                                                grid.q_d[k]), phi_hat=phi)
        d = pc()
        obs.command(tau)
        e = pc()
        plant.step(tau)
        f = pc()
        acc += (b - a, c - b, d - c, e - d, f - e)
    names = ("plant_measure", "observer_step", "controller_step", "observer_command", "plant_step")
    out = {n: 1e6 * v / ticks for n, v in zip(names, acc)}
    out["total"] = sum(out.values())
    return out


def _runs_worker(args):
    code, n, first_seed = args
    sys.path.insert(0, code)
    import numpy as np
    t0 = time.perf_counter()
    try:
        from uam_sim.batch import RunSpec, run_many
        specs = [RunSpec("case2", CONTROLLERS[i % 3], first_seed + i) for i in range(n)]
        res = run_many(specs)
        ok = sum(r["status"] == "ok" for r in res)
    except ImportError:                      # the baseline: simulate() and the metrics, one by one
        from uam_control import metrics
        from uam_control.config import load_config
        from uam_sim.simulate import simulate
        ok = 0
        for i in range(n):
            cfg = load_config(overrides={"disturbance.seed": first_seed + i})
            r = simulate(cfg, case="case2", controller=CONTROLLERS[i % 3])
            e = r.Xr - r.X
            _ = (metrics.rmse(e), metrics.std(e), metrics.total_variation(r.u), np.abs(r.F_e).max())
            ok += 1
    return time.perf_counter() - t0, ok


def _many_runs(code: str, runs: int, workers: int) -> dict:
    """Runs per minute of ``workers`` processes, each given runs // workers specs (their start-up
    and their first, compiling or cache-loading, call excluded: one warm-up run each)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
        list(ex.map(_runs_worker, [(code, 1, 10_000 + w) for w in range(workers)]))   # warm-up
        t0 = time.perf_counter()
        res = list(ex.map(_runs_worker, [(code, runs // workers, 100 * w) for w in range(workers)]))
        wall = time.perf_counter() - t0
    done = sum(r[1] for r in res)
    return {"runs": done, "wall_s": wall, "runs_per_minute": 60.0 * done / wall, "workers": workers}


def child(args) -> int:
    code = args.code
    sys.path.insert(0, code)
    what = args.what
    if what == "simulate":
        out = _simulate_speed()
    elif what == "objects":
        out = _object_path()
    elif what == "many":
        out = _many_runs(code, args.runs, args.workers)
    else:
        raise SystemExit(f"unknown measurement {what!r}")
    print(json.dumps(out))
    return 0


# ----------------------------------------------------------------------------- parent side

_START_CODE = {
    # import the node module (rclpy with it), build its core objects, compute one tick
    "plant": """
from uam_sim.ros import plant_node
from uam_control.config import load_config
from uam_sim.plant import Plant
cfg = load_config(); plan = PLAN(cfg)
p = Plant(cfg, plan.q_start); p.measure(); p.step([0.0, 0.0, 0.0])
""",
    "planner": """
from uam_control.ros import planner_node
from uam_control.config import load_config
cfg = load_config(); plan = PLAN(cfg); plan.sample_grid(cfg.simulation.dt)
""",
    "observer": """
from uam_control.ros import observer_node
from uam_control.config import load_config
from uam_sim.simulate import make_observer
cfg = load_config(); plan = PLAN(cfg)
o = make_observer(cfg); o.step(plan.q_start, [0.0] * 3); o.command([0.0] * 3)
""",
    "controller": """
from uam_control.ros import controller_node
from uam_control.config import load_config
from uam_control.controllers import Reference, make_controller
cfg = load_config(); plan = PLAN(cfg); s = plan.sample(0.0)
c = make_controller(cfg); c.reset(); c.step(plan.q_start, [0.0] * 3, [0.0] * 2, Reference(s.X_d, s.Xd_d, s.Xdd_d, s.q_d), phi_hat=[0.0, 0.0])
""",
}
_PLAN = """
try:
    from uam_control.trajectory import case_plan as PLAN
except ImportError:
    from uam_control.trajectory import plan_case
    from uam_sim.arm import ArmModel
    PLAN = lambda cfg: plan_case(ArmModel(cfg.arm), cfg.case_params(), name=cfg.case)
"""


def _start_time(code: str, node: str, env: dict) -> float:
    prog = ("import sys, time\nt0 = time.perf_counter()\nsys.path.insert(0, %r)\n" % code + _PLAN
            + _START_CODE[node] + "\nprint(time.perf_counter() - t0)\n")
    r = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, env=env, timeout=300)
    if r.returncode != 0:
        raise RuntimeError(f"{node} start-up failed:\n{r.stderr}")
    return float(r.stdout.strip().splitlines()[-1])


def _run_child(code: str, what: str, env: dict, **kw) -> dict:
    argv = [sys.executable, str(Path(__file__).resolve()), "_child", code, what]
    for k, v in kw.items():
        argv += [f"--{k}", str(v)]
    r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=3600)
    if r.returncode != 0:
        raise RuntimeError(f"{what} on {code} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _compile_cost(code: str, env: dict) -> dict:
    with tempfile.TemporaryDirectory(prefix="uam-numba-cache-") as cache:
        e = dict(env, NUMBA_CACHE_DIR=cache)
        prog = ("import sys, time\nsys.path.insert(0, %r)\nt0 = time.perf_counter()\n"
                "from uam_sim.warmup import warm\nwarm(log=lambda s: None)\nprint(time.perf_counter() - t0)\n" % code)
        out = {}
        for label in ("compile_all_s", "load_all_s"):
            r = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, env=e, timeout=900)
            if r.returncode != 0:
                raise RuntimeError(r.stderr)
            out[label] = float(r.stdout.strip().splitlines()[-1])
    return out


def _best(values):
    return max(values)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd")
    c = sub.add_parser("_child")
    c.add_argument("code")
    c.add_argument("what")
    c.add_argument("--runs", type=int, default=0)
    c.add_argument("--workers", type=int, default=1)
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--runs", type=int, default=600, help="runs of the current code per many-runs figure")
    ap.add_argument("--baseline-runs", type=int, default=24, help="runs of the baseline per figure")
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "bench" / "simulate.json")
    args = ap.parse_args(argv)
    if args.cmd == "_child":
        return child(args)

    mach = machine()
    print(f"machine: {mach['cpu']}, {mach['cores']} cores, Python {mach['python']}, "
          f"load average {mach['loadavg_at_start']}", flush=True)
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    with tempfile.TemporaryDirectory(prefix="uam-baseline-") as tmp:
        blob = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline], check=True,
                              capture_output=True).stdout
        with tarfile.open(fileobj=BytesIO(blob)) as tf:
            tf.extractall(tmp, filter="data")
        codes = {"baseline": tmp, "current": str(ROOT)}
        # the current tree's kernels compiled once before any timing (a warm cache, as
        # `make install` leaves it)
        subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, %r)\n"
                        "from uam_sim.warmup import warm; warm(log=lambda s: None)" % str(ROOT)],
                       check=True, env=env)
        res = {k: {"simulate": [], "objects": [], "start": {n: [] for n in NODES}} for k in codes}
        for rep in range(args.repeat):
            for label, code in codes.items():
                print(f"  round {rep + 1}/{args.repeat}: {label} ...", flush=True)
                res[label]["simulate"].append(_run_child(code, "simulate", env))
                res[label]["objects"].append(_run_child(code, "objects", env))
                for n in NODES:
                    res[label]["start"][n].append(_start_time(code, n, env))
        many = {}
        for label, code in codes.items():
            n = args.runs if label == "current" else args.baseline_runs
            print(f"  many runs: {label} ...", flush=True)
            many[label] = {w: _run_child(code, "many", env, runs=n * w // 2, workers=w) for w in (2, 1)}
        compile_cost = _compile_cost(str(ROOT), env)
        res["baseline_dir"] = None

    # ---- report
    def sim_best(label, key):
        return max(r[key] for r in res[label]["simulate"])

    print(f"\nsimulate(), x real time (best of {args.repeat}; set-up included)")
    print(f"{'run':20s} {args.baseline:>10s} {'current':>10s} {'speed-up':>9s}")
    sim_rows = []
    for case in CASES:
        for c in CONTROLLERS:
            k = f"{case}/{c}"
            b, cur = sim_best("baseline", k), sim_best("current", k)
            sim_rows.append({"run": k, "baseline": b, "current": cur})
            print(f"{k:20s} {b:10.2f} {cur:10.1f} {cur / b:8.1f}x")
    print(f"\nthe nodes' per-tick calls, us per tick (case 2 FONTSM-DOB, best of {args.repeat})")
    parts = ("plant_measure", "observer_step", "controller_step", "observer_command", "plant_step", "total")
    obj = {label: {p: min(r[p] for r in res[label]["objects"]) for p in parts} for label in codes}
    print(f"{'call':18s} {args.baseline:>10s} {'current':>10s}")
    for p in parts:
        print(f"{p:18s} {obj['baseline'][p]:10.1f} {obj['current'][p]:10.1f}")
    print("\nmany runs: 5 s case-2 runs per minute")
    for w in (2, 1):
        b, cur = many["baseline"][w]["runs_per_minute"], many["current"][w]["runs_per_minute"]
        print(f"  {w} worker{'s' if w > 1 else ' '}: {args.baseline} {b:8.0f}   current {cur:8.0f}   ({cur / b:.0f}x)")
    print("\nstart-up of each node's core (import with rclpy, objects, first tick), s, best of", args.repeat)
    start = {label: {n: min(res[label]["start"][n]) for n in NODES} for label in codes}
    for n in NODES:
        print(f"  {n:10s} {args.baseline} {start['baseline'][n]:6.3f}   current {start['current'][n]:6.3f}"
              f"   ({start['current'][n] - start['baseline'][n]:+.3f})")
    print(f"\ncompile cost: every kernel into an empty cache {compile_cost['compile_all_s']:.1f} s, "
          f"loaded from the cache by a new process {compile_cost['load_all_s']:.2f} s")
    write_json(args.json, {"bench": "simulate", "machine": mach, "baseline": args.baseline,
                           "repeat": args.repeat, "simulate": sim_rows, "objects_us": obj,
                           "many_runs": {k: {str(w): v for w, v in d.items()} for k, d in many.items()},
                           "startup_s": start, "compile": compile_cost})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
