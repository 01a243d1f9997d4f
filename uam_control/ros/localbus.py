"""In-process delivery between the nodes of one process (composed), like rclcpp's
intra-process communication; see :mod:`uam_control.ros.common`, "In-process delivery"."""
from __future__ import annotations

import collections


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

    @classmethod
    def activate(cls) -> 'LocalBus':
        cls.current = cls()
        return cls.current

    @classmethod
    def deactivate(cls) -> None:
        cls.current = None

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
