"""Setting a training run up: the network (new, from a base run, transferred or resumed), the split and its
datasets, the output initialisation, the optimiser and its schedule, the baseline and the run's meta."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from armsight.labeler.errors import InputError

from ..data.baseline import NOT_HELD_OUT, TRAINING_MEAN, Baseline
from ..data.datasets import (
    ArmDataset,
    Augment,
    LoadedData,
    Split,
    baseline_from_items,
    image_tensor,
    make_split,
    same_recording,
    sizes_text,
    warn_sizes,
)
from ..networks.checkpoint import CHECKPOINT, load_checkpoint, model_from_checkpoint
from ..networks.keypoint_model import KeypointEstimator, KeypointNetConfig, log_gamma_from_depth
from ..networks.m18 import ModelConfig, MultiObjectiveNet, count_parameters
from .config import DistInfo, TrainConfig, keypoint_augment
from .transfer import FeatureCache, HeadsOnly, freeze_for_transfer, new_joint_rows, transfer_model


def target_means(dataset: ArmDataset, indices: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean joint positions (per joint, valid only) and mean base position (camera frame, m)."""
    rows = [dataset.targets(i) for i in indices]
    joints = torch.stack([r["joints"] for r in rows])
    valid = torch.stack([r["joint_valid"] for r in rows])[..., None]
    joints_mean = (joints * valid).sum(0) / valid.sum(0).clamp(min=1.0)
    return joints_mean, torch.stack([r["base"] for r in rows]).mean(0)


def _check_against_base(base_cfg: ModelConfig, data: LoadedData, base_path: str) -> None:
    """Without --transfer the base model must already know each robot with the same joints."""
    for robot, joints in data.robots.items():
        if robot not in base_cfg.joint_names:
            known = ", ".join(f"{r} ({base_cfg.dof(r)} joints)" for r in base_cfg.robots)
            raise InputError(f"dataset robot '{robot}' ({len(joints)} joints) is not one of the model's robots "
                             f"[{known}]; use $transfer to adapt the model", path=base_path)
        if len(base_cfg.joint_names[robot]) != len(joints):
            raise InputError(f"the model has {base_cfg.dof(robot)} joints for '{robot}', the dataset has "
                             f"{len(joints)}; use $transfer to adapt the model", path=base_path)


@dataclass
class BuiltModel:
    """The network ``build_model`` made, and the base run it came from (--from; not on resume)."""

    model: nn.Module
    base_state: dict | None = None
    base_config: ModelConfig | None = None


@dataclass
class TrainData:
    """The split and its datasets: ``train_set`` augments (when asked), ``plain_set`` never does (validation,
    the feature cache, the output initialisation)."""

    split: Split
    train_set: ArmDataset
    plain_set: ArmDataset
    use_cache: bool                 # transfer with the feature cache
    notes: list[str] = field(default_factory=list)


def new_model(config: TrainConfig, data: LoadedData) -> nn.Module:
    """A new network of ``config.arch`` for the data's robots, initialised from ``config.seed``."""
    torch.manual_seed(config.seed)
    in_w, in_h = config.input_size()
    robots = dict(data.robots)
    if config.arch == "keypoint":
        model = KeypointEstimator(KeypointNetConfig(
            robots=sorted(robots), joint_names=robots, reach_m=robot_sizes_m(data),
            input_width=in_w, input_height=in_h, stride=config.stride, width=config.width, encoder=config.encoder,
            encoder_pretrained=config.encoder_pretrained,
            encoder_bn="frozen" if config.encoder_pretrained else "batch",
            encoder_frozen_blocks=config.encoder_frozen_blocks))
        model.net.load_pretrained_encoder()
        return model
    return MultiObjectiveNet(ModelConfig(robots=sorted(robots), joint_names=robots,
                                         input_width=in_w, input_height=in_h, width=config.width))


def build_model(config: TrainConfig, data: LoadedData, state: dict | None, run: Path) -> BuiltModel:
    """The network: as saved (resume: its robots, joints and input size), the base run's (--from),
    transferred from it (--from --transfer) or new. ``config.arch`` becomes the network's."""
    base_state = load_checkpoint(config.base_run) if config.base_run and state is None else None
    base_model = None
    if base_state is not None:
        base_model = model_from_checkpoint(base_state, config.base_run)
        config.arch = base_model.arch          # --from: the base run's architecture
        if not config.transfer:
            _check_against_base(base_model.config, data, config.base_run)
    elif config.transfer and state is None:
        raise InputError("$transfer needs a base run ($base_run)")
    if state is not None:
        model = model_from_checkpoint(state, run / CHECKPOINT)
        _check_against_base(model.config, data, str(run))
        if config.transfer:
            freeze_for_transfer(model, config.transfer_layers)
        config.arch = model.arch
    elif base_model is not None and config.transfer:
        model = transfer_model(base_model, dict(data.robots), seed=config.seed, reach_m=robot_sizes_m(data))
        freeze_for_transfer(model, config.transfer_layers)
    elif base_model is not None:
        model = base_model
    else:
        model = new_model(config, data)
    return BuiltModel(model, base_state, base_model.config if base_model is not None else None)


