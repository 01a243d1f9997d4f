"""uam_control.cdr, the fixed-layout readers uam-analyze uses, against ROS's own serializer
(rclpy's, the bytes a node publishes) and the general decoder (mcap_ros2), bit for bit.

Every frame id length from 0 to 9 bytes moves what follows the header through each
alignment; empty sequences, NaN and negative zero are among the values; a message cut short
or a type of the same name with another definition is read the general way.
"""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.records import Channel, Schema
from mcap_ros2.decoder import DecoderFactory

from uam_control import cdr, mcap_io

pytestmark = [pytest.mark.unit, pytest.mark.filterwarnings('ignore::DeprecationWarning')]

serialize = pytest.importorskip('rclpy.serialization').serialize_message
from geometry_msgs.msg import AccelStamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension  # noqa: E402

anyfloat = st.floats(allow_nan=True, allow_infinity=True, width=64)
frame = st.text(alphabet='abz_/0', min_size=0, max_size=9)
SCHEMAS = {t: Schema(id=i + 1, name=t, encoding='ros2msg',
                     data=mcap_io.message_definition(t).encode())
           for i, t in enumerate(cdr.READERS)}
FACTORY = DecoderFactory()


def general(name, data):
    return cdr._from_message(name, FACTORY.decoder_for('cdr', SCHEMAS[name])(data))


def bits(v):
    """Values compared as their float64 bit patterns (NaN == NaN, -0.0 != 0.0)."""
    if isinstance(v, float):
        return struct.pack('<d', v)
    if isinstance(v, np.ndarray):
        return v.astype('<f8').tobytes()
    if isinstance(v, (list, tuple)):
        return tuple(bits(x) for x in v)
    return v


def check(name, data, expected):
    got = cdr.READERS[name](data)
    assert bits(got) == bits(expected)
    assert bits(got) == bits(general(name, data))


def header(msg, frame_id, sec=7, nanosec=5):
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


@settings(max_examples=150, deadline=None)
@given(frame=frame, names=st.lists(st.text(alphabet='jointmo_12', max_size=7), max_size=4),
       data=st.data())
def test_joint_state(frame, names, data):
    n = len(names)
    pos = data.draw(st.lists(anyfloat, min_size=n, max_size=n))
    vel = data.draw(st.sampled_from([[], pos[::-1]]))
    eff = data.draw(st.lists(anyfloat, max_size=5))
    m = header(JointState(), frame)
    m.name, m.position, m.velocity, m.effort = names, pos, vel, eff
    raw = serialize(m)
    check('sensor_msgs/msg/JointState', raw, (names, tuple(pos), tuple(vel), tuple(eff)))
    assert cdr.stamp_ns(raw) == 7_000_000_005


@settings(max_examples=80, deadline=None)
@given(frame=frame, v=st.lists(anyfloat, min_size=6, max_size=6))
def test_wrench_and_accel(frame, v):
    w = header(WrenchStamped(), frame)
    w.wrench.force.x, w.wrench.force.y, w.wrench.force.z = v[:3]
    w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z = v[3:]
    check('geometry_msgs/msg/WrenchStamped', serialize(w), (v[0], v[2]))
    a = header(AccelStamped(), frame)
    a.accel.linear.x, a.accel.linear.y, a.accel.linear.z = v[:3]
    a.accel.angular.x, a.accel.angular.y, a.accel.angular.z = v[3:]
    check('geometry_msgs/msg/AccelStamped', serialize(a), (v[0], v[2]))


@settings(max_examples=80, deadline=None)
@given(frame=frame, child=frame, v=st.lists(anyfloat, min_size=7, max_size=7))
def test_odometry(frame, child, v):
    m = header(Odometry(), frame)
    m.child_frame_id = child
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z, q.w, q.x, q.y, q.z = v
    m.pose.covariance = [float(i) for i in range(36)]
    m.twist.twist.linear.x = 3.0
    check('nav_msgs/msg/Odometry', serialize(m), tuple(v))


