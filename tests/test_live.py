"""`unic live`: a recorded episode replayed and a growing MCAP file followed, predictions
published as MCAP that mcap_ros2 and Rerun decode, the maps those of the stored frames."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rerun.chunk import McapReader, RrdReader

from bench.fuzz_ingest import rewrite
from ingest import load_ingest_config
from ingest.decoders import stamp_ns
from ingest.episode import process_recording
from record.writer import McapFile, pointcloud2, wrench_stamped
from store import open_store
from store.errors import ConfigError, DataError
from store.modalities import modality
from store.preprocess import crop, frame_rng, sample
from tests.test_ingest_rigs import NETFT_FIELDS, depth_log, gel_log, netft_log, tf_log
from tests.test_record_cli import unic
from unic_platform.live import (
    TOPICS,
    Event,
    FollowSource,
    Frame,
    LiveConfig,
    McapSink,
    ReplaySource,
    RerunSink,
    Ros2Source,
    Synchroniser,
    run_live,
)


def _recording(tiny_recording: Path) -> Path:
    return sorted(tiny_recording.glob("*.mcap"))[0]


def _decoded(path: Path) -> dict[str, list]:
    """Topic -> decoded messages of an MCAP file, in log order (mcap_ros2)."""
    out: dict[str, list] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(msg)
    return out


def _synchronised(sync: Synchroniser, events: Iterable[Event]) -> list[Frame]:
    """Every frame ``sync`` makes of ``events`` pushed in order, the waiting ones at the end."""
    return [f for e in events for f in sync.push(e, 0.0)] + sync.flush()


def _stored(tiny_store: Path, path: Path):
    episode = ReplaySource(path, load_ingest_config(), 0).episode_id
    return open_store(tiny_store).frames(episodes=[episode])


def test_live_replays_a_recording_as_its_stored_frames(run, est, tiny_recording, tiny_store,
                                                       tmp_path):
    recording = _recording(tiny_recording)
    out = tmp_path / "predictions.mcap"
    done = unic("live", str(run), str(recording), "--speed", "0", "--out", str(out),
                "--threads", "2", timeout=300)  # the same numbers as one thread's `est`
    assert done.returncode == 0, done.stderr[-3000:]
    stored = _stored(tiny_store, recording)
    assert f"{len(stored)} frames, {len(stored)} served, 0 dropped" in done.stdout
    for stage in ("sync", "crop", "fps", "forward", "total"):
        assert stage in done.stdout
    assert "p50" in done.stdout and "p99" in done.stdout
    topics = _decoded(out)
    assert set(topics) == set(TOPICS.values())
    for messages in topics.values():  # one message per input frame, with its stamp
        assert [stamp_ns(m) for m in messages] == stored.time_ns.tolist()
    for i, msg in enumerate(topics[TOPICS["affordance"]]):
        assert [f.name for f in msg.fields] == ["x", "y", "z", "affordance"]
        table = np.frombuffer(msg.data, "<f4").reshape(-1, 4)  # (M, 4)
        np.testing.assert_array_equal(table[:, :3], stored.values["points"][i])
        given = {k: stored.values[k][i] if stored.present[k][i] else None
                 for k in ("rotation", "wrench", "tactile")}
        expected = est.predict(points=stored.values["points"][i], sampled=True, **given)
        np.testing.assert_allclose(table[:, 3], expected.affordance[0], atol=1e-5, rtol=0)
        point = topics[TOPICS["point"]][i].point
        np.testing.assert_allclose([point.x, point.y, point.z], expected.contact_point[0],
                                   atol=1e-6)
    stamps: dict[str, set[int]] = {}
    clouds: dict[str, int] = {}
    for chunk in McapReader(out).stream():  # Rerun's MCAP importer reads it too
        batch = chunk.to_record_batch()
        if "message_publish_time" in batch.schema.names:
            stamps.setdefault(chunk.entity_path, set()).update(
                batch.column("message_publish_time").cast(pa.int64()).to_pylist())
        if "Points3D:positions" in batch.schema.names:  # decoded as a point cloud
            clouds[chunk.entity_path] = clouds.get(chunk.entity_path, 0) + chunk.num_rows
    assert set(stamps) == set(TOPICS.values())
    assert all(sorted(found) == stored.time_ns.tolist() for found in stamps.values())
    assert clouds[TOPICS["affordance"]] == clouds[TOPICS["patch"]] == len(stored)


def _grow(source: Path, target: Path, rate_hz: float, finished: list[float],
          rename: Callable[[str], str] | None = None) -> None:
    """Copy ``source`` into ``target`` message by message, unchunked and flushed, as a recorder
    writes; clouds at ``rate_hz``; schema names through ``rename``. Appends the time it
    finished to ``finished``."""
    def pace(topic: str) -> None:
        if topic == "/camera/depth/points":
            time.sleep(1 / rate_hz)

    rewrite(source, target, writer={"use_chunking": False}, pace=pace,
            retype=(lambda topic, name: rename(name)) if rename else None)
    finished.append(time.perf_counter())


def test_live_follows_a_growing_mcap_file(est, tiny_recording, tiny_store, tmp_path):
    recording = _recording(tiny_recording)
    target, out = tmp_path / "growing.mcap", tmp_path / "predictions.mcap"
    cfg = load_ingest_config()
    finished: list[float] = []
    served_at: list[float] = []
    est.warm_up(est.missing_sets())  # as run_live does, before the file grows
    # 3 clouds/s: the writing lasts seconds, so a loaded machine still serves the first
    # frame before the last is written
    writer = threading.Thread(target=_grow, args=(recording, target, 3.0, finished))
    writer.start()
    source = FollowSource(target, cfg, idle_s=10.0)
    sinks = [McapSink(out, {"source": str(target)}), RerunSink(save=tmp_path / "live.rrd")]
    report = run_live(est, source, sinks, cfg, LiveConfig(),
                      on_frame=lambda r: served_at.append(time.perf_counter()))
    writer.join()
    stored = _stored(tiny_store, recording)
    assert source.episode_id == stored.episode_id[0]  # from the file's metadata record
    assert served_at[0] < finished[0]  # predictions came while the file was being written
    assert report.frames == len(stored) and report.rejected == 0
    assert report.served + report.dropped == report.frames
    assert sorted(p.name for p in tmp_path.iterdir()) == ["growing.mcap", "live.rrd",
                                                         "predictions.mcap"]  # no temporary
    stamps = [stamp_ns(m) for m in _decoded(out)[TOPICS["patch"]]]
    assert len(stamps) == report.served and set(stamps) <= set(stored.time_ns.tolist())
    rows: dict[str, int] = {}
    for chunk in RrdReader(tmp_path / "live.rrd").stream():  # the live Rerun stream, saved
        batch = chunk.to_record_batch()
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if chunk.entity_path == "/frame/cloud":
            assert len(batch.column("affordance")[0]) == est.preprocess.sampling.points
        if "ViewCoordinates:xyz" in batch.schema.names:  # the cloud's optical frame: RDF
            assert batch.column("ViewCoordinates:xyz").to_pylist()[0][0] == [3, 2, 5]
    assert "/frame" in rows and rows["/frame/cloud"] == rows["/latency/total"] == report.served


def test_following_a_file_reads_it_as_a_replay_does(tmp_path):
    # A lab's log as some exporters write it: a vendor F/T message read through [fields], and
    # schema names in the ROS 1 style (pkg/Type). Followed, it must give the replay's events
    # and the same synchronised frames.
    netft_log(tmp_path / "netft-001")
    target = tmp_path / "growing.mcap"
    _grow(sorted((tmp_path / "netft-001").glob("*.mcap"))[0], target, 1e4, [],
          rename=lambda name: name.replace("/msg/", "/"))
    cfg = load_ingest_config(overrides={"topics": {"wrench": "/netft/raw"},
                                        "fields": NETFT_FIELDS})
    followed = list(FollowSource(target, cfg, idle_s=1.0))
    replayed = ReplaySource(target, cfg, 0).events
    assert [(e.role, e.msgtype, e.log_ns) for e in followed] == \
        [(e.role, e.msgtype, e.log_ns) for e in replayed]
    assert {e.msgtype for e in followed if e.role == "wrench"} == {"ati_netft/msg/Reading"}

    def frames(events: list) -> list[np.ndarray]:
        sync = Synchroniser(cfg, ("points", "wrench"), 0)
        return [f.values["wrench"] for f in _synchronised(sync, events)]

    ours, theirs = frames(followed), frames(replayed)
    assert len(ours) == 5 and all(w is not None for w in ours)
    np.testing.assert_array_equal(np.stack(ours), np.stack(theirs))


def test_frames_faster_than_the_model_are_dropped_and_counted(est, tiny_recording, tmp_path):
    cfg = load_ingest_config()
    fast = ReplaySource(_recording(tiny_recording), cfg, speed=200.0)  # clouds at 2 kHz
    busy = []

    def slow_model(report) -> None:  # a model that takes 20 ms per frame
        busy.append(report.served)
        time.sleep(0.02)

    report = run_live(est, fast, [], cfg, LiveConfig(queue=1), on_frame=slow_model)
    assert report.dropped > 0 and report.served + report.dropped == report.frames
    assert len(report.latency["total"]) == report.served
    assert f"{report.dropped} dropped" in report.summary()



def test_a_fault_before_serving_leaves_no_file_beside_the_output(est, tiny_recording,
                                                                 tmp_path, monkeypatch):
    cfg = load_ingest_config()
    out = tmp_path / "predictions.mcap"
    source = ReplaySource(_recording(tiny_recording), cfg, speed=0.0)

    def interrupted(missing_sets) -> None:  # Ctrl-C during the warm-up
        raise KeyboardInterrupt

    monkeypatch.setattr(est, "warm_up", interrupted)
    sinks = [McapSink(out, {}), RerunSink(save=tmp_path / "live.rrd")]
    with pytest.raises(KeyboardInterrupt):
        run_live(est, source, sinks, cfg, LiveConfig())
    assert list(tmp_path.iterdir()) == []  # neither output nor a temporary file of either


def test_live_synchronises_with_each_streams_ingest_policy(tiny_recording, tmp_path):
    config = tmp_path / "policies.toml"
    # linear needs a sample on each side within the tolerance: at least one period (10 Hz)
    config.write_text('[sync.streams.ee_pose]\npolicy = "linear"\ntolerance_ms = 120.0\n'
                      '[sync.streams.wrench]\npolicy = "hold"\ntolerance_ms = 120.0\n')
    cfg = load_ingest_config(config)
    recording = _recording(tiny_recording)
    sync = Synchroniser(cfg, ("points", "rotation", "wrench"), max_wait_ns=10**12)
    frames = _synchronised(sync, ReplaySource(recording, cfg, 0))
    stored = process_recording(str(recording), "mcap", cfg).frames
    by_stamp = {f.stamp_ns: f for f in frames}
    assert set(stored.time_ns.tolist()) <= set(by_stamp)
    for name in ("rotation", "wrench"):
        assert stored.present[name].mean() > 0.5, name  # most frames have a value to compare
        for i, stamp in enumerate(stored.time_ns.tolist()):
            live = by_stamp[stamp].values[name]
            assert (live is not None) == stored.present[name][i], (name, i)
            if live is not None:  # the same interpolated / held value as ingest's
                np.testing.assert_allclose(live, stored.streams[name][i], atol=1e-6)
    nearest = process_recording(str(recording), "mcap", load_ingest_config()).frames
    for name in ("rotation", "wrench"):  # the policies matter on this recording
        assert not np.allclose(nearest.streams[name], stored.streams[name]), name


def _ticks(path: Path, lost: int, early: int) -> None:
    """An MCAP of clouds (10 Hz, stamps k * 100 ms, arriving 30 ms later) and wrenches (10 Hz,
    10 ms after each cloud, arriving 2 ms later): the wrench of tick ``lost`` never comes, and
    the cloud of tick ``early`` arrives 5 ms after its stamp."""
    ms = 1_000_000
    xyz = np.random.default_rng(0).uniform((-0.05, -0.05, 0.45), (0.05, 0.05, 0.55), (64, 3))
    messages = []
    for k in range(10):
        cloud = (k * 100 + (5 if k == early else 30)) * ms
        messages.append((cloud, modality("points").roles[0],
                         pointcloud2(k * 100 * ms, "camera", xyz)))
        if k != lost:
            wrench = wrench_stamped((k * 100 + 10) * ms, "ft", np.full(3, k), np.zeros(3))
            messages.append(((k * 100 + 12) * ms, modality("wrench").roles[0], wrench))
    with McapFile(path) as out:
        for log, role, msg in sorted(messages, key=lambda m: m[0]):
            out.write_message(role.topic, role.msgtype, msg, log)


def test_a_lost_sample_is_not_waited_for(tmp_path):
    recording = tmp_path / "ticks.mcap"
    _ticks(recording, lost=5, early=3)
    cfg, ms = load_ingest_config(overrides={"modalities": ["points", "wrench"]}), 1_000_000
    sync = Synchroniser(cfg, ("points", "wrench"), max_wait_ns=200 * ms)
    released: dict[int, int] = {}  # cloud stamp -> log time of the message that released it
    frames = []
    for event in ReplaySource(recording, cfg, 0):
        if event.log_ns == 305 * ms:  # cloud 3, before its wrench (due at 310 ms, overdue
            # from 322 ms): it waits, and the source's timer wakes when the wrench is overdue
            assert sync.push(event, 0.0) == []
            assert sync.due_in(event.log_ns) == pytest.approx(0.017)
            continue
        done = sync.push(event, 0.0)
        released.update((f.stamp_ns, event.log_ns) for f in done)
        frames += done
    # cloud 5's wrench (due at 510 ms, overdue from 522 ms) is taken as lost when the cloud
    # arrives at 530 ms: no wait for the next wrench (612 ms) or for the cap (730 ms)
    assert released[500 * ms] == 530 * ms
    assert released[300 * ms] == 312 * ms  # released by its wrench
    stored = process_recording(str(recording), "mcap", cfg).frames
    assert [f.stamp_ns for f in frames] == stored.time_ns.tolist()
    for i, frame in enumerate(frames):  # ingest's values, the lost one missing as in ingest
        assert (frame.values["wrench"] is not None) == stored.present["wrench"][i]
        if frame.values["wrench"] is not None:
            np.testing.assert_array_equal(frame.values["wrench"], stored.streams["wrench"][i])
    assert not stored.present["wrench"][5] and stored.present["wrench"].sum() == 9


def test_live_reads_a_pose_from_tf_as_ingest_does(tmp_path):
    cfg = load_ingest_config(overrides={"transforms": {"ee_pose": {"parent": "base_link",
                                                                   "child": "tool0"}}})
    names = ("points", "rotation", "wrench")
    replayed = tmp_path / "ur5e-001"
    tf_log(replayed, "tool0", np.random.default_rng(1))
    followed = tmp_path / "ur5e-001.mcap"  # the same log as one MCAP file, followed
    tf_log(followed, "tool0", np.random.default_rng(1), kind="mcap")
    stored = process_recording(str(replayed), "rosbag2", cfg).frames
    assert stored.present["rotation"].all()
    for source in (ReplaySource(replayed, cfg, 0), FollowSource(followed, cfg, idle_s=1.0)):
        sync = Synchroniser(cfg, names, max_wait_ns=10**12)
        frames = [f for e in source for f in sync.push(e, 0.0)]
        assert len(frames) >= len(stored) - 1  # decided by the TF samples, not at the end
        frames += sync.flush()
        assert [f.stamp_ns for f in frames] == stored.time_ns.tolist()
        for i, frame in enumerate(frames):  # slerped along the chain as ingest does
            np.testing.assert_allclose(frame.values["rotation"], stored.streams["rotation"][i],
                                       atol=1e-6)
            np.testing.assert_allclose(frame.values["wrench"], stored.streams["wrench"][i])
    tree = Synchroniser(cfg, names, max_wait_ns=1).tree  # a stream that never ends is pruned
    for e in ReplaySource(replayed, cfg, 0):
        if e.role in ("tf", "tf_static"):
            tree.add(e.msg, static=e.role == "tf_static")
    tree.drop_before(stored.time_ns[-1])
    first, last = stored.time_ns[[0, -1]]
    _, _, ok = tree.lookup("base_link", "tool0", np.array([first, last]), 10**9)
    assert ok.tolist() == [False, True]  # the samples around the last frame stay


@pytest.mark.parametrize("kind", ["raw", "jpeg"])
def test_live_tracks_raw_gel_pictures_as_ingest_does(tmp_path, gel_episode, kind):
    log = tmp_path / "gelsight-001"
    gel_log(log, gel_episode, kind)
    suffix = "/compressed" if kind == "jpeg" else ""
    cfg = load_ingest_config(overrides={"topics": {
        "tactile_left": "/gelsight_left/image_raw" + suffix,
        "tactile_right": "/gelsight_right/image_raw" + suffix}})
    stored = process_recording(str(log), "rosbag2", cfg).frames
    sides = ("tactile_left", "tactile_right")
    assert all(stored.present[side].all() for side in sides)
    sync = Synchroniser(cfg, ("points", "tactile"), max_wait_ns=10**12)
    frames = _synchronised(sync, ReplaySource(log, cfg, 0))
    assert [f.stamp_ns for f in frames] == stored.time_ns.tolist()
    for i, frame in enumerate(frames):  # the same tracking, the first picture the reference
        assert np.abs(frame.values["tactile"]).max() > 0.05  # loaded: not the reference's 0
        for j, side in enumerate(sides):
            np.testing.assert_array_equal(frame.values["tactile"][j], stored.streams[side][i])
    blank = tmp_path / "gelsight-002"  # no markers on the gel: refused in one line, as ingest
    gel_log(blank, gel_episode, kind, blank=True)
    sync = Synchroniser(cfg, ("points", "tactile"), max_wait_ns=10**12)
    refused = r"tactile_left: gel image: \d of 63 markers found in the reference"
    with pytest.raises(DataError, match=refused):
        for event in ReplaySource(blank, cfg, 0):
            sync.push(event, 0.0)


def test_live_deprojects_depth_images_as_ingest_does(tmp_path):
    log = tmp_path / "d435-001.mcap"
    depth_log(log, "16UC1", camera_info=True)
    cfg = load_ingest_config(overrides={"topics": {"points": "/camera/depth/image_rect_raw"}})
    stored = process_recording(str(log), "mcap", cfg).frames
    source = ReplaySource(log, cfg, 0)
    sync = Synchroniser(cfg, ("points", "wrench"), max_wait_ns=10**12)
    frames = _synchronised(sync, source)
    # the first image comes before the first CameraInfo: online it cannot be deprojected yet
    assert sync.unready == 1
    assert [f.stamp_ns for f in frames] == stored.time_ns[1:].tolist()
    for frame, points in zip(frames, stored.points[1:], strict=True):  # ingest's sampled cloud
        cropped = crop(tuple(frame.cloud.T), cfg.crop)
        rng = frame_rng(cfg.sampling.seed, source.episode_id, frame.stamp_ns)
        np.testing.assert_array_equal(sample(cropped, cfg.sampling, rng)[0], points)


def test_ros_refuses_roles_read_through_fields():
    # a lab's own message type, read through [fields]: a subscription cannot name it
    cfg = load_ingest_config(overrides={"topics": {"wrench": "/netft/raw"},
                                        "fields": NETFT_FIELDS})
    with pytest.raises(ConfigError, match=r"wrench: read through \[fields\]"):
        Ros2Source(cfg)
