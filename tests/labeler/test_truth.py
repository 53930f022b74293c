"""compare_to_truth on a tiny hand-made dataset and truth: the figures, and one-line InputErrors naming the
truth file for a frame list with no robot in view and for a dataset that does not match the truth."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from armsight.labeler.errors import InputError
from armsight.labeler.truth import compare_to_truth

H, W = 40, 50


def _write_mask(path: Path, mask: np.ndarray) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), mask.astype(np.uint8) * 255)
    return path.name


def _case(tmp_path: Path, robot_px: int = 20, frames=(0, 1), truth_frames=(0, 1), joints: int = 2):
    """A dataset of ``frames`` and a truth.json of ``truth_frames``; the robot is a ``robot_px`` square."""
    mask = np.zeros((H, W), bool)
    mask[5:5 + robot_px, 5:5 + robot_px] = True
    ds = tmp_path / "ds"
    samples = []
    for f in frames:
        _write_mask(ds / "mask" / "session" / f"{f:06d}.png", mask)
        samples.append({"id": f"session/{f:06d}", "robot": "ur5", "rgb": f"rgb/session/{f:06d}.png", "depth": None,
                        "mask": f"mask/session/{f:06d}.png", "q": [0.0] * joints,
                        "joints_camera_m": [[0.0, 0.0, 1.0]] * joints, "base_camera_m": [0.0, 0.0, 1.0],
                        "joints_px": [[1.0, 1.0]] * joints, "joint_visibility": ["visible"] * joints,
                        "session": "session", "frame": f})
    (ds / "dataset.json").write_text(json.dumps({"robots": {}, "camera": {}, "count": len(samples)}))
    (ds / "samples.jsonl").write_text("".join(json.dumps(s) + "\n" for s in samples))
    truth = tmp_path / "sim" / "truth.json"
    entries = []
    for f in truth_frames:
        name = _write_mask(truth.parent / "truth" / "mask" / f"{f:06d}.png", mask)
        entries.append({"frame": f, "mask": f"truth/mask/{name}", "joints_camera_m": [[0.0, 0.0, 1.001]] * 2,
                        "base_camera_m": [0.0, 0.0, 1.0]})
    truth.write_text(json.dumps({"frames": entries}))
    return ds, truth


def _one_line_naming(exc: pytest.ExceptionInfo, path: Path) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    return msg


def test_matching_dataset_gives_the_figures(tmp_path):
    ds, truth = _case(tmp_path)
    report = compare_to_truth(ds, truth)
    assert report["frames"] == 2 and report["mask_iou_mean"] == report["mask_iou_min"] == 1.0
    assert report["joint_error_max_mm"] == pytest.approx(1.0) and report["joints_visible"] == 4


def test_no_frame_showing_the_robot_is_an_input_error(tmp_path):
    ds, truth = _case(tmp_path, robot_px=10)        # 100 px <= 200: no frame counts towards the IoU
    with pytest.raises(InputError) as exc:
        compare_to_truth(ds, truth)
    assert "no frame" in _one_line_naming(exc, truth)


@pytest.mark.parametrize("change", ["frame", "joints", "mask_size"])
def test_dataset_not_matching_the_truth_file_is_an_input_error(tmp_path, change):
    if change == "frame":
        ds, truth = _case(tmp_path, frames=(0, 7))
        where = truth
    elif change == "joints":
        ds, truth = _case(tmp_path, joints=3)
        where = truth
    else:
        ds, truth = _case(tmp_path)
        _write_mask(truth.parent / "truth" / "mask" / "000001.png", np.zeros((H + 1, W), bool))
        where = truth.parent / "truth" / "mask" / "000001.png"
    with pytest.raises(InputError) as exc:
        compare_to_truth(ds, truth)
    assert "does not match the truth file" in _one_line_naming(exc, where)


@pytest.mark.parametrize("text", ["{not json", json.dumps({"no_frames": []}), json.dumps({"frames": [{"x": 1}]})])
def test_malformed_truth_file_is_an_input_error(tmp_path, text):
    ds, truth = _case(tmp_path)
    truth.write_text(text)
    with pytest.raises(InputError) as exc:
        compare_to_truth(ds, truth)
    _one_line_naming(exc, truth)
