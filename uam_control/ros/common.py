"""What every node shares: topics and their QoS, message <-> array helpers, parameters,
the lockstep protocol and the spin loop.

Topics (all messages are standard common_interfaces types)
----------------------------------------------------------
========================  ==================================  =========================  ==========
topic                     type                                publisher                  QoS
========================  ==================================  =========================  ==========
/clock                    rosgraph_msgs/Clock                 plant                      STREAM
/joint_states             sensor_msgs/JointState              plant                      STREAM
/motor_states             sensor_msgs/JointState              plant                      STREAM
/contact_wrench           geometry_msgs/WrenchStamped         plant                      STREAM
/ee_accel                 geometry_msgs/AccelStamped          plant                      STREAM
/disturbance              geometry_msgs/WrenchStamped         plant                      STREAM
/base_accel               geometry_msgs/AccelStamped          plant                      STREAM
/plant_status             std_msgs/Float64MultiArray          plant                      STREAM
/reference                trajectory_msgs/JointTrajectory     planner                    STREAM
/plan                     trajectory_msgs/JointTrajectory     planner                    LATCHED
/disturbance_estimate     geometry_msgs/WrenchStamped         observer                   STREAM
/effort_command           sensor_msgs/JointState              controller                 STREAM
/controller_state         std_msgs/Float64MultiArray          controller                 STREAM
/run_status               std_msgs/String                     plant (any node on error)  STATUS
========================  ==================================  =========================  ==========

QoS: STREAM = reliable, keep_last 10, volatile in lockstep (nothing is lost; at most two
ticks are in flight); in real time the loop topics (all STREAM topics but
/controller_state, which the plant logs) use keep_last 1 (QOS_LATEST: the newest sample
only, no backlog). LATCHED = reliable, keep_last 1,
transient_local (a late subscriber still gets the plan, or the latest plant status). STATUS = reliable, keep_last 5,
transient_local (a node that starts or joins late still learns that the run ended).
Those depths are the subscriptions'. Every volatile publisher of a RunNode keeps the last
``PUBLISHER_DEPTH`` (1000) samples instead (:meth:`RunNode.create_publisher`): a reader
that fell behind (the recorder, under load) is repaired by the reliable protocol from
that history instead of losing samples (keep_last 10 lost one or two here under heavy
load). The readers' own depth, and so the lockstep and real-time semantics, is unchanged.
/plant_status is published with keep_last 10 (two statuses go out back to back at the end).

Recording (``wait_for_recorder``)
---------------------------------
A recorder only gets what is published after DDS has matched its subscription with the
publisher (seconds after start-up here). With ``wait_for_recorder: true`` (``uam-case``
sets it) nothing of a run is lost or doubled:

* every node is *ready* when, for each of its publishers on the stack's topics, the
  recorder (node ``recorder_node``) subscribes (:func:`uam_control.ros.recorder.missing_recorder`)
  and the publisher has matched every subscription the graph shows on its topic; and
  each of its subscriptions (but /run_status) has matched a publisher; all of it for
  ``ready_settle`` s (0.5: the other side of a match can come a little later; DDS repairs
  what it drops meanwhile from the history above). It then says ``ready <node>`` on
  /run_status (every node does, with or without a recorder; the wait for the recorder
  only with ``wait_for_recorder``);
* the plant, the clock of the run, publishes tick 0 only when it is ready itself and has
  heard ``ready`` from every node of ``wait_for_nodes`` (``planner,observer,controller``;
  the launcher sets it). In lockstep nothing is published before tick 0 but the latched
  /plan and /run_status, which a late subscriber still gets; so each node's wait for the
  recorder on its own publishers, before the plant's tick 0, is what makes the recording
  complete from tick 0 on, and the peers' matched subscriptions make tick 0 arrive at
  the first sending (no re-sends: every tick's message is recorded once).

Not ready within ``startup_timeout`` ends the node with exit code 3 and a message naming
what is missing (``the recorder does not record /clock, ... yet``, ``no 'ready' from
observer``). At the end every node waits until its publishers' last samples are
acknowledged by every subscriber (``wait_for_all_acked``, up to 5 s with
``wait_for_recorder``, else 1 s: a recorder behind under load still gets them; Fast DDS
acknowledges at its next heartbeat, up to 3 s later, while the samples themselves arrived
at once), and
logs ``published {topic: count, ...}`` (its stack publications), which ``uam-case``
compares with what the recorder recorded.

Stamps and ticks
----------------
Every message of tick k is stamped ``t_k = k dt`` on the simulation timeline, the time the
plant publishes on ``/clock`` (``k * round(dt * 1e9)`` ns). Nodes compute with
``k * dt`` recovered from the stamp, exactly as :func:`uam_sim.simulate.simulate` does, and
never read their own clock for a stamp, so a run does not depend on ``use_sim_time``
(set it true, as the launcher does, so that logs and tools agree with the stamps).
Frames: ``body`` is the quadrotor body frame of the model (x forward, z down); task
vectors [x, z] go to the x and z fields of the geometry messages, y stays 0.

Lockstep protocol
-----------------
The plant publishes tick k (``/clock`` first, then its measurements) and waits for the
``/effort_command`` stamped k; the planner answers ``/clock`` k with ``/reference`` k, the
observer answers the measurements k (after the command k-1) with
``/disturbance_estimate`` k, the controller answers the full set of tick k with
``/controller_state`` k and ``/effort_command`` k. Each node processes ticks strictly in
order and caches its last answer: while the plant waits it re-publishes tick k every
``resend_period`` s, and a node that sees a tick again re-publishes its cached answer (this
covers the discovery race at start-up; in a healthy run nothing is re-sent after tick 0).
Nothing for ``lockstep_timeout`` s (wall clock) ends the node with exit code 3 and a message
naming the missing topic; before the first tick the limit is ``startup_timeout``.
At the end the plant publishes ``done`` on ``/run_status`` and every node exits 0; a node
that fails publishes ``failed <node>: <reason>`` and the others exit with code 4.

In-process delivery (composed)
------------------------------
When the nodes share a process (``uam_sim.ros.composed``), their messages to each other
go through a :class:`LocalBus`, as rclcpp's intra-process communication does: a publication
is handed to the subscription callbacks of the nodes in the process directly (the same
message object, read-only, no serialization, no DDS), queued and delivered by the spin
loop in publication order; it is also published on DDS when a subscriber outside the
process is matched (the recorder, a monitor), so a recording is the same. The subscriptions
of composed nodes on the loop topics are local only: a message from another process on
them is not received. Everything else (/run_status, the readiness barrier, QoS of what goes
out) is unchanged; a lockstep run gives the same numbers either way (tested).

Bad messages
------------
Every subscription of the stack goes through :meth:`RunNode.subscribe`: a message that
cannot be used raises :class:`MessageError` with a ``kind`` and is *rejected*: dropped,
counted per (topic, kind), and logged once per kind and topic (a warning naming the
topic, the field and the value; the same fault at 1 kHz is not logged again). At the end
each node logs ``rejected {topic kind: count}``. The kinds: ``non_finite`` (NaN, Inf),
``wrong_length``, ``not_numbers``, ``names`` (joint names other than the expected ones, in
that order), ``layout`` (a Float64MultiArray of other columns), ``stamp_off_grid`` (a stamp
between two ticks), ``stamp_stale`` (a tick older than the one a node has already
computed: out of order), ``stamp_future`` (in lockstep, more than ``MAX_AHEAD`` ticks ahead
of the node's last one; in real time there is no such limit: a node starved of CPU for a
second legitimately finds the run that far ahead). A message of the tick a node computed last is a re-send (above), not a
fault. What a node does instead of the rejected message (a safe command, a held
estimate, the plant's command watchdog) is in each node's docstring.
"""
from __future__ import annotations

