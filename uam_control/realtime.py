"""Real-time scheduling of a process of the stack: SCHED_FIFO, locked memory, CPU affinity.

A node process (``rt_priority`` > 0, ``uam-case --rt``) calls :func:`apply` once its nodes
exist and before its spin loop; the recorder before its loop. What it does, in this order:

1. ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (ctypes): no page of the process is paged out,
   and pages mapped later are faulted in when mapped, not in the middle of a tick.
2. CPU affinity (``rt_cpus``, optional) of every thread of the process.
3. SCHED_FIFO at the process's priority, for every thread of the process
   (``/proc/self/task``): the DDS threads made when the first node was created (receive,
   event and watchdog threads of Fast DDS, on the path of every message) as well as the
   main thread; threads made later inherit it from the thread that makes them.

The priority of a process is ``rt_priority`` less its place on the tick's path
(:data:`PATH_OFFSETS`: plant, observer, controller, planner, then the recorder), so that
every process of a run can be given the same ``rt_priority`` (``uam-case`` does) and the
plant's thread always wins a CPU over the others'; never below the lowest priority.

Where the system refuses (no CAP_SYS_NICE and RLIMIT_RTPRIO too low, a container's cgroup
without real-time runtime, no CAP_IPC_LOCK and a finite RLIMIT_MEMLOCK), :func:`apply`
changes nothing it could not do, and returns one warning line naming the error and the
limit; the process goes on with normal scheduling. :func:`in_force` reads back what is
in force (policy and priority of every thread, affinity, locked memory), for the process's
end record. Standard library only; Linux (elsewhere every request is refused with a
warning). See docs/realtime.md.
"""
from __future__ import annotations

import ctypes
import errno
import os
import platform
import resource
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

from uam_control.params import ConfigError

#: the scheduling policy of a real-time process
POLICY_NAME = 'SCHED_FIFO'
#: ``uam-case --rt`` without a value
DEFAULT_PRIORITY = 50
#: how far below ``rt_priority`` each process runs: the order of the tick's path (the plant
#: steps, the observer answers, the controller commands; the planner's /reference is
#: recorded, off the loop), the recorder below every loop process. A composed process takes
#: the place of the highest node it hosts (the plant's).
PATH_OFFSETS = {'plant': 0, 'composed': 0, 'observer': 1, 'controller': 2, 'planner': 3,
                'recorder': 4}
#: the ROS parameters of the scheduling, every node and the recorder: name -> (default,
#: description) (docs/parameters.md, "Real-time scheduling")
RT_PARAMETERS = {
    'rt_priority': (0, 'SCHED_FIFO priority of the run, 0: normal scheduling (off). The '
                       'process runs at it less its place on the tick\'s path: plant and '
                       'composed 0, observer 1, controller 2, planner 3, recorder 4 (never '
                       'below 1)'),
    'rt_cpus': ('', 'CPUs every thread of the process is pinned to, as taskset -c takes them '
                    '(`2,3` or `2-3`); empty: not pinned'),
    'rt_lock_memory': (True, 'with rt_priority > 0: lock the process\'s memory (mlockall '
                             'MCL_CURRENT | MCL_FUTURE: every page mapped is made resident, '
                             'about 1 GB a node process, 5x its resident size: docs/realtime.md); '
                             'false: not locked'),
}

_POLICY_NAMES = {getattr(os, n): n for n in ('SCHED_OTHER', 'SCHED_BATCH', 'SCHED_IDLE',
                                             'SCHED_FIFO', 'SCHED_RR') if hasattr(os, n)}
CAP_IPC_LOCK = 14
CAP_SYS_NICE = 23
_RLIM_INFINITY = resource.RLIM_INFINITY
if platform.machine().startswith(('ppc', 'powerpc', 'sparc', 'alpha')):
    _MCL_CURRENT, _MCL_FUTURE = 0x2000, 0x4000
else:   # x86, arm, aarch64, riscv, mips ...
    _MCL_CURRENT, _MCL_FUTURE = 1, 2


def priority_range() -> range:
    """The SCHED_FIFO priorities of this system (``os.sched_get_priority_min/max``:
    1..99 on Linux)."""
    try:
        return range(os.sched_get_priority_min(os.SCHED_FIFO),
                     os.sched_get_priority_max(os.SCHED_FIFO) + 1)
    except (AttributeError, OSError):
        return range(1, 100)


def range_text(r: range | None = None) -> str:
    r = r or priority_range()
    return f'{r.start}..{r.stop - 1}'


