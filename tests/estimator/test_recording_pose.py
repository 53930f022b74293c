"""recording_pose: one T_camera_base from many frames of a fixed camera, against synthetic truth."""

from __future__ import annotations

import numpy as np
import pytest

from armsight.estimator.inference.lifting import keypoints_base_m
from armsight.estimator.inference.recording_pose import METHODS, FrameKeypoints, camera_base_from_recording
from armsight.labeler.camera import preset, project_points
from armsight.labeler.errors import InputError
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import robot_spec
from armsight.labeler.transforms import invert, look_at, pose_error, transform_points


@pytest.fixture(scope="module")
def ur5():
    return RobotModel(robot_spec("ur5"))


def scene(model, frames=12, noise_px=1.5, depth_ratio=1.0, depth_noise_m=0.05, seed=0, shifted=()):
    """Frames of a UR5 seen by a Kinect v2 2 m away: true keypoints projected, plus Gaussian pixel noise,
    depths scaled by ``depth_ratio`` (a network's per-recording bias) plus noise; frames in ``shifted`` have
    every keypoint 60 px off. Returns (T_camera_base, camera, frames)."""
    rng = np.random.default_rng(seed)
    cam = preset("kinect_v2")
    T_camera_base = invert(look_at([1.6, -1.2, 1.1], [0.0, 0.0, 0.4]))
    lo, hi = np.maximum(model.lower_limits, -np.pi), np.minimum(model.upper_limits, np.pi)
    out = []
    for i in range(frames):
        q = rng.uniform(lo, hi)
        points = transform_points(T_camera_base, keypoints_base_m(model, q))
        kp = project_points(cam, points) + rng.normal(0.0, noise_px, (len(points), 2))
        if i in shifted:
            kp = kp + np.array([60.0, -45.0])
        depths = points[:, 2] * depth_ratio + rng.normal(0.0, depth_noise_m, len(points))
        out.append(FrameKeypoints(i, q, kp, depths, np.ones(len(points))))
    return T_camera_base, cam, out


def errors(pose, truth):
    t_m, r_rad = pose_error(pose.T_camera_base, truth)
    return t_m, np.degrees(r_rad)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_recovers_the_pose_of_unbiased_keypoints(ur5, method):
    truth, cam, frames = scene(ur5)
    pose = camera_base_from_recording(ur5, frames, cam, method=method, bootstrap=10)
    assert pose.ok, pose.reason
    t_m, r_deg = errors(pose, truth)
    assert t_m < (0.03 if method == "rigid" else 0.01)
    assert r_deg < 1.5
    assert pose.frames_used == list(range(12)) and pose.keypoints_used == 12 * 7
    assert 0.5 < pose.reprojection_median_px < 4.0
    # the poses it considered and did not return: none for the Kabsch fit, distinct from the answer otherwise
    if method == "rigid":
        assert pose.alternatives == []
    else:
        assert pose.alternatives and all(np.abs(T - pose.T_camera_base).max() > 1e-3 for T in pose.alternatives)
        assert all(T.shape == (4, 4) for T in pose.alternatives)


def test_biased_depths_move_the_rigid_fit_and_the_hybrid_one_as_far_as_they_agree(ur5):
    # the network's depths 8 % too far, a per-recording bias: the rigid fit inherits it whatever the scatter,
    # PnP never does; the hybrid fit weighs the depths by their own scatter, so it follows depths that agree
    # with each other (0.02 m) and the 2D keypoints where the depths scatter as the network's do (0.2 m)
    err = {}
    for scatter in (0.02, 0.2):
        truth, cam, frames = scene(ur5, depth_ratio=1.08, depth_noise_m=scatter)
        err[scatter] = {m: errors(camera_base_from_recording(ur5, frames, cam, method=m, bootstrap=0), truth)[0]
                        for m in METHODS}
    for scatter in err:
        assert err[scatter]["rigid"] > 0.15
        assert err[scatter]["pnp"] < 0.02
    assert err[0.02]["hybrid"] > 0.10
    assert err[0.2]["hybrid"] < 0.03


def test_a_frame_whose_keypoints_are_off_is_flagged_and_does_not_drag_the_pose(ur5):
    truth, cam, frames = scene(ur5, shifted=(3,))
    pose = camera_base_from_recording(ur5, frames, cam, bootstrap=0)
    assert errors(pose, truth)[0] < 0.03
    flagged = [r["frame"] for r in pose.frames_rejected]
    assert flagged == [3]
    assert pose.per_frame_median_px[3] > 30.0


def test_the_bootstrap_spread_grows_with_the_keypoint_noise(ur5):
    spreads = []
    for noise in (1.0, 6.0):
        truth, cam, frames = scene(ur5, noise_px=noise, seed=2)
        pose = camera_base_from_recording(ur5, frames, cam, bootstrap=30)
        assert len(pose.std_translation_mm) == 3 and len(pose.std_rotation_deg) == 3
        spreads.append(np.linalg.norm(pose.std_translation_mm))
        # the spread is an honest scale of the error: the error is within a few sigma
        assert errors(pose, truth)[0] * 1000.0 < 5.0 * spreads[-1] + 5.0
    assert spreads[1] > 2.0 * spreads[0]


def test_the_calibration_json_has_the_contract_keys(ur5):
    truth, cam, frames = scene(ur5)
    data = camera_base_from_recording(ur5, frames, cam, bootstrap=10).to_calibration_json()
    assert np.allclose(np.asarray(data["T_camera_base"])[3], [0, 0, 0, 1])
    assert data["method"] == "markerless" and data["frames_used"] == 12
    assert data["verdict"] in ("good", "needs more poses", "degenerate")
    assert len(data["std_translation_mm"]) == 3


def test_too_little_input_is_a_reason_and_bad_input_an_error(ur5):
    truth, cam, frames = scene(ur5, frames=3)
    one = camera_base_from_recording(ur5, frames[:1], cam)
    assert not one.ok and "2" in one.reason and one.verdict == "degenerate"
    unsure = [FrameKeypoints(f.frame, f.q, f.keypoints_px, f.depths_m, np.zeros(7)) for f in frames]
    none = camera_base_from_recording(ur5, unsure, cam)
    assert not none.ok and "usable keypoints" in none.reason
    assert [r["frame"] for r in none.frames_rejected] == [0, 1, 2]
    wrong = [FrameKeypoints(0, frames[0].q[:5], *[getattr(frames[0], a) for a in ("keypoints_px", "depths_m",
                                                                                  "confidence")]), frames[1]]
    with pytest.raises(InputError, match="5 joint readings"):
        camera_base_from_recording(ur5, wrong, cam)
    with pytest.raises(ValueError, match="method"):
        camera_base_from_recording(ur5, frames, cam, method="magic")
