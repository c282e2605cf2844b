"""The contact metrics: the one implementation shared by training validation and evaluation.

A contact patch is the set of cloud points with affordance > 0, for the prediction and for the
labels alike (the end-to-end baseline predicts its patch directly, as L points). Per frame:

- ``chamfer_mm``: Chamfer distance between predicted and true patch: the mean distance from each
  point of one patch to the nearest point of the other, averaged over both directions, in mm
  (all-contact subset).
- ``point_mm``: distance between the means of the predicted and the true patch, in mm
  (single-contact subset).
- ``noncontact_mae``: mean absolute error of the map against all -1 (no-contact subset; not
  defined for the end-to-end baseline, which predicts no map).
- ``miss_rate``: 1 for a contact frame whose predicted patch is empty, else 0. Such a frame is
  still scored: its patch is then the single point of highest affordance.

Contact metrics are only defined for frames with annotated contact whose true patch is not empty;
a contact annotated where the cloud has no point within the label's positive radius (occluded)
gives NaN there and is left out of the means, so ``n_frames`` counts the frames scored. A
frame without annotated contact gets NaN contact metrics and a ``noncontact_mae``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor

from store.schema import METRIC_NAMES

__all__ = ["METRICS", "SUBSET_METRICS", "chamfer_and_point", "mean_metrics", "score_maps",
           "score_points"]

METRICS = METRIC_NAMES
"""Metric names, as they appear in every results table (``store.schema.METRIC_NAMES``)."""

SUBSET_METRICS: dict[str, tuple[str, ...]] = {
    "all_contact": ("chamfer_mm", "miss_rate"),
    "single_contact": ("point_mm", "miss_rate"),
    "no_contact": ("noncontact_mae",),
}
"""Which metrics are reported on which subset (``store.schema.SUBSETS``)."""

_CHUNK = 64  # frames per distance block: _CHUNK * P * G floats


def _gather(points: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Masked points (B, M, 3) + (B, M) compacted to (B, K, 3) + (B, K), K = most selected."""
    k = max(int(mask.sum(1).max()), 1) if mask.numel() else 1
    order = torch.argsort((~mask).to(torch.uint8), dim=1, stable=True)[:, :k]  # (B, K)
    return torch.gather(points, 1, order[..., None].expand(-1, -1, 3)), torch.gather(mask, 1, order)


def chamfer_and_point(pred: Tensor, pred_mask: Tensor, true: Tensor,
                      true_mask: Tensor) -> tuple[Tensor, Tensor]:
    """Chamfer distance and distance of the means (both (B,), input units) of two point sets.

    ``pred`` (B, P, 3) with validity ``pred_mask`` (B, P) and ``true`` (B, G, 3) with
    ``true_mask`` (B, G); each set must hold at least one valid point.
    """
    d = torch.cdist(pred.double(), true.double(), compute_mode="donot_use_mm_for_euclid_dist")
    to_true = d.masked_fill(~true_mask[:, None, :], torch.inf).amin(2)  # (B, P)
    to_pred = d.masked_fill(~pred_mask[:, :, None], torch.inf).amin(1)  # (B, G)
    n_pred, n_true = pred_mask.sum(1), true_mask.sum(1)  # (B,), (B,)
    chamfer = 0.5 * (to_true.where(pred_mask, 0.0).sum(1) / n_pred
                     + to_pred.where(true_mask, 0.0).sum(1) / n_true)
    mean_pred = (pred.double() * pred_mask[..., None]).sum(1) / n_pred[:, None]  # (B, 3)
    mean_true = (true.double() * true_mask[..., None]).sum(1) / n_true[:, None]  # (B, 3)
    return chamfer.float(), (mean_pred - mean_true).norm(dim=1).float()


def _contact_scores(pred: Tensor, pred_mask: Tensor, points: Tensor, labels: Tensor,
                    has_contact: Tensor) -> tuple[Tensor, Tensor]:
    """Per-frame chamfer and point distance in mm, NaN where the true patch is missing."""
    chamfer = torch.full((points.shape[0],), torch.nan)
    point = chamfer.clone()
    for start in range(0, points.shape[0], _CHUNK):
        block = slice(start, start + _CHUNK)
        true, true_mask = _gather(points[block], labels[block] > 0)
        p, p_mask = _gather(pred[block], pred_mask[block])
        c, d = chamfer_and_point(p, p_mask, true, true_mask)
        scored = has_contact[block] & true_mask.any(1)
        chamfer[block] = torch.where(scored, c * 1000.0, torch.nan)
        point[block] = torch.where(scored, d * 1000.0, torch.nan)
    return chamfer, point


def score_maps(affordance: Tensor, points: Tensor, labels: Tensor,
               has_contact: Tensor) -> dict[str, np.ndarray]:
    """Per-frame metrics (each (F,), NaN where undefined) of predicted affordance maps.

    ``affordance`` and ``labels`` (F, M) in [-1, 1], ``points`` (F, M, 3) in metres,
    ``has_contact`` (F,) bool: the frame has annotated contact points.
    """
    affordance, points, labels = affordance.float(), points.float(), labels.float()
    patch = affordance > 0  # (F, M)
    empty = ~patch.any(1)  # (F,)
    best = torch.nn.functional.one_hot(affordance.argmax(1), affordance.shape[1]).bool()
    pred_mask = torch.where(empty[:, None], best, patch)  # the empty-patch rule
    chamfer, point = _contact_scores(points, pred_mask, points, labels, has_contact)
    scored = ~torch.isnan(chamfer)
    return {
        "chamfer_mm": chamfer.numpy(),
        "point_mm": point.numpy(),
        "noncontact_mae": torch.where(has_contact, torch.nan,
                                      (affordance + 1).abs().mean(1)).numpy(),
        "miss_rate": torch.where(scored, empty.float(), torch.nan).numpy(),
    }


def score_points(pred: Tensor, points: Tensor, labels: Tensor,
                 has_contact: Tensor) -> dict[str, np.ndarray]:
    """Per-frame metrics of predicted contact points ``pred`` (F, L, 3) in metres (end to end).

    The L points are the predicted patch, so it is never empty: ``miss_rate`` and
    ``noncontact_mae`` are not defined for this baseline and not returned.
    """
    pred_mask = torch.ones(pred.shape[:2], dtype=torch.bool)
    chamfer, point = _contact_scores(pred.float(), pred_mask, points.float(), labels.float(),
                                     has_contact)
    return {"chamfer_mm": chamfer.numpy(), "point_mm": point.numpy()}


def mean_metrics(scores: Mapping[str, np.ndarray], frames: np.ndarray,
                 metrics: tuple[str, ...]) -> list[tuple[str, float, int]]:
    """``(metric, mean, n_frames)`` over the selected ``frames`` (bool (F,)), NaNs left out.

    A metric with no defined value among the frames gives ``(metric, nan, 0)``; a metric the
    method does not define (absent from ``scores``) is omitted.
    """
    rows = []
    for name in metrics:
        if name not in scores:
            continue
        chosen = scores[name][frames]
        chosen = chosen[~np.isnan(chosen)]
        rows.append((name, float(chosen.mean()) if chosen.size else float("nan"), chosen.size))
    return rows
