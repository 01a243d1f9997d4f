"""uam-case: run the paper's cases with the ROS nodes, record them and report the results.

Each run (one case, one controller) starts, as processes of this Python (``python -m
<module>``: the same interpreter and packages as this launcher, in a venv or a colcon
install alike), first the recorder (``uam_control.ros.recorder``, every topic into
``OUT/<case>_<controller>/session.mcap`` with the session's description: case,
controller, mode, processes, every parameter, seed, package version, git commit), then at
once the nodes, separately (planner, observer for FONTSM-DOB, controller, plant) or
composed in one process, and waits until the recorder's run record says it records. The nodes wait for the recorder on their
own publishers and the plant for the others' ``ready`` before tick 0 (see
``uam_control.ros.common``, "Recording"), so the recording holds every message of the run,
once. The launcher shows the simulated time on stderr, waits for the plant to finish,
ends every process it started (SIGINT, then SIGTERM, then SIGKILL, by pid; the recorder
last, with SIGINT, which finishes its file), and analyses the recording alone
(``uam-analyze``'s :func:`uam_control.tools.analyze.load_session`). It writes to
``OUT/<case>_<controller>/``: ``session.mcap``, ``metrics.json`` (metrics, run figures,
messages published and recorded per topic) and ``logs/<node>.out|.err``. Runs are
sequential; the first failure (a node or the recorder that exits non-zero, is killed or
times out, or the recording of a completed run that is incomplete) stops the batch, and
the launcher exits 1 naming it (the recording of the failed run stays, cut short). At the
end it writes, from the recordings, ``OUT/metrics.{md,csv,json}``, the figures of each
case (``OUT/figures``), an animation of each run (``OUT/animations/<case>_<controller>.gif``;
``--no-animate``, or ``--no-plots`` alone, skips it) and, when all three controllers ran
case 2, the comparison with the paper (``OUT/reduction.{md,json}``), and prints the
tables. SIGINT or SIGTERM ends everything the same way (exit 130); the recording is then
finished, marked cut short.

Without arguments: the paper's two cases, all three controllers, separate processes, lockstep
(``--case hover``: station keeping, not the paper's).
ROS isolation: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set, and a
``ROS_DOMAIN_ID`` of its own unless set (or given with ``--domain-id``).

This module is the command line and :func:`run_case`, which composes the parts in
:mod:`uam_control.tools.run` (options checked once, the DDS profile, the command lines,
supervision, the session read back). Their public names are re-exported here
(``__all__``): other code and the tests import them from the launcher.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from uam_control import realtime
from uam_control.config import CASES, CONTROLLERS, PAPER_CASES, PAPER_CONTROLLERS, PROFILES, ConfigError
from uam_control.ros.interface import INTERFACES, MODES
from uam_control.tools.run import RunError
from uam_control.tools.run.commands import (NODE_MODULES, RECORDER_MODULE, WATCH_NAMESPACE,
                                            interface_arguments,
                                            interface_topics, node_argv, node_commands,
                                            recorder_command, ros_arguments, run_environment,
                                            session_description, write_commands)
from uam_control.tools.run.dds_profile import (FASTDDS_PROFILES_VARIABLE, RUN_TOKEN,
                                               fastdds_profile, use_run_profile)
from uam_control.tools.run.options import ENGINES, PROCESSES, RunOptions, RunPlan, plan_run
from uam_control.tools.run.progress import announce
from uam_control.tools.run.session import (EXIT_MEANING, end_record_path, failed_node,
                                           integrity_report, published_counts, read_session,
                                           scheduling_lines, scheduling_report)
from uam_control.tools.run.supervise import supervise

__all__ = [
    # this module's own
    'run_case', 'run', 'write_report', 'build_parser', 'main',
    # the parts' public names, which other code and the tests import from here
    'RunError', 'RunOptions', 'RunPlan', 'plan_run', 'PROCESSES', 'ENGINES',
    'FASTDDS_PROFILES_VARIABLE', 'RUN_TOKEN', 'fastdds_profile',
    'RECORDER_MODULE', 'NODE_MODULES', 'run_environment', 'node_argv', 'ros_arguments',
    'interface_arguments', 'session_description',
    'EXIT_MEANING', 'end_record_path', 'published_counts', 'integrity_report', 'failed_node',
]


# ----------------------------------------------------------------------------- a run

def run_case(*, case: str, controller: str, mode: str = 'lockstep', processes: str = 'separate',
             out: str | os.PathLike, duration: float | None = None,
             params_files: Sequence[str | os.PathLike] | None = None, profile: str = 'tuned',
             lockstep_timeout: float = 5.0, startup_timeout: float = 30.0,
             domain_id: int | None = None, env: Mapping[str, str] | None = None,
             progress: bool = True, python: str | None = None,
             interface: str = 'native',
             engine: str = 'builtin', rt_priority: int = 0,
             cpus: str | None = None, lock_memory: bool = True) -> dict[str, Any]:
    """Run one case with one controller over ROS, record it and analyse the recording.

    The recorder starts first (``OUT/<case>_<controller>/session.mcap``, with the session
    description: case, controller, mode, processes, duration, every parameter, seed,
    package version, git commit); the nodes get ``wait_for_recorder`` and the plant
    ``wait_for_nodes``, so the recording holds every message of the run from tick 0 (see
    uam_control.ros.common, "Recording"). After the nodes the recorder is ended with SIGINT;
    the results are computed from the recording alone (:func:`uam_control.tools.analyze.
    load_session`), as ``uam-analyze`` does.

    Parameters
    ----------
    case : 'case1', 'case2' or 'hover'
    controller : 'fontsm_dob', 'fontsm' or 'pd_leso'
    mode : 'lockstep' (deterministic, the numbers of simulate()) or 'realtime' (1/dt wall clock)
    processes : 'separate' (one process per node) or 'composed' (one process)
    out : folder; the run writes ``out/<case>_<controller>/``
    duration : s, optional (default: the case's)
    params_files : extra ROS params files, laid over config/uam.yaml and the profile
    profile : 'tuned', 'paper' or the path of a profile .yaml file, the gain profile
    lockstep_timeout, startup_timeout : s, the nodes' time limits
    domain_id : ROS_DOMAIN_ID of the nodes (default: the environment's, else one of its own)
    env : environment of the nodes (default os.environ), isolation added
    progress : show the simulated time on stderr (from /plant_status, followed in this process:
        its participant loads the run's Fast DDS profile, which Fast DDS reads once a process,
        so stack topics this process subscribes or publishes later are in ``uam-case``'s
        partition; pass False from a program that goes on to use rclpy itself)
    python : interpreter of the nodes (default sys.executable)
    interface : 'native' (the stack's topics) or 'ros2_control' (/joint_states by name, the
        force sensor broadcaster's wrench, Float64MultiArray commands; real time only:
        uam_control.ros.ros2_control)
    engine : the plant's dynamics, 'builtin', 'mujoco' or 'uam' (the whole aircraft; the plant
        node's ``engine``)
    rt_priority : 0 (normal scheduling) or the run's SCHED_FIFO priority (1..99): every
        process at it less its place on the tick's path (plant, observer, controller,
        planner, the recorder below them), memory locked (uam_control.realtime; a process
        that may not warns and runs with normal scheduling)
    cpus : CPU list the nodes are pinned to (``2-3``), or None
    lock_memory : with ``rt_priority``, lock every process's memory (mlockall)

    Returns
    -------
    dict
        ``case, controller, mode, processes, run_dir, recording`` (the .mcap), ``logs``
        (node -> stderr path), ``exit_codes``, ``analysis`` (the SessionAnalysis),
        ``result`` (SimResult from the recording), ``meta`` (speed, wall_time, realtime
        counts ... from the recording), ``metrics`` (case_metrics), ``published`` and
        ``recorded`` (topic -> messages), ``wall`` (s, the whole run), ``scheduling``
        (process -> the scheduling in force in it, from its end record).

    Raises
    ------
    ConfigError
        Bad arguments or configuration (nothing is started).
    RunError
        A node or the recorder failed (``.node`` names it), or the recording of a run that
        completed is incomplete; every process has been ended.
    """
    return run(RunOptions(case=case, controller=controller, mode=mode, processes=processes,
                          out=out, duration=duration, params_files=params_files or (),
                          profile=profile, lockstep_timeout=lockstep_timeout,
                          startup_timeout=startup_timeout, domain_id=domain_id, env=env,
                          progress=progress, python=python, interface=interface, engine=engine,
                          rt_priority=rt_priority, cpus=cpus, lock_memory=lock_memory))


def run(options: RunOptions) -> dict[str, Any]:
    """:func:`run_case` of checked options: the configuration and the plan first (a
    ConfigError before anything is written), then the run's folder (emptied of an earlier
    run's files), environment, DDS profile and command lines, the processes, and the
    recording read back; writes ``metrics.json``. Returns and raises as run_case."""
    plan = plan_run(options)
    run_dir, log_dir, recording = options.run_dir, options.log_dir, options.recording
    log_dir.mkdir(parents=True, exist_ok=True)
    for stale in (recording, run_dir / 'metrics.json', run_dir / 'run.npz'):
        stale.unlink(missing_ok=True)
    for stale in log_dir.glob('*.*'):
        stale.unlink(missing_ok=True)
    env = run_environment(options.env, options.domain_id, run_dir / 'ros_log')
    interface_args, interface_record = interface_arguments(options.interface)
    partition = use_run_profile(env, run_dir, extra_topics=interface_topics(interface_record))
    session = session_description(
        case=options.case, controller=options.controller, mode=options.mode,
        processes=options.processes, duration=plan.duration, ticks=plan.ticks, cfg=plan.cfg,
        profile=options.profile, files=plan.files, nodes=plan.processes,
        interface=interface_record, engine=options.engine, rt_priority=options.rt_priority,
        cpus=options.cpus, lock_memory=options.lock_memory)
    rec_cmd = recorder_command(plan, session)
    commands = node_commands(plan, interface_args)
    write_commands(run_dir / 'commands.txt', env, partition, commands, rec_cmd)
    if options.progress:
        announce(options.label, plan.duration, env, partition, WATCH_NAMESPACE)

    t_start = time.monotonic()
    exit_codes = supervise(plan, env=env, nodes=commands, recorder=rec_cmd)
    wall = time.monotonic() - t_start
    analysis, published, integrity = read_session(plan)
    names = list(plan.processes)
    scheduling = scheduling_report(log_dir, names + ['recorder'])
    for line in scheduling_lines(scheduling):
        print(f'uam-case: {options.label}: {line}', file=sys.stderr)
    ident = {'case': options.case, 'controller': options.controller, 'mode': options.mode,
             'processes': options.processes, 'interface': options.interface,
             'engine': options.engine}
    row = {**ident, 'recording': str(recording), 'metrics': analysis.metrics,
           'run': analysis.run, 'published': published, 'recorded': analysis.counts,
           'partition': partition, **integrity, 'launcher_wall_time': wall,
           'realtime': {'rt_priority': options.rt_priority, 'cpus': options.cpus,
                        'lock_memory': bool(options.rt_priority) and options.lock_memory},
           'scheduling': scheduling}
    (run_dir / 'metrics.json').write_text(json.dumps(row, indent=2, default=float) + '\n')
    return {**ident, 'run_dir': run_dir, 'recording': recording,
            'logs': {n: log_dir / f'{n}.err' for n in names + ['recorder']},
            'exit_codes': exit_codes, 'analysis': analysis, 'result': analysis.result,
            'meta': analysis.run, 'metrics': analysis.metrics, 'published': published,
            'recorded': analysis.counts, 'wall': wall, 'partition': partition, **integrity,
            'scheduling': scheduling}


# ----------------------------------------------------------------------------- report

def write_report(results: Sequence[Mapping[str, Any]], out: str | os.PathLike,
                 plots: bool = True) -> str:
    """Write OUT/metrics.{md,csv,json}, the figures and the paper comparison from the
    runs' recordings (:func:`uam_control.tools.analyze.write_report`); return the
    Markdown text (also written as OUT/metrics.md)."""
    from uam_control.tools.analyze import write_report as analysis_report
    return analysis_report([r['analysis'] for r in results], out, plots=plots)


# ----------------------------------------------------------------------------- CLI

def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f'{text!r}: must be > 0')
    return v


def _domain(text: str) -> int:
    if not text.isdigit() or not 0 <= int(text) <= 232:
        raise argparse.ArgumentTypeError(f'{text!r}: must be an integer in 0..232')
    return int(text)


def _rt_priority(text: str) -> int:
    try:
        return realtime.check_priority(text, allow_off=False)
    except ConfigError:
        raise argparse.ArgumentTypeError(
            f'{text!r}: must be an integer in {realtime.range_text()} (the SCHED_FIFO '
            'priorities of this system)') from None


def _cpus(text: str) -> str:
    try:
        return realtime.format_cpus(realtime.parse_cpus(text, '--cpus') or ())
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(': ', 1)[-1]) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='uam-case', description=__doc__.split('\n\n')[0],
                                epilog='Without arguments: --case all --controller paper '
                                       '--mode lockstep --processes separate. --controller paper '
                                       'is the paper\'s three (' + ', '.join(PAPER_CONTROLLERS) + '); '
                                       'all is every registered controller, plugins included.')
    p.add_argument('--case', choices=CASES + ('all',), default='all',
                   help="one case, or all: the paper's two (" + ', '.join(PAPER_CASES) + ')')
    p.add_argument('--controller', choices=CONTROLLERS + ('paper', 'all'), default='paper',
                   help='one controller, the paper\'s three (paper, the default) or every registered one '
                        '(all: the benchmark\'s baselines and installed plugins too)')
    p.add_argument('--mode', choices=MODES, default='lockstep')
    p.add_argument('--processes', choices=PROCESSES, default='separate')
    p.add_argument('--interface', choices=INTERFACES, default='native',
                   help='topics between the plant and the controller side: the stack\'s own '
                        '(native) or the ros2_control conventions (real time only; default: '
                        '%(default)s)')
    p.add_argument('--engine', choices=ENGINES, default='builtin',
                   help="the plant's dynamics: builtin, mujoco (the hovering arm in MuJoCo) or uam (the "
                        "whole aircraft, flight controller and wind; adds /odometry and /imu) (default: builtin)")
    p.add_argument('--out', default='results/uam-case', metavar='DIR',
                   help='output folder (default: %(default)s)')
    p.add_argument('--duration', type=_positive, metavar='S', help="simulated time (default: the case's)")
    p.add_argument('--profile', default='tuned', metavar='NAME|FILE',
                   help=f'gain profile: {", ".join(PROFILES)} or a profile .yaml file '
                        '(default: tuned)')
    p.add_argument('--params-file', action='append', default=[], metavar='F',
                   help='ROS params file laid over the defaults (repeatable; later wins)')
    p.add_argument('--lockstep-timeout', type=_positive, default=5.0, metavar='S')
    p.add_argument('--startup-timeout', type=_positive, default=30.0, metavar='S')
    p.add_argument('--domain-id', type=_domain, metavar='N', help='ROS_DOMAIN_ID of the nodes')
    p.add_argument('--rt', type=_rt_priority, nargs='?', const=realtime.DEFAULT_PRIORITY,
                   default=0, metavar='PRIO',
                   help='real-time scheduling: every process SCHED_FIFO, the plant at PRIO '
                        '(default 50), the observer, controller and planner one below the '
                        'other, the recorder below them; memory locked; a process that may '
                        'not warns and runs normally (docs/realtime.md)')
    p.add_argument('--no-mlock', dest='lock_memory', action='store_false',
                   help='with --rt: do not lock the processes\' memory (mlockall makes all of '
                        'it resident: about 1 GB a process)')
    p.add_argument('--cpus', type=_cpus, metavar='LIST',
                   help='pin the nodes to these CPUs (taskset -c form: 2,3 or 2-3); the '
                        'recorder is not pinned')
    p.add_argument('--no-plots', action='store_true', help='skip the figures')
    p.add_argument('--quiet', action='store_true', help='no progress on stderr')
    from uam_control.tools.analyze import add_animation_arguments
    add_animation_arguments(p, default_on=True)
    return p


def rt_cpu_warning(rt_priority: int, processes: str, cpus: str | None) -> str | None:
    """What to tell a user who asks for SCHED_FIFO with more loop processes than CPUs, or
    None. A real-time thread keeps its CPU for as long as it has work, from every thread
    below it: on 2 CPUs the planner, fourth of the five, got no /clock for 5 s and ended the
    run (bench/soak.py, separate, --rt, beside 2 CPU hogs: docs/benchmarks_soak.md)."""
    if not rt_priority or processes != 'separate':
        return None
    n = len(realtime.parse_cpus(cpus, '--cpus') or ()) if cpus else len(os.sched_getaffinity(0))
    loop = 4                                         # planner, observer, controller, plant
    if n >= loop:
        return None
    return (f'--rt with separate processes: {loop} loop processes at SCHED_FIFO on {n} '
            f'CPU{"s" if n != 1 else ""}. Each keeps a CPU from those below it while it has work: '
            f'a node that is starved for --lockstep-timeout ends the run. --processes composed '
            f'runs the loop in one process.')


def _terminate(signum, frame):
    raise KeyboardInterrupt(f'signal {signum}')


def main(argv=None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    # SIGTERM like Ctrl-C: the nodes are ended before the launcher goes
    signal.signal(signal.SIGTERM, _terminate)
    cases = PAPER_CASES if args.case == 'all' else (args.case,)
    controllers = {'all': CONTROLLERS, 'paper': PAPER_CONTROLLERS}.get(args.controller, (args.controller,))
    for f in args.params_file:
        if not Path(f).is_file():
            print(f'uam-case: --params-file {f}: no such file', file=sys.stderr)
            return 2
    from uam_control.tools.analyze import animation_problem
    if animation_problem(args, default=not args.no_plots):
        print(f'uam-case: {animation_problem(args, default=not args.no_plots)}', file=sys.stderr)
        return 2
    warning = rt_cpu_warning(args.rt, args.processes, args.cpus)
    if warning:
        print(f'uam-case: warning: {warning}', file=sys.stderr)
    results = []
    t0 = time.monotonic()
    try:
        for case in cases:
            for ctrl in controllers:
                results.append(run_case(
                    case=case, controller=ctrl, mode=args.mode, processes=args.processes,
                    engine=args.engine,
                    out=args.out, duration=args.duration, params_files=args.params_file,
                    profile=args.profile, lockstep_timeout=args.lockstep_timeout,
                    startup_timeout=args.startup_timeout, domain_id=args.domain_id,
                    progress=not args.quiet, interface=args.interface,
                    rt_priority=args.rt, cpus=args.cpus, lock_memory=args.lock_memory))
    except ConfigError as exc:
        print(f'uam-case: {exc}', file=sys.stderr)
        return 2
    except RunError as exc:
        print(f'uam-case: FAILED: {exc}', file=sys.stderr)
        if results:
            write_report(results, args.out, plots=False)
        return 1
    except KeyboardInterrupt:
        print('uam-case: interrupted', file=sys.stderr)
        return 130
    t_runs = time.monotonic() - t0
    print(write_report(results, args.out, plots=not args.no_plots))
    from uam_control.tools.analyze import animation_requested, write_animations
    if animation_requested(args, default=not args.no_plots):
        write_animations([r['analysis'] for r in results], args.out,
                         fmt=args.animation_format or 'gif', fps=args.animation_fps,
                         max_frames=args.animation_max_frames, prog='uam-case')
    print(f'uam-case: {len(results)} run(s) in {t_runs:.1f} s ('
          + ', '.join(f"{r['case']}/{r['controller']} {r['wall']:.1f} s" for r in results)
          + f'), report in {time.monotonic() - t0 - t_runs:.1f} s; results in '
          f'{Path(args.out).resolve()}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