import array
import collections
import functools
import math
import time
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import AccelStamped, WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uam_control.config import (ConfigError, describe_parameters, flatten, from_dict,
                                load_config, to_dict, unflatten)
from uam_control.stop import StopRequest

# ----------------------------------------------------------------------------- names, QoS

TOPICS = {
    'clock': '/clock',
    'joint_states': '/joint_states',
    'motor_states': '/motor_states',
    'contact_wrench': '/contact_wrench',
    'ee_accel': '/ee_accel',
    'disturbance': '/disturbance',
    'base_accel': '/base_accel',
    # the plant's true joint states and contact force, published when its sensors are not
    # exact (config sensing): what the metrics are computed on
    'true_joint_states': '/ground_truth/joint_states',
    'true_motor_states': '/ground_truth/motor_states',
    'true_contact_wrench': '/ground_truth/contact_wrench',
    'plant_status': '/plant_status',
    'reference': '/reference',
    'plan': '/plan',
    'disturbance_estimate': '/disturbance_estimate',
    'effort_command': '/effort_command',
    'controller_state': '/controller_state',
    'run_status': '/run_status',
}

QOS_STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: The loop topics in real time: only the newest sample counts (a backlog of depth 10 at
#: 1 kHz is 10 ms of stale data, which is what an overloaded loop then works through).
QOS_LATEST = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
QOS_STATUS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
QOS_PLANT_STATUS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: History depth of every volatile publisher of a RunNode (see the module docstring).
PUBLISHER_DEPTH = 1000

JOINT_NAMES = ('joint_1', 'joint_2', 'joint_3')
MOTOR_NAMES = ('motor_1', 'motor_2', 'motor_3')
#: /reference and /plan: the joint posture reference and the gripper point as two
#: pseudo-joints (positions m, velocities m/s, accelerations m/s^2).
REFERENCE_NAMES = JOINT_NAMES + ('gripper_x', 'gripper_z')
BODY_FRAME = 'body'

#: /controller_state entries, in order (the column dimension's label lists them).
CONTROLLER_STATE_FIELDS = (('k', 1), ('t', 1), ('X_d', 2), ('X_r', 2), ('u', 2), ('s', 2),
                           ('phi_hat', 2), ('w_hat', 2), ('q_d', 3), ('tau', 3))
#: /plant_status entries, in order.
PLANT_STATUS_FIELDS = (('k', 1), ('t', 1), ('duration', 1), ('ticks', 1), ('on_time', 1),
                       ('late', 1), ('missing', 1), ('resent', 1), ('wall', 1), ('realtime', 1),
                       ('startup_resent', 1), ('overruns', 1))

MODES = ('lockstep', 'realtime')

# exit codes shared by every node and the launcher
EXIT_OK = 0
EXIT_ERROR = 1        # an error in this node (bad configuration, bad message, exception)
EXIT_TIMEOUT = 3      # lockstep timeout: a peer is missing
EXIT_ABORTED = 4      # another node reported a failure on /run_status

STATUS_DONE = 'done'
STATUS_FAILED = 'failed'
STATUS_READY = 'ready'

#: Every topic name of the stack.
STACK_TOPIC_NAMES = frozenset(TOPICS.values())


#: A stamp more ticks than this ahead of the last tick a node computed is rejected
#: (``stamp_future``): 1 s at 1 kHz; a healthy run is never more than a tick ahead.
MAX_AHEAD = 1000

MESSAGE_ERROR_KINDS = ('non_finite', 'wrong_length', 'not_numbers', 'names', 'layout',
                       'stamp_off_grid', 'stamp_stale', 'stamp_future', 'invalid')


class LocalBus:
    """In-process delivery between the nodes of one process (see the module docstring).

    :meth:`activate` before the nodes are created makes every RunNode created after it use
    the bus for its stack subscriptions and publications; :func:`spin_nodes` delivers.
    """

    current: 'LocalBus | None' = None

    def __init__(self):
        self.subs: dict[str, list] = {}
        #: [callback, message] entries in publication order
        self.pending: collections.deque = collections.deque()
        #: keep_last 1 subscriptions (real time): callback -> its entry still pending, which a
        #: newer message replaces (the newest only, as DDS would keep)
        self.latest_only: dict = {}
        self.delivered = 0

    @classmethod
    def activate(cls) -> 'LocalBus':
        cls.current = cls()
        return cls.current

    @classmethod
    def deactivate(cls) -> None:
        cls.current = None

    def add(self, topic: str, callback, newest_only: bool = False) -> None:
        self.subs.setdefault(topic, []).append((callback, newest_only))

    def has_subscribers(self, topic: str) -> bool:
        return bool(self.subs.get(topic))

    def post(self, topic: str, msg) -> None:
        for cb, newest_only in self.subs.get(topic, ()):
            if newest_only:
                entry = self.latest_only.get(cb)
                if entry is not None:
                    entry[1] = msg
                    continue
                entry = self.latest_only[cb] = [cb, msg]
            else:
                entry = [cb, msg]
            self.pending.append(entry)

    def pop(self):
        entry = self.pending.popleft()
        if self.latest_only.get(entry[0]) is entry:
            del self.latest_only[entry[0]]
        return entry


class MessageError(ValueError):
    """A message that cannot be turned into the arrays a core object expects.

    ``kind`` (one of MESSAGE_ERROR_KINDS) is what nodes count and log once per topic.
    """

    def __init__(self, message: str, kind: str = 'invalid'):
        super().__init__(message)
        self.kind = kind if kind in MESSAGE_ERROR_KINDS else 'invalid'


# ----------------------------------------------------------------------------- time

def dt_nanoseconds(dt: float) -> int:
    """The control period in whole nanoseconds; a period that is not one is refused."""
    ns = dt * 1e9
    if abs(ns - round(ns)) > 1e-6 * max(1.0, ns) or round(ns) <= 0:
        raise ConfigError(f'simulation.dt = {dt!r}: must be a whole number of nanoseconds')
    return int(round(ns))


def tick_stamp(k: int, dt_ns: int) -> TimeMsg:
    ns = int(k) * dt_ns
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_tick(stamp: TimeMsg, dt_ns: int, topic: str = 'message') -> int:
    """The tick index k of a stamp ``k * dt``; a stamp between ticks is refused."""
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    k, rem = divmod(ns, dt_ns)
    if rem:
        raise MessageError(f'{topic}: stamp {ns} ns is not a multiple of the period '
                           f'{dt_ns} ns (not a tick of the simulation timeline)',
                           'stamp_off_grid')
    return int(k)


def check_order(k: int, last_k: int, topic: str, max_ahead: int | None = MAX_AHEAD) -> None:
    """Refuse tick ``k`` on ``topic`` after ``last_k`` (the tick a node computed last, -1
    before the first): older is ``stamp_stale``, more than ``max_ahead`` ahead is
    ``stamp_future`` (``None``: no limit, for real time, where a node that was starved of
    CPU for a while legitimately finds the run far ahead and must catch up).
    ``k == last_k`` (a re-send) is the caller's to handle."""
    if k < last_k:
        raise MessageError(f'{topic}: stamp of tick {k} after tick {last_k} was computed '
                           '(stale or out of order)', 'stamp_stale')
    if max_ahead is not None and last_k >= 0 and k > last_k + max_ahead:
        raise MessageError(f'{topic}: stamp of tick {k}, more than {max_ahead} ticks ahead '
                           f'of tick {last_k} (a clock of another run?)', 'stamp_future')


# ----------------------------------------------------------------------------- arrays

def _checked(values, n: int, what: str) -> list[float]:
    """``values`` as a list of ``n`` finite floats, or a MessageError naming ``what``.

    Plain Python (math.isfinite) rather than numpy: a few microseconds per message matter
    at 1 kHz with a dozen messages per tick.
    """
    try:
        size = len(values)
    except TypeError:
        raise MessageError(f'{what}: not numbers: {values!r}', 'not_numbers') from None
    if size != n:   # (before converting: a huge array costs nothing to refuse)
        raise MessageError(f'{what}: expected {n} values, got {size}', 'wrong_length')
    try:
        vals = list(map(float, values.tolist() if isinstance(values, np.ndarray) else values))
    except (TypeError, ValueError, OverflowError):
        raise MessageError(f'{what}: not numbers: {values!r}', 'not_numbers') from None
    if len(vals) != n:
        raise MessageError(f'{what}: expected {n} values, got {len(vals)}', 'wrong_length')
    if not all(map(math.isfinite, vals)):
        raise MessageError(f'{what}: values must be finite, got {vals}', 'non_finite')
    return vals


def _vec(values, n: int, what: str) -> np.ndarray:
    """``values`` as a finite float64 vector of length ``n``, or a MessageError naming it."""
    return np.array(_checked(values, n, what))


def _darray(values, n: int, what: str) -> array.array:
    """For a float64[] message field (an array.array is assigned without a per-item check)."""
    return array.array('d', _checked(values, n, what))


def joint_state_msg(stamp: TimeMsg, names: Sequence[str], position=None, velocity=None,
                    effort=None) -> JointState:
    """A JointState; each given field must have one finite value per name."""
    n = len(names)
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    if position is not None:
        msg.position = _darray(position, n, 'JointState.position')
    if velocity is not None:
        msg.velocity = _darray(velocity, n, 'JointState.velocity')
    if effort is not None:
        msg.effort = _darray(effort, n, 'JointState.effort')
    return msg


def joint_state_arrays(msg: JointState, names: Sequence[str], fields: Iterable[str],
                       topic: str) -> dict[str, np.ndarray]:
    """The requested fields ('position', 'velocity', 'effort') of a JointState, in the order
    of ``names``. The message may list the joints in any order (a ROS consumer matches them
    by name, as robot_state_publisher does); a missing, unknown or repeated name is a
    MessageError of kind 'names'."""
    got = list(msg.name)
    want = list(names)
    n = len(want)
    if got == want:
        return {f: _vec(getattr(msg, f), n, f'{topic}.{f}') for f in fields}
    if len(got) != n or set(got) != set(want) or len(set(got)) != n:
        raise MessageError(f'{topic}: joint names {got} are not {want} (in any order)',
                           'names')
    order = [got.index(name) for name in want]
    return {f: _vec(getattr(msg, f), n, f'{topic}.{f}')[order] for f in fields}


def wrench_msg(stamp: TimeMsg, force_xz, frame: str = BODY_FRAME) -> WrenchStamped:
    f = _checked(force_xz, 2, 'WrenchStamped force [x, z]')
    msg = WrenchStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    msg.wrench.force.x = f[0]
    msg.wrench.force.z = f[1]
    return msg


def wrench_xz(msg: WrenchStamped, topic: str) -> np.ndarray:
    f = msg.wrench.force
    return _vec((f.x, f.z), 2, f'{topic}.wrench.force [x, z]')


def accel_msg(stamp: TimeMsg, accel_xz, frame: str = BODY_FRAME) -> AccelStamped:
    a = _checked(accel_xz, 2, 'AccelStamped linear [x, z]')
    msg = AccelStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    msg.accel.linear.x = a[0]
    msg.accel.linear.z = a[1]
    return msg


def accel_xz(msg: AccelStamped, topic: str) -> np.ndarray:
    a = msg.accel.linear
    return _vec((a.x, a.z), 2, f'{topic}.accel.linear [x, z]')


def _duration(t: float) -> DurationMsg:
    ns = int(round(t * 1e9))
    return DurationMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def reference_point(row: Mapping[str, Any], time_from_start: float = 0.0) -> JointTrajectoryPoint:
    """A JointTrajectoryPoint over REFERENCE_NAMES from one plan sample (q_d, X_d, ...)."""
    pt = JointTrajectoryPoint()
    pt.positions = array.array('d', _checked(row['q_d'], 3, 'q_d') + _checked(row['X_d'], 2, 'X_d'))
    pt.velocities = array.array('d', _checked(row['qd_d'], 3, 'qd_d')
                                + _checked(row['Xd_d'], 2, 'Xd_d'))
    pt.accelerations = array.array('d', _checked(row['qdd_d'], 3, 'qdd_d')
                                   + _checked(row['Xdd_d'], 2, 'Xdd_d'))
    pt.time_from_start = _duration(time_from_start)
    return pt


def reference_msg(stamp: TimeMsg, row: Mapping[str, Any]) -> JointTrajectory:
    """/reference of one tick: a JointTrajectory with one point, stamped t_k."""
    msg = JointTrajectory()
    msg.header.stamp = stamp
    msg.header.frame_id = BODY_FRAME
    msg.joint_names = list(REFERENCE_NAMES)
    msg.points = [reference_point(row)]
    return msg


def reference_arrays(msg: JointTrajectory, topic: str = '/reference') -> dict[str, np.ndarray]:
    """The plan sample of a /reference message: X_d, Xd_d, Xdd_d (2,), q_d, qd_d, qdd_d (3,)."""
    if list(msg.joint_names) != list(REFERENCE_NAMES):
        raise MessageError(f'{topic}: joint_names {list(msg.joint_names)} != '
                           f'{list(REFERENCE_NAMES)}', 'names')
    if len(msg.points) != 1:
        raise MessageError(f'{topic}: expected exactly one point, got {len(msg.points)}',
                           'wrong_length')
    pt = msg.points[0]
    p = _vec(pt.positions, 5, f'{topic}.positions')
    v = _vec(pt.velocities, 5, f'{topic}.velocities')
    a = _vec(pt.accelerations, 5, f'{topic}.accelerations')
    return {'q_d': p[:3], 'X_d': p[3:], 'qd_d': v[:3], 'Xd_d': v[3:], 'qdd_d': a[:3], 'Xdd_d': a[3:]}


def labelled_msg(row_label: str, fields: Sequence[tuple[str, int]],
                 values: Mapping[str, Any]) -> Float64MultiArray:
    """A 1 x n Float64MultiArray: dim[0] (size 1) is labelled ``row_label``, dim[1] lists the
    entries, comma-separated (``X_r.x,X_r.z,...``; scalars by name, vectors by component)."""
    data = []
    for name, n in fields:
        v = values[name]
        data.extend(_checked([v] if n == 1 and np.ndim(v) == 0 else v, n, f'{row_label}.{name}'))
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=row_label, size=1, stride=len(data)),
                      MultiArrayDimension(label=column_labels(fields), size=len(data),
                                          stride=len(data))]
    msg.data = array.array('d', data)
    return msg


