#!/usr/bin/env python3
"""Soak: a long realtime run of the whole stack, memory and CPU of every process sampled.

    python bench/soak.py [--minutes 10] [--every 5] [--processes separate] [--rt] [--hogs N]
        [--engine builtin] [--json results/bench/soak.json]

Runs ``uam-case --mode realtime`` (case 2, FONTSM-DOB, every session recorded) for
``--minutes`` of simulated = wall time and samples, every ``--every`` s, each process the
launcher started (from /proc: resident memory VmRSS and CPU time utime + stime). It then
prints, per process, the resident memory at the first sample after start-up, at the end and
its largest value, the growth over the run (a least-squares slope, MB per minute, over the
samples after the first minute) and the CPU share; and the run's realtime figures from
the recording (commands on time, missing, late, safe-torque ticks). A second, in-process
part runs the streaming fractional operators (the controller's sum-of-exponentials
integral) for as many steps as the soak has ticks and reports the memory they hold at the
start and at the end (it must not grow: the history is never stored).

``--rt`` runs it with ``uam-case --rt`` (SCHED_FIFO at the default priority, memory locked);
``--hogs N`` with N CPU-bound processes beside it (a loaded machine); ``--engine uam`` on
the whole aircraft (the coupled engine, which adds /odometry and /imu). The matrix of issue 21
(separate and composed, with and without ``--rt``, quiet and under 2 hogs, 30 min each) is
eight calls of this script.

Not a test: a run takes the minutes it says. Figures go to the JSON file (with the
machine, commit and load it ran on) and are quoted in docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))
from benchlib import CpuHogs, local_ros_env, machine  # noqa: E402

CLK_TCK = os.sysconf('SC_CLK_TCK')
PAGE = os.sysconf('SC_PAGE_SIZE')


def floor_reference(env: dict, out: Path) -> dict | None:
    """What this machine's bare rclpy chain holds now (bench/floor_chain.py, realtime, 5000
    ticks, normal scheduling, beside the same hogs): the ceiling a realtime figure of the stack
    is read against. None if it failed."""
    path = out / 'floor.json'
    r = subprocess.run([sys.executable, str(ROOT / 'bench' / 'floor_chain.py'), '--ticks', '5000',
                        '--mode', 'realtime', '--json', str(path)], env=env, capture_output=True,
                       text=True, timeout=120)
    if r.returncode != 0 or not path.is_file():
        print(f'soak: the floor chain failed (exit {r.returncode}); going on without it', flush=True)
        return None
    d = json.loads(path.read_text())
    print(f"soak: floor (bare 3-process rclpy chain, realtime): {d['within_1ms']:.1%} within 1 ms "
          f"at {d['ticks_per_s'] / 1000:.2f}x", flush=True)
    return d


def proc_sample(pid: int):
    """(rss_bytes, cpu_seconds) of ``pid``, or None once it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
        with open(f'/proc/{pid}/statm') as f:
            rss_pages = int(f.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    if fields[0] == 'Z':
        return None
    return rss_pages * PAGE, (int(fields[11]) + int(fields[12])) / CLK_TCK


def fractional_memory(steps: int) -> dict:
    """Held bytes of the controller's streaming fractional operator before and after
    ``steps`` steps (the numpy arrays of its state, and tracemalloc's net allocation)."""
    import tracemalloc

    sys.path.insert(0, str(ROOT))
    from uam_control.fractional import FractionalIntegral

    op = FractionalIntegral(0.5, 1e-3, channels=2)

    def held(obj) -> int:
        return int(sum(v.nbytes for v in vars(obj).values() if isinstance(v, np.ndarray)))

    x = np.array([0.3, -0.2])
    before = held(op)
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((1000, 2))
    for i in range(steps):
        op.step(x + noise[i % 1000])
    wall = time.perf_counter() - t0
    now, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {'steps': steps, 'held_bytes_start': before, 'held_bytes_end': held(op),
            'net_allocated_bytes': now - base, 'peak_traced_bytes': peak - base,
            'us_per_step': 1e6 * wall / steps}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--minutes', type=float, default=10.0)
    ap.add_argument('--every', type=float, default=5.0, help='sampling period (s)')
    ap.add_argument('--processes', choices=('separate', 'composed'), default='separate')
    ap.add_argument('--out', type=Path, default=ROOT / 'results' / 'soak')
    ap.add_argument('--json', type=Path, default=ROOT / 'results' / 'bench' / 'soak.json')
    ap.add_argument('--rt', action='store_true', help='uam-case --rt (SCHED_FIFO, mlockall)')
    ap.add_argument('--hogs', type=int, default=0, help='CPU-bound processes beside the run')
    ap.add_argument('--engine', default='builtin',
                    help="the plant's dynamics (uam-case --engine): builtin, mujoco or uam")
    ap.add_argument('--skip-fractional', action='store_true')
    ap.add_argument('--no-floor', action='store_true',
                    help='skip the floor: bench/floor_chain.py realtime (5 s) before the soak')
    args = ap.parse_args(argv)
    if args.minutes <= 0 or args.every <= 0 or args.hogs < 0:
        ap.error('--minutes and --every must be > 0, --hogs >= 0')
    # the run starts with SIGINT's default action even from a background job (an ignored
    # SIGINT is inherited across exec)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    info = machine()

    duration = 60.0 * args.minutes
    env = local_ros_env()
    launcher = [sys.executable, '-m', 'uam_control.tools.launcher', '--case', 'case2',
                '--controller', 'fontsm_dob', '--mode', 'realtime', '--processes',
                args.processes, '--duration', f'{duration:g}', '--no-plots',
                '--engine', args.engine, '--out', str(args.out)] + (['--rt'] if args.rt else [])
    print(f'soak: {args.minutes:g} min realtime, {args.processes} processes, engine {args.engine}'
          f'{", --rt" if args.rt else ""}, {args.hogs} CPU hogs beside it, sampling every '
          f'{args.every:g} s (ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]})', flush=True)
    err_path = args.out / 'launcher.err'
    args.out.mkdir(parents=True, exist_ok=True)
    samples: dict[str, list] = {}
    pids: dict[str, int] = {}
    t_start = time.monotonic()
    run_ended = None          # when every process of the run had exited (the analysis follows)
    with open(err_path, 'wb') as ferr, CpuHogs(args.hogs) as hogs:
        floor = None if args.no_floor else floor_reference(env, args.out)
        t_start = time.monotonic()
        proc = subprocess.Popen(launcher, env=env, stdout=subprocess.DEVNULL, stderr=ferr,
                                start_new_session=True)
        try:
            next_sample = time.monotonic()
            last_print = 0.0
            expected = 2 if args.processes == 'composed' else 5   # with the recorder
            while proc.poll() is None:
                if len(pids) < expected:   # (the log grows all run long: read it only until then)
                    text = err_path.read_text(errors='replace')
                    for name, pid in re.findall(r'started (\w+) \(pid (\d+)\)', text):
                        pids.setdefault(name, int(pid))
                now = time.monotonic()
                if now >= next_sample and run_ended is None:
                    next_sample += args.every
                    alive = 0
                    for name, pid in pids.items():
                        s = proc_sample(pid)
                        if s is not None:
                            alive += 1
                            samples.setdefault(name, []).append((now - t_start, *s))
                    if len(pids) == expected and not alive:
                        # the run is over and the launcher analyses its recording: that is
                        # not measured, and the hogs would only slow it down
                        run_ended = now - t_start
                        hogs.stop()
                        print(f'soak: the run ended after {run_ended:.0f} s; hogs stopped, '
                              f'the launcher analyses the recording', flush=True)
                    if now - last_print >= 60 and samples:
                        last_print = now
                        rss = ', '.join(f'{n} {v[-1][1] / 2**20:.0f} MB' for n, v in samples.items())
                        print(f'soak: {now - t_start:6.0f} s  RSS {rss}', flush=True)
                time.sleep(0.2)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(60)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
    wall = time.monotonic() - t_start
    rc = proc.returncode
    print(f'soak: uam-case exited {rc} after {wall:.0f} s', flush=True)
    # why a run failed: uam-case's own line for it
    failure = next((line.split('FAILED: ', 1)[1].strip() for line in
                    err_path.read_text(errors='replace').splitlines()
                    if line.startswith('uam-case: FAILED: ')), None) if rc else None
    if failure:
        print(f'soak: the run failed: {failure}', flush=True)

    rows = {}
    print(f'\n{"process":11s} {"RSS start":>10s} {"RSS end":>9s} {"RSS max":>9s} '
          f'{"growth":>12s} {"CPU":>6s}')
    for name, ss in samples.items():
        a = np.array(ss)
        t, rss, cpu = a[:, 0], a[:, 1] / 2**20, a[:, 2]
        settled = t >= t[0] + 60.0
        slope = float(np.polyfit(t[settled] / 60.0, rss[settled], 1)[0]) if settled.sum() >= 3 else float('nan')
        share = float((cpu[-1] - cpu[0]) / (t[-1] - t[0])) if t[-1] > t[0] else float('nan')
        idx0 = int(np.argmax(settled)) if settled.any() else 0
        rows[name] = {'samples': len(ss), 'rss_mb_start': float(rss[idx0]), 'rss_mb_end': float(rss[-1]),
                      'rss_mb_max': float(rss.max()), 'rss_mb_per_min': slope,
                      'cpu_share': share, 'seconds_sampled': float(t[-1] - t[0])}
        print(f'{name:11s} {rss[idx0]:8.1f} MB {rss[-1]:6.1f} MB {rss.max():6.1f} MB '
              f'{slope:+8.3f} MB/min {100 * share:5.1f}%')

    run = {}
    metrics_file = args.out / 'case2_fontsm_dob' / 'metrics.json'
    if metrics_file.is_file():
        m = json.loads(metrics_file.read_text())
        run = {k: m['run'].get(k) for k in ('ticks', 'on_time', 'missing', 'late', 'overruns',
                                            'safe_ticks', 'within_1ms', 'latency_p50',
                                            'latency_p99', 'speed', 'wall_time')
               if k in m['run']}
        run['recorded'] = m.get('recorded')
        run['published'] = m.get('published')
        lost = {t: n - (run['recorded'] or {}).get(t, 0) for t, n in (run['published'] or {}).items()}
        run['lost_total'] = int(sum(max(v, 0) for v in lost.values()))
        print('\nrun: ' + ', '.join(f'{k} {v}' for k, v in run.items()
                                    if k not in ('recorded', 'published')))
    session = args.out / 'case2_fontsm_dob' / 'session.mcap'
    if session.is_file():
        # the same figures as bench_stack's targets: from the DDS source timestamps of
        # /joint_states k and /effort_command k in the recording
        sys.path.insert(0, str(ROOT / 'bench'))
        from bench_stack import recording_figures
        from uam_control.config import load_config
        run['from_recording'] = recording_figures(session, load_config().simulation.dt)
        r = run['from_recording']
        print(f"from the recording: {r.get('within_1ms', 0):.1%} of commands within 1 ms of "
              f"their joint states, at {r.get('speed') or 0:.3f}x real time")
    frac = None
    if not args.skip_fractional:
        steps = int(round(duration / 1e-3))
        frac = fractional_memory(steps)
        print(f'\nfractional operator, {steps} steps: held {frac["held_bytes_start"]} B at the '
              f'start, {frac["held_bytes_end"]} B at the end; net allocation '
              f'{frac["net_allocated_bytes"]} B; {frac["us_per_step"]:.2f} us/step')
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        'bench': 'soak', 'machine': info, 'minutes': args.minutes, 'processes': args.processes,
        'engine': args.engine,
        'rt': args.rt, 'hogs': args.hogs, 'scheduling': (json.loads(metrics_file.read_text())
                                                         .get('scheduling') if metrics_file.is_file()
                                                         else None),
        'launcher_exit': rc, 'failure': failure, 'wall_s': wall, 'run_ended_s': run_ended, 'per_process': rows, 'run': run,
        'fractional': frac, 'sample_every_s': args.every, 'floor': floor,
        'raw': {n: v for n, v in samples.items()}}, indent=1))
    print(f'wrote {args.json}')
    return 0 if rc == 0 else 1


if __name__ == '__main__':
    raise SystemExit(main())
