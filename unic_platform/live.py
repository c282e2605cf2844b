"""``unic live``: a trained model on a stream of sensor messages, its predictions published.

The runner composes the stages, which is why it lives in the composition root: ingest's readers,
decoders and synchronisation rule, the inference API of ``unic``, and the writers of
``record`` and ``evaluate`` for its sinks.

- **Sources** yield every message of the mapped topics (:class:`Event`) in arrival order: a
  recorded MCAP file or rosbag2 folder replayed at its recorded rate, faster or as fast as
  possible (:class:`ReplaySource`, read by ``ingest.reader.read_recording``); a growing MCAP
  file followed like ``tail -f`` (:class:`FollowSource`); a ROS 2 subscription where ``rclpy``
  is importable (:class:`Ros2Source`, optional).
- **Synchronisation** (:class:`Synchroniser`) is ingest's rule online: per stream its
  ingest policy (nearest, hold, linear or mean; ``ingest.sync.resample`` on the samples
  buffered so far). A cloud waits until every stream has a sample at or past what its policy
  reads (or the stream's next sample, at its own rate, would come too late to be used), at
  most ``max_wait_ms`` of log time after it arrived; then it is a :class:`Frame`.
- **Serving**: frames go through a bounded queue (:class:`FrameQueue`) to the model. When
  frames arrive faster than the model serves, the oldest waiting frame is dropped and counted
  (a real-time source); a replay as fast as possible waits for the model instead.
- **Sinks** (:class:`McapSink`, :class:`RerunSink`): an MCAP file of predictions
  (``/unic/affordance``, ``/unic/contact_patch``, ``/unic/contact_point``, each with the header
  stamp of the input cloud) and a live Rerun stream.

Per frame the runner measures sync, crop, FPS, forward and the whole latency (from the cloud's
arrival to its predictions published); :class:`LiveReport` gives their p50 and p99.
"""

from __future__ import annotations

import bisect
import collections
import functools
import io
import os
import queue as queues
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.parse
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from evaluate.replay import log_affordance, view_coordinates
from ingest.config import IngestConfig
from ingest.decoders import QUATERNIONS, Context, decoder, decoders, stamp_ns
from ingest.episode import tf_values
from ingest.formats.base import LogMessage, normalise_type
from ingest.formats.mcap import decode_message
from ingest.reader import check_type, read_recording
from ingest.sources import discover
from ingest.sync import resample
from ingest.tf import TF_TYPE, TransformTree
from record.annotation import recording_stem
from record.writer import McapFile, point_stamped, pointcloud2
from store.atomic import publish, temp_sibling
from store.contract import EPISODE_METADATA, TACTILE_ENCODING
from store.errors import ConfigError, DataError
from store.modalities import REFERENCE, modality
from store.modalities import role as role_spec
from store.preprocess import frame_rng
from unic.heads import Prediction
from unic.infer import ContactEstimator, InputError, rigid_transform

__all__ = ["STAGES", "TOPICS", "Event", "FollowSource", "Frame", "FrameQueue", "LiveConfig",
           "LiveReport", "McapSink", "ReplaySource", "RerunSink", "Ros2Source", "Synchroniser",
           "WebViewer", "run_live", "serve_web_viewer", "source_for"]

TOPICS = {"affordance": "/unic/affordance", "patch": "/unic/contact_patch",
          "point": "/unic/contact_point"}
"""The prediction topics: the map as a ``sensor_msgs/PointCloud2`` with an ``affordance`` field,
the patch as a PointCloud2 (x, y, z), the patch's mean as a ``geometry_msgs/PointStamped``
(NaN when there is no contact)."""
STAGES = ("sync", "queue", "crop", "fps", "forward", "publish", "total")
"""Per-frame latency stages, ms: waiting for the streams, waiting for the model, crop,
farthest-point sampling, the model (input checks, forward pass, decoding), the sinks, and all
of it from the cloud's arrival."""


@dataclass(frozen=True)
class LiveConfig:
    """How ``unic live`` serves: ``speed`` of a replay (1 = its recorded rate, 0 = as fast as
    possible); ``queue`` frames waiting for the model at most; ``max_wait_ms`` of log time a
    cloud waits for the other streams; ``idle_s`` without growth that ends following a file
    (which also ends at the file's MCAP footer)."""

    speed: float = 1.0
    queue: int = 2
    max_wait_ms: float = 20.0
    idle_s: float = 5.0

    def __post_init__(self) -> None:
        if self.speed < 0 or self.queue < 1 or self.max_wait_ms < 0 or self.idle_s <= 0:
            raise ValueError("live needs speed >= 0, queue >= 1, max_wait_ms >= 0, idle_s > 0")


@dataclass(frozen=True)
class Event:
    """One message of a mapped topic: its stream role and ROS 2 type, when it arrived (log
    time, ns since the epoch) and the decoded message."""

    role: str
    msgtype: str
    log_ns: int
    msg: Any


class Source(Protocol):
    """An iterable of :class:`Event` in arrival order; ``episode_id`` seeds the sampling as
    ingest's does; ``speed``: how fast log time passes against the wall clock (1 for a live
    stream; 0: as fast as the model takes them). At a speed above 0 messages come at the
    sensors' pace: frames the model cannot keep up with are dropped, and a cloud's wait for the
    other streams is timed."""

    episode_id: str
    speed: float

    def __iter__(self) -> Iterator[Event]: ...


