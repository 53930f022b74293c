"""The pipeline's mask and robot type, stage 1 alone against both stages, on a dataset.

``python benchmarks/crop_mask.py RUN_OR_CHECKPOINT DATASET [--validation] [--images N] [--json FILE]``:
N images spread over DATASET (``--validation``: over the recordings the checkpoint held out for validation,
its ``val_sessions``, so a choice made here is not made on a test set), each through the pipeline
(``pipeline.network_keypoints``, both stages); per image the IoU with the label at full resolution of stage 1's
mask and of the pipeline's (the crop stage's inside its box), and whether stage 1's type, the crop stage's
and their mean (the pipeline's) are right. Prints medians and means over images.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def crop_mask_figures(model, data, contexts, indices: list[int]) -> dict:
    from armsight.estimator.pipeline import network_keypoints
    from armsight.estimator.silhouette import mask_iou

    robots = list(model.config.robots)
    rows = []
    for i in indices:
        it = data.items[i]
        s = it.sample
        truth = it.dataset.load_mask(s)
        net = network_keypoints(model, it.dataset.load_rgb(s), contexts[i].camera, refine=True)
        crop_type = robots[int(net.used.type_probabilities.argmax())]
        rows.append({"stage1_iou": mask_iou(net.first.mask_prob >= 0.5, truth),
                     "pipeline_iou": mask_iou(net.mask_prob >= 0.5, truth),
                     "stage1_type": robots[int(net.first.type_probabilities.argmax())] == s.robot,
                     "crop_type": crop_type == s.robot, "pipeline_type": net.robot == s.robot,
                     "stages": net.stages})
    out = {"images": len(rows), "two_stages": sum(r["stages"] == 2 for r in rows)}
    for key in ("stage1_iou", "pipeline_iou"):
        v = np.array([r[key] for r in rows])
        out[key] = {"median": float(np.median(v)), "mean": float(np.mean(v))}
    for key in ("stage1_type", "crop_type", "pipeline_type"):
        out[key] = float(np.mean([r[key] for r in rows]))
    return out


def main() -> None:
    from armsight.estimator.checkpoint import load_run
    from armsight.estimator.data import image_contexts, load_datasets

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("dataset")
    parser.add_argument("--validation", action="store_true", help="the checkpoint's validation recordings only")
    parser.add_argument("--images", type=int, default=120)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(2)
    model, meta = load_run(args.run)
    data = load_datasets([args.dataset])
    indices = list(range(len(data.items)))
    if args.validation:
        val = set(meta.get("val_sessions") or [])
        indices = [i for i in indices if data.items[i].session in val]
        if not indices:
            raise SystemExit(f"{args.dataset}: none of the run's validation recordings are in it")
    indices = indices[::max(1, len(indices) // args.images)][:args.images]
    r = crop_mask_figures(model, data, image_contexts(data), indices)
    where = "validation recordings of " if args.validation else ""
    print(f"{args.run} on {r['images']} images of {where}{args.dataset} ({r['two_stages']} with a crop stage)")
    print(f"mask IoU, median (mean): stage 1 {r['stage1_iou']['median']:.3f} ({r['stage1_iou']['mean']:.3f}), "
          f"pipeline {r['pipeline_iou']['median']:.3f} ({r['pipeline_iou']['mean']:.3f}); ratio "
          f"{r['pipeline_iou']['median'] / max(r['stage1_iou']['median'], 1e-9):.3f}")
    print(f"robot type: stage 1 {100 * r['stage1_type']:.1f} %, crop stage {100 * r['crop_type']:.1f} %, "
          f"mean of both (the pipeline) {100 * r['pipeline_type']:.1f} %")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"run": args.run, "dataset": args.dataset, "validation": args.validation,
                                         **r}, indent=1) + "\n")


if __name__ == "__main__":
    main()
