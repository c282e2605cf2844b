"""The UNIC model: modality encoders, masked multimodal fusion, transformer trunk, heads.

Read top to bottom: the hyperparameters (:class:`ModelConfig`), the building blocks, one
encoder per modality, the two heads, and :class:`UNIC`, which ties them together. Every
baseline of the paper is a :class:`ModelConfig` of this one model (see ``unic.config.METHODS``).

Inputs are raw physical values, as the store holds them; the model normalises them with the
train-split statistics it keeps as buffers (so a checkpoint carries its normaliser):

=========  ==================  ========================================================
input      shape               units
=========  ==================  ========================================================
points     (B, M, 3)           metres, camera optical frame (M = 1,024 in the store)
rotation   (B, 4)              unit quaternion (x, y, z, w) of the end effector
wrench     (B, 6)              force N (x, y, z), torque N*m (x, y, z), sensor frame
tactile    (B, 2, H, W, 2)     marker displacement (dx, dy) in mm, left and right finger
present    (B, 4)              bool per modality in ``store.schema.MODALITIES`` order
=========  ==================  ========================================================

Output: the affordance map (B, M) in [-1, 1] (sampling head) or L contact points (B, L, 3) in
metres, camera frame (regression head, the end-to-end baseline).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from store.schema import MODALITIES

__all__ = ["MODALITY_NAMES", "UNIC", "ModelConfig", "group_points"]

MODALITY_NAMES: tuple[str, ...] = tuple(m.name for m in MODALITIES)
"""Modalities in token order (and in the column order of the ``present`` flags)."""


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and fusion hyperparameters; stored in every checkpoint.

    ``width`` is the shared token width D and ``tokens`` the per-modality token count T, so
    the trunk sees ``len(modalities) * tokens`` tokens. ``mask_ratio`` is the share of all
    tokens replaced by the mask token during training (0 disables masked fusion).
    """

    modalities: tuple[str, ...] = MODALITY_NAMES
    head: Literal["sampling", "regression"] = "sampling"
    width: int = 64
    tokens: int = 16
    heads: int = 4
    trunk_layers: int = 2
    mlp_ratio: int = 2
    pointnet: tuple[int, ...] = (64, 128)
    point_pool: Literal["mean", "max"] = "mean"
    state_hidden: int = 64
    tactile_patch: int = 3
    tactile_width: int = 32
    tactile_layers: int = 1
    head_hidden: tuple[int, ...] = (64, 64)
    regression_points: int = 64
    mask_ratio: float = 0.5

    def __post_init__(self) -> None:
        unknown = sorted(set(self.modalities) - set(MODALITY_NAMES))
        if unknown or not self.modalities or len(set(self.modalities)) != len(self.modalities):
            raise ValueError(f"modalities must be distinct names from {MODALITY_NAMES}, "
                             f"got {self.modalities}")
        if "points" not in self.modalities:
            raise ValueError("modalities must include 'points' (the map is defined on them)")
        if self.width % self.heads or self.tactile_width % self.heads:
            raise ValueError(f"width ({self.width}) and tactile_width ({self.tactile_width}) "
                             f"must be multiples of heads ({self.heads})")
        if not 0.0 <= self.mask_ratio < 1.0:
            raise ValueError(f"mask_ratio must lie in [0, 1), got {self.mask_ratio}")
        positive = ("width", "tokens", "heads", "trunk_layers", "mlp_ratio", "state_hidden",
                    "tactile_patch", "tactile_width", "regression_points")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.pointnet or not self.head_hidden or min(self.pointnet + self.head_hidden) < 1:
            raise ValueError("pointnet and head_hidden need at least one positive width")


def mlp(*dims: int) -> nn.Sequential:
    """Linear layers of the given widths with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(dims)):
        layers += [nn.Linear(a, b)] + ([nn.ReLU()] if i < len(dims) - 2 else [])
    return nn.Sequential(*layers)


class Normalize(nn.Module):
    """``(x - mean) / std`` per channel of the last axis; the statistics are buffers."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(channels))
        self.register_buffer("std", torch.ones(channels))

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std