@settings(max_examples=80, deadline=None)
@given(labels=st.lists(st.text(alphabet='k,t.X_dzu', max_size=11), max_size=3),
       values=st.lists(anyfloat, max_size=9), offset=st.integers(0, 3))
def test_float64_multi_array(labels, values, offset):
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label=s, size=i, stride=2 * i) for i, s in enumerate(labels)]
    m.layout.data_offset = offset
    m.data = values
    check('std_msgs/msg/Float64MultiArray', serialize(m), (labels, np.array(values, dtype=float)))


def channel(cid, name):
    return Channel(id=cid, topic='/t', message_encoding='cdr', schema_id=SCHEMAS[name].id,
                   metadata={})


def decoder(channel, schema, data):
    return FACTORY.decoder_for(channel.message_encoding, schema)(data)


def test_readers_use_the_fixed_layout_once_checked_and_hand_damage_to_the_general_decoder():
    name = 'sensor_msgs/msg/JointState'
    calls = []

    def counting(ch, schema, data):
        calls.append(len(data))
        return decoder(ch, schema, data)

    r = cdr.Readers(counting)
    m = header(JointState(), 'base')
    m.name, m.position, m.velocity, m.effort = ['a', 'b'], [1.0, 2.0], [3.0, 4.0], [0.5]
    raw = serialize(m)
    ch = channel(1, name)
    assert bits(r(ch, SCHEMAS[name], raw)) == bits((['a', 'b'], (1.0, 2.0), (3.0, 4.0), (0.5,)))
    assert len(calls) == 1 and r.fast[1] is cdr.joint_state        # checked on the first
    m.position = [5.0, -0.0]
    assert bits(r(ch, SCHEMAS[name], serialize(m))[1]) == bits((5.0, -0.0))
    assert len(calls) == 1                                         # then read the fast way
    # cut short inside the effort sequence: the general decoder reads it and says why
    with pytest.raises(Exception) as fast_error:
        r(ch, SCHEMAS[name], raw[:-4])
    with pytest.raises(Exception) as general_error:
        decoder(ch, SCHEMAS[name], raw[:-4])
    assert type(fast_error.value) is type(general_error.value)
    assert len(calls) == 2


def test_a_type_of_the_same_name_with_another_layout_is_read_the_general_way():
    # a JointState whose definition has no names: the fixed layout would misread it
    other = Schema(id=9, name='sensor_msgs/msg/JointState', encoding='ros2msg',
                   data=b'float64[] position\nfloat64[] velocity\nfloat64[] effort\n')
    raw = bytes([0, 1, 0, 0]) + struct.pack('<I', 1) + bytes(4) + struct.pack('<d', 2.5) \
        + struct.pack('<I', 0) + struct.pack('<I', 0)
    r = cdr.Readers(decoder)
    ch = Channel(id=3, topic='/j', message_encoding='cdr', schema_id=9, metadata={})
    got = r(ch, other, raw)
    assert r.fast[3] is None
    assert got[1] == (2.5,) and got[2] == () and got[3] == ()


def test_big_endian_messages_are_read_the_general_way():
    m = header(WrenchStamped(), 'wrist')
    m.wrench.force.x, m.wrench.force.z = 1.5, -2.0
    le = serialize(m)
    assert cdr.wrench_force_xz(le) == (1.5, -2.0)
    # the same message in big-endian CDR (encapsulation 0x0000)
    be = bytearray(le)
    be[1] = 0
    be[4:12] = struct.pack('>iI', *struct.unpack_from('<iI', le, 4))
    n, = struct.unpack_from('<I', le, 12)
    be[12:16] = struct.pack('>I', n)
    o = 16 + n + (-(16 + n - 4)) % 8
    be[o:o + 48] = struct.pack('>6d', *struct.unpack_from('<6d', le, o))
    assert cdr.wrench_force_xz(bytes(be)) is None
    r = cdr.Readers(decoder)
    name = 'geometry_msgs/msg/WrenchStamped'
    assert r(channel(4, name), SCHEMAS[name], bytes(be)) == (1.5, -2.0)
    assert math.isclose(cdr.stamp_ns(bytes(be)), 7_000_000_005)
