"""Evaluation with joint readings: where a sample has its joint values ``q`` (a lab usually logs them), the
network's base and joints are projected to 2D and lifted back to 3D by RANSAC PnP against the robot's
forward kinematics at ``q`` (``lifting.pnp_with_joints``), so every joint is consistent with the robot's
geometry; images where PnP fails keep the network's own estimate, and the mode of each is counted.

Today's network predicts 3D directly; its 2D keypoints are those 3D points projected through the sample's
camera. A keypoint network (issue 11) will hand its own 2D keypoints to the same lifting.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from armsight.labeler.camera import project_points
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import registry_names, robot_spec

from ..data.baseline import ImageContext
from ..inference.lifting import MODE_PNP, pnp_with_joints
from .metrics import ImageScores, score_image

MODE_NETWORK = "network (PnP failed)"


def lift_with_joints(models: dict[str, RobotModel], robot: str, q, joints_pred_m: np.ndarray,
                     base_pred_m: np.ndarray, context: ImageContext) -> tuple[np.ndarray, np.ndarray, str]:
    """(joints (J, 3), base (3,), mode): the prediction lifted by PnP against FK(q), or kept as it is."""
    if robot not in models:
        models[robot] = RobotModel(robot_spec(robot))
    model = models[robot]
    keypoints = project_points(context.camera, np.vstack([base_pred_m[None], joints_pred_m]))
    result = pnp_with_joints(model, np.asarray(q, float), keypoints, context.camera)
    if not result.ok:
        return joints_pred_m, base_pred_m, MODE_NETWORK
    return result.joints_camera_m, result.base_camera_m, MODE_PNP


def lifted_scores(scores: list[ImageScores], predictions: list[dict], samples: list, contexts: list[ImageContext],
                  robots: list[str]) -> tuple[list[ImageScores], dict[str, int]]:
    """The images that have joint readings (of a registry robot), scored after lifting; mask and type scores
    are the network's. ``samples[index]`` is each image's dataset sample; returns (scores, mode counts)."""
    models: dict[str, RobotModel] = {}
    known = set(registry_names())
    out, modes = [], {MODE_PNP: 0, MODE_NETWORK: 0}
    for s, pred in zip(scores, predictions):
        sample, context = samples[pred["index"]], contexts[pred["index"]]
        dof = len(sample.joints_camera_m)
        if sample.robot not in known or not sample.q or len(sample.q) != dof:
            continue
        joints, base, mode = lift_with_joints(models, sample.robot, sample.q, pred["joints_camera_m"][:dof],
                                              pred["base_camera_m"], context)
        modes[mode] += 1
        empty = np.zeros((1, 1), bool)
        lifted = score_image(joints, base, empty, robots[pred["type"]], np.asarray(sample.joints_camera_m),
                             np.asarray(sample.base_camera_m), empty, sample.robot, context, pred["index"])
        out.append(replace(lifted, mask_iou=s.mask_iou, mask_accuracy=s.mask_accuracy,
                           empty_mask_accuracy=s.empty_mask_accuracy, type_correct=s.type_correct))
    return out, modes
