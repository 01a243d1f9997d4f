"""ROS parameters of the nodes: the Config sections each node declares, and the run-level
parameters every node has (mode, time limits, recording)."""
from __future__ import annotations

import math
from typing import Any, Sequence

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from uam_control import realtime
from uam_control.config import (ConfigError, describe_parameters, flatten, from_dict,
                                load_config, to_dict, unflatten)
from uam_control.ros.interface import END_RECORD_PARAMETER, MODES


_UNITS = {name: (unit, desc) for name, unit, desc in describe_parameters()}

#: Config sections each node declares as ROS parameters.
NODE_SECTIONS = {
    'plant': ('case', 'case1', 'case2', 'hover', 'arm', 'transmission', 'target', 'disturbance', 'simulation',
              'sensing', 'actuation', 'model_error', 'vehicle', 'flight_controller', 'wind'),
    'planner': ('case', 'case1', 'case2', 'hover', 'arm', 'simulation'),
    'observer': ('arm', 'transmission', 'simulation', 'controller.dob'),
    'controller': ('arm', 'transmission', 'simulation', 'impedance', 'controller', 'reference', 'vehicle'),
}


def _in_sections(key: str, sections: Sequence[str]) -> bool:
    return any(key == s or key.startswith(s + '.') for s in sections)


def _plain(value):
    """A ROS parameter value as plain Python (arrays as lists)."""
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    return list(value)


def declare_config(node: Node, sections: Sequence[str]):
    """Declare the Config parameters of ``sections`` on ``node`` and build the Config.

    First the parameter ``profile`` (``tuned``, ``paper`` or ``none``) selects the shipped
    defaults (config/uam.yaml plus config/profile_<profile>.yaml); every key of the sections
    is declared with that default (dynamically typed, so ``[1, 2]`` for a float list is
    fine: the Config validates and names a bad value), and what the params files and ``-p``
    give wins. Keys outside ``sections`` do not affect this node; they keep the defaults.

    Returns the validated Config; raises ConfigError.
    """
    profile = node.declare_parameter(
        'profile', 'tuned', ParameterDescriptor(
            description='gain profile whose shipped defaults the parameters start from: '
                        'tuned, paper or none (config/uam.yaml alone)', read_only=True)).value
    base = load_config(profile=None if profile in ('none', '') else profile)
    flat = flatten(to_dict(base))
    for key in sorted(flat):
        if not _in_sections(key, sections):
            continue
        unit, desc = _UNITS.get(key, ('', ''))
        descriptor = ParameterDescriptor(description=f'{desc} [{unit}]' if unit else desc,
                                         dynamic_typing=True, read_only=True)
        flat[key] = _plain(node.declare_parameter(key, flat[key], descriptor).value)
    return from_dict(unflatten(flat))


def declare(node: Node, name: str, default, description: str):
    """Declare one run-level parameter (read-only, see :func:`refuse_changes`) and return
    its value."""
    descriptor = ParameterDescriptor(description=description, dynamic_typing=True,
                                     read_only=True)
    return _plain(node.declare_parameter(name, default, descriptor).value)


#: why a node refuses every parameter change (docs/parameters.md, "Changes at run time")
REFUSAL = ('fixed for the run: a run is what its configuration says (recorded at the start, '
           'reproduced from it); set it in a params file or with -p and start a new run')


def refuse_changes(node: Node) -> None:
    """Refuse every parameter change on ``node`` once it runs, with the reason named.

    Every parameter of the stack is declared read-only (``ros2 param describe`` says so, and
    rclpy refuses a set with "Trying to set a read-only parameter"); this callback refuses
    the rest too (``use_sim_time``, which rclpy declares itself), naming the parameter:
    ``ros2 param set /controller use_sim_time false`` answers "Setting parameter failed:
    use_sim_time: fixed for the run ...". The refusals are counted in ``node.refused``.
    """
    from rcl_interfaces.msg import SetParametersResult
    node.refused = {}

    def refuse(params):
        names = [p.name for p in params]
        for n in names:
            node.refused[n] = node.refused.get(n, 0) + 1
        node.get_logger().warning(f'refused a change of {", ".join(names)}: {REFUSAL}')
        return SetParametersResult(successful=False,
                                   reason=f'{", ".join(names)}: {REFUSAL}')
    node.add_on_set_parameters_callback(refuse)


def declare_run_parameters(node: Node) -> dict[str, Any]:
    """Parameters every node has: mode, the lockstep time limits (wall-clock seconds), the
    recording and the real-time scheduling (``rt_priority``: an int, 0 off; ``rt_cpus``: a
    frozenset of CPUs or None; ``rt_lock_memory``: :mod:`uam_control.realtime`)."""
    p = {
        'mode': declare(node, 'mode', 'lockstep', 'lockstep (deterministic, sim time) or realtime '
                        '(the plant steps on a 1/dt wall-clock timer)'),
        'lockstep_timeout': declare(node, 'lockstep_timeout', 5.0,
                                    'wall-clock seconds without the awaited message before the node '
                                    'ends the run (exit code 3)'),
        'startup_timeout': declare(node, 'startup_timeout', 30.0,
                                   'wall-clock seconds to wait for the first tick (peers starting)'),
        'wait_for_recorder': declare(node, 'wait_for_recorder', False,
                                     'not ready until the recorder subscribes to every topic this '
                                     'node publishes (the plant: no tick 0 before)'),
        'recorder_node': declare(node, 'recorder_node', 'recorder',
                                 'node name of the recorder that wait_for_recorder waits for'),
        'ready_settle': declare(node, 'ready_settle', 0.5,
                                'seconds the ready conditions must hold before the node is ready'),
        END_RECORD_PARAMETER: declare(node, END_RECORD_PARAMETER, '',
                                      'file the process writes its end record to (JSON: per node '
                                      'how and why it ended, published and rejected counts); '
                                      'empty: none'),
        **{name: declare(node, name, default, desc)
           for name, (default, desc) in realtime.RT_PARAMETERS.items()},
    }
    if p['mode'] not in MODES:
        raise ConfigError(f"mode = {p['mode']!r}: must be one of {', '.join(MODES)}")
    if not isinstance(p['wait_for_recorder'], bool):
        raise ConfigError(f"wait_for_recorder = {p['wait_for_recorder']!r}: must be true or false")
    if not isinstance(p[END_RECORD_PARAMETER], str):
        raise ConfigError(f"{END_RECORD_PARAMETER} = {p[END_RECORD_PARAMETER]!r}: must be a file name")
    if not isinstance(p['recorder_node'], str) or not p['recorder_node']:
        raise ConfigError(f"recorder_node = {p['recorder_node']!r}: must be a node name")
    p['rt_priority'] = realtime.check_priority(p['rt_priority'])
    p['rt_cpus'] = realtime.parse_cpus(p['rt_cpus'])
    realtime.check_bool(p['rt_lock_memory'], 'rt_lock_memory')
    rs = p['ready_settle']
    if isinstance(rs, bool) or not (isinstance(rs, (int, float)) and math.isfinite(rs) and rs >= 0):
        raise ConfigError(f'ready_settle = {rs!r}: must be a number >= 0 (s)')
    p['ready_settle'] = float(rs)
    for k in ('lockstep_timeout', 'startup_timeout'):
        if isinstance(p[k], bool) or not (isinstance(p[k], (int, float)) and math.isfinite(p[k])
                                         and p[k] > 0):
            raise ConfigError(f'{k} = {p[k]!r}: must be a number > 0 (s)')
        p[k] = float(p[k])
    return p
