"""`unic evaluate` on real runs: the results contract, the paper's aggregation, timing, replays."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from evaluate.replay import EpisodeReplay, write_replay
from evaluate.runner import NO_MAP, _complete_frame, evaluate_runs, find_runs
from reports import load_results, render_report
from store import open_store
from store.contract import FT_MOUNT, Mount
from store.errors import ConfigError, DataError
from tests.conftest import DEBUG_SEEDS as SEEDS
from unic.checkpoint import build_model, read_checkpoint
from unic.config import METHODS, load_train_config
from unic.validate import conditions_for, evaluate_grid, load_validation


@pytest.fixture(scope="module")
def results(debug_runs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return evaluate_runs(debug_runs, tmp_path_factory.mktemp("results") / "res", timing_passes=3,
                         replay_methods=("unic", "e2e"))


def test_results_folder_follows_the_contract_and_renders(results, tmp_path):
    loaded = load_results(results)  # the report's reader checks every file and column
    assert set(loaded.methods) == set(METHODS) and loaded.seeds == SEEDS
    written = render_report(results, tmp_path / "report")
    assert {p.name for p in written} == {"report.md", "report.tex", "report.html",
                                         "degradation.png", "learning_curves.png"}
    assert loaded.curves is not None and set(loaded.curves["split"]) == {"train", "val"}
    assert "Learning curves" in (tmp_path / "report" / "report.md").read_text()


def test_validation_rows_are_the_mean_of_each_runs_last_validations(debug_runs, results):
    metrics = pl.read_parquet(results / "metrics.parquet")
    for run in find_runs(debug_runs):
        log = pl.read_parquet(run.folder / "log.parquet").filter(pl.col("split") == "val")
        last = sorted(log["epoch"].unique())[-run.protocol["val_last_k"]:]
        expected = (log.filter(pl.col("epoch").is_in(last) & pl.col("value").is_not_nan())
                    .group_by("objects", "subset", "condition", "metric")
                    .agg(pl.col("value").mean()))
        mine = metrics.filter((pl.col("method") == run.method) & (pl.col("seed") == run.seed)
                              & (pl.col("source") == "validation"))
        joined = expected.join(mine, on=["objects", "subset", "condition", "metric"])
        assert len(joined) == len(expected) > 0
        np.testing.assert_allclose(joined["value"], joined["value_right"], rtol=1e-6)
    summary = pl.read_parquet(results / "summary.parquet")
    cell = summary.filter((pl.col("method") == "unic") & (pl.col("condition") == "all")
                          & (pl.col("metric") == "chamfer_mm") & (pl.col("objects") == "unseen"))
    per_seed = metrics.filter((pl.col("method") == "unic") & (pl.col("condition") == "all")
                              & (pl.col("metric") == "chamfer_mm")
                              & (pl.col("objects") == "unseen")
                              & (pl.col("source") == "validation"))["value"]
    assert cell["n_seeds"][0] == len(SEEDS)
    assert cell["mean"][0] == pytest.approx(per_seed.mean())
    assert cell["std"][0] == pytest.approx(per_seed.std(ddof=1))


def test_final_rows_equal_the_checkpoints_grid(debug_runs, results, tiny_store):
    run = next(r for r in find_runs(debug_runs) if r.method == "unic_nomask" and r.seed == 1)
    model = build_model(read_checkpoint(run.folder))
    grid = evaluate_grid(model, load_validation(open_store(tiny_store),
                                                load_train_config("tiny").labels))
    final = pl.read_parquet(results / "metrics.parquet").filter(
        (pl.col("method") == "unic_nomask") & (pl.col("seed") == 1)
        & (pl.col("source") == "final"))
    joined = grid.join(final, on=["objects", "subset", "condition", "metric"])
    assert len(joined) == len(grid)
    np.testing.assert_allclose(joined["value"], joined["value_right"], rtol=1e-5)


def test_timing_has_every_condition_a_method_can_lose(results):
    timing = pl.read_parquet(results / "timing.parquet")
    assert (timing["mean_ms"] > 0).all() and (timing["points"] == 1024).all()
    assert timing["device"].str.starts_with("CPU").all()
    by_method = {m: set(g["condition"]) for (m,), g in timing.group_by("method")}
    assert len(by_method["unic"]) == 5
    assert by_method["visual"] == {"all", "no_rotation"}


def _views(reader: RrdReader) -> dict[str, tuple[str, str]]:
    """The default blueprint's views: name -> (class, origin)."""
    views = {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:class_identifier" in batch.schema.names:
            (cls,), (name,), (origin,) = (batch.column(f"ViewBlueprint:{c}").to_pylist()[0] for c in
                                          ("class_identifier", "display_name", "space_origin"))
            views[name] = (cls, origin)
    return views


def test_replays_read_back_with_the_predicted_and_true_maps(results, tiny_store):
    replays = sorted((results / "replays").glob("unic-*.rrd"))
    assert replays
    store = open_store(tiny_store)
    for path in replays:
        episode = path.stem.removeprefix("unic-")
        frames = store.frames(episodes=[episode])
        reader = RrdReader(path)
        rows: dict[str, int] = {}
        clouds: dict[int, np.ndarray] = {}
        values: dict[int, np.ndarray] = {}
        axes: dict[str, list[int]] = {}
        for chunk in reader.stream():
            batch = chunk.to_record_batch()
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
            if "ViewCoordinates:xyz" in batch.schema.names:
                axes[chunk.entity_path] = batch.column("ViewCoordinates:xyz").to_pylist()[0][0]
            if chunk.entity_path == "/true/cloud":
                for frame, pos, value in zip(batch.column("frame").to_pylist(),
                                             batch.column("Points3D:positions"),
                                             batch.column("affordance"), strict=True):
                    clouds[frame] = np.asarray(pos.values.flatten()).reshape(-1, 3)
                    values[frame] = np.asarray(value.values)
        for entity in ("/predicted/cloud", "/true/cloud", "/predicted/patch",
                       "/true/annotation", "/tactile/left", "/tactile/right"):
            assert rows[entity] == len(frames), (path.name, entity)
        present = int(frames.present["wrench"].sum())
        for series in ("force/x", "force/z", "torque/x", "torque/z"):
            assert rows[f"/wrench/{series}"] == present + 1  # + its static series name
        assert "/metrics/chamfer_mm" in rows or "/metrics/noncontact_mae" in rows
        np.testing.assert_array_equal(clouds[0], frames.values["points"][0])
        # each point keeps its affordance value (the label of the true map) beside its colour
        labels = load_validation(store, load_train_config("tiny").labels)
        first = np.flatnonzero((labels.episode_id == episode) & (labels.frame_index == 0))[0]
        np.testing.assert_allclose(values[0], labels.labels[first].numpy(), atol=1e-6)
        optical = [d.value for d in rr.components.ViewCoordinates.RDF.coordinates]
        assert axes["/predicted"] == axes["/true"] == optical  # x right, y down, z forward
        assert "/predicted/tcp" in rows  # the store has the TCP pose: the gripper is placed
        views = _views(reader)
        assert views["force (N)"] == ("TimeSeries", "/wrench/force")
        assert views["torque (N·m)"] == ("TimeSeries", "/wrench/torque")
        verified = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify",
                                   str(path)], capture_output=True, text=True, timeout=120)
        assert verified.returncode == 0 and "without error" in verified.stderr + verified.stdout


