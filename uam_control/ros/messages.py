"""Messages <-> arrays, stamps and ticks, and :class:`MessageError` (a message that cannot
be used); see :mod:`uam_control.ros.common`, "Stamps and ticks" and "Bad messages".

Plain Python where it matters: a few microseconds per message count at 1 kHz.
"""
from __future__ import annotations

import array
import functools
import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import AccelStamped, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uam_control.config import ConfigError
from uam_control.ros.interface import (BODY_FRAME, MAX_AHEAD, MESSAGE_ERROR_KINDS,
                                       REFERENCE_NAMES)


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


#: Frames of the vehicle's messages: the world W (NED-like: x forward, y right, z down) and the
#: vehicle's body (FRD), as uam_sim.uam_engine defines them.
WORLD_FRAME, VEHICLE_FRAME = 'world', 'base_link'


def vehicle_numbers(odo, gyro_b, specific_force_b) -> tuple[list[float], ...]:
    """The numbers of :func:`vehicle_msgs`, checked: position, quaternion (w x y z), body
    velocity, body rate, gyro, specific force; a MessageError names the first bad one."""
    return (_checked(odo.position, 3, 'Odometry position'),
            _checked(odo.quaternion, 4, 'Odometry orientation (w x y z)'),
            _checked(odo.velocity, 3, 'Odometry velocity'),
            _checked(odo.rate, 3, 'Odometry body rate'),
            _checked(gyro_b, 3, 'Imu angular velocity'),
            _checked(specific_force_b, 3, 'Imu specific force'))


