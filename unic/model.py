"""The UNIC model: modality encoders, masked multimodal fusion, transformer trunk, head.

Read top to bottom: the hyperparameters (:class:`ModelConfig`), one encoder per kind of input
(the encoder table :data:`ENCODERS`, which the modality registry ``store.modalities`` names),
and :class:`UNIC`, which ties them together with a head of ``unic.heads``. Every baseline of
the paper is a :class:`ModelConfig` of this one model (see ``unic.config.METHODS``).

Inputs are raw physical values, as the store holds them, one tensor per modality; the model
normalises them with the train-split statistics it keeps as buffers (so a checkpoint carries
its normaliser). The paper's four:

=========  ==================  ========================================================
input      shape               units
=========  ==================  ========================================================
points     (B, M, 3)           metres, camera optical frame (M = 1,024 in the store)
rotation   (B, 4)              unit quaternion (x, y, z, w) of the end effector
wrench     (B, 6)              force N (x, y, z), torque N*m (x, y, z), sensor frame
tactile    (B, 2, H, W, 2)     marker displacement (dx, dy) in mm, left and right finger
present    (B,) per modality   bool: the modality exists in the frame
=========  ==================  ========================================================

Output: the head's, e.g. the affordance map (B, M) in [-1, 1] (sampling head) or L contact
points (B, L, 3) in metres, camera frame (regression head, the end-to-end baseline).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from store.modalities import REFERENCE, modality
from unic.heads import head_class
from unic.layers import Block, Normalize, farthest_points, mlp

__all__ = ["ENCODERS", "MAX_SIZE_ENTRIES", "PAPER_MODALITIES", "SIZE_LIMITS", "UNIC",
           "ModelConfig", "group_points"]

PAPER_MODALITIES: tuple[str, ...] = ("points", "rotation", "wrench", "tactile")
"""The paper's modalities, in token order: the default of :attr:`ModelConfig.modalities`."""
SIZE_LIMITS: dict[str, tuple[int, int]] = {
    "width": (1, 4096), "tokens": (1, 1024), "heads": (1, 64), "trunk_layers": (1, 64),
    "mlp_ratio": (1, 16), "pointnet": (1, 4096), "state_hidden": (1, 8192),
    "tactile_patch": (1, 64), "tactile_width": (1, 4096), "tactile_layers": (0, 64),
    "head_hidden": (1, 8192), "regression_points": (1, 8192),
}
"""Least and largest value of each size of :class:`ModelConfig` (for a tuple, of each entry),
checked by the config itself, so by training and by every checkpoint read alike. The largest
are far above any real model (the paper's width is 64): a checkpoint may come from anyone,
and its sizes are refused before anything is built. ``tactile_layers`` may be 0 (the gel
patches projected to tokens without a transformer layer)."""
MAX_SIZE_ENTRIES = 16
"""Most entries of a tuple size (``pointnet``, ``head_hidden``)."""


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and fusion hyperparameters; stored in every checkpoint. The defaults are
    the ``unic`` recipe (docs/model.md, "Training recipe").

    ``modalities`` are names of the modality registry (``store.modalities``), in token order;
    ``width`` is the shared token width D and ``tokens`` the per-modality token count T, so
    the trunk sees ``len(modalities) * tokens`` tokens. ``mask_ratio`` is the share of all
    tokens replaced by the mask token during training, and ``modality_dropout`` the chance,
    per frame and modality but the cloud, that all of a modality's tokens are (both 0: no
    masked fusion). ``missing`` is what stands for a modality a frame lacks: the mask token, or
    the encoder's tokens of a zero-filled raw input (``zeros``, the paper's zero padding of its
    baselines). ``head`` names
    an entry of ``unic.heads.HEADS``; ``patch_threshold`` is the sampling head's patch rule
    (affordance above it; the paper's 0) and ``contact_distance`` (m) the regression head's
    (mean of the L points at least this far from the camera). ``tcp_aux`` > 0 adds a linear
    readout of the TCP position in the camera frame from the global feature, trained with
    that weight against the store's ``tcp_pose`` where a frame has it (a training target
    only: inference neither needs nor uses the pose; docs/model.md).
    """

    modalities: tuple[str, ...] = PAPER_MODALITIES
    head: str = "sampling"
    width: int = 64
    tokens: int = 16
    heads: int = 4
    trunk_layers: int = 2
    mlp_ratio: int = 2
    pointnet: tuple[int, ...] = (64, 128)
    point_pool: Literal["mean", "max"] = "mean"
    state_hidden: int = 64
    tactile_patch: int = 3
    tactile_width: int = 8
    tactile_layers: int = 1
    head_hidden: tuple[int, ...] = (64, 64)
    regression_points: int = 64
    patch_threshold: float = 0.0
    contact_distance: float = 0.05
    mask_ratio: float = 0.25
    modality_dropout: float = 0.15
    missing: Literal["mask_token", "zeros"] = "mask_token"
    tcp_aux: float = 0.0

    def __post_init__(self) -> None:
        if not self.modalities or len(set(self.modalities)) != len(self.modalities):
            raise ValueError(f"modalities must be distinct names, got {self.modalities}")
        for name in self.modalities:
            try:
                kind = modality(name).encoder
            except KeyError as exc:
                raise ValueError(exc.args[0]) from None
            if kind not in ENCODERS:
                raise ValueError(f"modality {name!r} wants encoder {kind!r}, which is not in "
                                 f"the encoder table ({', '.join(ENCODERS)})")
        if REFERENCE not in self.modalities:
            raise ValueError(f"modalities must include {REFERENCE!r} (the map is defined on "
                             "them)")
        head_class(self.head)
        if self.width % self.heads or self.tactile_width % self.heads:
            raise ValueError(f"width ({self.width}) and tactile_width ({self.tactile_width}) "
                             f"must be multiples of heads ({self.heads})")
        if not 0.0 <= self.mask_ratio < 1.0 or not 0.0 <= self.modality_dropout < 1.0:
            raise ValueError(f"mask_ratio and modality_dropout must lie in [0, 1), got "
                             f"{self.mask_ratio} and {self.modality_dropout}")
        if not -1.0 <= self.patch_threshold < 1.0 or self.contact_distance < 0:
            raise ValueError("patch_threshold must lie in [-1, 1), contact_distance be >= 0")
        if self.tcp_aux < 0:
            raise ValueError(f"tcp_aux must be >= 0, got {self.tcp_aux}")
        for name, (least, most) in SIZE_LIMITS.items():
            value = getattr(self, name)
            values = value if isinstance(value, tuple) else (value,)
            if not 0 < len(values) <= MAX_SIZE_ENTRIES or any(
                    not least <= v <= most for v in values):
                raise ValueError(f"{name} = {value} is outside {least} to {most}"
                                 + (f" (or not 1 to {MAX_SIZE_ENTRIES} entries)"
                                    if isinstance(value, tuple) else ""))


def group_points(xyz: Tensor, groups: int,
                 members: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Split each cloud into ``groups`` downsampled subsets: weights (B, groups, M) and
    membership (B, groups, M), 1 where a point is in a subset and 0 elsewhere.

    The subsets are the Voronoi cells of ``groups`` farthest-point-sampled centres (the first
    centre is the point farthest from the centroid, so the result does not depend on the order
    of the points; a point as far from two centres belongs to the first). Row g of the weights
    averages over cell g: ``weights @ features`` is the mean feature of each cell. Computed
    without gradient; ``xyz`` is (B, M, 3). ``members`` is the membership if already known
    (the deployment path computes it outside the graph, :func:`unic.kernels.cell_members`).
    """
    with torch.no_grad():
        if members is None:
            first = (xyz - xyz.mean(1, keepdim=True)).square().sum(-1).argmax(1)  # (B,)
            centres = farthest_points(xyz, groups, first)  # (B, G, 3)
            # Squared distances summed x, y, z, as the sampling's: exact, so the compiled
            # kernel assigns every point as this does (cdist's matmul form rounds otherwise);
            # one (B, M, G) term per axis, as fast as cdist (a sum over an axis of 3 is 6x slower).
            dx, dy, dz = (xyz[..., a, None] - centres[:, None, :, a] for a in range(3))
            cell = (dx.square() + dy.square() + dz.square()).argmin(-1)  # (B, M)
            members = F.one_hot(cell, groups).to(xyz.dtype).transpose(1, 2)  # (B, G, M)
        # A cell can be empty only when the cloud has fewer than G distinct points (padding):
        # it then averages nothing (a zero token) rather than 0 / 0.
        return members / members.sum(-1, keepdim=True).clamp_min(1), members


