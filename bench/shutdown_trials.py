#!/usr/bin/env python3
"""Repeated shutdown trials (issue 21, item 3): every process of a run ends within 5 s of
SIGINT or SIGTERM, with its recording finished and valid.

    python bench/shutdown_trials.py [--trials 3] [--hogs 2] [--json OUT]

For each kind of process (the launcher ``uam-case`` itself, the plant, planner, observer,
controller and recorder of a separate run, the one process of a composed run) and each of
SIGINT and SIGTERM, ``--trials`` recorded real-time runs (case 2, FONTSM-DOB, 30 s) are
started; once the plant runs, at a random moment of the first seconds, the signal goes to
that process. The script then waits for every process of the run (found as the launcher's
children) and reports how long after the signal the last one ended, the launcher's exit
code, and whether the recording is a finished file (``mcap_io.scan``: complete, no damage)
that ``uam-analyze`` reads. With ``--hogs N``, N CPU-bound processes run beside it.

A benchmark, not a test: it prints every trial and a summary, and nothing fails on a slow
one. The figures go to the JSON file (results/bench/shutdown_trials.json by default).
"""
from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import RESULTS, ROOT, CpuHogs, local_ros_env, machine, write_json  # noqa: E402

KINDS = ('uam-case', 'plant', 'planner', 'observer', 'controller', 'recorder', 'composed')

def _children(pid: int) -> list[int]:
    """The pids of the direct children of ``pid`` (from /proc)."""
    out = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                stat = (d / 'stat').read_text()
            except OSError:
                continue
            if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def trial(kind: str, sig: int, out: Path, rng: random.Random, env: dict) -> dict:
    python = str(ROOT / '.venv' / 'bin' / 'python')
    composed = kind == 'composed'
    cmd = [python, '-m', 'uam_control.tools.launcher', '--case', 'case2', '--controller',
           'fontsm_dob', '--duration', '30', '--mode', 'realtime', '--no-plots',
           '--out', str(out)] + (['--processes', 'composed'] if composed else [])
    run_dir = out / 'case2_fontsm_dob'
    plant_log = run_dir / 'logs' / ('composed.err' if composed else 'plant.err')
    launcher = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True, cwd=tempfile.gettempdir())
    procs: dict[str, int] = {}
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120 and launcher.poll() is None:
            if plant_log.is_file() and 'running' in plant_log.read_text(errors='replace'):
                break
            time.sleep(0.05)
        time.sleep(rng.uniform(0.2, 3.0))
        for pid in _children(launcher.pid):
            try:
                argv = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
            except OSError:
                continue
            mod = next((a.decode() for a in argv if a.startswith(b'uam_')), '')
            name = mod.rsplit('.', 1)[-1].replace('_node', '')
            procs[name] = pid
        procs['uam-case'] = launcher.pid
        target = procs.get(kind)
        if target is None:
            return {'kind': kind, 'signal': signal.Signals(sig).name, 'error':
                    f'no {kind} process among {sorted(procs)}'}
        ts = time.monotonic()
        os.kill(target, sig)
        ended = {}
        while len(ended) < len(procs) and time.monotonic() - ts < 60:
            for n, pid in procs.items():
                if n not in ended and (launcher.poll() is not None if n == 'uam-case'
                                       else not _alive(pid)):
                    ended[n] = round(time.monotonic() - ts, 3)
            time.sleep(0.01)
        err = launcher.communicate(timeout=60)[1]
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        for pid in procs.values():
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    recording = run_dir / 'session.mcap'
    valid = False
    if recording.is_file():
        code = ('import sys; from uam_control import mcap_io; i = mcap_io.scan(sys.argv[1]); '
                'sys.exit(0 if i.complete and not i.damage else 1)')
        valid = subprocess.run([python, '-c', code, str(recording)], capture_output=True,
                               timeout=120, cwd=tempfile.gettempdir()).returncode == 0
    last = max(ended.values()) if ended else None
    return {'kind': kind, 'signal': signal.Signals(sig).name, 'ended_s': ended,
            'last_s': last, 'all_ended': len(ended) == len(procs), 'exit': launcher.returncode,
            'recording_valid': valid, 'stderr_tail': err.strip().splitlines()[-2:],
            'failed_line': next((ln for ln in err.splitlines() if 'FAILED' in ln), '')}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--trials', type=int, default=3, help='trials per kind and signal')
    ap.add_argument('--kinds', default=','.join(KINDS))
    ap.add_argument('--hogs', type=int, default=0)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--json', type=Path, default=RESULTS / 'shutdown_trials.json')
    args = ap.parse_args(argv)
    # a handler of our own, so that the runs start with SIGINT's default action even when
    # this script was started with SIGINT ignored (a background job of a non-interactive
    # shell): an ignored signal is inherited across exec, and uam-case would then ignore it
    signal.signal(signal.SIGINT, signal.default_int_handler)
    kinds = [k for k in args.kinds.split(',') if k]
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        ap.error(f'unknown kinds {bad}; choose from {", ".join(KINDS)}')
    env = local_ros_env()
    rng = random.Random(args.seed)
    info = machine()
    results = []
    with CpuHogs(args.hogs), tempfile.TemporaryDirectory(prefix='uam_shutdown_') as tmp:
        i = 0
        for kind in kinds:
            for sig in (signal.SIGINT, signal.SIGTERM):
                for _ in range(args.trials):
                    r = trial(kind, sig, Path(tmp) / f't{i}', rng, env)
                    i += 1
                    results.append(r)
                    print(f'{kind:10s} {r["signal"]}: last process ended after '
                          f'{r.get("last_s")} s, all ended {r.get("all_ended")}, exit '
                          f'{r.get("exit")}, recording valid {r.get("recording_valid")}'
                          + (f' ERROR {r["error"]}' if 'error' in r else ''), flush=True)
    done = [r for r in results if 'error' not in r]
    summary = {
        'trials': len(results), 'errors': len(results) - len(done),
        'worst_last_s': max((r['last_s'] for r in done if r['last_s'] is not None), default=None),
        'over_5_s': sum(1 for r in done if not r['all_ended'] or (r['last_s'] or 99) > 5.0),
        'recordings_invalid': sum(1 for r in done if not r['recording_valid'])}
    print(f'summary: {summary}')
    write_json(args.json, {'machine': info, 'args': {k: str(v) for k, v in vars(args).items()},
                           'summary': summary, 'runs': results})
    return 0


if __name__ == '__main__':
    sys.exit(main())
