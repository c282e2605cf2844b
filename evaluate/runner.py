"""``unic evaluate``: trained runs and their store in, a results folder out.

For every run (method x seed) under a runs folder: the mean of its last K validations
(written by training with the shared metric code, as the paper reports), the same metric grid
for the final checkpoint, inference timing per condition, Table I from the store, and Rerun
replays of chosen validation episodes. The folder layout is the results contract of
``docs/architecture.md``, which ``reports`` reads.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from evaluate.replay import EpisodeReplay, write_replay
from evaluate.timing import time_conditions
from store import open_store, table_one
from store.atomic import file_component, write_json_atomic, write_parquet_atomic
from store.config import from_mapping
from store.contract import Mount
from store.errors import ConfigError, DataError
from store.provenance import provenance
from store.reader import FrameArrays, Store, same_version, version_entry
from store.schema import FINAL_SOURCE, METRICS, OBJECT_SETS, SUBSETS, VALIDATION_SOURCE
from unic.checkpoint import CHECKPOINT, build_model, read_checkpoint
from unic.data import FrameSet
from unic.device import resolve_device
from unic.infer import ContactEstimator
from unic.labels import LabelConfig
from unic.metrics import scores
from unic.model import UNIC
from unic.validate import evaluate_grid, load_validation, predict

__all__ = ["METRICS_SCHEMA", "Run", "curves", "evaluate_runs", "find_runs", "open_runs_store",
           "summarise"]

METRICS_SCHEMA = {"method": pl.String, "seed": pl.Int64, "objects": pl.String,
                  "subset": pl.String, "condition": pl.String, "metric": pl.String,
                  "value": pl.Float64, "n_frames": pl.Int64, "source": pl.String}
RUN_FILES = ("config.json", CHECKPOINT, "summary.parquet")
PROTOCOL_KEYS = ("epochs", "val_every", "val_last_k")
NO_MAP = "its head predicts no affordance map to show (the end-to-end baseline)"
"""Why a method has no replays (``evaluation.json`` ``replays_skipped``)."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Run:
    """A finished training run: its folder and the facts ``evaluate`` checks across runs."""

    method: str
    seed: int
    folder: Path
    protocol: dict[str, int]
    store: dict[str, Any]
    labels: dict[str, Any]


def _read_run(folder: Path) -> Run:
    missing = [f for f in RUN_FILES if not (folder / f).is_file()]
    if missing:
        raise DataError(f"{folder}: no {missing[0]} (is the run finished?)")
    try:
        meta = json.loads((folder / "config.json").read_text())
        cfg = meta["config"]
        return Run(meta["method"], int(meta["seed"]), folder,
                   {k: int(cfg[k]) for k in PROTOCOL_KEYS}, dict(meta["store"]),
                   dict(cfg["labels"]))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{folder / 'config.json'}: not a run config ({exc})") from None


def find_runs(runs: str | Path) -> list[Run]:
    """Every run under ``runs`` (``<method>/seed<k>/``), checked to belong together.

    Raises :class:`DataError` naming what is missing or mixed: no runs, an unfinished run,
    methods with different seed sets, or runs of different protocols, labels or stores.
    """
    runs = Path(runs)
    folders = [p.parent for p in runs.glob("*/seed*/config.json")]
    if not folders:
        raise DataError(f"{runs}: no training runs (expected <method>/seed<k>/config.json)")
    found = sorted((_read_run(f) for f in folders), key=lambda r: (r.method, r.seed))
    methods = sorted({r.method for r in found})
    seeds = {m: {r.seed for r in found if r.method == m} for m in methods}
    every = set().union(*seeds.values())
    lacking = [f"{m} lacks seeds {sorted(every - have)}" for m, have in seeds.items()
               if have != every]
    if lacking:
        raise DataError(f"{runs}: mixed runs: {'; '.join(lacking)} "
                        f"(seeds in the folder: {sorted(every)})")
    first = found[0]
    for run in found[1:]:
        for what in ("protocol", "labels", "store"):
            if getattr(run, what) != getattr(first, what):
                raise DataError(f"{runs}: mixed runs: {run.folder} has {what} "
                                f"{getattr(run, what)}, {first.folder} has {getattr(first, what)}")
    return found


def open_runs_store(found: Sequence[Run], store_path: str | Path | None = None
                    ) -> tuple[Store, LabelConfig]:
    """The store the runs of :func:`find_runs` were trained on (or ``store_path``, which must
    be that version: the same number and creation time, as training tells versions apart;
    the number alone for runs recorded without the time) and the labels they were trained
    with."""
    trained_on = found[0].store
    store = open_store(store_path or trained_on["path"])
    opened = version_entry(store)
    if not same_version(trained_on, opened):
        raise DataError(f"{store.path}: store version {store.version} created "
                        f"{opened['created']}, but "
                        f"the runs in {found[0].folder.parent.parent} were trained on version "
                        f"{trained_on['version']} created {trained_on.get('created')} of "
                        f"{trained_on['path']}")
    return store, from_mapping(LabelConfig, found[0].labels, "run labels")


