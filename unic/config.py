"""Training configuration: the protocol (:class:`TrainConfig`) and the methods.

A method is a small set of overrides applied on top of the protocol (:data:`METHODS`, the one
place where the baselines are defined; :data:`EXTRA_METHODS` the ablations that the default
runs leave out); protocols are TOML presets under ``configs/train/`` that override the code
defaults here.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from configs import load_layered
from store.config import config_diff, merge, to_dict
from store.errors import ConfigError
from unic.data import AugmentConfig
from unic.labels import LabelConfig
from unic.model import ModelConfig

__all__ = ["DEBUG", "EXTRA_METHODS", "METHODS", "TrainConfig", "load_train_config",
           "method_model", "parse_overrides", "resolve", "shadowed"]

_NO_MASKED_FUSION = {"mask_ratio": 0.0, "modality_dropout": 0.0, "missing": "zeros"}

METHODS: dict[str, dict[str, Any]] = {
    "unic": {},
    "unic_nomask": {"model": _NO_MASKED_FUSION},
    "e2e": {"model": {**_NO_MASKED_FUSION, "head": "regression"}},
    "visual": {"model": {**_NO_MASKED_FUSION, "modalities": ("points", "rotation")}},
}
"""Method name → overrides of the protocol (nested, as a TOML layer; heads by name,
``unic.heads``). ``unic`` is the protocol's recipe: masked fusion (per-token masking at
``mask_ratio`` and whole-modality drop-out), the mask token for a missing modality. The
baselines train without masked fusion and see a missing modality as zero-filled raw input
(the paper's "zero-padded inputs"); ``e2e`` regresses L points; ``visual`` sees only the point
cloud and the end-effector rotation."""

EXTRA_METHODS: dict[str, dict[str, Any]] = {
    "unic_paper": {"model": {"mask_ratio": 0.5, "modality_dropout": 0.0}, "loss": "mse"},
    "unic_nomask_token": {"model": {**_NO_MASKED_FUSION, "missing": "mask_token"}},
}
"""Ablations, trained only when named: ``unic_paper`` is the paper-literal recipe (per-token
masking at the paper's 0.5 only, plain MSE); ``unic_nomask_token`` the unmasked baseline fed
the frozen, never-trained mask token for a missing modality instead of zeros."""


@dataclass(frozen=True)
class TrainConfig:
    """A training protocol. Learning rates per step; the schedule is linear warm-up over
    ``warmup_epochs`` then cosine decay to ``min_lr`` at the last step. Validation runs every
    ``val_every`` epochs (and after the last one); the result of a run is the mean of its last
    ``val_last_k`` validations. ``loss`` is the affordance map's (``unic.heads.SamplingHead``):
    ``mse`` (the paper's regression of the labels), ``weighted_mse`` (points whose label is
    positive weigh ``positive_weight``, the others 1), ``bce`` (binary cross-entropy of the
    logit ``logit_scale`` x map against the labels mapped to [0, 1], the true patch's points
    weighing ``positive_weight``) or ``focal`` (the same with the focal term
    (1 - p_t)^``focal_gamma``).
    ``train_eval_frames`` training frames (a fixed sample) are scored beside the validation
    split at every validation, for the learning curves. ``device`` is ``auto`` (CUDA when
    present, else CPU), ``cpu``, ``cuda`` or ``cuda:N``; ``threads`` = 0 keeps torch's default
    CPU thread count. ``debug`` shrinks the run (:data:`DEBUG`).
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    epochs: int = 20
    batch_size: int = 32
    lr: float = 2e-3
    min_lr: float = 1e-4
    warmup_epochs: float = 1.0
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.99)
    grad_clip: float = 1.0
    loss: Literal["mse", "weighted_mse", "bce", "focal"] = "weighted_mse"
    positive_weight: float = 20.0
    logit_scale: float = 4.0
    focal_gamma: float = 2.0
    train_eval_frames: int = 512
    val_every: int = 2
    val_last_k: int = 3
    val_batch_size: int = 32
    device: str = "auto"
    threads: int = 0
    debug: bool = False

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "val_every", "val_last_k", "val_batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.min_lr <= self.lr:
            raise ValueError(f"need 0 < min_lr <= lr, got min_lr={self.min_lr}, lr={self.lr}")
        if self.positive_weight <= 0 or self.logit_scale <= 0 or self.focal_gamma < 0:
            raise ValueError("positive_weight and logit_scale must be positive, focal_gamma "
                             ">= 0")
        if self.train_eval_frames < 0:
            raise ValueError(f"train_eval_frames must be >= 0, got {self.train_eval_frames}")
        if self.warmup_epochs < 0 or self.weight_decay < 0 or self.grad_clip < 0:
            raise ValueError("warmup_epochs, weight_decay and grad_clip must be >= 0")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")
        if not (self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:")):
            raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {self.device!r}")


DEBUG = {"epochs": 2, "val_every": 1, "val_last_k": 1}
"""What ``debug = true`` overrides; it also caps every epoch at 3 steps and validation at
64 frames per object set (see ``unic.train``)."""


def load_train_config(preset: str | None = None, path: str | Path | None = None,
                      overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Protocol from code defaults, then a preset (``configs/train/<preset>.toml``), then a user
    TOML file, then overrides (a nested mapping, e.g. ``{"model": {"width": 32}}``)."""
    return load_layered(TrainConfig(), "train", preset, path, overrides)


def resolve(cfg: TrainConfig, method: str) -> TrainConfig:
    """The protocol as one method trains under it: method overrides and ``debug`` applied."""
    resolved = _with_method(cfg, method)
    return merge(resolved, DEBUG, "debug") if cfg.debug else resolved


def _with_method(cfg: TrainConfig, method: str) -> TrainConfig:
    known = METHODS | EXTRA_METHODS
    if method not in known:
        raise ConfigError(f"unknown method {method!r} (methods: {', '.join(known)})")
    return merge(cfg, known[method], f"method {method}")


def shadowed(cfg: TrainConfig, method: str) -> list[str]:
    """The keys that ``cfg`` sets away from the code default and ``method`` sets back to
    something else (``model.modalities`` for ``visual``). The method defines itself, so its
    value wins; training warns for each such key, so that no run silently ignores a setting."""
    protocol = to_dict(cfg)
    set_by_protocol = set(config_diff(to_dict(TrainConfig()), protocol))
    return [key for key in config_diff(protocol, to_dict(_with_method(cfg, method)))
            if key in set_by_protocol]


def method_model(cfg: TrainConfig, method: str) -> ModelConfig:
    """The model config of ``method`` under protocol ``cfg``."""
    return resolve(cfg, method).model


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["model.width=32", "lr=1e-3"]`` → ``{"model": {"width": 32}, "lr": 0.001}``.

    Values are TOML literals (``true``, ``[1, 2]``, ``"cpu"``); a bare word is a string.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} is not KEY=VALUE")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        *parents, leaf = key.strip().split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r}: {part!r} was already set to a value")
        node[leaf] = value
    return out