def check_bool(value: Any, name: str) -> bool:
    """``value`` as a bool, else a one-line ConfigError naming ``name``."""
    if not isinstance(value, bool):
        raise ConfigError(f'{name} = {value!r}: must be true or false')
    return value


def check_priority(value: Any, name: str = 'rt_priority', *, allow_off: bool = True) -> int:
    """``value`` as a priority: an integer in :func:`priority_range`, or 0 (off) when
    ``allow_off``; else a one-line ConfigError naming ``name``, the value and the range."""
    r = priority_range()
    if isinstance(value, str) and value.strip().lstrip('-').isdigit():
        value = int(value)
    ok = isinstance(value, int) and not isinstance(value, bool) and (
        value in r or (allow_off and value == 0))
    if not ok:
        raise ConfigError(f'{name} = {value!r}: must be an integer in {range_text(r)} (the '
                          'SCHED_FIFO priorities of this system)' + (', or 0 (off)' if allow_off
                                                                      else ''))
    return value


def online_cpus() -> frozenset[int]:
    """The CPUs online (``/sys/devices/system/cpu/online``; isolated ones included)."""
    try:
        with open('/sys/devices/system/cpu/online') as f:
            return parse_cpus(f.read().strip(), check=False)
    except (OSError, ConfigError):
        return frozenset(range(os.cpu_count() or 1))


def parse_cpus(text: Any, name: str = 'rt_cpus', *, check: bool = True) -> frozenset[int] | None:
    """A CPU list as taskset -c takes it (``0,2-3``) -> the set; '' or None -> None (not
    pinned). With ``check``, every CPU must be online. A bad list: one-line ConfigError."""
    if text is None or (isinstance(text, str) and not text.strip()):
        return None
    if isinstance(text, int) and not isinstance(text, bool):
        text = str(text)
    cpus: set[int] = set()
    try:
        if not isinstance(text, str):
            raise ValueError
        for part in text.replace(' ', '').split(','):
            lo, sep, hi = part.partition('-')
            if not lo.isdigit() or (sep and not hi.isdigit()):
                raise ValueError
            a, b = int(lo), int(hi) if sep else int(lo)
            if b < a:
                raise ValueError
            cpus.update(range(a, b + 1))
    except ValueError:
        raise ConfigError(f'{name} = {text!r}: must be a CPU list such as 0,2-3') from None
    if check:
        online = online_cpus()
        if not cpus <= online:
            missing = ', '.join(map(str, sorted(cpus - online)))
            raise ConfigError(f'{name} = {text!r}: CPU {missing} '
                              f'is not online (online: {format_cpus(online)})')
    return frozenset(cpus)


def format_cpus(cpus: Iterable[int]) -> str:
    """``{0, 1, 2, 5}`` -> ``0-2,5``."""
    out, run = [], []
    for c in sorted(cpus):
        if run and c == run[-1] + 1:
            run.append(c)
            continue
        if run:
            out.append(f'{run[0]}-{run[-1]}' if len(run) > 1 else str(run[0]))
        run = [c]
    if run:
        out.append(f'{run[0]}-{run[-1]}' if len(run) > 1 else str(run[0]))
    return ','.join(out)


def process_priority(rt_priority: int, roles: Sequence[str]) -> int:
    """The priority of a process hosting ``roles`` (node names) in a run at ``rt_priority``:
    ``rt_priority`` less the smallest :data:`PATH_OFFSETS` of them (an unknown role is
    placed with the planner), never below the lowest priority; 0 when off."""
    if not rt_priority:
        return 0
    offset = min((PATH_OFFSETS.get(r, PATH_OFFSETS['planner']) for r in roles),
                 default=PATH_OFFSETS['planner'])
    return max(priority_range().start, rt_priority - offset)


# ----------------------------------------------------------------------------- the system


def _threads() -> list[int]:
    """The thread ids of this process, the calling thread first."""
    me = threading_id()
    try:
        tids = sorted(int(t) for t in os.listdir('/proc/self/task'))
    except OSError:
        return [me]
    return [me] + [t for t in tids if t != me]


def threading_id() -> int:
    """The kernel id of the calling thread (0 where unknown: for the sched_* calls, the
    caller itself)."""
    return os.gettid() if hasattr(os, 'gettid') else 0


def _mlockall(flags: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(ctypes.c_int(flags)) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))


def _capabilities() -> int:
    """The effective capability set of this process (a bit mask; 0 where unknown)."""
    try:
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith('CapEff:'):
                    return int(line.split()[1], 16)
    except (OSError, ValueError):
        pass
    return 0


def _limit(which: int) -> int:
    """The soft limit ``which`` (resource.RLIMIT_*), RLIM_INFINITY when unlimited."""
    return resource.getrlimit(which)[0]


