"""robot_mask.py: the mask components the predicted skeleton runs through are kept, the others dropped."""

import numpy as np
import torch

from armsight.estimator.evaluation.validation import model_outputs
from armsight.estimator.networks.keypoint_model import KeypointEstimator, KeypointNetConfig
from armsight.estimator.networks.robot_mask import DROPPED_LOGIT, robot_components, robot_mask_logits, skeleton_raster


def two_blobs():
    """A 'robot' bar on the left, a 'wall' patch on the right."""
    mask = np.zeros((60, 80), bool)
    mask[10:50, 10:18] = True
    mask[5:40, 50:75] = True
    return mask


ROBOT_KP = np.array([[14.0, 48.0], [14.0, 30.0], [15.0, 12.0]])   # base at the bottom of the bar, up the bar


def test_the_component_off_the_skeleton_is_dropped():
    mask = two_blobs()
    keep = robot_components(mask, ROBOT_KP, np.ones(3))
    assert keep[10:50, 10:18].all() and not keep[:, 40:].any()


def test_a_segment_between_components_keeps_both():
    mask = two_blobs()
    kp = np.vstack([ROBOT_KP, [[60.0, 20.0]]])     # the last joint lies on the right patch
    assert np.array_equal(robot_components(mask, kp, np.ones(4)), mask)


def test_out_of_frame_keypoints_are_not_on_the_skeleton():
    mask = two_blobs()
    kp = np.vstack([ROBOT_KP, [[60.0, 20.0]]])
    keep = robot_components(mask, kp, np.array([1.0, 1.0, 1.0, 0.2]))
    assert not keep[:, 40:].any()


def test_the_mask_stands_when_the_skeleton_touches_nothing_or_there_is_one_component():
    mask = two_blobs()
    off = np.array([[30.0, 55.0], [35.0, 58.0]])        # between the blobs, on neither
    assert np.array_equal(robot_components(mask, off, np.ones(2)), mask)
    single = np.zeros_like(mask)
    single[10:20, 10:20] = True
    assert np.array_equal(robot_components(single, off, np.ones(2)), single)


def test_far_off_and_nan_keypoints_draw_safely():
    raster = skeleton_raster((20, 30), np.array([[5.0, 5.0], [1e9, -1e9], [np.nan, 3.0], [25.0, 15.0]]),
                             np.ones(4))
    assert raster.shape == (20, 30) and raster[5, 5] and raster[15, 25]


def test_logits_only_lose_pixels_and_padding_keypoints_are_ignored():
    mask = two_blobs()
    logits = torch.from_numpy(np.where(mask, 3.0, -3.0).astype(np.float32))[None].repeat(2, 1, 1)
    kp = torch.tensor(np.vstack([ROBOT_KP, [[60.0, 20.0]]]), dtype=torch.float32)[None].repeat(2, 1, 1)
    out = robot_mask_logits(logits, kp, torch.ones(2, 4), torch.tensor([3, 4]))
    # image 0: 3 keypoints (the 4th, on the patch, is padding): the patch is dropped
    assert torch.all(out[0, 5:40, 50:75] == DROPPED_LOGIT) and torch.all(out[0, 10:50, 10:18] == 3.0)
    # image 1: 4 keypoints, the skeleton reaches the patch: nothing changes
    assert torch.equal(out[1], logits[1])
    assert torch.all(out <= logits)


def test_evaluation_scores_the_cleaned_mask():
    cfg = KeypointNetConfig(robots=["ur5"], joint_names={"ur5": [f"j{i}" for i in range(6)]}, reach_m={"ur5": 0.85},
                            input_width=64, input_height=48, width=4)
    torch.manual_seed(0)
    model = KeypointEstimator(cfg).eval()
    image = torch.rand(2, 3, 48, 64)
    K = torch.tensor([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]]).repeat(2, 1, 1)
    with torch.no_grad():
        raw = model.raw(image)
        mask, joints, _, _ = model_outputs(model, (image,), {"K_input": K})
    assert torch.equal(mask, model.robot_mask_logits(raw))
    assert joints.shape == (2, 6, 3)
