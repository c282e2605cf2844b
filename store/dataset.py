"""Torch views of :class:`store.reader.FrameArrays` (the one store module that imports torch)."""

from __future__ import annotations

import warnings

import numpy as np
import torch
from torch.utils.data import Dataset

from store.reader import FrameArrays
from store.schema import MODALITIES

__all__ = ["FrameDataset", "to_torch"]


def to_torch(frames: FrameArrays) -> dict[str, torch.Tensor]:
    """Tensors sharing memory with ``frames`` (``torch.from_numpy``, no copy; do not write
    into them in place).

    Keys: ``points`` (F, M, 3), ``rotation`` (F, 4), ``wrench`` (F, 6), ``tactile``
    (F, 2, H, W, 2) float32; ``present`` (F, 4) bool in :data:`MODALITIES` order (one stacked
    copy); ``contact_offsets`` (F + 1,) int64; ``contact_values`` (C, 3) float32.
    """
    out = {name: _tensor(getattr(frames, name)) for name in
           ("points", "rotation", "wrench", "tactile", "contact_offsets", "contact_values")}
    out["present"] = torch.from_numpy(
        np.stack([frames.present[m.name] for m in MODALITIES], axis=1))  # (F, 4)
    return out


def _tensor(array: np.ndarray) -> torch.Tensor:
    with warnings.catch_warnings():
        # Arrays viewing Arrow buffers are flagged read-only; the tensor shares that memory,
        # so callers must not write into it in place (normalise out of place).
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(array)


class FrameDataset(Dataset):
    """Map-style dataset over frames: item i is a dict of tensors of frame i.

    ``points`` (M, 3), ``rotation`` (4,), ``wrench`` (6,), ``tactile`` (2, H, W, 2), ``present``
    (4,) bool, ``contact_points`` (N_i, 3) (variable length: batch with a custom collate or
    use :func:`to_torch` on a whole selection instead).
    """

    def __init__(self, frames: FrameArrays):
        self.frames = frames
        self.tensors = to_torch(frames)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        t = self.tensors
        lo, hi = int(t["contact_offsets"][i]), int(t["contact_offsets"][i + 1])
        item = {k: t[k][i] for k in ("points", "rotation", "wrench", "tactile", "present")}
        item["contact_points"] = t["contact_values"][lo:hi]
        return item