def _components(n: int) -> Sequence[str]:
    return ('x', 'z') if n == 2 else tuple(str(i + 1) for i in range(n))


@functools.lru_cache(maxsize=None)
def column_labels(fields: tuple) -> str:
    """``'k,t,X_d.x,X_d.z,...'``: the column label of a labelled array of ``fields``."""
    labels = []
    for name, n in fields:
        labels.extend([name] if n == 1 else [f'{name}.{c}' for c in _components(n)])
    return ','.join(labels)


def labelled_arrays(msg: Float64MultiArray, fields: Sequence[tuple[str, int]],
                    topic: str) -> tuple[str, dict[str, np.ndarray]]:
    """(row label, {name: array}) of a :func:`labelled_msg`; the layout must match ``fields``."""
    expected = column_labels(tuple(fields))
    dims = msg.layout.dim
    if len(dims) != 2 or dims[1].label != expected:
        raise MessageError(f'{topic}: unexpected layout {[d.label for d in dims]} (expected the '
                           f'columns {expected!r})', 'layout')
    total = sum(n for _, n in fields)
    data = _vec(msg.data, total, f'{topic}.data')
    out, i = {}, 0
    for name, n in fields:
        out[name] = data[i:i + n]
        i += n
    return dims[0].label, out


# ----------------------------------------------------------------------------- parameters