class PointEncoder(nn.Module):
    """PointNet on T downsampled subsets of the cloud → T tokens (B, T, D).

    The subsets are the Voronoi cells of T farthest-point-sampled centres. Each point is
    encoded by a shared MLP on its coordinates relative to its cell's centroid, the features
    are pooled over the cell (``point_pool``: mean, as the paper, or max, PointNet's symmetric
    function), and an embedding of the centroid's position is added: each token says what
    shape is where, which a pooled absolute-coordinate feature cannot.
    """

    def __init__(self, shape: tuple[int, ...], cfg: ModelConfig) -> None:
        super().__init__()
        self.tokens, self.pool = cfg.tokens, cfg.point_pool
        self.point_mlp = mlp(3, *cfg.pointnet)
        self.proj = nn.Linear(cfg.pointnet[-1], cfg.width)
        self.where = mlp(3, cfg.width, cfg.width)

    def forward(self, xyz: Tensor, members: Tensor | None = None) -> Tensor:
        """Tokens of the clouds ``xyz`` (B, M, 3); ``members``: see :func:`group_points`."""
        weights, members = group_points(xyz, self.tokens, members)  # (B, T, M) each
        centres = weights @ xyz  # (B, T, 3)
        # Each point's cell centroid by a product with the 0/1 membership: exact, and one
        # operator where a gather by index needs three.
        local = xyz - members.transpose(1, 2) @ centres  # (B, M, 3)
        *hidden, last = self.point_mlp
        h = local.flatten(0, 1)  # (B * M, 3): 2-D products, fused with their biases in ONNX
        for layer in hidden:
            h = layer(h)
        h = h.view(*xyz.shape[:2], -1)  # (B, M, C')
        if self.pool == "max":
            features = last(h)  # (B, M, C)
            index = members.argmax(1)[..., None].expand(-1, -1, features.shape[-1])  # (B, M, C)
            pooled = features.new_full((xyz.shape[0], self.tokens, features.shape[-1]),
                                       -math.inf).scatter_reduce(1, index, features, "amax")
            # An empty cell (padding) pools nothing, a zero feature as the mean gives.
            pooled = torch.where(weights.sum(-1, keepdim=True) > 0, pooled, 0.0)
        else:
            # The mean commutes with the last (linear) layer: W (weights @ h) + b (weights @ 1)
            # is weights @ (W h + b), computed on T cells instead of M points (an empty cell's
            # row of weights is 0, so it stays a zero feature).
            pooled = F.linear(weights @ h, last.weight) + weights.sum(-1, keepdim=True) * last.bias
        return self.proj(pooled) + self.where(centres)  # (B, T, D)


