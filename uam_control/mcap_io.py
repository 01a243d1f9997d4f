"""Session recordings: MCAP files in the layout rosbag2 (Jazzy) and Foxglove read.

ROS-free: this module writes and reads the files with the ``mcap`` package only, so
analysis tools and tests can read a session without rclpy. The recorder node
(:mod:`uam_control.ros.recorder`) and ``uam-replay`` are the ROS sides.

Layout of one session file (what rosbag2's MCAP storage plugin writes, checked against
rosbag2 jazzy ``rosbag2_storage_mcap/src/mcap_storage.cpp``, ``rosbag2_storage/yaml.hpp``,
``qos.cpp`` and ``rosbag2_cpp/.../local_message_definition_source.cpp``):

* Header: profile ``ros2``, library ``uam_impedance <version> (mcap <version>)``.
* Metadata ``uam_session`` first, right after the header (so a killed recorder leaves it
  too): the session description (case, controller, parameters, seed, package version, git
  commit ...), one key per top-level entry, each value JSON-encoded, plus the recorder's own
  keys (``recorder_*``, ``time_source``); see :func:`read_session`.
* One Schema per message type: name ``pkg/msg/Type``, encoding ``ros2msg``, data = the
  type's ``.msg`` text and, for each dependency once (depth first, sorted as rosbag2 does),
  a line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's text
  (:func:`message_definition`).
* One Channel per topic: message encoding ``cdr``; metadata ``offered_qos_profiles`` (the
  publishers' QoS as a YAML sequence, rosbag2 version 9 spelling: ``history: keep_last``,
  ``reliability: reliable``, durations as ``{sec, nsec}``; :func:`qos_profile`) and
  ``topic_type_hash`` (``RIHS01_...``).
* Messages in zstd-compressed chunks (lz4 or none on request), each chunk written and
  flushed to the OS when it is full or when :meth:`SessionWriter.flush` is called (the
  recorder does every ``flush_period``): a process killed with SIGKILL loses only the chunk
  it had open. log_time = receive time, publish_time = send time (ns; see the recorder for
  which clock), sequence = the publisher's sequence number (low 32 bits) when known.
  Each chunk carries the CRC of its records; DataEnd the CRC of the data section.
* At a clean close: Metadata ``uam_recording`` (``cut_short``, end reason, counts, and
  ``metadata_crc``: the checksum of every metadata record before it, :func:`metadata_crc`),
  Metadata ``rosbag2`` with key ``serialized_metadata`` (the BagMetadata YAML, version 9,
  that ``ros2 bag info`` shows), then the summary: schemas, channels, Statistics, chunk and
  metadata indexes, summary offsets, footer.

A file without footer (the recorder was killed) is readable up to its last complete chunk
by a streaming reader (:class:`RecordingReader`, ``mcap.reader.NonSeekingReader``);
:func:`recover` rewrites it into a complete file whose ``uam_recording`` record says
``cut_short: true``. What the readers do with such a file is in the docstring of
:func:`recover`. A damaged file (bits flipped, a block overwritten: the footer is there but a
chunk, the summary or another record fails its checks) is told apart from a cut one: the
chunks, the data section (DataEnd's CRC), the summary (the footer's CRC) and the session
record (``metadata_crc`` in ``uam_recording``) are checked, every chunk that passes is read
through the summary's chunk index, and what failed is said (:class:`RecordingReader`,
:attr:`RecordingInfo.damage`, :attr:`RecordingInfo.damaged_chunks`).
"""
from __future__ import annotations

import bisect
import heapq
import io
import json
import mmap
import os
import re
import struct
import sys
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Iterable, Iterator, Mapping, Sequence

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (Attachment, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header,
                          Message, MessageIndex, Metadata, MetadataIndex, Schema, Statistics)
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

PROFILE = 'ros2'
MESSAGE_ENCODING = 'cdr'
SCHEMA_ENCODING = 'ros2msg'
SESSION_RECORD = 'uam_session'
END_RECORD = 'uam_recording'
ROSBAG2_RECORD = 'rosbag2'
ROSBAG2_METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
DELIMITER = '=' * 80
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}

# rmw's RMW_DURATION_INFINITE ({sec, nsec} of INT64_MAX ns), what a QoS without a deadline,
# lifespan or lease duration reports.
INFINITE_NS = 2**63 - 1


def package_version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version
        return version('uam_impedance')
    except (ImportError, PackageNotFoundError):
        return '0+unknown'


def library_string() -> str:
    import mcap
    return f'uam_impedance {package_version()} (mcap {getattr(mcap, "__version__", "?")})'


# ----------------------------------------------------------------------------- definitions

_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'))
# A field line: optional indentation, a type (pkg/Type, pkg/msg/Type or Type, possibly a
# bounded string "string<=10"), an optional array suffix, then the field name.
_FIELD_TYPE = re.compile(r'^\s*([A-Za-z][A-Za-z0-9_/]*)(?:<=\d+)?(?:\[[^\]]*\])?\s+\S')
_TYPE_NAME = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(?:msg/)?([A-Za-z][A-Za-z0-9_]*)$')


class DefinitionNotFound(LookupError):
    """No ``.msg`` file for a type under any prefix of AMENT_PREFIX_PATH or this Python."""


def split_type(type_name: str) -> tuple[str, str]:
    """``'sensor_msgs/msg/JointState'`` or ``'sensor_msgs/JointState'`` -> (package, name)."""
    m = _TYPE_NAME.match(type_name)
    if not m:
        raise ValueError(f'{type_name!r} is not a message type name (pkg/msg/Type)')
    return m.group(1), m.group(2)


def full_type(type_name: str) -> str:
    """The ``pkg/msg/Type`` spelling of a type name."""
    pkg, name = split_type(type_name)
    return f'{pkg}/msg/{name}'


def interface_prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>/msg`` files, in order.

    AMENT_PREFIX_PATH (as the ament index resolves packages), then the active venv and
    this interpreter's prefix (where the ROS wheels put the interfaces).
    """
    out: list[Path] = []
    entries = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    entries += [os.environ.get('VIRTUAL_ENV', ''), sys.prefix]
    for entry in entries:
        if entry and Path(entry) not in out:
            out.append(Path(entry))
    return out


def find_interface_file(type_name: str, ext: str) -> Path | None:
    """``<prefix>/share/<pkg>/msg/<Type>.<ext>`` of the first prefix that has it."""
    pkg, name = split_type(type_name)
    for prefix in interface_prefixes():
        path = prefix / 'share' / pkg / 'msg' / f'{name}.{ext}'
        if path.is_file():
            return path
    return None


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text as ``pkg/Type``, sorted, once each.

    An unqualified name is a type of the same package (rosbag2's rule); comments and
    constants are skipped.
    """
    deps = set()
    for line in text.splitlines():
        m = _FIELD_TYPE.match(line.split('#', 1)[0])
        if not m or m.group(1) in _PRIMITIVES:
            continue  # no field, or a primitive (constants are always primitive)
        t = m.group(1) if '/' in m.group(1) else f'{package}/{m.group(1)}'
        pkg, name = split_type(t)
        deps.add(f'{pkg}/{name}')
    return sorted(deps)


