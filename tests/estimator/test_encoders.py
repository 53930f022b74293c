"""EfficientNet-Lite0 encoder (encoders.py) and the keypoint network on it: strict ImageNet weights, a known
photo's class, TensorFlow "SAME" padding, frozen BatchNorm and blocks, shapes, checkpoints, the training
options, one tiny training run and transfer."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn
from torch.nn import functional as F

from armsight.estimator.data.datasets import load_datasets
from armsight.estimator.networks import encoders
from armsight.estimator.networks.checkpoint import load_run, save_checkpoint
from armsight.estimator.networks.encoders import (
    LITE,
    EfficientNetLite,
    FrozenBatchNorm2d,
    PretrainedEncoder,
    SameConv2d,
    load_imagenet_weights,
    same_padding,
    weights_path,
)
from armsight.estimator.networks.keypoint_model import KeypointEstimator, KeypointNet, KeypointNetConfig
from armsight.estimator.training.build import new_model
from armsight.estimator.training.config import TrainConfig, check_options
from armsight.estimator.training.loop import train
from armsight.estimator.training.transfer import freeze_for_transfer, transfer_model
from armsight.labeler.errors import InputError

from .synthetic import write_synthetic_dataset

ROBOTS = {"ur5": (6, 0.85), "iiwa": (7, 0.80)}
MILITARY_UNIFORM = 652      # ImageNet class index


def lite_config(size=(64, 64), robots=ROBOTS, **kwargs) -> KeypointNetConfig:
    return KeypointNetConfig(list(robots), {r: [f"j{i}" for i in range(n)] for r, (n, _) in robots.items()},
                             {r: reach for r, (_, reach) in robots.items()}, *size,
                             **{"encoder": "lite0", **kwargs})


def images(size=(64, 64), batch=2, seed=0) -> torch.Tensor:
    w, h = size
    return torch.rand((batch, 3, h, w), generator=torch.Generator().manual_seed(seed))


def scalar_loss(out) -> torch.Tensor:
    """A scalar that every output head feeds (the encoder through all of them)."""
    return (out.heatmap_logits.square().mean() + out.mask_logits.mean() + out.log_gamma.square().mean()
            + out.relative_depth.square().mean() + out.type_logits.square().mean()
            + out.visibility_logits.mean())


@pytest.fixture(scope="module")
def imagenet_state() -> dict:
    """The wheel's ImageNet state dict, as the file holds it."""
    return torch.load(weights_path("lite0"), map_location="cpu", weights_only=True)


def assert_trunk_is_the_files(trunk: nn.Module, state: dict) -> None:
    """Every tensor the trunk shares with the file equals the file's; the file's other keys are the classifier
    (and, for a frozen-BatchNorm trunk, BatchNorm's step counters, which FrozenBatchNorm2d does not keep)."""
    mine = trunk.state_dict()
    left_out = {k for k in state if k not in mine}
    assert all(k.startswith("_fc.") or k.endswith("num_batches_tracked") for k in left_out), left_out
    assert {"_fc.weight", "_fc.bias"} <= left_out
    assert set(mine) <= set(state), set(mine) - set(state)
    for k, v in mine.items():
        assert torch.equal(v, state[k]), k


# ---------------------------------------------------------------------------------------------- weights

def test_load_imagenet_weights_sets_every_trunk_tensor_to_the_files(imagenet_state):
    trunk = EfficientNetLite(LITE["lite0"])
    load_imagenet_weights(trunk, "lite0")
    mine = trunk.state_dict()
    assert set(mine) == {k for k in imagenet_state if not k.startswith("_fc.")}
    for k, v in mine.items():
        assert torch.equal(v, imagenet_state[k]), k


@pytest.mark.parametrize("change, error, words", [
    ("remove", RuntimeError, "Missing key"),
    ("rename", RuntimeError, "Unexpected key"),
    ("add", RuntimeError, "Unexpected key"),
    ("drop_fc", ValueError, "not an ImageNet"),
])
def test_load_imagenet_weights_refuses_a_file_that_does_not_match_key_for_key(imagenet_state, tmp_path, monkeypatch,
                                                                              change, error, words):
    state = dict(imagenet_state)
    key = "_blocks.7._depthwise_conv.weight"
    if change == "remove":
        del state[key]
    elif change == "rename":
        state[key.replace("_depthwise_conv", "_dw_conv")] = state.pop(key)
    elif change == "add":
        state["_blocks.7._se_reduce.weight"] = torch.zeros(1)
    else:
        del state["_fc.bias"]
    path = tmp_path / "lite0.pth"
    torch.save(state, path)
    monkeypatch.setattr(encoders, "weights_path", lambda name: path)
    with pytest.raises(error, match=words):
        load_imagenet_weights(EfficientNetLite(LITE["lite0"]), "lite0")