# ----------------------------------------------------------------------------- sources


TF_ROLES = ("tf", "tf_static")
"""The :class:`Event` roles of the TF topics (``IngestConfig.tf_topics``: moving, static)."""
CAMERA_INFO = "camera_info"
"""The :class:`Event` role of a depth camera's intrinsics (``depth.camera_info``)."""
AUX_TYPES = dict.fromkeys(TF_ROLES, TF_TYPE) | {CAMERA_INFO: "sensor_msgs/msg/CameraInfo"}
"""The message type of each :class:`Event` role that is not a stream's."""


def _check_aux_type(where: str, role: str, msgtype: str) -> None:
    """Refuse a message of an :data:`AUX_TYPES` role (TF, CameraInfo) that is not of its type;
    ``where`` names it in the error (a file and topic, or the role)."""
    if msgtype != AUX_TYPES[role]:
        raise DataError(f"{where} carries {msgtype!r}, expected {AUX_TYPES[role]!r}")


def topic_roles(cfg: IngestConfig) -> dict[str, str]:
    """Topic -> :class:`Event` role of what a live source reads: the mapped streams but those
    read from TF, the TF topics where a role is, and the depth camera's intrinsics (for a
    cloud that comes as depth images)."""
    roles = cfg.role_of()
    if cfg.transforms:
        roles |= dict(zip(cfg.tf_topics, TF_ROLES, strict=True))
    return roles | {cfg.depth.camera_info: CAMERA_INFO}


class ReplaySource:
    """A recorded MCAP file or rosbag2 folder, its messages at their log times divided by
    ``speed`` (0: as fast as possible)."""

    def __init__(self, path: Path, cfg: IngestConfig, speed: float = 1.0):
        found = discover([path]).sources
        if len(found) != 1:
            raise ConfigError(f"{path}: not one recording (an .mcap file or a rosbag2 folder)")
        rec = read_recording(found[0].path, found[0].kind, cfg)
        self.episode_id = (rec.metadata or {}).get("episode_id") or recording_stem(path)
        self.speed = speed
        events = [Event(role, rec.msgtypes[role], m.log_ns, m.msg)
                  for role, messages in rec.messages.items() for m in messages]
        # TF and CameraInfo: read_recording keeps them beside the streams
        events += [Event(role, m.msgtype, m.log_ns, m.msg)
                   for topic, role in topic_roles(cfg).items() if role in AUX_TYPES
                   for m in rec.aux.get(topic, [])]
        self.events = sorted(events, key=lambda e: e.log_ns)

    def __iter__(self) -> Iterator[Event]:
        if not self.events:
            return
        first, start = self.events[0].log_ns, time.perf_counter()
        for event in self.events:
            if self.speed > 0:
                delay = start + (event.log_ns - first) * 1e-9 / self.speed - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            yield event


class FollowSource:
    """A growing MCAP file (as ``ros2 bag record`` writes it), followed like ``tail -f``.

    Complete records are parsed as they are appended (chunks when the writer closes them: a
    recorder that chunks delays its messages by a chunk); following ends at the file's footer
    or after ``idle_s`` without growth.
    """

    MAGIC = b"\x89MCAP0\r\n"

    def __init__(self, path: Path, cfg: IngestConfig, idle_s: float = 5.0, poll_s: float = 0.005):
        self.path, self.cfg, self.idle_s, self.poll_s = path, cfg, idle_s, poll_s
        self.episode_id = recording_stem(path)
        self.speed = 1.0

    def __iter__(self) -> Iterator[Event]:
        from mcap.exceptions import EndOfFile
        from mcap.records import Channel, Footer, Message, Metadata, Schema
        from mcap.stream_reader import StreamReader

        deadline = time.monotonic() + self.idle_s
        while not self.path.is_file():
            if time.monotonic() > deadline:
                raise DataError(f"{self.path}: no such file to follow (waited {self.idle_s} s)")
            time.sleep(self.poll_s)
        roles = topic_roles(self.cfg)
        schemas: dict[int, Schema] = {}
        channels: dict[int, tuple[str, str, Callable[[bytes], Any]]] = {}
        buffer, seen, started = b"", time.monotonic(), False
        with self.path.open("rb") as fh:
            while True:
                data = fh.read()
                if data:
                    buffer, seen = buffer + data, time.monotonic()
                if not started and len(buffer) >= len(self.MAGIC):
                    if not buffer.startswith(self.MAGIC):
                        raise DataError(f"{self.path}: not an MCAP file (bad magic bytes)")
                    buffer, started = buffer[len(self.MAGIC):], True
                complete, buffer = _complete_records(buffer) if started else (b"", buffer)
                try:
                    for rec in StreamReader(io.BytesIO(complete), skip_magic=True,
                                            validate_crcs=True).records:
                        if isinstance(rec, Schema):
                            schemas[rec.id] = rec
                        elif isinstance(rec, Channel) and rec.topic in roles:
                            channels[rec.id] = self._channel(rec, schemas[rec.schema_id],
                                                              roles[rec.topic])
                        elif isinstance(rec, Metadata) and rec.name == EPISODE_METADATA:
                            self.episode_id = rec.metadata.get("episode_id", self.episode_id)
                        elif isinstance(rec, Message) and rec.channel_id in channels:
                            role, msgtype, decode = channels[rec.channel_id]
                            yield Event(role, msgtype, rec.log_time, decode(rec))
                        elif isinstance(rec, Footer):
                            return
                except EndOfFile:  # the footer's closing magic is not there yet
                    pass
                if not data:
                    if time.monotonic() - seen > self.idle_s:
                        return
                    time.sleep(self.poll_s)

    def _channel(self, channel: Any, schema: Any, role: str
                 ) -> tuple[str, str, Callable[[Any], Any]]:
        """The role, type and decoder of a channel mapped to ``role``, checked and decoded as
        ingest's reader does (``pkg/Type`` names normalised, ``[fields]`` roles of any type)."""
        msgtype = normalise_type(schema.name)
        if role in AUX_TYPES:
            _check_aux_type(f"{self.path}: {channel.topic}", role, msgtype)
        else:
            check_type(self.path, self.cfg, role, channel.topic, msgtype)
        return role, msgtype, lambda rec: decode_message(self.path, schema, channel, rec).msg


