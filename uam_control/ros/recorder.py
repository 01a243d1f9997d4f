"""Recorder node: every topic of a session into one MCAP file.

``ros2 run uam_impedance recorder --ros-args -p output:=FILE.mcap [-p topics:=[...]]``;
``uam-case`` starts one per session. The file has the layout rosbag2 and Foxglove read
(:mod:`uam_control.mcap_io`): ``ros2 bag info FILE.mcap``, rosbags, the mcap readers and
``uam-replay`` all open it.

What is recorded
----------------
* With no ``topics`` given: every topic the graph shows with at least one publisher
  (re-checked every ``discovery_period`` s; hidden ``/_...`` topics only with
  ``include_hidden``), and, subscribed at start-up before any publisher exists, the
  stack's own topics (``stack_topics``: /clock, /joint_states, ... with their types), so a
  session loses nothing while discovery catches up.
* ``topics``: a list of ``/name`` (subscribed once discovered, with the type it has) or
  ``/name:pkg/msg/Type`` (subscribed at once; quote such entries for YAML:
  ``-p "topics:=['/a','/b:std_msgs/msg/String']"``). Giving ``topics`` turns ``all_topics``
  and ``stack_topics`` off unless they are set true explicitly.
* ``exclude``: regular expressions (``re.fullmatch``) of topic names never recorded.

* ``bundle`` (``uam-case`` sets it for a composed run): the stack's per-tick topics, and
  the ``bundle_topics`` given, come in the composed process's tick bundle
  (:mod:`uam_control.ros.bundle`, one DDS message a tick on ``/_uam/bundle``) instead of a
  subscription each; every message in it goes to its own topic's channel, as if it had
  come by itself. Those topics are subscribed directly only if no process publishes a
  bundle when they are discovered (a run that is not composed); a topic subscribed
  directly keeps what came that way, and its copy in a bundle is dropped (counted).

Subscriptions are raw (the CDR bytes, never deserialized). QoS requested as rosbag2 does:
reliable if every publisher offers it (else best effort), transient_local if every
publisher offers it (else volatile), keep_last ``queue_depth`` (5000: five seconds at
1 kHz of slack, as the publishers keep). A topic subscribed before its publishers were known (typed entries) is
re-subscribed if they turn out best effort, or all transient_local while nothing was
received yet (so a latched message is still had). The channel of a topic is written at
its first message, with the offered QoS of its publishers then (``offered_qos_profiles``)
and the RIHS01 type hash.

Discovery: nothing published before DDS has matched a publisher with the recorder reaches
it, whatever the recorder subscribed to in advance; a node that must not start before the
recording waits with :func:`missing_recorder`.

Timing: log_time is the reception time: the DDS ``received_timestamp`` (system clock,
ns since the epoch); with ``use_sim_time:=true`` it is simulation time, the last /clock
the recorder took before that message (what rosbag2 does; 0 before the first /clock).
publish_time is the publisher's ``source_timestamp`` (system clock) in both cases;
sequence is its publication sequence number (low 32 bits). Messages taken together are
written in reception order. A message from a bundle has the bundle's reception time (in
sim time: the last /clock before it, in the bundle or not), and the publication time and
number the composed process gave it: when its node published it, in-process, which is when
the peers of that process had it (the bundle's own DDS write comes at the end of the tick).

How it runs: no executor. The node waits on an rcl wait set of its subscriptions and, on
each wake-up, takes every ready message of every subscription (``take_message``, bytes
and MessageInfo): the cheapest path from DDS to Python in rclpy, and the only one that
gives MessageInfo with raw messages here (rclpy 7.1.6's EventsExecutor fails on
callbacks that take a MessageInfo; the SingleThreadedExecutor pays a wait-set rebuild per
message). The same thread writes the file; a chunk is written and flushed to the OS every
``flush_period`` s (0.5) or when it reaches ``chunk_size`` bytes, so a SIGKILL loses at
most that tail (the file then has no summary: ``uam_control.mcap_io.recover`` completes
it). Parameters are read once at start; the node answers no parameter services.

SIGINT, SIGTERM and SIGHUP end the recording cleanly: the last chunk, a ``uam_recording``
metadata record (``cut_short``, end reason, counts, ``run_status``: the last /run_status
``done`` or ``failed ...`` seen, or null), the ``rosbag2`` metadata, statistics, summary
and footer. ``cut_short`` is false unless the recorder failed or, with ``expect_done``
(``uam-case`` sets it), the session ended without the plant's ``done`` on /run_status
(a run interrupted or failed before the end of its case). Exit 0 then; 1 when it could
not start (bad parameter, output exists without ``overwrite``) or failed while recording
(the file is still finished, with ``cut_short: true``).

Parameters
----------
output (string): the .mcap file; default ``session_<UTC time>.mcap`` in the working dir.
overwrite (bool, false): replace an existing output file.
topics (string[]), all_topics (bool), stack_topics (bool), exclude (string[]),
include_hidden (bool, false): what to record (above).
session_metadata (string): a JSON object (case, controller, the full parameter set, seed,
package version, git commit ...), written as the ``uam_session`` metadata record, to which
the recorder adds ``package_version`` and ``git_commit`` when absent and its own
``recorder_*`` and ``time_source`` keys. Pass it quoted for YAML, as
:func:`recorder_arguments` does.
queue_depth (int, 5000), discovery_period (s, 0.5), flush_period (s, 0.5),
chunk_size (bytes, 1048576), compression (zstd | lz4 | none, zstd).
expect_done (bool, false): a session without ``done`` on /run_status is cut short.
relay (string, '' = off): a namespace such as ``/watch``: every recorded topic is also
published, as received, on ``<relay><topic>`` (``/watch/joint_states``) whenever a reader
has matched that copy (looked at every ``discovery_period`` s, and while it has none, on its
topic's messages every 10 ms; latched topics always, so a late watcher still gets them). Watchers (``ros2 topic echo``, ``ros2 topic hz``, Foxglove, a
second recorder) read the copy: they never match the loop's own writers, whose cost per
matched reader falls on the loop's tick, and the copy adds no delivery to the loop (the
recorder's process pays it, below the loop in priority). Under ``uam-case`` the copies are
outside the run's partition (its profile names only the stack's topics), so a plain
``ros2 topic echo /watch/joint_states`` on the run's domain reads them. The copies are best
effort, keep_last 10 (latched: reliable, transient_local, 1), and never recorded.
bundle (bool, false), bundle_topics (string[], none): record from the tick bundle (above);
the end record and the ``uam_recording`` metadata then count the bundles, those that could
not be read (each still gives its messages up to the damage) and the copies dropped.
end_record (string, default none): a JSON file (uam_control.ros.interface.write_end_record)
with ``state: recording`` once it records, then ``state: ended``, the end reason and counts;
both with ``scheduling``, what is in force (uam_control.realtime.in_force).
rt_priority (int, 0 = off), rt_cpus (string, ''), rt_lock_memory (bool, true): real-time scheduling
(uam_control.realtime): SCHED_FIFO at rt_priority - 4, below every loop process of a run at
rt_priority (uam-case gives the run's), memory locked, pinned to rt_cpus; applied before
the loop, to every thread.
"""
from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from uam_control import mcap_io, realtime
from uam_control.stop import StopRequest

