"""RunNode, the base of every node of a run (/run_status, readiness, time limits, counted
publications, rejected messages, an exit code, its tick synchronisation) and the QoS profiles; see
:mod:`uam_control.ros.common` for the protocol."""
from __future__ import annotations

import os
import threading
import time
from concurrent.futures import Future

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String, UInt8MultiArray

from uam_control.ros.interface import (EXIT_ABORTED, EXIT_CONFLICT, EXIT_OK, EXIT_TIMEOUT,
                                       INTERRUPTED_MID_RUN,
                                       PUBLISHER_DEPTH, QOS, STACK_TOPIC_NAMES,
                                       STATUS_CONFLICT, STATUS_DONE, STATUS_FAILED,
                                       STATUS_READY, TOPIC_PUBLISHER, TOPICS, QosSpec)
from uam_control.ros.bundle import BUNDLE_TOPIC
from uam_control.ros.localbus import LocalBus
from uam_control.ros.messages import MessageError, stamp_tick
from uam_control.ros.params import declare_run_parameters
from uam_control.ros.ticksync import TickBuffer, tick_sync  # noqa: F401 (TickBuffer: common)
from uam_control.stop import StopRequest


def qos_profile(spec: QosSpec) -> QoSProfile:
    """The rclpy QoSProfile of an :data:`uam_control.ros.interface.QOS` entry."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
                      reliability=ReliabilityPolicy.RELIABLE if spec.reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                      else DurabilityPolicy.VOLATILE)


QOS_STREAM = qos_profile(QOS['stream'])
QOS_LATEST = qos_profile(QOS['latest'])
QOS_LATCHED = qos_profile(QOS['latched'])
QOS_STATUS = qos_profile(QOS['status'])
QOS_PLANT_STATUS = qos_profile(QOS['plant_status'])
QOS_MONITOR = qos_profile(QOS['monitor'])

#: the process's stop request, installed by :func:`run_main` in place of rclpy's signal
#: handlers. rclpy's own handler shuts the context down from a thread of its own the moment
#: the signal comes, in the middle of whatever the node is doing: a callback torn by it
#: raised while the context still read as ok (a CI run: exit 1 instead of a clean end), and
#: nothing could be published or logged to /rosout afterwards (the last status, the
#: ``published`` line, the wait for the recorder's acknowledgements). STOP only takes note;
#: the spin loop ends after the callback in progress, with the context still up.
STOP = StopRequest()
#: s an interrupted node waits for its last samples to be acknowledged (a peer killed
#: mid-run is still matched and never acknowledges; the launcher ends the rest at once)
INTERRUPTED_ACK_WAIT = 0.1
#: s an interrupted node waits for its ``failed ...: interrupted`` on /run_status to be
#: acknowledged by its peers (one killed beside it never does)
INTERRUPTED_STATUS_WAIT = 0.5
#: s between two looks at the ROS graph for publishers of the loop topics that are not
#: the run's own (matched or not; see :meth:`RunNode.scan_publishers`)
GRAPH_SCAN_PERIOD = 1.0
#: the node names of a run (and of its recorder): the only subscribers a publisher waits to
#: match before its node is ready (a listener of another partition never matches)
RUN_NODE_NAMES = frozenset({'plant', 'planner', 'observer', 'controller'})


#: the node name of an endpoint whose participant's node list has not come yet
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: graph looks a foreign publisher's node name is awaited before it is logged without one
NAME_WAIT_SCANS = 3


def process_age() -> float | None:
    """Seconds since this process started (Linux: its start time in /proc against the boot
    clock, 10 ms resolution), or None where that cannot be read."""
    try:
        with open('/proc/self/stat') as f:
            start_ticks = int(f.read().rsplit(')', 1)[1].split()[19])
        return time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / os.sysconf('SC_CLK_TCK')
    except (OSError, ValueError, IndexError, AttributeError):
        return None


class CoreBuilder:
    """Where a node builds its core (:meth:`RunNode.build_core`): the controller, observer,
    plant or plan, whose construction imports numba and loads (or compiles) the kernels.

    In line by default (a node made by a program or a test has its core when its constructor
    returns). In a node's own process (:func:`uam_control.ros.spin.run_main` sets
    :attr:`background`), on one thread beside the spin loop: the node has declared its
    parameters and made its publishers and subscriptions first, so DDS discovery, matching
    and the readiness settle run while the kernels load, and the node is ready when both are
    done. One thread for the process, which builds what was queued one after the other (the
    nodes of a composed process: two threads importing the same modules gain nothing under
    the GIL) and ends when nothing is left. It starts at :meth:`start`, once the process's
    real-time scheduling is applied, and runs at normal scheduling (start-up work, not the
    loop's); :attr:`when_done` (run_main: the scheduling applied again, to every thread the
    builds made) runs on the spin thread once every build is done.
    """

    background = False
    when_done = None
    _pending: list = []
    _thread = None
    _running = False
    _started = False
    _lock = threading.Lock()

    @classmethod
    def submit(cls, build) -> Future:
        future = Future()
        with cls._lock:
            cls._pending.append((future, build))
            if cls._started:
                cls._ensure_thread()
        return future

    @classmethod
    def start(cls) -> None:
        with cls._lock:
            cls._started = True
            cls._ensure_thread()

    @classmethod
    def reset(cls) -> None:
        """Back to in-line builds (the end of run_main; what was queued and not built is
        dropped with its nodes)."""
        with cls._lock:
            cls.background, cls.when_done, cls._started, cls._pending = False, None, False, []
            cls._running = False

    @classmethod
    def idle(cls) -> bool:
        """Nothing queued and nothing being built."""
        with cls._lock:
            return not cls._pending and not cls._running

    @classmethod
    def run_when_done(cls) -> None:
        """:attr:`when_done`, once, if every build is done (the spin thread calls it)."""
        if cls.when_done is not None and cls.idle():
            when, cls.when_done = cls.when_done, None
            when()

    @classmethod
    def _ensure_thread(cls) -> None:
        if cls._pending and cls._thread is None:
            cls._thread = threading.Thread(target=cls._work, name='uam-core', daemon=True)
            cls._thread.start()

    @classmethod
    def _work(cls) -> None:
        try:   # (a thread may always lower its own policy)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        while True:
            with cls._lock:
                if not cls._pending:
                    cls._thread = None
                    return
                future, build = cls._pending.pop(0)
                cls._running = True
            try:
                result, error = build(), None
            except BaseException as exc:  # noqa: BLE001 - raised on the spin thread
                result, error = None, exc
            with cls._lock:
                cls._running = False     # (before the future: idle once it is seen done)
            if error is None:
                future.set_result(result)
            else:
                future.set_exception(error)


def gid_text(gid) -> str:
    """A publisher's GID as rclpy prints it (``01.0f.78...``)."""
    return '.'.join(format(int(x), '02x') for x in gid)


