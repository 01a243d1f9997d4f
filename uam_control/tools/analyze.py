"""uam-analyze: metrics, tables and figures of recorded sessions, from the recordings alone.

``uam-analyze FILE.mcap... [--out DIR] [--no-plots] [--accept-partial] [--animate [--fps N]
[--animation-format gif|mp4|html] [--max-frames N]]``

Each FILE is a session recorded by ``uam-case`` (its recorder: ``uam_control.ros.recorder``).
Nothing but the file is read: the session description (the ``uam_session`` record: case,
controller, mode, the whole parameter set ...) and the recorded topics rebuild the run as a
:class:`uam_control.result.SimResult`, and the metrics are the core's own
(:func:`uam_control.metrics.case_metrics`): for a lockstep session they equal those of the
in-process :func:`uam_sim.simulate.simulate` of the same case, controller and duration
(test/test_analyze.py checks it to 1e-12).

How the run is rebuilt, per tick k (``k = round(stamp / dt)``, header stamps; the
controller state by its column ``k``):

* /joint_states: q (position), qdot (velocity); /motor_states: theta; /contact_wrench: F_e
  (a session over the ros2_control interface, ``interface: ros2_control`` in its record:
  the record's joint-state topic, its ``joints`` as q, qdot and its ``motor_joints`` as
  theta, picked by name, and its wrench topic as F_e);
  /disturbance: the injected force, /base_accel: the hover acceleration (x and z fields);
* /effort_command stamped k: tau; /controller_state (columns named in layout.dim[1].label):
  Xd (X_d), Xr (X_r), u, s, phi_hat, q_ref (q_d);
* X and Xdot: the arm's forward kinematics (``uam_control.arm.FastArm``, the very function the
  plant measures with) of q, qdot, with the arm parameters of the session;
* tau_applied: the plant's saturation ``tau_max tanh(tau / tau_max)`` with the session's
  torque limits. In real time the plant applies the newest command it has (zero-order
  hold): tau_applied of tick k is then the effort the plant reports in /joint_states of
  tick k+1, and tau the command it was made of (the command held before if its saturation
  is that torque, else the newest one stamped <= k whose saturation it is: several
  commands beyond the limit saturate to the same torque, and then which one the plant had is
  not observable, but it is saturated either way; the last tick's, logged but never applied, is not observable: the
  previous tick's is held; a tick whose applied torque is no command's saturation is one
  of the plant's safe torque, its command watchdog having expired: tau is then the inverse
  of the saturation, and the ticks are counted in ``meta['safe_torque_ticks']``); ticks without a controller state hold the previous one (as the plant's
  log does). The recording holds every controller state published; the plant's own npz log
  (``log_npz``) only those its depth-10 subscription kept, which under real-time load is
  fewer, so the two differ in real time. The command latency is measured sent to sent
  (publish times of /joint_states k, or of /clock k in older recordings, and of
  /effort_command k); the plant's log measures state sent to command received.

A message recorded twice for a tick (a lockstep re-send) counts once (the first). The run
is analysed over its complete ticks: from the first tick that has every message to the last
before a tick that lacks one.

Cut short: a session is reported cut short when its file has no summary (the recorder was
killed: read up to its last complete chunk, as :class:`uam_control.mcap_io.RecordingReader`
does), when its recorder marked it so (``uam_recording``: the run ended without the plant's
``done``, e.g. interrupted), or when it has fewer complete ticks than the session's
duration asks. It is analysed all the same, over what it has.

Damaged: a file that has its summary (its recorder finished) but fails a check (bits
flipped, a block overwritten: a chunk fails its CRC or does not decompress or parse, the
summary fails its CRC, the data section fails DataEnd's CRC, the session record differs
from its checksum, a record does not parse: :class:`uam_control.mcap_io.RecordingReader`)
is not a cut-short one. Every chunk that passes is read, through the summary's chunk index
(past a bad chunk: the chunks after it are read too), and the report says what failed and
what was lost, per topic: the messages (the lost chunks' message indexes, else the
summary's statistics) and, on the per-tick topics, the ticks (between the ticks read before
and after the lost chunks). Without ``--accept-partial`` that report goes to stderr, nothing
is written and the exit status is 6; with it the session is analysed over its complete
ticks as above (up to the first tick lost), its row marked ``damaged`` (with ``damage`` and
``lost``), its name in the tables ``<controller> (DAMAGED: n of N ticks)`` (never the plain
name, so never in the comparison with the paper), and a ``Damaged:`` line in metrics.md.
A damaged session whose record is not to be trusted (it fails its checksum) says so: its
parameters, and so its metrics, may be altered.

Writes to ``--out`` (default ``results/uam-analyze``): ``metrics.md``, ``metrics.csv``,
``metrics.json`` (one row per session: case, controller, mode, processes, ticks, cut short,
the run's speed and real-time figures, every metric), the paper's figures per case
(``figures/``, :func:`uam_control.plots.plot_case` with every controller of the case) and,
when case 2 was recorded with all three controllers, the comparison with the paper
(``reduction.md``, ``reduction.json``). With ``--animate``, an animation per session
(``animations/<case>_<controller>.gif``, :func:`write_animations`: the arm, the target and
its tether, X_d, X_r, X and F_e, drawn with the session's own parameters). Prints the
tables, what was cut short and the time taken.

Exit status: 0 done (also for a session cut short, and for a damaged one with
``--accept-partial``); 2 bad input (a file that is missing, not an MCAP file, or not a
session of this stack, or without one complete tick), with one message per such file and
nothing written; 2 also for ``--animation-format mp4`` without ffmpeg, before anything is
read; 6 (``interface.EXIT_DAMAGED``) a damaged recording without ``--accept-partial``
(nothing written), or one of which nothing can be analysed even with it (the others are).
Bad input wins over damage.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import gc
import json
import os
import sys
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from uam_control import cdr, mcap_io
from uam_control.config import CASES
from uam_control.ros.interface import EXIT_DAMAGED, STATUS_CONFLICT

METRIC_KEYS = ('rmse_x', 'rmse_z', 'std_x', 'std_z')

#: Topics with one message per tick, stamped with the tick (header or clock).
PER_TICK_TOPICS = ('/clock', '/joint_states', '/motor_states', '/contact_wrench', '/ee_accel',
                   '/disturbance', '/base_accel', '/reference', '/disturbance_estimate',
                   '/effort_command', '/controller_state',
                   '/ground_truth/joint_states', '/ground_truth/motor_states',
                   '/ground_truth/contact_wrench', '/odometry', '/imu')
#: The plant's truth, recorded when its sensors are not exact (config sensing): the metrics
#: are computed on it, the measured topics become q_meas, qdot_meas, F_e_meas.
_TRUTH = ('/ground_truth/joint_states', '/ground_truth/motor_states', '/ground_truth/contact_wrench')
#: What the SimResult is rebuilt from: needed at every tick (lockstep) ...
_REQUIRED = ('/joint_states', '/motor_states', '/contact_wrench', '/disturbance', '/base_accel',
             '/effort_command', '/controller_state')
#: ... of which the plant's own (the controller's may skip ticks in real time).
_PLANT = _REQUIRED[:5]
_CTRL_COLUMNS = {'Xd': 'X_d', 'Xr': 'X_r', 'u': 'u', 's': 's', 'phi_hat': 'phi_hat'}


class AnalysisError(ValueError):
    """A file that cannot be analysed: missing, not an MCAP file, not one of our sessions,
    or without a complete tick. The message names the file."""


class DamagedFile(AnalysisError):
    """A damaged recording (it fails its checks: :class:`uam_control.mcap_io.RecordingReader`)
    of which nothing can be analysed; ``damage`` lists what failed."""

    def __init__(self, message: str, damage: Sequence[str]):
        super().__init__(message)
        self.damage = list(damage)


@dataclass
class SessionAnalysis:
    """One recorded session, rebuilt and measured (see :func:`load_session`)."""
    path: Path
    session: dict[str, Any]            # the uam_session record
    end: dict[str, Any]                # the uam_recording record ({} when missing)
    complete: bool                     # the file has its summary
    result: Any                        # SimResult over the complete ticks
    metrics: dict[str, float]          # case_metrics(result) ({} if it failed)
    metrics_error: str | None
    ticks: int                         # complete ticks analysed
    first_tick: int
    expected_ticks: int | None         # what the session's duration asks
    cut_short: bool
    cut_reasons: list[str]
    counts: dict[str, int]             # messages recorded per topic
    duplicates: dict[str, int]         # per-tick topics: messages of a tick already had
    run: dict[str, Any]                # mode, processes, speed, real-time counts ...
    file_size: int
    messages: int
    seconds: float = 0.0               # time taken by load_session
    warnings: list[str] = field(default_factory=list)
    #: the file fails its checks (a chunk, the summary, the session record ...: ``damage``,
    #: one sentence each); ``lost``: per topic the messages lost and, on the per-tick topics,
    #: the ticks ([first, last] ranges; last None: to the end)
    damage: list[str] = field(default_factory=list)
    lost: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def damaged(self) -> bool:
        return bool(self.damage)

    @property
    def case(self) -> str:
        return self.result.case

    @property
    def controller(self) -> str:
        return self.result.controller


# ----------------------------------------------------------------------------- reading

_NAN3 = (float('nan'),) * 3
#: per-tick topics whose value is a JointState's (position, velocity, effort), 3 joints
_JOINT_TOPICS = frozenset({'/joint_states', '/motor_states', '/effort_command',
                           '/ground_truth/joint_states', '/ground_truth/motor_states'})
#: per-tick topics read as a fixed number of floats: (force x, z), (linear acceleration
#: x, z), (position, orientation w x y z)
_FLOAT_WIDTH = {'/contact_wrench': 2, '/disturbance': 2, '/ground_truth/contact_wrench': 2,
                '/base_accel': 2, '/odometry': 7}
#: per-tick topics whose publish time the run figures take
_PUBLISH_TOPICS = frozenset({'/clock', '/joint_states', '/effort_command'})


class _Store:
    """One per-tick topic as it is read: per message, in file order, its tick, its values
    (float64, flat), a JointState's field lengths and the publish time, in typed arrays.

    A 30-minute session has 1.8 million ticks. Kept as a dict of tuples per topic they took
    about 3.9 KB a tick (6.8 GB); here they take the bytes of their floats, some 0.5 KB a
    tick. :meth:`column` keeps the first message of each tick, as the analysis always has.
    """
    __slots__ = ('width', 'ticks', 'rows', 'lens', 'publish', 'derived')

    def __init__(self, width: int, joint: bool = False, publish: bool = False,
                 derived: bool = False):
        self.width = width                  # floats a message (None: from the first)
        self.ticks = array('q')
        self.rows = array('d')
        self.lens = array('h') if joint else None       # a JointState's 3 field lengths
        self.publish = array('q') if publish else None
        self.derived = derived              # filled from another topic's messages

    def add(self, k: int, row=(), publish: int = 0) -> None:
        _check_tick(k)
        if self.width is None:
            self.width = len(row)
        elif len(row) != self.width:
            raise ValueError(f'{len(row)} values where the first message had {self.width}')
        if isinstance(row, np.ndarray):
            self.rows.frombytes(np.ascontiguousarray(row, dtype=float).tobytes())
        else:
            self.rows.extend(row)
        self._tick(k, publish)

    def add_joints(self, k: int, fields, publish: int = 0) -> None:
        """A JointState's (position, velocity, effort): a field of another length than 3
        keeps its length (which the analysis reports) and no values."""
        _check_tick(k)
        lens = [len(f) for f in fields]
        if len(lens) != 3:
            raise ValueError(f'{len(lens)} joint fields, not 3')
        row = [x for f, n in zip(fields, lens) for x in (f if n == 3 else _NAN3)]
        self.rows.extend(row)
        self.lens.extend(min(n, 32767) for n in lens)
        self._tick(k, publish)

    def _tick(self, k: int, publish: int) -> None:
        if self.publish is not None:
            self.publish.append(publish)
        self.ticks.append(k)

    def column(self) -> tuple['_Column', int]:
        """(the first message of each tick, the messages of a tick already had)."""
        n = len(self.ticks)
        ticks = np.frombuffer(self.ticks, dtype=np.int64) if n else np.empty(0, np.int64)
        keys, first = np.unique(ticks, return_index=True)
        width = self.width or 0
        rows = lens = publish = None
        if width:
            rows = (np.frombuffer(self.rows, dtype=float) if n else np.empty(0)).reshape(n, width)[first]
        if self.lens is not None:
            lens = (np.frombuffer(self.lens, dtype=np.int16) if n else
                    np.empty(0, np.int16)).reshape(n, 3)[first]
        if self.publish is not None:
            publish = (np.frombuffer(self.publish, dtype=np.int64) if n else
                       np.empty(0, np.int64))[first]
        return _Column(keys, rows, lens, publish), n - len(keys)


def _check_tick(k: int) -> None:
    """(Before anything of a message is kept: its parts stay in step.)"""
    if not -(1 << 63) <= k < (1 << 63):
        raise ValueError(f'tick {k} out of range')


@dataclass
class _Column:
    """A per-tick topic: its ticks (sorted, each once), the values of each (rows), a
    JointState's field lengths (lens: position, velocity, effort), the publish times."""
    keys: np.ndarray
    rows: np.ndarray | None = None
    lens: np.ndarray | None = None
    publish: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.keys)

    def find(self, ticks) -> tuple[np.ndarray, np.ndarray]:
        """(which of ``ticks`` it has, the row of each: valid where it has it)."""
        ticks = np.asarray(ticks, dtype=np.int64)
        if not len(self.keys):
            return np.zeros(ticks.shape, bool), np.zeros(ticks.shape, np.intp)
        i = np.minimum(np.searchsorted(self.keys, ticks), len(self.keys) - 1)
        return self.keys[i] == ticks, i

    def has(self, k: int) -> bool:
        return bool(self.find([k])[0][0])

    def at(self, ticks) -> np.ndarray:
        """The rows of ``ticks``, every one of which it has."""
        have, i = self.find(ticks)
        assert have.all()
        return i

    def field(self, i: np.ndarray, which: int) -> tuple[np.ndarray, np.ndarray]:
        """A JointState field (0 position, 1 velocity, 2 effort) at rows ``i``: (values,
        whether each has 3)."""
        return self.rows[i, 3 * which:3 * which + 3], self.lens[i, which] == 3


