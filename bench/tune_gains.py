#!/usr/bin/env python3
"""Reproducible gain tuning: the same budget and objective for every built-in controller.

Procedure (docs/decisions.md, "Gains"):

* each controller gets the same number of closed-loop evaluations (``--budget``, default 48),
  the points of a scrambled Sobol sequence (seed 0) over log-scaled ranges of its own gains;
  the fractional order r and exponent beta stay at Table 2's 0.5, the x and z gains equal;
* every evaluation runs Case 2 in-process with a *tuning* disturbance realisation
  (seed = configured seed + 1000), so the reported results (configured seed) are not the
  realisation the gains were chosen on;
* objective: mean over the two axes of the RMSE of the tracking error Xr - X; a run that
  fails (non-finite state) or whose commanded torque is at 95% of its limit in more than 1%
  of the samples of any joint is rejected;
* the best point of each controller is written to ``config/profile_tuned.yaml`` with the
  objective and the cost of the search in its header.

Run:  python bench/tune_gains.py [--budget 48] [--out config/profile_tuned.yaml]
"""
from __future__ import annotations

import argparse
import os
import json
import math
import sys
import time
from pathlib import Path

# numpy's AVX-512 kernels off, before numpy, as uam_control sets them (docs/decisions.md
# section 42): the numbers of any tree compared here, old or new, on any x86-64 CPU
os.environ.setdefault('NPY_DISABLE_CPU_FEATURES', 'X86_V4 AVX512_ICL AVX512_SPR')

import numpy as np
from scipy.stats import qmc

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from uam_control.config import load_config  # noqa: E402
from uam_control.metrics import rmse, saturation_fraction  # noqa: E402
from uam_sim.simulate import simulate  # noqa: E402

from uam_control import registry  # noqa: E402

# log10 ranges per built-in controller, its registry entry's tuning space: (dotted parameter,
# low, high); x and z get the same value
SPACES = {name: [(key, float(lo), float(hi)) for key, (lo, hi) in registry.get(name).tuning.items()]
          for name in registry.names() if registry.is_builtin(name)}


def evaluate(cfg, controller: str, case: str = "case2") -> tuple[float, dict]:
    try:
        r = simulate(cfg, case=case, controller=controller)
    except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return math.inf, {"failed": str(exc).splitlines()[0][:120]}
    if not np.all(np.isfinite(r.X)):
        return math.inf, {"failed": "non-finite state"}
    sat = saturation_fraction(r.tau, np.array(cfg.transmission.torque_limit))
    e = rmse(r.tracking_error)
    info = {"rmse_x": float(e[0]), "rmse_z": float(e[1]), "sat_max": float(np.max(sat))}
    if np.max(sat) > 0.01:
        return math.inf, dict(info, failed="saturated")
    return float(np.mean(e)), info


def tune(controller: str, budget: int, base_cfg, log, skip=()) -> dict:
    space = [d for d in SPACES[controller] if d[0] not in skip]
    sampler = qmc.Sobol(d=len(space), scramble=True, seed=0)
    pts = sampler.random(budget)
    best = (math.inf, None, None)
    t0 = time.perf_counter()
    for i, p in enumerate(pts):
        values = {name: float(10 ** (math.log10(lo) + x * (math.log10(hi) - math.log10(lo))))
                  for (name, lo, hi), x in zip(space, p)}
        over = {k: [v, v] for k, v in values.items()}
        cfg = base_cfg.with_overrides(over)
        J, info = evaluate(cfg, controller)
        log(f"  {controller:10s} {i + 1:3d}/{budget} " + " ".join(f"{k.split('.')[-1]}={v:.4g}" for k, v in values.items())
            + (f"  J={J * 1e3:.5f} mm" if math.isfinite(J) else f"  rejected ({info.get('failed')})"))
        if J < best[0]:
            best = (J, values, info)
    return {"objective_m": best[0], "values": best[1], "info": best[2], "evaluations": budget,
            "wall_s": time.perf_counter() - t0}


def write_profile(path: Path, results: dict, budget: int, seed: int) -> None:
    lines = [
        "# Tuned gain profile, written by bench/tune_gains.py (do not edit by hand; re-run it).",
        f"# Procedure: {budget} Sobol points per controller over log ranges (bench/tune_gains.py SPACES),",
        f"# Case 2 in-process with the tuning disturbance seed {seed}; objective = mean RMSE of Xr - X",
        "# over x and z; runs with >1% torque saturation rejected. Result per controller:",
    ]
    for c, r in results.items():
        lines.append(f"#   {c}: objective {r['objective_m'] * 1e3:.5f} mm, {r['evaluations']} runs, "
                     f"{r['wall_s']:.0f} s wall")
    lines += ["/**:", "  ros__parameters:", "    controller:"]
    tree: dict = {}
    for c, r in results.items():
        if r["values"] is None:
            continue
        for name, v in r["values"].items():
            _, sect, key = name.split(".")
            tree.setdefault(sect, {})[key] = v
    for sect, kv in tree.items():
        lines.append(f"      {sect}:")
        for key, v in kv.items():
            lines.append(f"        {key}: [{v:.6g}, {v:.6g}]")
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=int, default=48, help="evaluations per controller (default 48)")
    ap.add_argument("--out", type=Path, default=ROOT / "config" / "profile_tuned.yaml")
    ap.add_argument("--controllers", nargs="+", default=list(SPACES), choices=list(SPACES))
    ap.add_argument("--json", type=Path, default=None, help="also write the full result as JSON")
    args = ap.parse_args(argv)
    base = load_config(profile=None)
    seed = base.disturbance.seed + 1000
    base = base.with_overrides({"disturbance.seed": seed})
    results = {}
    # A parameter two controllers share (controller.dob.gain: the one observer of a run) has one
    # value in the profile: the first controller that tunes it sets it, and the later ones are
    # tuned with that value and search only their own gains.
    fixed: dict[str, float] = {}
    for c in args.controllers:
        print(f"tuning {c} ({args.budget} evaluations)", file=sys.stderr)
        held = {k: v for k, v in fixed.items() if any(k == name for name, _, _ in SPACES[c])}
        if held:
            print(f"  {c}: " + ", ".join(f"{k} = {v:.6g}" for k, v in held.items())
                  + " as tuned before (shared)", file=sys.stderr)
        results[c] = tune(c, args.budget, base.with_overrides({k: [v, v] for k, v in held.items()}),
                          lambda s: print(s, file=sys.stderr, flush=True), skip=held)
        for k, v in (results[c]["values"] or {}).items():
            fixed.setdefault(k, v)
        r = results[c]
        print(f"{c}: best objective {r['objective_m'] * 1e3:.5f} mm with {r['values']} ({r['wall_s']:.0f} s)")
    write_profile(args.out, results, args.budget, seed)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2, default=float))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
