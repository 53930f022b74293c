"""The main job on the built-in synthetic default (``armsight demo``): what a lab gets on a robot the shipped
model never saw.

Simulate one training recording of the robot (iiwa by default: one setup, ~300 frames, the Kinect v2) and
held-out recordings of other setups (other camera placements and rooms; the last with a camera model the
transfer data does not have), each with its calibration capture; calibrate each from its capture (hand-eye,
no truth used); label with those calibrations; export COCO and DREAM; transfer the shipped UR base model on
the training recording; evaluate on the held-out recordings, image only and with the joint readings; write a
report with the paper's Table II beside ours and the predict-the-training-mean baseline.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from armsight.labeler.errors import InputError

from ..evaluation.metrics import PAPER_TABLE_II
from .orchestration import READINGS_GOAL_CM, RecordingSpec, build_recording, evaluate_summary, fmt_figure, train_run
from .shipped_model import BASE_MODEL

DEMO_MARK = ".armsight-demo"   # the demo's own output folders carry this file
TRAIN_CAMERA = "kinect_v2"
UNSEEN_CAMERA = "realsense_d455"


def check_demo_folder(out: Path, overwrite: bool = False) -> None:
    """The demo writes only into an empty or missing folder or one holding an earlier demo (its mark, or the
    report.json of a demo written before the mark existed); anything else needs ``overwrite``."""
    if not out.exists() or overwrite:
        return
    if not out.is_dir():
        raise InputError("not a folder (pass $overwrite to replace it)", path=out)
    if not any(out.iterdir()) or (out / DEMO_MARK).is_file():
        return
    try:
        old = json.loads((out / "report.json").read_text())
        if isinstance(old, dict) and {"metrics", "stages"} <= set(old):
            return
    except (OSError, ValueError):
        pass
    raise InputError("the folder holds files that are not an armsight demo's; choose another $out or pass "
                     "$overwrite to replace its demo subfolders", path=out)


def base_arch(base_model: Path) -> str:
    """The architecture of a base run folder or checkpoint file ("keypoint" or "m18")."""
    from armsight.estimator.networks.checkpoint import load_checkpoint

    state = load_checkpoint(base_model if base_model.is_file() else base_model / "checkpoint.pt")
    return (state.get("config") or {}).get("arch", "m18")


# estimator/training/transfer.py: "last" the paper's (trunk frozen), "all" every layer fine-tuned. The demo's held-out
# joint median 24.7 -> 14.0 cm and, aligned with readings, 2.30 -> 1.19 cm with "all" (README, 2026-12-21)
DEMO_TRANSFER_LAYERS = "all"
LAYER_WORDS = {"last": "the paper's recipe: the trunk frozen, the last layers trained", "all": "every layer fine-tuned"}


def demo_transfer_epochs(n_train: int, arch: str) -> int:
    """Transfer epochs for ``n_train`` samples: about 7200 presentations for the keypoint arch (8 to 60
    epochs), about 6000 for m18."""
    presentations = 7200 if arch == "keypoint" else 6000
    return int(min(60, max(8, round(presentations / max(n_train, 1)))))


def demo_recordings(robot: str, frames: int, test_frames: int, test_recordings: int, seed: int
                    ) -> list[RecordingSpec]:
    """One training recording (the Kinect v2) and ``test_recordings`` held-out ones (other placements and
    rooms; the last one with a camera model the training recording does not have)."""
    specs = [RecordingSpec(f"{robot}_train", robot, frames, 100 + seed, "train", camera=TRAIN_CAMERA)]
    for k in range(test_recordings):
        unseen = k == test_recordings - 1 and test_recordings > 1
        specs.append(RecordingSpec(f"{robot}_test_{UNSEEN_CAMERA}" if unseen else f"{robot}_test_{k}", robot,
                                   test_frames, 900 + 10 * seed + k, "test",
                                   camera=UNSEEN_CAMERA if unseen else TRAIN_CAMERA))
    return specs


def run_demo(out: Path, robot: str = "iiwa", frames: int = 300, test_frames: int = 60, test_recordings: int = 3,
             seed: int = 0, base_model: Path | None = None, epochs: int | None = None,
             capture_frames: int | None = None, workers: int = 2, progress_bar=None, overwrite: bool = False,
             transfer_layers: str = DEMO_TRANSFER_LAYERS) -> dict:
    """Run every stage into ``out`` (replacing an earlier demo there, refusing a folder that holds anything
    else unless ``overwrite``); returns the report dict."""
    from armsight.labeler.export import export_dataset

    out = Path(out)
    base_model = Path(base_model) if base_model else BASE_MODEL
    if not (base_model.is_file() or (base_model / "checkpoint.pt").is_file()):
        raise InputError("base model not found (make one with `armsight experiment base --ship`)", path=base_model)
    if test_recordings < 1:
        raise InputError(f"$test_recordings must be at least 1, got {test_recordings}")
    arch = base_arch(base_model)
    check_demo_folder(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    (out / DEMO_MARK).write_text("written by `armsight demo`; the demo replaces this folder's demo output\n")
    for stale in ("recordings", "datasets", "runs", "reports"):
        shutil.rmtree(out / stale, ignore_errors=True)
    stages: dict[str, float] = {}

    def task(name, total=None):
        if progress_bar is None:
            return None
        tid = progress_bar.add_task(name, total=total)
        return lambda d, t=None, *_: progress_bar.update(tid, completed=d, total=t or total)

    specs = demo_recordings(robot, frames, test_frames, test_recordings, seed)
    records = [build_recording(s, out, workers, capture_frames, progress=task(f"simulate + calibrate + label {s.name}"))
               for s in specs]
    for r in records:
        for k, v in r["seconds"].items():
            stages[k] = stages.get(k, 0.0) + v
    train_set, tests = out / "datasets" / specs[0].name, [out / "datasets" / s.name for s in specs[1:]]
    t = time.perf_counter()
    export_dataset(train_set, "coco", out / "coco.json", overwrite=True)
    export_dataset(train_set, "dream", out / "dream", overwrite=True)
    stages["export"] = time.perf_counter() - t

    t = time.perf_counter()
    ep = epochs or demo_transfer_epochs(int(0.8 * frames), arch)
    bar = task("transfer-train", None)

    def on_progress(event: dict):
        if bar and event.get("steps"):
            bar(event.get("epoch", 0) * event["steps"] + event.get("step", 0), event.get("epochs", ep) * event["steps"])

    # one training recording: its validation can only be frames of it (the paper's protocol); the held-out
    # figures come from the test recordings. The keypoint arch transfers on augmented images (whole images
    # and crops) rather than cached features: crops are what its refinement stage sees.
    run = out / "runs" / "transfer"
    row = train_run([train_set], run, ep, base=base_model, transfer=True, val_split="frame", progress=on_progress,
                    arch=arch, input_size=None if arch == "keypoint" else (128, 106),
                    feature_cache=arch != "keypoint", transfer_layers=transfer_layers)
    stages["transfer"] = time.perf_counter() - t
    threshold = inference = None
    if arch == "keypoint":
        # the transfer's own test-time flip and stage mix, then its mask threshold, on its validation frames
        # (`armsight tune-inference`, `armsight mask-threshold`); it starts with the base model's
        from armsight.estimator.evaluation.mask_threshold import choose_mask_threshold, write_mask_threshold
        from armsight.estimator.evaluation.tune_inference import choose_inference, write_inference_choice

        t = time.perf_counter()
        inference = choose_inference(run, train_set)
        write_inference_choice(run, inference)
        stages["inference choice"] = time.perf_counter() - t
        t = time.perf_counter()
        choice = choose_mask_threshold(run, train_set)
        write_mask_threshold(run, choice)
        threshold = choice.to_json()
        stages["mask threshold"] = time.perf_counter() - t
    t = time.perf_counter()
    metrics = evaluate_summary(run, tests, out / "reports" / "held_out")
    stages["evaluate"] = time.perf_counter() - t

    calib = {r["name"]: {"camera": r.get("camera") or "kinect_v2", "error_mm": r["calibration_error_mm"],
                         "error_deg": r["calibration_error_deg"], "verdict": r["calibration_verdict"],
                         "labels_vs_truth": r["labels_vs_truth"]} for r in records}
    shipped = shipped_card(base_model)
    report = {"robot": robot, "frames": frames, "test_frames": test_frames, "test_recordings": test_recordings,
              "epochs": ep, "arch": arch, "base_model": str(base_model), "metrics": metrics, "train": row,
              "transfer_layers": transfer_layers,
              "calibration": calib, "shipped_model": shipped, "stage_seconds": stages, "mask_threshold": threshold,
              "inference_choice": inference.to_json() if arch == "keypoint" else None,
              "report_path": str(out / "report.md")}
    with_atomic_text(out / "report.md", "\n".join(report_lines(report)) + "\n")
    with_atomic_text(out / "report.json", json.dumps(report, indent=2, default=str) + "\n")
    from armsight.estimator.evaluation.metrics import FIGURES, PERCENT_FIGURES
    from armsight.estimator.evaluation.report_html import write_html_report
    write_html_report(out / "report.html", out / "reports" / "held_out",
                      title=f"armsight demo: transfer to the {robot}", labels=FIGURES, percent=PERCENT_FIGURES,
                      paper={"transfer": PAPER_TABLE_II["transfer"]},
                      headline=(DEMO_COLUMNS, demo_rows(report)), calibration=calib)
    return report


def with_atomic_text(path: Path, text: str) -> None:
    from armsight.labeler.dataset import atomic_file

    with atomic_file(path) as tmp:
        tmp.write_text(text)


def shipped_card(base_model: Path) -> dict | None:
    """The JSON card beside a shipped model (how it was made, its held-out figures), if there is one."""
    card = base_model.with_suffix(".json") if base_model.is_file() else None
    try:
        return json.loads(card.read_text()) if card else None
    except (OSError, ValueError):
        return None


def across(metrics: dict | None, key: str, block: str = "model") -> float | None:
    """Median over recordings of a figure (None when missing)."""
    entry = ((metrics or {}).get("across_recordings") or {}).get(block, {}).get(key)
    return entry["median"] if entry else None


DEMO_COLUMNS = ("figure", "paper, iiwa transfer", "ours, held-out", "ours, held-out, unseen camera",
                "predict-the-training-mean, held-out", "ours, paper's protocol (baseline)")


def demo_rows(report: dict) -> list[tuple[str, str, str, str, str, str]]:
    """Table II, ours beside the paper's: (figure, paper transfer, ours held-out, ours unseen camera,
    training-mean baseline, ours on the paper's protocol)."""
    m, row = report["metrics"], report["train"]
    P = PAPER_TABLE_II["transfer"]
    unseen = next((r for r in m.get("per_recording", []) if UNSEEN_CAMERA in r["recording"]), None)
    readings = m.get("with_joint_readings") or {}
    readings_unseen = next((r for r in readings.get("per_recording", []) if UNSEEN_CAMERA in r["recording"]), None)
    val, val_base = row, row.get("val_baseline") or {}
    rows = []
    for key, label, pct, val_key in (("mask_iou", "mask IoU", True, "val_mask_iou"),
                                     ("mask_pixel_accuracy", "mask accuracy", True, "val_mask_accuracy"),
                                     ("type_accuracy", "robot type", True, "val_type_accuracy"),
                                     ("joint_error_median_cm", "joint median (cm)", False,
                                      "val_joint_error_median_cm"),
                                     ("base_error_median_cm", "base median (cm)", False, "val_base_error_median_cm"),
                                     ("keypoint_error_median_px", "2D keypoint median (px)", False, None)):
        paper = P.get(key)
        base = across(m, key, "baseline")
        rows.append((label, fmt_figure(paper, pct), fmt_figure(across(m, key), pct),
                     fmt_figure((unseen or {}).get("model", {}).get(key), pct), fmt_figure(base, pct),
                     f"{fmt_figure(val.get(val_key), pct)} ({fmt_figure(val_base.get(key), pct)})" if val_key else "-"))
    for variant, key, label, pct in (
            ("network", "mask_iou", "mask IoU, the pipeline's (crop stage, full resolution)", True),
            ("network", "type_accuracy", "robot type, the pipeline's (both stages)", True),
            ("kinematic_fit", "joint_error_median_cm", "joint median, the pipeline's kinematic fit (what predict "
                                                        "writes; cm)", False),
            ("network", "joint_error_median_cm", "joint median, the pipeline's network keypoints (predict --no-fit; "
                                                  "cm)", False),
            ("kinematic_fit", "base_error_median_cm", "base median, the pipeline's kinematic fit (cm)", False),
            ("network", "base_error_median_cm", "base median, the pipeline's network keypoints (cm)", False)):
        block = (m.get("pipeline") or {}).get(variant) or {}
        block_unseen = next((r for r in block.get("per_recording", []) if UNSEEN_CAMERA in r["recording"]), None)
        if across(block, key) is not None:
            rows.append((label, "-", fmt_figure(across(block, key), pct),
                         fmt_figure((block_unseen or {}).get("model", {}).get(key), pct), "-", "-"))
    rows.append(("joint median, with joint readings (cm)", "-",
                 fmt_figure(across(readings, "joint_error_median_cm")),
                 fmt_figure((readings_unseen or {}).get("model", {}).get("joint_error_median_cm")), "-", "-"))
    for key, label in (("with_joint_readings_recording", "joint median, with joint readings, one pose per recording "
                                                          "(cm)"),
                       ("with_joint_readings_silhouette", "joint median, with joint readings, one pose per recording "
                                                          "aligned to the masks (cm)")):
        recording = (m.get("pipeline") or {}).get(key) or {}
        if recording:
            rec_unseen = next((r for r in recording.get("per_recording", []) if UNSEEN_CAMERA in r["recording"]),
                              None)
            rows.append((label, "-", fmt_figure(across(recording, "joint_error_median_cm")),
                         fmt_figure((rec_unseen or {}).get("model", {}).get("joint_error_median_cm")), "-", "-"))
    return rows


