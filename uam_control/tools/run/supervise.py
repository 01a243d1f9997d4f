"""Starting, watching and ending the processes of one run (:func:`supervise`).

The recorder starts first, then at once the progress monitor and the nodes; the run waits
until the recorder's run record says it records, then until the process hosting the plant
has ended (the others end by themselves soon after), one fails, or the recorder goes.
Whatever ends it (a failure, an exception, SIGINT or SIGTERM to the launcher), every
process is ended by pid before :func:`supervise` returns or raises: the nodes with SIGINT,
then SIGTERM, then SIGKILL; the recorder with SIGINT (it finishes its file) once each node
has gone or written its end record, its last samples out. A
launcher killed outright takes its children with it (PR_SET_PDEATHSIG). Which process
failed first is decided here, from the order of the exits; which node in it, and why, by
:func:`uam_control.tools.run.session.blame`.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

from uam_control.ros.interface import EXIT_ABORTED, read_end_record
from uam_control.tools.run import RunError
from uam_control.tools.run.options import RunPlan
from uam_control.tools.run.progress import ProgressLine
from uam_control.tools.run.session import (blame, describe_exit, end_record_path, interrupted_node,
                                           last_error)


def die_with_launcher():
    """A preexec_fn for the run's processes. Each starts with SIGINT at its default: an
    ignored signal stays ignored across exec, and a launcher started from a background job
    (whose shell ignores SIGINT) would hand that on, so that its own SIGINT at the end of a
    run did nothing until the SIGTERM after the grace. And on Linux the child gets SIGTERM
    when the launcher dies, however it dies (PR_SET_PDEATHSIG): without it a SIGKILLed
    uam-case left its recorder running for ever (the nodes end with their run). SIGTERM ends
    a node cleanly and makes the recorder finish its file."""
    prctl = None
    if sys.platform.startswith('linux'):
        import ctypes
        try:
            prctl = ctypes.CDLL(None, use_errno=True).prctl   # looked up here, not in the child
        except (OSError, AttributeError):
            prctl = None
    parent = os.getpid()
    PR_SET_PDEATHSIG = 1

    def setup():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if prctl is not None:
            prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
            if os.getppid() != parent:     # the launcher died before the prctl
                os.kill(os.getpid(), signal.SIGTERM)
    return setup


def _signal(p: subprocess.Popen, sig: int) -> None:
    """``sig`` to ``p``'s group (what it started too) when it leads one, else to its pid."""
    try:
        if os.getpgid(p.pid) == p.pid:
            os.killpg(p.pid, sig)
        else:
            os.kill(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop(procs: Mapping[str, subprocess.Popen], grace=(5.0, 3.0, 2.0), *,
         interrupted: bool = False,
         settled: Callable[[str], bool] | None = None) -> None:
    """End the processes still running: SIGINT, SIGTERM, SIGKILL to each, ``grace`` s apart.

    SIGINT goes once (a second one would interrupt a node's own clean shutdown); with
    ``interrupted`` it was sent already and the wait for it is what is left. With
    ``settled`` (name -> bool), the SIGINT stage returns as soon as every process still
    running is settled (has written its end record: what the recorder needs of it is out),
    without escalating: call again with ``interrupted`` to reap them.
    """
    alive = {n: p for n, p in procs.items() if p.poll() is None}
    for stage, (sig, wait) in enumerate(zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL),
                                            grace)):
        if not alive:
            return
        if stage or not interrupted:
            for p in alive.values():
                _signal(p, sig)
        deadline = time.monotonic() + wait
        while alive and time.monotonic() < deadline:
            if stage == 0 and settled is not None and all(settled(n) for n in alive):
                return
            time.sleep(0.01)
            alive = {n: p for n, p in alive.items() if p.poll() is None}


def stop_recorder(rec: subprocess.Popen, timeout: float = 20.0) -> None:
    """SIGINT (the recorder finishes its file), then escalate if it does not end."""
    if rec.poll() is None:
        try:
            rec.send_signal(signal.SIGINT)
        except ProcessLookupError:
            pass
        try:
            rec.wait(timeout)
        except subprocess.TimeoutExpired:
            pass
    stop({'recorder': rec})


class NoInterrupts:
    """SIGINT and SIGTERM ignored while every child is being ended (main thread only)."""

    def __enter__(self):
        self.saved = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.saved[sig] = signal.signal(sig, signal.SIG_IGN)
            except (ValueError, OSError):   # not the main thread
                pass
        return self

    def __exit__(self, *exc):
        for sig, handler in self.saved.items():
            signal.signal(sig, handler)
        return False


