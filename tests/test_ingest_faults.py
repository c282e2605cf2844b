"""Faults: file-level ones fail one file with a one-line message naming it while the others are
ingested; frame-level ones are repaired or nulled and counted; a kill leaves the old store."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from bench.fuzz_ingest import rewrite
from ingest import ingest, load_ingest_config
from ingest.pipeline import _attempt
from ingest.sources import Source, hash_files
from record.annotation import read_annotation, sidecar_path, write_annotation
from record.writer import image_32fc2
from store import open_store
from store.errors import ConfigError, DataError
from store.writer import write_lock

GOOD = "seen-00001"


def _data(tiny_recording: Path, tmp_path: Path) -> Path:
    """A folder with one good episode of the tiny recording (MCAP + sidecar)."""
    data = tmp_path / "data"
    data.mkdir()
    for suffix in (".mcap", ".contacts.json"):
        shutil.copy(tiny_recording / f"{GOOD}{suffix}", data / f"{GOOD}{suffix}")
    return data


def _one_failure(data: Path, tmp_path: Path, bad: Path, problem: str, **cfg) -> None:
    report = ingest([data], tmp_path / "store", load_ingest_config(overrides=cfg), workers=1)
    assert report.added == [GOOD], report.failed  # the other file is still ingested
    assert not report.ok and len(report.failed) == 1
    failure = report.failed[0]
    assert failure.path == str(bad.resolve())
    assert "\n" not in failure.message and failure.message.startswith(str(bad.resolve()))
    assert problem in failure.message, failure.message


def _rewrite(src: Path, dst: Path, retype: dict[str, str] | None = None,
             log_time: Callable[[str, int, int], int] | None = None,
             payload: Callable[[str, int, bytes], bytes] | None = None,
             profile: str = "ros2", encoding: str = "cdr", drop: tuple[str, ...] = (),
             schema_text: dict[str, bytes] | None = None,
             metadata: dict[str, str] | None = None, **options: bool) -> None:
    """``bench.fuzz_ingest.rewrite`` of ``src``, its sidecar copied beside ``dst``: some
    topics' schema names changed (``retype``), log times or payloads changed apart
    (``log_time(topic, k, log_ns)``, ``payload(topic, k, data)`` of message k of a topic);
    ``options`` go to the MCAP writer (``use_chunking``, ``enable_crcs``, ...)."""
    def change(topic: str, k: int, log_ns: int, data: bytes) -> list[tuple[int, bytes]]:
        return [(log_time(topic, k, log_ns) if log_time else log_ns,
                 payload(topic, k, data) if payload else data)]

    rewrite(src, dst, change if log_time or payload else None, schema_text, metadata,
            encoding=encoding, profile=profile, writer=options, drop=drop,
            retype=(lambda topic, name: retype.get(topic, name)) if retype else None)
    shutil.copy(sidecar_path(src), sidecar_path(dst))


@pytest.mark.parametrize(("name", "damage", "problem"), [
    ("truncated", lambda b: b[: len(b) // 2], "truncated"),
    ("cut-footer", lambda b: b[:-20], "truncated"),
    ("not-mcap", lambda b: b"PK\x03\x04 a zip file, not a recording" * 50, "not an MCAP file"),
    ("empty", lambda b: b"", "empty file"),
    ("bitflip", lambda b: b[:60_000] + bytes([b[60_000] ^ 0xFF]) + b[60_001:], "corrupt"),
])
def test_damaged_bytes_fail_that_file_only(tiny_recording: Path, tmp_path: Path, name: str,
                                           damage: Callable[[bytes], bytes], problem: str):
    data = _data(tiny_recording, tmp_path)
    bad = data / f"{name}.mcap"
    bad.write_bytes(damage((tiny_recording / "seen-00002.mcap").read_bytes()))
    shutil.copy(tiny_recording / "seen-00002.contacts.json", sidecar_path(bad))
    _one_failure(data, tmp_path, bad, problem)


@pytest.mark.parametrize(("kwargs", "problem"), [
    ({"profile": "ros1"}, "profile is 'ros1'"),
    ({"encoding": "json"}, "message encoding 'json'"),
    ({"drop": ("/ft/wrench",)}, "no messages on required topic /ft/wrench"),
    ({"retype": {"/ft/wrench": "geometry_msgs/msg/Wrench"}}, "carries 'geometry_msgs/msg/Wrench'"),
    ({"retype": {"/camera/depth/points": "sensor_msgs/msg/LaserScan"}},
     "expected 'sensor_msgs/msg/Image' or 'sensor_msgs/msg/PointCloud2'"),
])
def test_contract_violations_fail_that_file_only(tiny_recording: Path, tmp_path: Path,
                                                 kwargs: dict, problem: str):
    data = _data(tiny_recording, tmp_path)
    bad = data / "seen-00002.mcap"
    _rewrite(tiny_recording / "seen-00002.mcap", bad, **kwargs)
    _one_failure(data, tmp_path, bad, problem)


def test_a_cut_of_a_log_of_another_profile_fails_as_the_whole_log_does(
        tiny_recording: Path, tmp_path: Path):
    data = _data(tiny_recording, tmp_path)
    bad = data / "seen-00002.mcap"
    _rewrite(tiny_recording / "seen-00002.mcap", bad, profile="ros1")
    with bad.open("rb") as fh:  # the whole log, as one episode of a session
        stats = make_reader(fh).get_summary().statistics
    start, end = stats.message_start_time, stats.message_end_time
    (data / "seen-00002.episodes.csv").write_text(
        f"episode_id,start_ns,end_ns\nseen-00002,{start},{end}\n")
    report = ingest([data], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.added == [GOOD] and [f.message for f in report.failed] == [
        f"{bad.resolve()}: MCAP profile is 'ros1', expected 'ros2' (manifest episode "
        f"'seen-00002', log time {start} to {end} ns)"]


def test_an_optional_role_may_be_absent(tiny_recording: Path, tmp_path: Path):
    data = _data(tiny_recording, tmp_path)
    _rewrite(tiny_recording / "seen-00002.mcap", data / "seen-00002.mcap", drop=("/ft/wrench",))
    required = ["points", "ee_pose", "tactile_left", "tactile_right"]
    report = ingest([data], tmp_path / "store", load_ingest_config(overrides={
        "required": required}), workers=1)
    assert report.ok and sorted(report.added) == [GOOD, "seen-00002"]
    s = open_store(report.store)
    f = s.frames(episodes=["seen-00002"])
    assert not f.present["wrench"].any() and not f.values["wrench"].any()
    row = s.episodes.filter(s.episodes["episode_id"] == "seen-00002")
    assert row["missing_wrench"][0] == len(f)


def test_episode_without_annotation_fails(synthetic_episode, tmp_path: Path):
    data = tmp_path / "data"
    data.mkdir()
    synthetic_episode(data, GOOD)
    bad = synthetic_episode(data, "unlabelled", annotation=False)
    _one_failure(data, tmp_path, bad, "no annotation for episode 'unlabelled'")


def test_annotation_for_an_unknown_episode_fails(synthetic_episode, tmp_path: Path):
    data = tmp_path / "data"
    data.mkdir()
    path = synthetic_episode(data, GOOD)
    ghost = read_annotation(sidecar_path(path))
    ghost.episode_id = "ghost"
    bad = data / "ghost.contacts.json"
    write_annotation(bad, ghost)
    _one_failure(data, tmp_path, bad, "annotation for unknown episode 'ghost'")


def test_broken_sidecar_fails_once(synthetic_episode, tmp_path: Path):
    data = tmp_path / "data"
    data.mkdir()
    synthetic_episode(data, GOOD)
    path = synthetic_episode(data, "broken")
    sidecar_path(path).write_text("{not json")
    report = ingest([data], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.added == [GOOD]
    messages = [f.message for f in report.failed]
    assert any("not valid JSON" in m for m in messages)
    assert any("no annotation for episode 'broken'" in m for m in messages)


def test_tactile_grid_must_match_the_store(synthetic_episode, tmp_path: Path):
    data = tmp_path / "data"
    data.mkdir()
    synthetic_episode(data, GOOD)

    def wide(role, k, msg):
        if role.startswith("tactile"):
            from record.writer import image_32fc2

            return image_32fc2(msg["header"]["stamp"]["sec"] * 10**9 + msg["header"]["stamp"][
                "nanosec"], msg["header"]["frame_id"], np.zeros((8, 9, 2)))
        return msg

    bad = synthetic_episode(data, "wide", mutate=wide)
    _one_failure(data, tmp_path, bad, "tactile_left samples are 8x9x2, the store's are 7x9x2")


def _stamp_of(msg: dict) -> int:
    return msg["header"]["stamp"]["sec"] * 10**9 + msg["header"]["stamp"]["nanosec"]


def _set_stamp(msg: dict, stamp_ns: int) -> dict:
    sec, nsec = divmod(stamp_ns, 10**9)
    msg["header"]["stamp"] = {"sec": sec, "nanosec": nsec}
    return msg


def _quality(report, episode: str) -> dict:
    s = open_store(report.store)
    return s.episodes.filter(s.episodes["episode_id"] == episode).to_dicts()[0]


def test_nan_and_infinite_samples_are_nulled_and_counted(synthetic_episode, tmp_path: Path):
    def poison(role, k, msg):
        if role == "wrench" and k == 2:
            msg["wrench"]["force"]["x"] = float("nan")
        if role == "tactile_left" and k == 1:
            data = np.frombuffer(msg["data"], "<f4").copy()
            data[5] = np.inf
            msg["data"] = data.tobytes()
        if role == "ee_pose" and k == 3:
            msg["pose"]["orientation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}
        if role == "points" and k == 0:
            xyz = np.frombuffer(msg["data"], "<f4").reshape(-1, 3).copy()
            xyz[:100] = np.nan
            xyz[100:150] = 0.0
            msg["data"] = xyz.tobytes()
        return msg

    path = synthetic_episode(tmp_path, "poisoned", frames=5, mutate=poison)
    report = ingest([path], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.ok
    f = open_store(report.store).frames()
    assert f.present["wrench"].tolist() == [True, True, False, True, True]
    assert f.present["tactile"].tolist() == [True, False, True, True, True]
    assert f.present["rotation"].tolist() == [True, True, True, False, True]
    assert np.isfinite(f.values["wrench"]).all() and np.isfinite(f.values["tactile"]).all()
    assert not f.values["wrench"][2].any()  # missing values are zeros
    q = _quality(report, "poisoned")
    assert q["nan_repaired"] == 3
    assert (q["missing_wrench"], q["missing_tactile_left"], q["missing_rotation"]) == (1, 1, 1)
    s = open_store(report.store)
    table = pq.read_table(s.path / s.episodes["chunk"][0], columns=["points_in_crop"])
    assert table["points_in_crop"].to_pylist()[0] == 1500 - 150  # NaN and zero points removed


def test_out_of_order_and_repeated_stamps_are_reordered_and_counted(synthetic_episode,
                                                                    tmp_path: Path):
    t0 = 1_767_225_600_000_000_000
    sent: dict[int, float] = {}

    def shuffle(role, k, msg):
        if role == "wrench":
            # message 1 carries stamp 2 and message 2 stamp 1 (a late message), message 4
            # repeats stamp 3
            stamp = {1: 2, 2: 1, 4: 3}.get(k, k)
            msg["wrench"]["force"]["x"] = float(10 * k)
            sent.setdefault(stamp, float(10 * k))
            return _set_stamp(msg, t0 + stamp * 100_000_000)
        if role == "points" and k in (1, 2):  # clouds also arrive swapped
            return _set_stamp(msg, t0 + (3 - k) * 100_000_000)
        return msg

    path = synthetic_episode(tmp_path, "shuffled", frames=5, mutate=shuffle)
    report = ingest([path], tmp_path / "store", load_ingest_config(), workers=1)
    f = open_store(report.store).frames()
    assert np.all(np.diff(f.time_ns) > 0)
    assert f.present["wrench"].tolist() == [True, True, True, True, False]
    np.testing.assert_array_equal(f.values["wrench"][:4, 0], [sent[0], sent[1], sent[2], sent[3]])
    assert _quality(report, "shuffled")["out_of_order"] == 2 + 1


def test_sparse_and_empty_clouds_are_resampled_or_dropped(synthetic_episode, tmp_path: Path):
    def thin(role, k, msg):
        if role == "points" and k in (1, 3):
            xyz = np.frombuffer(msg["data"], "<f4").reshape(-1, 3).copy()
            xyz[(300 if k == 1 else 10):, 2] = 5.0  # outside the crop: 300, or 10, remain
            msg["data"] = xyz.tobytes()
        if role == "points" and k == 4:
            return None  # lost on the way
        return msg

    path = synthetic_episode(tmp_path, "sparse", frames=6, mutate=thin)
    report = ingest([path], tmp_path / "store", load_ingest_config(), workers=1)
    s = open_store(report.store)
    f = s.frames()
    t0 = 1_767_225_600_000_000_000
    assert ((f.time_ns - t0) // 100_000_000).tolist() == [0, 1, 2, 5]  # 3 too sparse, 4 lost
    assert f.values["points"].shape == (4, 1024, 3)
    q = _quality(report, "sparse")
    assert q["resampled_frames"] == 1 and q["dropped_frames"] == 2
    table = pq.read_table(
        s.path / s.episodes["chunk"][0], columns=["points_resampled", "points_in_crop"])
    assert table["points_resampled"].to_pylist() == [False, True, False, False]
    assert table["points_in_crop"].to_pylist()[1] == 300
    assert len(np.unique(f.values["points"][1], axis=0)) == 300  # every in-crop point kept once


def test_zero_stamps_fall_back_to_log_time(synthetic_episode, tmp_path: Path):
    def unstamped(role, k, msg):
        return _set_stamp(msg, 0) if role == "wrench" else msg

    path = synthetic_episode(tmp_path, "unstamped", frames=4, mutate=unstamped)
    report = ingest([path], tmp_path / "store", load_ingest_config(), workers=1)
    s = open_store(report.store)
    assert s.frames().present["wrench"].all()
    skew = pq.read_table(
        s.path / s.episodes["chunk"][0], columns=["skew_wrench_ns"])["skew_wrench_ns"]
    assert skew.to_pylist() == [2_000_000] * 4  # log time is 2 ms after the grid


def test_a_killed_ingest_leaves_the_previous_store_readable(tiny_recording: Path,
                                                            tmp_path: Path):
    root = tmp_path / "store"
    ingest(sorted(tiny_recording.glob("seen-0000[0-2].*")), root, load_ingest_config(),
           workers=1)
    before = open_store(root).frames().values["points"].copy()
    script = textwrap.dedent(f"""
        import os, signal
        from pathlib import Path
        from ingest import ingest, load_ingest_config

        def progress(done, total, frames):
            if done == 3:  # mid-run: chunks of the new version are being written
                os.kill(os.getpid(), signal.SIGKILL)

        ingest([Path({str(tiny_recording)!r})], Path({str(root)!r}), load_ingest_config(),
               workers=1, progress=progress)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    leftovers = [p.name for p in (root / "versions").iterdir() if p.name.startswith(".tmp-")]
    assert leftovers  # the half-written version was never published ...
    s = open_store(root)  # ... and `current` still names the complete old one
    assert s.version == 1 and len(s.episodes) == 3
    np.testing.assert_array_equal(s.frames().values["points"], before)
    report = ingest([tiny_recording], root, load_ingest_config(), workers=1)
    assert report.version == 2 and len(report.added) == 12
    assert not [p for p in (root / "versions").iterdir() if p.name.startswith(".tmp-")]