def test_the_pretrained_encoder_classifies_grace_hopper_as_a_military_uniform(imagenet_state):
    """matplotlib's sample photo of Grace Hopper in uniform, the whole photo resized to 224 x 224, through the
    encoder as the network uses it (normalisation, FrozenBatchNorm2d, channels-last, SAME padding, ReLU6) and a
    classifier made of the file's ``_fc``. The class alone is robust to several mistakes, so its probability is
    held to a band around the 0.39 this trunk gives: symmetric padding gave 0.24, no normalisation 0.30, ReLU
    instead of ReLU6 0.12, no residual connections 0.007 (and another class)."""
    import matplotlib.cbook
    from PIL import Image

    path = matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)
    photo = Image.open(path).convert("RGB").resize((224, 224), Image.BILINEAR)
    x = torch.from_numpy(np.array(photo)).permute(2, 0, 1)[None].float() / 255.0
    encoder = PretrainedEncoder("lite0")
    encoder.load_imagenet()
    fc = nn.Linear(encoders.HEAD_CHANNELS, 1000)
    fc.load_state_dict({"weight": imagenet_state["_fc.weight"], "bias": imagenet_state["_fc.bias"]})
    with torch.no_grad():
        feats, pooled = encoder.eval()(x)
        prob = torch.softmax(fc(pooled), dim=1)[0]
    assert [f.shape[-1] for f in feats] == [112, 56, 28, 14, 7]
    assert int(prob.argmax()) == MILITARY_UNIFORM
    assert 0.33 < float(prob[MILITARY_UNIFORM]) < 0.46, float(prob[MILITARY_UNIFORM])


# ---------------------------------------------------------------------------------------------- padding

@pytest.mark.parametrize("size, kernel, stride, expected", [
    (224, 3, 2, (0, 1)),    # out 112: 111*2 + 3 - 224 = 1, the extra one after
    (225, 3, 2, (1, 1)),    # out 113: 112*2 + 3 - 225 = 2
    (224, 5, 2, (1, 2)),    # out 112: 222 + 5 - 224 = 3
    (53, 3, 2, (1, 1)),     # out 27: 52 + 3 - 53 = 2
    (6, 5, 2, (1, 2)),      # out 3: 4 + 5 - 6 = 3
    (1, 5, 2, (2, 2)),      # out 1: 0 + 5 - 1 = 4
    (7, 5, 1, (2, 2)),      # stride 1: kernel - 1 = 4
    (10, 3, 1, (1, 1)),
    (10, 1, 1, (0, 0)),     # 1x1 convolutions pad nothing
    (8, 1, 2, (0, 0)),      # out 4: 3*2 + 1 - 8 < 0 -> 0
])
def test_same_padding_is_tensorflows(size, kernel, stride, expected):
    assert same_padding(size, kernel, stride) == expected


def test_same_conv_at_stride_2_pads_the_right_and_bottom_and_gives_ceil_size():
    torch.manual_seed(0)
    conv = SameConv2d(2, 3, 3, 2)
    x = torch.randn(1, 2, 8, 7)             # H even: (0, 1) rows; W odd: (1, 1) columns
    expected = F.conv2d(F.pad(x, (1, 1, 0, 1)), conv.weight, stride=2)
    out = conv(x)
    assert out.shape[-2:] == (4, 4)
    assert torch.allclose(out, expected, atol=1e-6)


# ---------------------------------------------------------------------------------------------- BatchNorm

