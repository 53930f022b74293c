"""Evaluation figures against hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from armsight.estimator.data.baseline import TRAINING_MEAN, Baseline, ImageContext, mean_baseline
from armsight.estimator.evaluation.metrics import (
    Accumulator,
    across_recordings,
    add_auc,
    bootstrap_median_ci,
    depth_lateral_errors,
    distance_bin,
    keypoint_auc,
    keypoint_errors_px,
    mask_scores,
    pck,
)
from armsight.labeler.camera import CameraIntrinsics


def dream_auc_loop(add_m: np.ndarray, threshold_m: float = 0.1) -> float:
    """DREAM's analysis loop, written out (metres, step 1e-5 m)."""
    delta = 0.00001
    counts = [len(np.where(add_m <= v)[0]) / float(len(add_m)) for v in np.arange(0.0, threshold_m, delta)]
    return float(np.trapezoid(counts, dx=delta) / threshold_m)


def test_add_auc_matches_dreams_definition():
    add_mm = np.random.default_rng(0).gamma(2.0, 20.0, 50)
    assert add_auc(add_mm) == pytest.approx(dream_auc_loop(add_mm / 1000.0), abs=1e-9)


def test_add_auc_limits():
    assert add_auc(np.zeros(5)) == pytest.approx(1.0, abs=1e-4)     # perfect
    assert add_auc(np.full(5, 150.0)) == 0.0                         # every image beyond 100 mm
    assert add_auc(np.full(4, 50.0)) == pytest.approx(0.5, abs=1e-3)  # counted from 50 mm on


def test_mask_accuracy_counts_matching_pixels_and_iou():
    true = torch.zeros(1, 4, 5)
    true[0, :2, :2] = 1.0                                   # 4 robot pixels
    logits = torch.full((1, 4, 5), -1.0)
    logits[0, :2, :1] = 1.0                                 # 2 of them found
    logits[0, 3, 4] = 1.0                                   # one false positive
    acc, iou = mask_scores(logits, true)
    assert acc[0] == pytest.approx(17 / 20)
    assert iou[0] == pytest.approx(2 / 5)


def test_joint_errors_leave_out_padding_and_summarise_per_robot():
    acc = Accumulator(["ur5", "iiwa"])
    b = 2
    batch = {"mask": torch.zeros(b, 4, 4), "joints": torch.zeros(b, 7, 3), "joint_valid": torch.ones(b, 7),
             "base": torch.zeros(b, 3), "type": torch.tensor([0, 1]), "index": torch.arange(b)}
    batch["joint_valid"][0, 6] = 0.0                        # the UR5 has 6 joints
    joints = torch.zeros(b, 7, 3)
    joints[0, :, 0] = 0.01 * torch.arange(1, 8)             # ur5: 1..6 cm (+ 7 cm on the padding row)
    joints[1, :, 1] = 0.02                                  # iiwa: 2 cm each
    base = torch.tensor([[0.0, 0.0, 0.03], [0.0, 0.04, 0.0]])
    outputs = (torch.full((b, 4, 4), -5.0), joints, base, torch.tensor([[3.0, 0.0], [3.0, 0.0]]))
    acc.add(outputs, batch)
    s = acc.summary()
    assert s["joint_error_per_joint"]["ur5"]["mean_cm"] == pytest.approx([1, 2, 3, 4, 5, 6], abs=1e-5)
    assert s["joint_error_per_joint"]["iiwa"]["median_cm"] == pytest.approx([2] * 7, abs=1e-5)
    assert s["joint_error_mean_cm"] == pytest.approx((21 + 14) / 13, abs=1e-5)
    assert s["add_mean_mm"] == pytest.approx((35 + 20) / 2, abs=1e-3)
    assert s["base_error_median_cm"] == pytest.approx(3.5, abs=1e-5)
    assert s["type_accuracy"] == 0.5 and s["mask_pixel_accuracy"] == 1.0 and s["mask_iou"] == 1.0


