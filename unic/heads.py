"""Heads: what the model makes of its global feature, and everything that depends on it.

A head owns its network, its training targets, its loss, its decoding (output -> contact
patches, with the thresholds of its config) and its scoring (output -> the per-frame
quantities of ``unic.metrics``). The model, training, validation, inference and evaluation
call these methods and never ask which head they have: a new head is one class here, one
:data:`HEADS` entry and its test.

- ``sampling`` (UNIC and the affordance baselines): the global feature broadcast to every
  point, concatenated with its coordinates, an MLP per point: the affordance map (B, M).
- ``regression`` (the end-to-end baseline): an MLP from the global feature to L points
  (B, L, 3), trained with a Chamfer loss against the true patch downsampled to L points.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from unic.labels import patch_targets
from unic.layers import Normalize, mlp
from unic.metrics import FrameScores, contact_scores

if TYPE_CHECKING:
    from unic.config import TrainConfig
    from unic.model import ModelConfig

__all__ = ["HEADS", "Head", "Prediction", "RegressionHead", "SamplingHead", "head_class"]


@dataclass(frozen=True)
class Prediction:
    """Estimated contact of B frames.

    ``affordance`` (B, M) in [-1, 1] (``None`` for a head that predicts no map), a value per
    point of ``points`` (B, M, 3), the clouds the model saw (a raw cloud cropped and sampled);
    ``patches``: per frame the contact patch (K, 3), metres (empty: no contact); ``contact``
    (B,) bool: the frame is in contact. Coordinates are in the camera frame, or in the frame
    :meth:`transformed` maps them to.
    """

    affordance: np.ndarray | None
    patches: list[np.ndarray]
    contact: np.ndarray
    points: np.ndarray

    @property
    def contact_point(self) -> np.ndarray:
        """Per frame the mean of its contact patch (B, 3), metres; NaN where not in contact."""
        return np.stack([p.mean(0) if c and len(p) else np.full(3, np.nan, np.float32)
                         for p, c in zip(self.patches, self.contact, strict=True)]
                        ).astype(np.float32)

    def transformed(self, transform: np.ndarray) -> Prediction:
        """The prediction with ``points`` and ``patches`` mapped by the rigid ``transform``
        (4, 4), which takes camera-frame coordinates to another frame (e.g. ``base_link``,
        from TF or a calibration): ``p' = R p + t``."""
        rotation, shift = transform[:3, :3].astype(np.float32), transform[:3, 3].astype(
            np.float32)
        return replace(self, points=self.points @ rotation.T + shift,
                       patches=[p @ rotation.T + shift for p in self.patches])


class Head(nn.Module):
    """Base of the heads. ``produces_map``: the output is an affordance map over the points.

    ``forward(g, xyz, norm)`` takes the global feature (B, D), the normalised points (B, M, 3)
    and the point normaliser, and returns the output in physical units (in training mode as
    the loss needs it, otherwise as inference reports it).
    """

    produces_map: ClassVar[bool]

    @classmethod
    def targets(cls, cfg: ModelConfig, points: Tensor, labels: Tensor) -> dict[str, Tensor]:
        """Training targets beyond the labels, computed once per split: name -> (F, ...)."""
        return {}

    def move_targets(self, targets: dict[str, Tensor],
                     move: Callable[[Tensor], Tensor]) -> None:
        """Apply a training augmentation's rigid motion ``move`` to the camera-frame targets."""

    def loss(self, out: Tensor, labels: Tensor, targets: Mapping[str, Tensor],
             cfg: TrainConfig, norm: Normalize) -> Tensor:
        raise NotImplementedError

    def decode(self, out: Tensor, points: Tensor) -> Prediction:
        """Contact patches of the (eval-mode) output for the clouds ``points`` (B, M, 3)."""
        raise NotImplementedError

    def score(self, out: Tensor, points: Tensor, labels: Tensor,
              has_contact: Tensor) -> FrameScores:
        """The per-frame quantities of the metrics, for eval-mode outputs of F frames."""
        raise NotImplementedError


