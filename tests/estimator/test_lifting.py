"""Lifting keypoints to 3D: synthetic scenes with known truth (seeded), projected with OpenCV's camera model,
lifted by PnP against FK and by the kinematic fit, compared to the truth."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from armsight.estimator.inference.lifting import (
    MODE_FIT,
    MODE_PNP,
    FitProblem,
    LiftResult,
    fit_kinematics,
    fit_residuals,
    initial_pose_from_points,
    keypoints_base_m,
    pnp_with_joints,
    points_from_depths,
)
from armsight.labeler.camera import CameraIntrinsics, in_image, preset, project_points
from armsight.labeler.errors import InputError
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import robot_spec
from armsight.labeler.transforms import (
    invert,
    look_at,
    make_transform,
    matrix_from_rotvec,
    pose_error,
    rotvec_from_matrix,
    transform_points,
)

PLAIN = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)
CAMERAS = {"plain": PLAIN, "kinect": preset("kinect_v2")}    # the Kinect preset has radial distortion


@pytest.fixture(scope="module")
def robots() -> dict[str, RobotModel]:
    return {name: RobotModel(robot_spec(name)) for name in ("ur5", "iiwa")}


def make_scene(model: RobotModel, camera: CameraIntrinsics, rng: np.random.Generator,
               distance_m: tuple[float, float] = (1.5, 3.0)):
    """Random q within limits (+-pi), a camera 1.5-3 m away looking at the arm, every keypoint in the image
    (5 px margin) and above the floor. Returns q, T_camera_base, keypoints in the camera frame, pixels."""
    lo, hi = np.maximum(model.lower_limits, -np.pi), np.minimum(model.upper_limits, np.pi)
    for _ in range(500):
        q = rng.uniform(lo, hi)
        d, azimuth, height = rng.uniform(*distance_m), rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 1.2)
        T_camera_base = invert(look_at([d * np.cos(azimuth), d * np.sin(azimuth), height], [0, 0, 0.4]))
        points_base = keypoints_base_m(model, q)
        points_camera = transform_points(T_camera_base, points_base)
        uv = project_points(camera, points_camera)
        if points_base[1:, 2].min() > 0.05 and np.all(in_image(camera, uv, 5.0)):
            return q, T_camera_base, points_camera, uv
    raise RuntimeError("no scene found")


def lifted(result: LiftResult) -> np.ndarray:
    """Base then joints, camera frame (m)."""
    return np.vstack([result.base_camera_m, result.joints_camera_m])


def perturbed_pose(rng: np.random.Generator, T: np.ndarray, shift_m: float = 0.1, angle_deg: float = 5.0):
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    dT = make_transform(matrix_from_rotvec(axis / np.linalg.norm(axis) * np.deg2rad(angle_deg)),
                        direction / np.linalg.norm(direction) * shift_m)
    return dT @ T


def with_outliers(rng: np.random.Generator, uv: np.ndarray, indices, offset_px: float = 80.0) -> np.ndarray:
    out = uv.copy()
    angles = rng.uniform(0, 2 * np.pi, len(indices))
    out[list(indices)] += offset_px * np.column_stack([np.cos(angles), np.sin(angles)])
    return out


def pnp_sigma_m(camera: CameraIntrinsics, T_camera_base: np.ndarray, used_base: np.ndarray,
                points_base: np.ndarray, noise_px: float) -> np.ndarray:
    """First-order std (m) of each of ``points_base`` in the camera frame when the pose is estimated by
    least squares from ``used_base`` with ``noise_px`` of 2D noise: sigma^2 (A^T A)^-1 over (rvec, t),
    mapped through d p_camera / d (rvec, t)."""
    rvec, t = rotvec_from_matrix(T_camera_base[:3, :3]), T_camera_base[:3, 3]
    _, J = cv2.projectPoints(used_base.reshape(-1, 1, 3), rvec, t, camera.K, camera.dist)
    cov = noise_px ** 2 * np.linalg.inv(J[:, :6].T @ J[:, :6])
    _, dR = cv2.Rodrigues(rvec)
    sigmas = []
    for p in points_base:
        G = np.hstack([np.column_stack([dR[i].reshape(3, 3) @ p for i in range(3)]), np.eye(3)])
        sigmas.append(np.sqrt(np.trace(G @ cov @ G.T)))
    return np.array(sigmas)


# ------------------------------------------------------------------------------------------- exact data

@pytest.mark.parametrize("camera_name", list(CAMERAS))
@pytest.mark.parametrize("robot", ["ur5", "iiwa"])
def test_pnp_recovers_the_exact_pose(robots, robot, camera_name):
    model, camera = robots[robot], CAMERAS[camera_name]
    rng = np.random.default_rng(0)
    for _ in range(3):
        q, T_true, points_camera, uv = make_scene(model, camera, rng)
        result = pnp_with_joints(model, q, uv, camera)
        assert result.ok and result.mode == MODE_PNP, result.reason
        dt_m, dangle = pose_error(result.T_camera_base, T_true)
        assert dt_m < 1e-6 and dangle < 1e-6
        assert np.abs(lifted(result) - points_camera).max() < 1e-6
        assert result.inliers.all() and result.reprojection_rms_px < 1e-6


@pytest.mark.parametrize("camera_name", list(CAMERAS))
@pytest.mark.parametrize("robot", ["ur5", "iiwa"])
def test_fit_recovers_joints_from_a_perturbed_start_with_depths(robots, robot, camera_name):
    model, camera = robots[robot], CAMERAS[camera_name]
    rng = np.random.default_rng(1)
    # the joints the joint origins determine: UR's wrist 2 and 3 move no later origin, the iiwa's joint 7
    # neither, and the first joint trades off with the camera's rotation about the base z axis
    determined = {"ur5": [1, 2, 3], "iiwa": [1, 2, 3, 4, 5]}[robot]
    for _ in range(2):
        q, T_true, points_camera, uv = make_scene(model, camera, rng)
        q0 = np.clip(q + rng.choice([-0.2, 0.2], model.dof), model.lower_limits, model.upper_limits)
        result = fit_kinematics(model, uv, camera, points_camera[:, 2], q0, perturbed_pose(rng, T_true))
        assert result.ok and result.mode == MODE_FIT, result.reason
        # 1 um, far inside the 1 mm asked: the weak prior on q, re-centred for the second pass, pulls the
        # joints by micrometres without that re-centring
        assert np.linalg.norm(lifted(result) - points_camera, axis=1).max() < 1e-6
        assert np.abs(result.q[determined] - q[determined]).max() < 1e-5
        assert np.flatnonzero(result.q_observable).tolist() == determined
        assert any(model.spec.joints[-1] in w for w in result.warnings)
        assert np.all(model.within_limits(result.q))


@pytest.mark.parametrize("robot", ["ur5", "iiwa"])
def test_fit_with_depths_needs_no_start(robots, robot):
    """Kabsch on the depth-lifted keypoints at the zero config and four random q seeds."""
    model = robots[robot]
    q, _, points_camera, uv = make_scene(model, PLAIN, np.random.default_rng(2))
    result = fit_kinematics(model, uv, PLAIN, points_camera[:, 2])
    assert result.ok, result.reason
    assert np.linalg.norm(lifted(result) - points_camera, axis=1).max() < 1e-3


def test_fit_without_depths_converges_from_a_moderate_start(robots):
    """The basin without depths: a UR5 from q 0.3 rad off on every joint, the pose from PnP against FK at
    that q (30 of 30 random scenes converged when this was written; at 0.5 rad, 28). Without depths each
    link's tilt towards or away from the camera is two-fold ambiguous, so the start must be this close."""
    model = robots["ur5"]
    rng = np.random.default_rng(3)
    for _ in range(3):
        q, _, points_camera, uv = make_scene(model, PLAIN, rng)
        q0 = np.clip(q + rng.choice([-0.3, 0.3], model.dof), model.lower_limits, model.upper_limits)
        result = fit_kinematics(model, uv, PLAIN, None, q0)
        assert result.ok, result.reason
        assert np.linalg.norm(lifted(result) - points_camera, axis=1).max() < 1e-3
        assert result.reprojection_rms_px < 1e-3


