"""The network's outputs, its input size parameter, and the features/heads split transfer relies on."""

from __future__ import annotations

import pytest
import torch

from armsight.estimator.networks.m18 import (
    CPU_INPUT_SIZE,
    PAPER_INPUT_SIZE,
    TRAINABLE_IN_TRANSFER,
    ModelConfig,
    MultiObjectiveNet,
)


def config(size, robots=("ur3", "ur5", "iiwa")):
    joints = {"ur3": 6, "ur5": 6, "iiwa": 7}
    return ModelConfig(list(robots), {r: [f"j{i}" for i in range(joints[r])] for r in robots}, *size)


@pytest.mark.parametrize("size", [PAPER_INPUT_SIZE, CPU_INPUT_SIZE, (64, 53), (97, 61)])
def test_outputs_have_the_input_size_and_one_row_per_joint(size):
    model = MultiObjectiveNet(config(size)).eval()
    with torch.no_grad():
        mask, joints, base, type_logits = model(torch.rand(2, 3, size[1], size[0]))
    assert mask.shape == (2, size[1], size[0])
    assert joints.shape == (2, 7, 3)       # the largest joint count; the UR robots use the first 6
    assert base.shape == (2, 3) and type_logits.shape == (2, 3)


def _gradient_reach(outputs, params: dict) -> set[str]:
    """Names of the parameters a random projection of ``outputs`` has a non-zero gradient for."""
    torch.manual_seed(1)
    total = sum((o * torch.randn_like(o)).sum() for o in outputs)
    grads = torch.autograd.grad(total, list(params.values()), allow_unused=True)
    return {n for n, g in zip(params, grads) if g is not None and bool(g.abs().sum() > 0)}


def test_features_use_exactly_the_frozen_layers_and_heads_exactly_the_transfer_trained_ones():
    """What the transfer feature cache relies on: ``features`` depends on every frozen parameter and on no
    layer transfer trains (else a cache would go stale as the heads train), and ``heads`` on every trainable
    layer and on no frozen one (else it would hold a frozen computation the cache does not save)."""
    model = MultiObjectiveNet(config((64, 53))).train()
    params = dict(model.named_parameters())
    trainable = {n for n in params if n.startswith(TRAINABLE_IN_TRANSFER)}
    frozen = set(params) - trainable
    assert {n.split(".")[0] for n in trainable} == {"mask_conv3", "mask_conv4", "joints_fc", "base_fc", "type_fc"}
    x = torch.rand(2, 3, 53, 64)
    features = model.features(x)
    assert _gradient_reach(features, params) == frozen
    detached = tuple(f.detach().requires_grad_() for f in features)
    assert _gradient_reach(model.heads(*detached), params) == trainable
    # nudging every transfer-trained weight moves all four outputs and leaves the features bit for bit
    with torch.no_grad():
        before = model.features(x)
        outputs_before = model(x)
        for n in trainable:
            params[n].add_(0.01 * torch.randn_like(params[n]))
        after = model.features(x)
        outputs_after = model(x)
    assert all(torch.equal(a, b) for a, b in zip(before, after))
    assert all(not torch.allclose(a, b) for a, b in zip(outputs_before, outputs_after))


@pytest.mark.parametrize("robots,joints", [(("ur3", "ur5"), 6), (("ur5", "iiwa"), 7), (("iiwa",), 7)])
def test_joint_outputs_follow_the_largest_joint_count(robots, joints):
    model = MultiObjectiveNet(config((64, 53), robots)).eval()
    assert model.config.n_joints == joints
    with torch.no_grad():
        mask, j, base, type_logits = model(torch.rand(3, 3, 53, 64))
    assert mask.shape == (3, 53, 64) and j.shape == (3, joints, 3)
    assert base.shape == (3, 3) and type_logits.shape == (3, len(robots))
    assert model.joints_fc[2].out_features == 3 * joints


def test_output_bias_starts_at_the_mean_position():
    model = MultiObjectiveNet(config((64, 53), ("ur5",))).eval()
    joints_mean = torch.arange(18, dtype=torch.float32).view(6, 3) / 10
    base_mean = torch.tensor([0.1, 0.2, 1.5])
    model.init_output_bias(joints_mean, base_mean)
    with torch.no_grad():
        model.joints_fc[2].weight.zero_()
        model.base_fc[2].weight.zero_()
        _, joints, base, _ = model(torch.rand(1, 3, 53, 64))
    assert torch.allclose(joints[0], joints_mean) and torch.allclose(base[0], base_mean)


def test_batch_items_are_independent():
    """GroupNorm (not BatchNorm): an image's outputs do not depend on the rest of its batch, which is what
    makes data-parallel shards and cached features exact."""
    model = MultiObjectiveNet(config((64, 53))).train()
    x = torch.rand(4, 3, 53, 64)
    with torch.no_grad():
        whole = model(x)
        alone = model(x[:1])
    for a, b in zip(whole, alone):
        assert torch.allclose(a[:1], b, atol=1e-5)
