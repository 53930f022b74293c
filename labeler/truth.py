"""Labels against a simulation's truth: how far a labelled dataset is from what ``armsight simulate`` knows."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from .dataset import read_dataset
from .frame_labels import OCCLUDED, OUT_OF_FRAME, UNKNOWN, VISIBLE


def compare_to_truth(dataset_path: Path, truth_path: Path) -> dict:
    """Mask IoU (on pixels no other object covers, frames where the robot shows) and joint/base errors (mm)
    of a labelled dataset against a simulation's truth.json."""
    ds = read_dataset(dataset_path)
    truth = json.loads(Path(truth_path).read_text())
    by_frame = {f["frame"]: f for f in truth["frames"]}
    ious, joint_err, base_err = [], [], []
    for s in ds.samples:
        t = by_frame[s.frame]
        true_mask = cv2.imread(str(Path(truth_path).parent / t["mask"]), cv2.IMREAD_UNCHANGED) > 127
        mask = ds.load_mask(s)
        region = np.ones_like(mask)
        if "full_mask" in t:  # compare where nothing stands in front of the robot
            full = cv2.imread(str(Path(truth_path).parent / t["full_mask"]), cv2.IMREAD_UNCHANGED) > 127
            region = ~(full & ~true_mask)
        union = ((mask | true_mask) & region).sum()
        if true_mask.sum() > 200 and union:
            ious.append((mask & true_mask).sum() / union)
        joint_err += list(np.linalg.norm(np.array(s.joints_camera_m) - np.array(t["joints_camera_m"]), axis=1))
        base_err.append(np.linalg.norm(np.array(s.base_camera_m) - np.array(t["base_camera_m"])))
    vis = [v for s in ds.samples for v in s.joint_visibility]
    return {"frames": len(ds.samples), "mask_iou_mean": float(np.mean(ious)), "mask_iou_min": float(np.min(ious)),
            "joint_error_max_mm": float(np.max(joint_err) * 1000), "base_error_max_mm": float(np.max(base_err) * 1000),
            "joints_visible": vis.count(VISIBLE), "joints_occluded": vis.count(OCCLUDED),
            "joints_unknown": vis.count(UNKNOWN), "joints_out_of_frame": vis.count(OUT_OF_FRAME)}
