"""One episode's world: environment layout, grasp, contact and how they evolve in time.

Quasi-static, as the paper's data collection: a stiffness-controlled arm holds the object at
one contact location per episode and varies the force and the pose by rotating about the
contact (corners rock and yaw, edges roll, faces stay flat while the centre of pressure moves),
or it hovers a few millimetres above a surface, or it moves freely. All randomness comes from
the episode's generator, so a seed reproduces the episode exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from record.sim.config import PhysicsConfig
from record.sim.contact import (
    BuildError,
    Grasp,
    Support,
    classify_region,
    sample_grasp,
    sample_support,
    support_region,
)
from record.sim.geometry import Body, box
from record.sim.objects import ENVIRONMENT, Gripper, environment_object, grasped_object
from record.sim.physics import object_wrench, pad_loads

__all__ = ["Placed", "Scenario", "ToolState", "build_scenario"]

TABLE_HALF = (0.45, 0.35)
"""Half extents of the table top (m); the top is the plane z = 0."""
WORKSPACE = 0.13
"""Contacts and objects are placed within this distance (m) of the table centre."""
PENETRATION = 5e-4
"""Interpenetration (m) tolerated by the collision checks."""
PLACEMENTS = 12
"""Placements tried per grasp and contact feature before drawing new ones."""
HOLD_MARGIN = 0.9
"""The arm keeps every pad's shear below this share of its Coulomb limit (no slip in hand)."""


@dataclass(frozen=True)
class Placed:
    """A body placed in the world: ``p_W = rot @ p_B + pos``."""

    body: Body
    rot: np.ndarray
    pos: np.ndarray

    def to_world(self, points: np.ndarray) -> np.ndarray:
        return points @ self.rot.T + self.pos

    def to_body(self, points: np.ndarray) -> np.ndarray:
        return (points - self.pos) @ self.rot


TABLE = Placed(Body("table", [box((2 * TABLE_HALF[0], 2 * TABLE_HALF[1], 0.03), (0, 0, -0.015))]),
               np.eye(3), np.zeros(3))


@dataclass(frozen=True)
class Surface:
    """A planar face the tool can press on: a point on it, its outward normal, its owner."""

    point: np.ndarray
    normal: np.ndarray
    owner: Placed | None  # None: the table

    def inside(self, points: np.ndarray, margin: float) -> np.ndarray:
        """Which ``points`` (N, 3) on the plane lie inside the face, ``margin`` from its border."""
        if self.owner is None:
            return (np.abs(points[:, :2]) <= np.array(TABLE_HALF) - margin).all(axis=1)
        local = self.owner.to_body(points)
        part = self.owner.body.parts[0]
        n_local = self.owner.rot.T @ self.normal
        others = np.abs(part.equations[:, :3] @ n_local - 1.0) > 1e-6
        dist = local @ part.equations[others, :3].T + part.equations[others, 3]
        return (dist <= -margin).all(axis=1)

    def width(self) -> float:
        """Horizontal extent of the face (m)."""
        if self.owner is None:
            return 2 * TABLE_HALF[1]
        corners = self.owner.to_world(_face_vertices(self))
        return float(np.ptp(corners[:, :2] @ np.array([-self.normal[1], self.normal[0]])))


@dataclass(frozen=True)
class ToolState:
    """The tool at one instant: object pose in the world and the contact loads on it."""

    rot: np.ndarray  # (3, 3) object -> world
    pos: np.ndarray  # (3,)
    points: np.ndarray  # (K, 3) where the environment pushes (centre of pressure), world
    forces: np.ndarray  # (K, 3) N, on the tool
    twist: np.ndarray  # (3,) N*m, pure torque about the contact normal


class _Profile:
    """A smooth random signal in [-1, 1]: two sinusoids with random rates (Hz, in ``rate``)
    and phases."""

    def __init__(self, rng: np.random.Generator, rate: tuple[float, float]):
        self.freq = rng.uniform(*rate, size=2)
        self.phase = rng.uniform(0, 2 * np.pi, size=2)
        self.mix = rng.dirichlet([2.0, 2.0])

    def __call__(self, t: float) -> float:
        return float(self.mix @ np.sin(2 * np.pi * self.freq * t + self.phase))