from uam_control.ros import bundle as tick_bundle
from uam_control.ros.interface import (EXIT_ERROR, EXIT_OK, STREAM_TOPIC_NAMES, TOPICS,  # noqa: F401
                                       end_process, stack_topics, write_end_record)
from uam_control.ros.teardown import TEARDOWN_LIMIT, exit_after

CLOCK_TOPIC = TOPICS['clock']
#: how often a watchers' copy that has no reader looks for one, on its topic's messages
RELAY_CHECK_NS = 10_000_000
RUN_STATUS_TOPIC = TOPICS['run_status']
#: the stack's topics and their types (``stack_topics``, parsed)
STACK_TYPES = dict(e.partition(':')[::2] for e in stack_topics())
BATCH_WAIT = 0.005  # s
_MAX_TAKE = 100_000  # per subscription per wake-up: a bound, never reached in practice


def _yaml_quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def recorder_arguments(output: str | os.PathLike, *, session: Mapping[str, Any] | None = None,
                       topics: Sequence[str] | None = None, use_sim_time: bool | None = None,
                       **params: Any) -> list[str]:
    """The ``--ros-args ...`` of a recorder (append to the executable or ``python -m``).

    Quotes ``session_metadata`` so that rcl keeps the JSON a string (unquoted, ``-p
    key:={...}`` would be parsed as a YAML mapping and refused).
    """
    args = ['--ros-args', '-p', f'output:={os.fspath(output)}']
    if session is not None:
        args += ['-p', 'session_metadata:=' + _yaml_quote(json.dumps(session, default=str))]
    if topics:
        args += ['-p', 'topics:=[' + ','.join(_yaml_quote(t) for t in topics) + ']']
    if use_sim_time is not None:
        args += ['-p', f'use_sim_time:={str(bool(use_sim_time)).lower()}']
    for k, v in params.items():
        if isinstance(v, bool):
            v = str(v).lower()
        elif isinstance(v, str):
            v = _yaml_quote(v)
        elif isinstance(v, (list, tuple)):
            v = '[' + ','.join(_yaml_quote(str(x)) for x in v) + ']'
        args += ['-p', f'{k}:={v}']
    return args


