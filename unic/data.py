"""Frames of a store as tensors, with their labels, loaded once per split.

``store.frames(...)`` gives contiguous numpy arrays over Arrow buffers; ``to_torch()`` wraps them
as tensors without a copy. Labels (and the end-to-end targets) are computed here once, so a
training step only indexes tensors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from store.schema import SUBSETS
from unic.labels import LabelConfig, affordance_labels, patch_targets

__all__ = ["INPUTS", "FrameSet", "load_frames"]

INPUTS = ("points", "rotation", "wrench", "tactile", "present")
"""The model's input tensors, in the order of ``UNIC.forward``."""


@dataclass
class FrameSet:
    """Model inputs, labels and bookkeeping of F frames (all tensors on the CPU).

    ``inputs``: ``points`` (F, M, 3) m, ``rotation`` (F, 4), ``wrench`` (F, 6),
    ``tactile`` (F, 2, H, W, 2) mm, ``present`` (F, 4) bool; ``labels`` (F, M) in [-1, 1];
    ``targets`` (F, L, 3) m, the end-to-end targets (only when asked for); ``has_contact`` (F,)
    bool; ``episode_id`` and ``frame_index`` (F,) numpy; ``objects`` (F,) ``seen``/``unseen``
    and ``subsets`` subset name → (F,) bool, from the episode table.
    """

    inputs: dict[str, Tensor]
    labels: Tensor
    targets: Tensor | None
    has_contact: Tensor
    episode_id: np.ndarray
    frame_index: np.ndarray
    objects: np.ndarray
    subsets: dict[str, np.ndarray]

    def __len__(self) -> int:
        return self.labels.shape[0]

    def batch(self, index: Tensor, device: torch.device | str = "cpu") -> dict[str, Tensor]:
        """Inputs, ``labels`` and (if any) ``targets`` of the frames ``index``, on ``device``."""
        out = {name: self.inputs[name][index] for name in INPUTS}
        out["labels"] = self.labels[index]
        if self.targets is not None:
            out["targets"] = self.targets[index]
        return {k: v.to(device, non_blocking=True) for k, v in out.items()}

    def select(self, index: np.ndarray) -> FrameSet:
        """The frames ``index`` (int array) as a new set."""
        t = torch.as_tensor(index, dtype=torch.long)
        return FrameSet({k: v[t] for k, v in self.inputs.items()}, self.labels[t],
                        None if self.targets is None else self.targets[t], self.has_contact[t],
                        self.episode_id[index], self.frame_index[index], self.objects[index],
                        {k: v[index] for k, v in self.subsets.items()})


def load_frames(store: Any, split: str | None, labels: LabelConfig,
                regression_points: int | None = None) -> FrameSet:
    """Load ``split`` of ``store`` (``None``: all frames) and compute its labels.

    ``regression_points`` = L also computes the end-to-end targets (F, L, 3).
    """
    frames = store.frames(split=split)
    tensors = frames.to_torch()
    inputs = {name: tensors[name] for name in INPUTS}
    offsets, values = tensors["contact_offsets"], tensors["contact_values"]
    label = affordance_labels(inputs["points"], offsets, values, labels)
    targets = (patch_targets(inputs["points"], label, regression_points)
               if regression_points else None)
    episode_id = np.asarray(frames.episode_id)
    ids, frame_episode = np.unique(episode_id, return_inverse=True)  # episode of each frame
    by_id = {row["episode_id"]: row for row in store.episodes.iter_rows(named=True)}
    rows = [by_id[e] for e in ids.tolist()]
    return FrameSet(
        inputs=inputs, labels=label, targets=targets,
        has_contact=(offsets[1:] - offsets[:-1]) > 0,
        episode_id=episode_id, frame_index=np.asarray(frames.frame_index),
        objects=np.array([r["object_set"] for r in rows], dtype=object)[frame_episode],
        subsets={s: np.array([bool(r[s]) for r in rows], dtype=bool)[frame_episode]
                 for s in SUBSETS},
    )