@dataclass(frozen=True)
class Loads:
    """How the arm loads the contact over time (profiles in [-1, 1])."""

    mu: float  # Coulomb coefficient of the contact
    tangents: tuple[np.ndarray, np.ndarray]
    force: _Profile
    shear: _Profile
    angle: _Profile
    twist: _Profile
    cop: tuple[_Profile, _Profile, _Profile]
    gap: _Profile
    drift: _Profile

    @classmethod
    def draw(cls, normal: np.ndarray, physics: PhysicsConfig, rng: np.random.Generator,
             rate: tuple[float, float]) -> Loads:
        """Loads whose profiles oscillate at ``rate`` (Hz, the episode's)."""
        return cls(float(rng.uniform(*physics.friction)), _tangents(normal),
                   *(_Profile(rng, rate) for _ in range(4)),
                   (_Profile(rng, rate), _Profile(rng, rate), _Profile(rng, rate)),
                   _Profile(rng, rate), _Profile(rng, rate))


@dataclass
class Scenario:
    """Everything about one episode's world that does not depend on the sensors."""

    kind: str  # none, point, line, patch, chain
    surface_kind: str  # none, table, object
    scenario: str  # table, object, chain, hover, free
    obj: Body
    grasp: Grasp
    env: list[Placed]
    annotation: np.ndarray  # (N, 3) world points in contact; N = 0 without contact
    target: np.ndarray  # (3,) where the camera looks
    physics: PhysicsConfig
    # motion and load parameters
    base_rot: np.ndarray
    base_pos: np.ndarray
    pivot: np.ndarray
    normal: np.ndarray | None
    axes: list[tuple[np.ndarray, float, _Profile]]
    region: np.ndarray  # (K, 3) contact region in the object frame
    loads: Loads
    gap: float = 0.0
    drift: np.ndarray | None = None

    def tool_parts(self) -> list:
        """Gripper parts for this grasp (tool frame G)."""
        return Gripper.parts(self.grasp.opening)

    def tool_frame(self, rot: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool frame G for an object pose: (rotation G -> world, TCP position)."""
        g_rot = rot @ self.grasp.rot.T
        return g_rot, pos - g_rot @ self.grasp.pos

    def state(self, t: float) -> ToolState:
        """Object pose and contact loads at time ``t`` (s since the episode start)."""
        rot, pos = self.pose(t)
        if self.kind == "none":
            empty = np.zeros((0, 3))
            return ToolState(rot, pos, empty, empty, np.zeros(3))
        return self._loaded_state(t, rot, pos)

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The object's pose (rotation object -> world, position) at time ``t``."""
        motion = np.eye(3)
        for axis, amplitude, profile in self.axes:
            motion = Rotation.from_rotvec(axis * amplitude * profile(t)).as_matrix() @ motion
        rot = motion @ self.base_rot
        pos = motion @ (self.base_pos - self.pivot) + self.pivot
        if self.drift is not None:
            pos = pos + self.drift * self.loads.drift(t)
        if self.normal is not None and self.gap > 0:
            pos = pos + self.normal * self.gap * (1.0 + 0.3 * self.loads.gap(t))
        return rot, pos

    def _loaded_state(self, t: float, rot: np.ndarray, pos: np.ndarray) -> ToolState:
        L, n = self.loads, self.normal
        lo, hi = self.physics.normal_force
        fn = lo + (hi - lo) * (0.5 + 0.5 * L.force(t))
        # Friction stays inside the Coulomb cone: the contact sticks, its location is fixed.
        share = self.physics.friction_use * L.mu * (0.5 + 0.5 * L.shear(t))
        angle = np.pi * L.angle(t)
        t1, t2 = L.tangents
        force = fn * n + share * fn * (np.cos(angle) * t1 + np.sin(angle) * t2)
        region_w = self.region @ rot.T + pos
        centre = region_w.mean(0)
        if self.kind == "point":
            cop = centre
            twist = np.zeros(3)
        else:
            # Pressure tilts across the region: the centre of pressure moves inside it.
            rel = region_w - centre
            scale = np.abs(rel).max() + 1e-9
            g = np.array([p(t) for p in L.cop]) * 0.9
            w = np.clip(1.0 + (rel @ g) / scale, 0.0, None)
            cop = (w[:, None] * region_w).sum(0) / w.sum()
            radius = np.linalg.norm(rel, axis=1).max()
            twist = n * (2.0 / 3.0) * L.mu * fn * radius * 0.4 * L.twist(t)
        scale = self._holdable(rot, pos, cop, force, twist)
        return ToolState(rot, pos, cop[None], scale * force[None], scale * twist)

    def _holdable(self, rot: np.ndarray, pos: np.ndarray, cop: np.ndarray, force: np.ndarray,
                  twist: np.ndarray, margin: float = HOLD_MARGIN) -> float:
        """The share (<= 1) of the contact load the arm may apply without the object slipping
        in the hand: every pad's shear stays within ``margin`` of its Coulomb limit (a press
        harder than the grasp holds would turn the object in the fingers, which a data
        collection avoids by limiting the force)."""
        g_rot, g_pos = self.tool_frame(rot, pos)
        com = rot @ self.obj.com + pos
        # The object's wrench is linear in the share: weight + share x contact (G frame).
        contact = object_wrench(cop[None], force[None], twist, 0.0, com, g_pos)
        weight = object_wrench(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(3),
                               self.obj.mass, com, g_pos)
        shares = np.linspace(0.0, 1.0, 257)[:, None]  # (S, 1), 0.4 % steps
        f = g_rot.T @ weight[0] + shares * (g_rot.T @ contact[0])  # (S, 3)
        tau = g_rot.T @ weight[1] + shares * (g_rot.T @ contact[1])  # (S, 3)
        ok = np.ones(len(shares), bool)
        for load in pad_loads(f, tau, self.grasp.grip, self.grasp.opening).values():
            ok &= np.linalg.norm(load.shear, axis=-1) <= (
                margin * self.physics.tactile.friction * load.normal)
        if ok[-1]:
            return 1.0
        # the largest share before the first that does not hold (0: not even the weight)
        first_bad = int(np.argmin(ok))
        return float(shares[first_bad - 1, 0]) if first_bad > 0 else 0.0


def _placed_env(name: str, xy: np.ndarray, yaw: float, z: float = 0.0) -> Placed:
    rot = Rotation.from_euler("z", yaw).as_matrix()
    return Placed(environment_object(name), rot, np.array([xy[0], xy[1], z]))


def _footprint_radius(body: Body) -> float:
    v = body.mesh[0]
    return float(np.linalg.norm(v[:, :2], axis=1).max())


def _layout(rng: np.random.Generator, names: list[str], keep_clear: np.ndarray | None,
            tries: int = 200) -> list[Placed]:
    """Place environment objects on the table without overlaps, away from ``keep_clear``."""
    placed: list[Placed] = []
    for name in names:
        r = _footprint_radius(environment_object(name))
        for _ in range(tries):
            xy = rng.uniform(-WORKSPACE - 0.05, WORKSPACE + 0.05, size=2)
            if keep_clear is not None and np.linalg.norm(xy - keep_clear[:2]) < r + 0.06:
                continue
            if all(np.linalg.norm(xy - p.pos[:2]) > r + _footprint_radius(p.body) + 0.02
                   for p in placed):
                placed.append(_placed_env(name, xy, rng.uniform(0, 2 * np.pi)))
                break
    return placed


def _faces(placed: Placed, vertical: bool) -> list[Surface]:
    """Planar faces of an environment object: its top, or its vertical sides."""
    part = placed.body.parts[0]
    out = []
    for eq in part.equations:
        n = placed.rot @ eq[:3]
        if (vertical and abs(n[2]) < 1e-6) or (not vertical and n[2] > 1 - 1e-6):
            face = Surface(np.zeros(3), n, placed)
            out.append(Surface(placed.to_world(_face_vertices(face).mean(0)), n, placed))
    return out


def _face_vertices(face: Surface) -> np.ndarray:
    """Vertices of an object's face, in the object's frame."""
    part = face.owner.body.parts[0]
    h = part.vertices @ (face.owner.rot.T @ face.normal)
    return part.vertices[h > h.max() - 1e-6]


def _sample_on_face(face: Surface, rng: np.random.Generator) -> np.ndarray:
    if face.owner is None:
        return np.array([*rng.uniform(-WORKSPACE, WORKSPACE, size=2), 0.0])
    corners = face.owner.to_world(_face_vertices(face))
    return rng.dirichlet(np.full(len(corners), 1.5)) @ corners


def _align(u: np.ndarray, target: np.ndarray) -> np.ndarray:
    """A rotation taking unit vector ``u`` onto unit vector ``target``."""
    rot, _ = Rotation.align_vectors(target[None], u[None])
    return rot.as_matrix()


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


class _RejectedError(Exception):
    """This random draw gives no valid configuration; draw again."""


def build_scenario(scenario: str, object_name: str, object_set: str, physics: PhysicsConfig,
                   duration: float, rng: np.random.Generator, tries: int = 400,
                   grasp_seed: int | None = None) -> Scenario:
    """Draw one episode's world for ``scenario`` with the grasped object ``object_name``.

    ``duration`` (s) is the span over which the motion must stay collision-free and keep the
    same contact feature. ``grasp_seed`` fixes the grasp (the one a run of episodes shares):
    every draw then keeps it and draws the rest anew; ``None`` draws it from ``rng``. Raises
    :class:`BuildError` when ``tries`` draws give no valid world.
    """
    # Checked often enough for the fastest profile (a few samples per oscillation).
    times = np.linspace(0.0, duration, max(int(duration * 4 * physics.max_rate_hz), 8) + 1)
    # A kept grasp is the same for every draw: sampled (ray cast) once, not once per draw.
    grasp = None if grasp_seed is None else sample_grasp(
        grasped_object(object_name), np.random.default_rng(grasp_seed), physics.grip_force,
        physics.tactile)
    for _ in range(tries):
        try:
            return _draw(scenario, object_name, object_set, physics, times, rng, grasp)
        except _RejectedError:
            continue
    raise BuildError(f"could not build a {scenario!r} episode with {object_name!r}")


def _env_names(object_set: str, role: str) -> list[str]:
    return [n for n, (s, r, _) in ENVIRONMENT.items() if s == object_set and r == role]


def _draw(scenario: str, object_name: str, object_set: str, physics: PhysicsConfig,
          times: np.ndarray, rng: np.random.Generator, grasp: Grasp | None) -> Scenario:
    obj = grasped_object(object_name)
    if grasp is None:
        grasp = sample_grasp(obj, rng, physics.grip_force, physics.tactile)
    fixed = _env_names(object_set, "fixed")
    chain_region = np.zeros((0, 3))
    if scenario == "free":
        return _free(obj, grasp, object_set, physics, times, rng)
    if scenario == "chain":
        env, face, chain_region = _chain_layout(object_set, rng)
        surface_kind = "object"
    else:
        count = int(rng.integers(1, 4))
        env = _layout(rng, list(rng.choice(fixed, size=count, replace=True)), None)
        on_table = scenario == "table" or (scenario == "hover" and rng.random() < 0.5)
        if on_table or not env:
            face = Surface(np.zeros(3), np.array([0.0, 0, 1]), None)
        else:
            target = env[int(rng.integers(len(env)))]
            faces = _faces(target, vertical=rng.random() < 0.4) or _faces(target, False)
            face = faces[int(rng.integers(len(faces)))]
        surface_kind = "table" if face.owner is None else "object"
    kind = str(rng.choice(["point", "line", "patch"]))
    support = sample_support(obj, kind, rng, grasp.approach_in_object())
    if support is None:
        raise _RejectedError
    hover = scenario == "hover"
    scen = Scenario(
        kind="none" if hover else ("chain" if scenario == "chain" else kind),
        surface_kind="none" if hover else surface_kind, scenario=scenario, obj=obj, grasp=grasp,
        env=env, annotation=np.zeros((0, 3)), target=np.zeros(3), physics=physics,
        base_rot=np.eye(3), base_pos=np.zeros(3), pivot=np.zeros(3), normal=face.normal,
        axes=[], region=support.region,
        loads=Loads.draw(face.normal, physics, rng, physics.rates(times[-1])),
        gap=rng.uniform(*physics.hover_gap_mm) * 1e-3 if hover else 0.0,
    )
    for _ in range(PLACEMENTS):
        try:
            region_w = _place(scen, support, face, times, rng)
        except _RejectedError:
            continue
        if not hover:
            scen.annotation = np.concatenate([_annotate(region_w, kind, rng),
                                              _annotate(chain_region, "patch", rng)])
        return scen
    raise _RejectedError


def _yaw(normal: np.ndarray, approach: np.ndarray, rng: np.random.Generator) -> float:
    """Rotation (rad) about a face's normal for the tool: any on a table top; on a side face,
    the gripper turned to come from above (a real arm would), give or take 30 degrees."""
    if abs(normal[2]) > 0.9:
        return float(rng.uniform(0, 2 * np.pi))
    flat = approach - (approach @ normal) * normal
    down = np.array([0.0, 0.0, -1.0])
    down = down - (down @ normal) * normal
    best = np.arctan2(normal @ np.cross(flat, down), flat @ down)
    return float(best + rng.normal(0.0, np.deg2rad(30.0)))


def _place(scen: Scenario, support: Support, face: Surface, times: np.ndarray,
           rng: np.random.Generator) -> np.ndarray:
    """Put the support feature on ``face`` at a random spot: sets the pose and the motion of
    ``scen`` and returns the contact region in the world; rejects collisions."""
    align = _align(support.direction, -face.normal)
    yaw = _yaw(face.normal, align @ scen.grasp.approach_in_object(), rng)
    base_rot = Rotation.from_rotvec(face.normal * yaw).as_matrix() @ align
    contact = _sample_on_face(face, rng)
    base_pos = contact - base_rot @ support.anchor
    region_w = support.region @ base_rot.T + base_pos
    if not face.inside(region_w, margin=0.004).all():
        raise _RejectedError
    scen.base_rot, scen.base_pos, scen.pivot, scen.target = base_rot, base_pos, contact, contact
    scen.axes = _motion_axes(support, base_rot, face.normal, scen.physics, rng,
                             scen.physics.rates(times[-1]))
    _keep_feature(scen, support, times)
    _check_clear(scen, times)
    return region_w


def _motion_axes(support: Support, base_rot: np.ndarray, normal: np.ndarray,
                 physics: PhysicsConfig, rng: np.random.Generator,
                 rate: tuple[float, float]) -> list:
    """Rotations about the contact that keep the same feature touching."""
    if support.kind == "point":
        t1, _ = _tangents(normal)
        tilt_axis = Rotation.from_rotvec(normal * rng.uniform(0, np.pi)).apply(t1)
        return [(normal, np.deg2rad(physics.yaw_deg), _Profile(rng, rate)),
                (tilt_axis, np.deg2rad(physics.tilt_deg), _Profile(rng, rate))]
    if support.kind == "line":
        return [(base_rot @ support.axis, np.deg2rad(physics.tilt_deg), _Profile(rng, rate))]
    return []


def _keep_feature(scen: Scenario, support: Support, times: np.ndarray) -> None:
    """Shrink the rocking until the same feature stays in contact over the whole episode."""
    for _ in range(5):
        ok = True
        for t in times:
            rot, _ = scen.pose(t)
            region = support_region(scen.obj, rot.T @ -scen.normal)
            kind, _ = classify_region(region)
            if kind != support.kind or np.linalg.norm(region.mean(0) - support.anchor) > 1e-3:
                ok = False
                break
        if ok:
            return
        scen.axes = [(a, amp / 2, p) for a, amp, p in scen.axes]
    scen.axes = []


def _tool_points(scen: Scenario, t: float) -> np.ndarray:
    """World points that stand for the whole tool (object samples and gripper corners)."""
    rot, pos = scen.pose(t)
    obj_w = scen.obj.surface[::7] @ rot.T + pos
    g_rot, g_pos = scen.tool_frame(rot, pos)
    grip = np.concatenate([p.vertices for p in scen.tool_parts()]) @ g_rot.T + g_pos
    return np.concatenate([obj_w, grip])


def _check_clear(scen: Scenario, times: np.ndarray) -> None:
    """Reject the draw if the tool pierces the table or an object at any checked time."""
    for t in times:
        pts = _tool_points(scen, t)
        if pts[:, 2].min() < -PENETRATION:
            raise _RejectedError
        for env in scen.env:
            if env.body.contains(env.to_body(pts), margin=PENETRATION).any():
                raise _RejectedError


def _annotate(region_w: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray:
    """Pick annotation points from an exact contact region, as a person would click them."""
    if len(region_w) == 0:
        return region_w
    count = {"point": (1, 3), "line": (2, 8), "patch": (4, 16)}[kind]
    n = min(int(rng.integers(count[0], count[1] + 1)), len(region_w))
    # Spread the clicks: farthest-point picks from a random start, then a random subset.
    picks = [int(rng.integers(len(region_w)))]
    dist = np.linalg.norm(region_w - region_w[picks[0]], axis=1)
    for _ in range(min(2 * n, len(region_w)) - 1):
        picks.append(int(dist.argmax()))
        dist = np.minimum(dist, np.linalg.norm(region_w - region_w[picks[-1]], axis=1))
    chosen = rng.choice(picks, size=n, replace=False)
    return region_w[chosen]


def _chain_layout(object_set: str, rng: np.random.Generator) -> tuple[list[Placed], Surface,
                                                                        np.ndarray]:
    """A movable block flush against a fixed one; the tool will push the block's free side.

    Returns the objects, the block's free face and the block-wall contact region (world).
    """
    movable_body = environment_object(str(rng.choice(_env_names(object_set, "movable"))))
    fixed = _placed_env(str(rng.choice(_env_names(object_set, "fixed"))),
                        rng.uniform(-0.06, 0.06, 2), rng.uniform(0, 2 * np.pi))
    half = movable_body.extent() / 2
    walls = [f for f in _faces(fixed, vertical=True) if f.width() >= 2 * half[1] + 0.01]
    if not walls:
        raise _RejectedError
    wall = walls[int(rng.integers(len(walls)))]
    along = np.array([-wall.normal[1], wall.normal[0], 0.0])
    rot = Rotation.from_euler("z", np.arctan2(wall.normal[1], wall.normal[0])).as_matrix()
    centre = wall.point + wall.normal * half[0] + along * rng.uniform(-0.01, 0.01)
    movable = Placed(movable_body, rot, np.array([centre[0], centre[1], 0.0]))
    # The block's +x axis points away from the wall: its -x face presses on the wall.
    samples = movable_body.surface
    back = movable.to_world(samples[np.abs(samples[:, 0] + half[0]) < 1e-6])
    back = back[wall.inside(back, margin=0.0)]
    if len(back) == 0:
        raise _RejectedError
    front = next(f for f in _faces(movable, vertical=True) if f.normal @ wall.normal > 0.999)
    extra = list(rng.choice(_env_names(object_set, "fixed"), size=int(rng.integers(0, 2))))
    others = [o for o in _layout(rng, extra, fixed.pos)
              if np.linalg.norm(o.pos[:2] - movable.pos[:2]) > 0.12]
    return [fixed, movable, *others], front, back


def _free(obj: Body, grasp: Grasp, object_set: str, physics: PhysicsConfig, times: np.ndarray,
          rng: np.random.Generator) -> Scenario:
    """Free motion well above everything: no contact, gravity-only loads."""
    env = _layout(rng, list(rng.choice(_env_names(object_set, "fixed"),
                                       size=int(rng.integers(1, 4)))), None)
    down = np.array([0.0, 0, -1])
    approach = grasp.approach_in_object()
    tilt = Rotation.from_rotvec(rng.normal(0, 0.25, 3)).as_matrix()
    base_rot = tilt @ Rotation.from_rotvec(down * rng.uniform(0, 2 * np.pi)).as_matrix() @ _align(
        approach, down)
    anchor = np.array([*rng.uniform(-WORKSPACE, WORKSPACE, 2), 0.0])
    lowest = (obj.surface @ base_rot.T)[:, 2].min()
    height = 0.09 + rng.uniform(0.03, 0.10)
    base_pos = anchor + np.array([0, 0, height - lowest])
    t1, t2 = _tangents(down)
    rate = physics.rates(times[-1])
    axes = [(t1, np.deg2rad(8.0), _Profile(rng, rate)), (t2, np.deg2rad(8.0), _Profile(rng, rate)),
            (down, np.deg2rad(20.0), _Profile(rng, rate))]
    pivot = base_rot @ obj.com + base_pos
    scen = Scenario(
        kind="none", surface_kind="none", scenario="free", obj=obj, grasp=grasp, env=env,
        annotation=np.zeros((0, 3)), target=anchor + np.array([0, 0, height * 0.5]),
        physics=physics, base_rot=base_rot, base_pos=base_pos, pivot=pivot, normal=None,
        axes=axes, region=np.zeros((0, 3)), loads=Loads.draw(down, physics, rng, rate),
        drift=rng.normal(0, 0.02, 3),
    )
    _check_clear(scen, times)
    return scen
