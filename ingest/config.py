"""Ingest configuration: modalities, role-to-topic mapping, synchronisation, crop, sampling,
splits, output.

The crop and sampling sections are :mod:`store.preprocess`'s configs (the inference API
applies them too), re-exported here.

Defaults are the recording contract (the roles of :mod:`store.modalities`) and the simulated
rig; a TOML file (``configs/ingest/default.toml`` documents every key) overrides them, then
command-line overrides. Only :meth:`IngestConfig.content` decides what a stored frame holds:
two ingests into one store must agree on it (and on :attr:`IngestConfig.modalities`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from configs import load_layered
from store.config import to_dict
from store.contract import FT_MOUNT, NOMINAL_RATE_HZ, TACTILE_GRID, Mount
from store.modalities import REFERENCE, Modality, modalities, modality, roles
from store.preprocess import CropConfig, SamplingConfig

__all__ = [
    "AnnotationConfig",
    "CropConfig",
    "DepthConfig",
    "GelImageConfig",
    "IngestConfig",
    "Mount",
    "SamplingConfig",
    "SplitConfig",
    "StreamSync",
    "SyncConfig",
    "TransformConfig",
    "load_ingest_config",
]


def _default_modalities() -> tuple[str, ...]:
    return tuple(m.name for m in modalities())


def _default_topics() -> dict[str, str]:
    return {r.name: r.topic for r in roles()}


@dataclass(frozen=True)
class StreamSync:
    """How one stream is synchronised to the cloud stamps (:func:`ingest.sync.resample`).

    ``policy`` is ``nearest``, ``hold``, ``linear`` or ``mean``; ``tolerance_ms`` (None: the
    sync tolerance) bounds how far a used sample may lie from the stamp; ``window_ms`` is the
    ``mean`` window centred on the stamp (None: one cloud period); ``rate_hz`` is the stream's
    own nominal rate (None: the cloud's), which ingest compares with the log's.
    """

    policy: Literal["nearest", "hold", "linear", "mean"] = "nearest"
    tolerance_ms: float | None = None
    window_ms: float | None = None
    rate_hz: float | None = None

    def __post_init__(self) -> None:
        for name in ("tolerance_ms", "window_ms", "rate_hz"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"{name} must be positive, got {value}")


@dataclass(frozen=True)
class SyncConfig:
    """Synchronisation to the point-cloud stamps: nominal rate (Hz), tolerance (ms), and per
    stream role its own policy (``streams``; roles not named: nearest within the tolerance).

    ``tolerance_ms`` None means half the period, ``500 / rate_hz``; it stays None in the config
    (so that a later layer changing ``rate_hz`` moves it too) and :attr:`tolerance` resolves it.
    """

    rate_hz: float = NOMINAL_RATE_HZ
    tolerance_ms: float | None = None  # None: half the period
    streams: dict[str, StreamSync] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError("sync.rate_hz must be positive")
        if not 0 < self.tolerance <= 1000.0 / self.rate_hz:
            raise ValueError("sync.tolerance_ms must lie in (0, one period]")

    def policy(self, role: str) -> tuple[str, int, int, float]:
        """The policy, tolerance (ns), window (ns) and nominal rate (Hz) of ``role``."""
        own = self.streams.get(role, StreamSync())
        tolerance = self.tolerance if own.tolerance_ms is None else own.tolerance_ms
        window = 1000.0 / self.rate_hz if own.window_ms is None else own.window_ms
        return (own.policy, round(tolerance * 1e6), round(window * 1e6),
                self.rate_hz if own.rate_hz is None else own.rate_hz)

    @property
    def tolerance(self) -> float:
        """The tolerance in ms: ``tolerance_ms``, or half the period when that is None."""
        return 500.0 / self.rate_hz if self.tolerance_ms is None else self.tolerance_ms

    @property
    def tolerance_ns(self) -> int:
        """:attr:`tolerance` in nanoseconds."""
        return round(self.tolerance * 1e6)

    def resolved(self) -> dict[str, Any]:
        """``rate_hz``, the resolved ``tolerance_ms`` and (where set) the per-stream policies,
        as stored in ``dataset.json``."""
        out: dict[str, Any] = {"rate_hz": self.rate_hz, "tolerance_ms": self.tolerance}
        if self.streams:
            out["streams"] = {r: to_dict(s) for r, s in sorted(self.streams.items())}
        return out


@dataclass(frozen=True)
class TransformConfig:
    """A pose read from TF: the transform of ``child`` in ``parent`` (frame names)."""

    parent: str
    child: str


@dataclass(frozen=True)
class DepthConfig:
    """Point clouds from depth images (``sensor_msgs/Image`` 16UC1 in ``unit_16uc1`` metres per
    count, 32FC1 in metres): ``camera_info`` is the ``sensor_msgs/CameraInfo`` topic that
    gives the intrinsics."""

    camera_info: str = "/camera/depth/camera_info"
    unit_16uc1: float = 0.001

    def __post_init__(self) -> None:
        if self.unit_16uc1 <= 0:
            raise ValueError("depth.unit_16uc1 must be positive")


@dataclass(frozen=True)
class GelImageConfig:
    """Marker tracking on raw GelSight images (:mod:`ingest.markers`): the marker grid (rows,
    columns), the gel's pixel pitch (mm per pixel), the markers' diameter (px), the largest
    motion between two frames a marker may make (px), the share of markers that must be
    found in the reference frame, and the largest share of a frame's markers that may be lost
    and filled from their neighbours (more: the frame's sample is discarded; 0: never fill)."""

    grid: tuple[int, int] = TACTILE_GRID
    mm_per_px: float = 0.0581  # a GelSight Mini's 18.6 mm gel over 320 pixels
    marker_px: float = 6.0
    max_step_px: float = 12.0
    min_found: float = 0.9
    fill_lost: float = 0.1

    def __post_init__(self) -> None:
        if min(self.grid) < 1 or self.mm_per_px <= 0 or self.marker_px <= 0:
            raise ValueError("gel: grid, mm_per_px and marker_px must be positive")
        if self.max_step_px <= 0 or not 0 < self.min_found <= 1:
            raise ValueError("gel: max_step_px must be positive, min_found in (0, 1]")
        if not 0 <= self.fill_lost < 1:
            raise ValueError("gel: fill_lost must lie in [0, 1)")


@dataclass(frozen=True)
class AnnotationConfig:
    """How sidecars are checked against their recording (:mod:`ingest.annotate`): a point a
    person picked (``source = "manual"``) must lie within ``tolerance_mm`` of the raw cloud it
    was picked on."""

    tolerance_mm: float = 10.0

    def __post_init__(self) -> None:
        if not 0 < self.tolerance_mm <= 1000:
            raise ValueError(f"annotation.tolerance_mm must lie in (0, 1000], got "
                             f"{self.tolerance_mm}")


@dataclass(frozen=True)
class SplitConfig:
    """Episode-level split of seen-object episodes; unseen-object episodes are all validation."""

    train_fraction: float = 0.8

    def __post_init__(self) -> None:
        if not 0.0 < self.train_fraction < 1.0:
            raise ValueError("split.train_fraction must lie in (0, 1)")


@dataclass(frozen=True)
class IngestConfig:
    """Everything ingest needs besides its inputs, the store path, the seed and the workers.

    ``modalities`` are what the store holds (default: every registered modality, the point
    cloud first); ``topics`` maps each stream role to its topic (defaults: the recording
    contract; only the roles of ``modalities`` are read). ``required`` roles must be present
    in every recording (a missing topic is a file-level fault); None means every role of
    ``modalities`` that the registry marks required. An optional role's topic may be absent,
    its column is then null.
    ``flip_wrench`` negates force and torque, for sensors that report the wrench on the tool
    instead of the one the tool exerts on the sensor. ``chunk_episodes`` is how many episodes
    go in one frames file.

    Real rigs' inputs (docs/ingest.md, "Bring your rig"): ``transforms`` reads a role's pose
    from TF (``tf_topics``) instead of its topic; ``fields`` decodes a role from any message by
    field paths (``{"wrench": {"force": "reading.force", "torque": "reading.torque"}}``);
    ``depth`` turns depth images into clouds; ``gel`` tracks markers on raw gel images.
    ``ft_mount`` is where the F/T sensor sits in the TCP frame (default: the recording
    contract's, :data:`store.contract.FT_MOUNT`); the replays draw the wrench there.
    """

    modalities: tuple[str, ...] = field(default_factory=_default_modalities)
    topics: dict[str, str] = field(default_factory=_default_topics)
    required: tuple[str, ...] | None = None
    flip_wrench: bool = False
    sync: SyncConfig = field(default_factory=SyncConfig)
    crop: CropConfig = field(default_factory=CropConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    annotation: AnnotationConfig = field(default_factory=AnnotationConfig)
    chunk_episodes: int = 256
    transforms: dict[str, TransformConfig] = field(default_factory=dict)
    tf_topics: tuple[str, str] = ("/tf", "/tf_static")
    fields: dict[str, dict[str, str]] = field(default_factory=dict)
    depth: DepthConfig = field(default_factory=DepthConfig)
    gel: GelImageConfig = field(default_factory=GelImageConfig)
    ft_mount: Mount = FT_MOUNT

    def __post_init__(self) -> None:
        try:
            entries = [modality(name) for name in self.modalities]
        except KeyError as exc:
            raise ValueError(f"modalities: {exc.args[0]}") from None
        if not entries or entries[0].name != REFERENCE or len(set(self.modalities)) != len(
                self.modalities):
            raise ValueError(f"modalities: distinct names, {REFERENCE!r} first")
        known = {r.name for r in roles()}
        unknown = sorted(set(self.topics) - known)
        if unknown:
            raise ValueError(f"topics: unknown role {unknown[0]!r} (roles: {', '.join(known)})")
        mine = self.roles
        missing = [r for r in mine if not self.topics.get(r)]
        if missing:
            raise ValueError(f"topics: no topic for role {missing[0]!r}")
        topics = [self.topics[r] for r in mine]
        if len(set(topics)) != len(topics):
            raise ValueError("topics: two roles map to the same topic")
        unknown = sorted(set(self.required or ()) - set(mine))
        if unknown:
            raise ValueError(f"required: unknown role {unknown[0]!r} (roles: {', '.join(mine)})")
        if REFERENCE not in self.required_roles:
            raise ValueError(f"required: the reference role {REFERENCE!r} cannot be optional")
        if self.chunk_episodes < 1:
            raise ValueError("chunk_episodes must be >= 1")
        for what, keys in (("transforms", self.transforms), ("fields", self.fields),
                           ("sync.streams", self.sync.streams)):
            unknown = sorted(set(keys) - set(mine))
            if unknown:
                raise ValueError(f"{what}: unknown role {unknown[0]!r} (roles: "
                                 f"{', '.join(mine)})")
        if REFERENCE in self.transforms:
            raise ValueError(f"transforms: the reference role {REFERENCE!r} is a cloud, not a "
                             "pose")

    @property
    def entries(self) -> list[Modality]:
        """The registry entries of :attr:`modalities`, in order."""
        return [modality(name) for name in self.modalities]

    @property
    def roles(self) -> tuple[str, ...]:
        """The stream roles read: every role of :attr:`modalities`, the reference first."""
        return tuple(r.name for m in self.entries for r in m.roles)

    @property
    def required_roles(self) -> tuple[str, ...]:
        """:attr:`required`, resolved (None: every role the registry marks required)."""
        if self.required is not None:
            return self.required
        return tuple(r.name for m in self.entries for r in m.roles if r.required)

    def role_of(self) -> dict[str, str]:
        """Topic name -> role, for the roles read from their own topics (those of
        :attr:`transforms` come from TF)."""
        return {self.topics[r]: r for r in self.roles if r not in self.transforms}

    def resolved(self) -> dict[str, Any]:
        """The whole config as a plain mapping, the sync tolerance and the roles resolved."""
        return to_dict(self) | {"sync": self.sync.resolved(), "required":
                                list(self.required_roles),
                                "topics": {r: self.topics[r] for r in self.roles}}

    def content(self) -> dict[str, Any]:
        """The part of the config that decides stored frame content (must match the store's).

        The keys for real rigs' inputs count only where set: a store ingested before they
        existed has the same content as one ingested with them at their defaults.
        """
        full, default = self.resolved(), IngestConfig().resolved()
        core = ("topics", "required", "flip_wrench", "sync", "crop", "sampling")
        extra = ("transforms", "tf_topics", "fields", "depth", "gel", "ft_mount")
        return {k: full[k] for k in core} | {k: full[k] for k in extra if full[k] != default[k]}

    def content_differences(self, stored: dict[str, Any]) -> list[tuple[str, Any, Any]]:
        """Each key where a store's content part ``stored`` and :meth:`content` differ, with
        the store's value and this config's; a key that either leaves out is at its default
        (:meth:`content` leaves the real rigs' keys out there)."""
        wanted, default = self.content(), IngestConfig().resolved()
        values = ((k, stored.get(k, default.get(k)), wanted.get(k, default.get(k)))
                  for k in dict.fromkeys([*wanted, *stored]))
        return [(k, theirs, mine) for k, theirs, mine in values if theirs != mine]


def load_ingest_config(path: str | Path | None = None,
                       overrides: dict[str, Any] | None = None) -> IngestConfig:
    """Ingest config from code defaults, then the TOML file ``path``, then ``overrides``.

    Unknown keys and mistyped values raise :class:`store.errors.ConfigError` naming them.
    """
    return load_layered(IngestConfig(), "ingest", None, path, overrides)
