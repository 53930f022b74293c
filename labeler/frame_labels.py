"""One frame -> one labelled sample: rendered mask cut by the measured depth, joints, base, visibility.

Occlusion rule: a rendered robot pixel whose measured depth is valid and more than ``margin_m`` in front of
the rendered surface belongs to an occluder (a person, a tool, another robot) and leaves the mask; where the
depth has no reading the rendered mask stands. A joint is ``out_of_frame`` when it projects off the image or
lies behind the camera; otherwise ``occluded`` when most valid depth readings in a small window around its
pixel are such occluders, else ``visible`` (links of the robot itself do not occlude its joints: the network
is trained to estimate every joint). A frame without a depth image (an RGB-only recording) cannot be checked:
its mask is the whole rendered robot and its in-frame joints are ``unknown`` (``occlusion_checked`` False).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import CameraIntrinsics, in_image, project_points
from .transforms import transform_points

VISIBLE, OCCLUDED, OUT_OF_FRAME = "visible", "occluded", "out_of_frame"
UNKNOWN = "unknown"          # in frame, pixel exact, occlusion not checked (no depth image)
VISIBILITIES = (VISIBLE, OCCLUDED, UNKNOWN, OUT_OF_FRAME)
# Kinect v2 depth noise is ~1-2 mm at 1 m and under 1 cm at 4 m; calibration error adds a few mm. 3 cm keeps
# noise and small calibration errors from cutting the mask while removing anything clearly in front.
DEFAULT_OCCLUSION_MARGIN_M = 0.03


@dataclass(frozen=True)
class FrameLabel:
    """Labels of one frame: mask (H, W bool) and joints/base in the camera frame (m) and in pixels."""

    mask: np.ndarray
    joints_camera_m: np.ndarray     # (n, 3)
    base_camera_m: np.ndarray       # (3,)
    joints_px: np.ndarray           # (n, 2), NaN behind the camera
    base_px: np.ndarray             # (2,)
    joint_visibility: list[str]
    occluded_pixels: int            # rendered robot pixels removed as occluded
    occlusion_checked: bool         # False without measured depth: mask not cut, in-frame joints "unknown"


def occlusion_mask(rendered_depth_m: np.ndarray, measured_depth_m: np.ndarray, margin_m: float) -> np.ndarray:
    """Pixels where a valid measurement lies more than ``margin_m`` in front of the rendered robot surface."""
    return (rendered_depth_m > 0) & (measured_depth_m > 0) & (measured_depth_m < rendered_depth_m - margin_m)


def point_visibility(camera: CameraIntrinsics, points_camera_m: np.ndarray, points_px: np.ndarray,
                     rendered_depth_m: np.ndarray, measured_depth_m: np.ndarray | None, margin_m: float,
                     window_px: int = 2) -> list[str]:
    """``visible`` / ``occluded`` / ``out_of_frame`` for each point (see the module docstring); without
    ``measured_depth_m`` in-frame points are ``unknown``."""
    inside = in_image(camera, points_px) & (points_camera_m[:, 2] > 0)
    out = []
    for p, uv, ok in zip(points_camera_m, points_px, inside):
        if not ok:
            out.append(OUT_OF_FRAME)
            continue
        if measured_depth_m is None:
            out.append(UNKNOWN)
            continue
        u, v = int(round(uv[0])), int(round(uv[1]))
        sl = (slice(max(v - window_px, 0), v + window_px + 1), slice(max(u - window_px, 0), u + window_px + 1))
        measured = measured_depth_m[sl]
        rendered = rendered_depth_m[sl]
        # the surface the camera should see at this pixel: the rendered robot, or the joint itself
        reference = np.where(rendered > 0, np.minimum(rendered, p[2]), p[2])
        valid = measured > 0
        if not np.any(valid):
            out.append(VISIBLE)
            continue
        in_front = measured[valid] < reference[valid] - margin_m
        out.append(OCCLUDED if in_front.mean() > 0.5 else VISIBLE)
    return out


def label_frame(camera: CameraIntrinsics, T_camera_base: np.ndarray, joints_base_m: np.ndarray,
                rendered_depth_m: np.ndarray, rendered_mask: np.ndarray, measured_depth_m: np.ndarray | None,
                margin_m: float = DEFAULT_OCCLUSION_MARGIN_M) -> FrameLabel:
    """Labels from FK joint positions (base frame), the robot's rendering and the measured depth (m; None:
    no depth image, occlusion not checked)."""
    joints_camera = transform_points(T_camera_base, joints_base_m)
    base_camera = T_camera_base[:3, 3].copy()
    joints_px = project_points(camera, joints_camera)
    base_px = project_points(camera, base_camera[None])[0]
    mask = rendered_mask.copy()
    removed = 0
    if measured_depth_m is not None:
        occluder = occlusion_mask(rendered_depth_m, measured_depth_m, margin_m)
        removed = int(occluder.sum())
        mask &= ~occluder
    visibility = point_visibility(camera, joints_camera, joints_px, rendered_depth_m, measured_depth_m, margin_m)
    return FrameLabel(mask, joints_camera, base_camera, joints_px, base_px, visibility, removed,
                      occlusion_checked=measured_depth_m is not None)
