"""The inference API: same map as the evaluation path, clear errors for bad frames and files."""

from __future__ import annotations

import json
import re
import statistics
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from store import open_store
from store.errors import CheckpointError, DataError
from store.preprocess import Preprocess, frame_rng
from store.schema import condition
from unic import ContactEstimator, InputError
from unic.checkpoint import CHECKPOINT, read_checkpoint
from unic.infer import BACKENDS
from unic.model import ModelConfig
from unic.validate import load_validation, predict


@pytest.fixture(scope="module")
def val(tiny_store: Path, run: Path):
    """The validation frames with every modality present, as a robot program's frames are
    (a zero quaternion is refused; the store's drop-outs are tested as conditions)."""
    labels = read_checkpoint(run).train_config().labels
    frames = load_validation(open_store(tiny_store), labels)
    return frames.select(np.flatnonzero(np.logical_and.reduce(
        [p.numpy() for p in frames.present.values()])))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("cond", ["all", "no_tactile", "no_wrench_tactile"])
def test_estimator_gives_the_evaluation_map(run, val, backend, cond):
    est = ContactEstimator.load(run, backend=backend, warm_up=False)
    c = condition(cond)
    expected = predict(est.model, val, c)  # (F, M)
    x = {k: v.numpy() for k, v in val.inputs.items()}
    given = {k: None if k in c.removed else x[k] for k in ("rotation", "wrench", "tactile")}
    pred = est.predict(points=x["points"], sampled=True, **given)  # every frame is complete
    torch.testing.assert_close(torch.from_numpy(pred.affordance), expected, atol=1e-5, rtol=0)
    assert all((p == x["points"][b][pred.affordance[b] > 0]).all()
               for b, p in enumerate(pred.patches))
    assert pred.contact.tolist() == [len(p) > 0 for p in pred.patches]


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_max_pooled_model_gives_the_evaluation_map(run, est, val, backend, tmp_path):
    # Max pooling in the point cells is a scatter_reduce: every backend (the ONNX export,
    # tracing) must keep it. Both poolings have the same weights, so the header switches them.
    path = _with_meta(run, tmp_path, _set_model("point_pool", "max"))
    pooled = ContactEstimator.load(path, backend=backend, warm_up=False)
    assert pooled.model.cfg.point_pool == "max"
    x = {k: v.numpy() for k, v in val.inputs.items()}
    pred = pooled.predict(**x, sampled=True)
    expected = predict(pooled.model, val, condition("all"))
    torch.testing.assert_close(torch.from_numpy(pred.affordance), expected, atol=1e-5, rtol=0)
    mean = predict(est.model, val, condition("all"))  # the same run, mean-pooled
    assert (expected - mean).abs().max() > 1e-3  # the header did switch the pooling


def test_single_frame_and_batch_agree(est, val):
    x = {k: v[:2].numpy() for k, v in val.inputs.items()}
    batch = est.predict(**x, sampled=True)
    one = est.predict(**{k: v[1] for k, v in x.items()}, sampled=True)
    assert batch.affordance.shape == (2, 1024) and one.affordance.shape == (1, 1024)
    np.testing.assert_allclose(one.affordance[0], batch.affordance[1], atol=1e-5)


def test_rotation_sign_does_not_matter(est, val):
    x = {k: v[0].numpy() for k, v in val.inputs.items()}
    a = est.predict(**x, sampled=True)
    b = est.predict(**{**x, "rotation": -x["rotation"]}, sampled=True)
    np.testing.assert_array_equal(a.affordance, b.affordance)