# ---------------------------------------------------------------- honest evaluation: 2D, depth/lateral, bootstrap

CAMERA = CameraIntrinsics(200, 160, 100.0, 100.0, 99.5, 79.5)   # no distortion: u = 99.5 + 100 x / z


def test_keypoint_px_error_pck_and_auc_by_hand():
    pred = np.array([[0.1, 0.0, 1.0],      # u = 109.5: 10 px right of its label
                     [0.0, 0.05, 2.0],     # v = 79.5 + 2.5: 2.5 px below
                     [0.3, 0.3, 1.0],      # its label is out of frame (NaN): left out
                     [0.0, 0.0, -1.0]])    # behind the camera: a miss (inf)
    labels = np.array([[99.5, 79.5], [99.5, 79.5], [np.nan, np.nan], [99.5, 79.5]])
    err = keypoint_errors_px(CAMERA, pred, labels)
    assert err[:2] == pytest.approx([10.0, 2.5]) and np.isnan(err[2]) and np.isinf(err[3])
    kept = err[~np.isnan(err)]
    assert [pck(kept, t) for t in (5, 10, 20)] == pytest.approx([1 / 3, 2 / 3, 2 / 3])
    # DREAM's AUC: fraction with error < t over t in [0, 20): ((20 - 2.5) + (20 - 10)) / 3 / 20
    assert keypoint_auc(kept) == pytest.approx(27.5 / 60, abs=1e-3)


def test_keypoint_projection_uses_the_lens_distortion():
    camera = CameraIntrinsics(200, 160, 100.0, 100.0, 99.5, 79.5, (0.5, 0.0, 0.0, 0.0, 0.0))
    # x = 0.2, r^2 = 0.04: x_d = 0.2 (1 + 0.5 * 0.04) = 0.204 -> u = 99.5 + 20.4 (20.0 without distortion)
    err = keypoint_errors_px(camera, np.array([[0.2, 0.0, 1.0]]), np.array([[119.9, 79.5]]))
    assert err[0] == pytest.approx(0.0, abs=1e-6)
    assert keypoint_errors_px(CAMERA, np.array([[0.2, 0.0, 1.0]]), np.array([[119.9, 79.5]]))[0] == \
        pytest.approx(0.4, abs=1e-6)


def test_depth_error_is_separate_from_lateral_error():
    true = np.array([[0.1, -0.2, 2.0], [0.0, 0.0, 1.0]])
    pred = true + np.array([[0.03, 0.04, 0.12], [0.0, 0.0, -0.05]])
    depth, lateral = depth_lateral_errors(pred, true)
    assert depth == pytest.approx([0.12, 0.05]) and lateral == pytest.approx([0.05, 0.0])
    assert np.hypot(depth, lateral) == pytest.approx(np.linalg.norm(pred - true, axis=1))


def test_bootstrap_interval_brackets_the_median_and_is_seeded():
    values = np.arange(1.0, 10.0)                       # median 5
    med, lo, hi = bootstrap_median_ci(values)
    assert med == 5.0 and lo < 5.0 < hi and 1.0 <= lo and hi <= 9.0
    draws = np.random.default_rng(3).gamma(2.0, 1.0, 30)
    assert bootstrap_median_ci(draws) == bootstrap_median_ci(draws)     # seeded: the same interval every time
    assert bootstrap_median_ci(draws, seed=1) != bootstrap_median_ci(draws)
    assert bootstrap_median_ci([4.0, np.nan]) == (4.0, 4.0, 4.0)   # NaN left out; one value: no spread
    # a sample of 101 N(0, 1) draws: the median's standard error is about 1.2533 / sqrt(101) = 0.125, so a
    # 95 % interval is about 0.49 wide
    med, lo, hi = bootstrap_median_ci(np.random.default_rng(0).normal(0.0, 1.0, 101))
    assert lo < 0.0 < hi and 0.3 < hi - lo < 0.75


