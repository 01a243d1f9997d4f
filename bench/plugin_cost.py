#!/usr/bin/env python3
"""What the plugin's path costs a controller per tick, against a built-in's (one process).

    .venv/bin/python bench/plugin_cost.py [--pairs 20] [--json docs/data/registry/9_plugin_cost.json]

A built-in's closed loop calls its step as a known function, compiled into the loop; a
plugin's calls the step through its function pointer (uam_sim.simulate.loop_variant). Both
loops are run here for the same built-in controller, so that the step, its records and its
arithmetic are the same and only the call differs: the compiled closed loop
(``run_kernel``) of case 2 (5 s) from a fresh set-up each time, the two ways in turn (the
order swapped every pair), in one process. Figures: microseconds per tick of each way
(median over the pairs) and the median of the per-pair differences and ratios. Both ways
give the same bits (checked here on every run).
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "bench"))
from benchlib import machine, write_json  # noqa: E402

CONTROLLERS = ("fontsm_dob", "fontsm", "pd_leso")


def _one(cfg, controller: str, through_pointer: bool):
    from uam_sim import kernels as kn
    from uam_sim.plant import Plant
    from uam_sim.simulate import run_kernel, setup_run
    run = setup_run(cfg, "case2", controller)
    plant = Plant(cfg, run.plan.q_start)
    rec = np.zeros((run.N, kn.REC_SIZE))
    t0 = time.perf_counter()
    status, _ = run_kernel(run.ctrl, run.obs, plant, run.grid, rec, through_pointer=through_pointer)
    wall = time.perf_counter() - t0
    if status != 0:
        raise SystemExit(f"{controller}: the run failed (status {status})")
    return wall / run.N * 1e6, rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    from uam_control.config import load_config
    import uam_sim
    if not Path(uam_sim.__file__).is_relative_to(ROOT):
        raise SystemExit(f"imported {uam_sim.__file__}, not this tree's")
    m = machine()
    m["git_commit"] = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                     capture_output=True, text=True).stdout.strip()
    cfg = load_config()
    rows = []
    for c in CONTROLLERS:
        for way in (False, True):          # compiled or loaded before timing
            _one(cfg, c, way)
        pairs = []
        for i in range(args.pairs):
            got = {}
            for way in ((False, True) if i % 2 == 0 else (True, False)):
                got[way] = _one(cfg, c, way)
            if not np.array_equal(got[False][1], got[True][1]):
                raise SystemExit(f"{c}: the two loops gave different records")
            pairs.append({"builtin_us": got[False][0], "pointer_us": got[True][0]})
        row = {"controller": c,
               "builtin_us": statistics.median(p["builtin_us"] for p in pairs),
               "pointer_us": statistics.median(p["pointer_us"] for p in pairs),
               "diff_us": statistics.median(p["pointer_us"] - p["builtin_us"] for p in pairs),
               "ratio": statistics.median(p["pointer_us"] / p["builtin_us"] for p in pairs),
               "pairs": pairs}
        rows.append(row)
        print(f"{c}: built-in {row['builtin_us']:.2f} us/tick, through the pointer "
              f"{row['pointer_us']:.2f} us/tick: +{row['diff_us']:.2f} us ({row['ratio']:.3f}x)",
              flush=True)
    if args.json:
        write_json(args.json, {"bench": "plugin_cost", "machine": m, "pairs": args.pairs, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
