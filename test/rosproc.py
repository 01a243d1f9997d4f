"""Start processes from tests and make sure that every one of them ends.

Use the ``procs`` fixture (test/conftest.py) or :class:`ProcessGroup` as a
context manager::

    def test_plant_runs(procs):
        p = procs.start('plant', ['uam-plant', '--ros-args', '-p', 'x:=1'])
        ...
        assert procs.wait('plant', timeout=10) == 0
        assert 'ready' in procs.stderr('plant')

What is guaranteed, whether the test passes or fails:

* Each child runs in its own session and process group
  (``start_new_session=True``): a Ctrl-C on pytest does not reach it, and one
  signal reaches everything it started in its group.
* At teardown every child still running gets SIGINT (what rclpy turns into a
  clean shutdown), then SIGTERM, then SIGKILL, each sent to the child's
  process group (and to its own pid if it left the group), with a grace
  period between steps.
* Every child's environment carries a tag (``UAM_TEST_PROC_TAG``) that its own
  children inherit, so a grandchild that left the group or outlived its parent
  (reparented to init) is still found through ``/proc`` and killed; finding
  one fails the test (a process that outlives its launcher is a bug).
* With ``pdeathsig=True`` (the default) a child gets SIGKILL from the kernel
  if pytest itself dies, so a crashed or killed test run leaves no nodes
  behind either. The kernel sends it when the *thread* that started the child
  ends: start children from the test's own thread, or pass ``pdeathsig=False``.

The ROS wheels' ``.pth`` hook re-executes the Python interpreter once to set
LD_LIBRARY_PATH. It uses ``os.execve``, which keeps the pid, the process group
and the open files, so ``Popen.pid`` is the node's pid and no grandchild
appears (checked by test_packaging.py::test_reexec_keeps_pid). The shell
launchers in lib/uam_impedance hand over with ``exec`` too.
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
import uuid
from pathlib import Path
from typing import Iterable, Mapping, Sequence

TAG_VAR = 'UAM_TEST_PROC_TAG'

_PR_SET_PDEATHSIG = 1
try:
    _libc = ctypes.CDLL(None, use_errno=True)
    _prctl = _libc.prctl
except (OSError, AttributeError):  # not Linux
    _prctl = None


class LeftoverProcessError(AssertionError):
    """Processes outlived the test that started them (they have been killed)."""


class ProcessTimeout(subprocess.TimeoutExpired):
    """A child did not exit in time; the message ends with the tail of its output."""

    def __str__(self):
        return super().__str__() + '\n' + (self.output or b'').decode(errors='replace')


def _proc_start_time(pid: int) -> int | None:
    """Start time of ``pid`` in clock ticks (field 22 of /proc/pid/stat), or None."""
    try:
        with open(f'/proc/{pid}/stat', 'rb') as f:
            stat = f.read()
    except OSError:
        return None
    # The command name (field 2) may contain spaces and parentheses.
    rest = stat[stat.rindex(b')') + 2:].split()
    return int(rest[19])


def _proc_cmdline(pid: int) -> str:
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read().replace(b'\0', b' ').decode(errors='replace').strip()
    except OSError:
        return '?'


def tagged_pids(tag: str) -> list[int]:
    """Pids of the live processes whose environment carries ``TAG_VAR=tag``."""
    needle = f'{TAG_VAR}={tag}'.encode()
    me = os.getpid()
    found = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit() or int(entry) == me:
            continue
        try:
            with open(f'/proc/{entry}/environ', 'rb') as f:
                env = f.read()
        except OSError:  # gone, or not ours to read
            continue
        if needle in env.split(b'\0'):
            found.append(int(entry))
    return sorted(found)


def _default_sigint():
    # An ignored signal stays ignored across exec: a suite started from a background job
    # (whose shell ignores SIGINT) would hand that on, and the SIGINT a test or the teardown
    # sends would do nothing. Every child starts with SIGINT at its default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _pdeathsig_preexec(parent_pid: int):
    def preexec():
        # Runs in the child between fork and exec; only async-signal-safe work.
        _default_sigint()
        _prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before prctl
            os._exit(1)
    return preexec


class ProcessGroup:
    """Processes started for one test, ended for sure at :meth:`close`.

    Parameters
    ----------
    log_dir : path
        stdout and stderr of child ``name`` go to ``log_dir/name.out`` and
        ``log_dir/name.err``, readable during and after the run.
    env : mapping, optional
        Default environment of the children (``os.environ`` if None).
    sigint_grace, sigterm_grace, sigkill_grace : float, s
        How long to wait after each signal of the teardown escalation.
    pdeathsig : bool
        Ask the kernel to SIGKILL each child if this process dies.
    """

    def __init__(self, log_dir: str | os.PathLike, env: Mapping[str, str] | None = None, *,
                 sigint_grace: float = 5.0, sigterm_grace: float = 3.0,
                 sigkill_grace: float = 2.0, pdeathsig: bool = True):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.grace = {signal.SIGINT: sigint_grace, signal.SIGTERM: sigterm_grace,
                      signal.SIGKILL: sigkill_grace}
        self.pdeathsig = pdeathsig and _prctl is not None
        self.tag = uuid.uuid4().hex
        self.procs: dict[str, subprocess.Popen] = {}
        #: name -> the signal that finally ended it at teardown (SIGINT if clean).
        self.ended_by: dict[str, signal.Signals] = {}
        #: descriptions of processes found alive after their children were ended.
        self.leftovers: list[str] = []
        self._closed = False

    # -- starting and waiting ------------------------------------------------

    def start(self, name: str, argv: Sequence[str], env: Mapping[str, str] | None = None,
              cwd: str | os.PathLike | None = None, **popen_kwargs) -> subprocess.Popen:
        """Start ``argv`` as child ``name`` and return its Popen.

        ``env`` replaces the group's default environment (it is not merged);
        the tag variable is always added. ``cwd`` defaults to the group's log
        folder, not pytest's: ``python -m pkg.module`` puts its working
        directory first on sys.path, and from the repo root a child would
        import the source tree instead of the installed copy under test. The
        Popen gets the attributes ``name``, ``stdout_path`` and ``stderr_path``.
        """
        if self._closed:
            raise RuntimeError('ProcessGroup is closed')
        if name in self.procs:
            raise ValueError(f'a process named {name!r} was already started')
        child_env = dict(self.env if env is None else env)
        child_env[TAG_VAR] = self.tag
        out_path = self.log_dir / f'{name}.out'
        err_path = self.log_dir / f'{name}.err'
        with open(out_path, 'wb') as out, open(err_path, 'wb') as err:
            proc = subprocess.Popen(
                [str(a) for a in argv], env=child_env,
                cwd=self.log_dir if cwd is None else cwd,
                stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                start_new_session=True,
                preexec_fn=_pdeathsig_preexec(os.getpid()) if self.pdeathsig else _default_sigint,
                **popen_kwargs)
        proc.name = name
        proc.stdout_path = out_path
        proc.stderr_path = err_path
        self.procs[name] = proc
        return proc

    def _get(self, proc: str | subprocess.Popen) -> subprocess.Popen:
        return self.procs[proc] if isinstance(proc, str) else proc

    def stdout(self, proc: str | subprocess.Popen) -> str:
        return self._get(proc).stdout_path.read_text(errors='replace')

    def stderr(self, proc: str | subprocess.Popen) -> str:
        return self._get(proc).stderr_path.read_text(errors='replace')

    def wait(self, proc: str | subprocess.Popen, timeout: float) -> int:
        """Wait for a child to exit by itself and return its exit code.

        Raises ProcessTimeout (a subprocess.TimeoutExpired) whose message ends with the tail of
        the child's output, if it is still running after ``timeout`` s (it is
        left running: teardown ends it).
        """
        p = self._get(proc)
        try:
            return p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise ProcessTimeout(
                p.args, timeout, output=self.describe([p.name]).encode()) from None

    def wait_for_output(self, proc: str | subprocess.Popen, text: str, timeout: float,
                        stream: str = 'stderr') -> str:
        """Wait until ``text`` appears in the child's stderr (or stdout); return all of it."""
        p = self._get(proc)
        read = self.stderr if stream == 'stderr' else self.stdout
        deadline = time.monotonic() + timeout
        while True:
            content = read(p)
            if text in content:
                return content
            if p.poll() is not None:
                raise AssertionError(f'{p.name} exited ({p.returncode}) before printing '
                                     f'{text!r}\n{self.describe([p.name])}')
            if time.monotonic() > deadline:
                raise AssertionError(f'{p.name} did not print {text!r} within {timeout} s\n'
                                     f'{self.describe([p.name])}')
            time.sleep(0.05)

    def running(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is None]

    # -- ending ----------------------------------------------------------------

    @staticmethod
    def _signal(p: subprocess.Popen, sig: int) -> None:
        # Once per process: to the child's group (the child and everything it
        # started there), and to the child's own pid only if it has left that
        # group. Sending both would deliver a second SIGINT while the child is
        # still handling the first (seen: a KeyboardInterrupt raised inside
        # its `except KeyboardInterrupt`). os.kill only while the child is
        # unreaped, so its pid cannot have been reused.
        try:
            os.killpg(p.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass
        if p.returncode is None:
            try:
                if os.getpgid(p.pid) != p.pid:
                    os.kill(p.pid, sig)
            except ProcessLookupError:
                pass

    def _wait_all(self, procs: Iterable[subprocess.Popen], timeout: float) -> list[subprocess.Popen]:
        procs = list(procs)
        deadline = time.monotonic() + timeout
        while True:
            alive = [p for p in procs if p.poll() is None]
            if not alive or time.monotonic() >= deadline:
                return alive
            time.sleep(0.02)

    def stop(self, names: Iterable[str] | None = None) -> dict[str, int]:
        """End the named children (all if None) by SIGINT -> SIGTERM -> SIGKILL.

        Returns name -> exit code. A child killed by a signal has a negative
        code (-2 SIGINT not handled, -15, -9).
        """
        chosen = [self.procs[n] for n in (self.procs if names is None else names)]
        alive = [p for p in chosen if p.poll() is None]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if not alive:
                break
            for p in alive:
                self._signal(p, sig)
            still = self._wait_all(alive, self.grace[sig])
            for p in alive:
                if p not in still:
                    self.ended_by[p.name] = signal.Signals(sig)
            alive = still
        return {p.name: p.returncode for p in chosen}

    def _sweep(self) -> list[str]:
        """Kill tagged processes that are still alive; describe them."""
        found = []
        pids = tagged_pids(self.tag)
        for pid in pids:
            found.append(f'pid {pid}: {_proc_cmdline(pid)}')
        # The start time guards against a pid reused by an unrelated process.
        starts = {pid: _proc_start_time(pid) for pid in pids}

        def same_and_alive(pid):
            start = _proc_start_time(pid)
            return start is not None and start == starts[pid] and not _is_zombie(pid)

        for sig in (signal.SIGTERM, signal.SIGKILL):
            pids = [pid for pid in pids if same_and_alive(pid)]
            for pid in pids:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + self.grace[sig]
            while pids and time.monotonic() < deadline:
                time.sleep(0.02)
                pids = [pid for pid in pids if same_and_alive(pid)]
        return found

    def close(self) -> None:
        """End everything; raise LeftoverProcessError if anything outlived its child."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        self.leftovers = self._sweep()
        remaining = [p for p in tagged_pids(self.tag) if not _is_zombie(p)]
        problems = []
        if self.leftovers:
            problems.append('processes outlived the children that started them (killed now):\n  '
                            + '\n  '.join(self.leftovers))
        if remaining:
            problems.append(f'processes still alive after SIGKILL: {remaining}')
        if problems:
            raise LeftoverProcessError('\n'.join(problems))

    def describe(self, names: Iterable[str] | None = None, tail: int = 40) -> str:
        """Exit status and the last ``tail`` lines of each child's stdout and stderr."""
        parts = []
        for name in (self.procs if names is None else names):
            p = self.procs[name]
            rc = p.poll()
            how = f'exit {rc}' if rc is not None else 'running'
            if name in self.ended_by:
                how += f', ended by {self.ended_by[name].name}'
            parts.append(f'--- {name} (pid {p.pid}, {how}): {" ".join(map(str, p.args))}')
            for label, path in (('stdout', p.stdout_path), ('stderr', p.stderr_path)):
                lines = path.read_text(errors='replace').splitlines()[-tail:]
                if lines:
                    parts.append(f'  [{label}]')
                    parts.extend('  ' + line for line in lines)
        return '\n'.join(parts)

    def __enter__(self) -> 'ProcessGroup':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _is_zombie(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat', 'rb') as f:
            stat = f.read()
    except OSError:
        return True
    return stat[stat.rindex(b')') + 2:stat.rindex(b')') + 3] in (b'Z', b'X')
