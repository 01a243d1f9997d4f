"""uam-analyze and the sessions uam-case records: from the recording alone, the run's numbers.

One short ``uam-case`` run (case 2, FONTSM-DOB, 0.3 s, separate processes, lockstep) is
recorded once for the module and checked: its analysis equals the in-process simulate()
(every signal, and so every metric); every message published on the stack's topics is in
the recording exactly once (one per tick on the per-tick topics); replayed and recorded
again it gives the same messages, and the same analysis. Then the crashes: the recorder
killed with SIGKILL mid-run (the run fails naming it; the file is still read and analysed,
cut short) and ``uam-case`` interrupted with SIGINT (every process ends; the recording is
finished, marked cut short, and rosbags reads it). A real-time session is checked against
the plant's own log (what the plant applied, tick by tick).
"""
from __future__ import annotations

import json
import os
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uam_control import mcap_io

LAUNCHER = [sys.executable, '-m', 'uam_control.tools.launcher']
ANALYZE = [sys.executable, '-m', 'uam_control.tools.analyze']
RUN_TIMEOUT = 180.0
STARTUP = 90.0
CASE, CTRL, DURATION = 'case2', 'fontsm_dob', 0.3
TICKS = 301
PER_TICK = ('/clock', '/joint_states', '/motor_states', '/contact_wrench', '/ee_accel',
            '/disturbance', '/base_accel', '/reference', '/disturbance_estimate',
            '/effort_command', '/controller_state')


def _pid_of(text: str, node: str) -> int | None:
    m = re.search(rf'started {node} \(pid (\d+)\)', text)
    return int(m.group(1)) if m else None


def _alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """The module's uam-case run: (out dir, session.mcap, launcher stdout, stderr)."""
    from rosproc import ProcessGroup
    base = tmp_path_factory.mktemp('recorded')
    # what the ros_env fixture gives (that one is per test)
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0')
    group = ProcessGroup(base / 'procs', env=env)
    out = base / 'out'
    try:
        group.start('uam-case', LAUNCHER + ['--case', CASE, '--controller', CTRL, '--duration',
                                            str(DURATION), '--no-plots', '--out', str(out)])
        code = group.wait('uam-case', RUN_TIMEOUT)
        stdout, stderr = group.stdout('uam-case'), group.stderr('uam-case')
        assert code == 0, group.describe()
    finally:
        group.close()
    return out, out / f'{CASE}_{CTRL}' / 'session.mcap', stdout, stderr


# ----------------------------------------------------------------------------- the session

@pytest.mark.ros
@pytest.mark.cli
@pytest.mark.slow
def test_analysis_of_the_recording_equals_simulate(recorded, tmp_path, procs):
    """Rebuilt from the recording alone, the run is simulate()'s: every signal equal (so the
    metrics too, to 1e-12); the CLI writes the same numbers and the figures."""
    from uam_control.config import load_config
    from uam_control.metrics import case_metrics
    from uam_control.tools.analyze import load_session
    from uam_sim.simulate import simulate

    _, path, _, _ = recorded
    a = load_session(path)
    assert not a.cut_short, a.cut_reasons
    assert a.ticks == a.expected_ticks == TICKS and a.first_tick == 0 and not a.duplicates
    ref = simulate(load_config(), case=CASE, controller=CTRL, duration=DURATION)
    worst = {f: float(np.max(np.abs(getattr(a.result, f) - getattr(ref, f))))
             for f in ref.ARRAY_FIELDS}
    assert all(d <= 1e-9 for d in worst.values()), worst
    want = case_metrics(ref)
    assert a.metrics.keys() == want.keys()
    assert all(abs(a.metrics[k] - want[k]) <= 1e-12 * max(1.0, abs(want[k])) for k in want)
    s = a.session
    assert (s['case'], s['controller'], s['mode'], s['processes']) == (CASE, CTRL, 'lockstep',
                                                                      'separate')
    assert s['seed'] == load_config().disturbance.seed and s['ticks'] == TICKS
    assert s['parameters']['controller']['algorithm'] == CTRL and s['package_version']
    assert a.run['run_status'] == 'done' and a.run['resent'] == 0

    out = tmp_path / 'analysis'
    procs.start('analyze', ANALYZE + [str(path), '--out', str(out)])
    assert procs.wait('analyze', 120) == 0, procs.describe()
    rows = json.loads((out / 'metrics.json').read_text())
    assert len(rows) == 1 and rows[0]['cut_short'] is False and rows[0]['ticks'] == TICKS
    assert all(abs(rows[0][k] - want[k]) <= 1e-12 * max(1.0, abs(want[k])) for k in want)
    assert (out / 'metrics.md').is_file() and (out / 'metrics.csv').is_file()
    assert len(list((out / 'figures').glob('case2_fig*.png'))) >= 4
    assert '| FONTSM-DOB |' in procs.stdout('analyze')
    err = procs.stderr('analyze')
    assert 'analysed in' in err and 'CUT SHORT' not in err and 'read in' in err


