"""uam-replay: republish a recorded session with its recorded timing.

``uam-replay FILE.mcap [--rate X] [--topics T ...] [--loop] [--clock | --no-clock]
[--namespace NS | --live]``

Names: by default every topic goes out under the namespace ``/replay`` (``/joint_states``
as ``/replay/joint_states``, /clock as ``/replay/clock``), so that a replay cannot drive a
live run by accident (a recorded /effort_command on /effort_command would be a second
controller to a plant on the same domain; see docs/decisions.md, "Loop integrity").
``--namespace NS`` picks another namespace; ``--live`` publishes on the recorded names, for
deliberate use (feeding a tool that listens there). A run started by ``uam-case`` is out of
reach either way (its topics are in a DDS partition of its own); nodes started by hand on
the same domain end a lockstep run on the conflict.

Messages go out in log_time order, message i at ``start + (log_time_i - log_time_0) / rate``
on the wall clock, as the recorded CDR bytes (raw publishers: nothing is deserialized),
each topic with the type and QoS it was recorded with: reliability and durability of its
publishers when they all agreed (``offered_qos_profiles``, rosbag2's rule), else reliable
and volatile; keep_last ``--qos-depth`` (default 1000, or the recorded depth if larger).
Deadline, lifespan and liveliness are left at their defaults.

Time: a recording that has /clock (every session of the stack: the plant publishes it)
replays it like any other topic, so nodes with ``use_sim_time`` follow the recorded
simulation time. ``--clock`` also publishes /clock when the recording has none, from the
recorded log times (at most once per ``--clock-period`` s of recorded time); ``--no-clock``
publishes no /clock at all (and drops a recorded one).

A file whose recorder was killed (no summary) is replayed up to its last complete chunk,
with a note on stderr. A damaged file (a chunk, the summary or the session record fails its
checks: :class:`uam_control.mcap_io.RecordingReader`) is refused, what failed said, unless
``--accept-partial``: then every message of the chunks that pass is replayed.
``--loop`` starts over at the end until SIGINT (a replayed /clock then jumps back: nodes
with ``use_sim_time`` see time reset each round). ROS arguments may
follow ``--ros-args`` (e.g. remappings).

Exit status: 0 when everything was published (or SIGINT/SIGTERM stopped a run), 1 on an
error (unreadable file, a type that is not installed), 2 on bad arguments, 6
(``interface.EXIT_DAMAGED``) for a damaged file without ``--accept-partial``.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from dataclasses import dataclass
from typing import Any, Sequence

from uam_control import mcap_io
from uam_control.stop import StopRequest

CLOCK_TOPIC = '/clock'
#: where a replay publishes unless told otherwise (``--namespace``, ``--live``)
DEFAULT_NAMESPACE = '/replay'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='uam-replay', description=__doc__.splitlines()[0],
                                epilog='See the module uam_control.ros.replay for details.')
    p.add_argument('file', help='the .mcap recording')
    p.add_argument('--rate', type=float, default=1.0,
                   help='speed factor: recorded time deltas are divided by it (default 1)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='replay only these topics (default: all)')
    p.add_argument('--loop', action='store_true', help='start over at the end, until SIGINT')
    clk = p.add_mutually_exclusive_group()
    clk.add_argument('--clock', dest='clock', action='store_const', const='on',
                     help='publish /clock even if the recording has none (from its log times)')
    clk.add_argument('--no-clock', dest='clock', action='store_const', const='off',
                     help='publish no /clock (a recorded one is dropped)')
    p.set_defaults(clock='auto')
    p.add_argument('--clock-period', type=float, default=0.001, metavar='S',
                   help='with --clock and no recorded /clock: at most one /clock per S s of '
                        'recorded time (default 0.001)')
    p.add_argument('--delay', type=float, default=0.0, metavar='S',
                   help='wait S s before the first message (after --wait-for-subscribers)')
    p.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                   help='wait up to S s until every replayed topic has --min-subscribers; '
                        'add --delay 1: a subscriber may not have matched us yet when we '
                        'see it, and what it misses meanwhile comes late (DDS repair)')
    p.add_argument('--min-subscribers', type=int, default=1, metavar='N',
                   help='with --wait-for-subscribers: how many subscribers (default 1)')
    p.add_argument('--qos-depth', type=int, default=1000, metavar='N',
                   help='keep_last depth of the publishers (default 1000)')
    p.add_argument('--quiet', action='store_true', help='no progress lines on stderr')
    p.add_argument('--accept-partial', action='store_true',
                   help='replay a damaged recording: the messages of the chunks that pass '
                        'their checks (without it such a file is refused, exit 6)')
    names = p.add_mutually_exclusive_group()
    names.add_argument('--namespace', default=DEFAULT_NAMESPACE, metavar='NS',
                       help=f'publish every topic under NS (default {DEFAULT_NAMESPACE}: a replay '
                            'never drives a live run by accident)')
    names.add_argument('--live', action='store_true',
                       help='publish on the recorded topic names (deliberate use: a node of a '
                            'run on this domain would take these messages as its inputs)')
    return p


def out_name(topic: str, args) -> str:
    """The name ``topic`` is replayed on: itself with ``--live``, else under the namespace."""
    if args.live:
        return topic
    return args.namespace.rstrip('/') + topic


@dataclass
class _Out:
    topic: str
    type: str
    pub: Any
    count: int = 0


def replay_qos(profiles: Sequence[dict], depth: int):
    """The QoS to publish a recorded topic with (rosbag2's adapt_offer_to_recorded_offers,
    for reliability and durability)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
    rel = {str(p.get('reliability')).lower() for p in profiles}
    dur = {str(p.get('durability')).lower() for p in profiles}
    # rosbag2 < 9 wrote rmw's enum values: reliability 1 reliable, 2 best effort;
    # durability 1 transient_local, 2 volatile
    if len(rel) == 1 and len(dur) == 1:
        r, d = rel.pop(), dur.pop()
        if r in ('best_effort', '2'):
            reliability = ReliabilityPolicy.BEST_EFFORT
        if d in ('transient_local', '1'):
            durability = DurabilityPolicy.TRANSIENT_LOCAL
    recorded = max((int(p.get('depth') or 0) for p in profiles), default=0)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(depth, recorded),
                      reliability=reliability, durability=durability)


