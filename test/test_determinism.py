"""Lockstep runs are deterministic: the same case, controller and seed give bit-identical
recordings of the plant's state and the controller's command; another disturbance seed
gives another disturbance, and so other joint states.

Three short composed runs through ``uam-case`` (a subprocess with this session's ROS
isolation); the recorded messages are decoded without ROS (``mcap_io.decoded_messages``)
and their numeric payloads compared with ``np.array_equal``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from uam_control import mcap_io

LAUNCHER = [sys.executable, '-m', 'uam_control.tools.launcher']
RUN_TIMEOUT = 180.0
CASE, CONTROLLER, DURATION = 'case2', 'fontsm_dob', 0.25
TICKS = 251
STATE_TOPICS = ('/joint_states', '/motor_states', '/contact_wrench', '/effort_command')
TOPICS = STATE_TOPICS + ('/disturbance',)


def _payload(msg) -> list[float]:
    """The numbers a message carries (JointState: position, velocity, effort; a wrench:
    force and torque)."""
    if hasattr(msg, 'wrench'):
        w = msg.wrench
        return [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z]
    return [*msg.position, *msg.velocity, *msg.effort]


def _arrays(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """topic -> (stamps in ns, payloads (ticks, n)), one message per stamp (the first: a
    re-sent tick repeats its cached message)."""
    rows: dict[str, dict[int, list[float]]] = {t: {} for t in TOPICS}
    for rec, msg in mcap_io.decoded_messages(path, TOPICS):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        rows[rec.topic].setdefault(stamp, _payload(msg))
    out = {}
    for topic, by_stamp in rows.items():
        stamps = np.array(sorted(by_stamp), dtype=np.int64)
        out[topic] = (stamps, np.array([by_stamp[s] for s in stamps], dtype=float))
    return out


def _run(procs, tmp_path: Path, name: str, extra=()) -> Path:
    out = tmp_path / name
    procs.start(name, LAUNCHER + ['--case', CASE, '--controller', CONTROLLER, '--mode', 'lockstep',
                                  '--processes', 'composed', '--duration', str(DURATION),
                                  '--no-plots', '--quiet', '--out', str(out), *extra])
    assert procs.wait(name, RUN_TIMEOUT) == 0, procs.describe()
    recording = out / f'{CASE}_{CONTROLLER}' / 'session.mcap'
    assert recording.is_file()
    return recording


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_lockstep_runs_are_bit_identical_and_the_seed_matters(procs, tmp_path):
    seeded = tmp_path / 'seed7.yaml'
    seeded.write_text('/**:\n  ros__parameters:\n    disturbance: {seed: 7}\n')
    first = _run(procs, tmp_path, 'first')
    second = _run(procs, tmp_path, 'second')
    other = _run(procs, tmp_path, 'seed7', ['--params-file', str(seeded)])

    sessions = [mcap_io.read_session(p) for p in (first, second, other)]
    assert [s['seed'] for s in sessions] == [2024, 2024, 7]
    assert not any(s['cut_short'] for s in sessions)
    a, b, c = (_arrays(p) for p in (first, second, other))
    for topic in TOPICS:
        for run in (a, b, c):
            stamps, values = run[topic]
            assert stamps.shape == (TICKS,) and values.shape[0] == TICKS, topic
            assert np.all(np.isfinite(values)), topic
        # same case, controller and seed: the same numbers, bit for bit
        assert np.array_equal(a[topic][0], b[topic][0]), topic
        assert np.array_equal(a[topic][1], b[topic][1]), topic
        assert np.array_equal(a[topic][0], c[topic][0]), topic
    # the disturbance acts (not all zero) and is the seed's
    assert np.any(a['/disturbance'][1] != 0.0)
    assert not np.array_equal(a['/disturbance'][1], c['/disturbance'][1])
    assert not np.array_equal(a['/joint_states'][1], c['/joint_states'][1])
    # the first tick's state is the start posture, before any disturbance has acted
    assert np.array_equal(a['/joint_states'][1][0, :6], c['/joint_states'][1][0, :6])
