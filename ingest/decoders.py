"""Role decoders: the messages of a stream role to numpy, by the messages' own layout.

The decoder table is keyed by (stream role, message type): ingest accepts a topic of a role
when a decoder is registered for the pair, so a new message type (or the role of a new
modality, :mod:`store.modalities`) is one :func:`register_decoder` entry and its test. A role
may also be decoded from any message by field paths (``fields`` in the ingest config) or, for
poses, from TF (:mod:`ingest.tf`); all three end in the role's one value function
(:data:`ROLE_VALUES`: orientation -> unit quaternion, force and torque -> wrench, ...).

A decoder takes one message (attribute access, byte arrays with the buffer protocol) and a
:class:`Context` (the config, the role, the log's auxiliary messages such as a depth camera's
``CameraInfo``); a *sequence* decoder takes all of an episode's messages of the role at once
(a marker tracker needs the reference frame). Both raise ``ValueError`` with a short reason
when a message contradicts its own declaration; the caller turns that into a file-level
:class:`store.errors.DataError`. Values that are merely bad (NaN, infinite, a zero quaternion, a
lost marker) are returned as they are: judging them is a frame-level matter for
:mod:`ingest.episode`. The reference role's decoder (the point cloud) returns the x, y, z
columns for cropping; every other decoder returns one sample of its column, float32.
"""

from __future__ import annotations

import functools
import itertools
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ingest.tf import has_direction
from store.contract import TACTILE_ENCODING

if TYPE_CHECKING:
    from ingest.config import IngestConfig
    from ingest.formats.base import LogMessage

__all__ = ["POINTFIELD_TYPES", "QUATERNIONS", "ROLE_VALUES", "Context", "Decoder",
           "canonical_quaternion", "cloud_columns", "decoder", "decoders", "depth_columns",
           "field_decoder", "markers", "register_decoder", "role_value", "stamp_ns"]


