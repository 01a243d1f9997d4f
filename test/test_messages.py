"""Property-based tests (hypothesis) of every message <-> array converter of common.py.

For any input: a valid one comes back exactly (float64 in, the same float64 out), and an
invalid one raises MessageError of the right kind, never anything else (a TypeError or an
IndexError at 1 kHz would end a node instead of rejecting one message).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uam_control.ros import common as c

pytestmark = [pytest.mark.unit, pytest.mark.filterwarnings('ignore::DeprecationWarning')]

DT_NS = 1_000_000
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
anyfloat = st.floats(allow_nan=True, allow_infinity=True, width=64)
ticks = st.integers(min_value=0, max_value=2**40)


def vectors(n_min=0, n_max=8, elements=anyfloat):
    return st.lists(elements, min_size=n_min, max_size=n_max)


def expected_kind(values, n):
    if len(values) != n:
        return 'wrong_length'
    if not all(math.isfinite(v) for v in values):
        return 'non_finite'
    return None


def _same(got, values):
    assert [float(x) for x in got] == [float(v) for v in values]


@settings(max_examples=300, deadline=None)
@given(k=ticks)
def test_stamp_round_trip(k):
    stamp = c.tick_stamp(k, DT_NS)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert c.stamp_tick(stamp, DT_NS) == k


@settings(max_examples=300, deadline=None)
@given(k=ticks, off=st.integers(min_value=1, max_value=DT_NS - 1))
def test_stamp_off_the_grid_is_rejected(k, off):
    ns = k * DT_NS + off
    from builtin_interfaces.msg import Time
    stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    with pytest.raises(c.MessageError) as e:
        c.stamp_tick(stamp, DT_NS, '/t')
    assert e.value.kind == 'stamp_off_grid' and '/t' in str(e.value)


@settings(max_examples=300, deadline=None)
@given(k=st.integers(min_value=-5, max_value=5000), last=st.integers(min_value=-1, max_value=3000),
       realtime=st.booleans())
def test_check_order(k, last, realtime):
    """Stale is refused in both modes; far ahead only in lockstep (in real time a node
    starved of CPU finds the run far ahead and must catch up: the soak found it)."""
    max_ahead = None if realtime else c.MAX_AHEAD
    if k < last:
        kind = 'stamp_stale'
    elif not realtime and last >= 0 and k > last + c.MAX_AHEAD:
        kind = 'stamp_future'
    else:
        kind = None
    if kind is None:
        c.check_order(k, last, '/t', max_ahead)
    else:
        with pytest.raises(c.MessageError) as e:
            c.check_order(k, last, '/t', max_ahead)
        assert e.value.kind == kind


@settings(max_examples=300, deadline=None)
@given(pos=vectors(), vel=vectors(), names=st.one_of(
    st.permutations(c.JOINT_NAMES),
    st.sampled_from([c.JOINT_NAMES[:2], c.MOTOR_NAMES, (), c.JOINT_NAMES[:2] + c.JOINT_NAMES[:1],
                     c.JOINT_NAMES + ('joint_4',)])))
def test_joint_state_arrays(pos, vel, names):
    """Valid input comes back exactly, in the expected joint order whatever the order of the
    message (ROS consumers match by name); other names, too few, repeated: 'names'."""
    msg = c.joint_state_msg(c.tick_stamp(3, DT_NS), c.JOINT_NAMES)
    msg.name = list(names)
    msg.position = pos
    msg.velocity = vel
    if sorted(names) != sorted(c.JOINT_NAMES):
        kind = 'names'
    else:
        kind = expected_kind(pos, 3) or expected_kind(vel, 3)
    if kind is None:
        got = c.joint_state_arrays(msg, c.JOINT_NAMES, ('position', 'velocity'), '/js')
        where = [list(names).index(j) for j in c.JOINT_NAMES]
        _same(got['position'], [pos[i] for i in where])
        _same(got['velocity'], [vel[i] for i in where])
        assert got['position'].dtype == np.float64
    else:
        with pytest.raises(c.MessageError) as e:
            c.joint_state_arrays(msg, c.JOINT_NAMES, ('position', 'velocity'), '/js')
        assert e.value.kind == kind and '/js' in str(e.value)


@settings(max_examples=300, deadline=None)
@given(values=vectors(0, 5))
def test_joint_state_msg_refuses_what_the_reader_would(values):
    kind = expected_kind(values, 3)
    if kind is None:
        msg = c.joint_state_msg(c.tick_stamp(0, DT_NS), c.JOINT_NAMES, effort=values)
        _same(c.joint_state_arrays(msg, c.JOINT_NAMES, ('effort',), '/e')['effort'], values)
    else:
        with pytest.raises(c.MessageError) as e:
            c.joint_state_msg(c.tick_stamp(0, DT_NS), c.JOINT_NAMES, effort=values)
        assert e.value.kind == kind


@settings(max_examples=300, deadline=None)
@given(x=anyfloat, z=anyfloat, y=anyfloat)
def test_wrench_and_accel(x, z, y):
    ok = math.isfinite(x) and math.isfinite(z)
    for make, read, field in ((c.wrench_msg, c.wrench_xz, 'force'),
                              (c.accel_msg, c.accel_xz, 'linear')):
        if ok:
            msg = make(c.tick_stamp(1, DT_NS), [x, z])
            # y is not part of the model (planar): whatever it holds is ignored
            setattr(getattr(msg.wrench if field == 'force' else msg.accel, field), 'y', y)
            _same(read(msg, '/w'), [x, z])
        else:
            with pytest.raises(c.MessageError) as e:
                make(c.tick_stamp(1, DT_NS), [x, z])
            assert e.value.kind == 'non_finite'
    # a message built by someone else with a non-finite x or z is refused when read
    from geometry_msgs.msg import WrenchStamped
    msg = WrenchStamped()
    msg.wrench.force.x, msg.wrench.force.z = x, z
    if ok:
        _same(c.wrench_xz(msg, '/w'), [x, z])
    else:
        with pytest.raises(c.MessageError) as e:
            c.wrench_xz(msg, '/w')
        assert e.value.kind == 'non_finite' and '/w' in str(e.value)


@settings(max_examples=200, deadline=None)
@given(p=vectors(3, 7, finite), v=vectors(3, 7, anyfloat), a=vectors(5, 5, finite),
       n_points=st.integers(min_value=0, max_value=3),
       names_ok=st.booleans())
def test_reference_arrays(p, v, a, n_points, names_ok):
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    msg = JointTrajectory()
    msg.joint_names = list(c.REFERENCE_NAMES) if names_ok else list(c.REFERENCE_NAMES[:4])
    pt = JointTrajectoryPoint(positions=p, velocities=v, accelerations=a)
    msg.points = [pt] * n_points
    if not names_ok:
        kind = 'names'
    elif n_points != 1:
        kind = 'wrong_length'
    else:
        kind = expected_kind(p, 5) or expected_kind(v, 5) or expected_kind(a, 5)
    if kind is None:
        got = c.reference_arrays(msg, '/ref')
        _same(np.concatenate([got['q_d'], got['X_d']]), p)
        _same(np.concatenate([got['qd_d'], got['Xd_d']]), v)
        _same(np.concatenate([got['qdd_d'], got['Xdd_d']]), a)
    else:
        with pytest.raises(c.MessageError) as e:
            c.reference_arrays(msg, '/ref')
        assert e.value.kind == kind


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_reference_msg_round_trip(data):
    row = {name: data.draw(vectors(n, n, finite)) for name, n in
           (('q_d', 3), ('X_d', 2), ('qd_d', 3), ('Xd_d', 2), ('qdd_d', 3), ('Xdd_d', 2))}
    got = c.reference_arrays(c.reference_msg(c.tick_stamp(9, DT_NS), row))
    for name, values in row.items():
        _same(got[name], values)


@settings(max_examples=200, deadline=None)
@given(values=vectors(0, 24, anyfloat), label_ok=st.booleans())
def test_labelled_arrays(values, label_ok):
    fields = c.CONTROLLER_STATE_FIELDS
    total = sum(n for _, n in fields)
    good = {name: np.arange(n, dtype=float) for name, n in fields}
    msg = c.labelled_msg('fontsm', fields, good)
    msg.data = values
    if not label_ok:
        msg.layout.dim[1].label = 'k,t'
    kind = 'layout' if not label_ok else expected_kind(values, total)
    if kind is None:
        label, got = c.labelled_arrays(msg, fields, '/cs')
        assert label == 'fontsm'
        _same(np.concatenate([got[name] for name, _ in fields]), values)
    else:
        with pytest.raises(c.MessageError) as e:
            c.labelled_arrays(msg, fields, '/cs')
        assert e.value.kind == kind


@settings(max_examples=100, deadline=None)
@given(values=st.one_of(st.integers(), st.floats(),
                        st.lists(st.one_of(st.sampled_from(['a', '', 'x1', '1,5']), st.none(),
                                           st.lists(finite, max_size=2)), min_size=3, max_size=3)))
def test_checked_refuses_what_is_not_numbers(values):
    with pytest.raises(c.MessageError) as e:
        c.joint_state_msg(c.tick_stamp(0, DT_NS), c.JOINT_NAMES, position=values)
    assert e.value.kind in ('not_numbers', 'wrong_length', 'non_finite')