_UNITS = {name: (unit, desc) for name, unit, desc in describe_parameters()}

#: Config sections each node declares as ROS parameters.
NODE_SECTIONS = {
    'plant': ('case', 'case1', 'case2', 'arm', 'transmission', 'target', 'disturbance', 'simulation',
              'sensing', 'actuation', 'model_error'),
    'planner': ('case', 'case1', 'case2', 'arm', 'simulation'),
    'observer': ('arm', 'transmission', 'simulation', 'controller.dob'),
    'controller': ('arm', 'transmission', 'simulation', 'impedance', 'controller'),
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
                        'tuned, paper or none (config/uam.yaml alone)')).value
    base = load_config(profile=None if profile in ('none', '') else profile)
    flat = flatten(to_dict(base))
    for key in sorted(flat):
        if not _in_sections(key, sections):
            continue
        unit, desc = _UNITS.get(key, ('', ''))
        descriptor = ParameterDescriptor(description=f'{desc} [{unit}]' if unit else desc,
                                         dynamic_typing=True)
        flat[key] = _plain(node.declare_parameter(key, flat[key], descriptor).value)
    return from_dict(unflatten(flat))


def declare(node: Node, name: str, default, description: str):
    """Declare one run-level parameter and return its value."""
    descriptor = ParameterDescriptor(description=description, dynamic_typing=True)
    return _plain(node.declare_parameter(name, default, descriptor).value)


def declare_run_parameters(node: Node) -> dict[str, Any]:
    """Parameters every node has: mode and the lockstep time limits (wall-clock seconds)."""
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
    }
    if p['mode'] not in MODES:
        raise ConfigError(f"mode = {p['mode']!r}: must be one of {', '.join(MODES)}")
    if not isinstance(p['wait_for_recorder'], bool):
        raise ConfigError(f"wait_for_recorder = {p['wait_for_recorder']!r}: must be true or false")
    if not isinstance(p['recorder_node'], str) or not p['recorder_node']:
        raise ConfigError(f"recorder_node = {p['recorder_node']!r}: must be a node name")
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


