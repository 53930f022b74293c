"""The robot's mask out of the network's: the connected components its predicted skeleton runs through.

The mask head marks robot-like pixels wherever they are (a grey wall, a second robot, a cable); the robot is
one connected body and its skeleton (the keypoints in chain order: base, then each joint) runs through its own
mask. So the components that an in-frame segment of the skeleton touches are kept and the others dropped.
Where the skeleton touches no component (keypoints off the mask), the mask stands as predicted: this step
only ever removes pixels.

Measured on held-out recordings (docs/benchmarks.md, "Answered investigations"): the iiwa demo model on its
RealSense D455 recording, median IoU 28 % -> 91 %; the shipped UR model on its held-out corpus, 76 % -> 79 %.

Pixels: the mask's own (keypoints in the same image's pixels, OpenCV convention: pixel centres at integers).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

MIN_IN_FRAME = 0.5       # a keypoint whose in-frame probability is below this is not on the skeleton
DROPPED_LOGIT = -20.0    # the mask logit given to the pixels of a dropped component


def skeleton_raster(shape_hw: tuple[int, int], keypoints_px: np.ndarray, in_frame: np.ndarray,
                    thickness_px: int = 1, min_in_frame: float = MIN_IN_FRAME) -> np.ndarray:
    """(H, W) bool: the polyline through the in-frame keypoints (K, 2) px in chain order, and a dot at each."""
    raster = np.zeros(shape_hw, np.uint8)
    keypoints_px = np.asarray(keypoints_px, float)
    keep = (np.asarray(in_frame) >= min_in_frame) & np.all(np.isfinite(keypoints_px), axis=1)
    limit = 4 * max(shape_hw)     # cv2 drawing takes int coordinates; far-off points are clipped towards here
    pts = [tuple(int(c) for c in np.clip(np.rint(p), -limit, limit)) for p in keypoints_px[keep]]
    for a, b in zip(pts[:-1], pts[1:]):
        cv2.line(raster, a, b, 1, thickness_px)
    for p in pts:
        cv2.circle(raster, p, thickness_px, 1, -1)
    return raster > 0


def robot_components(mask: np.ndarray, keypoints_px: np.ndarray, in_frame: np.ndarray, thickness_px: int = 1,
                     min_in_frame: float = MIN_IN_FRAME) -> np.ndarray:
    """(H, W) bool mask -> the components (8-connected) that the skeleton of ``keypoints_px`` (K, 2) touches;
    the mask unchanged where it has one component or the skeleton touches none."""
    mask = np.asarray(mask, bool)
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    skeleton = skeleton_raster(mask.shape, keypoints_px, in_frame, thickness_px, min_in_frame)
    hit = np.unique(labels[skeleton & mask])
    hit = hit[hit > 0]
    if hit.size == 0:
        return mask
    return np.isin(labels, hit)


def robot_mask_logits(mask_logits: torch.Tensor, keypoints_px: torch.Tensor, in_frame: torch.Tensor,
                      n_keypoints: torch.Tensor) -> torch.Tensor:
    """(B, H, W) mask logits with the pixels of components off the skeleton set to ``DROPPED_LOGIT`` (when
    lower already, as they are). ``keypoints_px`` (B, K, 2) in the mask's pixels, ``in_frame`` (B, K)
    probabilities, ``n_keypoints`` (B,) how many leading keypoints are the image's robot's (the rest are
    padding). No gradient flows through the choice."""
    logits = mask_logits.detach()
    out = mask_logits.clone()
    kp, vis, n = keypoints_px.detach().cpu().numpy(), in_frame.detach().cpu().numpy(), n_keypoints.cpu().numpy()
    positive = (logits >= 0.0).cpu().numpy()
    for b in range(logits.shape[0]):
        keep = robot_components(positive[b], kp[b, : n[b]], vis[b, : n[b]])
        dropped = torch.from_numpy(positive[b] & ~keep).to(out.device)
        if dropped.any():
            out[b] = torch.where(dropped, torch.full_like(out[b], DROPPED_LOGIT), out[b])
    return out
