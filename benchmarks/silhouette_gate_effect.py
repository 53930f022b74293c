"""What a stricter silhouette gate would have given on the same evaluations: each recording whose alignment to
the masks ended under ``--gate`` (and above where it started) gets back its un-aligned recording pose's joint
error, as that gate would have turned the refinement away; everything else is the same.

``python benchmarks/silhouette_gate_effect.py --gate 0.70 METRICS_JSON...``: each METRICS_JSON an ``armsight
evaluate`` report made with a lower gate (its pipeline's ``with_joint_readings_silhouette`` and
``with_joint_readings_recording`` modes). Per report: the joint median over recordings (cm) as evaluated and
under ``--gate``, and the recordings that differ (un-aligned -> aligned joint median, cm). The comparison needs
no re-evaluation and no re-training, so it separates the gate's effect from run-to-run noise.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def gate_effect(metrics: dict, gate: float) -> dict:
    """The joint median over recordings (cm) of ``metrics`` as evaluated and with the stricter ``gate``, and
    {recording: (un-aligned cm, aligned cm)} for the refinements only the evaluated gate kept."""
    sil = metrics["pipeline"]["with_joint_readings_silhouette"]
    rec = metrics["pipeline"]["with_joint_readings_recording"]
    aligned = {r["recording"]: r["model"]["joint_error_median_cm"] for r in sil["per_recording"]}
    unaligned = {r["recording"]: r["model"]["joint_error_median_cm"] for r in rec["per_recording"]}
    only = {p["recording"] for p in sil["recording_poses"]
            if p["ok"] and p.get("silhouette_kept") and p["iou_found"] < gate}
    stricter = {k: unaligned[k] if k in only else v for k, v in aligned.items()}
    return {"evaluated_cm": float(np.median(list(aligned.values()))),
            "stricter_cm": float(np.median(list(stricter.values()))),
            "differ": {k: (unaligned[k], aligned[k]) for k in sorted(only)}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gate", type=float, required=True)
    parser.add_argument("metrics", type=Path, nargs="+")
    args = parser.parse_args()
    lowered = raised = 0
    for path in args.metrics:
        e = gate_effect(json.loads(path.read_text()), args.gate)
        lowered += sum(a < u for u, a in e["differ"].values())
        raised += sum(a > u for u, a in e["differ"].values())
        pairs = ", ".join(f"{k} {u:.1f} -> {a:.1f}" for k, (u, a) in e["differ"].items())
        print(f"{path}: joint median {e['stricter_cm']:.2f} cm at gate {args.gate:.2f} -> {e['evaluated_cm']:.2f} "
              f"cm as evaluated; {len(e['differ'])} refinements kept only below {args.gate:.2f} ({pairs or 'none'})")
    print(f"all: {lowered} of {lowered + raised} such refinements lowered their recording's joint median, "
          f"{raised} raised it")


if __name__ == "__main__":
    main()
