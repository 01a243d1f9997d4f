"""The spin loop of a process's nodes and the shared ``main()``: one executor, real-time
deadlines, in-process deliveries, exit codes, a clean shutdown on a signal."""
from __future__ import annotations

import gc
import time
from typing import Sequence

from uam_control import realtime
from uam_control.config import ConfigError
from uam_control.ros.interface import (END_RECORD_PARAMETER, END_RECORD_VERSION, ENDED,
                                       EXIT_ABORTED, EXIT_ERROR, EXIT_OK, end_process,
                                       write_end_record)
from uam_control.ros.localbus import LocalBus
from uam_control.ros.messages import MessageError
from uam_control.ros.teardown import TEARDOWN_LIMIT, exit_after
from uam_control.ros.node import INTERRUPTED_ACK_WAIT, INTERRUPTED_STATUS_WAIT, STOP, CoreBuilder, RunNode


def make_executor(context=None):
    """The EventsExecutor (3-4x faster here), or the SingleThreadedExecutor without it.

    Only ``spin_once`` is used: EventsExecutor.spin() of this rclpy never runs a callback.
    """
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    except ImportError:  # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)




def spin_nodes(nodes: Sequence[RunNode], executor=None, poll: float = 0.05,
               linger: float = 2.0) -> int:
    """Spin ``nodes`` on one executor until they have all ended; return the exit code.

    A node that fails ends the loop for all (after ``linger`` s for the others to see the
    status). Exceptions from callbacks end the run with EXIT_ERROR, named after the node.
    The result is the first failing node's code, else 0. Raises KeyboardInterrupt through.
    """
    import rclpy
    from uam_control.ros.params import refuse_changes
    executor = executor or make_executor()
    for n in nodes:
        if hasattr(n, 'add_on_set_parameters_callback'):
            refuse_changes(n)  # (after every declaration: rclpy runs it on declarations too)
        executor.add_node(n)
    next_check = 0.0
    failed_at = None
    # Real-time stepping is driven from here rather than by an rclpy timer: an overrun timer
    # fires back to back and starves the subscriptions; here each period is one call and
    # the messages of the loop are served between periods.
    timed = [n for n in nodes if type(n).deadline is not RunNode.deadline]
    bus = next((n.bus for n in nodes if n.bus is not None), None)
    while True:
        if STOP.signal is not None:
            raise rclpy.executors.ExternalShutdownException(STOP.signal)
        timeout = poll
        if timed:
            now = time.monotonic()
            for n in timed:
                d = n.deadline()
                if d is not None:
                    if d <= now:
                        _guarded(n, n.on_deadline, now, nodes)
                        d = n.deadline()
                    if d is not None:
                        timeout = min(timeout, max(0.0, d - time.monotonic()))
        try:
            if bus is not None and (bus.pending or bus.outbox):
                if bus.pending:
                    _deliver(bus, budget=0.002)
                # the deliveries are done (real time: the tick's) or took their budget
                # (lockstep: ticks follow each other in the bus): what the recorder takes
                # in the tick bundle goes out in one write (uam_control.ros.bundle)
                bus.flush()
                if bus.pending:
                    timeout = 0.0
                elif timed:
                    # the deliveries took their time (the whole loop of a tick, composed):
                    # the wait ends at the next deadline, not a full period after this one
                    timeout = _time_to_deadline(timed, timeout)
            executor.spin_once(timeout_sec=timeout)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            raise
        except Exception as exc:  # noqa: BLE001 - a callback raised: end the run loudly
            if _shutting_down(nodes):
                # a signal shut the context down in the middle of a callback (rclpy's
                # handler, SIGINT or SIGTERM): the end of the run, not a node's failure
                raise rclpy.executors.ExternalShutdownException() from exc
            culprit = _culprit(nodes, exc)
            try:
                culprit.fail(EXIT_ERROR, f'{type(exc).__name__}: {exc}')
            except Exception as exc2:  # noqa: BLE001 - the context went down meanwhile
                if _shutting_down(nodes, grace=0.0):
                    raise rclpy.executors.ExternalShutdownException() from exc2
                raise
        now = time.monotonic()
        if now >= next_check:
            next_check = now + poll
            if bus is not None and not bus.outbox:
                bus.refresh()    # a bundle reader that came (or went) since the last tick
            for n in nodes:
                n.check(now)
            codes = [n.exit_code for n in nodes]
            if all(c is not None for c in codes):
                break
            if any(c not in (None, EXIT_OK) for c in codes):
                failed_at = failed_at or now
                if now - failed_at > linger:
                    break
            if not rclpy.ok():
                break
    if bus is not None:
        bus.flush()
    for n in nodes:
        if n.exit_code not in (None, EXIT_OK):
            n.flush_status(0.5)
    bad = [n for n in nodes if n.exit_code not in (None, EXIT_OK, EXIT_ABORTED)]
    if bad:
        return bad[0].exit_code
    if any(n.exit_code == EXIT_ABORTED for n in nodes):
        return EXIT_ABORTED
    return EXIT_OK if all(n.exit_code == EXIT_OK for n in nodes) else EXIT_ERROR