def summarise(metrics: pl.DataFrame) -> pl.DataFrame:
    """Per method and cell: mean, sample std (ddof 1) and count over seeds of the
    ``validation`` rows, NaN values left out."""
    valid = metrics.filter((pl.col("source") == VALIDATION_SOURCE)
                           & pl.col("value").is_not_nan())
    return (valid.group_by(["method", "objects", "subset", "condition", "metric"],
                           maintain_order=True)
            .agg(pl.col("value").mean().alias("mean"), pl.col("value").std().alias("std"),
                 pl.len().cast(pl.Int64).alias("n_seeds")))


def _tagged(grid: pl.DataFrame, run: Run, source: str) -> pl.DataFrame:
    return grid.select(
        pl.lit(run.method).alias("method"), pl.lit(run.seed, pl.Int64).alias("seed"),
        "objects", "subset", "condition", "metric", pl.col("value").cast(pl.Float64),
        pl.col("n_frames").cast(pl.Int64), pl.lit(source).alias("source"))


def _replay_episodes(frames: FrameSet) -> list[str]:
    """Validation episodes to replay: per object set, one of each kind of scene."""
    chosen: list[str] = []
    for objects in OBJECT_SETS:
        for subset in ("single_contact", "all_contact", "no_contact"):
            mask = (frames.objects == objects) & frames.subsets[subset]
            if subset == "all_contact":
                mask &= ~frames.subsets["single_contact"]  # a chain or object contact
            ids = [e for e in dict.fromkeys(frames.episode_id[mask].tolist()) if e not in chosen]
            chosen += ids[:1]
    return chosen


def _write_replays(model: UNIC, method: str, frames: FrameSet, shown: dict[str, FrameArrays],
                   folder: Path, ft_mount: Mount) -> list[Path]:
    """A replay per episode of ``shown`` (its stored frames, as read once for every method),
    the wrench drawn at ``ft_mount``."""
    written = []
    for episode, raw in shown.items():
        subset = frames.select(np.flatnonzero(frames.episode_id == episode))
        out = predict(model, subset)
        values = scores(model.head.score(out, subset.inputs["points"], subset.labels,
                                         subset.has_contact))
        offsets = raw.contact_offsets
        annotation = [raw.contact_values[offsets[i]:offsets[i + 1]] for i in range(len(raw))]
        replay = EpisodeReplay(
            episode_id=episode, method=method, time_ns=raw.time_ns, points=raw.values["points"],
            predicted=out.numpy(), truth=subset.labels.numpy(), annotation=annotation,
            wrench=_nan_where_missing(raw, "wrench"), tactile=_nan_where_missing(raw, "tactile"),
            metrics={m.name: values[m.name] for m in METRICS if m.accuracy},
            tcp_pose=_nan_where_missing(raw, "tcp_pose"), ft_mount=ft_mount,
            patch_threshold=model.cfg.patch_threshold)
        name = f"{file_component(method)}-{file_component(episode)}.rrd"  # ids may hold '/'
        written.append(write_replay(folder / name, replay))
    return written


def _nan_where_missing(raw: FrameArrays, name: str) -> np.ndarray | None:
    """The stored values of modality ``name`` (F, ...), NaN in the frames that lack it; None
    when the store has no such modality (a rig without gels, or without the TCP pose)."""
    if name not in raw.values:
        return None
    values = raw.values[name]
    return np.where(raw.present[name].reshape(-1, *[1] * (values.ndim - 1)), values, np.nan)


def curves(runs: Sequence[Run]) -> pl.DataFrame:
    """The learning curves of ``runs``: per validation (epoch), split (``val``; ``train`` where
    the run scored training frames too), object set and metric, the value of each metric on
    its table's subset with every modality (the ``curves.parquet`` of the results)."""
    table_subset = pl.DataFrame({"metric": [m.name for m in METRICS],
                                 "subset": [m.subset for m in METRICS]})
    parts = []
    for run in runs:
        log = pl.read_parquet(run.folder / "log.parquet")
        if "split" not in log.columns:  # logged before the curves had a train side
            log = log.with_columns(pl.lit("val").alias("split"))
        parts.append(log.filter(pl.col("condition") == "all")
                     .join(table_subset, on=["metric", "subset"])
                     .select(pl.lit(run.method).alias("method"),
                             pl.lit(run.seed, pl.Int64).alias("seed"),
                             pl.col("epoch").cast(pl.Int64), "split", "objects", "metric",
                             pl.col("value").cast(pl.Float64)))
    return pl.concat(parts)