# ------------------------------------------------------------------------------------------- robustness

@pytest.mark.parametrize("robot", ["ur5", "iiwa"])
def test_pnp_marks_outliers_and_is_limited_by_the_noise(robots, robot):
    """1.5 px noise and two keypoints 80 px off (ten times RANSAC's 8 px threshold): RANSAC rejects exactly
    those two, and each joint is within 4 sigma (+1 mm) of the truth, sigma the first-order spread that
    1.5 px gives at this distance and geometry (here 5-35 mm: 1.5 px is 5 mm across at 2 m, the depth of
    a 1 m arm is worse), and at the least-squares pose on the true inliers. A pose outside that must come
    with the warning that a mirrored pose fits as well (a near-planar arm)."""
    model = robots[robot]
    rng = np.random.default_rng(4)
    accurate = 0
    for _ in range(4):
        q, T_true, points_camera, uv = make_scene(model, PLAIN, rng, (1.5, 2.5))
        bad = rng.choice(np.arange(1, model.dof + 1), 2, replace=False)
        noisy = with_outliers(rng, uv + rng.normal(0, 1.5, uv.shape), bad)
        result = pnp_with_joints(model, q, noisy, PLAIN)
        assert result.ok, result.reason
        assert np.flatnonzero(~result.inliers).tolist() == sorted(bad)
        assert result.reprojection_rms_px < 3 * 1.5
        good = result.inliers
        points_base = keypoints_base_m(model, q)
        sigma = pnp_sigma_m(PLAIN, T_true, points_base[good], points_base, 1.5)
        error = np.linalg.norm(lifted(result) - points_camera, axis=1)
        if not np.all(error < 4 * sigma + 1e-3):
            assert any("ambiguous" in w for w in result.warnings), (error, sigma)
            continue
        accurate += 1
        rvec, tvec = cv2.solvePnPRefineLM(points_base[good], noisy[good], PLAIN.K, PLAIN.dist,
                                          rotvec_from_matrix(T_true[:3, :3]).reshape(3, 1),
                                          T_true[:3, 3].reshape(3, 1).copy())
        oracle = transform_points(make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel()), points_base)
        assert np.abs(lifted(result) - oracle).max() < 1e-4
    assert accurate >= 3