def _cores_built(applied: realtime.Applied | None, freeze: bool) -> None:
    """Once every core of the process is built (the spin thread, before the node is ready):
    the real-time scheduling applied again, to the threads the builds made, and, in a
    node's own process, the heap frozen out of the garbage collector's way
    (:func:`freeze_heap`)."""
    if applied is not None and (applied.priority or applied.cpus) and not applied.problems:
        realtime.apply(applied.priority, applied.cpus, lock_memory=applied.lock_memory)
    if freeze:
        freeze_heap()


_FREEZE = {'seconds': None}


def freeze_heap() -> int:
    """Move every object the process holds now into the garbage collector's permanent
    generation (:func:`gc.freeze`); return how many objects it holds there.

    A node's own process calls this once its cores are built, before it takes tick 0: what
    it holds then (the modules, the kernels, the configuration, the DDS entities: the end
    record's ``gc.frozen`` says how many) lives until the process ends. Left in the
    collector's oldest generation, they would be walked whole by each of its passes during
    the run, each of them tens of ticks long or more. Frozen, a pass walks only what was
    made since. Collection stays on: a reference cycle made during the run is still freed.
    Start-up is unchanged (the freeze itself moves lists, it walks nothing).
    """
    t0 = time.perf_counter()
    gc.freeze()
    _FREEZE['seconds'] = time.perf_counter() - t0
    return gc.get_freeze_count()


def gc_record() -> dict:
    """The garbage collector's figures for the end record: the objects frozen and the
    seconds the freeze took (:func:`freeze_heap`; 0 and None when it did not run), and the
    passes of each generation."""
    return {'frozen': gc.get_freeze_count(), 'freeze_s': _FREEZE['seconds'],
            'collections': [g['collections'] for g in gc.get_stats()]}


def _time_to_deadline(timed: Sequence[RunNode], limit: float) -> float:
    """Seconds from now to the earliest deadline of ``timed`` (0 when one is due), at most
    ``limit``."""
    now = time.monotonic()
    for n in timed:
        d = n.deadline()
        if d is not None:
            limit = min(limit, max(0.0, d - now))
    return limit


def _shutting_down(nodes: Sequence[RunNode], grace: float = 0.25) -> bool:
    """Whether a context of ``nodes`` is shut down, or goes down within ``grace`` s.

    Where rclpy's signal handlers are installed (not under :func:`run_main`, see
    :data:`STOP`), rclpy handles SIGINT on a thread of its own: it wakes the
    executor first and shuts the contexts down a moment later, so a callback torn by the
    signal can raise while the context still reads as ok (seen in CI: the executor's
    "Unable to convert call argument" with every context ok, and the context invalid a few
    microseconds later). The grace is paid only when a callback really failed.
    """
    end = time.monotonic() + grace
    while True:
        if not all(n.context.ok() for n in nodes):
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(0.01)


def _deliver(bus: LocalBus, budget: float) -> None:
    """Deliver the bus's queued messages, in order, for up to ``budget`` s (then the
    executor gets its turn: DDS traffic, /run_status, the time limits)."""
    pending = bus.pending
    end = time.perf_counter() + budget
    n = 0
    while pending:
        cb, msg = bus.pop()
        n += 1
        cb(msg)
        if not n % 16 and time.perf_counter() > end:
            break
    bus.delivered += n


def _guarded(node: RunNode, fn, now: float, nodes) -> None:
    try:
        fn(now)
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:  # noqa: BLE001
        if _shutting_down([node]):
            import rclpy
            raise rclpy.executors.ExternalShutdownException() from exc
        node.fail(EXIT_ERROR, f'{type(exc).__name__}: {exc}')


def _culprit(nodes: Sequence[RunNode], exc: BaseException) -> RunNode:
    """The node whose code raised ``exc`` (from the traceback), else the first node."""
    tb = exc.__traceback__
    found = None
    while tb is not None:
        obj = tb.tb_frame.f_locals.get('self')
        if any(obj is n for n in nodes):
            found = obj
        tb = tb.tb_next
    return found or nodes[0]


