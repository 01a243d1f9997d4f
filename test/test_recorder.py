"""Recording sessions to MCAP: the file layout (ROS-free) and the recorder node.

The layout is checked with two readers that share no code with the writer: the mcap
package's own reader with mcap_ros2's decoder, and rosbags (an independent rosbag2/MCAP
implementation). Test messages are serialized with rosbags too, so the unit tests need no
ROS. The node tests run a real recorder and a real publisher (1 kHz, reliable) as
processes and compare what was published with what was recorded, message by message.
"""
from __future__ import annotations

import io
import json
import os
import re
import signal
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uam_control import mcap_io

TS = None


def typestore():
    global TS
    if TS is None:
        from rosbags.typesys import Stores, get_typestore
        TS = get_typestore(Stores.ROS2_JAZZY)
    return TS


def cdr(typename: str, **fields) -> bytes:
    ts = typestore()
    return bytes(ts.serialize_cdr(ts.types[typename](**fields), typename))


def stamp(ns: int):
    return typestore().types['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)


def joint_state_cdr(k: int) -> bytes:
    T = typestore().types
    return cdr('sensor_msgs/msg/JointState',
               header=T['std_msgs/msg/Header'](stamp=stamp(k * 10**6), frame_id=''),
               name=['joint_1', 'joint_2', 'joint_3'],
               position=np.array([k * 1e-3, 2 * k * 1e-3, 3 * k * 1e-3]),
               velocity=np.array([], dtype=np.float64), effort=np.array([], dtype=np.float64))


def wrench_cdr(k: int) -> bytes:
    T = typestore().types
    V = T['geometry_msgs/msg/Vector3']
    return cdr('geometry_msgs/msg/WrenchStamped',
               header=T['std_msgs/msg/Header'](stamp=stamp(k * 10**6), frame_id='body'),
               wrench=T['geometry_msgs/msg/Wrench'](force=V(x=float(k), y=0.0, z=-float(k)),
                                                    torque=V(x=0.0, y=0.0, z=0.0)))


def clock_cdr(k: int) -> bytes:
    return cdr('rosgraph_msgs/msg/Clock', clock=stamp(k * 10**6))


TOPICS = {'/clock': ('rosgraph_msgs/msg/Clock', clock_cdr),
          '/joint_states': ('sensor_msgs/msg/JointState', joint_state_cdr),
          '/contact_wrench': ('geometry_msgs/msg/WrenchStamped', wrench_cdr)}
SESSION = {'case': 'case2', 'controller': 'fontsm_dob', 'seed': 7,
           'parameters': {'controller': {'k': [30.0, 30.0], 'eta': 5.0}}}


def write_session(path, ticks=300, flush_every=50, compression='zstd'):
    """A 1 kHz session of the three topics; returns the byte offsets after each flush and the
    number of messages written by then."""
    w = mcap_io.SessionWriter(path, session=SESSION, compression=compression)
    qos = [mcap_io.qos_profile(history='unknown', depth=0)]
    ids = {t: w.add_topic(t, typ, qos_profiles=qos) for t, (typ, _) in TOPICS.items()}
    marks = []
    for k in range(ticks):
        for t, (_, make) in TOPICS.items():
            w.write(ids[t], 10**9 + k * 10**6, make(k), publish_time=10**9 + k * 10**6 - 1000,
                    sequence=k + 1)
        if (k + 1) % flush_every == 0:
            w.flush()
            marks.append((w._file.tell(), w.message_count))
    w.close(end_info={'end_reason': 'test'})
    return marks


# ----------------------------------------------------------------------------- unit: layout

@pytest.mark.unit
def test_message_definition_is_rosbag2s_concatenation():
    share = Path(mcap_io.find_interface_file('geometry_msgs/msg/Wrench', 'msg')).parents[2]
    text = mcap_io.message_definition('geometry_msgs/msg/WrenchStamped')
    blocks = text.split('\n' + '=' * 80 + '\n')
    # WrenchStamped uses std_msgs/Header and (unqualified, same package) Wrench; Wrench uses
    # Vector3 twice, Header uses builtin_interfaces/Time: each dependency once, depth first,
    # sorted at each level (rosbag2's std::set), so Wrench < std_msgs/Header.
    assert [b.splitlines()[0] for b in blocks[1:]] == [
        'MSG: geometry_msgs/Wrench', 'MSG: geometry_msgs/Vector3', 'MSG: std_msgs/Header',
        'MSG: builtin_interfaces/Time']
    assert blocks[0] == (share / 'geometry_msgs/msg/WrenchStamped.msg').read_text()
    assert blocks[2] == 'MSG: geometry_msgs/Vector3\n' + (
        share / 'geometry_msgs/msg/Vector3.msg').read_text()
    # both independent parsers accept it
    from mcap_ros2._dynamic import generate_dynamic
    from rosbags.typesys import get_types_from_msg
    name = 'geometry_msgs/msg/WrenchStamped'
    assert name in generate_dynamic(name, text) and name in get_types_from_msg(text, name)
    # comments, constants, bounded strings and arrays
    assert mcap_io.msg_dependencies(
        '# pkg/Nope x\nuint8 MODE=1\nstring<=5 s\nint32[<=3] a\nFoo[3] f  # Bar b\n  q/Baz b\n',
        'p') == ['p/Foo', 'q/Baz']
    assert mcap_io.type_description_hash('rosgraph_msgs/msg/Clock').startswith('RIHS01_')
    with pytest.raises(mcap_io.DefinitionNotFound):
        mcap_io.message_definition('no_such_pkg/msg/Nothing')


@pytest.mark.unit
def test_qos_profiles_are_rosbag2_v9_yaml():
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability
    from rosbags.rosbag2.metadata import parse_qos
    prof = mcap_io.qos_profile(history='keep_last', depth=10, reliability='best_effort',
                               durability='transient_local', lifespan_ns=10**10)
    text = mcap_io.qos_profiles_yaml([prof])
    assert yaml.safe_load(text) == [prof] and '&' not in text  # no YAML anchors
    assert prof['deadline'] == {'sec': 9223372036, 'nsec': 854775807}  # RMW_DURATION_INFINITE
    q, = parse_qos(text)
    assert (q.history, q.depth, q.reliability, q.durability) == (
        QosHistory.KEEP_LAST, 10, QosReliability.BEST_EFFORT, QosDurability.TRANSIENT_LOCAL)
    assert (q.lifespan.sec, q.lifespan.nsec) == (10, 0)
    assert mcap_io.parse_qos_profiles(text) == [prof] and mcap_io.qos_profiles_yaml([]) == ''


@pytest.mark.unit
@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_session_file_read_by_mcap_and_rosbags(tmp_path, compression):
    path = tmp_path / 's.mcap'
    write_session(path, ticks=200, compression=compression)
    n = 200

    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == 'ros2' and header.library.startswith('uam_impedance ')
        summary = reader.get_summary()
        assert summary.statistics.message_count == 3 * n
        assert sorted(summary.statistics.channel_message_counts.values()) == [n, n, n]
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            typ: 'ros2msg' for typ, _ in TOPICS.values()}
        for ch in summary.channels.values():
            assert ch.message_encoding == 'cdr'
            assert ch.metadata['topic_type_hash'] == mcap_io.type_description_hash(
                TOPICS[ch.topic][0])
            qos, = yaml.safe_load(ch.metadata['offered_qos_profiles'])
            assert qos['reliability'] == 'reliable'
        assert {c.compression for c in summary.chunk_indexes} == {
            '' if compression == 'none' else compression}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        seen = {t: [] for t in TOPICS}
        for _, ch, msg, dec in reader.iter_decoded_messages(log_time_order=True):
            seen[ch.topic].append((msg.log_time, dec))
    # every record's CRC
    with open(path, 'rb') as f:
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 0

    assert [d.clock.nanosec for _, d in seen['/clock']] == [k * 10**6 for k in range(n)]
    assert list(seen['/joint_states'][5][1].position) == pytest.approx([5e-3, 1e-2, 1.5e-2])
    assert [d.wrench.force.z for _, d in seen['/contact_wrench']] == [-float(k) for k in range(n)]

    assert {k: json.loads(v) for k, v in meta['uam_session'].items()} == SESSION
    assert json.loads(meta['uam_recording']['cut_short']) is False
    bag = yaml.safe_load(meta['rosbag2']['serialized_metadata'])
    assert bag['version'] == 9 and bag['storage_identifier'] == 'mcap'
    assert bag['message_count'] == 3 * n and bag['relative_file_paths'] == ['s.mcap']
    assert bag['starting_time'] == {'nanoseconds_since_epoch': 10**9}
    assert bag['duration'] == {'nanoseconds': (n - 1) * 10**6}
    tm = {t['topic_metadata']['name']: t for t in bag['topics_with_message_count']}
    assert tm['/joint_states']['message_count'] == n
    assert tm['/joint_states']['topic_metadata']['type'] == 'sensor_msgs/msg/JointState'
    assert tm['/joint_states']['topic_metadata']['offered_qos_profiles'][0]['history'] == 'unknown'

    from rosbags.highlevel import AnyReader
    with AnyReader([path]) as r:
        assert {c.topic: (c.msgtype, c.msgcount) for c in r.connections} == {
            t: (typ, n) for t, (typ, _) in TOPICS.items()}
        got = [(c.topic, ts, r.deserialize(raw, c.msgtype)) for c, ts, raw in r.messages()]
    js = [m for t, _, m in got if t == '/joint_states']
    assert [m.header.stamp.nanosec for m in js] == [k * 10**6 for k in range(n)]
    assert js[7].position.tolist() == pytest.approx([7e-3, 14e-3, 21e-3])
    assert [ts for t, ts, _ in got if t == '/clock'] == [10**9 + k * 10**6 for k in range(n)]

    info = mcap_io.scan(path)
    assert info.complete and not info.cut_short and info.session == SESSION
    assert mcap_io.read_session(path)['cut_short'] is False


