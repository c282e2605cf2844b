"""Evaluate a model on the validation frames: object sets x subsets x test-time conditions.

Training validates with :func:`evaluate_grid` and ``unic evaluate`` reuses it;
:func:`evaluate_frames` gives the same metrics per frame, :func:`predict` the raw maps. A
condition removes modalities from every frame, on top of what the store marks missing: they
are missing as the model's ``missing`` says (their tokens become the mask token, or, for the
zero-filled baselines, ``missing = "zeros"``, the encoder sees a raw input of zeros); a
condition that removes nothing the model uses is skipped (the
visual baseline has no tactile or force-torque to remove: the paper's "-").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import polars as pl
import torch
from torch import Tensor

from store.schema import CONDITIONS, METRIC_NAMES, OBJECT_SETS, SUBSET_METRICS, SUBSETS, Condition
from unic.data import FrameSet, load_frames
from unic.labels import LabelConfig
from unic.metrics import mean_metrics, scores
from unic.model import UNIC

__all__ = ["GRID_SCHEMA", "conditions_for", "evaluate_frames", "evaluate_grid",
           "grid_table", "load_validation", "predict"]


GRID_SCHEMA = {"objects": pl.String, "subset": pl.String, "condition": pl.String,
               "metric": pl.String, "value": pl.Float64, "n_frames": pl.Int64}
"""Columns of :func:`evaluate_grid`'s tidy table."""


def conditions_for(model: UNIC, names: Sequence[str] | None = None) -> list[Condition]:
    """The conditions (all, or those ``names``) that apply to ``model``'s modalities."""
    chosen = [c for c in CONDITIONS if names is None or c.name in names]
    used = set(model.cfg.modalities)
    return [c for c in chosen if not c.removed or used & set(c.removed)]


def load_validation(store: Any, labels: LabelConfig, max_frames: int | None = None) -> FrameSet:
    """The val split of ``store`` with labels; ``max_frames`` keeps the first frames of each
    object set (a debug run validates on a few frames)."""
    frames = load_frames(store, "val", labels)
    if max_frames is None:
        return frames
    keep = np.concatenate([np.flatnonzero(frames.objects == o)[:max_frames] for o in OBJECT_SETS])
    return frames.select(np.sort(keep))


@torch.inference_mode()
def predict(model: UNIC, frames: FrameSet, condition: Condition = CONDITIONS[0],
            batch_size: int = 32, with_global: bool = False) -> Tensor:
    """Model output for every frame under ``condition``, on the CPU: (F, M) or (F, L, 3);
    with ``with_global``, the global features (F, D) instead.

    Runs on the model's device, in eval mode (the mode is restored afterwards).
    """
    device = next(model.parameters()).device
    was_training = model.training
    model.eval()
    skip = tuple(condition.removed)
    outputs = []
    for start in range(0, len(frames), batch_size):
        batch = frames.batch(torch.arange(start, min(start + batch_size, len(frames))), device,
                             model.cfg.modalities)
        out = model(batch.inputs, batch.present, skip=skip, with_global=with_global)
        outputs.append((out[1] if with_global else out).float().cpu())
    model.train(was_training)
    return torch.cat(outputs)


def _scores(model: UNIC, frames: FrameSet, condition: Condition,
            batch_size: int) -> dict[str, np.ndarray]:
    out = predict(model, frames, condition, batch_size)
    return scores(model.head.score(out, frames.inputs["points"], frames.labels,
                                   frames.has_contact))


def evaluate_frames(model: UNIC, frames: FrameSet, conditions: Sequence[str] | None = None,
                    batch_size: int = 32) -> pl.DataFrame:
    """Per-frame metrics: one row per (frame, condition), NaN where a metric is undefined.

    Columns: ``episode_id``, ``frame_index``, ``objects``, the subset flags, ``condition`` and
    the metrics of :data:`store.schema.METRICS`.
    """
    tables = []
    for cond in conditions_for(model, conditions):
        values = _scores(model, frames, cond, batch_size)
        nan = np.full(len(frames), np.nan, dtype=np.float32)
        tables.append(pl.DataFrame({
            "episode_id": frames.episode_id, "frame_index": frames.frame_index,
            "objects": frames.objects.astype(str), **frames.subsets,
            "condition": [cond.name] * len(frames),
            **{m: values.get(m, nan) for m in METRIC_NAMES},
        }))
    return pl.concat(tables)


def evaluate_grid(model: UNIC, frames: FrameSet, conditions: Sequence[str] | None = None,
                  batch_size: int = 32) -> pl.DataFrame:
    """Tidy metric means of ``frames`` (see :func:`load_validation`): objects x subset x
    condition x metric → ``value``, ``n_frames``.

    Metrics per subset follow :data:`SUBSET_METRICS`; an empty group gives ``value`` NaN with
    ``n_frames`` 0.
    """
    rows = []
    for cond in conditions_for(model, conditions):
        values = _scores(model, frames, cond, batch_size)
        for objects in OBJECT_SETS:
            for subset in SUBSETS:
                chosen = (frames.objects == objects) & frames.subsets[subset]
                for metric, value, n in mean_metrics(values, chosen, SUBSET_METRICS[subset]):
                    rows.append((objects, subset, cond.name, metric, value, n))
    return pl.DataFrame(rows, schema=GRID_SCHEMA, orient="row")


def grid_table(grid: pl.DataFrame, title: str = "") -> Any:
    """A compact ``rich`` table of a metric grid: one row per (objects, subset, metric), one
    column per condition, headed by the modality removed as in the paper (All, Rotation, Tac,
    FT, FT & Tac)."""
    from rich.table import Table

    chosen = [c for c in CONDITIONS if c.name in set(grid["condition"])]
    conditions = [c.name for c in chosen]
    table = Table(title=title, title_justify="left", box=None, pad_edge=False)
    for name in ("objects", "subset", "metric"):
        table.add_column(name, no_wrap=True)
    for c in chosen:
        table.add_column(c.label, justify="right")
    for (objects, subset, metric), rows in grid.group_by(["objects", "subset", "metric"],
                                                         maintain_order=True):
        values = dict(zip(rows["condition"], rows["value"], strict=True))
        table.add_row(objects, subset, metric, *(
            "-" if values.get(c) is None or np.isnan(values[c]) else f"{values[c]:.3g}"
            for c in conditions))
    return table
