"""Real-time scheduling (uam_control.realtime, ``uam-case --rt``, ``rt_priority``): what a run's
processes apply and record, the refusal when the system does not allow it, and bad input.

The scheduling is never changed in the test process itself: the unit tests give
:func:`uam_control.realtime.apply` fake system calls, and the runs change only their own
processes (ended by pid through the ``procs`` fixture). A run with ``--rt`` is skipped, with
the reason, where a child process may not use SCHED_FIFO. The refused run drops the
permission in its own child: RLIMIT_RTPRIO and RLIMIT_MEMLOCK lowered, CAP_SYS_NICE and
CAP_IPC_LOCK out of the bounding set (so gone after exec), then the launcher exec'd in the
same pid (:data:`NO_REALTIME`).
"""
from __future__ import annotations

import errno
import json
import os
import resource
import subprocess
import sys

import pytest

LAUNCHER = [sys.executable, '-m', 'uam_control.tools.launcher']
RUN_TIMEOUT = 180.0
ORDER = ('plant', 'observer', 'controller', 'planner', 'recorder')

#: run argv[1:] without the permission to use real-time scheduling or lock memory: limits
#: lowered (always allowed), CAP_SYS_NICE (23) and CAP_IPC_LOCK (14) dropped from the
#: bounding set (PR_CAPBSET_DROP = 24; needs CAP_SETPCAP: a process without it has neither
#: capability to drop), then exec in the same pid
NO_REALTIME = r'''
import ctypes, os, resource, sys
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
resource.setrlimit(resource.RLIMIT_MEMLOCK, (65536, 65536))
libc = ctypes.CDLL(None, use_errno=True)
for cap in (14, 23):
    libc.prctl(24, cap, 0, 0, 0)
os.execv(sys.argv[1], sys.argv[1:])
'''

#: what a child process gets from realtime.apply(1): its in_force record as JSON
PROBE = ('import json; from uam_control import realtime as r; '
         'print(json.dumps(r.in_force(r.apply(1))))')


def _probe(prefix=()) -> dict:
    out = subprocess.run([*prefix, sys.executable, '-c', PROBE], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope='module')
def rt_allowed() -> dict:
    """What a child process may apply (skip the test where SCHED_FIFO is refused)."""
    rec = _probe()
    if rec['policy'] != 'SCHED_FIFO':
        pytest.skip(f'os.sched_setscheduler(SCHED_FIFO) is not permitted here: {rec["warning"]}')
    return rec


def _record(run, name):
    from uam_control.ros.interface import read_end_record
    rec = read_end_record(run / 'logs' / f'{name}.end.json')
    assert rec is not None, name
    return rec


# ----------------------------------------------------------------------------- unit

class FakeSystem:
    """The system calls of realtime.apply, recorded; each may raise."""

    def __init__(self, *, sched=None, affinity=None, lock=None, caps=0,
                 rtprio=0, memlock=resource.RLIM_INFINITY, threads=(11, 12, 13)):
        from uam_control.realtime import System
        self.calls = []

        def call(kind, exc):
            def f(*args):
                self.calls.append((kind, *args))
                if exc is not None:
                    raise exc
            return f
        limits = {resource.RLIMIT_RTPRIO: rtprio, resource.RLIMIT_MEMLOCK: memlock}
        self.system = System(setscheduler=call('sched', sched), setaffinity=call('cpus', affinity),
                             mlockall=call('lock', lock), threads=lambda: list(threads),
                             capabilities=lambda: caps, limit=limits.__getitem__)


@pytest.mark.unit
def test_apply_sets_every_thread_locks_first_and_pins():
    from uam_control import realtime
    fake = FakeSystem(caps=1 << realtime.CAP_IPC_LOCK | 1 << realtime.CAP_SYS_NICE)
    applied = realtime.apply(50, frozenset({1}), system=fake.system)
    assert applied.problems == [] and applied.warning() == ''
    assert [c[0] for c in fake.calls] == ['lock'] + ['cpus'] * 3 + ['sched'] * 3
    assert [c[1] for c in fake.calls if c[0] == 'sched'] == [11, 12, 13]
    assert all(c[2] == os.SCHED_FIFO and c[3].sched_priority == 50
               for c in fake.calls if c[0] == 'sched')
    assert all(c[2] == frozenset({1}) for c in fake.calls if c[0] == 'cpus')
    assert applied.requested == {'policy': 'SCHED_FIFO', 'priority': 50, 'lock_memory': True,
                                 'cpus': '1'}
    # off: nothing is called
    fake = FakeSystem()
    assert realtime.apply(0, system=fake.system).problems == [] and fake.calls == []
    # FIFO without the lock
    fake = FakeSystem(caps=1 << realtime.CAP_SYS_NICE)
    realtime.apply(10, lock_memory=False, system=fake.system)
    assert 'lock' not in [c[0] for c in fake.calls]


