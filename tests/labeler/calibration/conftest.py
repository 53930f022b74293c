"""Synthetic hand-eye scenes with known, deliberately asymmetric truth (no axis aligned, no zero offsets)."""

from __future__ import annotations

import numpy as np
import pytest

from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_observations
from armsight.labeler.calibration.handeye import pnp_pose
from armsight.labeler.calibration.refine import FrameObservation
from armsight.labeler.calibration.synthetic import Scene, asymmetric_scene, project_corners, sample_configs
from armsight.labeler.calibration.targets import MarkerSpec, shipped_spec
from armsight.labeler.camera import CameraIntrinsics

CAMERA = CameraIntrinsics(640, 480, 600.0, 610.0, 322.3, 236.9)
BIG_CHARUCO = MarkerSpec("charuco", "DICT_5X5_100", squares_x=5, squares_y=7, square_m=0.04, marker_m=0.03)


@pytest.fixture(scope="session")
def aruco_scene(ur5_model) -> Scene:
    return asymmetric_scene(ur5_model, CAMERA, shipped_spec("aruco"), distance_m=1.0)


@pytest.fixture(scope="session")
def charuco_scene(ur5_model) -> Scene:
    return asymmetric_scene(ur5_model, CAMERA, BIG_CHARUCO, distance_m=1.0)


def observations(scene: Scene, T_base_flanges: np.ndarray, noise_px: float, seed: int,
                 corners_from: np.ndarray | None = None) -> list[FrameObservation]:
    """Analytic detections; ``corners_from`` (poses the image was really taken at) lets a test feed wrong FK."""
    rng = np.random.default_rng(seed)
    obs = []
    for i, T in enumerate(T_base_flanges):
        ids, uv = project_corners(scene, T if corners_from is None else corners_from[i], noise_px, rng)
        obs.append(FrameObservation(i, T, ids, uv, pnp_pose(scene.spec, ids, uv, scene.camera)))
    return obs


def calibrate(scene: Scene, obs, **config):
    return calibrate_observations(obs, scene.spec, scene.camera, CalibrateConfig(**config))


def poses(scene: Scene, count: int, seed: int):
    return sample_configs(scene, count, np.random.default_rng(seed))
