"""uam-case, the launcher: a real short run, bad arguments, a node killed mid-run, signals.

Its results come from the session it records (session.mcap, analysed by uam-analyze's
load_session); test_analyze.py checks that recording message by message and the crashes
of the recorder and of the launcher itself.

The launcher runs as a subprocess (``python -m uam_control.tools.launcher``, what the
``uam-case`` console script calls) with this session's ROS isolation; every node it starts
inherits the test's process tag, so teardown finds and ends anything left behind.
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

LAUNCHER = [sys.executable, '-m', 'uam_control.tools.launcher']
RUN_TIMEOUT = 180.0


def _pid_of(text: str, node: str) -> int | None:
    m = re.search(rf'started {node} \(pid (\d+)\)', text)
    return int(m.group(1)) if m else None


def _wait_running(procs, plant_log, names=()) -> dict:
    """Wait until the plant of uam-case's run logs ``running``, and the launcher has named
    the pid of each of ``names``; those pids."""
    deadline = time.monotonic() + RUN_TIMEOUT
    while time.monotonic() < deadline:
        pids = {n: _pid_of(procs.stderr('uam-case'), n) for n in names}
        if all(pids.values()) and plant_log.is_file() and 'running' in plant_log.read_text():
            return pids
        assert procs.procs['uam-case'].poll() is None, procs.describe()
        time.sleep(0.05)
    pytest.fail('the run did not start\n' + procs.describe())


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_uam_case_runs_and_writes_the_results(procs, tmp_path):
    from uam_control.config import load_config
    from uam_control.tools.analyze import load_session
    from uam_sim.simulate import simulate

    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm_dob',
                                        '--duration', '0.2', '--out', str(out)])
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    run = out / 'case2_fontsm_dob'
    for f in ('session.mcap', 'metrics.json', 'commands.txt', 'logs/plant.err',
              'logs/controller.err', 'logs/observer.err', 'logs/planner.err', 'logs/recorder.err'):
        assert (run / f).is_file(), f
    for f in ('metrics.md', 'metrics.csv', 'metrics.json'):
        assert (out / f).is_file(), f
    assert len(list((out / 'figures').glob('case2_*.png'))) >= 4
    stdout, stderr = procs.stdout('uam-case'), procs.stderr('uam-case')
    assert '| FONTSM-DOB |' in stdout and 'rmse_x' in stdout
    # (progress lines need the launcher's monitor to discover the plant: not asserted, a
    # 0.2 s run can end before that)
    assert 'discovery LOCALHOST' in stderr and "started plant (pid" in stderr
    rows = json.loads((out / 'metrics.json').read_text())
    assert [(r['case'], r['controller']) for r in rows] == [('case2', 'fontsm_dob')]
    assert rows[0]['speed'] > 0 and np.isfinite(rows[0]['rmse_x'])
    assert rows[0]['recording'] == str(run / 'session.mcap') and rows[0]['cut_short'] is False
    # the launcher's run is a lockstep run too: simulate()'s numbers (auxiliary-form DOB),
    # here as recorded
    session = load_session(run / 'session.mcap')
    assert not session.cut_short and session.ticks == 201
    got = session.result
    ref = simulate(load_config(), case='case2', controller='fontsm_dob', duration=0.2)
    for f in ref.ARRAY_FIELDS:
        assert np.max(np.abs(getattr(got, f) - getattr(ref, f))) <= 1e-9, f
    run_row = json.loads((run / 'metrics.json').read_text())
    assert run_row['published']['/clock'] == run_row['recorded']['/clock'] == 201
    # every process's end record: how it ended, what it published (the launcher's counts)
    from uam_control.ros.interface import read_end_record
    published = {}
    for name in ('planner', 'observer', 'controller', 'plant'):
        rec = read_end_record(run / 'logs' / f'{name}.end.json')
        assert rec is not None and rec['process'] == name and rec['exit_code'] == 0, name
        [node] = rec['nodes']
        assert node['node'] == name and node['ended'] == 'completed', node
        # its kernels loaded beside discovery, and it was ready only once they had
        st = node['startup']
        assert st['core_in_background'] is True, st
        assert 0 < st['created_s'] < st['created_s'] + st['core_s'] <= st['ready_s'] + 0.02, st
        # once its core was built, the process froze its heap out of the collector's passes
        # (uam_control.ros.spin.freeze_heap): tens of thousands of objects
        assert rec['gc']['frozen'] > 10_000 and rec['gc']['freeze_s'] is not None, rec['gc']
        for topic, n in node['published'].items():
            published[topic] = published.get(topic, 0) + n
    assert published == run_row['published']
    assert published['/joint_states'] == 201 and published['/effort_command'] == 201
    rec = read_end_record(run / 'logs' / 'recorder.end.json')
    assert rec['state'] == 'ended' and rec['cut_short'] is False
    assert rec['counts']['/joint_states'] == 201
    text = (run / 'commands.txt').read_text()
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' in text
    # each line is what a shell gives back as the process's argv: the recorder's metadata
    # (JSON inside a YAML quote) survives a paste into a shell
    import shlex

    import yaml
    [rec_line] = [ln for ln in text.splitlines() if ln.startswith('recorder: ')]
    [meta] = [a for a in shlex.split(rec_line[len('recorder: '):]) if a.startswith('session_metadata:=')]
    assert json.loads(yaml.safe_load(meta.split(':=', 1)[1]))['case'] == 'case2'


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_uam_case_holds_the_hover_case_as_simulate_does(procs, tmp_path):
    """``--case hover`` (not the paper's) through the nodes, composed: the planner and the
    plant take the hover section, the recorded reference is the start point throughout, and
    the run is simulate()'s; its figures carry no paper figure number."""
    from uam_control.config import load_config
    from uam_control.tools.analyze import load_session
    from uam_sim.simulate import simulate

    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'hover', '--controller', 'pd_leso', '--processes', 'composed',
                                        '--duration', '0.3', '--out', str(out), '--no-animate'])
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    session = load_session(out / 'hover_pd_leso' / 'session.mcap')
    assert not session.cut_short and session.ticks == 301
    got = session.result
    cfg = load_config()
    ref = simulate(cfg, case='hover', controller='pd_leso', duration=0.3)
    for f in ref.ARRAY_FIELDS:
        assert np.max(np.abs(getattr(got, f) - getattr(ref, f))) <= 1e-9, f
    np.testing.assert_allclose(got.Xd, np.tile(cfg.hover.start, (301, 1)), atol=1e-9)
    assert np.abs(got.X - got.Xd).max() > 0          # the disturbance moves it: not a still run
    names = sorted(f.name for f in (out / 'figures').glob('hover_*.png'))
    assert 'hover_x.png' in names and not any('fig' in n for n in names), names


