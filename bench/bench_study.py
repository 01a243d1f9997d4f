#!/usr/bin/env python3
"""The study engine's throughput: runs per minute, scaling from 1 to 2 workers, scheduling
overhead per run, and the projected wall time of the published study on a 64-worker cluster.

    .venv/bin/python bench/bench_study.py [--seeds 4] [--duration S] [--json results/bench/study.json]

Workload: both cases x the three controllers x ``--seeds`` seeds of the nominal configuration
(full case duration unless ``--duration``), the runs of the published study's first scenario.
Each configuration gets a fresh, empty cache (nothing is skipped):

* serial: the engine in this process without Dask (``--scheduler serial``), the reference;
* local 1 and local 2: an embedded LocalCluster of 1 or 2 single-threaded worker processes,
  started before the clock (start-up is reported separately);
* per-run overhead: (wall x workers - the runs' own compute time) / runs, the time a worker
  spends on pickling, scheduling, transfer, the cache and waiting, per run (and, less robust
  on a shared machine, the 1-worker wall minus the serial wall, per run);
* task round trip: 200 empty tasks on the 2-worker cluster, wall / tasks.

Projection for the published study (config/study_paper.yaml) on W = 64 workers: its runs x
the mean compute time of one run here / W, plus its tasks x the measured task round trip
(the scheduler handles tasks one at a time), plus the cluster start-up measured here. It
assumes the cluster's cores run a run as fast as one of these (shared, noisy) cores and that
the runs' mix of cases and controllers is this workload's.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from benchlib import RESULTS, machine, write_json  # noqa: E402
from uam_control.config import PAPER_CASES as CASES, CONTROLLERS  # noqa: E402
from uam_sim import study  # noqa: E402


def _noop(x):
    return x


def workload(seeds: int, duration: float | None):
    st = study.parse_study({"name": "bench", "cases": list(CASES), "controllers": list(CONTROLLERS),
                            "seeds": {"first": 0, "count": seeds}, "duration": duration,
                            "scenarios": [{"name": "nominal"}]})
    return st, study.study_runs(st)


def timed(runs, scheduler, workers, log):
    t0 = time.perf_counter()
    ex = study.Executor(scheduler, workers)
    startup = time.perf_counter() - t0
    try:
        # warm every worker (imports, first calls) on each case and controller, outside the clock
        warm = study.make_runs("tuned", [runs[0].scenario], list(CASES), list(CONTROLLERS),
                               list(range(900, 900 + max(1, ex.n_workers))), 0.05)
        with tempfile.TemporaryDirectory() as d:
            wc = study.Cache(Path(d) / "w.jsonl")
            study.execute(warm, wc, ex, batch=1, quiet=True)
            wc.close()
        with tempfile.TemporaryDirectory() as d:
            cache = study.Cache(Path(d) / "c.jsonl")
            t1 = time.perf_counter()
            info = study.execute(runs, cache, ex, quiet=True)
            wall = time.perf_counter() - t1
            compute = sum(cache.get(r.key).get("wall", 0.0) for r in runs)
            results = {r.key: cache.get(r.key)["metrics"] for r in runs}
            cache.close()
        rt = None
        if ex.client is not None:
            ex.client.gather([ex.client.submit(_noop, i, pure=False) for i in range(50)])  # warm
            futs = [ex.client.submit(_noop, i, pure=False) for i in range(200)]
            t2 = time.perf_counter()
            ex.client.gather(futs)
            rt = (time.perf_counter() - t2) / 200
    finally:
        ex.close()
    out = {"scheduler": scheduler or "local", "workers": ex.n_workers, "runs": len(runs),
           "tasks": info["tasks"], "batch": info["batch"], "wall_s": wall, "startup_s": startup,
           "compute_s": compute, "runs_per_min": 60 * len(runs) / wall,
           "task_round_trip_s": rt}
    log(f"  {out['scheduler']:6s} x{out['workers']}: {len(runs)} runs in {wall:.1f} s "
        f"({out['runs_per_min']:.1f} runs/min, {info['tasks']} tasks of <= {info['batch']}), "
        f"start-up {startup:.2f} s, compute {compute:.1f} s"
        + (f", empty-task round trip {1e3 * rt:.2f} ms" if rt else ""))
    return out, results


def paper_size(path: Path) -> dict:
    """Runs and tasks of the published spec (counted from its YAML if it does not validate
    yet, e.g. while its realism keys are placeholders)."""
    try:
        st = study.load_study(path)
        n = len(study.study_runs(st))
        how = "validated"
    except study.StudyError as exc:
        data = yaml.safe_load(path.read_text())
        n = 0
        for sc in data["scenarios"]:
            cells = 1
            for vals in (sc.get("sweep") or {}).values():
                cells *= len(vals)
            seeds = sc.get("seeds", data["seeds"])
            ns = seeds["count"] if isinstance(seeds, dict) else len(seeds)
            n += cells * len(sc.get("cases", data["cases"])) * len(data["controllers"]) * ns
        how = f"counted from the YAML (spec does not validate yet: {exc})"
    return {"runs": n, "how": how}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--duration", type=float, default=None, help="s (default: the cases' own)")
    ap.add_argument("--workers-projected", type=int, default=64)
    ap.add_argument("--json", type=Path, default=RESULTS / "study.json")
    a = ap.parse_args(argv)

    def log(s):
        print(s, flush=True)

    st, runs = workload(a.seeds, a.duration)
    log(f"workload: {len(runs)} runs (2 cases x 3 controllers x {a.seeds} seeds, "
        f"duration {'the case' if a.duration is None else a.duration} s)")
    serial, r0 = timed(runs, "serial", None, log)
    local1, r1 = timed(runs, None, 1, log)
    local2, r2 = timed(runs, None, 2, log)
    assert r0 == r1 == r2, "the engine gave different numbers on different executors"
    n = len(runs)
    # time a worker spends on something else than a run, per run: (wall x workers - compute)
    overhead = (local1["wall_s"] - local1["compute_s"]) / n
    overhead_2 = (2 * local2["wall_s"] - local2["compute_s"]) / n
    overhead_vs_serial = (local1["wall_s"] - serial["wall_s"]) / n
    scaling = serial["wall_s"] / local2["wall_s"], local1["wall_s"] / local2["wall_s"]
    t_run = serial["compute_s"] / n
    size = paper_size(ROOT / "config" / "study_paper.yaml")
    W = a.workers_projected
    per_task = max(1, min(study.MAX_BATCH, int(study.TASK_TARGET_S / t_run)))
    tasks = math.ceil(size["runs"] / per_task)
    rt = local2["task_round_trip_s"] or 0.0
    proj = size["runs"] * t_run / W + tasks * rt + local2["startup_s"]
    proj_here = size["runs"] * (local2["wall_s"] / n)
    log(f"runs per minute on 2 workers: {local2['runs_per_min']:.1f} (1 worker "
        f"{local1['runs_per_min']:.1f}, serial {serial['runs_per_min']:.1f})")
    log(f"speed-up 1 -> 2 workers: {scaling[1]:.2f}x (serial -> 2 workers {scaling[0]:.2f}x)")
    log(f"overhead per run (wall x workers - compute) / runs: 1 worker {1e3 * overhead:.1f} ms, "
        f"2 workers {1e3 * overhead_2:.1f} ms (with the tail's idle worker); 1-worker wall - "
        f"serial wall: {1e3 * overhead_vs_serial:.0f} ms per run (includes the run-time noise); "
        f"mean compute per run {1e3 * t_run:.0f} ms; empty-task round trip {1e3 * rt:.2f} ms")
    log(f"published study: {size['runs']} runs ({size['how']})")
    log(f"  here (2 workers): {proj_here / 60:.1f} min; projected on {W} workers: "
        f"{proj / 60:.2f} min ({tasks} tasks)")
    write_json(a.json, {
        "machine": machine(), "workload": {"runs": n, "seeds": a.seeds, "duration": a.duration},
        "serial": serial, "local_1": local1, "local_2": local2,
        "speedup_1_to_2": scaling[1], "speedup_serial_to_2": scaling[0],
        "overhead_per_run_s": overhead, "overhead_per_run_2_workers_s": overhead_2,
        "wall_1_worker_minus_serial_per_run_s": overhead_vs_serial,
        "compute_per_run_s": t_run, "task_round_trip_s": rt,
        "paper_study": {**size, "here_2_workers_min": proj_here / 60,
                        "projected_workers": W, "projected_tasks": tasks,
                        "projected_min": proj / 60},
    })
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
