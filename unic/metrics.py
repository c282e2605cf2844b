"""The contact metrics: one function per metric spec, shared by training validation and evaluation.

The specs (name, subsets, kind, unit, labels) are declared once in ``store.schema.METRICS``;
this module holds the function of each, :data:`FUNCTIONS`. A head (``unic.heads``) turns its
output into :class:`FrameScores` (its predicted patch scored against the true one); every
metric is then a function of those. A contact patch is the set of cloud points with
affordance > 0, for the prediction and for the labels alike (the end-to-end baseline predicts
its patch directly, as L points). Per frame:

- ``chamfer_mm``: Chamfer distance between predicted and true patch: the mean distance from each
  point of one patch to the nearest point of the other, averaged over both directions, in mm
  (all-contact subset).
- ``point_mm``: distance between the means of the predicted and the true patch, in mm
  (single-contact subset).
- ``noncontact_mae``: mean absolute error of the map against all -1 (no-contact subset; not
  defined for a head that predicts no map).
- ``miss_rate``: 1 for a contact frame whose predicted patch is empty, else 0. Such a frame is
  still scored: its patch is then the single point of highest affordance.

Contact metrics are only defined for frames with annotated contact whose true patch is not empty;
a contact annotated where the cloud has no point within the label's positive radius (occluded)
gives NaN there and is left out of the means, so ``n_frames`` counts the frames scored. A
frame without annotated contact gets NaN contact metrics and a ``noncontact_mae``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from store.schema import METRIC_NAMES

__all__ = ["FUNCTIONS", "FrameScores", "chamfer_and_point", "chamfer_halves", "contact_scores",
           "mean_metrics", "scores"]

_CHUNK = 64  # frames per distance block: _CHUNK * P * G floats


@dataclass(frozen=True)
class FrameScores:
    """What the metric functions read, per frame of F.

    ``chamfer`` and ``point`` (F,) mm between the predicted and the true patch, NaN where the
    frame is not scored; ``empty`` (F,) bool, the predicted patch was empty (None for a head
    whose patch never is); ``affordance`` (F, M) the predicted map (None for a head without
    one); ``has_contact`` (F,) bool, the frame has annotated contact.
    """

    chamfer: Tensor
    point: Tensor
    empty: Tensor | None
    affordance: Tensor | None
    has_contact: Tensor


def _miss_rate(s: FrameScores) -> Tensor | None:
    if s.empty is None:
        return None
    return torch.where(~torch.isnan(s.chamfer), s.empty.float(), torch.nan)


def _noncontact_mae(s: FrameScores) -> Tensor | None:
    if s.affordance is None:
        return None
    return torch.where(s.has_contact, torch.nan, (s.affordance + 1).abs().mean(1))


FUNCTIONS: dict[str, Callable[[FrameScores], Tensor | None]] = {
    "chamfer_mm": lambda s: s.chamfer,
    "point_mm": lambda s: s.point,
    "noncontact_mae": _noncontact_mae,
    "miss_rate": _miss_rate,
}
"""Metric name -> its per-frame function ((F,), NaN where undefined; None: not defined for the
head that made the scores)."""
assert tuple(FUNCTIONS) == METRIC_NAMES  # one function per spec, in order


def scores(s: FrameScores) -> dict[str, np.ndarray]:
    """Every metric the head defines, per frame (each (F,), NaN where undefined)."""
    out = {}
    for name, fn in FUNCTIONS.items():
        value = fn(s)
        if value is not None:
            out[name] = value.float().numpy()
    return out


def _gather(points: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Masked points (B, M, 3) + (B, M) compacted to (B, K, 3) + (B, K), K = most selected."""
    k = max(int(mask.sum(1).max()), 1) if mask.numel() else 1
    order = torch.argsort((~mask).to(torch.uint8), dim=1, stable=True)[:, :k]  # (B, K)
    return torch.gather(points, 1, order[..., None].expand(-1, -1, 3)), torch.gather(mask, 1, order)


def chamfer_halves(pred: Tensor, pred_mask: Tensor, true: Tensor,
                   true_mask: Tensor) -> tuple[Tensor, Tensor]:
    """The two directed halves of the Chamfer distance (both (B,), float64, input units):
    *accuracy*, the mean distance of the valid predicted points to their nearest valid true
    point, and *completeness*, that of the valid true points to their nearest predicted one.

    ``pred`` (B, P, 3) with validity ``pred_mask`` (B, P) and ``true`` (B, G, 3) with
    ``true_mask`` (B, G); each set must hold at least one valid point. Distances are exact
    per-coordinate differences in float64 (not ``cdist``'s matrix-product form, whose
    rounding grows with the coordinates' size). The Chamfer distance is their mean.
    """
    d = torch.cdist(pred.double(), true.double(), compute_mode="donot_use_mm_for_euclid_dist")
    to_true = d.masked_fill(~true_mask[:, None, :], torch.inf).amin(2)  # (B, P)
    to_pred = d.masked_fill(~pred_mask[:, :, None], torch.inf).amin(1)  # (B, G)
    return (to_true.where(pred_mask, 0.0).sum(1) / pred_mask.sum(1),
            to_pred.where(true_mask, 0.0).sum(1) / true_mask.sum(1))


def chamfer_and_point(pred: Tensor, pred_mask: Tensor, true: Tensor,
                      true_mask: Tensor) -> tuple[Tensor, Tensor]:
    """Chamfer distance and distance of the means (both (B,), input units) of two point sets.

    ``pred`` (B, P, 3) with validity ``pred_mask`` (B, P) and ``true`` (B, G, 3) with
    ``true_mask`` (B, G); each set must hold at least one valid point. The Chamfer distance
    is the mean of :func:`chamfer_halves`.
    """
    accuracy, completeness = chamfer_halves(pred, pred_mask, true, true_mask)  # (B,), (B,)
    chamfer = 0.5 * (accuracy + completeness)
    n_pred, n_true = pred_mask.sum(1), true_mask.sum(1)  # (B,), (B,)
    mean_pred = (pred.double() * pred_mask[..., None]).sum(1) / n_pred[:, None]  # (B, 3)
    mean_true = (true.double() * true_mask[..., None]).sum(1) / n_true[:, None]  # (B, 3)
    return chamfer.float(), (mean_pred - mean_true).norm(dim=1).float()


def contact_scores(pred: Tensor, pred_mask: Tensor, points: Tensor, labels: Tensor,
                   has_contact: Tensor) -> tuple[Tensor, Tensor]:
    """Per-frame Chamfer and point distance in mm of the predicted patch ``pred`` (F, P, 3)
    with validity ``pred_mask`` (F, P) (each frame at least one point) against the true patch
    (the ``points`` (F, M, 3) whose ``labels`` are > 0); NaN where the true patch is missing."""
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


def mean_metrics(values: Mapping[str, np.ndarray], frames: np.ndarray,
                 metrics: tuple[str, ...]) -> list[tuple[str, float, int]]:
    """``(metric, mean, n_frames)`` over the selected ``frames`` (bool (F,)), NaNs left out.

    A metric with no defined value among the frames gives ``(metric, nan, 0)``; a metric the
    method does not define (absent from ``values``) is omitted.
    """
    rows = []
    for name in metrics:
        if name not in values:
            continue
        chosen = values[name][frames]
        chosen = chosen[~np.isnan(chosen)]
        rows.append((name, float(chosen.mean()) if chosen.size else float("nan"), chosen.size))
    return rows