# ----------------------------------------------------------------------------- run protocol

class RunNode(Node):
    """A node that takes part in one run: /run_status, time limits, an exit code.

    Subclasses call :meth:`touch` whenever the awaited input arrives, set
    :attr:`waiting_for` to a description of what they wait for, and :meth:`fail` or
    :meth:`finish`. The spin loop (:func:`spin_nodes`) calls :meth:`check` periodically.
    """

    def __init__(self, name: str, **kwargs):
        #: stack topic -> messages published (every publisher of the stack's topics counts)
        self.publish_counts: dict[str, int] = {}
        #: in-process delivery (composed), see :class:`LocalBus`
        self.bus = LocalBus.current
        super().__init__(name, **kwargs)
        self.exit_code: int | None = None
        self.reason = ''
        self.run = declare_run_parameters(self)
        #: QoS of the loop topics: every sample in lockstep, the newest in real time
        self.qos = QOS_STREAM if self.run['mode'] == 'lockstep' else QOS_LATEST
        self.started = False           # saw the first tick
        self.t_created = time.monotonic()
        self.t_last = self.t_created   # last awaited input
        self.waiting_for = 'the first tick from the plant (/clock, /joint_states)'
        self.ready = False             # see the module docstring, "Recording"
        self.ready_peers: set[str] = set()
        self._ready_since: float | None = None
        self._not_ready: list[str] = ['not checked yet']
        #: 'topic kind' -> messages rejected (see the module docstring, "Bad messages")
        self.rejected: dict[str, int] = {}
        if self.bus is not None:
            self._clock_from_bus()
        self.status_pub = self.create_publisher(String, TOPICS['run_status'], QOS_STATUS)
        self.create_subscription(String, TOPICS['run_status'], self._on_status, QOS_STATUS)

    def _clock_from_bus(self) -> None:
        """Composed: feed the node's TimeSource (use_sim_time) from the bus instead of its own
        DDS subscription to /clock. Every node of the process would otherwise get every
        /clock over DDS, and the executor, turned by the bus loop, fell behind on those
        events: its queue grew by 15 MB a minute in a 10-minute realtime soak and held back
        /run_status at the end."""
        ts = getattr(self, '_time_source', None)
        sub = getattr(ts, '_clock_sub', None)
        if sub is None:
            return
        self.destroy_subscription(sub)
        ts._clock_sub = None
        self.bus.add(TOPICS['clock'], ts.clock_callback, newest_only=True)

    # -- bad messages ----------------------------------------------------------------------
    def subscribe(self, msg_type, topic: str, callback, qos_profile):
        """create_subscription whose callback's MessageError rejects the message
        (:meth:`reject`) instead of ending the node."""
        def guarded(msg, _cb=callback, _topic=topic):
            try:
                _cb(msg)
            except MessageError as exc:
                self.reject(_topic, exc)
            except Exception:  # noqa: BLE001
                if not self.context.ok():
                    return     # SIGINT/SIGTERM shut the context down under a publish: not a fault
                raise
        if self.bus is not None and topic in STACK_TOPIC_NAMES:
            # composed: from the nodes of this process only; keep_last 1 keeps the newest
            self.bus.add(topic, guarded, newest_only=getattr(qos_profile, 'depth', 0) == 1)
            return None
        return self.create_subscription(msg_type, topic, guarded, qos_profile)

    def new_tick(self, stamp, topic: str, last_k: int) -> int | None:
        """The tick of a message on ``topic`` that a node whose last computed tick is
        ``last_k`` should take; None for a re-send of ``last_k`` or, in real time, an older
        tick (late, normal there). Off the grid, stale in lockstep or, in lockstep, far
        ahead: MessageError (rejected). Needs ``self.dt_ns``."""
        k = stamp_tick(stamp, self.dt_ns, topic)
        lockstep = self.run['mode'] == 'lockstep'
        if not lockstep and k < last_k:
            return None
        check_order(k, last_k, topic, MAX_AHEAD if lockstep else None)
        return None if k == last_k else k

    def wanted(self, pub) -> bool:
        """Whether anyone subscribes to ``pub``'s topic (on DDS or in this process)."""
        return bool(pub.get_subscription_count()) or (
            self.bus is not None and self.bus.has_subscribers(pub.topic_name))

    def reject(self, topic: str, exc: MessageError) -> None:
        """Count a rejected message; log the first of each kind on each topic."""
        key = f'{topic} {exc.kind}'
        n = self.rejected.get(key, 0) + 1
        self.rejected[key] = n
        if n == 1:
            self.get_logger().warning(
                f'rejected a message ({exc.kind}): {exc}; further {exc.kind} messages on '
                f'{topic} are counted, not logged')

    def log_once(self, key: str, message: str) -> None:
        """A warning logged the first time ``key`` comes up only."""
        seen = self.__dict__.setdefault('_logged_once', set())
        if key not in seen:
            seen.add(key)
            self.get_logger().warning(message)

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        """Node.create_publisher, with a history of PUBLISHER_DEPTH for volatile keep_last
        publishers (see the module docstring) and a count of the messages published on the
        stack's topics (:attr:`publish_counts`)."""
        if isinstance(qos_profile, QoSProfile) and \
                qos_profile.history == HistoryPolicy.KEEP_LAST and \
                qos_profile.durability == DurabilityPolicy.VOLATILE and \
                qos_profile.depth < PUBLISHER_DEPTH:
            qos_profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH,
                                     reliability=qos_profile.reliability,
                                     durability=qos_profile.durability)
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        name = pub.topic_name
        if name in STACK_TOPIC_NAMES:
            counts = self.publish_counts
            counts.setdefault(name, 0)
            publish = pub.publish
            bus = self.bus
            local = bus is not None and isinstance(qos_profile, QoSProfile) and \
                qos_profile.durability == DurabilityPolicy.VOLATILE

            if local:
                count = pub.get_subscription_count

                def counted(msg, _publish=publish, _counts=counts, _name=name, _bus=bus,
                            _count=count):
                    if _count():          # a subscriber in another process (the recorder)
                        _publish(msg)
                    _bus.post(_name, msg)
                    _counts[_name] += 1
            else:
                def counted(msg, _publish=publish, _counts=counts, _name=name):
                    _publish(msg)
                    _counts[_name] += 1
            pub.publish = counted
        return pub

    # -- readiness -----------------------------------------------------------------------
    def stack_publishers(self) -> list:
        return [p for p in self.publishers if p.topic_name in STACK_TOPIC_NAMES]

    def readiness_problems(self) -> list[str]:
        """What keeps this node from being ready ([] when nothing); see the module docstring."""
        problems = []
        pubs = self.stack_publishers()
        if self.run['wait_for_recorder']:
            from uam_control.ros.recorder import missing_recorder
            miss = missing_recorder(self, pubs, self.run['recorder_node'])
            if miss:
                problems.append(f"the recorder ({self.run['recorder_node']}) does not record "
                                f"{', '.join(miss)} yet")
        for p in pubs:
            known = len(self.get_subscriptions_info_by_topic(p.topic_name))
            matched = p.get_subscription_count()
            if matched < known:
                problems.append(f'{p.topic_name}: {matched} of {known} subscriptions matched')
        for sub in self.subscriptions:
            if sub.topic_name in STACK_TOPIC_NAMES and sub.topic_name != TOPICS['run_status'] \
                    and sub.get_publisher_count() == 0:
                problems.append(f'no publisher of {sub.topic_name} matched')
        return problems

    def peers_missing(self) -> list[str]:
        """Nodes whose ``ready`` this node waits for and has not had (the plant's)."""
        return []

    def poll_ready(self, now: float) -> bool:
        """Check the ready conditions (the spin loop calls it until ready); True once ready."""
        if self.ready:
            return True
        problems = self.readiness_problems()
        if problems:
            self._ready_since = None
            self._not_ready = problems
            return False
        if self._ready_since is None:
            self._ready_since = now
        if now - self._ready_since < self.run['ready_settle']:
            self._not_ready = [f'settling ({self.run["ready_settle"]:g} s)']
            return False
        peers = self.peers_missing()
        if peers:
            self._not_ready = [f"no 'ready' from {', '.join(peers)}"]
            return False
        self.ready = True
        self._not_ready = []
        self.status_pub.publish(String(data=f'{STATUS_READY} {self.get_name()}'))
        self.get_logger().info('ready' + (' (the recorder subscribes to every topic of this '
                                          'node)' if self.run['wait_for_recorder'] else ''))
        self.on_ready()
        return True

    def on_ready(self) -> None:
        """Called once when the node became ready."""

    def not_ready(self) -> str:
        return '; '.join(self._not_ready)

    # -- status ------------------------------------------------------------------------
    def _on_status(self, msg: String) -> None:
        text = msg.data
        if text.startswith(STATUS_READY + ' '):
            self.ready_peers.add(text[len(STATUS_READY) + 1:].strip())
            return
        if self.exit_code is not None:
            return
        if text == STATUS_DONE:
            self.finish()
        elif text.startswith(STATUS_FAILED):
            self.exit_code = EXIT_ABORTED
            self.reason = f'run aborted: {text}'
            self.get_logger().error(self.reason)

    def touch(self) -> None:
        self.t_last = time.monotonic()
        self.started = True

    def finish(self, message: str = 'run complete') -> None:
        if self.exit_code is None:
            self.exit_code = EXIT_OK
            self.reason = message
            self.get_logger().info(message)

    def fail(self, code: int, message: str) -> None:
        """End this node with ``code`` and tell the others (``failed <node>: message``)."""
        if self.exit_code is not None:
            return
        self.exit_code = code
        self.reason = message
        self.get_logger().error(message)
        self.status_pub.publish(String(data=f'{STATUS_FAILED} {self.get_name()}: {message}'))

    def check(self, now: float) -> None:
        """Readiness and time limits (wall clock); called by the spin loop."""
        if self.exit_code is not None:
            return
        if not self.ready and not self.started:   # (once the run is on, it no longer matters)
            self.poll_ready(now)
        if not self.started:
            limit = self.run['startup_timeout']
            if now - self.t_created > limit:
                if self.ready:
                    self.fail(EXIT_TIMEOUT, f'startup timeout: no {self.awaiting()} within '
                                            f'{limit:g} s')
                else:
                    self.fail(EXIT_TIMEOUT, f'startup timeout: not ready within {limit:g} s: '
                                            f'{self.not_ready()} (waiting for {self.awaiting()})')
            return
        limit = self.run['lockstep_timeout']
        if now - self.t_last > limit:
            self.fail(EXIT_TIMEOUT, f'lockstep timeout: no {self.awaiting()} within {limit:g} s')

    def awaiting(self) -> str:
        """What this node waits for, for the timeout message."""
        return self.waiting_for

    def deadline(self) -> float | None:
        """time.monotonic() at which :meth:`on_deadline` must run (real-time stepping), or None."""
        return None

    def on_deadline(self, now: float) -> None:
        """Called by the spin loop once :meth:`deadline` has passed."""

    def interrupted(self) -> None:
        """Called once when the process is interrupted (SIGINT) before the run ended."""
        if self.exit_code is None:
            self.get_logger().info('interrupted')

    def flush_publishers(self, timeout: float = 2.0, interrupted: bool = False) -> bool:
        """Wait until every subscriber acknowledged this node's stack publications (so the
        recorder has the last ones); True when all were, within ``timeout`` s in all. A
        stop request ends the wait, unless it is what the process is ending on
        (``interrupted``: then the short ``timeout`` is the whole wait)."""
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        for p in self.stack_publishers():
            while True:   # in slices: a signal (STOP) ends the wait within 0.1 s
                left = deadline - time.monotonic()
                if left <= 0 or (STOP.signal is not None and not interrupted):
                    return False
                try:
                    if p.wait_for_all_acked(Duration(seconds=min(left, 0.1))):
                        break
                except Exception:  # noqa: BLE001 - best effort at shutdown (context gone ...)
                    return False
        return True

    def flush_status(self, timeout: float = 2.0) -> None:
        """Give /run_status time to reach the others before the process exits."""
        from rclpy.duration import Duration
        try:
            self.status_pub.wait_for_all_acked(Duration(seconds=timeout))
        except Exception:  # noqa: BLE001 - best effort at shutdown
            pass


