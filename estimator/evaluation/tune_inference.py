"""Choose a keypoint model's test-time flip, stage mix and kinematic-fit depth weight on its validation
recordings, and keep them in the checkpoint.

Two inference settings of the keypoint arch cost no training and change every image-only figure:
``test_time_flip`` (each pass the mean of the image's and its mirror image's outputs, flip.py) and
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
are those the mask threshold is chosen on (tuning.validation_items: the checkpoint's first
validation recordings, or for a frame split its validation frames). Choose these before the mask threshold
(the flip changes the masks) and the gate.

Then, with the chosen flip and mix, the kinematic fit's weight on the network's depths
(``fit_depth_weight``, pipeline.lift): each of ``FIT_DEPTH_WEIGHTS`` fits the same keypoints again, and the
fit's default (the first, 0.3) is kept unless another weight's joint median is more than ``JOINT_TOLERANCE``
under the default's with its base median at most that much over it (then the lowest joint median of those).
The default stands unless validation says clearly otherwise because a choice inside the noise did harm: on
the shipped UR model's validation recordings 0.6 was 1.2 % under the default on joints and 3.9 % on the
base, and on its held-out recordings it took the kinematic fit's joint median from 18.34 to 20.60 cm (seen
camera models) and 17.00 to 19.72 cm (D455) (2026-12-23, `experiment re-evaluate`, README). The flip and mix
are scored at the default weight, so a re-tuning does not depend on the weight chosen before.

Measured on the shipped UR model's 30 first validation recordings (2026-12-22): the table the command
prints, kept in the checkpoint's meta (``inference_choice``) and in README.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..networks.keypoint_model import FIT_DEPTH_WEIGHT

CANDIDATES = ((False, 0.0), (True, 0.0), (False, 0.5), (True, 0.5))   # (test_time_flip, stage_mix)
JOINT_TOLERANCE = 0.02     # candidates this close (relative) to the lowest joint median are compared by mask IoU
RULE = ("the highest mean mask IoU (at 0.001) of the candidates whose joint median of the pipeline's kinematic fit "
        "(what predict writes) over the validation recordings is within 2 % of the lowest, then the first candidate")
FIT_DEPTH_WEIGHTS = (FIT_DEPTH_WEIGHT, 0.1, 0.6)   # the fit's weights on the network's depths; first the default
FIT_RULE = ("with the chosen flip and mix, the fit's default depth weight (the first) unless another's joint median is "
            "more than 2 % under the default's and its base median at most 2 % over it; of those, the lowest joint "
            "median (at 0.01 cm)")


@dataclass(frozen=True)
class InferenceChoice:
    """The chosen settings, the table (per candidate: joint and base median, cm, of the kinematic fit and of
    the network's keypoints; mask IoU mean at the model's threshold; type accuracy), the fit's table (per depth
    weight: the fit's joint and base median, cm, at the chosen flip and mix), the images and recordings used,
    their protocol and the dataset."""

    test_time_flip: bool
    stage_mix: float
    table: list[dict]
    images: int
    recordings: int
    protocol: str
    dataset: str
    rule: str = RULE
    fit_depth_weight: float = FIT_DEPTH_WEIGHTS[0]
    fit_table: list[dict] = field(default_factory=list)
    fit_rule: str = FIT_RULE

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


def choose_fit_depth_weight(table: list[dict]) -> dict:
    """The row of ``FIT_RULE`` (rows in ``FIT_DEPTH_WEIGHTS`` order, the default first)."""
    default = table[0]
    joint, base = round(default["joint_median_cm"], 2), round(default["base_median_cm"], 2)
    better = [r for r in table[1:] if round(r["joint_median_cm"], 2) < joint * (1 - JOINT_TOLERANCE)
              and round(r["base_median_cm"], 2) <= base * (1 + JOINT_TOLERANCE)]
    return min(better, key=lambda r: round(r["joint_median_cm"], 2)) if better else default


def _errors(rows: dict, recording: str, est, sample) -> None:
    """Add ``est``'s joint errors and base error (m) against ``sample``'s truth to ``rows`` under ``recording``."""
    truth = np.asarray(sample.joints_camera_m)
    joints = joints_to_score(est.joints_camera_m, len(truth))
    rows["joints"].setdefault(recording, []).extend(np.linalg.norm(joints - truth, axis=1))
    base_error = np.linalg.norm(est.base_camera_m - np.asarray(sample.base_camera_m))
    rows["base"].setdefault(recording, []).append(float(base_error))


def _light(net):
    """``net`` without its mask probabilities (what the fit does not read), to keep for the depth weights."""
    first = replace(net.first, mask_prob=None)
    used = first if net.used is net.first else replace(net.used, mask_prob=None)
    return replace(net, first=first, used=used)


def choose_inference(checkpoint: Path, dataset: Path, recordings: int = 30, max_images: int = 300,
                     candidates=CANDIDATES, progress=None, fit_depth_weights=FIT_DEPTH_WEIGHTS) -> InferenceChoice:
    """The settings for the model in ``checkpoint`` (run folder or .pt) chosen on its validation images in
    ``dataset`` (the dataset it trained on; module docstring). ``progress(done, total)`` counts passes."""
    from armsight.labeler.errors import InputError

    from ..data.datasets import image_contexts, load_datasets
    from ..inference.masks import model_mask_threshold, robot_mask
    from ..inference.pipeline import lift, mixed_stages, network_keypoints
    from ..networks.checkpoint import load_run
    from .metrics import mask_iou_accuracy
    from .tuning import spread, validation_items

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
    rows = {c: {"fit": {"joints": {}, "base": {}}, "network": {"joints": {}, "base": {}}, "iou": [], "type": []}
            for c in candidates}
    kept = {c: [] for c in candidates}          # (item, light net) for the depth weights, per candidate
    weights = (FIT_DEPTH_WEIGHTS[0],) + tuple(w for w in fit_depth_weights if w != FIT_DEPTH_WEIGHTS[0])
    total = (len(flips) + len(weights) - 1) * len(indices)      # network passes, then fits per weight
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
                    mixed = replace(mixed, fit_depth_weight=weights[0])    # the candidates at the fit's default
                    r = rows[c]
                    for name, fit in (("fit", True), ("network", False)):
                        _errors(r[name], data.recordings[i], lift(mixed, cam, None, fit=fit), s)
                    r["iou"].append(iou)
                    r["type"].append(net.robot == s.robot)
                    kept[c].append((i, _light(mixed)))
                done += 1
                if progress:
                    progress(done, total)
    finally:
        cfg.test_time_flip, cfg.stage_mix = before
    table = [{"test_time_flip": c[0], "stage_mix": c[1],
              "joint_median_cm": median_over_recordings(rows[c]["fit"]["joints"]),
              "base_median_cm": median_over_recordings(rows[c]["fit"]["base"]),
              "joint_median_cm_network": median_over_recordings(rows[c]["network"]["joints"]),
              "base_median_cm_network": median_over_recordings(rows[c]["network"]["base"]),
              "mask_iou_mean": float(np.mean(rows[c]["iou"])),
              "type_accuracy": float(np.mean(rows[c]["type"]))} for c in candidates]
    best = choose_candidate(table)
    chosen = (best["test_time_flip"], best["stage_mix"])
    fit_table = [{"fit_depth_weight": weights[0], "joint_median_cm": best["joint_median_cm"],
                  "base_median_cm": best["base_median_cm"]}]
    for w in weights[1:]:
        errs = {"joints": {}, "base": {}}
        for i, light in kept[chosen]:
            _errors(errs, data.recordings[i], lift(replace(light, fit_depth_weight=w), contexts[i].camera, None),
                    data.items[i].sample)
            done += 1
            if progress:
                progress(done, total)
        fit_table.append({"fit_depth_weight": w, "joint_median_cm": median_over_recordings(errs["joints"]),
                          "base_median_cm": median_over_recordings(errs["base"])})
    fit = choose_fit_depth_weight(fit_table)
    return InferenceChoice(bool(chosen[0]), float(chosen[1]), table, len(indices),
                           len({data.recordings[i] for i in indices}), protocol, str(dataset),
                           fit_depth_weight=float(fit["fit_depth_weight"]), fit_table=fit_table)


def write_inference_choice(checkpoint: Path, choice: InferenceChoice) -> Path:
    """Set the choice's ``test_time_flip``, ``stage_mix`` and ``fit_depth_weight`` in the checkpoint's model
    config and keep the choice in its meta (``inference_choice``), atomically; returns the file written."""
    from ..networks.checkpoint import write_model_settings

    return write_model_settings(checkpoint, {"test_time_flip": choice.test_time_flip,
                                             "stage_mix": choice.stage_mix,
                                             "fit_depth_weight": choice.fit_depth_weight},
                                "inference_choice", choice.to_json(), "the inference settings")
