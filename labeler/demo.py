"""The main job on the built-in synthetic default (``armsight demo``).

The labelling chain end to end, measured against the truth: simulate a Kinect v2 recording and its
calibration capture, calibrate the camera from the capture (hand-eye, no truth used), label the recording
with that calibration, export COCO and DREAM, write overlays, and compare calibration and labels with
truth.json.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from .dataset import read_dataset


def compare_to_truth(dataset_path: Path, truth_path: Path) -> dict:
    """Mask IoU (on pixels no other object covers, frames where the robot shows) and joint/base errors (mm)
    of a labelled dataset against a simulation's truth.json."""
    ds = read_dataset(dataset_path)
    truth = json.loads(Path(truth_path).read_text())
    by_frame = {f["frame"]: f for f in truth["frames"]}
    ious, joint_err, base_err = [], [], []
    for s in ds.samples:
        t = by_frame[s.frame]
        true_mask = cv2.imread(str(Path(truth_path).parent / t["mask"]), cv2.IMREAD_UNCHANGED) > 127
        mask = ds.load_mask(s)
        region = np.ones_like(mask)
        if "full_mask" in t:  # compare where nothing stands in front of the robot
            full = cv2.imread(str(Path(truth_path).parent / t["full_mask"]), cv2.IMREAD_UNCHANGED) > 127
            region = ~(full & ~true_mask)
        union = ((mask | true_mask) & region).sum()
        if true_mask.sum() > 200 and union:
            ious.append((mask & true_mask).sum() / union)
        joint_err += list(np.linalg.norm(np.array(s.joints_camera_m) - np.array(t["joints_camera_m"]), axis=1))
        base_err.append(np.linalg.norm(np.array(s.base_camera_m) - np.array(t["base_camera_m"])))
    vis = [v for s in ds.samples for v in s.joint_visibility]
    return {"frames": len(ds.samples), "mask_iou_mean": float(np.mean(ious)), "mask_iou_min": float(np.min(ious)),
            "joint_error_max_mm": float(np.max(joint_err) * 1000), "base_error_max_mm": float(np.max(base_err) * 1000),
            "joints_visible": vis.count("visible"), "joints_occluded": vis.count("occluded"),
            "joints_out_of_frame": vis.count("out_of_frame")}


def run_demo(out: Path, robot: str = "ur5", frames: int = 40, seed: int = 0, progress_bar=None) -> dict:
    """Run every stage into ``out`` (replacing an earlier demo there); returns the report dict."""
    from .calibration.calibrate import calibrate_capture, write_overlays
    from .calibration.result import save_calibration
    from .export import export_dataset
    from .labelling import LabelConfig, label_sessions
    from .simulate.recorder import SimulateConfig, simulate_session
    from .transforms import pose_error

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stages: dict[str, float] = {}

    def task(name, total):
        if progress_bar is None:
            return lambda d, t=None: None
        tid = progress_bar.add_task(name, total=total)
        return lambda d, t=None: progress_bar.update(tid, completed=d, total=t or total)

    t = time.perf_counter()
    sim = out / "recording"
    simulate_session(SimulateConfig(robot, frames, seed, workers=2), sim, overwrite=True,
                     progress=task("simulate", None))
    stages["simulate"] = time.perf_counter() - t

    t = time.perf_counter()
    run = calibrate_capture(sim / "calibration_capture", progress=task("calibrate", None))
    save_calibration(out / "calibration.json", run.calibration)
    write_overlays(run, out / "calibration_overlays")
    stages["calibrate"] = time.perf_counter() - t
    truth = json.loads((sim / "truth.json").read_text())
    t_err, r_err = pose_error(run.calibration.T_camera_base, np.array(truth["T_camera_base"]))

    t = time.perf_counter()
    stats = label_sessions([sim / "session"], [run.calibration.T_camera_base], out / "dataset",
                           LabelConfig(overlays=out / "overlays"), overwrite=True, progress=task("label", frames))
    stages["label"] = time.perf_counter() - t

    t = time.perf_counter()
    export_dataset(out / "dataset", "coco", out / "coco.json", overwrite=True)
    export_dataset(out / "dataset", "dream", out / "dream", overwrite=True)
    stages["export"] = time.perf_counter() - t

    ex = run.calibration.extra
    figures = {"calibration_verdict": ex.get("verdict"), "calibration_frames_used": ex.get("frames_used"),
               "calibration_error_mm": t_err * 1000, "calibration_error_deg": r_err,
               "calibration_reported_std_mm": float(np.linalg.norm(ex.get("std_translation_mm", [np.nan]))),
               "calibration_reprojection_rms_px": ex.get("reprojection_rms_px")}
    figures.update(compare_to_truth(out / "dataset", sim / "truth.json"))
    figures["label_frames_per_s"] = stats.frames_per_s
    report = {"figures": figures, "stage_seconds": stages, "report_path": str(out / "report.md")}
    lines = ["# armsight demo", "", f"robot {robot}, {frames} frames, seed {seed}; labels made with the "
             "calibration estimated from the simulated capture, compared with the simulation's truth", "",
             "| figure | value |", "|---|---|"]
    lines += [f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in figures.items()]
    lines += ["", "| stage | seconds |", "|---|---|"] + [f"| {k} | {v:.1f} |" for k, v in stages.items()]
    lines += ["", "Calibration: `calibration.json`, `calibration_overlays/`; label overlays: `overlays/`; "
              "dataset: `dataset/`; COCO: `coco.json`; DREAM: `dream/`."]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report
