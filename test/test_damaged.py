"""Damaged recordings (issue 21): uam-analyze tells a truncated file from a corrupted one.

One session (case 2, FONTSM-DOB, 0.2 s) is recorded once for the module, in-process and
without DDS: the run of :func:`uam_sim.simulate.simulate`, its ticks published as the
nodes publish them (the stack's message builders, ``uam_control.ros.messages``),
serialized by mcap_ros2's encoder (rclpy's serializer leaves the alignment padding and a
few trailing bytes as it finds them in memory; this one writes zeros: the same file every
time, so that a seed is a case) and written by the recorder's writer
(``mcap_io.SessionWriter``) in small chunks (4 KiB: 56 of them), so that a damage takes a
few ticks, not the run. What each chunk holds is read with the mcap package's own reader
(the summary's chunk index, ``breakup_chunk`` with its CRC), sharing no code with
:mod:`uam_control.mcap_io`'s.

Then the file is damaged, seeded: bits flipped, blocks overwritten (random bytes or
zeros), the file truncated. Every case must end in a clean report with the exit code of
its class (intact 0; truncated 0, or 2 when not one tick is left; damaged 6, or 0 with
``--accept-partial``), never a traceback; a damaged file's metrics are never printed as a
whole run's; the messages read are the original's less exactly those of the chunks
reported lost; the ticks reported lost, per topic, are exactly those not read; and the
metrics printed are those of the intact run over the ticks analysed (unless the report says
that the session record itself is not to be trusted).
"""
from __future__ import annotations

import json
import random
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from uam_control import mcap_io
from uam_control.ros.interface import EXIT_DAMAGED

CASE, CTRL, DURATION = 'case2', 'fontsm_dob', 0.2
TICKS = 201
DT_NS = 1_000_000
CHUNK = 4096
SEED = 21


class Base:
    """The module's recording and what the mcap package reads in it."""

    def __init__(self, path: Path):
        from mcap.data_stream import ReadDataStream
        from mcap.reader import make_reader
        from mcap.records import Chunk, Message
        from mcap.stream_reader import breakup_chunk
        from mcap_ros2.decoder import DecoderFactory
        from uam_control.tools.analyze import PER_TICK_TOPICS, load_session

        self.path = path
        self.data = path.read_bytes()
        decoders = DecoderFactory()
        #: per chunk: (offset, length, [(topic, log_time, data)], {topic: {tick}})
        self.chunks = []
        tick_of = {}
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
            for ci in summary.chunk_indexes:
                f.seek(ci.chunk_start_offset + 9)
                chunk = Chunk.read(ReadDataStream(f))
                msgs, ticks = [], {}
                for rec in breakup_chunk(chunk, validate_crc=True):
                    if not isinstance(rec, Message):
                        continue
                    ch = summary.channels[rec.channel_id]
                    msgs.append((ch.topic, rec.log_time, rec.data))
                    if ch.topic in PER_TICK_TOPICS:
                        sc = summary.schemas[ch.schema_id]
                        msg = decoders.decoder_for(ch.message_encoding, sc)(rec.data)
                        k = _tick(ch.topic, msg)
                        ticks.setdefault(ch.topic, set()).add(k)
                        tick_of[msgs[-1]] = k
                self.chunks.append((ci.chunk_start_offset, ci.chunk_length, msgs, ticks))
        self.messages = [m for c in self.chunks for m in c[2]]
        self.tick_of = {m: k for m, k in tick_of.items()}   # per-tick message -> its tick
        self.ticks = {}                   # topic -> every tick recorded
        for (topic, _, _), k in self.tick_of.items():
            self.ticks.setdefault(topic, set()).add(k)
        self.analysis = load_session(path)
        footer = len(self.data) - 8 - 29
        self.summary_start = int.from_bytes(self.data[footer + 9:footer + 17], 'little')

    def metrics(self, first: int, ticks: int) -> dict[str, float]:
        """The intact run's metrics over ticks [first, first + ticks)."""
        from uam_control.metrics import case_metrics
        return case_metrics(self.analysis.result.slice(first, first + ticks))

    def ticks_read(self, got) -> dict[str, set[int]]:
        """topic -> ticks of the per-tick messages among ``got`` (messages read)."""
        out: dict[str, set[int]] = {}
        for m in got:
            if m in self.tick_of:
                out.setdefault(m[0], set()).add(self.tick_of[m])
        return out


