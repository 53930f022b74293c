"""One fixed camera without joint readings (estimator/inference/fixed_camera.py): simulated recordings with known truth,
keypoints projected with noise, each frame first lifted alone (the per-image kinematic fit), then together."""

from __future__ import annotations

import numpy as np
import pytest

from armsight.estimator.inference.fixed_camera import FrameObservation, consensus, fixed_camera_pose, recording_type
from armsight.estimator.inference.lifting import fit_kinematics, keypoints_base_m
from armsight.labeler.camera import CameraIntrinsics, in_image, project_points
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import robot_spec
from armsight.labeler.transforms import invert, look_at, make_transform, matrix_from_rotvec, transform_points

CAMERA = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)


@pytest.fixture(scope="module")
def ur5() -> RobotModel:
    return RobotModel(robot_spec("ur5"))


def recording(model: RobotModel, seed: int, frames: int = 12, noise_px: float = 1.5, depth_noise: float = 0.03):
    """One fixed camera 2.3 m from the robot, ``frames`` random configurations all in the image; per frame the
    noisy keypoints (px), noisy depths (m) and the true camera-frame keypoints."""
    rng = np.random.default_rng(seed)
    T = invert(look_at([2.0, 0.8, 1.0], [0, 0, 0.4]))
    lo, hi = np.maximum(model.lower_limits, -np.pi), np.minimum(model.upper_limits, np.pi)
    out = []
    while len(out) < frames:
        q = rng.uniform(lo, hi)
        points_base = keypoints_base_m(model, q)
        points = transform_points(T, points_base)
        uv = project_points(CAMERA, points)
        if points_base[1:, 2].min() < 0.05 or not np.all(in_image(CAMERA, uv, 5.0)):
            continue
        out.append((uv + rng.normal(0, noise_px, uv.shape), points[:, 2] * (1 + rng.normal(0, depth_noise, len(uv))),
                    points))
    return T, out, rng


def observations(model: RobotModel, frames, wrong=(), rng=None):
    """Each frame lifted alone (the pipeline's per-image fit), as the shared fit's starts; ``wrong`` frames get
    keypoints of something else: the whole arm shifted by 80 px and scattered by 30 px."""
    obs, alone = [], []
    for k, (uv, depths, _) in enumerate(frames):
        if k in wrong:
            uv = uv + np.array([80.0, -40.0]) + rng.normal(0, 30.0, uv.shape)
        r = fit_kinematics(model, uv, CAMERA, depths_m=depths, confidence=np.ones(len(uv)), restarts=0,
                           max_evaluations=50)
        alone.append(r)
        obs.append(FrameObservation(k, uv, depths, np.ones(len(uv)), r.q if r.ok else None,
                                    r.T_camera_base if r.ok else None))
    return obs, alone


def test_the_shared_base_beats_every_per_image_figure(ur5):
    T, frames, _ = recording(ur5, seed=0)
    obs, alone = observations(ur5, frames)
    pose = fixed_camera_pose(ur5, obs, CAMERA)
    assert pose.ok and set(pose.q) == set(range(len(frames)))
    per_image_base = np.median([np.linalg.norm(r.base_camera_m - f[2][0]) for r, f in zip(alone, frames)])
    shared_base = np.linalg.norm(pose.T_camera_base[:3, 3] - T[:3, 3])
    assert shared_base < 0.5 * per_image_base and shared_base < 0.01
    # the base's z axis (the part of its rotation the keypoints determine) too
    assert np.degrees(np.arccos(np.clip(pose.T_camera_base[:3, 2] @ T[:3, 2], -1, 1))) < 2.0
    per_image_joints = np.median([np.linalg.norm(r.joints_camera_m - f[2][1:], axis=1) for r, f in zip(alone, frames)])
    shared_joints = np.median([np.linalg.norm(pose.joints_camera_m(ur5, k)[1:] - f[2][1:], axis=1)
                               for k, f in enumerate(frames)])
    assert shared_joints < 0.7 * per_image_joints
    assert all(np.isfinite(v) and v < 5.0 for v in pose.reprojection_median_px.values())