def _complete_records(buffer: bytes) -> tuple[bytes, bytes]:
    """``buffer`` (MCAP records, the magic already taken off) split into its complete records
    and the partial rest: a record is an opcode byte, a little-endian uint64 length and that
    many bytes."""
    pos = 0
    while len(buffer) - pos >= 9:
        _, length = struct.unpack_from("<BQ", buffer, pos)
        if pos + 9 + length > len(buffer):
            break
        pos += 9 + length
    return buffer[:pos], buffer[pos:]


class Ros2Source:
    """A ROS 2 subscription to the mapped topics (needs ``rclpy``, from a sourced ROS 2
    installation; not a dependency of the platform). Messages are taken serialised and decoded
    by ``mcap_ros2`` from the type's definition, as a recording's would be."""

    def __init__(self, cfg: IngestConfig, episode_id: str = ""):
        if cfg.fields:  # a subscription needs the message type, which [fields] leaves open
            role = sorted(cfg.fields)[0]
            raise ConfigError(f"{role}: read through [fields] (a message type of the lab's); "
                              "--ros subscribes with the platform's types only, not yet with "
                              "these: record the topic and replay or --follow the log")
        try:
            import rclpy  # noqa: F401
        except ImportError:
            raise ConfigError("--ros needs rclpy: source a ROS 2 installation (e.g. "
                              "/opt/ros/humble/setup.bash) in this shell") from None
        self.cfg, self.episode_id, self.speed = cfg, episode_id, 1.0

    def __iter__(self) -> Iterator[Event]:
        import rclpy
        from mcap.records import Schema
        from mcap_ros2.decoder import DecoderFactory
        from rclpy.qos import (
            DurabilityPolicy,
            QoSProfile,
            ReliabilityPolicy,
            qos_profile_sensor_data,
        )
        from rosidl_runtime_py.utilities import get_message

        from record.writer import msgdef

        received: queues.Queue[Event] = queues.Queue()
        rclpy.init()
        node = rclpy.create_node("unic_live")
        # TF as tf2_ros publishes it: /tf reliable, /tf_static latched (transient local)
        tf_qos = dict(zip(TF_ROLES, (
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)), strict=True))
        for topic, role in topic_roles(self.cfg).items():
            if role == CAMERA_INFO:  # the cloud is subscribed as a PointCloud2
                continue
            msgtype = AUX_TYPES.get(role) or role_spec(role).msgtype
            schema = Schema(0, msgtype, "ros2msg", msgdef(msgtype).encode())
            decode = DecoderFactory().decoder_for("cdr", schema)

            def callback(data: bytes, role: str = role, msgtype: str = msgtype,
                         decode: Any = decode) -> None:
                received.put(Event(role, msgtype, time.time_ns(), decode(bytes(data))))

            node.create_subscription(get_message(msgtype), topic, callback,
                                     tf_qos.get(role, qos_profile_sensor_data), raw=True)
        spinner = threading.Thread(target=rclpy.spin, args=(node,), daemon=True)
        spinner.start()
        try:
            while rclpy.ok():
                try:
                    yield received.get(timeout=0.1)
                except queues.Empty:
                    continue
        finally:
            node.destroy_node()
            rclpy.shutdown()


def source_for(path: Path | None, cfg: IngestConfig, live: LiveConfig, follow: bool,
               ros: bool) -> Source:
    """The source a ``unic live`` command names: ``--ros``, ``--follow PATH`` or a replay of
    ``PATH``."""
    if ros:
        if path is not None or follow:
            raise ConfigError("--ros takes no recording (and no --follow)")
        return Ros2Source(cfg)
    if path is None:
        raise ConfigError("give a recording to replay or follow, or --ros")
    if follow:
        return FollowSource(path, cfg, live.idle_s)
    return ReplaySource(path, cfg, live.speed)


# ----------------------------------------------------------------------------- sync


@dataclass
class Frame:
    """A synchronised frame: the cloud's header stamp and arrival (log time, ns), its frame id
    and points (N, 3) as the sensor gave them, the other modalities' values (None where
    missing) and the wall-clock times (``time.perf_counter``) of the cloud's arrival and of
    the frame's release."""

    stamp_ns: int
    log_ns: int
    frame_id: str
    cloud: np.ndarray
    values: dict[str, np.ndarray | None]
    arrived: float
    ready: float = 0.0


