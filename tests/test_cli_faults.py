"""Every `unic` command on the smallest bad inputs: one `error:` line, no traceback, the right
exit code (2 for usage and config errors, 1 for data faults).

The inputs are what a first user meets: an empty folder, a store of one episode (no
validation split), a store of unseen objects only (no train split), a store whose episodes
have no contact, a runs folder whose run never finished, and a wrong store for the runs.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ingest import ingest, load_ingest_config
from tests.test_record_cli import assert_one_line_error, unic


def _store(recording: Path, root: Path, keep) -> Path:
    """The episodes of ``recording`` whose sidecar satisfies ``keep(sidecar dict)``, ingested
    into the store ``root``."""
    logs = root.with_name(root.name + "-logs")
    logs.mkdir()
    for sidecar in sorted(recording.glob("*.contacts.json")):
        if keep(json.loads(sidecar.read_text())):
            stem = sidecar.name.removesuffix(".contacts.json")
            for part in (sidecar, recording / f"{stem}.mcap"):
                shutil.copy(part, logs / part.name)
    report = ingest([logs], root, load_ingest_config(), workers=1)
    assert report.ok and report.changed, report.failed
    return root


@pytest.fixture(scope="module")
def stores(tiny_recording: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Degenerate stores made from the tiny recording: ``one`` (one seen episode, so no val
    split), ``unseen`` (unseen objects only, so no train split), ``no_contact`` (the episodes
    annotated without contact)."""
    base = tmp_path_factory.mktemp("fault-stores")
    return {
        "one": _store(tiny_recording, base / "one",
                      lambda a: a["episode_id"] == "seen-00001"),
        "unseen": _store(tiny_recording, base / "unseen",
                         lambda a: a["object_set"] == "unseen"),
        "no_contact": _store(tiny_recording, base / "no_contact",
                             lambda a: a["contact_kind"] == "none"),
    }


