#!/usr/bin/env python3
"""The coupled aircraft's speed in-process: simulate(engine='uam') of Case 2, x real time.

    .venv/bin/python bench/bench_coupled.py [--controller NAME ...] [--repeat N] [--hover]

For each controller (default: every registered one) the best of ``--repeat`` runs (default 2)
of case 2 (5 s simulated): wall time of the closed loop (``meta['wall_time']``: the plant's
construction, MuJoCo's compile and the cfunc are before it) and simulated time / wall time.
``--hover`` adds the hovering MuJoCo engine's figure beside it, measured in the same process.
The load average is printed with the figures: timing on a machine shared with other work is
lower than on a quiet one (docs/decisions.md §2d); compare figures from one run only.
Target of issue 20: >= 10x real time.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(os.environ.get("UAM_CODE_ROOT", Path(__file__).resolve().parent.parent))))

from uam_control import registry  # noqa: E402
from uam_control.config import load_config  # noqa: E402
from uam_sim.simulate import simulate  # noqa: E402


def best(cfg, controller: str, engine: str, repeat: int) -> float:
    """The shortest closed-loop wall time (s) of ``repeat`` runs of case 2."""
    return min(simulate(cfg, case="case2", controller=controller, engine=engine).meta["wall_time"]
               for _ in range(repeat))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", action="append", help="controller (repeatable; default: all registered)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--hover", action="store_true", help="also the hovering MuJoCo engine")
    a = ap.parse_args(argv)
    cfg = load_config()
    sim_time = cfg.case2.duration
    names = a.controller or registry.names()
    print(f"case 2, {sim_time:g} s simulated; load average at start {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores")
    for name in names:
        w = best(cfg, name, "uam", a.repeat)
        line = f"  {name:12s} uam: {w:6.2f} s wall, {sim_time / w:5.2f} x real time"
        if a.hover:
            h = best(cfg, name, "mujoco", a.repeat)
            line += f"   (hovering mujoco: {h:6.2f} s, {sim_time / h:5.2f} x)"
        print(line, flush=True)
    print(f"load average at end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
