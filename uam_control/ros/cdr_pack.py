"""The serialized bytes of the per-tick messages, packed from their numbers.

Why: where no subscriber in the process takes the message object (every subscriber is a
DDS reader: the recorder, the nodes of a separate run), a node can hand rclpy the message's
serialized bytes (``Publisher.publish(bytes)``, rclpy's raw publish) instead of a message
object. Building a message object field by field (each assignment type-checked by the
generated Python class) and rclpy's conversion of it to C before its serialization took
about 3 times as long as the DDS write itself (measured: 28-60 us per publication with the
object, 10-25 us with the bytes, for one reader in another process); a ``struct`` pack of
the same numbers takes a few microseconds. A run publishes a dozen messages a tick.

The bytes are those rclpy itself gives (``rclpy.serialization.serialize_message``) for the
message the builders of :mod:`uam_control.ros.messages` make from the same numbers, but for
the alignment pads, which are zero here and whatever the serializer's buffer held in rclpy's
(no reader looks at them):
test/test_cdr_pack.py checks that, byte for byte, for every packer here. (The readers of
the same layouts, which uam-analyze uses, are :mod:`uam_control.cdr`.) The format is ROS 2's
default (XCDR version 1, little endian): a 4-byte encapsulation header (0x00 0x01: plain CDR,
little endian; then two option bytes), then the fields in declaration order, each primitive
aligned to its size from the start of the data after the header; a string is its uint32
length (the terminating NUL counted), its bytes and the NUL; a sequence is its uint32 count
and its elements.

Each encoder is made once per fixed part (frame ids, joint names, labels: what does not
change from tick to tick) and then packs only numbers. The numbers are checked as the
message builders check them (finite, the right count: :class:`~uam_control.ros.messages.
MessageError` otherwise), so a raw publication refuses what an object publication refuses.
"""
from __future__ import annotations

import struct
from typing import Sequence

from uam_control.ros.interface import BODY_FRAME, REFERENCE_NAMES
from uam_control.ros.messages import (VEHICLE_FRAME, WORLD_FRAME, _checked, labelled_numbers,
                                      reference_numbers, vehicle_numbers)

#: the encapsulation header of little-endian plain CDR (XCDR1), options 0
ENCAPSULATION = b'\x00\x01\x00\x00'

_SIZES = {'i': 4, 'I': 4, 'd': 8}


class Layout:
    """A ``struct`` format of little-endian CDR, built field by field: each primitive aligned
    to its size from the start of the data (the pads are ``x`` in the format); strings are
    given once and become constants of the format. :meth:`struct` and :meth:`args` then give
    the packer and the argument list, numbers marked by :data:`SLOT`."""

    SLOT = object()

    def __init__(self):
        self._fmt = ['<']
        self._pos = 0
        self._args: list = []
        #: (start, end) of each pad, from the start of the data
        self.pads: list[tuple[int, int]] = []

    def _align(self, n: int) -> None:
        pad = -self._pos % n
        if pad:
            self._fmt.append(f'{pad}x')
            self.pads.append((self._pos, self._pos + pad))
            self._pos += pad

    def prim(self, code: str, value=SLOT, count: int = 1) -> 'Layout':
        """``count`` primitives of ``code`` (i int32, I uint32, d float64), numbers to pack
        (``value`` SLOT) or a constant."""
        size = _SIZES[code]
        self._align(size)
        self._fmt.append(f'{count}{code}' if count > 1 else code)
        self._pos += size * count
        self._args.extend([value] * count)
        return self

    def string(self, text: str) -> 'Layout':
        data = text.encode() + b'\0'
        self.prim('I', len(data))
        self._fmt.append(f'{len(data)}s')
        self._pos += len(data)
        self._args.append(data)
        return self

    def doubles(self, n: int) -> 'Layout':
        """A float64[] sequence of ``n`` numbers."""
        self.prim('I', n)
        if n:
            self.prim('d', count=n)
        return self

    def header(self, frame: str) -> 'Layout':
        """std_msgs/Header: the stamp (int32 sec, uint32 nanosec) to pack, the frame id."""
        return self.prim('i').prim('I').string(frame)

    def struct(self) -> struct.Struct:
        return struct.Struct(''.join(self._fmt))

    def args(self) -> list:
        return list(self._args)


