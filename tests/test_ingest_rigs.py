"""Real rigs' logs ingest: poses on TF, depth images, raw gel pictures, a vendor F/T message at
500 Hz, a 30 Hz camera, a ROS 1 bag, a session log cut by a manifest.

Every log here is written by ``rosbags`` (:mod:`tests.lab_logs`), not by the project's
recorder, and every stored array is compared with the values the test put in, within what the
synchronisation policy allows. The bad inputs beside them fail alone, with one line.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ingest import ingest, load_ingest_config
from ingest.markers import _background, track
from record.sim.config import GelImageParams
from record.sim.gelimage import GelCamera
from store import open_store
from store.contract import FT_MOUNT
from store.errors import ConfigError
from tests.lab_logs import PERIOD, T0, LabLog, annotate, contact_streams

TF = "tf2_msgs/msg/TFMessage"
MS = 1_000_000


def _ingest(inputs: list[Path], store: Path, **overrides):
    report = ingest(inputs, store, load_ingest_config(overrides=overrides), workers=1)
    frames = open_store(store).frames() if report.version is not None else None
    return report, frames


def _one_failure(report, path: Path, problem: str) -> None:
    assert len(report.failed) == 1, report.failed
    failure = report.failed[0]
    assert failure.path.startswith(str(path.resolve())), failure
    assert "\n" not in failure.message and problem in failure.message, failure.message


# -- poses from TF -----------------------------------------------------------------------------

def _angle(stamp: int) -> float:
    return 0.2 + 1.5 * (stamp - T0) / 1e9  # rad, about the base's z axis


def tf_log(path: Path, child: str, rng: np.random.Generator, kind: str = "rosbag2",
           spoilt: dict[int, tuple] | None = None) -> dict:
    """A log whose pose comes only on TF: the arm's flange at 25 Hz on /tf (sample k's
    quaternion replaced by ``spoilt[k]``), the tool ``child`` on a static hop from it on
    /tf_static; the other streams of ``contact_streams``."""
    log = LabLog()
    truth = contact_streams(log, 6, rng, skip=("ee_pose",))
    for k in range(-1, 17):  # the arm's driver: 25 Hz, 13 ms off the camera's clock
        stamp = T0 + 13 * MS + k * 40 * MS
        half = _angle(stamp) / 2
        q = (spoilt or {}).get(k, (0, 0, np.sin(half), np.cos(half)))
        log.add("/tf", TF, stamp, log.tf(stamp, [
            ("base_link", "flange", (0.1 * k, 0.0, 0.5), q)]))
    s = np.sqrt(0.5)  # the tool hangs off the flange turned 90 degrees about x
    log.add("/tf_static", TF, T0 - 50 * MS, log.tf(T0 - 50 * MS, [
        ("flange", child, (0.0, 0.0, 0.1), (s, 0, 0, s))]))
    annotate(log.write(path, kind), path.stem)
    return truth


def test_pose_from_tf_through_a_static_hop_is_interpolated_at_each_cloud(tmp_path: Path):
    logs = tmp_path / "logs"
    logs.mkdir()
    truth = tf_log(logs / "ur5e-001", "tool0", np.random.default_rng(1))
    tf_log(logs / "ur5e-002", "gripper", np.random.default_rng(2))  # no chain to tool0
    report, f = _ingest([logs], tmp_path / "store",
                        transforms={"ee_pose": {"parent": "base_link", "child": "tool0"}})
    assert report.added == ["ur5e-001"]
    _one_failure(report, logs / "ur5e-002", "no TF chain from 'base_link' to 'tool0'")
    assert f.present["rotation"].all()
    np.testing.assert_allclose(f.values["rotation"], _tool_rotation(truth), atol=1e-6)
    np.testing.assert_allclose(f.values["wrench"], truth["wrench"], atol=1e-6)


def _tool_rotation(truth: dict) -> np.ndarray:
    """The tool's rotation (F, 4) of :func:`tf_log` at the clouds' stamps, by hand: slerp about
    one axis turns the angle linearly in time, so the flange is at Rz(angle(t)); composing with
    the static Rx(90 deg) hop, (0, 0, s, c) * (r, 0, 0, r) = (c r, s r, s r, c r) with s, c =
    sin, cos of half the angle and r = sqrt(1/2)."""
    half = np.array([_angle(t) for t in truth["stamp"]]) / 2
    r = np.sqrt(0.5)
    return np.stack([np.cos(half) * r, np.sin(half) * r, np.sin(half) * r, np.cos(half) * r],
                    axis=1)


def test_a_zero_or_nan_quaternion_on_tf_is_discarded_and_counted(tmp_path: Path):
    logs = tmp_path / "logs"
    logs.mkdir()
    truth = tf_log(logs / "ur5e-001", "tool0", np.random.default_rng(1),
                   spoilt={3: (0, 0, 0, 0), 8: (np.nan, 0, 0, 1)})
    report, f = _ingest([logs], tmp_path / "store",
                        transforms={"ee_pose": {"parent": "base_link", "child": "tool0"}})
    assert report.ok, report.failed
    assert open_store(tmp_path / "store").episodes["nan_repaired"].to_list() == [2]
    # the neighbours of each lost sample, 80 ms apart, are both within the tolerance
    assert f.present["rotation"].all()
    np.testing.assert_allclose(f.values["rotation"], _tool_rotation(truth), atol=1e-6)


# -- depth images --------------------------------------------------------------------------

K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])


def depth_log(path: Path, encoding: str, camera_info: bool) -> list[np.ndarray]:
    """A log whose cloud comes as depth images (``encoding``) of a tilted plane with holes,
    each with its ``CameraInfo`` if ``camera_info``; returns the true depths (m)."""
    log = LabLog()
    contact_streams(log, 4, np.random.default_rng(3))
    log.messages = [m for m in log.messages if m[0] != "/camera/depth/points"]  # depth only
    depths = []
    v, u = np.mgrid[0:48, 0:64]
    for k in range(4):
        stamp = T0 + k * PERIOD
        z = 0.40 + 0.002 * u + 0.001 * v + 0.01 * k  # m: a tilted plane
        hole = (u * 7 + v * 3) % 11 == 0  # no return there
        if encoding == "16UC1":
            counts = np.where(hole, 0, np.rint(z * 1000)).astype("<u2")
            depths.append(np.where(hole, 0.0, counts / 1000.0))
            pixels = counts
        else:
            pixels = np.where(hole, np.nan, z).astype("<f4")
            depths.append(np.where(hole, 0.0, pixels.astype(np.float64)))
        log.add("/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", stamp,
                log.image(stamp, pixels, encoding, "camera_optical"))
        if camera_info:
            log.add("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", stamp,
                    log.camera_info(stamp, K, 64, 48))
    annotate(log.write(path, "mcap"), path.stem)
    return depths


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_depth_images_become_clouds_with_the_camera_intrinsics(tmp_path: Path, encoding: str):
    logs = tmp_path / "logs"
    logs.mkdir()
    depths = depth_log(logs / "d435-001.mcap", encoding, camera_info=True)
    depth_log(logs / "d435-002.mcap", encoding, camera_info=False)
    report, f = _ingest([logs], tmp_path / "store",
                        topics={"points": "/camera/depth/image_rect_raw"})
    assert report.added == ["d435-001"]
    _one_failure(report, logs / "d435-002.mcap", "no CameraInfo on /camera/depth/camera_info")
    assert len(f) == 4
    for k, cloud in enumerate(f.values["points"]):  # (M, 3) each back on its pixel
        x, y, z = cloud.astype(np.float64).T
        u, v = x * K[0, 0] / z + K[0, 2], y * K[1, 1] / z + K[1, 2]
        np.testing.assert_allclose(u, np.rint(u), atol=1e-3)
        np.testing.assert_allclose(v, np.rint(v), atol=1e-3)
        pixel_depth = depths[k][np.rint(v).astype(int), np.rint(u).astype(int)]
        assert (pixel_depth > 0).all()  # holes never become points
        np.testing.assert_allclose(z, pixel_depth, rtol=1e-6)


# -- raw gel pictures ----------------------------------------------------------------------

def test_the_tracker_follows_the_rigs_true_field_to_a_fifth_of_a_pixel(gel_episode):
    errors = []
    for pictures, fields in gel_episode.values():
        tracked = track([p[..., 0] for p in pictures], (7, 9), 6.0, 0.0581, 12.0, 0.9)
        found = np.isfinite(tracked.displacement[1:])
        errors.append((tracked.displacement[1:] - fields)[found] / 0.0581)
    px = np.concatenate(errors)
    rms = float(np.sqrt(np.mean(px**2)))
    assert rms < 0.2, f"marker tracking RMS {rms:.3f} px"
    assert np.abs(px).max() < 1.0  # no marker swapped with a neighbour (one pitch: 36 px)


def test_the_trackers_background_from_a_shrunk_picture_is_the_full_blurs(gel_episode):
    rgb = gel_episode["left"][0][0]  # the unloaded gel, 320 x 240
    picture = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    full = cv2.GaussianBlur(picture, (0, 0), 15.0)  # 2.5 markers of 6 px
    shrunk = _background(picture, 15.0)
    dots = np.clip(full - picture, 0, None)
    assert dots.max() > 50  # real markers, some 50 grey levels or more below the lit gel
    assert np.abs(shrunk - full).max() < 2.0 and np.abs(shrunk - full).mean() < 0.3
    np.testing.assert_array_equal(_background(picture, 3.0), cv2.GaussianBlur(
        picture, (0, 0), 3.0))  # too narrow a blur to shrink for: the full one


def test_markers_out_of_view_are_reported_lost_not_invented():
    params = GelImageParams()
    camera = GelCamera(params, 2.1, np.random.default_rng(0))
    field = np.zeros((7, 9, 2))
    field[:, 0, 0] = -1.2  # the left column slides 20 px: out of the 320 px picture
    pictures = [camera.render(np.zeros((7, 9, 2))), camera.render(field / 2),
                camera.render(field)]
    tracked = track([p[..., 0] for p in pictures], (7, 9), 6.0, 0.0581, 12.0, 0.9)
    gone = ~np.isfinite(tracked.displacement[2, :, 0, 0])
    assert gone.all() and tracked.lost[2] == 7  # the whole column, nothing else
    np.testing.assert_allclose(tracked.displacement[2, :, 1:], 0.0, atol=0.02)


def gel_log(path: Path, gel_episode, kind: str, blank: bool = False) -> dict:
    """A log whose gels give raw (``kind`` raw) or JPEG pictures of ``gel_episode`` (blank
    ones, without markers, with ``blank``): an unloaded reference before the first cloud, then
    one picture 3 ms after each; the other streams of ``contact_streams``."""
    log = LabLog()
    frames = 6
    truth = contact_streams(log, frames, np.random.default_rng(4),
                            skip=("tactile_left", "tactile_right"))
    blank_camera = GelCamera(GelImageParams(dot_depth=0.0), 2.1, np.random.default_rng(1))
    for pad, (pictures, fields) in gel_episode.items():
        topic = f"/gelsight_{pad}/image_raw" + ("/compressed" if kind == "jpeg" else "")
        stamps = [T0 - 200 * MS] + [t + 3 * MS for t in truth["stamp"]]
        for k, stamp in enumerate(stamps):
            picture = blank_camera.render(fields[0]) if blank else pictures[k]
            if kind == "jpeg":
                msg, msgtype = log.jpeg(stamp, picture), "sensor_msgs/msg/CompressedImage"
            else:
                msg, msgtype = log.image(stamp, picture, "rgb8"), "sensor_msgs/msg/Image"
            log.add(topic, msgtype, stamp, msg)
        truth[f"tactile_{pad}"] = fields[:frames]
    annotate(log.write(path, "rosbag2"), path.name)
    return truth


@pytest.mark.parametrize(("kind", "bound_px"), [("raw", 0.2), ("jpeg", 0.3)])
def test_raw_and_jpeg_gel_pictures_ingest_as_marker_fields(tmp_path: Path, gel_episode,
                                                           kind: str, bound_px: float):
    logs = tmp_path / "logs"
    logs.mkdir()
    truth = gel_log(logs / "gelsight-001", gel_episode, kind)
    gel_log(logs / "gelsight-002", gel_episode, kind, blank=True)
    suffix = "/compressed" if kind == "jpeg" else ""
    report, f = _ingest([logs], tmp_path / "store", topics={
        "tactile_left": "/gelsight_left/image_raw" + suffix,
        "tactile_right": "/gelsight_right/image_raw" + suffix})
    assert report.added == ["gelsight-001"]
    _one_failure(report, logs / "gelsight-002", "markers found in the reference frame")
    ok = f.present["tactile"]
    assert ok.all()  # the few markers out of view are filled (gel.fill_lost), not lost frames
    for i, (pad, (pictures, _)) in enumerate(gel_episode.items()):
        grey = [cv2.imdecode(cv2.imencode(".jpg", p, [cv2.IMWRITE_JPEG_QUALITY, 90])[1],
                             cv2.IMREAD_GRAYSCALE) if kind == "jpeg" else p[..., 0]
                for p in pictures[:7]]
        tracked = np.isfinite(track(grey, (7, 9), 6.0, 0.0581, 12.0, 0.9).displacement[1:, ..., 0])
        error = np.linalg.norm(f.values["tactile"][:, i] - truth[f"tactile_{pad}"], axis=-1)
        rms = float(np.sqrt(np.mean(error[tracked] ** 2))) / 0.0581
        filled = float(np.sqrt(np.mean(error[~tracked] ** 2))) if (~tracked).any() else 0.0
        assert rms < bound_px, f"{kind} {pad}: {rms:.3f} px"
        # a filled marker is an estimate from its neighbours: within a tenth of the pitch
        assert filled < 0.21, f"{kind} {pad}: filled markers {filled:.3f} mm off"


# -- a vendor F/T message at 500 Hz, a 30 Hz camera ---------------------------------------

NETFT = {
    "ati_netft/msg/FTData": "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n"
                            "uint32 rdt_sequence\n",
    "ati_netft/msg/Reading": "std_msgs/Header header\nati_netft/FTData reading\n",
}


NETFT_FIELDS = {"wrench": {"force": "reading.force", "torque": "reading.torque"}}
"""Where the wrench is in a ``Reading`` (the ``[fields]`` of a lab's ingest config)."""


def netft_log(path: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    log = LabLog()
    log.register(NETFT)
    truth = contact_streams(log, 5, np.random.default_rng(5), skip=("wrench",))
    rng = np.random.default_rng(6)
    stamps = T0 - 100 * MS + np.arange(400) * 2 * MS  # 500 Hz over the episode and beyond
    values = np.cumsum(rng.normal(0, 0.05, (len(stamps), 6)), axis=0)
    data, reading = log.T["ati_netft/msg/FTData"], log.T["ati_netft/msg/Reading"]
    for k, (stamp, w) in enumerate(zip(stamps, values, strict=True)):
        log.add("/netft/raw", "ati_netft/msg/Reading", int(stamp), reading(
            header=log.header(int(stamp), "ft_sensor"), reading=data(
                force=log.vector(w[:3]), torque=log.vector(w[3:]), rdt_sequence=k)))
    annotate(log.write(path, "rosbag2"), path.name)
    return truth, stamps, values


def test_a_vendor_ft_message_at_500_hz_is_averaged_over_the_camera_period(tmp_path: Path):
    truth, stamps, values = netft_log(tmp_path / "logs" / "netft-001")
    mapping = {"topics": {"wrench": "/netft/raw"}, "fields": NETFT_FIELDS}
    report, f = _ingest([tmp_path / "logs"], tmp_path / "store", **mapping,
                        sync={"streams": {"wrench": {"policy": "mean", "rate_hz": 500}}})
    assert report.ok and report.warnings == [], (report.failed, report.warnings)
    for i, t in enumerate(truth["stamp"]):
        window = (stamps >= t - 50 * MS) & (stamps <= t + 50 * MS)  # one camera period
        assert window.sum() == 51
        np.testing.assert_allclose(f.values["wrench"][i], values[window].mean(0), atol=1e-5)
    # the same log with the stream's rate left at the camera's: flagged in the summary
    report, _ = _ingest([tmp_path / "logs"], tmp_path / "store-2", **mapping,
                        sync={"streams": {"wrench": {"policy": "mean"}}})
    assert len(report.warnings) == 1 and "/netft/raw (wrench) runs at 500.0 Hz, configured " \
        "10 Hz" in report.warnings[0], report.warnings


def test_a_pose_averaged_by_mean_keeps_a_turn_near_half_a_revolution(tmp_path: Path):
    # q and -q are one rotation: 178 and 182 degrees about x, each stored with w >= 0, have
    # opposite signs, and their component-wise mean would be the identity, not 180 degrees
    log = LabLog()
    truth = contact_streams(log, 4, np.random.default_rng(8), skip=("ee_pose",))
    for stamp in truth["stamp"]:
        for offset, degrees in ((-20 * MS, 178.0), (20 * MS, 182.0)):
            q = Rotation.from_euler("x", degrees, degrees=True).as_quat()
            log.add("/robot/ee_pose", "geometry_msgs/msg/PoseStamped", stamp + offset,
                    log.pose(stamp + offset, q))
    annotate(log.write(tmp_path / "logs" / "turn-001", "rosbag2"), "turn-001")
    report, f = _ingest([tmp_path / "logs"], tmp_path / "store",
                        sync={"streams": {"ee_pose": {"policy": "mean", "rate_hz": 20}}})
    assert report.ok and report.warnings == [], (report.failed, report.warnings)
    assert f.present["rotation"].all()
    half_turn = Rotation.from_euler("x", 180.0, degrees=True)
    error = (Rotation.from_quat(f.values["rotation"]) * half_turn.inv()).magnitude()
    assert np.degrees(error).max() < 0.01, np.degrees(error)
    assert (f.values["rotation"][:, 0] > 0).all()  # canonical: w = 0, then x > 0


def test_a_rigs_ft_mount_is_kept_with_its_store_and_a_store_of_another_mount_refuses_it(
        tmp_path: Path):
    log = LabLog()
    contact_streams(log, 4, np.random.default_rng(5))
    annotate(log.write(tmp_path / "logs" / "ep-001", "rosbag2"), "ep-001")
    s = np.sqrt(0.5)  # a sensor turned 90 degrees about the tool's z, 12 cm behind the TCP
    mount = {"translation": [0.0, 0.01, -0.12], "rotation": [0.0, 0.0, s, s]}
    report, _ = _ingest([tmp_path / "logs"], tmp_path / "store", ft_mount=mount)
    assert report.ok, report.failed
    kept = open_store(tmp_path / "store").ft_mount
    assert kept.translation == (0.0, 0.01, -0.12) and kept.rotation == pytest.approx((0, 0, s, s))
    report, _ = _ingest([tmp_path / "logs"], tmp_path / "default")
    assert open_store(tmp_path / "default").ft_mount == FT_MOUNT  # the contract's, by default
    with pytest.raises(ConfigError, match=r"another 'ft_mount' config"):
        _ingest([tmp_path / "logs"], tmp_path / "store")  # the default mount: another rig


def test_a_30_hz_camera_takes_slower_streams_by_hold_and_linear(tmp_path: Path):
    log = LabLog()
    rng = np.random.default_rng(7)
    clouds = [T0 + round(k * 1e9 / 30) for k in range(30)]
    for stamp in clouds:
        xyz = rng.uniform([-0.1, -0.1, 0.3], [0.1, 0.1, 0.6], (600, 3)).astype(np.float32)
        log.add("/camera/depth/points", "sensor_msgs/msg/PointCloud2", stamp,
                log.cloud(stamp, xyz))
    slow = T0 - 95 * MS + np.arange(12) * PERIOD  # 10 Hz, 5 ms before the first cloud
    wrenches = rng.normal(size=(12, 6))
    fields = rng.normal(0, 0.2, (12, 2, 7, 9, 2)).astype(np.float32)
    for k, stamp in enumerate(map(int, slow)):
        half = _angle(stamp) / 2
        log.add("/robot/ee_pose", "geometry_msgs/msg/PoseStamped", stamp,
                log.pose(stamp, (0, 0, np.sin(half), np.cos(half))))
        log.add("/ft/wrench", "geometry_msgs/msg/WrenchStamped", stamp,
                log.wrench(stamp, wrenches[k]))
        for i, side in enumerate(("left", "right")):
            log.add(f"/tactile/{side}/markers", "sensor_msgs/msg/Image", stamp,
                    log.image(stamp, fields[k, i], "32FC2"))
    path = log.write(tmp_path / "logs" / "cam30-001", "rosbag2")
    annotate(path, path.name)
    slow_stream = {"tolerance_ms": 100, "rate_hz": 10}
    report, f = _ingest([path], tmp_path / "store", sync={"rate_hz": 30, "streams": {
        "ee_pose": {"policy": "linear", **slow_stream},
        "wrench": {"policy": "hold", **slow_stream},
        "tactile_left": {"policy": "hold", **slow_stream},
        "tactile_right": {"policy": "hold", **slow_stream}}})
    assert report.ok and report.warnings == [], (report.failed, report.warnings)
    assert len(f) == 30 and all(f.present[c].all() for c in ("rotation", "wrench", "tactile"))
    held = np.searchsorted(slow, clouds, side="right") - 1  # the last sample at or before
    np.testing.assert_allclose(f.values["wrench"], wrenches[held], atol=1e-6)
    np.testing.assert_allclose(f.values["tactile"], fields[held], atol=1e-6)
    half = np.array([_angle(t) for t in clouds]) / 2  # slerp about z: the angle, linearly
    np.testing.assert_allclose(f.values["rotation"], np.stack(
        [np.zeros(30), np.zeros(30), np.sin(half), np.cos(half)], 1), atol=1e-6)


# -- ROS 1 bags and session logs -----------------------------------------------------------

def test_a_ros1_bag_ingests_and_files_no_format_takes_are_listed(tmp_path: Path):
    logs = tmp_path / "logs"
    logs.mkdir()
    log = LabLog(ros1=True)
    truth = contact_streams(log, 5, np.random.default_rng(8))
    annotate(log.write(logs / "franka-007.bag", "bag"), "franka-007")
    (logs / "notes.txt").write_text("operator: A.\n")
    report, f = _ingest([logs], tmp_path / "store")
    assert report.ok and report.added == ["franka-007"], report.failed
    assert report.skipped == [str((logs / "notes.txt").resolve())]
    assert ("skipped (not a log)", "1") in report.summary_rows()
    assert f.time_ns.tolist() == truth["stamp"]
    np.testing.assert_allclose(f.values["rotation"], truth["ee_pose"], atol=1e-6)
    np.testing.assert_allclose(f.values["wrench"], truth["wrench"], atol=1e-6)
    np.testing.assert_allclose(f.values["tactile"][:, 0], truth["tactile_left"], atol=1e-6)


def test_a_session_log_is_cut_into_episodes_by_its_manifest(tmp_path: Path):
    logs = tmp_path / "logs"
    logs.mkdir()
    log = LabLog()
    rng = np.random.default_rng(9)
    starts = [T0 + k * 10_000_000_000 for k in range(3)]  # an episode every 10 s
    truths = [contact_streams(log, 6, rng, start=s) for s in starts]
    session = log.write(logs / "session-0412.mcap", "mcap")
    rows = ["episode_id,start_ns,end_ns,annotation"]
    for k, s in enumerate(starts):
        rows.append(f"grasp-{k},{s - 50 * MS},{s + 600 * MS},grasp-{k}.contacts.json")
        annotate(logs / f"grasp-{k}.mcap", f"grasp-{k}")  # sidecar names only
    rows.append(f"grasp-late,{T0 + 99 * 10**9},{T0 + 100 * 10**9},grasp-late.contacts.json")
    annotate(logs / "grasp-late.mcap", "grasp-late")
    (logs / "session-0412.episodes.csv").write_text("\n".join(rows) + "\n")
    report, _ = _ingest([logs], tmp_path / "store")
    assert report.added == ["grasp-0", "grasp-1", "grasp-2"]
    # one failure: the sidecar of the episode whose cut failed is no orphan
    _one_failure(report, session, "the range lies outside the log's messages")
    assert "manifest episode 'grasp-late'" in report.failed[0].message
    store = open_store(tmp_path / "store")
    for k, truth in enumerate(truths):
        f = store.frames(episodes=[f"grasp-{k}"])
        assert f.time_ns.tolist() == truth["stamp"]
        np.testing.assert_allclose(f.values["wrench"], truth["wrench"], atol=1e-6)
        np.testing.assert_allclose(f.values["tactile"][:, 1], truth["tactile_right"],
                                   atol=1e-6)
    sources = {s["episode_id"]: s for s in store.meta["sources"]}
    assert sources["grasp-1"]["file"] == str(session.resolve())
    assert sources["grasp-1"]["start_ns"] == str(starts[1] - 50 * MS)
    # the same session again: nothing to do, every cut is recognised
    again, _ = _ingest([logs], tmp_path / "store")
    assert sorted(again.unchanged) == ["grasp-0", "grasp-1", "grasp-2"] and not again.changed


# -- the documented rigs ---------------------------------------------------------------------

def _rig_log(path: Path, cfg) -> None:
    """One second of a log shaped like ``cfg``'s rig: every stream at the rate the config
    names, on its topics, in its message types."""
    log = LabLog()
    log.register(NETFT)
    rng = np.random.default_rng(10)

    def rate(role: str) -> float:
        return cfg.sync.policy(role)[3]

    def ticks(hz: float, lead: float = 0.0) -> list[int]:
        """Stamps at ``hz`` over the second, starting ``lead`` s early and ending as late."""
        return [T0 + round((k / hz - lead) * 1e9) for k in range(int(hz * (1 + 2 * lead)) + 1)]

    for stamp in ticks(cfg.sync.rate_hz):
        if cfg.topics["points"].endswith("image_rect_raw"):
            v, u = np.mgrid[0:48, 0:64]
            depth = np.rint((0.45 + 0.001 * u + 0.001 * v) * 1000).astype("<u2")
            log.add(cfg.topics["points"], "sensor_msgs/msg/Image", stamp,
                    log.image(stamp, depth, "16UC1", "camera_optical"))
            log.add(cfg.depth.camera_info, "sensor_msgs/msg/CameraInfo", stamp,
                    log.camera_info(stamp, K, 64, 48))
        else:
            xyz = rng.uniform([-0.1, -0.1, 0.3], [0.1, 0.1, 0.6], (600, 3)).astype(np.float32)
            log.add(cfg.topics["points"], "sensor_msgs/msg/PointCloud2", stamp,
                    log.cloud(stamp, xyz))
    if "ee_pose" in cfg.transforms:
        edge = cfg.transforms["ee_pose"]
        for stamp in ticks(125.0, lead=0.1):
            half = _angle(stamp) / 2
            log.add("/tf", TF, stamp, log.tf(stamp, [(edge.parent, "flange", (0, 0, 0.5),
                                                      (0, 0, np.sin(half), np.cos(half)))]))
        log.add("/tf_static", TF, T0 - 200 * MS, log.tf(T0 - 200 * MS, [
            ("flange", edge.child, (0, 0, 0.1), (0, 0, 0, 1))]))
    else:
        for stamp in ticks(rate("ee_pose"), lead=0.1):
            half = _angle(stamp) / 2
            log.add(cfg.topics["ee_pose"], "geometry_msgs/msg/PoseStamped", stamp,
                    log.pose(stamp, (0, 0, np.sin(half), np.cos(half))))
    for k, stamp in enumerate(ticks(rate("wrench"), lead=0.1)):
        w = rng.normal(size=6)
        if "wrench" in cfg.fields:
            msg = log.T["ati_netft/msg/Reading"](
                header=log.header(stamp, "ft_sensor"), reading=log.T["ati_netft/msg/FTData"](
                    force=log.vector(w[:3]), torque=log.vector(w[3:]), rdt_sequence=k))
            log.add(cfg.topics["wrench"], "ati_netft/msg/Reading", stamp, msg)
        else:
            log.add(cfg.topics["wrench"], "geometry_msgs/msg/WrenchStamped", stamp,
                    log.wrench(stamp, w))
    camera = GelCamera(GelImageParams(), 2.1, np.random.default_rng(11))
    for side in ("left", "right"):
        topic = cfg.topics[f"tactile_{side}"]
        stamps = ticks(rate(f"tactile_{side}"), lead=0.1)
        for k, stamp in enumerate(stamps):
            field = np.zeros((7, 9, 2))
            field[..., 0] = 0.3 * np.sin(k / 4) * (k > 2)  # unloaded for the first frames
            picture = camera.render(field)
            if topic.endswith("compressed"):
                log.add(topic, "sensor_msgs/msg/CompressedImage", stamp, log.jpeg(stamp, picture))
            else:
                log.add(topic, "sensor_msgs/msg/Image", stamp, log.image(stamp, picture, "rgb8"))
    annotate(log.write(path, "rosbag2"), path.name)


@pytest.mark.parametrize("config", ["ur5e-gelsight", "franka-netft"])
def test_the_documented_rig_configs_ingest_logs_shaped_like_their_rigs(tmp_path: Path,
                                                                        config: str):
    cfg = load_ingest_config(Path(__file__).parents[1] / "configs" / "ingest" / f"{config}.toml")
    _rig_log(tmp_path / "logs" / f"{config}-001", cfg)
    report = ingest([tmp_path / "logs"], tmp_path / "store", cfg, workers=1)
    assert report.ok and report.warnings == [], (report.failed, report.warnings)
    f = open_store(tmp_path / "store").frames()
    assert len(f) >= cfg.sync.rate_hz - 1
    for column in ("rotation", "wrench", "tactile"):
        assert f.present[column].mean() > 0.9, column
    half = np.array([_angle(t) for t in f.time_ns]) / 2
    np.testing.assert_allclose(np.abs(f.values["rotation"][:, 2]), np.sin(half), atol=1e-4)


def test_the_docs_show_the_rig_configs_as_they_are():
    root = Path(__file__).parents[1]
    page = (root / "docs" / "ingest.md").read_text()
    for config in ("ur5e-gelsight", "franka-netft"):
        text = (root / "configs" / "ingest" / f"{config}.toml").read_text()
        assert f"```toml\n{text}```" in page, f"docs/ingest.md lacks {config}.toml as it is"