@dataclass
class _Stream:
    """The valid samples of one role so far, in stamp order (repeated stamps dropped), and the
    delays (log time minus stamp) of the latest ones."""

    stamps: list[int] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)
    delays: collections.deque[int] = field(default_factory=lambda: collections.deque(maxlen=32))

    def add(self, stamp: int, value: np.ndarray, log_ns: int) -> None:
        self.delays.append(log_ns - stamp)
        i = bisect.bisect_left(self.stamps, stamp)
        if i < len(self.stamps) and self.stamps[i] == stamp:
            return  # a repeated stamp: the first received stays, as ingest keeps it
        self.stamps.insert(i, stamp)
        self.values.insert(i, value)

    def timing(self, default: int) -> tuple[int, int]:
        """The stream's own period and how long after its stamp a sample that has not come is
        taken as lost (ns).

        The period is the median of the last five stamp steps; ``default`` (the configured
        rate's) until there are three: a stream's first step can be anything (a gel's unloaded
        reference picture, taken before the episode). The margin is the stream's largest
        recent delay and stamp jitter (a step's deviation from the period), and a tenth of the
        period for what those have not shown yet.
        """
        steps = np.diff(self.stamps[-6:])
        period = int(np.median(steps)) if len(steps) >= 3 else default
        jitter = int(np.abs(steps - period).max(initial=0))
        return period, max(self.delays, default=0) + jitter + period // 10

    def drop_before(self, stamp: int) -> None:
        i = bisect.bisect_left(self.stamps, stamp)
        del self.stamps[:i], self.values[:i]


