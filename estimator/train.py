"""Training: a plain loop in the manner of torchvision's reference scripts, with checkpoints every epoch,
resume, data parallelism and transfer learning. ``train`` sets up (``build_model``, ``build_data``,
``make_optimizer``, ``load_resume_state``) and runs the epochs (``run_epoch``: ``train_one_epoch``, then
``validate_and_log``, which validates (``evaluate_epoch``) and saves (``save_checkpoint_state``)); the
loop's fixed parts travel in ``Loop``, what changes from epoch to epoch in ``RunState``.

- Data: validation holds out whole recordings (``val_split="recording"``, the default): round(0.2 x the
  recordings), seeded, so no validation figure comes from a recording the model trains on. ``"frame"`` is
  the paper's protocol, a random 80/20 split of frames: its validation frames come from the training
  recordings and are reported as such (not held-out). One recording falls back to the frame split, with a
  warning. The split, its recordings and the predict-the-training-mean baseline (metrics.Baseline,
  computed from the training samples only) are saved in the checkpoint's meta and config.json.
- Optimisation: Adam, learning rate from ``lr`` (1e-3) decaying along a cosine towards ``lr_final`` (1e-6)
  over all steps, mini-batches of ``batch_size`` images shuffled each epoch (seeded by seed and epoch).
- Determinism: the epoch's order, the augmentation (seeded per sample and epoch) and the initialisation
  depend only on ``seed``, so a resumed run reaches the same weights as an uninterrupted one (on the CPU).
- Data parallel: ``world_size`` processes (torch.distributed, gloo on the CPU, nccl on GPUs) each take an
  equal share of every global batch; DistributedDataParallel averages the gradients, which is the gradient
  of the single-process loss of the same global batch.
- Transfer (``transfer``): see transfer.py; with ``feature_cache`` the heads train on cached features.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch import nn

from armsight.labeler.dataset import atomic_file
from armsight.labeler.errors import InputError

from .augment import AugmentConfig, GeometricAugment, with_appearance
from .checkpoint import ARCHS, CHECKPOINT, load_checkpoint, model_from_checkpoint, save_checkpoint
from .data import (
    ArmDataset,
    Augment,
    LoadedData,
    Split,
    WarnOnce,
    baseline_from_items,
    collate,
    image_tensor,
    load_datasets,
    make_split,
    same_recording,
    warn_sizes,
)
from .encoders import ENCODERS
from .keypoint_losses import TERMS as KEYPOINT_TERMS
from .keypoint_losses import KeypointLossWeights, keypoint_loss
from .keypoint_model import KeypointEstimator, KeypointNetConfig, log_gamma_from_depth
from .losses import TERMS, LossWeights, multi_objective_loss
from .metrics import NOT_HELD_OUT, TRAINING_MEAN, Accumulator, Baseline, figures_of, loss_row
from .model import ModelConfig, MultiObjectiveNet, count_parameters
from .transfer import FeatureCache, HeadsOnly, freeze_for_transfer, new_joint_rows, transfer_model

APPEARANCES = ("render", "wide")
PLOT_EVERY_S = 30.0  # loss_curves.png is redrawn after an epoch at most this often, and after the last


@dataclass
class TrainConfig:
    """Options of ``armsight train`` (written into every checkpoint and RUN_DIR/config.json)."""

    datasets: list[str]
    out: str
    arch: str = "keypoint"            # keypoint heatmaps (keypoint_model.py) or the paper's "m18" (model.py)
    input_width: int | None = None    # None: the arch's default (keypoint 256 x 212, the paper's; m18 128 x 106)
    input_height: int | None = None
    width: int = 16                   # first-layer channels of the network
    stride: int = 4                   # keypoint arch: heatmap stride (px)
    epochs: int = 30
    batch_size: int = 16              # global batch (split across data-parallel processes)
    lr: float = 1e-3
    lr_final: float = 1e-6
    val_fraction: float = 0.2
    val_split: str = "recording"      # hold out whole recordings; "frame": the paper's random 80/20 of frames
    seed: int = 0
    augment: bool = True
    weights: LossWeights = field(default_factory=LossWeights)
    keypoint_weights: KeypointLossWeights = field(default_factory=KeypointLossWeights)
    crop_probability: float = 0.3     # keypoint arch: share of training images zoomed onto the robot (stage 2)
    device: str = "auto"
    workers: int = 0                  # DataLoader worker processes
    base_run: str | None = None       # --from: start from this run's weights
    transfer: bool = False            # freeze, resize heads, train the transfer layers only
    feature_cache: bool = True        # transfer: train on cached frozen features
    transfer_layers: str = "last"     # transfer: "last" (the paper's: the rest frozen) or "all" (fine-tune all)
    cache_mb: float = 1024.0          # feature cache memory budget; beyond it the cache goes to disk
    image_cache_mb: float = 512.0     # decoded, resized images kept in memory
    encoder: str = "small"            # keypoint arch: "small" (width ``width``) or a pretrained one ("lite0")
    encoder_pretrained: bool = True   # a pretrained encoder starts from its ImageNet weights (False: random)
    encoder_frozen_blocks: int = 0    # its stem and first N blocks stay as loaded
    appearance: str = "render"        # keypoint arch: "render" (the robot as rendered) or "wide" (appearance.py:
                                      # random robot materials, lights, vignetting, photo backgrounds)

    def to_json(self) -> dict:
        data = asdict(self)
        # defaults of options added later are left out, so configs and stage keys from before them stay as
        # they were
        for name, default in (("transfer_layers", "last"), ("encoder", "small"), ("encoder_pretrained", True),
                              ("encoder_frozen_blocks", 0), ("appearance", "render")):
            if data[name] == default:
                del data[name]
        return data

    @classmethod
    def from_json(cls, data: dict) -> "TrainConfig":
        data = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        data["weights"] = LossWeights(**data.get("weights", {}))
        data["keypoint_weights"] = KeypointLossWeights(**data.get("keypoint_weights", {}))
        data.setdefault("val_split", "frame")   # configs written before val_split existed split by frame
        data.setdefault("arch", "m18")          # configs written before the keypoint network are m18
        return cls(**data)

    def input_size(self) -> tuple[int, int]:
        """(width, height) px: as given, else the arch's default."""
        default = (256, 212) if self.arch == "keypoint" else (128, 106)
        return (self.input_width or default[0], self.input_height or default[1])

    def terms(self) -> tuple[str, ...]:
        return KEYPOINT_TERMS if self.arch == "keypoint" else TERMS

    def loss(self, outputs, targets: dict) -> dict[str, torch.Tensor]:
        """The arch's training loss: named terms and ``total``."""
        if self.arch == "keypoint":
            return keypoint_loss(outputs, targets, self.keypoint_weights)
        return multi_objective_loss(outputs, targets, self.weights)


