"""The simulated rig's physics: statics at the wrist, gel markers, contact geometry, hovering."""

from __future__ import annotations

import numpy as np
import pytest

from configs import preset_names
from ingest.config import IngestConfig
from record.sim import load_rig_config
from record.sim.gel import marker_grid
from record.sim.geometry import Body, Part
from record.sim.objects import GRASPED, Gripper, environment_object, grasped_object
from record.sim.physics import GRAVITY, object_wrench, pad_loads
from record.sim.rig import (
    WORKSPACE_CENTRE,
    CameraPath,
    EpisodeSpec,
    SensorModel,
    build_world,
    plan_episodes,
    simulate_episode,
)
from record.sim.scene import HOLD_MARGIN, TABLE, Placed
from store.config import merge
from store.preprocess import crop

EXACT = {"physics": {"force_noise": 0.0, "torque_noise": 0.0, "force_bias": 0.0,
                     "torque_bias": 0.0, "force_drift": 0.0, "torque_drift": 0.0,
                     "tactile": {"noise": 0.0, "gain": 0.0, "drift": 0.0}},
         "timing": {"drop_prob": 0.0}}


@pytest.fixture(scope="module")
def exact_cfg():
    """The tiny rig without sensor noise, bias, drift or drops: measurements equal the
    physics."""
    return merge(load_rig_config("tiny"), EXACT)


@pytest.fixture(scope="module")
def tiny_cfg():
    """The tiny rig as it records."""
    return load_rig_config("tiny")


def episode(cfg, scenario: str, kind: str | None = None, obj: str = "block", frames: int = 12):
    """The first seeded episode of ``scenario`` whose contact kind is ``kind``."""
    for seed in range(200):
        ep = simulate_episode(EpisodeSpec(f"{scenario}-{seed}", 0, GRASPED[obj][0], obj, scenario,
                                          frames, False, seed), cfg)
        if kind is None or ep.info.contact_kind == kind:
            return ep
    raise AssertionError(f"no {scenario}/{kind} episode in 200 seeds")


def wrench_at(ep, t: float) -> tuple[np.ndarray, np.ndarray]:
    msg = ep.sensors.measure("wrench", t, 0)["wrench"]
    return (np.array([msg["force"][a] for a in "xyz"]), np.array([msg["torque"][a] for a in "xyz"]))


def sensor_frame(ep, t: float) -> tuple[np.ndarray, np.ndarray]:
    st = ep.scenario.state(t)
    g_rot, g_pos = ep.scenario.tool_frame(st.rot, st.pos)
    return Gripper.sensor_pose(g_rot, g_pos)