class Packer:
    """Packs the numbers of one message of a fixed layout: ``pack(values)`` with ``values``
    the numbers in the layout's order, giving the serialized message."""

    def __init__(self, layout: Layout):
        self._struct = layout.struct()
        #: (start, end) of each pad in the serialized message: zero here; rclpy's
        #: serialization leaves whatever its buffer held there
        self.pads = [(a + len(ENCAPSULATION), b + len(ENCAPSULATION)) for a, b in layout.pads]
        args = layout.args()
        self._slots = [i for i, a in enumerate(args) if a is Layout.SLOT]
        self.size = len(self._slots)
        self._args = args
        # the numbers are one run of slots in most layouts: one slice assignment
        first = self._slots[0] if self._slots else 0
        self._run = (first, first + self.size) \
            if self._slots == list(range(first, first + self.size)) else None

    def pack(self, values: Sequence[float]) -> bytes:
        if len(values) != self.size:
            raise ValueError(f'{len(values)} numbers for a layout of {self.size}')
        args = self._args.copy()
        if self._run is not None:
            args[self._run[0]:self._run[1]] = values
        else:
            for i, v in zip(self._slots, values, strict=True):
                args[i] = v
        return ENCAPSULATION + self._struct.pack(*args)


# ----------------------------------------------------------------------- the messages

class _StampedXzCdr:
    """A Header and two Vector3 (WrenchStamped: force, torque; AccelStamped: linear,
    angular) with the first one's x and z given, the rest zero, as the builders make them."""

    WHAT = ''

    def __init__(self, frame: str = BODY_FRAME):
        self._packer = Packer(Layout().header(frame).prim('d', count=6))
        self.pads = self._packer.pads

    def pack(self, stamp, xz) -> bytes:
        x, z = _checked(xz, 2, self.WHAT)
        return self._packer.pack((stamp.sec, stamp.nanosec, x, 0.0, z, 0.0, 0.0, 0.0))


class WrenchCdr(_StampedXzCdr):
    """geometry_msgs/WrenchStamped as :func:`~uam_control.ros.messages.wrench_msg` makes it."""
    WHAT = 'WrenchStamped force [x, z]'


class AccelCdr(_StampedXzCdr):
    """geometry_msgs/AccelStamped as :func:`~uam_control.ros.messages.accel_msg` makes it."""
    WHAT = 'AccelStamped linear [x, z]'


class ClockCdr:
    """rosgraph_msgs/Clock."""

    def __init__(self):
        self._packer = Packer(Layout().prim('i').prim('I'))
        self.pads = self._packer.pads

    def pack(self, stamp) -> bytes:
        return self._packer.pack((stamp.sec, stamp.nanosec))


class JointStateCdr:
    """sensor_msgs/JointState as :func:`~uam_control.ros.messages.joint_state_msg` makes it
    for these ``names`` (frame id empty) with the fields ``fields`` of position, velocity,
    effort given (the others empty)."""

    FIELDS = ('position', 'velocity', 'effort')

    def __init__(self, names: Sequence[str], fields: Sequence[str] = FIELDS):
        unknown = set(fields) - set(self.FIELDS)
        if unknown:
            raise ValueError(f'JointState has no field {sorted(unknown)}')
        self.names = tuple(names)
        self.fields = tuple(f for f in self.FIELDS if f in fields)
        n = len(self.names)
        layout = Layout().header('').prim('I', n)
        for name in self.names:
            layout.string(name)
        for f in self.FIELDS:
            layout.doubles(n if f in self.fields else 0)
        self._packer = Packer(layout)
        self.pads = self._packer.pads
        self._what = tuple(f'JointState.{f}' for f in self.fields)

    def pack(self, stamp, *values) -> bytes:
        """``values``: one sequence of ``len(names)`` numbers per field, in the order
        position, velocity, effort (those of ``fields``)."""
        if len(values) != len(self.fields):
            raise ValueError(f'{len(values)} fields given for {self.fields}')
        n = len(self.names)
        out = [stamp.sec, stamp.nanosec]
        for v, what in zip(values, self._what):
            out += _checked(v, n, what)
        return self._packer.pack(out)