@pytest.mark.ros
@pytest.mark.cli
@pytest.mark.slow
def test_every_message_published_is_recorded_once(recorded):
    """Published (the nodes' counts) == recorded, per topic; one message per tick on the
    per-tick topics, each tick once; rosbags reads the same."""
    out, path, _, stderr = recorded
    row = json.loads((path.parent / 'metrics.json').read_text())
    published, recorded_counts = row['published'], row['recorded']
    print('\ntopic: published / recorded\n' + '\n'.join(
        f'  {t}: {published.get(t)} / {recorded_counts.get(t)}' for t in sorted(recorded_counts)))
    assert set(PER_TICK) <= set(published)
    for t, n in published.items():
        assert recorded_counts.get(t) == n, (t, n, recorded_counts.get(t))
    for t in PER_TICK:
        assert published[t] == TICKS, t
    assert published['/plan'] == 1
    assert published['/run_status'] == 5        # 'ready' from four nodes, the plant's 'done'
    assert published['/plant_status'] == 5      # ticks 0, 100, 200, 300 and the end
    assert row['run']['ticks'] == TICKS and row['recording'] == str(path)

    info = mcap_io.scan(path)
    assert info.complete and not info.cut_short
    end = mcap_io.decode_values(info.metadata['uam_recording'])
    assert end['run_status'] == 'done' and end['expect_done'] is True
    stamps = {t: [] for t in PER_TICK}
    for m, msg in mcap_io.decoded_messages(path, PER_TICK):
        if m.topic == '/controller_state':
            stamps[m.topic].append(int(msg.data[0]))
        else:
            st = msg.clock if m.topic == '/clock' else msg.header.stamp
            stamps[m.topic].append((st.sec * 10**9 + st.nanosec) // 10**6)
    for t, ks in stamps.items():
        assert ks == list(range(TICKS)), t      # each tick once, in order
    from rosbags.highlevel import AnyReader
    with AnyReader([path]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == info.message_counts


@pytest.mark.ros
@pytest.mark.slow
def test_replayed_session_recorded_again_is_the_same(recorded, procs, tmp_path):
    """uam-replay of the session, recorded again: the same messages on every stack topic, in
    the same order, and (with the session record) the same analysis."""
    from uam_control.ros.recorder import recorder_arguments
    from uam_control.tools.analyze import load_session

    _, path, _, _ = recorded
    original = load_session(path)
    again = tmp_path / 'again.mcap'
    topics = sorted(set(original.counts) - {'/rosout'})
    procs.start('recorder', [sys.executable, '-m', 'uam_control.ros.recorder']
                + recorder_arguments(again, session=original.session, topics=topics))
    procs.wait_for_output('recorder', 'recording to', STARTUP)
    procs.start('replay', [sys.executable, '-m', 'uam_control.ros.replay', str(path), '--live',
                           '--topics', *topics, '--wait-for-subscribers', '60', '--delay', '1'])
    assert procs.wait('replay', STARTUP + 30) == 0, procs.describe()
    procs.procs['recorder'].send_signal(signal.SIGINT)
    assert procs.wait('recorder', 30) == 0

    def payloads(p):
        out = {}
        for m in mcap_io.RecordingReader(p).messages():
            out.setdefault(m.topic, []).append(m.data)
        return out
    src, got = payloads(path), payloads(again)
    for t in topics:
        assert got.get(t) == src[t], (t, len(got.get(t, [])), len(src[t]))
    b = load_session(again)
    assert b.ticks == TICKS and b.metrics == original.metrics
    for f in b.result.ARRAY_FIELDS:
        assert np.array_equal(getattr(b.result, f), getattr(original.result, f)), f


# ----------------------------------------------------------------------------- no ROS

@pytest.mark.cli
def test_bad_input_exits_2_with_one_message(tmp_path, capsys):
    from uam_control.tools.analyze import main
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    foreign = tmp_path / 'foreign.mcap'
    with mcap_io.SessionWriter(foreign, session={'note': 'no case here'}):
        pass
    bare = tmp_path / 'bare.mcap'
    with mcap_io.SessionWriter(bare):
        pass
    empty = tmp_path / 'empty'
    empty.mkdir()
    for f, message in ((tmp_path / 'missing.mcap', 'no such file'), (junk, 'not an MCAP file'),
                       (foreign, 'not a session of this stack'),
                       (bare, 'not a session of this stack'),
                       (empty, 'a folder without any .mcap recording')):
        assert main([str(f), '--out', str(tmp_path / 'out')]) == 2
        err = capsys.readouterr().err
        assert message in err and str(f) in err and 'Traceback' not in err, err
    assert not (tmp_path / 'out').exists()


@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.ros
def test_a_folder_is_analysed_as_the_sessions_in_it(recorded, tmp_path, capsys):
    """uam-case's output folder given instead of its files: the same report as the file."""
    from uam_control.tools.analyze import main, session_files
    out, path, _, _ = recorded
    assert session_files([out]) == [path]
    assert main([str(path), '--out', str(tmp_path / 'file'), '--no-plots']) == 0
    by_file = capsys.readouterr().out
    assert main([str(out), '--out', str(tmp_path / 'folder'), '--no-plots']) == 0
    by_folder = capsys.readouterr().out
    assert by_folder == by_file and CTRL.replace('_', '-').upper()[:5] in by_folder.upper()


@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.ros
def test_a_session_of_an_older_version_takes_the_parameters_added_since_at_their_defaults(
        recorded, tmp_path):
    """A session recorded before a parameter and a case section existed (its record lacks
    them): analysed with this version's defaults, the same bits as the run itself, and said
    so. A parameter it has with a value not valid still fails the analysis."""
    from sessions import rewrite
    from uam_control.tools.analyze import AnalysisError, load_session
    _, path, _, _ = recorded
    full = load_session(path)
    session = mcap_io.read_session(path)
    del session['parameters']['reference']['compensation_time_constant']
    del session['parameters']['hover']
    old = load_session(rewrite(path, tmp_path / 'old.mcap', session=session))
    for f in full.result.ARRAY_FIELDS:
        assert np.array_equal(getattr(old.result, f), getattr(full.result, f)), f
    assert old.metrics == full.metrics and not old.cut_short
    said = [w for w in old.warnings if 'analysed with their defaults' in w]
    assert len(said) == 1 and said[0].endswith('lacks 2 parameters of this version, analysed '
                                               'with their defaults: reference.compensation_'
                                               'time_constant, hover'), old.warnings
    session['parameters']['simulation']['dt'] = -1.0
    with pytest.raises(AnalysisError, match='simulation.dt = -1.0'):
        load_session(rewrite(path, tmp_path / 'bad.mcap', session=session))


@pytest.mark.slow
@pytest.mark.ros
def test_a_tick_recorded_again_counts_once_and_a_short_joint_field_is_named(recorded, tmp_path):
    """Messages of a tick recorded twice, the second time with other values (a re-send
    after a change): the first of each tick is the one analysed, the same bits as the run
    itself, and the copies are counted per topic. A /joint_states message with two
    positions fails the analysis with the topic's name, not a numpy error."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from sessions import rewrite
    from uam_control.tools.analyze import AnalysisError, load_session
    _, path, _, _ = recorded
    full = load_session(path)

    copies = {'/joint_states': 0, '/effort_command': 0}

    def tick(msg):
        return round((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9) / 1e-3)

    def again(m):
        if m.topic not in copies:
            return None
        msg = deserialize_message(m.data, JointState)
        if tick(msg) % 7:
            return None
        copies[m.topic] += 1
        msg.effort = [1e3 + x for x in msg.effort]
        msg.position = [x - 1.0 for x in msg.position]
        return [m.data, serialize_message(msg)]

    twice = load_session(rewrite(path, tmp_path / 'twice.mcap', change=again))
    for f in full.result.ARRAY_FIELDS:
        assert np.array_equal(getattr(twice.result, f), getattr(full.result, f)), f
    assert twice.metrics == full.metrics and twice.run == full.run
    assert copies == {'/joint_states': 43, '/effort_command': 43}     # ticks 0, 7, ... 294
    assert twice.duplicates == copies, twice.duplicates
    assert (f"messages of a tick recorded again (re-sent), counted once: /effort_command "
            f"{copies['/effort_command']}, /joint_states {copies['/joint_states']}"
            in twice.warnings), twice.warnings

    def short(m):
        if m.topic != '/joint_states':
            return None
        msg = deserialize_message(m.data, JointState)
        if tick(msg) != 100:
            return None
        msg.position = list(msg.position[:2])
        return serialize_message(msg)

    with pytest.raises(AnalysisError, match='/joint_states position: expected 3 values'):
        load_session(rewrite(path, tmp_path / 'short.mcap', change=short))


@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.ros
def test_a_truncated_session_is_analysed_and_reported_cut_short(recorded, tmp_path, capsys):
    """The file of a recorder killed mid-chunk (here: the session, rewritten in small chunks,
    cut at 85 %): analysed over its complete ticks, said to be cut short; the ticks it has
    equal the whole run's."""
    from uam_control.tools.analyze import load_session, main
    _, path, _, _ = recorded
    full = load_session(path)
    small = tmp_path / 'small_chunks.mcap'
    mcap_io.recover(path, small, chunk_size=16384)
    cut = tmp_path / 'cut.mcap'
    data = small.read_bytes()
    cut.write_bytes(data[:int(len(data) * 0.85)])   # (the first chunk holds /plan: 0.56 MB)
    a = load_session(cut)
    assert a.cut_short and not a.complete and 0 < a.ticks < TICKS
    assert any('no summary' in r for r in a.cut_reasons)
    for f in a.result.ARRAY_FIELDS:
        assert np.array_equal(getattr(a.result, f), getattr(full.result, f)[:a.ticks]), f
    assert main([str(cut), '--out', str(tmp_path / 'out'), '--no-plots']) == 0
    err = capsys.readouterr().err
    assert 'CUT SHORT' in err and 'no summary' in err


# ----------------------------------------------------------------------------- crashes

def _wait_running(procs, out_run: Path, what: str):
    """Wait until the plant of the launcher's run is running; return the pid of ``what``."""
    plant_log = out_run / 'logs' / 'plant.err'
    deadline = time.monotonic() + RUN_TIMEOUT
    pid = None
    while time.monotonic() < deadline:
        pid = pid or _pid_of(procs.stderr('uam-case'), what)
        if pid and plant_log.is_file() and 'running' in plant_log.read_text():
            return pid
        assert procs.procs['uam-case'].poll() is None, procs.describe()
        time.sleep(0.05)
    pytest.fail('the run did not start\n' + procs.describe())


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_killed_recorder_fails_the_run_and_leaves_an_analysable_file(procs, tmp_path):
    out = tmp_path / 'out'
    run = out / 'case1_fontsm'
    procs.start('uam-case', LAUNCHER + ['--case', 'case1', '--controller', 'fontsm',
                                        '--duration', '3', '--no-plots', '--out', str(out)])
    pid = _wait_running(procs, run, 'recorder')
    # until more than 100 ticks are on disk (chunks the recorder flushed): judged on the file,
    # not on a wall-clock sleep, which a loaded machine's slower lockstep run would not fill
    deadline = time.monotonic() + RUN_TIMEOUT
    while time.monotonic() < deadline:
        # every per-tick topic (a tick is complete with all of them): > 100 each
        counts = mcap_io.scan(run / 'session.mcap').message_counts if (run / 'session.mcap').is_file() else {}
        per_tick = [n for t, n in counts.items()
                    if t not in ('/plan', '/run_status', '/rosout', '/parameter_events', '/plant_status')]
        if per_tick and min(per_tick) > 110:
            break
        assert procs.procs['uam-case'].poll() is None, procs.describe()
        time.sleep(0.1)
    os.kill(pid, signal.SIGKILL)
    t0 = time.monotonic()
    assert procs.wait('uam-case', 60) == 1
    assert time.monotonic() - t0 < 30
    err = procs.stderr('uam-case')
    assert 'the recorder was killed by SIGKILL' in err, err
    assert str(run / 'session.mcap') in err
    for name in ('planner', 'controller', 'plant'):
        assert not _alive(_pid_of(err, name)), name

    path = run / 'session.mcap'
    info = mcap_io.scan(path)
    assert not info.complete and info.message_counts.get('/joint_states', 0) > 100
    procs.start('analyze', ANALYZE + [str(path), '--out', str(tmp_path / 'a'), '--no-plots'])
    assert procs.wait('analyze', 120) == 0, procs.describe()
    err = procs.stderr('analyze')
    assert 'CUT SHORT' in err and 'no summary' in err
    row, = json.loads((tmp_path / 'a' / 'metrics.json').read_text())
    assert row['cut_short'] is True and 100 < row['ticks'] < 3001 and np.isfinite(row['rmse_x'])


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_interrupted_uam_case_ends_everything_and_finishes_the_recording(procs, tmp_path):
    out = tmp_path / 'out'
    run = out / 'case2_fontsm_dob'
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm_dob',
                                        '--duration', '3', '--no-plots', '--out', str(out)])
    _wait_running(procs, run, 'plant')
    time.sleep(0.5)
    os.kill(procs.procs['uam-case'].pid, signal.SIGINT)
    t0 = time.monotonic()
    assert procs.wait('uam-case', 60) == 130
    assert time.monotonic() - t0 < 30
    err = procs.stderr('uam-case')
    assert 'interrupted' in err and 'cut short' in err
    for name in ('recorder', 'planner', 'observer', 'controller', 'plant'):
        assert not _alive(_pid_of(err, name)), name

    path = run / 'session.mcap'
    info = mcap_io.scan(path)
    assert info.complete and info.cut_short
    end = mcap_io.decode_values(info.metadata['uam_recording'])
    assert end['cut_short'] is True and end['end_reason'] == 'SIGINT'
    # each node interrupted while the run was on told the others so (the last one recorded)
    status = end['run_status']
    assert status.startswith('failed ') and status.endswith(
        ': interrupted by SIGINT while the run was on'), status
    from rosbags.highlevel import AnyReader
    with AnyReader([path]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == info.message_counts
    procs.start('analyze', ANALYZE + [str(path), '--out', str(tmp_path / 'a'), '--no-plots'])
    assert procs.wait('analyze', 120) == 0, procs.describe()
    err = procs.stderr('analyze')
    assert 'CUT SHORT' in err and 'marked it cut short' in err and 'of 3001 ticks' in err
    row, = json.loads((tmp_path / 'a' / 'metrics.json').read_text())
    assert row['cut_short'] is True and 1 < row['ticks'] < 3001


@pytest.mark.ros
@pytest.mark.slow
def test_realtime_session_rebuilds_what_the_plant_applied(procs, tmp_path):
    """Real time (composed, zero-order hold): the plant's signals, the torque it applied and
    the command it applied it from are those of its own log (the last tick's command, logged
    but never applied, excepted); so are the controller states the plant received (the
    recording has every one, the plant's depth-10 subscription may have dropped some)."""
    from uam_control.config import config_dir, load_config, to_dict
    from uam_control.metrics import case_metrics
    from uam_control.ros.common import load_run_log
    from uam_control.ros.recorder import recorder_arguments
    from uam_control.tools.analyze import load_session

    path, npz = tmp_path / 'rt.mcap', tmp_path / 'rt.npz'
    cfg = load_config(overrides={'case': 'case2', 'controller.algorithm': 'pd_leso'})
    session = {'case': 'case2', 'controller': 'pd_leso', 'mode': 'realtime',
               'processes': 'composed', 'ticks': TICKS, 'parameters': to_dict(cfg)}
    procs.start('recorder', [sys.executable, '-m', 'uam_control.ros.recorder']
                + recorder_arguments(path, session=session, use_sim_time=True, expect_done=True,
                                     exclude=['/parameter_events']))
    procs.wait_for_output('recorder', 'recording to', STARTUP)
    argv = [sys.executable, '-m', 'uam_sim.ros.composed', '--ros-args']
    for f in (config_dir() / 'uam.yaml', config_dir() / 'profile_tuned.yaml'):
        argv += ['--params-file', str(f)]
    for p in ('case:=case2', 'mode:=realtime', f'duration:={DURATION}', 'use_sim_time:=true',
              'controller.algorithm:=pd_leso', f'log_npz:={npz}', 'wait_for_recorder:=true',
              'wait_for_nodes:=planner,controller'):
        argv += ['-p', p]
    procs.start('composed', argv)
    assert procs.wait('composed', RUN_TIMEOUT) == 0, procs.describe()
    procs.procs['recorder'].send_signal(signal.SIGINT)
    assert procs.wait('recorder', 30) == 0

    a = load_session(path)
    ref, extras, meta = load_run_log(npz)
    assert not a.cut_short, a.cut_reasons
    assert a.ticks == TICKS and a.run['mode'] == 'realtime'
    for f in ('X', 'Xdot', 'F_e', 'q', 'qdot', 'theta', 'disturbance', 'base_accel'):
        assert np.array_equal(getattr(a.result, f), getattr(ref, f)), f
    assert np.array_equal(a.result.tau_applied[:-1], ref.tau_applied[:-1])
    # the command is identified by its saturation: exactly, unless saturated (then several
    # commands give the same torque; any of them is saturated, as the plant's was)
    tau_max = np.array(cfg.transmission.torque_limit)
    sat = np.abs(ref.tau_applied[:-1]) >= tau_max             # tanh is 1.0 there
    got_tau = a.result.tau[:-1]
    # ... and under the plant's safe torque (its command watchdog expired: a loaded machine)
    # the inverse of the saturation, to rounding
    safe = extras['safe_torque'][:-1, None]
    close = np.isclose(got_tau, ref.tau[:-1], rtol=1e-9, atol=1e-12)
    assert np.all((got_tau == ref.tau[:-1]) | (sat & (np.abs(got_tau) >= tau_max))
                  | (safe & (close | sat)))
    assert a.result.meta['safe_torque_ticks'] == int(extras['safe_torque'][:-1].sum())
    for k in a.metrics:
        if k.startswith('sat_frac'):
            assert abs(a.metrics[k] - case_metrics(ref)[k]) <= 1.0 / TICKS + 1e-12, k  # one sample, up to rounding
    got = extras['controller_state_received']
    for f in ('Xd', 'Xr', 'u', 's', 'phi_hat', 'q_ref'):
        assert np.array_equal(getattr(a.result, f)[got], getattr(ref, f)[got]), f
    for key in ('on_time', 'late', 'missing', 'overruns'):
        assert a.run[key] == meta[key], key
    assert 0.0 <= a.run['within_1ms'] <= 1.0 and a.metrics


@pytest.mark.cli
def test_children_import_the_copy_under_test(procs):
    """``python -m`` puts its working directory first on sys.path: children started from the
    repo root would run the source tree, not the copy under test (procs starts them in a
    folder of their own)."""
    from conftest import CODE_DIR
    procs.start('where', [sys.executable, '-m', 'uam_control.tools.analyze', '--help'])
    procs.start('file', [sys.executable, '-c', 'import uam_control; print(uam_control.__file__)'])
    assert procs.wait('where', 60) == 0 and procs.wait('file', 60) == 0
    assert Path(procs.stdout('file').strip()).resolve().parents[1] == CODE_DIR


@pytest.mark.ros
@pytest.mark.cli
@pytest.mark.slow
def test_a_realistic_session_is_analysed_on_the_truth(tmp_path, procs):
    """config/realistic.yaml (model error, sensors, actuators): the plant publishes the truth
    on /ground_truth/*, and the analysis rebuilds the run on it, equal to simulate() (every
    true signal; the applied torque of the last tick, not observable, excepted), with what
    the sensors said as q_meas, qdot_meas, F_e_meas."""
    from uam_control.config import config_dir, load_config
    from uam_control.tools.analyze import load_session
    from uam_sim.simulate import simulate

    realistic = config_dir() / 'realistic.yaml'
    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', CASE, '--controller', CTRL, '--duration', '0.2',
                                        '--params-file', str(realistic), '--no-plots', '--out', str(out)])
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    info = mcap_io.scan(out / f'{CASE}_{CTRL}' / 'session.mcap')
    assert info.message_counts['/ground_truth/joint_states'] == 201
    assert info.message_counts['/ground_truth/contact_wrench'] == 201
    assert info.message_counts['/ground_truth/motor_states'] == 201
    a = load_session(out / f'{CASE}_{CTRL}' / 'session.mcap')
    ref = simulate(load_config(realistic), case=CASE, controller=CTRL, duration=0.2)
    for f in ref.ARRAY_FIELDS + ref.MEASURED_FIELDS:
        got, want = getattr(a.result, f), getattr(ref, f)
        if f == 'tau_applied':
            got, want = got[:-1], want[:-1]
        assert np.max(np.abs(got - want)) <= 1e-12, f
    assert not np.array_equal(a.result.q_meas, a.result.q)