def test_a_second_writer_is_refused(tmp_path: Path, synthetic_episode):
    path = synthetic_episode(tmp_path, GOOD)
    root = tmp_path / "store"
    with write_lock(root), pytest.raises(DataError, match="another ingest"):
        ingest([path], root, load_ingest_config(), workers=1)
    assert ingest([path], root, load_ingest_config(), workers=1).version == 1


def test_failed_report_lists_and_temporaries_are_skipped(tiny_recording: Path, tmp_path: Path):
    data = _data(tiny_recording, tmp_path)
    (data / "bad.mcap").write_bytes(b"junk" * 100)
    (data / ".tmp-0a1b2c3d-half.mcap").write_bytes(b"half-written")  # skipped by name
    report = ingest([data], tmp_path / "store", load_ingest_config(), workers=1)
    assert not report.ok and [f.path for f in report.failed] == [str((data / "bad.mcap")
                                                                    .resolve())]
    meta = json.loads((tmp_path / "store" / "current" / "dataset.json").read_text())
    assert [s["episode_id"] for s in meta["sources"]] == [GOOD]
    assert (tmp_path / "store" / "current").is_symlink()


def test_a_new_recording_cannot_take_the_id_of_an_unchanged_one(tiny_recording: Path,
                                                                synthetic_episode,
                                                                tmp_path: Path):
    data = _data(tiny_recording, tmp_path)
    root = tmp_path / "store"
    assert ingest([data], root, load_ingest_config(), workers=1).added == [GOOD]
    new = tmp_path / "a-new"  # sorts before data/: the check does not rest on path order
    new.mkdir()
    bad = synthetic_episode(new, GOOD, annotation=False)  # another recording, the same id
    report = ingest([data, bad], root, load_ingest_config(), workers=1)
    assert report.unchanged == [GOOD] and not report.replaced and not report.changed
    assert [f.path for f in report.failed] == [str(bad.resolve())]
    assert report.failed[0].message == (f"{bad.resolve()}: episode id {GOOD!r} already comes "
                                        f"from {(data / f'{GOOD}.mcap').resolve()}")
    s = open_store(root)
    assert s.version == 1 and s.meta["sources"][0]["file"] == str((data / f"{GOOD}.mcap")
                                                                  .resolve())


