"""``unic annotate``: points picked in open3d's window (under Xvfb), typed (``--points``) or
listed (``--csv``), round trips through ingest, and the checks both make."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from ingest import ingest, load_ingest_config
from ingest.annotator import load_cloud, view_camera
from ingest.decoders import cloud_columns, stamp_ns
from ingest.sources import discover
from record.annotation import read_annotation
from store.reader import open_store
from tests.test_record_cli import assert_one_line_error, unic
from unic.labels import LabelConfig, affordance_labels

LABELS = ("--object", "mug", "--object-set", "seen", "--contact-surface", "table")


def static_episodes(recording: Path, count: int) -> list[Path]:
    """The first ``count`` episodes of the rig's recording annotated once (static camera)."""
    out = [p.with_name(p.name.removesuffix(".contacts.json") + ".mcap")
           for p in sorted(recording.glob("*.contacts.json"))
           if read_annotation(p).mode == "static"]
    return out[:count]


def copies(recording: Path, folder: Path, count: int) -> list[Path]:
    """``count`` static episodes copied into ``folder`` without their sidecars."""
    folder.mkdir()
    return [Path(shutil.copy(p, folder / p.name)) for p in static_episodes(recording, count)]


def cloud_of(path: Path):
    return load_cloud(discover([path]).sources[0], load_ingest_config())


def raw_cloud(cloud) -> np.ndarray:
    """The valid points (K, 3) of the raw cloud ``cloud`` was cropped from."""
    [msg] = [m.msg for m in cloud.recording.messages["points"]
             if stamp_ns(m.msg) == cloud.stamp_ns]
    xyz = np.stack(cloud_columns(msg), axis=1).astype(np.float64)
    return xyz[np.isfinite(xyz).all(1) & (xyz != 0).any(1)]


def off_cloud(cloud, index: int, distance: float) -> np.ndarray:
    """A point towards the camera from cloud point ``index``, ``distance`` or more (m) from
    every point of the raw cloud."""
    tree, p = cKDTree(raw_cloud(cloud)), cloud.xyz[index].astype(np.float64)
    for t in np.arange(distance, 0.3, 0.002):
        q = p - t * p / np.linalg.norm(p)
        if tree.query(q)[0] >= distance:
            return q
    raise AssertionError("no free space in front of the point")


def as_option(points: np.ndarray) -> str:
    return "; ".join(",".join(f"{v:.6f}" for v in p) for p in points)


def kernel_labels(points: np.ndarray, contacts: np.ndarray, cfg: LabelConfig) -> np.ndarray:
    """The paper's labels (F, M) of clouds (F, M, 3) for one set of contact points (N, 3),
    computed here in numpy."""
    if not len(contacts):
        return -np.ones(points.shape[:2])
    d = np.linalg.norm(points[:, :, None, :] - contacts[None, None], axis=-1).min(-1)
    y = np.exp(-d**2 / (2 * (cfg.sigma_mm / 1000) ** 2))
    return 2 * np.clip(cfg.scale * y, 0, 1) - 1


def assert_stored_labels(store: Path, expected: dict[str, np.ndarray]) -> None:
    """Each episode's stored contact points give the kernel labels of ``expected``'s."""
    s = open_store(store)
    assert set(s.episodes["episode_id"]) == set(expected)
    frames = s.frames()
    stored = affordance_labels(torch.from_numpy(frames.values["points"]),
                               torch.from_numpy(frames.contact_offsets),
                               torch.from_numpy(frames.contact_values), LabelConfig()).numpy()
    for eid, points in expected.items():
        rows = np.flatnonzero(np.asarray(frames.episode_id) == eid)
        want = kernel_labels(frames.values["points"][rows], points, LabelConfig())
        np.testing.assert_allclose(stored[rows], want, atol=1e-5)
        if len(points):
            assert (want > 0).any()  # the labels say something