@pytest.mark.unit
def test_a_refusal_is_one_warning_line_naming_the_errno_and_the_limit():
    """No CAP_SYS_NICE, RLIMIT_RTPRIO 0, a finite RLIMIT_MEMLOCK and no CAP_IPC_LOCK: nothing
    raises, the lock is not even tried, the warning names each cause and what the process
    runs with (read back: this test process, SCHED_OTHER)."""
    from uam_control import realtime
    fake = FakeSystem(sched=PermissionError(errno.EPERM, 'Operation not permitted'),
                      rtprio=0, memlock=65536)
    applied = realtime.apply(50, system=fake.system)
    assert 'lock' not in [c[0] for c in fake.calls]
    assert [c[1] for c in fake.calls if c[0] == 'sched'] == [11]   # not tried on the others
    text = applied.warning()
    assert '\n' not in text
    assert 'SCHED_FIFO 50 refused: Operation not permitted (EPERM)' in text
    assert 'no CAP_SYS_NICE' in text and 'RLIMIT_RTPRIO 0' in text
    assert 'RLIMIT_MEMLOCK is 64 kB' in text and 'no CAP_IPC_LOCK' in text
    assert f"running {os.sched_getscheduler(0) == os.SCHED_OTHER and 'SCHED_OTHER'}" in text
    rec = realtime.in_force(applied)
    assert rec['warning'] == text and rec['requested']['priority'] == 50
    # the capability and the limit allow it, the kernel still says EPERM: the cgroup
    fake = FakeSystem(sched=PermissionError(errno.EPERM, 'Operation not permitted'),
                      caps=1 << realtime.CAP_SYS_NICE | 1 << realtime.CAP_IPC_LOCK,
                      rtprio=resource.RLIM_INFINITY)
    assert 'cgroup has no real-time runtime' in realtime.apply(50, system=fake.system).warning()
    # mlockall itself failing: its errno text and the limit; the policy still applied
    fake = FakeSystem(lock=OSError(errno.ENOMEM, os.strerror(errno.ENOMEM)),
                      caps=1 << realtime.CAP_SYS_NICE)
    applied = realtime.apply(50, system=fake.system)
    assert len(applied.problems) == 1
    assert f'mlockall: {os.strerror(errno.ENOMEM)} (ENOMEM)' in applied.problems[0]
    assert 'RLIMIT_MEMLOCK unlimited' in applied.problems[0]
    assert [c[0] for c in fake.calls].count('sched') == 3
    # CPUs outside the cpuset
    fake = FakeSystem(affinity=OSError(errno.EINVAL, 'Invalid argument'), caps=-1)
    assert "none of them is in this process's cpuset" in \
        realtime.apply(0, frozenset({7}), system=fake.system).warning()


@pytest.mark.unit
def test_priorities_follow_the_tick_path_from_one_number():
    from uam_control.realtime import process_priority
    assert [process_priority(50, [n]) for n in ORDER] == [50, 49, 48, 47, 46]
    # composed: the highest node it hosts
    assert process_priority(50, ['controller', 'planner', 'observer', 'plant']) == 50
    assert process_priority(0, ['plant']) == 0
    assert process_priority(2, ['recorder']) == 1      # never below the lowest priority


@pytest.mark.unit
@pytest.mark.parametrize('value', [100, -1, 5.5, True, 'x', '50.0', None])
def test_a_bad_priority_is_refused_in_one_line_naming_the_range(value):
    from uam_control.config import ConfigError
    from uam_control.realtime import check_priority, priority_range
    r = priority_range()
    with pytest.raises(ConfigError) as err:
        check_priority(value)
    text = str(err.value)
    assert text.startswith(f'rt_priority = {value!r}: must be an integer in '
                           f'{r.start}..{r.stop - 1}') and '\n' not in text
    assert check_priority(0) == 0 and check_priority(r.start) == r.start
    assert check_priority('60') == 60
    with pytest.raises(ConfigError):
        check_priority(0, allow_off=False)


