"""Loop integrity: only a run's own nodes drive its loop, and a conflict fails it loudly.

Strays are started from the test as other shells would start them, on the run's
ROS_DOMAIN_ID without its Fast DDS profile (test/intruder.py: ``ros2 topic pub`` and
``ros2 param set`` in effect; a second controller node; ``uam-replay``):

* a run of ``uam-case`` (its stack topics in a DDS partition of its own): the strays are
  never matched, the nodes name them as foreign publishers, and a lockstep run equals the
  in-process result with its recording complete;
* a run whose nodes share the strays' partition (a profile of the user's own, the case of
  nodes started by hand): a stray publisher matched on a loop topic ends a lockstep run
  with exit 5 naming the topic and the publishers, the recording finished and marked cut
  short by the conflict, and what it holds up to the conflict is the in-process result;
  in real time the run goes on, the conflict is in its status and the plant, without
  commands it can trust, goes to its safe torque;
* a parameter set on a running node is refused with the reason.
"""
from __future__ import annotations

import json
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

LAUNCHER = [sys.executable, '-m', 'uam_control.tools.launcher']
INTRUDER = [sys.executable, str(Path(__file__).with_name('intruder.py'))]
RUN_TIMEOUT = 180.0

pytestmark = [pytest.mark.ros, pytest.mark.cli, pytest.mark.slow]


def _case(out, *extra, duration=2.0, controller='fontsm_dob'):
    return LAUNCHER + ['--case', 'case2', '--controller', controller, '--duration',
                       str(duration), '--out', str(out), *extra]


def _wait_running(procs, run_dir: Path) -> None:
    """Until the plant of the run logs ``running`` (tick 0 answered)."""
    log = run_dir / 'logs' / 'plant.err'
    deadline = time.monotonic() + RUN_TIMEOUT
    while time.monotonic() < deadline:
        if log.is_file() and 'running' in log.read_text():
            return
        assert procs.procs['uam-case'].poll() is None, procs.describe()
        time.sleep(0.05)
    pytest.fail('the run did not start\n' + procs.describe())


def _end(run_dir: Path, name: str) -> dict:
    from uam_control.ros.interface import read_end_record
    rec = read_end_record(run_dir / 'logs' / f'{name}.end.json')
    assert rec is not None, name
    [node] = rec['nodes']
    return node


def _equal_to_simulate(result, ticks: int, duration: float):
    """The first ``ticks`` of ``result`` are simulate()'s (the lockstep guarantee)."""
    from uam_control.config import load_config
    from uam_sim.simulate import simulate
    ref = simulate(load_config(), case='case2', controller='fontsm_dob', duration=duration)
    for f in ref.ARRAY_FIELDS:
        got, want = getattr(result, f)[:ticks], getattr(ref, f)[:ticks]
        assert np.max(np.abs(got - want)) <= 1e-9, f


def _shared_profile(tmp_path) -> dict:
    """A Fast DDS profile of the user's own (uam-case then makes no partition): the run's
    nodes are on the strays' partition, as nodes started by hand are."""
    from uam_control.tools.launcher import FASTDDS_PROFILES_VARIABLE, fastdds_profile
    xml = tmp_path / 'shared.xml'
    xml.write_text(fastdds_profile(None))
    return {FASTDDS_PROFILES_VARIABLE: str(xml)}