class TickBuffer:
    """Inputs of each tick, collected until every required one has arrived.

    Messages of one tick come on several topics, whose relative order DDS does not keep;
    a node computes tick k only when all of them are in.
    """

    def __init__(self, required: Iterable[str]):
        self.required = frozenset(required)
        self.ticks: dict[int, dict[str, Any]] = {}

    def put(self, k: int, name: str, value) -> None:
        self.ticks.setdefault(k, {})[name] = value

    def ready(self, k: int) -> bool:
        return k in self.ticks and self.required <= self.ticks[k].keys()

    def missing(self, k: int) -> list[str]:
        return sorted(self.required - self.ticks.get(k, {}).keys())

    def newest_ready(self) -> int | None:
        done = [k for k in self.ticks if self.ready(k)]
        return max(done) if done else None

    def pop(self, k: int) -> dict[str, Any]:
        return self.ticks.pop(k)

    def drop_through(self, k: int) -> None:
        for old in [j for j in self.ticks if j <= k]:
            del self.ticks[old]

    def lowest(self) -> int | None:
        return min(self.ticks) if self.ticks else None


# ----------------------------------------------------------------------------- run log

def save_run_log(path, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Write a run log: one array per SimResult field (plus extras), ``meta`` as JSON."""
    import json
    import os
    from pathlib import Path
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + '.part')
    with open(tmp, 'wb') as f:
        np.savez(f, meta=np.array(json.dumps(dict(meta), default=float)), **arrays)
    os.replace(tmp, p)  # a reader never sees half a file


def load_run_log(path):
    """Read a run log written by the plant node: (SimResult, extras dict, meta dict).

    ``t`` is rebuilt as ``k dt``; extras are the arrays that are not SimResult fields
    (cmd_tick, cmd_latency, wall, w_hat, tau_controller).
    """
    import json

    from uam_control.result import SimResult
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z['meta']))
        arrays = {k: z[k] for k in z.files if k != 'meta'}
    n = arrays['q'].shape[0]
    arrays['t'] = np.arange(n) * float(meta['dt'])
    fields = {k: arrays[k] for k in SimResult.ARRAY_FIELDS}
    fields.update({k: arrays[k] for k in SimResult.MEASURED_FIELDS if k in arrays})
    known = set(SimResult.ARRAY_FIELDS) | set(SimResult.MEASURED_FIELDS)
    extras = {k: v for k, v in arrays.items() if k not in known}
    slim = {k: v for k, v in meta.items() if k != 'config'}
    result = SimResult(case=meta['case'], controller=meta['controller'], meta=slim, **fields)
    return result, extras, meta


def make_executor(context=None):
    """The EventsExecutor (3-4x faster here), or the SingleThreadedExecutor without it.

    Only ``spin_once`` is used: EventsExecutor.spin() of this rclpy never runs a callback.
    """
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    except ImportError:  # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)


#: the process's stop request, installed by :func:`run_main` in place of rclpy's signal
#: handlers. rclpy's own handler shuts the context down from a thread of its own the moment
#: the signal comes, in the middle of whatever the node is doing: a callback torn by it
#: raised while the context still read as ok (a CI run: exit 1 instead of a clean end), and
#: nothing could be published or logged to /rosout afterwards (the last status, the
#: ``published`` line, the wait for the recorder's acknowledgements). STOP only takes note;
#: the spin loop ends after the callback in progress, with the context still up.
STOP = StopRequest()
#: s an interrupted node waits for its last samples to be acknowledged (a peer killed
#: mid-run is still matched and never acknowledges; the launcher ends the rest within 2 s)
INTERRUPTED_ACK_WAIT = 0.1


def spin_nodes(nodes: Sequence[RunNode], executor=None, poll: float = 0.05,
               linger: float = 2.0) -> int:
    """Spin ``nodes`` on one executor until they have all ended; return the exit code.

    A node that fails ends the loop for all (after ``linger`` s for the others to see the
    status). Exceptions from callbacks end the run with EXIT_ERROR, named after the node.
    The result is the first failing node's code, else 0. Raises KeyboardInterrupt through.
    """
    import rclpy
    executor = executor or make_executor()
    for n in nodes:
        executor.add_node(n)
    next_check = 0.0
    failed_at = None
    # Real-time stepping is driven from here rather than by an rclpy timer: an overrun timer
    # fires back to back and starves the subscriptions; here each period is one call and
    # the messages of the loop are served between periods.
    timed = [n for n in nodes if type(n).deadline is not RunNode.deadline]
    bus = next((n.bus for n in nodes if n.bus is not None), None)
    while True:
        if STOP.signal is not None:
            raise rclpy.executors.ExternalShutdownException(STOP.signal)
        timeout = poll
        if timed:
            now = time.monotonic()
            for n in timed:
                d = n.deadline()
                if d is not None:
                    if d <= now:
                        _guarded(n, n.on_deadline, now, nodes)
                        d = n.deadline()
                    if d is not None:
                        timeout = min(timeout, max(0.0, d - time.monotonic()))
        try:
            if bus is not None and bus.pending:
                _deliver(bus, budget=0.002)
                if bus.pending:
                    timeout = 0.0
                elif timed:
                    # the deliveries took their time (the whole loop of a tick, composed):
                    # the wait ends at the next deadline, not a full period after this one
                    timeout = _time_to_deadline(timed, timeout)
            executor.spin_once(timeout_sec=timeout)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            raise
        except Exception as exc:  # noqa: BLE001 - a callback raised: end the run loudly
            if _shutting_down(nodes):
                # a signal shut the context down in the middle of a callback (rclpy's
                # handler, SIGINT or SIGTERM): the end of the run, not a node's failure
                raise rclpy.executors.ExternalShutdownException() from exc
            culprit = _culprit(nodes, exc)
            try:
                culprit.fail(EXIT_ERROR, f'{type(exc).__name__}: {exc}')
            except Exception as exc2:  # noqa: BLE001 - the context went down meanwhile
                if _shutting_down(nodes, grace=0.0):
                    raise rclpy.executors.ExternalShutdownException() from exc2
                raise
        now = time.monotonic()
        if now >= next_check:
            next_check = now + poll
            for n in nodes:
                n.check(now)
            codes = [n.exit_code for n in nodes]
            if all(c is not None for c in codes):
                break
            if any(c not in (None, EXIT_OK) for c in codes):
                failed_at = failed_at or now
                if now - failed_at > linger:
                    break
            if not rclpy.ok():
                break
    for n in nodes:
        if n.exit_code not in (None, EXIT_OK):
            n.flush_status(0.5)
    bad = [n for n in nodes if n.exit_code not in (None, EXIT_OK, EXIT_ABORTED)]
    if bad:
        return bad[0].exit_code
    if any(n.exit_code == EXIT_ABORTED for n in nodes):
        return EXIT_ABORTED
    return EXIT_OK if all(n.exit_code == EXIT_OK for n in nodes) else EXIT_ERROR


def _time_to_deadline(timed: Sequence[RunNode], limit: float) -> float:
    """Seconds from now to the earliest deadline of ``timed`` (0 when one is due), at most
    ``limit``."""
    now = time.monotonic()
    for n in timed:
        d = n.deadline()
        if d is not None:
            limit = min(limit, max(0.0, d - now))
    return limit


def _shutting_down(nodes: Sequence[RunNode], grace: float = 0.25) -> bool:
    """Whether a context of ``nodes`` is shut down, or goes down within ``grace`` s.

    Where rclpy's signal handlers are installed (not under :func:`run_main`, see
    :data:`STOP`), rclpy handles SIGINT on a thread of its own: it wakes the
    executor first and shuts the contexts down a moment later, so a callback torn by the
    signal can raise while the context still reads as ok (seen in CI: the executor's
    "Unable to convert call argument" with every context ok, and the context invalid a few
    microseconds later). The grace is paid only when a callback really failed.
    """
    end = time.monotonic() + grace
    while True:
        if not all(n.context.ok() for n in nodes):
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(0.01)


def _deliver(bus: LocalBus, budget: float) -> None:
    """Deliver the bus's queued messages, in order, for up to ``budget`` s (then the
    executor gets its turn: DDS traffic, /run_status, the time limits)."""
    pending = bus.pending
    end = time.perf_counter() + budget
    n = 0
    while pending:
        cb, msg = bus.pop()
        n += 1
        cb(msg)
        if not n % 16 and time.perf_counter() > end:
            break
    bus.delivered += n


def _guarded(node: RunNode, fn, now: float, nodes) -> None:
    try:
        fn(now)
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:  # noqa: BLE001
        if _shutting_down([node]):
            import rclpy
            raise rclpy.executors.ExternalShutdownException() from exc
        node.fail(EXIT_ERROR, f'{type(exc).__name__}: {exc}')


def _culprit(nodes: Sequence[RunNode], exc: BaseException) -> RunNode:
    """The node whose code raised ``exc`` (from the traceback), else the first node."""
    tb = exc.__traceback__
    found = None
    while tb is not None:
        obj = tb.tb_frame.f_locals.get('self')
        if any(obj is n for n in nodes):
            found = obj
        tb = tb.tb_next
    return found or nodes[0]


def _end_publications(nodes: Sequence[RunNode], timeout: float,
                      interrupted: bool = False) -> None:
    """Before the nodes go: their last samples acknowledged (the recorder has them), and
    a ``published {...}`` line per node (its stack publications, for the launcher)."""
    import json
    deadline = time.monotonic() + timeout
    for n in nodes:
        acked = n.flush_publishers(max(0.0, deadline - time.monotonic()), interrupted)
        if acked:
            note = ''
        elif interrupted:
            note = f' (interrupted: acknowledgements awaited {timeout:g} s only)'
        else:
            note = ' (not all acknowledged)'
        try:
            n.get_logger().info(f'published {json.dumps(n.publish_counts, sort_keys=True)}'
                                + note)
            if n.rejected:
                n.get_logger().warning(f'rejected {json.dumps(n.rejected, sort_keys=True)}')
        except Exception:  # noqa: BLE001 - logging after shutdown
            pass


def run_main(prog: str, description: str, make_nodes, argv=None, add_arguments=None) -> int:
    """The shared ``main()``: -h/--help before rclpy.init, spin, clean shutdown.

    ``make_nodes()`` returns the nodes to spin (created after rclpy.init); with
    ``add_arguments(parser)`` (options of the program's own, before --ros-args) it is
    called as ``make_nodes(args)``. A ConfigError (a user mistake) is reported in one line
    without a traceback.
    """
    import argparse
    import signal
    import sys

    import rclpy
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    from uam_control.kinematics import UnreachableTargetError

    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(
        prog=prog, description=description,
        epilog='ROS arguments follow --ros-args (e.g. --params-file config/uam.yaml '
               '-p use_sim_time:=true); see the module docstring for topics and parameters.')
    try:
        plain = remove_ros_args(argv)
    except RuntimeError as exc:  # rclpy's RCLInvalidROSArgsError: e.g. a malformed params file
        detail = (str(exc).strip().strip('"').splitlines() or [repr(exc)])[0]
        print(f'{prog}: invalid ROS arguments: {detail}', file=sys.stderr)
        return EXIT_ERROR
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args(plain[1:])

    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    saved = STOP.install()     # restored at the end (main() called from a Python program)
    nodes = []
    code = EXIT_ERROR
    try:
        nodes = make_nodes(args) if add_arguments is not None else make_nodes()
        code = spin_nodes(nodes)
        # recorded: up to 5 s for the recorder to acknowledge the last samples (a recorder
        # that fell behind under load still gets them; Fast DDS acknowledges at its next
        # heartbeat, so this often takes a second or two); else 1 s
        recorded = any(n.run.get('wait_for_recorder') for n in nodes)
        _end_publications(nodes, 5.0 if recorded else 1.0)
        # nodes that only relayed another's failure first: the last line names the culprit
        failed = sorted((n for n in nodes if n.exit_code not in (None, EXIT_OK)),
                        key=lambda n: n.exit_code != EXIT_ABORTED)
        for n in failed:
            print(f'{prog}: node {n.get_name()!r} failed (exit {n.exit_code}): {n.reason}',
                  file=sys.stderr)
    except (KeyboardInterrupt, ExternalShutdownException):
        # SIGINT is how the launcher ends a node that outlived the run: not a failure.
        # A second signal must not cut the clean shutdown short (the recorder's last
        # samples, the log line of what was published): STOP takes no further note.
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
        code = EXIT_OK
        for n in nodes:
            n.interrupted()
        _end_publications(nodes, INTERRUPTED_ACK_WAIT, interrupted=True)
    except (ConfigError, MessageError, UnreachableTargetError) as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        code = EXIT_ERROR
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        # a parameter rclpy itself declares (use_sim_time ...) given a wrong value: as plain
        # a user mistake as one of ours
        print(f'{prog}: invalid parameter: {exc}', file=sys.stderr)
        code = EXIT_ERROR
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
        STOP.restore(saved)
    return code
