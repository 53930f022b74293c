"""Refinement, outliers, order independence, uncertainty and verdicts on synthetic data with known truth, for a
fixed camera (eye-to-hand) and a camera on the flange (eye-in-hand)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_observations
from armsight.labeler.calibration.mount import EYE_IN_HAND, chain_pose
from armsight.labeler.calibration.quality import readable_covariance
from armsight.labeler.calibration.refine import information_matrix
from armsight.labeler.errors import InputError
from armsight.labeler.transforms import invert, pose_error

from .conftest import calibrate, observations, poses, unknowns_of


@pytest.mark.parametrize("kind", ["aruco", "charuco"])
def test_exact_recovery_without_noise(kind, mount_scenes):
    scene = mount_scenes[kind]
    obs = observations(scene, poses(scene, 8, seed=21)[1], 0.0, seed=0)
    run = calibrate(scene, obs)
    c = run.calibration
    truth = ({"T_camera_base": scene.T_camera_base, "T_flange_marker": scene.T_flange_marker}
             if scene.mount != EYE_IN_HAND else
             {"T_flange_camera": scene.T_flange_camera, "T_base_target": scene.T_base_target})
    assert c.mount == scene.mount and c.to_json()["mount"] == scene.mount
    for name, true in truth.items():
        dt, dr = pose_error(getattr(c, name), true)
        assert dt * 1000 <= 0.01 and np.degrees(dr) <= 0.001, (kind, name, dt, dr)
    assert c.extra["reprojection_rms_px"] < 1e-3


def _crb_std(scene, obs, sigma):
    info = information_matrix(scene.X, scene.Y, [chain_pose(scene.mount, o.T_base_flange) for o in obs],
                              [scene.spec.object_points()[o.ids] for o in obs], scene.camera, sigma)
    return np.sqrt(np.diag(readable_covariance(np.linalg.inv(info), scene.X, scene.Y, scene.mount)))


def _camera_pose_error(run, scene) -> tuple[float, float]:
    """Error of the camera pose the verdict judges: T_camera_base, or T_flange_camera on the hand."""
    if scene.mount == EYE_IN_HAND:
        return pose_error(run.calibration.T_flange_camera, scene.T_flange_camera)
    return pose_error(run.calibration.T_camera_base, scene.T_camera_base)


def _readable_error(run, scene) -> np.ndarray:
    """The camera pose's error in the readable axes of the std fields ([rot, trans], rad and m): camera axes
    for T_camera_base, flange axes for T_flange_camera (where its origin is on the flange)."""
    from armsight.labeler.transforms import rotvec_from_matrix

    if scene.mount == EYE_IN_HAND:
        est, true = run.calibration.T_flange_camera, scene.T_flange_camera
    else:
        est, true = run.calibration.T_camera_base, scene.T_camera_base
    return np.concatenate([rotvec_from_matrix(est[:3, :3] @ true[:3, :3].T), est[:3, 3] - true[:3, 3]])


def test_noisy_recovery_within_noise_derived_tolerance(mount_scenes):
    scene = mount_scenes["aruco"]
    sigma = 0.5
    obs = observations(scene, poses(scene, 15, seed=3)[1], sigma, seed=4)
    run = calibrate(scene, obs)
    crb = _crb_std(scene, obs, sigma)
    dt, dr = _camera_pose_error(run, scene)
    # 4 sigma of the Cramer-Rao bound at the truth (3 dof each)
    assert dt <= 4 * np.linalg.norm(crb[3:6]) and dr <= 4 * np.linalg.norm(crb[0:3])
    assert abs(run.refined.sigma_px - sigma) < 0.15 * sigma
    # the reported std is the bound at the estimate: close to the bound at the truth
    reported = np.array(run.calibration.extra["std_translation_mm"]) / 1000
    assert np.allclose(reported, crb[3:6], rtol=0.25)


def test_eye_in_hand_std_is_honest_over_repeated_captures(hand_aruco_scene):
    """Over repeated noisy captures T_flange_camera's errors, per readable axis (flange axes), divided by the
    std calibration.json reports, have an RMS near 1 (the std means what it says, in the axes it names)."""
    scene = hand_aruco_scene
    _, Ts = poses(scene, 10, seed=80)
    z = []
    for k in range(10):
        run = calibrate(scene, observations(scene, Ts, 0.5, seed=300 + k))
        ex = run.calibration.extra
        std = np.concatenate([np.radians(ex["std_rotation_deg"]), np.array(ex["std_translation_mm"]) / 1000])
        z.append(_readable_error(run, scene) / std)
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((rms > 0.4) & (rms < 1.8)), rms      # 10 draws per axis: RMS of N(0, 1) within ~0.45..1.6


def test_wrong_joint_reading_is_rejected_as_outlier(mount_scenes, ur5_model):
    scene = mount_scenes["aruco"]
    qs, Ts = poses(scene, 12, seed=8)
    bad = qs.copy()
    bad[5, 1] += np.radians(3.0)            # one wrong shoulder reading
    T_read = np.array([ur5_model.fk(q).T_base_flange for q in bad])
    obs = observations(scene, T_read, 0.3, seed=9, corners_from=Ts)
    run = calibrate(scene, obs)
    rejected = {r["frame"]: r["reason"] for r in run.calibration.extra["frames_rejected"]}
    assert list(rejected) == [5] and "outlier" in rejected[5]
    dt, _ = _camera_pose_error(run, scene)
    assert dt < 0.003


def test_frame_order_does_not_change_the_result(mount_scenes):
    scene = mount_scenes["charuco"]
    obs = observations(scene, poses(scene, 8, seed=13)[1], 0.5, seed=14)
    a = unknowns_of(calibrate(scene, obs))
    perm = np.random.default_rng(0).permutation(len(obs))
    shuffled = [obs[i] for i in perm]
    for new_index, o in enumerate(shuffled):        # renamed frames too
        o.frame = 100 - new_index
    b = unknowns_of(calibrate(scene, shuffled))
    assert np.allclose(a[0], b[0], atol=1e-9) and np.allclose(a[1], b[1], atol=1e-9)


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


def test_joint_noise_option_absorbs_small_joint_errors(mount_scenes, ur5_model):
    scene = mount_scenes["charuco"]
    qs, Ts = poses(scene, 10, seed=70)
    rng = np.random.default_rng(71)
    read = qs + rng.normal(0, np.radians(0.1), qs.shape)
    T_read = np.array([ur5_model.fk(q).T_base_flange for q in read])
    obs = observations(scene, T_read, 0.1, seed=72, corners_from=Ts)
    plain = calibrate(scene, [o for o in obs])
    cfg = CalibrateConfig(joint_noise_deg=0.1, mount=scene.mount)
    noisy = calibrate_observations(observations(scene, T_read, 0.1, seed=72, corners_from=Ts),
                                   scene.spec, scene.camera, cfg, ur5_model, {i: q for i, q in enumerate(read)})
    e_plain = _camera_pose_error(plain, scene)[0]
    e_noisy = _camera_pose_error(noisy, scene)[0]
    assert e_noisy < e_plain and noisy.calibration.extra["reprojection_rms_px"] < 0.3
    errors = noisy.calibration.extra["joint_errors_deg"]
    assert len(errors) == 10
    # the estimated corrections follow the true ones (true - read): the chain Jacobian has the right sign
    est = np.array([errors[str(i)] for i in range(10)])
    true = np.degrees(qs - read)
    assert np.corrcoef(est.ravel(), true.ravel())[0, 1] > 0.5
    with pytest.raises(InputError, match="joint_noise_deg"):
        calibrate_observations(obs[:4], scene.spec, scene.camera, cfg, ur5_model,
                               {i: q for i, q in enumerate(read)})


def test_eye_in_hand_pose_noise_is_estimated_per_frame(hand_charuco_scene):
    """Flange poses as measurements on the hand camera: perturbed poses, the pose-noise model absorbs them."""
    from scipy.spatial.transform import Rotation

    from armsight.labeler.transforms import make_transform

    scene = hand_charuco_scene
    _, Ts = poses(scene, 10, seed=90)
    rng = np.random.default_rng(91)
    noisy = np.array([T @ make_transform(Rotation.from_rotvec(rng.normal(0, np.radians(0.05), 3)).as_matrix(),
                                         rng.normal(0, 0.0005, 3)) for T in Ts])
    cfg = CalibrateConfig(mount=scene.mount, pose_noise_deg=0.05, pose_noise_mm=0.5)
    plain = calibrate(scene, observations(scene, noisy, 0.2, seed=92, corners_from=Ts))
    run = calibrate_observations(observations(scene, noisy, 0.2, seed=92, corners_from=Ts), scene.spec,
                                 scene.camera, cfg, pose_noise=True)
    assert len(run.calibration.extra["flange_pose_errors"]) == 10
    assert _camera_pose_error(run, scene)[0] < _camera_pose_error(plain, scene)[0]
    assert run.calibration.extra["reprojection_rms_px"] < plain.calibration.extra["reprojection_rms_px"]


def test_eye_in_hand_verdict_names_the_hand_camera(hand_aruco_scene, ur5_model):
    scene = hand_aruco_scene
    ex = calibrate(scene, observations(scene, poses(scene, 5, seed=40)[1], 1.0, seed=41)).calibration.extra
    assert ex["verdict"] == "needs more poses" and "T_flange_camera" in ex["advice"]
    assert "camera" in ex["advice"] and "std_base_target_translation_mm" in ex
    assert "T_flange_camera: flange axes" in ex["std_frames"]
    q0 = poses(scene, 1, seed=30)[0][0]
    qs = np.array([q0 + np.array([0, 0, 0, 0, 0, d]) for d in np.radians([-40, -25, -10, 5, 20, 35])])
    Ts = np.array([ur5_model.fk(q).T_base_flange for q in qs])
    ex = calibrate(scene, observations(scene, Ts, 0.2, seed=1)).calibration.extra
    assert ex["verdict"] == "degenerate" and "one axis" in ex["advice"]


def test_mixed_mounts_and_an_unknown_mount_are_refused(hand_aruco_scene, aruco_scene):
    from armsight.labeler.calibration.handeye import closed_form_starts
    from armsight.labeler.calibration.refine import refine

    obs = observations(aruco_scene, poses(aruco_scene, 4, seed=2)[1], 0.0, seed=0)
    obs += observations(hand_aruco_scene, poses(hand_aruco_scene, 4, seed=2)[1], 0.0, seed=0)
    starts, _ = closed_form_starts(np.array([o.T_chain for o in obs]), np.array([o.T_camera_marker for o in obs]))
    with pytest.raises(ValueError, match="mix mounts"):
        refine(obs, aruco_scene.spec.object_points(), aruco_scene.camera, starts)
    with pytest.raises(InputError, match="mount must be one of"):
        CalibrateConfig(mount="eye-on-base")
    assert np.allclose(obs[-1].T_chain, invert(obs[-1].T_base_flange))


def test_polished_starts_find_the_basin_the_raw_starts_miss(aruco_scene):
    """Few poses: the closed-form start with the lowest raw cost leads gtsam to a wrong minimum (2.5 m off,
    RMS 11.5 px); ranking the starts after refine's polish picks the right one (docs/benchmarks.md, "Answered
    investigations")."""
    obs = observations(aruco_scene, poses(aruco_scene, 4, seed=104)[1], 1.0, seed=204)
    run = calibrate(aruco_scene, obs)
    assert run.calibration.extra["reprojection_rms_px"] < 1.5
    assert pose_error(run.calibration.T_camera_base, aruco_scene.T_camera_base)[0] < 0.05
