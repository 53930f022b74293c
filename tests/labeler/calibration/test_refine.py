"""Refinement, outliers, order independence, uncertainty and verdicts on synthetic data with known truth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_observations
from armsight.labeler.calibration.quality import readable_covariance
from armsight.labeler.calibration.refine import information_matrix
from armsight.labeler.errors import InputError
from armsight.labeler.transforms import pose_error

from .conftest import calibrate, observations, poses


@pytest.mark.parametrize("kind", ["aruco", "charuco"])
def test_exact_recovery_without_noise(kind, aruco_scene, charuco_scene):
    scene = aruco_scene if kind == "aruco" else charuco_scene
    obs = observations(scene, poses(scene, 8, seed=21)[1], 0.0, seed=0)
    run = calibrate(scene, obs)
    for got, true in ((run.calibration.T_camera_base, scene.T_camera_base),
                      (run.calibration.T_flange_marker, scene.T_flange_marker)):
        dt, dr = pose_error(got, true)
        assert dt * 1000 <= 0.01 and np.degrees(dr) <= 0.001, (kind, dt, dr)
    assert run.calibration.extra["reprojection_rms_px"] < 1e-3


def _crb_std(scene, obs, sigma):
    info = information_matrix(scene.T_camera_base, scene.T_flange_marker, [o.T_base_flange for o in obs],
                              [scene.spec.object_points()[o.ids] for o in obs], scene.camera, sigma)
    return np.sqrt(np.diag(readable_covariance(np.linalg.inv(info), scene.T_camera_base, scene.T_flange_marker)))


def test_noisy_recovery_within_noise_derived_tolerance(aruco_scene):
    sigma = 0.5
    obs = observations(aruco_scene, poses(aruco_scene, 15, seed=3)[1], sigma, seed=4)
    run = calibrate(aruco_scene, obs)
    crb = _crb_std(aruco_scene, obs, sigma)
    dt, dr = pose_error(run.calibration.T_camera_base, aruco_scene.T_camera_base)
    # 4 sigma of the Cramer-Rao bound at the truth (3 dof each)
    assert dt <= 4 * np.linalg.norm(crb[3:6]) and dr <= 4 * np.linalg.norm(crb[0:3])
    assert abs(run.refined.sigma_px - sigma) < 0.15 * sigma
    # the reported std is the bound at the estimate: close to the bound at the truth
    reported = np.array(run.calibration.extra["std_translation_mm"]) / 1000
    assert np.allclose(reported, crb[3:6], rtol=0.25)


def test_wrong_joint_reading_is_rejected_as_outlier(aruco_scene, ur5_model):
    qs, Ts = poses(aruco_scene, 12, seed=8)
    bad = qs.copy()
    bad[5, 1] += np.radians(3.0)            # one wrong shoulder reading
    T_read = np.array([ur5_model.fk(q).T_base_flange for q in bad])
    obs = observations(aruco_scene, T_read, 0.3, seed=9, corners_from=Ts)
    run = calibrate(aruco_scene, obs)
    rejected = {r["frame"]: r["reason"] for r in run.calibration.extra["frames_rejected"]}
    assert list(rejected) == [5] and "outlier" in rejected[5]
    dt, _ = pose_error(run.calibration.T_camera_base, aruco_scene.T_camera_base)
    assert dt < 0.003


def test_frame_order_does_not_change_the_result(charuco_scene):
    obs = observations(charuco_scene, poses(charuco_scene, 8, seed=13)[1], 0.5, seed=14)
    a = calibrate(charuco_scene, obs).calibration
    perm = np.random.default_rng(0).permutation(len(obs))
    shuffled = [obs[i] for i in perm]
    for new_index, o in enumerate(shuffled):        # renamed frames too
        o.frame = 100 - new_index
    b = calibrate(charuco_scene, shuffled).calibration
    assert np.allclose(a.T_camera_base, b.T_camera_base, atol=1e-9)
    assert np.allclose(a.T_flange_marker, b.T_flange_marker, atol=1e-9)


def test_refine_keeps_the_joint_order_so_frame_names_change_nothing(charuco_scene):
    """calibrate sorts the frames by joint readings; refine keeps that order (it must not re-sort by frame
    number), so renaming the frames gives bit-identical numbers."""
    obs = observations(charuco_scene, poses(charuco_scene, 8, seed=13)[1], 0.5, seed=14)
    renamed = [replace(o, frame=100 - i) for i, o in enumerate(obs)]   # frame numbers now run backwards
    a, b = calibrate(charuco_scene, obs), calibrate(charuco_scene, renamed)
    for run in (a, b):
        order = [o.frame for o in run.observations]
        assert order != sorted(order)                   # the joint order is not the frame-number order
        assert run.refined.used == order and list(run.refined.frame_rms_px) == order
    assert np.array_equal(a.calibration.T_camera_base, b.calibration.T_camera_base)
    assert np.array_equal(a.calibration.T_flange_marker, b.calibration.T_flange_marker)
    assert np.array_equal(a.refined.covariance, b.refined.covariance)


def test_rotation_about_one_axis_is_degenerate(aruco_scene, ur5_model):
    q0 = poses(aruco_scene, 1, seed=30)[0][0]
    qs = np.array([q0 + np.array([0, 0, 0, 0, 0, d]) for d in np.radians([-40, -25, -10, 5, 20, 35])])
    Ts = np.array([ur5_model.fk(q).T_base_flange for q in qs])
    run = calibrate(aruco_scene, observations(aruco_scene, Ts, 0.2, seed=1))
    assert run.calibration.extra["verdict"] == "degenerate"
    assert "one axis" in run.calibration.extra["advice"]


def test_marker_that_barely_moves_is_degenerate(aruco_scene, ur5_model):
    q0 = poses(aruco_scene, 1, seed=31)[0][0]
    rng = np.random.default_rng(2)
    Ts = np.array([ur5_model.fk(q0 + rng.normal(0, np.radians(0.3), 6)).T_base_flange for _ in range(6)])
    run = calibrate(aruco_scene, observations(aruco_scene, Ts, 0.2, seed=1))
    assert run.calibration.extra["verdict"] == "degenerate"
    assert "barely" in run.calibration.extra["advice"]


def test_few_noisy_poses_need_more_and_say_how_many(aruco_scene):
    obs = observations(aruco_scene, poses(aruco_scene, 5, seed=40)[1], 1.0, seed=41)
    ex = calibrate(aruco_scene, obs).calibration.extra
    assert ex["verdict"] == "needs more poses"
    assert ex["more_poses"] > 1 and f"about {ex['more_poses']} more poses with" in ex["advice"]
    assert "camera's" in ex["advice"]
    # random poses (not chosen for the weak direction) reach the targets with at most ~3x that many more
    more = observations(aruco_scene, poses(aruco_scene, 5 + 3 * ex["more_poses"], seed=42)[1], 1.0, seed=43)
    assert calibrate(aruco_scene, more).calibration.extra["verdict"] == "good"


def test_too_few_frames_and_non_convergence_raise(aruco_scene):
    obs = observations(aruco_scene, poses(aruco_scene, 6, seed=50)[1], 0.5, seed=51)
    with pytest.raises(InputError, match="only 2 usable frames"):
        calibrate(aruco_scene, obs[:2])
    with pytest.raises(InputError, match="did not converge"):
        calibrate(aruco_scene, obs, max_iterations=1)


def test_refine_intrinsics_recovers_focal_length_and_refuses_few_poses(charuco_scene):
    from dataclasses import replace

    obs = observations(charuco_scene, poses(charuco_scene, 12, seed=60)[1], 0.0, seed=61)
    wrong = replace(charuco_scene.camera, fx=charuco_scene.camera.fx * 1.01, cy=charuco_scene.camera.cy - 3)
    run = calibrate_observations(obs, charuco_scene.spec, wrong, CalibrateConfig(refine_intrinsics=True))
    cam = run.camera
    assert abs(cam.fx - charuco_scene.camera.fx) < 0.05 and abs(cam.cy - charuco_scene.camera.cy) < 0.05
    assert pose_error(run.calibration.T_camera_base, charuco_scene.T_camera_base)[0] < 1e-4
    with pytest.raises(InputError, match="refine_intrinsics needs at least 8"):
        calibrate_observations(obs[:5], charuco_scene.spec, wrong, CalibrateConfig(refine_intrinsics=True))


def test_joint_noise_option_absorbs_small_joint_errors(charuco_scene, ur5_model):
    qs, Ts = poses(charuco_scene, 10, seed=70)
    rng = np.random.default_rng(71)
    read = qs + rng.normal(0, np.radians(0.1), qs.shape)
    T_read = np.array([ur5_model.fk(q).T_base_flange for q in read])
    obs = observations(charuco_scene, T_read, 0.1, seed=72, corners_from=Ts)
    plain = calibrate(charuco_scene, [o for o in obs])
    cfg = CalibrateConfig(joint_noise_deg=0.1)
    noisy = calibrate_observations(observations(charuco_scene, T_read, 0.1, seed=72, corners_from=Ts),
                                   charuco_scene.spec, charuco_scene.camera, cfg, ur5_model,
                                   {i: q for i, q in enumerate(read)})
    e_plain = pose_error(plain.calibration.T_camera_base, charuco_scene.T_camera_base)[0]
    e_noisy = pose_error(noisy.calibration.T_camera_base, charuco_scene.T_camera_base)[0]
    assert e_noisy < e_plain and noisy.calibration.extra["reprojection_rms_px"] < 0.3
    assert len(noisy.calibration.extra["joint_errors_deg"]) == 10
    with pytest.raises(InputError, match="joint_noise_deg"):
        calibrate_observations(obs[:4], charuco_scene.spec, charuco_scene.camera, cfg, ur5_model,
                               {i: q for i, q in enumerate(read)})


def test_polished_starts_find_the_basin_the_raw_starts_miss(aruco_scene):
    """Few poses: the closed-form start with the lowest raw cost leads gtsam to a wrong minimum (2.5 m off,
    RMS 11.5 px); ranking the starts after refine's polish picks the right one (docs/benchmarks.md, "Answered
    investigations")."""
    obs = observations(aruco_scene, poses(aruco_scene, 4, seed=104)[1], 1.0, seed=204)
    run = calibrate(aruco_scene, obs)
    assert run.calibration.extra["reprojection_rms_px"] < 1.5
    assert pose_error(run.calibration.T_camera_base, aruco_scene.T_camera_base)[0] < 0.05
