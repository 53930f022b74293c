"""Evaluation figures: mask pixel accuracy and IoU, robot-type accuracy, joint and base errors, ADD and AUC.

- Mask accuracy is the paper's: the fraction of pixels whose predicted class (probability >= 0.5) matches
  the ground-truth mask. IoU is |pred & true| / |pred | true| per image (1 when both are empty).
- Joint error: Euclidean distance (cm) per joint of every image; the robot's own joints only (padding out).
- ADD: per image, the mean of its joint errors (mm), as DREAM uses it for keypoints; its AUC is DREAM's:
  the fraction of images with ADD <= t, integrated (trapezoid) over t in [0, 100 mm) in steps of 0.01 mm,
  divided by 100 mm.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch

from .losses import TERMS, LossWeights, multi_objective_loss

ADD_AUC_THRESHOLD_MM = 100.0
ADD_AUC_STEP_MM = 0.01  # DREAM's 1e-5 m


def add_auc(add_mm: np.ndarray, threshold_mm: float = ADD_AUC_THRESHOLD_MM, step_mm: float = ADD_AUC_STEP_MM) -> float:
    """Area under the ADD accuracy curve over [0, threshold) (DREAM's definition), in 0..1."""
    add_mm = np.sort(np.asarray(add_mm, dtype=float))
    if add_mm.size == 0:
        return float("nan")
    thresholds = np.arange(0.0, threshold_mm, step_mm)
    fraction = np.searchsorted(add_mm, thresholds, side="right") / add_mm.size
    return float(np.trapezoid(fraction, dx=step_mm) / threshold_mm)


def mask_scores(mask_logits: torch.Tensor, mask_true: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Per image (pixel accuracy, IoU) of (B, H, W) logits against a 0/1 mask."""
    pred = mask_logits >= 0.0
    true = mask_true >= 0.5
    accuracy = (pred == true).float().flatten(1).mean(1)
    inter = (pred & true).flatten(1).sum(1).float()
    union = (pred | true).flatten(1).sum(1).float()
    iou = torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))
    return accuracy.cpu().numpy(), iou.cpu().numpy()


class Accumulator:
    """Collects losses and errors batch by batch; ``summary()`` gives the figures. Used by validation and
    ``evaluate`` alike."""

    def __init__(self, robots: list[str], weights: LossWeights | None = None, keep_predictions: bool = False):
        self.robots = robots
        self.weights = weights or LossWeights()
        self.keep = keep_predictions
        self.loss_sums: dict[str, float] = defaultdict(float)
        self.n = 0
        self.mask_accuracy: list[float] = []
        self.mask_iou: list[float] = []
        self.joint_errors_m: list[np.ndarray] = []   # per image, its robot's joints only
        self.base_errors_m: list[float] = []
        self.type_pred: list[int] = []
        self.type_true: list[int] = []
        self.indices: list[int] = []
        self.predictions: list[dict] = []

    def add(self, outputs, batch: dict) -> dict[str, torch.Tensor]:
        terms = multi_objective_loss(outputs, batch, self.weights)
        b = batch["type"].shape[0]
        for k, v in terms.items():
            self.loss_sums[k] += float(v) * b
        self.n += b
        mask_logits, joints, base, type_logits = outputs
        acc, iou = mask_scores(mask_logits, batch["mask"])
        self.mask_accuracy += acc.tolist()
        self.mask_iou += iou.tolist()
        err = torch.linalg.norm(joints - batch["joints"], dim=-1).cpu().numpy()
        valid = batch["joint_valid"].cpu().numpy() > 0.5
        self.joint_errors_m += [e[v] for e, v in zip(err, valid)]
        self.base_errors_m += torch.linalg.norm(base - batch["base"], dim=-1).cpu().tolist()
        self.type_pred += type_logits.argmax(1).cpu().tolist()
        self.type_true += batch["type"].cpu().tolist()
        self.indices += batch["index"].cpu().tolist()
        if self.keep:
            for i in range(b):
                self.predictions.append({"index": int(batch["index"][i]), "joints_camera_m": joints[i].cpu().numpy(),
                                         "base_camera_m": base[i].cpu().numpy(),
                                         "type": int(type_logits[i].argmax())})
        return terms

    def losses(self) -> dict[str, float]:
        return {k: v / max(self.n, 1) for k, v in self.loss_sums.items()}

    def summary(self) -> dict:
        """Every figure of the evaluation as plain numbers (errors in cm and mm as named)."""
        if self.n == 0:
            return {"images": 0}
        all_err_cm = np.concatenate(self.joint_errors_m) * 100.0
        add_mm = np.array([e.mean() * 1000.0 for e in self.joint_errors_m])
        base_cm = np.array(self.base_errors_m) * 100.0
        per_joint: dict[str, list[float]] = {}
        robots_present = sorted({self.robots[t] for t in self.type_true}, key=self.robots.index)
        for robot in robots_present:
            rows = [e for e, t in zip(self.joint_errors_m, self.type_true) if self.robots[t] == robot]
            stacked = np.stack(rows) * 100.0
            per_joint[robot] = {"median_cm": np.median(stacked, 0).tolist(), "mean_cm": stacked.mean(0).tolist()}
        type_true = np.array(self.type_true)
        return {
            "images": self.n,
            "losses": self.losses(),
            "mask_pixel_accuracy": float(np.mean(self.mask_accuracy)),
            "mask_iou": float(np.mean(self.mask_iou)),
            "type_accuracy": float(np.mean(np.array(self.type_pred) == type_true)),
            "joint_error_median_cm": float(np.median(all_err_cm)),
            "joint_error_mean_cm": float(np.mean(all_err_cm)),
            "joint_error_per_joint": per_joint,
            "add_mean_mm": float(add_mm.mean()),
            "add_median_mm": float(np.median(add_mm)),
            "add_auc_0_100mm": add_auc(add_mm),
            "base_error_median_cm": float(np.median(base_cm)),
            "base_error_mean_cm": float(np.mean(base_cm)),
        }

    def add_mm(self) -> np.ndarray:
        return np.array([e.mean() * 1000.0 for e in self.joint_errors_m])


def loss_row(prefix: str, losses: dict[str, float]) -> dict[str, float]:
    return {f"{prefix}_{k}": losses.get(k, float("nan")) for k in ("total", *TERMS)}
