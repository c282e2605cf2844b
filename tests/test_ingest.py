"""Round trip: the tiny recording through ingest equals an independent decode of the MCAP files
after the documented crop and sampling; splits, idempotency, incremental ingest."""

from __future__ import annotations

import shutil
import zlib
from pathlib import Path

import fpsample
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ingest import ingest, load_ingest_config
from record.annotation import read_annotation, sidecar_path, write_annotation
from store import open_store
from store.errors import ConfigError
from store.modalities import roles

from .conftest import STORE_SEED

CROP_LO, CROP_HI = np.array([-0.22, -0.18, 0.15]), np.array([0.22, 0.18, 0.85])
TOLERANCE_NS = 50_000_000


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _decode_independently(path: Path) -> dict[str, list[tuple[int, np.ndarray]]]:
    """Per role, (header stamp, value) in stamp order: the contract's layout read by hand
    (x, y, z float32 little endian, 12-byte points; 32FC2 7 x 9 images)."""
    role = {r.topic: r.name for r in roles()}
    out: dict[str, list] = {r.name: [] for r in roles()}
    with path.open("rb") as fh:
        for _, ch, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            r = role[ch.topic]
            if r == "points":
                value = np.frombuffer(msg.data, "<f4").reshape(-1, 3)
            elif r in ("ee_pose", "tcp_in_camera"):
                o, pos = msg.pose.orientation, msg.pose.position
                value = np.array([o.x, o.y, o.z, o.w])
                if r == "tcp_in_camera":
                    value = np.concatenate([[pos.x, pos.y, pos.z], value])
            elif r == "wrench":
                f, t = msg.wrench.force, msg.wrench.torque
                value = np.array([f.x, f.y, f.z, t.x, t.y, t.z])
            else:
                value = np.frombuffer(msg.data, "<f4").reshape(msg.height, msg.width, 2)
            out[r].append((_stamp(msg), value))
    return {r: sorted(v, key=lambda x: x[0]) for r, v in out.items()}


def _expected_points(xyz: np.ndarray, episode_id: str, stamp: int) -> np.ndarray:
    """docs/ingest.md: drop NaN and (0, 0, 0), crop, FPS from a seeded start."""
    xyz = xyz[np.isfinite(xyz).all(1) & (xyz != 0).any(1)]
    inside = xyz[((xyz >= CROP_LO.astype(np.float32)) & (xyz <= CROP_HI.astype(np.float32)))
                 .all(1)]
    rng = np.random.default_rng([0, zlib.crc32(episode_id.encode()), stamp])
    if len(inside) < 1024:
        return inside[np.concatenate([np.arange(len(inside)),
                                      rng.integers(0, len(inside), 1024 - len(inside))])]
    start = int(rng.integers(0, len(inside)))
    return inside[fpsample.bucket_fps_kdline_sampling(inside, 1024, 5, start_idx=start)
                  .astype(np.int64)]


def _nearest(samples: list[tuple[int, np.ndarray]], stamp: int) -> np.ndarray | None:
    best = min(samples, key=lambda s: (abs(s[0] - stamp), s[0]), default=None)
    return best[1] if best is not None and abs(best[0] - stamp) <= TOLERANCE_NS else None


def test_every_frame_equals_an_independent_decode(tiny_recording: Path, tiny_store: Path):
    store = open_store(tiny_store)
    frames = store.frames()
    files = sorted(tiny_recording.glob("*.mcap"))
    assert len(store.episodes) == len(files) == 15
    checked = 0
    for path in files:
        eid = path.stem
        raw = _decode_independently(path)
        ann = read_annotation(sidecar_path(path))
        rows = np.flatnonzero(frames.episode_id == eid)
        assert len(rows) == len(raw["points"])  # no cloud lost: every one is a frame
        assert store.episodes.filter(store.episodes["episode_id"] == eid)["frames"][0] == len(rows)
        for i, (stamp, xyz) in zip(rows, raw["points"], strict=True):
            assert frames.time_ns[i] == stamp
            np.testing.assert_array_equal(frames.values["points"][i],
                                          _expected_points(xyz, eid, stamp))
            q = _nearest(raw["ee_pose"], stamp)
            assert frames.present["rotation"][i] == (q is not None)
            if q is not None:
                q = q / np.linalg.norm(q) * np.sign(q[3])
                np.testing.assert_allclose(frames.values["rotation"][i], q, atol=1e-6)
            w = _nearest(raw["wrench"], stamp)
            assert frames.present["wrench"][i] == (w is not None)
            np.testing.assert_allclose(frames.values["wrench"][i], w if w is not None else 0,
                                       atol=1e-5)
            left, right = _nearest(raw["tactile_left"], stamp), _nearest(raw["tactile_right"],
                                                                         stamp)
            assert frames.present["tactile"][i] == (left is not None and right is not None)
            if frames.present["tactile"][i]:
                np.testing.assert_array_equal(frames.values["tactile"][i], np.stack([left, right]))
            tcp = _nearest(raw["tcp_in_camera"], stamp)
            assert frames.present["tcp_pose"][i] == (tcp is not None)
            if tcp is not None:
                tcp[3:] = tcp[3:] / np.linalg.norm(tcp[3:]) * np.sign(tcp[6])
                np.testing.assert_allclose(frames.values["tcp_pose"][i], tcp, atol=1e-6)
            truth = ann.points_at(stamp)
            got = frames.contact_values[frames.contact_offsets[i]:frames.contact_offsets[i + 1]]
            np.testing.assert_allclose(got, truth, atol=1e-6)
            checked += 1
    assert checked == len(frames) == int(store.episodes["frames"].sum())


