"""Kinect v2 sensor model: what the depth and colour streams make of a rendered scene.

Depth (time of flight, 512x424, colour registered to it):
- axial noise: Gaussian with the standard deviation Fankhauser et al. fitted to a Kinect v2 ("Kinect v2 for
  mobile robot navigation: evaluation and modeling", ICAR 2015, eq. for sigma_z):
  ``sigma_z(z, theta) = 1.5 mm - 0.5 mm/m z + 0.3 mm/m^2 z^2 + 0.1 mm/m^1.5 z^1.5 theta^2 / (pi/2 - theta)^2``
  with z the distance (m) and theta the surface's incidence angle; 1.3 mm at 1 m and 2.7 mm at 3 m facing
  the camera. The coefficients are ``KinectModel``'s parameters.
- no reading (0) outside 0.5-4.5 m, at depth discontinuities (the driver drops "flying pixels", mixtures of
  fore- and background), on grazing surfaces (incidence beyond ``max_incidence_deg``) and, with a
  probability, on dark (low-albedo) surfaces, which return too little infrared light.
- 1 mm quantisation (the stream is uint16 millimetres).

Colour: shot noise (variance proportional to intensity) plus read noise, and a slight Gaussian blur.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import CameraIntrinsics


@dataclass(frozen=True)
class KinectModel:
    """Parameters of the Kinect v2 depth and colour noise (units in the names)."""

    sigma_c0_mm: float = 1.5
    sigma_c1_mm_per_m: float = -0.5
    sigma_c2_mm_per_m2: float = 0.3
    sigma_angle_mm: float = 0.1
    min_range_m: float = 0.5
    max_range_m: float = 4.5
    max_incidence_deg: float = 80.0
    flying_pixel_jump_m: float = 0.04       # a 3x3 depth range above this (and 2 % of z) is an edge
    dark_albedo: float = 0.12               # albedo below this loses readings ...
    dark_dropout_probability: float = 0.7   # ... with this probability per pixel
    quantum_m: float = 0.001
    rgb_read_noise: float = 2.0             # grey levels (std)
    rgb_shot_gain: float = 0.08             # variance per grey level
    rgb_blur_sigma_px: float = 0.6


def axial_noise_std_m(model: KinectModel, z_m: np.ndarray, incidence_rad: np.ndarray | float = 0.0) -> np.ndarray:
    """Standard deviation (m) of a depth reading at distance ``z_m`` on a surface at ``incidence_rad``."""
    z = np.asarray(z_m, dtype=np.float64)
    theta = np.clip(np.asarray(incidence_rad, dtype=np.float64), 0.0, np.deg2rad(89.0))
    mm = (model.sigma_c0_mm + model.sigma_c1_mm_per_m * z + model.sigma_c2_mm_per_m2 * z ** 2
          + model.sigma_angle_mm * z ** 1.5 * theta ** 2 / (np.pi / 2 - theta) ** 2)
    return np.maximum(mm, 0.1) * 1e-3


def incidence_angles(depth_m: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """Per pixel, the angle (rad) between the viewing ray and the surface normal estimated from depth."""
    h, w = depth_m.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = depth_m.astype(np.float64)
    pts = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], axis=-1)
    du = np.zeros_like(pts)
    dv = np.zeros_like(pts)
    du[:, 1:-1] = pts[:, 2:] - pts[:, :-2]
    dv[1:-1] = pts[2:] - pts[:-2]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1)
    ray = pts / np.maximum(np.linalg.norm(pts, axis=-1, keepdims=True), 1e-9)
    cos = np.abs(np.sum(n * ray, axis=-1)) / np.maximum(norm, 1e-12)
    return np.where(norm > 0, np.arccos(np.clip(cos, 0.0, 1.0)), 0.0)


def depth_edges(depth_m: np.ndarray, model: KinectModel) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood spans a depth jump (where a ToF camera mixes fore- and background)."""
    kernel = np.ones((3, 3), np.uint8)
    far = np.where(depth_m > 0, depth_m, 1e3).astype(np.float32)
    hi = cv2.dilate(depth_m.astype(np.float32), kernel)
    lo = cv2.erode(far, kernel)
    return (hi - lo) > np.maximum(model.flying_pixel_jump_m, 0.02 * depth_m)


def kinect_depth(depth_m: np.ndarray, albedo: np.ndarray, camera: CameraIntrinsics, model: KinectModel,
                 rng: np.random.Generator) -> np.ndarray:
    """Rendered depth (z, m, 0 = nothing) and per-pixel albedo (0..1) -> a Kinect v2 depth frame (uint16 mm)."""
    valid = depth_m > 0
    theta = incidence_angles(depth_m, camera)
    noisy = depth_m + rng.standard_normal(depth_m.shape) * axial_noise_std_m(model, depth_m, theta)
    drop = ~valid | (noisy < model.min_range_m) | (noisy > model.max_range_m)
    drop |= depth_edges(depth_m, model)
    drop |= theta > np.deg2rad(model.max_incidence_deg)
    drop |= (albedo < model.dark_albedo) & (rng.random(depth_m.shape) < model.dark_dropout_probability)
    mm = np.round(noisy / model.quantum_m) * (model.quantum_m * 1000.0)
    return np.where(drop, 0, mm).astype(np.uint16)


def kinect_color(rgb: np.ndarray, model: KinectModel, rng: np.random.Generator) -> np.ndarray:
    """Rendered colour (uint8 RGB) -> a camera image: slight blur, then shot and read noise."""
    img = cv2.GaussianBlur(rgb.astype(np.float32), (0, 0), model.rgb_blur_sigma_px)
    std = np.sqrt(model.rgb_read_noise ** 2 + model.rgb_shot_gain * img)
    return np.clip(img + rng.standard_normal(img.shape).astype(np.float32) * std, 0, 255).round().astype(np.uint8)
