"""evaluate (metrics.json, report, plots, overlays), predict (JSON + overlay) and the ONNX export."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import torch

from armsight.estimator.data.datasets import image_contexts, image_tensor, load_datasets
from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run, evaluation_protocol
from armsight.estimator.evaluation.metrics import add_auc, keypoint_errors_px
from armsight.estimator.inference.overlays import BASE_BGR, PRED_JOINT_BGR, TRUE_JOINT_BGR, draw_overlay
from armsight.estimator.inference.predict import predict_images
from armsight.estimator.networks.checkpoint import load_checkpoint, load_run, save_checkpoint
from armsight.estimator.networks.onnx import INPUT_NAME, OUTPUT_NAMES, export_run, onnx_session
from armsight.estimator.training.loop import train
from armsight.labeler.camera import CameraIntrinsics, project_points
from armsight.labeler.dataset import read_dataset

from .conftest import SIZE, small_config
from .synthetic import write_synthetic_dataset


@pytest.fixture(scope="module")
def evaluation(ur5_run, sim_ur5_dataset, tmp_path_factory):
    report = tmp_path_factory.mktemp("eval") / "report"
    metrics = evaluate_run(EvaluateConfig(str(ur5_run.run_dir), [str(sim_ur5_dataset)], str(report), overlays=4,
                                          timing_repeats=3, device="cpu"))
    return metrics, report


def test_evaluate_writes_every_figure(evaluation):
    metrics, report = evaluation
    saved = json.loads((report / "metrics.json").read_text())
    assert saved["images"] == metrics["images"] == 30
    assert "stage 1" in saved["figures"] and "pipeline.kinematic_fit" in saved["figures"]   # says what it holds
    assert 0.8 < saved["mask_pixel_accuracy"] <= 1.0 and 0.0 < saved["mask_iou"] <= 1.0
    assert saved["type_accuracy"] == 1.0                     # one robot type
    per_joint = saved["joint_error_per_joint"]["ur5"]
    assert len(per_joint["median_cm"]) == len(per_joint["mean_cm"]) == 6
    add = np.array([r["add_mm"] for r in saved["per_image"]])
    assert saved["add_auc_0_100mm"] == pytest.approx(add_auc(add))
    assert saved["add_mean_mm"] == pytest.approx(add.mean())
    assert 0 < saved["joint_error_median_cm"] < 30 and saved["base_error_median_cm"] >= 0
    assert saved["forward_ms_per_image"]["batch_1"] > 0 and saved["forward_ms_per_image"]["batch_32"] > 0
    for name in ("report.md", "report.html", "per_joint_error.png", "error_cdf.png"):
        assert (report / name).stat().st_size > 0
    assert "mask pixel accuracy" in (report / "report.md").read_text()
    page = (report / "report.html").read_text()     # the paper's figures beside ours, the overlays embedded
    assert "paper: full training (UR)" in page and page.count('<img loading="lazy"') == 4
    assert len(list((report / "overlays").glob("*.png"))) == 4
    # evaluated on the recording it trained on: said plainly
    assert saved["protocol"] == "includes training recordings (NOT held-out)"


def test_evaluated_model_beats_the_training_mean_baseline_with_a_margin(evaluation):
    """The figures above would pass for a model that predicts the mean pose and a nearly empty mask (joint
    median ~22 cm, pixel accuracy ~0.92): the trained run must beat the training-mean baseline, scored on the
    same images, by a wide margin. Measured (ur5_run on its 30 frames): joint median 1.56 cm vs 22.45 cm, keypoint
    median
    2.7 px vs 52.3 px, PCK@10px 0.81 vs 0.29, mask IoU 0.55 vs 0.40, mask pixel accuracy 0.938 vs 0.922 for
    an empty mask (the mean mask's 0.950 is not beaten: that figure is left unasserted)."""
    metrics, report = evaluation
    saved = json.loads((report / "metrics.json").read_text())
    base = saved["baseline"]
    assert base["source"] == "training mean"
    assert saved["joint_error_median_cm"] < 0.25 * base["joint_error_median_cm"]
    assert saved["keypoint_error_median_px"] < 0.25 * base["keypoint_error_median_px"]
    assert saved["pck_10px"] > base["pck_10px"] + 0.3
    assert saved["mask_iou"] > base["mask_iou"] + 0.05 and saved["mask_iou"] > 0.4
    assert saved["mask_pixel_accuracy"] > saved["empty_mask_pixel_accuracy"] + 0.005


def test_evaluate_refuses_an_existing_report(evaluation, ur5_run, sim_ur5_dataset):
    _, report = evaluation
    before = (report / "metrics.json").read_text()
    with pytest.raises(ValueError, match="already exists"):
        evaluate_run(EvaluateConfig(str(ur5_run.run_dir), [str(sim_ur5_dataset)], str(report)))
    assert (report / "metrics.json").read_text() == before


def test_overlay_marks_true_crosses_predicted_circles_and_the_base():
    camera = CameraIntrinsics(200, 160, 150.0, 150.0, 99.5, 79.5)
    true = np.array([[0.0, 0.0, 1.0]])                 # projects to (99.5, 79.5)
    pred = np.array([[0.2, 0.0, 1.0]])                 # (129.5, 79.5)
    base = np.array([-0.2, 0.1, 1.0])                  # (69.5, 94.5)
    img = draw_overlay(np.zeros((160, 200, 3), np.uint8), camera, None, pred, base, true, base)

    def near(u, v, colour, r=1):
        patch = img[int(v) - r:int(v) + r + 2, int(u) - r:int(u) + r + 2].reshape(-1, 3).astype(int)
        return np.min(np.abs(patch - colour).sum(1)) < 60

    assert near(99.5, 79.5, TRUE_JOINT_BGR)            # cross centre
    assert near(129.5 + 6, 79.5, PRED_JOINT_BGR) and not near(129.5, 79.5, PRED_JOINT_BGR)   # a ring
    assert near(69.5, 94.5, BASE_BGR) and near(69.5 + 7, 94.5, BASE_BGR)


def test_predict_writes_json_and_overlay_per_image(ur5_run, sim_ur5_dataset, tmp_path):
    ds = read_dataset(sim_ur5_dataset)
    images = tmp_path / "images"
    images.mkdir()
    for s in ds.samples[:3]:
        shutil.copy(sim_ur5_dataset / s.rgb, images / f"frame_{s.frame:03d}.png")
    records = predict_images(ur5_run.run_dir, [images], tmp_path / "pred", device="cpu")
    assert len(records) == 3
    camera = CameraIntrinsics.from_json(ds.camera)
    for r in records:
        saved = json.loads((tmp_path / "pred" / f"{r['image'].split('/')[-1][:-4]}.json").read_text())
        assert saved["robot"] == "ur5" and len(saved["joints_camera_m"]) == 6 and len(saved["base_camera_m"]) == 3
        assert sum(saved["type_probabilities"].values()) == pytest.approx(1.0)
        uv = project_points(camera, np.array(saved["joints_camera_m"]))
        ok = [p is not None for p in saved["joints_px"]]
        assert np.allclose(np.array([p for p in saved["joints_px"] if p is not None]), uv[ok], atol=1e-6)
        overlay = cv2.imread(str(tmp_path / "pred" / saved["overlay"]))
        mask = cv2.imread(str(tmp_path / "pred" / saved["mask"]), cv2.IMREAD_UNCHANGED)
        assert overlay.shape == (camera.height, camera.width, 3) and mask.shape == (camera.height, camera.width)
        assert 0.0 < saved["mask_fraction"] < 0.6


def test_onnx_export_matches_pytorch(ur5_run, sim_ur5_dataset, tmp_path):
    path = tmp_path / "model.onnx"
    diffs = export_run(ur5_run.run_dir, path)
    assert max(diffs.values()) < 1e-4
    # real images, another batch size than the export's
    model, _ = load_run(ur5_run.run_dir)
    ds = read_dataset(sim_ur5_dataset)
    size = (model.config.input_width, model.config.input_height)
    x = torch.stack([image_tensor(ds.load_rgb(s), size) for s in ds.samples[:3]])
    with torch.no_grad():
        ref = model(x)
    got = onnx_session(path).run(list(OUTPUT_NAMES), {INPUT_NAME: x.numpy()})
    for name, a, b in zip(OUTPUT_NAMES, ref, got):
        assert np.allclose(a.numpy(), b, atol=1e-4), name
    with pytest.raises(ValueError, match="already exists"):
        export_run(ur5_run.run_dir, path, overwrite=False)


# ---------------------------------------------------------------- honest evaluation: protocol and baseline

@pytest.fixture(scope="module")
def two_sites(tmp_path_factory):
    """A run trained on site A's 4 recordings; site B's recordings share A's session names, not its sources."""
    root = tmp_path_factory.mktemp("sites")
    a = write_synthetic_dataset(root / "a", {"ur5": 6}, 16, SIZE, seed=5, recordings=4, camera_model="kinect_v2",
                                source="/recordings/site_a")
    b = write_synthetic_dataset(root / "b", {"ur5": 6}, 8, SIZE, seed=6, recordings=2, camera_model="realsense_d435",
                                source="/recordings/site_b")
    run = train(small_config(a, root / "run", epochs=1, augment=False)).run_dir
    return {"a": a, "b": b, "run": run, "root": root}


def _evaluate(run, dataset, report):
    return evaluate_run(EvaluateConfig(str(run), [str(dataset)], str(report), overlays=0, timing_repeats=1,
                                       device="cpu"))


def test_protocol_is_held_out_only_for_recordings_the_run_did_not_train_on(two_sites, tmp_path):
    on_b = _evaluate(two_sites["run"], two_sites["b"], tmp_path / "b")
    assert on_b["protocol"] == "held-out recordings"
    assert on_b["protocol_detail"]["training_recordings_evaluated"] == []
    on_a = _evaluate(two_sites["run"], two_sites["a"], tmp_path / "a")
    assert on_a["protocol"] == "includes training recordings (NOT held-out)"
    state = load_checkpoint(two_sites["run"])
    assert sorted(on_a["protocol_detail"]["training_recordings_evaluated"]) == state["meta"]["train_sessions"]
    assert "NOT held-out" in (tmp_path / "a" / "report.md").read_text().split("##")[0]


def test_evaluation_protocol_rules():
    train_refs = [{"name": "rec0", "session": "rec0", "source": "/x/rec0"},
                  {"name": "s", "session": "s", "source": None}]
    assert evaluation_protocol({"train_recordings": train_refs},
                               [{"name": "rec0", "session": "rec0", "source": "/y/rec0"}])[0] == "held-out recordings"
    assert evaluation_protocol({"train_recordings": train_refs},
                               [{"name": "rec0", "session": "rec0", "source": "/x/rec0"}]) == \
        ("includes training recordings (NOT held-out)", ["rec0"])
    # without a source on either side the session names decide
    assert evaluation_protocol({"train_recordings": train_refs},
                               [{"name": "s", "session": "s", "source": "/z/s"}])[0].startswith("includes")
    assert evaluation_protocol({}, [{"name": "s", "session": "s", "source": None}]) == ("unknown", [])


def test_evaluate_writes_recording_groups_and_the_training_mean_baseline(two_sites, tmp_path):
    m = _evaluate(two_sites["run"], two_sites["b"], tmp_path / "rep")
    saved = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert saved["baseline"]["source"] == "training mean" and saved["baseline"]["samples"]["ur5"] == 12
    assert [r["recording"] for r in saved["per_recording"]] == ["ur5_rec0", "ur5_rec1"]
    assert all(r["images"] == 4 and r["camera_model"] == "realsense_d435" for r in saved["per_recording"])
    assert [g["camera_model"] for g in saved["by_camera_model"]] == ["realsense_d435"]
    assert sum(g["images"] for g in saved["by_distance_bin"]) == 8
    for side in ("model", "baseline"):
        med = saved["across_recordings"][side]["mask_iou"]
        assert med["ci95"][0] <= med["median"] <= med["ci95"][1]
        per = sorted(r[side]["joint_error_median_cm"] for r in saved["per_recording"])
        assert saved["across_recordings"][side]["joint_error_median_cm"]["median"] == pytest.approx(np.mean(per))
    # the baseline beside the model is the stored training mean, scored on these images
    state = load_checkpoint(two_sites["run"])
    mean = np.array(state["meta"]["baseline"]["joints_camera_m"]["ur5"])
    joints = np.array([s.joints_camera_m for s in read_dataset(two_sites["b"]).samples])
    assert saved["baseline"]["joint_error_median_cm"] == pytest.approx(
        100 * np.median(np.linalg.norm(joints - mean, axis=-1)), rel=1e-6)
    for key in ("mask_iou", "pck_10px", "keypoint_error_median_px", "joint_depth_error_median_cm",
                "add_auc_0_10cm", "empty_mask_pixel_accuracy"):
        assert key in saved and key in saved["baseline"], key
    report = (tmp_path / "rep" / "report.md").read_text()
    assert report.index("## Across recordings") < report.index("## Per camera model") \
        < report.index("## Per distance bin") < report.index("## Per recording")
    table = report.split("## Across recordings")[1]
    assert table.index("| mask IoU |") < table.index("| mask pixel accuracy |")
    assert m["protocol"] == saved["protocol"]


def test_a_checkpoint_without_a_baseline_uses_the_test_set_mean_and_says_so(two_sites, tmp_path):
    state = load_checkpoint(two_sites["run"])
    for key in ("baseline", "train_recordings", "train_sessions"):
        del state["meta"][key]
    save_checkpoint(tmp_path / "old.pt", state)
    m = _evaluate(tmp_path / "old.pt", two_sites["b"], tmp_path / "rep")
    assert m["baseline"]["source"] == "test-set mean (optimistic baseline: it knows the test set)"
    assert m["protocol"] == "unknown"
    joints = np.array([s.joints_camera_m for s in read_dataset(two_sites["b"]).samples])
    assert m["baseline"]["joint_error_median_cm"] == pytest.approx(
        100 * np.median(np.linalg.norm(joints - joints.mean(0), axis=-1)), rel=1e-6)
    assert "test-set mean (optimistic baseline" in (tmp_path / "rep" / "report.md").read_text()


def test_labelled_pixels_match_the_true_joints_projected_through_the_distorted_camera(sim_ur5_dataset):
    data = load_datasets([sim_ur5_dataset])
    contexts = image_contexts(data)
    assert contexts[0].camera.has_distortion
    errors = np.concatenate([keypoint_errors_px(c.camera, np.vstack([it.sample.base_camera_m,
                                                                      it.sample.joints_camera_m]), c.keypoints_px)
                             for it, c in zip(data.items, contexts)])
    kept = errors[~np.isnan(errors)]
    assert kept.size > 100 and float(kept.max()) < 1e-3
