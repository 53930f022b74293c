"""`armsight train / evaluate / predict / export-model` through the CLI: a good run, resume, Ctrl-C, and every
bad input of the issue giving one line, a non-zero exit, and nothing overwritten."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from armsight.cli.main import app
from tests.conftest import assert_choice_refused
from tests.estimator.conftest import estimator_threads  # noqa: F401  (the autouse fixture: one torch thread)
from tests.estimator.synthetic import write_synthetic_dataset

runner = CliRunner()
SMALL = ["--input-size", "64x53", "--batch-size", "4", "--width", "8", "--no-tune"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("est_cli")
    return {"ur5": write_synthetic_dataset(root / "ur5", {"ur5": 6}, 10, (64, 53), seed=0),
            "iiwa": write_synthetic_dataset(root / "iiwa", {"iiwa": 7}, 6, (64, 53), seed=1),
            "ur5_big": write_synthetic_dataset(root / "ur5_big", {"ur5": 6}, 5, (80, 60), seed=2),
            "root": root}


@pytest.fixture(scope="module")
def run(data) -> Path:
    out = data["root"] / "run"
    result = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(out), "--epochs", "2", *SMALL])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and "joint error median" in result.output
    return out


def assert_clean_failure(result, *words: str, code: int = 2):
    assert result.exit_code == code, result.output
    lines = [line for line in result.output.strip().splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_train_writes_the_run_folder(run, data, tmp_path):
    for name in ("checkpoint.pt", "config.json", "log.csv", "loss_curves.png"):
        assert (run / name).stat().st_size > 0
    header = (run / "log.csv").read_text().splitlines()[0].split(",")
    for column in ("train_mask", "train_keypoints_2d", "train_root_depth", "train_points_3d", "train_type",
                   "val_total", "val_joints", "lr", "images_per_s"):
        assert column in header
    assert json.loads((run / "config.json").read_text())["model"]["arch"] == "keypoint"    # the default
    result = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(tmp_path / "m18"), "--arch", "m18",
                                 "--epochs", "1", *SMALL])
    assert result.exit_code == 0, result.output
    header = (tmp_path / "m18" / "log.csv").read_text().splitlines()[0].split(",")
    assert "train_joints" in header and "train_base" in header
    result = runner.invoke(app, ["predict", str(tmp_path / "m18"), str(data["ur5"] / "rgb"), "--out",
                                 str(tmp_path / "m18_pred")])
    assert result.exit_code == 0, result.output
    record = json.loads(sorted((tmp_path / "m18_pred").glob("*.json"))[0].read_text())
    assert len(record["joints_camera_m"]) == 6 and "mode" not in record
    assert_clean_failure(runner.invoke(app, ["predict", str(tmp_path / "m18"), str(data["ur5"] / "rgb"), "--out",
                                             str(tmp_path / "m18_j"), "--joints", str(tmp_path / "none.csv")]),
                         "--joints", "m18")
    bad = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(tmp_path / "x"), "--arch", "resnet", *SMALL])
    assert bad.exit_code == 2 and "'resnet' is not one of 'keypoint'" in bad.output and not (tmp_path / "x").exists()


def test_evaluate_predict_and_export_through_the_cli(run, data, tmp_path):
    result = runner.invoke(app, ["evaluate", str(run), str(data["ur5"]), "--report", str(tmp_path / "rep"),
                                 "--overlays", "2", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    metrics = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert metrics["images"] == 10
    for key in ("per_recording", "across_recordings", "by_camera_model", "by_distance_bin", "baseline", "protocol",
                "mask_iou", "keypoint_error_median_px", "pck_5px", "pck_10px", "pck_20px", "keypoint_auc_0_20px",
                "joint_depth_error_median_cm", "joint_lateral_error_median_cm", "base_depth_error_median_cm",
                "base_lateral_error_median_cm", "add_auc_0_10cm", "empty_mask_pixel_accuracy"):
        assert key in metrics, key
    assert metrics["baseline"]["source"] == "training mean"
    lifted = metrics["with_joint_readings"]                    # the dataset has joint readings
    assert sum(lifted["modes"].values()) == lifted["images"] == 10 and "joint_error_median_cm" in lifted
    assert "With joint readings" in (tmp_path / "rep" / "report.md").read_text()
    assert metrics["protocol"] == "includes training recordings (NOT held-out)"   # its one training recording
    assert "NOT held-out" in result.output and "training mean" in result.output
    result = runner.invoke(app, ["predict", str(run), str(data["ur5"] / "rgb"), "--out", str(tmp_path / "pred")])
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "pred").glob("*.json"))) == 10
    assert len(list((tmp_path / "pred").glob("*_overlay.png"))) == 10
    result = runner.invoke(app, ["export-model", str(run), "--onnx", str(tmp_path / "m.onnx")])
    assert result.exit_code == 0, result.output
    assert "max abs difference" in result.output and (tmp_path / "m.onnx").stat().st_size > 0


def test_val_split_option(data, tmp_path):
    result = runner.invoke(app, ["train", "--help"], terminal_width=200)
    assert "--val-split" in result.output                                  # listed; its choices: below
    assert_choice_refused(runner.invoke(app, ["train", str(data["ur5"]), "--out", str(tmp_path / "r"),
                                              "--val-split", "session", *SMALL]), tmp_path / "r", "session",
                          "recording", "frame")
    ds = write_synthetic_dataset(tmp_path / "ds", {"ur5": 6}, 10, (64, 53), seed=3, recordings=5)
    result = runner.invoke(app, ["train", str(ds), "--out", str(tmp_path / "f"), "--epochs", "1",
                                 "--val-split", "frame", *SMALL])
    assert result.exit_code == 0, result.output
    frame = json.loads((tmp_path / "f" / "config.json").read_text())["meta"]
    assert frame["val_split"] == "frame" and frame["val_protocol"] in result.output     # the output says which
    result = runner.invoke(app, ["train", str(ds), "--out", str(tmp_path / "h"), "--epochs", "1", *SMALL])
    assert result.exit_code == 0, result.output
    held = json.loads((tmp_path / "h" / "config.json").read_text())["meta"]
    assert held["val_split"] == "recording" and len(held["val_sessions"]) == 1       # the default: held-out
    assert held["val_protocol"] in result.output and held["val_protocol"] != frame["val_protocol"]


def test_one_recording_warns_that_validation_is_not_held_out(data, tmp_path):
    result = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(tmp_path / "r"), "--epochs", "1", *SMALL])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.output.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "only one recording" in warnings[0] and "not held-out" in warnings[0]


def _figures(joint: float, baseline: float, **extra) -> dict:
    fig = {"joint_error_median_cm_stage1": {"median": joint, "ci95": [joint - 1, joint + 1], "baseline": baseline},
           "mask_iou": {"median": 0.5, "ci95": [0.4, 0.6], "baseline": 0.1},
           "joint_error_median_cm_with_joint_readings": {"median": joint / 2, "ci95": [0, joint]},
           "loss": 1.0, "forward_ms_batch_1": 5.0}
    return {**fig, **extra}


def test_experiment_report_names_each_protocol_and_each_goal(tmp_path):
    from armsight.estimator.workflows.experiment import write_report

    base = {"command": "armsight experiment base --ship", "training_seconds": 600.0, "train_images": 100,
            "held_out": {"seen": _figures(20.0, 31.0), "unseen": _figures(25.0, 33.0), "trained": _figures(3.1, 25.0)}}
    (tmp_path / "base_ur.json").write_text(json.dumps(base))
    runs = [{"mode": mode, "samples": n, "seed": seed, "silhouette": mode == "transfer" and n == 300,
             "train": {"wall_s": 60.0, "epochs": 10, "val_joint_error_median_cm": 4.0 + seed,
                       "val_baseline": {"joint_error_median_cm": 30.0}},
             "test": {"seen": _figures(10.0 + seed + (5 if mode == "scratch" else 0), 50.0,
                                       **({"joint_error_median_cm_with_joint_readings_silhouette":
                                           {"median": 1.5 + seed, "ci95": [1.0, 2.0]}}
                                          if mode == "transfer" and n == 300 else {})),
                      "unseen": _figures(12.0 + seed, 50.0)}}
            for n in (25, 300) for seed in (0, 1, 2) for mode in ("transfer", "scratch")]
    sweep = {"train": {"placements": 7, "frames": 10, "seed": 10}, "counts": [25, 300], "seeds": [0, 1, 2],
             "presentations": 3600, "min_epochs": 2, "max_epochs": 60}
    (tmp_path / "transfer.json").write_text(json.dumps({"runs": runs, "sweep": sweep}))
    text = write_report(tmp_path).read_text()
    assert "7 placements x 10 frames (seed 10); counts 25, 300; seeds 0, 1, 2; about 3600 samples shown" in text
    header = text.split("## Table II")[1].split("\n\n")[1].splitlines()[0]
    for column in ("ours full, held-out", "ours full, held-out, unseen camera", "ours full, frames seen in training",
                   "ours transfer, held-out", "ours transfer, paper's protocol"):
        assert column in header
    # full: median [interval over recordings] (baseline); transfer at 300 samples: median over 3 seeds [range]
    assert "| joint median, stage 1 (cm) | 2.46 | 20.00 [19.00, 21.00] (mean 31.00) |" in text
    assert "| 2.87 | 11.00 [10.00, 12.00] (mean 50.00) |" in text and "5.00 [4.00, 6.00] (mean 30.00)" in text
    assert "| iiwa transfer joint median, held-out (cm) | 2.87 | 11.00 | **missed**: 3.8x the target |" in text
    assert "| mask IoU, held-out | 90.0 % | 50.0 % | **missed** by 40.0 points |" in text
    assert "| 300 | scratch | 3 | 10 |" in text and "16.00 [15.00, 17.00]" in text
    # the masks' alignment where it ran (the transfer at Table II's count; not the full model's card here)
    assert "| the same, aligned to the masks (cm) | - | - | - | - | - | 2.50 [1.50, 3.50] | - | - |" in text
    assert "| iiwa transfer joint median with joint readings, held-out (cm) | 1.00 | 2.50 | **missed**: 2.5x" in text
    assert "| base median with joint readings, held-out (cm) | 2.00 | - | not measured |" in text
    assert "with joint readings, one pose per recording (cm)" in text.split("## Fig. 5c")[1]
    assert "aligned to the masks (with joint readings; Table II's last row) only for transfer at 300 samples" in text
    assert (tmp_path / "report" / "fig5c.png").stat().st_size > 10_000
    # the gates: the base's from its card, the transfers' from the rows (not recorded in older sweeps)
    assert "Silhouette gate" in text and "the transfers' not recorded in transfer.json" in text


def test_experiment_report_puts_the_fine_tuned_transfer_beside_the_papers(tmp_path):
    from armsight.estimator.workflows.experiment import write_report

    base = {"held_out": {"seen": _figures(20.0, 31.0), "unseen": _figures(25.0, 33.0)}}
    (tmp_path / "base_ur.json").write_text(json.dumps(base))
    joint = {"transfer": 12.0, "fine-tune": 8.0, "scratch": 30.0}
    runs = [{"mode": mode, "samples": 300, "seed": seed, "silhouette": mode != "scratch",
             "train": {"wall_s": 60.0 * (1 + seed), "epochs": 10},
             "test": {"seen": _figures(joint[mode] + seed, 50.0, **(
                 {"joint_error_median_cm_with_joint_readings_silhouette": {"median": joint[mode] / 10 + seed}}
                 if mode != "scratch" else {})), "unseen": _figures(joint[mode] + 5, 50.0)}}
            for seed in (0, 1, 2) for mode in ("transfer", "fine-tune", "scratch")]
    (tmp_path / "transfer.json").write_text(json.dumps({"runs": runs, "sweep": {}}))
    text = write_report(tmp_path).read_text()
    recipes = text.split("## Transfer recipes at 300 iiwa samples")[1].split("## Goals")[0]
    header = recipes.split("\n\n")[2].splitlines()[0]
    assert header.count("held-out, unseen camera") == 3 and "transfer, every layer fine-tuned, held-out |" in header
    # per recipe: seen then unseen, medians over the 3 seeds [range] (baseline)
    assert ("| joint median, stage 1 (cm) | 13.00 [12.00, 14.00] (mean 50.00) | 9.00 [8.00, 10.00] (mean 50.00) | "
            "31.00 [30.00, 32.00] (mean 50.00) | 17.00 [17.00, 17.00] (mean 50.00) |") in recipes
    assert "| training time | 2.00 [1.00, 3.00] min | 2.00 [1.00, 3.00] min | 2.00 [1.00, 3.00] min |" in recipes
    assert "| iiwa transfer joint median, held-out (cm) | 2.87 | 13.00 | **missed**: 4.5x" in text
    assert ("| iiwa transfer, every layer fine-tuned, joint median, held-out (cm) | 2.87 | 9.00 | **missed**: 3.1x"
            in text)
    assert "every layer fine-tuned, joint median with joint readings, held-out (cm) | 1.00 | 1.80 |" in text
    assert "and again with every layer fine-tuned" in text
    assert "| 300 | fine-tune | 3 | 10 |" in text.split("## Fig. 5c")[1]


def test_experiment_report_names_the_gates_the_aligned_rows_ran_with():
    from armsight.estimator.inference.silhouette import model_gate
    from armsight.estimator.networks.checkpoint import load_run
    from armsight.estimator.workflows.experiment import gate_line, run_gate
    from armsight.estimator.workflows.shipped_model import BASE_MODEL

    base = {"silhouette_gate": {"chosen": 0.0, "recordings": 30, "rule": "lowest median, then the lowest gate"}}
    rows = [{"silhouette_min_iou": g} for g in (0.0, 0.7)]
    line = gate_line(base, rows)
    assert "the UR base model's 0.00 (chosen on 30 validation recordings: lowest median" in line
    assert "the transfers' 0.00 to 0.70 (inherited" in line
    assert "UR base model" not in gate_line({}, rows) and "not recorded" in gate_line(base, [{}])
    assert run_gate(BASE_MODEL) == model_gate(load_run(BASE_MODEL)[0])   # what the sweep's rows record


def test_experiment_report_names_the_flip_and_stage_mix_the_models_ran_with():
    from armsight.estimator.workflows.experiment import inference_line

    base = {"inference_choice": {"test_time_flip": True, "stage_mix": 0.5, "images": 300, "recordings": 30,
                                 "protocol": "held-out recordings", "fit_depth_weight": 0.1}}
    tuned = [{"inference": {"test_time_flip": f, "stage_mix": 0.5}} for f in (True, False)]
    line = inference_line(base, tuned)
    assert ("the UR base model's flip on, stage 1's share 0.50, fit depth weight 0.1 (chosen on 300 images of 30 "
            "held-out") in line
    # choices from before the fit's weight was chosen fitted at its default
    assert ("flip off, stage 1's share 0.50, fit depth weight 0.3; flip on, stage 1's share 0.50, fit depth weight "
            "0.3 (each on its validation frames)") in line
    old = inference_line({}, [{"mask_threshold": 0.85}])          # a card and a sweep from before the choice
    assert "the UR base model's flip off, stage 1's share 0.00, fit depth weight 0.3 (not tuned)" in old
    assert "runs from before the choice" in old
    fine = [{"mode": "fine-tune", "mask_threshold": 0.85}]           # the frozen-trunk rows re-run, these not
    both = inference_line(base, [{**r, "mode": "transfer"} for r in tuned] + fine)
    assert "the transfers' flip off, stage 1's share 0.50, fit depth weight 0.3; flip on" in both
    assert "the fine-tuned transfers' flip off, stage 1's share 0.00, fit depth weight 0.3 (runs from before" in both


def test_resume_extends_a_finished_run(run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    result = runner.invoke(app, ["train", "--out", str(copy), "--resume", "--epochs", "3"])
    assert result.exit_code == 0, result.output
    assert len((copy / "log.csv").read_text().splitlines()) == 4


def test_ctrl_c_saves_a_checkpoint_first(data, tmp_path, monkeypatch):
    import armsight.estimator.training.loop as train_module

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "train_one_epoch", interrupted)
    out = tmp_path / "cut"
    result = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(out), "--epochs", "2", *SMALL])
    assert_clean_failure(result, "interrupted", "--resume", code=130)
    assert (out / "checkpoint.pt").is_file()


def test_missing_image_file_is_named(data, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(data["ur5"], ds)
    victim = sorted((ds / "rgb").iterdir())[3]
    victim.unlink()
    result = runner.invoke(app, ["train", str(ds), "--out", str(tmp_path / "r"), *SMALL])
    assert_clean_failure(result, victim.name, "missing")
    assert not (tmp_path / "r").exists()


def test_missing_and_empty_samples_jsonl(data, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(data["ur5"], ds)
    (ds / "samples.jsonl").write_text("")
    result = runner.invoke(app, ["train", str(ds), "--out", str(tmp_path / "r"), *SMALL])
    assert_clean_failure(result, "samples.jsonl", "no samples")
    (ds / "samples.jsonl").unlink()
    result = runner.invoke(app, ["evaluate", str(tmp_path / "nowhere"), str(ds), "--report", str(tmp_path / "rep")])
    assert_clean_failure(result, "checkpoint")
    assert not (tmp_path / "r").exists() and not (tmp_path / "rep").exists()


def test_joint_count_mismatch_needs_transfer(run, data, tmp_path):
    out = tmp_path / "t"
    result = runner.invoke(app, ["train", str(data["iiwa"]), "--from", str(run), "--out", str(out), *SMALL])
    assert_clean_failure(result, "iiwa", "7 joints", "--transfer")
    assert not out.exists()
    result = runner.invoke(app, ["evaluate", str(run), str(data["iiwa"]), "--report", str(tmp_path / "rep")])
    assert_clean_failure(result, "iiwa")
    result = runner.invoke(app, ["train", str(data["iiwa"]), "--transfer", "--out", str(out), *SMALL])
    assert_clean_failure(result, "--from")
    # with --transfer it works: 7 joints, one more robot class
    result = runner.invoke(app, ["train", str(data["iiwa"]), "--from", str(run), "--transfer", "--out", str(out),
                                 "--epochs", "1", *SMALL])
    assert result.exit_code == 0, result.output
    assert "feature cache" in result.output
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert state["meta"]["robots"] == ["ur5", "iiwa"] and state["meta"]["n_joints"] == 7


def test_images_of_another_size_are_resized_with_one_warning(run, data, tmp_path):
    result = runner.invoke(app, ["evaluate", str(run), str(data["ur5_big"]), "--report", str(tmp_path / "rep"),
                                 "--overlays", "0"])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.output.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "80x60" in warnings[0] and "64x53" in warnings[0], result.output
    # another aspect ratio: the training camera cannot describe these images, so predict asks for theirs
    result = runner.invoke(app, ["predict", str(run), str(data["ur5_big"] / "rgb"), "--out", str(tmp_path / "p")])
    assert_clean_failure(result, "80x60", "--camera")
    assert not (tmp_path / "p").exists()
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(json.loads((data["ur5_big"] / "dataset.json").read_text())["camera"]))
    result = runner.invoke(app, ["predict", str(run), str(data["ur5_big"] / "rgb"), "--out", str(tmp_path / "p"),
                                 "--camera", str(camera)])
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "p").glob("*.json"))) == 5


def test_corrupt_checkpoint_is_refused(run, data, tmp_path):
    bad = tmp_path / "bad_run"
    shutil.copytree(run, bad)
    (bad / "checkpoint.pt").write_bytes(b"not a checkpoint at all")
    for args in (["evaluate", str(bad), str(data["ur5"]), "--report", str(tmp_path / "rep")],
                 ["predict", str(bad), str(data["ur5"] / "rgb"), "--out", str(tmp_path / "p")],
                 ["export-model", str(bad), "--onnx", str(tmp_path / "m.onnx")],
                 ["train", str(data["ur5"]), "--from", str(bad), "--out", str(tmp_path / "r"), *SMALL],
                 ["train", "--out", str(bad), "--resume"]):
        assert_clean_failure(runner.invoke(app, args), "corrupt checkpoint")
    for name in ("rep", "p", "m.onnx", "r"):
        assert not (tmp_path / name).exists()


def test_existing_run_folder_is_not_overwritten(run, data):
    before = (run / "checkpoint.pt").read_bytes()
    result = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(run), *SMALL])
    assert_clean_failure(result, "already exists", "--resume", "--overwrite")
    assert (run / "checkpoint.pt").read_bytes() == before


def test_other_bad_options(run, data, tmp_path):
    assert_clean_failure(runner.invoke(app, ["train", "--out", str(tmp_path / "none"), "--resume"]), "checkpoint")
    assert_clean_failure(runner.invoke(app, ["train", str(data["ur5"]), "--out", str(tmp_path / "r"),
                                             "--input-size", "64by53"]), "WIDTHxHEIGHT")
    assert_clean_failure(runner.invoke(app, ["train", str(data["ur5"]), "--out", str(tmp_path / "r"), "--from",
                                             str(run), "--transfer-layers", "all"]), "--transfer-layers needs")
    (tmp_path / "junk.png").write_bytes(b"no image")
    assert_clean_failure(runner.invoke(app, ["predict", str(run), str(tmp_path / "junk.png"), "--out",
                                             str(tmp_path / "p")]), "cannot read image")
    assert not (tmp_path / "p").exists() and not (tmp_path / "r").exists()


def test_overwrite_keeps_the_old_run_until_the_new_one_has_a_checkpoint(run, data, tmp_path):
    old = tmp_path / "run"
    shutil.copytree(run, old)
    before = (old / "checkpoint.pt").read_bytes()
    ds = tmp_path / "ds"
    shutil.copytree(data["ur5"], ds)
    broken = sorted((ds / "rgb").iterdir())[0]
    broken.write_bytes(b"not a png")
    result = runner.invoke(app, ["train", str(ds), "--out", str(old), "--overwrite", "--epochs", "1", *SMALL])
    assert_clean_failure(result, broken.name, "cannot read image")
    assert (old / "checkpoint.pt").read_bytes() == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    result = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(old), "--overwrite", "--epochs", "1", *SMALL])
    assert result.exit_code == 0, result.output
    assert len((old / "log.csv").read_text().splitlines()) == 2


def test_train_tunes_the_keypoint_model_at_its_end_unless_told_not_to(data, tmp_path):
    """``train`` runs ``armsight tune`` on its validation data: each step's table, or the step skipped with
    its reason (a frame split has no validation recording for the silhouette gate); --no-tune leaves the
    checkpoint's settings as trained."""
    import torch

    small = [a for a in SMALL if a != "--no-tune"]
    result = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(tmp_path / "t"), "--epochs", "1", *small])
    assert result.exit_code == 0, result.output
    meta = torch.load(tmp_path / "t" / "checkpoint.pt", map_location="cpu", weights_only=False)["meta"]
    tuned = [k for k in ("inference_choice", "mask_threshold", "silhouette_gate") if k in meta]
    skipped = [line for line in result.output.splitlines() if ": skipped (" in line]
    assert len(tuned) + len(skipped) == 3, result.output
    assert "inference_choice" in meta and "test-time flip and stage mix" in result.output
    plain = runner.invoke(app, ["train", str(data["ur5"]), "--out", str(tmp_path / "p"), "--epochs", "1", *SMALL])
    assert plain.exit_code == 0, plain.output
    meta = torch.load(tmp_path / "p" / "checkpoint.pt", map_location="cpu", weights_only=False)["meta"]
    assert "inference_choice" not in meta and "test-time flip" not in plain.output
