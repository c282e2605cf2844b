"""The recording contract: what a rig writes and what ingest expects by default.

One MCAP file per episode, ROS 2 profile, CDR message encoding, ``ros2msg`` schemas carrying the
full message definition. Every stream is stamped by its own sensor clock (``header.stamp``); the
MCAP log time is when the recorder received the message. The streams themselves (roles, default
topics, message types, frames) belong to the modalities that read them: :mod:`store.modalities`.
This module sits on the ground floor so that the rig (:mod:`record`), :mod:`ingest` and the store
share one definition; nothing else defines these constants.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Literal

__all__ = [
    "ANNOTATION_FORMAT",
    "ANNOTATION_SUFFIX",
    "CAMERAS",
    "CONTACT_KINDS",
    "CONTACT_SURFACES",
    "EPISODE_METADATA",
    "FT_MOUNT",
    "MAX_LABEL",
    "MAX_SEED",
    "MESSAGE_ENCODING",
    "NOMINAL_RATE_HZ",
    "OBJECT_SETS",
    "PROFILE",
    "RIGS",
    "SCHEMA_ENCODING",
    "TACTILE_ENCODING",
    "TACTILE_GRID",
    "EpisodeInfo",
    "Mount",
    "check_labels",
]

PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"

NOMINAL_RATE_HZ = 10.0
"""Every stream is published at this nominal rate."""

TACTILE_GRID = (7, 9)
"""Marker grid of one GelSight-Mini-like finger: (rows = image height, columns = image width)."""

TACTILE_ENCODING = "32FC2"
"""Tactile images: one pixel per marker, two float32 channels (dx, dy) in millimetres."""

EPISODE_METADATA = "unic.episode"
"""Name of the MCAP Metadata record that carries :class:`EpisodeInfo`."""

ANNOTATION_SUFFIX = ".contacts.json"
"""Sidecar annotation file of ``<stem>.mcap`` (or of a rosbag2 folder ``<stem>/``)."""
LOG_SUFFIXES = (".mcap", ".bag")
"""File suffixes of single-file logs (MCAP, ROS 1 bag); a rosbag2 log is a folder. A log's
stem (its name without them) names its sidecar and, by default, its episode."""

ANNOTATION_FORMAT = "unic.contact-annotation/1"

ContactKind = Literal["none", "point", "line", "patch", "chain"]
ContactSurface = Literal["none", "table", "object"]
ObjectSet = Literal["seen", "unseen"]
Rig = Literal["sim", "real"]
Camera = Literal["static", "moving"]
CONTACT_KINDS: tuple[str, ...] = ("none", "point", "line", "patch", "chain")
CONTACT_SURFACES: tuple[str, ...] = ("none", "table", "object")
OBJECT_SETS: tuple[str, ...] = ("seen", "unseen")
RIGS: tuple[str, ...] = ("sim", "real")
CAMERAS: tuple[str, ...] = ("static", "moving")
MAX_SEED = 2**63 - 1
"""Largest episode seed (the store's ``seed`` column is int64; seeds are >= 0)."""
MAX_LABEL = 256
"""Longest text field of the episode metadata (id, object name), in characters."""


@dataclass(frozen=True)
class Mount:
    """Where a sensor sits on the tool: its origin in the TCP frame (m) and the rotation of its
    axes into the TCP's (quaternion x, y, z, w)."""

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if len(self.translation) != 3 or not all(map(math.isfinite, self.translation)):
            raise ValueError(f"translation {list(self.translation)} is not 3 finite metres")
        norm = math.sqrt(sum(q * q for q in self.rotation)) if len(self.rotation) == 4 else 0
        if not abs(norm - 1.0) <= 1e-3:  # NaN too
            raise ValueError(f"rotation {list(self.rotation)} is not a unit quaternion "
                             "(x, y, z, w)")


FT_MOUNT = Mount(translation=(0.0, 0.0, -0.15))
"""The recording contract's F/T sensor: on the wrist, 0.15 m behind the TCP along the tool's
-z, axes as the TCP's (docs/recording.md). The simulated rig mounts it there; a real rig gives
its own in the ingest config (``ft_mount``), the store keeps it, and the replays draw the
wrench there. The model does not read it: the wrench stays in the sensor's frame."""


def _check_one_of(name: str, value: object, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} {value!r} is not one of {allowed}")


def check_labels(object_set: object, contact_kind: object, contact_surface: object) -> None:
    """Raise ``ValueError`` when a label is outside the contract's vocabulary, or when
    ``contact_kind`` and ``contact_surface`` disagree on contact (``"none"`` only together)."""
    _check_one_of("object_set", object_set, OBJECT_SETS)
    _check_one_of("contact_kind", contact_kind, CONTACT_KINDS)
    _check_one_of("contact_surface", contact_surface, CONTACT_SURFACES)
    if (contact_kind == "none") != (contact_surface == "none"):
        raise ValueError(f"contact_kind {contact_kind!r} and contact_surface "
                         f"{contact_surface!r} disagree on contact")

@dataclass(frozen=True)
class EpisodeInfo:
    """Episode facts written as the ``unic.episode`` MCAP Metadata record.

    ``contact_surface`` says what the grasped object touches: the table (the paper's single
    contact subset when ``contact_kind`` is point, line or patch), another object, or nothing.
    """

    episode_id: str
    object: str
    object_set: ObjectSet
    contact_kind: ContactKind
    contact_surface: ContactSurface
    rig: Rig
    seed: int
    camera: Camera = "static"

    def to_metadata(self) -> dict[str, str]:
        """The string-to-string mapping an MCAP Metadata record holds."""
        return {k: json.dumps(v) if isinstance(v, int) else str(v) for k, v in asdict(self).items()}

    @classmethod
    def from_metadata(cls, data: dict[str, str]) -> EpisodeInfo:
        """Inverse of :meth:`to_metadata`; raises ``KeyError`` or ``ValueError`` on bad records."""
        names = {f.name for f in fields(cls)}
        values: dict[str, object] = {k: v for k, v in data.items() if k in names}
        values["seed"] = int(data["seed"])
        info = cls(**values)  # type: ignore[arg-type]
        info.validate()
        return info

    def validate(self) -> None:
        """Raise ``ValueError`` when a field is outside the contract's vocabulary (see
        :func:`check_labels`)."""
        check_labels(self.object_set, self.contact_kind, self.contact_surface)
        _check_one_of("rig", self.rig, RIGS)
        _check_one_of("camera", self.camera, CAMERAS)
        if not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"seed {self.seed} is outside 0 to 2^63 - 1")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, str) and not 0 < len(value) <= MAX_LABEL:
                raise ValueError(f"{f.name} has {len(value)} characters, expected 1 to "
                                 f"{MAX_LABEL}")
