"""The topic interface of the plant, the observer and the controller: the stack's own topics
(``interface:=native``, the default) or the ros2_control conventions
(``interface:=ros2_control``), chosen once per node by :func:`declare_interface`.

ros2_control, as a robot's controller_manager exposes it (ros2_controllers, Jazzy):

* ``joint_state_broadcaster`` publishes sensor_msgs/JointState on ``/joint_states``: every
  joint of the robot, in an order of its own. The observer and the controller take the arm's
  joints 1..3 **by name** (parameter ``joints``); other joints are ignored; a message
  without one of them is rejected (kind ``names``, the joint named). Our model's motor side
  (theta, thetadot) comes the same way: the plant publishes the motors as three more
  joints (``motor_joints``), as a joint_state_broadcaster of an arm with motor encoders
  does. Neither the controller nor the observer uses them (the control law and the
  observer take q, qdot, F_e: docs/decisions.md §3); the recording keeps them for the
  analysis.
* ``force_torque_sensor_broadcaster`` publishes geometry_msgs/WrenchStamped on
  ``/<its name>/wrench`` (``wrench_topic``), stamped like the joint states of the same
  update, with its ``frame_id``. Convention: force.x and force.z are F_e, the force of the
  gripper on the target, in the body frame (x forward, z down), as /contact_wrench; the
  message must say so with ``header.frame_id == wrench_frame`` (default ``body``), else it
  is rejected (kind ``frame``): a sensor in a frame of its own is transformed upstream, not
  taken for the body frame silently.
* ``effort_controllers/JointGroupEffortController`` takes std_msgs/Float64MultiArray on
  ``/<its name>/commands`` (``command_topic``), one motor torque (N m, before the plant's
  saturation) per joint of its ``joints`` list (``command_joints``, default ``joints``),
  layout empty.

Float64MultiArray has no stamp: a plant cannot tell which tick a command answers, so the
lockstep protocol (stamped commands, re-sends recognised by their stamp) cannot be had
over it. ``interface:=ros2_control`` runs in real time only; with ``mode:=lockstep`` every
node refuses to start (docs/decisions.md §24). What stays stamped is between our own
nodes: the controller still publishes its command, stamped with the tick, as
``/effort_command`` (after the robot's command, only while someone subscribes: the
observer, which needs the command of tick k-1, and the recorder), and the observer its
``/disturbance_estimate``. (The paper-form observer still takes /ee_accel, which no
ros2_control broadcaster publishes as such; the default auxiliary form needs none.)

Ticks: the robot stamps its messages with its own clock. In this interface a stamp's tick
is counted from the first stamp a node receives (t = 0 of the run: where the plan starts)
and rounded to the nearest period, so a real controller_manager's stamps (wall-clock time,
a little jitter) are taken; the plants of this stack stamp tick k with k dt from tick 0,
which maps to tick k exactly. Every message our nodes publish in answer to a measurement
carries the measurement's own stamp, so nodes that started at different times agree.
"""
from __future__ import annotations

import functools

import array
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from uam_control.config import ConfigError
from uam_control.ros.interface import (INTERFACES, JOINT_NAMES, ROS2_CONTROL_PARAMETERS,
                                       TOPICS)
from uam_control.ros.messages import (MessageError, _checked, _darray, _vec,
                                      joint_state_arrays, joint_state_msg, tick_stamp,
                                      wrench_xz)
from uam_control.ros.params import declare


class NativeInterface:
    """The stack's own topics (README, "Topics"): /joint_states with exactly joint_1..3,
    /contact_wrench, stamped /effort_command; stamps are ticks of the run."""

    name = 'native'
    ros2_control = False
    joints = JOINT_NAMES
    plant_names = JOINT_NAMES
    joint_states_topic = TOPICS['joint_states']
    wrench_topic = TOPICS['contact_wrench']

    def joint_arrays(self, msg: JointState, fields, topic: str) -> dict[str, np.ndarray]:
        """The fields of joints 1..3 (the same names, in any order)."""
        return joint_state_arrays(msg, JOINT_NAMES, fields, topic)

    def wrench_xz(self, msg: WrenchStamped, topic: str) -> np.ndarray:
        return wrench_xz(msg, topic)

    def grid(self, stamp: TimeMsg) -> TimeMsg:
        """The stamp on the tick grid of the run: already there."""
        return stamp

    def plant_joint_state(self, stamp, m, tau_applied) -> JointState:
        return joint_state_msg(stamp, JOINT_NAMES, m['q'], m['qd'], tau_applied)

    @functools.cached_property
    def _joints_cdr(self):
        from uam_control.ros.cdr_pack import JointStateCdr
        return JointStateCdr(self.plant_names)

    def plant_joint_state_bytes(self, stamp, m, tau_applied) -> bytes:
        """:meth:`plant_joint_state`, serialized (uam_control.ros.cdr_pack)."""
        return self._joints_cdr.pack(stamp, m['q'], m['qd'], tau_applied)