def test_strays_cannot_reach_a_uam_case_run_which_names_them(procs, tmp_path, ros_env):
    """Lockstep: intruders on /effort_command, /joint_states and /reference, a second
    controller, uam-replay (default and --live) and parameter sets, all during one run:
    the run equals the in-process result, nothing of the strays is recorded, the nodes
    name them, and every parameter change is refused with the reason."""
    from uam_control.tools.analyze import load_session
    # a recording to replay: a short run of the same case
    src = tmp_path / 'src'
    procs.start('uam-case-src', _case(src, duration=0.3))
    assert procs.wait('uam-case-src', RUN_TIMEOUT) == 0, procs.describe()
    recording = src / 'case2_fontsm_dob' / 'session.mcap'

    # 6 s: the strays start one after another, the replays once the second controller is named
    out, duration = tmp_path / 'out', 6.0
    run_dir = out / 'case2_fontsm_dob'
    procs.start('uam-case', _case(out, duration=duration))
    _wait_running(procs, run_dir)
    for topic in ('/effort_command', '/joint_states', '/reference'):
        procs.start(f'intruder{topic.replace("/", "_")}',
                    INTRUDER + ['pub', topic, '--tick', '2500', '--seconds', '2.5'])
    # the parameter sets before the second controller starts: it is a /controller too, with
    # a /controller/set_parameters of its own (services are in no partition), and a client
    # that has matched only one of the two servers sends its requests to that one alone
    procs.start('param', INTRUDER + ['param', '/controller', 'controller.fontsm_dob.k', '1.0',
                                     'use_sim_time', 'false'])
    assert procs.wait('param', 30) == 0, procs.describe(['param'])
    assert procs.procs['uam-case'].poll() is None, procs.describe()
    procs.start('controller2', [sys.executable, '-m', 'uam_control.ros.controller_node',
                                '--ros-args', '-p', 'use_sim_time:=true',
                                '-p', 'startup_timeout:=4.0'])
    # the replays only once the plant has named the second controller: the --live replay's
    # 'done' may end it at once, before the plant's graph look (once a second) has seen it
    plant_log = run_dir / 'logs' / 'plant.err'
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not any(
            "/effort_command: a publisher that is not this run's own: /controller" in line
            for line in (plant_log.read_text().splitlines() if plant_log.is_file() else [])):
        assert procs.procs['uam-case'].poll() is None, procs.describe()
        time.sleep(0.1)
    for name, extra in (('replay', []), ('replay_live', ['--live'])):
        # (at a tenth of the speed: 3 s, long enough for the nodes' graph look once a second)
        procs.start(name, [sys.executable, '-m', 'uam_control.ros.replay', str(recording),
                           '--quiet', '--rate', '0.1', *extra])
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    # nothing of the run matched them (the second controller, a stray too, may have taken
    # the /joint_states intruder's messages: that is its business)
    for name, most in (('intruder_effort_command', 0), ('intruder_joint_states', 1),
                       ('intruder_reference', 0)):
        procs.wait(name, 30)
        line = procs.stdout(name)
        assert int(line.split('matched ')[1]) <= most, procs.describe([name])
    # the second controller never got a tick of the run. It may be driven by the --live
    # replay, a stray like itself in the default partition (then its commands go to no node
    # of the run: the plant names it as foreign, below, and the run equals simulate()); it
    # ends on its own start-up timeout (3), on the replay's 'done' (0), or on the conflict
    # among the strays (5)
    assert procs.wait('controller2', 30) in (0, 3, 5), procs.describe(['controller2'])

    # parameters: refused, with the parameter named and the reason
    said = procs.stdout('param')
    assert 'controller.fontsm_dob.k: refused' in said and 'read-only' in said, said
    assert 'use_sim_time: refused: use_sim_time: fixed for the run' in said, said
    ctrl = _end(run_dir, 'controller')
    assert ctrl['parameters_refused'] == {'use_sim_time': 1}, ctrl   # (read-only: by rclpy)

    # the run: lockstep, exactly the in-process numbers, its recording complete and clean
    session = load_session(run_dir / 'session.mcap')
    assert not session.cut_short and session.ticks == int(round(duration * 1000)) + 1
    _equal_to_simulate(session.result, session.ticks, duration)
    row = json.loads((run_dir / 'metrics.json').read_text())
    assert row['conflicts'] == {} and row['partition'].startswith('uam_run_')
    for t, n in row['recorded'].items():
        if t in row['published']:
            assert n == row['published'][t], t
    # the nodes saw the strays in the graph and named them (never matched)
    foreign = row['foreign_publishers']
    cmd = ' '.join(foreign.get('/effort_command', []))
    assert '/intruder' in cmd and '/controller' in cmd, foreign
    assert '/intruder' in ' '.join(foreign.get('/joint_states', [])), foreign
    assert any('/uam_replay' in ' '.join(v) for v in foreign.values()), foreign
    plant = _end(run_dir, 'plant')
    assert plant['conflicts'] == {} and not any('conflict' in k for k in plant['rejected'])
    assert "/effort_command: publishers that are not the run's own" in procs.stderr('uam-case')
    print('\nstrays during a uam-case lockstep run: '
          + '; '.join(f'{n}: {procs.stdout(n).strip()}' for n in
                      ('intruder_effort_command', 'intruder_joint_states', 'intruder_reference'))
          + f"; second controller exit {procs.procs['controller2'].returncode}; "
          f'parameters: {said.strip()!r}; foreign publishers named: {json.dumps(foreign)}; '
          f'ticks {session.ticks}, equal to simulate()')
    assert '(matched)' not in json.dumps(foreign)


