"""Does the silhouette step's search reach the optimum? The step before 2026-12-22 against today's default.

``python benchmarks/silhouette_search.py CHECKPOINT [DATASET ...] [--simulate N --robot ROBOT --root DIR]
[--json FILE]``: per held-out recording (the DATASETs, and N recordings of ROBOT simulated, calibrated from
their captures and labelled under DIR, reused when already there; seeds 5000+ for the iiwa, 6000+ for the UR
arms cycling UR3/UR5/UR10, every second one with the RealSense D455), one ``T_camera_base`` fitted to the
network's keypoints with the joint readings (recording_pose.py, hybrid), then aligned to the network's masks
(silhouette.py) by

- ``before``: the fine search alone, rotating about the camera's centre (``rotation_pivot="camera"``,
  ``coarse_evaluations=0``), the step of 2026-12-19 to 2026-12-21;
- ``default``: rotating about the robot's centre, a coarse search (``COARSE_FACTOR`` x the start simplex)
  before the fine one.

Each kept at the model's gate (``silhouette.model_gate``), as the pipeline does. Prints per recording the
joint median with readings (FK(q) through the pose against FK(q) through the truth, cm), the pose error and
the mean IoU at the optimum and at the truth (above the optimum's: the search stopped short; below: the
masks favour a wrong pose), then the median / 75th percentile / worst over recordings and their ratios.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from silhouette_limits import joint_error_cm  # the same figure as that benchmark's (run from benchmarks/'s folder)

from armsight.labeler.dataset import atomic_file

VARIANTS = {"before": {"rotation_pivot": "camera", "coarse_evaluations": 0}, "default": {}}


def simulate(robot: str, count: int, root: Path, log=print) -> list[Path]:
    """``count`` held-out recordings of ``robot`` (cli/orchestration.py, stage-keyed: reused when current)."""
    from armsight.cli.orchestration import RecordingSpec, build_recording

    arms = ["ur3", "ur5", "ur10"] if robot == "ur" else [robot]
    seed0 = 6000 if robot == "ur" else 5000
    paths = []
    for k in range(count):
        arm = arms[k % len(arms)]
        spec = RecordingSpec(f"{arm}_val_{k}", arm, 40, seed0 + k, "test",
                             camera="realsense_d455" if k % 2 else "kinect_v2")
        t = time.perf_counter()
        build_recording(spec, root, 2, 10)
        log(f"recording {spec.name} ({spec.camera}) ready in {time.perf_counter() - t:.0f} s")
        paths.append(root / "datasets" / spec.name)
    return paths


def truth_iou(kin, qs, masks, camera, truth: np.ndarray, frames: tuple[int, ...]) -> float:
    """The mean IoU of the robot rendered through the true pose with the masks, on the step's frames and scale."""
    from armsight.estimator.silhouette import STEP, _targets, mask_iou
    from armsight.labeler.render import RobotRenderer

    small, targets = _targets(camera, [masks[i] for i in frames], STEP["scale"])
    renderer = RobotRenderer(kin, small, mesh_set=STEP["mesh_set"])
    try:
        return float(np.mean([mask_iou(renderer.render(truth, kin.fk(np.asarray(qs[i], float),
                                                                      STEP["mesh_set"]).T_base_geometries)[1], t)
                              for i, t in zip(frames, targets)]))
    finally:
        renderer.close()


