"""What limits the pose with joint readings: the masks or the search? (estimator/silhouette.py)

``python benchmarks/silhouette_limits.py CHECKPOINT DATASET [--recordings N] [--variants ...] [--json FILE]``:
per recording of DATASET (a held-out corpus), one ``T_camera_base`` fitted to the network's keypoints with the
joint readings (recording_pose.py), then aligned to masks by the silhouette step, in variants that change one
thing each:

- ``default``: the network's masks at the model's threshold, the shipped step (what ``evaluate`` measures);
- ``true_masks``: the labels' masks instead (what a perfect mask head would give; same starts, same search);
- ``budget_x2``: the network's masks, twice the evaluations per search (``max_evaluations`` 400);
- ``full_res``: the network's masks, rendered at the camera's full resolution (``scale`` 1.0; 4x the pixels);
- ``polish``: the default, then its optimum searched again at full resolution (``polish_scale`` 1.0, up to
  100 more evaluations, IoUs and gate at full resolution).

Each refinement is kept at the model's gate, as in the pipeline. Prints, per variant, the median / 75th
percentile / worst over recordings of the joint error with the readings (per recording: the median over its
frames and joints of FK(q) through the pose against the truth, cm; evaluate's
``with_joint_readings_silhouette`` figure, up to the frames it uses) and of the pose's translation error, and
the ratio of each variant's median to the default's. Measuring, not choosing: nothing is written to the model.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from armsight.labeler.dataset import atomic_file

VARIANTS = {"default": {}, "true_masks": {}, "budget_x2": {"max_evaluations": 400}, "full_res": {"scale": 1.0},
            "polish": {"polish_scale": 1.0}}


def joint_error_cm(kin, qs, T: np.ndarray, truth: np.ndarray) -> float:
    """Median over frames and keypoints of |FK(q) through T - FK(q) through truth| (cm)."""
    from armsight.estimator.lifting import keypoints_base_m
    from armsight.labeler.transforms import transform_points

    errors = [np.linalg.norm(transform_points(T, k) - transform_points(truth, k), axis=1)
              for k in (keypoints_base_m(kin, np.asarray(q, float)) for q in qs)]
    return float(100.0 * np.median(np.concatenate(errors)))


def measure(checkpoint: Path, dataset: Path, recordings: int, variants: list[str], log=print) -> dict:
    """Per recording and variant: joint error with readings (cm), pose translation error (cm), IoU, kept."""
    import torch

    from armsight.estimator.recording_pose import camera_base_from_recording
    from armsight.estimator.silhouette import model_gate, refine_by_silhouette
    from armsight.estimator.silhouette_gate import held_out_recordings, recording_inputs
    from armsight.labeler.transforms import pose_error

    torch.set_num_threads(1)        # the renderer shares the cores
    model, data, contexts, groups = held_out_recordings(checkpoint, dataset, recordings)
    gate = model_gate(model)
    rows = []
    for k, (name, items) in enumerate(groups.items()):
        frames, masks, kin, cam, truth = recording_inputs(model, data, contexts, items)
        pose = camera_base_from_recording(kin, frames, cam, bootstrap=0)
        if not pose.ok:
            log(f"{name}: keypoint fit failed ({pose.reason})")
            continue
        qs = [f.q for f in frames]
        true_masks = [data.items[i].dataset.load_mask(data.items[i].sample) > 0 for i in items]
        row = {"recording": name, "camera_model": contexts[items[0]].camera_model,
               "keypoints": {"joint_cm": joint_error_cm(kin, qs, pose.T_camera_base, truth),
                             "pose_cm": 100.0 * pose_error(pose.T_camera_base, truth)[0]}}
        for label in variants:
            t = time.perf_counter()
            sil = refine_by_silhouette(kin, qs, true_masks if label == "true_masks" else masks, cam,
                                       pose.T_camera_base, min_iou=gate, starts=pose.alternatives,
                                       **VARIANTS[label])
            row[label] = {"joint_cm": joint_error_cm(kin, qs, sil.T_camera_base, truth),
                          "pose_cm": 100.0 * pose_error(sil.T_camera_base, truth)[0], "kept": sil.kept,
                          "iou": sil.iou_found, "evaluations": sil.evaluations,
                          "seconds": time.perf_counter() - t}
        rows.append(row)
        log(f"[{k + 1}/{len(groups)}] {name}: keypoints {row['keypoints']['joint_cm']:.2f} cm; " + "; ".join(
            f"{label} {row[label]['joint_cm']:.2f} cm (IoU {row[label]['iou']:.2f}"
            f"{'' if row[label]['kept'] else ', not kept'}, {row[label]['seconds']:.0f} s)" for label in variants))
    summary = {}
    for label in ["keypoints", *variants]:
        j = np.array([r[label]["joint_cm"] for r in rows])
        p = np.array([r[label]["pose_cm"] for r in rows])
        summary[label] = {"joint_median_cm": float(np.median(j)), "joint_p75_cm": float(np.percentile(j, 75)),
                          "joint_max_cm": float(j.max()), "pose_median_cm": float(np.median(p)),
                          "pose_p75_cm": float(np.percentile(p, 75)), "pose_max_cm": float(p.max())}
        if label != "keypoints":
            summary[label]["kept"] = sum(r[label]["kept"] for r in rows)
            summary[label]["seconds_median"] = float(np.median([r[label]["seconds"] for r in rows]))
    return {"checkpoint": str(checkpoint), "dataset": str(dataset), "gate": gate, "variants": variants,
            "recordings": rows, "summary": summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("dataset", help="a held-out corpus with joint readings and truth")
    parser.add_argument("--recordings", type=int, default=30)
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    variants = ["default", *[v for v in args.variants if v != "default"]]
    out = measure(Path(args.checkpoint), Path(args.dataset), args.recordings, variants)
    s = out["summary"]
    print(f"{len(out['recordings'])} recordings of {args.dataset}, gate {out['gate']:.2f}")
    print("variant | joint median / p75 / worst (cm) | pose median / p75 / worst (cm) | kept | s per recording"
          " | joint median / default's")
    for label in ["keypoints", *variants]:
        f = s[label]
        print(f"{label} | {f['joint_median_cm']:.2f} / {f['joint_p75_cm']:.2f} / {f['joint_max_cm']:.1f} | "
              f"{f['pose_median_cm']:.2f} / {f['pose_p75_cm']:.2f} / {f['pose_max_cm']:.1f} | "
              f"{f.get('kept', '-')} | {f.get('seconds_median', float('nan')):.0f} | "
              f"{f['joint_median_cm'] / max(s['default']['joint_median_cm'], 1e-9):.2f}")
    if args.json:
        with atomic_file(args.json) as tmp:
            tmp.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
