"""Test-time flip: the network's outputs averaged with those of the mirrored image, mirrored back.

A horizontally mirrored image of a robot is an image of a (mirrored) robot with the same joints in the same
order, at the same depths: joint k's heatmap of the mirrored image, mirrored back, is another estimate of
joint k's heatmap. ``flip_averaged`` runs the network once on the batch [images, mirrored images] and
averages, per image: the heatmap logits (mirrored back; the keypoints are then read out of the mean, as the
network reads its own), the mask logits (mirrored back), and the per-image terms (type logits, in-frame
logits, root depth term, relative depths). Exact for an input whose width is a multiple of the heatmap
stride and of the trunk's padding multiple (the mirrored heatmap cell i is then cell w - 1 - i, whose
centre is the mirrored pixel ``W - 1 - u``); ``KeypointNetConfig`` refuses ``test_time_flip`` otherwise.

Chosen per model on its validation recordings (``tune_inference.py``), since it is not free (one more
image per pass: the shipped UR model's forward pass 8.1 -> 14.0 ms at batch 1 on this CPU, both stages
23.9 -> 32.1 ms) and need not help every model. On 300 images of that model's validation recordings
(2026-12-22): the pipeline's joint median 16.74 -> 15.92 cm, base 13.55 -> 12.48 cm, mask IoU 86.9 -> 87.5 %.
"""

from __future__ import annotations

import torch

from .heatmaps import KeypointOutput, soft_argmax_2d


def mirrored_mean(a: torch.Tensor, b: torch.Tensor, spatial: bool) -> torch.Tensor:
    """The mean of outputs ``a`` (of the images) and ``b`` (of the mirrored images), ``b`` mirrored back along
    its last axis where the output is an image (``spatial``)."""
    return (a + (b.flip(-1) if spatial else b)) / 2.0


def flip_averaged(net, images: torch.Tensor, stride: int, window_cells: int) -> KeypointOutput:
    """``net``'s outputs (a KeypointNet: images (B, 3, H, W) -> KeypointOutput) for ``images``, each the mean
    of the image's and its mirror image's, mirrored back; keypoints read out of the mean heatmap logits with
    the model's ``stride`` and ``window_cells`` (heatmaps.soft_argmax_2d)."""
    out = net(torch.cat([images, images.flip(-1)], dim=0))
    # (2, B, ...) rather than slicing at B: an ONNX trace would keep the example's batch size as a constant
    halves = [t.reshape(2, -1, *t.shape[1:]) for t in out]
    a = KeypointOutput(*(h[0] for h in halves))
    b = KeypointOutput(*(h[1] for h in halves))
    heatmap_logits = mirrored_mean(a.heatmap_logits, b.heatmap_logits, spatial=True)
    keypoints_px, confidence = soft_argmax_2d(heatmap_logits, stride, window_cells)
    return KeypointOutput(heatmap_logits, keypoints_px, confidence,
                          mirrored_mean(a.visibility_logits, b.visibility_logits, spatial=False),
                          mirrored_mean(a.mask_logits, b.mask_logits, spatial=True),
                          mirrored_mean(a.type_logits, b.type_logits, spatial=False),
                          mirrored_mean(a.log_gamma, b.log_gamma, spatial=False),
                          mirrored_mean(a.relative_depth, b.relative_depth, spatial=False))