class SamplingHead(Head):
    """Affordance score of every point from the global feature and its coordinates → (B, M).

    The first layer acts on ``concat(g, xyz)``; it is computed as ``W_g g + W_x xyz``, which is
    the same product, so the (B, D) feature is never copied to the M points. The output is
    linear (no tanh: a tanh saturated at -1, where almost every label lies, stops the gradient
    of the few positive points) and clamped to [-1, 1] outside training. The patch is the
    points above ``cfg.patch_threshold`` (the paper's 0).
    """

    produces_map = True

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.threshold = cfg.patch_threshold
        self.global_in = nn.Linear(cfg.width, cfg.head_hidden[0])
        self.point_in = nn.Linear(3, cfg.head_hidden[0], bias=False)
        self.mlp = mlp(*cfg.head_hidden, 1)

    def forward(self, g: Tensor, xyz: Tensor, norm: Normalize) -> Tensor:
        h = self.global_in(g)[:, None, :] + self.point_in(xyz)  # (B, M, H)
        # The per-point layers on (B * M, H): 2-D products, which ONNX Runtime fuses with
        # their biases (bench.model_latency).
        out = self.mlp(F.relu(h).flatten(0, 1)).view(xyz.shape[:2])  # (B, M)
        return out if self.training else out.clamp(-1.0, 1.0)

    def loss(self, out: Tensor, labels: Tensor, targets: Mapping[str, Tensor],
             cfg: TrainConfig, norm: Normalize) -> Tensor:
        """The map's loss, ``cfg.loss``: ``mse`` against the labels; ``weighted_mse`` with the
        points of the true patch weighing ``cfg.positive_weight`` (the others 1); ``bce`` the
        cross-entropy of the logit ``cfg.logit_scale`` x map against the labels mapped to
        [0, 1] (so the patch rule, map > 0, is probability > 0.5), the true patch's points
        weighing ``positive_weight``; ``focal`` that times (1 - p_t)^``focal_gamma``."""
        positive = labels > 0  # (B, M)
        if cfg.loss == "mse":
            return (out - labels).square().mean()
        weight = 1.0 + (cfg.positive_weight - 1.0) * positive  # (B, M)
        if cfg.loss == "weighted_mse":
            return (weight * (out - labels).square()).sum() / weight.sum()
        logit, target = cfg.logit_scale * out, (labels + 1.0) / 2.0
        ce = F.binary_cross_entropy_with_logits(logit, target, reduction="none")  # (B, M)
        if cfg.loss == "focal":
            p = torch.sigmoid(logit)
            p_t = p * target + (1.0 - p) * (1.0 - target)
            ce = ce * (1.0 - p_t).pow(cfg.focal_gamma)
        return (weight * ce).sum() / weight.sum()

    def decode(self, out: Tensor, points: Tensor) -> Prediction:
        affordance = out.numpy()
        patch = affordance > self.threshold
        xyz = points.numpy()
        patches = [x[p] for x, p in zip(xyz, patch, strict=True)]
        return Prediction(affordance, patches, patch.any(1), xyz)

    def score(self, out: Tensor, points: Tensor, labels: Tensor,
              has_contact: Tensor) -> FrameScores:
        """An empty predicted patch is scored by its single highest point (and is a miss)."""
        affordance, points, labels = out.float(), points.float(), labels.float()
        pred_mask, empty = self.scored_patch(affordance)
        chamfer, point = contact_scores(points, pred_mask, points, labels, has_contact)
        return FrameScores(chamfer, point, empty, affordance, has_contact)

    def scored_patch(self, affordance: Tensor) -> tuple[Tensor, Tensor]:
        """The points (F, M) bool the metrics score for the maps ``affordance`` (F, M): the
        patch, or the single highest point where the patch is empty; and that emptiness (F,)."""
        patch = affordance > self.threshold  # (F, M)
        empty = ~patch.any(1)  # (F,)
        best = F.one_hot(affordance.argmax(1), affordance.shape[1]).bool()
        return torch.where(empty[:, None], best, patch), empty