def size_notes(config: TrainConfig, data: LoadedData, built: BuiltModel, warn_once) -> list[str]:
    """Warnings about the image sizes (against the base run's, and mixed sizes); the note that the input size
    is the base model's."""
    mcfg, notes = built.model.config, []
    size = (mcfg.input_width, mcfg.input_height)
    if built.base_state is not None:
        warn_sizes(built.base_state["meta"], data.image_sizes, warn_once)
        if (config.input_width or size[0], config.input_height or size[1]) != size:
            notes.append(f"input size is the base model's {size[0]}x{size[1]}")
    if len(data.image_sizes) > 1:
        warn_once("sizes", f"datasets have images of {sizes_text(data.image_sizes)}; all are resized to "
                           f"{size[0]}x{size[1]}")
    return notes


def build_data(config: TrainConfig, data: LoadedData, mcfg: ModelConfig, state: dict | None,
               warn_once) -> TrainData:
    """The seeded split (the saved one on resume; by recording unless asked for the paper's frame split) and
    the datasets at the network's input size."""
    split = saved_split(data, state["meta"], warn_once) if state is not None else None
    if split is None:
        split = make_split(data, config.val_split, config.val_fraction, config.seed)
    if split.warning:
        warn_once("split", split.warning)
    keypoint = config.arch == "keypoint"
    augment = ((keypoint_augment(config.crop_probability, config.appearance == "wide") if keypoint else Augment())
               if config.augment else None)
    use_cache, notes = config.transfer and config.feature_cache and config.transfer_layers == "last", []
    if use_cache and augment is not None:
        notes.append("augmentation is off with the feature cache (frozen features are computed once)")
        augment = None
    size, reach = (mcfg.input_width, mcfg.input_height), mcfg.reach_m if keypoint else None
    train_set = ArmDataset(data.items, mcfg.robots, mcfg.n_joints, size, augment, config.seed, config.image_cache_mb,
                           reach)
    plain_set = ArmDataset(data.items, mcfg.robots, mcfg.n_joints, size, None, config.seed, config.image_cache_mb,
                           reach)
    return TrainData(split, train_set, plain_set, use_cache, notes)


def init_outputs(config: TrainConfig, built: BuiltModel, dataset: ArmDataset, train_idx: list[int]) -> None:
    """A new (or transferred) network's outputs start at the training data's means: the keypoint arch's root
    depth term, m18's output biases (transfer: the new joints' rows)."""
    model = built.model
    if config.arch == "keypoint":
        if built.base_state is None or config.transfer:
            model.net.init_log_gamma(mean_log_gamma(dataset, train_idx))
        if config.transfer and built.base_config is not None:
            init_new_types(model, built.base_config.robots, dataset, train_idx)
        return
    joints_mean, base_mean = target_means(dataset, train_idx)
    if built.base_state is None:
        model.init_output_bias(joints_mean, base_mean)
    elif config.transfer:
        rows = new_joint_rows(built.base_config, model)
        with torch.no_grad():
            model.joints_fc[2].bias.view(-1, 3)[rows] = joints_mean[rows]


def make_optimizer(config: TrainConfig, model: nn.Module, train_idx: list[int], world_size: int):
    """Adam over the trainable parameters, its learning rate on a cosine from ``lr`` to ``lr_final`` over
    all steps: (optimizer, scheduler)."""
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.lr)
    steps_per_epoch = len(epoch_batches(train_idx, config.batch_size, config.seed, 0, world_size))
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=config.epochs * steps_per_epoch,
                                                           eta_min=config.lr_final)
    return optimizer, scheduler


def stretch_cosine(optimizer, scheduler, t_max: int) -> None:
    """Put a resumed cosine schedule on a new length ``t_max`` (steps): the learning rate becomes the one a run
    planned for ``t_max`` steps has at this step. (The scheduler's own update is relative to the current rate,
    so a finished run, at ``eta_min``, would otherwise stay there whatever the new --epochs.)"""
    scheduler.T_max = t_max
    step = min(scheduler.last_epoch, t_max)
    for group, base_lr in zip(optimizer.param_groups, scheduler.base_lrs):
        group["lr"] = scheduler.eta_min + (base_lr - scheduler.eta_min) * (1 + math.cos(math.pi * step / t_max)) / 2
    scheduler._last_lr = [group["lr"] for group in optimizer.param_groups]