def test_wrong_keypoints_in_a_third_of_the_frames_do_not_move_the_base(ur5):
    T, frames, rng = recording(ur5, seed=1)
    clean = fixed_camera_pose(ur5, observations(ur5, frames)[0], CAMERA)
    wrong = (1, 4, 7, 10)
    obs, alone = observations(ur5, frames, wrong, rng)
    pose = fixed_camera_pose(ur5, obs, CAMERA)
    assert pose.ok
    moved = np.linalg.norm(pose.T_camera_base[:3, 3] - clean.T_camera_base[:3, 3])
    assert moved < 0.02
    assert np.linalg.norm(pose.T_camera_base[:3, 3] - T[:3, 3]) < 0.02
    # the good frames' joints stay as good as without the wrong ones
    good = [k for k in range(len(frames)) if k not in wrong]
    err = [np.median(np.linalg.norm(pose.joints_camera_m(ur5, k)[1:] - frames[k][2][1:], axis=1)) for k in good]
    err_clean = [np.median(np.linalg.norm(clean.joints_camera_m(ur5, k)[1:] - frames[k][2][1:], axis=1))
                 for k in good]
    assert np.median(err) < np.median(err_clean) + 0.01
    # the wrong frames did not take part in the shared fit (left out as disagreeing, or dropped as outliers)
    assert not set(wrong) & (set(pose.shared_frames) - set(pose.outlier_frames))


def test_consensus_takes_the_pose_most_frames_agree_with():
    rng = np.random.default_rng(3)
    truth = make_transform(matrix_from_rotvec([0.3, -0.2, 0.1]), [0.1, -0.2, 2.5])
    starts = []
    for k in range(9):
        T = truth.copy()
        T[:3, 3] += rng.normal(0, 0.02, 3)
        if k % 3 == 0:       # a third far off
            T[:3, 3] += [0.6, 0.0, 0.4]
        starts.append(T)
    T, support = consensus(starts)
    assert sorted(support) == [k for k in range(9) if k % 3]
    assert np.linalg.norm(T[:3, 3] - truth[:3, 3]) < 0.03


def test_the_recording_type_weighs_every_frame_and_one_confident_frame_cannot_veto():
    robots = ["ur3", "ur5", "ur10"]
    frames = [np.array([0.05, 0.15, 0.8])] * 9 + [np.array([0.0, 1.0, 0.0])]
    robot, evidence = recording_type(frames, robots)
    assert robot == "ur10" and evidence["ur10"] > evidence["ur5"]
    # a split recording goes to the type the frames are surer of together, not to the bare majority
    split = [np.array([0.1, 0.45, 0.45 + 0.0])] * 6 + [np.array([0.0, 0.95, 0.05])] * 4
    assert recording_type(split, robots)[0] == "ur5"


def test_frames_without_their_own_fit_get_a_start_and_unusable_frames_fail_clearly(ur5):
    T, frames, _ = recording(ur5, seed=2, frames=4)
    obs = [FrameObservation(k, uv, d, np.ones(len(uv))) for k, (uv, d, _) in enumerate(frames)]
    pose = fixed_camera_pose(ur5, obs, CAMERA)        # no image-only fit given: each frame gets a loose start
    assert pose.ok and set(pose.q) == {0, 1, 2, 3}
    assert np.linalg.norm(pose.T_camera_base[:3, 3] - T[:3, 3]) < 0.03
    blind = [FrameObservation(k, uv, d, np.zeros(len(uv))) for k, (uv, d, _) in enumerate(frames)]
    pose = fixed_camera_pose(ur5, blind, CAMERA)      # no keypoint confident enough anywhere
    assert not pose.ok and "image-only fit" in pose.reason and not pose.q
