"""The keypoint pipeline's image-only answers on a labelled dataset: the network's keypoints back-projected
(``predict --no-fit``) against the kinematic fit that ``predict`` writes by default, joints and base.

    .venv/bin/python benchmarks/image_only_lift.py RUN DATASET [--validation N] [--fit-settings] [--json FILE]
    .venv/bin/python benchmarks/image_only_lift.py calibration_data/models/base_ur.pt out/ship/corpus/ur_test
    .venv/bin/python benchmarks/image_only_lift.py calibration_data/models/base_ur.pt out/ship/corpus/ur_train \\
        --validation 30 --fit-settings

Figures are evaluate's: per recording the median over its frames' joints (or bases), then the median over
recordings [95 % bootstrap interval] (``estimator/evaluate.pipeline_figures`` without the silhouette step, so
the numbers equal the card's ``joint_error_median_cm_network`` / ``_kinematic_fit`` rows for the same weights
and corpus). ``--validation N``: only the checkpoint's first N validation recordings of DATASET (the images
``tune-inference`` uses: choose settings there, not on a test corpus). ``--fit-settings``: the fit again with
other depth weights, robust-loss scales and evaluation limits (``lifting.fit_kinematics``), on the same
network outputs, as median over recordings of each recording's median joint error.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

FIT_SETTINGS = ({"depth_weight": 0.3, "loss_scale_px": 2.0, "max_evaluations": 50},     # pipeline.lift's
                {"depth_weight": 0.1, "loss_scale_px": 2.0, "max_evaluations": 50},
                {"depth_weight": 0.6, "loss_scale_px": 2.0, "max_evaluations": 50},
                {"depth_weight": 1.0, "loss_scale_px": 2.0, "max_evaluations": 50},
                {"depth_weight": 0.3, "loss_scale_px": 5.0, "max_evaluations": 50},
                {"depth_weight": 0.3, "loss_scale_px": 2.0, "max_evaluations": 200})


def _figure(block: dict | None, key: str) -> dict | None:
    entry = ((block or {}).get("across_recordings") or {}).get("model", {}).get(key)
    return None if entry is None else {"median": entry["median"], "ci95": entry["ci95"]}


def image_only_lift(run: str | Path, dataset: str | Path, validation: int | None = None,
                    fit_settings: bool = False) -> dict:
    from armsight.estimator.checkpoint import load_run
    from armsight.estimator.data import LoadedData, image_contexts, load_datasets
    from armsight.estimator.evaluate import pipeline_figures

    model, meta = load_run(run)
    if getattr(model, "arch", "m18") != "keypoint":
        raise SystemExit(f"{run}: the image-only lift is for keypoint-arch runs")
    data = load_datasets([str(dataset)])
    protocol = "every image of the dataset"
    if validation:
        from armsight.estimator.mask_threshold import validation_items

        keep, protocol = validation_items(meta, data, validation, Path(dataset))
        data = LoadedData([data.items[i] for i in keep], data.robots, data.paths, [data.recordings[i] for i in keep])
    contexts = image_contexts(data)
    t = time.perf_counter()
    figures = pipeline_figures(model, data, contexts, silhouette=False)
    out = {"run": str(run), "dataset": str(dataset), "protocol": protocol, "images": len(data.items),
           "recordings": len(set(data.recordings)), "seconds": time.perf_counter() - t,
           "test_time_flip": model.config.test_time_flip, "stage_mix": model.config.stage_mix}
    for variant in ("network", "kinematic_fit"):
        block = figures.get(variant)
        out[variant] = {"joint_error_median_cm": _figure(block, "joint_error_median_cm"),
                        "base_error_median_cm": _figure(block, "base_error_median_cm"),
                        "modes": (block or {}).get("modes"), "ms_per_image": (block or {}).get("ms_per_image_median")}
    if fit_settings:
        out["fit_settings"] = _fit_settings(model, data, contexts)
    return out


def _fit_settings(model, data, contexts) -> list[dict]:
    """The kinematic fit with each of FIT_SETTINGS on the same network outputs: joint and base medians (cm)."""
    from armsight.estimator.inference_choice import joints_to_score
    from armsight.estimator.lifting import fit_kinematics, points_from_depths
    from armsight.estimator.pipeline import MIN_CONFIDENCE, network_keypoints, robot_model

    nets = []
    for i, it in enumerate(data.items):
        net = network_keypoints(model, it.dataset.load_rgb(it.sample), contexts[i].camera)
        nets.append((net.robot, *net.keypoints()))
    rows = []
    for setting in FIT_SETTINGS:
        joints, bases = {}, {}
        for i, (robot, kp, depths, conf) in enumerate(nets):
            s, cam, rec = data.items[i].sample, contexts[i].camera, data.recordings[i]
            fit = fit_kinematics(robot_model(robot), kp, cam, depths_m=depths, confidence=conf,
                                 min_confidence=MIN_CONFIDENCE, restarts=0, **setting)
            if fit.ok:
                j, b = fit.joints_camera_m, fit.base_camera_m
            else:
                points = points_from_depths(cam, kp, depths)
                j, b = points[1:], points[0]
            j = joints_to_score(j, len(s.joints_camera_m))
            joints.setdefault(rec, []).extend(np.linalg.norm(j - np.asarray(s.joints_camera_m), axis=1))
            bases.setdefault(rec, []).append(float(np.linalg.norm(np.asarray(b) - np.asarray(s.base_camera_m))))

        def median(errors):
            return 100.0 * float(np.median([np.nanmedian(v) for v in errors.values()]))

        rows.append({**setting, "joint_median_cm": median(joints), "base_median_cm": median(bases)})
    return rows


def _cell(entry: dict | None) -> str:
    return "-" if entry is None else f"{entry['median']:.2f} [{entry['ci95'][0]:.2f}, {entry['ci95'][1]:.2f}]"


def main() -> None:
    import argparse

    import torch

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("dataset")
    parser.add_argument("--validation", type=int, default=None)
    parser.add_argument("--fit-settings", action="store_true")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(2)
    r = image_only_lift(args.run, args.dataset, args.validation, args.fit_settings)
    print(f"{r['run']} on {r['dataset']}: {r['images']} images, {r['recordings']} recordings ({r['protocol']}); "
          f"flip {'on' if r['test_time_flip'] else 'off'}, stage mix {r['stage_mix']:.2f}; {r['seconds']:.0f} s")
    print("| image-only answer | joint median (cm) | base median (cm) |\n|---|---|---|")
    for variant, name in (("network", "network keypoints (predict --no-fit)"),
                          ("kinematic_fit", "kinematic fit (predict's default)")):
        v = r[variant]
        print(f"| {name} | {_cell(v['joint_error_median_cm'])} | {_cell(v['base_error_median_cm'])} |")
    net, fit = r["network"]["joint_error_median_cm"], r["kinematic_fit"]["joint_error_median_cm"]
    if net and fit:
        print(f"kinematic fit / network keypoints, joints: {fit['median'] / net['median']:.3f}")
    for row in r.get("fit_settings", []):
        print(f"fit depth_weight {row['depth_weight']}, loss scale {row['loss_scale_px']} px, max evaluations "
              f"{row['max_evaluations']}: joints {row['joint_median_cm']:.2f} cm, base {row['base_median_cm']:.2f} cm")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=1) + "\n")


if __name__ == "__main__":
    main()