def _sensor_placement(path: Path) -> dict[str, list[float]]:
    """The F/T sensor's static transform in a replay: translation and quaternion, as logged."""
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/predicted/tcp/sensor":
            batch = chunk.to_record_batch()
            return {n.split(":")[1]: batch.column(n).to_pylist()[0][0]
                    for n in batch.schema.names if n.startswith("Transform3D:")}
    raise AssertionError(f"{path}: no sensor frame")


def test_replays_draw_the_wrench_where_the_stores_rig_mounts_its_sensor(results, tiny_store,
                                                                        tmp_path):
    store = open_store(tiny_store)
    assert store.ft_mount == FT_MOUNT  # the simulated rig's
    path = sorted((results / "replays").glob("unic-*.rrd"))[0]
    placed = _sensor_placement(path)
    np.testing.assert_allclose(placed["translation"], FT_MOUNT.translation, atol=1e-7)
    np.testing.assert_allclose(placed["quaternion"], FT_MOUNT.rotation, atol=1e-7)
    # another rig's mount: 12 cm behind the TCP, turned a quarter about the tool's z
    mount = Mount((0.0, 0.01, -0.12), (0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)))
    f = store.frames(episodes=[path.stem.removeprefix("unic-")])
    zeros = np.zeros(f.values["points"].shape[:2], np.float32)
    replay = EpisodeReplay("ep", "unic", f.time_ns, f.values["points"], zeros, zeros,
                           [np.zeros((0, 3))] * len(f), f.values["wrench"], f.values["tactile"],
                           {}, tcp_pose=f.values["tcp_pose"], ft_mount=mount)
    placed = _sensor_placement(write_replay(tmp_path / "other-rig.rrd", replay))
    np.testing.assert_allclose(placed["translation"], mount.translation, atol=1e-7)
    np.testing.assert_allclose(placed["quaternion"], mount.rotation, atol=1e-7)


