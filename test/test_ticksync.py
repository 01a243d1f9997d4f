"""Tick synchronisation, the two strategies a node is given at start (uam_control.ros.ticksync):
lockstep takes every input of tick k, in order; real time the newest measurement with the
other inputs held. Pure Python (the module imports the message helpers, hence rclpy's
message packages, but no node is made)."""
from __future__ import annotations

import pytest



def _sync(mode):
    from uam_control.ros.ticksync import tick_sync
    return tick_sync(mode)


def _buf(*names):
    from uam_control.ros.ticksync import TickBuffer
    return TickBuffer(names)


def test_one_strategy_per_mode_and_a_fresh_instance_each_time():
    from uam_control.ros.interface import MODES
    from uam_control.ros.messages import MessageError
    from uam_control.ros.ticksync import Lockstep, Realtime
    assert isinstance(_sync('lockstep'), Lockstep) and isinstance(_sync('realtime'), Realtime)
    assert tuple(s.name for s in (_sync(m) for m in MODES)) == MODES
    a, b = _sync('realtime'), _sync('realtime')
    a.held['x'] = 1
    assert b.held == {}
    with pytest.raises(MessageError):
        _sync('fast')


def test_lockstep_computes_every_tick_in_order_once_all_its_inputs_are_in():
    s, buf = _sync('lockstep'), _buf('q', 'F_e', 'phi_hat')
    buf.put(0, 'q', 'q0')
    buf.put(0, 'F_e', 'f0')
    assert s.next(buf, -1, held=('phi_hat',)) is None        # phi_hat of tick 0 missing
    buf.put(1, 'q', 'q1')
    buf.put(1, 'F_e', 'f1')
    buf.put(1, 'phi_hat', 'p1')
    assert s.next(buf, -1, held=('phi_hat',)) is None        # tick 1 complete, but 0 first
    buf.put(0, 'phi_hat', 'p0')
    assert s.next(buf, -1, held=('phi_hat',)) == (0, {'q': 'q0', 'F_e': 'f0', 'phi_hat': 'p0'})
    assert s.next(buf, 0, held=('phi_hat',)) == (1, {'q': 'q1', 'F_e': 'f1', 'phi_hat': 'p1'})
    assert s.next(buf, 1) is None and buf.ticks == {}


def test_lockstep_first_tick_does_without_the_command_of_the_tick_before():
    s, buf = _sync('lockstep'), _buf('q', 'cmd')
    buf.put(1, 'cmd', (0, 'tau0'))       # a command alone does not make a first tick
    buf.put(0, 'q', 'q0')
    assert s.next(buf, -1, first_without=('cmd',)) == (0, {'q': 'q0'})
    buf.put(1, 'q', 'q1')
    assert s.next(buf, 0, first_without=('cmd',)) == (1, {'q': 'q1', 'cmd': (0, 'tau0')})
    buf.put(2, 'q', 'q2')
    assert s.next(buf, 1, first_without=('cmd',)) is None    # after the first: cmd required


def test_realtime_takes_the_newest_measured_tick_with_the_held_inputs():
    s, buf = _sync('realtime'), _buf('q', 'F_e', 'phi_hat')
    buf.put(3, 'phi_hat', 'p3')
    buf.put(4, 'q', 'q4')
    buf.put(4, 'F_e', 'f4')
    buf.put(5, 'q', 'q5')
    buf.put(5, 'F_e', 'f5')
    buf.put(6, 'q', 'q6')                 # not measured completely yet
    assert s.next(buf, -1, held=('phi_hat',)) == (5, {'q': 'q5', 'F_e': 'f5', 'phi_hat': 'p3'})
    assert list(buf.ticks) == [6]
    buf.put(6, 'F_e', 'f6')
    assert s.next(buf, 5, held=('phi_hat',))[1]['phi_hat'] == 'p3'   # held, still the newest
    # a held input that never came: no tick (the controller needs its estimate) ...
    s2, buf2 = _sync('realtime'), _buf('q', 'phi_hat')
    buf2.put(0, 'q', 'q0')
    assert s2.next(buf2, -1, held=('phi_hat',)) is None
    # ... unless the node does without it while there is none (the observer's command)
    assert s2.next(buf2, -1, held=('phi_hat',), first_without=('phi_hat',)) == (0, {'q': 'q0'})


def test_what_each_strategy_takes_and_refuses():
    from uam_control.ros.interface import MAX_AHEAD
    from uam_control.ros.messages import MessageError
    lock, rt = _sync('lockstep'), _sync('realtime')
    for s in (lock, rt):
        assert s.tick_of(7, 6, '/t') == 7
        assert s.tick_of(6, 6, '/t') is None              # a re-send of the last tick
    with pytest.raises(MessageError) as e:
        lock.tick_of(3, 6, '/t')
    assert e.value.kind == 'stamp_stale'
    assert rt.tick_of(3, 6, '/t') is None                 # late in real time: skipped
    with pytest.raises(MessageError) as e:
        lock.tick_of(6 + MAX_AHEAD + 1, 6, '/t')
    assert e.value.kind == 'stamp_future'
    assert rt.tick_of(6 + 10 * MAX_AHEAD, 6, '/t') == 6 + 10 * MAX_AHEAD   # a starved node
    assert (lock.paced, lock.resends, lock.holds_on_reject) == (False, True, True)
    assert (rt.paced, rt.resends, rt.holds_on_reject) == (True, False, False)
    assert (lock.qos_key, rt.qos_key) == ('stream', 'latest')