@dataclass
class System:
    """What :func:`apply` calls: the system's own functions, replaced in tests."""

    setscheduler: Callable[[int, int, Any], None] = getattr(os, 'sched_setscheduler', None)
    setaffinity: Callable[[int, Iterable[int]], None] = getattr(os, 'sched_setaffinity', None)
    mlockall: Callable[[int], None] = _mlockall
    threads: Callable[[], list[int]] = _threads
    capabilities: Callable[[], int] = _capabilities
    limit: Callable[[int], int] = _limit


@dataclass
class Applied:
    """What :func:`apply` was asked and what it could not do."""

    priority: int = 0                      #: the process's priority asked (0: off)
    cpus: frozenset[int] | None = None     #: the CPUs asked (None: not pinned)
    lock_memory: bool = False
    problems: list[str] = field(default_factory=list)

    @property
    def requested(self) -> dict[str, Any]:
        return {'policy': POLICY_NAME if self.priority else None, 'priority': self.priority,
                'lock_memory': self.lock_memory,
                'cpus': format_cpus(self.cpus) if self.cpus else None}

    def warning(self) -> str:
        """The one warning line of what was refused and what the process runs with, read
        back ('' when nothing was refused)."""
        if not self.problems:
            return ''
        return ('real-time scheduling refused: ' + '; '.join(self.problems)
                + f'; running {summary(in_force(), flag=False)} (docs/realtime.md)')


def _errno_text(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno or 0, '')
    return f'{exc.strerror or exc} ({name})' if name else str(exc)


def _limit_text(value: int, unit: str = '') -> str:
    return 'unlimited' if value == _RLIM_INFINITY else f'{value}{unit}'


def _fifo_refusal(exc: OSError, priority: int, sys_: System) -> str:
    """Why SCHED_FIFO ``priority`` was refused: the errno, the capability and the limit."""
    text = f'SCHED_FIFO {priority} refused: {_errno_text(exc)}'
    if exc.errno != errno.EPERM:
        return text
    rtprio = sys_.limit(resource.RLIMIT_RTPRIO)
    why = []
    if not sys_.capabilities() >> CAP_SYS_NICE & 1:
        why.append('no CAP_SYS_NICE')
    if rtprio != _RLIM_INFINITY and rtprio < priority:
        why.append(f'RLIMIT_RTPRIO {rtprio} (limits.conf rtprio) is below {priority}')
    if not why:   # both allow it: the cgroup (a container) has no real-time runtime
        why.append('CAP_SYS_NICE and RLIMIT_RTPRIO allow it: the cgroup has no real-time '
                   'runtime (a container; cpu.rt_runtime_us)')
    return text + ': ' + ', '.join(why)


def apply(priority: int, cpus: frozenset[int] | None = None, *, lock_memory: bool | None = None,
          system: System | None = None) -> Applied:
    """Lock the memory, pin and raise every thread of this process (see the module
    docstring); ``priority`` 0: no policy change and no lock, ``cpus`` None: no pinning.

    Nothing raises for a refusal: each is one entry of :attr:`Applied.problems` (the errno
    text and the limit or capability that decides), and what was refused is left as it
    was (normal scheduling). ``lock_memory`` defaults to ``priority > 0``. A finite
    RLIMIT_MEMLOCK without CAP_IPC_LOCK is refused before the call: with MCL_FUTURE, any
    allocation past the limit would fail later, in the middle of the run.
    """
    sys_ = system or System()
    lock = bool(priority) if lock_memory is None else lock_memory
    out = Applied(priority=priority, cpus=cpus, lock_memory=lock)
    if not (priority or cpus or lock):
        return out
    if sys_.setscheduler is None or sys_.setaffinity is None:   # pragma: no cover - not Linux
        out.problems.append('this system has no sched_setscheduler/sched_setaffinity')
        return out
    if lock:
        memlock = sys_.limit(resource.RLIMIT_MEMLOCK)
        cap = sys_.capabilities() >> CAP_IPC_LOCK & 1
        if memlock != _RLIM_INFINITY and not cap:
            out.problems.append(f'memory not locked: RLIMIT_MEMLOCK is {memlock // 1024} kB '
                                '(limits.conf memlock) and no CAP_IPC_LOCK: with MCL_FUTURE an '
                                'allocation past it would fail mid-run')
        else:
            try:
                sys_.mlockall(_MCL_CURRENT | _MCL_FUTURE)
            except OSError as exc:
                out.problems.append(f'memory not locked: mlockall: {_errno_text(exc)} '
                                    f'(RLIMIT_MEMLOCK {_limit_text(memlock, " B")}, CAP_IPC_LOCK '
                                    f'{"yes" if cap else "no"})')
    threads = sys_.threads()
    if cpus:
        for i, tid in enumerate(threads):
            try:
                sys_.setaffinity(tid, cpus)
            except ProcessLookupError:
                continue          # a thread that ended meanwhile
            except OSError as exc:
                if i == 0:
                    out.problems.append(f'CPUs {format_cpus(cpus)} refused: {_errno_text(exc)}'
                                        + (' (none of them is in this process\'s cpuset)'
                                           if exc.errno == errno.EINVAL else ''))
                    break
    if priority:
        param = os.sched_param(priority)
        for i, tid in enumerate(threads):
            try:
                sys_.setscheduler(tid, os.SCHED_FIFO, param)
            except ProcessLookupError:
                continue
            except OSError as exc:
                if i == 0:        # the calling thread: the others would be refused alike
                    out.problems.append(_fifo_refusal(exc, priority, sys_))
                    break
                out.problems.append(f'thread {tid}: {_fifo_refusal(exc, priority, sys_)}')
    return out


