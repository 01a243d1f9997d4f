"""Fixed-layout readers of the per-tick messages a session records (ROS-free).

``uam-analyze`` reads every message of a recording: 10 to 16 per tick, 18 million in a
30-minute real-time session. The general decoder (mcap_ros2's, which walks the parsed
message definition field by field in Python) takes about 100 us a message, and a 30-minute
session took 20 minutes to analyse. The messages the analysis reads are six standard types
whose CDR layout is fixed, so each is read here with a few ``struct`` calls, in the
fields the analysis takes and no more.

They give the same values as the general decoder, float for float: the same offsets,
the same alignment (XCDR1, relative to the end of the 4-byte encapsulation header, each
primitive aligned to its size, an empty sequence's elements not aligned), the same string
rule (a length of 0 or 1 is the empty string). Only little-endian plain CDR (encapsulation
0x0001, what every ROS 2 middleware writes on x86 and ARM) is read here: anything else
returns ``None`` and the caller decodes it the general way. A message that does not fit
its layout (a sequence running past the end) raises ``ValueError`` or ``struct.error``;
:class:`Readers` then hands it to the general decoder, whose error is the one reported.

:class:`Readers` picks the reader by schema name and checks it against the general decoder
on the first message of each channel: a channel whose first message reads differently
(a type of the same name with another definition) is read the general way from then on.
"""
from __future__ import annotations

import struct
from typing import Any, Callable

import numpy as np

__all__ = ['READERS', 'Readers', 'joint_state', 'wrench_force_xz', 'accel_linear_xz',
           'odometry_pose', 'float64_multi_array', 'stamp_ns']

_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_D3 = struct.Struct('<3d')
_D7 = struct.Struct('<7d')
_DOUBLES: dict[int, struct.Struct] = {}


def _plain_le(data: bytes) -> bool:
    return len(data) >= 4 and data[0] == 0 and data[1] == 1


def _align(o: int, size: int) -> int:
    return o + (-(o - 4)) % size


def _u32(data: bytes, o: int) -> tuple[int, int]:
    o = _align(o, 4)
    return _U32.unpack_from(data, o)[0], o + 4


def _string(data: bytes, o: int) -> tuple[str, int]:
    n, o = _u32(data, o)
    if o + n > len(data):
        raise ValueError(f'a string of {n} bytes runs past the message ({len(data)} bytes)')
    return (data[o:o + n - 1].decode('utf-8') if n > 1 else ''), o + n


def _strings(data: bytes, o: int) -> tuple[list[str], int]:
    n, o = _u32(data, o)
    if 4 * n > len(data) - o:
        raise ValueError(f'a sequence of {n} strings runs past the message')
    out = []
    for _ in range(n):
        s, o = _string(data, o)
        out.append(s)
    return out, o


def _doubles(data: bytes, o: int) -> tuple[tuple[float, ...], int]:
    n, o = _u32(data, o)
    if n == 0:
        return (), o
    o = _align(o, 8)
    if o + 8 * n > len(data):
        raise ValueError(f'a sequence of {n} float64 runs past the message ({len(data)} bytes)')
    s = _DOUBLES.get(n)
    if s is None:
        s = _DOUBLES[n] = struct.Struct(f'<{n}d')
    return s.unpack_from(data, o), o + 8 * n


def _after_header(data: bytes) -> int:
    """std_msgs/Header: stamp (int32 sec, uint32 nanosec) at 4, then frame_id."""
    return _string(data, 12)[1]


def stamp_ns(data: bytes) -> int:
    """builtin_interfaces/Time, a message's first field (a Header's stamp, a Clock), in ns."""
    endian = '<' if data[1] & 1 else '>'
    sec, nsec = struct.unpack_from(endian + 'iI', data, 4)
    return sec * 1_000_000_000 + nsec


def joint_state(data: bytes):
    """sensor_msgs/JointState: (name, position, velocity, effort)."""
    if not _plain_le(data):
        return None
    name, o = _strings(data, _after_header(data))
    position, o = _doubles(data, o)
    velocity, o = _doubles(data, o)
    effort, o = _doubles(data, o)
    return name, position, velocity, effort


def _vector3(data: bytes) -> tuple[float, float, float]:
    """The first Vector3 after the header (WrenchStamped's force, AccelStamped's linear)."""
    o = _align(_after_header(data), 8)
    if o + 24 > len(data):
        raise ValueError(f'the message ends at {len(data)} bytes, within its first vector')
    return _D3.unpack_from(data, o)