@dataclass
class DistInfo:
    """This process's place in a data-parallel run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


@dataclass
class TrainResult:
    run_dir: Path
    epochs_done: int
    log: list[dict]
    model: MultiObjectiveNet
    notes: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)      # as saved in the checkpoint (split, recordings, baseline)


class TrainingInterrupted(Exception):
    """Ctrl-C during training: the state was saved to ``checkpoint`` first."""

    def __init__(self, checkpoint: Path, epoch: int, step: int):
        super().__init__(f"interrupted at epoch {epoch + 1} step {step}; saved {checkpoint}")
        self.checkpoint, self.epoch, self.step = checkpoint, epoch, step


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto``: CUDA when present (this process's GPU in a data-parallel run), else the CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise InputError(f"--device {name}: no CUDA device is available")
        return torch.device(f"cuda:{local_rank}" if name == "cuda" else name)
    if name != "cpu":
        raise InputError(f"--device must be auto, cpu or cuda[:N], got '{name}'")
    return torch.device("cpu")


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


def target_means(dataset: ArmDataset, indices: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean joint positions (per joint, valid only) and mean base position (camera frame, m)."""
    rows = [dataset.targets(i) for i in indices]
    joints = torch.stack([r["joints"] for r in rows])
    valid = torch.stack([r["joint_valid"] for r in rows])[..., None]
    joints_mean = (joints * valid).sum(0) / valid.sum(0).clamp(min=1.0)
    return joints_mean, torch.stack([r["base"] for r in rows]).mean(0)


