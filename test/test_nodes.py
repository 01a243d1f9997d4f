"""The ROS nodes: message helpers, URDF, and real runs checked against simulate().

The strongest check of the node stack: a lockstep run over topics (separate processes, and
composed in one process) gives the very numbers of the in-process
:func:`uam_sim.simulate.simulate` for the same configuration (float64 goes through CDR
unchanged, and every node reproduces simulate()'s order of one tick). A missing peer ends
the run with a timeout naming the missing topic, never a hang. Runs are 0.2-0.3 s of
simulated time (two shared cores).
"""
from __future__ import annotations

import math
import os
import signal
import sys
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from uam_control.config import config_dir, load_config
from uam_control.arm import ArmModel

NODES = {
    'plant': 'uam_sim.ros.plant_node',
    'planner': 'uam_control.ros.planner_node',
    'observer': 'uam_control.ros.observer_node',
    'controller': 'uam_control.ros.controller_node',
    'composed': 'uam_sim.ros.composed',
}
# Start-up of a node (interpreter re-exec, numpy/scipy/rclpy imports, DDS discovery) takes
# seconds on a loaded two-core machine; the waits below are generous upper bounds.
RUN_TIMEOUT = 120.0


# ----------------------------------------------------------------------------- helpers

def node_argv(name: str, params_files, **params) -> list[str]:
    argv = [sys.executable, '-m', NODES[name], '--ros-args']
    for f in params_files:
        argv += ['--params-file', str(f)]
    for key, value in {'use_sim_time': True, **params}.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        argv += ['-p', f'{key}:={text}']
    return argv


def default_files(*extra):
    return [config_dir() / 'uam.yaml', config_dir() / 'profile_tuned.yaml', *extra]


def assert_same_as_simulate(npz, cfg, case, controller, duration, tol=0.0):
    """Every SimResult field of the logged run equals simulate()'s: exactly (``tol`` 0), as
    both run the same compiled kernels on the same float64 values; the measured signals
    (sensing) too."""
    from uam_control.ros.common import load_run_log
    from uam_sim.simulate import simulate
    got, extras, meta = load_run_log(npz)
    ref = simulate(cfg, case=case, controller=controller, duration=duration)
    assert meta['case'] == case and meta['controller'] == controller
    assert meta['controller_state_missing'] == 0
    assert got.t.shape == ref.t.shape
    worst = {}
    for f in ref.ARRAY_FIELDS + ref.MEASURED_FIELDS:
        a, b = getattr(got, f), getattr(ref, f)
        assert a.shape == b.shape, f
        worst[f] = float(np.max(np.abs(a - b)))
    bad = {f: d for f, d in worst.items() if not d <= tol}
    assert not bad, f'fields differing from simulate() by more than {tol}: {bad}'
    return got, extras, meta


def run_separate_lockstep(procs, files, npz, case, ctrl, duration):
    """Planner, observer, controller and plant as four processes in lockstep on ``files``;
    every one must exit 0. Returns the plant's run log."""
    common = dict(case=case, mode='lockstep')
    procs.start('planner', node_argv('planner', files, **common))
    procs.start('observer', node_argv('observer', files, **common))
    procs.start('controller', node_argv('controller', files, **{'controller.algorithm': ctrl}, **common))
    procs.start('plant', node_argv('plant', files, duration=duration, log_npz=npz, **common))
    codes = wait_all(procs, ['plant', 'planner', 'observer', 'controller'], RUN_TIMEOUT)
    assert codes == dict.fromkeys(codes, 0), procs.describe()
    return npz


def wait_all(procs, names, timeout):
    deadline = time.monotonic() + timeout
    return {n: procs.wait(n, max(0.1, deadline - time.monotonic())) for n in names}


