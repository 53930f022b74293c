"""Training: a plain loop (``train_one_epoch``, ``validate``, ``train``) in the manner of torchvision's
reference scripts, with checkpoints every epoch, resume, data parallelism and transfer learning.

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
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from armsight.labeler.dataset import atomic_file
from armsight.labeler.errors import InputError

from .augment import AugmentConfig, GeometricAugment
from .checkpoint import ARCHS, CHECKPOINT, load_checkpoint, model_from_checkpoint, save_checkpoint
from .data import (ArmDataset, Augment, LoadedData, Split, WarnOnce, baseline_from_items, collate, load_datasets,
                   make_split, same_recording, warn_sizes)
from .keypoint_losses import TERMS as KEYPOINT_TERMS
from .keypoint_losses import KeypointLossWeights, keypoint_loss
from .keypoint_model import KeypointEstimator, KeypointNetConfig, log_gamma_from_depth
from .losses import TERMS, LossWeights, multi_objective_loss
from .metrics import NOT_HELD_OUT, TRAINING_MEAN, Accumulator, Baseline, figures_of, loss_row
from .model import ModelConfig, MultiObjectiveNet, count_parameters
from .transfer import FeatureCache, HeadsOnly, freeze_for_transfer, new_joint_rows, transfer_model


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
    cache_mb: float = 1024.0          # feature cache memory budget; beyond it the cache goes to disk
    image_cache_mb: float = 512.0     # decoded, resized images kept in memory

    def to_json(self) -> dict:
        return asdict(self)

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
    arch back-projects with the batch's ``K_input`` and ``distortion``."""
    if isinstance(model, KeypointEstimator):
        raw = model.raw(inputs[0]) if len(inputs) == 1 else model.heads(*inputs)
        return model.outputs_of(raw, targets["K_input"], targets.get("distortion"))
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
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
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


