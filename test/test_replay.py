"""uam-replay: a recording republished and recorded again is the same recording.

The source recordings are written here without ROS (mcap_io.SessionWriter, messages
serialized by rosbags), replayed by ``uam-replay`` as a process and recorded again by a real
recorder; the two files must hold the same messages, byte for byte, per topic and in order,
with the recorded timing scaled by the replay rate.
"""
from __future__ import annotations

import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from uam_control import mcap_io

STARTUP = 90.0  # s: interpreter re-exec, imports and discovery on a loaded two-core machine
T0 = 1_700_000_000 * 10**9   # log times of the source: a plausible system time


def _ts():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def make_source(path, ticks, *, period_ns=10**6, clock=False, cut=None):
    """/joint_states and /contact_wrench (and /clock) every ``period_ns``; returns the
    messages written per topic. ``cut``: keep only that fraction of the bytes."""
    ts = _ts()
    T = ts.types
    V = T['geometry_msgs/msg/Vector3']

    def ser(msg, typ):
        return bytes(ts.serialize_cdr(msg, typ))

    def header(k):
        ns = k * period_ns
        return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id='body')

    topics = {'/joint_states': 'sensor_msgs/msg/JointState',
              '/contact_wrench': 'geometry_msgs/msg/WrenchStamped'}
    if clock:
        topics['/clock'] = 'rosgraph_msgs/msg/Clock'
    w = mcap_io.SessionWriter(path, session={'case': 'case1', 'controller': 'pd_leso'})
    qos = {'/joint_states': [mcap_io.qos_profile(history='unknown', depth=0)],
           '/contact_wrench': [mcap_io.qos_profile(history='unknown', depth=0)],
           '/clock': [mcap_io.qos_profile(history='unknown', depth=0, reliability='best_effort')]}
    ids = {t: w.add_topic(t, typ, qos_profiles=qos[t]) for t, typ in topics.items()}
    written = {t: [] for t in topics}
    for k in range(ticks):
        log = T0 + k * period_ns
        msgs = {
            '/joint_states': ser(T['sensor_msgs/msg/JointState'](
                header=header(k), name=['joint_1', 'joint_2', 'joint_3'],
                position=np.array([k * 1e-3, 0.5, -0.5]), velocity=np.array([1.0, 2.0, 3.0]),
                effort=np.array([], dtype=np.float64)), 'sensor_msgs/msg/JointState'),
            '/contact_wrench': ser(T['geometry_msgs/msg/WrenchStamped'](
                header=header(k), wrench=T['geometry_msgs/msg/Wrench'](
                    force=V(x=float(k), y=0.0, z=-1.0), torque=V(x=0.0, y=0.0, z=0.0))),
                'geometry_msgs/msg/WrenchStamped')}
        if clock:
            msgs['/clock'] = ser(T['rosgraph_msgs/msg/Clock'](clock=header(k).stamp),
                                 'rosgraph_msgs/msg/Clock')
        for t in topics:   # /clock last here: replay order is by log time, ties in file order
            w.write(ids[t], log, msgs[t], publish_time=log, sequence=k + 1)
            written[t].append((log, msgs[t]))
        if k % 100 == 99:
            w.flush()
    w.close(end_info={'end_reason': 'test'})
    if cut is not None:
        data = Path(path).read_bytes()
        Path(path).write_bytes(data[:int(len(data) * cut)])
    return written


def recorder_argv(output, **kw):
    from uam_control.ros.recorder import recorder_arguments
    return [sys.executable, '-m', 'uam_control.ros.recorder'] + recorder_arguments(output, **kw)


def replay_argv(*args):
    return [sys.executable, '-m', 'uam_control.ros.replay', *map(str, args)]


def by_topic(path):
    out = {}
    for m in mcap_io.RecordingReader(path).messages():
        out.setdefault(m.topic, []).append(m)
    return out


# ----------------------------------------------------------------------------- ROS runs