def _to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def train_one_epoch(module: nn.Module, batches, optimizer, scheduler, loss, sums: dict,
                    on_step=None) -> None:
    """One pass over ``batches`` of (inputs tuple, targets); running loss sums (per image) go into ``sums``.
    ``loss(outputs, targets)`` gives the named terms and ``total`` (``TrainConfig.loss``).

    ``on_step(sums)`` is called after every step (progress display; raising KeyboardInterrupt there
    interrupts cleanly, as Ctrl-C does).
    """
    module.train()
    for inputs, targets in batches:
        outputs = module(*inputs)
        terms = loss(outputs, targets)
        optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        optimizer.step()
        scheduler.step()
        b = targets["type"].shape[0]
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach()) * b
        sums["images"] = sums.get("images", 0) + b
        sums["steps"] = sums.get("steps", 0) + 1
        if on_step is not None:
            on_step(sums)


@torch.no_grad()
def validate(model: MultiObjectiveNet, batches, robots: list[str], weights: LossWeights, contexts=None,
             baseline: Baseline | None = None, keep_predictions: bool = False) -> Accumulator:
    """Losses and errors of ``model`` over ``batches`` of (inputs, targets); the module calls the full model
    or, for cached features, the heads. ``contexts``, ``baseline`` and ``keep_predictions`` as in
    metrics.Accumulator."""
    model.eval()
    acc = Accumulator(robots, weights, keep_predictions=keep_predictions, contexts=contexts, baseline=baseline)
    for inputs, targets in batches:
        acc.add(model_outputs(model, inputs, targets), targets)
    return acc


def model_outputs(model: nn.Module, inputs: tuple, targets: dict):
    """The common outputs (mask logits, joints (B, J, 3) m, base (B, 3) m, type logits) of either arch,
    from images (``inputs`` = (image,)) or from a transfer feature cache (the heads' inputs); the keypoint
    arch back-projects with the batch's ``K_input`` and ``distortion`` and keeps the mask components its
    skeleton runs through (``KeypointEstimator.robot_mask_logits``: validation and evaluation score the mask
    the pipeline gives)."""
    if isinstance(model, KeypointEstimator):
        raw = model.raw(inputs[0]) if len(inputs) == 1 else model.heads(*inputs)
        _, joints, base, types = model.outputs_of(raw, targets["K_input"], targets.get("distortion"))
        return model.robot_mask_logits(raw), joints, base, types
    return model(*inputs) if len(inputs) == 1 else model.heads(*inputs)


class _Batches:
    """Iterates (inputs, targets) for lists of dataset indices, from images or from a feature cache."""

    def __init__(self, dataset: ArmDataset, device: torch.device, workers: int = 0, cache: FeatureCache | None = None):
        self.dataset, self.device, self.workers, self.cache = dataset, device, workers, cache

    def __call__(self, index_batches: list[list[int]]):
        if self.cache is not None:
            for idx in index_batches:
                yield self.cache.batch(idx)
            return
        if not index_batches:
            return
        loader = torch.utils.data.DataLoader(self.dataset, batch_sampler=index_batches, collate_fn=collate,
                                             num_workers=self.workers, persistent_workers=False)
        for batch in loader:
            batch = _to(batch, self.device)
            yield (batch.pop("image"),), batch


def _share(batch: list[int], dist: DistInfo) -> list[int]:
    n = len(batch) // dist.world_size
    return batch[dist.rank * n:(dist.rank + 1) * n]


def _write_log(run: Path, rows: list[dict]) -> None:
    if not rows:
        return
    buf = io.StringIO()
    names = list(dict.fromkeys(k for row in rows for k in row))   # rows of a resumed older run may lack some
    writer = csv.DictWriter(buf, fieldnames=names)
    writer.writeheader()
    writer.writerows(rows)
    with atomic_file(run / "log.csv") as tmp:
        tmp.write_text(buf.getvalue())


def _check_against_base(base_cfg: ModelConfig, data: LoadedData, base_path: str) -> None:
    """Without --transfer the base model must already know each robot with the same joints."""
    for robot, joints in data.robots.items():
        if robot not in base_cfg.joint_names:
            known = ", ".join(f"{r} ({base_cfg.dof(r)} joints)" for r in base_cfg.robots)
            raise InputError(f"dataset robot '{robot}' ({len(joints)} joints) is not one of the model's robots "
                             f"[{known}]; use --transfer to adapt the model", path=base_path)
        if len(base_cfg.joint_names[robot]) != len(joints):
            raise InputError(f"the model has {base_cfg.dof(robot)} joints for '{robot}', the dataset has "
                             f"{len(joints)}; use --transfer to adapt the model", path=base_path)


