"""The environment and command lines of a run's processes, and the session it records.

Each process is ``python -m <module> --ros-args ...`` of this launcher's interpreter (the
same packages, in a venv or a colcon install alike). Every node gets the same params files
and ``-p`` values (each declares what it uses), so they all load the configuration the
launcher checked; the recorder gets the session description, which makes a recording
analysable alone. ``commands.txt`` in the run's folder says all of it, to run a process by
hand.
"""
from __future__ import annotations

import os
import shlex
import site
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import uam_control
from uam_control.ros.interface import END_RECORD_PARAMETER, ROS2_CONTROL_PARAMETERS
from uam_control.tools.run.dds_profile import FASTDDS_PROFILES_VARIABLE
from uam_control.tools.run.options import RunPlan
from uam_control.tools.run.session import end_record_path

RECORDER_MODULE = 'uam_control.ros.recorder'
#: Where the recorder relays every topic it records for watchers (``/watch/joint_states``):
#: outside the run's partition, read with a plain ``ros2 topic echo`` on the run's domain
WATCH_NAMESPACE = '/watch'
NODE_MODULES = {
    'plant': 'uam_sim.ros.plant_node',
    'planner': 'uam_control.ros.planner_node',
    'observer': 'uam_control.ros.observer_node',
    'controller': 'uam_control.ros.controller_node',
    'composed': 'uam_sim.ros.composed',
}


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
    # (uam_control's folder, not resolved: symlink installs)
    root = str(Path(os.path.abspath(uam_control.__file__)).parents[1])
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


def interface_topics(record: Mapping[str, Any]) -> list[str]:
    """The topics of an interface description (:func:`interface_arguments`) beyond the
    stack's own, which go into the run's partition too."""
    return [v for k, v in record.get('ros2_control', {}).items() if k.endswith('_topic')]


def realtime_arguments(rt_priority: int, cpus: str | None,
                       lock_memory: bool = True) -> list[str]:
    """The nodes' ``-p`` of the real-time scheduling (``uam-case --rt``, ``--cpus``,
    ``--no-mlock``; none when off): each process derives its own priority from the run's
    (:func:`uam_control.realtime.process_priority`)."""
    args = ['-p', f'rt_priority:={int(rt_priority)}'] if rt_priority else []
    if rt_priority and not lock_memory:
        args += ['-p', 'rt_lock_memory:=false']
    if cpus:
        args += ['-p', f"rt_cpus:='{cpus}'"]
    return args


def session_description(*, case: str, controller: str, mode: str, processes: str,
                        duration: float, ticks: int, cfg, profile: str,
                        files: Sequence[Path], nodes: Sequence[str],
                        interface: Mapping[str, Any] | None = None,
                        engine: str = 'builtin', rt_priority: int = 0,
                        cpus: str | None = None, lock_memory: bool = True) -> dict[str, Any]:
    """The ``uam_session`` record of a run: what a recording alone needs to be analysed;
    ``realtime``, the scheduling asked (what was applied is in the processes' end records
    and the run's metrics.json)."""
    # (imported here, as recorder_arguments below: mcap and the recorder's helpers, which a
    # run refused on its arguments should not wait for)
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
        'realtime': {'rt_priority': int(rt_priority), 'cpus': cpus,
                     'lock_memory': bool(rt_priority) and lock_memory},
        **(interface or {'interface': 'native'}),
    }


def node_commands(plan: RunPlan, interface_args: Sequence[str]) -> dict[str, list[str]]:
    """Process name -> command line, for every process of ``plan`` but the recorder."""
    opts = plan.options
    ros_args = ros_arguments(case=opts.case, controller=opts.controller, mode=opts.mode,
                             files=plan.files, profile=opts.profile, duration=plan.duration,
                             lockstep_timeout=opts.lockstep_timeout,
                             startup_timeout=opts.startup_timeout)
    # Every node waits for the recorder on its publishers; the plant for its peers' 'ready'
    # (then tick 0 reaches everyone at the first sending: nothing is re-sent, nothing lost).
    # A re-send after 1 s instead of 0.25 s: with every subscription matched, a late answer
    # is a slow machine, and a re-sent tick would be recorded twice.
    ros_args += ['-p', 'wait_for_recorder:=true', '-p', f'wait_for_nodes:={",".join(plan.hosted)}',
                 '-p', 'resend_period:=1.0']
    ros_args += interface_args
    ros_args += realtime_arguments(opts.rt_priority, opts.cpus, opts.lock_memory)
    # the plant's engine, to the process that hosts the plant
    plant_args = {n: ['-p', f'engine:={opts.engine}'] for n in ('plant', 'composed')}
    return {n: node_argv(NODE_MODULES[n], ros_args + plant_args.get(n, []) + [
        '-p', f"{END_RECORD_PARAMETER}:='{end_record_path(opts.log_dir, n)}'"], opts.python)
        for n in plan.processes}


def recorder_command(plan: RunPlan, session: Mapping[str, Any]) -> list[str]:
    """The recorder's command line: every topic but /parameter_events into the run's
    recording, overwritten, with ``session``; it expects the plant's ``done``, so a
    recording without it is marked cut short."""
    from uam_control.ros.recorder import recorder_arguments
    opts = plan.options
    # the run's rt_priority: the recorder runs below the loop (realtime.PATH_OFFSETS); not
    # pinned to --cpus, which are the loop's (docs/decisions.md section 28)
    rt = {'rt_priority': int(opts.rt_priority)} if opts.rt_priority else {}
    if opts.rt_priority and not opts.lock_memory:
        rt['rt_lock_memory'] = False
    # composed: the loop topics come in the process's tick bundle, one DDS write a tick
    # (uam_control.ros.bundle), the interface's topics with them
    if 'composed' in plan.processes:
        rt['bundle'] = True
        extra = interface_topics(session)
        if extra:
            rt['bundle_topics'] = list(extra)
    return node_argv(RECORDER_MODULE, [], opts.python)[:-1] + recorder_arguments(
        opts.recording, session=session, use_sim_time=True, overwrite=True, expect_done=True,
        exclude=['/parameter_events'], end_record=str(end_record_path(opts.log_dir, 'recorder')),
        relay=WATCH_NAMESPACE, **rt)


def write_commands(path: Path, env: Mapping[str, str], partition: str | None,
                   nodes: Mapping[str, Sequence[str]], recorder: Sequence[str]) -> None:
    """``commands.txt``: the isolation of the run's environment, then each command line, quoted
    for a POSIX shell (a line pasted into one runs the process with the same arguments)."""
    iso = ' '.join(f'{k}={env[k]}' for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')
                   + ((FASTDDS_PROFILES_VARIABLE,) if partition else ()))
    path.write_text(f'# environment: {iso}\n' + ''.join(
        f'{n}: ' + shlex.join(argv) + '\n' for n, argv in nodes.items())
        + 'recorder: ' + shlex.join(recorder) + '\n')
