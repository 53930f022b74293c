"""Choose a keypoint model's test-time flip and stage mix on its validation recordings, and keep them in the
checkpoint.

Two inference settings of the keypoint arch cost no training and change every image-only figure:
``test_time_flip`` (each pass the mean of the image's and its mirror image's outputs, test_time.py) and
``stage_mix`` (the share of stage 1's 2D keypoints and depths mixed into the crop stage's,
pipeline.mixed_stages). Whether they help depends on the model, so they are measured, not assumed: each
candidate of ``CANDIDATES`` runs the whole pipeline (both stages, no joint readings, the robot type
predicted) on the model's validation images and is scored by the joint median of what ``predict`` writes by
default, the kinematic fit of the keypoints (per recording the median of its joints' errors, then the median
over recordings). Of the candidates within ``JOINT_TOLERANCE`` (2 %) of the lowest, the one with the highest
mean mask IoU is kept (at 0.001; then the candidate listed first, the cheaper, the settings before
2026-12-22 first): 30 recordings' joint medians do not resolve differences of a few tenths of a cm, and the
mask is a goal too. Until 2026-12-23 the rule took the lowest joint median of the network's keypoints
(``predict --no-fit``) alone; the table keeps that figure too. The images
are those the mask threshold is chosen on (mask_threshold.validation_items: the checkpoint's first
validation recordings, or for a frame split its validation frames). Choose these before the mask threshold
(the flip changes the masks) and the gate.

Measured on the shipped UR model's 30 first validation recordings (2026-12-22): the table the command
prints, kept in the checkpoint's meta (``inference_choice``) and in README.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

CANDIDATES = ((False, 0.0), (True, 0.0), (False, 0.5), (True, 0.5))   # (test_time_flip, stage_mix)
JOINT_TOLERANCE = 0.02     # candidates this close (relative) to the lowest joint median are compared by mask IoU
RULE = ("the highest mean mask IoU (at 0.001) of the candidates whose joint median of the pipeline's kinematic fit "
        "(what predict writes) over the validation recordings is within 2 % of the lowest, then the first candidate")


@dataclass(frozen=True)
class InferenceChoice:
    """The chosen settings, the table (per candidate: joint and base median, cm, of the kinematic fit and of
    the network's keypoints; mask IoU mean at the model's threshold; type accuracy), the images and recordings
    used, their protocol and the dataset."""

    test_time_flip: bool
    stage_mix: float
    table: list[dict]
    images: int
    recordings: int
    protocol: str
    dataset: str
    rule: str = RULE

    def to_json(self) -> dict:
        return asdict(self)


def median_over_recordings(errors_m: dict[str, list[float]]) -> float:
    """cm: the median over recordings of each recording's median error (errors in m; NaN skipped)."""
    per = [np.nanmedian(v) for v in errors_m.values() if np.any(np.isfinite(v))]
    return float(np.median(per) * 100.0) if per else float("nan")


def joints_to_score(joints_m: np.ndarray, dof: int) -> np.ndarray:
    """(dof, 3) joints to score against a robot of ``dof`` joints: a predicted robot with fewer joints is
    padded with NaN (skipped by the medians), one with more cut."""
    joints_m = np.asarray(joints_m, float)[:dof]
    return np.vstack([joints_m, np.full((dof - len(joints_m), 3), np.nan)])


def choose_candidate(table: list[dict]) -> dict:
    """The row of ``RULE`` (rows in ``CANDIDATES`` order; rows without a mask IoU compare as equal on it)."""
    lowest = min(round(r["joint_median_cm"], 2) for r in table)
    close = [(k, r) for k, r in enumerate(table) if round(r["joint_median_cm"], 2) <= lowest * (1 + JOINT_TOLERANCE)]
    return min(close, key=lambda kr: (-round(kr[1].get("mask_iou_mean", 0.0), 3), kr[0]))[1]