def test_the_replayed_patch_follows_the_models_patch_threshold(tiny_store, tmp_path):
    store = open_store(tiny_store)
    f = store.frames(episodes=[store.episodes["episode_id"][0]])
    predicted = np.full(f.values["points"].shape[:2], 0.3, np.float32)  # (F, M)
    predicted[:, :5] = 0.8  # five points above a threshold of 0.5

    def patch_sizes(threshold: float) -> list[int]:
        replay = EpisodeReplay("ep", "unic", f.time_ns, f.values["points"], predicted,
                               -np.ones_like(predicted), [np.zeros((0, 3))] * len(f),
                               f.values["wrench"], f.values["tactile"], {},
                               patch_threshold=threshold)
        path = write_replay(tmp_path / f"t{threshold}.rrd", replay)
        return [len(p) for chunk in RrdReader(path).stream()
                if chunk.entity_path == "/predicted/patch"
                for p in chunk.to_record_batch().column("Points3D:positions")]

    assert patch_sizes(0.5) == [5] * len(f)
    assert patch_sizes(0.0) == [f.values["points"].shape[1]] * len(f)


def test_a_method_without_a_map_has_no_replay_and_says_why(results):
    summary = json.loads((results / "evaluation.json").read_text())
    assert summary["replays_skipped"] == {"e2e": NO_MAP}
    assert not list((results / "replays").glob("e2e-*"))


def test_an_unknown_replay_method_is_refused_before_any_work(debug_runs, tmp_path):
    with pytest.raises(ConfigError, match=r"no runs of 'magic' to replay \(trained: .*unic"):
        evaluate_runs(debug_runs, tmp_path / "res", replay_methods=["magic"])
    assert not (tmp_path / "res").exists()