_definition_cache: dict[str, str] = {}


def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of a type, as rosbag2 writes it.

    The type's ``.msg`` text; then for each dependency not yet written (depth first, in
    sorted order at each level): a newline, 80 ``=``, ``MSG: pkg/Type`` and its text.
    Raises DefinitionNotFound if a ``.msg`` file is missing.
    """
    root = full_type(type_name)
    if root in _definition_cache:
        return _definition_cache[root]
    seen: set[str] = set()

    def load(t: str) -> str:
        path = find_interface_file(t, 'msg')
        if path is None:
            raise DefinitionNotFound(
                f'no share/{split_type(t)[0]}/msg/{split_type(t)[1]}.msg under '
                f'{", ".join(map(str, interface_prefixes()))}')
        return path.read_text()

    def append(t: str, depth: int) -> str:
        if depth > 50:
            raise RecursionError(f'definition of {root} nests too deeply')
        text = load(t)
        out = text
        for dep in msg_dependencies(text, split_type(t)[0]):
            if dep not in seen:
                seen.add(dep)
                out += f'\n{DELIMITER}\nMSG: {dep}\n' + append(dep, depth + 1)
        return out

    result = append(root, 0)
    _definition_cache[root] = result
    return result


def type_description_hash(type_name: str) -> str:
    """The RIHS01 type hash from the installed ``<Type>.json`` (``''`` when not found)."""
    path = find_interface_file(type_name, 'json')
    if path is None:
        return ''
    try:
        doc = json.loads(path.read_text())
        want = full_type(type_name)
        for entry in doc.get('type_hashes', []):
            if entry.get('type_name') == want:
                return str(entry.get('hash_string', ''))
    except (OSError, ValueError):
        pass
    return ''


# ----------------------------------------------------------------------------- QoS

def _duration(ns: int) -> dict[str, int]:
    ns = int(ns)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile(*, history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
                durability: str = 'volatile', deadline_ns: int = INFINITE_NS,
                lifespan_ns: int = INFINITE_NS, liveliness: str = 'automatic',
                liveliness_lease_duration_ns: int = INFINITE_NS,
                avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One offered QoS profile as rosbag2 (metadata version 9) serializes it.

    Policies are rmw's lower-case names (``keep_last``, ``keep_all``, ``reliable``,
    ``best_effort``, ``volatile``, ``transient_local``, ``automatic``, ``manual_by_topic``,
    ``system_default``, ``unknown``); durations are ``{sec, nsec}``.
    """
    return {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability, 'deadline': _duration(deadline_ns),
        'lifespan': _duration(lifespan_ns), 'liveliness': liveliness,
        'liveliness_lease_duration': _duration(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


def qos_profiles_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The channel metadata value ``offered_qos_profiles``: a YAML sequence ('' if none)."""
    if not profiles:
        return ''
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False,
                          sort_keys=False)


def parse_qos_profiles(text: str | None) -> list[dict[str, Any]]:
    """Inverse of :func:`qos_profiles_yaml` (also reads rosbag2's older integer enums)."""
    if not text:
        return []
    data = yaml.safe_load(text)
    return list(data) if isinstance(data, list) else []


# ----------------------------------------------------------------------------- writing

@dataclass
class TopicStats:
    """What the writer knows of one topic (channel)."""
    name: str
    type: str
    channel_id: int
    qos_profiles: list[dict[str, Any]]
    type_hash: str
    message_count: int = 0
    first_log_time: int | None = None
    last_log_time: int | None = None


def _session_values(session: Mapping[str, Any]) -> dict[str, str]:
    return {str(k): json.dumps(v, sort_keys=True, default=str) for k, v in session.items()}


class SessionWriter:
    """Write one session file (see the module docstring for the layout).

    Parameters
    ----------
    path : path
        The ``.mcap`` file (created or truncated).
    session : mapping, optional
        Written at once as the ``uam_session`` metadata record (values JSON-encoded).
    compression : 'zstd' | 'lz4' | 'none'
    chunk_size : int, bytes
        A chunk is written when it holds this much (or at :meth:`flush`).

    Not thread-safe: one thread writes.
    """

    def __init__(self, path: str | os.PathLike, *, session: Mapping[str, Any] | None = None,
                 compression: str = 'zstd', chunk_size: int = 1 << 20,
                 library: str | None = None):
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression {compression!r}: must be one of {sorted(COMPRESSIONS)}')
        self.path = Path(path)
        self.compression = compression
        self._file: BinaryIO = open(self.path, 'wb')
        try:
            # enable_data_crcs: DataEnd carries the CRC of the data section (mcap writes the
            # chunk and summary CRCs by default), so that damage outside the chunks shows
            self._writer = Writer(self._file, chunk_size=int(chunk_size),
                                  compression=COMPRESSIONS[compression], enable_data_crcs=True)
            # Writer.flush() closes the open chunk on demand (mcap 1.6); older releases had
            # only the private method.
            self._flush_chunk = getattr(self._writer, 'flush', None) or getattr(
                self._writer, '_Writer__finalize_chunk')
            self._writer.start(profile=PROFILE, library=library or library_string())
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._schemas: dict[str, int] = {}
        self._metadata_crcs: dict[str, int] = {}
        self.topics: dict[str, TopicStats] = {}
        self._by_channel: dict[int, TopicStats] = {}
        self.message_count = 0
        self.closed = False
        if session is not None:
            self.add_metadata(SESSION_RECORD, _session_values(session))

    # -- records -------------------------------------------------------------

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """A Metadata record (written at once, outside any chunk); its checksum
        (:func:`metadata_crc`) goes into the end record."""
        values = {str(k): str(v) for k, v in values.items()}
        self._writer.add_metadata(name, values)
        self._file.flush()
        if name not in (END_RECORD, ROSBAG2_RECORD):
            self._metadata_crcs[name] = metadata_crc(values)

    def add_schema(self, type_name: str, definition: str | None = None,
                   encoding: str = SCHEMA_ENCODING) -> int:
        """The schema id of a type, registering it on first use.

        ``definition`` defaults to :func:`message_definition` (DefinitionNotFound if the
        ``.msg`` files are missing: pass ``definition=''`` and ``encoding=''`` to record
        the topic without a schema text).
        """
        t = full_type(type_name)
        if t not in self._schemas:
            text = message_definition(t) if definition is None else definition
            self._schemas[t] = self._writer.register_schema(
                name=t, encoding=encoding, data=text.encode())
        return self._schemas[t]

    def add_topic(self, name: str, type_name: str, *,
                  qos_profiles: Sequence[Mapping[str, Any]] = (),
                  type_hash: str | None = None, definition: str | None = None,
                  schema_encoding: str = SCHEMA_ENCODING) -> int:
        """Register a topic (channel); returns its channel id. Once per topic name."""
        if name in self.topics:
            raise ValueError(f'topic {name} is already registered')
        t = full_type(type_name)
        schema_id = self.add_schema(t, definition, schema_encoding)
        h = type_description_hash(t) if type_hash is None else type_hash
        profiles = [dict(p) for p in qos_profiles]
        cid = self._writer.register_channel(
            topic=name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata={'offered_qos_profiles': qos_profiles_yaml(profiles),
                      'topic_type_hash': h})
        stats = TopicStats(name, t, cid, profiles, h)
        self.topics[name] = stats
        self._by_channel[cid] = stats
        return cid

    def write(self, channel_id: int, log_time: int, data: bytes, publish_time: int | None = None,
              sequence: int = 0) -> None:
        """One message (CDR bytes) on a registered channel; times in ns."""
        st = self._by_channel[channel_id]
        log_time = int(log_time)
        pub_time = log_time if publish_time is None else int(publish_time)
        self._writer.add_message(channel_id=channel_id, log_time=log_time, data=data,
                                 publish_time=pub_time, sequence=int(sequence) & 0xFFFFFFFF)
        st.message_count += 1
        if st.first_log_time is None or log_time < st.first_log_time:
            st.first_log_time = log_time
        if st.last_log_time is None or log_time > st.last_log_time:
            st.last_log_time = log_time
        self.message_count += 1

    def flush(self) -> None:
        """Write the open chunk (if any) and hand everything to the OS.

        After this returns, a SIGKILL of this process loses nothing written so far.
        """
        self._flush_chunk()
        self._file.flush()

    # -- closing -------------------------------------------------------------

    def time_range(self) -> tuple[int, int]:
        firsts = [t.first_log_time for t in self.topics.values() if t.first_log_time is not None]
        lasts = [t.last_log_time for t in self.topics.values() if t.last_log_time is not None]
        return (min(firsts), max(lasts)) if firsts else (0, 0)

    def bag_metadata(self, custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
        """rosbag2's BagMetadata (version 9) of what was written, as a dict."""
        start, end = self.time_range()
        duration = end - start
        return {
            'version': ROSBAG2_METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.name, 'type': t.type,
                                    'serialization_format': MESSAGE_ENCODING,
                                    'offered_qos_profiles': t.qos_profiles,
                                    'type_description_hash': t.type_hash},
                 'message_count': t.message_count}
                for t in self.topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.path.name],
            'files': [{'path': self.path.name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.message_count}],
            'custom_data': dict(custom_data or {}),
            'ros_distro': ROS_DISTRO,
        }

    def close(self, *, cut_short: bool = False, end_info: Mapping[str, Any] | None = None) -> None:
        """Finish the file: ``uam_recording``, ``rosbag2`` metadata, summary, footer."""
        if self.closed:
            return
        self.closed = True
        try:
            self._flush_chunk()
            info = {'cut_short': cut_short, 'message_count': self.message_count,
                    'topic_count': len(self.topics), **dict(end_info or {}),
                    'metadata_crc': dict(self._metadata_crcs)}
            self.add_metadata(END_RECORD, _session_values(info))
            meta = self.bag_metadata({'uam.cut_short': 'true' if cut_short else 'false'})
            self.add_metadata(ROSBAG2_RECORD, {
                'serialized_metadata': yaml.safe_dump(meta, sort_keys=False)})
            self._writer.finish()
            self._file.flush()
            try:
                os.fsync(self._file.fileno())
            except OSError:
                pass
        finally:
            self._file.close()

    def abort(self) -> None:
        """Close the file as it is (no summary): what a crash leaves, for tests."""
        if not self.closed:
            self.closed = True
            self._file.close()

    def __enter__(self) -> 'SessionWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(cut_short=exc_type is not None,
                   end_info={'end_reason': 'exception' if exc_type else 'closed'})


