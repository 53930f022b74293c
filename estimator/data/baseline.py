"""The predict-the-mean baseline every figure is reported beside, the per-image context the 2D and grouped
figures need, and the labels that say which protocol a figure comes from (held-out recordings or not)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch

from armsight.labeler.camera import CameraIntrinsics

TRAINING_MEAN = "training mean"
TEST_SET_MEAN = "test-set mean (optimistic baseline: it knows the test set)"
HELD_OUT = "held-out recordings"
NOT_HELD_OUT = "includes training recordings (NOT held-out)"
FRAME_SPLIT = "frames of the training recordings (not held-out)"
UNKNOWN = "unknown"


@dataclass(frozen=True)
class ImageContext:
    """What the 2D and grouped figures need beyond the batch tensors: the sample's recording, camera model,
    camera, and labelled base + joint pixels ((1 + J, 2), NaN where not in frame)."""

    recording: str
    camera_model: str
    camera: CameraIntrinsics
    keypoints_px: np.ndarray


@dataclass
class Baseline:
    """Predict-the-mean: the mean joint and base positions (camera frame, m) and the per-pixel mean mask (0..1
    at the model's input size) of the samples it was computed from, and their majority robot type. It
    predicts the same for every image: the means over all its samples (key ``"*"``: joint k averaged over the
    samples whose robot has a joint k), without knowing which robot an image shows (per-robot means would
    let it read the label, and with one test recording per robot a test-set mean would know each
    recording's answer). Per-robot means are kept for reference."""

    source: str
    majority_robot: str
    joints_camera_m: dict[str, np.ndarray]
    base_camera_m: dict[str, np.ndarray]
    mask_mean: dict[str, np.ndarray]
    samples: dict[str, int] = field(default_factory=dict)

    def predict(self, robot: str, dof: int, mask_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """(joints (dof, 3), base (3,), boolean mask at ``mask_hw``, robot type) it predicts for any image."""
        key = "*"
        joints = np.asarray(self.joints_camera_m[key], float)[:dof]
        mean = np.asarray(self.mask_mean[key], np.float32)
        if mean.shape != tuple(mask_hw):
            mean = cv2.resize(mean, (mask_hw[1], mask_hw[0]), interpolation=cv2.INTER_AREA)
        return joints, np.asarray(self.base_camera_m[key], float), mean >= 0.5, self.majority_robot

    def to_state(self) -> dict:
        """Plain lists and float16 tensors (``torch.load(weights_only=True)`` reads them)."""
        return {"source": self.source, "majority_robot": self.majority_robot, "samples": dict(self.samples),
                "joints_camera_m": {k: np.asarray(v, float).tolist() for k, v in self.joints_camera_m.items()},
                "base_camera_m": {k: np.asarray(v, float).tolist() for k, v in self.base_camera_m.items()},
                "mask_mean": {k: torch.from_numpy(np.asarray(v, np.float32)).to(torch.float16)
                              for k, v in self.mask_mean.items()}}

    @classmethod
    def from_state(cls, state: dict) -> "Baseline":
        return cls(state["source"], state["majority_robot"],
                   {k: np.asarray(v, float) for k, v in state["joints_camera_m"].items()},
                   {k: np.asarray(v, float) for k, v in state["base_camera_m"].items()},
                   {k: (v.float().numpy() if isinstance(v, torch.Tensor) else np.asarray(v, np.float32))
                    for k, v in state["mask_mean"].items()},
                   dict(state.get("samples") or {}))

    def describe(self) -> dict:
        """JSON-safe summary (means, not the masks) for config.json and metrics.json."""
        return {"source": self.source, "majority_robot": self.majority_robot, "samples": dict(self.samples),
                "joints_camera_m": {k: np.asarray(v, float).tolist() for k, v in self.joints_camera_m.items()},
                "base_camera_m": {k: np.asarray(v, float).tolist() for k, v in self.base_camera_m.items()},
                "mask_mean_size_hw": {k: list(np.shape(v)) for k, v in self.mask_mean.items()},
                "mask_mean_fraction": {k: float(np.mean(v)) for k, v in self.mask_mean.items()}}


def mean_baseline(samples, n_joints: int, source: str, robot_order: list[str] | None = None) -> Baseline:
    """A Baseline from an iterable of per-sample labels (robot, joints (J_r, 3) m, base (3,) m, boolean mask
    (H, W)), accumulated as running sums. The majority robot breaks ties by ``robot_order`` (the model's
    class order), else by name."""
    n: dict[str, int] = defaultdict(int)
    j_sum: dict[str, np.ndarray] = {}
    b_sum: dict[str, np.ndarray] = {}
    m_sum: dict[str, np.ndarray] = {}
    for robot, joints, base, mask in samples:
        joints = np.asarray(joints, float)
        for key in (robot, "*"):
            if key not in m_sum:
                j_sum[key] = np.zeros((n_joints if key == "*" else len(joints), 3))
                b_sum[key], m_sum[key] = np.zeros(3), np.zeros(np.shape(mask))
            j_sum[key][:len(joints)] += joints
            b_sum[key] += np.asarray(base, float)
            m_sum[key] += mask
        n[robot] += 1
        n["*"] += 1
    if not n:
        raise ValueError("a baseline needs at least one sample")
    counts_j = np.zeros((n_joints, 1))
    robots = [r for r in n if r != "*"]
    for r in robots:
        counts_j[:len(j_sum[r])] += n[r]
    order = list(robot_order or [])
    robots.sort(key=lambda r: (order.index(r) if r in order else len(order), r))
    majority = max(robots, key=lambda r: n[r])    # the first of the most frequent, in class order
    joints_mean = {r: j_sum[r] / n[r] for r in robots}
    joints_mean["*"] = j_sum["*"] / np.maximum(counts_j, 1)
    keys = robots + ["*"]
    return Baseline(source, majority, joints_mean, {k: b_sum[k] / n[k] for k in keys},
                    {k: (m_sum[k] / n[k]).astype(np.float32) for k in keys}, {k: n[k] for k in keys})
