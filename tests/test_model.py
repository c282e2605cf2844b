"""The UNIC model on tensors built here: shapes, masked fusion, configs of the baselines."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from store.modalities import contract_shapes
from unic.config import METHODS, TrainConfig, method_model
from unic.kernels import cell_members
from unic.model import UNIC, ModelConfig, group_points

SHAPES = contract_shapes()
SMALL = ModelConfig(width=32, tokens=4, pointnet=(16, 32), head_hidden=(32,), tactile_width=16)


def frames(batch: int, seed: int = 0) -> dict[str, dict[str, torch.Tensor]]:
    """Random inputs (modality -> (B, *shape)) and present flags (modality -> (B,))."""
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(batch, 4, generator=g)
    inputs = {"points": torch.rand(batch, 1024, 3, generator=g) * 0.4 - 0.2,
              "rotation": q / q.norm(dim=1, keepdim=True),
              "wrench": torch.randn(batch, 6, generator=g) * 3,
              "tactile": torch.randn(batch, 2, 7, 9, 2, generator=g) * 0.1}
    return {"inputs": inputs, "present": {k: torch.ones(batch, dtype=torch.bool) for k in inputs}}


def run(model: UNIC, x: dict[str, dict[str, torch.Tensor]], **kw) -> torch.Tensor:
    return model(x["inputs"], x["present"], **kw)


@pytest.mark.parametrize("method", list(METHODS))
def test_every_method_builds_and_gives_its_output(method):
    cfg = method_model(TrainConfig(model=SMALL), method)
    model = UNIC(cfg, SHAPES).eval()
    out = run(model, frames(3))
    if method == "e2e":
        assert out.shape == (3, cfg.regression_points, 3)
    else:
        assert out.shape == (3, 1024) and out.min() >= -1 and out.max() <= 1
    assert set(model.encoders) == set(cfg.modalities)
    assert method != "visual" or cfg.modalities == ("points", "rotation")


@pytest.mark.parametrize("name", ["rotation", "wrench", "tactile"])
def test_mask_token_replaces_a_missing_modality(name):
    torch.manual_seed(0)
    model = UNIC(SMALL, SHAPES).eval()
    a, b = frames(2, seed=1), frames(2, seed=1)
    b["inputs"][name] = torch.randn_like(b["inputs"][name]) * 100  # wildly different values
    col = model.cfg.modalities.index(name)
    a["present"][name][:] = b["present"][name][:] = False
    with torch.no_grad():
        out_a, out_b = run(model, a), run(model, b)
        skipped = run(model, frames(2, seed=1), skip=(name,))
        present = run(model, frames(2, seed=1))
    assert torch.equal(out_a, out_b)  # independent of the missing modality's values
    assert torch.equal(out_a, skipped)  # leaving the encoder out gives the same map
    assert not torch.allclose(out_a, present)  # and the modality does matter when present
    tokens = model.tokenize({k: model.norm[k](a["inputs"][k]) for k in model.cfg.modalities},
                            a["present"])
    t = model.cfg.tokens
    block = tokens[:, col * t:(col + 1) * t]  # (B, T, D)
    assert torch.equal(block, model.mask_token.expand_as(block))


def test_missing_is_per_frame():
    model = UNIC(SMALL, SHAPES).eval()
    x = frames(2)
    x["present"]["tactile"][1] = False
    with torch.no_grad():
        both = run(model, x)
        first = run(model, {part: {k: v[:1] for k, v in x[part].items()} for part in x})
    assert torch.allclose(both[:1], first, atol=1e-6)  # frame 0 untouched by frame 1's gap


def test_random_masking_replaces_the_configured_share_and_is_seeded():
    per_token = ModelConfig(**{**SMALL.__dict__, "mask_ratio": 0.5, "modality_dropout": 0.0})
    model = UNIC(per_token, SHAPES).train()
    tokens = torch.randn(5, 16, SMALL.width)
    out = model.random_mask(tokens, torch.Generator().manual_seed(3))
    masked = (out == model.mask_token).all(-1)  # (B, N)
    assert masked.sum(1).tolist() == [8] * 5  # exactly 50 % of each frame's 16 tokens
    again = model.random_mask(tokens, torch.Generator().manual_seed(3))
    assert torch.equal(out, again)
    g = torch.Generator().manual_seed(4)
    x = frames(2)
    assert not torch.equal(run(model, x, generator=g), run(model, x, generator=g))


def test_training_output_is_linear_and_eval_output_clamped():
    model = UNIC(SMALL, SHAPES)
    with torch.no_grad():
        model.head.mlp[-1].bias.fill_(5.0)
        x = frames(1)
        assert run(model.train(), x, generator=torch.Generator()).min() > 1
        assert (run(model.eval(), x) == 1).all()


def test_split_first_head_layer_equals_the_concatenation():
    model = UNIC(SMALL, SHAPES).eval()
    g, xyz = torch.randn(2, SMALL.width), torch.randn(2, 1024, 3)
    head = model.head
    weight = torch.cat([head.global_in.weight, head.point_in.weight], 1)  # (H, D + 3)
    cat = torch.cat([g[:, None].expand(-1, 1024, -1), xyz], -1)  # (B, M, D + 3)
    h = torch.relu(cat @ weight.T + head.global_in.bias)
    want = head.mlp(h).squeeze(-1).clamp(-1, 1)  # eval mode: clamped
    assert torch.allclose(head(g, xyz, model.norm["points"]), want, atol=1e-5)


def test_group_points_partitions_the_cloud_independent_of_order():
    xyz = torch.rand(2, 500, 3)
    w, members = group_points(xyz, 6)  # (B, G, M) each
    assert w.shape == members.shape == (2, 6, 500)
    assert torch.equal(members, (w > 0).float())
    assert torch.allclose(w.sum(-1), torch.ones(2, 6))  # each row averages its cell
    assert torch.equal((w > 0).sum(1), torch.ones(2, 500, dtype=torch.long))  # one cell/point
    perm = torch.randperm(500)
    assert torch.allclose(w[:, :, perm], group_points(xyz[:, perm], 6)[0])


def test_each_point_is_in_the_cell_of_its_nearest_centre():
    xyz = torch.rand(2, 300, 3)
    cell = group_points(xyz, 5)[1].argmax(1)  # (B, M)
    # Brute force: the farthest-point centres one by one, then each point's nearest centre
    # by exact distances.
    first = (xyz - xyz.mean(1, keepdim=True)).square().sum(-1).argmax(1)
    picks = [first]
    nearest = (xyz - xyz[torch.arange(2), first][:, None]).square().sum(-1)
    for _ in range(4):
        picks.append(nearest.argmax(1))
        nearest = torch.minimum(nearest, (xyz - xyz[torch.arange(2), picks[-1]][:, None])
                                .square().sum(-1))
    centres = xyz[torch.arange(2)[:, None], torch.stack(picks, 1)]  # (B, 5, 3)
    assert torch.equal(cell, torch.cdist(xyz, centres, compute_mode="donot_use_mm_for_euclid_"
                                         "dist").argmin(-1))


@pytest.mark.parametrize("cloud", ["random", "on a 1 mm grid", "few distinct points"])
def test_the_compiled_kernel_makes_the_cells_the_model_makes(cloud):
    # The ONNX backend feeds the graph the kernel's cells: they must be the torch code's
    # exactly, ties (points on a grid, duplicated padding) included, or maps differ.
    rng = np.random.default_rng(3)
    xyz = (rng.normal(size=(4, 1024, 3)) * [0.05, 0.03, 0.08] + [0.0, 0.02, 0.6])
    if cloud == "on a 1 mm grid":
        xyz = np.round(xyz, 3)
    elif cloud == "few distinct points":
        xyz[:, 7:] = xyz[:, :1]
    xyz = xyz.astype(np.float32)
    mean, std = np.array([0.01, 0.02, 0.55], np.float32), np.array([0.04, 0.03, 0.1], np.float32)
    normed = (torch.from_numpy(xyz) - torch.from_numpy(mean)) / torch.from_numpy(std)
    members = cell_members(xyz, mean, std, 16)
    assert np.array_equal(members, group_points(normed, 16)[1].numpy())
    model = UNIC(ModelConfig(), SHAPES).eval()
    x = frames(4)
    x["inputs"]["points"] = normed  # the model's normaliser is the identity until trained
    with torch.no_grad():
        given = run(model, x, members=torch.from_numpy(members))
        assert torch.allclose(given, run(model, x), atol=1e-6)  # memory layouts round apart


@pytest.mark.parametrize("pool", ["mean", "max"])
def test_a_cloud_of_few_distinct_points_gives_a_finite_map(pool):
    xyz = torch.tensor([[0.1, 0.0, 0.5], [0.0, 0.1, 0.5]]).repeat(1, 512, 1)  # 2 distinct
    w, _ = group_points(xyz, 8)
    assert torch.isfinite(w).all() and w.sum(-1).max() == 1  # empty cells average nothing
    model = UNIC(ModelConfig(point_pool=pool), SHAPES).eval()
    with torch.no_grad():
        x = frames(1)
        x["inputs"]["points"] = xyz
        out = run(model, x)
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("distinct", [1024, 5])
def test_mean_pooling_before_the_last_layer_is_the_mean_of_the_point_features(distinct):
    # The encoder pools its hidden features and applies the MLP's last layer to the T cells;
    # by linearity that must be the paper's mean over each cell of the M points' features,
    # empty cells (a cloud of 5 distinct points, 16 cells) included.
    enc = UNIC(ModelConfig(), SHAPES).encoders["points"]
    xyz = torch.rand(2, distinct, 3).repeat(1, 1024 // distinct + 1, 1)[:, :1024]
    w, members = group_points(xyz, enc.tokens)
    centres = w @ xyz
    cell = members.argmax(1)  # (B, M)
    local = xyz - torch.gather(centres, 1, cell[..., None].expand(-1, -1, 3))
    want = enc.proj(w @ enc.point_mlp(local)) + enc.where(centres)
    assert torch.allclose(enc(xyz), want, atol=1e-5)


@pytest.mark.parametrize("bad", [{"width": 30, "heads": 4}, {"mask_ratio": 1.0},
                                 {"modalities": ("rotation",)}, {"modalities": ("points", "x")},
                                 {"width": 8192, "heads": 4}, {"tactile_layers": -1},
                                 {"pointnet": ()}, {"head_hidden": (64,) * 17}])
def test_invalid_model_configs_are_refused(bad):
    with pytest.raises(ValueError):
        ModelConfig(**bad)


def test_a_model_without_gel_transformer_layers_trains_into_a_checkpoint_that_loads(tmp_path):
    # tactile_layers = 0 is a valid config; the checkpoint reader takes its limits from the
    # same table (unic.model.SIZE_LIMITS), so such a run can be loaded and evaluated.
    from store.config import to_dict
    from unic.checkpoint import build_model, read_checkpoint, write_checkpoint

    cfg = TrainConfig(model=ModelConfig(tactile_layers=0))
    model = UNIC(cfg.model, SHAPES).eval()
    path = tmp_path / "checkpoint.safetensors"
    write_checkpoint(path, model, {"method": "unic", "seed": 0, "config": to_dict(cfg),
                                   "shapes": {k: list(v) for k, v in SHAPES.items()}})
    loaded = build_model(read_checkpoint(path)).eval()
    x = frames(2)
    with torch.no_grad():
        torch.testing.assert_close(run(loaded, x), run(model, x))


def test_modality_dropout_masks_whole_modalities_but_never_the_cloud():
    cfg = ModelConfig(width=32, tokens=4, pointnet=(16, 32), head_hidden=(32,),
                      tactile_width=16, mask_ratio=0.0, modality_dropout=0.5)
    model = UNIC(cfg, SHAPES).train()
    tokens = torch.randn(64, len(cfg.modalities) * cfg.tokens, cfg.width)
    out = model.random_mask(tokens, torch.Generator().manual_seed(0))
    masked = (out == model.mask_token).all(-1).view(64, len(cfg.modalities), cfg.tokens)
    per_modality = masked.any(-1)  # (B, K)
    assert torch.equal(per_modality, masked.all(-1))  # all of a modality's tokens, or none
    assert not per_modality[:, cfg.modalities.index("points")].any()
    share = per_modality[:, 1:].float().mean().item()
    assert 0.35 < share < 0.65  # about modality_dropout


def test_zero_filled_baselines_see_zeros_where_a_modality_is_missing():
    cfg = ModelConfig(**{**SMALL.__dict__, "mask_ratio": 0.0, "modality_dropout": 0.0,
                         "missing": "zeros"})
    model = UNIC(cfg, SHAPES).eval()
    x = frames(2, seed=3)
    x["present"]["tactile"][:] = False
    zeroed = frames(2, seed=3)
    zeroed["inputs"]["tactile"] = torch.zeros_like(zeroed["inputs"]["tactile"])
    with torch.no_grad():
        missing = run(model, x)
        skipped = run(model, frames(2, seed=3), skip=("tactile",))
        explicit = run(model, zeroed)
        with_mask = run(UNIC(SMALL, SHAPES).eval(), x)
    assert torch.equal(missing, skipped)  # a condition and a drop-out are the same zeros
    torch.testing.assert_close(missing, explicit)  # ... the raw input set to zero
    assert not model.mask_token.requires_grad and with_mask.shape == missing.shape


def test_the_tcp_readout_adds_a_training_signal_and_changes_no_output():
    from dataclasses import replace

    torch.manual_seed(0)
    plain = UNIC(SMALL, SHAPES).eval()
    torch.manual_seed(0)
    model = UNIC(replace(SMALL, tcp_aux=0.5), SHAPES).eval()
    x = frames(4)
    torch.testing.assert_close(run(model, x), run(plain, x))  # same start, same map
    _, g = run(model.train(), x, with_global=True)
    tcp = torch.rand(4, 3) * 0.2
    has = torch.tensor([True, False, True, False])
    loss = model.tcp_loss(g, tcp, has)
    norm = model.norm["points"]
    err = model.tcp_readout(g) - (tcp - norm.mean) / norm.std
    torch.testing.assert_close(loss, err[has].square().mean())  # frames without a pose: none
    assert model.tcp_loss(g, tcp, torch.zeros(4, dtype=torch.bool)) == 0
    loss.backward()
    assert model.tcp_readout.weight.grad.abs().sum() > 0
    assert model.trunk[0].qkv.weight.grad.abs().sum() > 0  # it trains the trunk too
    with pytest.raises(ValueError, match="tcp_aux"):
        ModelConfig(tcp_aux=-1.0)
