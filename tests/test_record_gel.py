"""The gel model of the simulated rig: footprint, pressure, partial slip, markers, sensor effects.

Each test checks one physical statement of ``record.sim.gel`` (docs/recording.md, "Tactile"):
the footprint is the object's geometry at its grasp pose, the pressure carries the grip, the
traction carries the shear and twist within the Coulomb limit, and the marker field shows all
of it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from record.sim.contact import pad_grid, pad_surfaces
from record.sim.gel import (
    Footprint,
    GelParams,
    footprint,
    indentation,
    marker_field,
    marker_grid,
    pressure,
    traction,
)
from record.sim.geometry import Body, box, cylinder
from record.sim.physics import pad_loads

GEL = GelParams(noise=0.0, gain=0.0, drift=0.0)
CELLS = pad_grid(GEL.cell)


def grasped(body: Body, angle_deg: float = 0.0, offset_mm=(0.0, 0.0)) -> Footprint:
    """The left pad's footprint of ``body`` held with its y axis on the closing axis, turned
    by ``angle_deg`` about it and shifted by ``offset_mm`` (x, z) over the pad."""
    rot = Rotation.from_euler("y", angle_deg, degrees=True).as_matrix()
    pos = np.array([offset_mm[0], 0.0, offset_mm[1]]) * 1e-3
    surface = pad_surfaces(body, rot, pos, CELLS)["left"]
    return footprint(CELLS, surface * 1e3, GEL)


def principal_angle(cells: np.ndarray, weight: np.ndarray) -> float:
    """Orientation (deg, in [0, 180)) of the long axis of a weighted set of 2-D points."""
    c = (cells * weight[:, None]).sum(0) / weight.sum()
    cov = ((cells - c).T * weight) @ (cells - c) / weight.sum()
    vals, vecs = np.linalg.eigh(cov)
    v = vecs[:, np.argmax(vals)]
    return float(np.degrees(np.arctan2(v[1], v[0])) % 180)


def test_a_flat_face_covering_the_pad_presses_it_evenly():
    fp = grasped(Body("slab", [box((0.05, 0.02, 0.05))]))
    assert len(fp) == len(CELLS) and np.allclose(fp.depth, 0.0, atol=1e-3)  # within a micron
    force = pressure(fp, 20.0, GEL)
    assert force.sum() == pytest.approx(20.0)
    np.testing.assert_allclose(force, 20.0 / len(fp), rtol=1e-2)  # uniform pressure
    k = GEL.modulus / GEL.thickness  # Winkler: p = (E / h) x indentation
    assert indentation(fp, 20.0, GEL).max() == pytest.approx(20.0 / (k * fp.area * len(fp)))


def test_a_cylinder_presses_a_strip_along_its_axis_that_turns_with_it():
    bar = Body("rod", [cylinder(0.005, 0.08, axis=0)])  # axis along x, curved towards the pads
    angles = []
    for turn in (0.0, 30.0, 60.0):
        fp = grasped(bar, turn)
        force = pressure(fp, 15.0, GEL)
        touching = force > 0
        assert touching.sum() < 0.6 * len(CELLS)  # a strip, not the whole pad
        angles.append(principal_angle(fp.cells[touching], force[touching]))
    # The strip follows the rod's axis: turning the object in the hand by +a about the closing
    # axis y turns the footprint by -a in the pad's (x, z) image axes.
    np.testing.assert_allclose(angles, [0.0, 150.0, 120.0], atol=3.0)


def test_moving_the_object_in_the_hand_moves_the_footprint():
    block = Body("block", [box((0.008, 0.02, 0.008))])  # smaller than the pad
    centres = []
    for dx in (-3.0, 0.0, 3.0):
        fp = grasped(block, offset_mm=(dx, 0.0))
        force = pressure(fp, 10.0, GEL)
        centres.append((fp.cells * force[:, None]).sum(0) / force.sum())
    np.testing.assert_allclose(np.array(centres), [[-3.0, 0.0], [0.0, 0.0], [3.0, 0.0]],
                               atol=0.3)


def test_more_grip_presses_deeper_and_wider_on_a_curved_object():
    fp = grasped(Body("rod", [cylinder(0.01, 0.08, axis=0)]))
    light, firm = pressure(fp, 5.0, GEL), pressure(fp, 25.0, GEL)
    assert (firm > 0).sum() > (light > 0).sum()
    assert indentation(fp, 25.0, GEL).max() > indentation(fp, 5.0, GEL).max()
    assert indentation(fp, 1e4, GEL).max() == pytest.approx(GEL.bottom * GEL.thickness)


def test_traction_carries_shear_and_twist_and_slips_first_where_pressure_is_low():
    fp = grasped(Body("rod", [cylinder(0.01, 0.08, axis=0)]))
    force = pressure(fp, 20.0, GEL)
    shear, twist = np.array([3.0, 1.0]), 5.0  # N, N*mm
    t, slip = traction(fp, force, shear, twist, GEL)
    np.testing.assert_allclose(t.sum(0), shear, atol=1e-9)
    moment = (fp.cells[:, 0] * t[:, 1] - fp.cells[:, 1] * t[:, 0]).sum()
    assert moment == pytest.approx(twist, abs=1e-9)
    assert (np.linalg.norm(t, axis=1) <= GEL.friction * force + 1e-9).all()  # Coulomb
    # slip counts pressed cells only: the strip leaves most of the pad untouched, and those
    # cells in the slip zone would make every comparison below hold whatever the traction
    assert (force == 0).sum() > len(fp) / 3 and not slip[force == 0].any()
    assert slip.any() and not slip[force > 0].all()  # partial slip ...
    assert force[slip].mean() < force[~slip & (force > 0)].mean()  # ... at the light edges
    more, slip_more = traction(fp, force, shear * 3, twist, GEL)
    assert not slip_more[force == 0].any()
    assert slip_more.sum() > slip.sum()  # the slip zone grows with the load
    np.testing.assert_allclose(more.sum(0), shear * 3, atol=1e-6)


def test_gross_slip_carries_only_the_friction_limit():
    fp = grasped(Body("slab", [box((0.05, 0.02, 0.05))]))
    force = pressure(fp, 10.0, GEL)
    t, slip = traction(fp, force, np.array([25.0, 0.0]), 0.0, GEL)  # more than mu N = 10 N
    assert slip.all()
    assert np.linalg.norm(t.sum(0)) == pytest.approx(GEL.friction * 10.0, rel=1e-3)


def test_markers_move_with_the_shear_and_saturate():
    fp = grasped(Body("slab", [box((0.05, 0.02, 0.05))]))
    indent = indentation(fp, 20.0, GEL)
    force = pressure(fp, 20.0, GEL)
    rest = marker_field(fp, indent, np.zeros((len(fp), 2)), GEL)
    fields = [marker_field(fp, indent, traction(fp, force, np.array([s, 0.0]), 0.0, GEL)[0],
                           GEL) - rest for s in (1.0, 2.0, 4.0)]
    centre = fields[0][3, 4]
    assert centre[0] > 0 and abs(centre[1]) < 1e-3 * centre[0]  # along the shear
    # Linear while small, then saturating towards max_shift (the tracker's limit).
    assert fields[1][3, 4, 0] == pytest.approx(2 * fields[0][3, 4, 0], rel=0.05)
    huge = marker_field(fp, indent, np.tile([50.0, 0.0], (len(fp), 1)), GEL)
    assert np.linalg.norm(huge, axis=-1).max() <= GEL.max_shift + 1e-9


def curl(field: np.ndarray) -> float:
    d = marker_grid(GEL.spacing)
    return float((d[..., 0] * field[..., 1] - d[..., 1] * field[..., 0]).sum() / (d**2).sum())


def test_twist_turns_the_facing_gels_markers_in_opposite_image_senses():
    fp = grasped(Body("slab", [box((0.05, 0.02, 0.05))]))
    curls = []
    for tau_y in (-0.1, 0.0, 0.1):  # N*m about the closing axis
        loads = pad_loads(np.zeros(3), np.array([0.0, tau_y, 0.0]), grip=20.0, gap=0.02)
        row = []
        for side in ("left", "right"):
            load = loads[side]
            force = pressure(fp, load.normal, GEL)
            t, _ = traction(fp, force, load.shear, load.twist * 1e3, GEL)
            row.append(curl(marker_field(fp, indentation(fp, load.normal, GEL), t, GEL)))
        curls.append(row)
    left, right = np.array(curls).T
    assert left[0] > 0 > left[2] and abs(left[1]) < 1e-4 * left[0]  # image z is -y of G
    np.testing.assert_allclose(left, -right, atol=1e-4 * left[0])


def test_the_dilation_outlines_the_footprint():
    small = grasped(Body("block", [box((0.008, 0.02, 0.008))]))
    field = marker_field(small, indentation(small, 10.0, GEL), np.zeros((len(small), 2)), GEL)
    markers = marker_grid(GEL.spacing)
    radial = (field * markers).sum(-1)  # outward component
    near = np.abs(markers).max(-1) < 6.0
    assert (radial[near & (np.linalg.norm(markers, axis=-1) > 2.0)] > 0).all()  # pushed out


def test_gel_pictures_show_the_true_field_and_leave_every_other_stream_as_it_is():
    from dataclasses import replace

    import cv2

    from ingest.markers import detect, order_grid
    from record.sim import load_rig_config
    from record.sim.config import GelImageParams
    from record.sim.gelimage import GelCamera
    from record.sim.rig import GEL_REFERENCE_S, plan_episodes, simulate_episode

    plain = load_rig_config("tiny")
    pictured = replace(plain, gel_images=GelImageParams(enabled=True))
    spec = plan_episodes(plain, 0)[0]
    a, b = simulate_episode(spec, plain), simulate_episode(spec, pictured)
    others = ("points", "ee_pose", "wrench", "tactile_left", "tactile_right", "tcp_in_camera")
    for role in others:  # the pictures draw from a stream of their own
        ma = [m for m in a.messages if m.role == role]
        mb = [m for m in b.messages if m.role == role]
        assert [m.log_ns for m in ma] == [m.log_ns for m in mb]
        assert all(x.content == y.content for x, y in zip(ma, mb, strict=True))

    def stamp(m) -> float:
        return m.content["header"]["stamp"]["sec"] + m.content["header"]["stamp"]["nanosec"] / 1e9

    pictures = sorted((m for m in b.messages if m.role == "gel_image_left"), key=stamp)
    fields = sorted((m for m in b.messages if m.role == "gel_truth_left"), key=stamp)
    clouds = sorted((m for m in b.messages if m.role == "points"), key=stamp)
    assert len(pictures) == len(fields) + 1  # the unloaded reference, then one per field
    assert stamp(clouds[0]) - stamp(pictures[0]) >= GEL_REFERENCE_S - 0.05
    rates = np.diff([stamp(m) for m in fields])
    assert abs(1 / np.median(rates) - 25.0) < 1.0  # a GelSight Mini's frame rate
    first = pictures[0].content
    assert (first["width"], first["height"], first["encoding"]) == (320, 240, "rgb8")
    # the dots sit where the true field puts them (px = mm / 0.0581 from the reference)
    grey = [np.frombuffer(m.content["data"], np.uint8).reshape(240, 320, 3)[..., 0]
            for m in pictures[:4]]
    ref = order_grid(detect(grey[0], 6.0), (7, 9))
    for g, f in zip(grey[1:], fields[:3], strict=True):
        truth = ref + np.frombuffer(f.content["data"], "<f4").reshape(7, 9, 2) / 0.0581
        found = detect(g, 6.0)
        d = np.linalg.norm(truth.reshape(-1, 1, 2) - found[None], axis=-1).min(1)
        inside = ((truth[..., 0] > 8) & (truth[..., 0] < 312) & (truth[..., 1] > 8)
                  & (truth[..., 1] < 232)).reshape(-1)
        assert np.median(d[inside]) < 0.3
    # the illumination gradient: +-15 % across the picture, the gel's own level in the middle
    camera = GelCamera(GelImageParams(), 2.1, np.random.default_rng(0))
    smooth = cv2.GaussianBlur(camera.background.astype(np.float32), (0, 0), 20)
    assert 0.12 < (smooth.max() - smooth.min()) / (2 * 185.0) < 0.16
