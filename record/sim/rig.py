"""The simulated rig: plans a dataset, simulates each episode's sensors, writes MCAP.

Each sensor samples the quasi-static world at its own times (nominal rate, a per-stream phase,
jitter) and stamps messages with its own clock (a per-episode offset); the recorder receives
them after a latency, which is the MCAP log time; a few messages are lost. The annotation
sidecar is written from the exact ground truth, in the annotation tool's format.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from record.annotation import SIM_ANNOTATOR, ContactAnnotation
from record.sim.camera import DepthCamera, look_at, ray_hits
from record.sim.config import SCENARIOS, RigConfig
from record.sim.contact import BuildError
from record.sim.gel import indentation, marker_field, pressure, traction
from record.sim.objects import GRASPED, Gripper
from record.sim.physics import object_wrench, pad_loads, sensor_wrench
from record.sim.scene import TABLE, Scenario, build_scenario
from record.writer import image_32fc2, image_rgb8, pointcloud2, pose_stamped, wrench_stamped
from store.contract import TACTILE_GRID, EpisodeInfo
from store.errors import DataError
from store.modalities import role as role_spec

if TYPE_CHECKING:
    from record.sim.gelimage import GelCamera

__all__ = ["BUILD_ATTEMPTS", "GEL_IMAGE_STREAMS", "CameraPath", "Episode", "EpisodeSpec",
           "Message", "SensorModel", "build_world", "plan_episodes", "simulate_episode"]

EPOCH_NS = 1_767_225_600 * 1_000_000_000  # 2026-01-01T00:00:00Z: recordings start here
BASE_ORIGIN = np.array([-0.45, 0.0, 0.0])
"""Robot base in the world (table) frame; the base frame is the world frame shifted."""
SIMULATED_ROLES = ("points", "ee_pose", "wrench", "tactile_left", "tactile_right",
                   "tcp_in_camera")
"""The streams the rig simulates, in the order it samples them: the paper's four modalities,
then the TCP pose in the camera frame that a calibrated rig's TF would give (for diagnostics,
not a model input)."""
VIEW_ATTEMPTS = 20
"""Camera placements drawn before a blocked view is kept (the ingest then reports it)."""
WORKSPACE_CENTRE = np.array([0.0, 0.0, 0.02])
"""Where a fixed tripod station looks: the middle of the workspace, just above the table."""
BUILD_ATTEMPTS = 8
"""Random streams an episode's world is drawn from before its construction counts as failed."""
GEL_IMAGE_STREAMS = {"gel_image_left": ("/gelsight_left/image_raw", "sensor_msgs/msg/Image"),
                     "gel_image_right": ("/gelsight_right/image_raw", "sensor_msgs/msg/Image"),
                     "gel_truth_left": ("/gelsight_left/true_markers", "sensor_msgs/msg/Image"),
                     "gel_truth_right": ("/gelsight_right/true_markers",
                                         "sensor_msgs/msg/Image")}
"""Stream -> (topic, type) of what the rig writes with ``gel_images.enabled``: raw gel
pictures as a GelSight Mini's ROS driver publishes them (rgb8), and each picture's true marker
field (32FC2, no tracking noise: the tracker's ground truth, for tests and benchmarks)."""
GEL_REFERENCE_S = 0.2
"""The unloaded gel's picture is taken this long before the first frame: recording starts
before the grasp, as on a real rig, and the tracker takes it as its reference."""


@dataclass(frozen=True)
class EpisodeSpec:
    """What to simulate for one episode; ``seed`` alone reproduces it (with ``station_seed``,
    the seed of the tripod station it is recorded from, when the rig has stations, and
    ``grasp_seed``, the seed of the grasp it shares with its run of episodes, when the rig
    records several episodes per grasp)."""

    episode_id: str
    index: int
    object_set: str
    object: str
    scenario: str
    frames: int
    moving_camera: bool
    seed: int
    station_seed: int | None = None
    grasp_seed: int | None = None


@dataclass(frozen=True)
class Message:
    """One recorded message: stream role, receive time (ns) and its ROS 2 content."""

    role: str
    log_ns: int
    content: dict


@dataclass
class Episode:
    """A simulated episode: its facts, messages in receive order, the annotation, and the
    world and sensors that produced them (for tests and replays)."""

    info: EpisodeInfo
    messages: list[Message]
    annotation: ContactAnnotation
    scenario: Scenario
    sensors: SensorModel