# ----------------------------------------------------------------------------- reading

@dataclass
class RecordedMessage:
    topic: str
    type: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes
    channel_id: int


@dataclass
class DamagedChunk:
    """A chunk that fails its checks (see :class:`RecordingReader`): its messages are lost.
    Also (``kind='region'``) bytes of a file without a usable index that were passed over
    unread: whatever chunks they held are lost, which topics is not known."""
    offset: int                        # byte offset of the chunk record
    length: int                        # bytes of the record
    error: str                         # what failed
    index: int | None = None           # its place in the summary's chunk index (0-based)
    start_time: int | None = None      # log_time of its first and last message, ns (from
    end_time: int | None = None        # the chunk index, else from the chunk's own header)
    #: topic -> messages it held, from its message indexes (records of their own, after the
    #: chunk); None for a topic whose index is unreadable too
    messages: dict[str, int | None] = field(default_factory=dict)
    kind: str = 'chunk'

    def describe(self, chunks: int | None = None) -> str:
        which = f'chunk {self.index + 1}' + (f' of {chunks}' if chunks else '') \
            if self.index is not None else 'a chunk'
        held = ', '.join(f'{t} {"?" if n is None else n}'
                         for t, n in sorted(self.messages.items()))
        return (f'{which} (bytes {self.offset}-{self.offset + self.length}) {self.error}: its '
                f'messages are lost ({held or "which topics it held is not known"})')


@dataclass
class RecordingInfo:
    """What a (possibly truncated or damaged) recording holds; from :func:`scan`."""
    path: Path
    complete: bool                          # footer present: the writer finished
    truncated_at: int | None                # byte offset where reading stopped early
    error: str | None                       # why reading stopped early
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    message_counts: dict[str, int] = field(default_factory=dict)
    start_time: int | None = None
    end_time: int | None = None
    header_library: str = ''
    header_profile: str = ''
    #: every check the file failed, one sentence each (empty: none failed)
    damage: list[str] = field(default_factory=list)
    damaged_chunks: list[DamagedChunk] = field(default_factory=list)
    lost_regions: list[DamagedChunk] = field(default_factory=list)   # (kind 'region')
    chunks: int = 0                         # chunks read whole
    #: what was checked: 'summary_crc', 'data_crc', 'metadata_crc' -> 'ok', 'failed' or
    #: 'absent' (a file written without it), 'chunk_crcs' -> 'ok' or 'failed'
    checks: dict[str, str] = field(default_factory=dict)

    @property
    def damaged(self) -> bool:
        """The file fails a check: a chunk, the summary, the data section or a record."""
        return bool(self.damage)

    @property
    def cut_short(self) -> bool:
        """True unless the file is complete, undamaged, and its writer said it ended normally."""
        end = self.metadata.get(END_RECORD)
        if not self.complete or end is None or self.damaged:
            return True
        return json.loads(end.get('cut_short', 'true')) is True

    @property
    def topics(self) -> dict[str, str]:
        """topic -> type of every channel."""
        return {c.topic: (self.schemas[c.schema_id].name if c.schema_id in self.schemas else '')
                for c in self.channels.values()}

    @property
    def session(self) -> dict[str, Any]:
        return decode_values(self.metadata.get(SESSION_RECORD, {}))

    @property
    def expected_counts(self) -> dict[str, int] | None:
        """Messages per topic as the summary's statistics count them (None without them)."""
        if self.statistics is None:
            return None
        out: dict[str, int] = {}
        for cid, n in self.statistics.channel_message_counts.items():
            ch = self.channels.get(cid)
            topic = ch.topic if ch else f'<channel {cid}>'
            out[topic] = out.get(topic, 0) + int(n)
        return out

    @property
    def lost_counts(self) -> dict[str, int]:
        """topic -> messages the statistics count that were not read (damaged chunks)."""
        want = self.expected_counts or {}
        return {t: n - self.message_counts.get(t, 0) for t, n in sorted(want.items())
                if n > self.message_counts.get(t, 0)}