def wait_for_record(proc: subprocess.Popen, path: Path, state: str, timeout: float) -> bool:
    """Wait until the run record at ``path`` says ``state``; False if the child exited or
    ``timeout`` s passed first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rec = read_end_record(path)
        if rec is not None and rec.get('state') == state:
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    return False


def _collect(procs: Mapping[str, subprocess.Popen], exits: list[tuple[str, int]]) -> None:
    """Append to ``exits`` each process that has ended since, in the order seen."""
    for n, p in procs.items():
        if p.poll() is not None and all(n != e[0] for e in exits):
            exits.append((n, p.returncode))


def _cut(exits: list[tuple[str, int]], log_dir: Path, cut: dict[str, tuple[str, str]],
         seen: int) -> int:
    """Into ``cut`` (process -> (node, what happened), from its end record), each process of ``exits[seen:]``
    that exited 0 because a signal interrupted one of its nodes while the run was on (it
    told the others on /run_status: :meth:`uam_control.ros.node.RunNode.interrupted`);
    returns how many of ``exits`` have been looked at."""
    for n, rc in exits[seen:]:
        if rc == 0 and n != 'recorder':
            node, why = interrupted_node(read_end_record(end_record_path(log_dir, n)))
            if node:
                cut[n] = (node, ('the composed process' if n == 'composed' else f"node '{node}'")
                          + f' was {why}')
    return len(exits)


def _culprit(procs: Mapping[str, subprocess.Popen], exits: list[tuple[str, int]],
             log_dir: Path, cut: dict[str, tuple[str, str]]) -> str:
    """The process that failed first, once one has (``exits`` holds a code != 0, or a
    process of ``cut`` ended the run; ``cut`` is updated while the others end)."""
    failed = [(n, rc) for n, rc in exits if rc != 0]
    # the first to fail is the culprit, except a node that only reports another's
    # failure (and the recorder gone makes no node fail: it is the culprit then)
    # (a node that relays another's failure (4) often exits first: the culprit
    # lingers 2 s for the others to hear it, or, interrupted, exits 0 a moment later,
    # so wait for it a little longer)
    wait_until = time.monotonic() + (3.0 if all(rc == EXIT_ABORTED for _, rc in failed)
                                     else 0.3)
    seen = 0
    while True:
        time.sleep(0.05)
        _collect(procs, exits)
        seen = _cut(exits, log_dir, cut, seen)
        if time.monotonic() > wait_until or len(exits) == len(procs) or cut or \
                any(rc not in (0, EXIT_ABORTED) for _, rc in exits):
            break
    primary = [(n, rc) for n, rc in exits if n == 'recorder'] or \
        [(n, rc) for n, rc in exits if n in cut] or \
        [(n, rc) for n, rc in exits if rc not in (0, 4)] or failed
    return primary[0][0]


def supervise(plan: RunPlan, *, env: Mapping[str, str], nodes: Mapping[str, Sequence[str]],
              recorder: Sequence[str]) -> dict[str, int]:
    """Run the recorder and the ``nodes`` (name -> command line) of ``plan`` to their end.

    Each writes its stdout and stderr to ``logs/<name>.out|.err``, in a session of its
    own (signals to the launcher's group do not reach it: the launcher ends it) with the
    launcher's death guard. With ``progress``, each start is announced and the simulated
    time shown.

    Returns
    -------
    dict
        Process name -> exit code, the recorder's last; all 0.

    Raises
    ------
    RunError
        The recorder did not start recording, a process failed (``.node`` names the node
        that failed first), or the run outlived its backstop; every process has been
        ended, and a recording cut short is said so on stderr.
    """
    opts = plan.options
    label, log_dir, recording = opts.label, opts.log_dir, opts.recording
    procs: dict[str, subprocess.Popen] = {}
    rec: subprocess.Popen | None = None
    exits: list[tuple[str, int]] = []          # in the order seen
    cut: dict[str, tuple[str, str]] = {}       # processes interrupted while the run was on
    seen = 0
    monitor = None
    t_start = time.monotonic()
    completed = False

    guard = die_with_launcher()

    def popen(name, argv):
        with open(log_dir / f'{name}.out', 'wb') as fo, open(log_dir / f'{name}.err', 'wb') as fe:
            proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=fo,
                                    stderr=fe, start_new_session=True, preexec_fn=guard)
        if opts.progress:
            print(f'uam-case: started {name} (pid {proc.pid})', file=sys.stderr)
        return proc

    try:
        # The recorder first, then at once the monitor (discovered by the time the plant
        # publishes its first status) and the nodes: they start while the recorder does (a
        # second saved), and none publishes a tick before the recorder records every topic
        # of it (wait_for_recorder; the latched /plan and /run_status reach it late anyway).
        rec = popen('recorder', recorder)
        monitor = _monitor(env) if opts.progress else None
        for n, argv in nodes.items():
            procs[n] = popen(n, argv)
        if not wait_for_record(rec, end_record_path(log_dir, 'recorder'), 'recording',
                               opts.startup_timeout):
            rc = rec.poll()
            detail = last_error(log_dir / 'recorder.err')
            raise RunError(f'{label}: the recorder ' + (
                describe_exit(rc) if rc is not None else f'did not start within {opts.startup_timeout:g} s')
                + (f': {detail}' if detail else '') + f'\n  logs: {log_dir}', 'recorder')
        bar = ProgressLine(label, plan.duration, opts.progress)
        # Backstop only: the nodes' own time limits end a stalled run long before this.
        limit = opts.startup_timeout + 3 * opts.lockstep_timeout + 30.0 + 60.0 * plan.duration
        done_at = None
        while True:
            if monitor is not None:
                monitor.wait(0.05)
                bar.update(monitor.status)
            else:
                time.sleep(0.05)
            _collect(procs, exits)
            seen = _cut(exits, log_dir, cut, seen)
            codes = dict(exits)
            if cut or any(rc != 0 for _, rc in exits):
                break
            if codes.get(opts.main_process) == 0:
                done_at = done_at or time.monotonic()
                # (the others end by themselves once the recorder has their last samples)
                if len(exits) == len(procs) or time.monotonic() - done_at > 10.0:
                    break
            if rec.poll() is not None:
                exits.append(('recorder', rec.returncode if rec.returncode != 0 else 1))
                break
            if time.monotonic() - t_start > limit:
                raise RunError(f'{label}: no end after {limit:.0f} s (nodes still running: '
                               f'{", ".join(n for n, p in procs.items() if p.poll() is None)})')
        if monitor is not None:
            monitor.wait(0.05)
            bar.update(monitor.status, force=True)
        bar.end()
        if cut or any(rc != 0 for _, rc in exits):
            name = _culprit(procs, exits, log_dir, cut)
            rc = rec.returncode if name == 'recorder' else dict(exits)[name]
            node, text = cut[name] if name in cut else blame(name, rc, log_dir)
            raise RunError(f'{label}: {text}\n  logs: {log_dir}\n  recording: {recording}', node)
        completed = True
    finally:
        with NoInterrupts():
            if procs:
                # the recorder is ended once every node has written its end record (its
                # last samples are acknowledged or given up on by then): the nodes' own
                # teardown (DDS and the interpreter, 0.3-0.7 s) runs beside the recorder's.
                # The main process first: interrupted mid-run, it is the one that says so
                # (the others may hear it before their own signal and end as aborted)
                stop(dict(sorted(procs.items(), key=lambda np_: np_[0] != opts.main_process)),
                     settled=lambda n: end_record_path(log_dir, n).is_file())
            if rec is not None:
                stop_recorder(rec)
            if procs:
                stop(procs, interrupted=True)
            if monitor is not None:
                monitor.close()
        if not completed and recording.is_file() and sys.exc_info()[0] is not None:
            print(f'uam-case: {label}: ended early; the recording {recording} is cut short '
                  f'(uam-analyze reads it)', file=sys.stderr)
    exit_codes = {n: p.returncode for n, p in procs.items()}
    exit_codes['recorder'] = rec.returncode
    if rec.returncode != 0:
        detail = last_error(log_dir / 'recorder.err')
        raise RunError(f'{label}: the recorder {describe_exit(rec.returncode)}'
                       + (f': {detail}' if detail else '') + f'\n  logs: {log_dir}', 'recorder')
    return exit_codes


def _monitor(env):
    """The /plant_status monitor, or None where rclpy cannot be loaded (the run goes on without
    progress). Imported here, not at the top: a run without progress (``--quiet``) never loads
    rclpy into the launcher."""
    try:
        from uam_control.ros.monitor import PlantMonitor
    except ImportError as exc:
        print(f'uam-case: no progress display ({exc})', file=sys.stderr)
        return None
    return PlantMonitor(env)
