"""Pinhole camera with OpenCV intrinsics and distortion (k1 k2 p1 p2 k3), in the OpenCV optical frame.

Pixel convention is OpenCV's: the centre of pixel (u, v) is at integer coordinates (u, v).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Image size (px), focal lengths and principal point (px), OpenCV distortion coefficients."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.asarray(self.distortion, dtype=float)

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    def to_json(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "distortion": list(self.distortion)}

    @classmethod
    def from_json(cls, data: dict) -> "CameraIntrinsics":
        """Build from a session.json ``camera`` object; raises ValueError naming the bad key."""
        if not isinstance(data, dict):
            raise ValueError("'camera' must be an object with width, height, fx, fy, cx, cy")
        values = {}
        for key in ("width", "height", "fx", "fy", "cx", "cy"):
            if key not in data:
                raise ValueError(f"'camera' has no '{key}'")
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f"camera '{key}' must be a number, got {v!r}")
            values[key] = v
        for key in ("width", "height"):
            if values[key] != int(values[key]) or values[key] <= 0:
                raise ValueError(f"camera '{key}' must be a positive integer, got {values[key]!r}")
        if values["fx"] <= 0 or values["fy"] <= 0:
            raise ValueError("camera 'fx' and 'fy' must be positive")
        dist = data.get("distortion") or [0.0] * 5
        if not isinstance(dist, list) or len(dist) not in (4, 5, 8, 12, 14) \
                or not all(isinstance(d, (int, float)) and np.isfinite(d) for d in dist):
            raise ValueError("camera 'distortion' must be a list of 4, 5, 8, 12 or 14 numbers (OpenCV order)")
        return cls(int(values["width"]), int(values["height"]), float(values["fx"]), float(values["fy"]),
                   float(values["cx"]), float(values["cy"]), tuple(float(d) for d in dist))

    def scaled(self, factor: float) -> "CameraIntrinsics":
        """The same camera at ``factor`` times the resolution (distortion unchanged)."""
        return CameraIntrinsics(round(self.width * factor), round(self.height * factor), self.fx * factor,
                                self.fy * factor, (self.cx + 0.5) * factor - 0.5,
                                (self.cy + 0.5) * factor - 0.5, self.distortion)


def preset(name: str) -> CameraIntrinsics:
    """A shipped camera preset from ``calibration_data/cameras`` (e.g. ``kinect_v2``)."""
    folder = resources.files("armsight.calibration_data") / "cameras"
    names = sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".json"))
    if name not in names:
        raise ValueError(f"unknown camera preset '{name}'; valid: {', '.join(names)}")
    return CameraIntrinsics.from_json(json.loads((folder / f"{name}.json").read_text()))


def load_camera(path: str | Path) -> CameraIntrinsics:
    """Camera from a JSON file: a bare camera object, or a session.json holding one under 'camera'."""
    data = json.loads(Path(path).read_text())
    return CameraIntrinsics.from_json(data.get("camera", data))


def project_points(camera: CameraIntrinsics, points_camera_m: np.ndarray) -> np.ndarray:
    """Project (N, 3) camera-frame points to (N, 2) pixels with distortion; NaN for points with z <= 0."""
    pts = np.asarray(points_camera_m, dtype=float).reshape(-1, 3)
    uv = np.full((len(pts), 2), np.nan)
    front = pts[:, 2] > 1e-9
    if np.any(front):
        proj, _ = cv2.projectPoints(pts[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K,
                                    camera.dist)
        uv[front] = proj.reshape(-1, 2)
    return uv


def in_image(camera: CameraIntrinsics, uv_px: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
    """Whether each (u, v) lies on the image (pixel centres 0..width-1, with +-0.5 px pixel extent)."""
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    with np.errstate(invalid="ignore"):
        return ((uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] < camera.width - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] < camera.height - 0.5 - margin_px))


def undistorted_rays(camera: CameraIntrinsics) -> np.ndarray:
    """(H, W, 2) normalised image coordinates (x/z, y/z) of every pixel centre, distortion removed."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    uv = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    # iterate to convergence: the default 5 fixed iterations leave errors towards the corners
    xy = cv2.undistortPoints(uv, camera.K, camera.dist, None, None, None,
                             (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10))
    return xy.reshape(camera.height, camera.width, 2)