def run_baseline(state: dict | None, data: LoadedData, split: Split, mcfg: ModelConfig) -> Baseline:
    """The predict-the-training-mean baseline: as saved, else from the training samples."""
    if state is not None and state["meta"].get("baseline"):
        return Baseline.from_state(state["meta"]["baseline"])
    return baseline_from_items([data.items[i] for i in split.train], mcfg.robots, mcfg.n_joints,
                               (mcfg.input_width, mcfg.input_height), TRAINING_MEAN)


def run_meta(config: TrainConfig, data: LoadedData, split: Split, model: nn.Module, baseline: Baseline,
             state: dict | None, warn_once) -> dict:
    """The checkpoint's meta: the network's robots and sizes, the data, the split, the baseline."""
    mcfg, previous = model.config, state["meta"] if state is not None else None
    meta = {"robots": mcfg.robots, "joint_names": mcfg.joint_names, "n_joints": mcfg.n_joints,
            "input_size": [mcfg.input_width, mcfg.input_height],
            "source_sizes": sorted(map(list, data.image_sizes)),
            "camera": data.items[0].camera(), "datasets": [str(p) for p in data.paths],
            **split_meta(data, split, previous, warn_once),
            "arch": model.arch, "transfer": config.transfer, "base_run": config.base_run,
            "trainable_parameters": count_parameters(model, trainable_only=True),
            "parameters": count_parameters(model), "baseline": baseline.to_state()}
    if previous is not None and "val_baseline" in previous:
        meta["val_baseline"] = previous["val_baseline"]
    return meta


def training_module(config: TrainConfig, model: nn.Module, use_cache: bool, dist: DistInfo,
                    device: torch.device) -> nn.Module:
    """What the optimizer's steps run: the heads on cached features, else the network; wrapped in
    DistributedDataParallel in a data-parallel run."""
    module = HeadsOnly(model) if use_cache else (model.net if config.arch == "keypoint" else model)
    if dist.world_size > 1:
        module = nn.parallel.DistributedDataParallel(module,
                                                     device_ids=[device.index] if device.type == "cuda" else None)
    return module


def build_feature_cache(model: nn.Module, dataset: ArmDataset, device: torch.device, config: TrainConfig,
                        folder: Path, progress: Progress) -> tuple[FeatureCache, dict, str]:
    """Transfer: the frozen features of every image, once: (cache, its meta entry, a note)."""
    t0 = time.perf_counter()
    n = len(dataset.items)
    progress(phase="cache", step=0, steps=n)
    cache = FeatureCache(model, dataset, device, config.cache_mb, folder, progress=progress.cache)
    info = {"images": n, "mb": cache.nbytes / 2**20, "on_disk": cache.on_disk, "build_s": time.perf_counter() - t0}
    note = (f"feature cache: {n} images, {cache.nbytes / 2**20:.0f} MB "
            f"{'on disk' if cache.on_disk else 'in memory'}, built in {info['build_s']:.1f} s")
    return cache, info, note


def saved_split(data: LoadedData, meta: dict, warn_once=None) -> Split | None:
    """On resume, the split the checkpoint saved (its sample ids), so the same samples stay training and
    validation samples whatever the datasets' order; None (with a warning) when the data no longer holds
    them all."""
    train_ids, val_ids = meta.get("train_ids"), meta.get("val_ids")
    if train_ids is None or val_ids is None:
        return None
    index = {it.sample.id: i for i, it in enumerate(data.items)}
    missing = [i for i in list(train_ids) + list(val_ids) if i not in index]
    if missing:
        if warn_once is not None:
            warn_once("resume-ids", f"{len(missing)} samples of the saved split (e.g. {missing[0]}) are not in the "
                                    "datasets: the split is drawn again")
        return None
    new = sorted(set(index) - set(train_ids) - set(val_ids))
    train = [index[i] for i in train_ids] + [index[i] for i in new]   # samples added since: training
    if new and warn_once is not None:
        warn_once("resume-new", f"{len(new)} samples not in the saved split join the training samples")
    val_split = meta.get("val_split", "frame")
    return Split(sorted(train), sorted(index[i] for i in val_ids), val_split, meta.get("val_split_requested",
                                                                                        val_split))


def split_meta(data: LoadedData, split: Split, previous: dict | None, warn_once=None) -> dict:
    """The split as saved in the checkpoint: ids, how it was drawn, and its recordings (names, and records
    with the sessions' sources for telling whether a later evaluation is held-out).

    On resume, recordings the saved run trained on stay training recordings (the weights have seen them),
    and a validation recording among them is warned about.
    """
    train_refs, val_refs = data.recording_refs(split.train), data.recording_refs(split.val)
    protocol = split.protocol
    if previous is not None:
        old = previous.get("train_recordings") or []
        train_refs += [r for r in old if not any(same_recording(r, t) for t in train_refs)]
        seen = [v["name"] for v in val_refs if any(same_recording(v, t) for t in old)]
        if seen and split.val_split == "recording":
            protocol = NOT_HELD_OUT
            if warn_once is not None:
                warn_once("resume-split", f"validation recordings {', '.join(seen)} were training recordings of "
                                          "the resumed run: its validation figures are not held-out")
    return {"train_ids": [data.items[i].sample.id for i in split.train],
            "val_ids": [data.items[i].sample.id for i in split.val],
            "val_split": split.val_split, "val_split_requested": split.requested, "val_protocol": protocol,
            "train_sessions": sorted({r["name"] for r in train_refs}),
            "val_sessions": [r["name"] for r in val_refs],
            "train_recordings": train_refs, "val_recordings": val_refs}