def decode_values(values: Mapping[str, str]) -> dict[str, Any]:
    """A metadata record written by this module: each value JSON-decoded."""
    out = {}
    for k, v in values.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def metadata_crc(values: Mapping[str, str]) -> int:
    """The checksum of a metadata record's values that :class:`SessionWriter` keeps in the
    end record (``metadata_crc``): CRC-32 of their JSON, keys sorted."""
    return zlib.crc32(json.dumps(dict(values), sort_keys=True).encode())


MAGIC = b'\x89MCAP0\r\n'
_FOOTER_LENGTH = 29                    # opcode, length, summary_start, summary_offset_start, crc
_DATA_END_LENGTH = 13                  # opcode, length, data_section_crc
_RECORD_NAMES = {op.value: op.name.lower().replace('_', ' ') for op in Opcode}


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """A chunk's records, ``size`` bytes expected: never more than ``size + 1`` are made,
    whatever a damaged frame header claims."""
    if compression == 'zstd':
        import zstandard
        out = b''
        with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)) as r:
            while len(out) <= size:
                part = r.read(size + 1 - len(out))
                if not part:
                    break
                out += part
        return out
    if compression == 'lz4':
        import lz4.frame
        return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
    if compression == '':
        return data
    raise ValueError(f'unknown compression {compression!r}')


_MESSAGE_HEAD = struct.Struct('<HIQQ')      # channel_id, sequence, log_time, publish_time


def _chunk_records(data: bytes) -> list[tuple[int, Any]]:
    """(offset, record) of the Message, Schema and Channel records of a chunk's records."""
    out = []
    o, n = 0, len(data)
    while o < n:
        if o + 9 > n:
            raise ValueError(f'a record header is cut at byte {o} of {n}')
        op, length = struct.unpack_from('<BQ', data, o)
        end = o + 9 + length
        if end > n:
            raise ValueError(f'a record at byte {o} runs past the chunk ({length} bytes)')
        if op == Opcode.MESSAGE and length >= 22:
            # (Message.read's fields, without a stream per record: a 30-minute session has
            # 18 million of them)
            cid, seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, o + 9)
            out.append((o, Message(channel_id=cid, sequence=seq, log_time=log_time,
                                   publish_time=publish_time, data=data[o + 31:end])))
            o = end
            continue
        s = ReadDataStream(io.BytesIO(data[o + 9:end]))
        if op == Opcode.MESSAGE:
            out.append((o, Message.read(s, length)))
        elif op == Opcode.SCHEMA:
            out.append((o, Schema.read(s)))
        elif op == Opcode.CHANNEL:
            out.append((o, Channel.read(s)))
        o = end
    return out


