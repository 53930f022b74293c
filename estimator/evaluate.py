"""``armsight evaluate RUN_DIR DATASET --report DIR``: the figures of metrics.py, plots, overlays, report.md.

It runs the same ``validate`` the training loop uses, over every sample of the given datasets.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from labeler.camera import CameraIntrinsics
from labeler.dataset import atomic_folder
from labeler.errors import InputError

from .checkpoint import load_run
from .data import ArmDataset, LoadedData, WarnOnce, load_datasets, warn_sizes
from .losses import LossWeights
from .model import MultiObjectiveNet
from .report import draw_overlay, markdown_report, plot_error_cdf, plot_per_joint_errors, write_png
from .train import _Batches, resolve_device, validate


@dataclass
class EvaluateConfig:
    """Options of ``armsight evaluate``."""

    run: str
    datasets: list[str]
    report: str
    batch_size: int = 16
    overlays: int = 12            # overlay images written (spread over the dataset)
    timing_repeats: int = 20      # forward passes timed per batch size
    device: str = "auto"


@torch.no_grad()
def forward_ms_per_image(model: MultiObjectiveNet, batch: int, device: torch.device, repeats: int = 20,
                         warmup: int = 3) -> float:
    """Median wall time of one forward pass divided by the batch size (ms per image)."""
    cfg = model.config
    x = torch.rand(batch, 3, cfg.input_height, cfg.input_width, device=device)
    model.eval()
    times = []
    for i in range(warmup + repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t = time.perf_counter()
        model(x)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i >= warmup:
            times.append(time.perf_counter() - t)
    return float(np.median(times) * 1000.0 / batch)


def check_robots(model: MultiObjectiveNet, data: LoadedData, run: object) -> None:
    """The dataset's robots must be ones the model knows, with the same joint counts."""
    cfg = model.config
    for robot, joints in data.robots.items():
        if robot not in cfg.joint_names:
            known = ", ".join(f"{r} ({cfg.dof(r)} joints)" for r in cfg.robots)
            raise InputError(f"dataset robot '{robot}' ({len(joints)} joints) is not one of the model's robots "
                             f"[{known}]", path=run)
        if cfg.dof(robot) != len(joints):
            raise InputError(f"the model has {cfg.dof(robot)} joints for '{robot}', the dataset has {len(joints)}",
                             path=run)


def evaluate_run(config: EvaluateConfig, overwrite: bool = False, warn=None, progress=None) -> dict:
    """Evaluate a run on datasets; writes the report folder atomically and returns metrics.json's content."""
    warn_once = WarnOnce(warn)
    report = Path(config.report)
    if report.exists() and not overwrite:
        raise InputError("report folder already exists (use --overwrite to replace it)", path=report)
    device = resolve_device(config.device)
    model, meta = load_run(config.run, device)
    data = load_datasets(config.datasets)
    check_robots(model, data, config.run)
    warn_sizes(meta, data.image_sizes, warn_once)
    cfg = model.config
    size = (cfg.input_width, cfg.input_height)
    dataset = ArmDataset(data.items, cfg.robots, cfg.n_joints, size, None)
    n = len(dataset)
    batches = [list(range(i, min(n, i + config.batch_size))) for i in range(0, n, config.batch_size)]

    def counted():
        for k, b in enumerate(_Batches(dataset, device)(batches)):
            if progress:
                progress(min(n, (k + 1) * config.batch_size), n)
            yield b

    acc = validate(model, counted(), cfg.robots, LossWeights())
    metrics = acc.summary()
    metrics["per_image"] = [{"id": dataset.items[i].sample.id, "add_mm": float(a), "base_error_cm": 100.0 * float(b),
                             "mask_iou": float(u)}
                            for i, a, b, u in zip(acc.indices, acc.add_mm(), acc.base_errors_m, acc.mask_iou)]
    metrics["forward_ms_per_image"] = {f"batch_{b}": forward_ms_per_image(model, b, device, config.timing_repeats)
                                       for b in (1, 32)}
    metrics.update({"run": str(config.run), "datasets": [str(d) for d in config.datasets], "device": str(device),
                    "input_size": list(size), "robots": cfg.robots, "config": asdict(config)})
    overlay_idx = sorted(set(np.linspace(0, n - 1, min(config.overlays, n)).round().astype(int).tolist())) \
        if config.overlays > 0 else []
    metrics["overlays"] = len(overlay_idx)
    with atomic_folder(report, overwrite=overwrite) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        (tmp / "report.md").write_text(markdown_report(metrics))
        plot_per_joint_errors(metrics["joint_error_per_joint"], tmp / "per_joint_error.png")
        plot_error_cdf(acc.add_mm(), np.concatenate(acc.joint_errors_m) * 100.0,
                       np.array(acc.base_errors_m) * 100.0, tmp / "error_cdf.png")
        _write_overlays(model, dataset, overlay_idx, device, tmp / "overlays")
    return metrics


@torch.no_grad()
def _write_overlays(model: MultiObjectiveNet, dataset: ArmDataset, indices: list[int], device, folder: Path) -> None:
    model.eval()
    for i in indices:
        item = dataset.items[i]
        row = dataset[i]
        mask_logits, joints, base, type_logits = model(row["image"][None].to(device))
        robot = model.config.robots[int(type_logits.argmax())]
        dof = model.config.dof(item.sample.robot)
        camera = CameraIntrinsics.from_json(item.camera())
        image = item.dataset.load_rgb(item.sample)
        over = draw_overlay(image, camera, torch.sigmoid(mask_logits[0]).cpu().numpy(),
                            joints[0, :dof].cpu().numpy(), base[0].cpu().numpy(),
                            np.asarray(item.sample.joints_camera_m), np.asarray(item.sample.base_camera_m),
                            caption=f"{item.sample.id}  predicted {robot}")
        write_png(folder / f"{i:05d}_{item.sample.id.replace('/', '_')}.png", over)