def prepare_run_dir(run: Path, resume: bool, overwrite: bool) -> bool:
    """Check RUN_DIR against --resume/--overwrite (nothing touched yet); True if it must be created."""
    if resume:
        if not (run / CHECKPOINT).is_file():
            raise InputError("--resume: no checkpoint.pt to resume from", path=run)
        return False
    if run.exists() and not overwrite and (not run.is_dir() or any(run.iterdir())):
        raise InputError("run folder already exists (use --resume to continue it or --overwrite to replace it)",
                         path=run)
    return True


def resume_config(run_dir: str | Path, **overrides) -> TrainConfig:
    """The config saved in RUN_DIR's checkpoint, with ``overrides`` (e.g. epochs, device) applied."""
    state = load_checkpoint(Path(run_dir) / CHECKPOINT)
    cfg = TrainConfig.from_json(state["config"])
    for k, v in overrides.items():
        if v is not None:
            setattr(cfg, k, v)
    cfg.out = str(run_dir)
    return cfg


@dataclass(frozen=True)
class Progress:
    """Sends ``train``'s progress events to ``callback`` (None: nowhere; only rank 0 gets one)."""

    callback: Callable[[dict], None] | None = None

    def __call__(self, **event) -> None:
        if self.callback is not None:
            self.callback(event)

    def cache(self, done: int, total: int) -> None:
        self(phase="cache", step=done, steps=total)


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


@dataclass
class RunState:
    """What the epoch loop carries along: where the run starts (``start_epoch``, ``start_step`` within it,
    from a resumed checkpoint), the current epoch's running loss sums, the log rows and the meta (all saved
    in the checkpoint), the last epoch whose end was checkpointed and when the loss curves were drawn."""

    start_epoch: int = 0
    start_step: int = 0
    sums: dict = field(default_factory=dict)
    log: list[dict] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    saved_epoch: int | None = None
    plot_t: float = -float("inf")


@dataclass
class Loop:
    """What the epoch loop works with, fixed once ``train`` has set it up."""

    config: TrainConfig
    run: Path
    dist: DistInfo
    device: torch.device
    model: nn.Module
    module: nn.Module              # what is trained: the network, its heads (feature cache), or DDP of either
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    baseline: Baseline
    train_set: ArmDataset
    split: Split
    batches: _Batches              # training batches (images or cached features)
    val_batches: _Batches          # validation batches, never augmented
    progress: Progress
    on_step: Callable[[int, int], None] | None = None