class RecordingReader:
    """Read a recording front to back: complete, cut short or damaged.

    Iterating :meth:`records` yields the file's records in file order, chunks opened: the
    data section, then (when the summary passes its CRC) the summary's records and the
    footer. Nothing is yielded that fails a check, and every failure is said.

    * Cut short (no footer: a killed writer): iteration stops at the last record read whole,
      and :attr:`truncated_at` / :attr:`error` say where and why. Nothing of a partly
      written chunk is returned (a chunk is decompressed only when read whole).
    * Damaged (:attr:`damage`, one sentence per failed check; :attr:`damaged_chunks`): a
      chunk that fails its CRC (mcap's ``uncompressed_crc`` of its records), does not
      decompress to the size the index gives, or does not parse is skipped, its messages
      lost, and reading goes on after it. With a summary that passes its CRC, every record
      of the data section is where the summary's chunk, message and metadata indexes say:
      each chunk is read at its index's offset with its index's length, compression and
      sizes (so a damaged length or header field loses nothing), a record whose opcode is
      not the kind its index names is read as that kind, and a region that does not parse
      is skipped to the next record the indexes name. The chunks' message
      indexes are checked against the chunks' messages, the channels and schemas a damaged
      chunk defined come from the summary, the data section is checked against DataEnd's
      CRC and the session record against its checksum in the end record
      (:func:`metadata_crc`). Without a usable summary (it fails its CRC, or the file has
      none) the data section is read record by record, a damaged record skipped by its
      length (and told as a lost region, :attr:`lost_regions`: chunks it may have held are
      lost); a damaged length there loses the rest of the file (nothing says where the
      next record starts). A message, channel or schema record outside a chunk of a
      chunked file is a damaged record (another's opcode flipped) and is not yielded.

    A file written without CRCs (mcap writes chunk and summary CRCs by default; the data
    section CRC and the metadata checksum only this module's writer, since issue 21) is
    checked as far as it can be: :attr:`checks` says what was.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._reset()
        #: called with each DamagedChunk, in file order (between the messages before and
        #: after it)
        self.on_damage = None

    def _reset(self) -> None:
        self.complete = False
        self.truncated_at: int | None = None
        self.error: str | None = None
        self.damage: list[str] = []
        self.damaged_chunks: list[DamagedChunk] = []
        self.lost_regions: list[DamagedChunk] = []
        self.chunks = 0
        self.checks: dict[str, str] = {}
        self.summary: Summary | None = None

    def records(self) -> Iterator[Any]:
        self._reset()
        with open(self.path, 'rb') as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                self.truncated_at, self.error = 0, 'EndOfFile: the file is empty'
                return
            buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            try:
                yield from self._records(buf, size)
            finally:
                buf.close()

    # -- layout ----------------------------------------------------------------

    def _footer(self, buf, size: int) -> tuple[int, Footer] | None:
        """(offset, Footer) when the file ends in one (its closing magic or the footer
        record intact), else None: a file its writer did not finish."""
        at = size - len(MAGIC) - _FOOTER_LENGTH
        if at < len(MAGIC):
            return None
        magic = buf[size - len(MAGIC):size] == MAGIC
        op, length = struct.unpack_from('<BQ', buf, at)
        record = op == Opcode.FOOTER and length == _FOOTER_LENGTH - 9
        if not (magic or record):
            return None
        if not magic:
            self.damage.append(f'the closing magic (the last {len(MAGIC)} bytes) is damaged')
        if not record:
            self.damage.append(f'the footer record (byte {at}) is damaged')
        start, offsets, crc = struct.unpack_from('<QQI', buf, at + 9)
        return at, Footer(summary_start=start, summary_offset_start=offsets, summary_crc=crc)

    def _summary(self, buf, at: int, footer: Footer) -> Summary | None:
        """The summary when it passes its CRC (and parses), else None, said in damage."""
        start = footer.summary_start
        if start == 0:
            return None                 # finished without a summary (not this module's writer)
        if not len(MAGIC) + _DATA_END_LENGTH <= start <= at:
            self.damage.append(f"the footer's summary offset ({start}) is outside the file: "
                               f'the summary and its indexes are not used')
            self.checks['summary_crc'] = 'failed'
            return None
        if footer.summary_crc == 0:
            self.checks['summary_crc'] = 'absent'
        elif zlib.crc32(buf[start:at + _FOOTER_LENGTH - 4]) != footer.summary_crc:
            self.damage.append(f'the summary (bytes {start}-{at + _FOOTER_LENGTH}) fails its '
                               f'CRC: its indexes are not used')
            self.checks['summary_crc'] = 'failed'
            return None
        else:
            self.checks['summary_crc'] = 'ok'
        summary = Summary()
        try:
            stream = io.BytesIO(buf[start:at + _FOOTER_LENGTH] + MAGIC)
            for rec in StreamReader(stream, skip_magic=True, record_size_limit=None).records:
                if isinstance(rec, Statistics):
                    summary.statistics = rec
                elif isinstance(rec, Schema):
                    summary.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    summary.channels[rec.id] = rec
                elif isinstance(rec, ChunkIndex):
                    summary.chunk_indexes.append(rec)
                elif isinstance(rec, MetadataIndex):
                    summary.metadata_indexes.append(rec)
        except Exception as exc:  # noqa: BLE001 - passed its CRC, yet does not parse
            self.damage.append(f'the summary does not parse ({_why(exc)}): its indexes are '
                               f'not used')
            return None
        summary.chunk_indexes.sort(key=lambda ci: ci.chunk_start_offset)
        return summary

    # -- the walk ---------------------------------------------------------------

    def _records(self, buf, size: int) -> Iterator[Any]:
        found = self._footer(buf, size)
        if buf[:len(MAGIC)] != MAGIC:
            if found is None:
                self.truncated_at, self.error = 0, 'InvalidMagic: not an MCAP file'
                return
            self.damage.append(f'the leading magic (the first {len(MAGIC)} bytes) is damaged')
        finished = found is not None
        located = bool(self.damage) and buf[:len(MAGIC)] != MAGIC   # damage in the data section
        summary = self._summary(buf, *found) if finished else None
        self.summary = summary
        limit = size                    # where the data section ends at the latest
        data_end = None                 # offset of the DataEnd record, when the summary says
        if finished:
            limit = found[0]
            if summary is not None:
                limit = found[1].summary_start
                data_end = limit - _DATA_END_LENGTH
        # with a summary, every record of the data section starts where an index says
        chunk_at: dict[int, tuple[int, ChunkIndex]] = {}
        meta_at: dict[int, MetadataIndex] = {}
        kind_at: dict[int, int] = {}              # offset -> the opcode an index says is there
        starts: list[int] = []
        if summary is not None:
            chunk_at = {ci.chunk_start_offset: (i, ci)
                        for i, ci in enumerate(summary.chunk_indexes)}
            meta_at = {mi.offset: mi for mi in summary.metadata_indexes}
            kind_at = {data_end: Opcode.DATA_END, **{o: Opcode.METADATA for o in meta_at}, **{
                o: Opcode.MESSAGE_INDEX for ci in summary.chunk_indexes
                for o in ci.message_index_offsets.values()}}
            starts = sorted({*chunk_at, *kind_at})
        n_chunks = len(chunk_at) or None
        #: a file with chunks has its messages, channels and schemas in them: one of those
        #: records outside a chunk is a damaged record (another's opcode flipped)
        chunked = bool(chunk_at)
        channels: dict[int, Channel] = {}
        schemas: dict[int, Schema] = {}
        metadata: dict[str, dict[str, str]] = {}
        pending: DamagedChunk | None = None       # waiting for its message indexes
        last: dict[int, list[tuple[int, int]]] | None = None   # the last whole chunk's
        last_index = None                         # messages per channel, for its indexes
        crc_failed = False

        def topic(cid: int) -> str:
            ch = channels.get(cid) or (summary.channels.get(cid) if summary else None)
            return ch.topic if ch else f'<channel {cid}>'

        def flush():
            nonlocal pending
            if pending is not None:
                self.damage.append(pending.describe(n_chunks))
                if self.on_damage is not None:
                    self.on_damage(pending)
                pending = None

        def skipped(start: int, stop: int, why: str) -> None:
            """Bytes passed over unread: without an index they may have held chunks, whose
            loss is told (on_damage) as a region of unknown content."""
            self.damage.append(why)
            if summary is None:
                region = DamagedChunk(start, stop - start, why, kind='region')
                self.lost_regions.append(region)
                if self.on_damage is not None:
                    self.on_damage(region)

        def define(cid: int) -> Iterator[Any]:
            """The summary's Schema and Channel of a message whose chunk defining them
            was lost."""
            if cid in channels or summary is None or cid not in summary.channels:
                return
            ch = summary.channels[cid]
            if ch.schema_id and ch.schema_id not in schemas and ch.schema_id in summary.schemas:
                schemas[ch.schema_id] = summary.schemas[ch.schema_id]
                yield schemas[ch.schema_id]
            channels[cid] = ch
            yield ch

        o = len(MAGIC)
        while True:
            if o >= limit:
                if not finished:
                    self.truncated_at, self.error = o, 'no footer'
                break
            nxt = starts[bisect.bisect_right(starts, o)] if starts and o < starts[-1] else None
            expected = chunk_at.get(o)
            if o + 9 <= limit:
                op, length = struct.unpack_from('<BQ', buf, o)
                end = o + 9 + length
            else:
                op, length, end = None, 0, size + 1
            if expected is not None:
                i, ci = expected
                if op != Opcode.CHUNK or end != o + ci.chunk_length:
                    self.damage.append(f'chunk {i + 1} of {n_chunks} (byte {o}): its record '
                                       f'header is damaged; read with the length of the index')
                    located = True
                op, end = Opcode.CHUNK, o + ci.chunk_length
            if end > limit or (nxt is not None and end > nxt):
                if not finished and end > limit:
                    name = _RECORD_NAMES.get(op, f'opcode 0x{op:02x}') if op is not None else 'a'
                    self.truncated_at = o
                    self.error = (f'EndOfFile: the {name} record at byte {o} '
                                  f'({length} bytes) runs past the end of the file ({size} bytes)'
                                  if op is not None else f'EndOfFile: a record header is cut at '
                                                         f'byte {o} ({size} bytes)')
                    break
                if op == Opcode.MESSAGE_INDEX:
                    if pending is not None and summary is None:
                        pending.messages.setdefault('<unreadable index>', None)
                else:
                    flush()     # (a lost chunk's further message indexes still count)
                located = True
                if nxt is None:
                    skipped(o, limit, f'bytes {o}-{limit} of the data section do not parse '
                                      f'(a record length is damaged) and no index says where '
                                      f'the next record starts: they are not read')
                    break
                self.damage.append(f'bytes {o}-{nxt} of the data section do not parse (a '
                                   f'damaged record); read on at byte {nxt}, which an index '
                                   f'names')
                o = nxt
                continue
            body = buf[o + 9:end]
            if o in kind_at and op != kind_at[o]:
                self.damage.append(f'byte {o}: the record where an index names a '
                                   f'{_RECORD_NAMES[kind_at[o]]} is damaged (opcode 0x{op:02x}); '
                                   f'read as one')
                located = True
                op = kind_at[o]
            if op != Opcode.MESSAGE_INDEX:
                flush()
            if op == Opcode.CHUNK:
                chunked = True
                i, ci = expected if expected is not None else (None, None)
                got, error, note = self._open_chunk(body, ci)
                if note:
                    self.damage.append(f'chunk {i + 1} of {n_chunks} (byte {o}): {note}')
                    located = True
                if error is not None:
                    located = True
                    crc_failed = crc_failed or 'CRC' in error
                    self.checks['chunk_crcs'] = 'failed'
                    pending = DamagedChunk(o, end - o, error, i,
                                           ci.message_start_time if ci else None,
                                           ci.message_end_time if ci else None)
                    # the index names the topics it held; their message indexes, the counts
                    pending.messages = {topic(cid): None for cid in
                                        (ci.message_index_offsets if ci else ())}
                    self.damaged_chunks.append(pending)
                    last = None
                    o = end
                    continue
                self.chunks += 1
                last, last_index = {}, i
                for offset, rec in got:
                    if isinstance(rec, Message):
                        if rec.channel_id not in channels:
                            yield from define(rec.channel_id)
                        last.setdefault(rec.channel_id, []).append((rec.log_time, offset))
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    yield rec
                o = end
                continue
            try:
                rec = self._read_record(op, body, length)
            except Exception as exc:  # noqa: BLE001 - any record that does not parse
                what = _RECORD_NAMES.get(op, f'record of opcode 0x{op:02x}')
                if op == Opcode.MESSAGE_INDEX and pending is not None and summary is None:
                    pending.messages.setdefault('<unreadable index>', None)
                elif op == Opcode.METADATA and o in meta_at:
                    what = f'metadata record {meta_at[o].name}'
                skipped(o, end, f'the {what} at byte {o} does not parse ({_why(exc)})')
                located = True
                o = end
                continue
            if isinstance(rec, MessageIndex):
                if pending is not None:
                    pending.messages[topic(rec.channel_id)] = len(rec.records)
                elif last is not None and rec.records != last.get(rec.channel_id):
                    self.damage.append(
                        f'the message index of {topic(rec.channel_id)} after chunk '
                        f'{"" if last_index is None else last_index + 1} (byte {o}) is damaged '
                        f'(the chunk itself is whole and read)')
                    located = True
            elif isinstance(rec, Metadata):
                mi = meta_at.get(o)
                if mi is not None and (mi.name != rec.name or mi.length != end - o):
                    self.damage.append(f'the metadata record at byte {o} is damaged (its name '
                                       f'or length differs from the metadata index)')
                    located = True
                metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Header) and o != len(MAGIC):
                skipped(o, end, f'a second header at byte {o} (a damaged record)')
                located = True
                o = end
                continue
            elif isinstance(rec, (Channel, Schema, Message)) and chunked:
                skipped(o, end, f'byte {o}: a {type(rec).__name__.lower()} record outside any '
                                f'chunk of a chunked file (a damaged record)')
                located = True
                o = end
                continue
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Message):
                yield from define(rec.channel_id)
            elif rec is None:
                skipped(o, end, f'byte {o}: a record of unknown kind (opcode 0x{op:02x}) '
                                f'in the data section')
                located = True
                o = end
                continue
            if not isinstance(rec, MessageIndex) or pending is None:
                yield rec
            o = end
            if isinstance(rec, DataEnd):
                if not finished:
                    # the summary, or its footer, was being written: cut there
                    self.truncated_at, self.error = o, 'no footer (cut in the summary)'
                    break
                if data_end is not None and o - _DATA_END_LENGTH != data_end:
                    self.damage.append(f'the data end record is at byte {o - _DATA_END_LENGTH}, '
                                       f'not where the summary starts')
                    located = True
                data_end = o - _DATA_END_LENGTH
                flush()
                located = self._check_metadata(metadata) or located
                self._check_data(buf, data_end, rec, located)
                break
        flush()
        if crc_failed or self.damaged_chunks:
            self.checks['chunk_crcs'] = 'failed'
        elif self.chunks:
            self.checks['chunk_crcs'] = 'ok'
        if 'metadata_crc' not in self.checks:
            self._check_metadata(metadata)
        if not finished:
            return
        if data_end is None:
            self.damage.append('the data section has no data end record: it is not checked '
                               'against its CRC')
        if summary is not None:
            for sc in summary.schemas.values():
                yield sc
            for ch in summary.channels.values():
                yield ch
            if summary.statistics is not None:
                yield summary.statistics
            yield from summary.chunk_indexes
            yield from summary.metadata_indexes
            yield found[1]
        self.complete = True

    def _check_data(self, buf, data_end: int, rec: DataEnd, located: bool) -> None:
        """The data section against the CRC in its DataEnd record."""
        if rec.data_section_crc == 0:
            self.checks['data_crc'] = 'absent'
        elif _crc32(buf, 0, data_end) == rec.data_section_crc:
            self.checks['data_crc'] = 'ok'
        else:
            self.checks['data_crc'] = 'failed'
            if not located:
                self.damage.append(
                    'the data section fails its CRC, though every chunk and index passes its '
                    'checks: the damage is in a record nothing else checks (the header, or a '
                    'metadata record other than the session record)')

    def _check_metadata(self, metadata: Mapping[str, Mapping[str, str]]) -> bool:
        """The metadata records against their checksums in the end record; True if one
        fails."""
        end = metadata.get(END_RECORD)
        want = decode_values(end).get('metadata_crc') if end is not None else None
        if not isinstance(want, dict):
            self.checks['metadata_crc'] = 'absent'
            return False
        bad = [name for name, crc in sorted(want.items())
               if name in metadata and metadata_crc(metadata[name]) != crc]
        self.checks['metadata_crc'] = 'failed' if bad else 'ok'
        for name in bad:
            self.damage.append(f'the {name} record differs from its checksum in the '
                               f'{END_RECORD} record: its values are not to be trusted')
        return bool(bad)

    @staticmethod
    def _read_record(op: int, body: bytes, length: int):
        if op == Opcode.MESSAGE_INDEX and len(body) >= 6:
            # (MessageIndex.read's fields in one call: a chunk has one per topic)
            cid, n = struct.unpack_from('<HI', body, 0)
            if n % 16 == 0 and 6 + n == len(body):
                return MessageIndex(cid, list(struct.iter_unpack('<QQ', body[6:])))
        s = ReadDataStream(io.BytesIO(body))
        readers = {Opcode.HEADER: Header.read, Opcode.METADATA: Metadata.read,
                   Opcode.MESSAGE_INDEX: MessageIndex.read, Opcode.DATA_END: DataEnd.read,
                   Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
                   Opcode.ATTACHMENT: Attachment.read}
        if op == Opcode.MESSAGE:
            rec = Message.read(s, length)
        elif op in readers:
            rec = readers[op](s)
        else:
            return None
        if s.count != len(body):
            raise ValueError(f'its fields take {s.count} of its {len(body)} bytes')
        return rec

    @staticmethod
    def _open_chunk(body: bytes, ci: ChunkIndex | None
                    ) -> tuple[list[tuple[int, Any]], str | None, str | None]:
        """(records, error, note): the chunk's records when it passes its checks; else why
        not. With its index entry, the index gives compression and sizes (a damaged header
        field loses nothing; ``note`` says it differs), the record only the CRC and data."""
        note = None
        try:
            if ci is not None:
                if len(body) < 28 + ci.compressed_size:
                    return [], 'is shorter than its index says', None
                crc, = struct.unpack_from('<I', body, 24)
                data = body[len(body) - ci.compressed_size:]
                compression, size = ci.compression, ci.uncompressed_size
                own = Chunk.read(ReadDataStream(io.BytesIO(body)))
                if (own.message_start_time, own.message_end_time, own.uncompressed_size,
                        own.compression, len(own.data)) != (
                        ci.message_start_time, ci.message_end_time, ci.uncompressed_size,
                        ci.compression, ci.compressed_size):
                    note = ('its header differs from the index (message times, sizes or '
                            'compression); its records pass their CRC and are read')
            else:
                own = Chunk.read(ReadDataStream(io.BytesIO(body)))
                crc, data = own.uncompressed_crc, own.data
                compression, size = own.compression, own.uncompressed_size
                used = 40 + len(own.compression.encode()) + len(own.data)
                if used != len(body):
                    return [], (f'does not parse (its fields take {used} of {len(body)} '
                                f'bytes)'), None
        except Exception as exc:  # noqa: BLE001 - a header that does not parse
            if ci is None:
                return [], f'does not parse ({_why(exc)})', None
            note = 'its header does not parse; its records pass their CRC and are read'
        if size > (16 << 20) + 1024 * len(data):
            return [], f'claims {size} bytes of records from {len(data)} compressed', note
        try:
            records = _decompress(compression, data, size)
        except Exception as exc:  # noqa: BLE001 - zstd and lz4 raise their own classes
            return [], f'does not decompress ({_why(exc)})', note
        if len(records) != size:
            return [], f'decompresses to {len(records)} bytes, not {size}', note
        if crc and zlib.crc32(records) != crc:
            return [], 'fails its CRC', note
        try:
            return _chunk_records(records), None, note
        except Exception as exc:  # noqa: BLE001
            return [], f'passes its CRC but its records do not parse ({_why(exc)})', note

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Messages in file order (the order they were written)."""
        want = None if topics is None else set(topics)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        in_summary = False
        for rec in self.records():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message) and not in_summary:
                ch = channels.get(rec.channel_id)
                if ch is None or (want is not None and ch.topic not in want):
                    continue
                sc = schemas.get(ch.schema_id)
                yield RecordedMessage(ch.topic, sc.name if sc else '', rec.log_time,
                                      rec.publish_time, rec.sequence, rec.data, ch.id)
            elif type(rec).__name__ == 'DataEnd':
                in_summary = True