class Block(nn.Module):
    """Pre-norm transformer encoder block: self-attention then an MLP, both residual."""

    def __init__(self, width: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.heads = heads
        self.ln_1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.ln_2 = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_ratio * width), nn.GELU(),
                                 nn.Linear(mlp_ratio * width, width))

    def forward(self, x: Tensor) -> Tensor:
        B, N, D = x.shape
        qkv = self.qkv(self.ln_1(x)).view(B, N, 3, self.heads, D // self.heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # 3 x (B, nh, N, hs)
        a = F.scaled_dot_product_attention(q, k, v)  # (B, nh, N, hs)
        x = x + self.proj(a.transpose(1, 2).reshape(B, N, D))  # (B, N, D)
        return x + self.mlp(self.ln_2(x))


def farthest_points(xyz: Tensor, count: int, first: Tensor,
                    allowed: Tensor | None = None) -> Tensor:
    """Batched farthest-point sampling: ``count`` points (B, count, 3) of ``xyz`` (B, M, 3).

    Starts at index ``first`` (B,); each next point is the one farthest from those chosen,
    among the ``allowed`` (B, M) points if given (fewer allowed points than ``count``: the last
    ones repeat). Shared by the point encoder's cells and the end-to-end targets.
    """
    rows = torch.arange(xyz.shape[0], device=xyz.device)
    nearest = torch.full_like(xyz[..., 0], math.inf)  # (B, M) distance to the chosen set
    pick, chosen = first, []
    for _ in range(count):
        chosen.append(xyz[rows, pick])  # (B, 3)
        nearest = torch.minimum(nearest, (xyz - chosen[-1][:, None]).square().sum(-1))
        pick = (nearest if allowed is None else nearest.masked_fill(~allowed, -1.0)).argmax(1)
    return torch.stack(chosen, 1)


def group_points(xyz: Tensor, groups: int) -> Tensor:
    """Split each cloud into ``groups`` downsampled subsets; returns weights (B, groups, M).

    The subsets are the Voronoi cells of ``groups`` farthest-point-sampled centres (the first
    centre is the point farthest from the centroid, so the result does not depend on the order
    of the points). Row g of the result averages over cell g: ``weights @ features`` is the mean
    feature of each cell. Computed without gradient; ``xyz`` is (B, M, 3).
    """
    with torch.no_grad():
        first = (xyz - xyz.mean(1, keepdim=True)).square().sum(-1).argmax(1)  # (B,)
        centres = farthest_points(xyz, groups, first)  # (B, G, 3)
        cell = torch.cdist(xyz, centres).argmin(-1)  # (B, M)
        onehot = F.one_hot(cell, groups).to(xyz.dtype).transpose(1, 2)  # (B, G, M)
        # A cell can be empty only when the cloud has fewer than G distinct points (padding):
        # it then averages nothing (a zero token) rather than 0 / 0.
        return onehot / onehot.sum(-1, keepdim=True).clamp_min(1)


class PointEncoder(nn.Module):
    """PointNet on T downsampled subsets of the cloud → T tokens (B, T, D).

    The subsets are the Voronoi cells of T farthest-point-sampled centres. Each point is
    encoded by a shared MLP on its coordinates relative to its cell's centroid, the features
    are pooled over the cell (``point_pool``: mean, as the paper, or max, PointNet's symmetric
    function), and an embedding of the centroid's position is added: each token says what
    shape is where, which a pooled absolute-coordinate feature cannot.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.tokens, self.pool = cfg.tokens, cfg.point_pool
        self.point_mlp = mlp(3, *cfg.pointnet)
        self.proj = nn.Linear(cfg.pointnet[-1], cfg.width)
        self.where = mlp(3, cfg.width, cfg.width)

    def forward(self, xyz: Tensor) -> Tensor:
        weights = group_points(xyz, self.tokens)  # (B, T, M), rows average over a cell
        centres = weights @ xyz  # (B, T, 3)
        cell = weights.argmax(1)  # (B, M) the cell of each point
        local = xyz - torch.gather(centres, 1, cell[..., None].expand(-1, -1, 3))  # (B, M, 3)
        features = self.point_mlp(local)  # (B, M, C)
        if self.pool == "max":
            index = cell[..., None].expand(-1, -1, features.shape[-1])  # (B, M, C)
            pooled = features.new_full((xyz.shape[0], self.tokens, features.shape[-1]),
                                       -math.inf).scatter_reduce(1, index, features, "amax")
            # An empty cell (padding) pools nothing, a zero feature as the mean gives.
            pooled = torch.where(weights.sum(-1, keepdim=True) > 0, pooled, 0.0)
        else:
            pooled = weights @ features  # (B, T, C)
        return self.proj(pooled) + self.where(centres)  # (B, T, D)


class VectorEncoder(nn.Module):
    """A small MLP on a flat signal (rotation, wrench), reshaped into T tokens → (B, T, D)."""

    def __init__(self, channels: int, cfg: ModelConfig) -> None:
        super().__init__()
        self.tokens, self.width = cfg.tokens, cfg.width
        self.net = mlp(channels, cfg.state_hidden, cfg.state_hidden)
        self.proj = nn.Linear(cfg.state_hidden, cfg.tokens * cfg.width)

    def forward(self, x: Tensor) -> Tensor:
        h = F.relu(self.net(x))  # (B, hidden)
        return self.proj(h).view(-1, self.tokens, self.width)  # (B, T, D)


class TactileEncoder(nn.Module):
    """ViT on each finger's marker map (shared weights), all patch tokens → T tokens (B, T, D).

    Each (H, W, 2) map is zero-padded (after normalisation, i.e. to the mean displacement) to
    a multiple of the patch size, patchified by a strided convolution, positionally embedded
    and passed through transformer blocks. The two fingers go through the same weights one at a
    time; the flattened patch tokens of both are then projected to T tokens by one linear
    layer, whose weights differ per finger and per patch, so the fingers stay distinguishable.
    """

    def __init__(self, shape: tuple[int, ...], cfg: ModelConfig) -> None:
        super().__init__()
        fingers, H, W, C = shape
        p = cfg.tactile_patch
        self.tokens, self.width = cfg.tokens, cfg.width
        self.pad = (0, -W % p, 0, -H % p)  # F.pad order: W left/right, then H top/bottom
        patches = math.ceil(H / p) * math.ceil(W / p)
        self.patchify = nn.Conv2d(C, cfg.tactile_width, kernel_size=p, stride=p)
        self.pos = nn.Parameter(torch.zeros(1, patches, cfg.tactile_width))
        self.blocks = nn.ModuleList(Block(cfg.tactile_width, cfg.heads, cfg.mlp_ratio)
                                    for _ in range(cfg.tactile_layers))
        self.ln = nn.LayerNorm(cfg.tactile_width)
        self.proj = nn.Linear(fingers * patches * cfg.tactile_width, cfg.tokens * cfg.width)

    def forward(self, x: Tensor) -> Tensor:
        B = x.shape[0]
        x = x.flatten(0, 1).permute(0, 3, 1, 2)  # (B*2, C, H, W)
        x = F.pad(x, self.pad)  # (B*2, C, H', W')
        x = self.patchify(x).flatten(2).transpose(1, 2) + self.pos  # (B*2, P, tw)
        for block in self.blocks:
            x = block(x)
        x = self.ln(x).reshape(B, -1)  # (B, 2*P*tw)
        return self.proj(x).view(B, self.tokens, self.width)  # (B, T, D)


class SamplingHead(nn.Module):
    """Affordance score of every point from the global feature and its coordinates → (B, M).

    The first layer acts on ``concat(g, xyz)``; it is computed as ``W_g g + W_x xyz``, which is
    the same product, so the (B, D) feature is never copied to the M points. The output is
    linear (no tanh: a tanh saturated at -1, where almost every label lies, stops the gradient
    of the few positive points); :class:`UNIC` clamps it to [-1, 1] outside training.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.global_in = nn.Linear(cfg.width, cfg.head_hidden[0])
        self.point_in = nn.Linear(3, cfg.head_hidden[0], bias=False)
        self.mlp = mlp(*cfg.head_hidden, 1)

    def forward(self, g: Tensor, xyz: Tensor) -> Tensor:
        h = self.global_in(g)[:, None, :] + self.point_in(xyz)  # (B, M, H)
        return self.mlp(F.relu(h)).squeeze(-1)  # (B, M)


class RegressionHead(nn.Module):
    """L contact points regressed from the global feature, in normalised coordinates (B, L, 3)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.points = cfg.regression_points
        self.mlp = mlp(cfg.width, *cfg.head_hidden, 3 * cfg.regression_points)

    def forward(self, g: Tensor, xyz: Tensor) -> Tensor:
        return self.mlp(g).view(-1, self.points, 3)  # (B, L, 3)


class UNIC(nn.Module):
    """Encoders → (masked) tokens → transformer trunk → global feature → head.

    ``shapes`` is the store's shape table (``store.shapes``): per modality the shape of one
    frame's value, e.g. ``{"points": (1024, 3), "tactile": (2, 7, 9, 2), ...}``.
    """

    def __init__(self, cfg: ModelConfig, shapes: Mapping[str, tuple[int, ...]]) -> None:
        super().__init__()
        self.cfg = cfg
        self.shapes = {name: tuple(shapes[name]) for name in cfg.modalities}
        self.norm = nn.ModuleDict({name: Normalize(self.shapes[name][-1])
                                   for name in cfg.modalities})
        self.encoders = nn.ModuleDict({name: self._encoder(name) for name in cfg.modalities})
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.width))
        self.slot_embedding = nn.Parameter(torch.zeros(1, len(cfg.modalities) * cfg.tokens,
                                                       cfg.width))
        self.trunk = nn.ModuleList(Block(cfg.width, cfg.heads, cfg.mlp_ratio)
                                   for _ in range(cfg.trunk_layers))
        self.ln_f = nn.LayerNorm(cfg.width)
        self.head = SamplingHead(cfg) if cfg.head == "sampling" else RegressionHead(cfg)
        nn.init.normal_(self.mask_token, std=0.02)
        nn.init.normal_(self.slot_embedding, std=0.02)
        # Without masked fusion the model has no mechanism for a missing modality (the paper's
        # baseline): its mask token stays at initialisation, not learnt from sensor drop-outs.
        self.mask_token.requires_grad_(cfg.mask_ratio > 0)

    def _encoder(self, name: str) -> nn.Module:
        if name == "points":
            return PointEncoder(self.cfg)
        if name == "tactile":
            return TactileEncoder(self.shapes[name], self.cfg)
        return VectorEncoder(self.shapes[name][-1], self.cfg)

    def set_normalization(self, stats: Mapping[str, Mapping[str, list[float]]]) -> None:
        """Load train-split ``{modality: {"mean": [...], "std": [...]}}`` (``store.normalization``).

        A standard deviation below 1e-6 (a constant channel) is replaced by 1.
        """
        for name, norm in self.norm.items():
            std = torch.as_tensor(stats[name]["std"], dtype=torch.float32)
            norm.mean.copy_(torch.as_tensor(stats[name]["mean"], dtype=torch.float32))
            norm.std.copy_(torch.where(std < 1e-6, torch.ones_like(std), std))

    def tokenize(self, inputs: Mapping[str, Tensor], present: Tensor,
                 skip: Collection[str] = ()) -> Tensor:
        """Tokens (B, N, D) of the model's normalised inputs; a missing one gets the mask token.

        ``present`` (B, 4) marks per frame which modalities exist; ``skip`` names modalities
        missing from the whole batch, whose encoders are then not run at all (same result).
        """
        B, T, D = present.shape[0], self.cfg.tokens, self.cfg.width
        mask = self.mask_token.expand(B, T, D)  # (B, T, D)
        parts = []
        for name in self.cfg.modalities:
            if name in skip:
                parts.append(mask)
                continue
            tokens = self.encoders[name](inputs[name])  # (B, T, D)
            here = present[:, MODALITY_NAMES.index(name), None, None]  # (B, 1, 1)
            parts.append(torch.where(here, tokens, mask))
        return torch.cat(parts, 1)  # (B, N, D)

    def random_mask(self, tokens: Tensor, generator: torch.Generator | None) -> Tensor:
        """Replace exactly ``round(mask_ratio * N)`` random tokens of each frame by the mask."""
        B, N, _ = tokens.shape
        noise = torch.rand(B, N, generator=generator, device=tokens.device)  # (B, N)
        masked = noise.argsort(1).argsort(1) < round(self.cfg.mask_ratio * N)  # (B, N)
        return torch.where(masked[..., None], self.mask_token, tokens)

    def forward(self, points: Tensor, rotation: Tensor, wrench: Tensor, tactile: Tensor,
                present: Tensor, generator: torch.Generator | None = None,
                skip: Collection[str] = ()) -> Tensor:
        """Affordance map (B, M) in [-1, 1], or contact points (B, L, 3) in metres.

        In training mode the map is not clamped (the loss sees the linear output) and, with
        ``mask_ratio > 0``, tokens are masked at random (drawn from ``generator``). Inputs of
        modalities the model does not use are ignored.
        """
        raw = {"points": points, "rotation": rotation, "wrench": wrench, "tactile": tactile}
        inputs = {name: self.norm[name](raw[name]) for name in self.cfg.modalities
                  if name not in skip or name == "points"}
        tokens = self.tokenize(inputs, present, skip)  # (B, N, D)
        if self.training and self.cfg.mask_ratio > 0:
            tokens = self.random_mask(tokens, generator)
        x = tokens + self.slot_embedding  # (B, N, D)
        for block in self.trunk:
            x = block(x)
        g = self.ln_f(x).mean(1)  # (B, D)
        out = self.head(g, inputs["points"])
        if self.cfg.head == "regression":
            return out * self.norm["points"].std + self.norm["points"].mean  # (B, L, 3) metres
        return out if self.training else out.clamp(-1.0, 1.0)  # (B, M)
