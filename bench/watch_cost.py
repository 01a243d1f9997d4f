#!/usr/bin/env python3
"""What watching a real-time run costs its loop (issue 21, item 2).

    python bench/watch_cost.py [--runs 6] [--duration 6] [--hogs 0] [--processes separate]
        [--rt] [--json OUT]

Each run is one recorded ``uam-case`` run (case 2, FONTSM-DOB, real time). The runs cycle
through three ways of being watched, so that the three meet the same machine in turn:

* ``none``: nobody watches;
* ``copy``: once the plant runs, a listener on the run's domain, with no profile, as the
  run's first line says (``ros2 topic echo /watch/joint_states``): the recorder's copy;
* ``loop``: the same listener, but joined to the run's partition with its profile
  (``FASTRTPS_DEFAULT_PROFILES_FILE=<run>/fastdds.xml``) on ``/joint_states`` itself: a reader
  matched with the plant's own writer, as watching a run was before the copy.

Each listener is a process (an rclpy node subscribing best effort, what ``ros2 topic echo``
does) started at 1/3 of the run and kept to its end; it counts what it received. Per run:
the plant's commands on time and within 1 ms (the run's metrics.json, from the recording),
x real time, the listener's count, and the launcher's exit code. With ``--hogs N``, N
CPU-bound processes run beside the whole session.

A benchmark, not a test: it prints every run and a summary per way, and fails on nothing.
Figures go to the JSON file (results/bench/watch_cost.json by default).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import RESULTS, ROOT, CpuHogs, local_ros_env, machine, write_json  # noqa: E402

WAYS = ('none', 'copy', 'loop')

LISTENER = r'''
import sys, time
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
rclpy.init()
n = rclpy.create_node('watcher')
got = [0]
n.create_subscription(JointState, sys.argv[1], lambda m: got.__setitem__(0, got[0] + 1),
                      qos_profile_sensor_data)
try:
    while True:
        rclpy.spin_once(n, timeout_sec=0.05)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
print(got[0], flush=True)
n.destroy_node(); rclpy.try_shutdown()
'''


def one_run(way: str, out: Path, args, env: dict) -> dict:
    python = str(ROOT / '.venv' / 'bin' / 'python')
    cmd = [python, '-m', 'uam_control.tools.launcher', '--case', 'case2', '--controller',
           'fontsm_dob', '--duration', str(args.duration), '--mode', 'realtime',
           '--processes', args.processes, '--no-plots', '--out', str(out)] + (
               ['--rt'] if args.rt else [])
    run_dir = out / 'case2_fontsm_dob'
    plant_log = run_dir / 'logs' / ('composed.err' if args.processes == 'composed' else 'plant.err')
    launcher = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True, cwd=tempfile.gettempdir())
    listener = None
    heard = None
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120 and launcher.poll() is None:
            if plant_log.is_file() and 'running' in plant_log.read_text(errors='replace'):
                break
            time.sleep(0.05)
        if way != 'none' and launcher.poll() is None:
            time.sleep(args.duration / 3)
            lenv = dict(env)
            topic = '/watch/joint_states'
            if way == 'loop':
                lenv['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(run_dir / 'fastdds.xml')
                topic = '/joint_states'
            listener = subprocess.Popen([python, '-c', LISTENER, topic], env=lenv,
                                        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                        text=True)
        err = launcher.communicate(timeout=300)[1]
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        if listener is not None:
            listener.send_signal(2)
            try:
                text = listener.communicate(timeout=30)[0].strip()
                heard = int(text.splitlines()[-1]) if text else None
            except (subprocess.TimeoutExpired, ValueError):
                listener.kill()
                listener.wait()
    row = {}
    metrics = run_dir / 'metrics.json'
    if metrics.is_file():
        run = json.loads(metrics.read_text()).get('run') or {}
        n = max(1, int(run.get('ticks') or 1) - 1)
        row = {'on_time': run.get('on_time', 0) / n, 'within_1ms': run.get('within_1ms'),
               'speed': run.get('speed'), 'missing': run.get('missing', 0) / n,
               'overruns': run.get('overruns')}
    failed = next((ln.strip() for ln in err.splitlines() if 'FAILED' in ln), '')
    return {'way': way, 'exit': launcher.returncode, 'heard': heard, **row,
            'failure': failed[:300]}


def _pct(v):
    return f'{100 * v:.1f} %' if isinstance(v, (int, float)) else '-'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=6, help='runs per way (default 6)')
    ap.add_argument('--duration', type=float, default=6.0, help='s per run (default 6)')
    ap.add_argument('--hogs', type=int, default=0, help='CPU-bound processes beside it')
    ap.add_argument('--processes', choices=('separate', 'composed'), default='separate')
    ap.add_argument('--ways', default=','.join(WAYS))
    ap.add_argument('--rt', action='store_true', help='uam-case --rt (the listener is not: '
                    'it runs as a user\'s shell would start it)')
    ap.add_argument('--json', type=Path, default=RESULTS / 'watch_cost.json')
    args = ap.parse_args(argv)
    ways = [w for w in args.ways.split(',') if w]
    bad = [w for w in ways if w not in WAYS]
    if bad:
        ap.error(f'unknown ways {bad}; choose from {", ".join(WAYS)}')
    env = local_ros_env()
    info = machine()
    results = []
    with CpuHogs(args.hogs), tempfile.TemporaryDirectory(prefix='uam_watch_') as tmp:
        for i in range(args.runs):
            for way in ways:
                r = one_run(way, Path(tmp) / f'r{i}_{way}', args, env)
                r['run'] = i
                results.append(r)
                print(f'run {i + 1}/{args.runs} {way:4s}: exit {r["exit"]}, on time '
                      f'{_pct(r.get("on_time"))}, within 1 ms {_pct(r.get("within_1ms"))}, '
                      f'{r.get("speed") or 0:.2f}x, listener heard {r["heard"]}'
                      + (f' ({r["failure"]})' if r['failure'] else ''), flush=True)
    summary = {}
    for way in ways:
        rs = [r for r in results if r['way'] == way and r.get('on_time') is not None]
        summary[way] = {
            'runs': sum(1 for r in results if r['way'] == way),
            'runs_failed': sum(1 for r in results if r['way'] == way and r['exit'] != 0),
            'on_time_median': statistics.median(r['on_time'] for r in rs) if rs else None,
            'on_time_range': [min(r['on_time'] for r in rs), max(r['on_time'] for r in rs)] if rs else None,
            'within_1ms_median': statistics.median(r['within_1ms'] for r in rs) if rs else None,
            'within_1ms_range': [min(r['within_1ms'] for r in rs), max(r['within_1ms'] for r in rs)] if rs else None,
            'speed_median': statistics.median(r['speed'] for r in rs) if rs else None}
        s = summary[way]
        print(f'{way:4s}: {s["runs"]} runs ({s["runs_failed"]} failed): on time median '
              f'{_pct(s["on_time_median"])}, within 1 ms median {_pct(s["within_1ms_median"])}, '
              f'x real time median {s["speed_median"] or 0:.2f}')
    commit = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', 'HEAD'],
                            capture_output=True, text=True).stdout.strip()
    write_json(args.json, {'machine': info, 'commit': commit,
                           'args': {k: str(v) for k, v in vars(args).items()},
                           'summary': summary, 'runs': results})
    return 0


if __name__ == '__main__':
    sys.exit(main())
