"""Evaluation figures against hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from estimator.metrics import Accumulator, add_auc, mask_scores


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