@pytest.mark.cli
@pytest.mark.parametrize('args, message', [
    (['--case', 'case9'], "invalid choice: 'case9'"),
    (['--duration', '-1'], 'must be > 0'),
    (['--controller', 'pid'], "invalid choice: 'pid'"),
    (['--params-file', '/nonexistent/x.yaml'], 'no such file'),
])
def test_bad_argument_gives_a_clean_error(procs, tmp_path, args, message):
    procs.start('uam-case', LAUNCHER + args + ['--out', str(tmp_path / 'out')])
    assert procs.wait('uam-case', 60) == 2
    err = procs.stderr('uam-case')
    assert message in err and 'Traceback' not in err
    assert not (tmp_path / 'out').exists()


@pytest.mark.cli
def test_bad_parameter_value_is_named_before_anything_starts(procs, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    controller: {dob: {gain: [-1.0, 200.0]}}\n')
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm_dob',
                                        '--params-file', str(bad), '--out', str(tmp_path / 'out')])
    assert procs.wait('uam-case', 60) == 2
    err = procs.stderr('uam-case')
    assert 'controller.dob.gain' in err and 'Traceback' not in err
    assert 'started' not in err


def _alive(pid: int | None) -> bool:
    if pid is None:
        return False
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('victim', ['controller', 'plant'])
def test_killed_node_stops_the_run_naming_it(procs, tmp_path, victim):
    """SIGKILL to one node mid-run: the launcher ends every other process (the recorder
    included): each ends on its signal, not on a time limit of its own (the lockstep timeout
    is 30 s), within 5 s of the kill, the time any process of a run may take to end on a
    signal under load (0.36-0.40 s on a quiet machine, 0.8-1.0 s beside two CPU hogs, 3.7 s
    once with the whole suite beside them); the launcher exits 1 naming the node, and the
    recording is a finished file holding the run up to the fault, which uam-analyze reads."""
    from uam_control import mcap_io
    from uam_control.tools.analyze import load_session

    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'case1', '--controller', 'fontsm',
                                        '--duration', '30', '--lockstep-timeout', '30',
                                        '--no-plots', '--out', str(out)])
    run = out / 'case1_fontsm'
    plant_log = run / 'logs' / 'plant.err'
    names = ('recorder', 'planner', 'controller', 'plant')
    pids = _wait_running(procs, plant_log, names)
    time.sleep(1.0)          # well into the run
    os.kill(pids[victim], signal.SIGKILL)
    t0 = time.monotonic()
    others = [n for n in names if n != victim]
    ended = {}
    while time.monotonic() - t0 < 30 and len(ended) < len(others):
        for n in others:
            if n not in ended and not _alive(pids[n]):
                ended[n] = time.monotonic() - t0
        time.sleep(0.01)
    assert procs.wait('uam-case', 60) == 1
    print(f'SIGKILL to {victim}: ended after (s) ' + ', '.join(f'{n} {t:.2f}' for n, t in ended.items()))
    assert max(ended.values()) <= 5.0, ended
    for n in others:     # ended by the launcher's SIGINT
        log = (run / 'logs' / f'{n}.err').read_text()
        assert ('(SIGINT' if n == 'recorder' else ']: interrupted') in log, (n, log)
        assert 'timeout' not in log, (n, log)
    err = procs.stderr('uam-case')
    assert f"node '{victim}' was killed by SIGKILL" in err, err
    assert str(run / 'logs') in err
    # the recording: finished (the recorder was ended after the nodes), marked cut short,
    # and holding every tick up to the fault
    recording = run / 'session.mcap'
    assert str(recording) in err
    info = mcap_io.scan(recording)
    assert info.complete and info.cut_short
    assert not (run / 'metrics.json').exists()
    session = load_session(recording)
    # every tick recorded is complete but the last one or two (cut mid-tick by the fault)
    clocks = info.message_counts['/clock']
    assert session.cut_short and 100 < session.ticks < 30001
    assert clocks - 2 <= session.ticks <= clocks, (session.ticks, clocks)
    res = session.result
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.tau))
    assert np.array_equal(res.t, np.arange(session.ticks) * 1e-3)   # no tick missing


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_node_interrupted_mid_run_ends_the_run_for_every_process_naming_it(procs, tmp_path,
                                                                            sig):
    """SIGINT or SIGTERM to one node (the observer) mid-run: it ends cleanly (exit 0, as on
    any signal) and says on /run_status that it ended the run, so every other process has
    ended within 5 s of the signal although the lockstep timeout is 30 s (none waits it
    out); the launcher exits 1 naming the node and the signal, and the recording is a
    finished file, marked cut short."""
    from uam_control import mcap_io

    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm_dob',
                                        '--duration', '30', '--lockstep-timeout', '30',
                                        '--no-plots', '--out', str(out)])
    run = out / 'case2_fontsm_dob'
    names = ('recorder', 'planner', 'observer', 'controller', 'plant')
    pids = _wait_running(procs, run / 'logs' / 'plant.err', names)
    time.sleep(0.5)
    os.kill(pids['observer'], sig)
    t0 = time.monotonic()
    ended = {}
    while time.monotonic() - t0 < 40 and len(ended) < len(names):
        for n in names:
            if n not in ended and not _alive(pids[n]):
                ended[n] = time.monotonic() - t0
        time.sleep(0.01)
    assert procs.wait('uam-case', 60) == 1, procs.describe()
    assert max(ended.values()) <= 5.0, ended
    err = procs.stderr('uam-case')
    name = signal.Signals(sig).name
    assert f"node 'observer' was interrupted by {name} while the run was on" in err, err
    for n in ('planner', 'controller', 'plant'):
        log = (run / 'logs' / f'{n}.err').read_text()
        assert f'run interrupted: failed observer: interrupted by {name}' in log, (n, log)
        assert 'Traceback' not in log, (n, log)
    info = mcap_io.scan(run / 'session.mcap')
    assert info.complete and info.cut_short


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_to_uam_case_ends_every_process_and_finishes_the_recording(procs, tmp_path, sig):
    from uam_control import mcap_io

    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm',
                                        '--duration', '30', '--no-plots', '--out', str(out)])
    run = out / 'case2_fontsm'
    plant_log = run / 'logs' / 'plant.err'
    _wait_running(procs, plant_log)
    # until the run is 0.2 s in (its progress line), however slow the machine
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any(
            float(t) >= 0.2 for t in re.findall(r't = (\d+\.\d+) /', procs.stderr('uam-case'))):
        time.sleep(0.05)
    os.kill(procs.procs['uam-case'].pid, sig)
    assert procs.wait('uam-case', 60) == 130
    err = procs.stderr('uam-case')
    assert 'interrupted' in err and 'cut short' in err and 'Traceback' not in err
    for name in ('recorder', 'planner', 'controller', 'plant'):
        assert not _alive(_pid_of(err, name)), name
        log = (run / 'logs' / f'{name}.err').read_text()
        assert 'Traceback' not in log, (name, log)
    assert 'interrupted at tick' in plant_log.read_text()
    info = mcap_io.scan(run / 'session.mcap')
    assert info.complete and info.cut_short
    end = mcap_io.decode_values(info.metadata['uam_recording'])
    assert end['cut_short'] is True and end['end_reason'] == 'SIGINT'
    assert info.message_counts['/joint_states'] > 100


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_a_killed_uam_case_takes_its_children_with_it(procs, tmp_path):
    """SIGKILL to uam-case itself (no chance to clean up): every node and the recorder get
    SIGTERM from the kernel (PR_SET_PDEATHSIG) and end within 5 s; the recording is finished
    and marked cut short. (Before: the recorder ran on for ever.)"""
    from uam_control import mcap_io
    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm',
                                        '--duration', '30', '--no-plots', '--out', str(out)])
    run = out / 'case2_fontsm'
    plant_log = run / 'logs' / 'plant.err'
    names = ('recorder', 'planner', 'controller', 'plant')
    pids = _wait_running(procs, plant_log, names)
    # until more than 100 ticks are on disk (judged on the file, not a wall-clock sleep, which
    # a loaded machine's slower run did not fill: 76)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not ((run / 'session.mcap').is_file() and mcap_io.scan(
            run / 'session.mcap').message_counts.get('/joint_states', 0) > 100):
        time.sleep(0.1)
    try:
        os.kill(procs.procs['uam-case'].pid, signal.SIGKILL)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10 and any(_alive(p) for p in pids.values()):
            time.sleep(0.02)
        left = {n: p for n, p in pids.items() if _alive(p)}
        print(f'SIGKILL to uam-case: its children all gone after {time.monotonic() - t0:.2f} s')
        assert not left and time.monotonic() - t0 < 5, left
    finally:   # they are not this test's children: end any left over here
        for p in pids.values():
            if _alive(p):
                os.kill(p, signal.SIGKILL)
    info = mcap_io.scan(run / 'session.mcap')
    assert info.complete and info.cut_short
    end = mcap_io.decode_values(info.metadata['uam_recording'])
    assert end['end_reason'] == 'SIGTERM'
    assert info.message_counts['/joint_states'] > 100