class Synchroniser:
    """Ingest's synchronisation rule, online, for the model's ``names`` (modalities).

    :meth:`push` takes each :class:`Event` and returns the frames it completes: a cloud is
    complete when every stream is decided for it (a sample stamped at or after the cloud's,
    or a next sample at the stream's own rate would be stamped beyond the tolerance; a sample
    overdue by the stream's own delays and jitter counts as lost) or ``max_wait_ns`` of log
    time have passed since it arrived. A stream's value is then what its ingest policy gives
    (``sync.streams``: nearest, hold, linear or mean, by ``ingest.sync.resample``, the
    function ingest calls), else missing; a modality of several columns (tactile) is present
    when all are. Samples with NaN or infinite values are
    discarded, as ingest discards them. A role read from TF (``transforms.<role>``) is looked
    up along the tree of the ``tf`` and ``tf_static`` events, as ingest does
    (``ingest.episode.tf_values``); raw gel pictures go through ingest's marker tracker, one
    at a time (:class:`_GelStream`); depth images are deprojected with the first
    ``CameraInfo`` of the ``camera_info`` events (those before it are counted in
    ``unready``), as ingest does with a log's first.
    """

    def __init__(self, cfg: IngestConfig, names: Sequence[str], max_wait_ns: int):
        self.cfg, self.max_wait_ns = cfg, max_wait_ns
        self.columns = {n: [r.name for r in modality(n).roles] for n in names if n != REFERENCE}
        roles = [r for roles in self.columns.values() for r in roles]
        self.streams = {r: _Stream() for r in roles if r not in cfg.transforms}
        self.from_tf = [r for r in roles if r in cfg.transforms]  # poses looked up along TF
        self.tree = TransformTree()
        self.aux: dict[str, list[LogMessage]] = {}  # a depth camera's first CameraInfo
        self.sync = {r: cfg.sync.policy(r) for r in roles}  # policy, ns, ns, Hz
        self.pending: collections.deque[Frame] = collections.deque()
        self._decoders: dict[tuple[str, str], Callable[[Any], Any]] = {}
        self._aux: dict[tuple[str, str], tuple[str, ...]] = {}  # the decoders' auxiliary topics
        self.unready = 0  # clouds (depth images) that came before their camera's intrinsics

    def push(self, event: Event, wall: float) -> list[Frame]:
        """Add one message (arrived at ``wall``, ``time.perf_counter``); the frames it
        completes, in arrival order."""
        if event.role in AUX_TYPES:  # TF, a depth camera's intrinsics
            _check_aux_type(event.role, event.role, event.msgtype)
            if event.role == CAMERA_INFO:  # ingest deprojects with the log's first one
                topic = self.cfg.depth.camera_info
                self.aux.setdefault(topic, [LogMessage(topic, event.msgtype, event.log_ns,
                                                       event.msg)])
            elif self.from_tf:
                self.tree.add(event.msg, static=event.role == TF_ROLES[1])
            return self._release(event.log_ns, time.perf_counter())
        if event.role != REFERENCE and event.role not in self.streams:
            return self._release(event.log_ns, time.perf_counter())
        decode = self._decoder(event.role, event.msgtype)
        stamp = stamp_ns(event.msg) or event.log_ns  # ingest.sync.effective_stamps' rule
        if event.role == REFERENCE:
            if any(topic not in self.aux for topic in self._aux[event.role, event.msgtype]):
                self.unready += 1  # a depth image before the camera's intrinsics
                return self._release(event.log_ns, time.perf_counter())
            try:
                columns = decode(event.msg)
            except ValueError as exc:
                raise DataError(f"point cloud at {stamp} ns: {exc}") from None
            self.pending.append(Frame(stamp, event.log_ns, str(event.msg.header.frame_id),
                                      np.stack(columns, axis=1), {}, wall))
        else:
            value = np.asarray(decode(event.msg), np.float32)
            if np.isfinite(value).all():
                self.streams[event.role].add(stamp, value, event.log_ns)
        return self._release(event.log_ns, time.perf_counter())

    def _decoder(self, role: str, msgtype: str) -> Callable[[Any], Any]:
        """Ingest's decoder of ``role`` for ``msgtype``, as a function of one message."""
        if (role, msgtype) not in self._decoders:
            found = decoder(role, msgtype, self.cfg)
            if found is None:
                known = " or ".join(repr(t) for t in decoders(role)) or "none"
                raise DataError(f"{role}: message type {msgtype!r}, expected {known}")
            self._aux[role, msgtype] = found.aux(self.cfg)
            context = Context(self.cfg, role, self.aux)
            self._decoders[role, msgtype] = (_GelStream(found.fn, context) if found.sequence
                                             else functools.partial(_call, found.fn, context))
        return self._decoders[role, msgtype]

    def flush(self) -> list[Frame]:
        """Every frame still waiting (the stream has ended)."""
        return self._release(None, time.perf_counter())

    def due(self, clock_ns: int) -> list[Frame]:
        """The frames whose wait has run out at log time ``clock_ns`` (no message came)."""
        return self._release(clock_ns, time.perf_counter())

    def due_in(self, clock_ns: int) -> float | None:
        """Log-time seconds from ``clock_ns`` until the oldest waiting cloud may be decided
        without a message: its wait runs out, or a sample it waits for is overdue (None: none
        waits)."""
        if not self.pending:
            return None
        frame = self.pending[0]
        until = min(frame.log_ns + self.max_wait_ns, self._undecided(frame, clock_ns) or 2**63)
        return max(until - clock_ns, 0) * 1e-9

    def _undecided(self, frame: Frame, clock_ns: int) -> int | None:
        """None when every stream's value for ``frame`` is final at log time ``clock_ns``: a
        sample has come at or past what its policy reads (the stamp; its end of the window for
        ``mean``), or the next one, at the stream's own rate, would come too late to be used.
        A sample not come by its stamp plus its margin (:meth:`_Stream.timing`) is taken as
        lost (the sensors drop messages), so the next is a period later. A pose read from TF
        is final once its chain's moving edges have a sample at or past the stamp. Else the
        log time at which the earliest awaited sample will be overdue (the cap, for TF)."""
        until = None
        for role, stream in self.streams.items():
            if not stream.stamps:
                return frame.log_ns + self.max_wait_ns
            policy, tolerance, window, rate_hz = self.sync[role]
            reach = frame.stamp_ns + (window // 2 if policy == "mean" else 0)
            horizon = reach + (tolerance if policy in ("nearest", "linear") else 0)
            last = stream.stamps[-1]
            if last >= reach:
                continue
            period, late = stream.timing(round(1e9 / rate_hz))
            due = last + period
            if due + late < clock_ns:  # lost: the next ones come a period apart
                due += ((clock_ns - due - late) // period + 1) * period
            if due <= horizon:
                until = due + late if until is None else min(until, due + late)
        if any(not self._tf_decided(role, frame.stamp_ns) for role in self.from_tf):
            return frame.log_ns + self.max_wait_ns
        return until

    def _tf_decided(self, role: str, stamp: int) -> bool:
        """Whether the TF chain of ``role`` is connected and each of its moving edges has a
        sample at or past ``stamp`` (the interpolation's right neighbour)."""
        chain = self.cfg.transforms[role]
        path = self.tree.path(chain.parent, chain.child)
        return path is not None and all(
            (latest := self.tree.latest(key)) is None or latest >= stamp for key, _ in path)

    def _release(self, clock_ns: int | None, wall: float) -> list[Frame]:
        out = []
        while self.pending and (clock_ns is None
                                or self._undecided(self.pending[0], clock_ns) is None
                                or clock_ns >= self.pending[0].log_ns + self.max_wait_ns):
            frame = self.pending.popleft()
            frame.values = self._values(frame.stamp_ns)
            frame.ready = wall
            out.append(frame)
        oldest = self.pending[0].stamp_ns if self.pending else out[-1].stamp_ns if out else None
        if oldest is not None:
            for role, stream in self.streams.items():
                _, tolerance, window, _ = self.sync[role]
                stream.drop_before(oldest - 2 * max(tolerance, window))
            if self.from_tf:
                self.tree.drop_before(oldest - max(self.sync[r][1] for r in self.from_tf))
        return out

    def _values(self, stamp: int) -> dict[str, np.ndarray | None]:
        values: dict[str, np.ndarray | None] = {}
        for name, roles in self.columns.items():
            parts = []
            for role in roles:
                if role in self.cfg.transforms:
                    found = tf_values(self.tree, self.cfg, role, np.array([stamp]),
                                      self.sync[role][1])
                    parts.append(found[0][0] if found is not None and found[1][0] else None)
                    continue
                stream, (policy, tolerance, window, _) = self.streams[role], self.sync[role]
                if not stream.stamps:
                    parts.append(None)
                    continue
                value, _, ok = resample(np.array([stamp]), np.array(stream.stamps, np.int64),
                                        np.stack(stream.values), policy, tolerance, window,
                                        QUATERNIONS.get(role))
                parts.append(value[0] if ok[0] else None)
            ok = all(p is not None for p in parts)
            values[name] = (parts[0] if len(parts) == 1 else np.stack(parts)) if ok else None
        return values


def _call(fn: Callable[[Any, Context], Any], context: Context, msg: Any) -> Any:
    return fn(msg, context)


class _GelStream:
    """A tactile role's values one gel message at a time (ingest decodes an episode's at once):
    a ``32FC2`` marker field as ingest decodes it; a raw or compressed gel picture through
    ingest's marker tracker, whose unloaded reference is the first picture the stream gives
    (ingest takes an episode's first), lost markers filled as ingest fills them
    (``gel.fill_lost``)."""

    def __init__(self, fn: Callable[[Any, Context], Any], context: Context):
        self.fn, self.context = fn, context
        self.tracker: Any = None  # ingest.markers.MarkerTracker, from the first picture

    def __call__(self, msg: Any) -> np.ndarray:
        if getattr(msg, "encoding", None) == TACTILE_ENCODING:
            return self.fn([msg], self.context)[0]
        from ingest.markers import MarkerTracker, fill_lost, gray  # OpenCV: raw pictures only

        gel = self.context.cfg.gel
        try:
            picture = gray(msg)
            if self.tracker is None:
                self.tracker = MarkerTracker(picture, gel.grid, gel.marker_px, gel.mm_per_px,
                                             gel.max_step_px, gel.min_found)
                field = self.tracker.field(self.tracker.reference)
            else:
                field = self.tracker.step(picture)
        except ValueError as exc:
            raise DataError(f"{self.context.role}: {exc}") from None
        return fill_lost(field[None], gel.fill_lost)[0][0]


# ----------------------------------------------------------------------------- serving


class FrameQueue:
    """Frames between the source's thread and the model, at most ``size``: a full queue
    drops its oldest frame (``drop``) or makes the source wait."""

    def __init__(self, size: int, drop: bool):
        self.frames: collections.deque[Frame] = collections.deque()
        self.size, self.drop, self.dropped, self.closed = size, drop, 0, False
        self.error: BaseException | None = None
        self.lock = threading.Condition()

    def put(self, frame: Frame) -> None:
        with self.lock:
            while not self.drop and len(self.frames) >= self.size and not self.closed:
                self.lock.wait()
            if len(self.frames) >= self.size:
                self.frames.popleft()
                self.dropped += 1
            self.frames.append(frame)
            self.lock.notify_all()

    def get(self) -> Frame | None:
        """The next frame, or None when the source has ended and the queue is empty."""
        with self.lock:
            while not self.frames and not self.closed:
                self.lock.wait()
            frame = self.frames.popleft() if self.frames else None
            self.lock.notify_all()
            return frame

    def close(self, error: BaseException | None = None) -> None:
        with self.lock:
            self.closed, self.error = True, self.error or error
            self.lock.notify_all()


class Sink(Protocol):
    """Where predictions go: ``write`` one frame's, ``close`` at the end (also after an
    error while serving: what was served is kept), ``abort`` when serving never started."""

    def write(self, frame: Frame, pred: Prediction, frame_id: str, log_ns: int) -> None: ...

    def close(self) -> None: ...

    def abort(self) -> None: ...


class McapSink:
    """An MCAP file of predictions (:data:`TOPICS`), written atomically, that Foxglove and
    Rerun open; every message has the header stamp of its input cloud and is logged at the
    cloud's arrival plus the measured latency (kept increasing: a replay as fast as possible
    queues its frames). ``info`` goes in a ``unic.live`` Metadata record."""

    def __init__(self, path: Path, info: dict[str, str]):
        self.file = McapFile(path)
        self.file.add_metadata("unic.live", info)
        self.last_ns = 0

    def write(self, frame: Frame, pred: Prediction, frame_id: str, log_ns: int) -> None:
        stamp, log_ns = frame.stamp_ns, max(log_ns, self.last_ns + 1)
        self.last_ns = log_ns
        if pred.affordance is not None:
            self.file.write_message(TOPICS["affordance"], "sensor_msgs/msg/PointCloud2",
                                    pointcloud2(stamp, frame_id, pred.points[0],
                                                {"affordance": pred.affordance[0]}), log_ns)
        self.file.write_message(TOPICS["patch"], "sensor_msgs/msg/PointCloud2",
                                pointcloud2(stamp, frame_id, pred.patches[0]), log_ns)
        self.file.write_message(TOPICS["point"], "geometry_msgs/msg/PointStamped",
                                point_stamped(stamp, frame_id, pred.contact_point[0]), log_ns)

    def close(self) -> None:
        self.file.close()

    def abort(self) -> None:
        """Drop the file: nothing is left beside its path."""
        self.file.abort()


class RerunSink:
    """A live Rerun stream: the sampled cloud coloured by affordance (each point's value kept
    with it), the contact patch and point in their frame's view coordinates, and the latency.
    ``viewer``: spawn the native viewer; ``url``: stream to a running viewer or web-viewer
    server (:func:`serve_web_viewer`); ``save``: write the stream to an ``.rrd`` file."""

    def __init__(self, viewer: bool = False, url: str | None = None,
                 save: Path | None = None):
        import rerun as rr
        import rerun.blueprint as rrb

        self.rr = rr
        self.rec = rr.RecordingStream("unic-live")
        blueprint = rrb.Blueprint(rrb.Horizontal(
            rrb.Spatial3DView(origin="/frame", name="contact"),
            rrb.TimeSeriesView(origin="/latency", name="latency (ms)"), column_shares=[3, 1]),
            collapse_panels=True)
        if url is not None:
            self.rec.connect_grpc(url, default_blueprint=blueprint)
        elif viewer:
            self.rec.spawn(default_blueprint=blueprint)
        self.save, self.temp = save, None
        if url is None and not viewer and save is not None:
            self.temp = temp_sibling(save)  # renamed to ``save`` by close, dropped by abort
            self.rec.save(self.temp, default_blueprint=blueprint)
        self.frame_id = ""

    def write(self, frame: Frame, pred: Prediction, frame_id: str, log_ns: int) -> None:
        rr, rec = self.rr, self.rec
        if frame_id != self.frame_id:
            rec.log("/frame", view_coordinates(frame_id), static=True)
            self.frame_id = frame_id
        rec.set_time("sensor_time", timestamp=np.datetime64(frame.stamp_ns, "ns"))
        if pred.affordance is not None:
            log_affordance(rec, "/frame/cloud", pred.points[0], pred.affordance[0])
        rec.log("/frame/patch", rr.Points3D(pred.patches[0], colors=[255, 40, 40], radii=0.004))
        point = pred.contact_point[0]
        rec.log("/frame/contact_point", rr.Points3D(point[None], colors=[255, 220, 0], radii=0.01)
                if np.isfinite(point).all() else rr.Clear(recursive=False))
        rec.log("/latency/total", rr.Scalars((log_ns - frame.log_ns) * 1e-6))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()  # closes the file sink, if any
        if self.temp is not None:
            publish(self.temp, self.save)

    def abort(self) -> None:
        """End the stream; a file being saved is removed (a live stream cannot be taken back,
        but nothing was logged to it yet)."""
        self.rec.disconnect()
        if self.temp is not None:
            self.temp.unlink(missing_ok=True)


@dataclass
class WebViewer:
    """A Rerun web viewer served on 127.0.0.1: its page, the gRPC URL an SDK streams to, and
    the server (in a process group of its own: the ``rerun`` script starts the viewer binary
    as a child)."""

    url: str
    grpc: str
    process: subprocess.Popen

    def wait(self) -> int:
        """Until the server exits; its exit code."""
        return self.process.wait()

    def stop(self) -> None:
        """Stop the server and its children."""
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            self.process.wait()


def serve_web_viewer(grpc_port: int = 0, web_port: int = 0,
                     recording: Path | None = None) -> WebViewer:
    """Rerun's web viewer served on 127.0.0.1 only (the Rerun CLI with ``--bind``; the SDK's
    ``serve_web_viewer`` binds every interface), optionally loaded with ``recording``. Port 0
    picks a free one; the page uses WebGL (``renderer=webgl``), which works without a GPU."""
    beside = Path(sys.executable).with_name("rerun")  # the environment's own, PATH or not
    rerun = str(beside) if beside.is_file() else shutil.which("rerun")
    if rerun is None:
        raise ConfigError("no rerun command beside this Python or on PATH (it comes with "
                          "rerun-sdk)")
    grpc_port, web_port = grpc_port or _free_port(), web_port or _free_port()
    grpc = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    command = [rerun, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
               "--web-viewer-port", str(web_port), "--hide-welcome-screen"]
    server = WebViewer(f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(grpc)}"
                       f"&renderer=webgl", grpc, subprocess.Popen(
                           [*command, *([str(recording)] if recording else [])],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True))
    deadline = time.monotonic() + 30
    while not _listening(web_port):
        if server.process.poll() is not None or time.monotonic() > deadline:
            server.stop()
            raise DataError(f"the Rerun web viewer did not start on 127.0.0.1:{web_port}")
        time.sleep(0.05)
    return server


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


# ----------------------------------------------------------------------------- the runner


@dataclass
class LiveReport:
    """What a live run did: clouds synchronised (``frames``), frames served, dropped by the
    queue and rejected (too few points in the crop, as ingest drops them), depth images that
    came before their camera's intrinsics (``unready``), and per stage
    (:data:`STAGES`) the latency of every served frame, ms."""

    frames: int = 0
    served: int = 0
    dropped: int = 0
    rejected: int = 0
    unready: int = 0  # depth images before the camera's first CameraInfo
    latency: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})

    def percentiles(self) -> dict[str, tuple[float, float]]:
        """Per stage (p50, p99) in ms (NaN when nothing was served)."""
        return {s: (float(np.percentile(v, 50)), float(np.percentile(v, 99))) if v else
                (float("nan"), float("nan")) for s, v in self.latency.items()}

    def summary(self) -> str:
        """A few lines for a person: counts, then p50 / p99 per stage."""
        lines = [f"{self.frames} frames, {self.served} served, {self.dropped} dropped (the model "
                 f"was busy), {self.rejected} rejected (too few points in the crop)"
                 + (f", {self.unready} depth images before the first CameraInfo"
                    if self.unready else ""),
                 "latency ms   " + "  ".join(f"{s:>8}" for s in STAGES)]
        stats = self.percentiles()
        for i, name in enumerate(("p50", "p99")):
            lines.append(f"{name:<13}" + "  ".join(f"{stats[s][i]:>8.2f}" for s in STAGES))
        return "\n".join(lines)


