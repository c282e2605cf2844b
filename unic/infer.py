"""The inference API a robot program calls: checkpoint in, frames in, contact out.

    est = ContactEstimator.load("runs/unic/seed0", device="cpu")
    pred = est.predict(points=cloud, rotation=quat, wrench=ft, tactile=markers)
    pred.affordance   # (B, M) in [-1, 1]
    pred.patches[0]   # (K, 3) contact patch of frame 0, metres, camera frame

Any subset of modalities may be given (``None`` or ``missing=(...)``: missing, replaced by
mask tokens; ``points`` is required). Inputs are validated: a wrong shape, NaN or infinity is an
:class:`InputError` naming the input and the expected shape, never a wrong map.

The default fast path runs a TorchScript trace of the model, frozen (weights folded in as
constants), with the encoders of the missing modalities left out: one trace per set of missing
modalities, made on first use (about 0.3 s). It gives the eager model's map to float rounding
(tested); ``fast=False`` runs the eager model. See docs/model.md for the latency figures.
"""

from __future__ import annotations

import warnings
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from store.errors import DataError
from unic.checkpoint import Checkpoint, build_model, read_checkpoint
from unic.data import INPUTS
from unic.model import MODALITY_NAMES, UNIC, ModelConfig

__all__ = ["ContactEstimator", "InputError", "Prediction", "Skipping"]

_UNIT_TOLERANCE = 1e-3  # |norm(q) - 1| above this is not a unit quaternion


class InputError(DataError, ValueError):
    """A frame that does not fit the model: wrong shape, NaN/inf, unknown modality."""


@dataclass(frozen=True)
class Prediction:
    """Estimated contact of B frames.

    ``affordance`` (B, M) in [-1, 1] (``None`` for the end-to-end baseline, which predicts no
    map); ``patches``: per frame the contact patch (K, 3), metres, camera frame: the points with
    affordance > 0 (empty: no contact), or the L regressed points; ``contact`` (B,) bool: the
    patch is not empty (end to end: its mean lies 5 cm or more from the camera, which sees
    nothing nearer; the baseline regresses no contact to the origin).
    """

    affordance: np.ndarray | None
    patches: list[np.ndarray]
    contact: np.ndarray


class Skipping(torch.nn.Module):
    """``model`` with the modalities ``skip`` missing from every frame (encoders not run)."""

    def __init__(self, model: UNIC, skip: tuple[str, ...]) -> None:
        super().__init__()
        self.model, self.skip = model, skip

    def forward(self, *inputs: Tensor) -> Tensor:
        return self.model(*inputs, skip=self.skip)


