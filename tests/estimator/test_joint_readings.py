"""Evaluation with joint readings: the network's keypoints lifted by PnP against FK(q)."""

from __future__ import annotations

import numpy as np

from armsight.estimator.data.baseline import ImageContext
from armsight.estimator.evaluation.joint_readings import MODE_NETWORK, lifted_scores
from armsight.estimator.evaluation.metrics import score_image
from armsight.estimator.inference.lifting import MODE_PNP
from armsight.labeler.camera import CameraIntrinsics, project_points
from armsight.labeler.dataset import Sample
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import robot_spec
from armsight.labeler.transforms import invert, look_at, transform_points

CAMERA = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)


def _frame(model: RobotModel, rng: np.random.Generator, k: int):
    q = rng.uniform(-1.2, 1.2, model.dof)
    T_camera_base = invert(look_at(np.array([2.2, 0.4 * k, 1.0]), np.array([0.0, 0.0, 0.4])))
    joints = transform_points(T_camera_base, model.fk(q).joints_base_m)
    base = T_camera_base[:3, 3]
    px = project_points(CAMERA, np.vstack([base[None], joints]))
    sample = Sample(f"rec{k}/{k:06d}", "ur5", "", None, "", q.tolist(), joints.tolist(), base.tolist(),
                    px[1:].tolist(), ["visible"] * model.dof, session=f"rec{k}", frame=k, base_px=px[0].tolist())
    return sample, ImageContext(f"rec{k}", "test", CAMERA, px)


def test_pnp_with_joint_readings_recovers_what_2d_keypoints_hold():
    rng = np.random.default_rng(0)
    model = RobotModel(robot_spec("ur5"))
    samples, contexts, scores, predictions = [], [], [], []
    mask = np.zeros((4, 4), bool)
    for k in range(3):
        sample, ctx = _frame(model, rng, k)
        # a prediction whose 2D projections are right but whose depth is 30 % off: the network's 3D is bad
        joints_pred = np.asarray(sample.joints_camera_m) * 1.3
        base_pred = np.asarray(sample.base_camera_m) * 1.3
        samples.append(sample)
        contexts.append(ctx)
        scores.append(score_image(joints_pred, base_pred, mask, "ur5", np.asarray(sample.joints_camera_m),
                                  np.asarray(sample.base_camera_m), mask, "ur5", ctx, k))
        predictions.append({"index": k, "joints_camera_m": joints_pred, "base_camera_m": base_pred, "type": 0})
    no_q = Sample("rec9/000009", "ur5", "", None, "", [], samples[0].joints_camera_m, samples[0].base_camera_m,
                  samples[0].joints_px, samples[0].joint_visibility, session="rec9")
    samples.append(no_q)
    contexts.append(contexts[0])
    scores.append(scores[0])
    predictions.append({**predictions[0], "index": 3})
    lifted, modes = lifted_scores(scores, predictions, samples, contexts, ["ur5"])
    assert modes == {MODE_PNP: 3, MODE_NETWORK: 0} and len(lifted) == 3      # the sample without q is skipped
    for before, after in zip(scores, lifted):
        assert before.joint_errors_m.min() > 0.2                             # the network: decimetres off
        assert after.joint_errors_m.max() < 1e-4 and after.base_error_m < 1e-4   # lifted: exact
        assert after.recording == before.recording


def test_failed_pnp_keeps_the_network_estimate():
    rng = np.random.default_rng(1)
    model = RobotModel(robot_spec("ur5"))
    sample, ctx = _frame(model, rng, 0)
    mask = np.zeros((4, 4), bool)
    behind = -np.abs(np.asarray(sample.joints_camera_m))                    # every keypoint behind the camera
    base = -np.abs(np.asarray(sample.base_camera_m))
    s = score_image(behind, base, mask, "ur5", np.asarray(sample.joints_camera_m), np.asarray(sample.base_camera_m),
                    mask, "ur5", ctx, 0)
    lifted, modes = lifted_scores([s], [{"index": 0, "joints_camera_m": behind, "base_camera_m": base, "type": 0}],
                                  [sample], [ctx], ["ur5"])
    assert modes[MODE_NETWORK] == 1 and np.allclose(lifted[0].joint_errors_m, s.joint_errors_m)