# ----------------------------------------------------------------------------- unit: crashes

_FULL: dict = {}


def _full_session():
    """The reference file, its record boundaries and its messages (built once)."""
    if not _FULL:
        from mcap.stream_reader import StreamReader
        d = Path(tempfile.mkdtemp(prefix='uam_mcap_'))
        marks = write_session(d / 'full.mcap', ticks=300, flush_every=50)
        data = (d / 'full.mcap').read_bytes()
        msgs = [(m.topic, m.log_time, m.data)
                for m in mcap_io.RecordingReader(d / 'full.mcap').messages()]
        ends = {}   # record type -> end offset of its first occurrence
        f = io.BytesIO(data)
        for rec in StreamReader(f, emit_chunks=True).records:
            ends.setdefault(type(rec).__name__, f.tell())
        _FULL.update(dir=d, data=data, marks=marks, msgs=msgs, ends=ends)
    return _FULL


def check_cut(cut: int):
    """A file cut at byte ``cut`` (a killed writer, a full disk) gives the messages of every
    chunk written whole, in order; recover() turns it into a complete file rosbags reads."""
    from mcap.reader import NonSeekingReader
    from rosbags.rosbag2 import Reader
    full = _full_session()
    data, msgs, ends = full['data'], full['msgs'], full['ends']
    with tempfile.TemporaryDirectory(dir=full['dir']) as d:
        path = Path(d) / 'cut.mcap'
        path.write_bytes(data[:cut])
        reader = mcap_io.RecordingReader(path)
        got = [(m.topic, m.log_time, m.data) for m in reader.messages()]
        assert got == msgs[:len(got)]
        assert len(got) >= max([n for end, n in full['marks'] if end <= cut], default=0)
        assert reader.complete == (cut == len(data))
        if cut == len(data):
            return
        assert reader.truncated_at is not None and reader.truncated_at <= cut

        # mcap's own streaming reader: the same prefix, then an exception
        n = 0
        with pytest.raises(Exception):
            with open(path, 'rb') as f:
                for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                    n += 1
        assert n == len(got)
        with pytest.raises(Exception):   # rosbags needs the footer
            with Reader(path) as r:
                list(r.messages())

        out = Path(d) / 'rec.mcap'
        if cut < ends['Header']:   # not even a header: nothing to recover
            with pytest.raises(mcap_io.McapError, match='no MCAP header'):
                mcap_io.recover(path, out)
            return
        report = mcap_io.recover(path, out)
        assert report.messages == len(got) and not report.was_complete
        info = mcap_io.scan(out)
        assert info.complete and info.cut_short
        end = mcap_io.decode_values(info.metadata['uam_recording'])
        assert end['cut_short'] is True and end['end_reason'] == 'recovered'
        assert info.session == (SESSION if cut >= ends['Metadata'] else {})
        with Reader(out) as r:
            assert r.message_count == len(got)
            assert [raw for _, _, raw in r.messages()] == [m[2] for m in got]


