"""A time limit on a process's DDS teardown, kept by a thread that needs no Python.

Why: the DDS library of the Jazzy wheels (Fast DDS 2.14) can spin for ever while it deletes
a participant. ``rmw_destroy_node`` of a process's last node deletes the participant, which
first waits (``DomainParticipant::set_listener``) for a discovery callback in flight to
end. That wait busy-spins, re-taking the mutex the callback needs to finish, so on two
CPUs the callback can starve without end (a report of the spin:
github.com/eProsima/Fast-DDS/issues/6513). It happens when peers remove their endpoints
while this process deletes its own: at the end of every run, when all the nodes end
together. Seen here: a node of the test
suite up 176 s after its run (CI, in ``Node.destroy_node``); 2 of 59 four-process lockstep
runs in a loop (then none in 250); and a 4-process rclpy script with no code of this
project, stuck the same way in 1 of 46 runs: its main thread in ``set_listener``, a receive
thread in ``onReaderDiscovery`` waiting on a mutex (gdb).

The spinning thread holds the GIL (rclpy does not release it in ``rcl_node_fini``), so
no Python thread or signal handler can end it. :func:`exit_after` arms a POSIX timer of the
C library (``timer_create`` with ``SIGEV_THREAD``) whose function is ``_exit`` itself, with
the exit code as its argument: when the teardown outlives the limit, a thread of the C
library ends the process with the code the run already earned, after ``faulthandler`` has
written every Python thread's stack to stderr (where the process was stuck). A teardown
that ends in time disarms both. The run's results are all written before the teardown (the
end record, the recording's last samples, the log line of what was published).
"""
from __future__ import annotations

import ctypes
import faulthandler
import sys
from contextlib import contextmanager

#: The longest a process's DDS teardown (its nodes destroyed, rclpy shut down, the context
#: destroyed) may take before the process is ended with its code. Measured here: 7-20 ms for
#: a bare rclpy node; 8-39 ms for the four nodes of a lockstep run ended by SIGINT beside two
#: CPU hogs (bench/teardown_times.py). 2 s keeps a process that hangs there, signal
#: to exit, inside the 5 s every process of a run has to end on a signal under load.
TEARDOWN_LIMIT = 2.0

#: The exit comes this long after the Python stacks are written (at the limit).
_DUMP_LEAD = 0.5

_CLOCK_MONOTONIC = 1
_SIGEV_THREAD = 2


class _SigEvent(ctypes.Structure):
    """``struct sigevent`` of Linux (64 bytes), the SIGEV_THREAD member of its union."""
    _fields_ = [('sigev_value', ctypes.c_void_p), ('sigev_signo', ctypes.c_int),
                ('sigev_notify', ctypes.c_int), ('notify_function', ctypes.c_void_p),
                ('notify_attributes', ctypes.c_void_p), ('_pad', ctypes.c_int * 8)]


class _TimeSpec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [('it_interval', _TimeSpec), ('it_value', _TimeSpec)]


class ExitTimer:
    """``_exit(code)`` after ``seconds``, from a thread of the C library, unless
    :meth:`cancel` comes first. :attr:`armed` is False where the C library has no such
    timer (not Linux): the process then has no limit, as before."""

    def __init__(self, seconds: float, code: int):
        self.armed = False
        self._timer = ctypes.c_void_p()
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            create, settime, self._delete = libc.timer_create, libc.timer_settime, libc.timer_delete
            exit_now = ctypes.cast(libc._exit, ctypes.c_void_p).value
        except (AttributeError, OSError):
            return
        if not sys.platform.startswith('linux') or ctypes.sizeof(_SigEvent) != 64:
            return
        # _exit(int) gets the union sigval by value: in the first integer register on
        # x86-64 and aarch64, whose low 32 bits are the code
        ev = _SigEvent(sigev_value=int(code) & 0xFF, sigev_notify=_SIGEV_THREAD,
                       notify_function=exit_now)
        if create(_CLOCK_MONOTONIC, ctypes.byref(ev), ctypes.byref(self._timer)) != 0:
            return
        whole = int(seconds)
        spec = _ITimerSpec(it_value=_TimeSpec(whole, int((seconds - whole) * 1e9)))
        if settime(self._timer, 0, ctypes.byref(spec), None) != 0:
            self._delete(self._timer)
            return
        self.armed = True

    def cancel(self) -> None:
        if self.armed:
            self._delete(self._timer)
            self.armed = False


@contextmanager
def exit_after(seconds: float, code: int, enabled: bool = True):
    """Run the block with the process ended by ``_exit(code)`` should it take over
    ``seconds`` (see the module docstring): at ``seconds`` the Python stacks are written to
    stderr, half a second later the process ends. ``enabled`` False: the block runs with no limit (a program that called
    ``main(argv)`` from Python is not ended under its caller)."""
    if not enabled:
        yield
        return
    try:
        sys.stderr.flush()
        sys.stdout.flush()
    except (OSError, ValueError):
        pass
    try:
        faulthandler.dump_traceback_later(seconds, file=sys.stderr)
        dumping = True
    except (OSError, ValueError, RuntimeError):  # no usable stderr
        dumping = False
    timer = ExitTimer(seconds + _DUMP_LEAD, code)
    try:
        yield
    finally:
        timer.cancel()
        if dumping:
            faulthandler.cancel_dump_traceback_later()