def test_a_watcher_reads_the_recorders_copy_and_never_matches_the_loop(procs, tmp_path):
    """A user watches a uam-case run from another shell on its domain, with no profile, as
    the run's first line says: ``/watch/joint_states`` (the recorder's copy) brings the
    run's ticks, in order, from one publisher; ``/joint_states`` itself brings nothing (the
    loop's writers are in the run's partition, so no outside reader ever costs them a
    delivery); the recorder counts what it relayed; the run equals the in-process result
    and its recording holds none of the copies."""
    from uam_control.ros.interface import read_end_record
    from uam_control.tools.analyze import load_session
    watchers = {'watch_copy': '/watch/joint_states', 'watch_loop': '/joint_states'}
    for name, topic in watchers.items():     # listening before the run, as a user would be
        procs.start(name, INTRUDER + ['echo', topic, '--seconds', str(RUN_TIMEOUT)])
        procs.wait_for_output(name, 'listening', RUN_TIMEOUT, stream='stdout')
    out, duration = tmp_path / 'out', 3.0
    run_dir = out / 'case2_fontsm_dob'
    procs.start('uam-case', _case(out, duration=duration))
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    said = {}
    for name in watchers:
        procs.procs[name].send_signal(signal.SIGINT)
        assert procs.wait(name, 30) == 0, procs.describe([name])
        line = procs.stdout(name).strip().splitlines()[-1]
        n, first, last, order, matched = re.fullmatch(
            r'received (\d+), ticks (-?\d+)\.\.(-?\d+), in order (\w+), matched (\d+)', line).groups()
        said[name] = (int(n), int(first), int(last), order == 'True', int(matched))
    assert 'ros2 topic echo /watch/joint_states' in procs.stderr('uam-case')
    n, first, last, in_order, matched = said['watch_copy']
    ticks = int(round(duration * 1000)) + 1
    assert matched == 1 and in_order and 0 < n <= ticks and 0 <= first < last <= ticks - 1, said
    assert said['watch_loop'][0] == 0 and said['watch_loop'][4] == 0, said
    rec = read_end_record(run_dir / 'logs' / 'recorder.end.json')
    assert n <= rec['relayed']['/joint_states'] <= ticks, rec['relayed']
    session = load_session(run_dir / 'session.mcap')
    assert not session.cut_short and session.ticks == ticks
    assert not any(t.startswith('/watch/') for t in session.counts), session.counts
    _equal_to_simulate(session.result, session.ticks, duration)
    print(f'\nwatchers of a uam-case run: {said}; relayed {rec["relayed"]}')


@pytest.mark.parametrize('topic, detectors', [('/effort_command', ('plant', 'observer')),
                                              ('/joint_states', ('controller', 'observer'))])
def test_a_stray_matched_in_lockstep_ends_the_run_naming_the_conflict(procs, tmp_path, ros_env,
                                                                      topic, detectors):
    """(Every node that subscribes to the topic watches it: the first to see the stray
    ends the run.)"""
    from uam_control.tools.analyze import load_session
    env = dict(ros_env, **_shared_profile(tmp_path))
    out = tmp_path / 'out'
    run_dir = out / 'case2_fontsm_dob'
    procs.start('uam-case', _case(out, duration=4.0), env=env)
    _wait_running(procs, run_dir)
    procs.start('intruder', INTRUDER + ['pub', topic, '--tick', '3500', '--seconds', '3'], env=env)
    assert procs.wait('uam-case', RUN_TIMEOUT) == 1, procs.describe()
    err = procs.stderr('uam-case')
    detector = next((d for d in detectors
                     if f"node '{d}' ended the run on a conflict (exit 5" in err), None)
    assert detector is not None, err
    assert f'conflict on {topic}: 2 publishers matched' in err, err
    assert f"only the run's {'controller' if topic == '/effort_command' else 'plant'} may " \
           'publish it' in err, err
    node = _end(run_dir, detector)
    assert node['exit_code'] == 5 and node['ended'] == 'conflict', node
    assert topic in node['conflicts'], node
    # the recording is finished, marked as ended by the conflict, and holds the in-process
    # result up to it: never a silently different one
    session = load_session(run_dir / 'session.mcap')
    assert session.cut_short
    assert any('conflict on ' + topic in r for r in session.cut_reasons), session.cut_reasons
    assert 10 < session.ticks < 4001
    _equal_to_simulate(session.result, session.ticks - 1, 4.0)
    print(f'\nstray on {topic}, shared partition: {procs.stdout("intruder").strip()}; '
          f'{detector} ended the run at tick {session.ticks} of 4001 with exit 5; '
          f'recording cut short: {session.cut_reasons[0][:160]}')