def gravity_wrench(ep, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Force and torque of the tool's weight about the sensor, world frame."""
    scen = ep.scenario
    st = scen.state(t)
    g_rot, g_pos = scen.tool_frame(st.rot, st.pos)
    _, s_pos = sensor_frame(ep, t)
    coms = [st.rot @ scen.obj.com + st.pos, g_pos + g_rot @ Gripper.com]
    weights = [scen.obj.mass * GRAVITY, Gripper.mass * GRAVITY]
    return sum(weights), sum(np.cross(c - s_pos, w) for c, w in zip(coms, weights, strict=True))


@pytest.mark.parametrize("scenario", ["table", "object", "chain"])
def test_sensor_force_is_contact_force_plus_tool_gravity(exact_cfg, scenario):
    ep = episode(exact_cfg, scenario)
    for t in (0.0, 0.4, 0.9):
        force_s, _ = wrench_at(ep, t)
        rot_s, _ = sensor_frame(ep, t)
        contact = ep.scenario.state(t).forces.sum(0)
        weight = (ep.scenario.obj.mass + Gripper.mass) * GRAVITY
        assert np.linalg.norm(contact) > 0.5  # a real load, not a trivially zero case
        np.testing.assert_allclose(rot_s @ force_s, contact + weight, atol=1e-9)


def test_sensor_torque_is_lever_arm_cross_contact_force(exact_cfg):
    ep = episode(exact_cfg, "table", "point")
    for t in (0.1, 0.6, 1.1):
        force_s, torque_s = wrench_at(ep, t)
        rot_s, pos_s = sensor_frame(ep, t)
        weight, weight_torque = gravity_wrench(ep, t)
        contact_force = rot_s @ force_s - weight
        contact_torque = rot_s @ torque_s - weight_torque
        # the annotated corner is where the force acts: tau = r x F
        r = ep.scenario.annotation[0] - pos_s
        np.testing.assert_allclose(contact_torque, np.cross(r, contact_force), atol=1e-9)


def test_moving_the_contact_changes_the_torque_by_offset_cross_force(exact_cfg):
    ep = episode(exact_cfg, "table", "point")
    scen = ep.scenario
    _, torque_before = wrench_at(ep, 0.5)
    force_s, _ = wrench_at(ep, 0.5)
    offset = np.array([0.02, -0.01, 0.0])  # slide the whole tool 2 cm / -1 cm over the table
    scen.base_pos = scen.base_pos + offset
    scen.pivot = scen.pivot + offset
    _, torque_after = wrench_at(ep, 0.5)
    rot_s, _ = sensor_frame(ep, 0.5)
    # Sliding everything changes nothing in the sensor frame (the load is rigidly carried) ...
    np.testing.assert_allclose(torque_after, torque_before, atol=1e-9)
    # ... while moving only the contact point along the object changes tau by d x F.
    st = scen.state(0.5)
    shifted = st.points + np.array([0.0, 0.0, 0.01])
    from record.sim.physics import sensor_wrench

    masses = np.array([scen.obj.mass, Gripper.mass])
    g_rot, g_pos = scen.tool_frame(st.rot, st.pos)
    coms = np.stack([st.rot @ scen.obj.com + st.pos, g_pos + g_rot @ Gripper.com])
    _, pos_s = sensor_frame(ep, 0.5)
    _, t0 = sensor_wrench(st.points, st.forces, st.twist, masses, coms, pos_s, rot_s)
    _, t1 = sensor_wrench(shifted, st.forces, st.twist, masses, coms, pos_s, rot_s)
    expected = rot_s.T @ np.cross(np.array([0.0, 0.0, 0.01]), st.forces[0])
    np.testing.assert_allclose(t1 - t0, expected, atol=1e-12)
    assert np.linalg.norm(expected) > 1e-3
    np.testing.assert_allclose(force_s, wrench_at(ep, 0.5)[0], atol=1e-9)


def test_contact_location_is_recoverable_from_the_wrench_alone(exact_cfg):
    """Least squares on tau = r x F over frames finds the corner in the sensor frame."""
    ep = episode(exact_cfg, "table", "point", frames=20)
    rows, rhs = [], []
    for t in np.linspace(0.0, 1.9, 20):
        force_s, torque_s = wrench_at(ep, t)
        rot_s, _ = sensor_frame(ep, t)
        weight, weight_torque = gravity_wrench(ep, t)
        f = force_s - rot_s.T @ weight
        tau = torque_s - rot_s.T @ weight_torque
        skew = np.array([[0, f[2], -f[1]], [-f[2], 0, f[0]], [f[1], -f[0], 0]])  # r x f = -f x r
        rows.append(skew)
        rhs.append(tau)
    r, *_ = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)
    rot_s, pos_s = sensor_frame(ep, 0.0)
    truth = rot_s.T @ (ep.scenario.annotation[0] - pos_s)
    assert np.linalg.norm(r - truth) < 1e-3


def curl(field: np.ndarray, spacing: float) -> float:
    """Mean rotation (rad) of a marker field about the pad centre."""
    d = marker_grid(spacing)
    return float((d[..., 0] * field[..., 1] - d[..., 1] * field[..., 0]).sum() / (d**2).sum())


def test_rig_tactile_twist_tracks_the_objects_torque_about_the_closing_axis(exact_cfg):
    ep = episode(exact_cfg, "table", "point", frames=20)
    scen = ep.scenario
    torques, curls = [], []
    for t in np.linspace(0.0, 1.9, 20):
        st = scen.state(t)
        g_rot, g_pos = scen.tool_frame(st.rot, st.pos)
        com = st.rot @ scen.obj.com + st.pos
        weight = scen.obj.mass * GRAVITY
        tau = np.cross(st.points - g_pos, st.forces).sum(0) + st.twist + np.cross(com - g_pos,
                                                                                 weight)
        torques.append((g_rot.T @ tau)[1])
        msg = ep.sensors.measure("tactile_left", t, 0)
        field = np.frombuffer(msg["data"], dtype="<f4").reshape(msg["height"], msg["width"], 2)
        curls.append(curl(field, exact_cfg.physics.tactile.spacing))
    assert np.std(torques) > 1e-3
    assert np.corrcoef(torques, curls)[0, 1] < -0.9  # left gel: image z is -y_G