def _tick(topic: str, msg) -> int:
    if topic == '/controller_state':
        return int(round(msg.data[0]))
    st = msg.clock if topic == '/clock' else msg.header.stamp
    return round((st.sec * 10**9 + st.nanosec) / DT_NS)


def record(path: Path) -> None:
    """The session, as the recorder of a lockstep run writes it (see the module docstring):
    per tick the plant's topics, the command and the controller state, stamped t_k."""
    from mcap_ros2._dynamic import serialize_dynamic
    from uam_control.config import load_config, to_dict
    from uam_control.ros import messages as M
    from uam_control.ros.interface import (CONTROLLER_STATE_FIELDS, JOINT_NAMES, MOTOR_NAMES,
                                           TOPIC_TYPES, TOPICS)
    from std_msgs.msg import String
    from uam_sim.simulate import simulate

    encoders = {}

    def cdr(key: str, msg) -> bytes:
        typ = TOPIC_TYPES[key]
        if typ not in encoders:
            encoders[typ] = serialize_dynamic(typ, mcap_io.message_definition(typ))[typ]
        return bytes(encoders[typ](msg))

    cfg = load_config()
    r = simulate(cfg, case=CASE, controller=CTRL, duration=DURATION)
    dt_ns = M.dt_nanoseconds(cfg.simulation.dt)
    session = {'case': CASE, 'controller': CTRL, 'mode': 'lockstep', 'processes': 'in-process',
               'duration': DURATION, 'ticks': len(r.t), 'dt': cfg.simulation.dt,
               'seed': cfg.disturbance.seed, 'parameters': to_dict(cfg)}
    keys = ('joint_states', 'motor_states', 'contact_wrench', 'disturbance', 'base_accel',
            'effort_command', 'controller_state', 'run_status')
    with mcap_io.SessionWriter(path, session=session, chunk_size=CHUNK) as w:
        ids = {k: w.add_topic(TOPICS[k], TOPIC_TYPES[k]) for k in keys}
        zero = np.zeros(2)
        for k in range(len(r.t)):
            st = M.tick_stamp(k, dt_ns)
            state = {'k': k, 't': r.t[k], 'X_d': r.Xd[k], 'X_r': r.Xr[k], 'u': r.u[k],
                     's': r.s[k], 'phi_hat': r.phi_hat[k], 'w_hat': zero, 'q_d': r.q_ref[k],
                     'tau': r.tau[k]}
            for key, msg in (
                    ('joint_states', M.joint_state_msg(st, JOINT_NAMES, r.q[k], r.qdot[k],
                                                       r.tau_applied[k])),
                    ('motor_states', M.joint_state_msg(st, MOTOR_NAMES, r.theta[k])),
                    ('contact_wrench', M.wrench_msg(st, r.F_e[k])),
                    ('disturbance', M.wrench_msg(st, r.disturbance[k])),
                    ('base_accel', M.accel_msg(st, r.base_accel[k])),
                    ('effort_command', M.joint_state_msg(st, MOTOR_NAMES, effort=r.tau[k])),
                    ('controller_state', M.labelled_msg(CTRL, CONTROLLER_STATE_FIELDS, state))):
                t = 10**9 + k * dt_ns
                w.write(ids[key], t, cdr(key, msg), t, k + 1)
        w.write(ids['run_status'], t, cdr('run_status', String(data='done')), t, 1)


@pytest.fixture(scope='module')
def base(tmp_path_factory) -> Base:
    path = tmp_path_factory.mktemp('damaged') / 'session.mcap'
    record(path)
    b = Base(path)
    assert len(b.chunks) >= 20 and b.analysis.ticks == TICKS and not b.analysis.cut_short, \
        b.analysis.cut_reasons
    return b


# ----------------------------------------------------------------------------- damage

def alter(data: bytes, rng: random.Random, kind: str) -> bytes:
    """``data`` damaged one way: 'flip' (1-4 bits anywhere), 'block' (1 B to 4 KiB
    overwritten with random bytes or zeros) or 'truncate' (cut anywhere)."""
    b = bytearray(data)
    if kind == 'flip':
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif kind == 'block':
        n = rng.choice((1, 9, 64, 700, 4096))
        i = rng.randrange(len(b))
        n = min(n, len(b) - i)
        b[i:i + n] = bytes(rng.getrandbits(8) for _ in range(n)) if rng.random() < 0.6 \
            else bytes(n)
    else:
        del b[rng.randrange(len(b)):]
    return bytes(b)


