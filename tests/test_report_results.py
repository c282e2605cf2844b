"""Reading a results folder: the contract is checked, bad folders fail with one clear line."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import polars as pl
import pytest

from evaluate.runner import summarise
from reports import load_results, render_report
from reports.results import FILES
from store.errors import DataError
from tests.report_sample import write_sample_results, write_sample_signal


@pytest.fixture
def results(tmp_path: Path) -> Path:
    return write_sample_results(tmp_path / "results")


def _rewrite_metrics(folder: Path, edit: Callable[[pl.DataFrame], pl.DataFrame],
                     resummarise: bool = True) -> None:
    metrics = edit(pl.read_parquet(folder / "metrics.parquet"))
    metrics.write_parquet(folder / "metrics.parquet")
    if resummarise:
        summarise(metrics).write_parquet(folder / "summary.parquet")


def _edit_json(folder: Path, edit: Callable[[dict], None]) -> None:
    path = folder / "evaluation.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _fails(folder: Path, *fragments: str) -> str:
    with pytest.raises(DataError) as info:
        load_results(folder)
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_sample_folder_loads(results: Path) -> None:
    r = load_results(results)
    assert r.methods == ("unic", "unic_nomask", "e2e", "visual")
    assert r.seeds == (0, 1, 2)
    stat = r.cell("unic", "seen", "all_contact", "all", "chamfer_mm")
    assert stat is not None and stat.n == 3


@pytest.mark.parametrize("name", FILES)
def test_missing_file_is_named(results: Path, name: str) -> None:
    (results / name).unlink()
    _fails(results, "missing", name)


def test_several_missing_files_are_all_named(results: Path) -> None:
    (results / "timing.parquet").unlink()
    (results / "dataset.parquet").unlink()
    _fails(results, "timing.parquet, dataset.parquet")


def test_no_folder(tmp_path: Path) -> None:
    _fails(tmp_path / "nowhere", "does not exist")


def test_render_report_raises_before_writing(results: Path, tmp_path: Path) -> None:
    (results / "summary.parquet").unlink()
    with pytest.raises(DataError, match=r"summary\.parquet"):
        render_report(results, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_missing_column(results: Path) -> None:
    timing = pl.read_parquet(results / "timing.parquet").drop("device")
    timing.write_parquet(results / "timing.parquet")
    _fails(results, "timing.parquet", "device")


def test_wrong_column_type(results: Path) -> None:
    _rewrite_metrics(results, lambda m: m.with_columns(pl.col("seed").cast(pl.String)),
                     resummarise=False)
    _fails(results, "metrics.parquet", "seed", "integer")


def test_unknown_condition(results: Path) -> None:
    _rewrite_metrics(results, lambda m: m.with_columns(
        pl.when(pl.col("condition") == "no_tactile").then(pl.lit("no_touch"))
        .otherwise(pl.col("condition")).alias("condition")))
    _fails(results, "unknown condition 'no_touch'")


def test_duplicate_rows(results: Path) -> None:
    dataset = pl.read_parquet(results / "dataset.parquet")
    pl.concat([dataset, dataset.head(1)]).write_parquet(results / "dataset.parquet")
    _fails(results, "dataset.parquet", "duplicate", "seen/all")


def test_corrupt_parquet(results: Path) -> None:
    (results / "metrics.parquet").write_bytes(b"not parquet at all")
    _fails(results, "metrics.parquet", "not a readable Parquet file")


def test_bad_json(results: Path) -> None:
    (results / "evaluation.json").write_text("{ half")
    _fails(results, "evaluation.json", "not valid JSON")


def test_missing_protocol_key(results: Path) -> None:
    _edit_json(results, lambda d: d["protocol"].pop("last_k"))
    _fails(results, "protocol.last_k")


def test_methods_with_different_seed_sets(results: Path) -> None:
    _rewrite_metrics(results, lambda m: m.filter(~((pl.col("method") == "e2e")
                                                   & (pl.col("seed") == 2))))
    _fails(results, "mixed runs", "different seed sets", "e2e: 0,1", "unic: 0,1,2")


def test_seeds_other_than_the_protocol(results: Path) -> None:
    _edit_json(results, lambda d: d["protocol"].update(seeds=[0, 1, 2, 3]))
    _fails(results, "mixed runs", "protocol.seeds")


def test_seed_count_protocol_is_accepted(results: Path) -> None:
    _edit_json(results, lambda d: d["protocol"].update(seeds=3))
    assert load_results(results).seeds == (0, 1, 2)


def test_run_from_another_store_version(results: Path) -> None:
    def edit(d: dict) -> None:
        d["runs"][4]["store"] = {"version": "v000009"}

    _edit_json(results, edit)
    _fails(results, "mixed runs", "unic_nomask seed 1", "store.version", "v000009")


def test_run_from_another_protocol(results: Path) -> None:
    def edit(d: dict) -> None:
        d["runs"][0]["protocol"] = {"epochs": 99}

    _edit_json(results, edit)
    _fails(results, "mixed runs", "protocol.epochs")


def test_runs_listed_without_metrics(results: Path) -> None:
    _edit_json(results, lambda d: d["runs"].append({"method": "unic", "seed": 7}))
    _fails(results, "runs without metrics", "unic seed 7")


def test_metrics_of_unlisted_runs(results: Path) -> None:
    _edit_json(results, lambda d: d.update(runs=[r for r in d["runs"]
                                                 if r["method"] != "visual"]))
    _fails(results, "lacks runs", "visual seed 0")


def test_stale_summary(results: Path) -> None:
    summary = pl.read_parquet(results / "summary.parquet")
    summary.with_columns(pl.col("mean") * 1.5).write_parquet(results / "summary.parquet")
    _fails(results, "summary.parquet does not match metrics.parquet")


def test_no_validation_rows(results: Path) -> None:
    _rewrite_metrics(results, lambda m: m.filter(pl.col("source") == "final"),
                     resummarise=False)
    _fails(results, "no rows with source = validation")


@pytest.mark.parametrize(("edit", "key", "kind"), [
    (lambda d: d["runs"][0].update(seed="x"), "runs[0].seed", "an integer"),
    (lambda d: d["runs"][1].update(seed=True), "runs[1].seed", "an integer"),
    (lambda d: d["runs"][2].update(method=3), "runs[2].method", "a string"),
    (lambda d: d["protocol"].update(seeds=[0, "1", 2]), "protocol.seeds", "list of integers"),
    (lambda d: d["protocol"].update(epochs="20"), "protocol.epochs", "an integer"),
    (lambda d: d["provenance"].update(packages=["a"]), "provenance.packages", "an object"),
    (lambda d: d["provenance"].update(git_commit=1), "provenance.git_commit", "a string"),
])
def test_mistyped_evaluation_json(results: Path, edit: Callable[[dict], None], key: str,
                                  kind: str) -> None:
    _edit_json(results, edit)
    _fails(results, "evaluation.json", key, kind)


def _edit_signal(folder: Path, edit: Callable[[dict], None]) -> None:
    path = write_sample_signal(folder)
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def test_sample_signal_loads(results: Path) -> None:
    write_sample_signal(results)
    signal = load_results(results).signal
    assert signal is not None and signal["rows"][0]["inputs"] == ["wrench", "tactile"]


@pytest.mark.parametrize(("edit", "key", "kind"), [
    (lambda d: d["rows"][0].update(inputs=[1]), "rows[0].inputs", "a list of strings"),
    (lambda d: d["rows"][0].update(inputs="wrench"), "rows[0].inputs", "a list of strings"),
    (lambda d: d["rows"][0].update(seen_mm="2"), "rows[0].seen_mm", "a number or null"),
    (lambda d: d["rows"][0].update(target=None), "rows[0].target", "a string"),
    (lambda d: d["rows"][0].pop("unseen_mm"), "rows[0].unseen_mm", "missing"),
    (lambda d: d.update(rows=[1]), "rows[0]", "an object"),
    (lambda d: d.update(dropout="0.5"), "dropout", "a number"),
    (lambda d: d.update(epochs=None), "epochs", "an integer"),
    (lambda d: d.update(between_episode_share={"wrench": "x"}), "between_episode_share",
     "an object of numbers or null"),
])
def test_mistyped_signal_information(results: Path, edit: Callable[[dict], None], key: str,
                                     kind: str) -> None:
    _edit_signal(results, edit)
    _fails(results, "signal_information.json", key, kind)


@pytest.mark.parametrize(("edit", "fragment"), [
    (lambda d: d.update(version="v000009"), "from store data/store version v000009"),
    (lambda d: d.update(store="other/store"), "from store other/store version v000001"),
])
def test_signal_from_another_store(results: Path, edit: Callable[[dict], None],
                                   fragment: str) -> None:
    _edit_signal(results, edit)
    _fails(results, "signal_information.json", fragment,
           "evaluation.json's is data/store version v000001")


@pytest.mark.parametrize("key", ["store", "version"])
def test_signal_without_its_store(results: Path, key: str) -> None:
    _edit_signal(results, lambda d: d.pop(key))
    _fails(results, "signal_information.json", f"missing key {key}")
