"""Synthetic hand-eye scenes with known, deliberately asymmetric truth (no axis aligned, no zero offsets), for
both mounts: a fixed camera with the marker on the flange, and a camera on the flange with the target fixed."""

from __future__ import annotations

import numpy as np
import pytest

from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_observations
from armsight.labeler.calibration.handeye import pnp_pose
from armsight.labeler.calibration.refine import FrameObservation
from armsight.labeler.calibration.synthetic import (
    EyeInHandScene,
    Scene,
    asymmetric_hand_scene,
    asymmetric_scene,
    project_corners,
    sample_configs,
)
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


@pytest.fixture(scope="session")
def hand_aruco_scene(ur5_model) -> EyeInHandScene:
    return asymmetric_hand_scene(ur5_model, CAMERA, shipped_spec("aruco"))


@pytest.fixture(scope="session")
def hand_charuco_scene(ur5_model) -> EyeInHandScene:
    return asymmetric_hand_scene(ur5_model, CAMERA, BIG_CHARUCO)


@pytest.fixture(params=["eye_to_hand", "eye_in_hand"])
def mount_scenes(request, aruco_scene, charuco_scene, hand_aruco_scene, hand_charuco_scene) -> dict:
    """Both mounts' ArUco and ChArUco scenes, one mount per parametrisation."""
    if request.param == "eye_to_hand":
        return {"aruco": aruco_scene, "charuco": charuco_scene}
    return {"aruco": hand_aruco_scene, "charuco": hand_charuco_scene}


def observations(scene: Scene | EyeInHandScene, T_base_flanges: np.ndarray, noise_px: float, seed: int,
                 corners_from: np.ndarray | None = None) -> list[FrameObservation]:
    """Analytic detections; ``corners_from`` (poses the image was really taken at) lets a test feed wrong FK."""
    rng = np.random.default_rng(seed)
    obs = []
    for i, T in enumerate(T_base_flanges):
        ids, uv = project_corners(scene, T if corners_from is None else corners_from[i], noise_px, rng)
        obs.append(FrameObservation(i, T, ids, uv, pnp_pose(scene.spec, ids, uv, scene.camera), mount=scene.mount))
    return obs


def calibrate(scene: Scene | EyeInHandScene, obs, **config):
    return calibrate_observations(obs, scene.spec, scene.camera, CalibrateConfig(mount=scene.mount, **config))


def unknowns_of(run) -> tuple[np.ndarray, np.ndarray]:
    """The calibration's X, Y (mount.py) from its named transforms."""
    from armsight.labeler.calibration.mount import from_unknowns

    c = run.calibration
    return from_unknowns(c.mount, {k: getattr(c, k) for k in ("T_camera_base", "T_flange_marker", "T_flange_camera",
                                                                "T_base_target")})


def poses(scene: Scene | EyeInHandScene, count: int, seed: int):
    return sample_configs(scene, count, np.random.default_rng(seed))