def test_labels_and_subsets_come_from_the_sidecars(tiny_recording: Path, tiny_store: Path):
    ep = open_store(tiny_store).episodes
    for row in ep.iter_rows(named=True):
        ann = read_annotation(tiny_recording / f"{row['episode_id']}.contacts.json")
        assert (row["object"], row["object_set"], row["contact_kind"],
                row["contact_surface"]) == (ann.object, ann.object_set, ann.contact_kind,
                                            ann.contact_surface)
        assert row["annotation_mode"] == ann.mode
        assert row["all_contact"] == (ann.contact_kind != "none")
        assert row["no_contact"] == (ann.contact_kind == "none")
        assert row["single_contact"] == (ann.contact_surface == "table"
                                         and ann.contact_kind in ("point", "line", "patch"))
    assert ep["camera"].to_list().count("moving") == ep["annotation_mode"].to_list().count(
        "per_frame") > 0


def test_splits_are_disjoint_by_rule_and_reproducible(tiny_recording: Path, tiny_store: Path,
                                                      tmp_path: Path):
    ep = open_store(tiny_store).episodes
    seen, unseen = ep.filter(ep["object_set"] == "seen"), ep.filter(ep["object_set"] == "unseen")
    assert set(unseen["split"]) == {"val"}
    assert (seen["split"] == "train").sum() == 8 and (seen["split"] == "val").sum() == 2
    assert ep["split_seed"].unique().to_list() == [STORE_SEED]
    again = ingest([tiny_recording], tmp_path / "again", load_ingest_config(), seed=STORE_SEED,
                   workers=1)
    assert dict(open_store(again.store).episodes.select("episode_id", "split").iter_rows()) == \
        dict(ep.select("episode_id", "split").iter_rows())
    other = ingest([tiny_recording], tmp_path / "other", load_ingest_config(), seed=STORE_SEED + 1,
                   workers=1)
    assert dict(open_store(other.store).episodes.select("episode_id", "split").iter_rows()) != \
        dict(ep.select("episode_id", "split").iter_rows())


