#!/usr/bin/env python3
"""The side-by-side speed figures of a change, rendered from the bench JSON kept in the repo.

    python bench/side_by_side.py docs/data/registry [--out docs/benchmarks_registry.md] [--check]

Reads what the bench scripts wrote into that folder, run against the code before the change
(``bench_simulate.py --baseline``, ``simulate_pairs.py``, ``bench_core_stack.py --baseline``,
``bench_stack.py --only targets --against``; ``plugin_cost.py``; ``bench_startup.py``; ``bench_coupled.py``; ``bench_analyze.py``; ``soak.py``, one tree; any number of files of each,
in name order) and writes one
markdown page: per file the machine, commit, load and date it was measured at, and the
figures of both codes side by side. Nothing is typed in by hand; ``--check`` exits 1 when
the page differs from what the data gives (test_docs runs it).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _rng(values, fmt='{:.2f}', pct=False) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return '-'
    lo, hi = min(vals), max(vals)
    f = (lambda v: f'{100 * v:.1f} %') if pct else fmt.format
    return f(lo) if f(lo) == f(hi) else f'{f(lo)}-{f(hi)}'


def _measured(data: dict) -> str:
    m = data.get('machine', {})
    load = m.get('loadavg_at_start') or []
    return (f"{m.get('date_utc', '?')}, commit {m.get('git_commit', '?')}, {m.get('cpu', '?')} "
            f"{m.get('cores', '?')} cores, load average at start "
            f"{', '.join(f'{x:.2f}' for x in load)}")


def simulate_section(name: str, d: dict) -> list[str]:
    base = d['baseline']
    out = [f'### `{name}`: bench_simulate.py, best of {d["repeat"]}', '',
           f'Measured {_measured(d)}.', '',
           f'| simulate(), x real time (set-up included) | {base} | this tree | ratio |',
           '|---|---|---|---|']
    for r in d['simulate']:
        out.append(f'| {r["run"]} | {r["baseline"]:.1f} | {r["current"]:.1f} | '
                   f'{r["current"] / r["baseline"]:.2f} |')
    ob, oc = d['objects_us']['baseline'], d['objects_us']['current']
    out += ['', f'| a node\'s per-tick calls, us (case 2 FONTSM-DOB) | {base} | this tree |',
            '|---|---|---|']
    out += [f'| {k} | {ob[k]:.1f} | {oc[k]:.1f} |' for k in ob]
    mr = d['many_runs']
    out += ['', f'| many runs, 5 s case-2 runs per minute | {base} | this tree |', '|---|---|---|']
    for w in sorted(mr['baseline'], key=int):
        out.append(f'| {w} worker(s) | {mr["baseline"][w]["runs_per_minute"]:.0f} | '
                   f'{mr["current"][w]["runs_per_minute"]:.0f} |')
    return out + ['']


def core_stack_section(name: str, d: dict) -> list[str]:
    base, res = d['baseline'], d['results']

    def col(tree, mode, key, **kw):
        return _rng([r[key] for r in res[tree][mode]], **kw)
    return [f'### `{name}`: bench_core_stack.py (composed, no recorder, case 2 FONTSM-DOB)', '',
            f'Measured {_measured(d)}; ranges over the repeats.', '',
            f'| figure | {base} | this tree |', '|---|---|---|',
            f'| lockstep, x real time | {col("baseline", "lockstep", "speed")} | '
            f'{col("current", "lockstep", "speed")} |',
            f'| realtime, commands within 1 ms | {col("baseline", "realtime", "within_1ms", pct=True)} | '
            f'{col("current", "realtime", "within_1ms", pct=True)} |',
            f'| realtime, x real time | {col("baseline", "realtime", "speed")} | '
            f'{col("current", "realtime", "speed")} |', '']


STACK_FIGURES = {
    'ls_sep': 'lockstep, separate, no recorder',
    'ls_sep_rec': 'lockstep, separate, recorded',
    'rt_sep': 'realtime, separate, no recorder',
    'rt_sep_rec': 'realtime, separate, recorded',
    'rt_comp_rec': 'realtime, composed, recorded',
}


def stack_section(name: str, d: dict) -> list[str]:
    sbs = d['side_by_side']
    trees = list(sbs['trees'])
    engine = sbs.get('engine', 'builtin')
    out = [f'### `{name}`: bench_stack.py --only targets (case {d.get("case")}, '
           f'{d.get("controller")}, {d.get("duration")} s'
           + (f', engine {engine}' if engine != 'builtin' else '') + ')', '',
           f'Measured {_measured(d)}; ranges over the repeats; recorded runs timed from the '
           'recording\'s publication times (DDS source timestamps; a composed run\'s tick bundle: '
           'the in-process publications\'), the others from the plant.', '',
           '| figure | ' + ' | '.join(trees) + ' |', '|---' * (len(trees) + 1) + '|']
    for key, label in STACK_FIGURES.items():
        rows = sbs['results'].get(key)
        if not rows or not any(rows.get(t) for t in trees):
            continue
        cells = []
        for t in trees:
            rs = rows.get(t) or []
            if key.startswith('ls'):
                cells.append(f'{_rng([r["speed"] for r in rs])}x')
            else:
                cells.append(f'{_rng([r["within_1ms"] for r in rs], pct=True)} within 1 ms at '
                             f'{_rng([r["speed"] for r in rs])}x')
        out.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return out + ['']


def participant_join_section(name: str, d: dict) -> list[str]:
    a = d['args']
    out = [f'### `{name}`: participant_join.py ({a["runs"]} runs per tree, {a["mode"]}, '
           f'{a["duration"]} s, {a["joiners"]} participants joining each run, {a["hogs"]} CPU '
           'hogs beside it)', '', f'Measured {_measured(d)}.', '',
           '| tree | runs | runs that lost messages | messages lost per run | runs failed |',
           '|---|---|---|---|---|']
    for tree, s in d['summary'].items():
        label = Path(tree).name + (f' ({s["commit"]})' if s.get('commit') else '')
        out.append(f'| {label} | {s["runs"]} | {s["runs_with_loss"]} | '
                   f'{", ".join(str(n) for n in s["lost_per_run"])} | {s["runs_failed"]} |')
    return out + ['']


def shutdown_section(name: str, d: dict) -> list[str]:
    a = d['args']
    out = [f'### `{name}`: shutdown_trials.py ({a["trials"]} trial(s) per kind of process and '
           f'signal, {a["hogs"]} CPU hogs beside it)', '', f'Measured {_measured(d)}.', '',
           'Seconds from the signal to the end of the last process of the run (real time, '
           'case 2, FONTSM-DOB, recorded; the signal at a random moment of the first seconds).',
           '', '| process signalled | signal | trials | last process gone, s | uam-case exit '
           '| recordings finished and valid |', '|---|---|---|---|---|---|']
    keys = []
    for r in d['runs']:
        if (r['kind'], r['signal']) not in keys:
            keys.append((r['kind'], r['signal']))
    for kind, sig in keys:
        rs = [r for r in d['runs'] if r['kind'] == kind and r['signal'] == sig]
        exits = sorted({str(r.get('exit')) for r in rs})
        out.append(f'| {kind} | {sig} | {len(rs)} | {_rng([r.get("last_s") for r in rs])} | '
                   f'{", ".join(exits)} | {sum(1 for r in rs if r.get("recording_valid"))} of '
                   f'{len(rs)} |')
    s = d['summary']
    out += ['', f'Worst: {s["worst_last_s"]} s; trials over 5 s: {s["over_5_s"]}; '
                f'recordings not valid: {s["recordings_invalid"]}.']
    return out + ['']


def watch_section(name: str, d: dict) -> list[str]:
    a = d['args']
    out = [f'### `{name}`: watch_cost.py ({a["runs"]} runs per way, real time, {a["processes"]}, '
           f'{a["duration"]} s, {a["hogs"]} CPU hogs beside it)', '', f'Measured {_measured(d)}.',
           '', 'The plant\'s commands on time and within 1 ms, per run (range over runs; median). '
           '`copy`: a listener on /watch/joint_states from 1/3 of the run; `loop`: the same '
           'listener joined to the run\'s partition, on /joint_states itself.', '',
           '| watched | runs | failed | on time | median | within 1 ms | median | x real time |',
           '|---|---|---|---|---|---|---|---|']
    for way, s in d['summary'].items():
        rs = [r for r in d['runs'] if r['way'] == way]
        out.append(f'| {way} | {s["runs"]} | {s["runs_failed"]} | '
                   f'{_rng([r.get("on_time") for r in rs], pct=True)} | '
                   f'{_rng([s["on_time_median"]], pct=True)} | '
                   f'{_rng([r.get("within_1ms") for r in rs], pct=True)} | '
                   f'{_rng([s["within_1ms_median"]], pct=True)} | '
                   f'{_rng([r.get("speed") for r in rs])} |')
    return out + ['']


def _opening(title: str, d: dict, intro: str, cols: list[str]) -> list[str]:
    """A section's title, where it was measured, what it shows and its table's header."""
    return [f'### {title}', '', f'Measured {_measured(d)}.', '', intro, '',
            '| ' + ' | '.join(cols) + ' |', '|' + '---|' * len(cols)]


def pairs_section(name: str, d: dict) -> list[str]:
    out = _opening(f'`{name}`: simulate_pairs.py, {d["pairs"]} pairs per run', d,
                   f'A = {d["baseline"]}, B = {d["against"]}, each in a process of its own, taking '
                   'turns one 5 s run at a time. Ratio B/A per pair (below 1: B is faster): median '
                   '[quartiles].',
                   ['run', 'simulate(), set-up included', 'the closed loop alone', 'A fastest, ms',
                    'B fastest, ms'])
    for r in d['rows']:
        t, lo = r['total'], r['loop']
        out.append(f'| {r["run"]} | {t["median"]:.3f} [{t["q1"]:.3f}, {t["q3"]:.3f}] | '
                   f'{lo["median"]:.3f} [{lo["q1"]:.3f}, {lo["q3"]:.3f}] | {r["a_min_ms"]:.1f} | '
                   f'{r["b_min_ms"]:.1f} |')
    return out + ['']


def coupled_section(name: str, d: dict) -> list[str]:
    """bench_coupled.py: one tree, the coupled engine (and the hovering MuJoCo engine beside it)."""
    sim, hover = d['simulated_s'], any('mujoco_s' in r for r in d['rows'])
    cols = ['controller', 'coupled (uam): fastest, s', 'x real time', 'every run, s']
    step = d.get('mj_step_us', {})
    if hover:
        cols += ['hovering MuJoCo: fastest, s', 'x real time']
    out = _opening(f'`{name}`: bench_coupled.py, {d["repeat"]} run(s) per engine and controller', d,
                   f'One tree. In-process `simulate()` of {d["case"]} ({sim:g} s simulated), the '
                   'closed loop alone (the plant built before it); the runs taken round robin '
                   '(every controller and engine once, then again), in one process. Load average at the end '
                   f'{", ".join(f"{x:.2f}" for x in d["loadavg_at_end"])}. Target: '
                   f'>= {d["target_x_real_time"]:g}x real time on the coupled engine.', cols)
    for r in d['rows']:
        u = min(r['uam_s'])
        row = [r['controller'], f'{u:.3f}', f'{sim / u:.2f}', ', '.join(f'{w:.3f}' for w in r['uam_s'])]
        if hover:
            h = min(r['mujoco_s'])
            row += [f'{h:.3f}', f'{sim / h:.2f}']
        out.append('| ' + ' | '.join(row) + ' |')
    if step:
        out += ['', f'MuJoCo\'s step alone ({d["substeps"]} RK4 sub-steps a tick, the passive callback in '
                f'place; the fastest block of {d["mj_step_ticks"] // 5} ticks over the rounds): what a loop '
                'would reach if everything else took no time.', '',
                '| engine | us a tick | x real time at most |', '|---|---|---|']
        out += [f'| {e} | {us:.1f} | {d["dt_us"] / us:.2f} |' for e, us in step.items()]
    return out + ['']


def stack_engines_section(name: str, d: dict) -> list[str]:
    """bench_stack.py --engine A,B --rounds N: one tree, the node stack on each engine, the
    engines taken in turn in each round."""
    engines = d['engines']
    out = _opening(f'`{name}`: bench_stack.py --only realtime --engine {",".join(engines)}, '
                   f'{d["rounds"]} round(s)', d,
                   f'One tree. {d["case"]}, {d["controller"]}, {d["duration"]:g} s a run, real time '
                   '(1 kHz), each engine once a round, in turn. Recorded runs are timed from the '
                   'recording (the DDS source timestamps), the others from the plant\'s log; '
                   '*within 1 ms*: commands back within 1 ms of their state; *CPU*: the share of a '
                   'core each process took while the run ran. Ranges over the rounds.',
                   ['variant', 'engine', 'within 1 ms', 'at x real time', 'on time',
                    'messages lost', 'CPU'])
    variants = list(dict.fromkeys(r['variant'] for r in d['rows'] if r.get('engine')))
    for v in variants:
        for e in engines:
            rs = [r for r in d['rows'] if r['variant'] == v and r.get('engine') == e]
            if not rs:
                continue
            names = sorted({n for r in rs for n in (r.get('cpu_share') or {})})
            cpu = ', '.join(f'{n} {_rng([(r.get("cpu_share") or {}).get(n) for r in rs], "{:.2f}")}'
                            for n in names)
            lost = [r.get('lost_total') for r in rs]
            out.append(f'| {v} | {e} | {_rng([r.get("within_1ms") for r in rs], pct=True)} | '
                       f'{_rng([r.get("speed") for r in rs])} | '
                       f'{_rng([r.get("on_time_share") for r in rs], pct=True)} | '
                       f'{_rng(lost, "{:d}") if any(x is not None for x in lost) else "-"} | {cpu} |')
    failed = [r for r in d['rows'] if r.get('error')]
    errors = d.get('errors') or []
    out += ['', f'Runs that failed: {len(errors) + len(failed)}.']
    return out + ['']


def publish_cost_section(name: str, d: dict) -> list[str]:
    """publish_cost.py: one tree, a message object against its packed bytes."""
    out = _opening(f'`{name}`: publish_cost.py, the fastest of {d["rounds"]} rounds of {d["n"]}, '
                   f'{d["hogs"]} CPU hogs beside it', d,
                   'One tree. Microseconds a message. *build + serialize*: the message object made '
                   'and serialized (what rclpy does before the DDS write), against *pack*: its '
                   'bytes packed from the numbers (uam_control.ros.cdr_pack); no DDS. *publish*: '
                   'an object made beforehand against its bytes, one reliable reader in another '
                   'process (for the vehicle, the Odometry of the pair).',
                   ['message', 'build + serialize', 'pack', 'publish object', 'publish bytes'])
    for k, b in d['kinds'].items():
        out.append(f'| {k} | {b["build_serialize_us"]:.1f} | {b["pack_us"]:.1f} | '
                   f'{b["publish_object_us"]:.1f} | {b["publish_bytes_us"]:.1f} |')
    return out + ['']


def teardown_section(name: str, d: dict) -> list[str]:
    """teardown_times.py: one tree, each node's DDS teardown against its limit."""
    runs = [r for r in d['runs'] if 'error' not in r]
    out = _opening(f'`{name}`: teardown_times.py, {len(d["runs"])} runs, {d["hogs"]} CPU hogs '
                   'beside it', d,
                   'One tree. Four-node lockstep runs (case 2, FONTSM-DOB), SIGINT to every node '
                   'mid-run. *teardown*: the block under the time limit (its nodes destroyed, rclpy '
                   'shut down), per process; *gone*: when the process had ended, after the '
                   f'signal. The limit is {d["teardown_limit_s"]:g} s.',
                   ['node', 'teardowns', 'teardown, ms', 'gone after the signal, s', 'exit codes',
                    'limit fired'])
    for n in dict.fromkeys(k for r in runs for k in r):
        rs = [r[n] for r in runs]
        td = [1e3 * r['teardown_s'][0] for r in rs if r['teardown_s']]
        out.append(f'| {n} | {len(td)} | {_rng(td, "{:.0f}")} | {_rng([r["gone_s"] for r in rs])} | '
                   f'{", ".join(str(c) for c in sorted({r["exit"] for r in rs}))} | '
                   f'{sum(r["limit_fired"] for r in rs)} |')
    out += ['', f'Runs that failed to start: {len(d["runs"]) - len(runs)}.']
    return out + ['']


