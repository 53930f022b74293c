"""evaluate (metrics.json, report, plots, overlays), predict (JSON + overlay) and the ONNX export."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import torch

from estimator.checkpoint import load_run
from estimator.data import image_tensor
from estimator.evaluate import EvaluateConfig, evaluate_run
from estimator.metrics import add_auc
from estimator.onnx import INPUT_NAME, OUTPUT_NAMES, export_run, onnx_session
from estimator.predict import predict_images
from estimator.report import BASE_BGR, PRED_JOINT_BGR, TRUE_JOINT_BGR, draw_overlay
from labeler.camera import CameraIntrinsics, project_points
from labeler.dataset import read_dataset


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
    assert 0.8 < saved["mask_pixel_accuracy"] <= 1.0 and 0.0 < saved["mask_iou"] <= 1.0
    assert saved["type_accuracy"] == 1.0                     # one robot type
    per_joint = saved["joint_error_per_joint"]["ur5"]
    assert len(per_joint["median_cm"]) == len(per_joint["mean_cm"]) == 6
    add = np.array([r["add_mm"] for r in saved["per_image"]])
    assert saved["add_auc_0_100mm"] == pytest.approx(add_auc(add))
    assert saved["add_mean_mm"] == pytest.approx(add.mean())
    assert 0 < saved["joint_error_median_cm"] < 30 and saved["base_error_median_cm"] >= 0
    assert saved["forward_ms_per_image"]["batch_1"] > 0 and saved["forward_ms_per_image"]["batch_32"] > 0
    for name in ("report.md", "per_joint_error.png", "error_cdf.png"):
        assert (report / name).stat().st_size > 0
    assert "mask pixel accuracy" in (report / "report.md").read_text()
    assert len(list((report / "overlays").glob("*.png"))) == 4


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