class VehicleCdr:
    """(nav_msgs/Odometry, sensor_msgs/Imu) as :func:`~uam_control.ros.messages.vehicle_msgs`
    makes them: the covariances zero."""

    def __init__(self):
        odo = Layout().header(WORLD_FRAME).string(VEHICLE_FRAME)
        odo.prim('d', count=7).prim('d', 0.0, 36)        # pose, its covariance
        odo.prim('d', count=6).prim('d', 0.0, 36)        # twist, its covariance
        imu = Layout().header(VEHICLE_FRAME)
        imu.prim('d', count=4).prim('d', 0.0, 9)         # orientation, covariance
        imu.prim('d', count=3).prim('d', 0.0, 9)         # angular velocity, covariance
        imu.prim('d', count=3).prim('d', 0.0, 9)         # linear acceleration, covariance
        self._odo, self._imu = Packer(odo), Packer(imu)
        self.pads = (self._odo.pads, self._imu.pads)

    def pack(self, stamp, odo, gyro_b, specific_force_b) -> tuple[bytes, bytes]:
        p, (qw, qx, qy, qz), vb, w, g, f = vehicle_numbers(odo, gyro_b, specific_force_b)
        sec, nsec = stamp.sec, stamp.nanosec
        q = [qx, qy, qz, qw]         # (geometry_msgs/Quaternion: x, y, z, w)
        return (self._odo.pack([sec, nsec, *p, *q, *vb, *w]),
                self._imu.pack([sec, nsec, *q, *g, *f]))


class LabelledCdr:
    """std_msgs/Float64MultiArray as :func:`~uam_control.ros.messages.labelled_msg` makes it
    for ``row_label`` and ``fields`` (name, size) pairs."""

    def __init__(self, row_label: str, fields: Sequence[tuple[str, int]]):
        from uam_control.ros.messages import column_labels
        self.row_label = row_label
        self.fields = tuple((name, int(n)) for name, n in fields)
        total = sum(n for _, n in self.fields)
        layout = Layout().prim('I', 2)
        layout.string(row_label).prim('I', 1).prim('I', total)
        layout.string(column_labels(self.fields)).prim('I', total).prim('I', total)
        layout.prim('I', 0)                              # data_offset
        layout.doubles(total)
        self._packer = Packer(layout)
        self.pads = self._packer.pads

    def pack(self, values) -> bytes:
        return self._packer.pack(labelled_numbers(self.row_label, self.fields, values))


class ReferenceCdr:
    """trajectory_msgs/JointTrajectory as :func:`~uam_control.ros.messages.reference_msg`
    makes it: one point over REFERENCE_NAMES (q_d, X_d; their rates; their accelerations; no
    effort), time_from_start 0."""

    def __init__(self):
        layout = Layout().header(BODY_FRAME).prim('I', len(REFERENCE_NAMES))
        for name in REFERENCE_NAMES:
            layout.string(name)
        n = len(REFERENCE_NAMES)
        layout.prim('I', 1)                              # one point
        layout.doubles(n).doubles(n).doubles(n).doubles(0)
        layout.prim('i', 0).prim('I', 0)                 # time_from_start
        self._packer = Packer(layout)
        self.pads = self._packer.pads

    def pack(self, stamp, row) -> bytes:
        p, v, a = reference_numbers(row)
        return self._packer.pack([stamp.sec, stamp.nanosec, *p, *v, *a])