def expected_class(base: Base, damaged: bytes) -> set[str]:
    """What the damaged file is: {'intact'}, {'truncated'}, {'damaged'}, or either of the
    last two when both the closing magic and the footer record's header are overwritten
    (the file then ends as a cut one would: nothing tells them apart)."""
    data = base.data
    if len(damaged) < len(data):
        return {'truncated'}
    if damaged == data:
        return {'intact'}
    n = len(data)
    if damaged[n - 8:] != data[n - 8:] and damaged[n - 37:n - 28] != data[n - 37:n - 28]:
        return {'truncated', 'damaged'}
    return {'damaged'}


def changed_spans(a: bytes, b: bytes) -> list[tuple[int, int]]:
    diff = np.flatnonzero(np.frombuffer(a, np.uint8) != np.frombuffer(b[:len(a)], np.uint8))
    return [(int(i), int(i) + 1) for i in diff]


def cases(n_each: int, seed: int):
    rng = random.Random(seed)
    for i in range(n_each):
        for kind in ('flip', 'block', 'truncate'):
            yield f'{kind} #{i} (seed {seed})', kind, rng


# ----------------------------------------------------------------------------- the reader

def _read(path: Path):
    reader = mcap_io.RecordingReader(path)
    got = [(m.topic, m.log_time, m.data) for m in reader.messages()]
    return reader, got


def _is_subsequence(got, full) -> bool:
    it = iter(full)
    return all(any(m == x for x in it) for m in got)


@pytest.mark.closed_loop
@pytest.mark.slow
def test_the_reader_never_returns_a_damaged_message(base, tmp_path):
    """Seeded bit flips, overwritten blocks and truncations, read by mcap_io: never an
    exception; the class is right (a truncation is cut short and not damaged, any change
    of a finished file is damaged); every message read is the original's, in order; with
    the summary intact, what is read is exactly the original less the chunks said lost,
    and only chunks that the damage touched are."""
    path = tmp_path / 'fz.mcap'
    seen = Counter()
    for name, kind, rng in cases(25, SEED):
        damaged = alter(base.data, rng, kind)
        path.write_bytes(damaged)
        reader, got = _read(path)
        cls = 'truncated' if not reader.complete else ('damaged' if reader.damage else 'intact')
        assert cls in expected_class(base, damaged), (name, reader.damage, reader.error)
        seen[kind, cls] += 1
        if cls == 'truncated':
            assert got == base.messages[:len(got)], name
            continue
        assert _is_subsequence(got, base.messages), name
        lost = {c.offset for c in reader.damaged_chunks}
        if reader.summary is not None:
            want = [m for off, _, msgs, _ in base.chunks if off not in lost for m in msgs]
            assert got == want, (name, reader.damage)
            spans = changed_spans(base.data, damaged)
            touched = {off for off, length, _, _ in base.chunks
                       for a, b in spans if a < off + length and b > off}
            assert lost <= touched, (name, lost - touched)
    print('\nreader cases (kind, class): '
          + ', '.join(f'{k}: {n}' for k, n in sorted(seen.items())))
    assert seen['truncate', 'truncated'] == 25
    assert seen['flip', 'damaged'] + seen['block', 'damaged'] >= 40


# ----------------------------------------------------------------------------- uam-analyze

def _analyze(capsys, path: Path, out: Path, *extra: str) -> tuple[int, str, str]:
    from uam_control.tools.analyze import main
    capsys.readouterr()
    code = main([str(path), '--out', str(out), '--no-plots', *extra])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _expand(ranges) -> set[int]:
    out = set()
    for a, b in ranges:
        assert b is not None, ranges
        out.update(range(a, b + 1))
    return out


