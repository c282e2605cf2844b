"""Ingest configuration: role-to-topic mapping, synchronisation, crop, sampling, splits, output.

Defaults are the recording contract (``record.contract``) and the simulated rig; a TOML file
(``configs/ingest/default.toml`` documents every key) overrides them, then command-line
overrides. Only :meth:`IngestConfig.content` decides what a stored frame holds: two ingests
into one store must agree on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from configs import load_layered
from record.contract import NOMINAL_RATE_HZ, STREAMS, stream
from store.config import to_dict
from store.schema import NUM_POINTS

__all__ = [
    "ROLES",
    "CropConfig",
    "IngestConfig",
    "SamplingConfig",
    "SplitConfig",
    "SyncConfig",
    "TopicConfig",
    "load_ingest_config",
]

ROLES = tuple(s.role for s in STREAMS)
"""Stream roles of the recording contract, in its order; ``points`` is the reference stream."""


@dataclass(frozen=True)
class TopicConfig:
    """Topic name of each stream role (defaults: the recording contract)."""

    points: str = stream("points").topic
    ee_pose: str = stream("ee_pose").topic
    wrench: str = stream("wrench").topic
    tactile_left: str = stream("tactile_left").topic
    tactile_right: str = stream("tactile_right").topic

    def __post_init__(self) -> None:
        topics = [getattr(self, r) for r in ROLES]
        if len(set(topics)) != len(topics):
            raise ValueError("topics: two roles map to the same topic")

    def role_of(self) -> dict[str, str]:
        """Topic name -> role."""
        return {getattr(self, r): r for r in ROLES}


@dataclass(frozen=True)
class SyncConfig:
    """Synchronisation to the point-cloud stamps: nominal rate (Hz), tolerance (ms).

    ``tolerance_ms`` None means half the period, ``500 / rate_hz``; it stays None in the config
    (so that a later layer changing ``rate_hz`` moves it too) and :attr:`tolerance` resolves it.
    """

    rate_hz: float = NOMINAL_RATE_HZ
    tolerance_ms: float | None = None  # None: half the period

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError("sync.rate_hz must be positive")
        if not 0 < self.tolerance <= 1000.0 / self.rate_hz:
            raise ValueError("sync.tolerance_ms must lie in (0, one period]")

    @property
    def tolerance(self) -> float:
        """The tolerance in ms: ``tolerance_ms``, or half the period when that is None."""
        return 500.0 / self.rate_hz if self.tolerance_ms is None else self.tolerance_ms

    @property
    def tolerance_ns(self) -> int:
        """:attr:`tolerance` in nanoseconds."""
        return round(self.tolerance * 1e6)

    def resolved(self) -> dict[str, float]:
        """``rate_hz`` and the resolved ``tolerance_ms``, as stored in ``dataset.json``."""
        return {"rate_hz": self.rate_hz, "tolerance_ms": self.tolerance}


@dataclass(frozen=True)
class CropConfig:
    """Axis-aligned crop box in the camera optical frame, metres (bounds inclusive).

    The defaults keep the table around the contact, the grasped object and the fingers for the
    simulated rig's viewpoints (camera 0.35-0.6 m from the scene centre); see docs/ingest.md.
    """

    x: tuple[float, float] = (-0.22, 0.22)
    y: tuple[float, float] = (-0.18, 0.18)
    z: tuple[float, float] = (0.15, 0.85)

    def __post_init__(self) -> None:
        for axis in "xyz":
            lo, hi = getattr(self, axis)
            if not lo < hi:
                raise ValueError(f"crop.{axis} must be an increasing range, got [{lo}, {hi}]")


@dataclass(frozen=True)
class SamplingConfig:
    """Farthest-point sampling to ``points`` points with fpsample's bucket FPS.

    ``height`` is the KD-tree height of ``bucket_fps_kdline_sampling``; ``seed`` (>= 0) seeds the
    start point (and the resampling of sparse frames); frames with fewer than ``min_points``
    points in the crop are dropped.
    """

    points: int = NUM_POINTS
    height: int = 5
    seed: int = 0
    min_points: int = 32

    def __post_init__(self) -> None:
        if self.points < 1 or not 1 <= self.min_points <= self.points:
            raise ValueError("sampling needs 1 <= min_points <= points")
        if not 1 <= self.height <= 16 or 2**self.height > self.points:
            raise ValueError("sampling.height must satisfy 1 <= height <= 16 and "
                             "2**height <= points")
        if self.seed < 0:
            raise ValueError(f"sampling.seed must be >= 0, got {self.seed}")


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

    ``required`` roles must be present in every recording (a missing topic is a file-level
    fault); an optional role's topic may be absent, its column is then null. ``flip_wrench``
    negates force and torque, for sensors that report the wrench on the tool instead of the one
    the tool exerts on the sensor. ``chunk_episodes`` is how many episodes go in one frames
    file.
    """

    topics: TopicConfig = field(default_factory=TopicConfig)
    required: tuple[str, ...] = ROLES
    flip_wrench: bool = False
    sync: SyncConfig = field(default_factory=SyncConfig)
    crop: CropConfig = field(default_factory=CropConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    chunk_episodes: int = 256

    def __post_init__(self) -> None:
        unknown = sorted(set(self.required) - set(ROLES))
        if unknown:
            raise ValueError(f"required: unknown role {unknown[0]!r} (roles: {', '.join(ROLES)})")
        if "points" not in self.required:
            raise ValueError("required: the reference role 'points' cannot be optional")
        if self.chunk_episodes < 1:
            raise ValueError("chunk_episodes must be >= 1")

    def resolved(self) -> dict[str, Any]:
        """The whole config as a plain mapping, the sync tolerance resolved."""
        return to_dict(self) | {"sync": self.sync.resolved()}

    def content(self) -> dict[str, Any]:
        """The part of the config that decides stored frame content (must match the store's)."""
        full = self.resolved()
        return {k: full[k] for k in ("topics", "required", "flip_wrench", "sync", "crop",
                                     "sampling")}


def load_ingest_config(path: str | Path | None = None,
                       overrides: dict[str, Any] | None = None) -> IngestConfig:
    """Ingest config from code defaults, then the TOML file ``path``, then ``overrides``.

    Unknown keys and mistyped values raise :class:`store.errors.ConfigError` naming them.
    """
    return load_layered(IngestConfig(), "ingest", None, path, overrides)