def _crc32(buf, start: int, stop: int, step: int = 1 << 20) -> int:
    """CRC-32 of ``buf[start:stop]``, a MiB at a time (not the whole section copied)."""
    crc = 0
    for i in range(start, stop, step):
        crc = zlib.crc32(buf[i:min(i + step, stop)], crc)
    return crc


def _why(exc: BaseException) -> str:
    return f'{type(exc).__name__}: {exc}'.rstrip(': ')


def scan(path: str | os.PathLike, on_message=None, on_damage=None) -> RecordingInfo:
    """Read a whole recording (complete, cut short or damaged) and describe it.

    ``on_message(channel, schema, message)``, if given, is called for every message record
    (with its Channel and Schema records; schema None if it was not read) as it is read:
    one pass over the file for tools that also want the messages (``uam-analyze``).
    ``on_damage(DamagedChunk)``, if given, for every chunk (or region) lost, in file order.
    """
    reader = RecordingReader(path)
    reader.on_damage = on_damage
    info = RecordingInfo(Path(path), False, None, None)
    in_summary = False
    counts = info.message_counts
    for rec in reader.records():
        if type(rec) is Message:            # (most records: first)
            if in_summary:
                continue
            ch = info.channels.get(rec.channel_id)
            topic = ch.topic if ch else f'<channel {rec.channel_id}>'
            counts[topic] = counts.get(topic, 0) + 1
            if info.start_time is None or rec.log_time < info.start_time:
                info.start_time = rec.log_time
            if info.end_time is None or rec.log_time > info.end_time:
                info.end_time = rec.log_time
            if on_message is not None and ch is not None:
                on_message(ch, info.schemas.get(ch.schema_id), rec)
            continue
        name = type(rec).__name__
        if name == 'Header':
            info.header_profile, info.header_library = rec.profile, rec.library
        elif isinstance(rec, Schema):
            info.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            info.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            info.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Statistics):
            info.statistics = rec
        elif name == 'DataEnd':
            in_summary = True
    info.complete = reader.complete
    info.truncated_at = reader.truncated_at
    info.error = reader.error
    info.damage = list(reader.damage)
    info.damaged_chunks = list(reader.damaged_chunks)
    info.lost_regions = list(reader.lost_regions)
    info.chunks = reader.chunks
    info.checks = dict(reader.checks)
    return info


