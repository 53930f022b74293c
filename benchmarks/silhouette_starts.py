"""Does the silhouette step's depth-candidate start help? (estimator/silhouette.py, ``DEPTH_SCALES``)

``python benchmarks/silhouette_starts.py CHECKPOINT DATASET [--recordings N] [--json FILE]``: per recording
of DATASET (a held-out corpus), one ``T_camera_base`` fitted to the network's keypoints with the joint
readings (recording_pose.py, hybrid), then aligned to the network's masks by a search from the keypoint fit
alone (``depth_scales=(1.0,)``, the step before 2026-12-19) and by the default (also from the best of the
candidates, ``DEPTH_SCALES`` and the keypoint fit's ``alternatives``, where it overlaps the masks better; the
higher IoU kept); each kept at the
model's gate (silhouette.model_gate). Prints each pose's translation / rotation error against the truth and
the median / 75th percentile / worst over recordings, and how often the candidates changed the start.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from armsight.labeler.dataset import atomic_file


def compare(checkpoint: Path, dataset: Path, recordings: int, log=print) -> dict:
    """Per recording: the keypoint fit's and both refinements' errors (cm, deg), IoUs and start scales."""
    import torch

    from armsight.estimator.recording_pose import camera_base_from_recording
    from armsight.estimator.silhouette import DEPTH_SCALES, START, model_gate, refine_by_silhouette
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
        row = {"recording": name, "camera_model": contexts[items[0]].camera_model}

        def err(T):
            t, r = pose_error(T, truth)
            return round(100.0 * t, 3), round(float(np.degrees(r)), 3)

        row["keypoints_cm"], row["keypoints_deg"] = err(pose.T_camera_base)
        for label, scales, starts in (("single", (1.0,), []), ("default", DEPTH_SCALES, pose.alternatives)):
            sil = refine_by_silhouette(kin, [f.q for f in frames], masks, cam, pose.T_camera_base, min_iou=gate,
                                       depth_scales=scales, starts=starts)
            row[f"{label}_cm"], row[f"{label}_deg"] = err(sil.T_camera_base)
            row.update({f"{label}_kept": sil.kept, f"{label}_iou": round(sil.iou_found, 4),
                        f"{label}_start": sil.start, "iou_before": round(sil.iou_before, 4)})
        rows.append(row)
        log(f"[{k + 1}/{len(groups)}] {name}: keypoints {row['keypoints_cm']:.1f} cm; single {row['single_cm']:.1f} "
            f"cm (IoU {row['single_iou']:.2f}{'' if row['single_kept'] else ', not kept'}); default "
            f"{row['default_cm']:.1f} cm (IoU {row['default_iou']:.2f}, from {row['default_start']}"
            f"{'' if row['default_kept'] else ', not kept'})")
    summary = {}
    for label in ("keypoints", "single", "default"):
        v = np.array([r[f"{label}_cm"] for r in rows])
        d = np.array([r[f"{label}_deg"] for r in rows])
        summary[label] = {"median_cm": float(np.median(v)), "p75_cm": float(np.percentile(v, 75)),
                          "max_cm": float(v.max()), "median_deg": float(np.median(d))}
    summary["start_moved"] = sum(r["default_start"] != START for r in rows)
    return {"checkpoint": str(checkpoint), "dataset": str(dataset), "gate": gate, "depth_scales": list(DEPTH_SCALES),
            "recordings": rows, "summary": summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("dataset", help="a held-out corpus with joint readings and truth")
    parser.add_argument("--recordings", type=int, default=30)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    out = compare(Path(args.checkpoint), Path(args.dataset), args.recordings)
    s = out["summary"]
    print(f"{len(out['recordings'])} recordings of {args.dataset}, gate {out['gate']:.2f}; "
          f"the optimum from a candidate kept on {s['start_moved']}")
    print("start | median (cm) | p75 (cm) | worst (cm) | median (deg)")
    for label in ("keypoints", "single", "default"):
        f = s[label]
        print(f"{label} | {f['median_cm']:.2f} | {f['p75_cm']:.2f} | {f['max_cm']:.1f} | {f['median_deg']:.2f}")
    for part in ("median", "p75", "max"):
        ratio = s["single"][f"{part}_cm"] / max(s["default"][f"{part}_cm"], 1e-9)
        print(f"{part} ratio single / default: {ratio:.2f}")
    if args.json:
        with atomic_file(args.json) as tmp:
            tmp.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