def choose_inference(checkpoint: Path, dataset: Path, recordings: int = 30, max_images: int = 300,
                     candidates=CANDIDATES, progress=None) -> InferenceChoice:
    """The settings for the model in ``checkpoint`` (run folder or .pt) chosen on its validation images in
    ``dataset`` (the dataset it trained on; module docstring). ``progress(done, total)`` counts passes."""
    from armsight.labeler.errors import InputError

    from .checkpoint import load_run
    from .data import image_contexts, load_datasets
    from .mask_threshold import model_mask_threshold, robot_mask, spread, validation_items
    from .metrics import mask_iou_accuracy
    from .pipeline import lift, mixed_stages, network_keypoints

    model, meta = load_run(checkpoint)
    if getattr(model, "arch", "m18") != "keypoint":
        raise InputError("the test-time flip and stage mix are keypoint-arch settings (this is the paper's m18 "
                         "network)", path=Path(checkpoint))
    data = load_datasets([str(dataset)])
    contexts = image_contexts(data)
    indices, protocol = validation_items(meta, data, recordings, Path(dataset))
    indices = spread(indices, max_images)
    cfg, threshold = model.config, model_mask_threshold(model)
    flips = list(dict.fromkeys(f for f, _ in candidates))
    rows = {c: {"joints": {}, "base": {}, "joints_network": {}, "base_network": {}, "iou": [], "type": []}
            for c in candidates}
    done, before = 0, (cfg.test_time_flip, cfg.stage_mix)
    try:
        for flip in flips:
            cfg.test_time_flip, cfg.stage_mix = flip, 0.0
            for i in indices:
                it, cam = data.items[i], contexts[i].camera
                s = it.sample
                net = network_keypoints(model, it.dataset.load_rgb(s), cam)
                iou, _ = mask_iou_accuracy(robot_mask(net.mask_prob, threshold), it.dataset.load_mask(s) > 0)
                for c in (c for c in candidates if c[0] == flip):
                    mixed = replace(net, used=mixed_stages(net.first, net.used, c[1])) if net.stages == 2 else net
                    r = rows[c]
                    for suffix, fit in (("", True), ("_network", False)):
                        est = lift(mixed, cam, None, fit=fit)
                        joints = joints_to_score(est.joints_camera_m, len(s.joints_camera_m))
                        r["joints" + suffix].setdefault(data.recordings[i], []).extend(
                            np.linalg.norm(joints - np.asarray(s.joints_camera_m), axis=1))
                        r["base" + suffix].setdefault(data.recordings[i], []).append(
                            float(np.linalg.norm(est.base_camera_m - np.asarray(s.base_camera_m))))
                    r["iou"].append(iou)
                    r["type"].append(net.robot == s.robot)
                done += 1
                if progress:
                    progress(done, len(flips) * len(indices))
    finally:
        cfg.test_time_flip, cfg.stage_mix = before
    table = [{"test_time_flip": f, "stage_mix": m, "joint_median_cm": median_over_recordings(rows[(f, m)]["joints"]),
              "base_median_cm": median_over_recordings(rows[(f, m)]["base"]),
              "joint_median_cm_network": median_over_recordings(rows[(f, m)]["joints_network"]),
              "base_median_cm_network": median_over_recordings(rows[(f, m)]["base_network"]),
              "mask_iou_mean": float(np.mean(rows[(f, m)]["iou"])),
              "type_accuracy": float(np.mean(rows[(f, m)]["type"]))} for f, m in candidates]
    best = choose_candidate(table)
    return InferenceChoice(bool(best["test_time_flip"]), float(best["stage_mix"]), table, len(indices),
                           len({data.recordings[i] for i in indices}), protocol, str(dataset))


def write_inference_choice(checkpoint: Path, choice: InferenceChoice) -> Path:
    """Set the choice's ``test_time_flip`` and ``stage_mix`` in the checkpoint's model config and keep the
    choice in its meta (``inference_choice``), atomically; returns the file written."""
    from .checkpoint import write_model_settings

    return write_model_settings(checkpoint, {"test_time_flip": choice.test_time_flip,
                                             "stage_mix": choice.stage_mix},
                                "inference_choice", choice.to_json(), "the test-time flip and stage mix")