@pytest.fixture
def override_file(tmp_path):
    """A params file changing parameters of the plant, the observer and the controller, so
    the runs also check that every node really reads its parameters from the files."""
    path = tmp_path / 'override.yaml'
    path.write_text(
        '/**:\n'
        '  ros__parameters:\n'
        '    disturbance: {seed: 7, force_amplitude: [0.5, 0.4]}\n'
        '    controller:\n'
        '      dob: {gain: [150.0, 180.0], form: paper}\n'
        '    impedance: {stiffness: [350.0, 420.0]}\n')
    return path


# ----------------------------------------------------------------------------- helpers, URDF

def test_message_helpers_reject_nan_inf_and_wrong_length():
    from uam_control.ros import common as c
    stamp = c.tick_stamp(7, 1_000_000)
    assert c.stamp_tick(stamp, 1_000_000) == 7 and (stamp.sec, stamp.nanosec) == (0, 7_000_000)
    msg = c.joint_state_msg(stamp, c.JOINT_NAMES, [0.1, 0.2, 0.3], [1.0, 2.0, 3.0])
    v = c.joint_state_arrays(msg, c.JOINT_NAMES, ('position', 'velocity'), '/joint_states')
    assert v['position'].tolist() == [0.1, 0.2, 0.3]
    for bad in ([0.1, math.nan, 0.3], [0.1, math.inf, 0.3], [0.1, 0.2]):
        with pytest.raises(c.MessageError, match='finite|expected 3'):
            c.joint_state_msg(stamp, c.JOINT_NAMES, bad)
    msg.position[1] = math.nan
    with pytest.raises(c.MessageError, match=r'/joint_states\.position: values must be finite'):
        c.joint_state_arrays(msg, c.JOINT_NAMES, ('position',), '/joint_states')
    msg.name = ['joint_1', 'joint_3', 'joint_9']
    with pytest.raises(c.MessageError, match='joint names'):
        c.joint_state_arrays(msg, c.JOINT_NAMES, ('position',), '/joint_states')
    # the joints in another order: matched by name
    msg.name = ['joint_1', 'joint_3', 'joint_2']
    msg.position = [0.1, 0.3, 0.2]
    got = c.joint_state_arrays(msg, c.JOINT_NAMES, ('position',), '/joint_states')
    assert got['position'].tolist() == [0.1, 0.2, 0.3]
    w = c.wrench_msg(stamp, [1.5, -2.5])
    assert c.wrench_xz(w, '/w').tolist() == [1.5, -2.5]
    w.wrench.force.z = math.inf
    with pytest.raises(c.MessageError, match='/w'):
        c.wrench_xz(w, '/w')
    with pytest.raises(c.MessageError, match='not a multiple'):
        c.stamp_tick(c.tick_stamp(3, 1_000_000), 3_000_007)
    row = {'q_d': [1, 2, 3], 'X_d': [4, 5], 'qd_d': [0, 0, 0], 'Xd_d': [0, 0],
           'qdd_d': [0, 0, 0], 'Xdd_d': [0, 0]}
    ref = c.reference_arrays(c.reference_msg(stamp, row))
    assert ref['q_d'].tolist() == [1, 2, 3] and ref['X_d'].tolist() == [4, 5]
    st = c.labelled_msg('fontsm_dob', c.CONTROLLER_STATE_FIELDS,
                        {n: np.arange(k, dtype=float) for n, k in c.CONTROLLER_STATE_FIELDS})
    assert st.layout.dim[1].label.startswith('k,t,X_d.x,X_d.z,X_r.x')
    label, back = c.labelled_arrays(st, c.CONTROLLER_STATE_FIELDS, '/s')
    assert label == 'fontsm_dob' and back['q_d'].tolist() == [0, 1, 2]
    st.data = st.data[:-1]
    with pytest.raises(c.MessageError, match='expected 20'):
        c.labelled_arrays(st, c.CONTROLLER_STATE_FIELDS, '/s')


@pytest.mark.unit
def test_shipped_urdf_is_the_generator_output(repo_root):
    from uam_control.ros.urdf import default_urdf
    shipped = (repo_root / 'urdf' / 'uam_arm.urdf').read_text()
    assert shipped == default_urdf(), (
        'urdf/uam_arm.urdf is stale: regenerate it with '
        '`python -m uam_control.ros.urdf -o urdf/uam_arm.urdf`')