class _Collector:
    """Per topic and tick, the values a SimResult needs (:meth:`columns`)."""

    def __init__(self, dt_ns: int, ros2_control: Mapping[str, Any] | None = None):
        from mcap_ros2.decoder import DecoderFactory
        self.factory = DecoderFactory()
        #: the fields of a message: cdr's fixed-layout readers, else the general decoder
        self.read = cdr.Readers(self._decode)
        self.dt_ns = dt_ns
        #: a session over the ros2_control interface (its record's ``ros2_control``): its
        #: topics are read as the native ones (the wrench as /contact_wrench), and its joint
        #: states, every joint by name, as /joint_states (joints 1..3) and /motor_states
        self.alias: dict[str, str] = {}
        self.joint_names = self.motor_names = None
        if ros2_control:
            self.alias = {ros2_control['wrench_topic']: '/contact_wrench',
                          ros2_control['joint_states_topic']: '/joint_states'}
            self.joint_names = list(ros2_control['joints'])
            self.motor_names = list(ros2_control['motor_joints'])
        #: per per-tick topic, what is read of its messages (:meth:`columns`: by tick)
        self.stores: dict[str, _Store] = {
            t: _Store(9 if t in _JOINT_TOPICS else
                      None if t == '/controller_state' else _FLOAT_WIDTH.get(t, 0),
                      joint=t in _JOINT_TOPICS, publish=t in _PUBLISH_TOPICS,
                      derived=t == '/motor_states' and bool(ros2_control))
            for t in PER_TICK_TOPICS}
        self.duplicates: dict[str, int] = {}
        self.off_grid: dict[str, int] = {}
        self.labels: dict[str, str] = {}
        self.plant_status: list[dict[str, float]] = []
        self.run_status: list[str] = []
        self.algorithm = ''
        self.errors: list[str] = []
        #: per topic, the stretches lost to damaged chunks, in file order: [tick before (the
        #: last read), tick after (the first read after; None until one is), messages lost
        #: (from the chunks' message indexes; None if one is unreadable)]
        self.gaps: dict[str, list[list]] = {}
        self._open: dict[str, list] = {}
        self._last: dict[str, int] = {}
        self.lost_messages: dict[str, int | None] = {}

    def damaged_chunk(self, chunk) -> None:
        """A chunk lost (mcap_io.scan's on_damage, in file order between the messages
        before and after it): a gap opens on each topic it held."""
        held = {self.alias.get(t, t): n for t, n in chunk.messages.items()}
        unknown = not held or any(t.startswith('<') for t in held)    # which topics: not known
        for topic, n in held.items():
            if not topic.startswith('<'):
                had = self.lost_messages.get(topic, 0)
                self.lost_messages[topic] = None if had is None or n is None else had + n
        topics = set(PER_TICK_TOPICS) if unknown else set(held) & set(PER_TICK_TOPICS)
        for topic in topics:
            n = held.get(topic) if not unknown else None
            gap = self._open.get(topic)
            if gap is None:
                gap = self._open[topic] = [self._last.get(topic), None, n]
                self.gaps.setdefault(topic, []).append(gap)
            else:
                gap[2] = None if gap[2] is None or n is None else gap[2] + n

    def _seen(self, topic: str, k: int) -> None:
        gap = self._open.pop(topic, None)
        if gap is not None:
            gap[1] = k
        self._last[topic] = k

    def tick(self, topic: str, ns: int) -> int | None:
        k, rem = divmod(ns + self.dt_ns // 2, self.dt_ns)
        if abs(rem - self.dt_ns // 2) > 1000:   # more than 1 us off the tick grid
            self.off_grid[topic] = self.off_grid.get(topic, 0) + 1
        return int(k)

    def __call__(self, channel, schema, rec) -> None:
        topic = self.alias.get(channel.topic, channel.topic)
        try:
            if topic in self.stores:
                self._per_tick(topic, channel, schema, rec)
            elif topic == '/plant_status':
                labels, data = self.read(channel, schema, rec.data)
                cols = labels[1].split(',') if len(labels) > 1 else []
                self.plant_status.append(dict(zip(cols, map(float, data))))
            elif topic == '/run_status':
                self.run_status.append(self._decode(channel, schema, rec.data).data)
        except Exception as exc:  # noqa: BLE001 - a message we cannot read: say so, go on
            if len(self.errors) < 5:
                self.errors.append(f'{topic}: undecodable message ({type(exc).__name__}: {exc})')

    def _decode(self, channel, schema, data: bytes):
        if schema is None:
            raise ValueError('no schema')
        return self.factory.decoder_for(channel.message_encoding, schema)(data)

    def _per_tick(self, topic, channel, schema, rec) -> None:
        store = self.stores[topic]
        if topic == '/controller_state':
            labels, data = self.read(channel, schema, rec.data)
            label = labels[1]
            cols = self.labels.setdefault(topic, label)
            if label != cols:
                raise ValueError(f'columns changed: {label!r} after {cols!r}')
            index = self._columns(label)
            k = int(round(data[index['k'][0]]))
            self._seen(topic, k)
            self.algorithm = self.algorithm or labels[0]
            store.add(k, data)
            return
        k = self.tick(topic, cdr.stamp_ns(rec.data))
        self._seen(topic, k)
        if topic == '/joint_states' and self.joint_names is not None:
            msg = self.read(channel, schema, rec.data)
            joints, motors = _by_name(msg, self.joint_names), _by_name(msg, self.motor_names)
            store.add_joints(k, joints, rec.publish_time)
            self.stores['/motor_states'].add_joints(k, motors)
        elif store.lens is not None:
            store.add_joints(k, self.read(channel, schema, rec.data)[1:], rec.publish_time)
        elif store.width:
            store.add(k, self.read(channel, schema, rec.data), rec.publish_time)
        else:
            store.add(k, (), rec.publish_time)       # only its presence counts

    def columns(self) -> dict[str, _Column]:
        """The per-tick topics by tick, the first message of each (the messages of a tick
        already had are counted in ``duplicates``); what was read is freed as it goes."""
        out = {}
        for topic in PER_TICK_TOPICS:
            store = self.stores.pop(topic)
            out[topic], again = store.column()
            if again and not store.derived:
                self.duplicates[topic] = again
        return out

    _col_cache: dict[str, dict[str, list[int]]] = {}

    @classmethod
    def _columns(cls, label: str) -> dict[str, list[int]]:
        """``'k,t,X_d.x,X_d.z,...'`` -> {'k': [0], 't': [1], 'X_d': [2, 3], ...}."""
        if label not in cls._col_cache:
            out: dict[str, list[int]] = {}
            for i, c in enumerate(label.split(',')):
                out.setdefault(c.split('.', 1)[0], []).append(i)
            cls._col_cache[label] = out
        return cls._col_cache[label]


def _by_name(msg, names: Sequence[str]) -> tuple[list, list, list]:
    """(position, velocity, effort) of the joints ``names`` of a JointState (its fields as
    cdr.joint_state gives them), in that order (a joint it lacks: no values, which the
    analysis reports as a wrong length)."""
    name, position, velocity, effort = msg
    where = {n: i for i, n in enumerate(name)}
    if not all(n in where for n in names):
        return [], [], []
    idx = [where[n] for n in names]
    return tuple([f[i] for i in idx] if len(f) == len(name) else []
                 for f in (position, velocity, effort))


def _session_config(path: Path, session: Mapping[str, Any]):
    """The Config a session ran with (see :func:`_session_config_filled`)."""
    return _session_config_filled(path, session)[0]


def _session_config_filled(path: Path, session: Mapping[str, Any]):
    """(the Config a session ran with, the names of the parameters it lacked and that took
    this version's defaults)."""
    from uam_control.config import ConfigError, from_dict
    params = session.get('parameters')
    if not isinstance(params, dict) or not session.get('case'):
        raise AnalysisError(
            f'{path}: not a session of this stack: its uam_session record has no case and '
            f'parameters (record sessions with uam-case, or give the recorder '
            f'session_metadata with them)')
    try:
        return from_dict(params), []
    except ConfigError as exc:
        if not str(exc).startswith('missing parameter '):
            raise AnalysisError(f'{path}: the session parameters are not valid: {exc}') from None
    # Recorded by an older version, before parameters that were added since: they take this
    # version's defaults (a parameter is added with the default that keeps what was before).
    from uam_control.config import load_config, to_dict
    filled: list[str] = []
    try:
        return from_dict(_fill_missing(params, to_dict(load_config()), '', filled)), filled
    except ConfigError as exc:
        raise AnalysisError(f'{path}: the session parameters are not valid: {exc}') from None


def _fill_missing(given: Mapping[str, Any], defaults: Mapping[str, Any], prefix: str,
                  filled: list[str]) -> dict[str, Any]:
    """``given`` with what it lacks of ``defaults`` added (nested), the names added in
    ``filled``."""
    out = dict(given)
    for key, value in defaults.items():
        name = f'{prefix}.{key}' if prefix else key
        if key not in out:
            out[key] = value
            filled.append(name)
        elif isinstance(value, Mapping) and isinstance(out[key], Mapping):
            out[key] = _fill_missing(out[key], value, name, filled)
    return out


@contextlib.contextmanager
def _cyclic_gc_paused():
    """No cyclic garbage collection while a session loads. The load kept some ten objects
    per message (20 million messages in a 30-minute session; the typed arrays of
    :class:`_Store` keep few now), none in a reference cycle, and each collection of the
    oldest generation walked them all: with it on, the collector took most of a 30-minute
    session's load (84 % of the samples py-spy took). Reference counting still frees
    everything as before; the collector's state is restored after."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def load_session(path: str | os.PathLike) -> SessionAnalysis:
    """Read one recorded session and rebuild its run (see the module docstring).

    Raises AnalysisError for a file that is missing, not an MCAP file, not a session of this
    stack, or without one complete tick; DamagedFile (an AnalysisError) when the file is
    damaged and that is why. A damaged file that can be analysed is, over what it has
    (``damaged``, ``damage``, ``lost``; ``cut_short``).
    """
    try:
        with _cyclic_gc_paused():
            return _load_session(path)
    except DamagedFile:
        raise
    except AnalysisError as exc:
        try:
            info = mcap_io.scan(path)
        except OSError:
            raise exc from None
        if not info.damaged:
            raise
        raise DamagedFile(f'{exc}; the file is damaged ({_count(len(info.damage), "check")} '
                          f'failed)', info.damage) from None


def _count(n: int, what: str) -> str:
    return f'{n} {what}' + ('' if n == 1 else 's')


def _load_session(path: str | os.PathLike) -> SessionAnalysis:
    from uam_control.metrics import case_metrics
    from uam_control.result import SimResult
    from uam_control.arm import ArmModel, FastArm
    from uam_control.kernels import saturate_array as saturate

    t0 = time.perf_counter()
    path = Path(path)
    if not path.is_file():
        raise AnalysisError(f'{path}: no such file')
    try:
        with open(path, 'rb') as f:
            magic = f.read(8)
    except OSError as exc:
        raise AnalysisError(f'{path}: cannot read: {exc.strerror or exc}') from None
    if magic != mcap_io.MAGIC and not mcap_io.scan(path).complete:
        # (a finished file whose leading magic is damaged is read on, as damaged)
        raise AnalysisError(f'{path}: not an MCAP file')
    # The session record comes first: read it before the messages (to know dt).
    session = _first_session_record(path)
    cfg, filled = _session_config_filled(path, session)
    dt = cfg.simulation.dt
    dt_ns = int(round(dt * 1e9))
    col = _Collector(dt_ns, session.get('ros2_control')
                     if session.get('interface') == 'ros2_control' else None)
    try:
        info = mcap_io.scan(path, on_message=col, on_damage=col.damaged_chunk)
    except OSError as exc:
        raise AnalysisError(f'{path}: cannot read: {exc.strerror or exc}') from None
    if info.header_profile == '':
        raise AnalysisError(f'{path}: not an MCAP recording ({info.error})')
    end = mcap_io.decode_values(info.metadata.get(mcap_io.END_RECORD, {}))
    mode = session.get('mode', 'lockstep')
    realtime = mode == 'realtime'
    v = col.columns()

    # the complete ticks: from the first with every message to the last before a gap
    need = _PLANT if realtime else _REQUIRED
    truth = all(len(v[t]) for t in _TRUTH)
    if truth:
        need = need + _TRUTH
    common = v[need[0]].keys
    for t in need[1:]:
        common = np.intersect1d(common, v[t].keys, assume_unique=True)
    if realtime and len(v['/effort_command']):
        # the command applied at a tick is the newest stamped <= it: none before the first
        common = common[common >= v['/effort_command'].keys[0]]
    elif realtime:
        common = common[:0]
    lacking = [t for t in need if not len(v[t])]
    if not len(common):
        raise AnalysisError(f'{path}: no complete tick recorded' + (
            f' (no messages on {", ".join(lacking)})' if lacking else ''))
    gap = np.flatnonzero(np.diff(common) != 1)
    k0 = int(common[0])
    k = int(common[gap[0]] if len(gap) else common[-1])
    ticks = np.arange(k0, k + 1)
    M = len(ticks)

    def joint_field(topic, which, name):
        c = v[topic]
        values, whole = c.field(c.at(ticks), which)
        if not whole.all():
            raise AnalysisError(f'{path}: {name}: expected 3 values per message')
        return values

    def floats(topic):
        return v[topic].rows[v[topic].at(ticks)]

    measured = {}
    joints_topic = '/joint_states'
    q = joint_field('/joint_states', 0, '/joint_states position')
    qdot = joint_field('/joint_states', 1, '/joint_states velocity')
    F_e = floats('/contact_wrench')
    if truth:
        measured = {'q_meas': q, 'qdot_meas': qdot, 'F_e_meas': F_e}
        joints_topic = '/ground_truth/joint_states'
        q = joint_field(joints_topic, 0, '/joint_states position')
        qdot = joint_field(joints_topic, 1, '/joint_states velocity')
        theta = joint_field('/ground_truth/motor_states', 0, '/motor_states position')
        F_e = floats('/ground_truth/contact_wrench')
    else:
        theta = joint_field('/motor_states', 0, '/motor_states position')
    disturbance = floats('/disturbance')
    base_accel = floats('/base_accel')

    fast = FastArm(ArmModel(cfg.arm))
    X = np.empty((M, 2))
    Xdot = np.empty((M, 2))
    for i, (a, b) in enumerate(zip(q.tolist(), qdot.tolist())):
        Xi, Xdi = fast.terms(a[0], a[1], a[2], b[0], b[1], b[2], 0.0, 0.0)[2:4]
        X[i], Xdot[i] = Xi, Xdi

    tau_max = np.array(cfg.transmission.torque_limit)
    cmds = v['/effort_command']
    # every command's effort, and whether it has 3
    cmd_effort, cmd_whole = cmds.field(np.arange(len(cmds)), 2)
    cmd_effort = np.ascontiguousarray(cmd_effort)
    joints = v[joints_topic]

    def command(m):
        if not cmd_whole[m]:
            raise AnalysisError(f'{path}: /effort_command: expected 3 efforts per message')
        return cmd_effort[m]

    tau = np.empty((M, 3))
    tau_applied = np.empty((M, 3))
    safe_ticks = 0
    if not realtime:
        cmd_rows = cmds.at(ticks)
    if not realtime and truth:
        # actuators with a delay or a torque-constant error (config actuation): the torque
        # applied over [t_k, t_k+1) is the effort the plant reports at tick k+1; the last
        # tick's is not observable, the one before is held
        have_next, nxt = joints.find(ticks + 1)
        nxt_effort, nxt_whole = joints.field(nxt, 2)
        nxt_whole &= have_next
        for i in range(M):
            tau[i] = command(cmd_rows[i])
            tau_applied[i] = nxt_effort[i] if nxt_whole[i] else (
                tau_applied[i - 1] if i > 0 else saturate(tau[i], tau_max))
    elif not realtime:
        for i in range(M):
            tau[i] = command(cmd_rows[i])
            tau_applied[i] = saturate(tau[i], tau_max)
    else:
        newest_of = np.searchsorted(cmds.keys, ticks, side='right') - 1
        nxt_effort, nxt_whole = joints.field(joints.at(ticks[1:]), 2)
        nxt_rows = nxt_effort.tolist()
        saturated: dict[int, tuple | None] = {}

        def fits(m, applied):
            s = saturated.get(m, ...)
            if s is ...:
                if len(saturated) > 4096:
                    saturated.clear()
                s = saturated[m] = (tuple(saturate(cmd_effort[m], tau_max).tolist())
                                    if cmd_whole[m] else None)
            return s == applied
        held = -1                    # the command identified last
        for i in range(M):
            n = int(newest_of[i])
            newest = command(n)
            if i < M - 1 and nxt_whole[i]:
                applied = tuple(nxt_rows[i])
                tau_applied[i] = applied
                tau[i] = newest
                if truth:
                    # actuators with errors: which command produced the torque is not
                    # identifiable from the recording; the newest is taken
                    continue
                # The plant's choice only moves forward; where several commands saturate to
                # the same torque (beyond the limit tanh is 1.0 in floating point) the one
                # held is taken if it fits (a late command is held), else the newest that does.
                if 0 <= held <= n and fits(held, applied):
                    m = held
                else:
                    m = next((m for m in range(n, max(held, n - 50, 0) - 1, -1)
                              if fits(m, applied)), None)
                if m is not None:
                    held = m
                    tau[i] = cmd_effort[m]
                else:
                    # no command's saturation: the plant's own safe torque (its command
                    # watchdog expired, uam_sim.safety); the torque it was is the inverse
                    # of the saturation (exact to rounding below the limit)
                    safe_ticks += 1
                    ratio = np.clip(np.array(applied) / tau_max, -1.0, 1.0)
                    with np.errstate(divide='ignore'):
                        tau[i] = tau_max * np.arctanh(ratio)
            else:
                # the last tick's command is logged, not applied: nothing observable says
                # which the plant had; the previous tick's is held
                tau[i] = tau[i - 1] if i > 0 else newest
                tau_applied[i] = saturate(tau[i], tau_max)

    states = v['/controller_state']
    label = col.labels.get('/controller_state', '')
    cols = _Collector._columns(label) if label else {}
    missing_cols = [c for c in list(_CTRL_COLUMNS.values()) + ['q_d'] if c not in cols]
    if missing_cols:
        raise AnalysisError(f'{path}: /controller_state has no columns {", ".join(missing_cols)} '
                            f'(columns: {label!r})')
    have_state, state_row = states.find(ticks)
    if not have_state.any():
        raise AnalysisError(f'{path}: no /controller_state within the complete ticks')
    # a tick without one holds the one before (the first, until there is one)
    idx = np.where(have_state, np.arange(M), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = int(np.argmax(have_state))
    rows = states.rows[state_row[idx]]
    ctrl = {name: rows[:, cols[src]] for name, src in _CTRL_COLUMNS.items()}
    q_ref = rows[:, cols['q_d']]

    case = session['case']
    controller = session.get('controller') or col.algorithm
    if col.algorithm and controller != col.algorithm:
        raise AnalysisError(f'{path}: the session says controller {controller!r}, the recorded '
                            f'/controller_state {col.algorithm!r}')
    meta = {'case': case, 'controller': controller, 'dt': dt, 'seed': cfg.disturbance.seed,
            'torque_limit': list(cfg.transmission.torque_limit), 'mode': mode,
            'processes': session.get('processes'), 'ticks': M, 'first_tick': int(k0),
            'sim_time': (M - 1) * dt, 'recording': str(path)}
    if realtime:
        meta['safe_torque_ticks'] = safe_ticks
    have_pose, pose_row = v['/odometry'].find(ticks)
    if have_pose.all():
        # the coupled aircraft: the vehicle's position and attitude at every tick, as
        # simulate(engine='uam') gives them in meta['vehicle']
        pose = v['/odometry'].rows[pose_row]
        meta['vehicle'] = {'position': pose[:, 0:3], 'quaternion': pose[:, 3:7]}
    result = SimResult(case=case, controller=controller, t=ticks * dt, X=X, Xdot=Xdot,
                       Xd=ctrl['Xd'], Xr=ctrl['Xr'], u=ctrl['u'], tau=tau,
                       tau_applied=tau_applied, F_e=F_e, q=q, qdot=qdot, theta=theta,
                       q_ref=q_ref, disturbance=disturbance, base_accel=base_accel,
                       phi_hat=ctrl['phi_hat'], s=ctrl['s'], meta=meta, **measured)
    metrics_error = None
    try:
        metrics = case_metrics(result)
    except ValueError as exc:
        metrics, metrics_error = {}, str(exc)

    # cut short?
    expected = session.get('ticks')
    expected = int(expected) if isinstance(expected, (int, float)) else None
    reasons = []
    lost = _lost(col, info, expected)
    if info.damaged:
        reasons.append(f'the file is damaged ({_count(len(info.damage), "check")} failed'
                       + (f'; {_count(len(info.damaged_chunks), "chunk")} of '
                          f'{len(info.damaged_chunks) + info.chunks} lost'
                          if info.damaged_chunks else '; no chunk lost')
                       + (f'; {len(info.lost_regions)} stretch'
                          f'{"" if len(info.lost_regions) == 1 else "es"} of the data section '
                          f'unread' if info.lost_regions else '') + ')')
    if not info.complete:
        reasons.append(f'the file has no summary (its recorder did not finish); read up to '
                       f'byte {info.truncated_at} of {path.stat().st_size} ({info.error})')
    elif end and end.get('cut_short', True):
        status = end.get('run_status')
        reasons.append(f"the recorder marked it cut short (end: {end.get('end_reason')}; run "
                       f"status: {status if status else 'no done'})")
    elif not end:
        reasons.append('the file has no uam_recording end record')
    if expected is not None and M < expected:
        reasons.append(f'{M} of {expected} ticks complete ({(M - 1) * dt:.3f} of '
                       f'{(expected - 1) * dt:.3f} s)')
    if k0 > 0:
        reasons.append(f'starts at tick {k0}, not 0')
    # a run that ends (or is cut) mid-tick leaves some topics one tick ahead; more is a gap
    beyond = [t for t in need if len(v[t]) and v[t].keys[-1] > k + 1]
    if beyond:
        lack = [t for t in need if not v[t].has(k + 1)]
        reasons.append(f'tick {k + 1} lacks {", ".join(lack)}, but {", ".join(beyond)} '
                       f'go on to later ticks (messages lost)')
    warnings = list(col.errors)
    if filled:
        by = session.get('git_commit') or session.get('package_version') or 'an older version'
        warnings.append(f'the session (recorded by {str(by)[:12]}) lacks {_count(len(filled), "parameter")} '
                        f'of this version, analysed with their defaults: {", ".join(filled)}')
    if col.off_grid:
        warnings.append('stamps off the tick grid: ' + ', '.join(
            f'{t} {n}' for t, n in sorted(col.off_grid.items())))
    if col.duplicates:
        warnings.append('messages of a tick recorded again (re-sent), counted once: ' + ', '.join(
            f'{t} {n}' for t, n in sorted(col.duplicates.items())))

    run = _run_figures(session, col, v, ticks, dt, realtime, M)
    # real time: a conflict the run went on with (a publisher not the run's own matched)
    conflicts = [x for x in col.run_status if x.startswith(STATUS_CONFLICT + ' ')]
    run['conflicts'] = conflicts
    warnings += [f'{x} (the run went on)' for x in conflicts]
    ends = [x for x in col.run_status if x == 'done' or x.startswith('failed')]
    run.update(ticks=M, expected_ticks=expected, cut_short=bool(reasons),
               run_status=end['run_status'] if 'run_status' in end else
               ('done' if 'done' in ends else (ends[-1] if ends else None)))
    return SessionAnalysis(
        path=path, session=session, end=end, complete=info.complete, result=result,
        metrics=metrics, metrics_error=metrics_error, ticks=M, first_tick=int(k0),
        expected_ticks=expected, cut_short=bool(reasons), cut_reasons=reasons,
        counts=dict(sorted(info.message_counts.items())), duplicates=dict(col.duplicates),
        run=run, file_size=path.stat().st_size, messages=sum(info.message_counts.values()),
        seconds=time.perf_counter() - t0, warnings=warnings, damage=list(info.damage), lost=lost)


def _lost(col: _Collector, info: mcap_io.RecordingInfo, expected: int | None
          ) -> dict[str, dict[str, Any]]:
    """Per topic, what the damaged chunks took: ``messages`` (their message indexes, else
    the summary's statistics less what was read; None if neither says) and, on the per-tick
    topics, ``ticks``: [first, last] ranges, between the ticks read before and after each
    stretch of lost chunks (at the start or the end of the file, as many ticks as messages
    lost; ``last`` None where that is not known: to the end)."""
    exists = {col.alias.get(t, t) for t in (*info.message_counts, *(info.expected_counts or {}))}
    by_stats = {col.alias.get(t, t): n for t, n in info.lost_counts.items()}
    out: dict[str, dict[str, Any]] = {}
    for topic in sorted((set(col.lost_messages) | set(col.gaps) | set(by_stats)) & exists):
        n = col.lost_messages.get(topic)
        if n is None:
            n = by_stats.get(topic)
        entry: dict[str, Any] = {'messages': n}
        gaps = col.gaps.get(topic, [])
        if topic in PER_TICK_TOPICS:
            ranges = []
            for after, before, m in gaps:
                if len(gaps) == 1 and topic in by_stats:
                    m = by_stats[topic]     # the summary's count (its CRC passed) first
                if after is not None and before is not None:
                    first, last = after + 1, before - 1
                elif after is not None:
                    first = after + 1
                    last = after + m if m is not None else (expected - 1 if expected else None)
                elif before is not None:
                    first, last = (before - m if m is not None else 0), before - 1
                elif m:
                    first, last = 0, m - 1
                else:
                    continue
                if last is None or last >= first:
                    ranges.append([first, last])
            entry['ticks'] = ranges
            if not ranges and not n:
                continue
        elif not n:
            continue
        out[topic] = entry
    return out


def format_ticks(ranges: Sequence[Sequence[int | None]]) -> str:
    """[[3, 9], [20, None]] -> 'ticks 3-9, 20-the end'."""
    parts = [f'{a}' if a == b else f'{a}-{"the end" if b is None else b}' for a, b in ranges]
    return ('tick ' if len(parts) == 1 and '-' not in parts[0] else 'ticks ') + ', '.join(parts)


def format_lost(lost: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One line per topic: '/joint_states: 40 messages, ticks 120-159'."""
    lines = []
    for topic, e in lost.items():
        n = e.get('messages')
        text = f'{topic}: ' + ('messages' if n is None else _count(n, 'message'))
        if e.get('ticks'):
            text += ', ' + format_ticks(e['ticks'])
        lines.append(text)
    return lines


def _first_session_record(path: Path) -> dict[str, Any]:
    """The uam_session record (right after the header in our files), without reading on."""
    from mcap.records import Metadata
    reader = mcap_io.RecordingReader(path)
    records = reader.records()
    for rec in records:
        if isinstance(rec, Metadata) and rec.name == mcap_io.SESSION_RECORD:
            records.close()
            return mcap_io.decode_values(rec.metadata)
        if type(rec).__name__ in ('Chunk', 'Message', 'DataEnd', 'Footer'):
            records.close()
            break
    if reader.truncated_at == 0:
        raise AnalysisError(f'{path}: not an MCAP recording ({reader.error})')
    raise AnalysisError(f'{path}: not a session of this stack: no uam_session record '
                        f'(recorded by uam-case?)')


def _run_figures(session, col: _Collector, v: Mapping[str, _Column], ticks: np.ndarray,
                 dt: float, realtime: bool, M: int) -> dict[str, Any]:
    """Mode, speed and, in real time, the plant's counts and the command latency."""
    out: dict[str, Any] = {'case': session.get('case'), 'controller': session.get('controller'),
                           'mode': session.get('mode'), 'processes': session.get('processes'),
                           'interface': session.get('interface', 'native'),
                           'engine': session.get('engine', 'builtin'), 'sim_time': (M - 1) * dt}
    # the publication of each tick's /joint_states (the measurement a tick's loop starts
    # from; /clock, off the loop, comes after it and only while anyone subscribes), else
    # of its /clock (recordings before issue 12 published /clock first)
    clock = v['/joint_states'] if len(v['/joint_states']) else v['/clock']
    first, last = int(ticks[0]), int(ticks[-1])
    (has_first, has_last), (i_first, i_last) = clock.find([first, last])
    if has_first and has_last and last > first:
        wall = (int(clock.publish[i_last]) - int(clock.publish[i_first])) / 1e9
        out['wall_time'] = wall
        out['speed'] = (last - first) * dt / wall if wall > 0 else float('inf')
    if col.plant_status:
        st = col.plant_status[-1]
        for key in ('on_time', 'late', 'missing', 'resent', 'startup_resent', 'overruns'):
            if key in st:
                out[key] = int(st[key])
    if realtime:
        cmd = v['/effort_command']
        have_cmd, i_cmd = cmd.find(ticks[1:])
        have_clock, i_clock = clock.find(ticks[1:])
        both = have_cmd & have_clock
        lat = np.full(M - 1, np.nan)
        lat[both] = (cmd.publish[i_cmd[both]] - clock.publish[i_clock[both]]) / 1e9
        got = lat[np.isfinite(lat)]
        out['within_1ms'] = float(np.mean(np.isfinite(lat) & (lat <= 1e-3))) if lat.size else 1.0
        out['latency_p50'] = float(np.median(got)) if got.size else float('nan')
        out['latency_p99'] = float(np.percentile(got, 99)) if got.size else float('nan')
        out['commands'] = len(cmd)
    return out


# ----------------------------------------------------------------------------- report

def session_row(a: SessionAnalysis) -> dict[str, Any]:
    """One row of the comparison table."""
    r = a.run
    row = {'case': a.case, 'controller': a.controller, 'mode': r.get('mode'),
           'processes': r.get('processes'), 'interface': r.get('interface'), 'ticks': a.ticks,
           'first_tick': a.first_tick, 'expected_ticks': a.expected_ticks,
           'cut_short': a.cut_short,
           'sim_time': r.get('sim_time'), 'speed': r.get('speed')}
    if r.get('mode') == 'realtime':
        n = max(1, a.ticks - 1)
        row.update(on_time=r.get('on_time', 0) / n, within_1ms=r.get('within_1ms'),
                   missing=r.get('missing', 0) / n, overruns=r.get('overruns', 0))
    row.update(a.metrics)
    row['recording'] = str(a.path)
    row['damaged'] = a.damaged
    if a.damaged:
        row.update(damage=list(a.damage), lost=a.lost)
    return row


def _keys(analyses: Sequence[SessionAnalysis]) -> list[str]:
    """Legend names: the controller, with mode/processes where a case has it twice."""
    names = []
    for a in analyses:
        twins = [b for b in analyses if b.case == a.case and b.controller == a.controller]
        name = a.controller
        if len(twins) > 1:
            itf = '' if a.run.get('interface', 'native') == 'native' else \
                f'{a.run.get("interface")}, '
            name = f'{a.controller} ({a.run.get("mode")}, {a.run.get("processes")}, {itf}' \
                   f'{a.path.parent.name}/{a.path.name})'
        if a.damaged:
            # partial metrics: never under the plain name (nor in the paper comparison)
            name += f' (DAMAGED: {a.ticks} of {a.expected_ticks or "?"} ticks)'
        names.append(name)
    return names


def write_report(analyses: Sequence[SessionAnalysis], out: str | os.PathLike,
                 plots: bool = True) -> str:
    """Write OUT/metrics.{md,csv,json}, the figures and the paper comparison; return the
    Markdown text (also OUT/metrics.md)."""
    from uam_control.metrics import format_reduction_markdown, metrics_markdown, reduction_table

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [session_row(a) for a in analyses]
    (out / 'metrics.json').write_text(json.dumps(rows, indent=2, default=float) + '\n')
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with open(out / 'metrics.csv', 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    names = _keys(analyses)
    parts = []
    for case in list(CASES) + sorted({a.case for a in analyses} - set(CASES)):
        runs = [(n, a) for n, a in zip(names, analyses) if a.case == case]
        if not runs:
            continue
        by_ctrl = {n: a.metrics for n, a in runs}
        parts.append(f'## {case}\n\n' + metrics_markdown(by_ctrl, METRIC_KEYS))
        speed = ', '.join(f"{n} {a.run['speed']:.2f}x" for n, a in runs if 'speed' in a.run)
        modes = sorted({f"{a.run.get('mode')}, {a.run.get('processes')}" for _, a in runs})
        if speed:
            parts.append(f'Simulated seconds per wall second ({"; ".join(modes)}): {speed}\n')
        rt = [(n, a) for n, a in runs if a.run.get('mode') == 'realtime']
        if rt:
            parts.append('Real time: ' + ', '.join(
                f"{n}: command within 1 ms {100 * a.run.get('within_1ms', 0):.1f} %, on time "
                f"{100 * a.run.get('on_time', 0) / max(1, a.ticks - 1):.1f} %" for n, a in rt) + '\n')
        cut = [(n, a) for n, a in runs if a.cut_short]
        if cut:
            parts.append('Cut short: ' + '; '.join(
                f"{n} ({a.path.name}): {'; '.join(a.cut_reasons)}" for n, a in cut) + '\n')
        for n, a in runs:
            if a.damaged:
                parts.append(f'Damaged: {n} ({a.path}): metrics over ticks {a.first_tick}-'
                             f'{a.first_tick + a.ticks - 1} only. ' + ' '.join(
                                 f'{d[0].upper()}{d[1:]}.' for d in a.damage)
                             + (' Lost: ' + '; '.join(format_lost(a.lost)) + '.'
                                if a.lost else '')
                             + '\n')
        if plots:
            good = {n: a.result for n, a in runs if a.metrics}
            if good:
                from uam_control.plots import plot_case
                paths = plot_case(good, out / 'figures', case)
                parts.append(f'Figures: {len(paths)} files in {out / "figures"}\n')
        plain = {a.controller: a.metrics for n, a in runs if n == a.controller}
        from uam_control.metrics import CONTROLLERS, ONE_SEED_NOTE
        if case == 'case2' and all(c in plain and 'rmse_x' in plain[c] for c in CONTROLLERS):
            red = reduction_table(plain)
            (out / 'reduction.json').write_text(json.dumps(red, indent=2, default=float) + '\n')
            table = format_reduction_markdown(red)
            (out / 'reduction.md').write_text(table)
            parts.append('### FONTSM-DOB vs the baselines (case 2, paper section 4.2)\n\n' + table
                         + '\n' + ONE_SEED_NOTE + '\n')
    text = '\n'.join(parts)
    (out / 'metrics.md').write_text(text)
    return text


def describe(a: SessionAnalysis) -> str:
    """One paragraph on a session: what it is, what it holds, whether it was cut short."""
    s = a.session
    lines = [f'{a.path}: {a.case} / {a.controller} ({a.run.get("mode")}, '
             f'{a.run.get("processes")}), {a.ticks} ticks ({(a.ticks - 1) * a.result.dt:.3f} s), '
             f'{a.messages} messages on {len(a.counts)} topics, {a.file_size / 1e6:.2f} MB, '
             f'analysed in {a.seconds:.2f} s'
             + (f'; package {s.get("package_version")}' if s.get('package_version') else '')
             + (f', git {s.get("git_commit")}' if s.get('git_commit') else '')]
    if a.cut_short:
        lines.append('  CUT SHORT: ' + '; '.join(a.cut_reasons))
    for d in a.damage:
        lines.append(f'  DAMAGED: {d}')
    for line in format_lost(a.lost):
        lines.append(f'  lost: {line}')
    if a.metrics_error:
        lines.append(f'  no metrics: {a.metrics_error}')
    for w in a.warnings:
        lines.append(f'  note: {w}')
    return '\n'.join(lines)


# ----------------------------------------------------------------------------- animation

def write_animations(analyses: Sequence[SessionAnalysis], out: str | os.PathLike, *,
                     fmt: str = 'gif', fps: float | None = None, max_frames: int | None = None,
                     prog: str = 'uam-analyze', log=None) -> list[Path]:
    """Write OUT/animations/<case>_<controller>.<fmt>, one per session
    (:mod:`uam_control.animation`), from the recording alone: the run rebuilt by
    :func:`load_session` and the arm, grasp and tether parameters recorded in the session
    (not the installed defaults). Twins (the same case and controller twice) get the run's
    folder or file name appended. Progress and one line per file go to ``log`` (default
    stderr); return the files written. Raises :class:`uam_control.animation.AnimationError`
    (an unknown format, mp4 without ffmpeg)."""
    from uam_control import animation
    from uam_control.metrics import CONTROLLER_LABELS

    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    fps = animation.DEFAULT_FPS if fps is None else fps
    max_frames = animation.DEFAULT_MAX_FRAMES if max_frames is None else max_frames
    folder = Path(out) / 'animations'
    names: list[str] = []
    for a in analyses:
        name = f'{a.case}_{a.controller}'
        if sum(1 for b in analyses if (b.case, b.controller) == (a.case, a.controller)) > 1:
            name += '_' + (a.path.parent.name if a.path.stem == 'session' else a.path.stem)
        while name in names:
            name += '_'
        names.append(name)
    written = []
    for n, (a, name) in enumerate(zip(analyses, names)):
        cfg = _session_config(a.path, a.session)
        title = (f'{a.case} / {CONTROLLER_LABELS.get(a.controller, a.controller)} '
                 f'({a.run.get("mode")}, {a.run.get("processes")})'
                 + (', cut short' if a.cut_short else ''))
        scene = animation.scene_from_result(a.result, cfg, title=title)
        last = [time.perf_counter()]

        def progress(done, total, name=name):
            if time.perf_counter() - last[0] > 3.0 and done < total:
                last[0] = time.perf_counter()
                log(f'{prog}: animation {name}: {done}/{total} frames')
        info = animation.write_animation(scene, folder / f'{name}.{fmt}', fmt=fmt, fps=fps,
                                         max_frames=max_frames, progress=progress)
        log(f'{prog}: animation {n + 1}/{len(analyses)} {info.path}: {info.frames} frames at '
            f'{info.fps:g} fps ({scene.t[-1] - scene.t[0]:.2f} s simulated), '
            f'written in {info.seconds:.2f} s')
        written.append(info.path)
    return written


# ----------------------------------------------------------------------------- CLI

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='uam-analyze', description=__doc__.splitlines()[0],
                                epilog='See the module uam_control.tools.analyze for details.')
    p.add_argument('files', nargs='+', metavar='FILE',
                   help='session recordings (.mcap), or folders holding them (the output '
                        'folder of uam-case: every */session.mcap in it)')
    p.add_argument('--out', default='results/uam-analyze', metavar='DIR',
                   help='output folder (default: %(default)s)')
    p.add_argument('--no-plots', action='store_true', help='skip the figures')
    p.add_argument('--accept-partial', action='store_true',
                   help='analyse a damaged recording over what it still holds (its report '
                        'says what is lost) and exit 0; without it a damaged recording is '
                        f'reported, nothing is written and the exit status is {EXIT_DAMAGED}')
    add_animation_arguments(p, default_on=False)
    return p


def add_animation_arguments(p: argparse.ArgumentParser, default_on: bool) -> None:
    """The animation options of uam-analyze (off unless asked) and uam-case (on)."""
    from uam_control import animation
    g = p.add_argument_group('animation (uam_control.animation, written to OUT/animations/)')
    if default_on:
        g.add_argument('--animate', action=argparse.BooleanOptionalAction, default=None,
                       help='an animation of each run (default: on, but off with --no-plots '
                            'unless an option below is given)')
    else:
        g.add_argument('--animate', action='store_true', default=None,
                       help='an animation of each session (implied by the options below)')
    g.add_argument('--fps', '--animation-fps', dest='animation_fps', type=_positive_float,
                   metavar='N', help=f'frames per second of simulated time (default: '
                                     f'{animation.DEFAULT_FPS:g}; played at real time)')
    g.add_argument('--animation-format', choices=animation.FORMATS, metavar='FMT',
                   help='gif (default), mp4 (needs ffmpeg) or html')
    g.add_argument('--max-frames', dest='animation_max_frames', type=_positive_int, metavar='N',
                   help=f'at most N frames, evenly over the run (default: '
                        f'{animation.DEFAULT_MAX_FRAMES})')


def animation_requested(args: argparse.Namespace, default: bool = False) -> bool:
    """--animate (--no-animate: no), else whether an animation option was given, else
    ``default`` (uam-case: on unless --no-plots)."""
    if args.animate is not None:
        return bool(args.animate)
    given = (args.animation_format, args.animation_fps, args.animation_max_frames)
    return any(v is not None for v in given) or default


def animation_problem(args: argparse.Namespace, default: bool = False) -> str | None:
    """Why the animation asked for cannot be written (mp4 without ffmpeg), else None."""
    if animation_requested(args, default) and args.animation_format == 'mp4':
        from uam_control.animation import ffmpeg_available
        if not ffmpeg_available():
            return '--animation-format mp4 needs ffmpeg on PATH (not found here): use gif or html'
    return None


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (v > 0 and v < float('inf')):
        raise argparse.ArgumentTypeError(f'{text!r}: must be > 0')
    return v


def _positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f'{text!r}: must be an integer >= 1')
    return int(text)


def session_files(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """``paths`` with each folder replaced by the recordings under it: its session.mcap
    files (uam-case writes one per run folder), else any .mcap file, sorted. A folder with
    none is an AnalysisError."""
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.rglob('session.mcap')) or sorted(p.rglob('*.mcap'))
            if not found:
                raise AnalysisError(f'{p}: a folder without any .mcap recording')
            files.extend(found)
        else:
            files.append(p)
    return files


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    animate = animation_requested(args)
    fmt = args.animation_format or 'gif'
    if animation_problem(args):
        print(f'uam-analyze: {animation_problem(args)}', file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    analyses, bad = [], []
    try:
        files = session_files(args.files)
    except AnalysisError as exc:
        print(f'uam-analyze: {exc}', file=sys.stderr)
        return 2
    unreadable: list[DamagedFile] = []      # damaged, and nothing of them analysable
    for f in files:
        try:
            analyses.append(load_session(f))
        except DamagedFile as exc:
            unreadable.append(exc)
        except AnalysisError as exc:
            bad.append(str(exc))
    for exc in unreadable:
        print(f'uam-analyze: {exc}', file=sys.stderr)
        for d in exc.damage:
            print(f'  DAMAGED: {d}', file=sys.stderr)
    if bad:
        for msg in bad:
            print(f'uam-analyze: {msg}', file=sys.stderr)
        return 2
    damaged = [a for a in analyses if a.damaged]
    if damaged and not args.accept_partial:
        for a in damaged:
            print(describe(a), file=sys.stderr)
    if (damaged and not args.accept_partial) or not analyses:
        n = len(damaged) + len(unreadable)
        print(f'uam-analyze: {_count(n, "damaged recording")}, nothing written'
              + ('' if args.accept_partial else
                 ' (--accept-partial analyses what they still hold)'), file=sys.stderr)
        return EXIT_DAMAGED
    t_read = time.perf_counter() - t0
    for a in analyses:
        print(describe(a), file=sys.stderr)
    text = write_report(analyses, args.out, plots=not args.no_plots)
    print(text)
    if animate:
        write_animations(analyses, args.out, fmt=fmt, fps=args.animation_fps,
                         max_frames=args.animation_max_frames)
    total = time.perf_counter() - t0
    print(f'uam-analyze: {len(analyses)} session(s) read in {t_read:.2f} s, report '
          f'{"" if args.no_plots else "and figures "}{"and animations " if animate else ""}'
          f'in {total - t_read:.2f} s; results in {Path(args.out).resolve()}', file=sys.stderr)
    cut = [a for a in analyses if a.cut_short]
    if cut:
        print(f'uam-analyze: {len(cut)} session(s) cut short: '
              + ', '.join(str(a.path) for a in cut), file=sys.stderr)
    if damaged:
        print(f'uam-analyze: {_count(len(damaged), "damaged session")} analysed over what '
              f'they hold (--accept-partial): ' + ', '.join(str(a.path) for a in damaged),
              file=sys.stderr)
    if unreadable:
        print(f'uam-analyze: {_count(len(unreadable), "damaged recording")} with nothing to '
              f'analyse: ' + ', '.join(str(exc).split(':')[0] for exc in unreadable),
              file=sys.stderr)
        return EXIT_DAMAGED
    return 0


if __name__ == '__main__':
    sys.exit(main())
