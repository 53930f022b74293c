"""Refine a fixed camera's ``T_camera_base`` by aligning the rendered robot to the network's masks.

With joint readings, the robot's silhouette in each frame is known up to ``T_camera_base``: render it (the
robot's meshes at FK(q), ``labeler.render.RobotRenderer``) and compare it with the network's predicted mask.
The silhouette's size pins the distance that the keypoints leave loose (their errors shrink the skeleton, so
keypoint fits put the robot too far), and its outline pins the rotation. The cost is the mean IoU over the
frames between the rendered and the predicted masks; Nelder-Mead over a 6-DoF correction of the start pose
(rotation vector, then translation, in the camera frame) maximises it. The refinement is kept only when it
raises the mean IoU; it cannot tell a wrong predicted mask from a wrong pose, so a recording whose masks are
poor can be made worse (measured on held-out recordings: README).

Rendering runs at ``scale`` of the camera's resolution (masks resampled to it) on at most ``max_frames``
frames spread over the recording, so a refinement costs ``max_evaluations x frames`` renders.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.transforms import make_transform

STEP_ROTATION_RAD = 0.02       # the start simplex: +-1.1 deg about each camera axis
STEP_TRANSLATION_M = (0.03, 0.03, 0.05)   # and 3 / 3 / 5 cm (depth is the loosest)


@dataclass(frozen=True)
class SilhouetteResult:
    """The refined pose (or the start, when ``kept`` is False), the mean IoU before and after, the
    evaluations used and the frames (indices into the inputs) that took part."""

    T_camera_base: np.ndarray
    kept: bool
    iou_before: float
    iou_after: float
    evaluations: int
    frames: tuple[int, ...]


def spread_frames(n: int, max_frames: int) -> list[int]:
    """Indices of at most ``max_frames`` of ``n`` frames, evenly spread (all of them when n <= max_frames)."""
    if n <= max_frames:
        return list(range(n))
    return sorted({int(round(i)) for i in np.linspace(0, n - 1, max_frames)})


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two boolean masks (0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0


def _correction(x: np.ndarray, T0: np.ndarray) -> np.ndarray:
    return make_transform(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:]) @ T0


def refine_by_silhouette(model: RobotModel, qs: list[np.ndarray], masks: list[np.ndarray],
                         camera: CameraIntrinsics, T_camera_base: np.ndarray, *, scale: float = 0.5,
                         mesh_set: str = "collision", max_frames: int = 10, max_evaluations: int = 200,
                         backend: str | None = None) -> SilhouetteResult:
    """Maximise the mean IoU between the robot rendered at FK(q) through ``T_camera_base`` and the predicted
    ``masks`` (bool or probability >= 0.5, each at ``camera``'s resolution), one pair per frame."""
    from armsight.labeler.render import RobotRenderer

    if len(qs) != len(masks):
        raise ValueError(f"{len(qs)} joint readings for {len(masks)} masks")
    picked = spread_frames(len(qs), max_frames)
    small = camera.scaled(scale) if scale != 1.0 else camera
    size = (small.width, small.height)
    targets = []
    for i in picked:
        m = np.asarray(masks[i])
        if m.shape != (camera.height, camera.width):
            raise ValueError(f"mask {i} is {m.shape[1]}x{m.shape[0]}, the camera {camera.width}x{camera.height}")
        targets.append(cv2.resize(m.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5)
    geometries = [model.fk(np.asarray(qs[i], float), mesh_set).T_base_geometries for i in picked]
    T0 = np.asarray(T_camera_base, float)
    renderer = RobotRenderer(model, small, mesh_set=mesh_set, backend=backend)
    evaluations = 0

    def mean_iou(x: np.ndarray) -> float:
        nonlocal evaluations
        evaluations += 1
        T = _correction(x, T0)
        return float(np.mean([mask_iou(renderer.render(T, g)[1], t) for g, t in zip(geometries, targets)]))

    try:
        before = mean_iou(np.zeros(6))
        steps = np.array([STEP_ROTATION_RAD] * 3 + list(STEP_TRANSLATION_M))
        simplex = np.vstack([np.zeros(6), np.diag(steps)])
        found = minimize(lambda x: -mean_iou(x), np.zeros(6), method="Nelder-Mead",
                         options={"initial_simplex": simplex, "maxfev": max_evaluations, "xatol": 1e-4,
                                  "fatol": 1e-4})
    finally:
        renderer.close()
    after = float(-found.fun)
    kept = after > before
    T = _correction(found.x, T0) if kept else T0
    return SilhouetteResult(T, kept, before, after if kept else before, evaluations, tuple(picked))
