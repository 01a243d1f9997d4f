#!/usr/bin/env python3
"""The compiled core's two stack figures, side by side with e3e0e76 in one run.

    .venv/bin/python bench/bench_core_stack.py [--baseline e3e0e76] [--repeats 2]

The composed process (every node in one process, in-process hand-over), no recorder, case 2
FONTSM-DOB, 5 s, started as bench/bench_stack.py starts it (``sbs_nodes``), for the baseline
(unpacked with ``git archive``) and this tree, alternating:

* lockstep: simulated s per wall s (the plant's figures);
* realtime at 1 kHz: CPU time of the composed process per tick (ms), sampled from
  /proc/<pid>/stat over the running part of the run, and the share of commands back within
  1 ms.

Writes results/bench/core_stack.json. ROS isolation as in bench_stack.py (LOCALHOST, a
domain of each run's own; every process ended by pid).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import bench_stack as bs  # noqa: E402
from benchlib import machine, write_json  # noqa: E402


def _composed_module(tree: Path) -> str:
    if (tree / "uam_sim" / "ros" / "composed.py").is_file():
        return "uam_sim.ros.composed"
    return "uam_control.ros.composed"          # before the layering of issue 10


def measure(tree: Path, mode: str, work: Path) -> dict:
    bs.MODULES["composed"] = _composed_module(tree)
    return bs.sbs_nodes(tree, mode, "composed", 5.0, work, 300.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", default="e3e0e76")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "bench" / "core_stack.json")
    args = ap.parse_args(argv)
    mach = machine()
    print(f"load average {mach['loadavg_at_start']}", flush=True)
    res = {"baseline": {"lockstep": [], "realtime": []}, "current": {"lockstep": [], "realtime": []}}
    with tempfile.TemporaryDirectory(prefix="uam-core-stack-") as tmp:
        base = bs.extract_tree(args.baseline, Path(tmp) / "base")
        trees = {"baseline": base, "current": ROOT}
        for rep in range(args.repeats):
            for label, tree in trees.items():
                for mode in ("lockstep", "realtime"):
                    r = measure(tree, mode, Path(tmp) / f"{label}_{rep}")
                    res[label][mode].append(r)
                    cpu = r["cpu_ms_per_tick"].get("composed")
                    print(f"  {label:8s} {mode:8s} speed {r['speed']:.2f}x"
                          + (f", CPU {cpu:.3f} ms/tick" if cpu else "")
                          + (f", within 1 ms {r['within_1ms']:.1%}" if r.get("within_1ms") is not None else ""),
                          flush=True)

    def rng(vals, fmt):
        vals = [v for v in vals if v is not None]
        return "-" if not vals else (fmt.format(min(vals)) + "-" + fmt.format(max(vals)))
    print(f"\n{'figure':48s} {args.baseline:>14s} {'now':>14s}")
    for label, key, mode, fmt in (("composed lockstep, no recorder, x real time", "speed", "lockstep", "{:.2f}"),
                                  ("composed realtime, no recorder, CPU ms/tick", "cpu", "realtime", "{:.3f}"),
                                  ("composed realtime, no recorder, within 1 ms", "within_1ms", "realtime", "{:.1%}")):
        cells = []
        for who in ("baseline", "current"):
            runs = res[who][mode]
            vals = [r["cpu_ms_per_tick"].get("composed") for r in runs] if key == "cpu" else [r.get(key) for r in runs]
            cells.append(rng(vals, fmt))
        print(f"{label:48s} {cells[0]:>14s} {cells[1]:>14s}")
    write_json(args.json, {"bench": "core_stack", "machine": mach, "baseline": args.baseline, "results": res})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