def measure(checkpoint: Path, datasets: list[Path], log=print) -> dict:
    """Per recording: the keypoint fit's and each variant's joint error with readings, pose error, IoU, time."""
    import torch

    from armsight.estimator.recording_pose import camera_base_from_recording
    from armsight.estimator.silhouette import model_gate, refine_by_silhouette
    from armsight.estimator.silhouette_gate import held_out_recordings, recording_inputs
    from armsight.labeler.transforms import pose_error

    torch.set_num_threads(1)        # the renderer shares the cores
    rows = []
    for dataset in datasets:
        model, data, contexts, groups = held_out_recordings(checkpoint, dataset, 100)
        gate = model_gate(model)
        for name, items in groups.items():
            frames, masks, kin, cam, truth = recording_inputs(model, data, contexts, items)
            qs = [f.q for f in frames]
            pose = camera_base_from_recording(kin, frames, cam, bootstrap=0)
            if not pose.ok:
                log(f"{dataset.name}/{name}: keypoint fit failed ({pose.reason})")
                continue
            row = {"recording": f"{dataset.name}/{name}", "camera_model": contexts[items[0]].camera_model,
                   "gate": gate, "keypoints_joint_cm": joint_error_cm(kin, qs, pose.T_camera_base, truth)}
            for label, options in VARIANTS.items():
                t = time.perf_counter()
                sil = refine_by_silhouette(kin, qs, masks, cam, pose.T_camera_base, min_iou=gate,
                                           starts=pose.alternatives, **options)
                dt, (t_err, r_err) = time.perf_counter() - t, pose_error(sil.T_camera_base, truth)
                row.update({f"{label}_joint_cm": joint_error_cm(kin, qs, sil.T_camera_base, truth),
                            f"{label}_cm": 100.0 * t_err, f"{label}_deg": float(np.degrees(r_err)),
                            f"{label}_iou": sil.iou_found, f"{label}_kept": sil.kept, f"{label}_start": sil.start,
                            f"{label}_evaluations": sil.evaluations, f"{label}_seconds": dt})
            row["truth_iou"] = truth_iou(kin, qs, masks, cam, truth, sil.frames)
            rows.append(row)
            log(f"{row['recording']} ({row['camera_model']}): keypoints {row['keypoints_joint_cm']:.2f} cm; before "
                f"{row['before_joint_cm']:.2f} cm (IoU {row['before_iou']:.3f}, {row['before_seconds']:.0f} s); "
                f"default {row['default_joint_cm']:.2f} cm (IoU {row['default_iou']:.3f}, "
                f"{row['default_seconds']:.0f} s); truth IoU {row['truth_iou']:.3f}")
    summary = {}
    for label in ("keypoints", *VARIANTS):
        v = np.array([r[f"{label}_joint_cm"] for r in rows])
        summary[label] = {"median_cm": float(np.median(v)), "p75_cm": float(np.percentile(v, 75)),
                          "max_cm": float(v.max())}
        if label != "keypoints":
            summary[label]["seconds_median"] = float(np.median([r[f"{label}_seconds"] for r in rows]))
            summary[label]["short_of_truth"] = sum(r["truth_iou"] > r[f"{label}_iou"] + 1e-3 for r in rows)
    return {"checkpoint": str(checkpoint), "datasets": [str(d) for d in datasets], "variants": VARIANTS,
            "recordings": rows, "summary": summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("datasets", nargs="*", type=Path, help="held-out labelled datasets with joint readings")
    parser.add_argument("--simulate", type=int, default=0, help="simulate this many held-out recordings too")
    parser.add_argument("--robot", default="iiwa", help="the simulated recordings' robot: iiwa, panda or ur")
    parser.add_argument("--root", type=Path, default=Path("out/silhouette_search"))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    datasets = list(args.datasets) + (simulate(args.robot, args.simulate, args.root / args.robot)
                                      if args.simulate else [])
    out = measure(Path(args.checkpoint), datasets)
    s = out["summary"]
    print(f"{len(out['recordings'])} recordings; joint median with readings over recordings:")
    print("search | median (cm) | p75 (cm) | worst (cm) | seconds a recording (median) | IoU short of the truth's")
    for label, f in s.items():
        extra = f" | {f['seconds_median']:.0f} | {f['short_of_truth']}" if "seconds_median" in f else " | - | -"
        print(f"{label} | {f['median_cm']:.2f} | {f['p75_cm']:.2f} | {f['max_cm']:.2f}{extra}")
    for part in ("median", "p75", "max"):
        print(f"{part} ratio before / default: {s['before'][f'{part}_cm'] / max(s['default'][f'{part}_cm'], 1e-9):.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(args.json) as tmp:
            tmp.write_text(json.dumps(out, indent=1, default=str) + "\n")


if __name__ == "__main__":
    main()
