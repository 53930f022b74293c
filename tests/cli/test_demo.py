"""A reduced `armsight demo` end to end: every stage writes its outputs, the metrics are finite, and the
transferred model beats predicting the training recording's mean joint positions on the held-out one."""

from __future__ import annotations

import json
import math

import numpy as np
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.estimator.networks.checkpoint import load_checkpoint
from armsight.estimator.workflows.demo import BASE_MODEL
from armsight.labeler.transforms import pose_error

runner = CliRunner()


def test_reduced_demo_end_to_end(tmp_path):
    assert BASE_MODEL.is_file(), "the shipped base model is missing"
    out = tmp_path / "demo"
    result = runner.invoke(app, ["demo", "--out", str(out), "--frames", "16", "--test-frames", "6",
                                 "--test-recordings", "2", "--capture-frames", "10", "--epochs", "10"])
    assert result.exit_code == 0, result.output
    assert f"report: {out / 'report.md'}" in result.output
    for path in ("report.md", "report.html", "report.json", "coco.json", "dream", "runs/transfer/checkpoint.pt",
                 "runs/transfer/loss_curves.png", "reports/held_out/report.html", "reports/held_out/metrics.json",
                 "reports/held_out/per_joint_error.png", "reports/held_out/error_cdf.png",
                 "recordings/iiwa_train/calibration.json", "recordings/iiwa_test_0/calibration.json",
                 "recordings/iiwa_test_realsense_d455/calibration.json",
                 "datasets/iiwa_train/samples.jsonl", "datasets/iiwa_test_0/samples.jsonl",
                 "datasets/iiwa_test_realsense_d455/samples.jsonl"):
        assert (out / path).exists(), path
    assert list((out / "reports/held_out/overlays").glob("*.png"))
    report = json.loads((out / "report.json").read_text())
    m = report["metrics"]
    for key in ("mask_pixel_accuracy", "joint_error_median_cm", "joint_error_mean_cm", "base_error_median_cm"):
        assert math.isfinite(m[key]), key
    assert 0.0 <= m["type_accuracy"] <= 1.0
    assert m["protocol"] == "held-out recordings" and m["baseline"]["source"] == "training mean"
    text = (out / "report.md").read_text()
    assert "\"held-out\" columns: held-out recordings" in text and "predict-the-training-mean" in text
    assert "paper's protocol" in text and "with joint readings" in text
    readings = m["with_joint_readings"]["across_recordings"]["model"]["joint_error_median_cm"]["median"]
    assert f"With joint readings, each image on its own (the readings' forward kinematics placed on the network's " \
           f"3D keypoints): joint median {readings:.2f} cm." in text
    # the goal with readings is scored on the recording's pose aligned to the masks, and said so on that line only
    aligned = m["pipeline"]["with_joint_readings_silhouette"]["across_recordings"]["model"]["joint_error_median_cm"]
    assert f"{aligned['median']:.2f} cm after aligning the rendered robot to the masks (the 1.0 cm goal with joint " \
           f"readings: " in text
    assert text.count("1.0 cm goal") == 1
    # one T_camera_base per held-out recording, each scored against the truth
    rec = m["pipeline"]["with_joint_readings_recording"]
    assert {p["recording"] for p in rec["recording_poses"]} == {r["recording"] for r in m["per_recording"]}
    assert all(p["ok"] and math.isfinite(p["translation_error_cm"]) for p in rec["recording_poses"])
    assert "one pose per recording" in text
    # the image-only figures against the paper's are what predict writes by default: the kinematic fit's
    fitted = m["pipeline"]["kinematic_fit"]["across_recordings"]["model"]["joint_error_median_cm"]["median"]
    assert f"Against the paper's transfer (held-out, the pipeline's kinematic fit, what `predict` writes): joint " \
           f"median {fitted:.2f} cm" in text
    assert "joint median, the pipeline's network keypoints (predict --no-fit; cm)" in text
    assert "cm (the kinematic fit `predict` writes) on held-out UR recordings" in text     # the shipped card's
    # the second held-out recording has the camera model the transfer data lacks
    assert {r["camera"] for r in report["calibration"].values()} == {"kinect_v2", "realsense_d455"}
    cameras = {r["recording"].split("/")[0]: r["camera_model"] for r in m["per_recording"]}
    assert cameras["iiwa_test_realsense_d455"].startswith("1280x720") and cameras["iiwa_test_0"].startswith("512x424")
    assert report["arch"] == "keypoint" and math.isfinite(m["with_joint_readings"]["joint_error_median_cm"])
    run_config = json.loads((out / "runs/transfer/config.json").read_text())
    assert run_config["train"]["transfer"] and run_config["train"]["base_run"] == str(BASE_MODEL)
    assert run_config["train"]["transfer_layers"] == report["transfer_layers"] == "all"   # every layer fine-tuned
    assert "every layer fine-tuned" in (out / "report.md").read_text()
    # the transfer chose its own test-time flip and stage mix on its validation frames, before its threshold
    choice = report["inference_choice"]
    assert len(choice["table"]) == 4 and choice["protocol"] == "validation frames of the training recordings"
    state = load_checkpoint(out / "runs/transfer")
    assert state["model_config"]["test_time_flip"] is choice["test_time_flip"]
    assert state["model_config"]["stage_mix"] == choice["stage_mix"]
    assert "chosen on the same frames (`armsight tune-inference`)" in text and ", fit depth weight " in text
    for name, rec in report["calibration"].items():  # labels came through a calibration, close to the truth
        assert rec["error_mm"] < 10 and rec["labels_vs_truth"]["mask_iou_mean"] > 0.97
        calib = json.loads((out / "recordings" / name / "calibration.json").read_text())
        truth = json.loads((out / "recordings" / name / "truth.json").read_text())
        _, angle_rad = pose_error(np.array(calib["T_camera_base"]), np.array(truth["T_camera_base"]))
        assert abs(rec["error_deg"] - np.degrees(angle_rad)) < 1e-9          # degrees, as its name says

    def joints(name):
        rows = [json.loads(line) for line in (out / "datasets" / name / "samples.jsonl").read_text().splitlines()]
        return np.array([r["joints_camera_m"] for r in rows])

    mean = joints("iiwa_train").mean(axis=0)
    tests = np.concatenate([joints("iiwa_test_0"), joints("iiwa_test_realsense_d455")])
    baseline_cm = 100 * np.linalg.norm(tests - mean, axis=-1).mean()
    assert m["joint_error_mean_cm"] < baseline_cm, (m["joint_error_mean_cm"], baseline_cm)
    print(f"joint error mean {m['joint_error_mean_cm']:.1f} cm, predict-the-mean {baseline_cm:.1f} cm")


