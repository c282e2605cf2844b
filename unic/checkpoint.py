"""Checkpoints: one safetensors file, tensors plus a JSON header; never pickle.

Every tensor state (model parameters and buffers, the normaliser included, and the optimiser
moments) is a safetensors tensor: ``model.<name>``, ``optim.<param index>.<key>``. The resolved
config, the shape table and the scalar training state (epoch, step, optimiser hyperparameters)
are JSON under the safetensors metadata key ``unic``. One file, published atomically
(``store.atomic``): a crash leaves the previous checkpoint intact.

A checkpoint may come from anyone, so reading one trusts nothing in it: its JSON header is
refused past :data:`MAX_HEADER_BYTES` or :data:`MAX_DEPTH` levels of nesting, and before a
model is built its declared sizes are checked (by the config itself, against
:data:`unic.model.SIZE_LIMITS`, as in training) and the shape table against
:data:`MAX_SHAPE_ELEMENTS`; then the model is built on PyTorch's ``meta``
device (no memory) and its tensor shapes compared with the checkpoint's own, so that nothing
is allocated for a model the file does not hold.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file
from torch import nn

from store.atomic import atomic_file
from store.config import config_diff, deep_update, from_mapping, to_dict
from store.errors import CheckpointError, ConfigError, DataError
from store.meta import json_depth, read_meta
from store.preprocess import Preprocess
from unic.config import TrainConfig
from unic.model import UNIC, ModelConfig

__all__ = ["CHECKPOINT", "FORMAT", "LEGACY", "MAX_DEPTH", "MAX_HEADER_BYTES",
           "MAX_SHAPE_ELEMENTS", "Checkpoint", "build_model", "check_sizes",
           "load_state", "read_checkpoint", "write_checkpoint"]

FORMAT = "unic.checkpoint/1"
CHECKPOINT = "checkpoint.safetensors"
"""File name of a run's checkpoint inside its run folder."""

MAX_HEADER_BYTES = 1 << 20
"""Largest JSON header of a checkpoint (a real one is a few kB)."""
MAX_DEPTH = 16
"""Deepest nesting of the JSON header (a real one has 4 levels)."""
MAX_SHAPE_ELEMENTS = 1 << 22
"""Largest per-frame element count of one entry of a checkpoint's shape table."""

LEGACY: dict[str, Any] = {
    "loss": "weighted_mse", "train_eval_frames": 0,
    "model": {"modality_dropout": 0.0, "missing": "mask_token"},
}
"""What a checkpoint written before a config key existed trained with: its config is read as
this, then the checkpoint's own keys (the one place where older checkpoints are brought up to
date; the state-dict keys never changed)."""


class Checkpoint:
    """A checkpoint read back: ``meta`` (the JSON header) and ``tensors`` (name → tensor)."""

    def __init__(self, path: Path, meta: dict[str, Any], tensors: dict[str, torch.Tensor]):
        self.path, self.meta, self.tensors = path, meta, tensors

    def section(self, prefix: str) -> dict[str, torch.Tensor]:
        """The tensors under ``prefix.`` with the prefix removed."""
        n = len(prefix) + 1
        return {k[n:]: v for k, v in self.tensors.items() if k.startswith(prefix + ".")}

    def shapes(self) -> dict[str, tuple[int, ...]]:
        """The per-frame shape table the model was built for (name → shape)."""
        try:
            return {str(k): tuple(int(n) for n in v) for k, v in self.meta["shapes"].items()}
        except (KeyError, AttributeError, TypeError, ValueError):
            raise CheckpointError(f"{self.path}: no readable shape table") from None

    def model_config(self) -> ModelConfig:
        """The architecture the checkpoint declares."""
        return self.train_config().model

    def preprocess(self) -> tuple[Preprocess, str]:
        """The crop and sampling of the store the model was trained on, and where they were
        found: ``"checkpoint"`` (its ``preprocess`` entry, written since training records
        it), ``"store"`` (an older checkpoint: the ``dataset.json`` of the store version it
        names, if still there) or ``"defaults"`` (neither: ingest's defaults)."""
        if "preprocess" in self.meta:
            try:
                return from_mapping(Preprocess, self.meta["preprocess"],
                                    f"{self.path} preprocess"), "checkpoint"
            except ConfigError as exc:
                raise CheckpointError(str(exc)) from None
        stored = self.meta.get("store") or {}
        try:
            meta, version = read_meta(Path(stored["path"]))
            if version == stored["version"]:
                return Preprocess.from_meta(meta, f"{stored['path']}/dataset.json"), "store"
        except (KeyError, TypeError, DataError, ConfigError):
            pass
        return Preprocess(), "defaults"

    def train_config(self) -> TrainConfig:
        """The resolved protocol of the run (method overrides applied): labels, K, ...; keys
        the checkpoint predates take their :data:`LEGACY` values."""
        try:
            config = deep_update(LEGACY, self.meta["config"])
            return from_mapping(TrainConfig, config, f"{self.path} config")
        except (KeyError, ConfigError, TypeError, AttributeError, ValueError) as exc:
            raise CheckpointError(f"{self.path}: config unreadable ({exc})") from None