class VectorEncoder(nn.Module):
    """A small MLP on a signal flattened to a vector (rotation, wrench), reshaped into T tokens
    → (B, T, D)."""

    def __init__(self, shape: tuple[int, ...], cfg: ModelConfig) -> None:
        super().__init__()
        self.tokens, self.width = cfg.tokens, cfg.width
        self.net = mlp(math.prod(shape), cfg.state_hidden, cfg.state_hidden)
        self.proj = nn.Linear(cfg.state_hidden, cfg.tokens * cfg.width)

    def forward(self, x: Tensor) -> Tensor:
        h = F.relu(self.net(x.flatten(1)))  # (B, hidden)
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


Encoder = Callable[[tuple[int, ...], ModelConfig], nn.Module]
"""``factory(per-frame shape, config)`` -> a module mapping (B, *shape) to T tokens (B, T, D)."""

ENCODERS: dict[str, Encoder] = {"points": PointEncoder, "vector": VectorEncoder,
                                "tactile": TactileEncoder}
"""Encoder kind (``store.modalities.Modality.encoder``) -> factory. A modality whose input
fits none of these registers its own factory here."""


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
        self.encoders = nn.ModuleDict({
            name: ENCODERS[modality(name).encoder](self.shapes[name], cfg)
            for name in cfg.modalities})
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.width))
        self.slot_embedding = nn.Parameter(torch.zeros(1, len(cfg.modalities) * cfg.tokens,
                                                       cfg.width))
        self.trunk = nn.ModuleList(Block(cfg.width, cfg.heads, cfg.mlp_ratio)
                                   for _ in range(cfg.trunk_layers))
        self.ln_f = nn.LayerNorm(cfg.width)
        self.head = head_class(cfg.head)(cfg)
        nn.init.normal_(self.mask_token, std=0.02)
        nn.init.normal_(self.slot_embedding, std=0.02)
        # Without masked fusion the model has no mechanism for a missing modality (the paper's
        # baseline): its mask token stays at initialisation, not learnt from sensor drop-outs.
        self.mask_token.requires_grad_(self.masked_fusion)
        # Made last, so that the rest starts from the same weights as without it.
        self.tcp_readout = nn.Linear(cfg.width, 3) if cfg.tcp_aux > 0 else None

    @property
    def masked_fusion(self) -> bool:
        """Whether training masks tokens (so the mask token is learnt)."""
        return self.cfg.mask_ratio > 0 or self.cfg.modality_dropout > 0

    def set_normalization(self, stats: Mapping[str, Mapping[str, list[float]]]) -> None:
        """Load train-split ``{modality: {"mean": [...], "std": [...]}}`` (``store.normalization``).

        A standard deviation below 1e-6 (a constant channel) is replaced by 1.
        """
        for name, norm in self.norm.items():
            std = torch.as_tensor(stats[name]["std"], dtype=torch.float32)
            norm.mean.copy_(torch.as_tensor(stats[name]["mean"], dtype=torch.float32))
            norm.std.copy_(torch.where(std < 1e-6, torch.ones_like(std), std))

    def tokenize(self, inputs: Mapping[str, Tensor], present: Mapping[str, Tensor],
                 skip: Collection[str] = (), members: Tensor | None = None) -> Tensor:
        """Tokens (B, N, D) of the model's normalised inputs; a missing one gets the mask token.

        ``present[name]`` (B,) marks per frame whether a modality exists; ``skip`` names
        modalities missing from the whole batch, whose encoders are then not run at all (same
        result). ``members`` (B, T, M), if given, is the membership of the cloud encoder's
        cells (see :func:`group_points`).
        """
        B, T, D = present[REFERENCE].shape[0], self.cfg.tokens, self.cfg.width
        mask = self.mask_token.expand(B, T, D)  # (B, T, D)
        parts = []
        for name in self.cfg.modalities:
            if name in skip:
                parts.append(mask)
                continue
            tokens = (self.encoders[name](inputs[name], members) if name == REFERENCE
                      else self.encoders[name](inputs[name]))  # (B, T, D)
            here = present[name][:, None, None]  # (B, 1, 1)
            parts.append(torch.where(here, tokens, mask))
        return torch.cat(parts, 1)  # (B, N, D)

    def random_mask(self, tokens: Tensor, generator: torch.Generator | None) -> Tensor:
        """Replace exactly ``round(mask_ratio * N)`` random tokens of each frame by the mask,
        and, with ``modality_dropout``, all tokens of a random choice of modalities (never the
        cloud's) too."""
        B, N, _ = tokens.shape
        masked = torch.zeros(B, N, dtype=torch.bool, device=tokens.device)
        if self.cfg.mask_ratio > 0:
            noise = torch.rand(B, N, generator=generator, device=tokens.device)  # (B, N)
            masked = noise.argsort(1).argsort(1) < round(self.cfg.mask_ratio * N)  # (B, N)
        if self.cfg.modality_dropout > 0:
            K, T = len(self.cfg.modalities), self.cfg.tokens
            drop = torch.rand(B, K, generator=generator, device=tokens.device) < (
                self.cfg.modality_dropout)  # (B, K)
            drop[:, self.cfg.modalities.index(REFERENCE)] = False
            masked = masked | drop.repeat_interleave(T, dim=1)  # (B, N)
        return torch.where(masked[..., None], self.mask_token, tokens)

    def forward(self, inputs: Mapping[str, Tensor], present: Mapping[str, Tensor],
                generator: torch.Generator | None = None, skip: Collection[str] = (),
                members: Tensor | None = None, with_global: bool = False
                ) -> Tensor | tuple[Tensor, Tensor]:
        """The head's output (e.g. the affordance map (B, M) in [-1, 1]) for raw ``inputs``
        (modality -> (B, *shape)) and ``present`` (modality -> (B,) bool); with
        ``with_global``, the pair (output, global feature (B, D)), for the auxiliary loss.

        In training mode the head gives what its loss needs (the map unclamped) and, with
        ``mask_ratio > 0``, tokens are masked at random (drawn from ``generator``). Inputs of
        modalities the model does not use, or that ``skip`` names, are not read. ``members``:
        the cloud encoder's cells if already known (see :func:`group_points`).
        """
        if self.cfg.missing == "zeros":
            inputs, present, skip = self._zero_filled(inputs, present, skip)
        normed = {name: self.norm[name](inputs[name]) for name in self.cfg.modalities
                  if name not in skip or name == REFERENCE}
        tokens = self.tokenize(normed, present, skip, members)  # (B, N, D)
        if self.training and self.masked_fusion:
            tokens = self.random_mask(tokens, generator)
        x = tokens + self.slot_embedding  # (B, N, D)
        for block in self.trunk:
            x = block(x)
        g = self.ln_f(x).mean(1)  # (B, D)
        out = self.head(g, normed[REFERENCE], self.norm[REFERENCE])
        return (out, g) if with_global else out

    def tcp_position(self, g: Tensor) -> Tensor:
        """The TCP readout of the global features ``g`` (B, D): positions (B, 3) m, camera
        frame."""
        norm = self.norm[REFERENCE]
        return self.tcp_readout(g) * norm.std + norm.mean

    def tcp_loss(self, g: Tensor, tcp: Tensor, has_pose: Tensor) -> Tensor:
        """Mean squared error of the TCP readout of the global features ``g`` (B, D) against
        the TCP positions ``tcp`` (B, 3) m, camera frame, in the cloud's normalised units,
        over the frames ``has_pose`` (B,) marks (0 when none is)."""
        norm = self.norm[REFERENCE]
        err = self.tcp_readout(g) - (tcp - norm.mean) / norm.std  # (B, 3)
        weight = has_pose.to(err.dtype)
        return (err.square().mean(1) * weight).sum() / weight.sum().clamp(min=1.0)

    def _zero_filled(self, inputs: Mapping[str, Tensor], present: Mapping[str, Tensor],
                     skip: Collection[str]) -> tuple[dict[str, Tensor], dict[str, Tensor], tuple]:
        """The raw inputs with every missing value set to zero and marked present (``missing``
        = ``zeros``): the encoders then see the zero padding instead of a mask token."""
        B = inputs[REFERENCE].shape[0]
        filled, flags = {}, {}
        for name in self.cfg.modalities:
            shape, like = self.shapes[name], inputs[REFERENCE]
            if name in skip:
                filled[name] = like.new_zeros((B, *shape))
            else:
                here = present[name].view(B, *([1] * len(shape)))
                filled[name] = torch.where(here, inputs[name], 0.0)
            flags[name] = torch.ones(B, dtype=torch.bool, device=like.device)
        return filled, flags, ()
