"""Labels and metrics against brute-force references written out loop by loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from unic.heads import RegressionHead, SamplingHead
from unic.labels import LabelConfig, affordance_labels, patch_targets
from unic.metrics import FUNCTIONS, chamfer_and_point, chamfer_halves, mean_metrics, scores
from unic.model import ModelConfig


def brute_one_way(x: np.ndarray, y: np.ndarray) -> float:
    """Mean distance of the points of ``x`` to their nearest point of ``y``, by plain loops."""
    return sum(min(math.dist(p, q) for q in y) for p in x) / len(x)


def brute_chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Mean nearest-neighbour distance, both directions averaged, by plain loops."""
    return 0.5 * (brute_one_way(a, b) + brute_one_way(b, a))


def ragged(contacts: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in contacts])])
    values = np.concatenate(contacts) if sum(map(len, contacts)) else np.zeros((0, 3))
    return torch.as_tensor(offsets, dtype=torch.int64), torch.as_tensor(values,
                                                                        dtype=torch.float32)


def test_labels_follow_the_gaussian_kernel_formula():
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.1, 0.1, (3, 200, 3)).astype(np.float32)
    contacts = [rng.uniform(-0.05, 0.05, (n, 3)).astype(np.float32) for n in (1, 7, 0)]
    cfg = LabelConfig(sigma_mm=12.0, scale=1.7)
    labels = affordance_labels(torch.as_tensor(points), *ragged(contacts), cfg).numpy()
    sigma = 0.012
    for f in range(2):
        for k in range(200):
            d = min(math.dist(points[f, k], c) for c in contacts[f])
            y = math.exp(-d * d / (2 * sigma * sigma))
            assert labels[f, k] == pytest.approx(2 * min(max(1.7 * y, 0), 1) - 1, abs=1e-5)
    assert (labels[2] == -1).all()  # no annotation: no contact anywhere


def test_positive_radius_matches_the_documented_value():
    cfg = LabelConfig(sigma_mm=10.0)  # s = 1.5: positive within 14.8 mm, saturated within 9.0
    assert LabelConfig().sigma_mm == 15.0
    d = torch.tensor([0.0, 0.0089, 0.0147, 0.0149, 0.05])
    points = torch.stack([d, torch.zeros(5), torch.zeros(5)], 1)[None]  # (1, 5, 3)
    labels = affordance_labels(points, *ragged([np.zeros((1, 3), np.float32)]), cfg)[0]
    assert labels[0] == 1 and labels[1] == 1
    assert labels[2] > 0 > labels[3]
    assert labels[4] == pytest.approx(-1, abs=1e-4)


def test_patch_targets_cover_the_positive_points_and_zero_without_contact():
    points = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]] * 2)  # (2, 4, 3)
    labels = torch.tensor([[0.5, 1.0, -1.0, 0.2], [-1.0, -1.0, -1.0, -1.0]])
    targets = patch_targets(points, labels, 5)
    assert targets.shape == (2, 5, 3)
    assert targets[0, 0, 0] == 1.0  # starts at the highest label
    assert set(targets[0, :, 0].tolist()) == {0.0, 1.0, 3.0}  # only positive points, all of them
    assert (targets[1] == 0).all()


def test_chamfer_is_zero_for_identical_sets_and_known_for_offsets():
    a = torch.rand(1, 30, 3, dtype=torch.float64).float()
    ok = torch.ones(1, 30, dtype=torch.bool)
    c, p = chamfer_and_point(a, ok, a.clone(), ok)
    assert c.item() == 0 and p.item() == 0
    grid = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])  # spacing 1, shift far below it
    shift = torch.tensor([0.0, 0.0, 0.3])
    ok3 = torch.ones(1, 3, dtype=torch.bool)
    c, p = chamfer_and_point(grid, ok3, grid + shift, ok3)
    assert c.item() == pytest.approx(0.3) and p.item() == pytest.approx(0.3)


@pytest.mark.parametrize("seed", range(5))
def test_chamfer_and_point_match_brute_force_with_masks(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(2, 20, 3)), rng.normal(size=(2, 15, 3))
    ma, mb = rng.random((2, 20)) < 0.6, rng.random((2, 15)) < 0.4
    ma[:, 0] = mb[:, 0] = True
    c, p = chamfer_and_point(torch.as_tensor(a, dtype=torch.float32), torch.as_tensor(ma),
                             torch.as_tensor(b, dtype=torch.float32), torch.as_tensor(mb))
    for i in range(2):
        assert c[i].item() == pytest.approx(brute_chamfer(a[i][ma[i]], b[i][mb[i]]), rel=1e-5)
        d = np.linalg.norm(a[i][ma[i]].mean(0) - b[i][mb[i]].mean(0))
        assert p[i].item() == pytest.approx(d, rel=1e-5)


