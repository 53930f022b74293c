"""What keeping the mask components the skeleton runs through (estimator/robot_mask.py) does to mask IoU.

    .venv/bin/python benchmarks/mask_components.py RUN_OR_CHECKPOINT DATASET [--json FILE]
    .venv/bin/python benchmarks/mask_components.py calibration_data/models/base_ur.pt out/ship/corpus/ur_test

Per image, at the network's input size: IoU and pixel accuracy of the network's mask as it is (``raw``: logit
>= 0) and after ``robot_components`` with the predicted type's keypoints (``kept``, what evaluate and predict
report), against the labelled mask; median and mean over images (pooled over recordings), the share of images
where the step removed pixels, and how often it made IoU worse.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch


def mask_components(run: str | Path, dataset: str | Path, batch_size: int = 16) -> dict:
    from keypoint_batches import keypoint_batches

    from armsight.estimator.metrics import mask_iou_accuracy

    model, loader = keypoint_batches(run, dataset, batch_size, "the skeleton mask step")
    iou = {"raw": [], "kept": []}
    accuracy = {"raw": [], "kept": []}
    changed = []
    with torch.no_grad():
        for b in loader:
            out = model.raw(b["image"])
            masks = {"raw": (out.mask_logits >= 0).numpy(), "kept": (model.robot_mask_logits(out) >= 0).numpy()}
            truth = b["mask"].numpy() >= 0.5
            for name, pred in masks.items():
                for p, t in zip(pred, truth):
                    i, a = mask_iou_accuracy(p, t)
                    iou[name].append(i)
                    accuracy[name].append(a)
            changed += [bool(np.any(r != k)) for r, k in zip(masks["raw"], masks["kept"])]
    raw, kept = np.array(iou["raw"]), np.array(iou["kept"])
    return {"run": str(run), "dataset": str(dataset), "images": len(loader.dataset),
            **{f"mask_iou_{k}": {"median": float(np.median(v)), "mean": float(np.mean(v))} for k, v in iou.items()},
            **{f"mask_accuracy_{k}": {"median": float(np.median(v)), "mean": float(np.mean(v))}
               for k, v in accuracy.items()},
            "images_changed_share": float(np.mean(changed)),
            "images_worse_share": float(np.mean(kept < raw - 1e-9))}


def main() -> None:
    from keypoint_batches import run_dataset_args

    args = run_dataset_args(__doc__)
    r = mask_components(args.run, args.dataset)
    print(f"{r['images']} images of {r['dataset']}, model {r['run']}")
    for name in ("raw", "kept"):
        print(f"  {name:<5} mask IoU median {100 * r[f'mask_iou_{name}']['median']:5.1f} % "
              f"(mean {100 * r[f'mask_iou_{name}']['mean']:5.1f} %), pixel accuracy median "
              f"{100 * r[f'mask_accuracy_{name}']['median']:5.1f} %")
    gain = r["mask_iou_kept"]["median"] - r["mask_iou_raw"]["median"]
    print(f"  kept - raw: {100 * gain:+.1f} IoU points (median); pixels removed in "
          f"{100 * r['images_changed_share']:.0f} % of images, IoU worse in {100 * r['images_worse_share']:.0f} %")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=1) + "\n")


if __name__ == "__main__":
    main()
