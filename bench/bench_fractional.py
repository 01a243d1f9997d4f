#!/usr/bin/env python3
"""Fractional operators: cost per step and memory at 5 thousand, 360 thousand and 3.6 million
samples of history (5 s, 6 min and 1 h at 1 kHz).

    .venv/bin/python bench/bench_fractional.py [--json results/bench/fractional.json] [--quick]

* streaming ``FractionalIntegral`` (sum of exponentials + 16-sample exact window): really
  stepped through the whole 3.6 million samples; its cost per step is timed in blocks of
  2000 steps at each checkpoint; memory: ``memory_nbytes()`` (its arrays) at each
  checkpoint, tracemalloc of its construction, and the growth of the process RSS since the
  first step (constant memory: no growth);
* full-memory ``FullMemoryIntegral`` (exact weights over the whole history, O(n) per step):
  its history is filled directly with n samples (3.6 million O(n) steps would take hours),
  then a few real steps are timed; memory as above.

Both are timed side by side in one run, at the controller's use (one channel per axis,
order mu = 1 - r of the tuned profile) and with two channels. ``--quick`` stops at 360
thousand samples (for a smoke run).
"""
from __future__ import annotations

import argparse
import gc
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from benchlib import machine, write_json  # noqa: E402
from uam_control.config import load_config  # noqa: E402
from uam_control.fractional import FractionalIntegral, FullMemoryIntegral  # noqa: E402

CHECKPOINTS = (5_000, 360_000, 3_600_000)
TARGET_US = 10.0


def _time_block(fn, n_steps: int, repeat: int = 5) -> float:
    """Best mean time per call (s) of ``fn`` over ``repeat`` blocks of ``n_steps`` calls."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n_steps):
            fn()
        best = min(best, (time.perf_counter() - t0) / n_steps)
    return best


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def bench_streaming(mu: float, dt: float, channels: int, checkpoints, rng) -> list[dict]:
    gc.collect()
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    op = FractionalIntegral(mu, dt, channels=channels)
    traced = tracemalloc.get_traced_memory()[0] - base   # what construction allocated
    tracemalloc.stop()   # tracing would slow the steps; growth shows in RSS below
    rows = []
    samples = rng.standard_normal((4096, channels)) * 1e-3
    done = 0
    rss0 = _rss_bytes()
    step = op.step
    for n in checkpoints:
        # advance for real to n samples of history (the timed blocks then add a few more)
        while done < n:
            m = min(n - done, 4096)
            for i in range(m):
                step(samples[i])
            done += m
        i = [0]

        def one():
            step(samples[i[0] & 4095])
            i[0] += 1

        def one_with_derivative():
            step(samples[i[0] & 4095])
            op.derivative_caputo()
            i[0] += 1

        per = _time_block(one, 2000)
        per_d = _time_block(one_with_derivative, 2000)
        done += i[0]
        rows.append({"operator": "streaming", "channels": channels, "history": n,
                     "history_actual": done, "us_per_step": per * 1e6,
                     "us_per_step_with_caputo": per_d * 1e6,
                     "memory_nbytes": op.memory_nbytes(), "tracemalloc_bytes": int(traced),
                     "rss_growth_bytes": _rss_bytes() - rss0,
                     "n_terms": op.n_terms, "window_steps": op.window_steps})
    return rows


def _prefill(op: FullMemoryIntegral, n: int, rng) -> None:
    """Give ``op`` a history of n samples without n O(n) steps: the state it would hold."""
    while op._cap <= n + 64:
        op._grow()
    g = rng.standard_normal((n, op.channels)) * 1e-3
    op._g[:n] = g
    op._g0 = g[0].copy()
    op._k = n - 1
    op._value = np.zeros(op.channels)
    op._previous = np.zeros(op.channels)


def bench_full(mu: float, dt: float, channels: int, checkpoints, rng) -> list[dict]:
    rows = []
    for n in checkpoints:
        gc.collect()
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        op = FullMemoryIntegral(mu, dt, channels=channels)
        _prefill(op, n, rng)
        traced = tracemalloc.get_traced_memory()[0] - base
        tracemalloc.stop()
        x = rng.standard_normal(channels) * 1e-3
        steps = 2000 if n <= 10_000 else (50 if n <= 500_000 else 5)
        per = _time_block(lambda: op.step(x), steps, repeat=3)
        rows.append({"operator": "full_memory", "channels": channels, "history": n,
                     "history_actual": op.steps, "us_per_step": per * 1e6,
                     "memory_nbytes": op.memory_nbytes(), "tracemalloc_bytes": int(traced)})
        del op
    return rows


def _check_agreement(mu: float, dt: float, rng) -> float:
    """Largest |streaming - full| / max|full| over 20 000 steps (sanity of what is timed)."""
    a, b = FractionalIntegral(mu, dt), FullMemoryIntegral(mu, dt)
    g = np.cumsum(rng.standard_normal(20_000)) * 1e-4
    ya = np.array([a.step(v)[0] for v in g])
    yb = np.array([b.step(v)[0] for v in g])
    return float(np.max(np.abs(ya - yb)) / np.max(np.abs(yb)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "bench" / "fractional.json")
    ap.add_argument("--quick", action="store_true", help="stop at 360 thousand samples")
    args = ap.parse_args(argv)
    cfg = load_config()
    mu = 1.0 - float(cfg.controller.fontsm_dob.r[0])
    dt = cfg.simulation.dt
    checkpoints = CHECKPOINTS[:2] if args.quick else CHECKPOINTS
    rng = np.random.default_rng(6)
    print(f"order mu = {mu:g} (1 - fontsm_dob.r[0]), dt = {dt:g} s")
    rel = _check_agreement(mu, dt, rng)
    print(f"streaming vs full memory over 20 000 steps: max relative difference {rel:.2e}")
    rows = []
    for ch in (1, 2):
        rows += bench_streaming(mu, dt, ch, checkpoints, rng)
        rows += bench_full(mu, dt, ch, checkpoints, rng)
    print(f"{'operator':12s} {'ch':>2s} {'history':>9s} {'us/step':>10s} {'+caputo':>8s} "
          f"{'nbytes':>12s} {'tracemalloc':>12s} {'RSS growth':>11s}")
    for r in rows:
        dcol = f"{r['us_per_step_with_caputo']:8.2f}" if "us_per_step_with_caputo" in r else f"{'':8s}"
        print(f"{r['operator']:12s} {r['channels']:2d} {r['history']:9d} {r['us_per_step']:10.2f} {dcol} "
              f"{r['memory_nbytes']:12d} {r['tracemalloc_bytes']:12d} "
              + (f"{r['rss_growth_bytes']:11d}" if "rss_growth_bytes" in r else ""))
    stream1 = [r for r in rows if r["operator"] == "streaming" and r["channels"] == 1]
    worst = max(r["us_per_step"] for r in stream1)
    mem = {r["memory_nbytes"] for r in stream1}
    print(f"target: streaming <= {TARGET_US:g} us per step with constant memory: worst "
          f"{worst:.2f} us, memory {'constant' if len(mem) == 1 else 'NOT constant'} "
          f"({sorted(mem)} bytes)")
    write_json(args.json, {"bench": "fractional", "machine": machine(), "order": mu, "dt": dt,
                           "agreement_rel": rel, "rows": rows,
                           "target_us": TARGET_US, "streaming_worst_us": worst,
                           "streaming_memory_constant": len(mem) == 1})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
