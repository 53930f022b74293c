"""Camera models for simulated corpora: the shipped presets (Kinect v2, RealSense D435/D455-like, Azure
Kinect-like) and random pinhole cameras (focal length, resolution, aspect, principal point, distortion),
scaled so the longer image side stays within a limit (a camera with the same field of view at a lower
resolution: the geometry is exact, only detail is lost)."""

from __future__ import annotations

import numpy as np

from ..camera import CameraIntrinsics, preset

PRESET_MODELS = ("kinect_v2", "realsense_d435", "realsense_d455", "azure_kinect")
CAMERA_MODELS = (*PRESET_MODELS, "random")


def random_camera(rng: np.random.Generator) -> CameraIntrinsics:
    """A plausible colour camera: 640-1920 px wide, 4:3 / 16:10 / 16:9 / 5:4, 45-95 deg horizontal field of
    view, principal point within 2 % of the centre, mild radial and tangential distortion."""
    width = int(rng.choice([640, 800, 960, 1024, 1280, 1920]))
    aspect = float(rng.choice([4 / 3, 16 / 10, 16 / 9, 5 / 4]))
    height = int(round(width / aspect / 2) * 2)
    hfov = np.deg2rad(rng.uniform(45.0, 95.0))
    fx = width / 2 / np.tan(hfov / 2)
    fy = fx * rng.uniform(0.997, 1.003)
    cx = (width - 1) / 2 + rng.uniform(-0.02, 0.02) * width
    cy = (height - 1) / 2 + rng.uniform(-0.02, 0.02) * height
    k1 = rng.uniform(-0.12, 0.1)
    k2 = rng.uniform(-0.05, 0.08)
    p1, p2 = rng.uniform(-0.001, 0.001, 2)
    return CameraIntrinsics(width, height, float(fx), float(fy), float(cx), float(cy),
                            (float(k1), float(k2), float(p1), float(p2), 0.0))


def fit_to_side(camera: CameraIntrinsics, max_side_px: int) -> CameraIntrinsics:
    """``camera`` scaled down (never up) so that its longer side is at most ``max_side_px``."""
    factor = max_side_px / max(camera.width, camera.height)
    return camera if factor >= 1.0 else camera.scaled(factor)


def corpus_camera(name: str, rng: np.random.Generator, max_side_px: int) -> CameraIntrinsics:
    """The camera of model ``name`` (a preset or ``random``), at most ``max_side_px`` on its longer side (a
    random camera at a drawn 60-100 % of it, so resolutions vary too)."""
    if name not in CAMERA_MODELS:
        raise ValueError(f"unknown camera model '{name}'; valid: {', '.join(CAMERA_MODELS)}")
    if name != "random":
        return fit_to_side(preset(name), max_side_px)
    return fit_to_side(random_camera(rng), int(round(max_side_px * rng.uniform(0.6, 1.0))))
