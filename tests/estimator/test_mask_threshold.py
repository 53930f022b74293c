"""A model's mask threshold (estimator/evaluation/mask_threshold.py): chosen on validation images, kept in the
checkpoint, read where the pipeline makes a mask."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from armsight.estimator.evaluation.mask_threshold import (
    THRESHOLDS,
    ThresholdChoice,
    choose_threshold,
    threshold_table,
    write_mask_threshold,
)
from armsight.estimator.evaluation.tuning import spread, validation_items
from armsight.estimator.inference.masks import model_mask_threshold, robot_mask
from armsight.estimator.networks.checkpoint import load_checkpoint, load_run
from armsight.estimator.networks.keypoint_model import KeypointNetConfig
from armsight.estimator.workflows.shipped_model import BASE_MODEL
from armsight.labeler.errors import InputError


def _scene(seed: int, shift: float):
    """A true mask (a bar and a disc) and a probability map whose logit is the signed distance to its outline
    (px, over 1.5) moved up by ``shift``: what the class-weighted loss does to the network's output."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((120, 160), np.uint8)
    x, y = rng.integers(30, 100), rng.integers(30, 70)
    cv2.rectangle(truth, (x - 25, y - 6), (x + 25, y + 6), 1, -1)
    cv2.circle(truth, (x + 25, y), 12, 1, -1)
    inside = cv2.distanceTransform(truth, cv2.DIST_L2, 3)
    outside = cv2.distanceTransform(1 - truth, cv2.DIST_L2, 3)
    logit = (inside - outside) / 1.5 + shift
    return 1.0 / (1.0 + np.exp(-logit)), truth.astype(bool)


def test_an_inflated_probability_map_gets_a_higher_threshold_and_a_calibrated_one_keeps_0_5():
    inflated = [_scene(s, 2.4) for s in range(6)]        # +2.4: the robot on 8 % of the image
    table = threshold_table([p for p, _ in inflated], [t for _, t in inflated])
    rows = {t["threshold"]: t for t in table}
    assert rows[0.5]["median_area_ratio"] > 1.1                      # at 0.5 the masks grow at the outline
    chosen = choose_threshold(table)
    assert chosen >= 0.8
    assert rows[chosen]["mean_iou"] > rows[0.5]["mean_iou"] + 0.03
    assert abs(rows[chosen]["median_area_ratio"] - 1.0) < abs(rows[0.5]["median_area_ratio"] - 1.0)
    calibrated = [_scene(s, 0.0) for s in range(6)]
    assert choose_threshold(threshold_table([p for p, _ in calibrated], [t for _, t in calibrated])) == 0.5


def test_ties_keep_the_lowest_threshold_and_bad_input_is_refused():
    table = [{"threshold": 0.7, "mean_iou": 0.8104}, {"threshold": 0.5, "mean_iou": 0.8101},
             {"threshold": 0.9, "mean_iou": 0.7}]
    assert choose_threshold(table) == 0.5
    p, t = _scene(0, 1.0)
    with pytest.raises(ValueError):
        threshold_table([p], [])
    with pytest.raises(ValueError, match="label"):
        threshold_table([p], [t[:10]])
    # an empty label scores 1 where the mask is empty too, and stays out of the area ratio
    empty = threshold_table([np.zeros((4, 4))], [np.zeros((4, 4), bool)], (0.5,))[0]
    assert empty["mean_iou"] == 1.0 and empty["median_area_ratio"] is None


def test_the_model_threshold_defaults_to_0_5_and_is_validated():
    assert model_mask_threshold(SimpleNamespace()) == 0.5
    assert model_mask_threshold(SimpleNamespace(config=SimpleNamespace(mask_threshold=0.8))) == 0.8
    prob = np.array([[0.4, 0.6], [0.8, 0.9]])
    assert robot_mask(prob).tolist() == [[False, True], [True, True]]
    assert robot_mask(prob, 0.85).tolist() == [[False, False], [False, True]]
    model, _ = load_run(BASE_MODEL)
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="mask_threshold"):
            KeypointNetConfig(**{**model.config.to_json(), "mask_threshold": bad})


def test_validation_images_are_the_held_out_recordings_or_else_the_validation_frames(tmp_path):
    items = [SimpleNamespace(session=s, sample=SimpleNamespace(id=f"{s}/{k}")) for s in "abc" for k in range(2)]
    data = SimpleNamespace(items=items)
    picked, protocol = validation_items({"val_split": "recording", "val_sessions": ["c"]}, data, 30, tmp_path)
    assert picked == [4, 5] and protocol == "held-out recordings"
    picked, protocol = validation_items({"val_split": "frame", "val_ids": ["a/1", "b/0"]}, data, 30, tmp_path)
    assert picked == [1, 2] and "training recordings" in protocol
    with pytest.raises(InputError, match="validation frames"):
        validation_items({"val_split": "frame", "val_ids": ["x/0"]}, data, 30, tmp_path)
    assert spread(list(range(10)), 3) == [0, 4, 9] and spread([1, 2], 5) == [1, 2]


def test_the_threshold_is_written_into_the_checkpoint_and_read_back(tmp_path):
    tuned = tmp_path / "tuned.pt"
    shutil.copy(BASE_MODEL, tuned)
    choice = ThresholdChoice(0.7, [{"threshold": 0.7, "mean_iou": 0.9, "median_iou": 0.9,
                                    "median_area_ratio": 1.0}], 12, 3, "held-out recordings", "ds")
    write_mask_threshold(tuned, choice)
    model, meta = load_run(tuned)
    assert model_mask_threshold(model) == 0.7 and meta["mask_threshold"]["chosen"] == 0.7
    before, after = load_checkpoint(BASE_MODEL), load_checkpoint(tuned)
    assert all((before["model"][k] == after["model"][k]).all() for k in before["model"])   # weights untouched
    assert list(tmp_path.iterdir()) == [tuned]                                             # nothing half-written


def test_the_shipped_model_carries_a_threshold_chosen_on_its_validation_recordings():
    model, meta = load_run(BASE_MODEL)
    record = meta["mask_threshold"]
    assert record["protocol"] == "held-out recordings" and record["recordings"] >= 10
    assert model_mask_threshold(model) == record["chosen"] in THRESHOLDS
    best = max(round(t["mean_iou"], 3) for t in record["table"])
    assert [round(t["mean_iou"], 3) for t in record["table"] if t["threshold"] == record["chosen"]][0] == best


def test_predict_writes_masks_at_the_models_threshold(sim_ur5_dataset, tmp_path):
    from armsight.estimator.data.datasets import load_datasets
    from armsight.estimator.inference.predict import predict_images
    from armsight.labeler.camera import CameraIntrinsics

    data = load_datasets([sim_ur5_dataset])
    item = data.items[0]
    camera = CameraIntrinsics.from_json(item.camera())
    image = item.dataset.path / item.sample.rgb
    areas = {}
    for threshold in (0.5, 0.95):
        run = tmp_path / f"t{threshold}.pt"
        shutil.copy(BASE_MODEL, run)
        write_mask_threshold(run, ThresholdChoice(threshold, [], 0, 0, "held-out recordings", "test"))
        predict_images(run, [image], tmp_path / f"out{threshold}", camera, fit=False)
        mask = cv2.imread(str(tmp_path / f"out{threshold}" / f"{image.stem}_mask.png"), cv2.IMREAD_GRAYSCALE)
        areas[threshold] = np.count_nonzero(mask)
    assert areas[0.5] > areas[0.95] > 0
