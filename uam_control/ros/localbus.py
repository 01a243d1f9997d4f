"""In-process delivery between the nodes of one process (composed), like rclcpp's
intra-process communication; see :mod:`uam_control.ros.common`, "In-process delivery"."""
from __future__ import annotations

import collections
import time

from uam_control.ros import bundle as _bundle


class LocalBus:
    """In-process delivery between the nodes of one process (see the module docstring).

    :meth:`activate` before the nodes are created makes every RunNode created after it use
    the bus for its stack subscriptions and publications; :func:`spin_nodes` delivers.
    """

    current: 'LocalBus | None' = None

    def __init__(self):
        self.subs: dict[str, list] = {}
        #: [callback, message] entries in publication order
        self.pending: collections.deque = collections.deque()
        #: keep_last 1 subscriptions (real time): callback -> its entry still pending, which a
        #: newer message replaces (the newest only, as DDS would keep)
        self.latest_only: dict = {}
        self.delivered = 0
        #: the tick bundle (:mod:`uam_control.ros.bundle`): its publisher (made by the first
        #: node of the process, :meth:`attach`), whether a reader is matched to it (looked
        #: at on every :meth:`flush` and :meth:`refresh`), the entries waiting for the next
        #: flush, and the bundles written
        self.bundle_pub = None
        self.bundle_owner = None
        self.bundling = False
        self.outbox: list = []
        self.bundles = 0

    @classmethod
    def activate(cls) -> 'LocalBus':
        cls.current = cls()
        return cls.current

    @classmethod
    def deactivate(cls) -> None:
        cls.current = None

    def attach(self, node, make_publisher) -> None:
        """Give the bus its bundle publisher, ``make_publisher()``, made by ``node`` (the
        first node of the process; its :meth:`RunNode.flush_publishers` waits for the
        bundle's acknowledgement at the end)."""
        if self.bundle_pub is None:
            self.bundle_owner = node
            self.bundle_pub = make_publisher()

    def stash(self, name: bytes, seq: int, data) -> None:
        """Keep a publication's CDR bytes (or its message object, serialized at the flush)
        for the next bundle, with the time now as its publication time."""
        self.outbox.append((name, seq, time.time_ns(), data))

    def refresh(self) -> bool:
        """Whether the bundle has a reader now (then publications are stashed)."""
        pub = self.bundle_pub
        self.bundling = pub is not None and pub.get_subscription_count() > 0
        return self.bundling

    def flush(self) -> None:
        """Write what was stashed as one bundle, if its reader is still there."""
        out = self.outbox
        if not out:
            self.refresh()
            return
        self.outbox = []
        if self.refresh():
            entries = [e if isinstance(e[3], (bytes, bytearray)) else
                       (e[0], e[1], e[2], _serialize(e[3])) for e in out]
            self.bundle_pub.publish(_bundle.pack(entries))
            self.bundles += 1

    def add(self, topic: str, callback, newest_only: bool = False) -> None:
        self.subs.setdefault(topic, []).append((callback, newest_only))

    def has_subscribers(self, topic: str) -> bool:
        return bool(self.subs.get(topic))

    def post(self, topic: str, msg) -> None:
        for cb, newest_only in self.subs.get(topic, ()):
            if newest_only:
                entry = self.latest_only.get(cb)
                if entry is not None:
                    entry[1] = msg
                    continue
                entry = self.latest_only[cb] = [cb, msg]
            else:
                entry = [cb, msg]
            self.pending.append(entry)

    def pop(self):
        entry = self.pending.popleft()
        if self.latest_only.get(entry[0]) is entry:
            del self.latest_only[entry[0]]
        return entry


def _serialize(msg) -> bytes:
    from rclpy.serialization import serialize_message
    return serialize_message(msg)