def write_checkpoint(path: Path, model: nn.Module, meta: Mapping[str, Any],
                     optimizer: torch.optim.Optimizer | None = None) -> None:
    """Write ``model`` (and ``optimizer``) state with the JSON ``meta`` to ``path``, atomically."""
    tensors = {f"model.{k}": v.detach().contiguous() for k, v in model.state_dict().items()}
    header = {"format": FORMAT, **meta}
    if optimizer is not None:
        state = optimizer.state_dict()
        for index, slots in state["state"].items():
            for key, value in slots.items():
                tensors[f"optim.{index}.{key}"] = torch.as_tensor(value).detach().contiguous()
        header["optimizer"] = state["param_groups"]
    with atomic_file(path) as tmp:
        save_file({k: v.cpu() for k, v in tensors.items()}, str(tmp),
                  metadata={"unic": json.dumps(header)})


def read_checkpoint(path: str | Path) -> Checkpoint:
    """Read a checkpoint file (or the one in a run folder).

    A missing, truncated or foreign file is a :class:`CheckpointError` naming it.
    """
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        with safe_open(str(path), framework="pt") as fh:
            header = (fh.metadata() or {}).get("unic")
            tensors = {name: fh.get_tensor(name) for name in fh.keys()}  # noqa: SIM118 (no __iter__)
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{path}: truncated or not a safetensors file ({exc})") from None
    meta = _header(path, header)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a UNIC checkpoint (no '{FORMAT}' header)")
    return Checkpoint(path, meta, tensors)


def _header(path: Path, text: str | None) -> Any:
    """The parsed JSON header (None when absent or not JSON); one past the size or depth
    limits is a :class:`CheckpointError`."""
    if not text:
        return None
    if len(text) > MAX_HEADER_BYTES:
        raise CheckpointError(f"{path}: checkpoint header is {len(text)} bytes, more than "
                              f"{MAX_HEADER_BYTES}")
    depth = json_depth(text)
    if depth > MAX_DEPTH:
        raise CheckpointError(f"{path}: checkpoint header nests {depth} levels deep, more "
                              f"than {MAX_DEPTH}")
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return None


def build_model(ckpt: Checkpoint, expected: ModelConfig | None = None) -> UNIC:
    """The model of a checkpoint, with its weights and normaliser.

    With ``expected``, a checkpoint of another architecture is refused, naming the differing
    keys; so are state dicts whose tensor names or shapes do not fit the declared config.
    """
    cfg = ckpt.model_config()
    if expected is not None:
        diff = config_diff(to_dict(expected), to_dict(cfg))
        if diff:
            raise CheckpointError(f"{ckpt.path}: checkpoint is of another architecture "
                                  f"(differs in model.{', model.'.join(diff)})")
    shapes = ckpt.shapes()  # the config's sizes were checked as it was read
    check_sizes(shapes, ckpt.path)
    state = ckpt.section("model")
    try:
        with torch.device("meta"):  # shapes only: nothing allocated yet
            load_state(UNIC(cfg, shapes), state, ckpt.path, check_only=True)
        model = UNIC(cfg, shapes)
    except KeyError as exc:
        raise CheckpointError(f"{ckpt.path}: shape table lacks {exc}") from None
    load_state(model, state, ckpt.path)
    return model


def check_sizes(shapes: Mapping[str, tuple[int, ...]], source: Path) -> None:
    """Refuse (:class:`CheckpointError`) a shape-table entry beyond
    :data:`MAX_SHAPE_ELEMENTS`, before anything is built."""
    for name, shape in shapes.items():
        count = 1
        for n in shape:
            count *= n
        if any(n < 1 for n in shape) or count > MAX_SHAPE_ELEMENTS or len(shape) > 8:
            raise CheckpointError(f"{source}: shape of {name} {list(shape)} is outside the "
                                  f"limits (each size >= 1, at most {MAX_SHAPE_ELEMENTS} "
                                  "elements)")


def load_state(module: nn.Module, state: Mapping[str, torch.Tensor], source: Path,
               check_only: bool = False) -> None:
    """``module.load_state_dict`` with a one-line :class:`CheckpointError` on any mismatch
    (``check_only``: the check alone, e.g. against a model on the ``meta`` device)."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        parts = [f"{label}: {', '.join(keys[:4])}{' ...' if len(keys) > 4 else ''}"
                 for label, keys in (("missing", missing), ("unexpected", unexpected),
                                     ("wrong shape", wrong)) if keys]
        raise CheckpointError(f"{source}: weights do not fit the model ({'; '.join(parts)})")
    if not check_only:
        module.load_state_dict(state)