def _rot_axis(axis, angle):
    """Rotation matrix about a unit axis (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _rpy(r, p, y):
    return _rot_axis([0, 0, 1], y) @ _rot_axis([0, 1, 0], p) @ _rot_axis([1, 0, 0], r)


def _urdf_fk(root, q, base='body', tip='gripper'):
    """Compose the joint origins and rotations from ``base`` to ``tip`` (4x4)."""
    joints = {j.find('child').get('link'): j for j in root.findall('joint')}
    chain = []
    link = tip
    while link != base:
        j = joints[link]
        chain.append(j)
        link = j.find('parent').get('link')
    T = np.eye(4)
    qi = iter(q)
    for j in reversed(chain):
        o = j.find('origin')
        A = np.eye(4)
        A[:3, :3] = _rpy(*map(float, o.get('rpy').split()))
        A[:3, 3] = list(map(float, o.get('xyz').split()))
        if j.get('type') == 'revolute':
            R = np.eye(4)
            R[:3, :3] = _rot_axis(list(map(float, j.find('axis').get('xyz').split())), next(qi))
            A = A @ R
        T = T @ A
    return T


@pytest.mark.unit
def test_urdf_fk_matches_the_arm_model():
    """The gripper point of the URDF chain (body frame) is ArmModel.fk at random angles, the
    chain lies in the x-z plane, and masses and joint limits are those of the config."""
    from uam_control.ros.urdf import make_urdf
    cfg = load_config(profile=None)
    root = ET.fromstring(make_urdf(cfg))
    model = ArmModel(cfg.arm)
    rng = np.random.default_rng(3)
    lo, hi = np.array(cfg.arm.joint_lower), np.array(cfg.arm.joint_upper)
    for q in rng.uniform(lo - 0.5, hi + 0.5, size=(50, 3)):
        p = _urdf_fk(root, q)[:3, 3]
        x, z = model.fk(q)
        assert p == pytest.approx([x, 0.0, z], abs=1e-12)
    # base_link (REP 103, z up) sees the body frame's gravity (+z body) pointing down
    T = _urdf_fk(root, [], base='base_link', tip='body')
    assert (T[:3, :3] @ [0, 0, 1]) == pytest.approx([0, 0, -1])
    masses = {ln.get('name'): float(ln.find('inertial/mass').get('value'))
              for ln in root.findall('link') if ln.find('inertial') is not None}
    assert [masses[f'link_{i}'] for i in (1, 2, 3)] == list(cfg.arm.link_masses)
    assert masses['gripper'] == cfg.arm.gripper_mass
    limits = [root.find(f"joint[@name='joint_{i}']/limit") for i in (1, 2, 3)]
    assert [float(lim.get('lower')) for lim in limits] == list(cfg.arm.joint_lower)
    assert [float(lim.get('effort')) for lim in limits] == list(cfg.transmission.torque_limit)


# ----------------------------------------------------------------------------- real runs

@pytest.mark.ros
@pytest.mark.slow
def test_lockstep_separate_processes_equal_simulate(procs, tmp_path, override_file):
    """Four processes (paper-form DOB, so /ee_accel is on the loop too) give simulate()'s numbers."""
    case, ctrl, duration = 'case2', 'fontsm_dob', 0.3
    npz = run_separate_lockstep(procs, default_files(override_file), tmp_path / 'run.npz', case, ctrl, duration)
    cfg = load_config(override_file)
    assert cfg.controller.dob.form == 'paper' and cfg.disturbance.seed == 7
    _, extras, meta = assert_same_as_simulate(npz, cfg, case, ctrl, duration)
    assert meta['mode'] == 'lockstep'
    assert extras['cmd_tick'].tolist() == list(range(301))   # every tick had its own command
    assert 'run complete' in procs.stderr('controller')