def _protocol(run: Run) -> dict[str, int]:
    """A run's protocol in the results contract's names."""
    return {"epochs": run.protocol["epochs"], "val_every": run.protocol["val_every"],
            "last_k": run.protocol["val_last_k"]}


def _complete_frame(frames: FrameSet, modalities: Sequence[str]) -> dict[str, np.ndarray]:
    """The first validation frame with every one of ``modalities`` (a model's) present: the
    one inference is timed on. Modalities the model does not use may be missing."""
    present = [frames.present[m].numpy() for m in modalities if m in frames.present]
    complete = np.flatnonzero(np.logical_and.reduce(present))
    if not len(complete):
        raise DataError(f"no validation frame has every modality of the model "
                        f"({', '.join(modalities)}) present to time inference on")
    return {m: frames.inputs[m][complete[0]].numpy() for m in modalities}


def evaluate_runs(runs: str | Path, out: str | Path, store_path: str | Path | None = None,
                  timing_passes: int = 100, replay_methods: Sequence[str] | None = None,
                  device: str = "cpu",
                  progress: Callable[[int, int, str], None] | None = None) -> Path:
    """Evaluate every run under ``runs`` into the results folder ``out``; returns ``out``.

    ``store_path`` defaults to the store the runs were trained on (it must be that version).
    ``replay_methods`` defaults to ``unic`` where it was trained; a method of it without runs
    is a :class:`ConfigError`, and one whose model has no map to show is listed with the
    reason under ``replays_skipped`` in ``evaluation.json``. ``progress(done, total, what)``
    is called as runs are evaluated.
    """
    if timing_passes < 1:
        raise ConfigError(f"timing passes must be at least 1, got {timing_passes}")
    torch_device = resolve_device(device)
    found = find_runs(runs)
    methods = sorted({r.method for r in found})
    unknown = [m for m in replay_methods or () if m not in methods]
    if unknown:
        raise ConfigError(f"{runs}: no runs of {unknown[0]!r} to replay (trained: "
                          f"{', '.join(methods)})")
    replay_methods = ["unic"] if replay_methods is None else replay_methods
    store, labels = open_runs_store(found, store_path)
    val = load_validation(store, labels)
    log.info("%s: %d runs on %s (version %d), %d validation frames", runs, len(found),
             store.path, store.version, len(val))
    shown = ({e: store.frames(episodes=[e]) for e in _replay_episodes(val)}
             if any(r.method in replay_methods for r in found) else {})
    out = Path(out)
    (out / "replays").mkdir(parents=True, exist_ok=True)
    tables, timings, replays = [], [], []
    skipped: dict[str, str] = {}
    timed: set[str] = set()
    for i, run in enumerate(found):
        if progress:
            progress(i, len(found), f"{run.method} seed {run.seed}")
        log.info("%s seed %d: %s", run.method, run.seed, run.folder)
        model = build_model(read_checkpoint(run.folder)).to(torch_device)
        tables.append(_tagged(pl.read_parquet(run.folder / "summary.parquet"), run,
                              VALIDATION_SOURCE))
        tables.append(_tagged(evaluate_grid(model, val), run, FINAL_SOURCE))
        if run.method not in timed:  # one timing per method: the weights do not change it
            estimator = ContactEstimator(model, torch_device)
            frame = _complete_frame(val, model.cfg.modalities)
            timings.append(time_conditions(estimator, frame, run.method, timing_passes))
            timed.add(run.method)
            if run.method in replay_methods and not model.head.produces_map:
                skipped[run.method] = NO_MAP
            elif run.method in replay_methods:
                replays += _write_replays(model, run.method, val, shown, out / "replays",
                                          store.ft_mount)
    if progress:
        progress(len(found), len(found), "done")
    metrics = pl.concat(tables).cast(METRICS_SCHEMA)
    write_parquet_atomic(out / "metrics.parquet", metrics)
    write_parquet_atomic(out / "summary.parquet", summarise(metrics))
    write_parquet_atomic(out / "timing.parquet", pl.concat(timings))
    write_parquet_atomic(out / "dataset.parquet", table_one(store))
    write_parquet_atomic(out / "curves.parquet", curves(found))
    stored = {"path": str(store.path), "version": store.version}
    evaluation = {
        "protocol": {**_protocol(found[0]), "seeds": sorted({r.seed for r in found})},
        "store": stored,
        "runs": [{"method": r.method, "seed": r.seed, "folder": str(r.folder),
                  "protocol": _protocol(r), "store": stored} for r in found],
        "subsets": list(SUBSETS),
        "replays": [p.name for p in replays],
        "replays_skipped": skipped,
        "provenance": provenance(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    write_json_atomic(out / "evaluation.json", evaluation)
    log.info("%s: results of %d runs, %d replays", out, len(found), len(replays))
    return out