@pytest.mark.unit
def test_cpu_lists():
    from uam_control.config import ConfigError
    from uam_control.realtime import format_cpus, online_cpus, parse_cpus
    assert parse_cpus('0,2-3', check=False) == frozenset({0, 2, 3})
    assert format_cpus({0, 1, 2, 5, 7, 8}) == '0-2,5,7-8'
    assert parse_cpus('') is None and parse_cpus(None) is None
    assert parse_cpus(0) == frozenset({0})
    for bad in ('x', '3-1', '1,', '-1', '1.5'):
        with pytest.raises(ConfigError, match='must be a CPU list'):
            parse_cpus(bad)
    with pytest.raises(ConfigError, match='is not online'):
        parse_cpus(str(max(online_cpus()) + 1))


@pytest.mark.unit
def test_rt_in_separate_processes_on_fewer_cpus_than_the_loop_warns():
    from uam_control.tools.launcher import rt_cpu_warning
    assert rt_cpu_warning(0, 'separate', '0') is None              # no --rt
    assert rt_cpu_warning(50, 'composed', '0') is None             # one loop process
    said = rt_cpu_warning(50, 'separate', '0')
    assert said.startswith('--rt with separate processes: 4 loop processes at SCHED_FIFO on 1 CPU.')
    assert '--processes composed' in said
    n = len(os.sched_getaffinity(0))
    assert (rt_cpu_warning(50, 'separate', None) is None) == (n >= 4)


@pytest.mark.unit
def test_in_force_reads_this_process_back():
    from uam_control import realtime
    rec = realtime.in_force()
    assert rec['policy'] == {os.SCHED_OTHER: 'SCHED_OTHER', os.SCHED_FIFO: 'SCHED_FIFO'}.get(
        os.sched_getscheduler(0), rec['policy'])
    assert rec['priority'] == os.sched_getparam(0).sched_priority
    assert sum(rec['threads'].values()) >= 1        # (pytest's own threads come and go)
    assert all(k.startswith(rec['policy']) for k in rec['threads'])
    assert realtime.parse_cpus(rec['cpus'], check=False) == frozenset(os.sched_getaffinity(0))
    assert 'requested' not in rec


# ----------------------------------------------------------------------------- bad input

@pytest.mark.cli
@pytest.mark.parametrize('args, message', [
    (['--rt', '0'], "argument --rt: '0': must be an integer in 1..99"),
    (['--rt', '100'], "argument --rt: '100': must be an integer in 1..99"),
    (['--rt', 'high'], "argument --rt: 'high': must be an integer in 1..99"),
    (['--rt', '5.5'], "argument --rt: '5.5': must be an integer in 1..99"),
    (['--cpus', 'x'], 'argument --cpus: must be a CPU list such as 0,2-3'),
    (['--cpus', '4096'], 'argument --cpus: CPU 4096 is not online'),
])
def test_uam_case_refuses_a_bad_rt_option(procs, tmp_path, args, message):
    from uam_control.realtime import priority_range
    assert priority_range() == range(1, 100)      # (the messages above name Linux's range)
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm'] + args
                + ['--out', str(tmp_path / 'out')])
    assert procs.wait('uam-case', 60) == 2
    err = procs.stderr('uam-case')
    assert message in err and 'Traceback' not in err, err
    [line] = [ln for ln in err.splitlines() if 'error:' in ln]     # the error: one line
    assert message in line
    assert not (tmp_path / 'out').exists()


