"""The composed process's tick bundle (uam_control.ros.bundle): what :func:`pack` makes is
the CDR of the std_msgs/UInt8MultiArray rclpy would make of the same data, :func:`unpack`
gives back every message as it went in, and a bundle cut short or not a bundle at all is
told as such, with the whole messages before the damage still read."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from uam_control.ros import bundle

RNG = np.random.default_rng(20261225)


def _entries(n: int) -> list[tuple[bytes, int, int, bytes]]:
    names = [b'/joint_states', b'/clock', b'/effort_command', '/r\u00e9f'.encode()]
    return [(names[k % len(names)], k + 1, 1_798_000_000_000_000_000 + 1000 * k,
             RNG.integers(0, 256, int(RNG.integers(0, 300)), dtype=np.uint8).tobytes())
            for k in range(n)]


@pytest.mark.unit
@pytest.mark.parametrize('n', [0, 1, 13])
def test_unpack_gives_back_what_was_packed(n):
    entries = _entries(n)
    got = list(bundle.unpack(bundle.pack(entries)))
    assert got == [(name.decode(), seq, t, data) for name, seq, t, data in entries]


@pytest.mark.unit
@pytest.mark.parametrize('n', [0, 1, 13])
def test_a_bundle_is_rclpys_uint8multiarray_of_its_data(n):
    pytest.importorskip('rclpy')
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import UInt8MultiArray
    entries = _entries(n)
    packed = bundle.pack(entries)
    data = bundle.MAGIC + b''.join(
        bundle.HEAD.pack(len(name), seq, t, len(d)) + name + d for name, seq, t, d in entries)
    msg = UInt8MultiArray(data=data)
    assert packed == serialize_message(msg)
    assert bytes(deserialize_message(packed, UInt8MultiArray).data) == data


@pytest.mark.unit
def test_a_bundle_cut_short_yields_its_whole_messages_then_fails():
    entries = _entries(5)
    whole = bundle.pack(entries)
    sizes = [bundle.HEAD.size + len(e[0]) + len(e[3]) for e in entries]
    # the data's length field still says the whole: the message is shorter than it says
    with pytest.raises(bundle.BundleError, match='not a bundle'):
        list(bundle.unpack(whole[:-1]))
    # the length field agrees with a cut inside the third message: two come out, then the error
    start = 16 + len(bundle.MAGIC)
    cut = start + sizes[0] + sizes[1] + 7
    short = struct.pack('<4sIII', b'\x00\x01\x00\x00', 0, 0, cut - 16) + whole[16:cut]
    got = []
    with pytest.raises(bundle.BundleError, match='message 2'):
        for m in bundle.unpack(short):
            got.append(m)
    assert [m[1] for m in got] == [1, 2]


@pytest.mark.unit
@pytest.mark.parametrize('cdr, message', [
    (b'', 'not a little-endian CDR'),
    (b'\x00\x00\x00\x00' + bytes(12), 'not a little-endian CDR'),          # big endian
    (struct.pack('<4sIII', b'\x00\x01\x00\x00', 1, 0, 0), '1 dimensions'),  # a layout
    (struct.pack('<4sIII', b'\x00\x01\x00\x00', 0, 0, 4) + b'UAB2', "not b'UAB1'"),
])
def test_what_is_not_a_bundle_is_refused(cdr, message):
    with pytest.raises(bundle.BundleError, match=message):
        list(bundle.unpack(cdr))


@pytest.mark.unit
def test_a_topic_name_that_is_not_utf8_is_named():
    data = bundle.MAGIC + bundle.HEAD.pack(2, 1, 0, 0) + b'\xff\xfe'
    cdr = struct.pack('<4sIII', b'\x00\x01\x00\x00', 0, 0, len(data)) + data
    with pytest.raises(bundle.BundleError, match='message 0: topic name not UTF-8'):
        list(bundle.unpack(cdr))


class _FakePublisher:
    def __init__(self, readers: int = 1):
        self.readers, self.sent = readers, []

    def get_subscription_count(self):
        return self.readers

    def publish(self, data):
        self.sent.append(data)


@pytest.mark.unit
def test_the_bus_writes_what_it_stashed_as_one_bundle_while_it_has_a_reader():
    """LocalBus.flush: what was stashed since the last flush, in one bundle, in order; nothing
    stashed, nothing written; with no reader nothing is written and nothing is kept."""
    from uam_control.ros import localbus
    bus = localbus.LocalBus()
    pub = _FakePublisher()
    bus.attach(object(), lambda: pub)
    assert bus.refresh() and bus.bundling
    for k in range(7):
        bus.stash(b'/joint_states', k + 1, bytes([k]) * 3)
    bus.flush()
    assert len(pub.sent) == 1 and bus.outbox == [] and bus.bundles == 1
    assert [(n, s, d) for n, s, _, d in bundle.unpack(pub.sent[0])] == [
        ('/joint_states', k + 1, bytes([k]) * 3) for k in range(7)]
    bus.flush()
    assert len(pub.sent) == 1
    pub.readers = 0
    bus.stash(b'/clock', 1, b'\x00')
    bus.flush()
    assert len(pub.sent) == 1 and bus.outbox == [] and not bus.bundling