def test_realtime_a_stray_out_of_the_partition_changes_nothing(procs, tmp_path):
    out = tmp_path / 'out'
    run_dir = out / 'case2_fontsm_dob'
    procs.start('uam-case', _case(out, '--mode', 'realtime', duration=3.0))
    _wait_running(procs, run_dir)
    procs.start('intruder', INTRUDER + ['pub', '/effort_command', '--tick', '0', '--seconds',
                                        '2', '--rate', '1000'])
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    assert 'matched 0' in procs.stdout('intruder')
    row = json.loads((run_dir / 'metrics.json').read_text())
    assert row['conflicts'] == {}
    assert '/intruder' in ' '.join(row['foreign_publishers'].get('/effort_command', [])), row
    plant = _end(run_dir, 'plant')
    assert not any('conflict' in k for k in plant['rejected']), plant
    assert np.isfinite(row['metrics']['rmse_x'])
    print(f'\nreal-time stray, own partition: {procs.stdout("intruder").strip()}; safe ticks '
          f"{plant['run']['safe_ticks']}, within 1 ms {plant['run']['within_1ms']:.3f}")


def test_realtime_a_matched_stray_goes_into_the_status_and_the_plant_to_its_safe_torque(
        procs, tmp_path, ros_env):
    from uam_control.tools.analyze import load_session
    env = dict(ros_env, **_shared_profile(tmp_path))
    out = tmp_path / 'out'
    run_dir = out / 'case2_fontsm_dob'
    procs.start('uam-case', _case(out, '--mode', 'realtime', duration=4.0), env=env)
    _wait_running(procs, run_dir)
    procs.start('intruder', INTRUDER + ['pub', '/effort_command', '--tick', '0', '--seconds',
                                        '1.5', '--rate', '1000'], env=env)
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    assert 'matched 0' not in procs.stdout('intruder')
    err = procs.stderr('uam-case')
    assert 'CONFLICT (the run went on, real time): plant: conflict on /effort_command' in err, err
    row = json.loads((run_dir / 'metrics.json').read_text())
    assert set(row['conflicts']['/effort_command']) >= {'plant'}, row['conflicts']
    assert row['alien_messages']['/effort_command'] > 0, row   # (recorded: same partition)
    plant = _end(run_dir, 'plant')
    assert plant['rejected'].get('/effort_command conflict', 0) > 0, plant
    # while the stray was matched no command could be trusted: the command watchdog
    # (50 ms) took the plant to its safe torque; the intruder's torques were never applied
    assert plant['run']['safe_ticks'] > 100, plant['run']
    session = load_session(run_dir / 'session.mcap')
    assert not session.cut_short
    applied = session.result.tau
    assert not np.any(np.all(np.isclose(applied, [1.5, -2.5, 0.5]), axis=1))
    # the conflict is in the recording (/run_status), and the analysis says so
    assert any(s.startswith('conflict plant: conflict on /effort_command')
               for s in session.run['conflicts']), session.run
    assert any('conflict plant' in w for w in session.warnings), session.warnings
    print(f'\nreal-time stray, shared partition: {procs.stdout("intruder").strip()}; plant '
          f"rejected {plant['rejected'].get('/effort_command conflict')} commands as "
          f"conflicted, {plant['run']['safe_ticks']} ticks of safe torque, "
          f"{row['alien_messages']} foreign messages recorded")