def check_analysis(base: Base, path: Path, tmp: Path, capsys, name: str) -> str:
    """uam-analyze on one damaged copy, with and without --accept-partial, checked against
    its class. Returns the class seen."""
    damaged = path.read_bytes()
    classes = expected_class(base, damaged)
    out = tmp / 'out'
    code, stdout, err = _analyze(capsys, path, out)
    assert 'Traceback' not in err, (name, err)
    if code == EXIT_DAMAGED:
        assert 'damaged' in classes, (name, err)
        # nothing written, no metrics anywhere, what failed said
        assert not out.exists() and stdout == '', name
        assert 'DAMAGED: ' in err and 'nothing written' in err, (name, err)
        code, stdout, err = _analyze(capsys, path, out, '--accept-partial')
        assert 'Traceback' not in err, (name, err)
        if code == EXIT_DAMAGED:       # nothing of it can be analysed: said, nothing written
            assert 'the file is damaged' in err and not out.exists(), (name, err)
            return 'damaged, nothing to analyse'
        assert code == 0, (name, err)
        row, = json.loads((out / 'metrics.json').read_text())
        assert row['damaged'] is True and row['cut_short'] is True and row['damage'], name
        assert 'DAMAGED' in stdout and f'| {CTRL} (DAMAGED: {row["ticks"]} of' in stdout, name
        assert '| FONTSM-DOB |' not in stdout, name        # never under the plain name
        # the metrics are those of the intact run over the ticks analysed, unless the
        # report says that the session record (the run's parameters) is not to be trusted
        trusted = not any(mcap_io.SESSION_RECORD in d for d in row['damage'])
        want = base.metrics(row['first_tick'], row['ticks'])
        same = all(np.array_equal([row.get(k)], [v], equal_nan=True) for k, v in want.items())
        assert same or not trusted, (name, row['damage'])
        # the ticks said lost are exactly the ticks not read, per topic
        read = base.ticks_read(_read(path)[1])
        for topic, ticks in base.ticks.items():
            missing = ticks - read.get(topic, set())
            said = _expand(row.get('lost', {}).get(topic, {}).get('ticks', []))
            assert said == missing, (name, topic, sorted(said ^ missing)[:10], row['damage'])
        return 'damaged'
    if code == 0 and 'damaged' not in classes and 'intact' in classes:
        assert 'DAMAGED' not in err and 'CUT SHORT' not in err, (name, err)
        return 'intact'
    assert 'truncated' in classes, (name, code, err)
    assert code in (0, 2) and 'DAMAGED' not in err, (name, code, err)
    if code == 0:
        row, = json.loads((out / 'metrics.json').read_text())
        assert row['cut_short'] is True and row['damaged'] is False, name
        assert 'no summary' in err, (name, err)
        return 'truncated'
    assert not out.exists(), name
    return 'truncated, nothing to analyse'


@pytest.mark.closed_loop
@pytest.mark.cli
@pytest.mark.slow
def test_uam_analyze_on_damaged_copies(base, tmp_path, capsys):
    """Seeded bit flips, overwritten blocks and truncations, analysed by uam-analyze (see
    check_analysis): every case ends in a clean report with its class's exit code."""
    path = tmp_path / 'fz.mcap'
    seen = Counter()
    for i, (name, kind, rng) in enumerate(cases(6, SEED + 1)):
        path.write_bytes(alter(base.data, rng, kind))
        seen[kind, check_analysis(base, path, tmp_path / f'c{i}', capsys, name)] += 1
    print('\nuam-analyze cases (kind, class): '
          + ', '.join(f'{k}: {n}' for k, n in sorted(seen.items())))
    assert sum(n for (k, c), n in seen.items()
               if k != 'truncate' and c.startswith('damaged')) >= 10


def _flip(data: bytes, *offsets: int) -> bytes:
    b = bytearray(data)
    for o in offsets:
        b[o] ^= 0x24
    return bytes(b)


