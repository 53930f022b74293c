"""The 2D keypoint readout of a keypoint-arch model, chosen on its own validation recordings.

``python benchmarks/keypoint_readout.py RUN_OR_CHECKPOINT TRAIN_DATASET [--windows 0 1 2 3]
[--recordings N] [--json FILE]``: the recordings of TRAIN_DATASET that the checkpoint held out for
validation (its ``val_sessions``; never its test sets), through the pipeline's first stage with each
``keypoint_window_cells`` (0 = soft-argmax over the whole heatmap; w = over the (2w+1)^2 cells around the
peak), and per window: the 2D keypoint median (px, full resolution), the spread of the predicted 2D skeleton
about its centroid against the true one (1 = no shrinkage), the joint median of the back-projected
keypoints, and the joint median with joint readings with one pose per recording (recording_pose.py).
Medians over recordings of per-recording medians.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def readout_figures(model, data, contexts, indices: list[int], window: int) -> dict:
    from armsight.estimator.pipeline import lift, network_keypoints, robot_model
    from armsight.estimator.recording_pose import FrameKeypoints, camera_base_from_recording
    from armsight.labeler.camera import project_points

    model.config.keypoint_window_cells = window
    per_rec: dict[str, dict[str, list]] = {}
    for i in indices:
        it, cam = data.items[i], contexts[i].camera
        s = it.sample
        net = network_keypoints(model, it.dataset.load_rgb(s), cam, refine=False, robot=s.robot)
        kp, depths, conf = net.keypoints()
        truth = np.vstack([s.base_camera_m, s.joints_camera_m])
        true_px = project_points(cam, truth)
        rec = per_rec.setdefault(data.recordings[i], {"px": [], "spread": [], "joint": [], "frames": [], "truth": []})
        good = np.all(np.isfinite(kp), axis=1) & (conf >= 0.5)
        if good.sum() >= 3:
            rec["px"].append(np.median(np.linalg.norm(kp[good] - true_px[good], axis=1)))
            t = true_px[good] - true_px[good].mean(0)
            rec["spread"].append(np.sum((kp[good] - true_px[good].mean(0)) * t) / np.sum(t * t))
        est = lift(net, cam, None, fit=False)
        rec["joint"].append(np.nanmedian(np.linalg.norm(est.joints_camera_m - truth[1:], axis=1)))
        rec["frames"].append(FrameKeypoints(i, np.asarray(s.q, float), kp, depths, conf))
        rec["truth"].append((truth, s.robot, cam))
    out = {"px": [], "spread": [], "joint": [], "recording_pose_joint": []}
    for rec in per_rec.values():
        for key in ("px", "spread", "joint"):
            if rec[key]:
                out[key].append(float(np.median(rec[key])))
        robot, cam = rec["truth"][0][1], rec["truth"][0][2]
        kin = robot_model(robot)
        pose = camera_base_from_recording(kin, rec["frames"], cam, bootstrap=0)
        if pose.ok:
            errs = [np.median(np.linalg.norm(pose.joints_camera_m(kin, f.q)[1:] - t[0][1:], axis=1))
                    for f, t in zip(rec["frames"], rec["truth"])]
            out["recording_pose_joint"].append(float(np.median(errs)))
    return {"window_cells": window, "recordings": len(per_rec),
            "keypoint_error_median_px": float(np.median(out["px"])),
            "skeleton_spread_ratio": float(np.median(out["spread"])),
            "joint_error_median_cm": 100.0 * float(np.median(out["joint"])),
            "recording_pose_joint_error_median_cm": 100.0 * float(np.median(out["recording_pose_joint"]))}


def main() -> None:
    from armsight.estimator.checkpoint import load_run
    from armsight.estimator.data import image_contexts, load_datasets

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("dataset", help="the dataset the run trained on (its validation recordings are used)")
    parser.add_argument("--windows", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--recordings", type=int, default=None, help="the first N validation recordings only")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(2)
    model, meta = load_run(args.run)
    val = sorted(meta.get("val_sessions") or [])
    if not val:
        raise SystemExit(f"{args.run}: the checkpoint lists no validation recordings")
    val = set(val[:args.recordings] if args.recordings else val)
    data = load_datasets([args.dataset])
    indices = [i for i, it in enumerate(data.items) if it.session in val]
    if not indices:
        raise SystemExit(f"{args.dataset}: none of the run's validation recordings are in it")
    contexts = image_contexts(data)
    rows = [readout_figures(model, data, contexts, indices, w) for w in args.windows]
    print(f"{args.run} on {len(indices)} validation images of {args.dataset}")
    print("window | 2D median (px) | spread ratio | joint median (cm) | with readings, one pose per recording (cm)")
    for r in rows:
        print(f"{r['window_cells']:6d} | {r['keypoint_error_median_px']:14.1f} | {r['skeleton_spread_ratio']:12.3f} | "
              f"{r['joint_error_median_cm']:17.1f} | {r['recording_pose_joint_error_median_cm']:.1f}")
    best = min(rows, key=lambda r: r["recording_pose_joint_error_median_cm"])
    print(f"lowest joint error with readings: window {best['window_cells']}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"run": args.run, "dataset": args.dataset, "images": len(indices),
                                         "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