def test_distance_bins():
    assert [distance_bin(np.array([0.0, 0.0, z])) for z in (0.5, 1.49, 1.5, 2.6, 3.5, 9.0)] == \
        ["0-1.5 m", "0-1.5 m", "1.5-2.5 m", "2.5-3.5 m", ">= 3.5 m", ">= 3.5 m"]
    assert distance_bin(np.array([1.2, 0.0, 1.6])) == "1.5-2.5 m"   # the distance, not z: 2.0 m


def test_across_recordings_takes_the_median_of_per_recording_figures():
    per_recording = [{"model": {"mask_iou": v, "joint_error_median_cm": 10 * v}, "baseline": {"mask_iou": v / 2}}
                     for v in (0.2, 0.4, 0.9)]
    out = across_recordings(per_recording)
    assert out["recordings"] == 3
    assert out["model"]["mask_iou"]["median"] == pytest.approx(0.4)
    assert out["model"]["joint_error_median_cm"]["median"] == pytest.approx(4.0)
    assert out["baseline"]["mask_iou"]["median"] == pytest.approx(0.2)
    lo, hi = out["model"]["mask_iou"]["ci95"]
    assert 0.2 <= lo <= 0.4 <= hi <= 0.9


def _one_image_batch(joints_m, base_m, mask, robot_index=0):
    j = torch.tensor(np.asarray(joints_m, np.float32))[None]
    return {"mask": torch.tensor(mask, dtype=torch.float32)[None], "joints": j,
            "joint_valid": torch.ones(1, j.shape[1]), "base": torch.tensor(np.asarray(base_m, np.float32))[None],
            "type": torch.tensor([robot_index]), "index": torch.tensor([0])}


def test_baseline_is_scored_from_stored_training_means(tmp_path):
    mask_a = np.zeros((4, 5), bool)
    mask_a[:2, :2] = True
    mask_b = mask_a.copy()
    mask_b[2, 2] = True                                    # in 1 of 2 training masks: mean 0.5 -> predicted
    train = [("ur5", [[0.0, 0.0, 1.0], [0.2, 0.0, 1.0]], [0.0, 0.1, 1.0], mask_a),
             ("ur5", [[0.2, 0.0, 1.2], [0.4, 0.0, 1.2]], [0.0, 0.1, 1.4], mask_b),
             ("ur3", [[9.0, 9.0, 9.0], [9.0, 9.0, 9.0]], [9.0, 9.0, 9.0], mask_a)]
    baseline = mean_baseline(train, 2, TRAINING_MEAN, ["ur3", "ur5"])
    assert baseline.majority_robot == "ur5" and baseline.samples == {"ur3": 1, "ur5": 2, "*": 3}
    # stored in a checkpoint as plain lists and float16 tensors: read back with weights_only=True
    torch.save({"baseline": baseline.to_state()}, tmp_path / "b.pt")
    baseline = Baseline.from_state(torch.load(tmp_path / "b.pt", weights_only=True)["baseline"])
    assert baseline.joints_camera_m["ur5"] == pytest.approx(np.array([[0.1, 0.0, 1.1], [0.3, 0.0, 1.1]]))

    # a UR3 test image: the baseline does not know the robot; it predicts the mean over all training samples
    # (not the UR3 mean) and the majority type (ur5: wrong)
    joints_all = np.mean([joints for _, joints, _, _ in train], axis=0)
    base_all = np.mean([b for _, _, b, _ in train], axis=0)
    acc = Accumulator(["ur3", "ur5"], contexts=[ImageContext("rec", "cam", CAMERA, np.full((3, 2), np.nan))],
                      baseline=baseline)
    true_joints = (joints_all + [[0.0, 0.0, 0.3], [0.0, 0.4, 0.0]]).tolist()
    outputs = (torch.full((1, 4, 5), -5.0), torch.tensor(true_joints)[None], torch.tensor([base_all.tolist()]),
               torch.tensor([[3.0, 0.0]]))
    acc.add(outputs, _one_image_batch(true_joints, base_all, mask_a, robot_index=0))
    b = acc.baseline_summary()
    assert b["joint_error_median_cm"] == pytest.approx(35.0, abs=1e-4)      # errors 30 and 40 cm
    assert b["joint_depth_error_median_cm"] == pytest.approx(15.0, abs=1e-4)  # depth 30 and 0 cm
    assert b["type_accuracy"] == 0.0 and acc.summary()["type_accuracy"] == 1.0
    assert b["base_error_median_cm"] == pytest.approx(0.0, abs=1e-4)
    assert b["mask_iou"] == pytest.approx(1.0)                                 # the mean mask is mask_a
    # the same for any robot, one the training set lacks included
    j, base, m, t = baseline.predict("iiwa", 2, (4, 5))
    assert j == pytest.approx(np.mean([joints for _, joints, _, _ in train], axis=0))
    assert base == pytest.approx(np.mean([b for _, _, b, _ in train], axis=0))
    assert m.sum() == 4 and t == "ur5"          # mask_b's extra pixel is in 1 of 3 masks: below 0.5