class ContactEstimator:
    """A trained model ready for inference on ``device``; ``checkpoint`` is the
    :class:`~unic.checkpoint.Checkpoint` it was loaded from (``meta["method"]``,
    ``train_config()``), or None."""

    def __init__(self, model: UNIC, device: str | torch.device = "cpu", fast: bool = True,
                 checkpoint: Checkpoint | None = None):
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.fast = fast
        self.checkpoint = checkpoint
        self._traced: dict[tuple[str, ...], torch.jit.ScriptModule] = {}

    @classmethod
    def load(cls, checkpoint: str | Path, device: str | torch.device = "cpu",
             fast: bool = True, expected: ModelConfig | None = None) -> ContactEstimator:
        """Load a checkpoint file or run folder; raises :class:`store.errors.CheckpointError`,
        also when ``expected`` is given and the checkpoint's architecture differs from it."""
        ckpt = read_checkpoint(checkpoint)
        return cls(build_model(ckpt, expected), device, fast, ckpt)

    @property
    def modalities(self) -> tuple[str, ...]:
        """The modalities the model uses (others given to :meth:`predict` are ignored)."""
        return self.model.cfg.modalities

    def predict(self, points: Any, rotation: Any = None, wrench: Any = None, tactile: Any = None,
                missing: Collection[str] = ()) -> Prediction:
        """Contact of one frame (``points`` (M, 3)) or a batch (``points`` (B, M, 3)).

        ``rotation`` (4,) unit quaternion (x, y, z, w), ``wrench`` (6,) N and N*m, ``tactile``
        (2, H, W, 2) mm, each with a leading B for a batch; ``None`` or a name in ``missing``:
        that modality is missing.
        """
        inputs, skip = self._inputs(points, rotation, wrench, tactile, missing)
        with torch.inference_mode():
            out = self._forward(inputs, skip).float().cpu()
        xyz = inputs["points"].cpu().numpy()  # (B, M, 3)
        if self.model.cfg.head == "regression":
            patches = list(out.numpy())
            contact = np.linalg.norm(out.mean(1).numpy(), axis=1) >= 0.05
            return Prediction(None, patches, contact)
        affordance = out.numpy()
        patches = [x[a > 0] for x, a in zip(xyz, affordance, strict=True)]
        return Prediction(affordance, patches, (affordance > 0).any(1))

    # ------------------------------------------------------------------ internals

    def _forward(self, inputs: dict[str, Tensor], skip: tuple[str, ...]) -> Tensor:
        args = tuple(inputs[k] for k in INPUTS)
        if not self.fast:
            return self.model(*args, skip=skip)
        if skip not in self._traced:
            self._traced[skip] = self._trace(args, skip)
        return self._traced[skip](*args)

    def _trace(self, args: tuple[Tensor, ...], skip: tuple[str, ...]) -> torch.jit.ScriptModule:
        """A frozen TorchScript trace of the model with the ``skip`` encoders left out."""
        with warnings.catch_warnings(), torch.no_grad():
            # TorchScript is deprecated (torch 2.13 warns), and still the fastest path here.
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            traced = torch.jit.trace(Skipping(self.model, skip).eval(), args, check_trace=False)
            return torch.jit.freeze(traced)

    def _inputs(self, points: Any, rotation: Any, wrench: Any, tactile: Any,
                missing: Collection[str]) -> tuple[dict[str, Tensor], tuple[str, ...]]:
        """Validated (B, ...) float32 tensors on the device, and the missing modalities.

        Checks run in NumPy (cheaper than torch ops on arrays this small). Inputs the model will
        not read (missing or unused modalities) become (B, 1) zeros.
        """
        unknown = sorted(set(missing) - set(MODALITY_NAMES))
        if unknown:
            raise InputError(f"missing: unknown modality {unknown[0]!r} "
                             f"(modalities: {', '.join(MODALITY_NAMES)})")
        given = {"points": points, "rotation": rotation, "wrench": wrench, "tactile": tactile}
        if points is None or "points" in missing:
            raise InputError("points: required (the affordance map is defined on them)")
        skip = tuple(n for n in self.modalities if n in missing or given[n] is None)
        xyz = _array("points", points)
        single = xyz.ndim == len(self.model.shapes["points"])
        batch = 1 if single else xyz.shape[0]
        arrays = {}
        for name in MODALITY_NAMES:
            if name not in self.modalities or name in skip:
                arrays[name] = np.zeros((batch, 1), np.float32)
                continue
            a = xyz if name == "points" else _array(name, given[name])
            want = self.model.shapes[name] if single else (batch, *self.model.shapes[name])
            if a.shape != want:
                form = "one frame" if single else f"a batch of {batch} frames (from points)"
                raise InputError(f"{name}: shape {a.shape}, expected {want} for {form}")
            if not np.isfinite(a).all():
                raise InputError(f"{name}: contains NaN or infinity")
            arrays[name] = a[None] if single else a
        if "rotation" in self.modalities and "rotation" not in skip:
            arrays["rotation"] = _canonical_quaternion(arrays["rotation"])
        present = np.array([n not in skip for n in MODALITY_NAMES])
        arrays["present"] = np.repeat(present[None], batch, axis=0)  # (B, 4)
        return ({k: torch.from_numpy(np.ascontiguousarray(v)).to(self.device)
                 for k, v in arrays.items()}, skip)


def _array(name: str, value: Any) -> np.ndarray:
    """``value`` (array-like or tensor) as a float32 NumPy array."""
    if isinstance(value, Tensor):
        value = value.detach().cpu().numpy()
    try:
        return np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array ({exc})") from None


def _canonical_quaternion(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (B, 4) with w >= 0 (the store's convention); others are refused."""
    norm = np.linalg.norm(q, axis=1)
    if (np.abs(norm - 1) > _UNIT_TOLERANCE).any():
        worst = norm[np.argmax(np.abs(norm - 1))]
        raise InputError(f"rotation: not a unit quaternion (norm {worst:.4g})")
    return np.where(q[:, 3:] < 0, -q, q).astype(np.float32)
