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
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import torch
from torch import nn

from armsight.labeler.dataset import atomic_file
from armsight.labeler.errors import InputError

from ..data.baseline import TRAINING_MEAN, Baseline
from ..data.datasets import (
    ArmDataset,
    Split,
    WarnOnce,
    load_datasets,
)
from ..evaluation.metrics import figures_of, loss_row
from ..evaluation.validation import Batches, validate
from ..networks.checkpoint import CHECKPOINT, load_checkpoint, save_checkpoint
from ..networks.device import resolve_device
from ..networks.losses import TERMS
from ..networks.m18 import ModelConfig
from .build import (
    Progress,
    build_data,
    build_feature_cache,
    build_model,
    epoch_batches,
    init_outputs,
    make_optimizer,
    run_baseline,
    run_meta,
    size_notes,
    stretch_cosine,
    training_module,
)
from .config import DistInfo, TrainConfig, TrainingInterrupted, TrainResult, check_options

PLOT_EVERY_S = 30.0  # loss_curves.png is redrawn after an epoch at most this often, and after the last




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


def prepare_run_dir(run: Path, resume: bool, overwrite: bool) -> bool:
    """Check RUN_DIR against --resume/--overwrite (nothing touched yet); True if it must be created."""
    if resume:
        if not (run / CHECKPOINT).is_file():
            raise InputError("$resume: no checkpoint.pt to resume from", path=run)
        return False
    if run.exists() and not overwrite and (not run.is_dir() or any(run.iterdir())):
        raise InputError("run folder already exists (use $resume to continue it or $overwrite to replace it)",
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
    batches: Batches              # training batches (images or cached features)
    val_batches: Batches          # validation batches, never augmented
    progress: Progress
    on_step: Callable[[int, int], None] | None = None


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
        from ..evaluation.report import plot_loss_curves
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
            notes.append(f"the run had already finished {rs.start_epoch} epochs; ask for more epochs to go on")
        loop = Loop(config, run, dist, device, model, module, optimizer, scheduler, baseline, td.train_set,
                    td.split, Batches(td.train_set, device, config.workers, cache),
                    Batches(td.plain_set, device, config.workers, cache), emit, on_step)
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