@pytest.mark.unit
def test_run_environment_isolates_unless_told_otherwise():
    from uam_control.tools.launcher import ros_arguments, run_environment
    env = run_environment({'PATH': '/bin'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 1 <= int(env['ROS_DOMAIN_ID']) <= 101
    env = run_environment({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_DOMAIN_ID': '42'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET' and env['ROS_DOMAIN_ID'] == '42'
    assert run_environment({'ROS_DOMAIN_ID': '42'}, domain_id=9)['ROS_DOMAIN_ID'] == '9'
    args = ros_arguments(case='case1', controller='fontsm', mode='lockstep', files=['a.yaml', 'b.yaml'],
                         profile='tuned', duration=0.2, log_npz='/x/run.npz', lockstep_timeout=5,
                         startup_timeout=30)
    # parameters after the files: with ROS 2 the later of the two wins
    assert args.index('-p') > max(i for i, a in enumerate(args) if a == '--params-file')
    assert 'controller.algorithm:=fontsm' in args and 'duration:=0.2' in args


@pytest.mark.ros
def test_a_node_that_fails_says_why_in_its_end_record(tmp_path):
    """A node's end record, written whatever the end: here a bad parameter before any node
    exists (the path then comes from the command line)."""
    from uam_control.ros import controller_node
    from uam_control.ros.interface import read_end_record
    from uam_control.tools.launcher import failed_node
    path = tmp_path / 'controller.end.json'
    assert controller_node.main(['controller', '--ros-args', '-p', 'hold_limit:=-1',
                                 '-p', f"end_record:='{path}'"]) == 1
    rec = read_end_record(path)
    assert rec['process'] == 'controller' and rec['exit_code'] == 1 and rec['ended'] == 'error'
    assert 'hold_limit' in rec['reason'] and rec['nodes'] == []
    assert failed_node(rec) == (None, rec['reason'])


def test_failed_node_names_the_culprit_not_the_relays():
    """In a composed process's record, the node that failed first is the one whose exit code
    is not 4 (4: it only relayed another's failure on /run_status)."""
    from uam_control.tools.launcher import failed_node
    rec = {'exit_code': 3, 'nodes': [
        {'node': 'controller', 'exit_code': 4, 'reason': 'run aborted: failed plant: ...'},
        {'node': 'planner', 'exit_code': 0, 'reason': 'run complete'},
        {'node': 'plant', 'exit_code': 3, 'reason': 'lockstep timeout: no /effort_command'}]}
    assert failed_node(rec) == ('plant', 'lockstep timeout: no /effort_command')
    rec['nodes'][2]['exit_code'] = 0
    assert failed_node(rec) == ('controller', 'run aborted: failed plant: ...')
    assert failed_node(None) == (None, '')
    assert failed_node({'exit_code': 0, 'nodes': []}) == (None, '')


@pytest.mark.unit
@pytest.mark.parametrize('bad, message', [
    ({'case': 'case9'}, "case = 'case9': must be one of case1, case2"),
    ({'mode': 'fast'}, "mode = 'fast': must be one of lockstep, realtime"),
    ({'processes': 'threads'}, "processes = 'threads': must be one of separate, composed"),
    ({'engine': 'ode'}, "engine = 'ode': must be one of builtin, mujoco"),
    ({'interface': 'ros2_control'}, 'interface = ros2_control needs mode = realtime'),
    ({'profile': 'nosuch'}, "profile = 'nosuch': must be one of"),
    ({'lockstep_timeout': 0}, 'lockstep_timeout = 0: must be a number > 0 (s)'),
    ({'startup_timeout': float('nan')}, 'startup_timeout = nan: must be a number > 0 (s)'),
    ({'duration': -1.0}, 'duration = -1.0: must be a number > 0 (s)'),
    ({'domain_id': 233}, 'domain_id = 233: must be an integer in 0..232'),
    ({'domain_id': 5.0}, 'domain_id = 5.0: must be an integer in 0..232'),
])
def test_run_options_refuse_a_bad_option_in_one_line(tmp_path, bad, message):
    """run_case's options are checked once, when its RunOptions is built: a ConfigError of
    one line naming the option, before anything is written."""
    import dataclasses

    from uam_control.config import ConfigError
    from uam_control.tools.launcher import RunOptions
    out = tmp_path / 'out'
    kw = dict(case='case2', controller='fontsm', out=out) | bad
    with pytest.raises(ConfigError) as err:
        RunOptions(**kw)
    assert message in str(err.value) and '\n' not in str(err.value)
    assert not out.exists()
    good = RunOptions(case='case2', controller='fontsm', out=str(out), params_files=['a.yaml'],
                      domain_id=7, env={'A': '1'})
    assert good.out == out and good.params_files == ((Path.cwd() / 'a.yaml').resolve(),)
    assert good.run_dir == out.resolve() / 'case2_fontsm' and good.main_process == 'plant'
    assert good.label == 'case2/fontsm (lockstep, separate)'
    with pytest.raises(dataclasses.FrozenInstanceError):
        good.case = 'case1'
    with pytest.raises(TypeError):
        good.env['A'] = '2'        # a read-only copy
