"""Building blocks shared by the model (``unic.model``), its heads and the labels: MLPs, the
normaliser, the transformer block and batched farthest-point sampling."""

from __future__ import annotations

import itertools
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["Block", "Normalize", "farthest_points", "mlp"]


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
        if x.dim() < 3:  # (B, C)
            return (x - self.mean) / self.std
        # A frame of rows (B, ..., R, C): the statistics tiled along its last two axes. The
        # same arithmetic, but ONNX Runtime maps equal shapes 10x faster than it broadcasts
        # along a short last axis (a cloud's (1024, 3): 1.7 against 18 µs an operator).
        rows = x.shape[-2]
        flat = (x.flatten(-2) - self.mean.repeat(rows)) / self.std.repeat(rows)
        return flat.view(x.shape)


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
    # The distances run on the coordinate planes (B, 3, M): the same sums as on (B, M, 3),
    # but the elementwise operators broadcast along M, not along an axis of length 3, which
    # in ONNX Runtime halves the cost of this loop (bench.model_latency).
    planes = xyz.transpose(1, 2).contiguous()  # (B, 3, M)
    nearest = torch.full_like(planes[:, 0], math.inf)  # (B, M) distance to the chosen set
    pick, chosen = first, []
    for _ in range(count):
        chosen.append(xyz[rows, pick])  # (B, 3)
        nearest = torch.minimum(nearest, (planes - chosen[-1][..., None]).square().sum(1))
        pick = (nearest if allowed is None else nearest.masked_fill(~allowed, -1.0)).argmax(1)
    return torch.stack(chosen, 1)
