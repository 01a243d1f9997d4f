#!/usr/bin/env python3
"""Guard for speed work on the core: simulate() must stay bit-identical.

    .venv/bin/python bench/check_bit_identical.py save  [results/bench/reference_sim.npz]   # before a change
    .venv/bin/python bench/check_bit_identical.py check [results/bench/reference_sim.npz]   # after it

Runs both cases x the three controllers with ``load_config()`` defaults and saves, or
compares with ``np.array_equal``, every array of ``SimResult.ARRAY_FIELDS``; exit 1 naming
the arrays that differ. Not a benchmark (``make bench`` does not run it).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from uam_control.config import CASES, CONTROLLERS, load_config  # noqa: E402
from uam_control.result import SimResult  # noqa: E402
from uam_sim.simulate import simulate  # noqa: E402


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("save", "check"):
        print(__doc__, file=sys.stderr)
        return 2
    path = Path(argv[1]) if len(argv) > 1 else ROOT / "results" / "bench" / "reference_sim.npz"
    cfg = load_config()
    out = {}
    for case in CASES:
        for c in CONTROLLERS:
            t0 = time.perf_counter()
            r = simulate(cfg, case=case, controller=c)
            print(f"{case} {c}: {r.meta['sim_time'] / (time.perf_counter() - t0):.2f} x real time", flush=True)
            for f in SimResult.ARRAY_FIELDS:
                out[f"{case}/{c}/{f}"] = getattr(r, f)
    if argv[0] == "save":
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **out)
        print(f"saved {len(out)} arrays to {path}")
        return 0
    with np.load(path) as ref:
        keys = set(ref.files)
        bad = sorted(k for k in keys & set(out) if not np.array_equal(ref[k], out[k]))
    bad += sorted(keys ^ set(out))
    print("bit-identical" if not bad else f"DIFFER: {', '.join(bad)}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