def endpoint_text(info) -> str:
    """``/ns/node (gid ...)`` of a TopicEndpointInfo."""
    if info.node_name == UNKNOWN_NODE:
        return f'a node not yet known to the graph (gid {gid_text(info.endpoint_gid)})'
    ns = info.node_namespace.rstrip('/')
    return f'{ns}/{info.node_name} (gid {gid_text(info.endpoint_gid)})'


def _name(pub) -> str:
    """``pub``'s topic, as :meth:`RunNode.create_publisher` kept it (rclpy's ``topic_name``
    is a call into rcl)."""
    name = getattr(pub, 'uam_topic', None)
    return name if name is not None else pub.topic_name


class RunNode(Node):
    """A node that takes part in one run: /run_status, time limits, an exit code.

    Subclasses call :meth:`touch` whenever the awaited input arrives, set
    :attr:`waiting_for` to a description of what they wait for, and :meth:`fail` or
    :meth:`finish`. The spin loop (:func:`spin_nodes`) calls :meth:`check` periodically.
    """

    def __init__(self, name: str, **kwargs):
        #: stack topic -> messages published (every publisher of the stack's topics counts)
        self.publish_counts: dict[str, int] = {}
        #: in-process delivery (composed), see :class:`LocalBus`
        self.bus = LocalBus.current
        #: the topics this node counts, waits for and hands over in-process as the stack's:
        #: STACK_TOPIC_NAMES, and the configurable topics of the ros2_control interface
        #: (uam_control.ros.ros2_control adds them before the node creates them)
        self.stack_topic_names = STACK_TOPIC_NAMES
        #: topic -> the one node of the run that publishes it (a topic interface adds its own)
        self.topic_owners = dict(TOPIC_PUBLISHER)
        #: the node's place on the tick's path (its class's name, whatever a remap makes of
        #: its node name): what its process's real-time priority follows (uam_control.realtime)
        self.path_role = name
        super().__init__(name, **kwargs)
        self.exit_code: int | None = None
        self.reason = ''
        self.run = declare_run_parameters(self)
        #: how this node assembles its ticks (lockstep or real time: uam_control.ros.ticksync)
        self.sync = tick_sync(self.run['mode'])
        #: QoS of the loop topics: every sample in lockstep, the newest in real time
        self.qos = qos_profile(QOS[self.sync.qos_key])
        self.started = False           # saw the first tick
        self.ended_run = False         # interrupted while the run was on: it ended the run
        self.peer_interrupted = False  # ended because a peer was interrupted mid-run
        self.t_created = time.monotonic()
        #: start-up, s since the process started: at this node's creation and when it became
        #: ready (the end record's ``startup``; docs/benchmarks.md, "Start-up")
        self.age_created = process_age()
        self.age_ready: float | None = None
        self.t_last = self.t_created   # last awaited input
        self.waiting_for = 'the first tick from the plant (/clock, /joint_states)'
        self.ready = False             # see the module docstring, "Recording"
        self.ready_peers: set[str] = set()
        self._ready_since: float | None = None
        self._not_ready: list[str] = ['not checked yet']
        #: 'topic kind' -> messages rejected (see the module docstring, "Bad messages")
        self.rejected: dict[str, int] = {}
        #: the newest tick this node took (its simulation time, see :meth:`_sim_clock`)
        self.sim_k = -1
        #: whether the last samples were acknowledged at the end (None: not waited yet)
        self.acknowledged: bool | None = None
        self._clock_k = -1
        #: loop topic -> its DDS subscription (see "Loop integrity" in common.py)
        self.guarded: dict = {}
        #: loop topic -> what the conflict on it was (the first time it was seen)
        self.conflicts: dict[str, str] = {}
        #: loop topic -> GIDs of the publishers that are not the run's own (seen in the graph)
        self.foreign: dict[str, dict[str, str]] = {}
        self._own_gids: dict[str, frozenset] = {}
        #: GID -> graph looks its node name has been awaited (see NAME_WAIT_SCANS)
        self._name_waits: dict[str, int] = {}
        self._graph_next = 0.0
        #: the core (see :meth:`build_core`): being built in the background (a Future), the
        #: callback to run on the spin thread once it is, and whether it is
        self._core_future = None
        self._core_done = None
        self.core_ready = True
        #: s from this node's creation to its core's (None: no core of its own)
        self.core_seconds: float | None = None
        self._drop_clock_subscription()
        self.status_pub = self.create_publisher(String, TOPICS['run_status'], QOS_STATUS)
        self.create_subscription(String, TOPICS['run_status'], self._on_status, QOS_STATUS)
        if self.bus is not None:   # composed: the process's tick bundle (uam_control.ros.bundle)
            self.bus.attach(self, lambda: self.create_publisher(
                UInt8MultiArray, BUNDLE_TOPIC, QoSProfile(
                    history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)))

    def _drop_clock_subscription(self) -> None:
        """No /clock delivery per tick into the node's TimeSource (``use_sim_time``): its
        time is set from the stamps of the ticks the node takes anyway, by :meth:`check`
        (every ``poll`` s of the spin loop) instead. The nodes compute with the stamps, never
        with their clock; the clock only serves logs and tools. Before: four /clock
        deliveries per tick across the stack that nothing read (and, composed, an executor
        queue growing by 15 MB a minute in a soak)."""
        ts = getattr(self, '_time_source', None)
        sub = getattr(ts, '_clock_sub', None)
        if sub is None:
            return
        self.destroy_subscription(sub)
        ts._clock_sub = None

    def _sim_clock(self) -> None:
        """Set the node's ROS time (under ``use_sim_time``) to its newest tick's stamp."""
        k = self.sim_k
        if k == self._clock_k or k < 0 or getattr(self, 'dt_ns', None) is None:
            return
        ts = getattr(self, '_time_source', None)
        if ts is None or not ts._ros_time_is_active:
            return
        from rosgraph_msgs.msg import Clock
        from uam_control.ros.messages import tick_stamp
        self._clock_k = k
        ts.clock_callback(Clock(clock=tick_stamp(k, self.dt_ns)))

    # -- bad messages ----------------------------------------------------------------------
    def subscribe(self, msg_type, topic: str, callback, qos_profile):
        """create_subscription whose callback's MessageError rejects the message
        (:meth:`reject`) instead of ending the node. On a loop topic (one the run's own
        publisher only may publish, :data:`~uam_control.ros.interface.TOPIC_PUBLISHER`) a
        message that comes while more than one publisher is matched is a conflict
        (:meth:`conflict`), never used."""
        cell = []

        def guarded(msg, _cb=callback, _topic=topic, _cell=cell):
            if _cell and _cell[0].get_publisher_count() > 1:
                self.conflict(_topic, 'a message came while more than one publisher was '
                                      'matched: it cannot be told whose it is')
                return
            try:
                _cb(msg)
            except MessageError as exc:
                self.reject(_topic, exc)
            except Exception:  # noqa: BLE001
                if not self.context.ok():
                    return     # SIGINT/SIGTERM shut the context down under a publish: not a fault
                raise
        if self.bus is not None and topic in self.stack_topic_names and \
                getattr(qos_profile, 'durability', None) != DurabilityPolicy.TRANSIENT_LOCAL:
            # composed: from the nodes of this process only; keep_last 1 keeps the newest.
            # (A latched topic, /plan, stays on DDS: published once, before its subscribers
            # may exist, it needs the durability the bus does not have.)
            self.bus.add(topic, guarded, newest_only=getattr(qos_profile, 'depth', 0) == 1)
            return None
        sub = self.create_subscription(msg_type, topic, guarded, qos_profile)
        if sub.topic_name in self.topic_owners:
            cell.append(sub)
            self.guarded[sub.topic_name] = sub
        return sub

    # -- loop integrity --------------------------------------------------------------------
    def publishers_text(self, topic: str) -> str:
        """The publishers of ``topic`` the graph knows, for a message."""
        infos = self.get_publishers_info_by_topic(topic)
        return ', '.join(endpoint_text(i) for i in infos) or 'none known to the graph'

    def conflict(self, topic: str, what: str) -> None:
        """A publisher that is not the run's own is matched on the loop topic ``topic``.

        Lockstep (:attr:`TickSync.conflict_ends_run`): the run fails with EXIT_CONFLICT,
        naming the topic and its publishers. Real time: the run goes on; the conflict is
        said once on /run_status (``conflict <node>: ...``) and logged, and every message
        on the topic is rejected (kind ``conflict``) while it lasts: a plant without valid
        commands goes to its safe torque (command watchdog)."""
        if self.exit_code is not None:
            return
        sub = self.guarded.get(topic)
        n = sub.get_publisher_count() if sub is not None else 0
        owner = self.topic_owners.get(topic, 'one node')
        if self.sync.conflict_ends_run or topic not in self.conflicts:
            text = (f'conflict on {topic}: {n} publishers matched ({self.publishers_text(topic)}); '
                    f"only the run's {owner} may publish it ({what})")
        if self.sync.conflict_ends_run:
            self.conflicts.setdefault(topic, text)
            self.fail(EXIT_CONFLICT, text)
            return
        key = f'{topic} conflict'
        if what.startswith('a message'):
            self.rejected[key] = self.rejected.get(key, 0) + 1
        if topic not in self.conflicts:
            self.conflicts[topic] = text
            self.get_logger().error(text + '; its messages are rejected while it lasts')
            self.status_pub.publish(String(data=f'{STATUS_CONFLICT} {self.get_name()}: {text}'))

    def scan_publishers(self) -> None:
        """Look at the graph's publishers of each loop topic: one that is not the run's own
        is foreign: logged once with its node name and GID and kept in :attr:`foreign` (the
        end record); not matched (another partition: another run, or a participant without
        this run's profile), it is harmless; matched, :meth:`check` has made it a conflict
        already. The run's own are those of the first look with a publisher matched at which
        the graph knows no more than are matched, or as many of the owner's node name as are
        matched."""
        for topic, sub in self.guarded.items():
            matched = sub.get_publisher_count()
            infos = self.get_publishers_info_by_topic(topic)
            gids = {gid_text(i.endpoint_gid): i for i in infos}
            own = self._own_gids.get(topic)
            if own is None:      # which are the run's own: known once they are matched
                if matched == 0:
                    continue
                if len(infos) == matched:
                    own = frozenset(gids)
                else:            # more known than matched: the owner's by name, if that tells
                    named = [g for g, i in gids.items() if i.node_name == self.topic_owners[topic]]
                    if len(named) != matched:
                        continue
                    own = frozenset(named)
                self._own_gids[topic] = own
            seen = self.foreign.setdefault(topic, {})
            waits = self._name_waits
            for gid, info in gids.items():
                if gid in own or gid in seen:
                    continue
                if info.node_name == UNKNOWN_NODE and waits.get(gid, 0) < NAME_WAIT_SCANS:
                    waits[gid] = waits.get(gid, 0) + 1    # (its name comes a little later)
                    continue
                seen[gid] = endpoint_text(info) + (' (matched)' if matched > 1 else '')
                self.get_logger().warning(
                    f'{topic}: a publisher that is not this run\'s own: {seen[gid]}; '
                    + (f'{matched} matched' if matched > 1 else
                       'not matched (another partition, or a QoS that does not match: it '
                       'cannot reach this node)'))

    def new_tick(self, stamp, topic: str, last_k: int) -> int | None:
        """The tick of a message on ``topic`` that a node whose last computed tick is
        ``last_k`` should take; None for a re-send of ``last_k`` or, in real time, an older
        tick (late, normal there). Off the grid, stale in lockstep or, in lockstep, far
        ahead: MessageError (rejected). Needs ``self.dt_ns``."""
        k = stamp_tick(stamp, self.dt_ns, topic)
        if k > self.sim_k:
            self.sim_k = k
        return self.sync.tick_of(k, last_k, topic)

    def wanted(self, pub) -> bool:
        """Whether anyone subscribes to ``pub``'s topic (on DDS, in this process, or the
        recorder through the tick bundle: :mod:`uam_control.ros.bundle`)."""
        bus = self.bus
        if bus is not None and ((bus.bundling and getattr(pub, 'bundled', False)) or
                                bus.has_subscribers(_name(pub))):
            return True   # (asked first: a DDS count is a call into rmw, at every tick)
        return bool(pub.get_subscription_count())

    def raw_ok(self, pub) -> bool:
        """Whether ``pub``'s messages may go out as their serialized bytes
        (:mod:`uam_control.ros.cdr_pack`): no node of this process takes them in-process, as
        message objects (every subscriber is a DDS reader, which gets the same message)."""
        return self.bus is None or not self.bus.has_subscribers(_name(pub))

    def publish_packed(self, pub, pack, build, *args):
        """Publish on ``pub`` ``pack(*args)``, the message's bytes, where :meth:`raw_ok`. Else
        the object ``build(*args)`` goes to this process's nodes, and to DDS readers (the
        recorder, a monitor) its bytes, packed only while one is matched (a publication of
        the object would have rclpy convert it first). Return the object or the bytes (a
        re-send publishes it again)."""
        if self.raw_ok(pub):
            msg = pack(*args)
            pub.publish(msg)
            return msg
        msg = build(*args)
        split = getattr(pub, 'publish_split', None)
        if split is None:
            pub.publish(msg)
        else:
            split(msg, pack, args)
        return msg

    def reject(self, topic: str, exc: MessageError) -> None:
        """Count a rejected message; log the first of each kind on each topic."""
        key = f'{topic} {exc.kind}'
        n = self.rejected.get(key, 0) + 1
        self.rejected[key] = n
        if n == 1:
            self.get_logger().warning(
                f'rejected a message ({exc.kind}): {exc}; further {exc.kind} messages on '
                f'{topic} are counted, not logged')

    def log_once(self, key: str, message: str) -> None:
        """A warning logged the first time ``key`` comes up only."""
        seen = self.__dict__.setdefault('_logged_once', set())
        if key not in seen:
            seen.add(key)
            self.get_logger().warning(message)

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        """Node.create_publisher, with a history of PUBLISHER_DEPTH for volatile keep_last
        publishers (see the module docstring) and a count of the messages published on the
        stack's topics (:attr:`publish_counts`)."""
        if isinstance(qos_profile, QoSProfile) and \
                qos_profile.history == HistoryPolicy.KEEP_LAST and \
                qos_profile.durability == DurabilityPolicy.VOLATILE and \
                qos_profile.depth < PUBLISHER_DEPTH:
            qos_profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH,
                                     reliability=qos_profile.reliability,
                                     durability=qos_profile.durability)
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        name = pub.topic_name
        pub.uam_topic = name   # rclpy's topic_name asks rcl every time (_name)
        if name in self.stack_topic_names:
            counts = self.publish_counts
            counts.setdefault(name, 0)
            publish = pub.publish
            bus = self.bus
            local = bus is not None and isinstance(qos_profile, QoSProfile) and \
                qos_profile.durability == DurabilityPolicy.VOLATILE

            if local:
                count = pub.get_subscription_count

                def counted(msg, pack=None, args=(), _publish=publish, _counts=counts,
                            _name=name, _bus=bus, _count=count, _key=name.encode()):
                    # a subscriber in another process (a monitor; the recorder unless it
                    # takes the tick bundle) gets the message, or its bytes ``pack(*args)``
                    # where given (publish_packed); the bundle's reader gets the bytes at
                    # the end of the tick (LocalBus.flush)
                    n = _counts[_name] + 1
                    dds = _count()
                    if dds or _bus.bundling:
                        data = msg if pack is None else pack(*args)
                        if dds:
                            _publish(data)
                        if _bus.bundling:
                            _bus.stash(_key, n, data)
                    _bus.post(_name, msg)
                    _counts[_name] = n
                pub.publish_split = counted
                pub.bundled = True
            else:
                def counted(msg, _publish=publish, _counts=counts, _name=name):
                    _publish(msg)
                    _counts[_name] += 1
            pub.publish = counted
        return pub

    # -- readiness -----------------------------------------------------------------------
    # -- the core -----------------------------------------------------------------------
    def build_core(self, build, done=None) -> None:
        """Build this node's core: ``build()`` (imports the kernels, makes the core objects,
        which call each kernel once), then ``done()`` (what needs the core and the ROS side:
        publishing the plan, a first tick).

        Call it after the node's publishers and subscriptions exist. In line unless
        :attr:`CoreBuilder.background`; then ``build`` runs on the builder thread and
        ``done`` on the spin thread, when :meth:`poll_core` sees it finished, and the node is
        not ready before that. ``build`` must not touch the ROS side (no publishing, no
        callbacks of other nodes: composed, a publication is delivered in-process) and the
        node's callbacks must not use the core while :attr:`core_ready` is False. An
        exception of ``build`` is raised where the node's constructor would have raised it:
        in line at once, in the background by the next :meth:`poll_core`, on the spin thread
        (a ConfigError then ends the process as before: one line, exit 2)."""
        t0 = time.monotonic()

        def timed():
            build()
            self.core_seconds = time.monotonic() - self.t_created
            self.get_logger().debug(f'core built in {time.monotonic() - t0:.3f} s')

        self._core_done = done
        if not CoreBuilder.background:
            timed()
            if done is not None:
                done()
            return
        self.core_ready = False
        self._core_future = CoreBuilder.submit(timed)

    def poll_core(self) -> bool:
        """Whether the core is built (running ``done`` the first time it is); raises the
        build's exception."""
        if self.core_ready:
            return True
        if not self._core_future.done():
            return False
        self._core_future.result()
        self.core_ready = True
        if self._core_done is not None:
            self._core_done()
        CoreBuilder.run_when_done()
        return True

    def stack_publishers(self) -> list:
        return [p for p in self.publishers if p.topic_name in self.stack_topic_names]

    def readiness_problems(self) -> list[str]:
        """What keeps this node from being ready ([] when nothing); see the module docstring."""
        problems = []
        pubs = self.stack_publishers()
        if self.run['wait_for_recorder']:
            from uam_control.ros.recorder import missing_recorder
            miss = missing_recorder(self, pubs, self.run['recorder_node'])
            bus = self.bus
            if miss and bus is not None and bus.bundle_pub is not None and \
                    not missing_recorder(self, [bus.bundle_pub], self.run['recorder_node']):
                # it takes the tick bundle, which carries what this process's nodes
                # hand each other (the recorder does not subscribe to those topics then)
                bus.refresh()
                bundled = {p.topic_name for p in pubs if getattr(p, 'bundled', False)}
                miss = [t for t in miss if t not in bundled]
            if miss:
                problems.append(f"the recorder ({self.run['recorder_node']}) does not record "
                                f"{', '.join(miss)} yet")
        for p in pubs:
            known = self.run_subscriptions(p.topic_name)
            matched = p.get_subscription_count()
            if matched < known:
                problems.append(f'{p.topic_name}: {matched} of {known} subscriptions matched')
        for sub in self.subscriptions:
            if sub.topic_name in self.stack_topic_names and sub.topic_name != TOPICS['run_status'] \
                    and sub.get_publisher_count() == 0:
                problems.append(f'no publisher of {sub.topic_name} matched')
        return problems

    def run_subscriptions(self, topic: str) -> int:
        """How many subscriptions of the run's nodes (and recorder) the graph shows on
        ``topic``: what this node's publisher must have matched before it is ready.

        Only nodes of the run's names count (a listener outside the run's partition never
        matches). Another run's nodes of the same names on the domain (their own partition:
        they never match either) are told apart by their participants (the first 12 bytes
        of a GID): per node name the fewest subscriptions of any one participant count."""
        run_nodes = RUN_NODE_NAMES | {self.run['recorder_node']}
        per_name: dict[str, dict[bytes, int]] = {}
        for i in self.get_subscriptions_info_by_topic(topic):
            if i.node_name in run_nodes:
                part = bytes(i.endpoint_gid[:12])
                seen = per_name.setdefault(i.node_name, {})
                seen[part] = seen.get(part, 0) + 1
        if any(len(v) > 1 for v in per_name.values()):
            self.log_once(f'other-run {topic}', f'{topic}: nodes of another run on this domain '
                          '(the same node names in other processes): '
                          + ', '.join(n for n, v in per_name.items() if len(v) > 1))
        return sum(min(v.values()) for v in per_name.values())

    def peers_missing(self) -> list[str]:
        """Nodes whose ``ready`` this node waits for and has not had (the plant's)."""
        return []

    def poll_ready(self, now: float) -> bool:
        """Check the ready conditions (the spin loop calls it until ready); True once ready."""
        if self.ready:
            return True
        problems = self.readiness_problems()
        if problems:
            self._ready_since = None
            self._not_ready = problems
            return False
        if self._ready_since is None:
            self._ready_since = now
        if now - self._ready_since < self.run['ready_settle']:
            self._not_ready = [f'settling ({self.run["ready_settle"]:g} s)']
            return False
        if not self.poll_core():
            self._not_ready = ['loading its compiled core (the kernels)']
            return False
        peers = self.peers_missing()
        if peers:
            self._not_ready = [f"no 'ready' from {', '.join(peers)}"]
            return False
        self.ready = True
        self._not_ready = []
        self.age_ready = process_age()
        self.status_pub.publish(String(data=f'{STATUS_READY} {self.get_name()}'))
        self.get_logger().info('ready' + (' (the recorder subscribes to every topic of this '
                                          'node)' if self.run['wait_for_recorder'] else ''))
        self.on_ready()
        return True

    def on_ready(self) -> None:
        """Called once when the node became ready."""

    def not_ready(self) -> str:
        return '; '.join(self._not_ready)

    # -- status ------------------------------------------------------------------------
    def _on_status(self, msg: String) -> None:
        text = msg.data
        if text.startswith(STATUS_READY + ' '):
            self.ready_peers.add(text[len(STATUS_READY) + 1:].strip())
            return
        if self.exit_code is not None:
            return
        if text == STATUS_DONE:
            self.finish()
        elif text.startswith(STATUS_FAILED):
            if STOP.signal is not None:   # this process is ending on a signal of its own,
                return                    # which is what it reports (not a peer's end)
            if text.partition(': ')[2].startswith(INTERRUPTED_MID_RUN):
                # a peer was interrupted: the run ends as interrupted for this node too,
                # exit 0 as on its own signal (a user's Ctrl-C is no node's failure),
                # whichever of the two came first
                self.exit_code = EXIT_OK
                self.peer_interrupted = True
                self.reason = f'run interrupted: {text}'
                self.get_logger().warning(self.reason)
                self.on_run_interrupted()
                return
            self.exit_code = EXIT_ABORTED
            self.reason = f'run aborted: {text}'
            self.get_logger().error(self.reason)

    def touch(self) -> None:
        self.t_last = time.monotonic()
        self.started = True

    def finish(self, message: str = 'run complete') -> None:
        if self.exit_code is None:
            self.exit_code = EXIT_OK
            self.reason = message
            self.get_logger().info(message)

    def fail(self, code: int, message: str) -> None:
        """End this node with ``code`` and tell the others (``failed <node>: message``)."""
        if self.exit_code is not None:
            return
        self.exit_code = code
        self.reason = message
        self.get_logger().error(message)
        self.status_pub.publish(String(data=f'{STATUS_FAILED} {self.get_name()}: {message}'))

    def check(self, now: float) -> None:
        """Readiness, loop integrity and time limits (wall clock); called by the spin loop."""
        self._sim_clock()
        if self.exit_code is not None:
            return
        if self.guarded:
            for topic, sub in self.guarded.items():   # (0.8 us a look)
                if sub.get_publisher_count() > 1:
                    self.conflict(topic, 'a second publisher was matched')
            if now >= self._graph_next:
                self._graph_next = now + GRAPH_SCAN_PERIOD
                self.scan_publishers()
            if self.exit_code is not None:
                return
        if not self.core_ready:
            self.poll_core()
        elif CoreBuilder.when_done is not None:
            CoreBuilder.run_when_done()
        if not self.ready and not self.started:   # (once the run is on, it no longer matters)
            self.poll_ready(now)
        if not self.started:
            limit = self.run['startup_timeout']
            if now - self.t_created > limit:
                if self.ready:
                    self.fail(EXIT_TIMEOUT, f'startup timeout: no {self.awaiting()} within '
                                            f'{limit:g} s')
                else:
                    self.fail(EXIT_TIMEOUT, f'startup timeout: not ready within {limit:g} s: '
                                            f'{self.not_ready()} (waiting for {self.awaiting()})')
            return
        limit = self.run['lockstep_timeout']
        if now - self.t_last > limit:
            self.fail(EXIT_TIMEOUT, f'lockstep timeout: no {self.awaiting()} within {limit:g} s')

    def awaiting(self) -> str:
        """What this node waits for, for the timeout message."""
        return self.waiting_for

    def deadline(self) -> float | None:
        """time.monotonic() at which :meth:`on_deadline` must run (real-time stepping), or None."""
        return None

    def on_deadline(self, now: float) -> None:
        """Called by the spin loop once :meth:`deadline` has passed."""

    def end_info(self) -> dict:
        """What this node adds to its end record (the plant: the run's figures)."""
        return {}

    def startup(self) -> dict:
        """Its start-up, s: since the process started, at the node's creation (imports,
        rclpy.init, the node's parameters) and at ``ready``; and from creation to its core
        built (beside discovery when built in the background)."""
        def r(x):
            return None if x is None else round(x, 4)
        return {'created_s': r(self.age_created), 'core_s': r(self.core_seconds),
                'ready_s': r(self.age_ready), 'core_in_background': self._core_future is not None}

    def on_run_interrupted(self) -> None:
        """Called once when the run ends for this node because a peer was interrupted mid-run
        (as :meth:`interrupted` is on this process's own signal)."""

    def interrupted(self) -> bool:
        """Called once when the process is interrupted (SIGINT, SIGTERM, SIGHUP). A node
        whose run is on (it has taken part in a tick) ends the run for every node, as a
        failure would: ``failed <node>: interrupted by SIGINT ...`` on /run_status, so that
        no peer waits out its lockstep timeout for it (nor, in real time, runs on without
        it); the peers end as interrupted, exit 0 (:meth:`_on_status`). True when it said
        so."""
        if self.exit_code is not None:
            return False
        self.get_logger().info('interrupted')
        if not self.started:
            return False
        self.reason = f'{INTERRUPTED_MID_RUN}{STOP.signal or "a signal"} while the run was on'
        self.ended_run = True
        try:
            self.status_pub.publish(String(data=f'{STATUS_FAILED} {self.get_name()}: {self.reason}'))
        except Exception:  # noqa: BLE001 - the context may be going down already
            return False
        return True

    def flush_publishers(self, timeout: float = 2.0, interrupted: bool = False) -> bool:
        """Wait until every subscriber acknowledged this node's stack publications (so the
        recorder has the last ones); True when all were, within ``timeout`` s in all. A
        stop request ends the wait, unless it is what the process is ending on
        (``interrupted``: then the short ``timeout`` is the whole wait)."""
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        pubs = self.stack_publishers()
        if self.bus is not None and self.bus.bundle_owner is self:
            self.bus.flush()
            pubs.append(self.bus.bundle_pub)
        for p in pubs:
            while True:   # in slices: a signal (STOP) ends the wait within 0.1 s
                left = deadline - time.monotonic()
                if left <= 0 or (STOP.signal is not None and not interrupted):
                    return False
                try:
                    if p.wait_for_all_acked(Duration(seconds=min(left, 0.1))):
                        break
                except Exception:  # noqa: BLE001 - best effort at shutdown (context gone ...)
                    return False
        return True

    def flush_status(self, timeout: float = 2.0) -> None:
        """Give /run_status time to reach the others before the process exits: first until
        its writer has matched every subscription of the run's nodes the graph shows (a peer
        whose reader the writer has not matched yet would never hear the last status; the
        status is transient-local, so a reader matched now still gets it), then until every
        matched reader acknowledged it; ``timeout`` s in all."""
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        try:
            topic = TOPICS['run_status']
            while time.monotonic() < deadline and \
                    self.status_pub.get_subscription_count() < self.run_subscriptions(topic):
                time.sleep(0.01)
            left = max(0.0, deadline - time.monotonic())
            self.status_pub.wait_for_all_acked(Duration(seconds=left))
        except Exception:  # noqa: BLE001 - best effort at shutdown
            pass
