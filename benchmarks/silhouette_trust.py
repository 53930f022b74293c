"""How well a model's validation recordings bound the error of a recording pose at a given mask IoU
(``silhouette_gate.validation_error_at``, what ``locate-camera`` prints), checked on held-out evaluations.

``python benchmarks/silhouette_trust.py GATE_JSON METRICS_JSON...``: GATE_JSON is the model's gate choice
(``benchmarks/results/silhouette_gate/*.json``, or a checkpoint's ``meta["silhouette_gate"]``), each
METRICS_JSON an ``armsight evaluate`` report of the same model on held-out recordings (its pipeline's
``with_joint_readings_silhouette`` recording poses). Per report: recordings whose error is within the worst of
the validation recordings that overlapped no better, those over it, and those below every validation
recording (no bound: the tool says not to trust them), with their errors.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    from armsight.estimator.silhouette_gate import validation_error_at

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("gate", type=Path)
    parser.add_argument("metrics", type=Path, nargs="+")
    args = parser.parse_args()
    record = json.loads(args.gate.read_text())
    totals = {"within": 0, "over": 0, "unbounded": 0}
    for path in args.metrics:
        poses = json.loads(path.read_text())["pipeline"]["with_joint_readings_silhouette"]["recording_poses"]
        within, over, unbounded = [], [], []
        for p in poses:
            if not p["ok"]:
                continue
            v = validation_error_at(record, p["iou_after"])
            err = p["translation_error_cm"]
            if not v["recordings"]:
                unbounded.append(err)
            elif err <= v["max_cm"]:
                within.append(err)
            else:
                over.append((round(p["iou_after"], 2), round(err, 1), round(v["max_cm"], 1)))
        totals["within"] += len(within)
        totals["over"] += len(over)
        totals["unbounded"] += len(unbounded)
        print(f"{path}: {len(within)} within the bound, {len(over)} over it (IoU, cm, bound cm: {over}), "
              f"{len(unbounded)} below every validation recording ({sorted(round(e, 1) for e in unbounded)} cm)")
    bounded = totals["within"] + totals["over"]
    print(f"all: {totals['within']} of {bounded} with a bound within it; {totals['unbounded']} without one")


if __name__ == "__main__":
    main()
