#!/usr/bin/env python3
"""Messages the recorder loses when participants join mid-run (issue 21, item 4).

    python bench/participant_join.py [--runs 20] [--mode realtime] [--duration 6]
        [--joiners 3] [--hogs 2] [--tree OTHER_CHECKOUT ...] [--json OUT]

Each run is one recorded ``uam-case`` run (case 2, FONTSM-DOB, separate). Once its plant is
running, ``--joiners`` participants join the same domain at random moments of the run and
leave again, as ``ros2 topic list`` or ``ros2 topic echo`` from another shell would: each
is a process that creates a node, lists the graph, subscribes to /joint_states (in the
default partition: it is never matched with the run) for half a second and ends. With
``--hogs N``, N CPU-bound processes run beside the whole session (a loaded machine).

Per run the script counts, per topic, the messages the run's processes published (their end
records) against those in the recording, and prints the lost ones. With ``--tree`` (another
checkout with its own ``.venv``, for example the code before a fix) the runs alternate between
the trees, in one session on one machine; each tree is run with its own interpreter.

A benchmark, not a test: nothing fails on a loss. Figures go to the JSON file
(results/bench/participant_join.json by default).
"""
from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import RESULTS, ROOT, CpuHogs, local_ros_env, machine, write_json  # noqa: E402

JOINER = r'''
import sys, time
import rclpy
from sensor_msgs.msg import JointState
from rclpy.qos import qos_profile_sensor_data
rclpy.init()
n = rclpy.create_node('joiner')
time.sleep(0.2)
n.get_topic_names_and_types()
n.create_subscription(JointState, '/joint_states', lambda m: None, qos_profile_sensor_data)
ex = rclpy.executors.SingleThreadedExecutor(); ex.add_node(n)
t_end = time.monotonic() + 0.5
while time.monotonic() < t_end:
    ex.spin_once(timeout_sec=0.05)
n.destroy_node(); rclpy.try_shutdown()
'''


def _published(log_dir: Path) -> dict[str, int]:
    """Topic -> messages published by the run's processes (their end records)."""
    counts: dict[str, int] = {}
    for path in log_dir.glob('*.end.json'):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        for node in rec.get('nodes', ()):
            for topic, n in (node.get('published') or {}).items():
                counts[topic] = counts.get(topic, 0) + int(n)
    return counts


def _recorded(recording: Path, python: str) -> dict[str, int]:
    """Topic -> messages in the recording (read by that tree's own mcap_io)."""
    code = ('import json, sys; from uam_control import mcap_io; '
            'print(json.dumps(mcap_io.scan(sys.argv[1]).message_counts))')
    out = subprocess.run([python, '-c', code, str(recording)], capture_output=True, text=True,
                         timeout=120, cwd=tempfile.gettempdir())
    if out.returncode != 0:
        return {}
    return json.loads(out.stdout.strip().splitlines()[-1])


def one_run(tree: Path, out: Path, args, rng: random.Random, env: dict) -> dict:
    python = str(tree / '.venv' / 'bin' / 'python')
    cmd = [python, '-m', 'uam_control.tools.launcher', '--case', 'case2', '--controller',
           'fontsm_dob', '--duration', str(args.duration), '--mode', args.mode,
           '--no-plots', '--out', str(out)]
    run_dir = out / 'case2_fontsm_dob'
    plant_log = run_dir / 'logs' / 'plant.err'
    t0 = time.monotonic()
    launcher = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True, cwd=tempfile.gettempdir())
    joiners: list[subprocess.Popen] = []
    try:
        while time.monotonic() - t0 < 120:
            if plant_log.is_file() and 'running' in plant_log.read_text(errors='replace'):
                break
            if launcher.poll() is not None:
                break
            time.sleep(0.05)
        started = time.monotonic()
        moments = sorted(rng.uniform(0.2, 0.8 * args.duration) for _ in range(args.joiners))
        for m in moments:
            delay = started + m - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            joiners.append(subprocess.Popen([python, '-c', JOINER], env=env,
                                            stdout=subprocess.DEVNULL,
                                            stderr=subprocess.DEVNULL))
        err = launcher.communicate(timeout=300)[1]
    finally:
        for p in joiners + [launcher]:
            if p.poll() is None:
                p.kill()
            p.wait()
    published = _published(run_dir / 'logs')
    recording = run_dir / 'session.mcap'
    recorded = _recorded(recording, python) if recording.is_file() else {}
    lost = {t: n - recorded.get(t, 0) for t, n in sorted(published.items())
            if n > recorded.get(t, 0)}
    failed_line = next((ln.strip() for ln in err.splitlines() if 'FAILED' in ln), '')
    return {'tree': str(tree), 'exit': launcher.returncode, 'lost': lost,
            'lost_total': sum(lost.values()), 'joiners_at_s': moments,
            'failure': failed_line[:300]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=20, help='runs per tree (default 20)')
    ap.add_argument('--mode', choices=('lockstep', 'realtime'), default='realtime')
    ap.add_argument('--duration', type=float, default=6.0, help='s per run (default 6)')
    ap.add_argument('--joiners', type=int, default=3, help='participants joining per run')
    ap.add_argument('--hogs', type=int, default=0, help='CPU-bound processes beside it')
    ap.add_argument('--tree', type=Path, action='append', default=[],
                    help='another checkout with its own .venv to alternate with this one')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--json', type=Path, default=RESULTS / 'participant_join.json')
    args = ap.parse_args(argv)
    trees = [ROOT] + [t.resolve() for t in args.tree]
    for t in trees:
        if not (t / '.venv' / 'bin' / 'python').is_file():
            ap.error(f'{t}: no .venv/bin/python (run make install there)')
    env = local_ros_env()
    rng = random.Random(args.seed)
    info = machine()
    results = []
    with CpuHogs(args.hogs), tempfile.TemporaryDirectory(prefix='uam_join_') as tmp:
        for i in range(args.runs):
            for j, tree in enumerate(trees):
                r = one_run(tree, Path(tmp) / f'r{i}_{j}', args, rng, env)
                r['run'] = i
                results.append(r)
                print(f'run {i + 1}/{args.runs} {tree.name}: exit {r["exit"]}, lost '
                      f'{r["lost_total"]} {r["lost"] or ""}', flush=True)
    summary = {}
    for tree in trees:
        rs = [r for r in results if r['tree'] == str(tree)]
        commit = subprocess.run(['git', '-C', str(tree), 'rev-parse', '--short', 'HEAD'],
                                capture_output=True, text=True).stdout.strip()
        summary[str(tree)] = {
            'commit': commit, 'runs': len(rs), 'runs_with_loss': sum(1 for r in rs if r['lost_total']),
            'lost_per_run': [r['lost_total'] for r in rs],
            'runs_failed': sum(1 for r in rs if r['exit'] != 0)}
        s = summary[str(tree)]
        print(f'{tree}: {s["runs_with_loss"]} of {s["runs"]} runs lost messages '
              f'(per run: {s["lost_per_run"]}); {s["runs_failed"]} failed')
    write_json(args.json, {'machine': info, 'args': {k: str(v) for k, v in vars(args).items()},
                           'summary': summary, 'runs': results})
    return 0


if __name__ == '__main__':
    sys.exit(main())