def _copy(runs: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "runs"
    shutil.copytree(runs, dst)
    return dst


def test_inference_is_timed_on_a_frame_with_every_modality_of_the_model(tiny_store):
    val = load_validation(open_store(tiny_store), load_train_config("tiny").labels)
    paper = ("points", "rotation", "wrench", "tactile")
    complete = np.flatnonzero(np.logical_and.reduce([val.present[m].numpy() for m in paper]))
    first, second = complete[:2]
    val.present["rotation"][first] = False  # it lost its rotation: a zero quaternion
    frame = _complete_frame(val, paper)
    np.testing.assert_array_equal(frame["rotation"], val.inputs["rotation"][second].numpy())
    assert set(frame) == set(paper)
    val.present["tcp_pose"][:] = False  # a rig without a calibrated TCP pose
    val.present["tactile"][:] = False  # nor gels: a visual model is still timed
    assert set(_complete_frame(val, ("points", "rotation"))) == {"points", "rotation"}
    val.present["wrench"][:] = False
    with pytest.raises(DataError, match=r"no validation frame has every modality of the model "
                                        r"\(points, rotation, wrench\) present"):
        _complete_frame(val, ("points", "rotation", "wrench"))


def test_timing_records_the_threads_a_frame_ran_on(est, tiny_store):
    import torch

    from evaluate.timing import time_conditions

    val = load_validation(open_store(tiny_store), load_train_config("tiny").labels)
    frame = _complete_frame(val, est.modalities)
    before = torch.get_num_threads()
    torch.set_num_threads(2)  # torch's count is not the one-thread session's of a frame
    try:
        rows = time_conditions(est, frame, "unic", passes=1)
    finally:
        torch.set_num_threads(before)
    assert est.backend == "onnx" and rows["threads"].to_list() == [est.threads] * len(rows) == \
        [1] * len(rows)


def test_runs_on_a_store_without_gels_are_evaluated_and_replayed(tiny_recording, tmp_path):
    from ingest import ingest, load_ingest_config
    from unic.train import train_runs

    inputs = ["points", "rotation", "wrench"]
    store = tmp_path / "no-gels"  # a rig without tactile sensors (nor a calibrated TCP pose)
    assert ingest([tiny_recording], store, load_ingest_config(overrides={"modalities": inputs}),
                  workers=1).ok
    cfg = load_train_config("tiny", overrides={"debug": True, "model": {"modalities": inputs}})
    train_runs(store, ["unic"], [0], tmp_path / "runs", cfg)
    out = evaluate_runs(tmp_path / "runs", tmp_path / "res", timing_passes=1)
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert evaluation["replays"] and not evaluation["replays_skipped"]
    timing = pl.read_parquet(out / "timing.parquet")
    assert set(timing["condition"]) == {"all", "no_rotation", "no_wrench", "no_wrench_tactile"}


def test_evaluate_options_are_checked(debug_runs, tmp_path):
    with pytest.raises(ConfigError, match="unknown device 'gpu'"):
        evaluate_runs(debug_runs, tmp_path / "res", device="gpu")
    with pytest.raises(ConfigError, match="timing passes must be at least 1"):
        evaluate_runs(debug_runs, tmp_path / "res", timing_passes=0)


def test_mixed_or_unfinished_runs_are_refused_naming_what_is_wrong(debug_runs, tmp_path):
    with pytest.raises(DataError, match="no training runs"):
        find_runs(tmp_path)
    mixed = _copy(debug_runs, tmp_path)
    shutil.rmtree(mixed / "visual" / "seed1")
    with pytest.raises(DataError,
                       match=r"visual lacks seeds \[1\] \(seeds in the folder: \[0, 1\]\)"):
        find_runs(mixed)
    shutil.copytree(debug_runs / "visual" / "seed1", mixed / "visual" / "seed1")
    (mixed / "e2e" / "seed0" / "summary.parquet").unlink()
    with pytest.raises(DataError, match=r"e2e/seed0: no summary.parquet"):
        find_runs(mixed)


def test_a_store_of_another_version_is_refused(debug_runs, tiny_store, tmp_path, synthetic_episode):
    from ingest import ingest, load_ingest_config

    other = tmp_path / "store"
    shutil.copytree(tiny_store, other, symlinks=True)
    (tmp_path / "extra").mkdir()
    synthetic_episode(tmp_path / "extra", "extra-episode")
    assert ingest([tmp_path / "extra"], other, load_ingest_config(), workers=1).changed
    with pytest.raises(DataError, match=r"store version 2 created .*, but the runs in .* were "
                                        r"trained on version 1 created "):
        evaluate_runs(debug_runs, tmp_path / "res", store_path=other, timing_passes=1)


def test_another_store_at_the_same_version_is_refused(debug_runs, tmp_path, synthetic_episode):
    from ingest import ingest, load_ingest_config

    (tmp_path / "logs").mkdir()
    for name in ("seen-a", "seen-b", "seen-c"):
        synthetic_episode(tmp_path / "logs", name)
    other = tmp_path / "store"  # version 1 too, but another store
    assert ingest([tmp_path / "logs"], other, load_ingest_config(), workers=1).version == 1
    trained = json.loads((debug_runs / "unic" / "seed0" / "config.json").read_text())["store"]
    with pytest.raises(DataError, match=rf"^{re.escape(str(other))}.*: store version 1 created "
                                        rf".*, but the runs in {re.escape(str(debug_runs))} were "
                                        rf"trained on version 1 created "
                                        rf"{re.escape(trained['created'])} of "):
        evaluate_runs(debug_runs, tmp_path / "res", store_path=other, timing_passes=1)
    assert not (tmp_path / "res").exists()


def test_conditions_follow_the_methods_inputs(debug_runs):
    for run in find_runs(debug_runs):
        model = build_model(read_checkpoint(run.folder))
        names = {c.name for c in conditions_for(model)}
        assert names == ({"all", "no_rotation"} if run.method == "visual" else
                         {"all", "no_rotation", "no_tactile", "no_wrench", "no_wrench_tactile"})