@pytest.mark.parametrize("robot", ["ur5", "iiwa"])
def test_fit_rejects_outliers_as_if_told_which(robots, robot):
    """1.5 px noise, 1 cm depth noise, two keypoints 80 px off (not the last one: no other keypoint
    constrains the joint that moves it, so a fit can bend that joint towards an outlier). The robust fit
    drops exactly those two and lands within 5 mm of the fit that is told (confidence 0) which they are;
    both are within 5 cm of the truth, about 3 sigma of the per-keypoint error, which the 1 cm depth noise
    dominates (1.5 px is 5 mm across at 2 m)."""
    model = robots[robot]
    rng = np.random.default_rng(5)
    for _ in range(2):
        q, T_true, points_camera, uv = make_scene(model, PLAIN, rng, (1.5, 2.5))
        bad = rng.choice(np.arange(1, model.dof), 2, replace=False)
        noisy = with_outliers(rng, uv + rng.normal(0, 1.5, uv.shape), bad)
        depths = points_camera[:, 2] + rng.normal(0, 0.01, model.dof + 1)
        q0 = np.clip(q + rng.choice([-0.2, 0.2], model.dof), model.lower_limits, model.upper_limits)
        result = fit_kinematics(model, noisy, PLAIN, depths, q0)
        assert result.ok, result.reason
        assert np.flatnonzero(~result.inliers).tolist() == sorted(bad)
        told = np.ones(model.dof + 1)
        told[bad] = 0.0
        oracle = fit_kinematics(model, noisy, PLAIN, depths, q0, confidence=told)
        assert np.linalg.norm(lifted(result) - lifted(oracle), axis=1).max() < 5e-3
        assert np.linalg.norm(lifted(result) - points_camera, axis=1).max() < 0.05


def test_low_confidence_keypoints_are_left_out(robots):
    model = robots["ur5"]
    q, T_true, _, uv = make_scene(model, PLAIN, np.random.default_rng(6))
    confidence = np.full(model.dof + 1, 0.9)
    confidence[3] = 0.1
    result = pnp_with_joints(model, q, with_outliers(np.random.default_rng(0), uv, [3], 200.0), PLAIN, confidence)
    assert result.ok and not result.inliers[3] and result.inliers.sum() == model.dof
    assert pose_error(result.T_camera_base, T_true)[0] < 1e-6


# ------------------------------------------------------------------------------------------- degenerate

def test_too_few_keypoints_fail_with_a_reason(robots):
    model = robots["ur5"]
    q, _, points_camera, uv = make_scene(model, PLAIN, np.random.default_rng(7))
    confidence = np.zeros(model.dof + 1)
    confidence[[0, 2, 4]] = 1.0
    for result in (pnp_with_joints(model, q, uv, PLAIN, confidence),
                   fit_kinematics(model, uv, PLAIN, points_camera[:, 2], q, confidence=confidence)):
        assert not result.ok and "only 3 usable keypoints" in result.reason
        assert result.T_camera_base is None and result.joints_camera_m is None
    missing = uv.copy()
    missing[[1, 3, 5, 6]] = np.nan
    assert "only 3 usable" in pnp_with_joints(model, q, missing, PLAIN).reason


