"""The network's outputs, its input size parameter, and the features/heads split transfer relies on."""

from __future__ import annotations

import pytest
import torch

from estimator.model import CPU_INPUT_SIZE, PAPER_INPUT_SIZE, ModelConfig, MultiObjectiveNet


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


def test_forward_is_heads_of_features():
    model = MultiObjectiveNet(config((64, 53))).eval()
    x = torch.rand(3, 3, 53, 64)
    with torch.no_grad():
        direct = model(x)
        split = model.heads(*model.features(x))
    for a, b in zip(direct, split):
        assert torch.equal(a, b)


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
