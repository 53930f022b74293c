"""Would aligning the rendered robot to the mask help without joint readings? (a measurement, not a feature)

``python benchmarks/render_compare_image_only.py CHECKPOINT DATASET [--recordings 30] [--per-recording 1]
[--masks network|labels] [--json FILE]``: per image of the first ``--recordings`` recordings of DATASET (a
held-out corpus), the pipeline without readings (both stages, the kinematic fit of joint angles and pose to
the keypoints); where the fit ran and the type is right, the rendered robot at the fitted (q, T_camera_base)
is aligned to the mask by Nelder-Mead on the IoU, as the silhouette step does with readings
(estimator/silhouette.py, half resolution, its depth candidates), first over the 6-DoF pose alone (``pose``),
then over the pose and every joint angle (``pose+q``, up to 600 more renders). ``--masks labels`` uses the
labels' masks instead of the network's (what a perfect mask head would give, same starts and search).

Prints per image the joint and base error (cm) of the fit and of both alignments against the truth, the IoUs,
and the medians over the images where the alignment ran, beside the network's own figure on the same images.
Nothing here is used by the pipeline.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from armsight.labeler.dataset import atomic_file

STEPS_POSE = np.r_[[0.02] * 3, [0.03, 0.03, 0.05]]   # the silhouette step's start simplex (rad, m)
STEP_Q_RAD = 0.1
DEPTH_SCALES = (0.7, 0.8, 0.9, 1.1, 1.2)


def errors_cm(joints_m: np.ndarray, base_m: np.ndarray, sample) -> tuple[float, float]:
    """(median joint error, base error) against the sample's labels (cm)."""
    j = np.linalg.norm(np.asarray(joints_m) - np.asarray(sample.joints_camera_m), axis=1)
    return float(100 * np.median(j)), float(100 * np.linalg.norm(np.asarray(base_m) - np.asarray(sample.base_camera_m)))


def align(kin, renderer, target: np.ndarray, q0: np.ndarray, T0: np.ndarray) -> dict:
    """The pose-only and pose+q optima of the IoU from (q0, T0): their keypoints (camera frame) and IoUs."""
    from armsight.estimator.lifting import keypoints_base_m
    from armsight.estimator.silhouette import _correction, mask_iou
    from armsight.labeler.transforms import transform_points

    n, calls = len(q0), [0]

    def pose(x):
        return _correction(x[:6], T0, np.zeros(3)), q0 + x[6:]    # about the camera's centre, as measured

    def iou(x):
        calls[0] += 1
        T, q = pose(x)
        return mask_iou(renderer.render(T, kin.fk(q, "collision").T_base_geometries)[1], target)

    def points(x):
        T, q = pose(x)
        return transform_points(T, keypoints_base_m(kin, q))

    x0 = np.zeros(6 + n)
    before = best = iou(x0)
    centre = points(x0).mean(axis=0)
    for s in DEPTH_SCALES:         # the robot s times as far along the line of sight, as the silhouette step
        x = np.r_[np.zeros(3), centre * (s - 1.0), np.zeros(n)]
        v = iou(x)
        if v > best:
            best, x0 = v, x
    a = minimize(lambda y: -iou(np.r_[y, np.zeros(n)]), x0[:6], method="Nelder-Mead",
                 options={"initial_simplex": np.vstack([x0[:6], x0[:6] + np.diag(STEPS_POSE)]), "maxfev": 200,
                          "xatol": 1e-4, "fatol": 1e-4})
    xa = np.r_[a.x, np.zeros(n)]
    steps = np.r_[STEPS_POSE, [STEP_Q_RAD] * n]
    b = minimize(lambda y: -iou(y), xa, method="Nelder-Mead",
                 options={"initial_simplex": np.vstack([xa, xa + np.diag(steps)]), "maxfev": 600,
                          "xatol": 1e-4, "fatol": 1e-4})
    return {"iou_fit": before, "pose": points(xa), "iou_pose": -a.fun, "pose+q": points(b.x), "iou_pose+q": -b.fun,
            "renders": calls[0]}