def _end_publications(nodes: Sequence[RunNode], timeout: float,
                      interrupted: bool = False) -> None:
    """Before the nodes go: their last samples acknowledged (the recorder has them), and
    a ``published {...}`` line per node (its stack publications, for the launcher)."""
    import json
    deadline = time.monotonic() + timeout
    for n in nodes:
        acked = n.flush_publishers(max(0.0, deadline - time.monotonic()), interrupted)
        n.acknowledged = acked
        if acked:
            note = ''
        elif interrupted:
            note = f' (interrupted: acknowledgements awaited {timeout:g} s only)'
        else:
            note = ' (not all acknowledged)'
        try:
            n.get_logger().info(f'published {json.dumps(n.publish_counts, sort_keys=True)}'
                                + note)
            if n.rejected:
                n.get_logger().warning(f'rejected {json.dumps(n.rejected, sort_keys=True)}')
        except Exception:  # noqa: BLE001 - logging after shutdown
            pass


def apply_scheduling(nodes: Sequence[RunNode]) -> realtime.Applied:
    """The real-time scheduling of this process (:func:`uam_control.realtime.apply`) from
    the parameters (``rt_priority``, ``rt_cpus``, ``rt_lock_memory``) of its node highest on
    the tick's path, for every thread of the process (the DDS threads made with the first
    node included); a composed process at the plant's priority. A refusal is one warning
    line (that node's logger), and the process goes on with normal scheduling."""
    ordered = sorted(nodes, key=lambda n: realtime.PATH_OFFSETS.get(
        n.path_role, realtime.PATH_OFFSETS['planner']))
    if not ordered:
        return realtime.Applied()
    lead = ordered[0]
    cpus = lead.run['rt_cpus']
    priority = realtime.process_priority(lead.run['rt_priority'], [n.path_role for n in nodes])
    applied = realtime.apply(priority, cpus,
                             lock_memory=bool(priority) and lead.run['rt_lock_memory'])
    if applied.problems:
        lead.get_logger().warning(applied.warning())
    elif priority or cpus:
        lead.get_logger().info(f'scheduling: {realtime.summary(realtime.in_force(applied))}')
    return applied


def end_record(prog: str, nodes: Sequence[RunNode], code: int, interrupted: bool = False,
               error: str = '', scheduling: dict | None = None) -> dict:
    """The structured end of a process's run (see :func:`uam_control.ros.interface.
    write_end_record`): per node its exit code, how and why it ended, what it published on
    the stack's topics and what it rejected; ``scheduling``, the process's real-time
    scheduling in force (:func:`uam_control.realtime.in_force`); ``gc``, the garbage
    collector's (:func:`gc_record`). The launcher reads this, not the log text."""
    out = []
    for n in nodes:
        c = n.exit_code
        if c is None:
            ended = 'interrupted' if interrupted else 'unfinished'
        elif n.peer_interrupted:
            ended = 'interrupted'      # with its run: a peer was interrupted mid-run
        else:
            ended = ENDED.get(c, 'error')
        out.append({'node': n.get_name(), 'exit_code': c, 'ended': ended,
                    'reason': n.reason or ('interrupted' if interrupted and c is None else ''),
                    'published': dict(n.publish_counts), 'rejected': dict(n.rejected),
                    'acknowledged': getattr(n, 'acknowledged', None),
                    'conflicts': dict(n.conflicts),
                    'ended_run': n.ended_run,
                    'parameters_refused': dict(getattr(n, 'refused', {})),
                    'foreign_publishers': {t: sorted(v.values()) for t, v in n.foreign.items() if v},
                    'startup': n.startup(),
                    **n.end_info()})
    if error:
        ended = 'error'
    elif interrupted or (nodes and all(n.peer_interrupted for n in nodes)):
        ended = 'interrupted'
    else:
        ended = ENDED.get(code, 'error')
    return {'version': END_RECORD_VERSION, 'process': prog, 'exit_code': code, 'ended': ended,
            'reason': error or next((r['reason'] for r in sorted(
                out, key=lambda r: r['exit_code'] == EXIT_ABORTED)
                if r['exit_code'] not in (None, EXIT_OK)), ''),
            'nodes': out, 'scheduling': scheduling, 'gc': gc_record()}


def _end_record_path(nodes: Sequence[RunNode], argv: Sequence[str]) -> str:
    """The ``end_record`` parameter of the nodes, or, when none was made (a bad
    configuration), the value given on the command line (``-p end_record:=PATH``)."""
    for n in nodes:
        if n.has_parameter(END_RECORD_PARAMETER):
            v = n.get_parameter(END_RECORD_PARAMETER).value
            if v:
                return str(v)
    prefix = END_RECORD_PARAMETER + ':='
    for a in argv:
        if a.startswith(prefix):
            return a[len(prefix):].strip().strip("'\"")
    return ''