@pytest.mark.ros
@pytest.mark.slow
def test_replay_then_record_gives_the_same_messages(procs, tmp_path):
    """Replayed at twice the speed with a /clock made from the log times, recorded again:
    same payload bytes per topic in the same order, the timing halved (within a few ms)."""
    ticks, rate = 600, 2.0
    src, again = tmp_path / 'source.mcap', tmp_path / 'again.mcap'
    written = make_source(src, ticks)
    sim = tmp_path / 'sim.mcap'
    exclude = ['/rosout', '/parameter_events']
    rec = procs.start('recorder', recorder_argv(again, exclude=exclude))
    rec_sim = procs.start('recorder_sim', recorder_argv(sim, exclude=exclude, use_sim_time=True))
    procs.wait_for_output('recorder', 'recording to', STARTUP)
    procs.wait_for_output('recorder_sim', 'recording to', STARTUP)
    # --delay: seeing a subscriber does not mean it has matched us yet (see --help)
    procs.start('replay', replay_argv(src, '--live', '--rate', rate, '--clock',
                                      '--wait-for-subscribers', 60, '--min-subscribers', 2,
                                      '--delay', 1))
    assert procs.wait('replay', STARTUP + 30) == 0
    assert f'published {3 * ticks} messages on 3 topics' in procs.stderr('replay')
    rec.send_signal(signal.SIGTERM)   # SIGTERM finishes the file too
    rec_sim.send_signal(signal.SIGINT)
    assert procs.wait('recorder', 30) == 0 and procs.wait('recorder_sim', 30) == 0

    info = mcap_io.scan(again)
    assert info.complete and not info.cut_short
    assert mcap_io.decode_values(info.metadata['uam_recording'])['end_reason'] == 'SIGTERM'
    got = by_topic(again)
    assert {t: len(v) for t, v in got.items()} == {
        '/joint_states': ticks, '/contact_wrench': ticks, '/clock': ticks}
    for t, msgs in written.items():
        assert [m.data for m in got[t]] == [d for _, d in msgs], t
    # /clock: one per recorded time step, carrying the recorded log time
    from uam_control.ros.recorder import clock_ns
    assert [clock_ns(m.data) for m in got['/clock']] == [log for log, _ in written['/joint_states']]
    assert info.topics['/clock'] == 'rosgraph_msgs/msg/Clock'
    # QoS as recorded: reliable publishers replayed reliable
    ch = {c.topic: c for c in info.channels.values()}
    qos, = mcap_io.parse_qos_profiles(ch['/joint_states'].metadata['offered_qos_profiles'])
    assert qos['reliability'] == 'reliable'

    # use_sim_time: log time = the last /clock taken before the message (each /clock here
    # goes out just before the messages of its time step)
    got_sim = by_topic(sim)
    for t, msgs in written.items():
        assert [m.data for m in got_sim[t]] == [d for _, d in msgs], t
        assert all(m.log_time == clock_ns(m.data) for m in got_sim['/clock'])
        # Messages of different topics are ordered by their DDS reception time stamps, which
        # mostly but not always follow the publication order: a message may get the clock
        # of a neighbouring step (or 0, before the first /clock), never a far one.
        lag = np.array([log - m.log_time for (log, _), m in zip(msgs, got_sim[t])])
        assert np.mean(lag == 0) > 0.9, (t, lag[lag != 0])
    assert mcap_io.scan(sim).session['time_source'] == 'sim'

    # timing: the re-recorded receive times follow the source log times divided by the rate.
    # Robust statistics: a sample lost in the shared-memory transport and repaired by the
    # reliable protocol arrives up to seconds late (seen once in ~10 runs here).
    src_t = np.array([log for log, _ in written['/joint_states']], dtype=float)
    new_t = np.array([m.log_time for m in got['/joint_states']], dtype=float)
    expected = (src_t - src_t[0]) / rate
    dev = (new_t - new_t[0]) - expected
    dev -= np.median(dev)   # the first message may itself be late
    i5, i95 = int(0.05 * ticks), int(0.95 * ticks)
    span = (new_t[i95] - new_t[i5]) / 1e9
    want = (expected[i95] - expected[i5]) / 1e9
    late = np.flatnonzero(abs(dev) > 30e6)
    print(f'\nreplay timing: 5-95% span {span:.4f} s (expected {want:.4f}), deviation median '
          f'{np.median(abs(dev)) / 1e6:.3f} ms, p90 {np.percentile(abs(dev), 90) / 1e6:.3f} ms, '
          f'max {abs(dev).max() / 1e6:.3f} ms; {late.size} messages late by more than 30 ms')
    assert np.median(abs(dev)) < 5e6 and np.percentile(abs(dev), 90) < 30e6
    assert abs(span - want) < 0.05