def measure(checkpoint: Path, dataset: Path, recordings: int, per_recording: int, masks: str, log=print) -> dict:
    import torch

    from armsight.estimator.mask_threshold import model_mask_threshold, robot_mask
    from armsight.estimator.pipeline import lift, network_keypoints, robot_model
    from armsight.estimator.silhouette import _targets
    from armsight.estimator.silhouette_gate import held_out_recordings
    from armsight.labeler.render import RobotRenderer

    torch.set_num_threads(1)        # the renderer shares the cores
    model, data, contexts, groups = held_out_recordings(checkpoint, dataset, recordings)
    threshold = model_mask_threshold(model)
    rows = []
    for name, items in groups.items():
        for i in items[:per_recording]:
            t = time.perf_counter()
            s, camera = data.items[i].sample, contexts[i].camera
            net = network_keypoints(model, data.items[i].dataset.load_rgb(s), camera)
            est = lift(net, camera)
            row = {"recording": name, "robot": s.robot, "predicted": est.robot, "mode": est.mode}
            row["network_joint_cm"], row["network_base_cm"] = errors_cm(est.joints_camera_m, est.base_camera_m, s)
            if est.q is None or est.robot != s.robot:
                rows.append(row)
                continue
            mask = (data.items[i].dataset.load_mask(s) > 0) if masks == "labels" else robot_mask(net.mask_prob,
                                                                                               threshold)
            kin = robot_model(est.robot)
            small, (target,) = _targets(camera, [mask], 0.5)
            renderer = RobotRenderer(kin, small, mesh_set="collision")     # one at a time, as silhouette.py
            try:
                found = align(kin, renderer, target, np.asarray(est.q, float), np.asarray(est.T_camera_base))
            finally:
                renderer.close()
            for label in ("pose", "pose+q"):
                pts = found.pop(label)
                row[f"{label}_joint_cm"], row[f"{label}_base_cm"] = errors_cm(pts[1:], pts[0], s)
            row |= found | {"seconds": time.perf_counter() - t}
            rows.append(row)
            log(f"{name} {s.robot}: fit {row['network_joint_cm']:.1f} -> pose {row['pose_joint_cm']:.1f} -> "
                f"pose+q {row['pose+q_joint_cm']:.1f} cm (IoU {row['iou_fit']:.2f} -> {row['iou_pose']:.2f} -> "
                f"{row['iou_pose+q']:.2f}; {row['seconds']:.1f} s)")
    aligned = [r for r in rows if "pose_joint_cm" in r]
    summary = {"images": len(rows), "aligned": len(aligned)}
    for k in ("network_joint_cm", "pose_joint_cm", "pose+q_joint_cm", "network_base_cm", "pose_base_cm",
              "pose+q_base_cm"):
        summary[k] = float(np.median([r[k] for r in aligned])) if aligned else None
    summary["network_joint_cm_all_images"] = float(np.median([r["network_joint_cm"] for r in rows]))
    return {"checkpoint": str(checkpoint), "dataset": str(dataset), "masks": masks, "summary": summary, "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--recordings", type=int, default=30)
    ap.add_argument("--per-recording", type=int, default=1)
    ap.add_argument("--masks", choices=("network", "labels"), default="network")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    result = measure(args.checkpoint, args.dataset, args.recordings, args.per_recording, args.masks)
    s = result["summary"]
    print(f"{s['aligned']} of {s['images']} images aligned (the others: no kinematic fit or the wrong type); "
          f"median over them, joint / base (cm): fit {s['network_joint_cm']:.2f} / {s['network_base_cm']:.2f}, "
          f"pose {s['pose_joint_cm']:.2f} / {s['pose_base_cm']:.2f}, pose+q {s['pose+q_joint_cm']:.2f} / "
          f"{s['pose+q_base_cm']:.2f} (ratios {s['pose_joint_cm'] / s['network_joint_cm']:.2f}, "
          f"{s['pose+q_joint_cm'] / s['network_joint_cm']:.2f}); every image's network/fit joint median "
          f"{s['network_joint_cm_all_images']:.2f} cm")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(args.json) as tmp:
            tmp.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