def test_the_tactile_grid_comes_from_the_first_recording_with_tactile(synthetic_episode,
                                                                       tmp_path: Path):
    def no_tactile(role, k, msg):
        return None if role.startswith("tactile") else msg

    def wide(role, k, msg):
        if role.startswith("tactile"):
            return image_32fc2(_stamp_of(msg), msg["header"]["frame_id"], np.ones((8, 9, 2)))
        return msg

    synthetic_episode(tmp_path, "a-bare", mutate=no_tactile)
    synthetic_episode(tmp_path, "b-wide", mutate=wide)
    report = ingest([tmp_path], tmp_path / "store", load_ingest_config(
        overrides={"required": ["points", "ee_pose", "wrench"]}), workers=1)
    assert report.ok, report.failed
    s = open_store(report.store)
    assert s.shapes["tactile"] == (2, 8, 9, 2)
    assert s.episodes["episode_id"].to_list() == ["a-bare", "b-wide"]  # still in path order
    bare, wide_frames = s.frames(episodes=["a-bare"]), s.frames(episodes=["b-wide"])
    assert not bare.present["tactile"].any() and not bare.values["tactile"].any()
    assert wide_frames.present["tactile"].all() and (wide_frames.values["tactile"] == 1).all()


def test_recordings_waiting_for_the_layout_wait_on_disk(synthetic_episode, tmp_path: Path):
    def no_tactile(role, k, msg):
        return None if role.startswith("tactile") else msg

    data = tmp_path / "data"
    data.mkdir()
    for name in ("a", "b", "c"):
        synthetic_episode(data, name, frames=4, mutate=no_tactile)
    store = tmp_path / "store"
    spooled: list[int] = []

    def progress(done, total, frames):  # no frame is written before the layout is known
        spooled.append(sum(len(list(p.glob("*.npz"))) for p in store.glob(".tmp-spool-*")))

    (store / ".tmp-spool-deadbeef.part").mkdir(parents=True)  # a killed run's spool
    report = ingest([data], store, load_ingest_config(
        overrides={"required": ["points", "ee_pose", "wrench"]}), workers=1,
        progress=progress)
    assert report.ok and report.added == ["a", "b", "c"]
    assert spooled == [0, 1, 2, 3]
    assert not list(store.glob(".tmp-*"))  # spools removed, the stale one too
    f = open_store(store).frames()
    assert len(f) == 12 and not f.present["tactile"].any()
    assert open_store(store).shapes["tactile"] == (2, 7, 9, 2)  # the contract's grid


