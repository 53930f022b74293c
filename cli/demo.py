"""The main job on the built-in synthetic default (``armsight demo``): the paper's transfer on one unseen robot.

Simulate a recording of the robot (iiwa by default) and a held-out recording from another camera and room,
each with its calibration capture; calibrate each from its capture (hand-eye, no truth used); label with
those calibrations; export COCO and DREAM; transfer-train the shipped UR base model on ~300 samples;
evaluate on the held-out recording; write a report folder with the metrics beside the paper's Table II,
overlays and plots.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from labeler.errors import InputError

from .experiment import (PAPER_TABLE_II, RecordingSpec, build_recording, evaluate_summary, fmt_figure, train_run,
                         transfer_epochs)

BASE_MODEL = Path(__file__).resolve().parent.parent / "calibration_data" / "models" / "base_ur.pt"


DEMO_MARK = ".armsight-demo"   # the demo's own output folders carry this file


def check_demo_folder(out: Path, overwrite: bool = False) -> None:
    """The demo writes only into an empty or missing folder or one holding an earlier demo (its mark, or the
    report.json of a demo written before the mark existed); anything else needs ``overwrite``."""
    if not out.exists() or overwrite:
        return
    if not out.is_dir():
        raise InputError("not a folder (pass --overwrite to replace it)", path=out)
    if not any(out.iterdir()) or (out / DEMO_MARK).is_file():
        return
    try:
        old = json.loads((out / "report.json").read_text())
        if isinstance(old, dict) and {"metrics", "stages"} <= set(old):
            return
    except (OSError, ValueError):
        pass
    raise InputError("the folder holds files that are not an armsight demo's; choose another --out or pass "
                     "--overwrite to replace its demo subfolders", path=out)


def run_demo(out: Path, robot: str = "iiwa", frames: int = 300, test_frames: int = 60, seed: int = 0,
             base_model: Path | None = None, epochs: int | None = None, capture_frames: int | None = None,
             workers: int = 2, progress_bar=None, overwrite: bool = False) -> dict:
    """Run every stage into ``out`` (replacing an earlier demo there, refusing a folder that holds anything
    else unless ``overwrite``); returns the report dict."""
    from labeler.export import export_dataset

    out = Path(out)
    base_model = Path(base_model) if base_model else BASE_MODEL
    if not (base_model.is_file() or (base_model / "checkpoint.pt").is_file()):
        raise InputError("base model not found (train one with `armsight experiment base`)", path=base_model)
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

    t = time.perf_counter()
    specs = [RecordingSpec(f"{robot}_train", robot, frames, 100 + seed, "train"),
             RecordingSpec(f"{robot}_test", robot, test_frames, 900 + seed, "test")]
    records = [build_recording(s, out, workers, capture_frames, progress=task(f"simulate + calibrate + label {s.name}"))
               for s in specs]
    for r in records:
        for k, v in r["seconds"].items():
            stages[k] = stages.get(k, 0.0) + v
    t = time.perf_counter()
    export_dataset(out / "datasets" / specs[0].name, "coco", out / "coco.json", overwrite=True)
    export_dataset(out / "datasets" / specs[0].name, "dream", out / "dream", overwrite=True)
    stages["export"] = time.perf_counter() - t

    t = time.perf_counter()
    ep = epochs or transfer_epochs(int(0.8 * frames))
    bar = task("transfer-train", None)

    def on_progress(event: dict):
        if bar and event.get("steps"):
            bar(event.get("epoch", 0) * event["steps"] + event.get("step", 0), event.get("epochs", ep) * event["steps"])

    # one training recording: its validation can only be frames of it (the held-out figures come from the
    # test recording)
    row = train_run([out / "datasets" / specs[0].name], out / "runs" / "transfer", ep, base=base_model, transfer=True,
                    val_split="frame", progress=on_progress)
    stages["transfer"] = time.perf_counter() - t
    t = time.perf_counter()
    metrics = evaluate_summary(out / "runs" / "transfer", [out / "datasets" / specs[1].name], out / "reports" / "held_out")
    stages["evaluate"] = time.perf_counter() - t

    calib = {r["name"]: {"error_mm": r["calibration_error_mm"], "error_deg": r["calibration_error_deg"],
                         "verdict": r["calibration_verdict"], "labels_vs_truth": r["labels_vs_truth"]}
             for r in records}
    report = {"robot": robot, "frames": frames, "test_frames": test_frames, "epochs": ep, "base_model": str(base_model),
              "metrics": metrics, "train": row, "calibration": calib, "stage_seconds": stages,
              "report_path": str(out / "report.md")}
    P = PAPER_TABLE_II["transfer"]
    lines = [f"# armsight demo: transfer to the {robot}", "",
             f"The shipped UR3/UR5/UR10 model transferred to the {robot} from {frames} labelled frames ({ep} epochs, "
             f"{row['wall_s']:.0f} s), evaluated on a held-out recording ({test_frames} frames, another camera "
             "and room). Labels come from calibrations estimated from each recording's simulated capture. "
             f"Protocol of the figures below: {metrics.get('protocol', 'unknown')}; the baseline predicts the "
             f"{metrics['baseline'].get('source', 'training mean')} for every image.", "",
             "| | paper (iiwa, transfer) | armsight | predict-the-training-mean |", "|---|---|---|---|"]
    B = metrics["baseline"]
    for key, label, pct, paper in (("mask_iou", "mask IoU", True, None),
                                   ("mask_pixel_accuracy", "mask accuracy", True, P["mask_pixel_accuracy"]),
                                   ("type_accuracy", "robot type", True, None),
                                   ("joint_error_median_cm", "joint error median (cm)", False,
                                    P["joint_error_median_cm"]),
                                   ("base_error_median_cm", "base error median (cm)", False, P["base_error_median_cm"]),
                                   ("add_auc_0_10cm", "ADD AUC 0-10 cm", True, None),
                                   ("keypoint_error_median_px", "2D keypoint error median (px)", False, None)):
        lines.append(f"| {label} | {fmt_figure(paper, pct)} | {fmt_figure(metrics.get(key), pct)} | "
                     f"{fmt_figure(B.get(key), pct)} |")
    lines += [f"| forward (ms, batch 1) | 13.5 (GPU) | {metrics['forward_ms_per_image']['batch_1']:.1f} (CPU) | - |",
              f"| transfer training time | 2 h (GPU) | {row['wall_s'] / 60:.1f} min (2-core CPU) | - |", "",
              "| recording | calibration error (mm / deg) | verdict | label mask IoU vs truth | joint label error max (mm) |",
              "|---|---|---|---|---|"]
    for name, c in calib.items():
        lt = c["labels_vs_truth"]
        lines.append(f"| {name} | {c['error_mm']:.2f} / {c['error_deg']:.3f} | {c['verdict']} | "
                     f"{lt['mask_iou_mean']:.4f} | {lt['joint_error_max_mm']:.2f} |")
    lines += ["", "| stage | seconds |", "|---|---|"] + [f"| {k} | {v:.1f} |" for k, v in stages.items()]
    lines += ["", "Files: `reports/held_out/` (metrics.json, report.md, per_joint_error.png, error_cdf.png, overlays/), "
              "`runs/transfer/` (checkpoint, log.csv, loss_curves.png), `recordings/` (simulation, truth, calibration),"
              " `datasets/`, `coco.json`, `dream/`."]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
    return report