@pytest.mark.unit
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frac=st.floats(min_value=0.0, max_value=1.0))
def test_cut_anywhere_reads_a_prefix_and_recovers(frac):
    check_cut(int(frac * len(_full_session()['data'])))


@pytest.mark.unit
def test_cut_at_record_boundaries_reads_a_prefix_and_recovers():
    full = _full_session()
    cuts = {0, 7, 8, 9, len(full['data']) - 1, len(full['data']) - 8}
    for end in list(full['ends'].values()) + [m for m, _ in full['marks']]:
        cuts |= {end - 1, end, end + 1}
    for cut in sorted(c for c in cuts if 0 <= c <= len(full['data'])):
        check_cut(cut)


@pytest.mark.unit
def test_a_damaged_file_is_told_from_a_cut_one(tmp_path):
    """A file as written passes every check (chunk, data-section and summary CRCs, the
    session record's checksum); bits flipped inside a chunk are damage, not a cut: that
    chunk is named and lost, the chunks after it read through the summary's index, and
    recover() rewrites what passes into a clean file marked cut short (issue 21; the fuzz
    test of a real session is test_damaged.py)."""
    from mcap.reader import make_reader
    full = _full_session()
    path = tmp_path / 'ok.mcap'
    path.write_bytes(full['data'])
    info = mcap_io.scan(path)
    assert info.checks == {'summary_crc': 'ok', 'data_crc': 'ok', 'chunk_crcs': 'ok',
                           'metadata_crc': 'ok'}
    assert not info.damaged and not info.cut_short
    with open(path, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == 6                      # one per flush, 50 ticks each
    third = chunks[2]
    b = bytearray(full['data'])
    for o in (third.chunk_start_offset + 99, third.chunk_start_offset + third.chunk_length - 10):
        b[o] ^= 0x40
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(b))
    reader = mcap_io.RecordingReader(bad)
    got = [(m.topic, m.log_time, m.data) for m in reader.messages()]
    lost = {10**9 + k * 10**6 for k in range(100, 150)}
    assert got == [m for m in full['msgs'] if m[1] not in lost]
    assert reader.complete and reader.truncated_at is None
    assert [(c.index, c.messages) for c in reader.damaged_chunks] == [
        (2, {t: 50 for t in TOPICS})]
    assert len(reader.damage) == 1 and reader.damage[0].startswith('chunk 3 of 6 (bytes ')
    info = mcap_io.scan(bad)
    assert info.damaged and info.cut_short and info.lost_counts == {t: 50 for t in TOPICS}
    assert info.checks['chunk_crcs'] == 'failed' and info.checks['summary_crc'] == 'ok'
    report = mcap_io.recover(bad, tmp_path / 'fixed.mcap')
    assert report.messages == 750 and report.damage == reader.damage
    fixed = mcap_io.scan(tmp_path / 'fixed.mcap')
    assert not fixed.damaged and fixed.cut_short and sum(fixed.message_counts.values()) == 750
    end = mcap_io.decode_values(fixed.metadata['uam_recording'])
    assert end['end_reason'] == 'recovered' and end['damage'] == reader.damage


