"""Frames of a store as tensors, with their labels, loaded once per split; batches; augmentation.

``store.frames(...)`` gives contiguous numpy arrays over Arrow buffers; ``store.dataset.to_torch``
wraps them as tensors without a copy. Labels (and a head's extra targets) are computed here
once, so a training step only indexes tensors.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from store.dataset import to_torch
from store.errors import DataError
from store.schema import SUBSETS
from unic.heads import Head, head_class
from unic.labels import LabelConfig, affordance_labels

if TYPE_CHECKING:
    from unic.model import ModelConfig

__all__ = ["AugmentConfig", "Batch", "FrameSet", "augment", "load_frames"]


@dataclass
class Batch:
    """What one forward pass and its loss need: ``inputs`` (modality -> (B, *shape)),
    ``present`` (modality -> (B,) bool), ``labels`` (B, M) and the head's ``targets``."""

    inputs: dict[str, Tensor]
    present: dict[str, Tensor]
    labels: Tensor
    targets: dict[str, Tensor]


@dataclass
class FrameSet:
    """Model inputs, labels and bookkeeping of F frames (all tensors on the CPU).

    ``inputs`` (modality -> (F, *shape), raw physical values, e.g. ``points`` (F, M, 3) m) and
    ``present`` (modality -> (F,) bool) for the modalities of the store; ``labels`` (F, M) in
    [-1, 1]; ``targets`` the head's extra training targets (name -> (F, ...); the end-to-end
    targets (F, L, 3) m) and the TCP readout's (``tcp``, ``has_tcp``, for ``model.tcp_aux``);
    ``has_contact`` (F,) bool; ``episode_id`` and ``frame_index`` (F,) numpy; ``objects``
    (F,) ``seen``/``unseen`` and ``subsets`` subset name → (F,) bool, from the episode table.
    """

    inputs: dict[str, Tensor]
    present: dict[str, Tensor]
    labels: Tensor
    targets: dict[str, Tensor]
    has_contact: Tensor
    episode_id: np.ndarray
    frame_index: np.ndarray
    objects: np.ndarray
    subsets: dict[str, np.ndarray]

    def __len__(self) -> int:
        return self.labels.shape[0]

    def batch(self, index: Tensor, device: torch.device | str = "cpu",
              modalities: Collection[str] | None = None) -> Batch:
        """The frames ``index`` on ``device``; ``modalities`` limits the inputs copied (a
        model's own)."""

        def move(t: Tensor) -> Tensor:
            return t[index].to(device, non_blocking=True)

        names = self.inputs if modalities is None else modalities
        return Batch({k: move(self.inputs[k]) for k in names},
                     {k: move(self.present[k]) for k in names}, move(self.labels),
                     {k: move(v) for k, v in self.targets.items()})

    def select(self, index: np.ndarray) -> FrameSet:
        """The frames ``index`` (int array) as a new set."""
        t = torch.as_tensor(index, dtype=torch.long)
        return FrameSet({k: v[t] for k, v in self.inputs.items()},
                        {k: v[t] for k, v in self.present.items()}, self.labels[t],
                        {k: v[t] for k, v in self.targets.items()}, self.has_contact[t],
                        self.episode_id[index], self.frame_index[index], self.objects[index],
                        {k: v[index] for k, v in self.subsets.items()})


def load_frames(store: Any, split: str | None, labels: LabelConfig,
                models: Collection[ModelConfig] = ()) -> FrameSet:
    """Load ``split`` of ``store`` (``None``: all frames) and compute its labels, and the
    extra targets of the heads of ``models`` (those that train on this set).

    A split without frames is a :class:`DataError` naming the store (training needs episodes
    on both sides: a store of one episode has no validation split).
    """
    frames = store.frames(split=split)
    if not len(frames):
        where = f"the {split} split" if split else "the store"
        raise DataError(f"{store.path}: {where} has no frames; training and validation need "
                        "episodes on both sides (ingest two or more recordings of seen objects)")
    tensors = to_torch(frames)
    points = tensors.values["points"]
    offsets, values = tensors.contact_offsets, tensors.contact_values
    label = affordance_labels(points, offsets, values, labels)
    targets: dict[str, Tensor] = {}
    for cfg in models:
        targets |= head_class(cfg.head).targets(cfg, points, label)
    if any(cfg.tcp_aux > 0 for cfg in models):
        targets |= _tcp_targets(store, tensors)
    episode_id = np.asarray(frames.episode_id)
    ids, frame_episode = np.unique(episode_id, return_inverse=True)  # episode of each frame
    by_id = {row["episode_id"]: row for row in store.episodes.iter_rows(named=True)}
    rows = [by_id[e] for e in ids.tolist()]
    return FrameSet(
        inputs=tensors.values, present=tensors.present, labels=label, targets=targets,
        has_contact=(offsets[1:] - offsets[:-1]) > 0,
        episode_id=episode_id, frame_index=np.asarray(frames.frame_index),
        objects=np.array([r["object_set"] for r in rows], dtype=object)[frame_episode],
        subsets={s: np.array([bool(r[s]) for r in rows], dtype=bool)[frame_episode]
                 for s in SUBSETS},
    )


def _tcp_targets(store: Any, tensors: Any) -> dict[str, Tensor]:
    """The TCP readout's targets: ``tcp`` (F, 3) m, camera frame, and ``has_tcp`` (F,) bool."""
    present = tensors.present.get("tcp_pose")
    if present is None or not bool(present.any()):
        raise DataError(f"{store.path}: model.tcp_aux needs the TCP pose in the camera frame "
                        "(tcp_pose: a hand-eye calibration, or TF), which no frame of it has")
    return {"tcp": tensors.values["tcp_pose"][:, :3].contiguous(), "has_tcp": present}