class RegressionHead(Head):
    """L contact points regressed from the global feature → (B, L, 3) metres, camera frame.

    The MLP predicts normalised coordinates, mapped back to metres by the point normaliser.
    A frame is in contact when the mean of its L points lies ``cfg.contact_distance`` or more
    from the camera (which sees nothing nearer): no contact is regressed to the origin.
    """

    produces_map = False

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.points = cfg.regression_points
        self.contact_distance = cfg.contact_distance
        self.mlp = mlp(cfg.width, *cfg.head_hidden, 3 * cfg.regression_points)

    def forward(self, g: Tensor, xyz: Tensor, norm: Normalize) -> Tensor:
        out = self.mlp(g).view(-1, self.points, 3)  # (B, L, 3) normalised
        return out * norm.std + norm.mean  # (B, L, 3) metres

    @classmethod
    def targets(cls, cfg: ModelConfig, points: Tensor, labels: Tensor) -> dict[str, Tensor]:
        """``targets`` (F, L, 3): the true patch downsampled to L points (origin: none)."""
        return {"targets": patch_targets(points, labels, cfg.regression_points)}

    def move_targets(self, targets: dict[str, Tensor],
                     move: Callable[[Tensor], Tensor]) -> None:
        """The targets move with their cloud, except the zeros of no contact (a code, not
        points of the scene)."""
        t = targets["targets"]  # (B, L, 3)
        no_contact = (t == 0).all(2).all(1)[:, None, None]  # (B, 1, 1)
        targets["targets"] = torch.where(no_contact, t, move(t))

    def loss(self, out: Tensor, labels: Tensor, targets: Mapping[str, Tensor],
             cfg: TrainConfig, norm: Normalize) -> Tensor:
        """Squared Chamfer distance of the regressed points, in units of the cloud's RMS
        standard deviation (so that it is of order one, like the map's loss)."""
        unit = norm.std.square().mean().sqrt()
        d = torch.cdist(out / unit, targets["targets"] / unit).square()  # (B, L, L)
        return d.amin(2).mean() + d.amin(1).mean()

    def decode(self, out: Tensor, points: Tensor) -> Prediction:
        """The L points are the patch of a frame in contact; a frame out of contact has an
        empty patch (its points are the code for no contact, not a place in the scene)."""
        xyz = out.numpy()  # (B, L, 3)
        contact = np.linalg.norm(xyz.mean(1), axis=1) >= self.contact_distance  # (B,)
        patches = [p if c else p[:0] for p, c in zip(xyz, contact, strict=True)]
        return Prediction(None, patches, contact, points.numpy())

    def score(self, out: Tensor, points: Tensor, labels: Tensor,
              has_contact: Tensor) -> FrameScores:
        """All L points are scored on every frame, whatever :meth:`decode` says of contact
        (the paper's rule for the baseline; it has no ``miss_rate``)."""
        pred_mask = torch.ones(out.shape[:2], dtype=torch.bool)
        chamfer, point = contact_scores(out.float(), pred_mask, points.float(), labels.float(),
                                        has_contact)
        return FrameScores(chamfer, point, None, None, has_contact)


HEADS: dict[str, type[Head]] = {"sampling": SamplingHead, "regression": RegressionHead}
"""Head name (``ModelConfig.head``) -> class."""


def head_class(name: str) -> type[Head]:
    """The head called ``name``; an unknown name is a ``ValueError`` listing the known."""
    try:
        return HEADS[name]
    except KeyError:
        raise ValueError(f"unknown head {name!r} (heads: {', '.join(HEADS)})") from None