@dataclass(frozen=True)
class Context:
    """What a decoder may need besides its messages: the ingest config, the role, the log's
    auxiliary messages by topic (``CameraInfo`` of a depth camera), and ``notes``, where a
    decoder leaves one-line remarks for the summary (markers filled)."""

    cfg: IngestConfig
    role: str
    aux: Mapping[str, Sequence[LogMessage]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Decoder:
    """A registered decoder: ``fn(message, context)`` (or, with ``sequence``,
    ``fn(messages, context)`` -> (S, ...) values); ``aux(config)`` names the auxiliary topics
    it reads."""

    fn: Callable[..., Any]
    sequence: bool = False
    aux: Callable[[IngestConfig], tuple[str, ...]] = lambda cfg: ()


POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
"""``sensor_msgs/PointField`` datatype codes -> numpy type codes (byte order added)."""


def stamp_ns(msg: Any) -> int:
    """Header stamp in ns since the epoch (0 when the sender left it unset)."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def cloud_columns(msg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z of every point of a ``sensor_msgs/PointCloud2`` as three (N,) views of the
    message's bytes (float32 or float64, in the message's byte order; no copy).

    Fields are located by name, offset and datatype (any ``point_step``, extra fields
    ignored), the byte order follows ``is_bigendian`` and rows may be padded (``row_step``).
    Invalid points (NaN, infinite, at (0, 0, 0)) are still there: :func:`store.preprocess.crop`
    removes them.
    """
    order = ">" if msg.is_bigendian else "<"
    declared = {f.name: f for f in msg.fields}
    missing = [c for c in "xyz" if c not in declared]
    if missing:
        raise ValueError(f"PointCloud2 has no field {missing[0]!r} (fields: "
                         f"{', '.join(declared) or 'none'})")
    formats = []
    for c in "xyz":
        f = declared[c]
        if f.datatype not in (7, 8) or f.count != 1:
            raise ValueError(f"PointCloud2 field {c!r} has datatype {f.datatype} count "
                             f"{f.count}, expected one float32 or float64")
        formats.append(order + POINTFIELD_TYPES[f.datatype])
    width, height, step = int(msg.width), int(msg.height), int(msg.point_step)
    _check_spans(declared, step)
    dtype = np.dtype({"names": list("xyz"), "formats": formats,
                      "offsets": [declared[c].offset for c in "xyz"], "itemsize": step})
    row, row_step = width * step, int(msg.row_step)
    if row_step < row or len(msg.data) < row_step * (height - 1) + row:
        raise ValueError(f"PointCloud2 data ({len(msg.data)} bytes) is shorter than declared "
                         f"({height} x {width} points, point_step {step}, row_step "
                         f"{row_step})")
    raw = np.frombuffer(msg.data, np.uint8)
    if height > 1 and row_step != row:
        # the last row's padding may be missing: pad so the rows reshape, then drop padding
        raw = np.pad(raw, (0, max(row_step * height - len(raw), 0)))
        rows = raw[: row_step * height].reshape(height, row_step)  # (H, row_step)
        raw = np.ascontiguousarray(rows[:, :row]).reshape(-1)  # (H * W * point_step,)
    points = raw[: row * height].view(dtype)  # (H * W,) records
    return points["x"], points["y"], points["z"]


def _check_spans(declared: dict[str, Any], step: int) -> None:
    """x, y and z must each lie inside one point (``point_step`` bytes) and not overlap (a
    float64 declared where float32 values lie reads two of them as one number)."""
    spans = sorted((int(declared[c].offset), int(declared[c].offset)
                    + (8 if declared[c].datatype == 8 else 4), c) for c in "xyz")
    for start, end, c in spans:
        if start < 0 or end > step:
            raise ValueError(f"PointCloud2 field {c!r} (bytes {start} to {end}) lies outside "
                             f"point_step {step}")
    for (_, end, a), (start, _, b) in itertools.pairwise(spans):
        if start < end:
            raise ValueError(f"PointCloud2 fields {a!r} and {b!r} overlap (a wrong datatype or "
                             "offset)")


def markers(msg: Any) -> np.ndarray:
    """Marker displacement of a ``32FC2`` ``sensor_msgs/Image`` as (H, W, 2) float32."""
    if msg.encoding != TACTILE_ENCODING:
        raise ValueError(f"tactile image has encoding {msg.encoding!r}, expected "
                         f"{TACTILE_ENCODING!r}")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if step < w * 8 or len(msg.data) < step * h:
        raise ValueError(f"tactile image data ({len(msg.data)} bytes) is shorter than declared "
                         f"({h} x {w}, step {step})")
    dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    rows = np.frombuffer(msg.data, np.uint8, count=step * h).reshape(h, step)  # (H, step)
    pixels = np.ascontiguousarray(rows[:, : w * 8]).view(dtype)  # (H, W * 2)
    return pixels.reshape(h, w, 2).astype(np.float32)  # (H, W, 2)


def canonical_quaternion(q: Any) -> np.ndarray:
    """A quaternion (x, y, z, w) as float32, normalised and with w >= 0 (q and -q are the same
    rotation); NaN where it has no direction. ``q`` is an object with x, y, z, w or (4,)."""
    q = _vector(q, "xyzw")
    if not has_direction(q):
        return np.full(4, np.nan, np.float32)
    q = q / np.linalg.norm(q)
    return (q if q[3] >= 0 else -q).astype(np.float32)


def _vector(value: Any, axes: str) -> np.ndarray:
    """A message vector (an object with ``axes`` attributes, or a sequence) as float64."""
    if all(hasattr(value, a) for a in axes):
        return np.array([getattr(value, a) for a in axes], dtype=np.float64)
    out = np.asarray(value, dtype=np.float64).reshape(-1)
    if out.shape != (len(axes),):
        raise ValueError(f"expected {len(axes)} values ({', '.join(axes)}), got {out.shape}")
    return out


RoleValue = Callable[[Mapping[str, Any], "IngestConfig"], np.ndarray]

ROLE_VALUES: dict[str, tuple[tuple[str, ...], RoleValue]] = {
    "ee_pose": (("orientation",), lambda p, cfg: canonical_quaternion(p["orientation"])),
    "tcp_in_camera": (("position", "orientation"), lambda p, cfg: np.concatenate(
        [_vector(p["position"], "xyz").astype(np.float32),
         canonical_quaternion(p["orientation"])])),
    "wrench": (("force", "torque"), lambda p, cfg: (
        (-1.0 if cfg.flip_wrench else 1.0)
        * np.concatenate([_vector(p["force"], "xyz"), _vector(p["torque"], "xyz")])
    ).astype(np.float32)),
}
"""Role -> (the parts its value is made of, how): the one place a pose or wrench role's value
is defined, whether it comes from its own message type, field paths or TF."""

QUATERNIONS: dict[str, slice] = {"ee_pose": slice(0, 4), "tcp_in_camera": slice(3, 7)}
"""Role -> where its value holds an orientation quaternion (x, y, z, w): interpolated by
slerp, not component-wise (:func:`ingest.sync.resample`)."""


def role_value(role: str, parts: Mapping[str, Any], cfg: IngestConfig) -> np.ndarray:
    """The value of ``role`` from its named ``parts`` (e.g. force and torque vectors)."""
    return ROLE_VALUES[role][1](parts, cfg)


def field_decoder(role: str, paths: Mapping[str, str]) -> Decoder:
    """A decoder of ``role`` from any message, reading each part of :data:`ROLE_VALUES` at a
    dotted field path (``{"force": "reading.force", "torque": "reading.torque"}``)."""
    needed = ROLE_VALUES[role][0] if role in ROLE_VALUES else ()
    if not needed:
        raise ValueError(f"fields.{role}: field paths decode the roles "
                         f"{', '.join(ROLE_VALUES)} only")
    missing = [part for part in needed if part not in paths]
    if missing:
        raise ValueError(f"fields.{role}: needs field paths for {', '.join(needed)}")
    getters = {part: operator.attrgetter(path) for part, path in paths.items()}

    def decode(msg: Any, ctx: Context) -> np.ndarray:
        try:
            parts = {part: get(msg) for part, get in getters.items()}
        except AttributeError as exc:
            raise ValueError(f"field path of {role}: {exc}") from None
        return role_value(role, parts, ctx.cfg)

    return Decoder(decode)


def depth_columns(msg: Any, ctx: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z (N,) of a depth ``sensor_msgs/Image`` (16UC1 in ``depth.unit_16uc1`` metres per
    count, 32FC1 in metres) deprojected with the pinhole intrinsics of the log's
    ``CameraInfo`` (``depth.camera_info``): the optical frame, as a PointCloud2 would be.
    Pixels without depth give (0, 0, 0) or NaN, which the crop removes."""
    topic = ctx.cfg.depth.camera_info
    infos = ctx.aux.get(topic, ())
    if not infos:
        raise ValueError(f"depth image without camera intrinsics: no CameraInfo on {topic}")
    k = np.asarray(infos[0].msg.k, dtype=np.float64).reshape(3, 3)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    kinds = {"16UC1": ("u2", ctx.cfg.depth.unit_16uc1), "mono16": ("u2", ctx.cfg.depth.unit_16uc1),
             "32FC1": ("f4", 1.0)}
    if msg.encoding not in kinds:
        raise ValueError(f"depth image has encoding {msg.encoding!r}, expected 16UC1 or 32FC1")
    code, unit = kinds[msg.encoding]
    size = np.dtype(code).itemsize
    if step < w * size or len(msg.data) < step * h:
        raise ValueError(f"depth image data ({len(msg.data)} bytes) is shorter than declared "
                         f"({h} x {w}, step {step})")
    rows = np.frombuffer(msg.data, np.uint8, count=step * h).reshape(h, step)  # (H, step)
    order = ">" if msg.is_bigendian else "<"
    z = np.ascontiguousarray(rows[:, : w * size]).view(order + code).astype(np.float32) * unit
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)  # pixel rows, columns
    x = (u - k[0, 2]) * z / k[0, 0]
    y = (v - k[1, 2]) * z / k[1, 1]
    return x.ravel(), y.ravel(), z.ravel()


_DECODERS: dict[tuple[str, str], Decoder] = {}


def register_decoder(role: str, msgtype: str, sequence: bool = False,
                     aux: Callable[[IngestConfig], tuple[str, ...]] = lambda cfg: ()
                     ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorator: register the decoder of stream ``role`` for ROS 2 type ``msgtype``
    (``pkg/msg/Type``); a pair already taken is a ``ValueError``."""

    def add(fn: Callable[..., Any]) -> Callable[..., Any]:
        if (role, msgtype) in _DECODERS:
            raise ValueError(f"a decoder for {role} / {msgtype} is already registered")
        _DECODERS[(role, msgtype)] = Decoder(fn, sequence, aux)
        return fn

    return add


def decoder(role: str, msgtype: str, cfg: IngestConfig | None = None) -> Decoder | None:
    """The decoder of ``role`` for ``msgtype`` (field paths in ``cfg`` take any type), or
    None when there is none."""
    if cfg is not None and role in cfg.fields:
        return field_decoder(role, cfg.fields[role])
    return _DECODERS.get((role, msgtype))


def decoders(role: str) -> list[str]:
    """The message types a decoder is registered for, for ``role``."""
    return sorted(t for r, t in _DECODERS if r == role)


def _pose_parts(msg: Any) -> dict[str, Any]:
    return {"position": msg.pose.position, "orientation": msg.pose.orientation}


register_decoder("points", "sensor_msgs/msg/PointCloud2")(lambda msg, ctx: cloud_columns(msg))
register_decoder("points", "sensor_msgs/msg/Image",
                 aux=lambda cfg: (cfg.depth.camera_info,))(depth_columns)
for _role in ("ee_pose", "tcp_in_camera"):
    register_decoder(_role, "geometry_msgs/msg/PoseStamped")(
        functools.partial(lambda role, msg, ctx: role_value(role, _pose_parts(msg), ctx.cfg),
                          _role))


def _gel(messages: Sequence[Any], ctx: Context) -> np.ndarray:
    """A tactile role's samples (S, H, W, 2) mm: ``32FC2`` marker images as they are, raw gel
    pictures through the marker tracker (:mod:`ingest.markers`): lost markers filled from
    their neighbours up to ``gel.fill_lost`` of a frame, NaN beyond."""
    if all(getattr(m, "encoding", None) == TACTILE_ENCODING for m in messages):
        return np.stack([markers(m) for m in messages])
    from ingest.markers import fill_lost, gray, track  # OpenCV: for raw gel pictures only

    gel = ctx.cfg.gel
    tracked = track([gray(m) for m in messages], gel.grid, gel.marker_px, gel.mm_per_px,
                    gel.max_step_px, gel.min_found)
    field, filled = fill_lost(tracked.displacement, gel.fill_lost)
    if filled:
        ctx.notes.append(f"{int(tracked.lost.sum())} markers lost over {len(messages)} gel "
                         f"images, {filled} filled from their neighbours (gel.fill_lost)")
    return field


for _side in ("left", "right"):
    for _type in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
        register_decoder(f"tactile_{_side}", _type, sequence=True)(_gel)
register_decoder("wrench", "geometry_msgs/msg/WrenchStamped")(
    lambda msg, ctx: role_value("wrench", {"force": msg.wrench.force,
                                           "torque": msg.wrench.torque}, ctx.cfg))