@pytest.mark.parametrize(("change", "message"), [
    ({"points": np.zeros((512, 3))}, r"points: shape \(512, 3\), expected \(1024, 3\)"),
    ({"wrench": np.zeros(5)}, r"wrench: shape \(5,\), expected \(6,\)"),
    ({"tactile": np.zeros((2, 9, 7, 2))}, r"tactile: shape \(2, 9, 7, 2\), expected"),
    ({"wrench": np.array([0, 0, np.nan, 0, 0, 0])}, "wrench: contains NaN"),
    ({"points": np.full((1024, 3), np.inf)}, "points: contains NaN or infinity"),
    ({"rotation": np.array([0.0, 0, 0, 2])}, "rotation: not a unit quaternion"),
    ({"rotation": "abc"}, "rotation: not a numeric array"),
    ({"missing": ("sonar",)}, "unknown modality 'sonar'"),
    ({"sonar": np.zeros(3)}, "unknown modality 'sonar'"),
    ({"points": None}, "points: required"),
])
def test_bad_frames_raise_clear_errors(est, val, change, message):
    x = {k: v[0].numpy() for k, v in val.inputs.items()}
    with pytest.raises(InputError, match=message) as info:
        est.predict(**{**x, **change}, sampled=True)
    assert isinstance(info.value, ValueError) and isinstance(info.value, DataError)


def test_batch_inputs_must_share_the_batch_size(est, val):
    x = {k: v[:3].numpy() for k, v in val.inputs.items()}
    with pytest.raises(InputError, match=r"wrench: shape \(2, 6\), expected \(3, 6\)"):
        est.predict(**{**x, "wrench": x["wrench"][:2]}, sampled=True)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        ContactEstimator.load(tmp_path / "nothing.safetensors")
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        ContactEstimator.load(tmp_path)  # a folder without a checkpoint


def test_truncated_checkpoint(run, tmp_path):
    data = (run / CHECKPOINT).read_bytes()
    bad = tmp_path / CHECKPOINT
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or not a safetensors file"):
        ContactEstimator.load(bad)
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match=str(bad)):
        ContactEstimator.load(bad)


def test_foreign_safetensors_file(tmp_path):
    path = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(path))
    with pytest.raises(CheckpointError, match="not a UNIC checkpoint"):
        read_checkpoint(path)


def test_checkpoint_of_another_architecture(run, tmp_path):
    ckpt = read_checkpoint(run)
    with pytest.raises(CheckpointError, match=r"another architecture \(differs in model.width"):
        ContactEstimator.load(run, expected=ModelConfig(width=128))
    assert ContactEstimator.load(run, expected=ckpt.model_config(),
                                 warm_up=False).model.cfg.width == \
        ckpt.model_config().width
    meta = dict(ckpt.meta)
    meta["config"] = json.loads(json.dumps(meta["config"]))
    meta["config"]["model"]["tokens"] = 4  # header claims another config than the weights
    path = tmp_path / CHECKPOINT
    save_file(load_file(str(run / CHECKPOINT)), str(path), metadata={"unic": json.dumps(meta)})
    with pytest.raises(CheckpointError, match=r"weights do not fit the model .*wrong shape"):
        ContactEstimator.load(path)


def test_checkpoint_without_a_shape_table(run, tmp_path):
    path = _with_meta(run, tmp_path, lambda m: {k: v for k, v in m.items() if k != "shapes"})
    with pytest.raises(CheckpointError, match="no readable shape table"):
        ContactEstimator.load(path)


def test_a_checkpoint_older_than_a_config_key_reads_it_as_it_trained(run, tmp_path):
    from unic.checkpoint import LEGACY

    def older(meta):
        del meta["config"]["loss"]
        for key in LEGACY["model"]:
            del meta["config"]["model"][key]
        return meta

    path = _with_meta(run, tmp_path, older)
    cfg = read_checkpoint(path).train_config()
    assert cfg.loss == LEGACY["loss"]
    assert {k: getattr(cfg.model, k) for k in LEGACY["model"]} == LEGACY["model"]
    assert ContactEstimator.load(path, warm_up=False).model.cfg.missing == "mask_token"


def _with_meta(run: Path, tmp_path: Path, change) -> Path:
    """A copy of the run's checkpoint whose JSON header is ``change(meta)`` (weights kept)."""
    meta = json.loads(json.dumps(read_checkpoint(run).meta))
    path = tmp_path / CHECKPOINT
    header = change(meta)
    save_file(load_file(str(run / CHECKPOINT)), str(path),
              metadata={"unic": header if isinstance(header, str) else json.dumps(header)})
    return path