def test_collinear_joints_make_pnp_ill_posed(robots):
    """The iiwa stretched straight up has every joint origin on one line: the rotation about it is
    unobservable (ok False); slightly bent, PnP works but warns."""
    model = robots["iiwa"]
    T_camera_base = invert(look_at([2.0, 0.5, 0.8], [0, 0, 0.6]))
    for bend, ok in ((0.0, False), (0.05, False), (0.2, True), (0.6, True)):
        q = np.zeros(model.dof)
        q[[1, 3]] = bend
        uv = project_points(PLAIN, transform_points(T_camera_base, keypoints_base_m(model, q)))
        result = pnp_with_joints(model, q, uv, PLAIN)
        assert result.ok == ok
        if not ok:
            assert "collinear" in result.reason
        else:
            assert pose_error(result.T_camera_base, T_camera_base)[0] < 1e-6
            assert any("collinear" in w for w in result.warnings) == (bend < 0.5)


def test_keypoints_no_pose_explains_fail_with_a_reason(robots):
    model = robots["ur5"]
    rng = np.random.default_rng(8)
    q = make_scene(model, PLAIN, rng)[0]
    result = pnp_with_joints(model, q, rng.uniform([0, 0], [640, 480], (model.dof + 1, 2)), PLAIN)
    assert not result.ok and result.reason


def test_bad_input_raises_input_error(robots):
    model = robots["ur5"]
    q, T, points_camera, uv = make_scene(model, PLAIN, np.random.default_rng(9))
    with pytest.raises(InputError, match=r"keypoints_px has shape \(6, 2\); ur5 needs \(7, 2\)"):
        pnp_with_joints(model, q, uv[1:], PLAIN)
    with pytest.raises(InputError, match="6 finite joint values"):
        pnp_with_joints(model, q[:5], uv, PLAIN)
    with pytest.raises(InputError, match="confidence has shape"):
        pnp_with_joints(model, q, uv, PLAIN, np.ones(3))
    with pytest.raises(InputError, match="depths_m must be positive"):
        fit_kinematics(model, uv, PLAIN, -points_camera[:, 2])
    with pytest.raises(InputError, match="loss must be one of"):
        fit_kinematics(model, uv, PLAIN, loss="tukey")
    with pytest.raises(InputError, match="not a rigid transform"):
        fit_kinematics(model, uv, PLAIN, init_T_camera_base=2 * T)


# -------------------------------------------------------------------------------------------- helpers

def test_fit_jacobian_matches_finite_differences(robots):
    model, camera = robots["iiwa"], CAMERAS["kinect"]
    rng = np.random.default_rng(10)
    q, T, points_camera, uv = make_scene(model, camera, rng)
    depths = points_camera[:, 2] + 0.02
    depths[2] = np.nan
    problem = FitProblem(model, camera, uv + 3.0, depths, rng.uniform(0.5, 1.0, model.dof + 1), 0.3,
                          q - 0.1, 0.1)
    x = np.concatenate([q, rotvec_from_matrix(T[:3, :3]), T[:3, 3]])
    _, J = fit_residuals(x, problem)
    step = 1e-6
    J_fd = np.column_stack([(fit_residuals(x + step * e, problem)[0]
                             - fit_residuals(x - step * e, problem)[0]) / (2 * step)
                            for e in np.eye(len(x))])
    assert np.abs(J - J_fd).max() < 1e-5 * np.abs(J).max()


def test_initial_pose_from_points_is_exact_at_the_true_q(robots):
    model = robots["ur5"]
    q, T, points_camera, _ = make_scene(model, PLAIN, np.random.default_rng(11))
    points = points_camera.copy()
    points[4] = np.nan
    dt_m, dangle = pose_error(initial_pose_from_points(model, points, q), T)
    assert dt_m < 1e-9 and dangle < 1e-9
    with pytest.raises(InputError, match="needs 3 points"):
        initial_pose_from_points(model, np.full((model.dof + 1, 3), np.nan))


def test_points_from_depths_inverts_the_projection_with_distortion(robots):
    camera = CAMERAS["kinect"]
    _, _, points_camera, uv = make_scene(robots["iiwa"], camera, np.random.default_rng(12))
    assert np.abs(points_from_depths(camera, uv, points_camera[:, 2]) - points_camera).max() < 1e-9


def test_lift_result_round_trips_through_json(robots):
    model = robots["ur5"]
    q, _, _, uv = make_scene(model, PLAIN, np.random.default_rng(13))
    for result in (pnp_with_joints(model, q, uv, PLAIN), fit_kinematics(model, uv, PLAIN, None, q),
                   pnp_with_joints(model, q, uv[:, :1].repeat(2, axis=1) * np.nan, PLAIN)):
        back = LiftResult.from_json(json.loads(json.dumps(result.to_json())))
        assert back.ok == result.ok and back.mode == result.mode and back.reason == result.reason
        assert back.warnings == result.warnings
        for key in ("T_camera_base", "q", "joints_camera_m", "base_camera_m", "inliers", "q_observable"):
            a, b = getattr(result, key), getattr(back, key)
            assert (a is None and b is None) or np.array_equal(a, b)
