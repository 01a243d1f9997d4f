"""Bad messages to each node, the plant's command watchdog, and signals to single nodes.

Each test starts one node as a process and plays its peers itself, from a node of its own
(an rclpy context of the test), so it can send exactly the faults it wants: NaN and Inf,
wrong lengths, other joint names, stamps off the tick grid, stale or far ahead. What is
checked is common.py's "Bad messages" contract: the message is rejected, the node logs
one warning per kind however often the fault comes, it stays up, and it stays safe (the
controller's held command, the observer's held estimate, the plant's wait in lockstep and
its safe torque in real time).
"""
from __future__ import annotations

import functools
import math
import signal
import sys
import time

import numpy as np
import pytest

from uam_control.config import load_config

sys.path.insert(0, str(__import__('pathlib').Path(__file__).parent))
from test_nodes import RUN_TIMEOUT, default_files, node_argv  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.filterwarnings('ignore::DeprecationWarning')]

DT_NS = 1_000_000


class Peer:
    """A node of the test: publishers and subscriptions on the stack's topics."""

    def __init__(self, name: str):
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        self.ctx = Context()
        rclpy.init(context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx)
        from rclpy.executors import SingleThreadedExecutor
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.pubs = {}
        self.got: dict[str, list] = {}

    def publisher(self, msg_type, topic: str, qos=None):
        from uam_control.ros.common import QOS_STREAM
        self.pubs[topic] = self.node.create_publisher(msg_type, topic, qos or QOS_STREAM)
        return self.pubs[topic]

    def listen(self, msg_type, topic: str, on_msg=None):
        from uam_control.ros.common import QOS_STREAM
        self.got[topic] = []

        def cb(msg):
            self.got[topic].append(msg)
            if on_msg is not None:
                on_msg(msg)
        self.node.create_subscription(msg_type, topic, cb, QOS_STREAM)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)

    def wait_matched(self, procs, name: str, timeout: float = RUN_TIMEOUT) -> None:
        """Until every publisher has a subscriber and every subscription a publisher."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            assert procs.procs[name].poll() is None, procs.describe()
            pubs_ok = all(p.get_subscription_count() for p in self.pubs.values())
            subs_ok = all(s.get_publisher_count() for s in self.node.subscriptions
                          if s.topic_name in self.got)
            if pubs_ok and subs_ok:
                self.spin(0.5)    # the other side of the match
                return
            self.spin(0.05)
        pytest.fail(f'{name} did not match the test peer\n' + procs.describe())

    def wait_for(self, topic: str, n: int, timeout: float = 10.0) -> list:
        end = time.monotonic() + timeout
        while len(self.got[topic]) < n and time.monotonic() < end:
            self.spin(0.01)
        return self.got[topic]

    def wait_tick(self, topic: str, k: int, timeout: float = 10.0) -> None:
        """Until a message stamped tick k came on ``topic``."""
        from uam_control.ros.common import stamp_tick
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(stamp_tick(m.header.stamp, DT_NS) == k for m in self.got[topic]):
                return
            self.spin(0.01)
        pytest.fail(f'no message of tick {k} on {topic}')

    def close(self) -> None:
        import rclpy
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def peer():
    made = []

    def make(name):
        p = Peer(name)
        made.append(p)
        return p
    yield make
    for p in made:
        p.close()


@functools.lru_cache(maxsize=None)
def _plan():
    from uam_control.trajectory import plan_case
    from uam_control.arm import ArmModel
    cfg = load_config()
    return plan_case(ArmModel(cfg.arm), cfg.case_params('case2'), name='case2')


def _plan_row(k: int):
    plan = _plan()
    return plan, plan.sample(k * load_config().simulation.dt).as_dict()


def _fake_plant_of_controller(peer, procs):
    """A peer publishing the controller's inputs and listening to its commands, matched:
    (peer, /joint_states, /contact_wrench publishers, and the case's latched /plan sent)."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from uam_control.ros import common as c
    p = peer('fake_plant')
    joints = p.publisher(JointState, c.TOPICS['joint_states'])
    wrench = p.publisher(WrenchStamped, c.TOPICS['contact_wrench'])
    plan = p.publisher(JointTrajectory, c.TOPICS['plan'], c.QOS_LATCHED)
    p.listen(JointState, c.TOPICS['effort_command'])
    p.wait_matched(procs, 'controller')
    from uam_control.ros.messages import plan_msg
    plan.publish(plan_msg(_plan().sample_grid(load_config().simulation.dt, 1.0)))
    return p, joints, wrench


def _warnings(text: str, kind: str, topic: str) -> int:
    return sum(1 for line in text.splitlines()
               if f'rejected a message ({kind})' in line and topic in line)


def _sigint_and_wait(procs, name: str) -> int:
    procs.procs[name].send_signal(signal.SIGINT)
    return procs.wait(name, 30)


# ----------------------------------------------------------------------------- controller

@pytest.mark.slow
def test_controller_rejects_bad_measurements_logs_once_and_holds_its_command(procs, peer):
    from uam_control.ros import common as c

    procs.start('controller', node_argv('controller', default_files(), case='case2',
                                        **{'controller.algorithm': 'fontsm'},
                                        hold_limit=0.02, lockstep_timeout=60.0))
    p, joints, wrench = _fake_plant_of_controller(peer, procs)
    plan, row = _plan_row(0)
    q0 = plan.q_start

    def send(k, position=None, names=c.JOINT_NAMES, stamp=None):
        st = stamp or c.tick_stamp(k, DT_NS)
        wrench.publish(c.wrench_msg(st, [0.1, -0.2]))
        m = c.joint_state_msg(st, c.JOINT_NAMES, q0, np.zeros(3))
        m.name = list(names)
        if position is not None:
            m.position = position
        joints.publish(m)

    cmds = p.got[c.TOPICS['effort_command']]
    send(0)
    p.wait_for(c.TOPICS['effort_command'], 1)
    assert len(cmds) == 1 and c.stamp_tick(cmds[0].header.stamp, DT_NS) == 0, procs.describe()
    tau0 = list(cmds[0].effort)

    # ticks 1..15: NaN positions, 15 times: hold_limit 0.02 s = 20 ticks, so 15 held commands
    for k in range(1, 16):
        send(k, position=[q0[0], math.nan, q0[2]])
        p.spin(0.01)
    # tick 16 an unknown joint name, 17 a position too few, 18 Inf
    send(16, names=['joint_1', 'joint_2', 'joint_9'])
    send(17, position=[0.1, 0.2])
    send(18, position=[q0[0], q0[1], math.inf])
    p.wait_for(c.TOPICS['effort_command'], 19)
    ticks = [c.stamp_tick(m.header.stamp, DT_NS) for m in cmds]
    assert ticks == list(range(19)), ticks
    for m in cmds[1:]:
        assert list(m.effort) == tau0     # the held command: the last one computed
    # a stamp off the grid, a stale one (tick 3), one far ahead: rejected, nothing sent
    from builtin_interfaces.msg import Time
    send(None, stamp=Time(sec=0, nanosec=19_500_000))
    send(3)
    send(5000)
    p.spin(0.5)
    assert len(cmds) == 19
    # tick 19, valid again: computed (not the held value), and the controller is still up
    send(19)
    p.wait_for(c.TOPICS['effort_command'], 20)
    assert c.stamp_tick(cmds[19].header.stamp, DT_NS) == 19
    assert list(cmds[19].effort) != tau0
    assert procs.procs['controller'].poll() is None

    # past hold_limit (20 ticks) of consecutive rejections: the controller sends nothing
    for k in range(20, 50):
        send(k, position=[math.nan] * 3)
        p.spin(0.005)
    p.spin(0.5)
    ticks = [c.stamp_tick(m.header.stamp, DT_NS) for m in cmds]
    assert ticks == list(range(20 + 20)), ticks[-5:]

    assert _sigint_and_wait(procs, 'controller') == 0
    err = procs.stderr('controller')
    topic = c.TOPICS['joint_states']
    assert _warnings(err, 'non_finite', topic) == 1, err     # 15 + 30 + 1 NaN/Inf ticks
    for kind in ('names', 'wrong_length', 'stamp_off_grid', 'stamp_stale', 'stamp_future'):
        assert _warnings(err, kind, topic) == 1, (kind, err)
    assert err.count('holding the last command') == 1
    assert err.count('more than hold_limit') == 1
    assert '"/joint_states non_finite": 46' in err and '"/joint_states names": 1' in err
    assert 'held 38 commands' in err
    assert 'Traceback' not in err


@pytest.mark.slow
def test_realtime_controller_catches_up_after_a_stall(procs, peer):
    """Real time: a controller that was starved finds the run thousands of ticks ahead;
    that is not a fault (the soak found the lockstep rule deadlocking it): it computes the
    newest tick at once."""
    from uam_control.ros import common as c

    procs.start('controller', node_argv('controller', default_files(), case='case2',
                                        mode='realtime', lockstep_timeout=60.0,
                                        **{'controller.algorithm': 'pd_leso'}))
    p, joints, wrench = _fake_plant_of_controller(peer, procs)
    q0 = _plan().q_start
    for k in (0, 5000, 12000):     # (beyond the 1 s plan: its last point held)
        st = c.tick_stamp(k, DT_NS)
        wrench.publish(c.wrench_msg(st, [0.0, 0.0]))
        joints.publish(c.joint_state_msg(st, c.JOINT_NAMES, q0, np.zeros(3)))
        p.wait_tick(c.TOPICS['effort_command'], k)
    assert _sigint_and_wait(procs, 'controller') == 0
    err = procs.stderr('controller')
    assert 'rejected a message' not in err, err


# ----------------------------------------------------------------------------- plant, lockstep

def _fake_controller(procs, peer):
    """A peer in the controller's place of the plant started as ``procs``' 'plant':
    (peer, its /effort_command publisher, at_tick() = the newest tick the plant published)."""
    from sensor_msgs.msg import JointState

    from uam_control.ros import common as c
    p = peer('fake_controller')
    pub = p.publisher(JointState, c.TOPICS['effort_command'])
    p.listen(JointState, c.TOPICS['joint_states'])
    p.wait_matched(procs, 'plant')
    states = p.got[c.TOPICS['joint_states']]

    def at_tick():
        return max((c.stamp_tick(m.header.stamp, DT_NS) for m in states), default=-1)
    return p, pub, at_tick


@pytest.mark.slow
def test_plant_rejects_bad_commands_and_waits_in_lockstep(procs, peer, tmp_path):
    from builtin_interfaces.msg import Time

    from uam_control.ros import common as c

    npz = tmp_path / 'run.npz'
    procs.start('plant', node_argv('plant', default_files(), case='case2', duration=0.005,
                                   log_npz=npz, lockstep_timeout=60.0))
    p, pub, at_tick = _fake_controller(procs, peer)

    def command(k, effort=(0.0, 0.0, 0.0), names=c.JOINT_NAMES, stamp=None):
        m = c.joint_state_msg(stamp or c.tick_stamp(k, DT_NS), c.JOINT_NAMES)
        m.name = list(names)
        m.effort = list(effort)
        pub.publish(m)

    p.wait_for(c.TOPICS['joint_states'], 1)
    for _ in range(10):
        command(0, (0.0, math.nan, 0.0))
    command(0, (0.0, 0.0, math.inf))
    command(0, (1.0, 2.0))
    command(0, names=['motor_1', 'motor_2', 'motor_3'])
    command(3)                                            # a tick not yet published
    command(None, stamp=Time(sec=0, nanosec=500))         # off the grid
    p.spin(1.0)
    assert at_tick() == 0 and procs.procs['plant'].poll() is None   # still waiting at tick 0
    for k in range(6):
        command(k, (0.5, 0.3, 0.1))
        end = time.monotonic() + 10
        while at_tick() < min(k + 1, 5) and procs.procs['plant'].poll() is None \
                and time.monotonic() < end:
            p.spin(0.01)
        if k == 1:
            command(0, (0.5, 0.3, 0.1))      # a re-sent command of a tick applied: ignored
    assert procs.wait('plant', 30) == 0, procs.describe()
    err = procs.stderr('plant')
    topic = c.TOPICS['effort_command']
    for kind in ('non_finite', 'wrong_length', 'names', 'stamp_future', 'stamp_off_grid'):
        assert _warnings(err, kind, topic) == 1, (kind, err)
    from uam_control.ros.common import load_run_log
    res, extras, meta = load_run_log(npz)
    rejected = dict(meta['rejected'])
    # (a burst of 11 can overflow the subscription's keep_last 10 before the plant reads it)
    assert 1 <= rejected.pop(f'{topic} non_finite') <= 11
    assert rejected == {f'{topic} wrong_length': 1, f'{topic} names': 1,
                        f'{topic} stamp_future': 1, f'{topic} stamp_off_grid': 1}
    assert extras['cmd_tick'].tolist() == list(range(6))
    assert np.all(res.tau == [0.5, 0.3, 0.1])       # no bad or re-sent command was applied
    assert 'Traceback' not in err


@pytest.mark.ros
def test_plant_ends_a_lockstep_run_on_a_second_different_command_for_a_tick(procs, peer, tmp_path):
    """Two different commands for one tick: one of them is not the run's controller's
    (issue 13, the conflict no publisher count shows: one publisher sending both, or a stray
    gone before the check). The run ends with exit 5 naming both commands; nothing of the
    second was applied."""
    from uam_control.ros import common as c
    from uam_control.ros.interface import read_end_record

    end = tmp_path / 'plant.end.json'
    procs.start('plant', node_argv('plant', default_files(), case='case2', duration=0.01,
                                   end_record=end, lockstep_timeout=60.0))
    p, pub, at_tick = _fake_controller(procs, peer)
    p.wait_for(c.TOPICS['joint_states'], 1)
    for k, tau in ((0, (0.5, 0.3, 0.1)), (1, (0.5, 0.3, 0.1)), (0, (0.5, 0.3, 0.2))):
        pub.publish(c.joint_state_msg(c.tick_stamp(k, DT_NS), c.JOINT_NAMES, effort=tau))
        deadline = time.monotonic() + 10
        while at_tick() < min(k + 1, 2) and procs.procs['plant'].poll() is None \
                and time.monotonic() < deadline:
            p.spin(0.01)
    assert procs.wait('plant', 30) == 5, procs.describe()
    err = procs.stderr('plant')
    assert 'conflict on /effort_command' in err and \
        'two different commands for tick 0: [0.5, 0.3, 0.1] applied, [0.5, 0.3, 0.2] now' in err, err
    [node] = read_end_record(end)['nodes']
    assert node['ended'] == 'conflict' and '/effort_command' in node['conflicts'], node


# ----------------------------------------------------------------------------- plant, realtime

@pytest.mark.slow
def test_plant_watchdog_applies_the_documented_safe_torque(procs, peer, tmp_path):
    from sensor_msgs.msg import JointState

    from uam_control.ros import common as c
    from uam_control.ros.common import load_run_log
    from uam_control.arm import ArmModel
    from uam_sim.plant import saturate
    from uam_sim.safety import safe_torque

    npz = tmp_path / 'run.npz'
    procs.start('plant', node_argv('plant', default_files(), case='case2', duration=1.0,
                                   mode='realtime', command_watchdog=0.05, log_npz=npz,
                                   lockstep_timeout=10.0))
    cfg = load_config()
    arm = ArmModel(cfg.arm)
    p = peer('fake_controller')
    pub = p.publisher(JointState, c.TOPICS['effort_command'])
    answer_until = 300

    def on_state(msg):
        k = c.stamp_tick(msg.header.stamp, DT_NS)
        if k <= answer_until:     # gravity compensation; then silence
            pub.publish(c.joint_state_msg(msg.header.stamp, c.JOINT_NAMES,
                                          effort=arm.gravity(np.array(msg.position))))
    p.listen(JointState, c.TOPICS['joint_states'], on_state)
    p.wait_matched(procs, 'plant')
    end = time.monotonic() + RUN_TIMEOUT
    while procs.procs['plant'].poll() is None and time.monotonic() < end:
        p.spin(0.05)
    assert procs.wait('plant', 10) == 0, procs.describe()
    res, extras, meta = load_run_log(npz)
    safe = extras['safe_torque']
    last_cmd = int(np.max(extras['cmd_tick']))      # the tick of the newest command
    assert last_cmd >= answer_until - 5
    first = int(np.argmax(safe[last_cmd:])) + last_cmd
    # the watchdog expires 50 ms after the last command came: ~50 ticks at 1 kHz
    assert 40 <= first - last_cmd <= 150, (last_cmd, first)
    assert safe[first:].all() and meta['safe_ticks'] >= safe[first:].sum()
    assert (extras['cmd_tick'][safe] == -1).all()
    q_hold = res.q[first]
    for k in range(first, res.q.shape[0] - 1):
        expected = safe_torque(arm, res.q[k], extras['thetad'][k], q_hold)
        np.testing.assert_allclose(res.tau[k], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.tau_applied[k],
                                   saturate(expected, np.asarray(cfg.transmission.torque_limit)),
                                   rtol=0, atol=1e-12)
    # the arm is held (test_safety.py pins how well, from rest; here it was moving when the
    # watchdog expired)
    assert np.max(np.linalg.norm(res.X[first:] - res.X[first], axis=1)) < 0.05
    err = procs.stderr('plant')
    assert err.count('command watchdog: no valid command for') >= 1 and 'Traceback' not in err


# ----------------------------------------------------------------------------- planner, observer

@pytest.mark.ros
def test_lockstep_planner_gives_ticks_whose_clock_it_missed_their_reference(procs, peer):
    """The first /clock a lockstep planner gets is of tick 3 (the plant's publisher matched
    its subscription a little late): the references of ticks 0-2 go out first, in order,
    with the planned values, so a recording still has one per tick."""
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from uam_control.ros import common as c

    procs.start('planner', node_argv('planner', default_files(), case='case2',
                                     lockstep_timeout=60.0))
    p = peer('fake_plant')
    clock = p.publisher(Clock, c.TOPICS['clock'])
    p.listen(JointTrajectory, c.TOPICS['reference'])
    p.wait_matched(procs, 'planner')
    refs = p.got[c.TOPICS['reference']]
    for k in (3, 4):
        clock.publish(Clock(clock=c.tick_stamp(k, DT_NS)))
        p.wait_tick(c.TOPICS['reference'], k)
    assert [c.stamp_tick(m.header.stamp, DT_NS) for m in refs] == [0, 1, 2, 3, 4]
    for k, m in enumerate(refs):
        _, row = _plan_row(k)
        got = c.reference_arrays(m, c.TOPICS['reference'])
        assert np.allclose(got['X_d'], row['X_d'], rtol=0, atol=1e-13), k   # (ticks differ by >1e-11)
    assert _sigint_and_wait(procs, 'planner') == 0


@pytest.mark.slow
def test_planner_and_observer_reject_bad_input_and_stay_up(procs, peer):
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import WrenchStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from uam_control.ros import common as c

    procs.start('planner', node_argv('planner', default_files(), case='case2',
                                     lockstep_timeout=60.0))
    procs.start('observer', node_argv('observer', default_files(), case='case2',
                                      lockstep_timeout=60.0))
    p = peer('fake_plant')
    clock = p.publisher(Clock, c.TOPICS['clock'])
    joints = p.publisher(JointState, c.TOPICS['joint_states'])
    cmd = p.publisher(JointState, c.TOPICS['effort_command'])
    p.listen(JointTrajectory, c.TOPICS['reference'])
    p.listen(WrenchStamped, c.TOPICS['disturbance_estimate'])
    p.wait_matched(procs, 'planner')
    p.wait_matched(procs, 'observer')
    plan, _ = _plan_row(0)
    q0 = plan.q_start

    def tick(k, position=None, stamp=None):
        st = stamp or c.tick_stamp(k, DT_NS)
        clock.publish(Clock(clock=st))
        m = c.joint_state_msg(st, c.JOINT_NAMES, q0, np.zeros(3))
        if position is not None:
            m.position = position
        joints.publish(m)

    def command(k):
        cmd.publish(c.joint_state_msg(c.tick_stamp(k, DT_NS), c.JOINT_NAMES,
                                      effort=[0.2, 0.1, 0.05]))

    refs = p.got[c.TOPICS['reference']]
    ests = p.got[c.TOPICS['disturbance_estimate']]
    tick(0)
    p.wait_tick(c.TOPICS['disturbance_estimate'], 0)
    p.wait_tick(c.TOPICS['reference'], 0)
    command(0)
    tick(1)
    p.wait_tick(c.TOPICS['disturbance_estimate'], 1)
    command(1)
    for _ in range(5):
        tick(2, position=[math.nan, 0.0, 0.0])     # tick 2: the observer holds
    p.wait_tick(c.TOPICS['disturbance_estimate'], 2)
    tick(None, stamp=Time(sec=0, nanosec=2_500_000))   # off the grid: both reject
    tick(1)                                            # stale: both reject
    p.spin(0.5)
    assert [c.stamp_tick(m.header.stamp, DT_NS) for m in ests][:3] == [0, 1, 2]
    assert ests[2].wrench.force.x == ests[1].wrench.force.x      # the held estimate
    assert ests[2].wrench.force.z == ests[1].wrench.force.z
    command(2)
    tick(3)
    p.wait_tick(c.TOPICS['disturbance_estimate'], 3)
    p.wait_tick(c.TOPICS['reference'], 3)
    assert sorted({c.stamp_tick(m.header.stamp, DT_NS) for m in refs}) == [0, 1, 2, 3]
    for name in ('planner', 'observer'):
        assert procs.procs[name].poll() is None
        assert _sigint_and_wait(procs, name) == 0
    perr, oerr = procs.stderr('planner'), procs.stderr('observer')
    for kind in ('stamp_off_grid', 'stamp_stale'):
        assert _warnings(perr, kind, c.TOPICS['clock']) == 1, (kind, perr)
        assert _warnings(oerr, kind, c.TOPICS['joint_states']) == 1, (kind, oerr)
    assert _warnings(oerr, 'non_finite', c.TOPICS['joint_states']) == 1, oerr
    assert oerr.count('answering with the last estimate') == 1
    assert 'Traceback' not in perr + oerr


# ----------------------------------------------------------------------------- signals

@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_every_node_shuts_down_cleanly_on_a_signal_mid_run(procs, tmp_path, sig):
    """A lockstep run of all nodes; the signal to every one of them mid-run: each exits
    0 within 5 s with no traceback, the plant saying it was interrupted."""
    files = default_files()
    common = dict(case='case2', lockstep_timeout=20.0)
    names = ('planner', 'observer', 'controller', 'plant')
    for n in names[:-1]:
        procs.start(n, node_argv(n, files, **common))
    procs.start('plant', node_argv('plant', files, duration=60.0, log_npz=tmp_path / 'x.npz',
                                   **common))
    procs.wait_for_output('plant', 'running', RUN_TIMEOUT)
    time.sleep(0.5)
    t0 = time.monotonic()
    for n in names:
        procs.procs[n].send_signal(sig)
    for n in names:
        assert procs.wait(n, 10) == 0, (n, procs.describe())
    assert time.monotonic() - t0 < 5
    for n in names:
        err = procs.stderr(n)
        assert 'Traceback' not in err, n
        # the context stays up for the clean shutdown (run_main handles the signal, not
        # rclpy): the last lines still reach /rosout and the published counts are logged
        assert 'Failed to publish' not in err, (n, err)
        assert ']: published {' in err, (n, err)
    assert 'interrupted at tick' in procs.stderr('plant')


class _Ctx:
    def __init__(self, down_after=None):
        self.t_down = None if down_after is None else time.monotonic() + down_after

    def ok(self):
        return self.t_down is None or time.monotonic() < self.t_down


class _Node:
    def __init__(self, ctx):
        self.context = ctx


def test_a_failure_while_a_signal_is_shutting_the_context_down_counts_as_the_signal():
    """rclpy shuts the context down on a thread of its own a moment after SIGINT wakes the
    executor (a CI run: a callback torn by the signal raised while the context still read
    ok, and the node exited 1). A context that goes down within the grace is a shutdown; one
    that stays up is a real failure, and a context already down needs no wait."""
    from uam_control.ros.spin import _shutting_down
    t0 = time.monotonic()
    assert _shutting_down([_Node(_Ctx()), _Node(_Ctx(down_after=0.05))], grace=0.5)
    assert 0.04 < time.monotonic() - t0 < 0.45
    t0 = time.monotonic()
    assert not _shutting_down([_Node(_Ctx())], grace=0.1)
    assert time.monotonic() - t0 >= 0.1
    t0 = time.monotonic()
    assert _shutting_down([_Node(_Ctx(down_after=-1.0))], grace=5.0)
    assert time.monotonic() - t0 < 0.05


@pytest.mark.ros
def test_a_node_main_called_in_process_gives_the_signal_handlers_back():
    """run_main takes SIGINT, SIGTERM and SIGHUP for the node's run (StopRequest) and puts
    back what the calling program had: here pytest's own SIGINT handler."""
    from uam_control.ros import controller_node
    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    before = {s: signal.getsignal(s) for s in sigs}
    assert controller_node.main(['controller', '--ros-args', '-p', 'hold_limit:=-1']) == 1
    assert {s: signal.getsignal(s) for s in sigs} == before