def test_an_empty_folder_is_refused_by_every_command(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_one_line_error(unic("ingest", str(empty), "--store", str(tmp_path / "s")), 2,
                          str(empty), "no recordings")
    assert not (tmp_path / "s").exists()
    assert_one_line_error(unic("info", str(empty)), 1, str(empty), "not a store")
    assert_one_line_error(unic("train", "--store", str(empty), "--out", str(tmp_path / "r")),
                          1, str(empty), "not a store")
    assert_one_line_error(unic("export", str(empty), "--out", str(tmp_path / "x")), 1,
                          str(empty), "not a store")
    assert_one_line_error(unic("evaluate", str(empty), "--out", str(tmp_path / "res")), 1,
                          str(empty), "no training runs")
    assert_one_line_error(unic("report", str(empty)), 1, str(empty), "missing")
    assert_one_line_error(unic("view", str(empty)), 1, str(empty), "not an .rrd")
    assert not (tmp_path / "r").exists() and not (tmp_path / "x").exists()


def test_one_episode_store_has_no_validation_split(stores, tmp_path):
    one = stores["one"]
    for args in (("info", str(one)), ("export", str(one), "--out", str(tmp_path / "x"))):
        shown = unic(*args)
        assert shown.returncode == 0 and "Traceback" not in shown.stderr, shown.stderr
    runs = tmp_path / "runs"
    assert_one_line_error(unic("train", "--store", str(one), "--out", str(runs), "--debug"), 1,
                          str(one), "the val split has no frames")
    assert not list(runs.glob("*/seed*"))


def test_unseen_only_store_has_no_train_split(stores, tmp_path):
    assert_one_line_error(unic("train", "--store", str(stores["unseen"]), "--out",
                               str(tmp_path / "runs"), "--debug"), 1,
                          str(stores["unseen"]), "the train split has no frames")


def test_runs_scored_on_a_store_without_validation(stores, debug_runs, tmp_path):
    from store import open_store

    # A run whose record says it trained on the one-episode store (a store is refused by
    # evaluate unless it is the runs' version, by number and creation time): the store's
    # empty validation split is the fault.
    one = open_store(stores["one"])
    runs = tmp_path / "runs"
    shutil.copytree(debug_runs / "unic" / "seed0", runs / "unic" / "seed0")
    meta_path = runs / "unic" / "seed0" / "config.json"
    meta = json.loads(meta_path.read_text())
    meta["store"] = {"path": str(one.path), "version": one.version,
                     "created": one.meta.get("created")}
    meta_path.write_text(json.dumps(meta))
    assert_one_line_error(unic("evaluate", str(runs), "--out", str(tmp_path / "res")), 1,
                          str(stores["one"]), "the val split has no frames")


def test_runs_folder_without_a_finished_run(debug_runs, tmp_path):
    unfinished, damaged = tmp_path / "unfinished", tmp_path / "damaged"
    for runs in (unfinished, damaged):
        shutil.copytree(debug_runs / "unic" / "seed0", runs / "unic" / "seed0")
    (unfinished / "unic" / "seed0" / "summary.parquet").unlink()  # killed before its summary
    assert_one_line_error(unic("evaluate", str(unfinished), "--out", str(tmp_path / "res")), 1,
                          "summary.parquet", "is the run finished?")
    (damaged / "unic" / "seed0" / "config.json").write_text("{")
    assert_one_line_error(unic("evaluate", str(damaged), "--out", str(tmp_path / "res")), 1,
                          "config.json", "not a run config")


def test_replaying_a_method_that_was_not_trained(debug_runs, tmp_path):
    assert_one_line_error(unic("evaluate", str(debug_runs), "--out", str(tmp_path / "res"),
                               "--replay", "magic"), 2, "no runs of 'magic'", "unic")
    assert not (tmp_path / "res").exists()


def test_demo_checks_its_presets_before_any_work(tmp_path):
    out = tmp_path / "demo"
    assert_one_line_error(unic("demo", "--out", str(out), "--protocol", "huge"), 2,
                          "unknown train preset 'huge'")
    assert not out.exists()


def test_no_contact_store_trains_evaluates_and_reports(stores, tmp_path):
    """Frames without any contact are data, not a fault: every stage runs, the location
    metrics are left empty."""
    store, runs, results = stores["no_contact"], tmp_path / "runs", tmp_path / "res"
    for args in (("train", "--store", str(store), "--out", str(runs), "--method", "unic",
                  "--debug"),
                 ("evaluate", str(runs), "--out", str(results), "--passes", "1"),
                 ("report", str(results), "--format", "md")):
        done = unic(*args, timeout=300)
        assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert "Table IV" in (results / "report" / "report.md").read_text()


def test_a_fault_after_the_work_began_ends_the_run_log(tiny_store, debug_runs, tmp_path):
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    runs = tmp_path / "runs"
    shutil.copytree(debug_runs / "unic" / "seed0", runs / "unic" / "seed0")
    train = ["train", "--store", str(tiny_store), "--out", str(runs), "--method", "unic",
             "--preset", "tiny", "--debug"]
    # refused before the work began (every run is checked first): no log is started
    assert_one_line_error(unic(*train), 2, "run exists", "--resume")
    assert not (runs / "train.log").exists()
    # an optimiser state that does not fit the model is met once the work has begun
    ckpt = runs / "unic" / "seed0" / "checkpoint.safetensors"
    with safe_open(ckpt, "pt") as f:
        meta = f.metadata()
    tensors = load_file(ckpt)
    header = json.loads(meta["unic"])
    header["optimizer"] = []
    save_file(tensors, ckpt, metadata={**meta, "unic": json.dumps(header)})
    assert_one_line_error(unic(*train, "--resume"), 1, str(ckpt), "no usable optimiser state")
    log = (runs / "train.log").read_text().splitlines()
    assert log[0].startswith("# unic train --store") and "train frames" in log[1]
    assert " ERROR " in log[-1] and "no usable optimiser state" in log[-1]
