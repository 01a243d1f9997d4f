#!/usr/bin/env python3
"""Reading a recording back: ``uam-analyze``'s load of one session, side by side with an
older code of this repository.

    python bench/bench_analyze.py [--against 78fa7b4] [--repeats 3] [--seconds 60]
        [--recording PATH] [--json results/bench/analyze.json]

Without ``--recording`` it first records one session with this tree: ``uam-case --mode
realtime --processes composed`` (case 2, FONTSM-DOB) of ``--seconds`` simulated seconds,
the kind a soak makes. Then each tree loads it with ``uam_control.tools.analyze.
load_session`` in a process of its own, the trees in turn, ``--repeats`` times each, and
reports per tree the wall time of the load, the messages per second and the process's peak
resident memory (``ru_maxrss``). Every load also hashes what it rebuilt (each array of the
SimResult, its metrics, the run's figures, what was lost): the trees must give the same
bits, and the file says whether they did.

``--against``: a commit extracted with ``git archive`` and run from its own tree with this
venv (as bench/bench_stack.py does). Not a test: figures go to the JSON file, with the
machine, commit and load; keep it in docs/data/analyze and render it with
``bench/side_by_side.py docs/data/analyze``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
from bench_stack import extract_tree  # noqa: E402
from benchlib import local_ros_env, machine, write_json  # noqa: E402

#: run in a fresh process with the tree first on sys.path: one load, its figures as JSON
_CHILD = r"""
import dataclasses, hashlib, json, resource, sys, time
import numpy as np
t0 = time.perf_counter()
from uam_control.tools import analyze
a = analyze.load_session(sys.argv[1])
wall = time.perf_counter() - t0
h = hashlib.sha256()
r = a.result
for f in dataclasses.fields(r):
    v = getattr(r, f.name)
    if isinstance(v, np.ndarray):
        h.update(f.name.encode() + np.ascontiguousarray(v).tobytes())
h.update(json.dumps([a.metrics, a.run, a.lost, a.counts, a.cut_reasons, a.warnings],
                    sort_keys=True, default=str).encode())
print(json.dumps({'wall_s': wall, 'load_s': a.seconds, 'messages': a.messages,
                  'ticks': a.ticks, 'maxrss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  'digest': h.hexdigest(), 'module': analyze.__file__}))
"""


def record(seconds: float, out: Path) -> Path:
    cmd = [sys.executable, "-m", "uam_control.tools.launcher", "--case", "case2", "--controller",
           "fontsm_dob", "--mode", "realtime", "--processes", "composed", "--duration",
           f"{seconds:g}", "--no-plots", "--out", str(out)]
    print(f"bench_analyze: recording {seconds:g} s (realtime, composed) into {out}", flush=True)
    subprocess.run(cmd, env=local_ros_env(), check=True, stdout=subprocess.DEVNULL)
    return out / "case2_fontsm_dob" / "session.mcap"


def load(tree: Path | None, path: Path) -> dict:
    env = dict(local_ros_env())
    # this tree or the extracted one first on the path, never the installed copy of another
    # (and the tree as the working directory: ``python -c`` puts that first on sys.path)
    where = (tree or ROOT).resolve()
    env["PYTHONPATH"] = str(where)
    r = subprocess.run([sys.executable, "-c", _CHILD, str(path.resolve())], env=env,
                       capture_output=True, text=True, check=False, cwd=str(where))
    if r.returncode != 0:
        raise SystemExit(f"bench_analyze: the load failed in {where}:\n{r.stderr[-2000:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if not Path(out["module"]).resolve().is_relative_to(where):
        raise SystemExit(f"bench_analyze: the load in {where} ran {out['module']}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default="78fa7b4", help="the commit to compare with")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the session recorded")
    ap.add_argument("--recording", type=Path, help="load this recording instead of making one")
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "bench" / "analyze.json")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.seconds <= 0:
        ap.error("--repeats must be >= 1 and --seconds > 0")
    info = machine()
    with tempfile.TemporaryDirectory(prefix="bench_analyze_") as tmp:
        tmp = Path(tmp)
        path = args.recording or record(args.seconds, tmp / "rec")
        if not path.is_file():
            ap.error(f"{path}: no such file")
        trees = {args.against: extract_tree(args.against, tmp / "against"), "this tree": None}
        runs: dict[str, list[dict]] = {name: [] for name in trees}
        for i in range(args.repeats):
            for name, tree in trees.items():
                r = load(tree, path)
                runs[name].append(r)
                print(f"bench_analyze: {name:>10s} run {i + 1}: {r['wall_s']:.2f} s, "
                      f"{r['messages'] / r['load_s'] / 1e3:.1f} k messages/s, peak RSS "
                      f"{r['maxrss_mb']:.0f} MB, digest {r['digest'][:12]}", flush=True)
        size = path.stat().st_size
    digests = {r["digest"] for rs in runs.values() for r in rs}
    summary = {name: {"wall_s_min": min(r["wall_s"] for r in rs),
                      "wall_s_median": sorted(r["wall_s"] for r in rs)[len(rs) // 2],
                      "messages_per_s": max(r["messages"] / r["load_s"] for r in rs),
                      "maxrss_mb": max(r["maxrss_mb"] for r in rs)} for name, rs in runs.items()}
    first = next(iter(runs.values()))[0]
    print(f"bench_analyze: {first['messages']} messages, {first['ticks']} ticks, "
          f"{size / 2**20:.0f} MB; the same bits in every load: {len(digests) == 1}")
    write_json(args.json, {
        "bench": "analyze", "machine": info, "against": args.against, "repeats": args.repeats,
        "recording": {"seconds": args.seconds if args.recording is None else None,
                      "given": str(args.recording) if args.recording else None,
                      "bytes": size, "messages": first["messages"], "ticks": first["ticks"]},
        "same_bits": len(digests) == 1, "runs": runs, "summary": summary})
    return 0 if len(digests) == 1 else 1


if __name__ == "__main__":
    raise SystemExit(main())