def _allocate(total: int, shares: list[float]) -> list[int]:
    """Largest-remainder split of ``total`` into integer counts proportional to ``shares``."""
    raw = np.array(shares) / sum(shares) * total
    counts = np.floor(raw).astype(int)
    for i in np.argsort(counts - raw)[: total - counts.sum()]:
        counts[i] += 1
    return counts.tolist()


NO_CONTACT = ("hover", "free")


def plan_episodes(cfg: RigConfig, seed: int) -> list[EpisodeSpec]:
    """The dataset's episodes: objects balanced per set, scenarios in the configured mix."""
    ds = cfg.dataset
    specs = []
    for set_index, (object_set, count) in enumerate(
            (("seen", ds.seen_episodes), ("unseen", ds.unseen_episodes))):
        rng = np.random.default_rng([seed, set_index])
        objects = [n for n, (s, _, _) in GRASPED.items() if s == object_set]
        shares = [getattr(ds.mix, s) for s in SCENARIOS]
        scenarios = np.repeat(SCENARIOS, _allocate(count, shares))
        rng.shuffle(scenarios)
        order = rng.permutation(count)  # objects round-robin, in a shuffled episode order
        per_grasp, stations = ds.episodes_per_grasp, cfg.camera.stations
        # A run of per_grasp episodes holds one object: the runs take the objects round-robin
        # in a shuffled order (the ranks of the first runs' entries of the permutation, which
        # is the permutation itself when every episode grasps anew).
        runs = order[:-(-count // per_grasp)].argsort().argsort()
        for i in range(count):
            shortest, longest = (ds.no_contact_frames if scenarios[i] in NO_CONTACT
                                 else ds.frames)
            specs.append(EpisodeSpec(
                episode_id=f"{object_set}-{i:05d}", index=i, object_set=object_set,
                object=objects[runs[i // per_grasp] % len(objects)], scenario=str(scenarios[i]),
                frames=int(rng.integers(shortest, longest + 1)),
                moving_camera=bool(rng.random() < ds.moving_camera_share),
                seed=int(np.random.SeedSequence([seed, set_index, i]).generate_state(1)[0]),
                station_seed=int(np.random.SeedSequence(
                    [seed, 7, i * stations // count]).generate_state(1)[0]) if stations else None,
                grasp_seed=int(np.random.SeedSequence(
                    [seed, set_index, 11, i // per_grasp]).generate_state(1)[0])
                if per_grasp > 1 else None,
            ))
    return specs


class CameraPath:
    """Where the camera is at time t: a fixed or slowly orbiting viewpoint on the target.

    A tripod placed by a person is never put right behind an obstacle or inside one: a
    viewpoint whose line of sight to the contact meets the gripper, the table or another object
    within the first half of its length (at the start or, for an orbiting camera, the end of
    the episode) is drawn again, up to :data:`VIEW_ATTEMPTS` times. The grasped object may hide
    its own contact, as it does in real views. The first draw is kept when it is clear, so
    clear episodes consume the generator as they always did.
    """

    def __init__(self, scen: Scenario, cfg: RigConfig, moving: bool, rng: np.random.Generator,
                 duration: float, station_seed: int | None = None):
        if station_seed is not None:  # a tripod set up once for a run of episodes
            self._draw(scen, cfg, moving, np.random.default_rng(station_seed), WORKSPACE_CENTRE)
            return
        aim = WORKSPACE_CENTRE if cfg.camera.aim_at_workspace else None
        for _ in range(VIEW_ATTEMPTS):
            self._draw(scen, cfg, moving, rng, aim)
            if all(self._sees_contact(scen, t) for t in ((0.0, duration) if moving else (0.0,))):
                break

    def _draw(self, scen: Scenario, cfg: RigConfig, moving: bool, rng: np.random.Generator,
              centre: np.ndarray | None = None) -> None:
        c = cfg.camera
        # The camera looks at the workspace near the contact, not at the contact itself:
        # otherwise "contact = image centre" would be a shortcut no real rig offers. A fixed
        # station looks at the workspace ``centre`` instead.
        jitter = rng.uniform(-c.target_jitter, c.target_jitter, 2)
        self.target = (scen.target if centre is None else centre) + np.array([*jitter, 0.0])
        self.distance = rng.uniform(*c.distance)
        self.elevation = np.deg2rad(rng.uniform(*c.elevation_deg))
        self.azimuth = np.deg2rad(rng.uniform(*c.azimuth_deg))
        speed = np.deg2rad(rng.uniform(*c.orbit_speed_deg)) * rng.choice([-1.0, 1.0])
        self.speed = speed if moving else 0.0

    def _sees_contact(self, scen: Scenario, t: float) -> bool:
        """Whether the first half of the line of sight to the contact is free at time ``t``."""
        rot, pos = scen.pose(t)
        _, eye = self.pose(t)
        ray = scen.target - eye
        reach = np.linalg.norm(ray)
        meshes = _meshes(scen, rot, pos, grasped=False)
        return bool(ray_hits(meshes, eye, (ray / reach)[None])[0] > reach / 2)

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(rotation optical -> world, centre) at time ``t``."""
        az, el = self.azimuth + self.speed * t, self.elevation
        eye = self.target + self.distance * np.array(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        return look_at(eye, self.target), eye


def _meshes(scen: Scenario, rot: np.ndarray, pos: np.ndarray, grasped: bool = True) -> list:
    """World triangle meshes of table, environment, gripper and (``grasped``) the grasped
    object for one object pose."""
    g_rot, g_pos = scen.tool_frame(rot, pos)
    out = [(TABLE.to_world(TABLE.body.mesh[0]), TABLE.body.mesh[1])]
    out += [(e.to_world(e.body.mesh[0]), e.body.mesh[1]) for e in scen.env]
    if grasped:
        verts, tris = scen.obj.mesh
        out.append((verts @ rot.T + pos, tris))
    out += [(p.vertices @ g_rot.T + g_pos, p.triangles) for p in scen.tool_parts()]
    return out


class _Walk:
    """A random walk (Brownian motion) of ``shape``, ``sigma`` per square-root second,
    sampled every 10 ms from 0 to ``duration`` s (half a second more: stamps jitter), read at
    any time."""

    STEP = 0.01

    def __init__(self, rng: np.random.Generator, sigma: float, shape: tuple[int, ...],
                 duration: float):
        steps = int((duration + 0.5) / self.STEP) + 1
        increments = rng.normal(0.0, sigma * np.sqrt(self.STEP), (steps, *shape))
        increments[0] = 0.0
        self.path = np.cumsum(increments, axis=0)

    def __call__(self, t: float) -> np.ndarray:
        return self.path[min(max(int(t / self.STEP), 0), len(self.path) - 1)]


class SensorModel:
    """Turns the world state at a time into each stream's message content.

    Sensor states that persist over the episode are drawn here: the F/T bias and its drift,
    the gels' reference drift. ``duration`` (s) is the episode's length.
    """

    def __init__(self, scen: Scenario, cfg: RigConfig, camera: CameraPath,
                 rng: np.random.Generator, duration: float):
        self.scen, self.cfg, self.camera, self.rng = scen, cfg, camera, rng
        self.depth_camera = DepthCamera(cfg.camera)
        ph = cfg.physics
        self.force_bias = rng.normal(0, ph.force_bias, 3)
        self.torque_bias = rng.normal(0, ph.torque_bias, 3)
        self.force_drift = _Walk(rng, ph.force_drift, (3,), duration)
        self.torque_drift = _Walk(rng, ph.torque_drift, (3,), duration)
        self.gel_drift = {pad: _Walk(rng, ph.tactile.drift, (*TACTILE_GRID, 2), duration)
                          for pad in ("left", "right")}
        # gel pictures draw from a generator of their own (spawned: ``rng`` is not advanced),
        # so turning them on leaves every other stream as it is
        self.gel_rng = np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0])
        self.gel_cameras = _gel_cameras(cfg, self.gel_rng) if cfg.gel_images.enabled else {}

    def measure(self, role: str, t: float, stamp: int) -> dict:
        """The message of stream ``role`` sampled at ``t`` (s) and stamped ``stamp`` (ns)."""
        scen, ph = self.scen, self.cfg.physics
        st = scen.state(t)
        g_rot, g_pos = scen.tool_frame(st.rot, st.pos)
        frame = role_spec(role).frame_id
        if role == "points":
            cam_rot, eye = self.camera.pose(t)
            depth = self.depth_camera.depth(_meshes(scen, st.rot, st.pos), cam_rot, eye)
            return pointcloud2(stamp, frame, self.depth_camera.cloud(depth, self.rng))
        if role == "ee_pose":
            quat = Rotation.from_matrix(g_rot).as_quat()  # (x, y, z, w)
            return pose_stamped(stamp, frame, g_pos - BASE_ORIGIN, quat)
        if role == "tcp_in_camera":
            cam_rot, eye = self.camera.pose(t)
            quat = Rotation.from_matrix(cam_rot.T @ g_rot).as_quat()  # (x, y, z, w)
            return pose_stamped(stamp, frame, cam_rot.T @ (g_pos - eye), quat)
        obj_com = st.rot @ scen.obj.com + st.pos
        if role == "wrench":
            sensor_rot, sensor_pos = Gripper.sensor_pose(g_rot, g_pos)
            force, torque = sensor_wrench(
                st.points, st.forces, st.twist, np.array([scen.obj.mass, Gripper.mass]),
                np.stack([obj_com, g_pos + g_rot @ Gripper.com]), sensor_pos, sensor_rot)
            force = force + self.force_bias + self.force_drift(t) + self.rng.normal(
                0, ph.force_noise, 3)
            torque = torque + self.torque_bias + self.torque_drift(t) + self.rng.normal(
                0, ph.torque_noise, 3)
            return wrench_stamped(stamp, frame, force, torque)
        pad = "left" if role == "tactile_left" else "right"
        field = self.markers(pad, t, self.rng)
        noisy = field + self.rng.normal(0.0, self.cfg.physics.tactile.noise, field.shape)
        return image_32fc2(stamp, frame, noisy.astype(np.float32))

    def picture(self, pad: str, t: float, stamp: int) -> tuple[dict, dict]:
        """The gel camera's picture of ``pad`` at ``t`` (rgb8 Image) and the true marker field
        it shows (32FC2), both stamped ``stamp``; draws from the pictures' own generator."""
        frame = role_spec(f"tactile_{pad}").frame_id
        field = self.markers(pad, t, self.gel_rng)
        return (image_rgb8(stamp, frame, self.gel_cameras[pad].render(field)),
                image_32fc2(stamp, frame, field.astype(np.float32)))

    def markers(self, pad: str, t: float, rng: np.random.Generator) -> np.ndarray:
        """Where the markers of ``pad`` are at ``t``, relative to the reference: the gel's field
        (:mod:`record.sim.gel`) under the pad's load, with a per-frame illumination gain (drawn
        from ``rng``) and the reference drift, mm (H, W, 2) float64. A marker tracker adds its
        own noise (:meth:`measure`: per-marker tracking noise; with gel pictures, ingest's
        tracker)."""
        scen = self.scen
        st = scen.state(t)
        g_rot, g_pos = scen.tool_frame(st.rot, st.pos)
        obj_com = st.rot @ scen.obj.com + st.pos
        force, torque = object_wrench(st.points, st.forces, st.twist, scen.obj.mass, obj_com,
                                      g_pos)
        load = pad_loads(g_rot.T @ force, g_rot.T @ torque, scen.grasp.grip,
                         scen.grasp.opening)[pad]
        gel, fp = self.cfg.physics.tactile, scen.grasp.footprints[pad]
        pressed = pressure(fp, load.normal, gel)
        tangential, _ = traction(fp, pressed, load.shear, load.twist * 1e3, gel)
        field = marker_field(fp, indentation(fp, load.normal, gel), tangential, gel)
        gain = 1.0 + rng.normal(0.0, gel.gain)
        return field * gain + self.gel_drift[pad](t)


def _gel_pictures(sensors: SensorModel, cfg: RigConfig, start: int,
                  duration: float) -> list[Message]:
    """Each gel camera's pictures over the episode at its own rate (and clock, phase, jitter,
    drops, latency, all drawn from the pictures' generator), the unloaded reference
    :data:`GEL_REFERENCE_S` before the first frame, and the true field of each picture."""
    timing, rng = cfg.timing, sensors.gel_rng
    period = 1.0 / cfg.gel_images.rate_hz
    out = []
    for pad, camera in sensors.gel_cameras.items():
        frame = role_spec(f"tactile_{pad}").frame_id
        stamp = start - round(GEL_REFERENCE_S * 1e9)
        out.append(Message(f"gel_image_{pad}", stamp, image_rgb8(
            stamp, frame, camera.render(np.zeros((*TACTILE_GRID, 2))))))
        offset = rng.uniform(-1, 1) * timing.clock_offset_ms * 1e-3
        phase = rng.uniform(-1, 1) * timing.phase_ms * 1e-3
        for k in range(int(duration / period)):
            t = max(k * period + phase + rng.normal(0, timing.jitter_ms * 1e-3), 0.0)
            if rng.random() < timing.drop_prob:
                continue
            stamp = start + round((t + offset) * 1e9)
            log = start + round((t + rng.uniform(*timing.latency_ms) * 1e-3) * 1e9)
            picture, truth = sensors.picture(pad, t, stamp)
            out += [Message(f"gel_image_{pad}", log, picture),
                    Message(f"gel_truth_{pad}", log, truth)]
    return out


def _gel_cameras(cfg: RigConfig, rng: np.random.Generator) -> dict[str, GelCamera]:
    """Each pad's gel camera (its illumination and texture drawn from ``rng``)."""
    from record.sim.gelimage import GelCamera  # OpenCV is only needed for gel pictures

    spacing = cfg.physics.tactile.spacing
    return {pad: GelCamera(cfg.gel_images, spacing, rng) for pad in ("left", "right")}


def build_world(spec: EpisodeSpec, cfg: RigConfig,
           duration: float) -> tuple[Scenario, np.random.Generator]:
    """The episode's world and the generator that goes on to drive its sensors.

    Attempt 0 draws from ``spec.seed`` itself; when no valid world comes of it, attempt k draws
    from ``SeedSequence([spec.seed, k])``, so a failed draw is retried the same way every run.
    Raises :class:`DataError` naming the episode and its seed when all
    :data:`BUILD_ATTEMPTS` fail.
    """
    for attempt in range(BUILD_ATTEMPTS):
        rng = np.random.default_rng(
            spec.seed if attempt == 0 else np.random.SeedSequence([spec.seed, attempt]))
        try:
            return build_scenario(spec.scenario, spec.object, spec.object_set, cfg.physics,
                                  duration, rng, grasp_seed=spec.grasp_seed), rng
        except BuildError as exc:
            last = exc
    raise DataError(f"episode {spec.episode_id} (seed {spec.seed}): no valid world in "
                    f"{BUILD_ATTEMPTS} attempts ({last})")


def simulate_episode(spec: EpisodeSpec, cfg: RigConfig) -> Episode:
    """Simulate one episode: every stream's messages and the annotation sidecar content."""
    timing = cfg.timing
    period = 1.0 / timing.rate_hz
    duration = spec.frames * period
    scen, rng = build_world(spec, cfg, duration)
    camera = CameraPath(scen, cfg, spec.moving_camera, rng, duration, spec.station_seed)
    sensors = SensorModel(scen, cfg, camera, rng, duration)
    start = EPOCH_NS + spec.index * 60_000_000_000 + int(rng.integers(0, 10**9))
    messages: list[Message] = []
    cloud_times: dict[int, float] = {}
    for name in SIMULATED_ROLES:
        offset = rng.uniform(-1, 1) * timing.clock_offset_ms * 1e-3
        phase = 0.0 if name == "points" else rng.uniform(-1, 1) * timing.phase_ms * 1e-3
        latency = timing.cloud_latency_ms if name == "points" else timing.latency_ms
        for k in range(spec.frames):
            t = max(k * period + phase + rng.normal(0, timing.jitter_ms * 1e-3), 0.0)
            if rng.random() < timing.drop_prob:
                continue
            stamp = start + round((t + offset) * 1e9)
            content = sensors.measure(name, t, stamp)
            log = start + round((t + rng.uniform(*latency) * 1e-3) * 1e9)
            messages.append(Message(name, log, content))
            if name == "points":
                cloud_times[stamp] = t
    messages += _gel_pictures(sensors, cfg, start, duration)
    messages.sort(key=lambda m: m.log_ns)
    info = EpisodeInfo(spec.episode_id, spec.object, spec.object_set, scen.kind,
                       scen.surface_kind, "sim", spec.seed,
                       "moving" if spec.moving_camera else "static")
    return Episode(info, messages, _annotation(spec, info, scen, camera, cloud_times), scen,
                   sensors)


def _annotation(spec: EpisodeSpec, info: EpisodeInfo, scen: Scenario, camera: CameraPath,
                cloud_times: dict[int, float]) -> ContactAnnotation:
    """The contact points in the camera frame: once (static camera) or per cloud (moving)."""

    def in_camera(t: float) -> np.ndarray:
        rot, eye = camera.pose(t)
        return (scen.annotation - eye) @ rot

    ann = ContactAnnotation(info.episode_id, info.object, info.object_set, info.contact_kind,
                            info.contact_surface, recording=f"{spec.episode_id}.mcap",
                            annotator=SIM_ANNOTATOR, source="geometry")
    if spec.moving_camera:
        ann.frames = {stamp: in_camera(t) for stamp, t in cloud_times.items()}
    else:
        ann.points = in_camera(0.0)
    return ann

