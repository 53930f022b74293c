"""The silhouette step's IoU gate, chosen on a model's validation recordings (estimator/silhouette_gate.py).

``python benchmarks/silhouette_gate.py RUN_OR_CHECKPOINT TRAIN_DATASET [--recordings N] [--gates ...]
[--json FILE]``: prints, per gate, the refinements kept and the median / 75th percentile / worst
translation error of the recording poses over the first N validation recordings, and the gate chosen
(lowest median, then lowest p75, then lowest worst, then the strictest); writes nothing into the checkpoint (``armsight
silhouette-gate`` does).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    from armsight.estimator.silhouette_gate import GATES, choose_silhouette_gate

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("dataset", help="the dataset the run trained on (its validation recordings are used)")
    parser.add_argument("--recordings", type=int, default=30)
    parser.add_argument("--gates", type=float, nargs="+", default=list(GATES))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    choice = choose_silhouette_gate(Path(args.run), Path(args.dataset), args.recordings, args.gates)
    for r in choice.recordings:
        print(f"{r['recording']}: keypoints {r['start_cm']:.1f} cm, silhouette {r['found_cm']:.1f} cm "
              f"(IoU {r['iou_before']:.3f} -> {r['iou_found']:.3f})")
    print(f"{args.run}: {len(choice.recordings)} validation recordings of {args.dataset}")
    print("gate | kept | median (cm) | p75 (cm) | worst (cm)")
    for t in choice.table:
        print(f"{t['gate']:.2f} | {t['kept']:4d} | {t['median_cm']:11.2f} | {t['p75_cm']:8.2f} | {t['max_cm']:.1f}")
    print(f"chosen gate: {choice.chosen:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"run": args.run, **choice.to_json()}, indent=1) + "\n")


if __name__ == "__main__":
    main()
