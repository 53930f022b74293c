"""Evaluation figures, per image and aggregated: mask IoU and pixel accuracy, robot-type accuracy, 3D joint
and base errors (split into depth and lateral), ADD and its AUC, 2D keypoint error, PCK and its AUC; the
predict-the-mean baseline scored with the same functions; medians over recordings with bootstrap intervals.

- Mask: the predicted class of a pixel is probability >= 0.5. IoU = |pred & true| / |pred | true| per image
  (1 when both are empty); pixel accuracy is the paper's fraction of matching pixels, beside the accuracy an
  all-background mask scores on the same image (the share of background pixels).
- 3D errors: Euclidean distance per joint (the robot's own joints, padding left out) and for the base;
  depth error |z_pred - z_true| along the camera's optical axis, lateral error sqrt(dx^2 + dy^2) across it.
- ADD: per image the mean of its joint errors, as DREAM uses it for keypoints; its AUC is DREAM's: the
  fraction of images with ADD <= t integrated (trapezoid) over t in [0, 10 cm) in steps of 0.01 mm (DREAM's
  1e-5 m), divided by 10 cm.
- 2D: the predicted 3D base and joints projected through the sample's camera (with distortion) against the
  labelled ``base_px`` / ``joints_px``, only keypoints labelled in frame. PCK@t is the fraction within t px;
  the 2D AUC is DREAM's: fraction with error < t integrated over t in [0, 20 px) in 0.01 px steps, divided
  by 20 px, over all in-frame keypoints (a prediction behind the camera counts as a miss).
- Aggregates pool the images (or keypoints) of a set; across recordings, the figure of each recording is
  computed first and the median taken over recordings, with a percentile bootstrap interval.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import torch

from armsight.labeler.camera import CameraIntrinsics, project_points

from ..data.baseline import Baseline, ImageContext
from ..inference.masks import mask_iou
from ..networks.losses import TERMS, LossWeights, multi_objective_loss

ADD_AUC_THRESHOLD_MM = 100.0   # 0-10 cm, as DREAM
ADD_AUC_STEP_MM = 0.01         # DREAM's 1e-5 m
KEYPOINT_AUC_THRESHOLD_PX = 20.0
KEYPOINT_AUC_STEP_PX = 0.01
PCK_THRESHOLDS_PX = (5, 10, 20)
DISTANCE_BIN_EDGES_M = (0.0, 1.5, 2.5, 3.5, float("inf"))
BOOTSTRAP_RESAMPLES = 2000


# The figures reported for the model and the baseline alike, in report order (mask IoU leads).
FIGURES: dict[str, str] = {
    "mask_iou": "mask IoU",
    "mask_pixel_accuracy": "mask pixel accuracy",
    "empty_mask_pixel_accuracy": "pixel accuracy of an empty mask (reference)",
    "type_accuracy": "robot type accuracy",
    "joint_error_median_cm": "joint error median (cm)",
    "joint_depth_error_median_cm": "joint depth error median (cm)",
    "joint_lateral_error_median_cm": "joint lateral error median (cm)",
    "base_error_median_cm": "base error median (cm)",
    "base_depth_error_median_cm": "base depth error median (cm)",
    "base_lateral_error_median_cm": "base lateral error median (cm)",
    "add_median_mm": "ADD median (mm)",
    "add_auc_0_10cm": "ADD AUC (0-10 cm)",
    "keypoint_error_median_px": "2D keypoint error median (px)",
    "pck_5px": "PCK @ 5 px",
    "pck_10px": "PCK @ 10 px",
    "pck_20px": "PCK @ 20 px",
    "keypoint_auc_0_20px": "2D keypoint AUC (0-20 px)",
}
PERCENT_FIGURES = {"mask_pixel_accuracy", "empty_mask_pixel_accuracy", "type_accuracy", "pck_5px", "pck_10px",
                   "pck_20px"}

PAPER_TABLE_II = {  # Miseikis et al., Table II: full training on UR, transfer to the iiwa
    "full": {"mask_pixel_accuracy": 0.98, "type_accuracy": 0.983, "joint_error_median_cm": 2.46,
             "base_error_median_cm": 2.13, "forward_ms": 13.5},
    "transfer": {"mask_pixel_accuracy": 0.973, "type_accuracy": None, "joint_error_median_cm": 2.87,
                 "base_error_median_cm": 2.02, "forward_ms": 13.5},
}



# ---------------------------------------------------------------- pure figures

def auc(values: np.ndarray, threshold: float, step: float, strict: bool = False) -> float:
    """Area under the curve 'fraction of values <= t' (``strict``: < t) over t in [0, threshold), in 0..1."""
    values = np.sort(np.asarray(values, dtype=float))
    if values.size == 0:
        return float("nan")
    thresholds = np.arange(0.0, threshold, step)
    fraction = np.searchsorted(values, thresholds, side="left" if strict else "right") / values.size
    return float(np.trapezoid(fraction, dx=step) / threshold)


def add_auc(add_mm: np.ndarray, threshold_mm: float = ADD_AUC_THRESHOLD_MM, step_mm: float = ADD_AUC_STEP_MM) -> float:
    """Area under the ADD accuracy curve over [0, threshold) (DREAM's definition), in 0..1."""
    return auc(add_mm, threshold_mm, step_mm)


def keypoint_auc(errors_px: np.ndarray, threshold_px: float = KEYPOINT_AUC_THRESHOLD_PX,
                 step_px: float = KEYPOINT_AUC_STEP_PX) -> float:
    """DREAM's 2D keypoint AUC over [0, threshold) px (errors < t count), in 0..1."""
    return auc(errors_px, threshold_px, step_px, strict=True)


def pck(errors_px: np.ndarray, threshold_px: float) -> float:
    """Fraction of keypoints within ``threshold_px`` (NaN without keypoints)."""
    errors_px = np.asarray(errors_px, dtype=float)
    return float(np.mean(errors_px <= threshold_px)) if errors_px.size else float("nan")


def mask_scores(mask_logits: torch.Tensor, mask_true: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Per image (pixel accuracy, IoU) of (B, H, W) logits against a 0/1 mask."""
    pred = mask_logits >= 0.0
    true = mask_true >= 0.5
    accuracy = (pred == true).float().flatten(1).mean(1)
    inter = (pred & true).flatten(1).sum(1).float()
    union = (pred | true).flatten(1).sum(1).float()
    iou = torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))
    return accuracy.cpu().numpy(), iou.cpu().numpy()


def mask_iou_accuracy(pred: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    """(IoU, pixel accuracy) of two boolean masks of one image (IoU 1 when both are empty)."""
    return mask_iou(pred, true), float(np.mean(pred == true))


def depth_lateral_errors(pred_camera_m: np.ndarray, true_camera_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(|dz|, sqrt(dx^2 + dy^2)) of camera-frame points (..., 3), m: along and across the optical axis."""
    d = np.asarray(pred_camera_m, float) - np.asarray(true_camera_m, float)
    return np.abs(d[..., 2]), np.hypot(d[..., 0], d[..., 1])


def keypoint_errors_px(camera: CameraIntrinsics, points_camera_m: np.ndarray, keypoints_px: np.ndarray) -> np.ndarray:
    """Pixel distance of projected camera-frame points (N, 3) to labelled pixels (N, 2).

    NaN where the label is NaN (not in frame); inf where the predicted point lies behind the camera.
    """
    labels = np.asarray(keypoints_px, float).reshape(-1, 2)
    uv = project_points(camera, points_camera_m)
    err = np.linalg.norm(uv - labels, axis=1)
    labelled = np.all(np.isfinite(labels), axis=1)
    err[labelled & ~np.all(np.isfinite(uv), axis=1)] = np.inf
    err[~labelled] = np.nan
    return err


def distance_bin(base_camera_m: np.ndarray, edges_m: tuple[float, ...] = DISTANCE_BIN_EDGES_M) -> str:
    """Label of the bin of the base's distance from the camera, e.g. '1.5-2.5 m' or '>= 3.5 m'."""
    d = float(np.linalg.norm(base_camera_m))
    for lo, hi in zip(edges_m[:-1], edges_m[1:]):
        if lo <= d < hi:
            return distance_bin_label(lo, hi)
    return distance_bin_label(edges_m[-2], edges_m[-1])


def distance_bin_label(lo: float, hi: float) -> str:
    return f">= {lo:g} m" if np.isinf(hi) else f"{lo:g}-{hi:g} m"


DISTANCE_BINS = [distance_bin_label(lo, hi) for lo, hi in zip(DISTANCE_BIN_EDGES_M[:-1], DISTANCE_BIN_EDGES_M[1:])]


def bootstrap_median_ci(values, n: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> tuple[float, float, float]:
    """(median, 2.5th, 97.5th percentile) of the median of ``values`` resampled with replacement ``n`` times
    (seeded percentile bootstrap). NaN values are left out; NaN for none."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return float("nan"), float("nan"), float("nan")
    draws = np.random.default_rng(seed).integers(0, v.size, (n, v.size))
    medians = np.median(v[draws], axis=1)
    lo, hi = np.percentile(medians, [2.5, 97.5])
    return float(np.median(v)), float(lo), float(hi)


# ---------------------------------------------------------------- per image records

@dataclass
class ImageScores:
    """One image's figures (of the model or of the baseline). Errors in m; NaN where a figure does not apply."""

    index: int
    robot: str
    mask_iou: float
    mask_accuracy: float
    empty_mask_accuracy: float
    type_correct: bool
    joint_errors_m: np.ndarray           # (J,) the robot's own joints
    joint_depth_errors_m: np.ndarray
    joint_lateral_errors_m: np.ndarray
    base_error_m: float
    base_depth_error_m: float
    base_lateral_error_m: float
    distance_bin: str
    keypoint_errors_px: np.ndarray | None = None   # (1 + J,) base then joints; None without a camera
    recording: str = ""
    camera_model: str = ""

    @property
    def add_m(self) -> float:
        return float(np.mean(self.joint_errors_m))


def score_image(joints_pred_m: np.ndarray, base_pred_m: np.ndarray, mask_pred: np.ndarray, type_pred: str,
                joints_true_m: np.ndarray, base_true_m: np.ndarray, mask_true: np.ndarray, robot: str,
                context: ImageContext | None = None, index: int = -1) -> ImageScores:
    """Every figure of one image from a prediction (joints (J, 3), base (3,) in the camera frame, boolean
    mask, robot name) and its labels; ``context`` adds the 2D figures and the groups."""
    joints_pred_m = np.asarray(joints_pred_m, float)
    joints_true_m = np.asarray(joints_true_m, float)
    base_pred_m, base_true_m = np.asarray(base_pred_m, float), np.asarray(base_true_m, float)
    iou, accuracy = mask_iou_accuracy(mask_pred, mask_true)
    j_depth, j_lateral = depth_lateral_errors(joints_pred_m, joints_true_m)
    b_depth, b_lateral = depth_lateral_errors(base_pred_m, base_true_m)
    kp = None
    if context is not None:
        kp = keypoint_errors_px(context.camera, np.vstack([base_pred_m[None], joints_pred_m]), context.keypoints_px)
    return ImageScores(index, robot, iou, accuracy, float(np.mean(~mask_true)), type_pred == robot,
                       np.linalg.norm(joints_pred_m - joints_true_m, axis=-1), j_depth, j_lateral,
                       float(np.linalg.norm(base_pred_m - base_true_m)), float(b_depth), float(b_lateral),
                       distance_bin(base_true_m), kp, context.recording if context else "",
                       context.camera_model if context else "")


def _median_cm(values_m) -> float:
    """Median (cm) counting a value the prediction has none for (NaN: a joint without a 3D position) as a
    miss, an infinite error, rather than leaving it out (which would flatter a model that fails often)."""
    v = np.asarray(values_m, float)
    return float(np.median(np.where(np.isnan(v), np.inf, v)) * 100.0) if v.size else float("nan")


def _finite_mean(values) -> float:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(np.mean(v)) if v.size else float("nan")


def summarise(scores: list[ImageScores], robots: list[str] | None = None) -> dict:
    """The aggregate figures of a set of images (pooled), errors in cm / mm / px as named."""
    if not scores:
        return {"images": 0}
    joint_m = np.concatenate([s.joint_errors_m for s in scores])
    add_mm = np.array([s.add_m for s in scores]) * 1000.0
    base_m = np.array([s.base_error_m for s in scores])
    out = {
        "images": len(scores),
        "mask_iou": float(np.mean([s.mask_iou for s in scores])),
        "mask_pixel_accuracy": float(np.mean([s.mask_accuracy for s in scores])),
        "empty_mask_pixel_accuracy": float(np.mean([s.empty_mask_accuracy for s in scores])),
        "type_accuracy": float(np.mean([s.type_correct for s in scores])),
        "joint_error_median_cm": _median_cm(joint_m),
        "joint_error_mean_cm": _finite_mean(joint_m) * 100.0,       # over the joints with a position
        "joints_without_position": int(np.sum(np.isnan(joint_m))),
        "joint_depth_error_median_cm": _median_cm(np.concatenate([s.joint_depth_errors_m for s in scores])),
        "joint_lateral_error_median_cm": _median_cm(np.concatenate([s.joint_lateral_errors_m for s in scores])),
        "base_error_median_cm": _median_cm(base_m),
        "base_error_mean_cm": _finite_mean(base_m) * 100.0,
        "base_depth_error_median_cm": _median_cm([s.base_depth_error_m for s in scores]),
        "base_lateral_error_median_cm": _median_cm([s.base_lateral_error_m for s in scores]),
        "add_mean_mm": _finite_mean(add_mm),
        "add_median_mm": float(np.median(np.where(np.isnan(add_mm), np.inf, add_mm))),
        "add_auc_0_10cm": add_auc(add_mm),
    }
    out["add_auc_0_100mm"] = out["add_auc_0_10cm"]   # the same figure under its earlier name
    with_kp = [s.keypoint_errors_px for s in scores if s.keypoint_errors_px is not None]
    if with_kp:
        kp = np.concatenate(with_kp)
        kp = kp[~np.isnan(kp)]
        base_kp = np.array([e[0] for e in with_kp])
        joint_kp = np.concatenate([e[1:] for e in with_kp])
        out["keypoints_in_frame"] = int(kp.size)
        out["keypoint_error_median_px"] = float(np.median(kp)) if kp.size else float("nan")
        out["base_keypoint_error_median_px"] = float(np.nanmedian(base_kp)) if np.any(~np.isnan(base_kp)) \
            else float("nan")
        out["joint_keypoint_error_median_px"] = float(np.nanmedian(joint_kp)) if np.any(~np.isnan(joint_kp)) \
            else float("nan")
        for t in PCK_THRESHOLDS_PX:
            out[f"pck_{t}px"] = pck(kp, t)
        out["keypoint_auc_0_20px"] = keypoint_auc(kp)
    out["joint_error_per_joint"] = per_joint_errors(scores, robots)
    return out


def per_joint_errors(scores: list[ImageScores], robots: list[str] | None = None) -> dict:
    """Per robot and joint: median and mean 3D error, median depth and lateral error (cm)."""
    by_robot: dict[str, list[ImageScores]] = defaultdict(list)
    for s in scores:
        by_robot[s.robot].append(s)
    order = [r for r in (robots or []) if r in by_robot] + sorted(set(by_robot) - set(robots or []))
    out = {}
    for robot in order:
        e = np.stack([s.joint_errors_m for s in by_robot[robot]]) * 100.0
        d = np.stack([s.joint_depth_errors_m for s in by_robot[robot]]) * 100.0
        lat = np.stack([s.joint_lateral_errors_m for s in by_robot[robot]]) * 100.0
        out[robot] = {"median_cm": np.median(e, 0).tolist(), "mean_cm": e.mean(0).tolist(),
                      "depth_median_cm": np.median(d, 0).tolist(), "lateral_median_cm": np.median(lat, 0).tolist()}
    return out


def figures_of(summary: dict) -> dict[str, float]:
    """The FIGURES of a summary (those it has), plus the image count."""
    return {"images": summary.get("images", 0), **{k: summary[k] for k in FIGURES if k in summary}}


def grouped(model: list[ImageScores], baseline: list[ImageScores], key) -> list[dict]:
    """Per value of ``key(scores)`` (in first-seen order): images, model figures, baseline figures."""
    groups: dict[str, list[int]] = {}
    for i, s in enumerate(model):
        groups.setdefault(key(s), []).append(i)
    return [{"group": g, "images": len(idx), "model": figures_of(summarise([model[i] for i in idx])),
             "baseline": figures_of(summarise([baseline[i] for i in idx])) if baseline else {}}
            for g, idx in groups.items()]


def across_recordings(per_recording: list[dict], seed: int = 0) -> dict:
    """Median over recordings of each per-recording figure with its 95 % bootstrap interval, model and
    baseline: {"recordings": n, "model": {figure: {"median", "ci95"}}, "baseline": {...}}."""
    out: dict = {"recordings": len(per_recording), "resamples": BOOTSTRAP_RESAMPLES, "seed": seed}
    for side in ("model", "baseline"):
        figs: dict[str, dict] = {}
        for k in FIGURES:
            values = [r[side][k] for r in per_recording if k in r.get(side, {})]
            if values:
                med, lo, hi = bootstrap_median_ci(values, seed=seed)
                figs[k] = {"median": med, "ci95": [lo, hi]}
        out[side] = figs
    return out


# ---------------------------------------------------------------- the accumulator

class Accumulator:
    """Collects losses and per-image figures batch by batch; ``summary()`` gives the aggregate. Used by
    validation and ``evaluate`` alike. ``contexts[index]`` (by dataset index) adds the 2D figures and
    groups; ``baseline`` scores the predict-the-mean baseline on the same images."""

    def __init__(self, robots: list[str], weights: LossWeights | None = None, keep_predictions: bool = False,
                 contexts: list[ImageContext] | None = None, baseline: Baseline | None = None):
        self.robots = robots
        self.weights = weights or LossWeights()
        self.keep = keep_predictions
        self.contexts = contexts
        self.baseline = baseline
        self.loss_sums: dict[str, float] = defaultdict(float)
        self.n = 0
        self.scores: list[ImageScores] = []
        self.baseline_scores: list[ImageScores] = []
        self.type_pred: list[int] = []
        self.type_true: list[int] = []
        self.predictions: list[dict] = []

    def add(self, outputs, batch: dict) -> dict[str, torch.Tensor]:
        terms = multi_objective_loss(outputs, batch, self.weights)
        b = batch["type"].shape[0]
        for k, v in terms.items():
            self.loss_sums[k] += float(v) * b
        self.n += b
        mask_logits, joints, base, type_logits = (o.detach().cpu() for o in outputs)
        mask_pred = (mask_logits >= 0.0).numpy()
        mask_true = (batch["mask"].cpu() >= 0.5).numpy()
        joints_true, base_true = batch["joints"].cpu().numpy(), batch["base"].cpu().numpy()
        valid = batch["joint_valid"].cpu().numpy() > 0.5
        types = batch["type"].cpu().tolist()
        pred_types = type_logits.argmax(1).tolist()
        for i, index in enumerate(batch["index"].cpu().tolist()):
            robot, v = self.robots[types[i]], valid[i]
            context = self.contexts[index] if self.contexts is not None else None
            self.scores.append(score_image(joints[i].numpy()[v], base[i].numpy(), mask_pred[i],
                                           self.robots[pred_types[i]], joints_true[i][v], base_true[i],
                                           mask_true[i], robot, context, index))
            if self.baseline is not None:
                bj, bb, bm, bt = self.baseline.predict(robot, int(v.sum()), mask_true[i].shape)
                self.baseline_scores.append(score_image(bj, bb, bm, bt, joints_true[i][v], base_true[i],
                                                        mask_true[i], robot, context, index))
            if self.keep:
                self.predictions.append({"index": index, "joints_camera_m": joints[i].numpy(),
                                         "base_camera_m": base[i].numpy(), "type": pred_types[i]})
        self.type_pred += pred_types
        self.type_true += types
        return terms

    # views the plots and per-image records read
    @property
    def indices(self) -> list[int]:
        return [s.index for s in self.scores]

    @property
    def joint_errors_m(self) -> list[np.ndarray]:
        return [s.joint_errors_m for s in self.scores]

    @property
    def base_errors_m(self) -> list[float]:
        return [s.base_error_m for s in self.scores]

    @property
    def mask_iou(self) -> list[float]:
        return [s.mask_iou for s in self.scores]

    @property
    def mask_accuracy(self) -> list[float]:
        return [s.mask_accuracy for s in self.scores]

    def add_mm(self) -> np.ndarray:
        return np.array([s.add_m * 1000.0 for s in self.scores])

    def losses(self) -> dict[str, float]:
        return {k: v / max(self.n, 1) for k, v in self.loss_sums.items()}

    def summary(self) -> dict:
        """Every figure of the model over the images seen, as plain numbers (errors in cm, mm, px as named)."""
        if self.n == 0:
            return {"images": 0}
        return {"images": self.n, "losses": self.losses(), **summarise(self.scores, self.robots)}

    def baseline_summary(self) -> dict:
        return summarise(self.baseline_scores, self.robots) if self.baseline_scores else {}


def loss_row(prefix: str, losses: dict[str, float]) -> dict[str, float]:
    return {f"{prefix}_{k}": losses.get(k, float("nan")) for k in ("total", *TERMS)}


def true_T_camera_base(model, q: np.ndarray, base_m, joints_m) -> np.ndarray:
    """The sample's true ``T_camera_base``: FK(q) fitted onto its true camera-frame keypoints (exact labels)."""
    from ..inference.lifting import initial_pose_from_points

    return initial_pose_from_points(model, np.vstack([base_m, joints_m]), q)
