"""silhouette.py: the rendered robot aligned to masks, against synthetic truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from armsight.estimator.inference.lifting import keypoints_base_m
from armsight.estimator.inference.masks import mask_iou
from armsight.estimator.inference.silhouette import (
    corrected_pose,
    correction_towards,
    refine_by_silhouette,
    spread_frames,
)
from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.render import RobotRenderer
from armsight.labeler.robots import robot_spec
from armsight.labeler.transforms import invert, look_at, make_transform, pose_error, transform_points

CAMERA = CameraIntrinsics(256, 212, 180.0, 180.0, 127.5, 105.5)


@pytest.fixture(scope="module")
def scene():
    """A UR5 seen from 1.8 m in 4 configurations, and its true masks (collision meshes, as the refinement)."""
    model = RobotModel(robot_spec("ur5"))
    rng = np.random.default_rng(0)
    T_true = invert(look_at([1.3, -1.0, 0.9], [0.0, 0.0, 0.4]))
    qs = [rng.uniform(-1.5, 1.5, model.dof) for _ in range(4)]
    renderer = RobotRenderer(model, CAMERA, mesh_set="collision")
    masks = [renderer.render(T_true, model.fk(q, "collision").T_base_geometries)[1] for q in qs]
    renderer.close()
    return model, T_true, qs, masks


def test_the_silhouette_pulls_a_pose_that_is_too_far_back_onto_the_masks(scene):
    model, T_true, qs, masks = scene
    # the keypoint fits' typical error: too far along the camera's z, a little off laterally and in rotation
    T_start = make_transform(np.eye(3), [0.02, -0.01, 0.08]) @ T_true
    T_start[:3, :3] = T_start[:3, :3] @ np.array([[1, 0, 0], [0, np.cos(0.02), -np.sin(0.02)],
                                                    [0, np.sin(0.02), np.cos(0.02)]])
    found = refine_by_silhouette(model, qs, masks, CAMERA, T_start, scale=1.0, max_evaluations=300)
    before, after = pose_error(T_start, T_true)[0], pose_error(found.T_camera_base, T_true)[0]
    assert found.kept and found.iou_after > found.iou_before
    assert found.iou_after > 0.9
    assert after < 0.3 * before and after < 0.025
    # start, candidates, two coarse-then-fine searches
    assert found.frames == (0, 1, 2, 3) and 0 < found.evaluations <= 1 + 5 + 2 * (150 + 300)


def test_a_worse_answer_is_not_kept(scene):
    model, T_true, qs, masks = scene
    found = refine_by_silhouette(model, qs, masks, CAMERA, T_true, scale=1.0, max_evaluations=20)
    assert found.iou_before > 0.97
    assert found.iou_after >= found.iou_before
    if not found.kept:
        assert np.array_equal(found.T_camera_base, T_true)


def test_frames_are_spread_and_inputs_checked(scene):
    model, T_true, qs, masks = scene
    assert spread_frames(4, 10) == [0, 1, 2, 3]
    assert spread_frames(100, 5) == [0, 25, 50, 74, 99]
    assert mask_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool), both_empty=0.0) == 0.0
    assert mask_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 1.0
    assert mask_iou(np.eye(2, dtype=bool), np.ones((2, 2), bool)) == 0.5
    with pytest.raises(ValueError, match="3 joint readings for 4 masks"):
        refine_by_silhouette(model, qs[:3], masks, CAMERA, T_true)
    with pytest.raises(ValueError, match="mask 0 is 10x10"):
        refine_by_silhouette(model, qs, [np.zeros((10, 10), bool)] * 4, CAMERA, T_true)


def test_an_optimum_that_overlaps_the_masks_poorly_is_not_kept(scene):
    model, T_true, qs, masks = scene
    T_start = make_transform(np.eye(3), [0.0, 0.0, 0.06]) @ T_true
    found = refine_by_silhouette(model, qs, masks, CAMERA, T_start, scale=1.0, max_evaluations=60, min_iou=0.999)
    assert not found.kept and np.array_equal(found.T_camera_base, T_start)
    assert found.iou_after == found.iou_before < found.iou_found < 0.999
    assert pose_error(found.T_found, T_true)[0] < pose_error(T_start, T_true)[0]


def test_a_start_too_far_for_the_local_search_is_recovered_from_the_depth_candidates(scene):
    model, T_true, qs, masks = scene
    # the robot fitted 1.3x as far along its line of sight (0.5 m): from there alone the fine search finds
    # the distance but ends in a rotated optimum
    centre = np.mean([transform_points(T_true, keypoints_base_m(model, q)) for q in qs], axis=(0, 1))
    T_start = make_transform(np.eye(3), 0.3 * centre) @ T_true
    single = refine_by_silhouette(model, qs, masks, CAMERA, T_start, scale=1.0, max_evaluations=150,
                                  depth_scales=(1.0,), coarse_evaluations=0)
    multi = refine_by_silhouette(model, qs, masks, CAMERA, T_start, scale=1.0, max_evaluations=150,
                                 coarse_evaluations=0)
    assert multi.start in ("depth x0.7", "depth x0.8") and single.start == "keypoint fit"
    assert multi.kept and multi.iou_after > 0.9 > single.iou_found
    t_multi, r_multi = pose_error(multi.T_camera_base, T_true)
    assert t_multi < 0.01 and r_multi < 0.01 < 0.05 < pose_error(single.T_found, T_true)[1]
    assert multi.iou_before == single.iou_before        # "before" is the keypoint fit's own start
    with pytest.raises(ValueError, match="depth_scales must be positive"):
        refine_by_silhouette(model, qs, masks, CAMERA, T_true, depth_scales=(0.0,))


def test_a_mirrored_start_is_recovered_from_the_fits_other_candidates(scene):
    model, T_true, qs, masks = scene
    # every keypoint optimum mirrored (137 deg about the base's z, as on one held-out recording); the fit's
    # RANSAC start 3 cm / 3 deg off: given as a candidate, the search from it wins
    flip = make_transform(Rotation.from_euler("z", 137, degrees=True).as_matrix(), np.zeros(3))
    T_start = T_true @ flip
    T_ransac = make_transform(Rotation.from_euler("xyz", [0.03, 0.0, 0.03]).as_matrix(), [0.02, 0.02, 0.0]) @ T_true
    found = refine_by_silhouette(model, qs, masks, CAMERA, T_start, scale=1.0, max_evaluations=150,
                                 starts=[T_ransac])
    assert found.start == "fit candidate 0" and found.kept
    t, r = pose_error(found.T_camera_base, T_true)
    assert t < 0.01 and r < 0.03 < pose_error(T_ransac, T_true)[1]
    alone = refine_by_silhouette(model, qs, masks, CAMERA, T_start, scale=1.0, max_evaluations=150)
    assert alone.start != "fit candidate 0" and pose_error(alone.T_found, T_true)[1] > 0.3


def test_a_start_rotated_about_the_robot_is_recovered_by_the_coarse_search(scene):
    model, T_true, qs, masks = scene
    # the robot turned 8 deg about its base's vertical axis: the fine search alone stops a few degrees off,
    # the coarse search first (the default) ends on the truth
    T_start = T_true @ make_transform(Rotation.from_euler("z", 8, degrees=True).as_matrix(), np.zeros(3))
    fine = refine_by_silhouette(model, qs, masks, CAMERA, T_start, scale=1.0, max_evaluations=150,
                                depth_scales=(1.0,), coarse_evaluations=0)
    found = refine_by_silhouette(model, qs, masks, CAMERA, T_start, scale=1.0, max_evaluations=150,
                                 depth_scales=(1.0,))
    assert pose_error(fine.T_found, T_true)[1] > np.radians(2.0)
    t, r = pose_error(found.T_camera_base, T_true)
    assert found.kept and found.iou_after > 0.99 > fine.iou_found and t < 0.005 and r < np.radians(0.2)
    assert fine.evaluations < found.evaluations <= 1 + 150 + 150
    with pytest.raises(ValueError, match="coarse_factor must be positive"):
        refine_by_silhouette(model, qs, masks, CAMERA, T_true, coarse_factor=0.0)


def test_corrections_rotate_about_the_pivot():
    T0 = make_transform(Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix(), [0.1, -0.2, 1.5])
    pivot = np.array([0.2, 0.1, 1.8])
    x = np.array([0.05, -0.02, 0.1, 0.0, 0.0, 0.0])
    T = corrected_pose(x, T0, pivot)
    # a pure rotation leaves the pivot where it was and turns the rest about it
    p_base = transform_points(np.linalg.inv(T0), pivot[None])
    assert np.allclose(transform_points(T, p_base), pivot[None])
    assert np.allclose(T[:3, :3], Rotation.from_rotvec(x[:3]).as_matrix() @ T0[:3, :3])
    y = np.array([0.01, 0.2, -0.1, 0.03, -0.02, 0.05])
    assert np.allclose(correction_towards(corrected_pose(y, T0, pivot), T0, pivot), y)
    assert np.allclose(corrected_pose(np.r_[np.zeros(3), y[3:]], T0, pivot)[:3, 3], T0[:3, 3] + y[3:])
