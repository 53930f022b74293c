"""Where a keypoint model's 3D joint error comes from: the network's stage-1 outputs on a labelled dataset,
with one term at a time replaced by the truth.

    .venv/bin/python benchmarks/error_budget.py RUN_OR_CHECKPOINT DATASET [--json FILE]
    .venv/bin/python benchmarks/error_budget.py calibration_data/models/base_ur.pt out/ship/corpus/ur_test

The joint error is ``keypoints_3d``'s: each keypoint back-projected along its predicted pixel ray to the depth
z_base(log gamma, reach) + relative depth x reach. Rows: the network as it is (the predicted type's reach);
the true type's reach; the true root depth; the true 2D keypoints; the true relative depths. Each is the
median over images of the per-image median joint error (cm), so a row far below the first names the term
that costs the most. Also: 2D error (input px, in-frame keypoints), root depth error (ratio), relative depth
error (cm), the type confusion, and the network's joint median on the images whose type it gets right and
wrong. 2D errors are given in input px and in source-image px (scaled by the
source camera's focal length over the input's). Figures are per image, pooled over recordings (not evaluate's
across-recordings medians).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch


def error_budget(run: str | Path, dataset: str | Path, batch_size: int = 32) -> dict:
    from keypoint_batches import keypoint_batches

    from armsight.estimator.networks.keypoint_model import backproject, depths_from_output, log_gamma_from_depth

    model, loader = keypoint_batches(run, dataset, batch_size, "the error budget")
    cfg, ds = model.config, loader.dataset
    rows: dict[str, list[float]] = {k: [] for k in ("network", "true type", "true root depth", "true 2D",
                                                    "true relative depths")}
    px, px_native, depth_ratio, relative_cm, types, predicted = [], [], [], [], [], []
    first = 0
    with torch.no_grad():
        for b in loader:
            out = model.raw(b["image"])
            K, truth = b["K_input"], b["points_camera_m"]
            fx, fy = K[:, 0, 0], K[:, 1, 1]
            present = b["keypoint_present"].bool()
            pred_type = out.type_logits.argmax(1)
            reach_pred, reach = cfg.reach_of_types(pred_type), b["reach_m"]
            z_true = truth[..., 2]
            variants = {
                "network": backproject(out.keypoints_px, depths_from_output(out, fx, fy, reach_pred), K),
                "true type": backproject(out.keypoints_px, depths_from_output(out, fx, fy, reach), K),
                "true root depth": backproject(out.keypoints_px, z_true[:, :1] + out.relative_depth * reach[:, None],
                                               K),
                "true 2D": backproject(b["keypoints_px"], depths_from_output(out, fx, fy, reach), K),
                "true relative depths": backproject(
                    out.keypoints_px, depths_from_output(out, fx, fy, reach)[:, :1] + z_true - z_true[:, :1], K),
            }
            for name, points in variants.items():
                err = (points - truth).norm(dim=-1)
                for e, p in zip(err, present):
                    rows[name].append(float(e[1:][p[1:]].median()))       # the joints (the base is row 0)
            valid = present & (b["keypoint_valid"] > 0)
            err_px = (out.keypoints_px - b["keypoints_px"]).norm(dim=-1)
            px += err_px[valid].tolist()
            # source-image px: the input-px error times the source camera's focal length over the input's
            cams = [ds.items[i].camera() for i in range(first, first + len(err_px))]
            first += len(err_px)
            scale = torch.tensor([np.sqrt(c["fx"] * c["fy"]) for c in cams], dtype=err_px.dtype) / torch.sqrt(fx * fy)
            px_native += (err_px * scale[:, None])[valid].tolist()
            depth_ratio += torch.exp((out.log_gamma - log_gamma_from_depth(z_true[:, 0], fx, fy, reach)).abs()).tolist()
            rel_true = (z_true - z_true[:, :1]) / reach[:, None]
            rel_err = ((out.relative_depth - rel_true) * reach[:, None]).abs()
            relative_cm += (100 * rel_err[:, 1:][present[:, 1:]]).tolist()
            types += b["type"].tolist()
            predicted += pred_type.tolist()
    n = len(cfg.robots)
    right = np.array(types) == np.array(predicted)
    network, ratio = np.array(rows["network"]), np.array(depth_ratio)
    by_type = {"images_right": int(right.sum()), "images_wrong": int((~right).sum())}
    for name, sel in (("right", right), ("wrong", ~right)):
        by_type[f"joint_median_cm_type_{name}"] = 100 * float(np.median(network[sel])) if sel.any() else None
        by_type[f"root_depth_error_ratio_median_type_{name}"] = float(np.median(ratio[sel])) if sel.any() else None
    confusion = np.zeros((n, n), int)
    np.add.at(confusion, (np.array(types), np.array(predicted)), 1)
    return {"run": str(run), "dataset": str(dataset), "images": len(ds),
            "joint_median_cm": {k: 100 * float(np.median(v)) for k, v in rows.items()},
            "keypoint_2d_median_px": float(np.median(px)), "keypoint_2d_p90_px": float(np.percentile(px, 90)),
            "keypoint_2d_median_px_native": float(np.median(px_native)),
            "keypoint_2d_p90_px_native": float(np.percentile(px_native, 90)),
            "root_depth_error_ratio_median": float(np.median(depth_ratio)),
            "relative_depth_error_median_cm": float(np.median(relative_cm)),
            "type_accuracy": float(np.mean(right)), "by_type": by_type,
            "type_confusion": {"robots": cfg.robots, "rows_true_cols_predicted": confusion.tolist()}}


def main() -> None:
    from keypoint_batches import run_dataset_args

    args = run_dataset_args(__doc__)
    result = error_budget(args.run, args.dataset)
    print(f"{result['images']} images of {result['dataset']}, model {result['run']}")
    base = result["joint_median_cm"]["network"]
    for name, value in result["joint_median_cm"].items():
        print(f"  joint median, {name:<22} {value:6.2f} cm  ({value / base:.2f}x the network's)")
    print(f"  2D keypoints: median {result['keypoint_2d_median_px']:.2f} px, p90 {result['keypoint_2d_p90_px']:.1f} px "
          f"(input image); median {result['keypoint_2d_median_px_native']:.2f} px, p90 "
          f"{result['keypoint_2d_p90_px_native']:.1f} px (source image)")
    print(f"  root depth: median error ratio {result['root_depth_error_ratio_median']:.3f}")
    print(f"  relative depths: median error {result['relative_depth_error_median_cm']:.2f} cm")
    bt = result["by_type"]
    for name in ("right", "wrong"):
        joints, ratio = bt[f"joint_median_cm_type_{name}"], bt[f"root_depth_error_ratio_median_type_{name}"]
        if joints is not None:
            print(f"  type {name} ({bt[f'images_{name}']} images): joint median {joints:.2f} cm, root depth error "
                  f"ratio {ratio:.3f}")
    print(f"  type accuracy {100 * result['type_accuracy']:.1f} %; confusion (rows true, cols predicted, "
          f"{result['type_confusion']['robots']}): {result['type_confusion']['rows_true_cols_predicted']}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