def run_live(estimator: ContactEstimator, source: Source, sinks: Sequence[Sink],
             cfg: IngestConfig, live: LiveConfig, transform: np.ndarray | None = None,
             frame_id: str | None = None,
             on_frame: Callable[[LiveReport], None] | None = None) -> LiveReport:
    """Serve ``estimator`` on ``source`` until it ends (or Ctrl-C), publishing to ``sinks``.

    The source is read in a thread of its own and synchronised and queued in another; the
    model serves in the calling thread. ``transform`` (4, 4) maps the predictions from the
    cloud's frame to ``frame_id``. The sinks are closed at the end, also when serving ends
    with an error (the frames served before it are kept); a fault before serving starts
    (preparing the model or the synchronisation, Ctrl-C there) aborts them, leaving no file.
    Every set of missing modalities is prepared first (a sensor may drop out mid-stream).
    """
    report = LiveReport()
    try:
        if transform is not None:
            transform = rigid_transform(transform)  # checked once, not on every frame
        estimator.warm_up(estimator.missing_sets())
        sync = Synchroniser(cfg, estimator.modalities, round(live.max_wait_ms * 1e6))
    except BaseException:
        for sink in sinks:
            sink.abort()
        raise
    queue = FrameQueue(live.queue, drop=source.speed > 0)

    def publish(frames: list[Frame]) -> None:
        for frame in frames:
            report.frames += 1
            queue.put(frame)

    def produce() -> None:
        """Synchronise the source's events; at a speed above 0, also when a cloud's wait runs
        out between messages (log time taken on from the latest message by the wall clock)."""
        events = _events(source)
        last_log, last_wall = 0, time.perf_counter()

        def clock() -> int:
            return last_log + round((time.perf_counter() - last_wall) * 1e9 * source.speed)

        try:
            while not queue.closed:
                wait = sync.due_in(clock()) if source.speed > 0 else None
                try:
                    event = events.get(timeout=None if wait is None else wait / source.speed)
                except queues.Empty:
                    publish(sync.due(clock()))
                    continue
                if isinstance(event, BaseException):
                    raise event
                if event is None:
                    break
                last_log, last_wall = event.log_ns, time.perf_counter()
                publish(sync.push(event, last_wall))
            publish(sync.flush())
        except BaseException as exc:  # handed to the serving thread, which raises it
            queue.close(exc)
        queue.close()

    producer = threading.Thread(target=produce, name="unic-live-source", daemon=True)
    producer.start()
    try:
        while (frame := queue.get()) is not None:
            _serve(estimator, frame, sinks, source.episode_id, transform, frame_id, report)
            if on_frame is not None:
                on_frame(report)
    except KeyboardInterrupt:
        pass
    finally:
        queue.close()
        report.dropped, report.unready = queue.dropped, sync.unready
        for sink in sinks:
            sink.close()
    if queue.error is not None:
        raise queue.error
    return report


