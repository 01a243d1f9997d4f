"""The stack's interface, in one place: topic names and types, QoS, joint names and array
layouts, modes, status words, exit codes and the end-of-run record.

Every node, the recorder, the launcher, replay, the tests and the benchmarks import these
names from here; nothing repeats them. Standard library only (no rclpy, no numpy): the
launcher and the recorder's helpers import it at no cost. The QoS *profiles* the nodes
use are built from :data:`QOS` in :mod:`uam_control.ros.node`.

The protocol these names take part in (lockstep, readiness, recording, bad messages) is
described in :mod:`uam_control.ros.common`.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

# ----------------------------------------------------------------------------- topics

#: The environment variable Fast DDS reads its XML profiles from (a run's partition profile).
FASTDDS_PROFILES_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'

#: key -> (topic name, message type, QoS key of :data:`QOS`, publisher)
TOPIC_TABLE = {
    'clock': ('/clock', 'rosgraph_msgs/msg/Clock', 'stream', 'plant'),
    'joint_states': ('/joint_states', 'sensor_msgs/msg/JointState', 'stream', 'plant'),
    'motor_states': ('/motor_states', 'sensor_msgs/msg/JointState', 'stream', 'plant'),
    'contact_wrench': ('/contact_wrench', 'geometry_msgs/msg/WrenchStamped', 'stream', 'plant'),
    'ee_accel': ('/ee_accel', 'geometry_msgs/msg/AccelStamped', 'stream', 'plant'),
    'disturbance': ('/disturbance', 'geometry_msgs/msg/WrenchStamped', 'stream', 'plant'),
    'base_accel': ('/base_accel', 'geometry_msgs/msg/AccelStamped', 'stream', 'plant'),
    # the plant's true joint states and contact force, published when its sensors are not
    # exact (config sensing): what the metrics are computed on
    'true_joint_states': ('/ground_truth/joint_states', 'sensor_msgs/msg/JointState', 'stream',
                          'plant'),
    'true_motor_states': ('/ground_truth/motor_states', 'sensor_msgs/msg/JointState', 'stream',
                          'plant'),
    'true_contact_wrench': ('/ground_truth/contact_wrench', 'geometry_msgs/msg/WrenchStamped',
                            'stream', 'plant'),
    # the vehicle's state as a real vehicle reports it (engine uam only: the coupled aircraft)
    'odometry': ('/odometry', 'nav_msgs/msg/Odometry', 'stream', 'plant'),
    'imu': ('/imu', 'sensor_msgs/msg/Imu', 'stream', 'plant'),
    'plant_status': ('/plant_status', 'std_msgs/msg/Float64MultiArray', 'plant_status', 'plant'),
    'reference': ('/reference', 'trajectory_msgs/msg/JointTrajectory', 'stream', 'planner'),
    'plan': ('/plan', 'trajectory_msgs/msg/JointTrajectory', 'latched', 'planner'),
    'disturbance_estimate': ('/disturbance_estimate', 'geometry_msgs/msg/WrenchStamped', 'stream',
                             'observer'),
    'effort_command': ('/effort_command', 'sensor_msgs/msg/JointState', 'stream', 'controller'),
    'controller_state': ('/controller_state', 'std_msgs/msg/Float64MultiArray', 'stream',
                         'controller'),
    'run_status': ('/run_status', 'std_msgs/msg/String', 'status', 'any node'),
}

#: key -> topic name
TOPICS = {k: v[0] for k, v in TOPIC_TABLE.items()}
#: key -> message type (``pkg/msg/Type``)
TOPIC_TYPES = {k: v[1] for k, v in TOPIC_TABLE.items()}
#: Every topic name of the stack.
STACK_TOPIC_NAMES = frozenset(TOPICS.values())
#: topic name -> the one node of a run that publishes it (every topic but /run_status). A
#: node takes these topics from that publisher only: a second one matched during a run is a
#: conflict (see :mod:`uam_control.ros.common`, "Loop integrity").
TOPIC_PUBLISHER = {v[0]: v[3] for v in TOPIC_TABLE.values() if v[3] != 'any node'}


#: The stack's per-tick topics (QoS ``stream``): in a composed run, those the hosted nodes
#: hand each other in-process, which the recorder takes from the tick bundle
#: (:mod:`uam_control.ros.bundle`) with ``bundle:=true``.
STREAM_TOPIC_NAMES = frozenset(v[0] for v in TOPIC_TABLE.values() if v[2] == 'stream')


def stack_topics() -> list[str]:
    """``/name:pkg/msg/Type`` of every topic of the stack (the recorder's default list)."""
    return [f'{TOPICS[k]}:{t}' for k, t in TOPIC_TYPES.items()]


# ----------------------------------------------------------------------------- QoS


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data: reliable, keep_last ``depth``, transient_local or volatile."""
    depth: int
    transient_local: bool = False
    reliable: bool = True


#: STREAM: every sample in lockstep (at most two ticks are in flight); LATEST: the loop
#: topics in real time, the newest sample only (a backlog of depth 10 at 1 kHz is 10 ms of
#: stale data); LATCHED: a late subscriber still gets the plan; STATUS: a node that joins
#: late still learns that the run ended; PLANT_STATUS: two statuses go out back to back at
#: the end, and 100 of them (10 s at the default rate) cover a recorder that fell behind.
#: These depths are the subscriptions'; volatile publishers keep
#: :data:`PUBLISHER_DEPTH` samples (a reader that fell behind is repaired from them).
QOS = {
    'stream': QosSpec(10),
    'latest': QosSpec(1),
    'latched': QosSpec(1, transient_local=True),
    'status': QosSpec(5, transient_local=True),
    'plant_status': QosSpec(100, transient_local=True),
    #: what outside listeners (monitors, ``ros2 topic hz``) should ask for: best effort,
    #: newest only, so a slow listener loses samples instead of holding back the loop
    'monitor': QosSpec(1, reliable=False),
}
#: History depth of every volatile publisher of a RunNode: 5 s at 1 kHz, for a reader that
#: fell behind to be repaired from (docs/decisions.md section 23, the recorder's losses).
PUBLISHER_DEPTH = 5000

# ----------------------------------------------------------------------------- layouts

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

#: A stamp more ticks than this ahead of the last tick a node computed is rejected
#: (``stamp_future``): 1 s at 1 kHz; a healthy run is never more than a tick ahead.
MAX_AHEAD = 1000

MESSAGE_ERROR_KINDS = ('non_finite', 'wrong_length', 'not_numbers', 'names', 'layout',
                       'stamp_off_grid', 'stamp_stale', 'stamp_future', 'invalid', 'conflict', 'frame')

# ----------------------------------------------------------------------------- isolation

#: Prefix of the DDS partition of a run's stack topics (``uam-case``: one per run).
PARTITION_PREFIX = 'uam_run_'


def run_partition(run_id: str) -> str:
    """The DDS partition of the run ``run_id`` (a random hex token of ``uam-case``)."""
    if not run_id or not all(c in '0123456789abcdef' for c in run_id):
        raise ValueError(f'run id {run_id!r}: must be lower-case hex digits')
    return PARTITION_PREFIX + run_id


# ----------------------------------------------------------------------------- ros2_control

#: the ``interface`` parameter of the plant, the observer and the controller: the stack's
#: own topics (``native``) or the ros2_control conventions (:mod:`uam_control.ros.ros2_control`)
INTERFACES = ('native', 'ros2_control')

#: parameters of the ros2_control interface: name -> (default, nodes that declare it,
#: description). One place for the defaults: the nodes, the launcher and docs/parameters.md
#: take them from here.
ROS2_CONTROL_PARAMETERS = {
    'joints': (list(JOINT_NAMES), ('plant', 'observer', 'controller'),
               "the robot's names of the arm's joints 1, 2, 3 (shoulder to wrist), in that "
               'order; matched by name in the joint states (other joints there are ignored)'),
    'command_joints': ('', ('plant', 'controller'),
                       'joint order of the command array: the effort controller\'s `joints`; '
                       'a permutation of `joints`; empty: `joints`'),
    'motor_joints': (list(MOTOR_NAMES), ('plant',),
                     'names of the motor-side joints (theta, thetadot of motors 1, 2, 3) the '
                     'plant adds to its joint states'),
    'joint_states_topic': ('/joint_states', ('plant', 'observer', 'controller'),
                           'sensor_msgs/JointState of every joint (joint_state_broadcaster)'),
    'wrench_topic': ('/force_torque_sensor_broadcaster/wrench', ('plant', 'controller'),
                     'geometry_msgs/WrenchStamped of the wrist force sensor '
                     '(force_torque_sensor_broadcaster publishes `/<its name>/wrench`)'),
    'wrench_frame': (BODY_FRAME, ('controller',),
                     'header.frame_id the wrench must carry (the broadcaster\'s `frame_id`): '
                     'the force of the gripper on the target in the body frame, x forward, '
                     'z down, in force.x and force.z; another frame is rejected; empty: any'),
    'command_topic': ('/effort_controller/commands', ('plant', 'controller'),
                      'std_msgs/Float64MultiArray of the motor torques (N m) in '
                      '`command_joints` order (effort_controllers/JointGroupEffortController '
                      'takes `/<its name>/commands`)'),
}



def interface_parameters_markdown() -> str:
    """The section of docs/parameters.md on the topic interface (node parameters, not Config)."""
    rows = ['## The topic interface', '',
            'ROS parameters of the plant, the observer and the controller, not of the Config '
            '(`uam_control/ros/ros2_control.py`; defaults in `uam_control/ros/interface.py`). '
            '`interface` selects the topics; the others apply to `ros2_control` only, which '
            'runs in real time only (docs/decisions.md section 24).', '',
            '| parameter | default | nodes | meaning |', '|---|---|---|---|',
            f"| `interface` | `native` | plant, observer, controller | {' or '.join(INTERFACES)}: "
            "the stack's own topics, or the ros2_control conventions (`/joint_states` by name, "
            'the force sensor broadcaster\'s wrench, Float64MultiArray effort commands) |']
    for name, (default, nodes, desc) in ROS2_CONTROL_PARAMETERS.items():
        value = '[' + ', '.join(default) + ']' if isinstance(default, list) else (default or "''")
        rows.append(f"| `{name}` | `{value}` | {', '.join(nodes)} | {desc} |")
    return '\n'.join(rows) + '\n'


# ----------------------------------------------------------------------------- status, exits

#: exit codes shared by every node, the recorder and the launcher
EXIT_OK = 0
EXIT_ERROR = 1        # an error in this node (bad configuration, bad message, exception)
EXIT_TIMEOUT = 3      # lockstep timeout: a peer is missing
EXIT_ABORTED = 4      # another node reported a failure on /run_status
EXIT_CONFLICT = 5     # a publisher that is not the run's own on a loop topic (lockstep)
#: uam-analyze, uam-replay: a recording that fails its checks (a chunk, the summary, the
#: session record: damaged, not cut short), not accepted with --accept-partial
EXIT_DAMAGED = 6

#: words on /run_status: ``ready <node>``, ``done``, ``failed <node>: <reason>``,
#: ``conflict <node>: <what>`` (real time: a conflict the run goes on with, see common.py)
STATUS_DONE = 'done'
STATUS_FAILED = 'failed'
STATUS_READY = 'ready'
STATUS_CONFLICT = 'conflict'
#: what follows ``failed <node>: `` when that node was interrupted by a signal while the run
#: was on (uam_control.ros.node.RunNode.interrupted): its peers end as interrupted, exit 0
INTERRUPTED_MID_RUN = 'interrupted by '

#: how a node ended, in its end record
ENDED = {EXIT_OK: 'completed', EXIT_ERROR: 'error', EXIT_TIMEOUT: 'timeout',
         EXIT_ABORTED: 'aborted', EXIT_CONFLICT: 'conflict'}

# ----------------------------------------------------------------------------- end record

#: The parameter naming the file a node process writes its end record to.
END_RECORD_PARAMETER = 'end_record'
END_RECORD_VERSION = 1


def write_end_record(path: str | os.PathLike, record: Mapping[str, Any]) -> None:
    """Write a process's end record (JSON) atomically: a reader never sees half a file.

    ``record``: ``{'version', 'process', 'exit_code', 'nodes': [{'node', 'exit_code',
    'ended', 'reason', 'published': {topic: n}, 'rejected': {'topic kind': n},
    'acknowledged': bool}], 'scheduling': {...}}`` (see :func:`uam_control.ros.spin.end_record`;
    ``scheduling``: the real-time scheduling in force, :func:`uam_control.realtime.in_force`;
    ``gc``: ``{'frozen': objects, 'freeze_s': s, 'collections': [per generation]}``,
    ``spin.gc_record``).
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + '.part')
    tmp.write_text(json.dumps(dict(record), sort_keys=True, default=str) + '\n')
    os.replace(tmp, p)


def read_end_record(path: str | os.PathLike) -> dict | None:
    """The end record at ``path``, or None when there is none (a process killed, or one
    that never got that far) or it is not one."""
    try:
        rec = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or not isinstance(rec.get('nodes'), list):
        return None
    return rec


def end_process(code: int) -> None:
    """End the process with ``code`` now that its run is over: the rclpy context destroyed
    (the DDS participant deleted: its peers hear of it at once, its shared memory is
    freed), stdout and stderr flushed, then ``os._exit``.

    What this skips is the interpreter's own finalization, with nothing left for it to do:
    it tears down the compiled kernels' LLVM objects, 0.3-0.7 s of a node's exit on a quiet
    machine and over a second under load, on the path of every run's end. Only where the
    process is the program (not when ``main(argv)`` is called from Python), and only after
    a normal return (an exception still prints its traceback the usual way).
    """
    import os
    import sys

    import rclpy

    from uam_control.ros.teardown import TEARDOWN_LIMIT, exit_after
    with exit_after(TEARDOWN_LIMIT, code):   # (the DDS teardown can hang: see there)
        try:
            rclpy.get_default_context().destroy()
        except Exception:  # noqa: BLE001 - the context is gone already
            pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)
