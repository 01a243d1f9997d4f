#!/usr/bin/env python3
"""How long a node's DDS teardown takes, against its time limit (uam_control.ros.teardown).

    python bench/teardown_times.py [--runs 10] [--hogs 2] [--json OUT]

Each run: the four nodes of a lockstep run (case 2, FONTSM-DOB), each process started with
``uam_control.ros.teardown.exit_after`` wrapped to print how long the block under it took (its
nodes destroyed, rclpy shut down); once the plant runs, after a random 0.5-1.5 s, SIGINT to
every node. Reported: each teardown's duration, when each node was gone after the signal,
the exit codes, and whether a limit fired (faulthandler's ``Timeout (`` in its stderr). With
``--hogs N``, N CPU-bound processes run beside it. The figures go to the JSON file
(results/bench/teardown_times.json by default), which bench/side_by_side.py renders.
"""
from __future__ import annotations

import argparse
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import RESULTS, ROOT, CpuHogs, local_ros_env, machine, write_json  # noqa: E402

NODES = {'planner': 'uam_control.ros.planner_node', 'observer': 'uam_control.ros.observer_node',
         'controller': 'uam_control.ros.controller_node', 'plant': 'uam_sim.ros.plant_node'}

#: run as ``python -c WRAP MODULE ARGS...``: the module as __main__, the teardown timed
WRAP = '''
import contextlib, runpy, sys, time
import uam_control.ros.teardown as t
inner = t.exit_after
@contextlib.contextmanager
def timed(seconds, code, enabled=True):
    t0 = time.monotonic()
    try:
        with inner(seconds, code, enabled):
            yield
    finally:
        print(f"TEARDOWN_TOOK {time.monotonic() - t0:.4f}", file=sys.stderr, flush=True)
t.exit_after = timed
mod, sys.argv = sys.argv[1], sys.argv[1:]
runpy.run_module(mod, run_name="__main__", alter_sys=True)
'''


def run_once(work: Path, rng: random.Random, env: dict) -> dict:
    work.mkdir(parents=True)
    cfg = ROOT / 'config'
    common = ['--ros-args', '--params-file', str(cfg / 'uam.yaml'), '--params-file',
              str(cfg / 'profile_tuned.yaml'), '-p', 'use_sim_time:=true', '-p', 'case:=case2',
              '-p', 'lockstep_timeout:=20.0']
    procs, errs = {}, {}
    try:
        for name, mod in NODES.items():
            extra = ['-p', 'duration:=60.0', '-p', f'log_npz:={work / "run.npz"}'] \
                if name == 'plant' else []
            errs[name] = work / f'{name}.err'
            with open(errs[name], 'wb') as fe:
                procs[name] = subprocess.Popen([sys.executable, '-c', WRAP, mod, *common, *extra],
                                               env=env, stdin=subprocess.DEVNULL,
                                               stdout=subprocess.DEVNULL, stderr=fe,
                                               start_new_session=True)
        t_end = time.monotonic() + 120
        while 'running' not in errs['plant'].read_text(errors='replace'):
            if time.monotonic() > t_end or procs['plant'].poll() is not None:
                raise RuntimeError('the plant did not start running')
            time.sleep(0.05)
        time.sleep(0.5 + rng.random())
        t0 = time.monotonic()
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        gone = {}
        while len(gone) < len(procs) and time.monotonic() - t0 < 30:
            for name, p in procs.items():
                if name not in gone and p.poll() is not None:
                    gone[name] = time.monotonic() - t0
            time.sleep(0.005)
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    row = {}
    for name, p in procs.items():
        err = errs[name].read_text(errors='replace')
        row[name] = {'gone_s': gone.get(name), 'exit': p.returncode,
                     'teardown_s': [float(x) for x in re.findall(r'TEARDOWN_TOOK ([\d.]+)', err)],
                     'limit_fired': 'Timeout (' in err}
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--runs', type=int, default=10)
    ap.add_argument('--hogs', type=int, default=2, help='CPU-bound processes beside it')
    ap.add_argument('--json', type=Path, default=RESULTS / 'teardown_times.json')
    args = ap.parse_args(argv)
    if args.runs < 1 or args.hogs < 0:
        ap.error('--runs must be at least 1, --hogs at least 0')
    from uam_control.ros.teardown import TEARDOWN_LIMIT
    mach = machine()
    print(f"machine: {mach['cpu']}, {mach['cores']} cores, load average {mach['loadavg_at_start']}; "
          f"teardown limit {TEARDOWN_LIMIT:g} s")
    env = local_ros_env()
    rng = random.Random(2024)
    runs = []
    with tempfile.TemporaryDirectory(prefix='uam_teardown_') as tmp, CpuHogs(args.hogs):
        for i in range(args.runs):
            try:
                row = run_once(Path(tmp) / f'run{i}', rng, env)
            except RuntimeError as exc:
                row = {'error': str(exc)}
            runs.append(row)
            print(f'run {i + 1}/{args.runs}: ' + (row.get('error') or ', '.join(
                f'{n} {r["teardown_s"][0] * 1e3:.0f} ms (gone {r["gone_s"]:.2f} s, exit {r["exit"]})'
                if r['teardown_s'] and r['gone_s'] is not None else f'{n} ?'
                for n, r in row.items())), flush=True)
    tds = [r['teardown_s'][0] for row in runs for r in row.values()
           if isinstance(r, dict) and r['teardown_s']]
    gone = [r['gone_s'] for row in runs for r in row.values() if isinstance(r, dict) and r['gone_s'] is not None]
    if tds:
        print(f'{len(tds)} teardowns: {min(tds) * 1e3:.0f}-{max(tds) * 1e3:.0f} ms; every node gone '
              f'{max(gone):.2f} s after the signal at most')
    write_json(args.json, {'bench': 'teardown_times', 'machine': mach, 'runs_requested': args.runs,
                           'hogs': args.hogs, 'teardown_limit_s': TEARDOWN_LIMIT, 'runs': runs})
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
