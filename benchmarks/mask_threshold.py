"""Does a model's mask threshold, chosen on its validation images, hold on held-out recordings?
(estimator/mask_threshold.py)

``python benchmarks/mask_threshold.py CHECKPOINT DATASET... [--json FILE]``: every image of each DATASET (held-out
corpora with labels) through the pipeline (both stages, the robot known); per threshold the mean / median IoU
of the masks against the labels and the median of the mask's area over the label's. Prints the table, the
model's threshold (chosen on its validation images, never on these) beside 0.5 and beside the best one on
these images (which a user would not know), and the IoU ratios. Measuring, not choosing: the threshold in
the checkpoint is left as it is.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from armsight.labeler.dataset import atomic_file


def measure(checkpoint: Path, dataset: Path) -> dict:
    """The threshold table of the model's pipeline masks on every image of ``dataset``."""
    import torch

    from armsight.estimator.checkpoint import load_run
    from armsight.estimator.data import image_contexts, load_datasets
    from armsight.estimator.mask_threshold import model_mask_threshold, threshold_table
    from armsight.estimator.pipeline import network_keypoints

    torch.set_num_threads(2)
    model, _ = load_run(checkpoint)
    data = load_datasets([str(dataset)])
    contexts = image_contexts(data)
    probs, truths = [], []
    for i, it in enumerate(data.items):
        net = network_keypoints(model, it.dataset.load_rgb(it.sample), contexts[i].camera, robot=it.sample.robot)
        probs.append(net.mask_prob.astype(np.float32))
        truths.append(it.dataset.load_mask(it.sample) > 0)
    table = threshold_table(probs, truths)
    model_th = model_mask_threshold(model)
    rows = {t["threshold"]: t for t in table}
    best = max(table, key=lambda t: t["mean_iou"])
    return {"checkpoint": str(checkpoint), "dataset": str(dataset), "images": len(probs),
            "recordings": len(set(data.recordings)), "model_threshold": model_th, "table": table,
            "at_0.5": rows.get(0.5), "at_model": rows.get(model_th), "best_here": best}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("datasets", nargs="+", help="held-out corpora with mask labels")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    out = []
    for dataset in args.datasets:
        r = measure(Path(args.checkpoint), Path(dataset))
        out.append(r)
        print(f"{dataset}: {r['images']} images of {r['recordings']} recordings")
        print("threshold | mean IoU | median IoU | mask area / label area (median)")
        for t in r["table"]:
            ratio = "-" if t["median_area_ratio"] is None else f"{t['median_area_ratio']:.3f}"
            print(f"{t['threshold']:.2f} | {t['mean_iou']:.3f} | {t['median_iou']:.3f} | {ratio}")
        a, m, b = r["at_0.5"], r["at_model"], r["best_here"]
        print(f"the model's threshold {r['model_threshold']:.2f}: mean IoU {m['mean_iou']:.3f} against "
              f"{a['mean_iou']:.3f} at 0.50 (ratio {m['mean_iou'] / a['mean_iou']:.3f}); the best on these images, "
              f"{b['threshold']:.2f}, {b['mean_iou']:.3f} "
              f"(the model's / the best: {m['mean_iou'] / b['mean_iou']:.3f})")
    if args.json:
        with atomic_file(args.json) as tmp:
            tmp.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
