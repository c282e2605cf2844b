"""Configuration of the simulated rig: dataset size and mix, sensor timing, camera, physics.

Defaults are the ``paper``-like rig; presets under ``configs/record/`` override them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from record.sim.gel import GelParams
from store.contract import NOMINAL_RATE_HZ

__all__ = ["CameraConfig", "DatasetConfig", "GelImageParams", "MixConfig", "PhysicsConfig",
           "RigConfig", "TimingConfig"]

SCENARIOS = ("table", "object", "chain", "hover", "free")


def _range(name: str, lo: float, hi: float, minimum: float = 0.0) -> None:
    if not minimum <= lo <= hi:
        raise ValueError(f"{name} must be an increasing range >= {minimum}, got [{lo}, {hi}]")


@dataclass(frozen=True)
class MixConfig:
    """Share of each episode scenario (normalised to sum to one).

    ``table``: the object touches the table with a corner, edge or face (the single contact
    subset); ``object``: it presses on the top or side of another object; ``chain``: it pushes a
    movable object against a fixed one; ``hover``: it stays a few millimetres above a surface;
    ``free``: it moves through free space.
    """

    table: float = 0.44
    object: float = 0.30
    chain: float = 0.16
    hover: float = 0.06
    free: float = 0.04

    def __post_init__(self) -> None:
        shares = [getattr(self, s) for s in SCENARIOS]
        if min(shares) < 0 or sum(shares) <= 0:
            raise ValueError("mix shares must be non-negative and not all zero")


@dataclass(frozen=True)
class DatasetConfig:
    """How many episodes of which length; episodes per object set.

    ``episodes_per_grasp`` = k makes runs of k consecutive episodes of one object share its
    grasp (in-hand pose and grip force): a lab that grasps an object once and records k
    contacts with it before it grasps again. 1 (the default): every episode grasps anew.
    """

    seen_episodes: int = 1500
    unseen_episodes: int = 150
    frames: tuple[int, int] = (10, 24)  # contact episodes, as Table I's ~16 frames
    no_contact_frames: tuple[int, int] = (50, 100)  # Table I: ~73 frames, 31 % of all frames
    moving_camera_share: float = 0.2
    episodes_per_grasp: int = 1
    mix: MixConfig = field(default_factory=MixConfig)

    def __post_init__(self) -> None:
        if self.seen_episodes < 1 or self.unseen_episodes < 0:
            raise ValueError("seen_episodes must be >= 1 and unseen_episodes >= 0")
        _range("frames", *self.frames, minimum=2)
        _range("no_contact_frames", *self.no_contact_frames, minimum=2)
        if not 0.0 <= self.moving_camera_share <= 1.0:
            raise ValueError("moving_camera_share must lie in [0, 1]")
        if self.episodes_per_grasp < 1:
            raise ValueError(f"episodes_per_grasp must be >= 1, got {self.episodes_per_grasp}")


@dataclass(frozen=True)
class TimingConfig:
    """Sensor clocks: rate, per-stream phase and clock offset, jitter, latency, drops."""

    rate_hz: float = NOMINAL_RATE_HZ
    jitter_ms: float = 1.5
    clock_offset_ms: float = 4.0
    phase_ms: float = 30.0
    latency_ms: tuple[float, float] = (1.0, 5.0)
    cloud_latency_ms: tuple[float, float] = (20.0, 40.0)
    drop_prob: float = 0.01

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError("rate_hz must be positive")
        _range("latency_ms", *self.latency_ms)
        _range("cloud_latency_ms", *self.cloud_latency_ms)
        if not 0.0 <= self.drop_prob < 0.5:
            raise ValueError("drop_prob must lie in [0, 0.5)")


@dataclass(frozen=True)
class CameraConfig:
    """A D435-like depth camera, its noise and where it is placed (metres, degrees).

    Placement: a tripod across the table from the robot (azimuth 0 faces the robot), at a
    ``distance`` from the scene and an ``elevation`` where the gripper, the object and the
    contact region are all in its 87 degree view and within the D435's depth range (near
    limit about 0.3 m at this resolution, noise growing with the square of the range). Every
    episode draws its own placement when ``stations`` is 0 (the paper's randomised viewpoints:
    no placement of a validation episode occurs in training); with ``stations`` = k, k
    placements are drawn once per recording and each is kept for a run of consecutive
    episodes, looking at the workspace centre (a lab that sets its tripod up k times). A
    per-episode placement looks near the episode's contact (within ``target_jitter``), as a
    person aims a camera at the task they set up; ``aim_at_workspace`` aims it at the
    workspace centre instead, as a station is aimed, so that the contact moves in the view as
    much as a station's (the control of the viewpoint-diversity comparison).
    """

    width: int = 212
    height: int = 120
    hfov_deg: float = 87.0
    noise_coeff: float = 0.006  # depth noise std = noise_coeff * z^2, 1/m
    depth_unit: float = 0.001  # quantisation step of the depth image
    range: tuple[float, float] = (0.1, 1.0)  # driver-side clip
    edge_threshold: float = 0.015  # depth jump that counts as an edge
    edge_dropout: float = 0.6
    random_dropout: float = 0.003
    distance: tuple[float, float] = (0.35, 0.6)
    elevation_deg: tuple[float, float] = (25.0, 65.0)
    azimuth_deg: tuple[float, float] = (-50.0, 50.0)  # 0: across the table, facing the robot
    target_jitter: float = 0.05  # the view centre lies within this of the contact, m
    orbit_speed_deg: tuple[float, float] = (5.0, 15.0)  # per second, moving cameras
    stations: int = 0
    aim_at_workspace: bool = False  # per-episode placements: aimed at the workspace centre

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError("camera width and height must be at least 8 pixels")
        if not 10.0 < self.hfov_deg < 170.0:
            raise ValueError("hfov_deg must lie in (10, 170)")
        _range("range", *self.range)
        _range("distance", *self.distance, minimum=0.05)
        _range("elevation_deg", *self.elevation_deg)
        if self.elevation_deg[1] >= 90.0:  # straight down, look_at has no "right" axis
            raise ValueError(f"elevation_deg must stay below 90, got {list(self.elevation_deg)}")
        if self.azimuth_deg[0] > self.azimuth_deg[1] or self.target_jitter < 0:
            raise ValueError("azimuth_deg must be increasing and target_jitter >= 0")
        if self.stations < 0:
            raise ValueError(f"stations must be >= 0, got {self.stations}")


@dataclass(frozen=True)
class PhysicsConfig:
    """Loads, friction, grasp, force-torque sensor and gel parameters (SI units).

    The arm varies the load and the pose within an episode: every load and motion profile
    completes between ``cycles[0]`` and ``cycles[1]`` oscillations over the episode (at most
    ``max_rate_hz``, a stiffness controller's bandwidth for such presses), so that a short
    episode sweeps its range as a long one does. The F/T sensor's white noise, per-episode
    bias (the error left after zeroing) and bias drift (a random walk, per square-root second)
    follow a Robotiq FT 300-S's datasheet (0.1 N and 0.005 N*m signal noise).
    """

    normal_force: tuple[float, float] = (1.0, 15.0)
    friction: tuple[float, float] = (0.3, 0.8)
    friction_use: float = 0.7  # tangential load as a share of the Coulomb limit, at most
    grip_force: tuple[float, float] = (10.0, 25.0)
    cycles: tuple[float, float] = (0.5, 1.5)
    max_rate_hz: float = 3.0
    force_noise: float = 0.1
    torque_noise: float = 0.005
    force_bias: float = 0.2
    torque_bias: float = 0.01
    force_drift: float = 0.02
    torque_drift: float = 0.001
    hover_gap_mm: tuple[float, float] = (1.0, 6.0)
    yaw_deg: float = 20.0  # rotation about the contact normal (point contacts)
    tilt_deg: float = 8.0  # rocking about a corner (point) or an edge (line)
    tactile: GelParams = field(default_factory=GelParams)

    def __post_init__(self) -> None:
        _range("normal_force", *self.normal_force, minimum=0.1)
        _range("friction", *self.friction)
        _range("grip_force", *self.grip_force, minimum=1.0)
        _range("hover_gap_mm", *self.hover_gap_mm, minimum=0.1)
        if not 0.0 <= self.friction_use < 1.0:
            raise ValueError("friction_use must lie in [0, 1): contacts stick")
        _range("cycles", *self.cycles, minimum=0.05)
        if self.max_rate_hz <= 0:
            raise ValueError("max_rate_hz must be positive")
        if min(self.force_noise, self.torque_noise, self.force_bias, self.torque_bias,
               self.force_drift, self.torque_drift) < 0:
            raise ValueError("force-torque noise, bias and drift must be >= 0")


    def rates(self, duration: float) -> tuple[float, float]:
        """The range of profile rates (Hz) of an episode lasting ``duration`` seconds."""
        lo, hi = (min(c / max(duration, 1e-3), self.max_rate_hz) for c in self.cycles)
        return lo, hi


@dataclass(frozen=True)
class GelImageParams:
    """Raw gel pictures (:mod:`record.sim.gelimage`), written when ``enabled``: the gel
    camera's frame rate (Hz; a GelSight Mini streams 25 frames/s, and the tactile stream then
    runs at it too), size (px), pixel pitch (mm/px), dot diameter (px), brightness of the lit
    gel and darkness of a dot (grey levels), illumination gradient (relative, across the
    image), texture, blur (px) and noise (grey levels)."""

    enabled: bool = False
    rate_hz: float = 25.0
    width: int = 320
    height: int = 240
    mm_per_px: float = 0.0581
    dot_px: float = 6.0
    gel_level: float = 185.0
    dot_depth: float = 120.0
    gradient: float = 0.15
    texture: float = 4.0
    blur_px: float = 1.0
    noise: float = 3.0

    def __post_init__(self) -> None:
        if min(self.width, self.height) < 16 or self.mm_per_px <= 0 or self.dot_px <= 0:
            raise ValueError("gel image: width, height >= 16; mm_per_px and dot_px positive")
        if self.rate_hz <= 0:
            raise ValueError("gel_images.rate_hz must be positive")


@dataclass(frozen=True)
class RigConfig:
    """Everything the simulated rig needs (what is recorded, not how fast)."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    gel_images: GelImageParams = field(default_factory=GelImageParams)