def missing_recorder(node, publishers, recorder: str = 'recorder') -> list[str]:
    """Topics of ``publishers`` (rclpy Publishers of ``node``) that the node named
    ``recorder`` does not subscribe to yet, with their type; [] when it records them all.

    A recorder only gets what is published after DDS has matched it with the publisher, and
    discovery between two processes takes from a few hundred ms to seconds here (a lockstep
    run lost its first 680 ticks, a real-time run its first 2.2 s, to a recorder started
    3 s earlier). A node that must not start before the recording waits until this is
    empty (with a timeout), then a little more::

        while missing_recorder(self, pubs):
            time.sleep(0.01)
        time.sleep(0.5)

    The extra wait: the publisher's side of the match (what this sees) can come before the
    recorder's side; what the recorder drops meanwhile is repaired by the reliable protocol
    at the next heartbeat (seconds later) only if it is still in the publisher's history
    (keep_last depth).
    """
    missing = []
    for pub in publishers:
        cls = pub.msg_type
        want = f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'
        if pub.get_subscription_count() == 0 or not any(
                i.node_name == recorder and i.topic_type == want
                for i in node.get_subscriptions_info_by_topic(pub.topic_name)):
            missing.append(pub.topic_name)
    return missing


def git_commit(path: str | os.PathLike | None = None) -> str | None:
    """``<sha>`` (``+dirty`` when modified) of the git checkout holding ``path``, or None.

    ``path`` defaults to this package: a source tree or a colcon --symlink-install has
    one, a pip install has none.
    """
    me = Path(__file__).resolve()
    where = Path(path) if path else me.parents[2]
    try:
        r = subprocess.run(['git', '-C', str(where), 'rev-parse', '--show-toplevel', 'HEAD'],
                           capture_output=True, text=True, timeout=5)
        if r.returncode != 0:
            return None
        top, sha = r.stdout.split()[:2]
        if path is None and Path(top, 'uam_control', 'ros', 'recorder.py').resolve() != me:
            return None  # e.g. a pip install inside a venv that sits in some checkout
        d = subprocess.run(['git', '-C', top, 'status', '--porcelain', '--untracked-files=no'],
                           capture_output=True, text=True, timeout=5)
        return sha + ('+dirty' if d.stdout.strip() else '')
    except (OSError, ValueError, subprocess.SubprocessError):
        return None


def string_data(cdr: bytes) -> str | None:
    """The text of a serialized std_msgs/String, or None if it is not one."""
    if len(cdr) < 8:
        return None
    endian = '<' if cdr[1] & 1 else '>'
    (n,) = struct.unpack_from(endian + 'I', cdr, 4)
    if n < 1 or 8 + n > len(cdr):
        return None
    return cdr[8:8 + n - 1].decode('utf-8', errors='replace')


def clock_ns(cdr: bytes) -> int | None:
    """The time in a serialized rosgraph_msgs/Clock (ns), or None if it is not one."""
    if len(cdr) < 12:
        return None
    endian = '<' if cdr[1] & 1 else '>'
    sec, nsec = struct.unpack_from(endian + 'iI', cdr, 4)
    return sec * 1_000_000_000 + nsec


# ----------------------------------------------------------------------------- node

@dataclass
class _Topic:
    name: str
    type: str
    sub: Any                     # rclpy Subscription
    reliable: bool
    transient_local: bool
    typed: bool                  # subscribed from a typed entry, before discovery
    channel_id: int | None = None
    received: int = 0
    publishers: int = -1         # publisher count at the last QoS check
    relay: Any = None            # rclpy Publisher of <relay><name> (the watchers' copy)
    relay_live: bool = False     # it has a matched reader (checked every discovery_period)
    relay_next_check: int = 0    # monotonic ns: while not live, when to look for a reader
    relayed: int = 0
    bundle: bool = False         # the tick bundle itself (its messages are unpacked)


