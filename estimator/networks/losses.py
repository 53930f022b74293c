"""The paper's four losses (section Loss Functions) and their weighted sum, as named terms.

All terms are means over the images of a batch of per-image values, so a data-parallel run (each process
averaging its share, gradients averaged across processes) optimises exactly the single-process loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

TERMS = ("mask", "joints", "base", "type")


@dataclass
class LossWeights:
    """W_mask, W_Jcoords, W_Bcoords, W_type of the paper's L_final."""

    mask: float = 1.0
    joints: float = 1.5
    base: float = 1.5
    type: float = 0.3


def mask_loss(mask_logits: torch.Tensor, mask_true: torch.Tensor) -> torch.Tensor:
    """Weighted binary cross-entropy of (B, H, W) logits against a 0/1 mask, per image, normalised by N pixels.

    w_fg = 1 / P(fg) and w_bg = 1 / P(bg) are the inverse class frequencies of each ground-truth mask.
    The paper's printed per-pixel loss puts the log on the ground truth (-w_fg i_est log i_gt ...); what it
    means, and what this implements, is the weighted BCE -w_fg i_gt log i_est - w_bg (1 - i_gt) log(1 - i_est).
    """
    y = mask_true.float().flatten(1)
    logits = mask_logits.flatten(1)
    n = y.shape[1]
    # a class absent from an image contributes no pixels, so its (infinite) weight is clamped harmlessly
    p_fg = y.sum(1, keepdim=True).clamp(min=1.0) / n
    p_bg = (n - y.sum(1, keepdim=True)).clamp(min=1.0) / n
    weight = y / p_fg + (1.0 - y) / p_bg
    per_pixel = F.binary_cross_entropy_with_logits(logits, y, weight=weight, reduction="none")
    return per_pixel.mean(1).mean()


def _distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    # sqrt(x + eps): the Euclidean norm has no gradient at 0; eps (1e-12 m^2) moves it by 1e-6 m at most
    return torch.sqrt(((a - b) ** 2).sum(-1) + 1e-12)


def joints_loss(joints_pred_m: torch.Tensor, joints_true_m: torch.Tensor, joint_valid: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean distance over each image's joints (m), padding joints (valid 0) left out; batch mean."""
    valid = joint_valid.float()
    per_image = (_distance(joints_pred_m, joints_true_m) * valid).sum(1) / valid.sum(1).clamp(min=1.0)
    return per_image.mean()


def base_loss(base_pred_m: torch.Tensor, base_true_m: torch.Tensor) -> torch.Tensor:
    """Euclidean distance of the base position (m); batch mean."""
    return _distance(base_pred_m, base_true_m).mean()


def type_loss(type_logits: torch.Tensor, type_true: torch.Tensor) -> torch.Tensor:
    """Categorical cross-entropy -sum_c p(c) log q(c) with one-hot p; batch mean."""
    return F.cross_entropy(type_logits, type_true)


def multi_objective_loss(outputs, batch: dict, weights: LossWeights | None = None) -> dict[str, torch.Tensor]:
    """Named terms ``mask``, ``joints``, ``base``, ``type`` and their weighted sum ``total``.

    ``outputs`` is the network's (mask logits, joints, base, type logits); ``batch`` holds ``mask``,
    ``joints``, ``joint_valid``, ``base`` and ``type`` as the estimator's data module yields them.
    """
    weights = weights or LossWeights()
    mask_logits, joints, base, type_logits = outputs
    terms = {
        "mask": mask_loss(mask_logits, batch["mask"]),
        "joints": joints_loss(joints, batch["joints"], batch["joint_valid"]),
        "base": base_loss(base, batch["base"]),
        "type": type_loss(type_logits, batch["type"]),
    }
    terms["total"] = sum(getattr(weights, k) * terms[k] for k in TERMS)
    return terms
