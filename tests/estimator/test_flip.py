"""Test-time flip (estimator/networks/flip.py), the stage mix (pipeline.mixed_stages) and their choice on
validation images (estimator/evaluation/tune_inference.py)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from armsight.estimator.evaluation.tune_inference import (
    CANDIDATES,
    FIT_DEPTH_WEIGHTS,
    choose_candidate,
    choose_fit_depth_weight,
    choose_inference,
    median_over_recordings,
    write_inference_choice,
)
from armsight.estimator.inference.pipeline import StageOutput, mixed_stages
from armsight.estimator.networks.checkpoint import load_checkpoint, load_run
from armsight.estimator.networks.flip import flip_averaged
from armsight.estimator.networks.heatmaps import KeypointOutput
from armsight.estimator.networks.keypoint_model import KeypointEstimator, KeypointNetConfig

STRIDE = 4


def _config(width=64, height=48, **kw) -> KeypointNetConfig:
    return KeypointNetConfig(["ur5"], {"ur5": [f"j{i}" for i in range(6)]}, {"ur5": 0.85}, width, height,
                             stride=STRIDE, width=8, **kw)


class _SpotNet:
    """A stand-in network: every keypoint's heatmap peaks on the image's brightest cell, the mask is the red
    channel, and one type logit is the left half's brightness minus the right half's (mirror-odd)."""

    def __call__(self, images: torch.Tensor) -> KeypointOutput:
        b, _, h, w = images.shape
        cells = F.avg_pool2d(images.mean(1, keepdim=True), STRIDE)[:, 0]           # (B, h/4, w/4)
        logits = 200.0 * cells[:, None].expand(b, 7, *cells.shape[1:]).contiguous()
        mean = images.mean((1, 2))
        odd = mean[:, : w // 2].mean(1) - mean[:, w // 2:].mean(1)
        zeros = torch.zeros(b, 7)
        return KeypointOutput(logits, zeros[..., None].expand(b, 7, 2), zeros, zeros, images[:, 0] * 10.0,
                              torch.stack([odd, -odd], 1), torch.ones(b), zeros)


def _spot_image(u: int, v: int, width=64, height=48) -> torch.Tensor:
    image = torch.zeros(1, 3, height, width)
    image[:, :, v - 2:v + 2, u - 2:u + 2] = 1.0
    image[:, 0, :, : width // 4] = 0.5                      # an asymmetric red band: the mask is mirrored back
    return image


@pytest.mark.parametrize("u", [10, 30, 51])
def test_the_mirrored_pass_is_mirrored_back_onto_the_same_pixels(u):
    image = _spot_image(u, 20)
    out = flip_averaged(_SpotNet(), image, STRIDE, 0)
    # the spot covers cells whose centres average to u - 0.5 (pixels u-2 .. u+1); the mirrored pass agrees
    plain = _SpotNet()(image)
    from armsight.estimator.networks.heatmaps import soft_argmax_2d

    expected, _ = soft_argmax_2d(plain.heatmap_logits, STRIDE, 0)
    assert torch.allclose(out.keypoints_px, expected, atol=1e-3)
    assert torch.allclose(out.mask_logits, plain.mask_logits)            # the red band stays on the left
    assert torch.allclose(out.type_logits, torch.zeros_like(out.type_logits), atol=1e-6)   # mirror-odd: 0
    assert out.heatmap_logits.shape == plain.heatmap_logits.shape


def test_a_batch_is_averaged_image_by_image():
    images = torch.cat([_spot_image(10, 20), _spot_image(40, 30)])
    out = flip_averaged(_SpotNet(), images, STRIDE, 0)
    assert out.keypoints_px.shape == (2, 7, 2)
    assert out.keypoints_px[0, 0, 0] < 20 < out.keypoints_px[1, 0, 0]


def test_the_estimator_flips_only_in_eval_mode_and_when_its_config_says_so():
    torch.manual_seed(0)
    model = KeypointEstimator(_config(test_time_flip=True)).eval()
    x = torch.rand(2, 3, 48, 64)
    with torch.no_grad():
        flipped = model.raw(x)
        direct = model.net(x)
        manual = flip_averaged(model.net, x, STRIDE, model.config.keypoint_window_cells)
        assert torch.allclose(flipped.mask_logits, manual.mask_logits, atol=1e-5)
        assert not torch.allclose(flipped.mask_logits, direct.mask_logits, atol=1e-4)
        model.config.test_time_flip = False
        assert torch.allclose(model.raw(x).mask_logits, direct.mask_logits)
        model.config.test_time_flip = True
        model.train()
        assert torch.allclose(model.raw(x).mask_logits, direct.mask_logits, atol=1e-5)


def test_the_config_refuses_a_flip_it_cannot_mirror_exactly_and_a_mix_out_of_range():
    with pytest.raises(ValueError, match="test_time_flip"):
        _config(width=72, test_time_flip=True)              # 72 is no multiple of the trunk's 16
    assert _config(width=72).test_time_flip is False
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="stage_mix"):
            _config(stage_mix=bad)
    old = _config().to_json()
    del old["test_time_flip"], old["stage_mix"]               # a checkpoint from before them
    again = KeypointNetConfig.from_json(old)
    assert again.test_time_flip is False and again.stage_mix == 0.0


def _stage(kp: float, depth: float) -> StageOutput:
    return StageOutput(np.full((7, 2), kp), np.full(7, depth), np.ones(7), np.zeros((4, 4), np.float32),
                       np.array([1.0]), (0, 0, 4, 4))


def test_the_stage_mix_weighs_stage_1_into_the_crop_stage():
    first, second = _stage(10.0, 2.0), _stage(20.0, 3.0)
    assert mixed_stages(first, second, 0.0) is second
    half = mixed_stages(first, second, 0.5)
    assert np.allclose(half.keypoints_px, 15.0) and np.allclose(half.depths_m, 2.5)
    assert half.box_px == second.box_px and half.mask_prob is second.mask_prob   # the crop stage's mask stays
    assert np.allclose(mixed_stages(first, second, 1.0).depths_m, 2.0)


def test_the_rule_takes_the_best_mask_of_the_candidates_close_to_the_lowest_joint_median():
    rows = [{"joint_median_cm": 16.004}, {"joint_median_cm": 15.999}, {"joint_median_cm": 17.0}]
    assert choose_candidate(rows) is rows[0]                  # 16.00 against 16.00, no mask figure: the first
    rows[1]["joint_median_cm"] = 15.0
    assert choose_candidate(rows) is rows[1]                  # 16.00 is over 2 % above 15.00
    rows = [{"joint_median_cm": 15.04, "mask_iou_mean": 0.869}, {"joint_median_cm": 15.21, "mask_iou_mean": 0.875},
            {"joint_median_cm": 15.30, "mask_iou_mean": 0.880}, {"joint_median_cm": 15.10, "mask_iou_mean": 0.8751}]
    assert choose_candidate(rows) is rows[2]          # 15.30 is 1.7 % over 15.04: in, and its mask is the best
    rows[2]["joint_median_cm"] = 15.40                # 2.4 % over: out; 0.875 and 0.8751 tie, the earlier row
    assert choose_candidate(rows) is rows[1]
    rows[1]["mask_iou_mean"] = 0.860
    assert choose_candidate(rows) is rows[3]
    assert median_over_recordings({"a": [0.1, 0.3, 0.2], "b": [0.5, np.nan], "c": [np.nan]}) == pytest.approx(35.0)


def test_the_fit_keeps_its_default_depth_weight_unless_another_is_clearly_better():
    # the shipped UR model's validation figures (2026-12-23): 0.6 is 1.2 % under the default, inside the noise
    rows = [{"fit_depth_weight": 0.3, "joint_median_cm": 15.21, "base_median_cm": 10.13},
            {"fit_depth_weight": 0.1, "joint_median_cm": 15.43, "base_median_cm": 7.96},
            {"fit_depth_weight": 0.6, "joint_median_cm": 15.02, "base_median_cm": 9.74}]
    assert choose_fit_depth_weight(rows) is rows[0]
    rows[2]["joint_median_cm"] = 14.80                        # 2.7 % under: clearly better, base not worse
    assert choose_fit_depth_weight(rows) is rows[2]
    rows[2]["base_median_cm"] = 10.40                         # but the base 2.7 % over the default's: out
    assert choose_fit_depth_weight(rows) is rows[0]
    rows[1]["joint_median_cm"] = 14.70                        # of those clearly better, the lowest joints
    rows[2]["base_median_cm"] = 10.30
    assert choose_fit_depth_weight(rows) is rows[1]
    # the Panda model's (flip on, share 0): 0.6 10 % under on joints, its base 1.9 % over
    panda = [{"fit_depth_weight": 0.3, "joint_median_cm": 20.53, "base_median_cm": 11.75},
             {"fit_depth_weight": 0.1, "joint_median_cm": 20.98, "base_median_cm": 14.08},
             {"fit_depth_weight": 0.6, "joint_median_cm": 18.40, "base_median_cm": 11.97}]
    assert choose_fit_depth_weight(panda) is panda[2]
    with pytest.raises(ValueError, match="fit_depth_weight"):
        _config(fit_depth_weight=-0.1)


def test_lift_fits_with_the_models_depth_weight(ur5_keypoint_run, sim_ur5_dataset):
    from dataclasses import replace

    from armsight.estimator.data.datasets import image_contexts, load_datasets
    from armsight.estimator.inference.lifting import fit_kinematics
    from armsight.estimator.inference.pipeline import (
        MIN_CONFIDENCE,
        NetworkKeypoints,
        lift,
        network_keypoints,
        robot_model,
    )
    from armsight.labeler.camera import project_points

    model, _ = load_run(ur5_keypoint_run.run_dir)
    model.config.fit_depth_weight = 0.1
    data = load_datasets([sim_ur5_dataset])
    it, cam = data.items[0], image_contexts(data)[0].camera
    assert network_keypoints(model, it.dataset.load_rgb(it.sample), cam).fit_depth_weight == 0.1   # the model's
    # true 2D keypoints and depths 10 % too far: the weight decides how far the fit follows the depths
    points = np.vstack([it.sample.base_camera_m, it.sample.joints_camera_m])
    stage = StageOutput(project_points(cam, points), points[:, 2] * 1.1, np.ones(len(points)), None, np.ones(1))
    net = NetworkKeypoints(["ur5"], "ur5", 6, stage, stage, 1, [])
    assert net.fit_depth_weight == 0.3                         # the fit's default where no model set it
    kp, depths, in_frame = net.keypoints()
    answers = []
    for w in (0.1, 1.0):
        est = lift(replace(net, fit_depth_weight=w), cam, None)
        direct = fit_kinematics(robot_model("ur5"), kp, cam, depths_m=depths, confidence=in_frame,
                                min_confidence=MIN_CONFIDENCE, depth_weight=w, restarts=0, max_evaluations=50)
        assert direct.ok and est.mode == direct.mode
        assert np.allclose(est.joints_camera_m, direct.joints_camera_m)
        answers.append(np.linalg.norm(est.base_camera_m - it.sample.base_camera_m))
    assert answers[0] < answers[1]              # following the biased depths less puts the base nearer the truth


def test_the_choice_is_made_on_validation_images_and_kept_in_the_checkpoint(ur5_keypoint_run, sim_ur5_dataset,
                                                                           tmp_path):
    run = tmp_path / "run"
    shutil.copytree(ur5_keypoint_run.run_dir, run)
    choice = choose_inference(run, sim_ur5_dataset, max_images=8)
    assert [(r["test_time_flip"], r["stage_mix"]) for r in choice.table] == list(CANDIDATES)
    assert all(np.isfinite(r["joint_median_cm"]) and 0 <= r["mask_iou_mean"] <= 1 for r in choice.table)
    flip_rows = [r for r in choice.table if r["test_time_flip"]]
    plain_rows = [r for r in choice.table if not r["test_time_flip"]]
    assert flip_rows[0]["joint_median_cm"] != plain_rows[0]["joint_median_cm"]     # the flip changes the answer
    # the rule's figure is the kinematic fit's (what predict writes); the network keypoints' is kept beside it
    assert all(np.isfinite(r["joint_median_cm_network"]) for r in choice.table)
    assert any(r["joint_median_cm"] != r["joint_median_cm_network"] for r in choice.table)
    assert "kinematic fit" in choice.rule
    assert 0 < choice.images <= 8 and choice.protocol
    best = choose_candidate(choice.table)
    assert (choice.test_time_flip, choice.stage_mix) == (best["test_time_flip"], best["stage_mix"])
    # then the fit's depth weight, at the chosen flip and mix: the default's row is the chosen candidate's
    assert [r["fit_depth_weight"] for r in choice.fit_table] == list(FIT_DEPTH_WEIGHTS)
    assert choice.fit_table[0]["joint_median_cm"] == best["joint_median_cm"]
    assert choice.fit_table[0]["base_median_cm"] == best["base_median_cm"]
    assert all(np.isfinite(r["base_median_cm"]) for r in choice.fit_table)
    assert len({r["base_median_cm"] for r in choice.fit_table}) > 1               # the weight moves the base
    assert choice.fit_depth_weight == choose_fit_depth_weight(choice.fit_table)["fit_depth_weight"]
    write_inference_choice(run, choice)
    state = load_checkpoint(run)
    assert state["model_config"]["test_time_flip"] is choice.test_time_flip
    assert state["meta"]["inference_choice"]["table"] == choice.table
    model, _ = load_run(run)
    assert model.config.test_time_flip is choice.test_time_flip and model.config.stage_mix == choice.stage_mix
    assert model.config.fit_depth_weight == choice.fit_depth_weight


def test_a_flipping_model_exports_to_onnx_with_a_dynamic_batch_and_stays_in_eval_mode(tmp_path):
    from armsight.estimator.networks.onnx import export_onnx, parity

    torch.manual_seed(0)
    model = KeypointEstimator(_config(test_time_flip=True)).eval()
    path = tmp_path / "flip.onnx"
    export_onnx(model, path)
    assert not model.training                        # the flip and the windowed readout stay on
    for batch in (1, 3):
        diffs = parity(model, path, batch=batch)
        assert max(diffs.values()) < 1e-3, diffs