def report_lines(report: dict) -> list[str]:
    """The demo's report.md."""
    from armsight.estimator.networks.keypoint_model import FIT_DEPTH_WEIGHT  # for reports from before the choice

    m, row, robot = report["metrics"], report["train"], report["robot"]
    ep, frames = report["epochs"], report["frames"]
    lines = [f"# armsight demo: transfer to the {robot}", "",
             f"The shipped UR3/UR5/UR10 model ({report['arch']} arch) transferred to the {robot} from {frames} "
             f"labelled frames of one setup ({TRAIN_CAMERA}; {ep} epochs, "
             f"{LAYER_WORDS.get(report.get('transfer_layers', 'last'))}, {row['wall_s'] / 60:.1f} min on this "
             f"machine), evaluated on {report['test_recordings']} held-out recordings of other setups (other camera "
             f"placements and rooms; `{robot}_test_{UNSEEN_CAMERA}` with a camera model the transfer data does not "
             "have). Labels come from calibrations estimated from each recording's simulated capture. Everything "
             "here is simulated.", "",
             f"Protocol: \"held-out\" columns: {m.get('protocol', 'unknown')}, median over the test recordings; "
             "\"paper's protocol\": frames of the training recording the model did not train on (the paper's "
             "80/20 split, not held-out), with the baseline in parentheses. The baseline predicts the "
             f"{m['baseline'].get('source', 'training mean')} for every image."
             + (f" Mask threshold {report['mask_threshold']['chosen']:.2f}, chosen on the transfer's "
                f"{report['mask_threshold']['images']} validation frames (`armsight mask-threshold`)."
                if report.get("mask_threshold") else "")
             + (f" Test-time flip {'on' if report['inference_choice']['test_time_flip'] else 'off'}, stage mix "
                f"{report['inference_choice']['stage_mix']:.2f}, fit depth weight "
                f"{report['inference_choice'].get('fit_depth_weight', FIT_DEPTH_WEIGHT):g}, chosen on the same frames "
                "(`armsight tune-inference`)."
                if report.get("inference_choice") else ""), "",
             "| " + " | ".join(DEMO_COLUMNS) + " |", "|---|---|---|---|---|---|"]
    lines += [f"| {' | '.join(r)} |" for r in demo_rows(report)]
    lines += [f"| forward (ms, batch 1) | 13.5 (GPU) | {m['forward_ms_per_image']['batch_1']:.1f} (CPU) | | | |",
              f"| transfer training time | 2 h (GPU) | {row['wall_s'] / 60:.1f} min (2-core CPU) | | | |", ""]
    # what predict writes by default (the kinematic fit of both stages' keypoints) where the evaluation has it
    pipeline = m.get("pipeline") or {}
    source = next((v for v in ("kinematic_fit", "network") if across(pipeline.get(v), "joint_error_median_cm")
                   is not None), None)
    figures = pipeline.get(source) if source else m
    goals = [(name, across(figures, key), PAPER_TABLE_II["transfer"][key])
             for name, key in (("joint median", "joint_error_median_cm"), ("base median", "base_error_median_cm"))]
    words = {"kinematic_fit": "the pipeline's kinematic fit, what `predict` writes",
             "network": "the pipeline's network keypoints", None: "stage 1's"}[source]
    lines.append(f"Against the paper's transfer (held-out, {words}): " + "; ".join(
        f"{name} {v:.2f} cm vs {g:.2f} cm ({'met' if v <= g else f'{v / g:.1f}x the paper'})"
        for name, v, g in goals if v is not None) + ".")
    readings = across(m.get("with_joint_readings"), "joint_error_median_cm")
    if readings is not None:
        # not what the goal is scored on (the recording's pose aligned to the masks, the next line)
        lines.append(f"With joint readings, each image on its own (the readings' forward kinematics placed on the "
                     f"network's 3D keypoints): joint median {readings:.2f} cm.")
    recording = across((m.get("pipeline") or {}).get("with_joint_readings_recording"), "joint_error_median_cm")
    aligned = across((m.get("pipeline") or {}).get("with_joint_readings_silhouette"), "joint_error_median_cm")
    if recording is not None:
        line = (f"With joint readings and one `T_camera_base` fitted to each recording's frames (the camera is "
                f"fixed; `armsight locate-camera`): joint median {recording:.2f} cm")
        if aligned is not None:
            verdict = "met" if aligned <= READINGS_GOAL_CM else f"missed, {aligned / READINGS_GOAL_CM:.1f}x"
            line += (f", {aligned:.2f} cm after aligning the rendered robot to the masks (the "
                     f"{READINGS_GOAL_CM:.1f} cm goal with joint readings: {verdict})")
        lines.append(line + ".")
    base_baseline = (row.get("val_baseline") or {}).get("base_error_median_cm")
    if base_baseline is not None and base_baseline < 0.5:
        lines.append(f"On the paper's protocol the base never moves (one recording, one fixed camera), so the "
                     f"training mean predicts it exactly (baseline {base_baseline:.2f} cm): that protocol cannot "
                     "measure base estimation; the held-out columns can.")
    card = report.get("shipped_model")
    if card:
        seen = card.get("held_out", {}).get("seen", {})
        j = seen.get("joint_error_median_cm_kinematic_fit") or {}
        stage1 = seen.get("joint_error_median_cm_stage1") or {}
        if j or stage1:
            what = ("the kinematic fit `predict` writes" if j else "stage 1's")
            lines += ["", f"The shipped model itself (Table II's \"full\" column; its card "
                      f"`calibration_data/models/base_ur.json`): UR joint median {(j or stage1)['median']:.2f} cm "
                      f"({what}) on held-out UR recordings (baseline {stage1.get('baseline', float('nan')):.2f} cm; "
                      f"the paper's full training 2.46 cm), trained on "
                      f"{card.get('train_images')} images of {card.get('train_recordings')} placements in "
                      f"{(card.get('training_seconds') or 0) / 60:.0f} min."]
    lines += ["", "| held-out recording | camera | images | joint median (cm) | with joint readings (cm) | "
              "mask IoU | baseline joint median (cm) |", "|---|---|---|---|---|---|---|"]
    readings = {r["recording"]: r for r in (m.get("with_joint_readings") or {}).get("per_recording", [])}
    for r in m.get("per_recording", []):
        rd = readings.get(r["recording"], {}).get("model", {})
        lines.append(f"| {r['recording']} | {r.get('camera_model', '-')} | {r['images']} | "
                     f"{fmt_figure(r['model'].get('joint_error_median_cm'))} | "
                     f"{fmt_figure(rd.get('joint_error_median_cm'))} | "
                     f"{fmt_figure(r['model'].get('mask_iou'), True)} | "
                     f"{fmt_figure(r['baseline'].get('joint_error_median_cm'))} |")
    lines += ["", "| recording | camera | calibration error (mm / deg) | verdict | label mask IoU vs truth | "
              "joint label error max (mm) |", "|---|---|---|---|---|---|"]
    for name, c in report["calibration"].items():
        lt = c["labels_vs_truth"]
        lines.append(f"| {name} | {c['camera']} | {c['error_mm']:.2f} / {c['error_deg']:.3f} | {c['verdict']} | "
                     f"{lt['mask_iou_mean']:.4f} | {lt['joint_error_max_mm']:.2f} |")
    lines += (["", "| stage | seconds |", "|---|---|"]
              + [f"| {k} | {v:.1f} |" for k, v in report["stage_seconds"].items()])
    lines += ["", "Files: `report.html` (this report for a browser: sortable tables, the plots and overlays "
              "embedded), `reports/held_out/` (metrics.json, report.md, report.html, per_joint_error.png, "
              "error_cdf.png, overlays/), "
              "`runs/transfer/` (checkpoint, log.csv, loss_curves.png), `recordings/` (simulation, truth, calibration),"
              " `datasets/`, `coco.json`, `dream/`."]
    return lines


def demo_table(report: dict):
    """The demo's Table II as a rich table for the terminal."""
    from rich.table import Table

    table = Table(title=f"armsight demo: {report['robot']}, transfer from {report['frames']} frames")
    for name, justify in (("figure", "left"), ("paper (transfer)", "right"), ("ours, held-out", "right"),
                          ("ours, unseen camera", "right"), ("training mean, held-out", "right"),
                          ("ours, paper's protocol (mean)", "right")):
        table.add_column(name, justify=justify)
    for row in demo_rows(report):
        table.add_row(*row)
    return table
