"""uam-case: run the paper's cases with the ROS nodes and report the results.

Each run (one case, one controller) starts the nodes as processes of this Python
(``python -m <module>``: the same interpreter and packages as this launcher, in a venv
or a colcon install alike), separately (planner, observer for FONTSM-DOB, controller,
plant) or composed in one process; waits for the plant to finish, showing the simulated
time on stderr; ends every process it started (SIGINT, then SIGTERM, then SIGKILL, by
pid); and writes to ``OUT/<case>_<controller>/``: ``run.npz`` (the plant's log, every
tick), ``metrics.json`` and ``logs/<node>.out|.err``. Runs are sequential; the first
failure (a node that exits non-zero, is killed or times out) stops the batch, and the
launcher exits 1 naming the node. At the end it writes ``OUT/metrics.{md,csv,json}``,
the figures of each case (``OUT/figures``) and, when all three controllers ran case 2,
the comparison with the paper (``OUT/reduction.{md,json}``), and prints the tables.

Without arguments: both cases, all three controllers, separate processes, lockstep.
ROS isolation: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set, and a
``ROS_DOMAIN_ID`` of its own unless set (or given with ``--domain-id``).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import signal
import site
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from uam_control.config import CASES, CONTROLLERS, PROFILES, ConfigError, config_dir, load_config, profile_path

MODES = ('lockstep', 'realtime')
PROCESSES = ('separate', 'composed')
NODE_MODULES = {
    'plant': 'uam_sim.ros.plant_node',
    'planner': 'uam_control.ros.planner_node',
    'observer': 'uam_control.ros.observer_node',
    'controller': 'uam_control.ros.controller_node',
    'composed': 'uam_control.ros.composed',
}
EXIT_MEANING = {1: 'failed (exit 1: an error)', 3: 'timed out (exit 3: a peer is missing)',
                4: 'aborted (exit 4: another node failed)'}
METRIC_KEYS = ('rmse_x', 'rmse_z', 'std_x', 'std_z')


class RunError(RuntimeError):
    """A run failed; ``node`` names the node that failed first (or None)."""

    def __init__(self, message: str, node: str | None = None):
        super().__init__(message)
        self.node = node


# ----------------------------------------------------------------------------- environment

def _uses_observer(controller: str) -> bool:
    from uam_control.controllers import ALGORITHMS
    return ALGORITHMS[controller].uses_observer


def run_environment(env: Mapping[str, str] | None = None, domain_id: int | None = None,
                    log_dir: Path | None = None) -> dict[str, str]:
    """The environment of the nodes: this one plus ROS isolation and unbuffered logs."""
    e = dict(os.environ if env is None else env)
    e.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if domain_id is not None:
        e['ROS_DOMAIN_ID'] = str(domain_id)
    elif not e.get('ROS_DOMAIN_ID'):
        e['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 101)  # never 0, the default of everyone else
    e['PYTHONUNBUFFERED'] = '1'
    e.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
    e.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    if log_dir is not None:
        e.setdefault('ROS_LOG_DIR', str(log_dir))
    # The nodes must import the very packages this launcher runs (a source tree on
    # PYTHONPATH or the cwd included): add their folder unless it is a site directory.
    root = str(Path(os.path.abspath(__file__)).parents[2])  # not resolved: symlink installs
    sites = {str(Path(p).resolve()) for p in site.getsitepackages() + [site.getusersitepackages()]}
    if root not in sites:
        parts = [p for p in e.get('PYTHONPATH', '').split(os.pathsep) if p]
        if root not in parts:
            e['PYTHONPATH'] = os.pathsep.join([root] + parts)
    return e


def node_argv(module: str, ros_args: Sequence[str], python: str | None = None) -> list[str]:
    return [python or sys.executable, '-m', module, '--ros-args', *ros_args]


def ros_arguments(*, case: str, controller: str, mode: str, files: Sequence[Path], profile: str,
                  duration: float, log_npz: Path, lockstep_timeout: float,
                  startup_timeout: float) -> list[str]:
    """The ROS arguments shared by every node (each declares what it uses); ``-p`` after
    the params files, since the later of the two wins."""
    args: list[str] = []
    for f in files:
        args += ['--params-file', str(f)]
    for name, value in (('use_sim_time', 'true'), ('profile', profile), ('case', case),
                        ('controller.algorithm', controller), ('mode', mode),
                        ('duration', repr(float(duration))), ('log_npz', str(log_npz)),
                        ('lockstep_timeout', repr(float(lockstep_timeout))),
                        ('startup_timeout', repr(float(startup_timeout)))):
        args += ['-p', f'{name}:={value}']
    return args


# ----------------------------------------------------------------------------- progress

class _Monitor:
    """Follows /plant_status from this process (its own rclpy context), for the progress."""

    def __init__(self, env: Mapping[str, str]):
        self.status: dict[str, float] | None = None
        self.ok = False
        try:
            import rclpy
            from rclpy.context import Context
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.signals import SignalHandlerOptions
            from std_msgs.msg import Float64MultiArray

            from uam_control.ros.common import PLANT_STATUS_FIELDS, QOS_LATCHED, TOPICS, labelled_arrays
        except ImportError as exc:
            print(f'uam-case: no progress display ({exc})', file=sys.stderr)
            return
        saved = {k: os.environ.get(k) for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')}
        try:  # the monitor's participant gets the same isolation as the nodes
            for k in saved:
                os.environ[k] = env[k]
            self.ctx = Context()
            rclpy.init(context=self.ctx, domain_id=int(env['ROS_DOMAIN_ID']),
                       signal_handler_options=SignalHandlerOptions.NO)
            self.node = rclpy.create_node('uam_case_monitor', context=self.ctx,
                                          start_parameter_services=False)

            def on_status(msg):
                try:
                    self.status = {k: float(v[0]) for k, v in
                                   labelled_arrays(msg, PLANT_STATUS_FIELDS, TOPICS['plant_status'])[1].items()}
                except ValueError:
                    pass
            self.node.create_subscription(Float64MultiArray, TOPICS['plant_status'], on_status,
                                          QOS_LATCHED)
            self.executor = SingleThreadedExecutor(context=self.ctx)
            self.executor.add_node(self.node)
            self.ok = True
        except Exception as exc:  # noqa: BLE001 - progress is a convenience
            print(f'uam-case: no progress display ({exc})', file=sys.stderr)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def wait(self, timeout: float) -> None:
        if self.ok:
            try:
                self.executor.spin_once(timeout_sec=timeout)
            except Exception:  # noqa: BLE001
                time.sleep(timeout)
        else:
            time.sleep(timeout)

    def close(self) -> None:
        if self.ok:
            import rclpy
            self.executor.shutdown()
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.ctx)
            self.ok = False


class _Progress:
    def __init__(self, label: str, duration: float, enabled: bool):
        self.label, self.duration, self.enabled = label, duration, enabled
        self.tty = enabled and sys.stderr.isatty()
        self.last = 0.0
        self.shown = None

    def update(self, status: Mapping[str, float] | None, force: bool = False) -> None:
        if not self.enabled or status is None:
            return
        now = time.monotonic()
        if status.get('t') == self.shown or (not force and now - self.last < (0.1 if self.tty else 0.5)):
            return
        self.last, self.shown = now, status.get('t')
        t = status['t']
        text = f'{self.label}: t = {t:.3f} / {self.duration:.3f} s ({100 * t / self.duration:.0f} %)'
        if status.get('realtime'):
            text += f", on time {int(status['on_time'])}, missing {int(status['missing'])}"
        if self.tty:
            sys.stderr.write('\r  ' + text + '   ')
        else:
            sys.stderr.write('  progress ' + text + '\n')
        sys.stderr.flush()

    def end(self) -> None:
        if self.tty and self.shown is not None:
            sys.stderr.write('\n')


# ----------------------------------------------------------------------------- processes

def _stop(procs: Mapping[str, subprocess.Popen], grace=(5.0, 3.0, 2.0)) -> None:
    """End the processes still running: SIGINT, SIGTERM, SIGKILL to each pid and its group."""
    alive = [p for p in procs.values() if p.poll() is None]
    for sig, wait in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), grace):
        if not alive:
            return
        for p in alive:
            for kill in (lambda: os.killpg(p.pid, sig), lambda: os.kill(p.pid, sig)):
                try:
                    kill()
                except (ProcessLookupError, PermissionError):
                    pass
        deadline = time.monotonic() + wait
        while alive and time.monotonic() < deadline:
            time.sleep(0.02)
            alive = [p for p in alive if p.poll() is None]


def _describe_exit(rc: int) -> str:
    if rc < 0:
        try:
            return f'was killed by {signal.Signals(-rc).name}'
        except ValueError:
            return f'was killed by signal {-rc}'
    return EXIT_MEANING.get(rc, f'exited with code {rc}')


def _last_error(path: Path) -> str:
    """The most telling line of a node's stderr: its last error line, else its last line."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors='replace').splitlines() if ln.strip()]
    except OSError:
        return ''
    for ln in reversed(lines):
        if '[ERROR]' in ln or 'Error' in ln or 'failed' in ln:
            return ln
    return lines[-1] if lines else ''