@pytest.mark.closed_loop
@pytest.mark.cli
@pytest.mark.slow
def test_a_bad_chunk_is_damage_not_a_cut(base, tmp_path, capsys):
    """The issue's case: bits flipped inside a chunk mid-file. Not "no summary": the chunk
    is named, its ticks reported lost, the chunks after it read, exit 6; with
    --accept-partial the run up to the loss, exit 0."""
    off, length, msgs, ticks = base.chunks[len(base.chunks) // 2]
    path = tmp_path / 'flipped.mcap'
    path.write_bytes(_flip(base.data, off + length // 2, off + length // 2 + 7, off + length - 40))
    code, stdout, err = _analyze(capsys, path, tmp_path / 'out')
    assert code == EXIT_DAMAGED and stdout == '' and 'no summary' not in err, err
    assert f'DAMAGED: chunk {len(base.chunks) // 2 + 1} of {len(base.chunks)}' in err, err
    for topic, ks in ticks.items():
        a, b = min(ks), max(ks)
        assert f'lost: {topic}: {len(ks)} messages, ticks {a}-{b}' in err or (
            a == b and f'lost: {topic}: 1 message, tick {a}' in err), (topic, err)
    info = mcap_io.scan(path)
    want = Counter(t for t, _, _ in base.messages) - Counter(t for t, _, _ in msgs)
    assert Counter(info.message_counts) == want and info.lost_counts == dict(
        sorted(Counter(t for t, _, _ in msgs).items()))
    assert check_analysis(base, path, tmp_path / 'again', capsys, 'chunk') == 'damaged'


@pytest.mark.closed_loop
@pytest.mark.cli
@pytest.mark.slow
def test_damage_that_loses_nothing_is_still_damage(base, tmp_path, capsys):
    """A damaged summary (its CRC fails: every chunk read record by record), closing magic
    or message index: exit 6, nothing lost; --accept-partial gives the whole run, equal to
    the intact one, still marked damaged."""
    first_index = base.chunks[0][0] + base.chunks[0][1] + 20
    for what, offset, words in (
            ('summary', base.summary_start + 40, 'the summary'),
            ('closing magic', len(base.data) - 3, 'closing magic'),
            ('message index', first_index, 'message index')):
        path = tmp_path / f'{what.replace(" ", "_")}.mcap'
        path.write_bytes(_flip(base.data, offset))
        code, stdout, err = _analyze(capsys, path, tmp_path / what)
        assert code == EXIT_DAMAGED and words in err and 'lost:' not in err, (what, err)
        code, stdout, err = _analyze(capsys, path, tmp_path / what, '--accept-partial')
        row, = json.loads((tmp_path / what / 'metrics.json').read_text())
        assert code == 0 and row['damaged'] and row['ticks'] == TICKS and not row.get('lost')
        assert all(np.array_equal([row[k]], [v], equal_nan=True)
                   for k, v in base.analysis.metrics.items()), what


@pytest.mark.closed_loop
@pytest.mark.cli
@pytest.mark.slow
def test_a_damaged_session_record_is_not_trusted(base, tmp_path, capsys):
    """A digit of the session record changed (the file still parses): its checksum in the
    end record says so, exit 6; the leading magic damaged: 6 too, not "not an MCAP file"."""
    data = base.data
    at = data.index(b'"dt": 0.001') + len(b'"dt": 0.00')
    path = tmp_path / 'session.mcap'
    b = bytearray(data)
    b[at] = ord('2')                                   # dt 0.002: wrong, still valid
    path.write_bytes(bytes(b))
    code, _, err = _analyze(capsys, path, tmp_path / 'a')
    assert code == EXIT_DAMAGED and 'uam_session record differs from its checksum' in err, err
    code, stdout, err = _analyze(capsys, path, tmp_path / 'a', '--accept-partial')
    assert code == EXIT_DAMAGED or (
        code == 0 and 'not to be trusted' in (tmp_path / 'a' / 'metrics.md').read_text()), err
    path.write_bytes(_flip(data, 3))
    code, _, err = _analyze(capsys, path, tmp_path / 'b')
    assert code == EXIT_DAMAGED and 'leading magic' in err and 'not an MCAP file' not in err, err


@pytest.mark.closed_loop
@pytest.mark.cli
def test_uam_replay_refuses_a_damaged_file(base, tmp_path, capsys):
    """uam-replay reads files as uam-analyze does: a damaged one is refused, what failed
    said, exit 6, before anything is published (--accept-partial replays what passes)."""
    from uam_control.ros.replay import main
    off, length, _, _ = base.chunks[3]
    path = tmp_path / 'flipped.mcap'
    path.write_bytes(_flip(base.data, off + length // 2))
    capsys.readouterr()
    assert main([str(path)]) == EXIT_DAMAGED
    err = capsys.readouterr().err
    assert 'is damaged' in err and 'chunk 4 of' in err and 'not replayed' in err, err
    assert 'Traceback' not in err and 'publishing' not in err
