"""The ros2_control topic interface (``interface:=ros2_control``, uam_control/ros/ros2_control.py).

Unit level: joint states matched by name (extra joints, any order; a missing joint is
rejected naming it), the command array in ``command_joints`` order and back, the wrench's
frame, the ticks of a robot's stamps. Node level, in this process: the controller node takes
/joint_states of six joints in another order and sends the command array in the order of
``command_joints``, equal to the core's command for the same inputs; ros2_control in lockstep
is refused by the nodes and by uam-case. A whole case, in real time over separate processes:
recorded over these topics, analysed from the recording alone, and its metrics close to the
native interface's run of the same case.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from uam_control.config import ConfigError
from uam_control.ros.messages import MessageError, stamp_tick
from uam_control.ros.ros2_control import Ros2ControlInterface

pytestmark = pytest.mark.filterwarnings('ignore::DeprecationWarning')

DT_NS = 1_000_000
JOINTS = ('joint_1', 'joint_2', 'joint_3')


def _io(**kw):
    spec = dict(joints=JOINTS, motor_joints=('motor_1', 'motor_2', 'motor_3'),
                wrench_topic='/ft/wrench', command_topic='/effort_controller/commands',
                dt_ns=DT_NS)
    spec.update(kw)
    return Ros2ControlInterface(**spec)


def _joint_state(names, position, velocity=None, effort=None):
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(x) for x in position]
    msg.velocity = [float(x) for x in (velocity if velocity is not None else position)]
    if effort is not None:
        msg.effort = [float(x) for x in effort]
    return msg


# ----------------------------------------------------------------------------- unit

@pytest.mark.unit
def test_joints_are_matched_by_name_among_extra_joints_in_another_order():
    io = _io()
    # a robot's order: a gripper joint, the motors and our joints interleaved
    names = ['motor_2', 'joint_3', 'gripper', 'joint_1', 'motor_1', 'joint_2', 'motor_3']
    value = {'joint_1': 0.1, 'joint_2': 0.2, 'joint_3': 0.3, 'motor_1': 1.1, 'motor_2': 1.2,
             'motor_3': 1.3, 'gripper': 9.0}
    msg = _joint_state(names, [value[n] for n in names], [10 * value[n] for n in names])
    v = io.joint_arrays(msg, ('position', 'velocity'), '/joint_states')
    assert v['position'].tolist() == [0.1, 0.2, 0.3]
    assert v['velocity'].tolist() == [1.0, 2.0, 3.0]
    # the same order again (the cached index) and another robot's names for our joints
    assert io.joint_arrays(msg, ('position',), '/joint_states')['position'].tolist() == [0.1, 0.2, 0.3]
    other = _io(joints=('shoulder', 'elbow', 'wrist'))
    msg2 = _joint_state(['wrist', 'elbow', 'shoulder', 'motor_1'], [3, 2, 1, 7])
    assert other.joint_arrays(msg2, ('position',), 't')['position'].tolist() == [1, 2, 3]


@pytest.mark.unit
def test_a_missing_or_repeated_joint_and_short_fields_are_rejected():
    io = _io()
    with pytest.raises(MessageError) as exc:
        io.joint_arrays(_joint_state(['joint_1', 'joint_3', 'motor_1'], [1, 2, 3]),
                        ('position',), '/joint_states')
    assert exc.value.kind == 'names' and "'joint_2'" in str(exc.value)
    assert '/joint_states' in str(exc.value)
    with pytest.raises(MessageError) as exc:
        io.joint_arrays(_joint_state(['joint_1', 'joint_2', 'joint_3', 'joint_2'], [1, 2, 3, 4]),
                        ('position',), '/joint_states')
    assert exc.value.kind == 'names'
    # velocity of 2 values for 4 names; effort not given at all (the controller asks none)
    msg = _joint_state(['joint_1', 'joint_2', 'joint_3', 'x'], [1, 2, 3, 4], [1, 2])
    with pytest.raises(MessageError) as exc:
        io.joint_arrays(msg, ('position', 'velocity'), '/joint_states')
    assert exc.value.kind == 'wrong_length'
    assert io.joint_arrays(msg, ('position',), '/joint_states')['position'].tolist() == [1, 2, 3]
    nan = _joint_state(['x', 'joint_1', 'joint_2', 'joint_3'], [float('nan'), 1, math.inf, 3])
    with pytest.raises(MessageError) as exc:
        io.joint_arrays(nan, ('position',), '/joint_states')
    assert exc.value.kind == 'non_finite'
    # a NaN of a joint we do not use is no fault of ours
    ok = _joint_state(['x', 'joint_1', 'joint_2', 'joint_3'], [float('nan'), 1, 2, 3])
    assert io.joint_arrays(ok, ('position',), 't')['position'].tolist() == [1, 2, 3]


@pytest.mark.unit
def test_the_command_array_is_in_command_joints_order_and_back():
    io = _io(command_joints=('joint_3', 'joint_1', 'joint_2'))
    tau = np.array([0.5, -0.25, 0.125])          # joints 1, 2, 3
    msg = io.command_msg(tau)
    assert list(msg.data) == [0.125, 0.5, -0.25]  # joint_3, joint_1, joint_2
    assert list(msg.layout.dim) == []               # as JointGroupEffortController takes it
    assert io.command_tau(msg, '/c').tolist() == tau.tolist()
    assert list(_io().command_msg(tau).data) == tau.tolist()   # default: joints order
    for bad, kind in (([1.0, 2.0], 'wrong_length'), ([1.0, float('nan'), 2.0], 'non_finite')):
        m = Float64MultiArray()
        m.data = bad
        with pytest.raises(MessageError) as exc:
            io.command_tau(m, '/c')
        assert exc.value.kind == kind


@pytest.mark.unit
def test_the_wrench_must_be_in_the_body_frame():
    io = _io()
    msg = WrenchStamped()
    msg.header.frame_id = 'body'
    msg.wrench.force.x, msg.wrench.force.z = 1.5, -2.0
    assert io.wrench_xz(msg, '/ft/wrench').tolist() == [1.5, -2.0]
    msg.header.frame_id = 'wrist_ft_link'
    with pytest.raises(MessageError) as exc:
        io.wrench_xz(msg, '/ft/wrench')
    assert exc.value.kind == 'frame' and 'wrist_ft_link' in str(exc.value)
    assert _io(wrench_frame='').wrench_xz(msg, '/ft/wrench').tolist() == [1.5, -2.0]


@pytest.mark.unit
def test_ticks_of_a_robots_stamps_count_from_the_first_to_the_nearest_period():
    io = _io()
    t0 = 1_797_000_000 * 10**9 + 123_456_789      # a controller_manager's wall-clock time

    def tick(ns):
        return stamp_tick(io.grid(TimeMsg(sec=ns // 10**9, nanosec=ns % 10**9)), DT_NS)
    # jitter of +-0.4 ms around each period rounds to it; before the first: tick 0
    assert [tick(t0 + d) for d in (0, 999_000, 2_400_000, 2_600_000, 10**9, -5 * DT_NS)] == \
        [0, 1, 2, 3, 1000, 0]
    ours = _io()       # the stack's plants: tick k stamped k dt from tick 0 -> k exactly
    assert [stamp_tick(ours.grid(TimeMsg(sec=0, nanosec=k * DT_NS)), DT_NS)
            for k in (0, 1, 7, 999)] == [0, 1, 7, 999]


# ----------------------------------------------------------------------------- nodes, in process

@pytest.fixture
def rclpy_context():
    import rclpy
    started = not rclpy.ok()
    if started:
        rclpy.init()
    yield
    if started:
        rclpy.shutdown()


def _params(**kw):
    from rclpy.parameter import Parameter
    return [Parameter(k, value=v) for k, v in kw.items()]


@pytest.mark.ros
@pytest.mark.parametrize('node', ['controller', 'observer', 'plant'])
def test_nodes_refuse_ros2_control_in_lockstep(rclpy_context, node):
    from uam_control.ros.controller_node import ControllerNode
    from uam_control.ros.observer_node import ObserverNode
    from uam_sim.ros.plant_node import PlantNode
    cls = {'controller': ControllerNode, 'observer': ObserverNode, 'plant': PlantNode}[node]
    with pytest.raises(ConfigError, match='interface = ros2_control needs mode = realtime'):
        cls(parameter_overrides=_params(interface='ros2_control', mode='lockstep',
                                        wait_for_nodes='nobody'))
    with pytest.raises(ConfigError, match='interface'):
        cls(parameter_overrides=_params(interface='ethercat', wait_for_nodes='nobody'))


@pytest.mark.cli
def test_uam_case_refuses_ros2_control_in_lockstep(capsys, tmp_path):
    from uam_control.tools.launcher import main
    assert main(['--interface', 'ros2_control', '--case', 'case2', '--controller', 'fontsm',
                 '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert 'interface = ros2_control needs mode = realtime' in err
    assert not any(tmp_path.iterdir())                 # nothing started, nothing written


@pytest.mark.ros
def test_controller_node_reads_joints_by_name_and_sends_the_array_in_command_joints_order(
        rclpy_context):
    """The controller node over ros2_control, its callbacks fed directly: joint states of six
    joints in another order, the wrench; the command array it publishes is the core's
    command for the same inputs, in command_joints order; a message without joint_2 is
    rejected (counted, kind names) and computes nothing."""
    from uam_control.config import load_config
    from uam_control.controllers import Reference, make_controller
    from uam_control.ros.controller_node import ControllerNode
    from uam_control.ros.messages import PlanTable, plan_msg, tick_stamp, wrench_msg
    from uam_control.trajectory import case_plan

    cfg = load_config(overrides={'controller.algorithm': 'pd_leso'})
    order = ['joint_3', 'joint_1', 'joint_2']
    node = ControllerNode(parameter_overrides=_params(
        interface='ros2_control', mode='realtime', command_joints=order,
        **{'controller.algorithm': 'pd_leso'}))
    sent = []
    try:
        assert node.pub_robot.topic_name == '/effort_controller/commands'
        assert {s.topic_name for s in node.subscriptions} >= {
            '/joint_states', '/force_torque_sensor_broadcaster/wrench', '/plan'}
        assert '/effort_controller/commands' in node.stack_topic_names   # counted, recorded
        node.pub_robot.publish = sent.append
        plan = case_plan(cfg, 'case2')
        grid = plan.sample_grid(cfg.simulation.dt, 0.01)
        node._on_plan(plan_msg(grid))
        q = np.array(plan.q_start) + [0.01, -0.02, 0.03]
        qd = np.array([0.1, -0.2, 0.3])
        F = np.array([0.4, -0.6])
        names = ['motor_3', 'joint_2', 'joint_3', 'motor_1', 'joint_1', 'motor_2']
        pos = {'joint_1': q[0], 'joint_2': q[1], 'joint_3': q[2], 'motor_1': 5, 'motor_2': 6,
               'motor_3': 7}
        vel = {'joint_1': qd[0], 'joint_2': qd[1], 'joint_3': qd[2], 'motor_1': 8, 'motor_2': 9,
               'motor_3': 10}
        js = _joint_state(names, [pos[n] for n in names], [vel[n] for n in names])
        js.header.stamp = tick_stamp(0, DT_NS)
        node._on_joints(js)
        assert sent == []                                  # no wrench of tick 0 yet
        node._on_wrench(wrench_msg(tick_stamp(0, DT_NS), F))
        assert len(sent) == 1

        ctrl = make_controller(cfg, 'pd_leso')
        ctrl.reset()
        r = PlanTable(plan_msg(grid)).row(0)
        tau = ctrl.step(q, qd, F, Reference(r['X_d'], r['Xd_d'], r['Xdd_d'], r['q_d']))
        assert list(sent[0].data) == [tau[2], tau[0], tau[1]]

        # tick 1 without joint_2: rejected, named, nothing computed
        bad = _joint_state(['joint_1', 'joint_3', 'motor_1'], [0, 0, 0])
        bad.header.stamp = tick_stamp(1, DT_NS)
        try:
            node._on_joints(bad)
        except MessageError as exc:
            node.reject('/joint_states', exc)
        node._on_wrench(wrench_msg(tick_stamp(1, DT_NS), F))
        assert node.rejected == {'/joint_states names': 1}
        assert len(sent) == 1
    finally:
        node.destroy_node()


# ----------------------------------------------------------------------------- a whole case

#: Simulated time of the real-time runs: a few hundred ticks of the quintic's start (where
#: the tracking error is); each run is mostly start-up (processes, discovery).
DURATION = 0.5
TICKS = int(round(DURATION / 1e-3)) + 1
KEYS = ('rmse_x', 'rmse_z', 'std_x', 'std_z')
#: a generous bound on a run's start-up and end on two loaded cores (s)
RUN_TIMEOUT = 180.0
RT_FIGURES = ('within_1ms', 'on_time', 'missing', 'overruns')


def _figures(run) -> dict:
    return {**run['metrics'], **{k: run['meta'].get(k) for k in RT_FIGURES}}


@pytest.mark.ros
@pytest.mark.slow
def test_a_case_over_ros2_control_in_separate_processes_is_recorded_and_rebuilt(procs, tmp_path):
    """case2 / FONTSM-DOB in real time over ros2_control, every node its own process (DDS
    between them, as against a robot), recorded as uam-case does (its session record, its
    ros2_control parameters): every node ends 0, the recording has every message published
    on the ros2_control topics (and none on /contact_wrench, /motor_states), one command
    array per stamped command, and uam-analyze's rebuild from the recording alone equals the
    plant's own log (log_npz) and has finite metrics.

    No tolerance on the metrics here: separate processes in real time on these two shared,
    loaded cores get 10-60 % of their commands within the period (the rest held, zero-order)
    and overrun hundreds of periods, which moves rmse by two orders of magnitude from run
    to run on either interface (measured, native and ros2_control alike: 1.4e-4 to 3.5e-2 m
    over 1 s). The comparison with the native interface is the composed test below."""
    import signal
    import sys

    from uam_control.config import config_dir, load_config
    from uam_control.ros.common import load_run_log
    from uam_control.ros.interface import END_RECORD_PARAMETER, read_end_record
    from uam_control.ros.recorder import recorder_arguments
    from uam_control.tools.analyze import load_session
    from uam_control.tools.launcher import interface_arguments, session_description

    cfg = load_config(overrides={'case': 'case2', 'controller.algorithm': 'fontsm_dob'})
    itf_args, itf_record = interface_arguments('ros2_control')
    path, npz = tmp_path / 'session.mcap', tmp_path / 'plant.npz'
    files = [config_dir() / 'uam.yaml', config_dir() / 'profile_tuned.yaml']
    nodes = ['planner', 'observer', 'controller', 'plant']
    session = session_description(case='case2', controller='fontsm_dob', mode='realtime',
                                  processes='separate', duration=DURATION, ticks=TICKS, cfg=cfg,
                                  profile='tuned', files=files, nodes=nodes, interface=itf_record)
    procs.start('recorder', [sys.executable, '-m', 'uam_control.ros.recorder']
                + recorder_arguments(path, session=session, use_sim_time=True, expect_done=True,
                                     exclude=['/parameter_events']))
    modules = {'planner': 'uam_control.ros.planner_node', 'observer': 'uam_control.ros.observer_node',
               'controller': 'uam_control.ros.controller_node', 'plant': 'uam_sim.ros.plant_node'}
    for name in nodes:
        argv = [sys.executable, '-m', modules[name], '--ros-args']
        for f in files:
            argv += ['--params-file', str(f)]
        params = ['case:=case2', 'mode:=realtime', f'duration:={DURATION}', 'use_sim_time:=true',
                  'controller.algorithm:=fontsm_dob', 'wait_for_recorder:=true',
                  f"{END_RECORD_PARAMETER}:={tmp_path / (name + '.end.json')}"]
        if name == 'plant':
            params += [f'log_npz:={npz}', 'wait_for_nodes:=planner,observer,controller']
        for p in params:
            argv += ['-p', p]
        procs.start(name, argv + itf_args)
    for name in ('plant', 'planner', 'observer', 'controller'):
        assert procs.wait(name, RUN_TIMEOUT) == 0, procs.describe()
    procs.procs['recorder'].send_signal(signal.SIGINT)
    assert procs.wait('recorder', 30) == 0, procs.describe(['recorder'])

    a = load_session(path)
    assert not a.cut_short and a.ticks == TICKS, a.cut_reasons
    assert a.session['interface'] == 'ros2_control'
    rec = a.counts
    pub: dict = {}
    for name in nodes:
        for node in read_end_record(tmp_path / f'{name}.end.json')['nodes']:
            for topic, n in node['published'].items():
                pub[topic] = pub.get(topic, 0) + n
    for topic in ('/joint_states', '/force_torque_sensor_broadcaster/wrench',
                  '/effort_controller/commands', '/effort_command'):
        assert rec.get(topic, 0) == pub.get(topic) > 0, (topic, rec.get(topic), pub.get(topic))
    assert rec['/joint_states'] == rec['/force_torque_sensor_broadcaster/wrench'] == TICKS
    assert '/contact_wrench' not in rec and '/motor_states' not in rec
    assert pub['/effort_controller/commands'] == pub['/effort_command']

    ref, _, meta = load_run_log(npz)
    assert meta['mode'] == 'realtime' and meta['ticks'] == TICKS
    for f in ('X', 'Xdot', 'F_e', 'q', 'qdot', 'theta', 'disturbance', 'base_accel'):
        assert np.array_equal(getattr(a.result, f), getattr(ref, f)), f
    assert np.array_equal(a.result.tau_applied[:-1], ref.tau_applied[:-1])
    assert all(math.isfinite(a.metrics[k]) and a.metrics[k] > 0 for k in KEYS), a.metrics
    assert 0.0 <= a.run['within_1ms'] <= 1.0
    print(json.dumps({'ros2_control separate': {**a.metrics, **{k: a.run.get(k) for k in RT_FIGURES}}},
                     default=float))


@pytest.mark.ros
@pytest.mark.cli
@pytest.mark.slow
def test_a_case_over_ros2_control_has_the_metrics_of_the_native_interface(tmp_path):
    """The same case in real time, composed (the 1 kHz loop keeps up there), over
    ros2_control and natively: both complete and are recorded, and their metrics agree.

    The tolerance: a real-time run is deterministic only as long as every command arrives
    within its period (composed, the loop's messages are handed over in-process, in the same
    order every time); then both interfaces compute the same run and their metrics must be
    equal (rel 1e-12; measured here, loaded: every metric equal in every digit, rmse_x
    1.5096e-5 m over 0.5 s). That is not lockstep's figure (2.63e-6 m, printed): in real time
    the controller does not wait for the observer and uses the estimate of the tick before.
    A command that misses its period is held (zero-order) and changes the run; if either run
    missed any, the two interfaces' metrics must still agree within a factor of 2 (one tick
    of delay moves them by tens of per cent; a wrong joint order, axis or sign in the
    command array or the wrench by orders of magnitude or to divergence)."""
    from uam_control.config import load_config
    from uam_control.metrics import case_metrics
    from uam_control.tools.launcher import run_case
    from uam_sim.simulate import simulate

    common = dict(case='case2', controller='fontsm_dob', mode='realtime', processes='composed',
                  duration=DURATION, progress=False)
    r2c = run_case(out=tmp_path / 'r2c', interface='ros2_control', **common)
    native = run_case(out=tmp_path / 'native', **common)
    for run in (r2c, native):
        assert all(rc == 0 for rc in run['exit_codes'].values()), run['exit_codes']
        assert not run['analysis'].cut_short and run['analysis'].ticks == TICKS
    assert '/effort_controller/commands' in r2c['recorded'] and '/contact_wrench' not in r2c['recorded']
    assert '/contact_wrench' in native['recorded'] and '/effort_controller/commands' not in native['recorded']
    # uam-analyze, from the two recordings alone, tells them apart
    from uam_control.tools.analyze import main as analyze
    assert analyze([str(r2c['recording']), str(native['recording']), '--out',
                    str(tmp_path / 'report'), '--no-plots']) == 0
    rows = json.loads((tmp_path / 'report' / 'metrics.json').read_text())
    assert [r['interface'] for r in rows] == ['ros2_control', 'native']
    assert [r['rmse_x'] for r in rows] == [r2c['metrics']['rmse_x'], native['metrics']['rmse_x']]

    cfg = load_config(overrides={'case': 'case2', 'controller.algorithm': 'fontsm_dob'})
    m_lock = case_metrics(simulate(cfg, case='case2', controller='fontsm_dob', duration=DURATION))
    figures = {'ros2_control': _figures(r2c), 'native': _figures(native),
               'lockstep': {k: m_lock[k] for k in KEYS}}
    print(json.dumps(figures, default=float))
    all_on_time = all(run['meta'].get('on_time') == TICKS - 1 and run['meta'].get('missing') == 0
                      for run in (r2c, native))
    for key in KEYS:
        a, b = r2c['metrics'][key], native['metrics'][key]
        if all_on_time:
            assert a == pytest.approx(b, rel=1e-12), (key, figures)
        else:
            assert abs(math.log(a / b)) < math.log(2.0), (key, figures)