@pytest.fixture
def realism_file(tmp_path):
    """Every realism item switched on (docs/decisions.md §18), values of config/realistic.yaml."""
    path = tmp_path / 'realism.yaml'
    path.write_text(
        '/**:\n'
        '  ros__parameters:\n'
        '    sensing: {joint_encoder_bits: 14, joint_encoder_noise: 1.0e-4, motor_encoder_bits: 14,\n'
        '              motor_encoder_noise: 1.0e-4, velocity_cutoff: 100.0, force_noise: [0.01, 0.01],\n'
        '              force_bias: [0.05, 0.05], accel_noise: [0.01, 0.01]}\n'
        '    actuation: {delay: 2, torque_constant_error: 0.03}\n'
        '    model_error: {inertial: 0.1, compliance: 0.2}\n'
        '    controller:\n'
        '      dob: {form: paper}\n')
    return path


@pytest.mark.ros
@pytest.mark.slow
def test_lockstep_separate_with_every_realism_item_equals_simulate(procs, tmp_path, realism_file):
    """Model error, sensors (noise, quantisation, differentiated velocity, force bias,
    accelerometer noise) and actuators (delay, torque-constant error) all on: the processes
    give simulate()'s numbers exactly, the measured signals too."""
    case, ctrl, duration = 'case2', 'fontsm_dob', 0.3
    npz = run_separate_lockstep(procs, default_files(realism_file), tmp_path / 'run.npz', case, ctrl, duration)
    cfg = load_config(realism_file)
    got, _, _ = assert_same_as_simulate(npz, cfg, case, ctrl, duration)
    assert not np.array_equal(got.q_meas, got.q) and not np.array_equal(got.F_e_meas, got.F_e)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('case, ctrl', [('case1', 'pd_leso'), ('case2', 'fontsm')])
def test_lockstep_composed_equals_simulate(procs, tmp_path, case, ctrl):
    duration = 0.25
    npz = tmp_path / 'run.npz'
    procs.start('composed', node_argv('composed', default_files(), case=case, duration=duration,
                                      log_npz=npz, **{'controller.algorithm': ctrl}))
    assert procs.wait('composed', RUN_TIMEOUT) == 0, procs.describe()
    assert_same_as_simulate(npz, load_config(), case, ctrl, duration)
    err = procs.stderr('composed')
    assert '[observer]' not in err      # FONTSM and PD-LESO run without the DOB
    for node in ('plant', 'planner', 'controller'):
        assert f'[{node}]: run complete' in err


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('intra', [True, False], ids=['in-process', 'over-dds'])
def test_composed_paper_form_dob_equals_simulate_both_ways(procs, tmp_path, override_file, intra):
    """The composed process with the paper-form DOB (/ee_accel on the loop): its messages
    handed over in-process (the default) or all over DDS, simulate()'s numbers either way."""
    case, ctrl, duration = 'case2', 'fontsm_dob', 0.25
    npz = tmp_path / 'run.npz'
    argv = node_argv('composed', default_files(override_file), case=case, duration=duration,
                     log_npz=npz, **{'controller.algorithm': ctrl})
    if not intra:
        argv.insert(argv.index('--ros-args'), '--no-intra-process')
    procs.start('composed', argv)
    assert procs.wait('composed', RUN_TIMEOUT) == 0, procs.describe()
    assert_same_as_simulate(npz, load_config(override_file), case, ctrl, duration)
    err = procs.stderr('composed')
    counts = [line for line in err.splitlines() if '[plant]: published' in line]
    assert counts and '"/ee_accel": 251' in counts[0], counts


