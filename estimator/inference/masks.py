"""The robot's mask from the network's mask probabilities: the model's threshold (chosen on validation,
evaluation/mask_threshold.py) and the IoU of two masks, the one definition every figure and search uses."""

from __future__ import annotations

import numpy as np

DEFAULT_THRESHOLD = 0.5     # a model whose threshold was not chosen on validation


def model_mask_threshold(model) -> float:
    """The mask threshold of ``model`` (its config's ``mask_threshold``; 0.5 for a model without one)."""
    return float(getattr(getattr(model, "config", None), "mask_threshold", DEFAULT_THRESHOLD))


def robot_mask(mask_prob: np.ndarray, threshold: float = DEFAULT_THRESHOLD) -> np.ndarray:
    """Boolean robot mask of a mask probability map (pixels at ``threshold`` or above)."""
    return np.asarray(mask_prob) >= threshold


def mask_iou(pred: np.ndarray, true: np.ndarray, both_empty: float = 1.0) -> float:
    """IoU of two boolean masks of one image; ``both_empty`` when neither has a pixel (1: an image without the
    robot scored as right when nothing is predicted; the silhouette search passes 0: a robot rendered nowhere
    overlaps nothing)."""
    union = np.count_nonzero(pred | true)
    return float(np.count_nonzero(pred & true) / union) if union else float(both_empty)