def in_force(applied: Applied | None = None) -> dict[str, Any]:
    """What is in force in this process now, read back from the system: the calling
    thread's policy and priority (``os.sched_getscheduler``/``sched_getparam``), every
    thread's (``threads``: ``'SCHED_FIFO 50'`` -> count), the CPUs of the calling thread,
    the memory locked (``VmLck`` of /proc/self/status, kB); with ``applied``, what was
    asked and the warning."""
    rec: dict[str, Any] = {}
    try:
        rec['policy'] = _POLICY_NAMES.get(os.sched_getscheduler(0), str(os.sched_getscheduler(0)))
        rec['priority'] = os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):   # pragma: no cover - not Linux
        rec['policy'], rec['priority'] = None, None
    threads: dict[str, int] = {}
    for tid in _threads():
        try:
            key = f'{_POLICY_NAMES.get(os.sched_getscheduler(tid), "?")} ' \
                  f'{os.sched_getparam(tid).sched_priority}'
        except (AttributeError, OSError):
            continue
        threads[key] = threads.get(key, 0) + 1
    rec['threads'] = dict(sorted(threads.items()))
    try:
        rec['cpus'] = format_cpus(os.sched_getaffinity(0))
    except (AttributeError, OSError):   # pragma: no cover
        rec['cpus'] = None
    locked = None
    try:
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith('VmLck:'):
                    locked = int(line.split()[1])
    except (OSError, ValueError):   # pragma: no cover
        pass
    rec['memory_locked_kb'] = locked
    rec['memory_locked'] = bool(locked)
    if applied is not None:
        rec['requested'] = applied.requested
        rec['warning'] = applied.warning()
    return rec


def summary(rec: dict[str, Any] | None, flag: bool = True) -> str:
    """One process's scheduling in words: ``SCHED_FIFO 50, memory locked, CPUs 0-1`` (with
    ``flag``, ``[not all applied ...]`` when a request was refused), from an
    :func:`in_force` record."""
    if not rec:
        return 'unknown (no record)'
    text = f"{rec.get('policy')}" + (f" {rec.get('priority')}" if rec.get('priority') else '')
    main = f"{rec.get('policy')} {rec.get('priority')}"
    mixed = [k for k in (rec.get('threads') or {}) if k != main]
    if mixed:
        text += f" (other threads: {', '.join(mixed)})"
    text += ', memory locked' if rec.get('memory_locked') else ', memory not locked'
    text += f", CPUs {rec.get('cpus')}"
    if flag and rec.get('warning'):
        text += ' [not all applied: see the warning]'
    return text


def markdown() -> str:
    """The section of docs/parameters.md on these parameters."""
    rows = ['## Real-time scheduling', '',
            'ROS parameters of every node and of the recorder (`uam_control/realtime.py`; '
            '`uam-case --rt [PRIO] --cpus LIST` gives them to a run; docs/realtime.md). '
            'Applied once the process\'s nodes exist, before its spin loop, to every thread '
            'of the process; what was applied is read back into its end record '
            '(`scheduling`).', '',
            '| parameter | default | nodes | meaning |', '|---|---|---|---|']
    for name, (default, desc) in RT_PARAMETERS.items():
        text = str(default).lower() if isinstance(default, bool) else (default or "''")
        rows.append(f'| `{name}` | `{text}` | every node, recorder | {desc} |')
    return '\n'.join(rows) + '\n'
