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

Without arguments: both cases, all three controllers, separate processes, lockstep.
ROS isolation: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set, and a
``ROS_DOMAIN_ID`` of its own unless set (or given with ``--domain-id``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import site
import subprocess
import secrets
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from uam_control import registry
from uam_control.config import CASES, CONTROLLERS, PROFILES, ConfigError, config_dir, load_config, profile_path
from uam_control.ros.interface import (END_RECORD_PARAMETER, EXIT_ABORTED, EXIT_CONFLICT,
                                       EXIT_ERROR, EXIT_OK, EXIT_TIMEOUT, MODES, STACK_TOPIC_NAMES,
                                       read_end_record, run_partition)
from uam_control.ros.interface import INTERFACES, ROS2_CONTROL_PARAMETERS

PROCESSES = ('separate', 'composed')
#: the plant node's engines (uam_sim.plant.ENGINES; not imported here: the launcher loads no kernels)
ENGINES = ('builtin', 'mujoco')
RECORDER_MODULE = 'uam_control.ros.recorder'
NODE_MODULES = {
    'plant': 'uam_sim.ros.plant_node',
    'planner': 'uam_control.ros.planner_node',
    'observer': 'uam_control.ros.observer_node',
    'controller': 'uam_control.ros.controller_node',
    'composed': 'uam_sim.ros.composed',
}
def _die_with_launcher():
    """A preexec_fn: the child gets SIGTERM when the launcher dies, however it dies (Linux
    PR_SET_PDEATHSIG). Without it a SIGKILLed uam-case left its recorder running for ever
    (the nodes end with their run). SIGTERM ends a node cleanly and makes the recorder
    finish its file. Elsewhere: None (no such guard)."""
    if not sys.platform.startswith('linux'):
        return None
    import ctypes
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl   # looked up here, not in the child
    except (OSError, AttributeError):
        return None
    parent = os.getpid()
    PR_SET_PDEATHSIG = 1

    def setup():
        prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
        if os.getppid() != parent:     # the launcher died before the prctl
            os.kill(os.getpid(), signal.SIGTERM)
    return setup


#: Fast DDS profile of a run (FASTRTPS_DEFAULT_PROFILES_FILE, unless the environment gives
#: a profile of its own), :func:`fastdds_profile`:
#:
#: * participant announcements 10 at 0.1 s, then every 0.5 s instead of Fast DDS's 5 and 3
#:   s. Nodes started at once miss each other's first announcements on this loaded machine,
#:   and an endpoint matched only at the next announcement held tick 0 back by 2-3 s.
#:   Discovery and transports otherwise stay as ROS_AUTOMATIC_DISCOVERY_RANGE makes them
#:   (LOCALHOST: checked, no packet on the external interface);
#: * every stack topic, its writers and its readers, in a DDS partition of the run's own
#:   (:func:`uam_control.ros.interface.run_partition` of a random token of this launcher
#:   process, so one process's runs, which never overlap, share it): a publisher or a
#:   listener without this profile (``ros2 topic pub`` from another shell, another run, a
#:   replay, a second controller) is never matched with the run's endpoints. The graph
#:   still shows it; the nodes log it as foreign (docs/decisions.md, "Loop integrity").
#:   Services, /parameter_events and /rosout stay in the default partition.
FASTDDS_PROFILES_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
#: The run token of this launcher process (its partition's name).
RUN_TOKEN = secrets.token_hex(8)


def fastdds_profile(partition: str | None, extra_topics: Sequence[str] = ()) -> str:
    """The Fast DDS XML profile of a run (see above); ``partition`` None: none.
    ``extra_topics``: more topics of the run in its partition (the ros2_control interface's)."""
    endpoints = ''
    if partition is not None:
        for topic in sorted(STACK_TOPIC_NAMES | set(extra_topics)):
            for kind in ('data_writer', 'data_reader'):
                endpoints += (f'    <{kind} profile_name="{topic}">\n'
                              f'      <qos><partition><names><name>{partition}</name></names>'
                              f'</partition></qos>\n'
                              f'    </{kind}>\n')
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="uam_fast_discovery" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>10</count>
              <period><sec>0</sec><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
{endpoints}  </profiles>
</dds>
"""


EXIT_MEANING = {EXIT_ERROR: f'failed (exit {EXIT_ERROR}: an error)',
                EXIT_TIMEOUT: f'timed out (exit {EXIT_TIMEOUT}: a peer is missing)',
                EXIT_ABORTED: f'aborted (exit {EXIT_ABORTED}: another node failed)',
                EXIT_CONFLICT: f'ended the run on a conflict (exit {EXIT_CONFLICT}: a publisher '
                               "that is not the run's own)"}


class RunError(RuntimeError):
    """A run failed; ``node`` names the node that failed first (or None)."""

    def __init__(self, message: str, node: str | None = None):
        super().__init__(message)
        self.node = node


# ----------------------------------------------------------------------------- environment

def _uses_observer(controller: str) -> bool:
    return registry.uses_observer(controller)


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
                  duration: float, lockstep_timeout: float, startup_timeout: float,
                  log_npz: Path | str | None = None) -> list[str]:
    """The ROS arguments shared by every node (each declares what it uses); ``-p`` after
    the params files, since the later of the two wins. ``log_npz``: the plant's npz log
    (uam-case writes none: its results come from the recording)."""
    args: list[str] = []
    for f in files:
        args += ['--params-file', str(f)]
    for name, value in (('use_sim_time', 'true'), ('profile', profile), ('case', case),
                        ('controller.algorithm', controller), ('mode', mode),
                        ('duration', repr(float(duration))),
                        ('lockstep_timeout', repr(float(lockstep_timeout))),
                        ('startup_timeout', repr(float(startup_timeout)))):
        args += ['-p', f'{name}:={value}']
    if log_npz:
        args += ['-p', f'log_npz:={log_npz}']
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
        saved = {k: os.environ.get(k) for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID',
                                                FASTDDS_PROFILES_VARIABLE)}
        try:  # the monitor's participant gets the same isolation as the nodes (the profile:
            # when it is the first of this process; Fast DDS reads it once a process)
            for k in saved:
                if env.get(k):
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
            # its group (what it started too) when it leads one, else the pid alone: once
            # (a second SIGINT would interrupt the node's own clean shutdown)
            try:
                if os.getpgid(p.pid) == p.pid:
                    os.killpg(p.pid, sig)
                else:
                    os.kill(p.pid, sig)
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


def _wait_for_record(proc: subprocess.Popen, path: Path, state: str, timeout: float) -> bool:
    """Wait until the run record at ``path`` says ``state``; False if the child exited or
    ``timeout`` s passed first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rec = read_end_record(path)
        if rec is not None and rec.get('state') == state:
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    return False


def end_record_path(log_dir: Path, name: str) -> Path:
    """Where the process ``name`` of a run writes its end record."""
    return log_dir / f'{name}.end.json'


def published_counts(paths: Sequence[Path]) -> dict[str, int]:
    """Topic -> messages published, summed over the nodes of the end records at ``paths``
    (:func:`uam_control.ros.interface.write_end_record`; a missing record counts nothing)."""
    total: dict[str, int] = {}
    for path in paths:
        rec = read_end_record(path)
        for node in (rec or {}).get('nodes', ()):
            for topic, n in (node.get('published') or {}).items():
                total[topic] = total.get(topic, 0) + int(n)
    return dict(sorted(total.items()))


def integrity_report(paths: Sequence[Path]) -> dict[str, dict]:
    """What the nodes of a run saw of publishers that are not the run's own, from their
    end records: ``conflicts`` (topic -> the first conflict seen, real time: the run went
    on; topic -> node -> what it saw), ``foreign_publishers`` (topic -> the node and GID of
    each, ``(matched)`` when it was) and
    ``parameters_refused`` (node -> {parameter: refusals})."""
    conflicts: dict[str, dict[str, str]] = {}
    foreign: dict[str, list[str]] = {}
    refused: dict[str, dict[str, int]] = {}
    for path in paths:
        for node in (read_end_record(path) or {}).get('nodes', ()):
            for topic, text in (node.get('conflicts') or {}).items():
                conflicts.setdefault(topic, {})[node.get('node')] = text
            for topic, who in (node.get('foreign_publishers') or {}).items():
                have = foreign.setdefault(topic, [])
                have.extend(w for w in who if w not in have)
            if node.get('parameters_refused'):
                refused[node.get('node')] = dict(node['parameters_refused'])
    return {'conflicts': conflicts, 'foreign_publishers': dict(sorted(foreign.items())),
            'parameters_refused': refused}


def failed_node(record: Mapping[str, Any] | None) -> tuple[str | None, str]:
    """(node, reason) of the node that failed first in a process's end record: one that
    ended with an exit code other than 0 and 4 (4 only relays another's failure), else
    one with 4; (None, '') when none failed or there is no record."""
    nodes = [n for n in (record or {}).get('nodes', ()) if n.get('exit_code') not in (None, EXIT_OK)]
    nodes.sort(key=lambda n: n.get('exit_code') == EXIT_ABORTED)
    if nodes:
        return nodes[0].get('node'), nodes[0].get('reason') or ''
    if record and record.get('exit_code') not in (None, EXIT_OK) and record.get('reason'):
        return None, record['reason']
    return None, ''


def interface_arguments(interface: str) -> tuple[list[str], dict[str, Any]]:
    """The nodes' ``-p`` of the topic interface and its description for the session record
    (``interface`` and, for ros2_control, ``ros2_control``: every parameter of it, each
    given explicitly so that the record says what the nodes used, whatever the params files
    say)."""
    if interface == 'native':
        return [], {'interface': 'native'}
    values = {k: v[0] for k, v in ROS2_CONTROL_PARAMETERS.items()}
    args = ['-p', f'interface:={interface}']
    for k, v in values.items():
        text = '[' + ','.join(v) + ']' if isinstance(v, list) else (v or "''")
        args += ['-p', f'{k}:={text}']
    return args, {'interface': interface, 'ros2_control': values}


def session_description(*, case: str, controller: str, mode: str, processes: str,
                        duration: float, ticks: int, cfg, profile: str,
                        files: Sequence[Path], nodes: Sequence[str],
                        interface: Mapping[str, Any] | None = None,
                        engine: str = 'builtin') -> dict[str, Any]:
    """The ``uam_session`` record of a run: what a recording alone needs to be analysed."""
    from uam_control import mcap_io
    from uam_control.config import to_dict
    from uam_control.ros.recorder import git_commit
    return {
        'case': case, 'controller': controller, 'mode': mode, 'processes': processes,
        'engine': engine, 'duration': duration, 'ticks': ticks, 'dt': cfg.simulation.dt,
        'seed': cfg.disturbance.seed, 'profile': profile,
        'params_files': [str(f) for f in files], 'parameters': to_dict(cfg),
        'package_version': mcap_io.package_version(), 'git_commit': git_commit(),
        'nodes': list(nodes), 'launcher': 'uam-case',
        'started_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        **(interface or {'interface': 'native'}),
    }


def _stop_recorder(rec: subprocess.Popen, timeout: float = 20.0) -> None:
    """SIGINT (the recorder finishes its file), then escalate if it does not end."""
    if rec.poll() is None:
        try:
            rec.send_signal(signal.SIGINT)
        except ProcessLookupError:
            pass
        try:
            rec.wait(timeout)
        except subprocess.TimeoutExpired:
            pass
    _stop({'recorder': rec})


class _NoInterrupts:
    """SIGINT and SIGTERM ignored while every child is being ended (main thread only)."""

    def __enter__(self):
        self.saved = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.saved[sig] = signal.signal(sig, signal.SIG_IGN)
            except (ValueError, OSError):   # not the main thread
                pass
        return self

    def __exit__(self, *exc):
        for sig, handler in self.saved.items():
            signal.signal(sig, handler)
        return False


def _check_plan(cfg, case: str) -> None:
    """The case's start and goal must be reachable (the planner's IK), else a ConfigError
    naming the parameter, before any process starts."""
    from uam_control.kinematics import UnreachableTargetError
    from uam_control.trajectory import case_plan
    try:
        case_plan(cfg, case)
    except UnreachableTargetError as exc:
        raise ConfigError(str(exc)) from None


def run_case(*, case: str, controller: str, mode: str = 'lockstep', processes: str = 'separate',
             out: str | os.PathLike, duration: float | None = None,
             params_files: Sequence[str | os.PathLike] | None = None, profile: str = 'tuned',
             lockstep_timeout: float = 5.0, startup_timeout: float = 30.0,
             domain_id: int | None = None, env: Mapping[str, str] | None = None,
             progress: bool = True, python: str | None = None,
             interface: str = 'native',
             engine: str = 'builtin') -> dict[str, Any]:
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
    case : 'case1' or 'case2'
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
    engine : the plant's dynamics, 'builtin' or 'mujoco' (the plant node's ``engine``)

    Returns
    -------
    dict
        ``case, controller, mode, processes, run_dir, recording`` (the .mcap), ``logs``
        (node -> stderr path), ``exit_codes``, ``analysis`` (the SessionAnalysis),
        ``result`` (SimResult from the recording), ``meta`` (speed, wall_time, realtime
        counts ... from the recording), ``metrics`` (case_metrics), ``published`` and
        ``recorded`` (topic -> messages), ``wall`` (s, the whole run).

    Raises
    ------
    ConfigError
        Bad arguments or configuration (nothing is started).
    RunError
        A node or the recorder failed (``.node`` names it), or the recording of a run that
        completed is incomplete; every process has been ended.
    """
    from uam_control.ros.recorder import recorder_arguments
    from uam_control.tools.analyze import AnalysisError, load_session
    from uam_control.trajectory import n_ticks

    for name, value, allowed in (('case', case, CASES), ('controller', controller, CONTROLLERS),
                                 ('mode', mode, MODES), ('processes', processes, PROCESSES),
                                 ('interface', interface, INTERFACES),
                                 ('engine', engine, ENGINES)):
        if value not in allowed:
            raise ConfigError(f'{name} = {value!r}: must be one of {", ".join(allowed)}')
    if interface == 'ros2_control' and mode != 'realtime':
        raise ConfigError(f'interface = ros2_control needs mode = realtime (mode = {mode!r}): '
                          'its command array has no stamp, so lockstep cannot be had over it '
                          '(docs/decisions.md section 24)')
    if profile not in PROFILES:   # a profile file (uam-study's tuning): absolute, for the nodes
        profile = str(profile_path(profile))
    for name, value in (('lockstep_timeout', lockstep_timeout), ('startup_timeout', startup_timeout)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(f'{name} = {value!r}: must be a number > 0 (s)')
    extra = [Path(p).resolve() for p in (params_files or [])]
    cfg = load_config(*extra, profile=profile, overrides={'case': case, 'controller.algorithm': controller})
    _check_plan(cfg, case)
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
    recording = run_dir / 'session.mcap'
    for stale in (recording, run_dir / 'metrics.json', run_dir / 'run.npz'):
        stale.unlink(missing_ok=True)
    for stale in log_dir.glob('*.*'):
        stale.unlink(missing_ok=True)
    env = run_environment(env, domain_id, run_dir / 'ros_log')
    interface_args, interface_record = interface_arguments(interface)
    partition = None
    if not env.get(FASTDDS_PROFILES_VARIABLE):
        partition = run_partition(RUN_TOKEN)
        xml = run_dir / 'fastdds.xml'
        xml.write_text(fastdds_profile(partition, extra_topics=[
            v for k, v in interface_record.get('ros2_control', {}).items() if k.endswith('_topic')]))
        env[FASTDDS_PROFILES_VARIABLE] = str(xml)
    if processes == 'composed':
        names = ['composed']
        hosted = ['planner'] + (['observer'] if _uses_observer(controller) else []) + ['controller']
    else:
        names = ['planner'] + (['observer'] if _uses_observer(controller) else []) + ['controller', 'plant']
        hosted = names[:-1]
    ros_args = ros_arguments(case=case, controller=controller, mode=mode, files=files,
                             profile=profile, duration=duration,
                             lockstep_timeout=lockstep_timeout, startup_timeout=startup_timeout)
    # Every node waits for the recorder on its publishers; the plant for its peers' 'ready'
    # (then tick 0 reaches everyone at the first sending: nothing is re-sent, nothing lost).
    # A re-send after 1 s instead of 0.25 s: with every subscription matched, a late answer
    # is a slow machine, and a re-sent tick would be recorded twice.
    ros_args += ['-p', 'wait_for_recorder:=true', '-p', f'wait_for_nodes:={",".join(hosted)}',
                 '-p', 'resend_period:=1.0']
    ros_args += interface_args
    session = session_description(case=case, controller=controller, mode=mode,
                                  processes=processes, duration=duration, ticks=ticks, cfg=cfg,
                                  profile=profile, files=files, nodes=names,
                                  interface=interface_record, engine=engine)
    rec_cmd = node_argv(RECORDER_MODULE, [], python)[:-1] + recorder_arguments(
        recording, session=session, use_sim_time=True, overwrite=True, expect_done=True,
        exclude=['/parameter_events'], end_record=str(end_record_path(log_dir, 'recorder')))
    label = f'{case}/{controller} ({mode}, {processes}' + (f', {engine})' if engine != 'builtin' else ')')
    # the plant's engine, to the process that hosts the plant
    plant_args = {n: ['-p', f'engine:={engine}'] for n in ('plant', 'composed')}
    commands = {n: node_argv(NODE_MODULES[n], ros_args + plant_args.get(n, []) + [
        '-p', f"{END_RECORD_PARAMETER}:='{end_record_path(log_dir, n)}'"], python) for n in names}
    iso = ' '.join(f'{k}={env[k]}' for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')
                   + ((FASTDDS_PROFILES_VARIABLE,) if partition else ()))
    (run_dir / 'commands.txt').write_text(f'# environment: {iso}\n' + ''.join(
        f'{n}: ' + ' '.join(commands[n]) + '\n' for n in names)
        + 'recorder: ' + ' '.join(rec_cmd) + '\n')
    if progress:
        print(f'uam-case: {label}, {duration:g} s, ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}, '
              f'discovery {env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}'
              + (f', partition {partition} (to watch it: export ROS_DOMAIN_ID='
                 f'{env["ROS_DOMAIN_ID"]} {FASTDDS_PROFILES_VARIABLE}={env[FASTDDS_PROFILES_VARIABLE]})'
                 if partition else ''), file=sys.stderr)

    procs: dict[str, subprocess.Popen] = {}
    rec: subprocess.Popen | None = None
    exits: list[tuple[str, int]] = []          # in the order seen
    monitor = None
    t_start = time.monotonic()
    completed = False

    guard = _die_with_launcher()

    def popen(name, argv):
        with open(log_dir / f'{name}.out', 'wb') as fo, open(log_dir / f'{name}.err', 'wb') as fe:
            proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=fo,
                                    stderr=fe, start_new_session=True, preexec_fn=guard)
        if progress:
            print(f'uam-case: started {name} (pid {proc.pid})', file=sys.stderr)
        return proc

    try:
        # The recorder first, then at once the monitor (discovered by the time the plant
        # publishes its first status) and the nodes: they start while the recorder does (a
        # second saved), and none publishes a tick before the recorder records every topic
        # of it (wait_for_recorder; the latched /plan and /run_status reach it late anyway).
        rec = popen('recorder', rec_cmd)
        monitor = _Monitor(env) if progress else None
        for n in names:
            procs[n] = popen(n, commands[n])
        if not _wait_for_record(rec, end_record_path(log_dir, 'recorder'), 'recording',
                                startup_timeout):
            rc = rec.poll()
            detail = _last_error(log_dir / 'recorder.err')
            raise RunError(f'{label}: the recorder ' + (
                _describe_exit(rc) if rc is not None else f'did not start within {startup_timeout:g} s')
                + (f': {detail}' if detail else '') + f'\n  logs: {log_dir}', 'recorder')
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
                # (the others end by themselves once the recorder has their last samples)
                if len(exits) == len(procs) or time.monotonic() - done_at > 10.0:
                    break
            if rec.poll() is not None:
                exits.append(('recorder', rec.returncode if rec.returncode != 0 else 1))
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
            # the first to fail is the culprit, except a node that only reports another's
            # failure (and the recorder gone makes no node fail: it is the culprit then)
            # (a node that relays another's failure (4) often exits first: the culprit
            # lingers 2 s for the others to hear it, so wait for it a little longer)
            wait_until = time.monotonic() + (3.0 if all(rc == EXIT_ABORTED for _, rc in failed)
                                             else 0.3)
            while True:
                time.sleep(0.05)
                for n, p in procs.items():
                    if p.poll() is not None and all(n != e[0] for e in exits):
                        exits.append((n, p.returncode))
                if time.monotonic() > wait_until or len(exits) == len(procs) or \
                        any(rc not in (0, EXIT_ABORTED) for _, rc in exits):
                    break
            primary = [(n, rc) for n, rc in exits if n == 'recorder'] or \
                [(n, rc) for n, rc in exits if rc not in (0, 4)] or failed
            name, rc = primary[0]
            if name == 'recorder':
                rc = rec.returncode
            inner, detail = None, ''
            if name != 'recorder' and rc > 0:
                # what the process itself says happened (its end record), not its log text
                inner, detail = failed_node(read_end_record(end_record_path(log_dir, name)))
                if not detail:     # no record (it could not write one): its last error line
                    detail = _last_error(log_dir / f'{name}.err')
            elif rc > 0:
                detail = _last_error(log_dir / f'{name}.err')
            if name != 'composed':
                inner = None
            who = f"node '{inner}' (composed process)" if inner else (
                'the recorder' if name == 'recorder' else f"node '{name}'")
            raise RunError(f'{label}: {who} {_describe_exit(rc)}'
                           + (f': {detail}' if detail else '')
                           + f'\n  logs: {log_dir}\n  recording: {recording}',
                           inner or name)
        completed = True
    finally:
        with _NoInterrupts():
            if procs:
                _stop(procs)
            if rec is not None:
                _stop_recorder(rec)
            if monitor is not None:
                monitor.close()
        if not completed and recording.is_file() and sys.exc_info()[0] is not None:
            print(f'uam-case: {label}: ended early; the recording {recording} is cut short '
                  f'(uam-analyze reads it)', file=sys.stderr)
    wall = time.monotonic() - t_start
    exit_codes = {n: p.returncode for n, p in procs.items()}
    exit_codes['recorder'] = rec.returncode
    if rec.returncode != 0:
        detail = _last_error(log_dir / 'recorder.err')
        raise RunError(f'{label}: the recorder {_describe_exit(rec.returncode)}'
                       + (f': {detail}' if detail else '') + f'\n  logs: {log_dir}', 'recorder')
    try:
        analysis = load_session(recording)
    except AnalysisError as exc:
        raise RunError(f'{label}: the recording cannot be analysed: {exc}', 'recorder') from None
    if analysis.cut_short:
        raise RunError(f'{label}: the run completed but its recording is incomplete: '
                       f'{"; ".join(analysis.cut_reasons)}\n  recording: {recording}', 'recorder')
    published = published_counts([end_record_path(log_dir, n) for n in names])
    missing = [n for n in names if read_end_record(end_record_path(log_dir, n)) is None]
    if missing:
        raise RunError(f'{label}: no end record from {", ".join(missing)} (cannot check the '
                       f'recording against what was published)\n  logs: {log_dir}', missing[0])
    lost = {t: (n, analysis.counts.get(t, 0)) for t, n in published.items()
            if analysis.counts.get(t, 0) < n}
    if lost:
        raise RunError(f'{label}: the recorder lost messages (topic: published, recorded): '
                       + ', '.join(f'{t}: {n}, {r}' for t, (n, r) in lost.items())
                       + f'\n  recording: {recording}', 'recorder')
    integrity = integrity_report([end_record_path(log_dir, n) for n in names])
    alien = {t: (published.get(t, 0), r) for t, r in analysis.counts.items()
             if t in STACK_TOPIC_NAMES and r > published.get(t, 0)}
    if alien:
        text = ('the recording holds messages that no node of the run published (topic: '
                'published, recorded): ' + ', '.join(f'{t}: {n}, {r}' for t, (n, r) in alien.items()))
        if not integrity['conflicts']:   # (a conflict the run went on with says why)
            raise RunError(f'{label}: {text}; a publisher outside the run reached it\n'
                           f'  recording: {recording}', 'recorder')
        print(f'uam-case: {label}: {text} (the conflict below)', file=sys.stderr)
    integrity['alien_messages'] = {t: r - n for t, (n, r) in alien.items()}
    for topic, seen in integrity['conflicts'].items():
        for node, text in seen.items():
            print(f'uam-case: {label}: CONFLICT (the run went on, real time): {node}: {text}',
                  file=sys.stderr)
    for topic, who in integrity['foreign_publishers'].items():
        print(f"uam-case: {label}: {topic}: publishers that are not the run's own: "
              f'{"; ".join(who)}', file=sys.stderr)
    if analysis.metrics_error:
        print(f'uam-case: {label}: no metrics: {analysis.metrics_error}', file=sys.stderr)
    row = {'case': case, 'controller': controller, 'mode': mode, 'processes': processes,
           'interface': interface, 'engine': engine, 'recording': str(recording), 'metrics': analysis.metrics, 'run': analysis.run,
           'published': published, 'recorded': analysis.counts,
           'partition': partition, **integrity,
           'launcher_wall_time': wall}
    (run_dir / 'metrics.json').write_text(json.dumps(row, indent=2, default=float) + '\n')
    return {'case': case, 'controller': controller, 'mode': mode, 'processes': processes,
            'interface': interface, 'engine': engine, 'run_dir': run_dir, 'recording': recording,
            'logs': {n: log_dir / f'{n}.err' for n in names + ['recorder']},
            'exit_codes': exit_codes, 'analysis': analysis, 'result': analysis.result,
            'meta': analysis.run, 'metrics': analysis.metrics, 'published': published,
            'recorded': analysis.counts, 'wall': wall, 'partition': partition, **integrity}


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='uam-case', description=__doc__.split('\n\n')[0],
                                epilog='Without arguments: --case all --controller all '
                                       '--mode lockstep --processes separate.')
    p.add_argument('--case', choices=CASES + ('all',), default='all')
    p.add_argument('--controller', choices=CONTROLLERS + ('all',), default='all')
    p.add_argument('--mode', choices=MODES, default='lockstep')
    p.add_argument('--processes', choices=PROCESSES, default='separate')
    p.add_argument('--interface', choices=INTERFACES, default='native',
                   help='topics between the plant and the controller side: the stack\'s own '
                        '(native) or the ros2_control conventions (real time only; default: '
                        '%(default)s)')
    p.add_argument('--engine', choices=ENGINES, default='builtin',
                   help="the plant's dynamics: builtin or mujoco (default: builtin)")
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
    p.add_argument('--no-plots', action='store_true', help='skip the figures')
    p.add_argument('--quiet', action='store_true', help='no progress on stderr')
    from uam_control.tools.analyze import add_animation_arguments
    add_animation_arguments(p, default_on=True)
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
    from uam_control.tools.analyze import animation_problem
    if animation_problem(args, default=not args.no_plots):
        print(f'uam-case: {animation_problem(args, default=not args.no_plots)}', file=sys.stderr)
        return 2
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
                    progress=not args.quiet, interface=args.interface))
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
