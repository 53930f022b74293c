"""OpenCV's closed-form solvers through handeye.py: the eye-to-hand conventions, checked against truth."""

from __future__ import annotations

import numpy as np
import pytest

from armsight.labeler.calibration.handeye import METHODS, closed_form_starts, pnp_pose, solve_closed_form
from armsight.labeler.transforms import invert, pose_error

from .conftest import observations, poses


@pytest.mark.parametrize("method", METHODS)
def test_every_opencv_method_recovers_both_transforms_without_noise(aruco_scene, method):
    _, Ts = poses(aruco_scene, 8, seed=11)
    T_cm = np.array([aruco_scene.T_camera_marker(T) for T in Ts])
    est = solve_closed_form(method, Ts, T_cm)
    for got, true in ((est.T_camera_base, aruco_scene.T_camera_base),
                      (est.T_flange_marker, aruco_scene.T_flange_marker)):
        dt, dr = pose_error(got, true)
        assert dt < 1e-5 and dr < 1e-5, (method, dt, dr)


def test_uninverted_fk_is_wrong_so_the_conversion_matters(aruco_scene):
    """Feeding calibrateHandEye the FK pose itself (the eye-in-hand habit) gives a different answer."""
    import cv2

    _, Ts = poses(aruco_scene, 8, seed=11)
    T_cm = [aruco_scene.T_camera_marker(T) for T in Ts]
    R, t = cv2.calibrateHandEye([T[:3, :3] for T in Ts], [T[:3, 3].reshape(3, 1) for T in Ts],
                                [T[:3, :3] for T in T_cm], [T[:3, 3].reshape(3, 1) for T in T_cm])
    wrong = invert(np.vstack([np.hstack([R, t]), [0, 0, 0, 1]]))
    assert pose_error(wrong, aruco_scene.T_camera_base)[0] > 0.05


def test_pnp_returns_the_marker_pose(charuco_scene, aruco_scene):
    for scene in (aruco_scene, charuco_scene):
        obs = observations(scene, poses(scene, 3, seed=5)[1], 0.0, seed=0)
        for o in obs:
            dt, dr = pose_error(pnp_pose(scene.spec, o.ids, o.uv_px, scene.camera),
                                scene.T_camera_marker(o.T_base_flange))
            assert dt < 1e-6 and dr < 1e-6


def test_starts_report_failures_instead_of_raising(aruco_scene):
    _, Ts = poses(aruco_scene, 2, seed=1)
    T_cm = np.array([aruco_scene.T_camera_marker(T) for T in Ts])
    starts, failed = closed_form_starts(Ts, T_cm)
    assert set(starts) | set(failed) == set(METHODS)