def test_parallel_ingest_writes_the_same_store(tiny_recording: Path, tiny_store: Path,
                                               tmp_path: Path):
    files = sorted(tiny_recording.glob("seen-0000[0-3].*"))
    report = ingest(files, tmp_path / "par", load_ingest_config(), seed=STORE_SEED, workers=2)
    assert report.ok and len(report.added) == 4
    for episode in report.added:  # the stores' splits, so their orders, differ
        a = open_store(tmp_path / "par").frames(episodes=[episode])
        b = open_store(tiny_store).frames(episodes=[episode])
        for name in ("points", "rotation", "wrench", "tactile"):
            np.testing.assert_array_equal(a.values[name], b.values[name])
        for name in ("time_ns", "contact_values"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_reingest_is_idempotent_and_new_files_add_a_version(tiny_recording: Path,
                                                            tmp_path: Path):
    cfg, root = load_ingest_config(), tmp_path / "store"
    first = sorted(tiny_recording.glob("seen-0000[0-5].*"))
    r1 = ingest(first, root, cfg, seed=1, workers=1)
    assert r1.changed and r1.version == 1 and len(r1.added) == 6
    v1 = open_store(root)
    r2 = ingest(first, root, cfg, seed=1, workers=1)
    assert not r2.changed and r2.version == 1 and len(r2.unchanged) == 6
    assert "unchanged" in r2.message
    assert sorted(p.name for p in (root / "versions").iterdir()) == ["v000001"]

    r3 = ingest([tiny_recording], root, cfg, seed=2, workers=1)
    assert r3.changed and r3.version == 2 and len(r3.added) == 9 and len(r3.unchanged) == 6
    v2 = open_store(root)
    assert v2.version == 2 and len(v2.episodes) == 15
    kept = v2.episodes.filter(v2.episodes["added_version"] == 1)
    assert dict(kept.select("episode_id", "split").iter_rows()) == dict(
        v1.episodes.select("episode_id", "split").iter_rows())
    chunk = v1.episodes["chunk"][0]
    assert (v1.path / chunk).stat().st_ino == (v2.path / chunk).stat().st_ino  # hard link
    assert open_store(root / "versions" / "v000001").version == 1  # still readable
    r4 = ingest([tiny_recording], root, cfg, seed=3, workers=1)
    assert not r4.changed and r4.version == 2


def test_changed_annotation_replaces_only_that_episode(tiny_recording: Path, tmp_path: Path):
    data, root, cfg = tmp_path / "data", tmp_path / "store", load_ingest_config()
    data.mkdir()
    for p in sorted(tiny_recording.glob("seen-0000[0-3].*")):
        shutil.copy(p, data / p.name)
    ingest([data], root, cfg, seed=1, workers=1)
    v1 = open_store(root)
    target = next(e for e in v1.episodes.iter_rows(named=True)
                  if e["annotation_mode"] == "static")["episode_id"]
    ann = read_annotation(data / f"{target}.contacts.json")
    ann.points = np.array([[0.01, 0.02, 0.4]])
    write_annotation(data / f"{target}.contacts.json", ann)
    report = ingest([data], root, cfg, seed=9, workers=1)
    assert report.replaced == [target] and report.added == [] and len(report.unchanged) == 3
    v2 = open_store(root)
    f = v2.frames(episodes=[target])
    np.testing.assert_allclose(f.contact_values, np.repeat([[0.01, 0.02, 0.4]], len(f), 0),
                               atol=1e-7)
    before = v1.episodes.filter(v1.episodes["episode_id"] == target).row(0, named=True)
    after = v2.episodes.filter(v2.episodes["episode_id"] == target).row(0, named=True)
    assert (after["split"], after["split_seed"]) == (before["split"], 1)
    assert (after["added_version"], after["annotation_sha256"] != before["annotation_sha256"]) \
        == (2, True)
    others = [e for e in v1.episodes["episode_id"] if e != target]
    for split in ("train", "val"):  # each split keeps its order
        np.testing.assert_array_equal(v1.frames(split, episodes=others).values["points"],
                                      v2.frames(split, episodes=others).values["points"])


def test_a_sidecar_given_alone_fails_when_changed_and_is_a_no_op_when_not(
        tiny_recording: Path, tmp_path: Path):
    data, root, cfg = tmp_path / "data", tmp_path / "store", load_ingest_config()
    data.mkdir()
    for p in sorted(tiny_recording.glob("seen-0000[0-3].*")):
        shutil.copy(p, data / p.name)
    ingest([data], root, cfg, seed=1, workers=1)
    episodes = open_store(root).episodes
    target, other = (e["episode_id"] for e in episodes.filter(
        episodes["annotation_mode"] == "static").head(2).iter_rows(named=True))
    side = (data / f"{target}.contacts.json").resolve()
    same = ingest([side], root, cfg, workers=1)
    assert same.ok and not same.changed
    assert same.message.endswith("(every input already ingested with the same content and "
                                 "config)")
    ann = read_annotation(side)
    ann.points = np.array([[0.01, 0.02, 0.4]])
    write_annotation(side, ann)
    alone = ingest([side], root, cfg, workers=1)  # the labels need the recording
    assert not alone.changed and [f.path for f in alone.failed] == [str(side)]
    assert alone.failed[0].message == (
        f"{side}: annotation differs from the store's for episode {target!r} and its "
        "recording is not among the inputs; ingest it together with its recording "
        f"({(data / f'{target}.mcap').resolve()})")
    assert alone.message.endswith("(1 input failed; nothing else to ingest)")
    beside = ingest([side, data / f"{other}.mcap"], root, cfg, workers=1)
    assert beside.unchanged == [other] and len(beside.failed) == 1
    assert beside.message.endswith("(1 input failed; the others already ingested with the "
                                   "same content and config)")
    assert open_store(root).version == 1
    together = ingest([side, data / f"{target}.mcap"], root, cfg, workers=1)
    assert together.ok and together.replaced == [target]


def test_a_store_refuses_another_content_config(tiny_recording: Path, tiny_store: Path,
                                                tmp_path: Path):
    root = tmp_path / "store"
    ingest(sorted(tiny_recording.glob("seen-00000.*")), root, load_ingest_config(), workers=1)
    other = load_ingest_config(overrides={"crop": {"z": [0.2, 0.8]}})
    with pytest.raises(ConfigError, match="crop"):
        ingest([tiny_recording], root, other, workers=1)
    with pytest.raises(ConfigError, match="not a store"):
        ingest([tiny_recording], tiny_recording, load_ingest_config(), workers=1)


def test_dataset_json_records_the_contract(tiny_store: Path):
    s = open_store(tiny_store)
    meta = s.meta
    assert meta["format"] == "unic.store/1" and meta["version"] == s.version == 1
    assert meta["downsampling"]["points"] == 1024 and meta["downsampling"]["library"] == "fpsample"
    assert meta["synchronisation"]["tolerance_ms"] == 50.0
    assert meta["split"]["seed"] == STORE_SEED and meta["split"]["train_fraction"] == 0.8
    assert len(meta["sources"]) == 15 and all(len(x["sha256"]) == 64 for x in meta["sources"])
    assert meta["crop"]["x"] == [-0.22, 0.22]
    assert s.shapes == {"points": (1024, 3), "rotation": (4,), "wrench": (6,),
                        "tactile": (2, 7, 9, 2), "tcp_pose": (7,)}