def run_main(prog: str, description: str, make_nodes, argv=None, add_arguments=None) -> int:
    """The shared ``main()``: -h/--help before rclpy.init, spin, clean shutdown.

    ``make_nodes()`` returns the nodes to spin (created after rclpy.init); with
    ``add_arguments(parser)`` (options of the program's own, before --ros-args) it is
    called as ``make_nodes(args)``. A ConfigError (a user mistake) is reported in one line
    without a traceback.

    With ``argv`` None (the process's own command line: ``ros2 run``, ``python -m``), the
    process ends here once all is done (:func:`end_process`) instead of returning.
    """
    import argparse
    import signal
    import sys

    import rclpy
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    from uam_control.kinematics import UnreachableTargetError

    own_process = argv is None
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(
        prog=prog, description=description,
        epilog='ROS arguments follow --ros-args (e.g. --params-file config/uam.yaml '
               '-p use_sim_time:=true); see the module docstring for topics and parameters.')
    try:
        plain = remove_ros_args(argv)
    except RuntimeError as exc:  # rclpy's RCLInvalidROSArgsError: e.g. a malformed params file
        detail = (str(exc).strip().strip('"').splitlines() or [repr(exc)])[0]
        print(f'{prog}: invalid ROS arguments: {detail}', file=sys.stderr)
        return EXIT_ERROR
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args(plain[1:])

    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    # the nodes' cores (their kernels) load beside the spin loop: discovery, matching and
    # the readiness settle run meanwhile (uam_control.ros.node.CoreBuilder)
    CoreBuilder.background = True
    saved = STOP.install()     # restored at the end (main() called from a Python program)
    nodes = []
    code = EXIT_ERROR
    interrupted = False
    error = ''
    applied = None
    try:
        nodes = make_nodes(args) if add_arguments is not None else make_nodes()
        # the nodes exist (their parameters declared, the DDS participant and its threads
        # made): real-time scheduling of every thread of the process, before the spin loop
        applied = apply_scheduling(nodes)
        CoreBuilder.when_done = lambda a=applied: _cores_built(a, freeze=own_process)
        CoreBuilder.start()
        code = spin_nodes(nodes)
        # recorded: up to 5 s for the recorder to acknowledge the last samples (a recorder
        # that fell behind under load still gets them; Fast DDS acknowledges at its next
        # heartbeat, so this often takes a second or two); else 1 s
        recorded = any(n.run.get('wait_for_recorder') for n in nodes)
        _end_publications(nodes, 5.0 if recorded else 1.0)
        # nodes that only relayed another's failure first: the last line names the culprit
        failed = sorted((n for n in nodes if n.exit_code not in (None, EXIT_OK)),
                        key=lambda n: n.exit_code != EXIT_ABORTED)
        for n in failed:
            print(f'{prog}: node {n.get_name()!r} failed (exit {n.exit_code}): {n.reason}',
                  file=sys.stderr)
    except (KeyboardInterrupt, ExternalShutdownException):
        # SIGINT is how the launcher ends a node that outlived the run: not a failure.
        # A second signal must not cut the clean shutdown short (the recorder's last
        # samples, the log line of what was published): STOP takes no further note.
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
        code = EXIT_OK
        interrupted = True
        told = [n for n in nodes if n.interrupted()]
        _end_publications(nodes, INTERRUPTED_ACK_WAIT, interrupted=True)
        for n in told:     # (a peer killed beside it never acknowledges: bounded)
            n.flush_status(INTERRUPTED_STATUS_WAIT)
    except (ConfigError, MessageError, UnreachableTargetError) as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        code = EXIT_ERROR
        error = str(exc)
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        # a parameter rclpy itself declares (use_sim_time ...) given a wrong value: as plain
        # a user mistake as one of ours
        print(f'{prog}: invalid parameter: {exc}', file=sys.stderr)
        code = EXIT_ERROR
        error = f'invalid parameter: {exc}'
    except BaseException as exc:
        error = f'{type(exc).__name__}: {exc}'
        raise
    finally:
        path = _end_record_path(nodes, argv)
        if path:
            try:
                write_end_record(path, end_record(prog, nodes, code, interrupted, error,
                                                  scheduling=realtime.in_force(applied)))
            except OSError as exc:
                print(f'{prog}: cannot write the end record {path!r}: {exc}', file=sys.stderr)
        # the DDS teardown, bounded where this is the program: it can spin for ever in
        # the DDS library (uam_control.ros.teardown); all the run's results are out by now
        with exit_after(TEARDOWN_LIMIT, code, enabled=own_process):
            for n in nodes:
                n.destroy_node()
            rclpy.try_shutdown()
        STOP.restore(saved)
        CoreBuilder.reset()
    if own_process:
        end_process(code)
    return code