def run_case(*, case: str, controller: str, mode: str = 'lockstep', processes: str = 'separate',
             out: str | os.PathLike, duration: float | None = None,
             params_files: Sequence[str | os.PathLike] | None = None, profile: str = 'tuned',
             lockstep_timeout: float = 5.0, startup_timeout: float = 30.0,
             domain_id: int | None = None, env: Mapping[str, str] | None = None,
             progress: bool = True, python: str | None = None) -> dict[str, Any]:
    """Run one case with one controller over ROS and return its results.

    Parameters
    ----------
    case : 'case1' or 'case2'
    controller : 'fontsm_dob', 'fontsm' or 'pd_leso'
    mode : 'lockstep' (deterministic, the numbers of simulate()) or 'realtime' (1/dt wall clock)
    processes : 'separate' (one process per node) or 'composed' (one process)
    out : folder; the run writes ``out/<case>_<controller>/``
    duration : s, optional (default: the case's)
    params_files : extra ROS params files, laid over config/uam.yaml and the profile
    profile : 'tuned' or 'paper', the gain profile
    lockstep_timeout, startup_timeout : s, the nodes' time limits
    domain_id : ROS_DOMAIN_ID of the nodes (default: the environment's, else one of its own)
    env : environment of the nodes (default os.environ), isolation added
    progress : show the simulated time on stderr
    python : interpreter of the nodes (default sys.executable)

    Returns
    -------
    dict
        ``case, controller, mode, processes, run_dir, npz, logs`` (node -> stderr path),
        ``exit_codes``, ``result`` (SimResult from the plant's log), ``meta`` (the plant's:
        speed, wall_time, realtime counts ...), ``metrics`` (case_metrics), ``wall``.

    Raises
    ------
    ConfigError
        Bad arguments or configuration (nothing is started).
    RunError
        A node failed (``.node`` names it); every process has been ended.
    """
    from uam_control.metrics import case_metrics
    from uam_control.ros.common import load_run_log
    from uam_sim.simulate import n_ticks

    for name, value, allowed in (('case', case, CASES), ('controller', controller, CONTROLLERS),
                                 ('mode', mode, MODES), ('processes', processes, PROCESSES),
                                 ('profile', profile, PROFILES)):
        if value not in allowed:
            raise ConfigError(f'{name} = {value!r}: must be one of {", ".join(allowed)}')
    for name, value in (('lockstep_timeout', lockstep_timeout), ('startup_timeout', startup_timeout)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(f'{name} = {value!r}: must be a number > 0 (s)')
    extra = [Path(p).resolve() for p in (params_files or [])]
    cfg = load_config(*extra, profile=profile, overrides={'case': case, 'controller.algorithm': controller})
    if duration is None:
        duration = cfg.case_params(case).duration
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ConfigError(f'duration = {duration!r}: must be a number > 0 (s)')
    files = [config_dir() / 'uam.yaml', profile_path(profile)] + extra
    ticks = n_ticks(cfg, case, duration)
    duration = (ticks - 1) * cfg.simulation.dt

    run_dir = Path(out).resolve() / f'{case}_{controller}'
    log_dir = run_dir / 'logs'
    log_dir.mkdir(parents=True, exist_ok=True)
    npz = run_dir / 'run.npz'
    for stale in (npz, run_dir / 'metrics.json'):
        stale.unlink(missing_ok=True)
    env = run_environment(env, domain_id, run_dir / 'ros_log')
    ros_args = ros_arguments(case=case, controller=controller, mode=mode, files=files,
                             profile=profile, duration=duration, log_npz=npz,
                             lockstep_timeout=lockstep_timeout, startup_timeout=startup_timeout)
    if processes == 'composed':
        names = ['composed']
    else:
        names = ['planner'] + (['observer'] if _uses_observer(controller) else []) + ['controller', 'plant']
    label = f'{case}/{controller} ({mode}, {processes})'
    commands = {n: node_argv(NODE_MODULES[n], ros_args, python) for n in names}
    iso = ' '.join(f'{k}={env[k]}' for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID'))
    (run_dir / 'commands.txt').write_text(f'# environment: {iso}\n' + ''.join(
        f'{n}: ' + ' '.join(commands[n]) + '\n' for n in names))
    if progress:
        print(f'uam-case: {label}, {duration:g} s, ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}, '
              f'discovery {env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}', file=sys.stderr)

    procs: dict[str, subprocess.Popen] = {}
    exits: list[tuple[str, int]] = []          # in the order seen
    monitor = None
    t_start = time.monotonic()
    try:
        # the monitor first: discovered by the time the plant publishes its first status
        monitor = _Monitor(env) if progress else None
        for n in names:
            with open(log_dir / f'{n}.out', 'wb') as fo, open(log_dir / f'{n}.err', 'wb') as fe:
                procs[n] = subprocess.Popen(commands[n], env=env, stdin=subprocess.DEVNULL,
                                            stdout=fo, stderr=fe, start_new_session=True)
            if progress:
                print(f'uam-case: started {n} (pid {procs[n].pid})', file=sys.stderr)
        bar = _Progress(label, duration, progress)
        main_name = 'composed' if processes == 'composed' else 'plant'
        # Backstop only: the nodes' own time limits end a stalled run long before this.
        limit = startup_timeout + 3 * lockstep_timeout + 30.0 + 60.0 * duration
        done_at = None
        while True:
            if monitor is not None:
                monitor.wait(0.05)
                bar.update(monitor.status)
            else:
                time.sleep(0.05)
            for n, p in procs.items():
                if p.poll() is not None and all(n != e[0] for e in exits):
                    exits.append((n, p.returncode))
            codes = dict(exits)
            if any(rc != 0 for _, rc in exits):
                break
            if codes.get(main_name) == 0:
                done_at = done_at or time.monotonic()
                if len(exits) == len(procs) or time.monotonic() - done_at > 5.0:
                    break
            if time.monotonic() - t_start > limit:
                raise RunError(f'{label}: no end after {limit:.0f} s (nodes still running: '
                               f'{", ".join(n for n, p in procs.items() if p.poll() is None)})')
        if monitor is not None:
            monitor.wait(0.05)
            bar.update(monitor.status, force=True)
        bar.end()
        failed = [(n, rc) for n, rc in exits if rc != 0]
        if failed:
            # the first to fail is the culprit, except a node that only reports another's failure
            time.sleep(0.3)
            for n, p in procs.items():
                if p.poll() is not None and all(n != e[0] for e in exits):
                    exits.append((n, p.returncode))
            primary = [(n, rc) for n, rc in exits if rc not in (0, 4)] or failed
            name, rc = primary[0]
            detail = _last_error(log_dir / f'{name}.err') if rc > 0 else ''
            inner = re.search(r"composed: node '(\w+)' failed", detail) if name == 'composed' else None
            who = f"node '{inner.group(1)}' (composed process)" if inner else f"node '{name}'"
            raise RunError(f'{label}: {who} {_describe_exit(rc)}'
                           + (f': {detail}' if detail else '')
                           + f'\n  logs: {log_dir}', inner.group(1) if inner else name)
    finally:
        if procs:
            _stop(procs)
        if monitor is not None:
            monitor.close()
    wall = time.monotonic() - t_start
    exit_codes = {n: p.returncode for n, p in procs.items()}
    if not npz.is_file():
        raise RunError(f'{label}: the plant ended without writing {npz}', 'plant')
    result, extras, meta = load_run_log(npz)
    try:
        metrics = case_metrics(result)
    except ValueError as exc:  # e.g. a real-time run whose controller never answered
        metrics = {}
        meta['metrics_error'] = str(exc)
        print(f'uam-case: {label}: no metrics: {exc}', file=sys.stderr)
    (run_dir / 'metrics.json').write_text(json.dumps(
        {'case': case, 'controller': controller, 'mode': mode, 'processes': processes,
         'metrics': metrics, 'run': {k: v for k, v in meta.items() if k != 'config'}},
        indent=2, default=float) + '\n')
    return {'case': case, 'controller': controller, 'mode': mode, 'processes': processes,
            'run_dir': run_dir, 'npz': npz, 'logs': {n: log_dir / f'{n}.err' for n in names},
            'exit_codes': exit_codes, 'result': result, 'extras': extras,
            'meta': {k: v for k, v in meta.items() if k != 'config'}, 'metrics': metrics,
            'wall': wall}


# ----------------------------------------------------------------------------- report

def _run_row(r: Mapping[str, Any]) -> dict[str, Any]:
    m = r['meta']
    row = {'case': r['case'], 'controller': r['controller'], 'mode': r['mode'],
           'processes': r['processes'], 'sim_time': m['sim_time'], 'speed': m['speed']}
    if r['mode'] == 'realtime':
        n = max(1, m['ticks'] - 1)
        row.update(on_time=m['on_time'] / n, within_1ms=m['within_1ms'],
                   missing=m['missing'] / n, overruns=m.get('overruns', 0))
    row.update(r['metrics'])
    return row


def write_report(results: Sequence[Mapping[str, Any]], out: str | os.PathLike,
                 plots: bool = True) -> str:
    """Write OUT/metrics.{md,csv,json}, the figures and the paper comparison; return the
    Markdown text (also written as OUT/metrics.md)."""
    from uam_control.metrics import format_reduction_markdown, metrics_markdown, reduction_table

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [_run_row(r) for r in results]
    (out / 'metrics.json').write_text(json.dumps(rows, indent=2, default=float) + '\n')
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with open(out / 'metrics.csv', 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    parts = []
    for case in CASES:
        runs = [r for r in results if r['case'] == case]
        if not runs:
            continue
        by_ctrl = {r['controller']: r['metrics'] for r in runs}
        parts.append(f'## {case}\n\n' + metrics_markdown(by_ctrl, METRIC_KEYS))
        speed = ', '.join(f"{r['controller']} {r['meta']['speed']:.2f}x" for r in runs)
        parts.append(f'Simulated seconds per wall second ({runs[0]["mode"]}, '
                     f'{runs[0]["processes"]}): {speed}\n')
        rt = [r for r in runs if r['mode'] == 'realtime']
        if rt:
            parts.append('Real time: ' + ', '.join(
                f"{r['controller']}: command within 1 ms {100 * r['meta']['within_1ms']:.1f} %, "
                f"on time {100 * r['meta']['on_time'] / max(1, r['meta']['ticks'] - 1):.1f} %"
                for r in rt) + '\n')
        if plots and all(r['metrics'] for r in runs):
            from uam_control.plots import plot_case
            paths = plot_case({r['controller']: r['result'] for r in runs}, out / 'figures', case)
            parts.append(f'Figures: {len(paths)} files in {out / "figures"}\n')
        if case == 'case2' and all(c in by_ctrl and 'rmse_x' in by_ctrl[c] for c in CONTROLLERS):
            red = reduction_table(by_ctrl)
            (out / 'reduction.json').write_text(json.dumps(red, indent=2, default=float) + '\n')
            table = format_reduction_markdown(red)
            (out / 'reduction.md').write_text(table)
            parts.append('### FONTSM-DOB vs the baselines (case 2, paper section 4.2)\n\n' + table)
    text = '\n'.join(parts)
    (out / 'metrics.md').write_text(text)
    return text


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='uam-case', description=__doc__.split('\n\n')[0],
                                epilog='Without arguments: --case all --controller all '
                                       '--mode lockstep --processes separate.')
    p.add_argument('--case', choices=CASES + ('all',), default='all')
    p.add_argument('--controller', choices=CONTROLLERS + ('all',), default='all')
    p.add_argument('--mode', choices=MODES, default='lockstep')
    p.add_argument('--processes', choices=PROCESSES, default='separate')
    p.add_argument('--out', default='results/uam-case', metavar='DIR',
                   help='output folder (default: %(default)s)')
    p.add_argument('--duration', type=_positive, metavar='S', help="simulated time (default: the case's)")
    p.add_argument('--profile', choices=PROFILES, default='tuned', help='gain profile (default: tuned)')
    p.add_argument('--params-file', action='append', default=[], metavar='F',
                   help='ROS params file laid over the defaults (repeatable; later wins)')
    p.add_argument('--lockstep-timeout', type=_positive, default=5.0, metavar='S')
    p.add_argument('--startup-timeout', type=_positive, default=30.0, metavar='S')
    p.add_argument('--domain-id', type=_domain, metavar='N', help='ROS_DOMAIN_ID of the nodes')
    p.add_argument('--no-plots', action='store_true', help='skip the figures')
    p.add_argument('--quiet', action='store_true', help='no progress on stderr')
    return p


def _terminate(signum, frame):
    raise KeyboardInterrupt(f'signal {signum}')


def main(argv=None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    # SIGTERM like Ctrl-C: the nodes are ended before the launcher goes
    signal.signal(signal.SIGTERM, _terminate)
    cases = CASES if args.case == 'all' else (args.case,)
    controllers = CONTROLLERS if args.controller == 'all' else (args.controller,)
    for f in args.params_file:
        if not Path(f).is_file():
            print(f'uam-case: --params-file {f}: no such file', file=sys.stderr)
            return 2
    results = []
    try:
        for case in cases:
            for ctrl in controllers:
                results.append(run_case(
                    case=case, controller=ctrl, mode=args.mode, processes=args.processes,
                    out=args.out, duration=args.duration, params_files=args.params_file,
                    profile=args.profile, lockstep_timeout=args.lockstep_timeout,
                    startup_timeout=args.startup_timeout, domain_id=args.domain_id,
                    progress=not args.quiet))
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
    print(write_report(results, args.out, plots=not args.no_plots))
    print(f'uam-case: results in {Path(args.out).resolve()}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
