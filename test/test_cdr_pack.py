"""The serialized bytes uam_control.ros.cdr_pack packs are rclpy's own serialization of the message
the builders of uam_control.ros.messages make from the same numbers, byte for byte; what a
builder refuses, the packer refuses; and a node's raw publications reach a DDS reader as the
messages they stand for."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from sensor_msgs.msg import JointState  # noqa: E402

from uam_control.ros import cdr_pack as cdr, messages  # noqa: E402

RNG = np.random.default_rng(20261225)


def same(got: bytes, want: bytes, pads, type_=None) -> bool:
    """``got`` is ``want`` but for the alignment pads, which are zero in ``got`` (rclpy's
    serializer leaves its buffer's bytes there). Without ``type_`` the lengths are equal.
    With it (a JointState), ``want`` may go on past ``got``: rclpy gives its buffer's length
    as its size estimate, which for empty sequences (and some strings) counts alignment it
    never writes, and no reader goes past the last field; ``got`` must then also read back,
    whole, as the message ``want`` reads as."""
    if type_ is not None and deserialize_message(got, type_) != deserialize_message(want, type_):
        return False
    g, w = np.frombuffer(got, np.uint8).copy(), np.frombuffer(want, np.uint8).copy()
    if w.size < g.size or (type_ is None and w.size != g.size):
        return False
    w = w[:g.size]
    for a, b in pads:
        if g[a:b].any():
            return False
        g[a:b] = w[a:b] = 0
    return bool(np.array_equal(g, w))


def _stamps(n):
    """Stamps over the whole range of the fields (int32 seconds, uint32 nanoseconds)."""
    out = [Time(sec=0, nanosec=0), Time(sec=2**31 - 1, nanosec=999_999_999),
           Time(sec=-2**31, nanosec=0)]
    out += [Time(sec=int(RNG.integers(-2**31, 2**31)), nanosec=int(RNG.integers(0, 10**9)))
            for _ in range(n)]
    return out


def _numbers(n):
    """Numbers of every magnitude, signed zeros and subnormals among them."""
    v = RNG.standard_normal(n) * 10.0 ** RNG.integers(-300, 300, n)
    v[RNG.random(n) < 0.1] = -0.0
    v[RNG.random(n) < 0.05] = 5e-324
    return v


@pytest.mark.parametrize('frame', ['arm_base', '', 'world', 'ü/frame_é'])
def test_wrench_and_accel_bytes_are_rclpys(frame):
    w, a = cdr.WrenchCdr(frame), cdr.AccelCdr(frame)
    for stamp in _stamps(50):
        v = _numbers(2)
        assert same(w.pack(stamp, v), serialize_message(messages.wrench_msg(stamp, v, frame)),
                    w.pads)
        assert same(a.pack(stamp, v), serialize_message(messages.accel_msg(stamp, v, frame)),
                    a.pads)


def test_the_default_frame_is_the_builders():
    stamp, v = Time(sec=1, nanosec=2), [0.5, -0.25]
    w, a = cdr.WrenchCdr(), cdr.AccelCdr()
    assert same(w.pack(stamp, v), serialize_message(messages.wrench_msg(stamp, v)), w.pads)
    assert same(a.pack(stamp, v), serialize_message(messages.accel_msg(stamp, v)), a.pads)


def test_clock_bytes_are_rclpys():
    from rosgraph_msgs.msg import Clock
    c = cdr.ClockCdr()
    for stamp in _stamps(50):
        assert same(c.pack(stamp), serialize_message(Clock(clock=stamp)), c.pads)


@pytest.mark.parametrize('names', [('joint1', 'joint2', 'joint3'), ('m1', 'm2', 'm3'), ('a',),
                                   (), ('x' * 37, '', 'y' * 3, 'z' * 8)])
@pytest.mark.parametrize('fields', [('position', 'velocity', 'effort'), ('position', 'velocity'),
                                    ('effort',), ()])
def test_joint_state_bytes_are_rclpys(names, fields):
    j = cdr.JointStateCdr(names, fields)
    for stamp in _stamps(20):
        values = {f: _numbers(len(names)) for f in fields}
        got = j.pack(stamp, *(values[f] for f in j.FIELDS if f in fields))
        built = messages.joint_state_msg(stamp, names, **values)
        assert same(got, serialize_message(built), j.pads, JointState)
        back = deserialize_message(got, JointState)
        assert back.header == built.header and list(back.name) == list(built.name)
        for f in j.FIELDS:
            assert np.array_equal(np.asarray(getattr(back, f)).view(np.uint64),
                                  np.asarray(getattr(built, f)).view(np.uint64)), f


def test_vehicle_bytes_are_rclpys():
    v = cdr.VehicleCdr()
    for stamp in _stamps(50):
        q = RNG.standard_normal(4)
        odo = SimpleNamespace(position=_numbers(3), quaternion=q / np.linalg.norm(q),
                              velocity=_numbers(3), rate=_numbers(3))
        g, f = _numbers(3), _numbers(3)
        want = messages.vehicle_msgs(stamp, odo, g, f)
        got = v.pack(stamp, odo, g, f)
        assert same(got[0], serialize_message(want[0]), v.pads[0])
        assert same(got[1], serialize_message(want[1]), v.pads[1])


@pytest.mark.parametrize('row_label, fields', [
    ('controller_state', (('k', 1), ('t', 1), ('X_d', 2), ('s', 2), ('tau', 3))),
    ('plant_status', (('tick', 1),)),
    ('r', (('v', 5), ('w', 1)))])
def test_labelled_bytes_are_rclpys(row_label, fields):
    lab = cdr.LabelledCdr(row_label, fields)
    for _ in range(30):
        values = {name: (float(_numbers(1)[0]) if n == 1 else _numbers(n)) for name, n in fields}
        want = serialize_message(messages.labelled_msg(row_label, fields, values))
        assert same(lab.pack(values), want, lab.pads)


def test_reference_bytes_are_rclpys():
    from trajectory_msgs.msg import JointTrajectory
    r = cdr.ReferenceCdr()
    for stamp in _stamps(30):
        row = {'q_d': _numbers(3), 'X_d': _numbers(2), 'qd_d': _numbers(3), 'Xd_d': _numbers(2),
               'qdd_d': _numbers(3), 'Xdd_d': _numbers(2)}
        assert same(r.pack(stamp, row), serialize_message(messages.reference_msg(stamp, row)),
                    r.pads, JointTrajectory)


def test_what_the_builders_refuse_the_packers_refuse():
    stamp = Time(sec=1, nanosec=0)
    for bad in ([math.nan, 0.0], [0.0, math.inf], [1.0], [1.0, 2.0, 3.0], 'ab', None):
        for packer, builder in ((cdr.WrenchCdr().pack, messages.wrench_msg),
                                (cdr.AccelCdr().pack, messages.accel_msg)):
            with pytest.raises(messages.MessageError) as built:
                builder(stamp, bad)
            with pytest.raises(messages.MessageError) as packed:
                packer(stamp, bad)
            assert str(packed.value) == str(built.value)
            assert packed.value.kind == built.value.kind
    j = cdr.JointStateCdr(('a', 'b'), ('position',))
    with pytest.raises(messages.MessageError, match='JointState.position'):
        j.pack(stamp, [1.0, math.nan])
    with pytest.raises(ValueError, match='fields given'):
        j.pack(stamp, [1.0, 2.0], [1.0, 2.0])
    with pytest.raises(ValueError, match='no field'):
        cdr.JointStateCdr(('a',), ('torque',))


def test_the_bytes_read_back_as_the_message():
    """What a reader gets: the bytes deserialize to the numbers packed (a check of the
    encoder that does not lean on the builders)."""
    from geometry_msgs.msg import WrenchStamped
    stamp = Time(sec=12, nanosec=345)
    m = deserialize_message(cdr.WrenchCdr('f').pack(stamp, [1.5, -2.5]), WrenchStamped)
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (12, 345, 'f')
    assert (m.wrench.force.x, m.wrench.force.y, m.wrench.force.z) == (1.5, 0.0, -2.5)
    m = deserialize_message(cdr.JointStateCdr(('a', 'b'), ('velocity',)).pack(stamp, [3.0, 4.0]),
                            JointState)
    assert list(m.name) == ['a', 'b'] and list(m.velocity) == [3.0, 4.0]
    assert len(m.position) == 0 and len(m.effort) == 0
