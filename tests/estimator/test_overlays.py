"""Overlays draw the true mask's outline beside the predicted mask's tint."""

import numpy as np

from armsight.estimator.inference.overlays import TRUE_JOINT_BGR, draw_overlay
from armsight.labeler.camera import CameraIntrinsics


def test_the_true_mask_is_outlined_and_the_predicted_one_tinted():
    camera = CameraIntrinsics(width=80, height=60, fx=70.0, fy=70.0, cx=40.0, cy=30.0)
    image = np.zeros((60, 80, 3), np.uint8)
    true = np.zeros((60, 80), bool)
    true[20:40, 30:50] = True
    pred = np.zeros((60, 80), np.float32)
    pred[0:10, 0:10] = 1.0
    far = np.array([[0.0, 0.0, 100.0]])          # keypoints off to the side of nothing, drawn at the centre
    out = draw_overlay(image, camera, pred, far, far[0], mask_true=true)
    green = np.all(out == TRUE_JOINT_BGR, axis=2) | (out[..., 1] > 100) & (out[..., 0] < 50) & (out[..., 2] < 50)
    assert green[20, 30:50].any() and green[39, 30:50].any()        # the outline's top and bottom edges
    assert not green[28:32, 38:42].any()                            # not its inside
    assert out[5, 5, 0] > 100 and not green[5, 5]                    # the prediction tinted blue (BGR)
    plain = draw_overlay(image, camera, pred, far, far[0])
    assert not (plain[..., 1] > 100)[20:40, 30:50].any()            # no outline without a true mask