@pytest.mark.unit
def test_recover_in_place_and_of_a_complete_file(tmp_path):
    path = tmp_path / 's.mcap'
    write_session(path, ticks=100)
    data = path.read_bytes()
    path.write_bytes(data[:len(data) * 2 // 3])
    r = mcap_io.recover(path, path)
    assert not r.was_complete and r.messages > 0 and mcap_io.scan(path).complete
    assert mcap_io.read_session(path)['cut_short'] is True
    # a complete, clean file stays clean
    good = tmp_path / 'good.mcap'
    write_session(good, ticks=50)
    r = mcap_io.recover(good, tmp_path / 'copy.mcap')
    assert r.was_complete and r.messages == 150
    assert mcap_io.read_session(tmp_path / 'copy.mcap')['cut_short'] is False


# ----------------------------------------------------------------------------- the node

PUBLISHER = textwrap.dedent('''
    """Publish N ticks of /clock, /joint_states, /contact_wrench at RATE Hz, reliable, keep_last
    DEPTH; start when the node 'recorder' subscribes to the topics WAIT (comma-separated,
    default all); end when all is acknowledged (up to ACK s)."""
    import sys, time
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, HistoryPolicy
    from sensor_msgs.msg import JointState
    from geometry_msgs.msg import WrenchStamped
    from rosgraph_msgs.msg import Clock
    n, rate, depth, ack = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    rclpy.init()
    node = Node('test_publisher')
    q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    clock = node.create_publisher(Clock, '/clock', q)
    joints = node.create_publisher(JointState, '/joint_states', q)
    wrench = node.create_publisher(WrenchStamped, '/contact_wrench', q)
    pubs = [clock, joints, wrench]
    wait = sys.argv[5].split(',') if len(sys.argv) > 5 else [p.topic_name for p in pubs]
    t0 = time.monotonic()
    from uam_control.ros.recorder import missing_recorder
    while missing_recorder(node, [p for p in pubs if p.topic_name in wait]):
        if time.monotonic() - t0 > 60:
            sys.exit('no subscriber within 60 s')
        time.sleep(0.01)
    print('matched', flush=True)
    start = time.monotonic() + 0.02
    for k in range(n):
        d = start + k / rate - time.monotonic()
        if d > 0:
            time.sleep(d)
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        clock.publish(c)
        js = JointState()
        js.header.stamp = c.clock
        js.name = ['joint_1', 'joint_2', 'joint_3']
        js.position = [k * 1e-3, 2 * k * 1e-3, 3 * k * 1e-3]
        joints.publish(js)
        w = WrenchStamped()
        w.header.stamp = c.clock
        w.header.frame_id = 'body'
        w.wrench.force.x, w.wrench.force.z = float(k), -float(k)
        wrench.publish(w)
        if k % 100 == 99:
            print(f'tick {k + 1}', flush=True)
    acked = all(p.wait_for_all_acked(Duration(seconds=ack)) for p in pubs)
    print(f'published {n} per topic in {time.monotonic() - start:.3f} s, acked {acked}', flush=True)
    node.destroy_node()
    rclpy.shutdown()
''')
STARTUP = 90.0  # s: interpreter re-exec, imports and discovery on a loaded two-core machine


def recorder_argv(output, **kw):
    from uam_control.ros.recorder import recorder_arguments
    return [sys.executable, '-m', 'uam_control.ros.recorder'] + recorder_arguments(output, **kw)


def cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as f:
        rest = f.read().rsplit(')', 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / os.sysconf('SC_CLK_TCK')


@pytest.fixture
def publisher_script(tmp_path):
    path = tmp_path / 'test_publisher.py'
    path.write_text(PUBLISHER)
    return path


@pytest.mark.ros
@pytest.mark.slow
def test_round_trip_1khz_nothing_lost(procs, tmp_path, publisher_script):
    """1000 ticks of three types at 1 kHz: every message recorded once, in order, intact;
    the file is read back by mcap (with mcap_ros2's decoder) and by rosbags."""
    n = 1000
    out = tmp_path / 'session.mcap'
    rec = procs.start('recorder', recorder_argv(out, session=SESSION,
                                                exclude=['/rosout', '/parameter_events']))
    procs.wait_for_output('recorder', 'recording to', STARTUP)
    procs.start('pub', [sys.executable, str(publisher_script), str(n), '1000', '1000', '10'])
    procs.wait_for_output('pub', 'matched', STARTUP, stream='stdout')
    cpu0, t0 = cpu_seconds(rec.pid), time.monotonic()
    procs.wait_for_output('pub', 'published', STARTUP, stream='stdout')
    cpu, wall = cpu_seconds(rec.pid) - cpu0, time.monotonic() - t0
    assert procs.wait('pub', 30) == 0, procs.describe(['pub'])
    rec.send_signal(signal.SIGINT)
    assert procs.wait('recorder', 30) == 0
    assert 'acked True' in procs.stdout('pub')
    print(f'\nrecorder: {cpu:.2f} CPU s over {wall:.2f} s for {3 * n} messages '
          f'({1e6 * cpu / (3 * n):.0f} us per message; the wall time includes the final '
          f'acknowledgement wait)')

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    seen = {t: [] for t in TOPICS}
    with open(out, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for _, ch, msg, dec in reader.iter_decoded_messages(log_time_order=False):
            seen[ch.topic].append((msg, dec))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert {t: len(v) for t, v in seen.items()} == {t: n for t in TOPICS}
    for t, v in seen.items():   # once each, in publication order
        assert [m.sequence for m, _ in v] == list(range(1, n + 1)), t
        assert all(m.publish_time <= m.log_time for m, _ in v), t   # sent before received
    assert [d.clock.nanosec for _, d in seen['/clock']][:3] == [0, 10**6, 2 * 10**6]
    assert [d.position[2] for _, d in seen['/joint_states']] == pytest.approx(
        [3e-3 * k for k in range(n)])
    assert [d.wrench.force.z for _, d in seen['/contact_wrench']] == [-float(k) for k in range(n)]
    log_times = [m.log_time for v in seen.values() for m, _ in v]
    assert abs(min(log_times) / 1e9 - time.time()) < 600   # system time (no use_sim_time)

    for ch in summary.channels.values():
        qos, = yaml.safe_load(ch.metadata['offered_qos_profiles'])   # the one publisher
        assert (qos['reliability'], qos['durability']) == ('reliable', 'volatile')
        assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
    session = {k: json.loads(v) for k, v in meta['uam_session'].items()}
    assert {k: session[k] for k in SESSION} == SESSION
    assert session['time_source'] == 'system' and 'package_version' in session
    end = mcap_io.decode_values(meta['uam_recording'])
    assert end['cut_short'] is False and end['end_reason'] == 'SIGINT'
    bag = yaml.safe_load(meta['rosbag2']['serialized_metadata'])
    assert bag['message_count'] == 3 * n

    from rosbags.highlevel import AnyReader
    with AnyReader([out]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == {t: n for t in TOPICS}
        ws = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()
              if c.topic == '/contact_wrench']
    assert [w.wrench.force.x for w in ws] == [float(k) for k in range(n)]
    assert ws[0].header.frame_id == 'body'


@pytest.mark.ros
@pytest.mark.slow
def test_sigkill_leaves_a_readable_prefix_that_recover_completes(procs, tmp_path,
                                                                 publisher_script):
    out = tmp_path / 'killed.mcap'
    # only two of the three topics, given by name (subscribed once discovered)
    rec = procs.start('recorder', recorder_argv(out, session=SESSION, flush_period=0.2,
                                                topics=['/clock', '/joint_states']))
    procs.wait_for_output('recorder', 'recording to', STARTUP)
    procs.start('pub', [sys.executable, str(publisher_script), '4000', '1000', '1000', '1',
                        '/clock,/joint_states'])
    procs.wait_for_output('pub', 'tick 1000', STARTUP, stream='stdout')
    time.sleep(0.5)
    os.kill(rec.pid, signal.SIGKILL)
    assert procs.wait('recorder', 10) == -signal.SIGKILL
    procs.stop(['pub'])

    info = mcap_io.scan(out)
    assert not info.complete and info.error
    assert set(info.message_counts) == {'/clock', '/joint_states'}
    # at least what had been flushed 0.2 s before the last tick we saw
    assert min(info.message_counts.values()) >= 500, info.message_counts
    assert info.session['case'] == SESSION['case']
    for t in ('/clock', '/joint_states'):   # a gap-free prefix
        seqs = [m.sequence for m in mcap_io.RecordingReader(out).messages([t])]
        assert seqs == list(range(1, len(seqs) + 1))

    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader
    n = 0
    with pytest.raises(EndOfFile), open(out, 'rb') as f:
        for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            n += 1
    assert n == sum(info.message_counts.values())
    from rosbags.highlevel import AnyReader, AnyReaderError
    with pytest.raises(AnyReaderError, match='magic'):
        with AnyReader([out]):
            pass

    fixed = tmp_path / 'fixed.mcap'
    report = mcap_io.recover(out, fixed)
    assert report.messages == n and report.topics == info.message_counts
    with AnyReader([fixed]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == info.message_counts
        clocks = [r.deserialize(raw, c.msgtype).clock for c, _, raw in r.messages()
                  if c.topic == '/clock']
    assert [c.sec * 10**9 + c.nanosec for c in clocks] == [k * 10**6 for k in range(len(clocks))]
    session = mcap_io.read_session(fixed)
    assert session['cut_short'] is True and session['controller'] == 'fontsm_dob'


ODD_PUBLISHER = textwrap.dedent('''
    """Stack topics with another type, QoS or timing than the recorder expects: /plan latched
    and published once before the recorder starts, /plant_status as std_msgs/String,
    /ee_accel best effort; then M messages each on the last two at 200 Hz."""
    import sys, time
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
    from std_msgs.msg import String
    from geometry_msgs.msg import AccelStamped
    from trajectory_msgs.msg import JointTrajectory
    m = int(sys.argv[1])
    rclpy.init()
    node = Node('odd_publisher')
    plan = node.create_publisher(JointTrajectory, '/plan', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    status = node.create_publisher(String, '/plant_status', 10)
    accel = node.create_publisher(AccelStamped, '/ee_accel', QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    msg = JointTrajectory()
    msg.joint_names = ['joint_1']
    plan.publish(msg)
    print('plan published', flush=True)
    from uam_control.ros.recorder import missing_recorder
    t0 = time.monotonic()
    while missing_recorder(node, [plan, status, accel]):
        if time.monotonic() - t0 > 60:
            sys.exit(f'recorder missing on {missing_recorder(node, [plan, status, accel])}')
        time.sleep(0.02)
    time.sleep(0.2)
    for k in range(m):
        status.publish(String(data=f'status {k}'))
        a = AccelStamped()
        a.accel.linear.x = float(k)
        accel.publish(a)
        time.sleep(0.005)
    time.sleep(0.5)
    print('done', flush=True)
    node.destroy_node()
    rclpy.shutdown()
''')


@pytest.mark.ros
@pytest.mark.slow
def test_stack_topics_adapt_to_their_actual_publishers(procs, tmp_path):
    """The stack's topics are subscribed before any publisher exists, with a type and
    reliable volatile QoS; the recorder re-subscribes when the publishers differ."""
    script = tmp_path / 'odd_publisher.py'
    script.write_text(ODD_PUBLISHER)
    out = tmp_path / 'odd.mcap'
    m = 50
    procs.start('pub', [sys.executable, str(script), str(m)])
    procs.wait_for_output('pub', 'plan published', STARTUP, stream='stdout')
    rec = procs.start('recorder', recorder_argv(out))   # after the latched /plan went out
    assert procs.wait('pub', STARTUP + 30) == 0, procs.describe()
    rec.send_signal(signal.SIGINT)
    assert procs.wait('recorder', 30) == 0
    info = mcap_io.scan(out)
    assert info.message_counts['/plan'] == 1              # had as a latched message, once
    assert info.topics['/plant_status'] == 'std_msgs/msg/String'
    assert info.message_counts['/plant_status'] == m
    assert info.message_counts['/ee_accel'] >= 0.8 * m   # best effort
    err = procs.stderr('recorder')
    assert 'published as std_msgs/msg/String' in err
    assert 'resubscribed /ee_accel (best effort' in err
    texts = [d.data for _, d in mcap_io.decoded_messages(out, ['/plant_status'])]
    assert texts == [f'status {k}' for k in range(m)]


@pytest.mark.ros
def test_bad_parameters_fail_fast(procs, tmp_path):
    existing = tmp_path / 'exists.mcap'
    existing.write_bytes(b'x')
    procs.start('exists', recorder_argv(existing))
    procs.start('json', [sys.executable, '-m', 'uam_control.ros.recorder', '--ros-args',
                         '-p', f'output:={tmp_path / "b.mcap"}', '-p',
                         "session_metadata:='[1, 2]'"])
    assert procs.wait('exists', STARTUP) == 1 and procs.wait('json', STARTUP) == 1
    assert 'overwrite' in procs.stderr('exists') and existing.read_bytes() == b'x'
    assert 'JSON object' in procs.stderr('json') and not (tmp_path / 'b.mcap').exists()


@pytest.mark.unit
@pytest.mark.parametrize('value, want', [('', ''), ('/watch', '/watch'), ('/watch/', '/watch'),
                                         ('/a/b_2', '/a/b_2'), ('watch', None), ('/2x', None),
                                         ('/a//b', None), ('/a b', None), ('/a__b', None)])
def test_the_relay_namespace_is_an_absolute_ros_namespace_or_off(value, want):
    from uam_control.ros.recorder import relay_namespace
    if want is None:
        with pytest.raises(ValueError, match='not an absolute ROS namespace'):
            relay_namespace(value)
    else:
        assert relay_namespace(value) == want


@pytest.mark.unit
def test_recorder_arguments_quote_for_rcl():
    from uam_control.ros.recorder import clock_ns, recorder_arguments
    args = recorder_arguments('/tmp/x y.mcap', session={'note': "it's {json}: [1]"},
                              topics=['/a', '/b:std_msgs/msg/String'], use_sim_time=True,
                              flush_period=0.25, compression='lz4')
    assert "session_metadata:='{\"note\": \"it''s {json}: [1]\"}'" in args
    assert "topics:=['/a','/b:std_msgs/msg/String']" in args
    assert 'use_sim_time:=true' in args and "compression:='lz4'" in args
    # what rcl makes of them: the parameter overrides parse (no exception)
    from rclpy.utilities import remove_ros_args
    assert remove_ros_args(['recorder', *args]) == ['recorder']
    assert clock_ns(clock_cdr(1234)) == 1234 * 10**6


def _canonical(path, skip=('/rosout', '/parameter_events')) -> dict[str, list]:
    """topic -> [(sequence, CDR)] of a recording, the CDR re-made by rosbags from the
    decoded message (rclpy's serializer leaves stray bytes in alignment pads and past the
    end; the message they carry is what is compared)."""
    ts = typestore()
    info = mcap_io.scan(path)
    out: dict[str, list] = {}
    for m in mcap_io.RecordingReader(path).messages():
        if m.topic in skip:
            continue
        typ = info.topics[m.topic]
        out.setdefault(m.topic, []).append(
            (m.sequence, bytes(ts.serialize_cdr(ts.deserialize_cdr(m.data, typ), typ))))
    return out


@pytest.mark.ros
@pytest.mark.slow
def test_a_composed_runs_tick_bundle_records_what_its_topics_would(procs, tmp_path):
    """A composed lockstep run recorded twice: per topic (a DDS write per topic and tick)
    and with ``bundle:=true`` (the process's tick bundle, one write per tick). The two
    recordings hold the same messages on the same topics, numbered alike, in the same
    order; the bundles were all read, none carried a topic also subscribed directly. A
    watcher matched to the recorder's copy of /joint_states before the run has it from the
    bundles, every tick relayed."""
    from uam_control.config import config_dir
    from uam_control.ros.interface import read_end_record
    files = [config_dir() / 'uam.yaml', config_dir() / 'profile_tuned.yaml']
    composed = [sys.executable, '-m', 'uam_sim.ros.composed', '--ros-args']
    for f in files:
        composed += ['--params-file', str(f)]
    for k, v in {'use_sim_time': 'true', 'case': 'case2', 'mode': 'lockstep',
                 'controller.algorithm': 'fontsm_dob', 'duration': '0.2',
                 'wait_for_recorder': 'true', 'resend_period': '1.0',
                 'wait_for_nodes': 'planner,observer,controller'}.items():
        composed += ['-p', f'{k}:={v}']
    ticks = 201
    got, ends = {}, {}
    for mode in ('topics', 'bundle'):
        out, end = tmp_path / f'{mode}.mcap', tmp_path / f'{mode}.end.json'
        rec = procs.start(f'rec_{mode}', recorder_argv(
            out, session=SESSION, use_sim_time=True, expect_done=True, end_record=str(end),
            exclude=['/parameter_events'], bundle=(mode == 'bundle'), relay='/watch'))
        procs.wait_for_output(f'rec_{mode}', 'recording to', STARTUP)
        if mode == 'bundle':
            watcher = Path(__file__).with_name('intruder.py')
            procs.start('watcher', [sys.executable, str(watcher), 'echo', '/watch/joint_states',
                                    '--seconds', str(STARTUP + 60)])
            procs.wait_for_output('watcher', 'matched', STARTUP, stream='stdout')
        procs.start(f'composed_{mode}', composed)
        assert procs.wait(f'composed_{mode}', STARTUP + 60) == 0, procs.describe()
        time.sleep(0.5)   # the last messages in (the process waited for their acks)
        rec.send_signal(signal.SIGINT)
        assert procs.wait(f'rec_{mode}', 30) == 0, procs.describe([f'rec_{mode}'])
        got[mode], ends[mode] = _canonical(out), read_end_record(end)
        assert mcap_io.read_session(out)['recorder_bundle'] is (mode == 'bundle')
    a, b = got['topics'], got['bundle']
    assert sorted(a) == sorted(b)
    assert len(a['/joint_states']) == ticks and len(a['/effort_command']) == ticks
    for topic in a:
        assert [s for s, _ in b[topic]] == [s for s, _ in a[topic]], topic
    # all alike but the plant's progress, whose wall-clock columns differ from run to run
    differ = sorted(t for t in a if b[t] != a[t])
    assert differ in ([], ['/plant_status']), differ
    bundle = ends['bundle']['bundle']
    assert bundle['unreadable'] == 0 and bundle['duplicates_dropped'] == 0, bundle
    # in lockstep the ticks follow each other in the bus: a bundle each 2 ms of deliveries
    # (spin_nodes), not one at the end; at most one a tick (and the last)
    assert 5 <= bundle['bundles'] <= ticks + 1, bundle
    assert ends['topics']['bundle'] is None
    procs.procs['watcher'].send_signal(signal.SIGINT)
    assert procs.wait('watcher', 30) == 0, procs.describe(['watcher'])
    line = procs.stdout('watcher').strip().splitlines()[-1]
    n, first, last, order = re.fullmatch(r'received (\d+), ticks (-?\d+)\.\.(-?\d+), '
                                         r'in order (\w+), matched \d+', line).groups()
    assert ends['bundle']['relayed']['/joint_states'] == ticks, ends['bundle']['relayed']
    # best effort, keep_last 10: a burst of ticks in one bundle may overrun the watcher
    assert 0 < int(n) <= ticks and order == 'True' and int(last) == ticks - 1, line
    print(f'\nrecorded alike per topic and in {bundle["bundles"]} bundles: '
          f'{ {t: len(v) for t, v in a.items()} }')