def wrench_force_xz(data: bytes):
    """geometry_msgs/WrenchStamped: (force.x, force.z)."""
    if not _plain_le(data):
        return None
    x, _, z = _vector3(data)
    return x, z


def accel_linear_xz(data: bytes):
    """geometry_msgs/AccelStamped: (linear.x, linear.z)."""
    if not _plain_le(data):
        return None
    x, _, z = _vector3(data)
    return x, z


def odometry_pose(data: bytes):
    """nav_msgs/Odometry: (position x, y, z, orientation w, x, y, z) of pose.pose."""
    if not _plain_le(data):
        return None
    _, o = _string(data, _after_header(data))          # child_frame_id
    o = _align(o, 8)
    if o + 56 > len(data):
        raise ValueError(f'the message ends at {len(data)} bytes, within its pose')
    px, py, pz, ox, oy, oz, ow = _D7.unpack_from(data, o)
    return px, py, pz, ow, ox, oy, oz


def float64_multi_array(data: bytes):
    """std_msgs/Float64MultiArray: (the dimensions' labels, data as a float array)."""
    if not _plain_le(data):
        return None
    n, o = _u32(data, 4)
    if 12 * n > len(data) - o:
        raise ValueError(f'a layout of {n} dimensions runs past the message')
    labels = []
    for _ in range(n):
        label, o = _string(data, o)
        labels.append(label)
        o = _align(o, 4) + 8                            # size, stride
    o = _align(o, 4) + 4                                # data_offset
    count, o = _u32(data, o)
    if count == 0:
        return labels, np.empty(0)
    o = _align(o, 8)
    if o + 8 * count > len(data):
        raise ValueError(f'a sequence of {count} float64 runs past the message ({len(data)} bytes)')
    return labels, np.frombuffer(data, '<f8', count, o).astype(float)


#: schema name -> its reader
READERS: dict[str, Callable[[bytes], Any]] = {
    'sensor_msgs/msg/JointState': joint_state,
    'geometry_msgs/msg/WrenchStamped': wrench_force_xz,
    'geometry_msgs/msg/AccelStamped': accel_linear_xz,
    'nav_msgs/msg/Odometry': odometry_pose,
    'std_msgs/msg/Float64MultiArray': float64_multi_array,
}


def _from_message(name: str, msg) -> Any:
    """What the reader of ``name`` gives, taken from a message the general decoder made."""
    if name == 'sensor_msgs/msg/JointState':
        return (list(getattr(msg, 'name', ())), tuple(msg.position), tuple(msg.velocity), tuple(msg.effort))
    if name == 'geometry_msgs/msg/WrenchStamped':
        return msg.wrench.force.x, msg.wrench.force.z
    if name == 'geometry_msgs/msg/AccelStamped':
        return msg.accel.linear.x, msg.accel.linear.z
    if name == 'nav_msgs/msg/Odometry':
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        return p.x, p.y, p.z, q.w, q.x, q.y, q.z
    if name == 'std_msgs/msg/Float64MultiArray':
        return [d.label for d in msg.layout.dim], np.asarray(msg.data, dtype=float)
    raise ValueError(f'a {name} where the analysis reads one of {", ".join(READERS)}')


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


class Readers:
    """The fields of a recorded message, by its channel: the fixed-layout reader where one
    fits, checked on each channel's first message against ``general(channel, schema, data)``
    (the decoded message), the general decoder otherwise."""

    def __init__(self, general: Callable[[Any, Any, bytes], Any]):
        self.general = general
        #: channel id -> its reader, or None (read the general way)
        self.fast: dict[int, Callable[[bytes], Any] | None] = {}

    def __call__(self, channel, schema, data: bytes):
        fast = self.fast.get(channel.id, ...)
        if fast is ...:
            fast = self._check(channel, schema, data)
        if fast is not None:
            try:
                got = fast(data)
            except (ValueError, struct.error):
                got = None          # the general decoder says what is wrong with it
            if got is not None:
                return got
        msg = self.general(channel, schema, data)    # (first: it says why it cannot)
        return _from_message(schema.name, msg)

    def _check(self, channel, schema, data: bytes):
        fast = READERS.get(schema.name) if schema is not None else None
        if fast is not None and channel.message_encoding == 'cdr':
            try:
                agree = _same(fast(data), _from_message(schema.name,
                                                        self.general(channel, schema, data)))
            except Exception:       # noqa: BLE001 - either fails: read it the general way
                agree = False
            if not agree:
                fast = None
        else:
            fast = None
        self.fast[channel.id] = fast
        return fast
