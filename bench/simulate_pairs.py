#!/usr/bin/env python3
"""simulate() of two codes in pairs, run next to each other in time (one run, one machine).

    .venv/bin/python bench/simulate_pairs.py [--baseline 955e79d] [--against REV] [--pairs 16] \
        [--engine builtin|mujoco|uam] [--controllers A,B] [--cases case1,case2] \
        [--json docs/data/registry/6_simulate_pairs.json]

Why pairs: on these machines a process runs its kernels at one of a few speeds (52 to 80 ms
for the same 5 s run), kept for seconds and then changed, pinned to one CPU or not, with or
without address randomisation. Best-of-N over separate processes then compares the speeds
the processes happened to draw more than the codes. Here each code runs in a process of its
own (its tree extracted with ``git archive``, first on sys.path, its kernels compiled or
loaded before timing), both alive at once, and they take turns: one 5 s run of A, one of B
(the order swapped every pair), so that the two runs of a pair meet the same machine. The
figure is the ratio B/A of each pair: its median and quartiles over the pairs, per case and
controller; for the full call (set-up included) and for the compiled closed loop alone
(``uam_sim.simulate.run_kernel``).

``--baseline`` is A, ``--against`` B (default: this working tree, as it is).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
import textwrap
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
from benchlib import machine, write_json  # noqa: E402

CASES = ("case1", "case2")
CONTROLLERS = ("fontsm_dob", "fontsm", "pd_leso")

#: One code's side: loads it, runs one short case per controller, then one full run per line
#: read ("case controller"), answering [total s, closed loop s].
WORKER = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, sys.argv[1])
    from uam_control.config import load_config
    import uam_sim.simulate as S
    cfg = load_config()
    inner, spent = S.run_kernel, []
    def timed(*a, **k):
        t0 = time.perf_counter()
        try:
            return inner(*a, **k)
        finally:
            spent.append(time.perf_counter() - t0)
    S.run_kernel = timed
    engine = sys.argv[2]
    for c in sys.argv[3].split(","):
        S.simulate(cfg, case="case2", controller=c, duration=0.01, engine=engine)
    print(json.dumps({"ready": S.__file__}), flush=True)
    for line in sys.stdin:
        case, c = line.split()
        spent.clear()
        t0 = time.perf_counter()
        r = S.simulate(cfg, case=case, controller=c, engine=engine)
        # the closed loop: the compiled kernel's call, or (engine mujoco, uam) the tick loop's
        print(json.dumps([time.perf_counter() - t0, spent[0] if spent else r.meta["wall_time"]]), flush=True)
""")


def _extract(rev: str, into: Path) -> Path:
    blob = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "uam_control", "uam_sim", "config"],
                          check=True, capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(blob)) as tar:
        tar.extractall(into, filter="data")
    return into


class Side:
    def __init__(self, tree: Path, engine: str = "builtin", controllers=CONTROLLERS):
        self.p = subprocess.Popen([sys.executable, "-c", WORKER, str(tree), engine, ",".join(controllers)],
                                  stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True, cwd=tempfile.gettempdir())
        ready = json.loads(self.p.stdout.readline())
        if not str(ready["ready"]).startswith(str(tree)):
            raise SystemExit(f"{tree}: the worker imported {ready['ready']}, not that tree")

    def run(self, case: str, c: str) -> list:
        self.p.stdin.write(f"{case} {c}\n")
        self.p.stdin.flush()
        return json.loads(self.p.stdout.readline())

    def close(self):
        self.p.stdin.close()
        self.p.wait(timeout=60)


def _quartiles(v: list) -> dict:
    q = statistics.quantiles(v, n=4)
    return {"median": statistics.median(v), "q1": q[0], "q3": q[2]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="955e79d")
    ap.add_argument("--against", default=None, help="a revision (default: the working tree)")
    ap.add_argument("--pairs", type=int, default=16)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--engine", default="builtin", help="the plant: builtin (the compiled loop), mujoco or uam "
                    "(the whole aircraft); with mujoco and uam 'closed loop' is the run's "
                    "meta['wall_time'], its tick loop")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma-separated")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated")
    args = ap.parse_args(argv)
    controllers, cases = args.controllers.split(","), args.cases.split(",")
    m = machine()
    m["git_commit"] = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                     capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        a_tree = _extract(args.baseline, Path(tmp) / "a")
        b_tree = _extract(args.against, Path(tmp) / "b") if args.against else ROOT
        a, b = Side(a_tree, args.engine, controllers), Side(b_tree, args.engine, controllers)
        rows = []
        try:
            for case in cases:
                for c in controllers:
                    pairs = []
                    for i in range(args.pairs):
                        first, second = (a, b) if i % 2 == 0 else (b, a)
                        got = {id(first): first.run(case, c)}
                        got[id(second)] = second.run(case, c)
                        pairs.append({"a": got[id(a)], "b": got[id(b)]})
                    total = [p["b"][0] / p["a"][0] for p in pairs]
                    loop = [p["b"][1] / p["a"][1] for p in pairs]
                    row = {"run": f"{case}/{c}", "total": _quartiles(total), "loop": _quartiles(loop),
                           "a_min_ms": 1e3 * min(p["a"][0] for p in pairs),
                           "b_min_ms": 1e3 * min(p["b"][0] for p in pairs), "pairs": pairs}
                    rows.append(row)
                    print(f"{row['run']}: B/A total {row['total']['median']:.3f} "
                          f"[{row['total']['q1']:.3f}, {row['total']['q3']:.3f}], closed loop "
                          f"{row['loop']['median']:.3f} [{row['loop']['q1']:.3f}, "
                          f"{row['loop']['q3']:.3f}]", flush=True)
        finally:
            a.close()
            b.close()
    if args.json:
        write_json(args.json, {"bench": "simulate_pairs", "machine": m, "engine": args.engine, "baseline": args.baseline,
                               "against": args.against or f"{m['git_commit']} (working tree)",
                               "pairs": args.pairs, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
