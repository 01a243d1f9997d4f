"""Tick synchronisation: how a node assembles the inputs of its ticks, chosen once per node.

Two strategies behind one interface, picked from the ``mode`` parameter by
:func:`tick_sync` when a :class:`uam_control.ros.node.RunNode` is made (``node.sync``); the
nodes never test the mode themselves.

* :class:`Lockstep`: every input of tick k, in order. A node computes tick k only when all
  of its inputs of tick k are in, and ticks strictly one after the other; nothing is lost
  (QoS keep_last 10, reliable), a stale tick is a fault, a tick far ahead too (a clock of
  another run), the plant steps when the command of its tick has come and re-sends a tick
  left unanswered, and a tick whose measurement was rejected is answered with the held
  output (see the nodes).
* :class:`Realtime`: the newest measurement, with the other inputs held. A node computes
  the newest tick whose measurements are in, skipping older ones, with the newest value of
  each held input (an estimate, a command); only the newest sample counts (keep_last 1);
  older ticks are late, not faults, and a node starved of CPU for a while legitimately
  finds the run far ahead; the plant steps on a wall-clock period with the newest command.

The buffer of a node (:class:`TickBuffer`) holds what arrived, per tick and input name.
"""
from __future__ import annotations

from typing import Any, Iterable

from uam_control.ros.interface import MAX_AHEAD, MODES
from uam_control.ros.messages import MessageError, check_order


class TickBuffer:
    """Inputs of each tick, collected until every required one has arrived.

    Messages of one tick come on several topics, whose relative order DDS does not keep;
    a node computes tick k only when all of them are in.
    """

    def __init__(self, required: Iterable[str]):
        self.required = frozenset(required)
        self.ticks: dict[int, dict[str, Any]] = {}

    def put(self, k: int, name: str, value) -> None:
        self.ticks.setdefault(k, {})[name] = value

    def ready(self, k: int, without: Iterable[str] = ()) -> bool:
        return k in self.ticks and (self.required - frozenset(without)) <= self.ticks[k].keys()

    def missing(self, k: int) -> list[str]:
        return sorted(self.required - self.ticks.get(k, {}).keys())

    def newest_ready(self) -> int | None:
        done = [k for k in self.ticks if self.ready(k)]
        return max(done) if done else None

    def pop(self, k: int) -> dict[str, Any]:
        return self.ticks.pop(k)

    def drop_through(self, k: int) -> None:
        for old in [j for j in self.ticks if j <= k]:
            del self.ticks[old]

    def lowest(self) -> int | None:
        return min(self.ticks) if self.ticks else None


class TickSync:
    """The interface; see the module docstring. One instance per node (it keeps the held
    inputs of a real-time node)."""

    #: the mode parameter's value
    name = ''
    #: QoS key (uam_control.ros.interface.QOS) of the loop topics
    qos_key = 'stream'
    #: the plant steps on a wall-clock period (True) or on the command of its tick
    paced = False
    #: a tick whose measurement was rejected is answered with the held output
    holds_on_reject = False
    #: the plant re-sends a tick that was left unanswered
    resends = False
    #: a message of a tick older than the last computed one is a fault (else: late, skipped)
    older_is_fault = False
    #: ticks ahead of the last computed one beyond which a stamp is a fault (None: none)
    max_ahead: int | None = None
    #: a publisher that is not the run's own on a loop topic ends the run (else the run
    #: goes on, rejecting that topic's messages while it lasts; RunNode.conflict)
    conflict_ends_run = False

    def __init__(self):
        #: Realtime: the newest value of each held input
        self.held: dict[str, Any] = {}

    def tick_of(self, k: int, last_k: int, topic: str) -> int | None:
        """Whether a node whose last computed tick is ``last_k`` takes a message of tick
        ``k``: k, or None for a re-send of ``last_k`` (and, in real time, an older tick);
        MessageError when the message is a fault (stale, far ahead)."""
        if k < last_k and not self.older_is_fault:
            return None
        check_order(k, last_k, topic, self.max_ahead)
        return None if k == last_k else k

    def next(self, buf: TickBuffer, last_k: int, held: Iterable[str] = (),
             first_without: Iterable[str] = ()) -> tuple[int, dict] | None:
        """The next tick to compute and its inputs (taken out of ``buf``), or None.

        ``held``: inputs that real time holds (the newest value, possibly of an earlier
        tick); lockstep waits for them as for every input. ``first_without``: inputs the
        first tick a node computes does without in lockstep, and that real time does
        without while none has come (the observer's command of the tick before).
        """
        raise NotImplementedError


class Lockstep(TickSync):
    name = 'lockstep'
    qos_key = 'stream'
    holds_on_reject = True
    resends = True
    older_is_fault = True
    max_ahead = MAX_AHEAD
    conflict_ends_run = True

    def next(self, buf, last_k, held=(), first_without=()):
        if last_k >= 0:
            k = last_k + 1
        else:   # the first tick: the lowest with an input of its own (not only a held one)
            skip = frozenset(first_without)
            k = min((j for j, v in buf.ticks.items() if v.keys() - skip), default=None)
        if k is None or not buf.ready(k, () if last_k >= 0 else first_without):
            return None
        inputs = buf.pop(k)
        buf.drop_through(k)
        return k, inputs


class Realtime(TickSync):
    name = 'realtime'
    qos_key = 'latest'
    paced = True

    def next(self, buf, last_k, held=(), first_without=()):
        held = tuple(held)
        for j in sorted(buf.ticks):          # the newest of each held input
            entry = buf.ticks[j]
            for name in held:
                if name in entry:
                    self.held[name] = entry.pop(name)
        need = buf.required - frozenset(held)
        done = [j for j, v in buf.ticks.items() if need <= v.keys()]
        if not done:
            return None
        k = max(done)
        missing = [name for name in held if name in buf.required and name not in self.held
                   and name not in first_without]
        if missing:
            return None
        inputs = dict(buf.pop(k), **{n: self.held[n] for n in held if n in self.held})
        buf.drop_through(k)
        return k, inputs


STRATEGIES = {cls.name: cls for cls in (Lockstep, Realtime)}
assert tuple(STRATEGIES) == MODES


def tick_sync(mode: str) -> TickSync:
    """The strategy of ``mode`` (one of uam_control.ros.interface.MODES), a new instance."""
    try:
        return STRATEGIES[mode]()
    except KeyError:
        raise MessageError(f'mode {mode!r}: not one of {", ".join(MODES)}') from None