@pytest.mark.unit
@pytest.mark.parametrize('bad, message', [
    ({'rt_priority': 100}, 'rt_priority = 100: must be an integer in 1..99'),
    ({'rt_priority': 'fifty'}, "rt_priority = 'fifty'"),
    ({'cpus': '2-1'}, "cpus = '2-1': must be a CPU list"),
    ({'lock_memory': 'no'}, "lock_memory = 'no': must be true or false"),
])
def test_run_options_refuse_a_bad_rt_option(tmp_path, bad, message):
    from uam_control.config import ConfigError
    from uam_control.tools.launcher import RunOptions
    with pytest.raises(ConfigError) as err:
        RunOptions(case='case2', controller='fontsm', out=tmp_path / 'out', **bad)
    assert message in str(err.value) and '\n' not in str(err.value)
    ok = RunOptions(case='case2', controller='fontsm', out=tmp_path, rt_priority='60', cpus='0')
    assert ok.rt_priority == 60 and ok.cpus == '0' and ok.lock_memory is True


@pytest.mark.ros
def test_a_node_refuses_a_bad_rt_priority_in_its_end_record(tmp_path):
    from uam_control.ros import controller_node
    from uam_control.ros.interface import read_end_record
    path = tmp_path / 'controller.end.json'
    assert controller_node.main(['controller', '--ros-args', '-p', 'rt_priority:=100',
                                 '-p', f"end_record:='{path}'"]) == 1
    rec = read_end_record(path)
    assert rec['ended'] == 'error' and rec['nodes'] == []
    assert rec['reason'] == ('rt_priority = 100: must be an integer in 1..99 (the SCHED_FIFO '
                             'priorities of this system), or 0 (off)')
    # what is in force in the process, read back, even in one that failed before its nodes
    assert rec['scheduling']['policy'] and 'requested' not in rec['scheduling']


@pytest.mark.cli
@pytest.mark.ros
def test_the_recorder_refuses_a_bad_rt_priority(procs, tmp_path):
    procs.start('recorder', [sys.executable, '-m', 'uam_control.ros.recorder', '--ros-args',
                             '-p', f'output:={tmp_path / "x.mcap"}', '-p', 'rt_priority:=0x'])
    assert procs.wait('recorder', 60) == 1
    err = procs.stderr('recorder')
    assert "recorder: rt_priority = '0x': must be an integer in 1..99" in err, err
    assert 'Traceback' not in err and not (tmp_path / 'x.mcap').exists()


# ----------------------------------------------------------------------------- runs

