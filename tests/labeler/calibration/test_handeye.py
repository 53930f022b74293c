"""OpenCV's closed-form solvers through handeye.py: both mounts' conventions, checked against truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from armsight.labeler.calibration.handeye import METHODS, closed_form_starts, pnp_pose, solve_closed_form
from armsight.labeler.calibration.mount import chain_pose
from armsight.labeler.transforms import invert, make_transform, pose_error

from .conftest import observations, poses


@pytest.mark.parametrize("method", METHODS)
def test_every_opencv_method_recovers_both_transforms_without_noise(mount_scenes, method):
    scene = mount_scenes["aruco"]
    _, Ts = poses(scene, 8, seed=11)
    T_cm = np.array([scene.T_camera_marker(T) for T in Ts])
    est = solve_closed_form(method, np.array([chain_pose(scene.mount, T) for T in Ts]), T_cm)
    for got, true in ((est.X, scene.X), (est.Y, scene.Y)):
        dt, dr = pose_error(got, true)
        assert dt < 1e-5 and dr < 1e-5, (scene.mount, method, dt, dr)


def _calibrate_hand_eye(gripper2base, target2cam) -> np.ndarray:
    R, t = cv2.calibrateHandEye([T[:3, :3] for T in gripper2base], [T[:3, 3].reshape(3, 1) for T in gripper2base],
                                [T[:3, :3] for T in target2cam], [T[:3, 3].reshape(3, 1) for T in target2cam])
    return make_transform(R, t.reshape(3))


def test_uninverted_fk_is_wrong_so_the_conversion_matters(aruco_scene):
    """Feeding calibrateHandEye the FK pose itself (the eye-in-hand habit) gives a different answer."""
    _, Ts = poses(aruco_scene, 8, seed=11)
    wrong = invert(_calibrate_hand_eye(Ts, [aruco_scene.T_camera_marker(T) for T in Ts]))
    assert pose_error(wrong, aruco_scene.T_camera_base)[0] > 0.05


def test_opencv_eye_in_hand_convention_gives_the_camera_on_the_flange(hand_aruco_scene):
    """OpenCV's own eye-in-hand call (gripper2base = the FK pose T_base_flange, target2cam = PnP) returns
    cam2gripper = T_flange_camera, what handeye.py gets from the chain poses; the inverse FK pose does not."""
    scene = hand_aruco_scene
    _, Ts = poses(scene, 8, seed=12)
    T_ct = [scene.T_camera_marker(T) for T in Ts]
    dt, dr = pose_error(_calibrate_hand_eye(Ts, T_ct), scene.T_flange_camera)
    assert dt < 1e-5 and dr < 1e-5
    assert pose_error(_calibrate_hand_eye([invert(T) for T in Ts], T_ct), scene.T_flange_camera)[0] > 0.01


def test_pnp_returns_the_marker_pose(mount_scenes):
    for scene in mount_scenes.values():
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


def test_charuco_texture_at_any_resolution_keeps_the_board_geometry():
    """Close hand-camera views render the board at high resolution; OpenCV's generateImage refused some sizes
    (e.g. 1482 px/m for 40 mm squares) until the texture got whole pixels per square."""
    from armsight.labeler.calibration.targets import MarkerSpec, marker_texture

    board = MarkerSpec("charuco", "DICT_5X5_100", squares_x=5, squares_y=7, square_m=0.04, marker_m=0.03)
    for ppm in (1482.0, 2183.0, 3080.0):
        image, to_px = marker_texture(board, ppm)
        corner = to_px @ np.array([board.square_m, board.square_m, 1.0])     # the first chessboard corner
        per_square = round(board.square_m * ppm)
        assert image.shape[1] == 5 * per_square + 2 * round(0.5 * board.square_m * ppm)
        assert abs(corner[0] - (round(0.02 * ppm) + per_square - 0.5)) < 1e-9