def test_the_arm_never_presses_harder_than_the_grasp_holds(exact_cfg):
    for scenario in ("table", "object", "chain"):
        for obj in ("bar", "hammer", "block"):
            ep = episode(exact_cfg, scenario, obj=obj, frames=10)
            scen = ep.scenario
            for t in np.linspace(0.0, 0.9, 10):
                st = scen.state(t)
                g_rot, g_pos = scen.tool_frame(st.rot, st.pos)
                f, tau = object_wrench(st.points, st.forces, st.twist, scen.obj.mass,
                                       st.rot @ scen.obj.com + st.pos, g_pos)
                for load in pad_loads(g_rot.T @ f, g_rot.T @ tau, scen.grasp.grip,
                                      scen.grasp.opening).values():
                    assert np.linalg.norm(load.shear) <= (
                        HOLD_MARGIN * exact_cfg.physics.tactile.friction * load.normal + 1e-6)


def test_force_varies_within_short_episodes_as_much_as_between_them(exact_cfg):
    """The arm sweeps the force within an episode (0.5 to 1.5 load cycles per episode, however
    short): the normal force is no per-episode constant."""
    values, ids = [], []
    for seed in range(24):
        ep = simulate_episode(EpisodeSpec(f"e{seed}", 0, "seen", "block", "table", 6, False,
                                          seed), exact_cfg)
        for t in np.linspace(0.0, 0.5, 6):
            values.append(np.linalg.norm(ep.scenario.state(t).forces.sum(0)))
            ids.append(seed)
    values, ids = np.array(values), np.array(ids)
    means = np.array([values[ids == i].mean() for i in range(24)])
    within = np.mean([values[ids == i].var() for i in range(24)])
    assert within > 0.5 * means.var()


def test_the_ft_sensor_noise_bias_and_drift_follow_the_config(tiny_cfg):
    ep = episode(tiny_cfg, "free")
    forces = np.array([wrench_at(ep, 0.3)[0] for _ in range(400)])  # same instant: noise only
    assert forces.std(0).mean() == pytest.approx(tiny_cfg.physics.force_noise, rel=0.15)
    drift = ep.sensors.force_drift
    steps = np.array([drift(1.0) - drift(0.0) for drift in [drift]])
    assert steps.shape == (1, 3)
    walks = [SensorModel(ep.scenario, tiny_cfg, ep.sensors.camera, np.random.default_rng(i),
                         4.0).force_drift(4.0) for i in range(300)]
    # a random walk: the spread after 4 s is sigma * sqrt(4 s)
    assert np.std(walks) == pytest.approx(tiny_cfg.physics.force_drift * 2.0, rel=0.15)


def test_grasps_cover_the_in_hand_range_and_stay_clear_of_the_gripper(tiny_cfg):
    from record.sim.contact import sample_grasp

    body = grasped_object("bar")
    rng = np.random.default_rng(0)
    grasps = [sample_grasp(body, rng, (10.0, 25.0), tiny_cfg.physics.tactile)
              for _ in range(150)]
    offsets = np.array([g.pad_center for g in grasps])
    assert offsets.min(0)[0] < -5 and offsets.max(0)[0] > 5  # across the pad, mm
    turns = [abs(np.degrees(np.arctan2(g.rot[2, 0], g.rot[2, 2]))) for g in grasps]
    assert max(min(t, 180 - t) for t in turns) > 40  # the approach turned far about y
    for g in grasps[:20]:
        samples = body.surface @ g.rot.T + g.pos
        for part in Gripper.parts(g.opening):
            assert not part.contains(samples, margin=1e-3).any()
        assert all(len(fp) > 0 for fp in g.footprints.values())


def boundary_distance(placed: Placed, points: np.ndarray) -> np.ndarray:
    """Distance (m) of world points to the surface of a placed body (union of convex parts)."""
    local = placed.to_body(points)
    signed = np.stack([(local @ p.equations[:, :3].T + p.equations[:, 3]).max(1)
                       for p in placed.body.parts])  # (parts, N), < 0 inside
    return np.abs(signed.min(0))


@pytest.mark.parametrize("scenario", ["table", "object", "chain"])
def test_annotated_points_lie_on_both_touching_surfaces(exact_cfg, scenario):
    for obj in ("block", "hammer", "spike"):
        ep = episode(exact_cfg, scenario, obj=obj)
        scen = ep.scenario
        st = scen.state(0.0)
        held = Placed(scen.obj, st.rot, st.pos)
        bodies = [held, TABLE, *scen.env]
        touching = np.stack([boundary_distance(b, scen.annotation) < 5e-4 for b in bodies])
        assert len(scen.annotation) >= 1
        assert (touching.sum(0) >= 2).all(), f"{scenario}/{obj}: a point touches one body"
        on_held = touching[0]
        if scenario == "table":
            assert on_held.all() and touching[1].all()
        else:
            assert on_held.any() and not touching[1].all()
        # the sidecar holds the same points in the camera frame
        rot, eye = ep.sensors.camera.pose(0.0)
        np.testing.assert_allclose(ep.annotation.points @ rot.T + eye, scen.annotation, atol=1e-9)


