"""Heatmap outputs and their sub-pixel readout: the keypoint network's outputs for a batch and the soft-argmax
(integral regression, optionally windowed around the peak) that turns heatmap logits into input pixels."""

from __future__ import annotations

from typing import NamedTuple

import torch


class KeypointOutput(NamedTuple):
    """Outputs for a batch (B images, K keypoints, heatmaps h x w, input H x W)."""

    heatmap_logits: torch.Tensor    # (B, K, h, w)
    keypoints_px: torch.Tensor      # (B, K, 2) soft-argmax (u, v), input pixels
    confidence: torch.Tensor        # (B, K) peak of the softmax, in (0, 1]
    visibility_logits: torch.Tensor  # (B, K) learned "in frame" logit
    mask_logits: torch.Tensor       # (B, H, W)
    type_logits: torch.Tensor       # (B, n_robots)
    log_gamma: torch.Tensor         # (B,) root depth term, see depth_from_log_gamma
    relative_depth: torch.Tensor    # (B, K) (z_k - z_base) / reach_m; 0 for the base

def cell_centres_px(n_cells: int, stride: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """(n_cells,) input-pixel coordinate of each heatmap cell's centre: s*i + (s-1)/2."""
    return torch.arange(n_cells, device=device, dtype=dtype) * stride + (stride - 1) / 2.0

def peak_window(logits: torch.Tensor, window_cells: int) -> torch.Tensor:
    """(B, K, h, w) bool: the cells within ``window_cells`` (Chebyshev distance) of each heatmap's peak."""
    b, k, h, w = logits.shape
    peak = logits.flatten(2).argmax(-1)
    rows = torch.arange(h, device=logits.device)
    cols = torch.arange(w, device=logits.device)
    near_row = (rows[None, None, :] - torch.div(peak, w, rounding_mode="floor")[..., None]).abs() <= window_cells
    near_col = (cols[None, None, :] - (peak % w)[..., None]).abs() <= window_cells
    return near_row[..., :, None] & near_col[..., None, :]

def soft_argmax_2d(logits: torch.Tensor, stride: int, window_cells: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """2D keypoints of (B, K, h, w) heatmap logits: ((B, K, 2) (u, v) input px, (B, K) peak prob of the whole
    heatmap's softmax). ``window_cells`` 0: the expectation over the whole heatmap (integral regression);
    w > 0: over the (2w+1)^2 cells around the peak (local soft-argmax, still sub-cell)."""
    b, k, h, w = logits.shape
    peak_prob = torch.softmax(logits.reshape(b, k, h * w), dim=-1).amax(-1)
    if window_cells > 0:
        logits = logits.masked_fill(~peak_window(logits, window_cells), float("-inf"))
    prob = torch.softmax(logits.reshape(b, k, h * w), dim=-1).reshape(b, k, h, w)
    u = (prob.sum(2) * cell_centres_px(w, stride, logits.device, logits.dtype)).sum(-1)
    v = (prob.sum(3) * cell_centres_px(h, stride, logits.device, logits.dtype)).sum(-1)
    return torch.stack([u, v], dim=-1), peak_prob

def integral_readout(maps: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
    """(B, K) expectation of (B, K, h, w) ``maps`` under the spatial softmax of ``logits``."""
    prob = torch.softmax(logits.flatten(2), dim=-1)
    return (maps.flatten(2) * prob).sum(-1)
