"""Choose a model's mask threshold (``mask_threshold``) on its validation images, and keep it in the checkpoint.

The mask loss (losses.mask_loss, the paper's) weights each class by its inverse frequency in the image, so
the network's output is not the probability that a pixel is the robot's: where that probability is p, the
weighted loss is least at ``w_fg p / (w_fg p + w_bg (1 - p))``, the logit moved up by ``log(w_fg / w_bg)``
= ``log(P(bg) / P(fg))``. With the robot on 8 % of an image that is +2.4, and a pixel one chance in ten the
robot's comes out 0.56: at 0.5 every mask grows at its outline (the shipped UR model's pipeline masks were
13 % larger than the truth on the held-out recordings before it had a threshold of its own). The shift
depends on the coverage the network trained at (whole images and crops), so the threshold is measured, not
derived: the one of ``THRESHOLDS`` with the highest mean IoU between the pipeline's masks (both stages, the
robot known) and the labels on the model's validation images. Those are the recordings the checkpoint held
out (``val_sessions``) where it split by recording; a run split by frame (a transfer, the paper's 80/20)
has no held-out recording and uses its validation frames, frames of its training recordings it did not
train on (the record says which). A transfer inherits its base model's threshold until it is tuned.
Where thresholds tie (at 0.001 IoU), the lowest, nearest the untuned 0.5, is kept.

Where it is read: the pipeline's mask (evaluate's pipeline mask figures, predict's NAME_mask.png and
overlays), and the masks the silhouette step aligns to (silhouette.py, silhouette_gate.py, locate-camera).
Not read: the crop stage's box (pipeline.crop_box, a generous box at 0.5) and the training loop's mask
metrics (estimator/evaluation/metrics.py, at 0.5, as the network trained).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .tuning import spread, validation_items

THRESHOLDS = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95)
RULE = "highest mean IoU over the validation images (at 0.001), then the lowest threshold"
MAX_IMAGES = 300               # images spread over the validation recordings (the network pass: ~0.1 s each)


@dataclass(frozen=True)
class ThresholdChoice:
    """The chosen threshold, the table it came from (per threshold: mean / median IoU, median area of the
    mask over the label's), the images and recordings it used, whether those are held-out recordings
    (``protocol``: "held-out recordings" or "validation frames of the training recordings") and the dataset."""

    chosen: float
    table: list[dict]
    images: int
    recordings: int
    protocol: str
    dataset: str
    rule: str = RULE

    def to_json(self) -> dict:
        return asdict(self)


def threshold_table(probs: list[np.ndarray], truths: list[np.ndarray], thresholds=THRESHOLDS) -> list[dict]:
    """Per threshold: mean and median IoU of ``probs >= threshold`` against ``truths`` (bool, same sizes) and
    the median of the mask's area over the label's (images with an empty label count IoU 1 where the mask is
    empty too, else 0, and leave the area ratio out)."""
    if not probs or len(probs) != len(truths):
        raise ValueError(f"{len(probs)} probability maps for {len(truths)} labels")
    out = []
    for th in thresholds:
        ious, ratios = [], []
        for p, t in zip(probs, truths):
            m, t = np.asarray(p) >= th, np.asarray(t, bool)
            if m.shape != t.shape:
                raise ValueError(f"a mask is {m.shape}, its label {t.shape}")
            union, truth_area = np.count_nonzero(m | t), np.count_nonzero(t)
            ious.append(np.count_nonzero(m & t) / union if union else 1.0)
            if truth_area:
                ratios.append(np.count_nonzero(m) / truth_area)
        out.append({"threshold": float(th), "mean_iou": float(np.mean(ious)), "median_iou": float(np.median(ious)),
                    "median_area_ratio": float(np.median(ratios)) if ratios else None})
    return out


def choose_threshold(table: list[dict]) -> float:
    """The threshold of ``RULE``."""
    return min(table, key=lambda t: (-round(t["mean_iou"], 3), t["threshold"]))["threshold"]


def choose_mask_threshold(checkpoint: Path, dataset: Path, recordings: int = 30, max_images: int = MAX_IMAGES,
                          thresholds=THRESHOLDS, progress=None) -> ThresholdChoice:
    """The threshold for the model in ``checkpoint`` (run folder or .pt) chosen on its validation images in
    ``dataset`` (the dataset it trained on; module docstring). ``progress(done, total)`` counts images."""
    from ..data.datasets import image_contexts, load_datasets
    from ..inference.pipeline import network_keypoints
    from ..networks.checkpoint import load_run

    model, meta = load_run(checkpoint)
    if getattr(model, "arch", "m18") != "keypoint":
        from armsight.labeler.errors import InputError

        raise InputError("the mask threshold is a keypoint-arch setting (this is the paper's m18 network)",
                         path=Path(checkpoint))
    data = load_datasets([str(dataset)])
    contexts = image_contexts(data)
    indices, protocol = validation_items(meta, data, recordings, Path(dataset))
    indices = spread(indices, max_images)
    probs, truths = [], []
    for k, i in enumerate(indices):
        it = data.items[i]
        net = network_keypoints(model, it.dataset.load_rgb(it.sample), contexts[i].camera, robot=it.sample.robot)
        probs.append(net.mask_prob.astype(np.float32))
        truths.append(it.dataset.load_mask(it.sample) > 0)
        if progress:
            progress(k + 1, len(indices))
    table = threshold_table(probs, truths, thresholds)
    return ThresholdChoice(choose_threshold(table), table, len(indices), len({data.recordings[i] for i in indices}),
                           protocol, str(dataset))


def write_mask_threshold(checkpoint: Path, choice: ThresholdChoice) -> Path:
    """Set ``choice.chosen`` as the checkpoint's ``mask_threshold`` (model config) and keep the choice in its
    meta (``mask_threshold``), atomically; returns the file written."""
    from ..networks.checkpoint import write_model_setting

    return write_model_setting(checkpoint, "mask_threshold", choice.chosen, "mask_threshold", choice.to_json(),
                               "the mask threshold")