def read_session(path: str | os.PathLike) -> dict[str, Any]:
    """The session description of a recording plus ``cut_short`` (bool)."""
    info = scan(path)
    out = info.session
    out['cut_short'] = info.cut_short
    return out


def time_ordered(messages: Iterable[RecordedMessage], window: int = 5000
                 ) -> Iterator[RecordedMessage]:
    """Messages by log_time (ties in file order), with a reorder window of ``window``.

    The recorder writes in arrival order, which is log_time order except across the topics
    drained in one batch; a window much larger than one batch sorts them completely.
    """
    heap: list[tuple[int, int, RecordedMessage]] = []
    for i, m in enumerate(messages):
        heapq.heappush(heap, (m.log_time, i, m))
        if len(heap) > window:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


def decoded_messages(path: str | os.PathLike, topics: Iterable[str] | None = None
                     ) -> Iterator[tuple[RecordedMessage, Any]]:
    """(message, decoded object) pairs in file order, decoded without ROS (mcap_ros2).

    The decoded objects have the message's fields as attributes (``msg.position``,
    ``msg.header.stamp.sec`` ...), built from the schema text stored in the file.
    """
    from mcap_ros2.decoder import DecoderFactory
    factory = DecoderFactory()
    want = None if topics is None else set(topics)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    in_summary = False
    for rec in RecordingReader(path).records():
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif type(rec).__name__ == 'DataEnd':
            in_summary = True
        elif isinstance(rec, Message) and not in_summary:
            ch = channels.get(rec.channel_id)
            if ch is None or (want is not None and ch.topic not in want):
                continue
            sc = schemas.get(ch.schema_id)
            if sc is None:
                continue
            decode = factory.decoder_for(ch.message_encoding, sc)   # cached per schema
            yield (RecordedMessage(ch.topic, sc.name, rec.log_time, rec.publish_time,
                                   rec.sequence, rec.data, ch.id), decode(rec.data))


