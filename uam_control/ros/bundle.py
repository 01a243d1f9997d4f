"""The composed process's tick bundle: what its hosted nodes published, for the recorder, in
one DDS message.

Why: in a composed run (``uam_sim.ros.composed``) the nodes hand their messages to each
other in-process, and a DDS write happens only for a reader in another process: the
recorder. It records a dozen topics, so each tick cost a dozen writes to a matched reliable
reader, 13-23 us each here (docs/data/realtime/publish_cost_quiet.json): a fifth to a third
of the 1 ms period, on the thread that runs the loop (docs/decisions.md section 43).

With ``bundle:=true`` (``uam-case`` sets it for composed runs) the recorder subscribes to
:data:`BUNDLE_TOPIC` instead of those topics; the process then collects each publication's
bytes as it is made, and writes them in one message once the tick's in-process deliveries
are done (:class:`~uam_control.ros.localbus.LocalBus`; in lockstep, where the ticks follow
each other in the bus, once every 2 ms of deliveries). The recorder writes every message to
its own topic's channel as if it had come over DDS (:class:`~uam_control.ros.recorder.
Recorder`), with its publication time and number as the process took them: a recording is
the same either way but for those times, which are the in-process publication's (when the
peers got it) instead of the DDS write's.

The message is a ``std_msgs/msg/UInt8MultiArray`` (no layout) whose data is::

    MAGIC, then per message: HEAD (topic name length, sequence, publication time in ns
    since the epoch, data length), the topic name (UTF-8), the message's CDR bytes

all little endian. ``sequence`` is the publisher's count of its publications (1 for the
first), as DDS numbers them. ROS-free: :func:`pack` and :func:`unpack` only.
"""
from __future__ import annotations

import struct
from typing import Iterator, Sequence

#: the hidden topic of the bundle (the recorder's ``include_hidden`` is not needed: it
#: subscribes to it by name), and its type
BUNDLE_TOPIC = '/_uam/bundle'
BUNDLE_TYPE = 'std_msgs/msg/UInt8MultiArray'
#: the first bytes of the data: format version 1
MAGIC = b'UAB1'
#: per message: topic name length, sequence, publication time (ns), data length
HEAD = struct.Struct('<HIqI')
#: little-endian CDR encapsulation, an empty layout (no dims, data_offset 0), the data's
#: length follows
_PREFIX = struct.Struct('<4sIII')
_ENCAPSULATION = b'\x00\x01\x00\x00'


class BundleError(ValueError):
    """A bundle that cannot be read (not one, or cut short); the message names where."""


def pack(entries: Sequence[tuple[bytes, int, int, bytes]]) -> bytes:
    """The CDR bytes of the bundle of ``entries``: (topic name as UTF-8 bytes, sequence,
    publication time in ns, the message's CDR bytes), in publication order."""
    head = HEAD.pack
    parts = [b'', MAGIC]
    size = len(MAGIC)
    for name, seq, t_ns, data in entries:
        parts += (head(len(name), seq, t_ns, len(data)), name, data)
        size += HEAD.size + len(name) + len(data)
    parts[0] = _PREFIX.pack(_ENCAPSULATION, 0, 0, size)
    return b''.join(parts)


def unpack(cdr: bytes) -> Iterator[tuple[str, int, int, bytes]]:
    """(topic, sequence, publication time ns, CDR bytes) of each message of a bundle, in
    publication order; :class:`BundleError` where it is not a whole bundle of this format
    (the messages before that point are still yielded)."""
    if len(cdr) < _PREFIX.size or cdr[:2] != _ENCAPSULATION[:2]:
        raise BundleError(f'not a little-endian CDR UInt8MultiArray ({len(cdr)} bytes)')
    _, dims, _, size = _PREFIX.unpack_from(cdr, 0)
    start = _PREFIX.size
    if dims != 0 or start + size > len(cdr):
        raise BundleError(f'layout with {dims} dimensions or data of {size} bytes in a '
                          f'message of {len(cdr)}: not a bundle')
    end = start + size
    if cdr[start:start + len(MAGIC)] != MAGIC:
        raise BundleError(f'data starts {bytes(cdr[start:start + 4])!r}, not {MAGIC!r}')
    o = start + len(MAGIC)
    view = memoryview(cdr)
    n = 0
    while o < end:
        if o + HEAD.size > end:
            raise BundleError(f'message {n}: head cut short at byte {o - start} of {size}')
        name_len, seq, t_ns, data_len = HEAD.unpack_from(cdr, o)
        o += HEAD.size
        if o + name_len + data_len > end:
            raise BundleError(f'message {n}: {name_len + data_len} bytes past the end '
                              f'(byte {o - start} of {size})')
        try:
            name = bytes(view[o:o + name_len]).decode('utf-8')
        except UnicodeDecodeError as exc:
            raise BundleError(f'message {n}: topic name not UTF-8 ({exc})') from None
        o += name_len
        yield name, seq, t_ns, bytes(view[o:o + data_len])
        o += data_len
        n += 1
