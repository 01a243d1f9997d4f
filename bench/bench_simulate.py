#!/usr/bin/env python3
"""In-process simulate(): simulated seconds per wall-clock second, per controller and case.

    python bench/bench_simulate.py [--repeat 3] [--json results/bench_simulate.json]

Each figure is the best of ``--repeat`` runs of a full 5 s case (set-up included: planning,
fractional kernel fit, observer matrices), so background load inflates it least.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from uam_control.config import CASES, CONTROLLERS, load_config  # noqa: E402
from uam_sim.simulate import simulate  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "bench_simulate.json")
    args = ap.parse_args(argv)
    cfg = load_config()
    rows = []
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")
    print(f"{'case':6s} {'controller':11s} {'sim s':>6s} {'wall s':>7s} {'x real time':>11s}")
    for case in CASES:
        for c in CONTROLLERS:
            walls = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                r = simulate(cfg, case=case, controller=c)
                walls.append(time.perf_counter() - t0)
            best = min(walls)
            sim = r.meta["sim_time"]
            rows.append({"case": case, "controller": c, "sim_s": sim, "wall_s_best": best,
                         "wall_s_all": walls, "realtime_factor": sim / best})
            print(f"{case:6s} {c:11s} {sim:6.1f} {best:7.2f} {sim / best:11.2f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"bench": "simulate", "rows": rows}, indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
