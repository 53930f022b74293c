"""Overlays of predictions on the image, as the paper's figure: true joints as green crosses, predicted joints
as red circles joined by lines, the base in magenta (true: cross, predicted: circle), the predicted mask
tinted blue and the true mask's outline in green."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from armsight.labeler.camera import CameraIntrinsics, project_points
from armsight.labeler.dataset import write_image

TRUE_JOINT_BGR = (0, 200, 0)
PRED_JOINT_BGR = (0, 0, 255)
BASE_BGR = (255, 0, 255)
MASK_RGB = np.array([40, 120, 255], np.float32)


def _cross(img, uv, color, size=6, thickness=2):
    u, v = int(round(uv[0])), int(round(uv[1]))
    cv2.line(img, (u - size, v - size), (u + size, v + size), color, thickness, cv2.LINE_AA)
    cv2.line(img, (u - size, v + size), (u + size, v - size), color, thickness, cv2.LINE_AA)

def _finite(uv) -> bool:
    return uv is not None and bool(np.all(np.isfinite(uv))) and abs(uv[0]) < 1e5 and abs(uv[1]) < 1e5

def project_to_image(camera: CameraIntrinsics, points_camera_m: np.ndarray, image_wh: tuple[int, int]) -> np.ndarray:
    """Pixels of camera-frame points in an image of ``image_wh`` (scaled if the camera's size differs)."""
    uv = project_points(camera, np.asarray(points_camera_m, float).reshape(-1, 3))
    sx, sy = image_wh[0] / camera.width, image_wh[1] / camera.height
    if (sx, sy) != (1.0, 1.0):
        uv = (uv + 0.5) * [sx, sy] - 0.5
    return uv

def draw_overlay(image_rgb: np.ndarray, camera: CameraIntrinsics, mask_prob: np.ndarray | None,
                 joints_pred_m: np.ndarray, base_pred_m: np.ndarray, joints_true_m: np.ndarray | None = None,
                 base_true_m: np.ndarray | None = None, caption: str = "", mask_threshold: float = 0.5,
                 mask_true: np.ndarray | None = None) -> np.ndarray:
    """BGR overlay: predicted mask (probability >= ``mask_threshold``) tinted, the true mask's outline (where
    given) in green, joints/base projected (true crosses, predicted circles)."""
    h, w = image_rgb.shape[:2]
    img = image_rgb.astype(np.float32)
    if mask_prob is not None:
        m = cv2.resize(mask_prob.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)[..., None]
        m = m >= mask_threshold
        img = np.where(m, 0.55 * img + 0.45 * MASK_RGB, img)
    out = cv2.cvtColor(img.clip(0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
    if mask_true is not None:
        true = cv2.resize(np.asarray(mask_true, np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(true, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, TRUE_JOINT_BGR, 1, cv2.LINE_AA)
    if joints_true_m is not None:
        for uv in project_to_image(camera, joints_true_m, (w, h)):
            if _finite(uv):
                _cross(out, uv, TRUE_JOINT_BGR)
    if base_true_m is not None:
        uv = project_to_image(camera, base_true_m, (w, h))[0]
        if _finite(uv):
            _cross(out, uv, BASE_BGR)
    pred_uv = project_to_image(camera, joints_pred_m, (w, h))
    for a, b in zip(pred_uv[:-1], pred_uv[1:]):
        if _finite(a) and _finite(b):
            cv2.line(out, tuple(int(round(x)) for x in a), tuple(int(round(x)) for x in b), PRED_JOINT_BGR, 1,
                     cv2.LINE_AA)
    for uv in pred_uv:
        if _finite(uv):
            cv2.circle(out, (int(round(uv[0])), int(round(uv[1]))), 6, PRED_JOINT_BGR, 2, cv2.LINE_AA)
    uv = project_to_image(camera, base_pred_m, (w, h))[0]
    if _finite(uv):
        cv2.circle(out, (int(round(uv[0])), int(round(uv[1]))), 7, BASE_BGR, 2, cv2.LINE_AA)
    if caption:
        cv2.putText(out, caption, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out

def write_png(path: Path, image_bgr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_image(path, image_bgr)