@dataclass(frozen=True)
class AugmentConfig:
    """Training augmentation, drawn per frame.

    The cloud: a random rigid motion about its centroid, a rotation of up to ``rotation_deg``
    about a random axis and a shift of up to ``translation`` metres per axis. It stands for
    another camera placement: the labels are distances, which it keeps, and no other modality
    is in the camera frame.

    The gels, each finger drawn on its own: they stand for another sensor of the same model,
    so that the map cannot key on one gel's exact field (docs/model.md). ``tactile_gain`` is
    the relative std of a scale of the whole marker field (gels differ in stiffness, and their
    lighting biases the marker centroids); ``tactile_shift`` the largest shift of the marker
    grid against the gel, in marker pitches (where the tracker's grid registers on the printed
    dots), applied by bilinear resampling; ``tactile_noise`` (mm) white noise per marker (a
    tracker noisier than the rig's). None of them moves a contact. All zero: off. The defaults
    are the recipe checks' strong setting, the tables' recipe (reports/benchmark).
    """

    rotation_deg: float = 15.0
    translation: float = 0.03
    tactile_gain: float = 0.3
    tactile_shift: float = 1.0
    tactile_noise: float = 0.05

    def __post_init__(self) -> None:
        if not 0.0 <= self.rotation_deg <= 180.0 or self.translation < 0:
            raise ValueError("rotation_deg must lie in [0, 180] and translation be >= 0")
        if min(self.tactile_gain, self.tactile_shift, self.tactile_noise) < 0:
            raise ValueError("tactile_gain, tactile_shift and tactile_noise must be >= 0")

    @property
    def moves_clouds(self) -> bool:
        return self.rotation_deg > 0 or self.translation > 0

    @property
    def perturbs_gels(self) -> bool:
        return max(self.tactile_gain, self.tactile_shift, self.tactile_noise) > 0


def augment(batch: Batch, head: Head, cfg: AugmentConfig, generator: torch.Generator) -> None:
    """Augment ``batch`` in place: move each cloud (and the head's camera-frame targets)
    rigidly about its centroid, and perturb each gel's marker field (when the batch has one).
    A missing modality's values are perturbed too; the model sets them aside by ``present``."""
    if cfg.moves_clouds:
        _move_clouds(batch, head, cfg, generator)
    if cfg.perturbs_gels and "tactile" in batch.inputs:
        batch.inputs["tactile"] = _perturb_gels(batch.inputs["tactile"], cfg, generator)


def _move_clouds(batch: Batch, head: Head, cfg: AugmentConfig,
                 generator: torch.Generator) -> None:
    points = batch.inputs["points"]  # (B, M, 3)
    B, like = points.shape[0], {"device": points.device, "dtype": points.dtype}
    axis = F.normalize(torch.randn(B, 3, generator=generator, **like), dim=1)
    angle = (torch.rand(B, generator=generator, **like) * 2 - 1) * math.radians(cfg.rotation_deg)
    cross = torch.zeros(B, 3, 3, **like)  # (B, 3, 3) skew matrices of the axes
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    cross = cross - cross.transpose(1, 2)
    sin, cos = angle.sin()[:, None, None], angle.cos()[:, None, None]
    rot = torch.eye(3, **like) + sin * cross + (1 - cos) * cross @ cross  # Rodrigues
    shift = (torch.rand(B, 1, 3, generator=generator, **like) * 2 - 1) * cfg.translation
    centre = points.mean(1, keepdim=True)  # (B, 1, 3)

    def move(x: Tensor) -> Tensor:
        return (x - centre) @ rot.transpose(1, 2) + centre + shift

    batch.inputs["points"] = move(points)
    head.move_targets(batch.targets, move)
    if "tcp" in batch.targets:  # the TCP readout's, camera frame
        batch.targets["tcp"] = move(batch.targets["tcp"][:, None])[:, 0]


def _perturb_gels(tactile: Tensor, cfg: AugmentConfig, generator: torch.Generator) -> Tensor:
    """``tactile`` (B, G, H, W, 2) with each gel's field shifted, scaled and noised."""
    B, G, H, W, _ = tactile.shape
    like = {"device": tactile.device, "dtype": tactile.dtype}
    field = tactile.reshape(B * G, H, W, 2).permute(0, 3, 1, 2)  # (BG, 2, H, W)
    if cfg.tactile_shift > 0:
        # align_corners grid: one marker pitch is 2 / (n - 1) in normalised coordinates
        step = (torch.rand(B * G, 2, generator=generator, **like) * 2 - 1) * cfg.tactile_shift
        step = step * torch.tensor([2 / max(W - 1, 1), 2 / max(H - 1, 1)], **like)
        theta = torch.zeros(B * G, 2, 3, **like)
        theta[:, 0, 0] = theta[:, 1, 1] = 1
        theta[:, :, 2] = step
        grid = F.affine_grid(theta, [B * G, 2, H, W], align_corners=True)
        field = F.grid_sample(field, grid, mode="bilinear", padding_mode="border",
                              align_corners=True)
    if cfg.tactile_gain > 0:
        field = field * (1 + cfg.tactile_gain * torch.randn(B * G, 1, 1, 1, generator=generator,
                                                              **like))
    if cfg.tactile_noise > 0:
        field = field + cfg.tactile_noise * torch.randn(field.shape, generator=generator, **like)
    return field.permute(0, 2, 3, 1).reshape(B, G, H, W, 2)