def _set_model(key: str, value):
    def change(meta):
        meta["config"]["model"][key] = value
        return meta
    return change


@pytest.mark.parametrize(("key", "value", "problem"), [
    ("width", 1_000_000_000, "model: width = 1000000000 is outside 1 to 4096"),
    ("tokens", 10**7, "model: tokens = 10000000 is outside 1 to 1024"),
    ("trunk_layers", 10**6, "model: trunk_layers = 1000000 is outside 1 to 64"),
    ("pointnet", [64, 10**8], "model: pointnet = (64, 100000000) is outside 1 to 4096"),
    ("head_hidden", [64] * 1000, "model: head_hidden = (64, 64"),
])
def test_declared_model_sizes_are_checked_before_anything_is_built(run, tmp_path, key, value,
                                                                   problem, monkeypatch):
    import unic.checkpoint

    built = []
    monkeypatch.setattr(unic.checkpoint, "UNIC", lambda *a: built.append(a))
    path = _with_meta(run, tmp_path, _set_model(key, value))
    with pytest.raises(CheckpointError, match=re.escape(f"{path}: config unreadable ({path} "
                                                        f"config: {problem}")):
        ContactEstimator.load(path)
    assert not built  # refused before any model (meta device included) was made


def test_a_shape_table_past_the_limits_is_refused(run, tmp_path):
    def huge(meta):
        meta["shapes"]["points"] = [10**6, 10**6, 3]
        return meta

    with pytest.raises(CheckpointError, match=r"shape of points \[1000000, 1000000, 3\] is "
                                              "outside the limits"):
        ContactEstimator.load(_with_meta(run, tmp_path, huge))


def test_a_model_the_weights_do_not_hold_is_refused_without_allocating_it(run, tmp_path):
    # within the limits, yet 64x the weights the file holds: found on the meta device
    path = _with_meta(run, tmp_path, _set_model("width", 4096))
    with pytest.raises(CheckpointError, match="weights do not fit the model"):
        ContactEstimator.load(path)


@pytest.mark.parametrize(("header", "problem"), [
    (lambda meta: json.dumps(meta)[:-1] + ', "x": ' + "[" * 100_000 + "]" * 100_000 + "}",
     "nests 100001 levels deep, more than 16"),
    (lambda meta: json.dumps({**meta, "pad": "x" * (2 << 20)}), "bytes, more than 1048576"),
])
def test_an_oversized_or_deeply_nested_header_is_refused(run, tmp_path, header, problem):
    path = _with_meta(run, tmp_path, header)
    with pytest.raises(CheckpointError, match=re.escape(problem)):
        read_checkpoint(path)



# ----------------------------------------------------------------------------- raw inputs


def _raw_frames(recording: Path, count: int) -> tuple[str, list[tuple[int, np.ndarray]]]:
    """The episode id and the first ``count`` raw clouds (stamp ns, (N, 3)) of the first
    recording in ``recording``, as its MCAP file holds them."""
    from ingest.config import IngestConfig
    from ingest.decoders import cloud_columns, stamp_ns
    from ingest.reader import read_recording

    rec = read_recording(sorted(recording.glob("*.mcap"))[0], "mcap", IngestConfig())
    clouds = [(stamp_ns(m.msg), np.stack(cloud_columns(m.msg), 1))
              for m in rec.messages["points"][:count]]
    return rec.metadata["episode_id"], clouds