@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('processes', ['separate', 'composed'])
def test_uam_case_rt_runs_every_process_at_fifo_in_the_order_of_the_tick(procs, tmp_path,
                                                                         rt_allowed, processes):
    """A short lockstep run with ``--rt`` (default 50) and the nodes pinned to one CPU: each
    process's end record says SCHED_FIFO, read back, for every one of its threads, at the
    priority of its place on the tick's path (composed: the plant's), the recorder below
    every loop process and not pinned; the run is complete (every message recorded) and
    uam-case shows it all."""
    from uam_control.realtime import format_cpus
    mine = sorted(os.sched_getaffinity(0))
    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm_dob',
                                        '--processes', processes,
                                        '--duration', '0.2', '--rt', '--cpus', str(mine[-1]),
                                        '--no-plots', '--out', str(out)])
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    run = out / 'case2_fontsm_dob'
    expected = dict(zip(ORDER, (50, 49, 48, 47, 46)))
    if processes == 'composed':
        expected = {'composed': 50, 'recorder': 46}
    metrics = json.loads((run / 'metrics.json').read_text())
    for name, prio in expected.items():
        s = _record(run, name)['scheduling']
        assert s['policy'] == 'SCHED_FIFO' and s['priority'] == prio, (name, s)
        # every thread of the process (the DDS threads made with the node included)
        key = f'SCHED_FIFO {prio}'
        assert list(s['threads']) == [key] and s['threads'][key] > 5, s['threads']
        assert s['requested'] == {'policy': 'SCHED_FIFO', 'priority': prio,
                                  'lock_memory': True,
                                  'cpus': None if name == 'recorder' else str(mine[-1])}
        assert s['cpus'] == (format_cpus(mine) if name == 'recorder' else str(mine[-1]))
        assert s['memory_locked'] is rt_allowed['memory_locked']
        assert s['warning'] == ('' if rt_allowed['memory_locked'] else s['warning'])
        assert metrics['scheduling'][name] == s
    assert metrics['realtime'] == {'rt_priority': 50, 'cpus': str(mine[-1]), 'lock_memory': True}
    # every message the nodes published was recorded (uam-case checks it; the counts here)
    assert metrics['published']['/joint_states'] == metrics['recorded']['/joint_states'] == 201
    err = procs.stderr('uam-case')
    [line] = [ln for ln in err.splitlines() if 'scheduling: ' in ln]
    for name, prio in expected.items():
        assert f'{name} SCHED_FIFO {prio}' in line, line
    from uam_control import mcap_io
    session = mcap_io.decode_values(mcap_io.scan(run / 'session.mcap').metadata['uam_session'])
    assert session['realtime'] == metrics['realtime']     # what was asked, in the recording


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_a_node_started_by_hand_takes_rt_priority(procs, tmp_path, rt_allowed):
    """``-p rt_priority:=60`` on a planner started alone: it runs at 57 (its place on the
    tick's path), says so at start, and its end record, written on SIGINT, has it."""
    path = tmp_path / 'planner.end.json'
    procs.start('planner', [sys.executable, '-m', 'uam_control.ros.planner_node', '--ros-args',
                            '-p', 'rt_priority:=60', '-p', 'rt_lock_memory:=false',
                            '-p', f"end_record:='{path}'"])
    procs.wait_for_output('planner', 'scheduling: SCHED_FIFO 57, memory not locked', 60)
    # its core is built beside the spin loop at normal scheduling (start-up work), and every
    # thread is at the loop's priority once it is: wait for the plan it latches then
    procs.wait_for_output('planner', 'ticks latched on /plan', 60)
    procs.stop(['planner'])
    assert procs.procs['planner'].returncode == 0, procs.describe()
    from uam_control.ros.interface import read_end_record
    s = read_end_record(path)['scheduling']
    assert s['policy'] == 'SCHED_FIFO' and s['priority'] == 57 and not s['memory_locked']
    assert list(s['threads']) == ['SCHED_FIFO 57']


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_uam_case_rt_without_permission_warns_and_runs_normally(procs, tmp_path):
    """The same run where real-time scheduling may not be had (RLIMIT_RTPRIO 0, no
    CAP_SYS_NICE, RLIMIT_MEMLOCK 64 kB, no CAP_IPC_LOCK): every process warns once naming
    why, the run completes (exit 0, every message recorded), and every end record says
    SCHED_OTHER, memory not locked, with the warning."""
    wrapper = tmp_path / 'no_realtime.py'
    wrapper.write_text(NO_REALTIME)
    prefix = [sys.executable, str(wrapper)]
    probe = _probe(prefix)
    if probe['policy'] == 'SCHED_FIFO':
        pytest.skip('cannot take the permission away here (SCHED_FIFO still allowed)')
    out = tmp_path / 'out'
    procs.start('uam-case', prefix + LAUNCHER + ['--case', 'case2', '--controller', 'fontsm_dob',
                                                 '--duration', '0.2', '--rt', '--no-plots',
                                                 '--out', str(out)])
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    run = out / 'case2_fontsm_dob'
    err = procs.stderr('uam-case')
    metrics = json.loads((run / 'metrics.json').read_text())
    for name, prio in zip(ORDER, (50, 49, 48, 47, 46)):
        s = _record(run, name)['scheduling']
        assert s['policy'] == 'SCHED_OTHER' and s['priority'] == 0, (name, s)
        assert not s['memory_locked'] and s['requested']['priority'] == prio
        w = s['warning']
        assert w.startswith('real-time scheduling refused: ') and '\n' not in w
        assert f'SCHED_FIFO {prio} refused: Operation not permitted (EPERM)' in w
        assert 'RLIMIT_RTPRIO 0' in w and 'RLIMIT_MEMLOCK is 64 kB' in w
        assert w.endswith('running SCHED_OTHER, memory not locked, CPUs '
                          f"{s['cpus']} (docs/realtime.md)")
        # the one warning line, in the process's own log and relayed by uam-case
        log = (run / 'logs' / f'{name}.err').read_text()
        assert sum('real-time scheduling refused' in ln for ln in log.splitlines()) == 1
        assert f'uam-case: case2/fontsm_dob (lockstep, separate): {name}: {w}' in err
        assert metrics['scheduling'][name] == s
    assert metrics['published']['/joint_states'] == metrics['recorded']['/joint_states'] == 201
    assert 'Traceback' not in err