def test_frozen_batch_norm_is_batch_norm_in_eval_mode_in_training_too():
    rng = torch.Generator().manual_seed(0)
    bn = nn.BatchNorm2d(5, eps=1e-3)
    with torch.no_grad():
        for t in (bn.weight, bn.bias, bn.running_mean):
            t.copy_(torch.randn(5, generator=rng))
        bn.running_var.copy_(torch.rand(5, generator=rng) + 0.1)
    frozen = FrozenBatchNorm2d.of(bn)
    x = torch.randn(4, 5, 6, 7, generator=rng) * 3 + 1
    expected = bn.eval()(x)
    assert torch.allclose(frozen.eval()(x), expected, atol=1e-5)
    assert torch.allclose(frozen.train()(x), expected, atol=1e-5)   # no batch statistics in training
    assert list(frozen.parameters()) == []
    assert frozen.eps == bn.eps


@pytest.mark.parametrize("bn", ["frozen", "batch"])
def test_a_training_step_keeps_frozen_batch_norm_and_moves_batch_statistics(bn):
    torch.manual_seed(0)
    net = KeypointNet(lite_config(encoder_bn=bn))
    trunk = net.encoder.trunk
    kinds = {type(m) for m in trunk.modules()}
    assert (FrozenBatchNorm2d in kinds, nn.BatchNorm2d in kinds) == ((True, False) if bn == "frozen" else (False, True))
    buffers = {k: v.clone() for k, v in trunk.named_buffers()}
    stem = trunk._conv_stem.weight.detach().clone()
    net.train()
    optimizer = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-3)
    scalar_loss(net(images())).backward()
    optimizer.step()
    assert not torch.equal(stem, trunk._conv_stem.weight)               # the step did train the trunk
    stats = [k for k in buffers if k.endswith(("running_mean", "running_var"))]
    assert len(stats) == 2 * 49                                          # stem, 2 + 15 x 3 in blocks, head
    moved = [k for k in stats if not torch.equal(buffers[k], trunk.get_buffer(k))]
    if bn == "frozen":
        assert not any("_bn" in name for name, _ in trunk.named_parameters())
        assert all(torch.equal(v, trunk.get_buffer(k)) for k, v in buffers.items())
    else:
        assert moved == stats


@pytest.mark.parametrize("bn", ["frozen", "batch"])
def test_the_stem_and_first_blocks_get_no_gradient_when_frozen(bn, imagenet_state):
    torch.manual_seed(0)
    net = KeypointNet(lite_config(encoder_bn=bn, encoder_frozen_blocks=3))
    net.load_pretrained_encoder()                    # loading keeps the freeze (and loads the frozen part)
    trunk = net.encoder.trunk
    assert torch.equal(trunk._conv_stem.weight, imagenet_state["_conv_stem.weight"])
    net.train()
    scalar_loss(net(images())).backward()
    frozen = [*trunk._conv_stem.parameters(), *trunk._bn0.parameters(),
              *(p for b in trunk._blocks[:3] for p in b.parameters())]
    trained = [*(p for b in trunk._blocks[3:] for p in b.parameters()), *trunk._conv_head.parameters()]
    assert len(frozen) == (1 if bn == "frozen" else 3) + sum(len(list(b.parameters())) for b in trunk._blocks[:3])
    assert all(not p.requires_grad and p.grad is None for p in frozen)
    assert all(p.requires_grad and p.grad is not None for p in trained)
    assert all(float(trunk._blocks[i]._project_conv.weight.grad.abs().sum()) > 0 for i in (3, 10, 15))


def test_frozen_blocks_beyond_the_trunk_are_refused():
    with pytest.raises(ValueError, match="frozen_blocks must be 0..16"):
        PretrainedEncoder("lite0", frozen_blocks=17)


# ---------------------------------------------------------------------------------------------- network