@pytest.mark.ros
@pytest.mark.slow
def test_realtime_composed_counts_commands(procs, tmp_path):
    """Real time: the plant steps on the wall clock and accounts for every tick."""
    from uam_control.ros.common import load_run_log
    duration = 0.3
    npz = tmp_path / 'rt.npz'
    procs.start('composed', node_argv('composed', default_files(), case='case2', mode='realtime',
                                      duration=duration, log_npz=npz,
                                      **{'controller.algorithm': 'fontsm_dob'}))
    assert procs.wait('composed', RUN_TIMEOUT) == 0, procs.describe()
    result, extras, meta = load_run_log(npz)
    n = meta['ticks']
    assert n == 301 and meta['mode'] == 'realtime'
    assert meta['on_time'] + meta['missing'] == n - 1      # ticks 1..N-1 (0: the handshake)
    assert np.all(np.isfinite(result.q)) and np.all(np.isfinite(result.tau))
    k = np.arange(n)
    assert np.all(extras['cmd_tick'] <= k) and extras['cmd_tick'][0] == 0
    assert 0.0 <= meta['within_1ms'] <= 1.0 and meta['overruns'] >= 0
    # paced by the wall clock: never faster than real time (a lockstep plant would not wait)
    assert meta['wall_time'] >= 0.95 * meta['sim_time']


@pytest.mark.ros
@pytest.mark.slow
def test_killed_peer_ends_the_run_with_a_timeout(procs, tmp_path):
    """Killing the controller mid-run: the plant stops with exit 3 naming the missing
    command within the lockstep timeout, and the others stop too (no hang)."""
    files = default_files()
    common = dict(case='case2', lockstep_timeout=1.0)
    procs.start('planner', node_argv('planner', files, **common))
    procs.start('controller', node_argv('controller', files, **{'controller.algorithm': 'fontsm'},
                                        **common))
    procs.start('plant', node_argv('plant', files, duration=5.0, log_npz=tmp_path / 'x.npz', **common))
    procs.wait_for_output('plant', 'running', RUN_TIMEOUT)
    os.kill(procs.procs['controller'].pid, signal.SIGKILL)
    t0 = time.monotonic()
    assert procs.wait('plant', 30) == 3
    assert time.monotonic() - t0 < 15
    err = procs.stderr('plant')
    assert 'lockstep timeout: no /effort_command stamped tick' in err and 'within 1 s' in err
    assert procs.wait('planner', 30) in (3, 4)   # told by /run_status, or its own timeout
    assert not (tmp_path / 'x.npz').exists()


class _OkContext:
    def ok(self):
        return True


class _Periodic:
    """A stand-in for the real-time plant of a composed process: a deadline every
    ``period`` s; each step posts a message whose delivery (the rest of the loop) takes
    ``work`` s."""

    def __init__(self, bus, period, work, steps):
        self.bus, self.period, self.work, self.steps = bus, period, work, steps
        self.context = _OkContext()
        self.exit_code = None
        self.t_next = time.monotonic() + period
        self.late = []
        bus.add('/loop', lambda msg: time.sleep(self.work))

    def deadline(self):
        return self.t_next if self.exit_code is None else None

    def on_deadline(self, now):
        self.late.append(now - self.t_next)
        self.t_next += self.period
        self.bus.post('/loop', None)
        if len(self.late) >= self.steps:
            self.exit_code = 0

    def check(self, now):
        pass


class _SleepingExecutor:
    def add_node(self, node):
        pass

    def spin_once(self, timeout_sec):
        time.sleep(timeout_sec)