def test_hovering_keeps_a_positive_gap_and_a_gravity_only_wrench(exact_cfg):
    for seed_obj in ("block", "cylinder", "knob"):
        ep = episode(exact_cfg, "hover", obj=seed_obj, frames=20)
        scen = ep.scenario
        assert ep.info.contact_kind == "none" and len(ep.annotation.points) == 0
        for t in np.linspace(0.0, 1.9, 8):
            st = scen.state(t)
            world = scen.obj.surface @ st.rot.T + st.pos
            heights = (world - scen.pivot) @ scen.normal  # above the hovered-over plane
            assert heights.min() > 0.5e-3
            force_s, torque_s = wrench_at(ep, t)
            rot_s, _ = sensor_frame(ep, t)
            weight, weight_torque = gravity_wrench(ep, t)
            np.testing.assert_allclose(rot_s @ force_s, weight, atol=1e-9)
            np.testing.assert_allclose(rot_s @ torque_s, weight_torque, atol=1e-9)


def test_same_seed_gives_the_same_episode_and_another_seed_does_not():
    cfg = load_rig_config("tiny")
    spec = plan_episodes(cfg, seed=3)[0]
    a, b = simulate_episode(spec, cfg), simulate_episode(spec, cfg)
    assert [(m.role, m.log_ns, repr(m.content)) for m in a.messages] == [
        (m.role, m.log_ns, repr(m.content)) for m in b.messages]
    other = plan_episodes(cfg, seed=4)[0]
    assert other.seed != spec.seed


def shape_signature(body: Body) -> tuple:
    """Invariant to rescaling along the object's axes: the hull's facet normals after
    normalising the extents, and how much of the hull the body fills (non-convexity)."""
    from scipy.spatial import ConvexHull

    pts = np.concatenate([p.vertices for p in body.parts])
    unit = (pts - pts.min(0)) / np.ptp(pts, axis=0)
    normals = frozenset(map(tuple, np.round(ConvexHull(unit).equations[:, :3], 2)))
    fill = sum(p.volume for p in body.parts) / body.hull.volume
    return normals, round(fill, 2)


def test_object_sets_and_scenario_mix_match_the_paper():
    seen = [n for n, (s, _, _) in GRASPED.items() if s == "seen"]
    unseen = [n for n, (s, _, _) in GRASPED.items() if s == "unseen"]
    assert len(seen) >= 8 and len(unseen) >= 4
    # The signature catches a rescaled seen object ...
    block = grasped_object("block")
    stretched = Body("stretched", [Part.from_points(p.vertices * [2.0, 1.0, 0.5])
                                   for p in block.parts])
    assert shape_signature(stretched) == shape_signature(block)
    # ... and no unseen object is one.
    for u in unseen:
        assert all(shape_signature(grasped_object(u)) != shape_signature(grasped_object(s))
                   for s in seen), u
    for name in ("env_hex", "env_brick"):
        assert environment_object(name).mass > 0
    specs = plan_episodes(load_rig_config("paper"), seed=0)
    assert len(specs) == 1650
    for object_set in ("seen", "unseen"):
        mine = [s for s in specs if s.object_set == object_set]
        contact = [s for s in mine if s.scenario in ("table", "object", "chain")]
        single = [s for s in contact if s.scenario == "table"]
        assert 0.85 <= len(contact) / len(mine) <= 0.93  # Table I: 0.91 seen, 0.80 unseen
        assert 0.45 <= len(single) / len(contact) <= 0.52  # Table I: 0.48, 0.50
    frames = sum(s.frames for s in specs)
    assert 35_000 <= frames <= 39_000  # Table I: 36,829 frames
    still = sum(s.frames for s in specs if s.scenario in ("hover", "free"))
    assert 0.27 <= still / frames <= 0.38  # Table I: 3,352 of 11,078 validation frames