# ----------------------------------------------------------------------------- recovery

@dataclass
class RecoveryReport:
    path_in: Path
    path_out: Path
    was_complete: bool
    messages: int
    topics: dict[str, int]
    truncated_at: int | None
    error: str | None
    damage: list[str] = field(default_factory=list)   # the input's failed checks


def recover(path_in: str | os.PathLike, path_out: str | os.PathLike, *,
            compression: str = 'zstd', chunk_size: int = 1 << 20) -> RecoveryReport:
    """Rewrite a recording that lacks its summary (a killed recorder), or a damaged one,
    into a complete one.

    Everything read whole is kept (of a damaged file: every chunk that passes its checks,
    see :class:`RecordingReader`): the session record, schemas, channels (with their QoS
    and type hash metadata) and every message of the complete chunks, with their times and
    sequence numbers. The output gets a fresh ``rosbag2`` metadata record, statistics and
    summary, and a ``uam_recording`` record with ``cut_short: true``,
    ``end_reason: "recovered"``, ``recovered_from``, ``truncated_at`` (bytes) and ``damage``
    (the input's failed checks). A complete, undamaged input is copied the same way and
    keeps its own ``uam_recording`` verdict.
    ``path_out`` may equal ``path_in`` (written to a temporary file, then renamed).
    ``compression`` and ``chunk_size`` (bytes) are those of the output.

    What readers make of a cut-short file (mcap 1.6, mcap-ros2-support 0.6, rosbags 0.11):

    * This module's :class:`RecordingReader` (and :func:`scan`, :func:`decoded_messages`):
      every message of the complete chunks, then it stops and says where and why.
    * ``mcap.reader.NonSeekingReader(f).iter_messages(log_time_order=False)`` and
      ``mcap.stream_reader.StreamReader``: the same messages, then they raise
      (``mcap.exceptions.EndOfFile`` for a cut in the data, ``struct.error`` and others for
      a cut in the summary): catch it. With the default ``log_time_order=True`` it sorts
      everything first and so raises before yielding anything.
    * ``mcap.reader.make_reader`` on a seekable file (a SeekingReader, also what
      ``mcap_ros2.reader.read_ros2_messages`` uses): reads garbage where the footer should
      be and raises (RecordLengthLimitExceeded, UnicodeDecodeError, OSError ...) before
      yielding anything.
    * rosbags (``rosbags.rosbag2.Reader``, ``rosbags.highlevel.AnyReader``): refuses to
      open it (ReaderError "File end magic is invalid."): it needs the footer.

    After recover() all of them read the file.
    """
    path_in, path_out = Path(path_in), Path(path_out)
    same = path_in.resolve() == path_out.resolve() if path_out.exists() else False
    target = path_out
    if same:
        fd, tmp = tempfile.mkstemp(suffix='.mcap', dir=path_out.parent)
        os.close(fd)
        target = Path(tmp)
    reader = RecordingReader(path_in)
    header_library = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: dict[str, dict[str, str]] = {}
    pending_meta: list[Metadata] = []
    writer: SessionWriter | None = None
    chan_map: dict[int, int] = {}
    in_summary = False
    counts: dict[str, int] = {}
    try:
        for rec in reader.records():
            name = type(rec).__name__
            if name == 'Header':
                header_library = rec.library
                writer = SessionWriter(target, compression=compression, chunk_size=chunk_size,
                                       library=header_library or None)
            elif name == 'DataEnd':
                in_summary = True
            elif in_summary:
                continue
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                metadata[rec.name] = dict(rec.metadata)
                if rec.name not in (END_RECORD, ROSBAG2_RECORD):
                    assert writer is not None
                    writer.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Message):
                assert writer is not None
                cid = chan_map.get(rec.channel_id)
                if cid is None:
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        continue  # a message whose channel record was lost: undecodable
                    sc = schemas.get(ch.schema_id)
                    cid = writer.add_topic(
                        ch.topic, sc.name if sc else 'unknown/msg/Unknown',
                        qos_profiles=parse_qos_profiles(ch.metadata.get('offered_qos_profiles')),
                        type_hash=ch.metadata.get('topic_type_hash', ''),
                        definition=sc.data.decode() if sc else '',
                        schema_encoding=sc.encoding if sc else '')
                    chan_map[rec.channel_id] = cid
                writer.write(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                topic = channels[rec.channel_id].topic
                counts[topic] = counts.get(topic, 0) + 1
        if writer is None:
            raise McapError(f'{path_in}: no MCAP header (not a recording, or empty)')
        if reader.complete and not reader.damage:
            end = decode_values(metadata.get(END_RECORD, {}))
            cut = bool(end.get('cut_short', True))
            end.update({'cut_short': cut})
            end.pop('message_count', None)
            end.pop('topic_count', None)
            writer.close(cut_short=cut, end_info=end)
        else:
            writer.close(cut_short=True, end_info={
                'end_reason': 'recovered', 'recovered_from': str(path_in),
                'truncated_at': reader.truncated_at, 'read_error': reader.error,
                'damage': list(reader.damage)})
        if same:
            os.replace(target, path_out)
    except BaseException:
        if writer is not None and not writer.closed:
            writer.abort()
        if same and target.exists():
            target.unlink()
        raise
    return RecoveryReport(path_in, path_out, reader.complete, sum(counts.values()), counts,
                          reader.truncated_at, reader.error, list(reader.damage))