def check_options(config: TrainConfig) -> None:
    if config.arch not in ARCHS:
        raise InputError(f"--arch must be one of {', '.join(ARCHS)}, got '{config.arch}'")
    in_w, in_h = config.input_size()
    if in_w < 32 or in_h < 32:
        raise InputError(f"input size must be at least 32x32, got {in_w}x{in_h}")
    if config.epochs < 1 or config.batch_size < 1:
        raise InputError("--epochs and --batch-size must be positive")
    if config.encoder not in ENCODERS:
        raise InputError(f"--encoder must be one of {', '.join(ENCODERS)}, got '{config.encoder}'")
    if config.encoder != "small" and config.arch != "keypoint":
        raise InputError(f"--encoder {config.encoder} needs the keypoint arch")
    if config.appearance not in APPEARANCES:
        raise InputError(f"--appearance must be one of {', '.join(APPEARANCES)}, got '{config.appearance}'")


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
        raise InputError("--transfer needs --from BASE_RUN")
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
        warn_once("sizes", f"datasets have images of sizes {sorted(data.image_sizes)}; all are resized to "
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


def load_resume_state(state: dict | None, model: nn.Module, optimizer, scheduler) -> RunState:
    """On resume, the saved weights, optimizer and scheduler, and where the run stands; else a new RunState."""
    if state is None:
        return RunState()
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    t_max = scheduler.T_max
    scheduler.load_state_dict(state["scheduler"])
    if scheduler.T_max != t_max:
        stretch_cosine(optimizer, scheduler, t_max)
    return RunState(int(state["epoch"]), int(state["step"]), dict(state.get("partial") or {}),
                    list(state.get("log") or []))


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


def open_run_dir(run: Path, create: bool, dist: DistInfo) -> tuple[bool, Path | None]:
    """Rank 0 creates RUN_DIR when it must: (created now, the replaced old run set aside (--overwrite))."""
    if not (dist.is_main and create):
        return False, None
    replaced = None
    if run.exists():
        # --overwrite: the old run stays aside until the new one has its first checkpoint
        replaced = run.with_name(f".{run.name}.replaced-{os.getpid()}")
        os.replace(run, replaced)
    run.mkdir(parents=True)
    return True, replaced


def discard_failed_run(run: Path, created_now: bool, replaced: Path | None) -> Path | None:
    """A run created now that failed before its first checkpoint is removed and the replaced one put back;
    returns the replaced run still set aside."""
    if created_now and not (run / CHECKPOINT).exists():
        shutil.rmtree(run, ignore_errors=True)
        if replaced is not None:
            os.replace(replaced, run)
            return None
    return replaced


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


def save_checkpoint_state(loop: Loop, rs: RunState, epoch: int, step: int, partial: dict,
                          finished: bool = False) -> Path:
    """RUN_DIR/checkpoint.pt (rank 0 writes it): a resume starts at ``epoch``, ``step`` with the loss sums
    ``partial``."""
    path = loop.run / CHECKPOINT
    if loop.dist.is_main:
        save_checkpoint(path, {"model": loop.model.state_dict(), "model_config": loop.model.config.to_json(),
                               "optimizer": loop.optimizer.state_dict(), "scheduler": loop.scheduler.state_dict(),
                               "epoch": epoch, "step": step, "partial": partial, "log": rs.log,
                               "config": loop.config.to_json(), "meta": rs.meta, "finished": finished})
    return path


def evaluate_epoch(loop: Loop, rs: RunState) -> dict:
    """The validation columns of the epoch's log row; the first time, the baseline's figures go into the
    meta (and config.json)."""
    val_idx, bs = loop.split.val, loop.config.batch_size
    if not val_idx:
        return {}
    first = "val_baseline" not in rs.meta   # the baseline's figures are the same every epoch: once
    acc = validate(loop.model, loop.val_batches([val_idx[i:i + bs] for i in range(0, len(val_idx), bs)]),
                   loop.model.config.robots, loop.config.weights, baseline=loop.baseline if first else None)
    summary = acc.summary()
    row = {**loss_row("val", summary["losses"]),
           "val_joint_error_median_cm": summary["joint_error_median_cm"],
           "val_base_error_median_cm": summary["base_error_median_cm"],
           "val_mask_iou": summary["mask_iou"],
           "val_mask_accuracy": summary["mask_pixel_accuracy"],
           "val_type_accuracy": summary["type_accuracy"]}
    if first:
        rs.meta["val_baseline"] = {"source": TRAINING_MEAN, "protocol": rs.meta["val_protocol"],
                                   **figures_of(acc.baseline_summary())}
        write_config_json(loop.run, loop.config, loop.model.config, rs.meta, loop.baseline)
    return row


READOUT_WINDOWS = (0, 2)   # keypoint_window_cells tried at the end of training: the whole heatmap, 5x5 cells


def choose_keypoint_readout(loop: Loop) -> dict:
    """The keypoint arch's 2D readout (``keypoint_window_cells``) with the lower validation joint median, set in
    the model's config (so the checkpoint keeps it); returns {"chosen", "val_joint_error_median_cm": {w: cm}}.
    The windowed readout helps a model whose heatmaps are unsure but unimodal and hurts one whose heatmaps
    split between parts of the arm (measured: the UR base model gains, the Panda transfer loses)."""
    val_idx, bs = loop.split.val, loop.config.batch_size
    batches = [val_idx[i:i + bs] for i in range(0, len(val_idx), bs)]
    cfg = loop.model.config
    figures = {}
    for window in READOUT_WINDOWS:
        cfg.keypoint_window_cells = window
        acc = validate(loop.model, loop.val_batches(batches), cfg.robots, loop.config.weights)
        figures[window] = float(acc.summary()["joint_error_median_cm"])
    cfg.keypoint_window_cells = min(figures, key=lambda w: (figures[w], w))
    return {"chosen": cfg.keypoint_window_cells, "val_joint_error_median_cm": {str(w): v for w, v in figures.items()}}


def validate_and_log(loop: Loop, rs: RunState, epoch: int, train_seconds: float, t_epoch: float,
                     c_epoch: float | None = None) -> None:
    """The epoch's end: its log row (training losses over all processes); on rank 0 validation, the
    checkpoint (epoch + 1 is where a resume starts), log.csv and now and then the loss curves. ``c_epoch``: the
    process CPU clock at the epoch's start, for the log's running ``cpu_hours``."""
    config, dist = loop.config, loop.dist
    row = {"epoch": epoch + 1, "lr": loop.optimizer.param_groups[0]["lr"]}
    row.update(_reduce_losses(rs.sums, dist, loop.device, config.terms()))
    row["images_per_s"] = rs.sums.get("images", 0) * dist.world_size / max(train_seconds, 1e-9)
    if not dist.is_main:
        return
    loop.progress(phase="validate", epoch=epoch, epochs=config.epochs, step=0, steps=1)
    if epoch + 1 == config.epochs and getattr(loop.model, "arch", "m18") == "keypoint" and loop.split.val:
        # before the last row's validation, so the log's final figures are those of the readout kept
        rs.meta["keypoint_readout"] = choose_keypoint_readout(loop)
        write_config_json(loop.run, loop.config, loop.model.config, rs.meta, loop.baseline)
    row.update(evaluate_epoch(loop, rs))
    loop.progress(phase="validate", epoch=epoch, epochs=config.epochs, step=1, steps=1)
    row["seconds"] = time.perf_counter() - t_epoch
    if c_epoch is not None:
        # CPU time of this process (its threads; not DataLoader workers), summed over the run, resumes included
        before = rs.log[-1].get("cpu_hours", 0.0) if rs.log else 0.0
        row["cpu_hours"] = float(before) + (time.process_time() - c_epoch) / 3600.0
    rs.log.append(row)
    save_checkpoint_state(loop, rs, epoch + 1, 0, {}, finished=epoch + 1 == config.epochs)
    rs.saved_epoch = epoch
    _write_log(loop.run, rs.log)
    if epoch + 1 == config.epochs or time.perf_counter() - rs.plot_t >= PLOT_EVERY_S:
        from .evaluation_report import plot_loss_curves
        plot_loss_curves(rs.log, loop.run / "loss_curves.png")
        rs.plot_t = time.perf_counter()


def report_step(progress: Progress, on_step, epoch: int, epochs: int, steps: int, terms: tuple[str, ...],
                sums: dict) -> None:
    """After every step: the progress event and the ``on_step(epoch, step)`` hook."""
    done = sums["steps"]  # steps of this epoch, including those before a resume
    progress(phase="train", epoch=epoch, epochs=epochs, step=done, steps=steps,
             losses={k: sums[k] / sums["images"] for k in ("total", *terms)})
    if on_step is not None:
        on_step(epoch, done)


def run_epoch(loop: Loop, rs: RunState, epoch: int) -> None:
    """One epoch (the rest of it, resumed mid-epoch): train, validate, log, checkpoint. Ctrl-C saves where
    the run is first (mid-epoch: the steps done and their loss sums) and raises TrainingInterrupted."""
    config, dist = loop.config, loop.dist
    loop.train_set.set_epoch(epoch)
    index_batches = epoch_batches(loop.split.train, config.batch_size, config.seed, epoch, dist.world_size)
    step0 = rs.start_step if epoch == rs.start_epoch else 0
    if step0 == 0:
        rs.sums = {}
    t_epoch = time.perf_counter() - rs.sums.get("seconds", 0.0)
    c_epoch = time.process_time() - rs.sums.get("cpu_seconds", 0.0)
    my_batches = [_share(b, dist) for b in index_batches[step0:]]
    after_step = partial(report_step, loop.progress, loop.on_step, epoch, config.epochs, len(index_batches),
                         config.terms())
    try:
        train_one_epoch(loop.module, loop.batches(my_batches), loop.optimizer, loop.scheduler, config.loss,
                        rs.sums, after_step)
        validate_and_log(loop, rs, epoch, time.perf_counter() - t_epoch, t_epoch, c_epoch)
    except KeyboardInterrupt:
        if rs.saved_epoch == epoch:
            raise TrainingInterrupted(loop.run / CHECKPOINT, epoch + 1, 0) from None
        done = rs.sums.get("steps", 0)
        rs.sums["seconds"] = time.perf_counter() - t_epoch
        rs.sums["cpu_seconds"] = time.process_time() - c_epoch
        path = save_checkpoint_state(loop, rs, epoch, done, rs.sums)
        raise TrainingInterrupted(path, epoch, done) from None
    rs.sums = {}


def train(config: TrainConfig, *, resume: bool = False, overwrite: bool = False, dist: DistInfo | None = None,
          progress=None, on_step=None, warn=None) -> TrainResult:
    """Train (or transfer, or resume) into ``config.out``; see the module docstring.

    ``progress(event: dict)`` gets ``{"phase", "epoch", "epochs", "step", "steps", "losses"}`` after every
    step and at phase changes; ``on_step(epoch, step)`` is a hook called after every step (tests use it to
    interrupt); ``warn(message)`` gets one-line warnings.
    """
    dist = dist or DistInfo()
    warn_once = WarnOnce(warn)
    run = Path(config.out)
    create = prepare_run_dir(run, resume, overwrite)
    if dist.world_size > 1:
        torch.distributed.barrier()  # every process has checked RUN_DIR before rank 0 creates it
    state = load_checkpoint(run / CHECKPOINT) if resume else None
    check_options(config)
    data = load_datasets(config.datasets)
    device = resolve_device(config.device, dist.local_rank)

    built = build_model(config, data, state, run)
    model = built.model
    notes = size_notes(config, data, built, warn_once)
    td = build_data(config, data, model.config, state, warn_once)
    notes += td.notes
    if state is None:
        init_outputs(config, built, td.plain_set, td.split.train)
    model.to(device)
    optimizer, scheduler = make_optimizer(config, model, td.split.train, dist.world_size)
    rs = load_resume_state(state, model, optimizer, scheduler)
    baseline = run_baseline(state, data, td.split, model.config)
    rs.meta = run_meta(config, data, td.split, model, baseline, state, warn_once)
    module = training_module(config, model, td.use_cache, dist, device)

    created_now, replaced = open_run_dir(run, create, dist)
    if dist.is_main:
        write_config_json(run, config, model.config, rs.meta, baseline)
    emit = Progress(progress if dist.is_main else None)
    cache = None
    try:
        if td.use_cache:
            cache, rs.meta["feature_cache"], note = build_feature_cache(
                model, td.plain_set, device, config, run / f".feature_cache-{dist.rank}", emit)
            notes.append(note)
        if rs.start_epoch >= config.epochs:
            notes.append(f"the run had already finished {rs.start_epoch} epochs; pass a larger --epochs to go on")
        loop = Loop(config, run, dist, device, model, module, optimizer, scheduler, baseline, td.train_set,
                    td.split, _Batches(td.train_set, device, config.workers, cache),
                    _Batches(td.plain_set, device, config.workers, cache), emit, on_step)
        for epoch in range(rs.start_epoch, config.epochs):
            run_epoch(loop, rs, epoch)
            if dist.world_size > 1:
                torch.distributed.barrier()
    except BaseException:
        replaced = discard_failed_run(run, created_now, replaced)
        raise
    finally:
        if cache is not None:
            cache.close()
        if replaced is not None:
            shutil.rmtree(replaced, ignore_errors=True)
    return TrainResult(run, config.epochs, rs.log, model, notes, rs.meta)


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


def write_config_json(run: Path, config: TrainConfig, mcfg: ModelConfig, meta: dict, baseline: Baseline) -> None:
    """RUN_DIR/config.json: the options, the model config and the meta (the baseline without its masks)."""
    meta_json = {**meta, "baseline": baseline.describe()}
    with atomic_file(run / "config.json") as tmp:
        tmp.write_text(json.dumps({"train": config.to_json(), "model": mcfg.to_json(), "meta": meta_json}, indent=2))


def _reduce_losses(sums: dict, dist: DistInfo, device: torch.device, terms: tuple[str, ...] = TERMS) -> dict:
    """Per-image mean training losses over all processes."""
    keys = ("total", *terms)
    values = torch.tensor([sums.get(k, 0.0) for k in keys] + [float(sums.get("images", 0))], dtype=torch.float64)
    if dist.world_size > 1:
        values = values.to(device)
        torch.distributed.all_reduce(values)
        values = values.cpu()
    n = max(float(values[-1]), 1.0)
    return {f"train_{k}": float(v) / n for k, v in zip(keys, values[:-1])}


def keypoint_augment(crop_probability: float = 0.3, wide_appearance: bool = False) -> AugmentConfig:
    """The keypoint arch's training augmentation (augment.py): zoom, shift, turn, crops onto the robot (what
    the second stage sees), new backgrounds, occluders, photometric jitter; with ``wide_appearance`` also random
    robot materials, lights, vignetting, photo backgrounds and wider jitter (appearance.py)."""
    return with_appearance(AugmentConfig(geometric=GeometricAugment(crop_probability=crop_probability,
                                                                    crop_fill_range=(0.5, 0.9))), wide_appearance)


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