def train(config: TrainConfig, *, resume: bool = False, overwrite: bool = False, dist: DistInfo | None = None,
          progress=None, on_step=None, warn=None) -> TrainResult:
    """Train (or transfer, or resume) into ``config.out``; see the module docstring.

    ``progress(event: dict)`` gets ``{"phase", "epoch", "epochs", "step", "steps", "losses"}`` after every
    step and at phase changes; ``on_step(epoch, step)`` is a hook called after every step (tests use it to
    interrupt); ``warn(message)`` gets one-line warnings.
    """
    dist = dist or DistInfo()
    warn_once = WarnOnce(warn)
    notes: list[str] = []
    run = Path(config.out)
    create = prepare_run_dir(run, resume, overwrite)
    if dist.world_size > 1:
        torch.distributed.barrier()  # every process has checked RUN_DIR before rank 0 creates it
    state = load_checkpoint(run / CHECKPOINT) if resume else None
    if config.arch not in ARCHS:
        raise InputError(f"--arch must be one of {', '.join(ARCHS)}, got '{config.arch}'")
    in_w, in_h = config.input_size()
    if in_w < 32 or in_h < 32:
        raise InputError(f"input size must be at least 32x32, got {in_w}x{in_h}")
    if config.epochs < 1 or config.batch_size < 1:
        raise InputError("--epochs and --batch-size must be positive")
    data = load_datasets(config.datasets)
    device = resolve_device(config.device, dist.local_rank)

    # ---- the model: new, from a base run, or transferred from one
    base_state = load_checkpoint(config.base_run) if config.base_run and state is None else None
    if base_state is not None:
        base_model = model_from_checkpoint(base_state, config.base_run)
        config.arch = base_model.arch          # --from: the base run's architecture
        if not config.transfer:
            _check_against_base(base_model.config, data, config.base_run)
    elif config.transfer and state is None:
        raise InputError("--transfer needs --from BASE_RUN")
    robots_new = {r: j for r, j in data.robots.items()}
    if state is not None:
        # resuming: the network as saved (its robots, joints and input size)
        model = model_from_checkpoint(state, run / CHECKPOINT)
        _check_against_base(model.config, data, str(run))
        if config.transfer:
            freeze_for_transfer(model)
    elif base_state is not None and config.transfer:
        model = transfer_model(base_model, robots_new, seed=config.seed, reach_m=robot_sizes_m(data))
        freeze_for_transfer(model)
    elif base_state is not None:
        model = base_model
    else:
        torch.manual_seed(config.seed)
        if config.arch == "keypoint":
            model = KeypointEstimator(KeypointNetConfig(
                robots=sorted(robots_new), joint_names=robots_new, reach_m=robot_sizes_m(data),
                input_width=in_w, input_height=in_h, stride=config.stride, width=config.width))
        else:
            model = MultiObjectiveNet(ModelConfig(robots=sorted(robots_new), joint_names=robots_new,
                                                  input_width=in_w, input_height=in_h, width=config.width))
    if state is not None:
        config.arch = model.arch
    mcfg = model.config
    size = (mcfg.input_width, mcfg.input_height)
    if base_state is not None:
        warn_sizes(base_state["meta"], data.image_sizes, warn_once)
        if (config.input_width or size[0], config.input_height or size[1]) != size:
            notes.append(f"input size is the base model's {size[0]}x{size[1]}")
    if len(data.image_sizes) > 1:
        warn_once("sizes", f"datasets have images of sizes {sorted(data.image_sizes)}; all are resized to "
                           f"{size[0]}x{size[1]}")

    # ---- data: the seeded split (by recording unless asked for the paper's frame split)
    split = saved_split(data, state["meta"], warn_once) if state is not None else None
    if split is None:
        split = make_split(data, config.val_split, config.val_fraction, config.seed)
    if split.warning:
        warn_once("split", split.warning)
    train_idx, val_idx = split.train, split.val
    keypoint = config.arch == "keypoint"
    augment = (keypoint_augment(config.crop_probability) if keypoint else Augment()) if config.augment else None
    use_cache = config.transfer and config.feature_cache
    if use_cache and augment is not None:
        notes.append("augmentation is off with the feature cache (frozen features are computed once)")
        augment = None
    reach = mcfg.reach_m if keypoint else None
    train_set = ArmDataset(data.items, mcfg.robots, mcfg.n_joints, size, augment, config.seed, config.image_cache_mb,
                           reach)
    plain_set = ArmDataset(data.items, mcfg.robots, mcfg.n_joints, size, None, config.seed, config.image_cache_mb,
                           reach)

    if state is None and keypoint:
        if base_state is None or config.transfer:   # the root depth term starts at the (new) data's mean
            model.net.init_log_gamma(mean_log_gamma(plain_set, train_idx))
    elif state is None:
        joints_mean, base_mean = target_means(plain_set, train_idx)
        if base_state is None:
            model.init_output_bias(joints_mean, base_mean)
        elif config.transfer:
            rows = new_joint_rows(base_model.config, model)
            with torch.no_grad():
                model.joints_fc[2].bias.view(-1, 3)[rows] = joints_mean[rows]
    model.to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=config.lr)
    steps_per_epoch = len(epoch_batches(train_idx, config.batch_size, config.seed, 0, dist.world_size))
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=config.epochs * steps_per_epoch,
                                                           eta_min=config.lr_final)
    start_epoch, start_step, sums, log = 0, 0, {}, []
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        # a longer --epochs on resume stretches the schedule from here on
        scheduler.T_max = config.epochs * steps_per_epoch
        start_epoch, start_step = int(state["epoch"]), int(state["step"])
        sums, log = dict(state.get("partial") or {}), list(state.get("log") or [])

    if state is not None and state["meta"].get("baseline"):
        baseline = Baseline.from_state(state["meta"]["baseline"])
    else:
        baseline = baseline_from_items([data.items[i] for i in train_idx], mcfg.robots, mcfg.n_joints, size,
                                       TRAINING_MEAN)
    meta = {"robots": mcfg.robots, "joint_names": mcfg.joint_names, "n_joints": mcfg.n_joints,
            "input_size": list(size), "source_sizes": sorted(map(list, data.image_sizes)),
            "camera": data.items[0].camera(), "datasets": [str(p) for p in data.paths],
            **split_meta(data, split, state["meta"] if state is not None else None, warn_once),
            "arch": model.arch, "transfer": config.transfer, "base_run": config.base_run,
            "trainable_parameters": count_parameters(model, trainable_only=True),
            "parameters": count_parameters(model), "baseline": baseline.to_state()}
    if state is not None and "val_baseline" in state["meta"]:
        meta["val_baseline"] = state["meta"]["val_baseline"]

    # ---- data parallel
    module: nn.Module = HeadsOnly(model) if use_cache else (model.net if keypoint else model)
    if dist.world_size > 1:
        module = nn.parallel.DistributedDataParallel(module,
                                                     device_ids=[device.index] if device.type == "cuda" else None)

    created_now, replaced = False, None
    if dist.is_main:
        if create:
            if run.exists():
                # --overwrite: the old run stays aside until the new one has its first checkpoint
                replaced = run.with_name(f".{run.name}.replaced-{os.getpid()}")
                os.replace(run, replaced)
            run.mkdir(parents=True)
            created_now = True
        write_config_json(run, config, mcfg, meta, baseline)

    def checkpoint(epoch: int, step: int, partial: dict, finished: bool = False) -> Path:
        path = run / CHECKPOINT
        if dist.is_main:
            save_checkpoint(path, {"model": model.state_dict(), "model_config": mcfg.to_json(),
                                   "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                                   "epoch": epoch, "step": step, "partial": partial, "log": log,
                                   "config": config.to_json(), "meta": meta, "finished": finished})
        return path

    def emit(**event):
        if progress is not None and dist.is_main:
            progress(event)

    cache_train = cache_val = None
    epoch, result_model = start_epoch, model
    saved = {"epoch": None, "plot_t": -float("inf")}

    def end_epoch(epoch: int, sums: dict, train_seconds: float, t_epoch: float) -> None:
        """Validate, log, checkpoint (epoch + 1 is where a resume starts), plot."""
        row = {"epoch": epoch + 1, "lr": optimizer.param_groups[0]["lr"]}
        row.update(_reduce_losses(sums, dist, device, config.terms()))
        row["images_per_s"] = sums.get("images", 0) * dist.world_size / max(train_seconds, 1e-9)
        if not dist.is_main:
            return
        emit(phase="validate", epoch=epoch, epochs=config.epochs, step=0, steps=1)
        if val_idx:
            val_batches = [val_idx[i:i + config.batch_size] for i in range(0, len(val_idx), config.batch_size)]
            first = "val_baseline" not in meta   # the baseline's figures are the same every epoch: once
            acc = validate(model, val_batches_of(val_batches), mcfg.robots, config.weights,
                           baseline=baseline if first else None)
            summary = acc.summary()
            row.update(loss_row("val", summary["losses"]))
            row.update({"val_joint_error_median_cm": summary["joint_error_median_cm"],
                        "val_base_error_median_cm": summary["base_error_median_cm"],
                        "val_mask_iou": summary["mask_iou"],
                        "val_mask_accuracy": summary["mask_pixel_accuracy"],
                        "val_type_accuracy": summary["type_accuracy"]})
            if first:
                meta["val_baseline"] = {"source": TRAINING_MEAN, "protocol": meta["val_protocol"],
                                        **figures_of(acc.baseline_summary())}
                write_config_json(run, config, mcfg, meta, baseline)
        emit(phase="validate", epoch=epoch, epochs=config.epochs, step=1, steps=1)
        row["seconds"] = time.perf_counter() - t_epoch
        log.append(row)
        checkpoint(epoch + 1, 0, {}, finished=epoch + 1 == config.epochs)
        saved["epoch"] = epoch
        _write_log(run, log)
        if epoch + 1 == config.epochs or time.perf_counter() - saved["plot_t"] >= PLOT_EVERY_S:
            from .report import plot_loss_curves
            plot_loss_curves(log, run / "loss_curves.png")
            saved["plot_t"] = time.perf_counter()

    try:
        if use_cache:
            t0 = time.perf_counter()
            emit(phase="cache", step=0, steps=len(data.items))
            cache_folder = run / f".feature_cache-{dist.rank}"
            cache_train = FeatureCache(model, plain_set, device, config.cache_mb, cache_folder, progress=lambda d, t:
                                       emit(phase="cache", step=d, steps=t))
            cache_val = cache_train
            meta["feature_cache"] = {"images": len(data.items), "mb": cache_train.nbytes / 2**20,
                                     "on_disk": cache_train.on_disk, "build_s": time.perf_counter() - t0}
            notes.append(f"feature cache: {len(data.items)} images, {cache_train.nbytes / 2**20:.0f} MB "
                         f"{'on disk' if cache_train.on_disk else 'in memory'}, built in "
                         f"{meta['feature_cache']['build_s']:.1f} s")
        if start_epoch >= config.epochs:
            notes.append(f"the run had already finished {start_epoch} epochs; pass a larger --epochs to go on")
        batches_of = _Batches(train_set, device, config.workers, cache_train)
        val_batches_of = _Batches(plain_set, device, config.workers, cache_val)
        for epoch in range(start_epoch, config.epochs):
            train_set.set_epoch(epoch)
            index_batches = epoch_batches(train_idx, config.batch_size, config.seed, epoch, dist.world_size)
            step0 = start_step if epoch == start_epoch else 0
            if step0 == 0:
                sums = {}
            t_epoch = time.perf_counter() - sums.get("seconds", 0.0)
            my_batches = [_share(b, dist) for b in index_batches[step0:]]
            steps = len(index_batches)

            def after_step(s, epoch=epoch):
                done = s["steps"]  # steps of this epoch, including those before a resume
                emit(phase="train", epoch=epoch, epochs=config.epochs, step=done, steps=steps,
                     losses={k: s[k] / s["images"] for k in ("total", *config.terms())})
                if on_step is not None:
                    on_step(epoch, done)

            try:
                train_one_epoch(module, batches_of(my_batches), optimizer, scheduler, config.loss, sums,
                                after_step)
                end_epoch(epoch, sums, time.perf_counter() - t_epoch, t_epoch)
            except KeyboardInterrupt:
                # Ctrl-C: save where we are first (mid-epoch: the steps done and their loss sums)
                if saved["epoch"] == epoch:
                    raise TrainingInterrupted(run / CHECKPOINT, epoch + 1, 0) from None
                done = sums.get("steps", 0)
                sums["seconds"] = time.perf_counter() - t_epoch
                path = checkpoint(epoch, done, sums)
                raise TrainingInterrupted(path, epoch, done) from None
            sums = {}
            if dist.world_size > 1:
                torch.distributed.barrier()
        epoch = config.epochs
    except BaseException:
        if created_now and not (run / CHECKPOINT).exists():
            shutil.rmtree(run, ignore_errors=True)
            if replaced is not None:
                os.replace(replaced, run)
                replaced = None
        raise
    finally:
        if cache_train is not None:
            cache_train.close()
        if replaced is not None:
            shutil.rmtree(replaced, ignore_errors=True)
    return TrainResult(run, epoch, log, result_model, notes, meta)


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


def keypoint_augment(crop_probability: float = 0.3) -> AugmentConfig:
    """The keypoint arch's training augmentation (augment.py): zoom, shift, turn, crops onto the robot (what
    the second stage sees), new backgrounds, occluders, photometric jitter."""
    return AugmentConfig(geometric=GeometricAugment(crop_probability=crop_probability, crop_fill_range=(0.5, 0.9)))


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