def plugin_cost_section(name: str, d: dict) -> list[str]:
    out = _opening(f'`{name}`: plugin_cost.py, {d["pairs"]} pairs per controller', d,
                   'The compiled closed loop of case 2 (5 s) of each built-in two ways, in turn in '
                   'one process: as a built-in\'s loop (the step called as a known function, '
                   'compiled into the loop) and as a plugin\'s (the same step called through its '
                   'function pointer). Microseconds per tick, median over the pairs; the same bits '
                   'both ways.',
                   ['controller', 'built-in\'s loop', 'plugin\'s loop', 'difference', 'ratio'])
    for r in d['rows']:
        out.append(f'| {r["controller"]} | {r["builtin_us"]:.2f} | {r["pointer_us"]:.2f} | '
                   f'{r["diff_us"]:+.2f} | {r["ratio"]:.3f} |')
    return out + ['']


def startup_section(name: str, d: dict) -> list[str]:
    trees = list(d['trees'])
    out = _opening(f'`{name}`: bench_startup.py, {d["repeats"]} runs per tree and way', d,
                   '`uam-case --case case2 --controller fontsm_dob --duration 0.5` (lockstep, '
                   'recorded), the trees in turn. Per node: seconds from the start of its process '
                   'to its `ready` (it may take tick 0); and from `uam-case`\'s start to the '
                   'plant\'s tick 0. `joining`: the node started alone into a run whose other '
                   'nodes and recorder are up and waiting (as a node restarted by hand), process '
                   'start to `ready`. Median [min, max] over the runs.',
                   ['processes', 'node'] + trees)
    for kind, rows in d['table'].items():
        for node, cells in rows.items():
            label = 'uam-case -> tick 0' if node == 'tick 0' else node
            out.append(f'| {kind} | {label} | ' + ' | '.join(
                '-' if cells.get(t) is None else f'{cells[t][0]:.2f} [{cells[t][1]:.2f}, {cells[t][2]:.2f}]'
                for t in trees) + ' |')
    return out + ['']