class Recorder:
    """The recorder node and its file; see the module docstring."""

    def __init__(self, node, stop: StopRequest):
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.parameter import Parameter

        self._rclpy = rclpy_implementation
        self.node = node
        self.stop = stop
        self.log = node.get_logger()
        p = self._declare
        self.output = Path(p('output', '') or time.strftime('session_%Y%m%d_%H%M%S.mcap',
                                                              time.gmtime()))
        overwrite = p('overwrite', False)
        self.explicit = list(p('topics', Parameter.Type.STRING_ARRAY) or [])
        all_topics = p('all_topics', Parameter.Type.BOOL)
        stack = p('stack_topics', Parameter.Type.BOOL)
        self.all_topics = (not self.explicit) if all_topics is None else bool(all_topics)
        self.stack = (not self.explicit) if stack is None else bool(stack)
        try:
            self.exclude = [re.compile(x)
                            for x in (p('exclude', Parameter.Type.STRING_ARRAY) or [])]
        except re.error as exc:
            raise ValueError(f'exclude: not a regular expression: {exc}') from None
        self.include_hidden = p('include_hidden', False)
        self.depth = int(p('queue_depth', 5000))
        self.discovery_period = float(p('discovery_period', 0.5))
        self.flush_period = float(p('flush_period', 0.5))
        chunk_size = int(p('chunk_size', 1 << 20))
        compression = p('compression', 'zstd')
        self.expect_done = bool(p('expect_done', False))
        self.end_record = str(p('end_record', '') or '')
        self.relay = relay_namespace(p('relay', '') or '')
        self.bundle = bool(p('bundle', False))
        extra = [t if t.startswith('/') else '/' + t
                 for t in (p('bundle_topics', Parameter.Type.STRING_ARRAY) or [])]
        #: the topics taken from the tick bundle, not subscribed to (bundle mode)
        self.bundled = (STREAM_TOPIC_NAMES | set(extra)) if self.bundle else frozenset()
        #: topic -> _Topic of what came in bundles (sub None), and the bundles' counts
        self.from_bundle: dict[str, _Topic] = {}
        self.bundles = 0
        self.bundle_errors = 0
        self.bundle_duplicates = 0
        # real-time scheduling (uam_control.realtime): the run's rt_priority, less the
        # recorder's place below every loop process; applied by apply_scheduling()
        rt = {name: self._declare(name, default, dynamic=True)
              for name, (default, _) in realtime.RT_PARAMETERS.items()}
        self.rt_priority = realtime.check_priority(rt['rt_priority'])
        self.rt_cpus = realtime.parse_cpus(rt['rt_cpus'])
        self.rt_lock_memory = realtime.check_bool(rt['rt_lock_memory'], 'rt_lock_memory')
        self.scheduling: realtime.Applied | None = None
        self.run_status: str | None = None   # the last 'done' / 'failed ...' seen
        meta_text = p('session_metadata', '{}') or '{}'
        self.sim_time = bool(node.get_parameter('use_sim_time').value)
        try:
            session = json.loads(meta_text)
        except ValueError as exc:
            raise ValueError(f'session_metadata is not JSON ({exc}): {meta_text[:200]!r}') from None
        if not isinstance(session, dict):
            raise ValueError('session_metadata must be a JSON object, got '
                             f'{type(session).__name__}')
        if self.depth < 1 or self.discovery_period <= 0 or self.flush_period <= 0 or chunk_size < 1:
            raise ValueError('queue_depth, discovery_period, flush_period and chunk_size '
                             'must be > 0')
        if compression not in mcap_io.COMPRESSIONS:
            raise ValueError(f'compression {compression!r}: one of {sorted(mcap_io.COMPRESSIONS)}')
        if self.output.exists() and not overwrite:
            raise ValueError(f'output {self.output} exists (set overwrite:=true to replace it)')

        session.setdefault('package_version', mcap_io.package_version())
        if 'git_commit' not in session:
            session['git_commit'] = git_commit()
        session.update({
            'recorder_version': mcap_io.package_version(),
            'recorder_start_time_ns': time.time_ns(),
            'recorder_node': node.get_fully_qualified_name(),
            'time_source': 'sim' if self.sim_time else 'system',
            'recorder_bundle': self.bundle,
        })
        self.topics: dict[str, _Topic] = {}
        self.warned: set[str] = set()
        self.sim_ns = 0
        self.unrecordable = 0
        self._waitset = None
        self._dirty_since_flush = False
        self.started = time.monotonic()

        wanted = []
        if self.stack:
            wanted += stack_topics()
        wanted += self.explicit
        self.untyped = set()
        for entry in wanted:
            name, _, typ = entry.partition(':')
            if not name.startswith('/'):
                name = '/' + name
            if self._excluded(name):
                continue
            if name in self.bundled:
                # from the tick bundle; subscribed by discovery, as found, only if it has
                # publishers and no process publishes a bundle (a run not composed)
                self.untyped.add(name)
                continue
            if typ:
                if name not in self.topics:
                    self._subscribe(name, typ, reliable=True, transient_local=False, typed=True)
            else:
                self.untyped.add(name)
        if self.bundle:
            self._subscribe(tick_bundle.BUNDLE_TOPIC, tick_bundle.BUNDLE_TYPE, reliable=True,
                            transient_local=False, typed=True)
            self.topics[tick_bundle.BUNDLE_TOPIC].bundle = True
            # the stack's bundled topics at once, with their watchers' copies: a watcher
            # that listens before the run has matched them by its first tick
            for name in sorted(self.bundled & set(STACK_TYPES)):
                self._bundled_topic(name)
        # The file last: nothing above leaves a half-made file behind when it fails.
        self.output.parent.mkdir(parents=True, exist_ok=True)
        self.writer = mcap_io.SessionWriter(self.output, session=session,
                                            compression=compression, chunk_size=chunk_size)
        self.discover()

    def _declare(self, name, default, dynamic: bool = False):
        """Declare a parameter; a Parameter.Type default declares it without a value (None
        when not given); ``dynamic``: of any type (the value is checked by its user, which
        names a wrong one)."""
        from rcl_interfaces.msg import ParameterDescriptor
        from rclpy.exceptions import ParameterUninitializedException
        self.node.declare_parameter(name, default,
                                    ParameterDescriptor(dynamic_typing=dynamic))
        try:
            return self.node.get_parameter(name).value
        except ParameterUninitializedException:
            return None

    def _excluded(self, name: str) -> bool:
        return any(rx.fullmatch(name) for rx in self.exclude)

    # -- subscriptions --------------------------------------------------------

    def _msg_class(self, type_name: str):
        import importlib
        pkg, name = mcap_io.split_type(type_name)
        return getattr(importlib.import_module(f'{pkg}.msg'), name)

    def _subscribe(self, name: str, type_name: str, *, reliable: bool, transient_local: bool,
                   typed: bool) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        type_name = mcap_io.full_type(type_name)
        try:
            cls = self._msg_class(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            if name not in self.warned:
                self.warned.add(name)
                self.log.warning(f'not recording {name}: type {type_name} is not importable '
                                 f'({exc})')
            return
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                        else DurabilityPolicy.VOLATILE))
        old = self.topics.get(name)
        if old is not None:
            self._take_from([old])   # nothing the old reader holds is lost
        sub = self.node.create_subscription(cls, name, lambda _m: None, qos, raw=True)
        if old is not None:
            self.node.destroy_subscription(old.sub)
            old.sub, old.reliable, old.transient_local = sub, reliable, transient_local
            self.log.info(f'resubscribed {name} ({"reliable" if reliable else "best effort"}, '
                          f'{"transient_local" if transient_local else "volatile"})')
        else:
            self.topics[name] = _Topic(name, type_name, sub, reliable, transient_local, typed)
            self.log.debug(f'subscribed {name} [{type_name}]')
        self._waitset = None

    def _offers(self, name: str):
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
        infos = self.node.get_publishers_info_by_topic(name)
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        types = sorted({i.topic_type for i in infos})
        return types, reliable, latched

    def discover(self) -> None:
        """Subscribe to new topics; adapt typed ones to the publishers that appeared; relay
        to those of the watchers' copies that have a reader now."""
        for t in (*self.topics.values(), *self.from_bundle.values()):
            if t.relay is not None:
                t.relay_live = t.relay.get_subscription_count() > 0
        for name, types in self.node.get_topic_names_and_types():
            if self.relay and name.startswith(self.relay + '/'):
                continue   # the recorder's own copies
            t = self.topics.get(name)
            if t is not None:
                count = self.node.count_publishers(name)
                if count != t.publishers:
                    t.publishers = count
                    if count:
                        self._adapt(t)
                continue
            if not (self.all_topics or name in self.untyped) or self._excluded(name):
                continue
            if name in self.bundled and self.node.count_publishers(tick_bundle.BUNDLE_TOPIC):
                continue  # it comes in the tick bundle
            if '/_' in name and not self.include_hidden:
                continue  # a hidden topic (a name part that starts with '_')
            if self.node.count_publishers(name) == 0:
                continue  # rosbag2 too records no topic that nobody publishes
            types, reliable, latched = self._offers(name)
            if not types:
                continue
            if len(types) > 1 and name not in self.warned:
                self.warned.add(name)
                self.log.warning(f'{name} has several types {types}: recording {types[0]}')
            self._subscribe(name, types[0], reliable=reliable, transient_local=latched,
                            typed=False)
            made = self.from_bundle.get(name)
            if made is not None and not made.received and name in self.topics:
                # made in advance for the bundle, which no process publishes: the direct
                # subscription has the topic (and its watchers' copy)
                del self.from_bundle[name]
                self.topics[name].relay = made.relay

    def _adapt(self, t: _Topic) -> None:
        """Re-subscribe a topic subscribed before its publishers were known, when they
        turn out to need it: another type (nothing would match), best effort (a reliable
        reader gets nothing from them), or all transient_local while nothing was received
        (the latched message was sent before we matched)."""
        types, reliable, latched = self._offers(t.name)
        if types and t.type not in types:
            self._take_from([t])
            if t.received == 0:
                self.log.warning(f'{t.name} is published as {types[0]}, not {t.type}: '
                                 f'recording {types[0]}')
                self.node.destroy_subscription(t.sub)
                del self.topics[t.name]
                self._waitset = None
                self._subscribe(t.name, types[0], reliable=reliable, transient_local=latched,
                                typed=t.typed)
        elif t.reliable and not reliable:
            self._subscribe(t.name, t.type, reliable=False, transient_local=t.transient_local,
                            typed=t.typed)
        elif latched and not t.transient_local:
            self._take_from([t])
            if t.received == 0:
                self._subscribe(t.name, t.type, reliable=t.reliable, transient_local=True,
                                typed=t.typed)

    # -- taking and writing ---------------------------------------------------

    def _take_from(self, topics) -> None:
        batch = self._drain(topics, [])
        if batch:
            self._write(batch)

    def _ensure_waitset(self):
        if self._waitset is None:
            subs = list(self.topics.values())
            self._wait_topics = subs
            self._waitset = self._rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0,
                                                self.node.context.handle)
        return self._waitset

    def _drain(self, topics, batch) -> list:
        for t in topics:
            sub = t.sub
            with sub.handle:
                take = sub.handle.take_message
                cls = sub.msg_type
                for _ in range(_MAX_TAKE):
                    r = take(cls, True)
                    if r is None:
                        break
                    batch.append((t, r[0], r[1]))
        return batch

    def poll(self, timeout: float) -> int:
        """Wait up to ``timeout`` s for messages, take and write all that are ready."""
        if not self.topics:
            time.sleep(timeout)
            return 0
        ws = self._ensure_waitset()
        topics = self._wait_topics
        ws.clear_entities()
        for t in topics:
            ws.add_subscription(t.sub.handle)
        ws.wait(int(timeout * 1e9))
        ready = set(ws.get_ready_entities('subscription'))
        if not ready:
            return 0
        batch = self._drain([t for t in topics if t.sub.handle.pointer in ready], [])
        if batch:
            self._write(batch)
        return len(batch)

    def _write(self, batch) -> None:
        def received(item):
            return item[2].get('received_timestamp') or 0
        batch.sort(key=received)
        now = time.time_ns()
        for t, data, info in batch:
            if t.bundle:
                self._write_bundle(data, info.get('received_timestamp') or now)
                continue
            if t.name == RUN_STATUS_TOPIC:
                text = string_data(data)
                if text is not None and (text == 'done' or text.startswith('failed')):
                    if self.run_status != 'done':   # a failure after done does not undo it
                        self.run_status = text
            if self.sim_time:
                if t.name == CLOCK_TOPIC:
                    ns = clock_ns(data)
                    if ns is not None:
                        self.sim_ns = ns
                log_time = self.sim_ns
            else:
                log_time = info.get('received_timestamp') or now
            self._record(t, log_time, data, info.get('source_timestamp') or log_time,
                         info.get('publication_sequence_number') or 0)
        self._dirty_since_flush = True

    def _record(self, t: _Topic, log_time: int, data: bytes, publish_time: int,
                sequence: int) -> None:
        """One message of ``t`` into the file (its channel made at the first), and to the
        watchers' copy."""
        if t.channel_id is None:
            t.channel_id = self._register(t)
            if t.channel_id is None:
                self.unrecordable += 1
                return
            if self.relay and t.relay is None:
                self._relay_publisher(t)
        self.writer.write(t.channel_id, log_time, data, publish_time, sequence)
        t.received += 1
        if not t.relay_live and t.relay is not None:
            # a watcher matched since the last discovery: relayed from its next message,
            # within RELAY_CHECK_NS, not discovery_period (a short run is over by then)
            now = time.monotonic_ns()
            if now >= t.relay_next_check:
                t.relay_next_check = now + RELAY_CHECK_NS
                t.relay_live = t.relay.get_subscription_count() > 0
        if t.relay_live:
            try:
                t.relay.publish(data)
                t.relayed += 1
            except Exception as exc:  # noqa: BLE001 - a watcher never costs the recording
                t.relay_live = False
                t.relay = None
                self.log.warning(f'{self.relay}{t.name}: relay stopped: {exc}')

    def _write_bundle(self, cdr: bytes, received: int) -> None:
        """The messages of a tick bundle (uam_control.ros.bundle), each to its topic's
        channel: publish_time and sequence as the composed process took them, log_time the
        bundle's reception (or, in sim time, the last /clock before the message). A topic
        also subscribed directly keeps what came that way (the bundle's copy is dropped)."""
        self.bundles += 1
        try:
            for name, seq, t_ns, data in tick_bundle.unpack(cdr):
                if name in self.topics:
                    self.bundle_duplicates += 1
                    continue
                t = self.from_bundle.get(name)
                if t is None:
                    t = self._bundled_topic(name)
                    if t is None:
                        self.unrecordable += 1
                        continue
                if self.sim_time:
                    if name == CLOCK_TOPIC:
                        ns = clock_ns(data)
                        if ns is not None:
                            self.sim_ns = ns
                    log_time = self.sim_ns
                else:
                    log_time = received
                self._record(t, log_time, data, t_ns, seq)
        except tick_bundle.BundleError as exc:
            self.bundle_errors += 1
            if self.bundle_errors == 1:
                self.log.warning(f'{tick_bundle.BUNDLE_TOPIC}: a bundle that cannot be read '
                                 f'({exc}); further ones are counted')

    def _bundled_topic(self, name: str) -> _Topic | None:
        """The record of a topic first seen in a bundle: its type from the stack's table,
        else from the graph; None (with a warning) if it has none or is excluded."""
        if self._excluded(name):
            return None
        typ = STACK_TYPES.get(name, '')
        if not typ:
            types, _, _ = self._offers(name)
            typ = types[0] if types else ''
        if not typ:
            if name not in self.warned:
                self.warned.add(name)
                self.log.warning(f'not recording {name} from the bundle: its type is unknown')
            return None
        t = self.from_bundle[name] = _Topic(name, mcap_io.full_type(typ), None, True, False,
                                            False)
        if self.relay:
            self._relay_publisher(t)
        return t

    def _relay_publisher(self, t: _Topic) -> None:
        """The watchers' copy of ``t``: a publisher of ``<relay><name>`` in the default
        partition (the run's profile names only the stack's topics), best effort (a slow
        watcher holds nothing back), keep_last 10; latched topics (/plan) transient_local and
        reliable, depth 1, so a watcher that comes late still gets them."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if t.transient_local else 10,
                         reliability=(ReliabilityPolicy.RELIABLE if t.transient_local
                                      else ReliabilityPolicy.BEST_EFFORT),
                         durability=(DurabilityPolicy.TRANSIENT_LOCAL if t.transient_local
                                     else DurabilityPolicy.VOLATILE))
        try:
            cls = t.sub.msg_type if t.sub is not None else self._msg_class(t.type)
            t.relay = self.node.create_publisher(cls, self.relay + t.name, qos)
        except Exception as exc:  # noqa: BLE001
            self.log.warning(f'{self.relay}{t.name}: no relay ({exc})')
            return
        t.relay_live = t.transient_local or t.relay.get_subscription_count() > 0

    def _register(self, t: _Topic) -> int | None:
        infos = self.node.get_publishers_info_by_topic(t.name)
        profiles = [qos_dict(i.qos_profile) for i in infos]
        type_hash = mcap_io.type_description_hash(t.type)
        if not type_hash:
            type_hash = next((str(i.topic_type_hash) for i in infos), '')
        try:
            return self.writer.add_topic(t.name, t.type, qos_profiles=profiles,
                                         type_hash=type_hash)
        except mcap_io.DefinitionNotFound as exc:
            self.log.warning(f'{t.name}: {exc}; recorded without a schema text')
            return self.writer.add_topic(t.name, t.type, qos_profiles=profiles,
                                         type_hash=type_hash, definition='', schema_encoding='')

    # -- the loop -------------------------------------------------------------

    def apply_scheduling(self) -> None:
        """SCHED_FIFO below the loop (``rt_priority`` less PATH_OFFSETS['recorder']), memory
        locked and ``rt_cpus``, for every thread of the process (docs/decisions.md section
        28); a refusal is one warning line and the recording goes on with normal
        scheduling."""
        priority = realtime.process_priority(self.rt_priority, ['recorder'])
        self.scheduling = realtime.apply(priority, self.rt_cpus,
                                         lock_memory=bool(priority) and self.rt_lock_memory)
        if self.scheduling.problems:
            self.log.warning(self.scheduling.warning())
        elif priority or self.rt_cpus:
            self.log.info('scheduling: '
                          + realtime.summary(realtime.in_force(self.scheduling)))

    def run(self) -> None:
        self.log.info(f'recording to {self.output} ({len(self.topics)} topics subscribed, '
                      f'{"all topics" if self.all_topics else "listed topics only"}, '
                      f'{"sim" if self.sim_time else "system"} time)')
        self.write_record('recording')
        next_discovery = time.monotonic() + self.discovery_period
        next_flush = time.monotonic() + self.flush_period
        while self.stop.signal is None:
            if self.poll(min(0.05, self.flush_period)):
                # Let a few ticks' messages gather: fewer, larger batches cost less per
                # message (measured: -15% CPU at 12 kHz); the DDS readers hold them meanwhile.
                time.sleep(BATCH_WAIT)
            now = time.monotonic()
            if now >= next_discovery:
                self.discover()
                next_discovery = now + self.discovery_period
            if now >= next_flush:
                if self._dirty_since_flush:
                    self.writer.flush()
                    self._dirty_since_flush = False
                next_flush = now + self.flush_period

    def close(self, reason: str, *, failed: bool = False) -> None:
        """Take what is still queued, then finish the file."""
        if self.writer.closed:
            return
        try:
            if not failed and self.topics:
                self._waitset = None
                batch = self._drain(list(self.topics.values()), [])
                if batch:
                    self._write(batch)
        finally:
            topics = [*self.topics.values(), *self.from_bundle.values()]
            counts = {t.name: t.received for t in topics if t.received}
            relayed = {t.name: t.relayed for t in topics if t.relayed}
            not_done = self.expect_done and self.run_status != 'done'
            bundle = ({'bundles': self.bundles, 'unreadable': self.bundle_errors,
                       'duplicates_dropped': self.bundle_duplicates} if self.bundle else None)
            self.writer.close(cut_short=failed or not_done, end_info={
                'end_reason': reason, 'wall_duration_s': round(time.monotonic() - self.started, 3),
                'unrecordable_messages': self.unrecordable, 'topic_message_counts': counts,
                'run_status': self.run_status, 'expect_done': self.expect_done,
                'bundle': bundle,
                'last_clock_ns': self.sim_ns if self.sim_time else None})
            if not_done:
                reason += f', cut short: no done on {RUN_STATUS_TOPIC}' + (
                    f' ({self.run_status})' if self.run_status else '')
            print(f'recorder: {self.writer.message_count} messages on {len(counts)} topics '
                  f'-> {self.output} ({reason})', file=sys.stderr)
            self.write_record('ended', reason=reason, failed=failed, cut_short=failed or not_done,
                              counts=counts, relayed=relayed, bundle=bundle)

    def write_record(self, state: str, **info) -> None:
        """The recorder's run record (``end_record``): ``state`` ``recording`` once it
        records (what ``uam-case`` waits for before it starts the nodes), then ``ended`` with
        the end reason, cut_short and the messages recorded per topic."""
        if not self.end_record:
            return
        try:
            write_end_record(self.end_record, {'version': 1, 'process': 'recorder',
                                               'state': state, 'output': str(self.output),
                                               'nodes': [],
                                               'scheduling': realtime.in_force(self.scheduling),
                                               **info})
        except OSError as exc:
            self.log.warning(f'cannot write the end record {self.end_record!r}: {exc}')


def relay_namespace(value: str) -> str:
    """The ``relay`` parameter checked: '' (off) or an absolute namespace (``/watch``),
    without its trailing slash."""
    text = str(value).rstrip('/')
    if not text:
        return ''
    if not re.fullmatch(r'(/[A-Za-z][A-Za-z0-9_]*)+', text) or '__' in text:
        raise ValueError(f'relay {value!r}: not an absolute ROS namespace such as /watch')
    return text


def qos_dict(q) -> dict[str, Any]:
    """An rclpy QoSProfile as rosbag2 writes it (see mcap_io.qos_profile)."""
    def name(policy):
        return policy.name.lower() if policy is not None else 'unknown'
    return mcap_io.qos_profile(
        history=name(q.history), depth=q.depth, reliability=name(q.reliability),
        durability=name(q.durability), deadline_ns=q.deadline.nanoseconds,
        lifespan_ns=q.lifespan.nanoseconds, liveliness=name(q.liveliness),
        liveliness_lease_duration_ns=q.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions)


def main(argv=None) -> int:
    import argparse

    own_process = argv is None
    argv = list(sys.argv if argv is None else argv)
    from rclpy.utilities import remove_ros_args
    parser = argparse.ArgumentParser(
        prog='recorder', description=__doc__.splitlines()[0],
        epilog='Parameters follow --ros-args: -p output:=FILE.mcap [-p topics:=[/a,/b:pkg/msg/T]] '
               '(see the module uam_control.ros.recorder for all of them).')
    parser.parse_args(remove_ros_args(argv)[1:])

    stop = StopRequest()
    stop.install()   # before rclpy.init: a signal from now on ends the recording cleanly
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    rec = None
    code = EXIT_OK
    try:
        node = Node('recorder')
        try:
            rec = Recorder(node, stop)
        except (ValueError, OSError) as exc:
            print(f'recorder: {exc}', file=sys.stderr)
            code = EXIT_ERROR
            return code
        try:
            rec.apply_scheduling()
            rec.run()
        except Exception as exc:  # keep what was recorded: finish the file, then report
            rec.close(f'error: {type(exc).__name__}: {exc}', failed=True)
            raise
        rec.close(stop.signal or 'stopped')
    except Exception as exc:
        print(f'recorder: failed: {type(exc).__name__}: {exc}', file=sys.stderr)
        code = EXIT_ERROR
    finally:
        # the file is finished: the DDS teardown, which can hang in the DDS library, is
        # bounded where this is the program (uam_control.ros.teardown)
        with exit_after(TEARDOWN_LIMIT, code, enabled=own_process):
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    if own_process:   # the file is finished: no interpreter finalization (see end_process)
        end_process(code)
    return code


if __name__ == '__main__':
    sys.exit(main())