@pytest.mark.ros
def test_spin_loop_wakes_at_the_deadline_after_in_process_deliveries():
    """Composed real time: the wait after delivering a tick's messages ends at the next
    deadline. (It used to wait a full period computed before the deliveries: every tick
    started late by the loop's own work, 0.5 ms of 1 ms composed, and the schedule slipped
    into overruns.)"""
    import rclpy
    from uam_control.ros.common import LocalBus, spin_nodes
    started = not rclpy.ok()
    if started:
        rclpy.init()
    try:
        node = _Periodic(LocalBus(), period=0.02, work=0.012, steps=25)
        assert spin_nodes([node], executor=_SleepingExecutor()) == 0
    finally:
        if started:
            rclpy.shutdown()
    late = sorted(node.late)
    # before the fix each step came about `work` (12 ms) after its deadline
    assert late[len(late) // 2] < 0.004, late


@pytest.mark.ros
def test_planner_latches_the_run_and_one_held_point_past_the_plan():
    """A run longer than the plan: /plan holds the plan's ticks and one held point, and every
    tick of the run then gets exactly what simulate() samples (its grid over the run)."""
    import rclpy
    from rclpy.parameter import Parameter

    from uam_control.config import load_config
    from uam_control.ros.messages import PlanTable, plan_msg
    from uam_control.ros.planner_node import PlannerNode
    from uam_control.trajectory import case_plan
    cfg = load_config()
    dt = cfg.simulation.dt
    T = cfg.case_params('case2').duration
    started = not rclpy.ok()
    if started:
        rclpy.init()
    try:
        node = PlannerNode(parameter_overrides=[Parameter('case', value='case2'),
                                                Parameter('duration', value=T + 2.0)])
        grid = node.grid
        # /reference of every tick, past the grid too (a plant told a longer duration)
        K = int(round(T / dt)) + 1
        beyond = (K - 1, K, K + 1, K + 2, 3 * K, 5 * K + 17)
        rows = {k: node._row(k) for k in beyond}
        node.destroy_node()
    finally:
        if started:
            rclpy.shutdown()
    K = int(round(T / dt)) + 1
    N = int(round((T + 2.0) / dt)) + 1
    assert grid.t.shape == (K + 1,)             # not N points
    table = PlanTable(plan_msg(grid))
    ref = case_plan(cfg, 'case2').sample_grid(dt, (N - 1) * dt)    # what simulate() uses
    for k in (0, K // 2, K - 1, K, K + 1, N - 1):
        row = table.row(k)
        for f in ('X_d', 'Xd_d', 'Xdd_d', 'q_d', 'qd_d', 'qdd_d'):
            assert np.array_equal(row[f], getattr(ref, f)[k]), (k, f)
    plan = case_plan(cfg, 'case2')
    for k, row in rows.items():
        s = plan.sample(k * dt)
        for f in ('X_d', 'Xd_d', 'Xdd_d', 'q_d', 'qd_d', 'qdd_d'):
            assert np.array_equal(row[f], getattr(s, f)), (k, f)


_STAND_IN = '''
import sys, time
import rclpy
rclpy.init()
node = rclpy.create_node(sys.argv[1])
deadline = time.monotonic() + 90
while time.monotonic() < deadline:   # until it sees the planner (discovery both ways, under load)
    if 'planner' in node.get_node_names():
        break
    time.sleep(0.1)
else:
    sys.exit('stand-in: the planner never showed up in the graph')
time.sleep(float(sys.argv[2]))       # then long enough for the planner's look (once a second)
node.destroy_node()
rclpy.try_shutdown()
'''


@pytest.mark.ros
@pytest.mark.slow
def test_a_planner_serving_the_plan_ends_when_the_run_has_left_without_its_done(procs):
    """The planner ends on the run's 'done'. A 'done' that never reaches it (the plant's status
    writer matched its reader too late, under load: seen once in CI) must not keep it up
    forever: once the plant, observer and controller have left the graph for
    lockstep_timeout s it ends, 0, saying why. A stand-in named 'plant' stays 3 s after it
    sees the planner in the graph, and sends nothing."""
    procs.start('planner', node_argv('planner', default_files(), case='case1', mode='lockstep',
                                     lockstep_timeout=1.0))
    procs.start('plant', [sys.executable, '-c', _STAND_IN, 'plant', '3'])
    assert procs.wait('plant', RUN_TIMEOUT) == 0, procs.describe()
    # (the stand-in's node leaves the graph before its process has ended, by an amount this
    # test cannot see: no lower bound on the planner's wait is derivable from here; its own
    # line says it waited lockstep_timeout)
    assert procs.wait('planner', 30) == 0, procs.describe()
    err = procs.stderr('planner')
    assert 'no done on /run_status, but controller, observer, plant have left the graph 1 s ago' \
        in err, err
    assert 'run complete (its end seen in the graph' in err, err