def test_a_negative_split_seed_is_refused(synthetic_episode, tmp_path: Path):
    path = synthetic_episode(tmp_path, GOOD)
    with pytest.raises(ConfigError, match="seed must be >= 0, got -2"):
        ingest([path], tmp_path / "store", load_ingest_config(), seed=-2, workers=1)
    assert not (tmp_path / "store").exists()


def test_a_file_that_cannot_be_read_is_a_fault_naming_it(synthetic_episode, tmp_path: Path):
    good = synthetic_episode(tmp_path, GOOD)
    gone = tmp_path / "gone.mcap"  # removed between discovery and reading
    fault = _attempt(Source(gone, "mcap"), load_ingest_config())
    assert isinstance(fault, DataError)
    assert str(fault).startswith(f"{gone}: cannot read (") and "\n" not in str(fault)
    digest, missing = hash_files([[good], [gone]], 2)
    assert isinstance(digest, str) and len(digest) == 64
    assert isinstance(missing, DataError) and str(missing).startswith(f"{gone}: cannot read")


def test_a_dangling_link_fails_that_file_only(synthetic_episode, tmp_path: Path):
    data = tmp_path / "data"
    data.mkdir()
    synthetic_episode(data, GOOD)
    (data / "dangling.mcap").symlink_to(tmp_path / "moved-away.mcap")
    report = ingest([data], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.added == [GOOD] and len(report.failed) == 1
    assert "cannot read" in report.failed[0].message
    assert "\n" not in report.failed[0].message


def test_a_killed_ingest_leaves_no_pool_workers(tiny_recording: Path, tmp_path: Path):
    import psutil

    pids = tmp_path / "workers.json"
    script = textwrap.dedent(f"""
        import json, os, signal
        from pathlib import Path
        import psutil
        from ingest import ingest, load_ingest_config

        def progress(done, total, frames):
            if done == 2:  # the pool is busy with the other recordings
                kids = [p.pid for p in psutil.Process().children(recursive=True)]
                Path({str(pids)!r}).write_text(json.dumps(kids))
                os.kill(os.getpid(), signal.SIGKILL)

        ingest([Path({str(tiny_recording)!r})], Path({str(tmp_path / "store")!r}),
               load_ingest_config(), workers=2, progress=progress)
    """)
    err = tmp_path / "stderr.txt"
    with err.open("wb") as fh:  # a file, not a pipe: an orphan holding it cannot block us
        proc = subprocess.run([sys.executable, "-c", script], stdout=subprocess.DEVNULL,
                              stderr=fh, timeout=120)
    assert proc.returncode == -signal.SIGKILL, err.read_text()
    workers = [p for p in map(_process, json.loads(pids.read_text())) if p is not None]
    assert len(workers) >= 2
    try:
        psutil.wait_procs(workers, timeout=5)
        left = [p.pid for p in workers if _alive(p)]
        assert not left, f"pool workers {left} outlived their parent by 5 s"
    finally:
        for p in workers:
            if _alive(p):
                p.kill()


def _process(pid: int):
    import psutil

    try:
        return psutil.Process(pid)
    except psutil.NoSuchProcess:
        return None


def _alive(process) -> bool:
    import psutil

    try:
        return process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False
