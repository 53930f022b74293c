"""KeypointNet's multi-objective loss as named terms plus their weighted total (as estimator/networks/losses.py).

Targets are a dict of tensors (B images, K keypoints, base first):
``keypoints_px`` (B, K, 2) input pixels; ``keypoint_valid`` (B, K) in frame and not padding;
``points_camera_m`` (B, K, 3); ``K_input`` (B, 3, 3) intrinsics of the input image; ``mask`` (B, H, W);
``type`` (B,) class index; ``reach_m`` (B,) the robot's reach; optional ``keypoint_present`` (B, K) not
padding (default ``keypoint_valid``) and ``undistort_offset_px`` (B, K, 2) (data.keypoint_targets): depths are
defined for out-of-frame keypoints too, 2D and 3D terms
(which back-project the 2D estimate) are not.

Every term is a batch mean of per-image values, normalised by its own keypoint count.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from .heatmaps import KeypointOutput, cell_centres_px
from .keypoint_model import backproject, depths_from_output, log_gamma_from_depth
from .losses import mask_loss, type_loss

TERMS = ("heatmap", "keypoints_2d", "root_depth", "relative_depth", "points_3d", "visibility", "mask", "type")
HEATMAP_SIGMA_CELLS = 1.0   # the heatmap target's Gaussian width, in heatmap cells


@dataclass
class KeypointLossWeights:
    heatmap: float = 0.2           # KL divergence of the spatial softmax from a Gaussian at the keypoint (DREAM's
                                   # heatmap supervision: fast early learning, the L1 term gives the sub-pixel)
    keypoints_2d: float = 10.0     # L1 on integral 2D keypoints / input diagonal
    root_depth: float = 1.0        # L1 on log z_base
    relative_depth: float = 1.0    # L1 in reach units
    points_3d: float = 1.0         # mean Euclidean distance (m)
    visibility: float = 0.1        # BCE of the in-frame logit
    mask: float = 1.0
    type: float = 1.0              # CE; the predicted type's reach scales every depth, so it matters


def _masked_mean(per_keypoint: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Mean over each image's weighted keypoints (images without any count 0), then over the batch."""
    weight = weight.to(per_keypoint.dtype)
    return ((per_keypoint * weight).sum(1) / weight.sum(1).clamp(min=1.0)).mean()


def heatmap_target_log(true_px: torch.Tensor, shape: tuple[int, int], stride: int,
                       sigma_cells: float = HEATMAP_SIGMA_CELLS) -> torch.Tensor:
    """(B, K, h, w) log of the normalised Gaussian target around (B, K, 2) input pixels on heatmap cells."""
    h, w = shape
    sigma = stride * sigma_cells
    du = (cell_centres_px(w, stride, true_px.device, true_px.dtype) - true_px[..., :1]) / sigma   # (B, K, w)
    dv = (cell_centres_px(h, stride, true_px.device, true_px.dtype) - true_px[..., 1:]) / sigma   # (B, K, h)
    log_t = -0.5 * (dv[..., :, None] ** 2 + du[..., None, :] ** 2)
    return log_t - torch.logsumexp(log_t.flatten(2), dim=-1)[..., None, None]


def heatmap_loss(heatmap_logits: torch.Tensor, true_px: torch.Tensor, valid: torch.Tensor, stride: int
                 ) -> torch.Tensor:
    """KL(target || softmax) of each valid keypoint's heatmap (nats), 0 when the softmax is the target."""
    log_t = heatmap_target_log(true_px, heatmap_logits.shape[-2:], stride).flatten(2)
    log_p = torch.log_softmax(heatmap_logits.flatten(2), dim=-1)
    kl = (log_t.exp() * (log_t - log_p)).sum(-1)
    return _masked_mean(kl, valid)


def keypoints_2d_loss(keypoints_px: torch.Tensor, true_px: torch.Tensor, valid: torch.Tensor,
                      input_size: tuple[int, int]) -> torch.Tensor:
    """L1 (|du| + |dv|) of (B, K, 2) integral keypoints over the input diagonal; invalid ones left out."""
    diagonal_px = (input_size[0] ** 2 + input_size[1] ** 2) ** 0.5
    return _masked_mean((keypoints_px - true_px).abs().sum(-1) / diagonal_px, valid)


def root_depth_loss(log_gamma: torch.Tensor, z_base_m: torch.Tensor, K_input: torch.Tensor,
                    reach_m: torch.Tensor) -> torch.Tensor:
    """|log_gamma - log_gamma_true| = |log z_pred - log z_true| of the base; batch mean."""
    true = log_gamma_from_depth(z_base_m, K_input[:, 0, 0], K_input[:, 1, 1], reach_m)
    return (log_gamma - true).abs().mean()


def relative_depth_loss(relative_depth: torch.Tensor, points_camera_m: torch.Tensor, reach_m: torch.Tensor,
                        present: torch.Tensor) -> torch.Tensor:
    """L1 of (z_k - z_base) / reach over the robot's joints (padding left out)."""
    z = points_camera_m[..., 2]
    true = (z - z[:, :1]) / reach_m[:, None]
    return _masked_mean((relative_depth - true).abs(), present)


def points_3d_loss(points_pred_m: torch.Tensor, points_true_m: torch.Tensor,
                   valid: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean distance (m) of back-projected keypoints; invalid ones left out."""
    # sqrt(x + eps): no gradient singularity at 0; moves the value by 1e-6 m at most
    distance = torch.sqrt(((points_pred_m - points_true_m) ** 2).sum(-1) + 1e-12)
    return _masked_mean(distance, valid)


def keypoint_loss(out: KeypointOutput, targets: dict[str, torch.Tensor],
                  weights: KeypointLossWeights | None = None) -> dict[str, torch.Tensor]:
    """Named terms (``TERMS``) and their weighted sum ``total``."""
    weights = weights or KeypointLossWeights()
    valid = targets["keypoint_valid"].bool()
    present = targets.get("keypoint_present", valid).bool()
    K_input, reach, points = targets["K_input"], targets["reach_m"], targets["points_camera_m"]
    height, width = out.mask_logits.shape[-2:]
    z = depths_from_output(out, K_input[:, 0, 0], K_input[:, 1, 1], reach)
    # undistort to first order with the offset at the true keypoint (pinhole minus distorted projection)
    offset = targets.get("undistort_offset_px")
    uv = out.keypoints_px if offset is None else out.keypoints_px + offset
    points_pred = backproject(uv, z, K_input)
    visibility = F.binary_cross_entropy_with_logits(out.visibility_logits, valid.float(), reduction="none")
    stride = max(1, round(width / out.heatmap_logits.shape[-1]))
    terms = {
        "heatmap": heatmap_loss(out.heatmap_logits, targets["keypoints_px"], valid, stride),
        "keypoints_2d": keypoints_2d_loss(out.keypoints_px, targets["keypoints_px"], valid, (width, height)),
        "root_depth": root_depth_loss(out.log_gamma, points[:, 0, 2], K_input, reach),
        "relative_depth": relative_depth_loss(out.relative_depth, points, reach, present),
        "points_3d": points_3d_loss(points_pred, points, valid),
        "visibility": _masked_mean(visibility, present),
        "mask": mask_loss(out.mask_logits, targets["mask"]),
        "type": type_loss(out.type_logits, targets["type"]),
    }
    terms["total"] = sum(getattr(weights, k) * terms[k] for k in TERMS)
    return terms