def test_demo_refuses_a_folder_holding_other_files(tmp_path):
    out = tmp_path / "mine"
    (out / "datasets").mkdir(parents=True)
    (out / "datasets" / "precious.txt").write_text("a lab's own file")
    result = runner.invoke(app, ["demo", "--out", str(out), "--frames", "10", "--test-frames", "2"])
    assert result.exit_code == 2 and "--overwrite" in result.output and "Traceback" not in result.output
    assert (out / "datasets" / "precious.txt").read_text() == "a lab's own file"


def test_demo_folder_check_accepts_its_own_output(tmp_path):
    from armsight.estimator.workflows.demo import DEMO_MARK, check_demo_folder
    from armsight.labeler.errors import InputError

    check_demo_folder(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    check_demo_folder(tmp_path / "empty")
    (tmp_path / "own").mkdir()
    (tmp_path / "own" / DEMO_MARK).write_text("")
    check_demo_folder(tmp_path / "own")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "report.json").write_text(json.dumps({"metrics": {}, "stages": {}}))
    check_demo_folder(tmp_path / "old")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    try:
        check_demo_folder(tmp_path / "other")
        raise AssertionError("a foreign folder was accepted")
    except InputError as exc:
        assert "overwrite" in str(exc) and "--overwrite" in exc.worded()
    check_demo_folder(tmp_path / "other", overwrite=True)