def soak_section(name: str, d: dict) -> list[str]:
    """One soak (bench/soak.py): memory over time per process, and the run's real-time figures."""
    way = f'{d["processes"]}, {"--rt" if d["rt"] else "no --rt"}, {d["hogs"]} CPU hogs beside it'
    engine = d.get('engine', 'builtin')    # (files from before the option: the default)
    if engine != 'builtin':
        way += f', engine {engine}'
    out = _opening(f'`{name}`: soak.py, {d["minutes"]:g} min real time, {way}', d,
                   f'`uam-case --mode realtime --processes {d["processes"]}'
                   + (f' --engine {engine}' if engine != 'builtin' else '') + '` (case 2, FONTSM-DOB, '
                   f'recorded), `uam-case` exit {d["launcher_exit"]} after {d["wall_s"]:.0f} s (the run, '
                   + (f'which ended at {d["run_ended_s"]:.0f} s, ' if d.get('run_ended_s') else '')
                   + 'then its analysis from the recording' + (
                       ', the hogs stopped' if d.get('run_ended_s') and d['hogs'] else '') + ').'
                   + (f' **The run failed**: {d["failure"]}.' if d.get('failure') else '') + ' '
                   'Resident memory (VmRSS) of each process from /proc every '
                   f'{d["sample_every_s"]:g} s; growth: the least-squares slope after the first '
                   'minute; CPU: its share of one core over the run.',
                   ['process', 'RSS after 1 min, MB', 'RSS end, MB', 'RSS max, MB', 'growth, MB/min',
                    'CPU'])
    for proc, r in d['per_process'].items():
        slope = r['rss_mb_per_min']
        # (a run of under a minute and a few samples: no slope, and its first sample)
        growth = f'{slope:+.3f}' if slope == slope else '- (a run under 1 min)'
        out.append(f'| {proc} | {r["rss_mb_start"]:.1f} | {r["rss_mb_end"]:.1f} | {r["rss_mb_max"]:.1f} | '
                   f'{growth} | {100 * r["cpu_share"]:.1f} % |')
    # memory over time: every 5 minutes of the wall clock, to the last sample (a run slower
    # than real time, and the launcher's analysis of the recording after it, take longer)
    last = max((x[-1][0] for x in d['raw'].values() if x), default=60.0 * d['minutes'])
    marks = [60.0 * m for m in range(0, int(last // 60) + 1, 5)]
    out += ['', '| RSS, MB, at minute | ' + ' | '.join(f'{m / 60:g}' for m in marks) + ' |',
            '|---|' + '---|' * len(marks)]
    for proc, samples in d['raw'].items():
        cells = []
        for m in marks:
            near = [x for x in samples if x[0] >= m]
            cells.append(f'{near[0][1] / 2**20:.0f}' if near else '-')
        out.append(f'| {proc} | ' + ' | '.join(cells) + ' |')
    r = d.get('run') or {}
    rec = r.get('from_recording') or {}
    out += ['', '| the run | |', '|---|---|',
            f'| ticks | {r.get("ticks", "-")} |',
            f'| commands on time (stepped with their own tick\'s command) | {r.get("on_time", "-")} |',
            f'| missing, late | {r.get("missing", "-")}, {r.get("late", "-")} |',
            f'| deadline misses (periods that overran) | {r.get("overruns", "-")} |',
            f'| safe-torque ticks | {r.get("safe_ticks", "-")} |',
            f'| commands within 1 ms, from the recording | {_rng([rec.get("within_1ms")], pct=True)} |',
            f'| x real time, from the recording | {_rng([rec.get("speed")], fmt="{:.3f}")} |',
            f'| messages lost (published, not recorded) | {r.get("lost_total", "-")} |']
    fl = d.get('floor')
    if fl:
        out.append(f'| floor just before: the bare 3-process rclpy chain (floor_chain.py, realtime, '
                   f'normal scheduling, the same hogs) | {100 * fl["within_1ms"]:.1f} % within 1 ms at '
                   f'{fl["ticks_per_s"] / 1000:.2f}x |')
    sched = d.get('scheduling') or {}
    if sched:
        out.append('| scheduling in force | ' + '; '.join(
            f'{p} {v.get("policy", "?")} {v.get("priority", "")}'.rstrip() for p, v in sched.items()
            if isinstance(v, dict)) + ' |')
    fr = d.get('fractional')
    if fr:
        out.append(f'| fractional operator, held memory at the start and the end | '
                   f'{fr["held_bytes_start"]} B, {fr["held_bytes_end"]} B |')
    return out + ['']


def soak_summary(soaks: list[tuple[str, dict]]) -> list[str]:
    """One line per soak of the folder, in name order: the figures the sections below give."""
    out = ['### The soaks at a glance', '',
           'One line per file below: `uam-case` exit, x real time and commands within 1 ms from '
           'the recording, commands on time (the plant\'s count of ticks stepped with their own '
           'tick\'s command, of the ticks), deadline misses, messages lost, the largest memory '
           'growth of a process other than the recorder (whose chunk index grows with the file) '
           'and the floor of the machine just before.', '',
           '| soak | commit | exit | x real time | within 1 ms | on time | deadline misses | lost '
           '| growth, MB/min | floor before |', '|---|---|---|---|---|---|---|---|---|---|']
    for name, d in soaks:
        r = d.get('run') or {}
        rec = r.get('from_recording') or {}
        way = f'{d["processes"]}{", --rt" if d["rt"] else ""}, ' + \
            (f'{d["hogs"]} hogs' if d['hogs'] else 'quiet') + \
            (f', engine {d["engine"]}' if d.get('engine', 'builtin') != 'builtin' else '')
        ticks, on = r.get('ticks'), r.get('on_time')
        growth = [v['rss_mb_per_min'] for p, v in d['per_process'].items()
                  if p != 'recorder' and v['rss_mb_per_min'] == v['rss_mb_per_min']]
        fl = d.get('floor')
        cells = [f'{way} (`{name}`)', str(d['machine'].get('git_commit', '?')),
                 str(d['launcher_exit']),
                 '-' if rec.get('speed') is None else f'{rec["speed"]:.2f}',
                 _rng([rec.get('within_1ms')], pct=True),
                 '-' if not ticks or on is None else f'{100 * on / ticks:.1f} %',
                 '-' if r.get('overruns') is None else f'{r["overruns"]:,}',
                 str(r.get('lost_total', '-')),
                 f'{max(growth):+.3f}' if growth else '-',
                 '-' if not fl else f'{100 * fl["within_1ms"]:.1f} % at '
                                    f'{fl["ticks_per_s"] / 1000:.2f}x']
        out.append('| ' + ' | '.join(cells) + ' |')
    return out + ['']


def analyze_section(name: str, d: dict) -> list[str]:
    rec = d['recording']
    what = (f'a {rec["seconds"]:g} s real-time composed session recorded for it' if rec['seconds']
            else f'`{rec["given"]}`')
    out = _opening(f'`{name}`: bench_analyze.py, {d["repeats"]} load{"" if d["repeats"] == 1 else "s"} per tree', d,
                   f'`uam_control.tools.analyze.load_session` of {what} ({rec["messages"]} '
                   f'messages, {rec["ticks"]} ticks, {rec["bytes"] / 2**20:.0f} MB), each load in a '
                   'process of its own, the trees in turn. Wall time of the load (median and '
                   'fastest), messages per second (fastest), peak resident memory of the '
                   'process. The same bits from every load (a hash of the rebuilt arrays, '
                   f'metrics and run figures): **{"yes" if d["same_bits"] else "no"}**.',
                   ['tree', 'load, s (median)', 'load, s (fastest)', 'messages per s',
                    'peak RSS, MB'])
    for tree, s in d['summary'].items():
        out.append(f'| {tree} | {s["wall_s_median"]:.2f} | {s["wall_s_min"]:.2f} | '
                   f'{s["messages_per_s"]:,.0f} | {s["maxrss_mb"]:.0f} |')
    return out + ['']


def render(folder: Path) -> str:
    title = folder.name
    lines = [f'# Side by side: {title}', '',
             f'Generated by `bench/side_by_side.py {folder.relative_to(ROOT)}` from the bench '
             'JSON files kept in that folder (each names its machine, commit and load); do not '
             'edit by hand. Both codes of a file were measured in one session, alternating.', '']
    files = [(path.name, json.loads(path.read_text())) for path in sorted(folder.glob('*.json'))]
    soaks = [(name, d) for name, d in files if d.get('bench') == 'soak']
    if soaks:
        lines += soak_summary(soaks)
    for name, d in files:
        path = folder / name
        bench = d.get('bench')
        if bench == 'analyze':
            lines += analyze_section(path.name, d)
        elif 'summary' in d and 'runs' in d and 'kinds' in d.get('args', {}):
            lines += shutdown_section(path.name, d)
        elif 'summary' in d and 'runs' in d and 'ways' in d.get('args', {}):
            lines += watch_section(path.name, d)
        elif 'summary' in d and 'runs' in d:
            lines += participant_join_section(path.name, d)
        elif bench == 'simulate':
            lines += simulate_section(path.name, d)
        elif bench == 'simulate_pairs':
            lines += pairs_section(path.name, d)
        elif bench == 'teardown_times':
            lines += teardown_section(path.name, d)
        elif bench == 'publish_cost':
            lines += publish_cost_section(path.name, d)
        elif bench == 'plugin_cost':
            lines += plugin_cost_section(path.name, d)
        elif bench == 'coupled':
            lines += coupled_section(path.name, d)
        elif bench == 'startup':
            lines += startup_section(path.name, d)
        elif bench == 'soak':
            lines += soak_section(path.name, d)
        elif bench == 'stack' and d.get('engines') and not d.get('side_by_side'):
            lines += stack_engines_section(path.name, d)
        elif 'side_by_side' in d:
            lines += stack_section(path.name, d)
        elif 'results' in d and 'baseline' in d:
            lines += core_stack_section(path.name, d)
        else:
            raise SystemExit(f'{path}: not a side-by-side bench file')
    return '\n'.join(lines).rstrip() + '\n'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('folder', type=Path)
    ap.add_argument('--out', type=Path)
    ap.add_argument('--check', action='store_true', help='exit 1 if --out is not current')
    args = ap.parse_args(argv)
    folder = args.folder.resolve()
    out = args.out or ROOT / 'docs' / f'benchmarks_{folder.name}.md'
    text = render(folder)
    if args.check:
        current = out.read_text() if out.is_file() else ''
        if current != text:
            print(f'{out} is not what {folder} gives: run bench/side_by_side.py {args.folder}',
                  file=sys.stderr)
            return 1
        return 0
    out.write_text(text)
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