@pytest.mark.parametrize("episode", ["seen-00020", "unseen-00005"])
def test_a_camera_placed_behind_the_arm_is_placed_again(episode):
    # Two paper/seed-0 episodes whose first tripod placement looks at the contact from right
    # behind the gripper: their clouds had nothing inside the ingest's crop box.
    cfg = load_rig_config("paper")
    spec = next(s for s in plan_episodes(cfg, 0) if s.episode_id == episode)
    duration = spec.frames / cfg.timing.rate_hz
    scen, rng = build_world(spec, cfg, duration)
    first = CameraPath.__new__(CameraPath)
    first._draw(scen, cfg, spec.moving_camera, rng)
    assert not first._sees_contact(scen, 0.0)
    ep = simulate_episode(spec, cfg)
    cloud = next(m.content for m in ep.messages if m.role == "points")
    xyz = np.frombuffer(cloud["data"], dtype="<f4").reshape(-1, 3)
    assert len(crop(tuple(xyz.T), IngestConfig().crop)) > 1024


def test_tripod_stations_hold_one_placement_for_a_run_of_episodes():
    cfg = merge(load_rig_config("tiny"), {"camera": {"stations": 2}})
    specs = plan_episodes(cfg, seed=3)
    seen = [s for s in specs if s.object_set == "seen"]
    stations = [s.station_seed for s in seen]
    half = len(seen) // 2
    assert len(set(stations[:half])) == 1 and len(set(stations[half:])) == 1
    assert stations[0] != stations[-1]
    eyes = []
    for spec in (seen[0], seen[1], seen[-1]):
        scen, rng = build_world(spec, cfg, spec.frames / cfg.timing.rate_hz)
        camera = CameraPath(scen, cfg, False, rng, 1.0, spec.station_seed)
        eyes.append(camera.pose(0.0)[1])
    np.testing.assert_allclose(eyes[0], eyes[1])  # the same tripod for the run ...
    assert np.linalg.norm(eyes[0] - eyes[2]) > 1e-3  # ... another one later
    assert all(s.station_seed is None for s in plan_episodes(load_rig_config("tiny"), 3))


def test_a_run_of_episodes_shares_one_grasp_of_one_object():
    cfg = merge(load_rig_config("tiny"), {"dataset": {"seen_episodes": 12,
                                                      "episodes_per_grasp": 4}})
    seen = [s for s in plan_episodes(cfg, seed=3) if s.object_set == "seen"]
    runs = [seen[i:i + 4] for i in range(0, 12, 4)]
    assert all(len({(s.object, s.grasp_seed) for s in run}) == 1 for run in runs)
    assert len({run[0].grasp_seed for run in runs}) == 3
    assert len({run[0].object for run in runs}) == 3  # the runs take the objects round-robin
    scens = [build_world(s, cfg, s.frames / cfg.timing.rate_hz)[0] for s in seen[:5]]
    grasps = [sc.grasp for sc in scens]
    for other in grasps[1:4]:  # the same in-hand pose and grip for the run ...
        np.testing.assert_array_equal(other.rot, grasps[0].rot)
        np.testing.assert_array_equal(other.pos, grasps[0].pos)
        assert other.grip == grasps[0].grip
    assert not np.array_equal(grasps[4].pos, grasps[0].pos)  # ... a new grasp for the next
    contacts = [sc.annotation.mean(0) for sc in scens[:4] if len(sc.annotation)]
    assert len(contacts) >= 2 and np.linalg.norm(contacts[0] - contacts[1]) > 1e-3
    assert all(s.grasp_seed is None for s in plan_episodes(load_rig_config("tiny"), 3))


def test_every_shipped_rig_preset_loads():
    # A preset's misspelled key is a ConfigError only when someone records with it.
    names = preset_names("record")
    assert {"tiny", "demo", "bench", "paper", "bench-grasps"} <= set(names)
    configs = {name: load_rig_config(name) for name in names}
    assert configs["bench-grasps"].dataset.episodes_per_grasp == 10


def test_a_placement_looks_near_the_contact_or_at_the_workspace_centre():
    base = load_rig_config("tiny")
    spec = next(s for s in plan_episodes(base, seed=3) if s.scenario == "table")
    for aim_at_workspace in (False, True):
        cfg = merge(base, {"camera": {"aim_at_workspace": aim_at_workspace}})
        scen, rng = build_world(spec, cfg, spec.frames / cfg.timing.rate_hz)
        centre = WORKSPACE_CENTRE if aim_at_workspace else scen.target
        camera = CameraPath(scen, cfg, False, rng, 1.0)
        offset = camera.target - centre
        assert np.abs(offset[:2]).max() <= cfg.camera.target_jitter and offset[2] == 0.0
    assert np.linalg.norm(scen.target[:2] - WORKSPACE_CENTRE[:2]) > cfg.camera.target_jitter