def test_points_round_trip_through_ingest(tiny_recording, tmp_path):
    [mcap] = copies(tiny_recording, tmp_path / "lab", 1)
    cloud = cloud_of(mcap)
    picked = cloud.xyz[[5, len(cloud.xyz) // 2]].astype(np.float64)
    done = unic("annotate", str(mcap), "--points", as_option(picked), *LABELS,
                "--contact-kind", "line", "--annotator", "A. Person")
    assert done.returncode == 0, done.stderr
    ann = read_annotation(cloud.sidecar)
    assert (ann.annotator, ann.source, ann.frame_id, ann.cloud_stamp_ns, ann.contact_kind) == (
        "A. Person", "manual", cloud.frame_id, cloud.stamp_ns, "line")
    np.testing.assert_allclose(ann.points, picked, atol=1e-6)
    report = ingest([mcap.parent], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.ok, report.failed
    assert_stored_labels(tmp_path / "store", {cloud.episode_id: ann.points})


def test_csv_round_trip_for_many_episodes(tiny_recording, tmp_path):
    paths = copies(tiny_recording, tmp_path / "lab", 3)
    clouds = [cloud_of(p) for p in paths]
    chosen = {clouds[0].episode_id: clouds[0].xyz[[3]], clouds[1].episode_id: np.zeros((0, 3))}
    table = tmp_path / "labels.csv"
    table.write_text("episode_id,object,object_set,contact_kind,contact_surface,points\n"
                     f"{clouds[0].episode_id},hammer,unseen,point,table,"
                     f"\"{as_option(chosen[clouds[0].episode_id])}\"\n"
                     f"{clouds[1].episode_id},cup,seen,none,none,\n")
    done = unic("annotate", str(tmp_path / "lab"), "--csv", str(table), "--annotator", "B")
    assert done.returncode == 0, done.stderr
    assert f"{clouds[2].episode_id!r} has no CSV row" in done.stdout
    assert not clouds[2].sidecar.exists()
    assert read_annotation(clouds[0].sidecar).object_set == "unseen"
    report = ingest([p for p in paths[:2]], tmp_path / "store", load_ingest_config(),
                    workers=1)
    assert report.ok, report.failed
    assert_stored_labels(tmp_path / "store", {k: v.astype(np.float64)
                                              for k, v in chosen.items()})


def test_existing_sidecars_are_kept_unless_redo(tiny_recording, tmp_path):
    [mcap] = copies(tiny_recording, tmp_path / "lab", 1)
    assert unic("annotate", str(mcap), "--no-contact", *LABELS).returncode == 0
    sidecar = mcap.with_name(mcap.stem + ".contacts.json")
    first = sidecar.read_text()
    point = as_option(cloud_of(mcap).xyz[[0]])
    again = unic("annotate", str(mcap), "--points", point, *LABELS, "--contact-kind", "point")
    assert again.returncode == 0 and "has a sidecar (--redo replaces it)" in again.stdout
    assert sidecar.read_text() == first
    redo = unic("annotate", str(mcap), "--points", point, *LABELS, "--contact-kind", "point",
                "--redo")
    assert redo.returncode == 0, redo.stderr
    assert len(read_annotation(sidecar).points) == 1


def test_a_point_off_the_cloud_is_refused_and_nothing_written(tiny_recording, tmp_path):
    [mcap] = copies(tiny_recording, tmp_path / "lab", 1)
    cloud = cloud_of(mcap)
    off = off_cloud(cloud, 0, 0.05)
    dist = cKDTree(raw_cloud(cloud)).query(off)[0]
    done = unic("annotate", str(mcap), "--points", as_option(off[None]), *LABELS,
                "--contact-kind", "point")
    assert_one_line_error(done, 1, f"{mcap.stem}.contacts.json", "point 0", "mm from the cloud")
    assert f"is {dist * 1000:.1f} mm from the cloud" in done.stderr
    assert sorted(p.name for p in mcap.parent.iterdir()) == [mcap.name]


# -- ingest's checks -------------------------------------------------------------------------


def _sidecar(cloud, **changes) -> Path:
    """A person's sidecar on ``cloud`` (a point on it), with ``changes`` to its JSON."""
    doc = {"format": "unic.contact-annotation/1", "episode_id": cloud.episode_id,
           "frame_id": cloud.frame_id, "annotator": "A. Person", "object": "mug",
           "object_set": "seen", "contact_kind": "point", "contact_surface": "table",
           "mode": "static", "points": [cloud.xyz[7].astype(float).tolist()]} | changes
    cloud.sidecar.write_text(json.dumps(doc))
    return cloud.sidecar


def test_ingest_refuses_bad_labels_one_line_each_and_ingests_the_rest(tiny_recording,
                                                                      tmp_path):
    paths = copies(tiny_recording, tmp_path / "lab", 5)
    clouds = [cloud_of(p) for p in paths]
    away = off_cloud(clouds[1], 7, 0.05)
    cfg = load_ingest_config()
    outside = [0.0, 0.0, cfg.crop.z[1] + 0.1]
    good = _sidecar(clouds[0])
    bad = {
        _sidecar(clouds[1], points=[away.tolist()]): "point 0 (",
        _sidecar(clouds[2], points=[outside]): "lies outside the crop box",
        _sidecar(clouds[3], frame_id="base_link"): "frame_id 'base_link' is not the cloud's "
                                                   "frame 'camera_depth_optical_frame'",
        _sidecar(clouds[4], object_set="novel"): "object_set 'novel' is not one of",
    }
    report = ingest([tmp_path / "lab"], tmp_path / "store", cfg, workers=1)
    messages = [f.message for f in report.failed]
    assert len(messages) == len(bad) + 1, messages  # + the recording of the unread sidecar
    for sidecar, problem in bad.items():
        [line] = [m for m in messages if m.startswith(f"{sidecar}: ")]
        assert problem in line and "\n" not in line, line
    assert any(m.startswith(f"{paths[4]}: no annotation for episode "
                            f"{clouds[4].episode_id!r}") for m in messages)
    [line] = [m for m in messages if m.startswith(f"{clouds[1].sidecar}: ")]
    distance = cKDTree(raw_cloud(clouds[1])).query(away)[0]
    assert distance >= 0.05 and f"is {distance * 1000:.1f} mm from the cloud" in line
    assert f"episode {clouds[1].episode_id!r}" in line
    s = open_store(tmp_path / "store")
    assert list(s.episodes["episode_id"]) == [clouds[0].episode_id]
    assert good.is_file()


def test_the_simulators_ground_truth_is_exempt_from_the_cloud_check(tiny_recording, tmp_path):
    """The rig's contacts lie on occluded surfaces, often more than 10 mm from any visible
    point: as ``source = "geometry"`` they ingest (the tiny_store fixture ingests them all),
    as a person's points they would not."""
    paths = static_episodes(tiny_recording, 15)
    far = []
    for mcap in paths:
        cloud = cloud_of(mcap)
        ann = read_annotation(mcap.with_name(mcap.stem + ".contacts.json"))
        assert ann.source == "geometry"
        if len(ann.points):
            far.append(cKDTree(cloud.xyz).query(ann.points)[0].max())
    assert max(far) > 0.010  # the exemption is needed


# -- the window ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def display():
    """An Xvfb display (``:N``) with xdotool to drive it; skipped, with the reason, only when
    Xvfb or xdotool is missing or the server does not start."""
    if shutil.which("Xvfb") is None or shutil.which("xdotool") is None:
        pytest.skip("Xvfb and xdotool are needed to drive the window (make setup installs "
                    "them: apt-get install -y xvfb xdotool)")
    read, write = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x1024x24",
                               "-nolisten", "tcp"], pass_fds=(write,),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as fh:
        number = fh.readline().strip()
    if not number:
        server.kill()
        pytest.skip("Xvfb did not start (it printed no display number)")
    yield f":{number}"
    server.terminate()
    server.wait(10)


def _xdotool(env: dict, *args: str) -> str:
    return subprocess.run(["xdotool", *args], env=env, capture_output=True, text=True,
                          timeout=30).stdout


def test_the_picker_window_writes_the_clicked_point(tiny_recording, tmp_path, display):
    """``unic annotate`` opens the picker; a shift+click (through XTEST) on the pixel of a
    known cloud point, projected with the view's camera, ends up in the sidecar."""
    [mcap] = copies(tiny_recording, tmp_path / "lab", 1)
    cloud = cloud_of(mcap)
    k, extrinsic = view_camera(1024, 768)
    cam = cloud.xyz.astype(np.float64) @ extrinsic[:3, :3].T + extrinsic[:3, 3]  # (K, 3)
    uv = cam @ k.T
    uv = uv[:, :2] / uv[:, 2:]  # (K, 2) pixels
    inside = (uv[:, 0] > 50) & (uv[:, 0] < 974) & (uv[:, 1] > 50) & (uv[:, 1] < 718)
    target = int(np.flatnonzero(inside)[np.argmin(cam[inside, 2])])  # nothing in front of it
    env = {**os.environ, "DISPLAY": display}
    start = time.perf_counter()
    tool = subprocess.Popen(
        [sys.executable, "-m", "unic_platform", "annotate", str(mcap), *LABELS,
         "--contact-kind", "point", "--annotator", "xdotool"], env=env,
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        window = _xdotool(env, "search", "--sync", "--name", "unic annotate").split()[0]
        time.sleep(2.0)  # the first frame drawn
        geometry = _xdotool(env, "getwindowgeometry", window)
        x0, y0 = (int(v) for v in geometry.split("Position: ")[1].split()[0].split(","))
        u, v = (round(float(c)) for c in uv[target])
        _xdotool(env, "mousemove", str(x0 + u), str(y0 + v))
        time.sleep(0.3)
        _xdotool(env, "keydown", "shift")
        _xdotool(env, "click", "1")
        _xdotool(env, "keyup", "shift")
        time.sleep(0.5)
        _xdotool(env, "windowactivate", window)
        _xdotool(env, "key", "q")
        out, err = tool.communicate(timeout=60)
    finally:
        tool.kill()
    assert tool.returncode == 0, err
    ann = read_annotation(cloud.sidecar)
    assert ann.points.shape == (1, 3), (out, err)
    assert np.linalg.norm(ann.points[0] - cloud.xyz[target]) < 0.002
    assert (ann.annotator, ann.source) == ("xdotool", "manual")
    print(f"one episode in the window: 1 shift+click + q, {time.perf_counter() - start:.1f} s "
          "from launch to sidecar")


# -- the model in the loop -------------------------------------------------------------------


def _store_inputs(store: Path, episode_id: str, near_ns: int | None = None):
    """The frames of ``episode_id`` in the store (only the one nearest ``near_ns`` if given):
    model inputs by modality (a batch; a modality some frame lost is missing for all, as
    ``unic annotate`` feeds them), and the stamps."""
    s = open_store(store)
    f = s.frames()
    rows = np.flatnonzero(np.asarray(f.episode_id) == episode_id)
    if near_ns is not None:
        rows = rows[[int(np.argmin(np.abs(f.time_ns[rows] - near_ns)))]]
    return ({name: v[rows] if f.present[name][rows].all() else None
             for name, v in f.values.items()}, f.time_ns[rows])


def _shifted(run: Path, folder: Path, inputs: dict, count: int = 10) -> Path:
    """A copy of ``run`` whose map is raised by a constant (the last layer's bias) so that
    its patch on the frame ``inputs`` holds ``count`` points: a debug run's map lies below 0
    everywhere, so its patch is empty and would test nothing."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    from unic.infer import ContactEstimator

    model = ContactEstimator.load(run, backend="eager", warm_up=False).model
    raw: list[torch.Tensor] = []
    model.head.mlp.register_forward_hook(lambda m, i, o: raw.append(o.reshape(1, -1)))  # 1 frame
    ContactEstimator(model, backend="eager").predict(**inputs, sampled=True)
    top = torch.sort(raw[0][0], descending=True).values  # (M,) the map before its clamp
    shift = model.head.threshold - float(top[count - 1] + top[count]) / 2
    with safe_open(run / "checkpoint.safetensors", "pt") as fh:
        tensors, meta = {k: fh.get_tensor(k) for k in fh.keys()}, fh.metadata()  # noqa: SIM118
    bias = max(k for k in tensors if k.startswith("model.head.mlp.") and k.endswith("bias"))
    shutil.copytree(run, folder)
    save_file({**tensors, bias: tensors[bias] + shift}, str(folder / "checkpoint.safetensors"),
              metadata=meta)
    assert len(ContactEstimator.load(folder).predict(**inputs, sampled=True).patches[0]) == count
    return folder


def test_suggest_offers_the_models_patch(tiny_recording, tiny_store, debug_runs, tmp_path):
    """The candidates are the patch the trained model predicts on the frame (as the store
    holds it), accepted as they are with --accept; the sidecar says who suggested them."""
    from unic.infer import ContactEstimator

    [mcap] = copies(tiny_recording, tmp_path / "lab", 1)
    cloud = cloud_of(mcap)
    frame, _ = _store_inputs(tiny_store, cloud.episode_id, cloud.stamp_ns)  # a batch of 1
    run = _shifted(debug_runs / "unic" / "seed0", tmp_path / "run", frame)
    patch = ContactEstimator.load(run).predict(**frame, sampled=True).patches[0]
    done = unic("annotate", str(mcap), "--suggest", str(run), "--accept", *LABELS,
                "--contact-kind", "patch", "--annotator", "C")
    assert done.returncode == 0, done.stderr
    ann = read_annotation(cloud.sidecar)
    assert {tuple(p) for p in np.round(ann.points, 6)} == {
        tuple(p) for p in np.round(patch.astype(np.float64), 6)}
    assert (ann.suggested_by, ann.suggested, ann.annotator) == (
        str(run), [True] * len(ann.points), "C")
    report = ingest([mcap.parent], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.ok, report.failed  # the model's points lie on the cloud


def test_entropy_of_known_maps():
    from unic_platform.annotate import entropy_bits

    assert entropy_bits(-np.ones((3, 100))) == pytest.approx(0, abs=1e-9)
    assert entropy_bits(np.ones(100)) == pytest.approx(0, abs=1e-9)
    assert entropy_bits(np.zeros((2, 50))) == pytest.approx(1.0)
    assert entropy_bits(np.array([0.0, -1.0])) == pytest.approx(0.5)


def test_queue_orders_unannotated_episodes_by_uncertainty(tiny_recording, tiny_store,
                                                          debug_runs, tmp_path):
    from unic.infer import ContactEstimator

    run = debug_runs / "unic" / "seed1"
    paths = copies(tiny_recording, tmp_path / "lab", 4)
    done_one = cloud_of(paths[0])
    _sidecar(done_one)  # annotated already: not in the queue
    model = ContactEstimator.load(run)
    expected = {}
    for p in paths[1:]:
        eid = cloud_of(p).episode_id
        inputs, _ = _store_inputs(tiny_store, eid)
        a = (model.predict(**inputs, sampled=True).affordance + 1) / 2  # (F, M) contact prob.
        a = np.clip(a, 1e-12, 1 - 1e-12)
        expected[eid] = float(np.mean(-a * np.log2(a) - (1 - a) * np.log2(1 - a)))
    done = unic("annotate", "--queue", str(run), str(tmp_path / "lab"))
    assert done.returncode == 0, done.stderr
    rows = [line.split() for line in done.stdout.splitlines()]
    assert [r[3] for r in rows] == sorted(expected, key=lambda e: -expected[e])
    for r in rows:
        assert float(r[1]) == pytest.approx(expected[r[3]], abs=1e-3)
    assert len(set(expected.values())) == len(expected)  # the order is not a tie


def test_queue_needs_a_model_with_an_affordance_map(tiny_recording, debug_runs, tmp_path):
    copies(tiny_recording, tmp_path / "lab", 1)
    done = unic("annotate", "--queue", str(debug_runs / "e2e" / "seed0"), str(tmp_path / "lab"))
    assert_one_line_error(done, 2, "predicts contact points, not an affordance map")


@pytest.mark.parametrize(("picks", "keys", "expected"), [
    ([], ["n"], "no contact"),
    ([], ["s"], "skipped"),
    ([], ["r"], "picked again"),
    ([4, 9], [], "two points"),
])
def test_after_the_window_one_key_decides(tiny_recording, tmp_path, monkeypatch, picks, keys,
                                          expected):
    """The picker's logic below the window: what was picked, else one key (n: no contact,
    s: skip, r: pick again); the labels are asked for what the options leave out."""
    import unic_platform.annotate as tool

    [mcap] = copies(tiny_recording, tmp_path / "lab", 1)
    windows = [np.array(picks, np.int64)] + ([np.array([2], np.int64)] if keys == ["r"] else [])
    monkeypatch.setattr(tool, "pick_points", lambda cloud, highlight: windows.pop(0))
    asked: list[str] = []

    def prompt(question: str, default: str) -> str:
        asked.append(question)
        return keys.pop(0) if "no point picked" in question else default

    opts = tool.AnnotateOptions(object="mug", object_set="seen", annotator="D")
    summary = tool.annotate([mcap], load_ingest_config(), opts, prompt)
    cloud = cloud_of(mcap)
    if expected == "skipped":
        assert summary.written == [] and not cloud.sidecar.exists()
        return
    ann = read_annotation(cloud.sidecar)
    want = {"no contact": [], "picked again": [2], "two points": [4, 9]}[expected]
    np.testing.assert_allclose(ann.points, cloud.xyz[want].reshape(-1, 3), atol=1e-6)
    assert ann.contact_kind == ("none", "point", "line")[len(want)]
    assert any("contact surface" in q for q in asked) == bool(want)


def test_a_sidecar_in_another_frame_is_moved_into_the_clouds_frame_by_tf(tmp_path):
    """A sidecar in ``camera_link``, which the log's /tf_static links to the clouds'
    ``camera_optical``: ingest moves its points into the cloud's frame (and checks them
    there); without the TF edge the same sidecar is refused."""
    from scipy.spatial.transform import Rotation

    from ingest.config import IngestConfig
    from tests.lab_logs import T0, LabLog, contact_streams

    q = Rotation.from_euler("zx", [90, -90], degrees=True)  # camera_optical in camera_link
    t = np.array([0.02, -0.01, 0.03])
    logs = tmp_path / "logs"
    logs.mkdir()
    for name, linked in (("linked", True), ("unlinked", False)):
        log = LabLog()
        truth = contact_streams(log, 3, np.random.default_rng(5))
        if linked:
            log.add("/tf_static", "tf2_msgs/msg/TFMessage", T0 - 10**9, log.tf(
                T0 - 10**9, [("camera_link", "camera_optical", t, q.as_quat())]))
        path = log.write(logs / f"{name}.mcap", "mcap")
        on_cloud = truth["points"][0][[11, 42]].astype(np.float64)  # (2, 3) camera_optical
        in_link = q.apply(on_cloud) + t
        (logs / f"{name}.contacts.json").write_text(json.dumps({
            "format": "unic.contact-annotation/1", "episode_id": name,
            "frame_id": "camera_link", "object": "mug", "object_set": "seen",
            "contact_kind": "line", "contact_surface": "table", "mode": "static",
            "points": in_link.tolist()}))
        assert path.is_file()
    report = ingest([logs], tmp_path / "store", IngestConfig(), workers=1)
    assert [f.message.split(": ", 1)[1] for f in report.failed] == [
        "episode 'unlinked': frame_id 'camera_link' is not the cloud's frame 'camera_optical' "
        f"and no TF chain links them at {T0} ns"]
    f = open_store(tmp_path / "store").frames()
    np.testing.assert_allclose(f.contact_values[:2], on_cloud, atol=1e-6)


@pytest.mark.parametrize(("picks", "key", "points", "flags"), [
    ([], "a", [1, 2, 3], [True, True, True]),  # accepted
    ([2, 9], None, [2, 9], [True, False]),  # edited: one candidate kept, one point added
    ([], "n", [], []),  # cleared: no contact
])
def test_a_suggestion_is_accepted_edited_or_cleared(tiny_recording, tmp_path, monkeypatch,
                                                    picks, key, points, flags):
    import unic_platform.annotate as tool

    [mcap] = copies(tiny_recording, tmp_path / "lab", 1)
    shown = []
    monkeypatch.setattr(tool.ContactEstimator, "load", lambda run: "a model")
    monkeypatch.setattr(tool, "suggest", lambda model, cloud, cfg: np.array([1, 2, 3]))
    monkeypatch.setattr(tool, "pick_points", lambda cloud, highlight: shown.append(
        np.flatnonzero(highlight).tolist()) or np.array(picks, np.int64))
    opts = tool.AnnotateOptions(object="mug", object_set="seen", contact_kind=None,
                                suggest=Path("runs/unic/seed0"))
    tool.annotate([mcap], load_ingest_config(), opts, lambda q, d: key if "picked" in q else d)
    assert shown == [[1, 2, 3]]  # the candidates are shown
    cloud = cloud_of(mcap)
    ann = read_annotation(cloud.sidecar)
    np.testing.assert_allclose(ann.points, cloud.xyz[points].reshape(-1, 3), atol=1e-6)
    assert (ann.suggested_by, ann.suggested) == ("runs/unic/seed0", flags)


@pytest.mark.parametrize("kind", ["rosbag2", "bag"])
def test_rosbag2_folders_and_ros1_bags_are_annotated_through_ingests_readers(tmp_path, kind):
    from tests.lab_logs import LabLog, contact_streams

    log = LabLog(ros1=kind == "bag")
    truth = contact_streams(log, 3, np.random.default_rng(8))
    (tmp_path / "logs").mkdir()
    path = log.write(tmp_path / "logs" / ("run-7.bag" if kind == "bag" else "run-7"), kind)
    picked = truth["points"][0][[0]].astype(np.float64)
    done = unic("annotate", str(path), "--points", as_option(picked), *LABELS,
                "--contact-kind", "point")
    assert done.returncode == 0, done.stderr
    ann = read_annotation(tmp_path / "logs" / "run-7.contacts.json")
    assert (ann.episode_id, ann.frame_id) == ("run-7", "camera_optical")
    report = ingest([tmp_path / "logs"], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.ok, report.failed
    np.testing.assert_allclose(open_store(tmp_path / "store").frames().contact_values[:1],
                               picked, atol=1e-6)


def test_colours_come_from_the_clouds_rgb_field():
    from types import SimpleNamespace

    from ingest.annotator import _colours

    rgb = np.array([[255, 0, 0], [0, 128, 255]], np.uint32)
    packed = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]  # (2,) as drivers pack it
    data = np.zeros(2, np.dtype([("xyz", "<f4", 3), ("rgb", "<u4")]))
    data["rgb"] = packed
    field = SimpleNamespace
    msg = SimpleNamespace(
        fields=[field(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")]
        + [field(name="rgb", offset=12, datatype=7, count=1)], is_bigendian=False, width=2,
        height=1, point_step=16, row_step=32, data=data.tobytes())
    np.testing.assert_allclose(_colours(msg), rgb / 255.0)
    msg.fields = msg.fields[:3]
    assert _colours(msg) is None


@pytest.mark.parametrize(("args", "code", "problem"), [
    (["nowhere.mcap", "--no-contact"], 2, "nowhere.mcap: no such file or folder"),
    (["{lab}", "--points", "0,0,0.5"], 2, "--points is for one episode; the inputs hold 2"),
    (["{one}", "--points", "0,0"], 2, "--points: point 0 '0,0' is not x,y,z in metres"),
    (["{one}", "--frame", "99", "--no-contact"], 1, "frame 99 asked for, the recording has"),
    (["{one}", "--accept"], 2, "--accept needs --suggest RUN"),
    (["{one}", "--no-contact", "--object-set", "novel", "--object", "x"], 2,
     "object_set 'novel' is not one of"),
    (["{one}", "--csv", "{lab}/none.csv"], 2, "none.csv: cannot read"),
])
def test_usage_faults_are_one_line(tiny_recording, tmp_path, args, code, problem):
    paths = copies(tiny_recording, tmp_path / "lab", 2)
    given = [a.format(lab=tmp_path / "lab", one=paths[0]) for a in args]
    assert_one_line_error(unic("annotate", *given), code, problem)
    assert not list((tmp_path / "lab").glob("*.contacts.json"))


def test_episodes_of_a_session_log_are_annotated_by_their_manifest(tmp_path):
    """Each manifest row is an episode: its cloud is the first within its range, its sidecar
    ``<episode_id>.contacts.json`` beside the log, which ingest finds in the folder."""
    from tests.lab_logs import T0, LabLog, contact_streams

    logs = tmp_path / "logs"
    logs.mkdir()
    log = LabLog()
    rng = np.random.default_rng(12)
    starts = [T0 + k * 10**10 for k in range(2)]
    truths = [contact_streams(log, 3, rng, start=s) for s in starts]
    log.write(logs / "session.mcap", "mcap")
    (logs / "session.episodes.csv").write_text("episode_id,start_ns,end_ns\n" + "".join(
        f"grasp-{k},{s - 10**7},{s + 5 * 10**8}\n" for k, s in enumerate(starts)))
    table = tmp_path / "labels.csv"
    picked = {f"grasp-{k}": t["points"][0][[k + 1]].astype(np.float64)
              for k, t in enumerate(truths)}
    table.write_text("episode_id,object,object_set,contact_kind,contact_surface,points\n"
                     + "".join(f'{e},mug,seen,point,table,"{as_option(p)}"\n'
                               for e, p in picked.items()))
    done = unic("annotate", str(logs), "--csv", str(table))
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in logs.glob("*.contacts.json")) == [
        "grasp-0.contacts.json", "grasp-1.contacts.json"]
    assert read_annotation(logs / "grasp-1.contacts.json").cloud_stamp_ns == starts[1]
    report = ingest([logs], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.ok, report.failed
    store = open_store(tmp_path / "store")
    for eid, p in picked.items():
        np.testing.assert_allclose(store.frames(episodes=[eid]).contact_values[:1], p,
                                   atol=1e-6)


@pytest.mark.parametrize("on_cloud", [True, False])
def test_a_sidecar_named_by_the_metadatas_id_is_checked_too(tiny_recording, tmp_path,
                                                            on_cloud):
    """A log renamed after recording keeps its ``unic.episode`` id: its sidecar, named by
    that id, is not the one the worker guessed, and is measured again in the parent."""
    [mcap] = copies(tiny_recording, tmp_path / "lab", 1)
    cloud = cloud_of(mcap)
    renamed = mcap.rename(mcap.with_name("renamed-by-the-lab.mcap"))
    point = cloud.xyz[7].astype(np.float64) if on_cloud else off_cloud(cloud, 7, 0.05)
    _sidecar(cloud, points=[point.tolist()])  # <episode id>.contacts.json
    report = ingest([renamed.parent], tmp_path / "store", load_ingest_config(), workers=1)
    if on_cloud:
        assert report.ok, report.failed
    else:
        [failure] = report.failed
        assert failure.path == str(renamed) and "mm from the cloud" in failure.message


def test_a_moving_camera_episode_is_not_given_one_set_of_points(tiny_recording, tmp_path):
    [moving] = [p.with_name(p.name.removesuffix(".contacts.json") + ".mcap")
                for p in sorted(tiny_recording.glob("*.contacts.json"))
                if read_annotation(p).mode == "per_frame"][:1]
    (tmp_path / "lab").mkdir()
    copy = Path(shutil.copy(moving, tmp_path / "lab" / moving.name))
    done = unic("annotate", str(copy), "--no-contact", *LABELS)
    assert done.returncode == 0, done.stderr
    assert "the camera moves (unic.episode metadata)" in done.stdout
    assert not copy.with_name(copy.stem + ".contacts.json").exists()