class Ros2ControlInterface(NativeInterface):
    """The ros2_control conventions (module docstring). Built by :func:`declare_interface`.

    Parameters
    ----------
    joints : the robot's names of the arm's joints 1, 2, 3, in that order
    command_joints : the joint order of the command array (a permutation of ``joints``)
    motor_joints : the names of the motors 1, 2, 3 in the plant's joint states
    joint_states_topic, wrench_topic, command_topic : topic names
    wrench_frame : the frame_id a wrench must carry ('' : any)
    dt_ns : the control period (ns), for the ticks of the robot's stamps
    """

    name = 'ros2_control'
    ros2_control = True

    def __init__(self, *, joints: Sequence[str], command_joints: Sequence[str] | None = None,
                 motor_joints: Sequence[str] = (), joint_states_topic: str = '/joint_states',
                 wrench_topic: str, wrench_frame: str = 'body', command_topic: str,
                 dt_ns: int = 1_000_000):
        self.joints = tuple(joints)
        self.command_joints = tuple(command_joints or joints)
        self.motor_joints = tuple(motor_joints)
        self.joint_states_topic = joint_states_topic
        self.wrench_topic = wrench_topic
        self.wrench_frame = wrench_frame
        self.command_topic = command_topic
        self.dt_ns = int(dt_ns)
        #: position in ``joints`` (the model's index) of each entry of the command array
        self.command_index = [self.joints.index(n) for n in self.command_joints]
        #: the plant's joint states: the arm's joints, then the motors
        self.plant_names = self.joints + self.motor_joints
        self.origin_ns: int | None = None
        self._index: dict[tuple, list[int]] = {}

    @property
    def topics(self) -> frozenset[str]:
        """The topics of this interface (counted, recorded, waited for as the stack's)."""
        return frozenset((self.joint_states_topic, self.wrench_topic, self.command_topic))

    # -- measurements ------------------------------------------------------------------
    def _indices(self, names: list, topic: str) -> list[int]:
        """Where each of ``joints`` is in a message naming ``names``; MessageError 'names'."""
        key = tuple(names)
        idx = self._index.get(key)
        if idx is not None:
            return idx
        where: dict[str, int] = {}
        for i, n in enumerate(key):
            if n in where and n in self.joints:
                raise MessageError(f'{topic}: joint {n!r} named twice in {list(key)}', 'names')
            where.setdefault(n, i)
        missing = [n for n in self.joints if n not in where]
        if missing:
            raise MessageError(f'{topic}: no joint {", ".join(map(repr, missing))} among '
                               f'{list(key)} (parameter joints = {list(self.joints)}: the '
                               "robot's names of the arm's joints 1, 2, 3)", 'names')
        idx = [where[n] for n in self.joints]
        if len(self._index) < 64:      # a robot sends one order; a bound against abuse
            self._index[key] = idx
        return idx

    def joint_arrays(self, msg: JointState, fields, topic: str) -> dict[str, np.ndarray]:
        """The fields ('position', 'velocity', 'effort') of joints 1..3, picked by name out
        of a JointState of any joints in any order (each field one value per name)."""
        names = msg.name
        idx = self._indices(names, topic)
        n = len(names)
        out = {}
        for f in fields:
            values = getattr(msg, f)
            if len(values) != n:
                raise MessageError(f'{topic}.{f}: {len(values)} values for {n} joint names',
                                   'wrong_length')
            out[f] = _vec([values[i] for i in idx], len(idx), f'{topic}.{f}')
        return out

    def wrench_xz(self, msg: WrenchStamped, topic: str) -> np.ndarray:
        frame = msg.header.frame_id
        if self.wrench_frame and frame != self.wrench_frame:
            raise MessageError(f'{topic}: frame_id {frame!r}, expected {self.wrench_frame!r} '
                               '(F_e in the body frame, x forward, z down: transform the '
                               "sensor's wrench upstream, or set wrench_frame)", 'frame')
        return wrench_xz(msg, topic)

    def grid(self, stamp: TimeMsg) -> TimeMsg:
        """The tick stamp of a robot's stamp: ticks counted from the first stamp received,
        to the nearest period (module docstring)."""
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        if self.origin_ns is None:
            self.origin_ns = ns
        k = (ns - self.origin_ns + self.dt_ns // 2) // self.dt_ns
        return tick_stamp(max(k, 0), self.dt_ns)

    # -- commands ----------------------------------------------------------------------
    def command_msg(self, tau) -> Float64MultiArray:
        """The command array: tau of the model's joints 1..3, in ``command_joints`` order."""
        t = _checked(tau, len(self.joints), 'command')
        msg = Float64MultiArray()
        msg.data = array.array('d', [t[i] for i in self.command_index])
        return msg

    def command_tau(self, msg: Float64MultiArray, topic: str) -> np.ndarray:
        """tau of the model's joints 1..3 from a command array (``command_joints`` order)."""
        data = _checked(msg.data, len(self.command_index), f'{topic}.data')
        tau = np.empty(len(self.joints))
        tau[self.command_index] = data
        return tau

    # -- the plant ---------------------------------------------------------------------
    def plant_joint_state(self, stamp, m, tau_applied) -> JointState:
        """The plant's joint states: joints 1..3 (q, qdot, effort = the motor torque applied
        over the period that ended at the stamp) and the motors (theta, thetadot, the same
        torque), as a joint_state_broadcaster of an arm with motor encoders publishes them."""
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = list(self.plant_names)
        n = len(self.plant_names)
        msg.position = _darray(list(m['q']) + list(m['theta']), n, 'JointState.position')
        msg.velocity = _darray(list(m['qd']) + list(m['thetad']), n, 'JointState.velocity')
        effort = list(tau_applied)
        msg.effort = _darray(effort + effort, n, 'JointState.effort')
        return msg

    def plant_joint_state_bytes(self, stamp, m, tau_applied) -> bytes:
        """:meth:`plant_joint_state`, serialized (uam_control.ros.cdr_pack)."""
        effort = list(tau_applied)
        return self._joints_cdr.pack(stamp, list(m['q']) + list(m['theta']),
                           list(m['qd']) + list(m['thetad']), effort + effort)


def _names(node, name: str, value, n: int | None) -> tuple[str, ...]:
    """A parameter that is a list of joint names (or a comma-separated string)."""
    if isinstance(value, str):
        value = [x.strip() for x in value.split(',') if x.strip()]
    if not isinstance(value, (list, tuple)) or not all(isinstance(x, str) and x for x in value):
        raise ConfigError(f'{name} = {value!r}: must be a list of joint names')
    if len(set(value)) != len(value) or (n is not None and len(value) != n):
        raise ConfigError(f'{name} = {list(value)!r}: must be {n} different joint names')
    return tuple(value)


def _topic(name: str, value) -> str:
    if not isinstance(value, str) or not value.startswith('/') or value.endswith('/') \
            or ' ' in value:
        raise ConfigError(f'{name} = {value!r}: must be an absolute topic name (/a/b)')
    return value


def declare_interface(node, role: str) -> NativeInterface:
    """Declare ``interface`` and the ros2_control parameters ``role`` (plant, observer,
    controller) uses on ``node`` (a RunNode, after its run parameters) and return its
    interface. For ros2_control the node's topics are added to the ones it treats as the
    stack's (``node.stack_topic_names``: counted, waited for by the recorder, handed over
    in-process). ConfigError for a bad value, and for ros2_control in lockstep."""
    kind = declare(node, 'interface', 'native',
                   'native (the stack\'s topics) or ros2_control (/joint_states by name, the '
                   'force sensor broadcaster\'s wrench, Float64MultiArray effort commands; '
                   'real time only)')
    values = {name: declare(node, name, default, desc)
              for name, (default, roles, desc) in ROS2_CONTROL_PARAMETERS.items() if role in roles}
    if kind not in INTERFACES:
        raise ConfigError(f'interface = {kind!r}: must be one of {", ".join(INTERFACES)}')
    if kind == 'native':
        return NativeInterface()
    if not node.sync.paced:
        raise ConfigError(
            f"interface = ros2_control needs mode = realtime (mode = {node.run['mode']!r}): a "
            'std_msgs/Float64MultiArray command carries no stamp, so no plant can tell which '
            'tick it answers and lockstep cannot be had over these conventions '
            '(docs/decisions.md section 24)')
    joints = _names(node, 'joints', values['joints'], len(JOINT_NAMES))
    spec = {'joints': joints}
    if 'command_joints' in values:
        cj = _names(node, 'command_joints', values['command_joints'], None) or joints
        if sorted(cj) != sorted(joints):
            raise ConfigError(f'command_joints = {list(cj)!r}: must be the joints '
                              f'{list(joints)} in some order')
        spec['command_joints'] = cj
    if 'motor_joints' in values:
        mj = _names(node, 'motor_joints', values['motor_joints'], len(JOINT_NAMES))
        if set(mj) & set(joints):
            raise ConfigError(f'motor_joints = {list(mj)!r}: must differ from joints '
                              f'{list(joints)}')
        spec['motor_joints'] = mj
    for name in ('joint_states_topic', 'wrench_topic', 'command_topic'):
        if name in values:
            spec[name] = _topic(name, values[name])
    if 'wrench_frame' in values:
        if not isinstance(values['wrench_frame'], str):
            raise ConfigError(f"wrench_frame = {values['wrench_frame']!r}: must be a frame id")
        spec['wrench_frame'] = values['wrench_frame']
    io = Ros2ControlInterface(dt_ns=node.dt_ns, **{
        'wrench_topic': ROS2_CONTROL_PARAMETERS['wrench_topic'][0],
        'command_topic': ROS2_CONTROL_PARAMETERS['command_topic'][0], **spec})
    node.stack_topic_names = node.stack_topic_names | {v for k, v in spec.items()
                                                       if k.endswith('_topic')}
    # one publisher each (loop integrity, RunNode.conflict): the robot's broadcasters (or
    # the plant) and the controller
    owners = {'joint_states_topic': 'plant', 'wrench_topic': 'plant', 'command_topic': 'controller'}
    node.topic_owners.update({spec[k]: who for k, who in owners.items() if k in spec})
    return io
