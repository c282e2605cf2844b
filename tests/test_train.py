"""Training on the tiny store: every method learns, runs resume exactly, torchrun works."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
import torch
from safetensors.torch import load_file

from ingest import ingest, load_ingest_config
from store import open_store
from store.errors import CheckpointError, ConfigError, DataError
from store.schema import SUBSETS
from unic.checkpoint import CHECKPOINT, build_model, read_checkpoint
from unic.config import METHODS, load_train_config, parse_overrides, resolve, shadowed
from unic.data import load_frames
from unic.device import resolve_device
from unic.infer import ContactEstimator
from unic.train import EpochEvent, run_dir, train_runs
from unic.validate import evaluate_frames, evaluate_grid, load_validation

TINY = load_train_config("tiny")


@pytest.fixture(scope="module")
def runs(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("runs")
    results = train_runs(tiny_store, list(METHODS), [0], out, TINY)
    return out, {r.method: r for r in results}


@pytest.mark.parametrize("method", list(METHODS))
def test_every_method_trains_and_its_loss_falls(runs, method):
    out, results = runs
    r = results[method]
    assert len(r.losses) == TINY.epochs
    assert r.losses[-1] < 0.5 * r.losses[0], r.losses
    folder = run_dir(out, method, 0)
    assert r.run_dir == folder
    for name in ("config.json", CHECKPOINT, "log.parquet", "loss.parquet", "summary.parquet"):
        assert (folder / name).is_file(), name
    config = json.loads((folder / "config.json").read_text())
    assert config["method"] == method and config["seed"] == 0
    assert config["store"]["version"] == open_store(config["store"]["path"]).version
    assert {"git_commit", "packages"} <= set(config["provenance"])
    log = pl.read_parquet(folder / "log.parquet")
    assert log.columns == ["epoch", "step", "objects", "subset", "condition", "metric", "value",
                           "n_frames", "split"]
    assert sorted(set(log["epoch"])) == [6, 12]  # val_every = 6
    train_rows = log.filter(pl.col("split") == "train")  # the learning curves' train side
    assert set(train_rows["condition"]) == {"all"}  # every modality
    seen = train_rows["objects"] == "seen"
    assert train_rows.filter(seen)["n_frames"].sum() > 0  # training frames are seen objects
    assert train_rows.filter(~seen)["n_frames"].sum() == 0
    assert r.summary["validations"].max() == TINY.val_last_k


def test_baselines_get_their_own_metric_grid(runs):
    _, results = runs
    conditions = {m: set(r.summary["condition"]) for m, r in results.items()}
    assert conditions["unic"] == {"all", "no_rotation", "no_tactile", "no_wrench",
                                  "no_wrench_tactile"}
    assert conditions["visual"] == {"all", "no_rotation"}  # nothing else to remove
    assert "noncontact_mae" not in set(results["e2e"].summary["metric"])
    assert set(results["unic"].summary["subset"]) == set(SUBSETS)


def test_validation_grid_and_frames_agree(runs, tiny_store):
    out, _ = runs
    est = ContactEstimator.load(run_dir(out, "unic", 0))
    val = load_validation(open_store(tiny_store), TINY.labels)
    grid = evaluate_grid(est.model, val)
    frames = evaluate_frames(est.model, val)
    assert len(frames) == 5 * len(val)
    row = grid.filter((pl.col("objects") == "seen") & (pl.col("subset") == "all_contact")
                      & (pl.col("condition") == "all") & (pl.col("metric") == "chamfer_mm"))
    picked = frames.filter((pl.col("objects") == "seen") & pl.col("all_contact")
                           & (pl.col("condition") == "all"))["chamfer_mm"].drop_nans()
    assert row["n_frames"][0] == len(picked)
    assert row["value"][0] == pytest.approx(picked.mean(), rel=1e-5)


def test_resume_gives_the_uninterrupted_result(tiny_store, tmp_path):
    cfg = load_train_config("tiny", overrides={"epochs": 4, "val_every": 2})
    train_runs(tiny_store, ["unic"], [1], tmp_path / "a", cfg)

    class StopError(Exception):
        pass

    def stop(event: EpochEvent) -> None:
        if event.epoch == 3:
            raise StopError

    with pytest.raises(StopError):
        train_runs(tiny_store, ["unic"], [1], tmp_path / "b", cfg, on_epoch=stop)
    with pytest.raises(ConfigError, match="run exists; resume it"):
        train_runs(tiny_store, ["unic"], [1], tmp_path / "b", cfg)
    train_runs(tiny_store, ["unic"], [1], tmp_path / "b", cfg, resume=True)
    a, b = run_dir(tmp_path / "a", "unic", 1), run_dir(tmp_path / "b", "unic", 1)
    config = json.loads((b / "config.json").read_text())
    assert [p["git_commit"] for p in config["provenance_earlier"]] == \
        [config["provenance"]["git_commit"]]  # the stopped process's record is kept
    assert "provenance_earlier" not in json.loads((a / "config.json").read_text())
    wa, wb = load_file(str(a / CHECKPOINT)), load_file(str(b / CHECKPOINT))
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa), "weights differ after resume"
    la, lb = pl.read_parquet(a / "log.parquet"), pl.read_parquet(b / "log.parquet")
    assert la.equals(lb)
    assert pl.read_parquet(a / "loss.parquet")["loss"].to_list() == \
        pl.read_parquet(b / "loss.parquet")["loss"].to_list()


def test_resume_refuses_another_config(runs, tiny_store):
    out, _ = runs
    other = load_train_config("tiny", overrides={"lr": 1e-3, "model": {"width": 32}})
    with pytest.raises(CheckpointError, match=r"another config \(differs in config.lr, "
                                              r"config.model.width\)"):
        train_runs(tiny_store, ["unic"], [0], out, other, resume=True)


def test_every_run_is_checked_before_any_trains(tiny_store, tmp_path):
    debug = load_train_config("tiny", overrides={"debug": True})
    out = tmp_path / "runs"
    train_runs(tiny_store, ["visual"], [0], out, debug)
    with pytest.raises(ConfigError, match=r"visual/seed0: run exists; resume it"):
        train_runs(tiny_store, ["unic", "visual"], [0], out, debug)
    other = load_train_config("tiny", overrides={"debug": True, "lr": 1e-3})
    with pytest.raises(CheckpointError, match=r"visual/seed0/checkpoint.safetensors: "
                                              r"checkpoint is of another config"):
        train_runs(tiny_store, ["unic", "visual"], [0], out, other, resume=True)
    with pytest.raises(ConfigError, match=r"^seed 1 is given twice$"):
        train_runs(tiny_store, ["unic"], [1, 2, 1], out, debug)
    with pytest.raises(ConfigError, match=r"^method unic is given twice$"):
        train_runs(tiny_store, ["unic", "unic"], [1], out, debug)
    assert [p.name for p in out.iterdir() if p.is_dir()] == ["visual"]  # nothing else trained


def test_finished_run_resumes_to_its_result(runs, tiny_store):
    out, results = runs
    elsewhere = load_train_config("tiny", overrides={"device": "cpu", "threads": 1,
                                                     "val_batch_size": 7})
    record = (run_dir(out, "visual", 0) / "config.json").read_bytes()
    again = train_runs(tiny_store, ["visual"], [0], out, elsewhere, resume=True)
    assert (run_dir(out, "visual", 0) / "config.json").read_bytes() == record
    assert again[0].losses == results["visual"].losses
    assert again[0].summary.equals(results["visual"].summary)


def test_debug_shrinks_a_run(tiny_store, tmp_path):
    cfg = load_train_config("bench", overrides={"debug": True, "batch_size": 4})
    assert resolve(cfg, "unic").epochs == 2
    train_runs(tiny_store, ["visual"], [0], tmp_path, cfg)
    loss = pl.read_parquet(run_dir(tmp_path, "visual", 0) / "loss.parquet")
    assert loss["step"].to_list() == [3, 6]


def test_a_method_keeps_the_keys_that_define_it_and_says_so(tiny_store, tmp_path, caplog):
    cfg = load_train_config("tiny", overrides={
        "debug": True, "model": {"modalities": ["points", "rotation", "wrench"],
                                 "mask_ratio": 0.0}})
    assert shadowed(cfg, "visual") == ["model.modalities"]
    assert shadowed(cfg, "unic_nomask") == []  # it sets mask_ratio to the same 0
    assert shadowed(cfg, "unic") == [] and shadowed(TINY, "visual") == []
    with caplog.at_level("WARNING", logger="unic.train"):
        train_runs(tiny_store, ["visual"], [0], tmp_path, cfg)
    assert "method visual sets model.modalities itself" in caplog.text
    config = json.loads((run_dir(tmp_path, "visual", 0) / "config.json").read_text())
    assert config["config"]["model"]["modalities"] == ["points", "rotation"]


def test_torchrun_two_processes(tiny_store, tmp_path):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
           "2", "-m", "unic_platform", "train", "--store", str(tiny_store), "--out", str(tmp_path),
           "--method", "unic", "--preset", "tiny", "--debug", "--no-progress"]
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}  # a rank that aborts prints its stacks
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    # the ranks' own output comes first, torchrun's report of their exit codes after it
    assert done.returncode == 0, f"{done.stderr[:3000]}\n...\n{done.stderr[-1500:]}"
    folder = run_dir(tmp_path, "unic", 0)
    loss = pl.read_parquet(folder / "loss.parquet")
    assert loss["epoch"].to_list() == [1, 2]
    assert (folder / CHECKPOINT).is_file() and (folder / "summary.parquet").is_file()
    log = (tmp_path / "train.log").read_text()  # written by rank 0 alone
    assert log.count("unic seed 0 epoch 2: loss") == 1 and "validation:" in log


def test_config_errors_name_the_problem(tiny_store, tmp_path):
    with pytest.raises(ConfigError, match=r"unknown key 'model\.depth'"):
        load_train_config(overrides={"model": {"depth": 3}})
    with pytest.raises(ConfigError, match="unknown train preset 'huge'"):
        load_train_config("huge")
    with pytest.raises(ConfigError, match="mask_ratio and modality_dropout must lie in"):
        load_train_config(overrides=parse_overrides(["model.mask_ratio=1.5"]))
    with pytest.raises(ConfigError, match="unknown method 'gpt'"):
        train_runs(tiny_store, ["gpt"], [0], tmp_path, TINY)
    with pytest.raises(ConfigError, match=r"^seed -1 is outside 0 to 2\^63 - 1$"):
        train_runs(tiny_store, ["visual"], [0, -1], tmp_path, TINY)
    assert not any(tmp_path.iterdir())  # refused before any run folder was made
    assert parse_overrides(["model.width=32", "device=cpu", "betas=[0.9, 0.95]"]) == \
        {"model": {"width": 32}, "device": "cpu", "betas": [0.9, 0.95]}
    with pytest.raises(ConfigError, match="'model' was already set to a value"):
        parse_overrides(["model=1", "model.width=32"])


def test_devices_resolve_per_process(monkeypatch):
    with pytest.raises(ConfigError, match="unknown device 'gpu'"):
        resolve_device("gpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ConfigError, match="CUDA is not available"):
        resolve_device("cuda:0")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "1")
    assert resolve_device("auto") == resolve_device("cuda") == torch.device("cuda:1")
    assert resolve_device("cuda:0") == torch.device("cuda:0")  # an explicit GPU is kept


def test_augmentation_moves_each_cloud_rigidly_with_its_targets():
    from unic.data import AugmentConfig, Batch, augment
    from unic.heads import RegressionHead
    from unic.model import ModelConfig

    gen = torch.Generator().manual_seed(3)
    points = torch.rand(6, 200, 3, dtype=torch.float64)
    targets = points[:, :16].clone()
    targets[4:] = 0  # frames without contact: the paper's zeros
    tcp = points[:, 0] + 0.05  # the TCP readout's target, beside the cloud
    batch = Batch({"points": points.clone()}, {}, torch.zeros(6, 200),
                  {"targets": targets, "tcp": tcp.clone()})
    head = RegressionHead(ModelConfig(head="regression"))
    augment(batch, head, AugmentConfig(rotation_deg=30.0, translation=0.05), gen)
    moved = batch.inputs["points"]
    assert (moved - points).abs().max() > 1e-3  # it moved
    diff = lambda x: x[:, :, None] - x[:, None]  # noqa: E731 (B, M, M, 3)
    torch.testing.assert_close(diff(moved).norm(dim=-1), diff(points).norm(dim=-1))
    torch.testing.assert_close((moved - batch.targets["tcp"][:, None]).norm(dim=-1),
                               (points - tcp[:, None]).norm(dim=-1))  # the TCP moved with it
    torch.testing.assert_close(batch.targets["targets"][:4], moved[:4, :16])
    assert (batch.targets["targets"][4:] == 0).all()  # no contact stays at the origin
    shift = moved.mean(1) - points.mean(1)
    assert shift.abs().max() <= 0.05 + 1e-9  # centroid moves by the translation only


def test_gel_augmentation_shifts_scales_and_noises_each_finger_alone():
    from unic.data import AugmentConfig, Batch, augment
    from unic.heads import SamplingHead
    from unic.model import ModelConfig

    field = torch.zeros(8, 2, 7, 9, 2, dtype=torch.float64)
    field[:, :, 3, 4] = torch.tensor([0.6, -0.3], dtype=torch.float64)  # one pressed marker
    points = torch.rand(8, 50, 3, dtype=torch.float64)
    head = SamplingHead(ModelConfig())

    def run(**gels: float) -> torch.Tensor:
        batch = Batch({"points": points.clone(), "tactile": field.clone()}, {},
                      torch.zeros(8, 50), {})
        off = {"tactile_gain": 0.0, "tactile_shift": 0.0, "tactile_noise": 0.0}
        augment(batch, head, AugmentConfig(rotation_deg=0, translation=0, **{**off, **gels}),
                torch.Generator().manual_seed(1))
        assert torch.equal(batch.inputs["points"], points)  # the cloud stays where it was
        return batch.inputs["tactile"]

    shifted = run(tactile_shift=0.5)
    moved = (shifted[..., 0] != 0).flatten(2).sum(-1)  # markers the displacement spreads to
    assert (moved > 1).all()  # a sub-pitch shift spreads it over the neighbours
    torch.testing.assert_close(shifted.sum((2, 3)), field.sum((2, 3)))  # and keeps its sum
    assert shifted[:, 0].ne(shifted[:, 1]).any()  # each finger its own shift

    scale = run(tactile_gain=0.2)[:, :, 3, 4, 0] / 0.6  # (B, fingers)
    torch.testing.assert_close(run(tactile_gain=0.2), field * scale[:, :, None, None, None])
    assert 0.02 < scale.std() < 0.5 and scale[:, 0].ne(scale[:, 1]).all()

    noise = run(tactile_noise=0.05) - field
    assert 0.04 < noise.std() < 0.06
    torch.testing.assert_close(run(tactile_noise=0.05), noise + field)  # seeded: repeatable
    with pytest.raises(ValueError, match="tactile_gain"):
        AugmentConfig(tactile_noise=-0.1)


def test_the_tcp_readout_trains_where_the_store_has_the_pose(tiny_store, tiny_recording,
                                                            tmp_path):
    cfg = load_train_config("tiny", overrides={"model": {"tcp_aux": 0.5}})
    train_runs(tiny_store, ["unic"], [0], tmp_path / "runs", cfg)
    ckpt = read_checkpoint(run_dir(tmp_path / "runs", "unic", 0))
    model = build_model(ckpt)
    assert model.tcp_readout is not None and ckpt.train_config().model.tcp_aux == 0.5
    assert torch.isfinite(model.tcp_readout.weight).all()
    from bench.tcp_readout import table

    rows = table(tmp_path / "runs", 50)  # what the benchmark reports of such a run
    assert rows["split"][0] == "train" and "val" in rows["split"].to_list()
    assert 40 <= rows["frames"][0] <= 50 and (rows["mean_mm"] > 0).all()
    bare = tmp_path / "no-pose"  # a rig logged without a calibrated camera pose
    ingest([tiny_recording], bare, load_ingest_config(
        overrides={"modalities": ["points", "rotation", "wrench", "tactile"]}), workers=1)
    with pytest.raises(DataError, match=r"no-pose.*tcp_aux needs the TCP pose"):
        load_frames(open_store(bare), "train", cfg.labels, [cfg.model])


def test_resume_refuses_a_changed_store_version_unless_allowed(tiny_store, tmp_path,
                                                              synthetic_episode):
    store = tmp_path / "store"
    shutil.copytree(tiny_store, store, symlinks=True)
    cfg = load_train_config("tiny", overrides={"epochs": 2, "val_every": 2, "debug": True})

    class StopError(Exception):
        pass

    def stop(event: EpochEvent) -> None:
        raise StopError

    with pytest.raises(StopError):
        train_runs(store, ["visual"], [0], tmp_path / "runs", cfg, on_epoch=stop)
    report = ingest([synthetic_episode(tmp_path, "extra")], store, load_ingest_config(),
                    workers=1)
    assert report.version == 2
    folder = run_dir(tmp_path / "runs", "visual", 0)
    with pytest.raises(ConfigError, match=r"run was trained on store version 1 .*, the store "
                                          r"is now at version 2 .*--allow-new-data"):
        train_runs(store, ["visual"], [0], tmp_path / "runs", cfg, resume=True)
    train_runs(store, ["visual"], [0], tmp_path / "runs", cfg, resume=True,
               allow_new_data=True)
    recorded = json.loads((folder / "config.json").read_text())["store"]
    assert recorded["version"] == 2
    assert [e["version"] for e in recorded["earlier"]] == [1]
    assert read_checkpoint(folder / CHECKPOINT).meta["store"] == recorded