@pytest.mark.parametrize("seed", range(3))
def test_chamfer_halves_are_the_directed_means_exactly_even_far_from_the_origin(seed):
    """Accuracy (predicted to true) and completeness (true to predicted) against plain loops, to
    float64 rounding 1 km from the origin, where the matrix-product form of the distances
    (cdist's default beyond 25 points) errs by parts in a million on these millimetres; the
    Chamfer distance is their mean, bit for bit."""
    rng = np.random.default_rng(seed)
    a, b = 1000 + rng.uniform(0, 0.01, (2, 40, 3)), 1000 + rng.uniform(0, 0.01, (2, 30, 3))
    ma, mb = rng.random((2, 40)) < 0.8, rng.random((2, 30)) < 0.9
    ma[:, 0] = mb[:, 0] = True
    inputs = (torch.as_tensor(a), torch.as_tensor(ma), torch.as_tensor(b), torch.as_tensor(mb))
    accuracy, completeness = chamfer_halves(*inputs)  # (2,), (2,) float64
    for i in range(2):
        assert accuracy[i].item() == pytest.approx(brute_one_way(a[i][ma[i]], b[i][mb[i]]),
                                                   rel=1e-9)
        assert completeness[i].item() == pytest.approx(brute_one_way(b[i][mb[i]], a[i][ma[i]]),
                                                       rel=1e-9)
    chamfer, _ = chamfer_and_point(*inputs)
    assert torch.equal(chamfer, (0.5 * (accuracy + completeness)).float())


def test_score_maps_per_frame_rules():
    rng = np.random.default_rng(1)
    points = torch.as_tensor(rng.uniform(0, 0.2, (4, 64, 3)), dtype=torch.float32)
    labels = -torch.ones(4, 64)
    labels[0, :5] = 0.8  # contact frame, true patch = first 5 points
    labels[1, 10:12] = 0.5  # contact frame, the model predicts nothing
    has_contact = torch.tensor([True, True, True, False])  # frame 2: contact off the cloud
    pred = -torch.ones(4, 64)
    pred[0, 3:8] = 0.4
    pred[1, 40] = -0.2  # all <= 0: empty patch, the arg-max point stands in
    pred[3] = -0.9
    s = scores(SamplingHead(ModelConfig()).score(pred, points, labels, has_contact))
    p = points.numpy()
    assert s["chamfer_mm"][0] == pytest.approx(1000 * brute_chamfer(p[0, 3:8], p[0, :5]), rel=1e-4)
    assert s["chamfer_mm"][1] == pytest.approx(1000 * brute_chamfer(p[1, 40:41], p[1, 10:12]),
                                               rel=1e-4)
    assert s["miss_rate"][:2].tolist() == [0.0, 1.0]
    assert np.isnan(s["chamfer_mm"][2]) and np.isnan(s["miss_rate"][2])  # no true patch
    assert np.isnan(s["chamfer_mm"][3]) and s["noncontact_mae"][3] == pytest.approx(0.1)
    assert np.isnan(s["noncontact_mae"][:3]).all()


def test_score_points_and_means():
    points = torch.zeros(2, 8, 3)
    points[:, :, 0] = torch.arange(8) / 100  # 1 cm spacing along x
    labels = -torch.ones(2, 8)
    labels[:, 2:4] = 1.0
    pred = torch.zeros(2, 3, 3)
    pred[:, :, 0] = 0.025  # 5 mm from both true points
    head = RegressionHead(ModelConfig(head="regression"))
    s = scores(head.score(pred, points, labels, torch.tensor([True, False])))
    assert set(s) == {"chamfer_mm", "point_mm"}  # no map: no MAE, no misses
    assert s["chamfer_mm"][0] == pytest.approx(5.0, rel=1e-4) and np.isnan(s["chamfer_mm"][1])
    rows = mean_metrics(s, np.array([True, True]), ("point_mm", "miss_rate"))
    assert rows == [("point_mm", pytest.approx(0.0, abs=1e-3), 1)]
    empty = mean_metrics(s, np.array([False, True]), ("chamfer_mm",))
    assert empty[0][2] == 0 and math.isnan(empty[0][1])


def test_every_metric_spec_has_its_function():
    from store.schema import METRIC_NAMES, METRICS, SUBSET_METRICS, SUBSETS

    assert tuple(FUNCTIONS) == METRIC_NAMES == tuple(m.name for m in METRICS)
    assert set(SUBSET_METRICS) == set(SUBSETS) and all(m.subset in SUBSETS for m in METRICS)


def test_the_patch_threshold_of_the_head_config_decides_the_patch():
    points = torch.rand(1, 16, 3)
    pred = torch.linspace(-1, 0.6, 16)[None]  # 0.2 is crossed between points 12 and 13
    labels = -torch.ones(1, 16)
    labels[0, -1] = 1.0
    for threshold, size in ((0.0, 6), (0.2, 4), (0.59, 1)):
        head = SamplingHead(ModelConfig(patch_threshold=threshold))
        assert len(head.decode(pred, points).patches[0]) == size
