"""The paper's four losses against values computed by hand, and the weighted sum."""

from __future__ import annotations

import math

import pytest
import torch

from armsight.estimator.networks.losses import (
    LossWeights,
    base_loss,
    joints_loss,
    mask_loss,
    multi_objective_loss,
    type_loss,
)


def logit(p: float) -> float:
    return math.log(p / (1 - p))


def test_mask_loss_is_inverse_frequency_weighted_bce():
    # 2x2 image, one robot pixel: P(fg) = 1/4 -> w_fg = 4, P(bg) = 3/4 -> w_bg = 4/3
    true = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]])
    p = [[0.8, 0.3], [0.1, 0.4]]
    logits = torch.tensor([[[logit(v) for v in row] for row in p]])
    expected = (-4 * math.log(0.8) - 4 / 3 * (math.log(0.7) + math.log(0.9) + math.log(0.6))) / 4
    assert float(mask_loss(logits, true)) == pytest.approx(expected, rel=1e-6)


def test_mask_loss_is_a_mean_over_images_and_handles_an_image_without_robot():
    true = torch.zeros(2, 2, 2)
    true[0, 0, 0] = 1.0
    logits = torch.full((2, 2, 2), logit(0.2))
    logits[0, 0, 0] = logit(0.9)
    first = (-4 * math.log(0.9) - 4 / 3 * 3 * math.log(0.8)) / 4
    second = -math.log(0.8)  # no robot: w_bg = 1, all four pixels background
    assert float(mask_loss(logits, true)) == pytest.approx((first + second) / 2, rel=1e-6)


def test_all_background_scores_worse_than_the_correct_mask_despite_a_small_robot():
    true = torch.zeros(1, 40, 50)
    true[0, 10:20, 20:25] = 1.0                      # robot: 2.5 % of the image
    all_background = torch.full_like(true, -4.0)     # p(robot) = 0.018 everywhere: 97.5 % pixel accuracy
    correct = torch.where(true > 0, 2.0, -2.0)       # right everywhere but only 88 % confident
    assert float(mask_loss(all_background, true)) > 1.5 * float(mask_loss(correct, true))
    # without the weights, all-background would have won
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    assert float(bce(all_background, true)) < float(bce(correct, true))


def test_joints_loss_is_the_mean_distance_over_real_joints_only():
    true = torch.zeros(2, 3, 3)
    pred = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [1.0, 2.0, 2.0]],      # 5, 1, 3 -> mean 3
                         [[0.0, 6.0, 8.0], [2.0, 3.0, 6.0], [100.0, 0.0, 0.0]]])   # 10, 7, (padding) -> 8.5
    valid = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
    assert float(joints_loss(pred, true, valid)) == pytest.approx((3 + 8.5) / 2, rel=1e-6)


def test_base_loss_is_the_euclidean_distance():
    true = torch.tensor([[1.0, 1.0, 1.0], [0.0, 0.0, 2.0]])
    pred = torch.tensor([[2.0, 3.0, 3.0], [0.0, 0.0, 2.5]])        # 3 and 0.5
    assert float(base_loss(pred, true)) == pytest.approx(1.75, rel=1e-6)


def test_zero_distance_has_a_finite_gradient():
    x = torch.ones(1, 3, requires_grad=True)
    base_loss(x, torch.ones(1, 3)).backward()
    assert torch.isfinite(x.grad).all()


def test_type_loss_is_categorical_cross_entropy():
    logits = torch.tensor([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    target = torch.tensor([0, 2])
    expected = (-math.log(math.e**2 / (math.e**2 + 2)) - math.log(1 / (2 + math.e))) / 2
    assert float(type_loss(logits, target)) == pytest.approx(expected, rel=1e-6)


def test_total_is_the_weighted_sum_of_named_terms():
    g = torch.Generator().manual_seed(0)
    b, j, h, w = 3, 7, 6, 8
    outputs = (torch.randn(b, h, w, generator=g), torch.randn(b, j, 3, generator=g), torch.randn(b, 3, generator=g),
               torch.randn(b, 2, generator=g))
    batch = {"mask": (torch.rand(b, h, w, generator=g) > 0.7).float(), "joints": torch.randn(b, j, 3, generator=g),
             "joint_valid": torch.ones(b, j), "base": torch.randn(b, 3, generator=g), "type": torch.tensor([0, 1, 1])}
    batch["joint_valid"][0, 6] = 0.0
    terms = multi_objective_loss(outputs, batch)
    assert set(terms) == {"mask", "joints", "base", "type", "total"}
    expected = 1.0 * terms["mask"] + 1.5 * terms["joints"] + 1.5 * terms["base"] + 0.3 * terms["type"]
    assert float(terms["total"]) == pytest.approx(float(expected), rel=1e-6)
    custom = multi_objective_loss(outputs, batch, LossWeights(mask=0.0, joints=1.0, base=0.0, type=0.0))
    assert float(custom["total"]) == pytest.approx(float(terms["joints"]), rel=1e-6)