def msg_class(type_name: str):
    pkg, name = mcap_io.split_type(type_name)
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def clock_cdr(ns: int) -> bytes:
    """A serialized rosgraph_msgs/Clock (little-endian CDR)."""
    import struct
    return b'\x00\x01\x00\x00' + struct.pack('<iI', ns // 1_000_000_000, ns % 1_000_000_000)


def _sleep_until(deadline: float, stop: StopRequest) -> None:
    while stop.signal is None:
        d = deadline - time.monotonic()
        if d <= 0:
            return
        time.sleep(min(d, 0.1))


def replay(node, args, info: mcap_io.RecordingInfo, stop: StopRequest) -> dict[str, int]:
    """Publish the recording once or in a loop; returns topic -> messages published."""
    from rclpy.duration import Duration

    topics = info.topics
    chosen = [t for t in topics if args.topics is None or t in args.topics]
    if args.clock == 'off':
        chosen = [t for t in chosen if t != CLOCK_TOPIC]
    missing = sorted(set(args.topics or ()) - set(topics))
    if missing:
        print(f'uam-replay: not in the recording (ignored): {", ".join(missing)}', file=sys.stderr)
    profiles = {c.topic: mcap_io.parse_qos_profiles(c.metadata.get('offered_qos_profiles'))
                for c in info.channels.values()}
    outs: dict[str, _Out] = {}
    for t in chosen:
        typ = topics[t]
        qos = replay_qos(profiles.get(t, []), args.qos_depth)
        outs[t] = _Out(t, typ, node.create_publisher(msg_class(typ), out_name(t, args), qos))
    synth_clock = None
    if args.clock == 'on' and CLOCK_TOPIC not in topics:
        synth_clock = node.create_publisher(msg_class(CLOCK_TYPE), out_name(CLOCK_TOPIC, args),
                                            replay_qos([], args.qos_depth))
    all_pubs = [o.pub for o in outs.values()] + ([synth_clock] if synth_clock else [])

    if args.wait_for_subscribers > 0:
        deadline = time.monotonic() + args.wait_for_subscribers
        while stop.signal is None and time.monotonic() < deadline:
            if all(p.get_subscription_count() >= args.min_subscribers for p in all_pubs):
                break
            time.sleep(0.02)
        lacking = [p.topic_name for p in all_pubs
                   if p.get_subscription_count() < args.min_subscribers]
        if lacking:
            print(f'uam-replay: fewer than {args.min_subscribers} subscriber(s) after '
                  f'{args.wait_for_subscribers} s on: {", ".join(lacking)} (publishing anyway)',
                  file=sys.stderr)
    if args.delay > 0:
        _sleep_until(time.monotonic() + args.delay, stop)

    clock_count = 0
    rounds = 0
    clock_period_ns = int(args.clock_period * 1e9)
    while stop.signal is None:
        reader = mcap_io.RecordingReader(info.path)
        start = None
        last_clock = None
        for m in mcap_io.time_ordered(reader.messages(set(outs))):
            if stop.signal is not None:
                break
            if start is None:
                start = (time.monotonic(), m.log_time)
            due = start[0] + (m.log_time - start[1]) / 1e9 / args.rate
            if due > time.monotonic():
                _sleep_until(due, stop)
                if stop.signal is not None:
                    break
            if synth_clock is not None and (last_clock is None
                                            or m.log_time - last_clock >= clock_period_ns):
                synth_clock.publish(clock_cdr(m.log_time))
                last_clock = m.log_time
                clock_count += 1
            out = outs[m.topic]
            out.pub.publish(m.data)
            out.count += 1
        rounds += 1
        if not args.loop:
            break
        if not args.quiet:
            print(f'uam-replay: round {rounds} done, starting over', file=sys.stderr)
    # Reliable subscribers get everything before the publishers go away.
    for p in all_pubs:
        p.wait_for_all_acked(Duration(seconds=5.0))
    counts = {o.topic: o.count for o in outs.values()}
    if synth_clock is not None:
        counts[CLOCK_TOPIC] = clock_count
    return counts


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else [sys.argv[0], *argv])
    from rclpy.utilities import remove_ros_args
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    if not args.rate > 0:
        print('uam-replay: --rate must be > 0', file=sys.stderr)
        return 2
    if args.qos_depth < 1:
        print('uam-replay: --qos-depth must be >= 1', file=sys.stderr)
        return 2
    if not args.live:
        from rclpy.validate_namespace import validate_namespace
        from rclpy.exceptions import InvalidNamespaceException
        try:
            validate_namespace(args.namespace)
        except InvalidNamespaceException as exc:
            print(f'uam-replay: --namespace {args.namespace!r}: {exc}', file=sys.stderr)
            return 2
        if args.namespace.rstrip('/') == '':
            print("uam-replay: --namespace '/': that is --live (say so)", file=sys.stderr)
            return 2
    try:
        info = mcap_io.scan(args.file)
    except (OSError, mcap_io.McapError) as exc:
        print(f'uam-replay: cannot read {args.file}: {exc}', file=sys.stderr)
        return 1
    if info.header_profile == '' and not info.channels:
        print(f'uam-replay: {args.file}: not an MCAP recording ({info.error})', file=sys.stderr)
        return 1
    total = sum(info.message_counts.values())
    if info.damaged:
        from uam_control.ros.interface import EXIT_DAMAGED
        print(f'uam-replay: {args.file} is damaged:' + ''.join(
            f'\n  {d}' for d in info.damage), file=sys.stderr)
        if not args.accept_partial:
            print(f'uam-replay: not replayed (--accept-partial replays the {total} messages '
                  f'of the chunks that pass)', file=sys.stderr)
            return EXIT_DAMAGED
        print(f'uam-replay: replaying the {total} messages of the chunks that pass '
              f'(--accept-partial)', file=sys.stderr)
    elif not info.complete:
        print(f'uam-replay: {args.file} was cut short (no summary: its recorder did not '
              f'finish; reading stopped at byte {info.truncated_at}: {info.error}); replaying '
              f'the {total} messages before that', file=sys.stderr)
    elif info.cut_short:
        print(f'uam-replay: {args.file} is marked cut_short (a recovered recording); '
              f'replaying its {total} messages', file=sys.stderr)

    if not args.quiet:
        print('uam-replay: publishing on the recorded names (--live)' if args.live else
              f'uam-replay: publishing under {args.namespace.rstrip("/")}/ (--live: on the '
              'recorded names)', file=sys.stderr)
    stop = StopRequest()
    saved = stop.install()   # restored at the end (main() called from a Python program)
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    t0 = time.monotonic()
    try:
        node = Node('uam_replay')
        counts = replay(node, args, info, stop)
    except (ImportError, AttributeError, ValueError) as exc:
        print(f'uam-replay: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore(saved)
    if not args.quiet:
        how = f' (stopped by {stop.signal})' if stop.signal else ''
        print(f'uam-replay: published {sum(counts.values())} messages on {len(counts)} topics '
              f'in {time.monotonic() - t0:.2f} s{how}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