@pytest.mark.ros
def test_replay_of_a_cut_short_file_says_so_and_replays_what_is_there(procs, tmp_path):
    src = tmp_path / 'killed.mcap'
    make_source(src, 400, clock=True, cut=0.6)
    info = mcap_io.scan(src)
    assert not info.complete
    there = info.message_counts
    assert there.get('/joint_states', 0) >= 100
    # /clock dropped, and only the topics asked for
    procs.start('replay', replay_argv(src, '--live', '--rate', 50, '--no-clock', '--topics',
                                      '/joint_states', '/clock', '/not_recorded'))
    assert procs.wait('replay', STARTUP) == 0
    err = procs.stderr('replay')
    assert 'was cut short' in err and f'the {sum(there.values())} messages' in err
    assert 'not in the recording (ignored): /not_recorded' in err
    assert f'published {there["/joint_states"]} messages on 1 topics' in err


# ----------------------------------------------------------------------------- no ROS graph

@pytest.mark.cli
def test_replay_rejects_bad_arguments_and_files(tmp_path, capsys):
    from uam_control.ros.replay import main
    assert main(['--rate', '0', 'x.mcap']) == 2
    assert main(['--namespace', 'no spaces', 'x.mcap']) == 2
    assert main(['--namespace', '/', 'x.mcap']) == 2
    with pytest.raises(SystemExit):   # argparse: --live and --namespace exclude each other
        main(['--live', '--namespace', '/x', 'x.mcap'])
    assert main([str(tmp_path / 'missing.mcap')]) == 1
    (tmp_path / 'junk.mcap').write_bytes(b'not an mcap file at all')
    assert main([str(tmp_path / 'junk.mcap')]) == 1
    err = capsys.readouterr().err
    assert '--rate must be > 0' in err and 'missing.mcap' in err and 'junk.mcap' in err


@pytest.mark.unit
def test_replay_names_are_under_its_namespace_unless_live():
    from uam_control.ros.replay import build_parser, out_name
    p = build_parser()
    assert out_name('/effort_command', p.parse_args(['f.mcap'])) == '/replay/effort_command'
    assert out_name('/clock', p.parse_args(['f.mcap', '--namespace', '/old/'])) == '/old/clock'
    assert out_name('/effort_command', p.parse_args(['f.mcap', '--live'])) == '/effort_command'


def test_replay_qos_follows_the_recorded_offers():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    from uam_control.ros.replay import replay_qos
    latched = mcap_io.qos_profile(history='unknown', depth=0, durability='transient_local')
    best = mcap_io.qos_profile(reliability='best_effort', depth=5)
    q = replay_qos([latched, latched], 1000)
    assert (q.reliability, q.durability, q.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 1000)
    q = replay_qos([best], 10)
    assert (q.reliability, q.durability, q.depth) == (
        ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE, 10)
    # publishers that disagreed: rosbag2's default offer (reliable, volatile)
    q = replay_qos([latched, best], 10)
    assert (q.reliability, q.durability) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
    # rosbag2 < 9 wrote integers (rmw enums: reliability 2 best effort, durability 1
    # transient_local)
    q = replay_qos([{'reliability': 2, 'durability': 1, 'depth': 0}], 10)
    assert (q.reliability, q.durability) == (
        ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL)