@pytest.mark.parametrize("size, stride", [((256, 212), 4), ((200, 150), 4), ((200, 150), 8)])
def test_lite0_network_output_shapes(size, stride):
    torch.manual_seed(0)
    net = KeypointNet(lite_config(size, stride=stride)).eval()
    w, h = size
    with torch.no_grad():
        out = net(images(size))
    k, cells = 8, (-(-h // stride), -(-w // stride))
    assert out.heatmap_logits.shape == (2, k, *cells)
    assert out.keypoints_px.shape == (2, k, 2)
    assert out.confidence.shape == out.visibility_logits.shape == out.relative_depth.shape == (2, k)
    assert out.mask_logits.shape == (2, h, w)
    assert out.type_logits.shape == (2, 2)
    assert out.log_gamma.shape == (2,)
    assert all(bool(torch.isfinite(t).all()) for t in out)
    assert net.config.heatmap_size == cells[::-1]


def test_features_then_heads_is_forward():
    torch.manual_seed(0)
    net = KeypointNet(lite_config((96, 80))).eval()
    x = images((96, 80))
    with torch.no_grad():
        y, skip, pooled = net.features(x)
        split, whole = net.heads(y, skip, pooled), net(x)
    # the input padded to 96 x 96 (multiples of 32): the last up block climbs from /8 to /4; the heads crop
    assert skip.shape[-2:] == (24, 24) and y.shape[-2:] == (12, 12) and pooled.shape == (2, 1280)
    assert split.heatmap_logits.shape[-2:] == (20, 24)
    for a, b in zip(split, whole):
        assert torch.equal(a, b)


def test_a_lite0_checkpoint_reproduces_the_outputs_exactly(tmp_path):
    torch.manual_seed(0)
    model = KeypointEstimator(lite_config((96, 80)))
    model.net.load_pretrained_encoder()          # ImageNet BatchNorm statistics: buffers a new model lacks
    with torch.no_grad():
        model.net.heatmap_head.bias.add_(0.5)
    model.eval()
    save_checkpoint(tmp_path / "checkpoint.pt", {"model": model.state_dict(), "model_config": model.config.to_json(),
                                                 "meta": {}, "config": {}})
    torch.manual_seed(1)
    loaded, _ = load_run(tmp_path)
    fresh = KeypointEstimator(lite_config((96, 80))).eval()
    x = images((96, 80))
    with torch.no_grad():
        mine, theirs, other = model.raw(x), loaded.raw(x), fresh.raw(x)
    assert loaded.config.encoder == "lite0" and not loaded.training
    assert loaded.net.encoder.trunk._conv_stem.weight.is_contiguous(memory_format=torch.channels_last)
    for a, b in zip(mine, theirs):
        assert torch.equal(a, b)
    assert not torch.equal(mine.heatmap_logits, other.heatmap_logits)   # the check can fail


def test_a_checkpoint_config_without_the_encoder_fields_is_the_small_encoder(tmp_path):
    torch.manual_seed(0)
    cfg = lite_config((64, 53), encoder="small")
    model = KeypointEstimator(cfg).eval()
    old = {k: v for k, v in cfg.to_json().items() if not k.startswith(("encoder", "decoder_width"))}
    assert len(old) == len(cfg.to_json()) - 5
    state = {"model": model.state_dict(), "model_config": json.loads(json.dumps(old)), "meta": {}, "config": {}}
    save_checkpoint(tmp_path / "checkpoint.pt", state)
    loaded, _ = load_run(tmp_path)
    assert loaded.config.encoder == "small" and loaded.config.decoder_channels == 2 * cfg.width
    assert hasattr(loaded.net, "stem") and not hasattr(loaded.net, "encoder")
    x = images((64, 53))
    with torch.no_grad():
        assert torch.equal(model.raw(x).heatmap_logits, loaded.raw(x).heatmap_logits)


# ---------------------------------------------------------------------------------------------- training options

def test_new_model_loads_the_imagenet_weights_only_when_pretrained(synthetic_ur5, tmp_path, imagenet_state):
    data = load_datasets([str(synthetic_ur5)])
    options = dict(encoder="lite0", input_width=64, input_height=64)
    pretrained = new_model(TrainConfig([str(synthetic_ur5)], str(tmp_path), **options), data)
    assert pretrained.config.encoder_bn == "frozen"
    assert_trunk_is_the_files(pretrained.net.encoder.trunk, imagenet_state)
    scratch = new_model(TrainConfig([str(synthetic_ur5)], str(tmp_path), encoder_pretrained=False, **options), data)
    trunk = scratch.net.encoder.trunk
    assert scratch.config.encoder_bn == "batch" and not scratch.config.encoder_pretrained
    assert any(isinstance(m, nn.BatchNorm2d) for m in trunk.modules())
    assert not torch.equal(trunk._conv_stem.weight, imagenet_state["_conv_stem.weight"])
    assert not torch.equal(trunk._bn0.running_mean, imagenet_state["_bn0.running_mean"])


def test_train_config_json_leaves_the_encoder_and_appearance_defaults_out():
    added = {"encoder": "lite0", "encoder_pretrained": False, "encoder_frozen_blocks": 2, "appearance": "wide"}
    default = TrainConfig(["d"], "o").to_json()
    assert not set(added) & set(default)
    assert TrainConfig.from_json(json.loads(json.dumps(default))) == TrainConfig(["d"], "o")
    changed = TrainConfig(["d"], "o", **added)
    data = changed.to_json()
    assert {k: data[k] for k in added} == added
    assert TrainConfig.from_json(json.loads(json.dumps(data))) == changed


@pytest.mark.parametrize("options, words", [
    (dict(encoder="resnet50"), "encoder must be one of small, lite0, got 'resnet50'"),
    (dict(appearance="cartoon"), "appearance must be one of render, wide, got 'cartoon'"),
    (dict(arch="m18", encoder="lite0"), "needs the keypoint arch"),
])
def test_a_train_config_refuses_an_unknown_encoder_or_appearance(options, words):
    with pytest.raises(InputError, match=words):
        TrainConfig(["d"], "o", **options)
    mutated = TrainConfig(["d"], "o")     # fields set after construction: train checks again
    for k, v in options.items():
        setattr(mutated, k, v)
    with pytest.raises(InputError, match=words):
        check_options(mutated)


def test_a_tiny_lite0_run_with_wide_appearance_trains_one_epoch_and_reloads(tmp_path, imagenet_state):
    dataset = write_synthetic_dataset(tmp_path / "data", {"ur5": 6}, 6, (64, 53), seed=3)
    out = tmp_path / "run"
    result = train(TrainConfig([str(dataset)], str(out), encoder="lite0", appearance="wide", input_width=64,
                               input_height=64, epochs=1, batch_size=2, val_split="frame", seed=0))
    assert result.epochs_done == 1 and [row["epoch"] for row in result.log] == [1]
    assert np.isfinite(result.log[0]["train_total"])
    model, meta = load_run(out)
    assert model.config.encoder == "lite0" and (model.config.input_width, model.config.input_height) == (64, 64)
    saved = json.loads((out / "config.json").read_text())["train"]
    assert (saved["encoder"], saved["appearance"]) == ("lite0", "wide")
    trained, reloaded = result.model.state_dict(), model.state_dict()
    assert all(torch.equal(trained[k].cpu(), reloaded[k]) for k in trained)
    # started from ImageNet, trained, and its BatchNorm still the ImageNet statistics
    trunk = model.net.encoder.trunk
    assert not torch.equal(trunk._conv_stem.weight, imagenet_state["_conv_stem.weight"])
    assert torch.equal(trunk._blocks[5]._bn1.running_var, imagenet_state["_blocks.5._bn1.running_var"])
    assert torch.equal(trunk._bn1.weight, imagenet_state["_bn1.weight"])


def test_a_lite0_model_transfers_with_its_encoder_frozen():
    torch.manual_seed(0)
    base = KeypointEstimator(lite_config(robots={"ur5": (6, 0.85)}))
    model = transfer_model(base, {"iiwa": [f"i{j}" for j in range(7)]}, reach_m={"iiwa": 0.8})
    assert model.config.encoder == "lite0" and model.config.n_keypoints == 8
    base_encoder = base.net.encoder.state_dict()
    assert all(torch.equal(v, base_encoder[k]) for k, v in model.net.encoder.state_dict().items())
    trainable = freeze_for_transfer(model, "last")
    last = len(model.net.up) - 1
    assert last == 2
    assert all(not p.requires_grad for p in model.net.encoder.parameters())
    assert all(not p.requires_grad for i in range(last) for p in model.net.up[i].parameters())
    assert trainable and all(n.startswith((f"net.up.{last}.", "net.heatmap_head.", "net.depth_head.",
                                           "net.mask_head.", "net.global_head.")) for n in trainable)
    heads = [model.net.up[last], model.net.heatmap_head, model.net.depth_head, model.net.mask_head,
             model.net.global_head]
    assert all(p.requires_grad for m in heads for p in m.parameters())
    model.net.train()
    scalar_loss(model.net(images())).backward()
    assert all(p.grad is None for p in model.net.encoder.parameters())
    assert all(p.grad is not None for m in heads for p in m.parameters())
