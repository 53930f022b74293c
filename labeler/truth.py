"""Labels against a simulation's truth: how far a labelled dataset is from what ``armsight simulate`` knows."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from .dataset import read_dataset
from .errors import InputError
from .frame_labels import OCCLUDED, OUT_OF_FRAME, UNKNOWN, VISIBLE

MIN_TRUE_MASK_PX = 200   # frames whose true mask has fewer pixels do not count towards the mask IoU


def read_truth_frames(truth_path: Path) -> dict[int, dict]:
    """truth.json's frames by frame index; InputError naming the file when it is missing or malformed."""
    truth_path = Path(truth_path)
    try:
        truth = json.loads(truth_path.read_text())
        return {int(f["frame"]): f for f in truth["frames"]}
    except FileNotFoundError:
        raise InputError("truth file not found", path=truth_path) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"malformed JSON: {exc.msg} at line {exc.lineno}", path=truth_path) from None
    except (KeyError, TypeError, ValueError, AttributeError):
        raise InputError("not a simulation truth file (needs 'frames', each with a 'frame' index)",
                         path=truth_path) from None


def _truth_mask(truth_path: Path, relative: str, shape: tuple[int, ...]) -> np.ndarray:
    """A truth mask image (robot: > 127) of the labelled mask's shape; InputError naming the file otherwise."""
    path = Path(truth_path).parent / relative
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError("cannot read truth mask", path=path)
    if image.shape[:2] != shape[:2]:
        raise InputError(f"truth mask is {image.shape[1]}x{image.shape[0]}, the dataset's masks are "
                         f"{shape[1]}x{shape[0]} (the dataset does not match the truth file)", path=path)
    return image > 127


def _matching_truth(by_frame: dict[int, dict], sample, truth_path: Path) -> dict:
    """The truth frame of a sample, checked to have the sample's joint count; InputError naming the file."""
    t = by_frame.get(sample.frame)
    if t is None:
        raise InputError(f"has no frame {sample.frame} (sample {sample.id}): the dataset does not match the "
                         f"truth file", path=truth_path)
    missing = [k for k in ("mask", "joints_camera_m", "base_camera_m") if k not in t]
    if missing:
        raise InputError(f"frame {sample.frame} lacks {', '.join(missing)}", path=truth_path)
    if np.shape(t["joints_camera_m"]) != np.shape(sample.joints_camera_m):
        raise InputError(f"frame {sample.frame} has {len(t['joints_camera_m'])} joints, sample "
                         f"{sample.id} has {len(sample.joints_camera_m)}: the dataset does not match the truth file",
                         path=truth_path)
    return t


def compare_to_truth(dataset_path: Path, truth_path: Path) -> dict:
    """Mask IoU (on pixels no other object covers, frames where the robot shows) and joint/base errors (mm)
    of a labelled dataset against a simulation's truth.json; InputError naming the truth file when the two
    do not match or no frame shows the robot."""
    ds = read_dataset(dataset_path)
    by_frame = read_truth_frames(truth_path)
    if not ds.samples:
        raise InputError("has no samples to compare with the truth file", path=ds.path / "samples.jsonl")
    ious, joint_err, base_err = [], [], []
    for s in ds.samples:
        t = _matching_truth(by_frame, s, truth_path)
        mask = ds.load_mask(s)
        true_mask = _truth_mask(truth_path, t["mask"], mask.shape)
        region = np.ones_like(mask)
        if "full_mask" in t:  # compare where nothing stands in front of the robot
            full = _truth_mask(truth_path, t["full_mask"], mask.shape)
            region = ~(full & ~true_mask)
        union = ((mask | true_mask) & region).sum()
        if true_mask.sum() > MIN_TRUE_MASK_PX and union:
            ious.append((mask & true_mask).sum() / union)
        joint_err += list(np.linalg.norm(np.array(s.joints_camera_m) - np.array(t["joints_camera_m"]), axis=1))
        base_err.append(np.linalg.norm(np.array(s.base_camera_m) - np.array(t["base_camera_m"])))
    if not ious:
        raise InputError(f"no frame of the dataset shows the robot (> {MIN_TRUE_MASK_PX} true-mask pixels): "
                         f"the mask IoU is undefined", path=truth_path)
    vis = [v for s in ds.samples for v in s.joint_visibility]
    return {"frames": len(ds.samples), "mask_iou_mean": float(np.mean(ious)), "mask_iou_min": float(np.min(ious)),
            "joint_error_max_mm": float(np.max(joint_err) * 1000), "base_error_max_mm": float(np.max(base_err) * 1000),
            "joints_visible": vis.count(VISIBLE), "joints_occluded": vis.count(OCCLUDED),
            "joints_unknown": vis.count(UNKNOWN), "joints_out_of_frame": vis.count(OUT_OF_FRAME)}
