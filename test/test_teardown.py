"""The time limit on a process's DDS teardown (uam_control.ros.teardown): a process stuck in
native code with the GIL held (as Fast DDS 2.14 can be while it deletes a participant) is
ended with the code it had earned, its Python stacks written first; a teardown in time is
left alone; a node's own ``main()`` has the limit on."""
from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

from uam_control.config import config_dir

# (a native sleep through ctypes.PyDLL keeps the GIL: no Python thread or handler can run)
_SCRIPT = textwrap.dedent('''
    import ctypes, sys, time
    from uam_control.ros.teardown import exit_after
    with exit_after({limit}, {code}):
        {body}
    {tail}
    sys.exit({after})
''')


def _run(body: str, limit: float, code: int, after: int, tail: str = 'pass',
         timeout: float = 60.0):
    script = _SCRIPT.format(limit=limit, code=code, body=body, after=after, tail=tail)
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                       timeout=timeout)
    return r, time.monotonic() - t0


def test_a_process_stuck_with_the_gil_held_ends_with_its_code_after_the_limit():
    r, took = _run('ctypes.PyDLL(None).sleep(60)', limit=1.0, code=7, after=0)
    assert r.returncode == 7, (r.returncode, r.stderr)
    assert 1.5 <= took < 50.0, took       # not the 60 s of the sleep
    # faulthandler's dump at the limit, half a second before the exit: where it was stuck
    assert 'Timeout (0:00:01)!' in r.stderr, r.stderr
    assert 'line 5 in <module>' in r.stderr, r.stderr


def test_a_block_that_ends_in_time_disarms_the_limit():
    # the process lives on past the limit (a sleep after the block), and ends as it chooses
    # (a limit well above the block's 0.1 s: a loaded machine may be slow to wake it)
    r, took = _run('time.sleep(0.1)', limit=2.0, code=7, after=3, tail='time.sleep(3.0)')
    assert r.returncode == 3 and 'Timeout' not in r.stderr, (r.returncode, r.stderr)
    assert took >= 3.1, took


_PATCHED_PLANNER = textwrap.dedent('''
    import ctypes
    import rclpy.node
    # a DDS teardown that never ends, the GIL held (as the participant deletion's spin)
    rclpy.node.Node.destroy_node = lambda self: ctypes.PyDLL(None).sleep(120)
    from uam_control.ros.planner_node import main
    main()
''')


def test_a_node_whose_teardown_hangs_ends_with_the_code_of_its_run(procs):
    """The planner, its ``destroy_node`` made to hang, interrupted once ready (SIGINT: the
    end of a run for it, exit 0): it exits 0 by the limit, the stack naming run_main."""
    from uam_control.ros.teardown import TEARDOWN_LIMIT
    argv = [sys.executable, '-c', _PATCHED_PLANNER, '--ros-args']
    for f in ('uam.yaml', 'profile_tuned.yaml'):
        argv += ['--params-file', str(config_dir() / f)]
    argv += ['-p', 'use_sim_time:=true', '-p', 'case:=case2', '-p', 'mode:=lockstep']
    p = procs.start('planner', argv)
    procs.wait_for_output('planner', 'ready', 120)
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    code = procs.wait('planner', TEARDOWN_LIMIT + 60)
    took = time.monotonic() - t0
    err = procs.stderr('planner')
    assert code == 0, procs.describe()
    assert took >= TEARDOWN_LIMIT, took
    assert 'Timeout (' in err and 'in run_main' in err, err