def _events(source: Source) -> queues.Queue:
    """The source's events, read by a thread of its own into a queue that ends with None (or
    the exception that ended the source)."""
    events: queues.Queue = queues.Queue()

    def read() -> None:
        try:
            for event in source:
                events.put(event)
            events.put(None)
        except BaseException as exc:
            events.put(exc)

    threading.Thread(target=read, name="unic-live-read", daemon=True).start()
    return events


def _serve(estimator: ContactEstimator, frame: Frame, sinks: Sequence[Sink], episode_id: str,
           transform: np.ndarray | None, frame_id: str | None, report: LiveReport) -> None:
    """Crop, sample and predict one frame, publish it, and record its latency."""
    start = time.perf_counter()
    seed = estimator.preprocess.sampling.seed
    try:
        cropped = estimator.crop(frame.cloud)
        cropped_at = time.perf_counter()
        points = estimator.sample(cropped, frame_rng(seed, episode_id, frame.stamp_ns))
    except InputError:
        report.rejected += 1
        return
    sampled_at = time.perf_counter()
    pred = estimator.predict(points=points, sampled=True, **frame.values)
    if transform is not None:
        pred = pred.transformed(transform)
    predicted_at = time.perf_counter()
    log_ns = frame.log_ns + round((predicted_at - frame.arrived) * 1e9)
    for sink in sinks:
        sink.write(frame, pred, frame_id or frame.frame_id, log_ns)
    done = time.perf_counter()
    for stage, ms in zip(STAGES[:-1], np.diff([frame.arrived, frame.ready, start, cropped_at,
                                               sampled_at, predicted_at, done]) * 1e3,
                         strict=True):
        report.latency[stage].append(float(ms))
    report.latency["total"].append((done - frame.arrived) * 1e3)
    report.served += 1