def robot_sizes_m(data: LoadedData) -> dict[str, float]:
    """Each robot's size constant of the keypoint arch (m): a registry robot's reach (labeler.kinematics),
    else the largest base-to-joint distance in the data."""
    from armsight.labeler.kinematics import RobotModel, robot_reach_m
    from armsight.labeler.robots import registry_names, robot_spec

    out = {}
    for robot in data.robots:
        if robot in registry_names():
            out[robot] = robot_reach_m(RobotModel(robot_spec(robot)))
        else:
            out[robot] = max(float(np.max(np.linalg.norm(np.asarray(it.sample.joints_camera_m)
                                                         - np.asarray(it.sample.base_camera_m), axis=1)))
                             for it in data.items if it.sample.robot == robot)
    return out


NEW_TYPE_MARGIN = 2.0   # logits: a new robot's class starts ~e^2 times as likely as the likeliest base robot


@torch.no_grad()
def init_new_types(model: KeypointEstimator, base_robots: list[str], dataset: ArmDataset, indices: list[int],
                   margin: float = NEW_TYPE_MARGIN, max_images: int = 64) -> dict[str, float]:
    """Start each robot the transfer adds with a type bias that makes it lead the base robots by ``margin``
    (median over up to ``max_images`` of its training images); returns the shift per robot.

    The base robots' rows are confident on any arm (the robot pool reads an arm well), and the predicted
    type's reach scales every depth: left to Adam's ~lr-per-step bias updates, a short transfer kept
    predicting a UR on iiwa images (12 % type, depths scaled by the UR's reach). The data decides the start,
    as ``init_log_gamma`` does for the root depth."""
    cfg = model.config
    base = [cfg.robots.index(r) for r in base_robots if r in cfg.robots]
    device = next(model.parameters()).device
    shifts = {}
    was_training = model.training
    model.eval()
    for robot in (r for r in cfg.robots if r not in base_robots):
        rows = [i for i in indices if dataset.items[i].sample.robot == robot]
        rows = rows[:: max(1, len(rows) // max_images)][:max_images]
        if not base or not rows:
            continue
        images = torch.stack([image_tensor(dataset.load(i)[0], dataset.size) for i in rows]).to(device)
        logits = model.raw(images).type_logits
        k = cfg.robots.index(robot)
        shifts[robot] = float((logits[:, base].max(1).values - logits[:, k]).median()) + margin
        model.net.global_head[-1].bias[k] += shifts[robot]
    model.train(was_training)
    return shifts


def mean_log_gamma(dataset: ArmDataset, indices: list[int]) -> float:
    """Mean root-depth term (keypoint_model.log_gamma_from_depth) of the samples at the input size."""
    values = []
    for i in indices:
        cam = dataset.input_camera(i)
        s = dataset.items[i].sample
        z = torch.tensor(float(s.base_camera_m[2]))
        values.append(float(log_gamma_from_depth(z, torch.tensor(cam.fx), torch.tensor(cam.fy),
                                                 dataset.reach_m[s.robot])))
    return float(np.mean(values)) if values else 0.0


def epoch_batches(indices: list[int], batch_size: int, seed: int, epoch: int, world_size: int = 1) -> list[list[int]]:
    """The epoch's global batches: a seeded shuffle cut into full batches (a last partial one is dropped).

    With fewer images than a batch, one batch of them all. Batches are multiples of ``world_size``.
    """
    perm = np.random.default_rng([seed, 7, epoch]).permutation(np.asarray(indices)).tolist()
    b = min(batch_size, len(perm))
    b -= b % world_size
    if b <= 0:
        raise InputError(f"{len(perm)} training images cannot be shared by {world_size} processes")
    return [perm[i:i + b] for i in range(0, len(perm) - b + 1, b)]


@dataclass(frozen=True)
class Progress:
    """Sends ``train``'s progress events to ``callback`` (None: nowhere; only rank 0 gets one)."""

    callback: Callable[[dict], None] | None = None

    def __call__(self, **event) -> None:
        if self.callback is not None:
            self.callback(event)

    def cache(self, done: int, total: int) -> None:
        self(phase="cache", step=done, steps=total)