def vehicle_msgs(stamp: TimeMsg, odo, gyro_b, specific_force_b):
    """(nav_msgs/Odometry, sensor_msgs/Imu) of the vehicle: ``odo`` an
    :class:`uam_control.base_motion.Odometry` (the pose in W, the twist in the body frame: the
    child frame, as REP 105 has it), the IMU's rates and specific force in the body, its
    orientation the odometry's."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu
    p, (qw, qx, qy, qz), vb, w, g, f = vehicle_numbers(odo, gyro_b, specific_force_b)
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = VEHICLE_FRAME
    pos, ori = msg.pose.pose.position, msg.pose.pose.orientation
    pos.x, pos.y, pos.z = p
    ori.w, ori.x, ori.y, ori.z = qw, qx, qy, qz
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z = vb
    ang.x, ang.y, ang.z = w
    imu = Imu()
    imu.header.stamp = stamp
    imu.header.frame_id = VEHICLE_FRAME
    imu.orientation.w, imu.orientation.x, imu.orientation.y, imu.orientation.z = qw, qx, qy, qz
    imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = g
    imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = f
    return msg, imu


def odometry_arrays(msg, topic: str):
    """The :class:`uam_control.base_motion.Odometry` a nav_msgs/Odometry carries (the numbers
    :func:`vehicle_msgs` put in it, unchanged); MessageError on a non-finite value or a
    quaternion that is not of unit length (to 1e-6)."""
    from uam_control.base_motion import Odometry
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    q = _vec((o.w, o.x, o.y, o.z), 4, f'{topic}.pose.pose.orientation')
    if abs(float(np.dot(q, q)) - 1.0) > 1e-6:
        raise MessageError(f'{topic}: the orientation {q.tolist()} is not a unit quaternion')
    return Odometry(_vec((p.x, p.y, p.z), 3, f'{topic}.pose.pose.position'), q,
                    _vec((lin.x, lin.y, lin.z), 3, f'{topic}.twist.twist.linear'),
                    _vec((ang.x, ang.y, ang.z), 3, f'{topic}.twist.twist.angular'))


def accel_xz(msg: AccelStamped, topic: str) -> np.ndarray:
    a = msg.accel.linear
    return _vec((a.x, a.z), 2, f'{topic}.accel.linear [x, z]')


def _duration(t: float) -> DurationMsg:
    ns = int(round(t * 1e9))
    return DurationMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def reference_numbers(row: Mapping[str, Any]) -> tuple[list[float], list[float], list[float]]:
    """A plan sample's positions, velocities and accelerations over REFERENCE_NAMES (q, then
    X), checked; a MessageError names the first bad field."""
    return (_checked(row['q_d'], 3, 'q_d') + _checked(row['X_d'], 2, 'X_d'),
            _checked(row['qd_d'], 3, 'qd_d') + _checked(row['Xd_d'], 2, 'Xd_d'),
            _checked(row['qdd_d'], 3, 'qdd_d') + _checked(row['Xdd_d'], 2, 'Xdd_d'))


def reference_point(row: Mapping[str, Any], time_from_start: float = 0.0) -> JointTrajectoryPoint:
    """A JointTrajectoryPoint over REFERENCE_NAMES from one plan sample (q_d, X_d, ...)."""
    pt = JointTrajectoryPoint()
    positions, velocities, accelerations = reference_numbers(row)
    pt.positions = array.array('d', positions)
    pt.velocities = array.array('d', velocities)
    pt.accelerations = array.array('d', accelerations)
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


def plan_msg(grid) -> JointTrajectory:
    """/plan: one JointTrajectoryPoint per tick k of ``grid`` (a PlanSample with a leading
    time axis: ``CartesianPlan.sample_grid``), time_from_start = t_k, stamp 0."""
    msg = JointTrajectory()
    msg.header.frame_id = BODY_FRAME
    msg.joint_names = list(REFERENCE_NAMES)
    pos = np.hstack([grid.q_d, grid.X_d])
    vel = np.hstack([grid.qd_d, grid.Xd_d])
    acc = np.hstack([grid.qdd_d, grid.Xdd_d])
    for name, a in (('positions', pos), ('velocities', vel), ('accelerations', acc)):
        if a.ndim != 2 or a.shape[1] != 5 or not np.all(np.isfinite(a)):
            raise MessageError(f'plan {name}: expected finite (n, 5) values', 'non_finite')
    points = []
    for k, t in enumerate(np.asarray(grid.t, dtype=float).tolist()):
        pt = JointTrajectoryPoint()
        pt.positions = array.array('d', pos[k].tolist())
        pt.velocities = array.array('d', vel[k].tolist())
        pt.accelerations = array.array('d', acc[k].tolist())
        pt.time_from_start = _duration(t)
        points.append(pt)
    msg.points = points
    return msg


class PlanTable:
    """The latched /plan as arrays: the reference of tick k is point k (held at the last
    point beyond the plan). Built once from the message, checked like every message."""

    def __init__(self, msg: JointTrajectory, topic: str = '/plan'):
        if list(msg.joint_names) != list(REFERENCE_NAMES):
            raise MessageError(f'{topic}: joint_names {list(msg.joint_names)} != '
                               f'{list(REFERENCE_NAMES)}', 'names')
        if not msg.points:
            raise MessageError(f'{topic}: no points', 'wrong_length')
        rows = []
        for i, pt in enumerate(msg.points):
            rows.append((_checked(pt.positions, 5, f'{topic}.points[{i}].positions'),
                         _checked(pt.velocities, 5, f'{topic}.points[{i}].velocities'),
                         _checked(pt.accelerations, 5, f'{topic}.points[{i}].accelerations')))
        a = np.array(rows)            # (n, 3, 5): positions, velocities, accelerations
        self.n = a.shape[0]
        self.q_d, self.X_d = a[:, 0, :3].copy(), a[:, 0, 3:].copy()
        self.qd_d, self.Xd_d = a[:, 1, :3].copy(), a[:, 1, 3:].copy()
        self.qdd_d, self.Xdd_d = a[:, 2, :3].copy(), a[:, 2, 3:].copy()

    def row(self, k: int) -> dict[str, np.ndarray]:
        """The plan sample of tick k: X_d, Xd_d, Xdd_d (2,), q_d, qd_d, qdd_d (3,)."""
        k = min(k, self.n - 1)
        return {'X_d': self.X_d[k], 'Xd_d': self.Xd_d[k], 'Xdd_d': self.Xdd_d[k],
                'q_d': self.q_d[k], 'qd_d': self.qd_d[k], 'qdd_d': self.qdd_d[k]}


def labelled_numbers(row_label: str, fields: Sequence[tuple[str, int]],
                     values: Mapping[str, Any]) -> list[float]:
    """The data of :func:`labelled_msg`: each field's values in order (a scalar by itself),
    checked; a MessageError names the field."""
    data = []
    for name, n in fields:
        v = values[name]
        data.extend(_checked([v] if n == 1 and np.ndim(v) == 0 else v, n, f'{row_label}.{name}'))
    return data


def labelled_msg(row_label: str, fields: Sequence[tuple[str, int]],
                 values: Mapping[str, Any]) -> Float64MultiArray:
    """A 1 x n Float64MultiArray: dim[0] (size 1) is labelled ``row_label``, dim[1] lists the
    entries, comma-separated (``X_r.x,X_r.z,...``; scalars by name, vectors by component)."""
    data = labelled_numbers(row_label, fields, values)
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
