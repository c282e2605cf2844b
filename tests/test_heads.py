"""The heads' losses and decoding: each loss of the sampling head is what docs/model.md says."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from unic.config import TrainConfig
from unic.heads import HEADS, RegressionHead, SamplingHead, head_class
from unic.layers import Normalize
from unic.model import ModelConfig

NORM = Normalize(3)
HEAD = SamplingHead(ModelConfig())


def labels_and_map(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    labels = -torch.ones(4, 64)
    labels[:2, :6] = torch.linspace(-0.5, 1.0, 6)  # two frames with a patch
    out = torch.randn(4, 64, generator=g, requires_grad=True)
    return labels, out


@pytest.mark.parametrize("loss", ["mse", "weighted_mse", "bce", "focal"])
def test_every_loss_is_finite_and_pulls_the_map_towards_the_labels(loss):
    labels, out = labels_and_map()
    value = HEAD.loss(out, labels, {}, TrainConfig(loss=loss), NORM)
    value.backward()
    assert torch.isfinite(value) and value > 0
    step = out - 0.1 * out.grad / out.grad.abs().max()
    assert HEAD.loss(step, labels, {}, TrainConfig(loss=loss), NORM) < value


def test_the_losses_are_the_documented_formulas():
    labels, out = labels_and_map(1)
    out = out.detach()
    assert HEAD.loss(out, labels, {}, TrainConfig(loss="mse"), NORM) == pytest.approx(
        (out - labels).square().mean().item())
    w = torch.where(labels > 0, TrainConfig().positive_weight, 1.0)
    assert HEAD.loss(out, labels, {}, TrainConfig(loss="weighted_mse"), NORM).item() == \
        pytest.approx(((w * (out - labels) ** 2).sum() / w.sum()).item())
    target = (labels + 1) / 2
    ce = F.binary_cross_entropy_with_logits(4 * out, target, reduction="none")
    assert HEAD.loss(out, labels, {}, TrainConfig(loss="bce"), NORM).item() == pytest.approx(
        ((w * ce).sum() / w.sum()).item())
    focal = HEAD.loss(out, labels, {}, TrainConfig(loss="focal"), NORM)
    assert focal < HEAD.loss(out, labels, {}, TrainConfig(loss="bce"), NORM)  # (1 - p_t)^2 < 1


@pytest.mark.parametrize("p", [0.03, 0.04, 0.06, 0.2])
def test_weighted_mse_puts_a_point_in_the_patch_above_contact_probability_1_over_1_plus_w(p):
    # A point in the true patch in a share p of its frames: the loss's best map value is the
    # weighted mean of its labels, above 0 (in the patch) exactly when p > 1 / (1 + w).
    cfg = TrainConfig()
    labels = torch.where(torch.arange(1000) < 1000 * p, 1.0, -1.0)[None]  # (1, 1000)
    values = torch.linspace(-1, 1, 801)
    losses = torch.stack([HEAD.loss(torch.full_like(labels, v), labels, {}, cfg, NORM)
                          for v in values])
    best = values[losses.argmin()]
    w = cfg.positive_weight
    assert best == pytest.approx((w * p - (1 - p)) / (w * p + 1 - p), abs=2e-3)
    assert (best > 0) == (p > 1 / (1 + w))


def test_the_bce_decision_is_the_patch_rule():
    """map > 0 (the paper's patch rule) is exactly p > 0.5 for the logit scale x map."""
    out = torch.linspace(-1, 1, 100)  # no value within float rounding of 0
    p = torch.sigmoid(TrainConfig().logit_scale * out)
    assert torch.equal(out > 0, p > 0.5)


def test_heads_are_picked_by_name_and_unknown_names_are_refused():
    assert head_class("sampling") is SamplingHead and head_class("regression") is RegressionHead
    assert set(HEADS) == {"sampling", "regression"}
    with pytest.raises(ValueError, match="unknown head 'voxel'"):
        ModelConfig(head="voxel")


def test_the_regression_head_decodes_no_contact_as_an_empty_patch_and_scores_its_points():
    # A forward pass of the e2e head whose last layer regresses every point to the cloud's
    # mean: frame 0's cloud is centred on the camera (no contact), frame 1's 0.5 m before it.
    cfg = ModelConfig(head="regression")
    head = RegressionHead(cfg).eval()
    torch.nn.init.zeros_(head.mlp[-1].weight)
    torch.nn.init.zeros_(head.mlp[-1].bias)
    points = torch.zeros(2, 16, 3)
    points[1, :, 2] = 0.5
    patches, contact = [], []
    for frame in points:
        norm = Normalize(3)
        norm.mean.copy_(frame.mean(0))
        with torch.no_grad():
            out = head(torch.randn(1, cfg.width), frame[None], norm)  # (1, L, 3)
        pred = head.decode(out, frame[None])
        patches.append(pred.patches[0])
        contact.append(bool(pred.contact[0]))
        labels = torch.ones(1, 16)  # every point in the true patch
        scores = head.score(out, frame[None], labels, torch.ones(1, dtype=torch.bool))
        assert torch.isfinite(scores.chamfer).all()  # scored whatever decode says of contact
    assert contact == [False, True]
    assert patches[0].shape == (0, 3)  # empty: no contact (the Prediction contract)
    assert patches[1].shape == (cfg.regression_points, 3)