def test_summary_has_2d_figures_only_with_cameras():
    true_joints = [[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]
    pred_joints = [[0.04, 0.0, 1.0], [0.1, 0.0, 1.0]]            # joint 0: 4 px off; joint 1: exact
    labels = np.array([[99.5, 79.5 + 10.0], [99.5, 79.5], [109.5, 79.5]])   # base, joints (px)
    outputs = (torch.full((1, 4, 5), -5.0), torch.tensor(pred_joints)[None], torch.tensor([[0.0, 0.1, 1.0]]),
               torch.tensor([[0.0, 3.0]]))
    batch = _one_image_batch(true_joints, [0.0, 0.1, 1.0], np.zeros((4, 5)), robot_index=1)
    plain = Accumulator(["ur3", "ur5"])
    plain.add(outputs, batch)
    assert "pck_5px" not in plain.summary()
    acc = Accumulator(["ur3", "ur5"], contexts=[ImageContext("rec", "cam", CAMERA, labels)])
    acc.add(outputs, batch)
    s = acc.summary()
    assert s["keypoints_in_frame"] == 3
    assert s["keypoint_error_median_px"] == pytest.approx(0.0, abs=1e-4)    # errors 0 (base), 4, 0
    assert s["pck_5px"] == 1.0 and s["base_keypoint_error_median_px"] == pytest.approx(0.0, abs=1e-4)
    assert s["joint_keypoint_error_median_px"] == pytest.approx(2.0, abs=1e-4)
    assert s["empty_mask_pixel_accuracy"] == 1.0 and s["add_auc_0_10cm"] == s["add_auc_0_100mm"]
    assert acc.scores[0].recording == "rec" and acc.scores[0].distance_bin == "0-1.5 m"


def test_a_joint_without_a_position_counts_as_a_miss_not_as_left_out():
    """A predicted joint with no 3D position (NaN) is an infinite error in the medians: an image or recording
    with one is not dropped, and the count says how many there were; means are over the joints with one."""
    from armsight.estimator.evaluation.metrics import score_image, summarise

    empty = np.zeros((1, 1), bool)
    truth = np.zeros((3, 3))
    pred = np.array([[0.01, 0, 0], [0.02, 0, 0], [np.nan, np.nan, np.nan]])
    s = summarise([score_image(pred, np.zeros(3), empty, "ur5", truth, np.zeros(3), empty, "ur5")])
    assert s["joints_without_position"] == 1
    assert s["joint_error_median_cm"] == pytest.approx(2.0)          # median of 1, 2, inf cm
    assert s["joint_error_mean_cm"] == pytest.approx(1.5)
    worse = np.array([[0.01, 0, 0], [np.nan] * 3, [np.nan] * 3])
    s = summarise([score_image(worse, np.zeros(3), empty, "ur5", truth, np.zeros(3), empty, "ur5")])
    assert s["joint_error_median_cm"] == np.inf                          # most joints missing: a miss