def test_raw_clouds_of_any_size_give_the_stored_frames_maps(est, tiny_recording, tiny_store):
    episode, clouds = _raw_frames(tiny_recording, 3)
    stored = open_store(tiny_store).frames(episodes=[episode])
    seed = est.preprocess.sampling.seed
    junk = np.random.default_rng(0).uniform(0.3, 3, (5000, 3)).astype(np.float32)  # x > box
    junk[:100] = np.nan
    junk[100:200] = 0.0  # how drivers mark a pixel without a return
    sizes = set()
    for stamp, cloud in clouds:
        i = int(np.flatnonzero(stored.time_ns == stamp)[0])
        x = {k: stored.values[k][i] if stored.present[k][i] else None
             for k in ("rotation", "wrench", "tactile")}
        expected = est.predict(points=stored.values["points"][i], sampled=True, **x)
        inside = est.crop(cloud)
        for raw in (cloud, np.concatenate([junk, cloud]), inside):  # three sizes, one crop
            sizes.add(len(raw))
            pred = est.predict(points=raw, rng=frame_rng(seed, episode, stamp), **x)
            np.testing.assert_array_equal(pred.points[0], stored.values["points"][i])
            np.testing.assert_allclose(pred.affordance, expected.affordance, atol=1e-5, rtol=0)
    assert len(sizes) == 3 * len(clouds)
    assert est.preprocess_source == "checkpoint"


def test_a_raw_cloud_with_too_few_points_in_the_crop_is_refused(est):
    far = np.full((5000, 3), 2.0, np.float32)  # all outside the box
    with pytest.raises(InputError, match=r"points: 0 points inside the crop box .* fewer than 32"):
        est.predict(points=far)
    with pytest.raises(InputError, match=r"points: shape \(7, 2\), expected \(N, 3\)"):
        est.predict(points=np.zeros((7, 2)))


def test_the_patch_in_another_frame(est, val):
    x = {k: v[0].numpy() for k, v in val.inputs.items()}
    angle = 0.7
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    T[:3, 3] = [0.4, -0.1, 0.9]
    camera = est.predict(**x, sampled=True)
    base = est.predict(**x, sampled=True, transform=T)
    np.testing.assert_array_equal(base.affordance, camera.affordance)
    for a, b in zip(camera.patches, base.patches, strict=True):
        np.testing.assert_allclose(b, a @ T[:3, :3].T + T[:3, 3], atol=1e-6)
    np.testing.assert_allclose(base.points[0], camera.points[0] @ T[:3, :3].T + T[:3, 3],
                               atol=1e-6)
    with pytest.raises(InputError, match="transform: not a rigid transform"):
        est.predict(**x, sampled=True, transform=np.diag([2.0, 1, 1, 1]))
    with pytest.raises(InputError, match=r"transform: shape \(3, 3\)"):
        est.predict(**x, sampled=True, transform=np.eye(3))


def test_the_first_call_after_load_is_as_fast_as_the_others(run, tiny_recording):
    _, clouds = _raw_frames(tiny_recording, 1)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # two threads on two shared cores measure the neighbours
    try:
        est = ContactEstimator.load(run)
        frame = {"points": clouds[0][1], "rotation": [0.0, 0.0, 0.0, 1.0], "wrench": np.zeros(6),
                 "tactile": np.zeros(est.model.shapes["tactile"])}
        times = []
        for _ in range(30):  # CPU time: a shared machine's other work does not count
            tic = time.process_time()
            est.predict(**frame)
            times.append(time.process_time() - tic)
    finally:
        torch.set_num_threads(threads)
    assert times[0] <= 3 * statistics.median(times[1:]), [round(t * 1e3, 2) for t in times]


def test_preprocessing_of_a_checkpoint_older_than_the_key(run, tiny_store, tmp_path):
    assert read_checkpoint(run).meta["preprocess"]["crop"]["z"] == [0.15, 0.85]

    def older(meta, store=None):  # written before the checkpoint held its preprocessing
        del meta["preprocess"]
        if store is not None:
            meta["store"]["path"] = store
        return meta

    path = _with_meta(run, tmp_path, older)
    pre, source = read_checkpoint(path).preprocess()
    assert source == "store" and pre == ContactEstimator.load(run, warm_up=False).preprocess
    path = _with_meta(run, tmp_path, lambda m: older(m, str(tmp_path / "gone")))
    assert read_checkpoint(path).preprocess() == (Preprocess(), "defaults")
