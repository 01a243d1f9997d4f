#!/usr/bin/env python3
"""Guard for speed work on the core: do the six default runs keep their numbers?

    .venv/bin/python bench/check_bit_identical.py save  [FILE]   # before a change: the six runs
    .venv/bin/python bench/check_bit_identical.py check [FILE]   # after it: bit-identical?
    .venv/bin/python bench/check_bit_identical.py floor [--baseline REV]

``save``/``check`` run both cases x the three controllers with ``load_config()`` defaults and
save, or compare with ``np.array_equal``, every array of ``SimResult.ARRAY_FIELDS`` (FILE
defaults to results/bench/reference_sim.npz); exit 1 naming the arrays that differ.

``floor`` answers the question of a change that rounds differently (compiled arithmetic): is
the difference from the code at REV (default e3e0e76, the pure-Python core) within what
rounding alone moves in this closed loop? It extracts REV with ``git archive`` into a
temporary folder, runs its six runs there (same venv), and measures two floors on it:

* ``ulp_q0``: the first initial joint angle moved by one ulp (a single rounding at t = 0);
* ``ulp_tick``: the disturbance scaled by (1 + 2^-52) at every evaluation (one rounding
  at every tick, as a recompiled kernel has).

Then it runs this tree (its default ``fractional_difference: backward`` is the scheme of
REV) and prints, per run, the largest gripper difference (m), torque difference
(relative to the run's peak) and RMSE change (relative), the two floors beside them, and
the ratio of ours to the larger floor. A port that rounds differently in hundreds of
operations a tick cannot be expected to sit below a floor made by one rounding a tick, but
it must be of its order: exit 0 when every ratio is at most ``--factor`` (10), 1 otherwise.
Not a benchmark (``make bench`` does not run it).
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

# numpy's AVX-512 kernels off, before numpy, as uam_control sets them (docs/decisions.md
# section 42): the numbers of any tree compared here, old or new, on any x86-64 CPU
os.environ.setdefault('NPY_DISABLE_CPU_FEATURES', 'X86_V4 AVX512_ICL AVX512_SPR')

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CODE = Path(os.environ.get("UAM_CODE_ROOT", ROOT))
sys.path.insert(0, str(CODE))

from uam_control import config as _config  # noqa: E402
from uam_control.config import load_config  # noqa: E402

#: The paper's cases (a tree from before the hover case names them CASES).
CASES = getattr(_config, 'PAPER_CASES', _config.CASES)
from uam_control.config import CONTROLLERS as _REGISTERED  # noqa: E402
from uam_control.metrics import CONTROLLERS as _PAPER  # noqa: E402
from uam_control.result import SimResult  # noqa: E402

BASELINE = "e3e0e76"
#: The six runs are the paper's three controllers (the benchmark's baselines and plugins are
#: not in older trees' saved runs), in the registry's order.
CONTROLLERS = tuple(c for c in _REGISTERED if c in _PAPER)


def six_runs(overrides=None, perturb=None, log=print) -> dict:
    """{'case/controller/field': array} of the six default runs of the code on sys.path."""
    import uam_sim.simulate as S
    if perturb == "ulp_q0":
        base = S.Plant

        class Plant(base):
            def __init__(self, cfg, q0):
                q0 = np.array(q0, dtype=float)
                q0[0] = np.nextafter(q0[0], np.inf)
                super().__init__(cfg, q0)
        S.Plant = Plant
    elif perturb == "ulp_tick":
        import uam_sim.disturbance as D
        f = 1.0 + 2.0 ** -52
        ev, se = D.Disturbance.evaluate, D.Disturbance.series
        D.Disturbance.evaluate = lambda self, t: ev(self, t) * f
        D.Disturbance.series = lambda self, t: se(self, t) * f
    cfg = load_config(overrides=overrides or None)
    out = {}
    for case in CASES:
        for c in CONTROLLERS:
            t0 = time.perf_counter()
            r = S.simulate(cfg, case=case, controller=c)
            log(f"  {case} {c}: {r.meta['sim_time'] / (time.perf_counter() - t0):.1f} x real time")
            for fld in SimResult.ARRAY_FIELDS:
                out[f"{case}/{c}/{fld}"] = getattr(r, fld)
    return out


def differences(a: dict, b: dict) -> dict:
    """Per run: max |dX| (m), max |d tau_applied| / peak, max |d RMSE| / RMSE (x and z)."""
    res = {}
    for case in CASES:
        for c in CONTROLLERS:
            k = f"{case}/{c}"
            dX = float(np.abs(a[k + "/X"] - b[k + "/X"]).max())
            tb = b[k + "/tau_applied"]
            dtau = float(np.abs(a[k + "/tau_applied"] - tb).max() / np.abs(tb).max())
            ea, eb = a[k + "/Xr"] - a[k + "/X"], b[k + "/Xr"] - b[k + "/X"]
            ra, rb = np.sqrt(np.mean(ea ** 2, axis=0)), np.sqrt(np.mean(eb ** 2, axis=0))
            res[k] = {"X": dX, "tau": dtau, "rmse": float(np.abs(ra / rb - 1).max())}
    return res


def _child(args) -> int:
    out = six_runs(perturb=args.perturb, log=lambda s: print(s, file=sys.stderr))
    np.savez(args.out, **out)
    return 0


def floor(args) -> int:
    with tempfile.TemporaryDirectory(prefix="uam-baseline-") as tmp:
        blob = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline], check=True,
                              capture_output=True).stdout
        with tarfile.open(fileobj=BytesIO(blob)) as tf:
            tf.extractall(tmp, filter="data")
        runs = {}
        for perturb in ("none", "ulp_q0", "ulp_tick"):
            path = Path(tmp) / f"{perturb}.npz"
            print(f"{args.baseline} ({perturb}):", flush=True)
            env = dict(os.environ, UAM_CODE_ROOT=tmp)
            subprocess.run([sys.executable, str(Path(__file__).resolve()), "_child", str(path), perturb],
                           check=True, env=env)
            with np.load(path) as z:
                runs[perturb] = {k: z[k] for k in z.files}
    print("this tree:")
    ours = six_runs()
    d_ours = differences(ours, runs["none"])
    d_q0 = differences(runs["ulp_q0"], runs["none"])
    d_tick = differences(runs["ulp_tick"], runs["none"])
    print(f"\ndifference from {args.baseline} vs the rounding floor of {args.baseline} itself")
    print(f"{'run':20s} {'|dX| m':>9s} {'floor q0':>9s} {'tick':>9s}   {'|dtau|/peak':>11s} "
          f"{'q0':>8s} {'tick':>8s}   {'dRMSE rel':>9s} {'q0':>8s} {'tick':>8s}   ratio to floor")
    worst = 0.0
    for k in d_ours:
        o, a, b = d_ours[k], d_q0[k], d_tick[k]
        ratio = max(o[m] / max(a[m], b[m], 1e-300) for m in ("X", "tau", "rmse"))
        worst = max(worst, ratio)
        print(f"{k:20s} {o['X']:9.1e} {a['X']:9.1e} {b['X']:9.1e}   {o['tau']:11.1e} {a['tau']:8.1e} "
              f"{b['tau']:8.1e}   {o['rmse']:9.1e} {a['rmse']:8.1e} {b['rmse']:8.1e}   {ratio:5.2f}")
    ok_all = worst <= args.factor
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"baseline": args.baseline, "ours": d_ours, "floor_ulp_q0": d_q0,
                                               "floor_ulp_tick": d_tick, "worst_ratio": worst,
                                               "factor": args.factor}, indent=1))
    print(f"\nlargest ratio to the rounding floor: {worst:.2f} "
          + (f"(<= {args.factor:g}: of the order of the floor)" if ok_all else f"(> {args.factor:g}: NOT rounding)"))
    return 0 if ok_all else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("save", "check"):
        p = sub.add_parser(name)
        p.add_argument("file", nargs="?", default=str(ROOT / "results" / "bench" / "reference_sim.npz"))
    p = sub.add_parser("floor")
    p.add_argument("--baseline", default=BASELINE, help="git revision to compare with (default %(default)s)")
    p.add_argument("--json", default=str(ROOT / "results" / "bench" / "floor.json"))
    p.add_argument("--factor", type=float, default=10.0, help="largest ratio to the floor accepted")
    p = sub.add_parser("_child")
    p.add_argument("out")
    p.add_argument("perturb", choices=("none", "ulp_q0", "ulp_tick"))
    args = ap.parse_args(argv)
    if args.cmd == "_child":
        args.perturb = None if args.perturb == "none" else args.perturb
        return _child(args)
    if args.cmd == "floor":
        return floor(args)
    path = Path(args.file)
    out = six_runs()
    if args.cmd == "save":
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
