"""The silhouette step's IoU gate (``silhouette.MIN_IOU``), chosen on a model's validation recordings.

``python benchmarks/silhouette_gate.py RUN_OR_CHECKPOINT TRAIN_DATASET [--recordings N] [--gates ...]
[--json FILE]``: the first N recordings of TRAIN_DATASET that the checkpoint held out for validation (its
``val_sessions``; never a test set), each through the pipeline with its joint readings (both stages, the
robot known), one ``T_camera_base`` per recording (recording_pose.py, hybrid) and the silhouette refinement
run without a gate; then, per gate, the pose kept (the refined one where its final IoU is at least the gate
and above the start's, else the keypoint fit's) against the truth: median, 75th percentile and worst
translation error over recordings. The chosen gate has the lowest median, then the lowest 75th percentile,
and of gates that tie, the strictest (a refinement that ends overlapping the masks poorly is not trusted
where the validation recordings give no reason to).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

GATES = (0.0, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75)


def refinements(model, data, contexts, indices: list[int]) -> list[dict]:
    """Per recording: the keypoint fit's and the ungated silhouette optimum's translation error (cm), the
    optimum's IoU and the start's."""
    from armsight.estimator.evaluate import _true_T_camera_base
    from armsight.estimator.pipeline import network_keypoints, robot_model
    from armsight.estimator.recording_pose import FrameKeypoints, camera_base_from_recording
    from armsight.estimator.silhouette import refine_by_silhouette
    from armsight.labeler.transforms import pose_error

    by_rec: dict[str, list[int]] = {}
    for i in indices:
        by_rec.setdefault(data.recordings[i], []).append(i)
    rows = []
    for name, items in by_rec.items():
        frames, masks = [], []
        for i in items:
            s = data.items[i].sample
            net = network_keypoints(model, data.items[i].dataset.load_rgb(s), contexts[i].camera, robot=s.robot)
            frames.append(FrameKeypoints(i, np.asarray(s.q, float), *net.keypoints()))
            masks.append(net.mask_prob >= 0.5)
        s0, cam = data.items[items[0]].sample, contexts[items[0]].camera
        kin = robot_model(s0.robot)
        pose = camera_base_from_recording(kin, frames, cam, bootstrap=0)
        if not pose.ok:
            continue
        truth = _true_T_camera_base(kin, np.asarray(s0.q, float), s0.base_camera_m, s0.joints_camera_m)
        sil = refine_by_silhouette(kin, [f.q for f in frames], masks, cam, pose.T_camera_base, min_iou=0.0)
        rows.append({"recording": name, "start_cm": 100.0 * pose_error(pose.T_camera_base, truth)[0],
                     "found_cm": 100.0 * pose_error(sil.T_found, truth)[0], "iou_before": sil.iou_before,
                     "iou_found": sil.iou_found})
        print(f"{name}: keypoints {rows[-1]['start_cm']:.1f} cm, silhouette {rows[-1]['found_cm']:.1f} cm "
              f"(IoU {sil.iou_before:.3f} -> {sil.iou_found:.3f})", flush=True)
    return rows


def gate_table(rows: list[dict], gates=GATES) -> list[dict]:
    out = []
    for gate in gates:
        kept = [r["iou_found"] >= gate and r["iou_found"] > r["iou_before"] for r in rows]
        err = np.array([r["found_cm"] if k else r["start_cm"] for r, k in zip(rows, kept)])
        out.append({"gate": gate, "kept": int(sum(kept)), "median_cm": float(np.median(err)),
                    "p75_cm": float(np.percentile(err, 75)), "max_cm": float(err.max())})
    return out


def main() -> None:
    from armsight.estimator.checkpoint import load_run
    from armsight.estimator.data import image_contexts, load_datasets

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("dataset", help="the dataset the run trained on (its validation recordings are used)")
    parser.add_argument("--recordings", type=int, default=30)
    parser.add_argument("--gates", type=float, nargs="+", default=list(GATES))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, meta = load_run(args.run)
    val = sorted(meta.get("val_sessions") or [])[:args.recordings]
    if not val:
        raise SystemExit(f"{args.run}: the checkpoint lists no validation recordings")
    data = load_datasets([args.dataset])
    indices = [i for i, it in enumerate(data.items) if it.session in set(val)]
    if not indices:
        raise SystemExit(f"{args.dataset}: none of the run's validation recordings are in it")
    rows = refinements(model, data, image_contexts(data), indices)
    table = gate_table(rows, args.gates)
    print(f"{args.run}: {len(rows)} validation recordings of {args.dataset}")
    print("gate | kept | median (cm) | p75 (cm) | worst (cm)")
    for t in table:
        print(f"{t['gate']:.2f} | {t['kept']:4d} | {t['median_cm']:11.2f} | {t['p75_cm']:8.2f} | {t['max_cm']:.1f}")
    best = min(table, key=lambda t: (round(t["median_cm"], 2), round(t["p75_cm"], 2), -t["gate"]))
    print(f"chosen gate: {best['gate']:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"run": args.run, "dataset": args.dataset, "recordings": rows,
                                         "table": table, "chosen": best["gate"]}, indent=1) + "\n")


if __name__ == "__main__":
    main()
