"""The MuJoCo plant beside the built-in one: agreement, closed-loop metrics, speed.

    .venv/bin/python bench/bench_mujoco.py [--quick] [--no-ros]

1. the same torque sequence on both plants over 2 s (disturbances on): the largest
   difference of q, qdot, theta, thetadot, F_e, Xdd;
2. closed-loop case 2 (5 s) for the three controllers on both plants: metrics side by side;
3. the speed of the plant objects in-process (measure + step per tick, ticks/s, x real time;
   MuJoCo with the compiled and with the Python callback)
   and of the whole in-process loop;
4. the plant node in lockstep and in real time (uam-case, composed and separate processes,
   recorded) on both engines: x real time and, in real time, on time and within 1 ms.

Prints tables (Markdown) and writes results/bench/mujoco.json. The ROS part needs
ROS_DOMAIN_ID (default 61) and keeps discovery on localhost.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import RESULTS, machine, write_json  # noqa: E402

CONTROLLERS = ('fontsm_dob', 'fontsm', 'pd_leso')
METRICS = ('rmse_x', 'rmse_z', 'iae_x', 'iae_z', 'max_abs_x', 'max_abs_z', 'fe_rms_x', 'fe_rms_z', 'u_peak_x')


def _torques(plant, n, dt):
    t = np.arange(n) * dt
    hold = plant.arm.gravity(plant.q0)
    return hold[None, :] + np.stack([1.5 * np.sin(2 * np.pi * 1.3 * t), 1.0 * np.sin(2 * np.pi * 0.9 * t + 1.0),
                                     0.6 * np.sin(2 * np.pi * 2.1 * t + 2.0)], axis=1)


def agreement(cfg, seconds=2.0) -> dict:
    from uam_control.trajectory import case_plan
    from uam_sim.plant import Plant
    q0 = case_plan(cfg, 'case2').q_start
    a, b = Plant(cfg, q0), Plant(cfg, q0, engine='mujoco')
    n = int(round(seconds / cfg.simulation.dt)) + 1
    tau = _torques(a, n, cfg.simulation.dt)
    err, rng = {}, {}
    keys = ('q', 'qd', 'theta', 'thetad', 'F_e', 'Xdd')
    lo = {k: np.full(2 if k in ('F_e', 'Xdd') else 3, np.inf) for k in keys}
    hi = {k: -lo[k] for k in keys}
    for k in range(n):
        ma, mb = a.measure(), b.measure()
        for key in keys:
            err[key] = max(err.get(key, 0.0), float(np.max(np.abs(ma[key] - mb[key]))))
            lo[key], hi[key] = np.minimum(lo[key], ma[key]), np.maximum(hi[key], ma[key])
        if k < n - 1:
            a.step(tau[k])
            b.step(tau[k])
    for key in keys:
        rng[key] = float(np.max(hi[key] - lo[key]))
    return {'seconds': seconds, 'max_abs_difference': err, 'range_of_signal': rng}


def closed_loop(cfg) -> dict:
    from uam_control.metrics import case_metrics
    from uam_sim.simulate import simulate, simulate_ticks
    out = {}
    for alg in CONTROLLERS:
        a = simulate(cfg, case='case2', controller=alg)
        t0 = time.perf_counter()
        b = simulate_ticks(cfg, case='case2', controller=alg, engine='mujoco')
        wall = time.perf_counter() - t0
        ma, mb = case_metrics(a), case_metrics(b)
        out[alg] = {'builtin': {k: ma[k] for k in METRICS}, 'mujoco': {k: mb[k] for k in METRICS},
                    'max_rel_difference': max(abs(ma[k] - mb[k]) / abs(ma[k]) for k in ma if ma[k] != 0),
                    'max_q_difference': float(np.max(np.abs(a.q - b.q))),
                    'max_tau_difference': float(np.max(np.abs(a.tau - b.tau))),
                    'mujoco_loop_wall_s': wall}
    return out


def plant_speed(cfg, seconds=5.0, repeats=3) -> dict:
    from uam_control.trajectory import case_plan
    from uam_sim.plant import make_plant
    from uam_sim.simulate import simulate, simulate_ticks
    q0 = case_plan(cfg, 'case2').q_start
    n = int(round(seconds / cfg.simulation.dt))
    out = {}
    # the MuJoCo engine with either caller of its passive forces (uam_sim.mujoco_callback)
    for engine, label, options in (('builtin', 'builtin', {}), ('mujoco', 'mujoco', {}),
                                   ('mujoco', 'mujoco (Python callback)', {'callback': 'python'})):
        best = np.inf
        for _ in range(repeats):
            p = make_plant(cfg, q0, engine, **options)
            tau = _torques(p, n, cfg.simulation.dt)
            t0 = time.perf_counter()
            for k in range(n):
                p.measure()
                p.step(tau[k])
            best = min(best, time.perf_counter() - t0)
        out[label] = {'us_per_tick': 1e6 * best / n, 'ticks_per_s': n / best,
                      'x_real_time': n * cfg.simulation.dt / best}
        if options:
            continue
        t0 = time.perf_counter()
        if engine == 'builtin':
            simulate(cfg, case='case2', controller='fontsm_dob')
        else:
            simulate_ticks(cfg, case='case2', controller='fontsm_dob', engine='mujoco')
        out[label]['closed_loop_case2_wall_s'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate_ticks(cfg, case='case2', controller='fontsm_dob')
    out['builtin']['python_loop_case2_wall_s'] = time.perf_counter() - t0
    return out


def node_runs(duration: float, quick: bool) -> list:
    from uam_control.tools.launcher import RunError, run_case
    domain = int(os.environ.get('ROS_DOMAIN_ID', '61'))
    rows = []
    combos = [(mode, proc) for mode in ('lockstep', 'realtime') for proc in ('composed', 'separate')]
    if quick:
        combos = [('lockstep', 'composed'), ('realtime', 'composed')]
    with tempfile.TemporaryDirectory(prefix='bench_mujoco_') as tmp:
        for mode, proc in combos:
            for engine in ('builtin', 'mujoco'):
                for attempt in (1, 2):   # once more after a failed run (a loaded machine), said so
                    try:
                        r = run_case(case='case2', controller='fontsm_dob', mode=mode, processes=proc,
                                     engine=engine, out=Path(tmp) / f'{mode}_{proc}_{engine}_{attempt}',
                                     duration=duration, domain_id=domain, progress=False)
                        break
                    except RunError as exc:
                        print(f'bench_mujoco: {mode} {proc} {engine}: run {attempt} failed: {exc}',
                              file=sys.stderr)
                else:
                    continue
                run = r['meta']
                n = max(1, run['ticks'] - 1)
                rows.append({'mode': mode, 'processes': proc, 'engine': engine, 'speed': run.get('speed'),
                             'on_time': run.get('on_time', 0) / n if mode == 'realtime' else None,
                             'within_1ms': run.get('within_1ms'), 'missing': run.get('missing'),
                             'overruns': run.get('overruns'), 'rmse_x': r['metrics'].get('rmse_x'),
                             'rmse_z': r['metrics'].get('rmse_z'), 'engine_recorded': run.get('engine'),
                             'attempt': attempt})
    return rows


def _f(v) -> str:
    return '-' if v is None else f'{v:.2f}'


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--quick', action='store_true', help='fewer repeats, composed node runs only')
    p.add_argument('--no-ros', action='store_true', help='skip the node runs')
    p.add_argument('--duration', type=float, default=2.0, help='simulated s of each node run (default 2)')
    args = p.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import mujoco

    from uam_control.config import load_config
    cfg = load_config()
    res = {'machine': machine(), 'mujoco': mujoco.__version__}
    print(f"mujoco {mujoco.__version__}; {res['machine']['cpu']}, load {res['machine']['loadavg_at_start']}")

    ag = res['agreement'] = agreement(cfg)
    print('\n### Same torques, 2 s, disturbances on: largest difference MuJoCo - built-in\n')
    print('| signal | max abs difference | range of the signal |\n|---|---:|---:|')
    for k, v in ag['max_abs_difference'].items():
        print(f"| {k} | {v:.2e} | {ag['range_of_signal'][k]:.3g} |")

    cl = res['closed_loop'] = closed_loop(cfg)
    print('\n### Closed-loop case 2, 5 s: built-in / MuJoCo\n')
    print('| controller | ' + ' | '.join(METRICS) + ' | max rel diff | max dq (rad) |')
    print('|---|' + '---:|' * (len(METRICS) + 2))
    for alg, v in cl.items():
        for eng in ('builtin', 'mujoco'):
            cells = ' | '.join(f"{v[eng][k]:.6e}" for k in METRICS)
            extra = f" | {v['max_rel_difference']:.1e} | {v['max_q_difference']:.1e}" if eng == 'mujoco' else ' | | '
            print(f'| {alg} ({eng}) | {cells}{extra} |')

    sp = res['plant_speed'] = plant_speed(cfg, repeats=1 if args.quick else 3)
    print('\n### Plant objects in-process (measure + step a tick, 5 s)\n')
    print('| engine | us/tick | ticks/s | x real time | closed loop case 2 (s) |\n|---|---:|---:|---:|---:|')
    for eng, v in sp.items():
        print(f"| {eng} | {v['us_per_tick']:.1f} | {v['ticks_per_s']:.0f} | {v['x_real_time']:.1f} | "
              f"{_f(v.get('closed_loop_case2_wall_s'))} |")
    print(f"(built-in plant in the same Python loop: {sp['builtin']['python_loop_case2_wall_s']:.2f} s)")

    if not args.no_ros:
        rows = res['nodes'] = node_runs(args.duration, args.quick)
        print(f'\n### The plant node, case 2 fontsm_dob, {args.duration:g} s, recorded (uam-case)\n')
        print('| mode | processes | engine | x real time | on time | within 1 ms | missing | overruns |')
        print('|---|---|---|---:|---:|---:|---:|---:|')
        for r in rows:
            def pct(x):
                return '-' if x is None else f'{100 * x:.1f}%'
            print(f"| {r['mode']} | {r['processes']} | {r['engine']} | {r['speed']:.2f} | {pct(r['on_time'])} | "
                  f"{pct(r['within_1ms']) if r['mode'] == 'realtime' else '-'} | "
                  f"{r['missing'] if r['mode'] == 'realtime' else '-'} | "
                  f"{r['overruns'] if r['mode'] == 'realtime' else '-'} |")
    write_json(RESULTS / 'mujoco.json', res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
