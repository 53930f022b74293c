"""Two models on the same held-out recordings, paired by recording: keep a change only if this shows it.

``python benchmarks/paired_models.py REPORT_A REPORT_B [REPORT_A2 REPORT_B2 ...] [--out FILE.json]``

Each REPORT is an ``armsight evaluate`` folder (its ``metrics.json``); the reports come in pairs (candidate,
reference) evaluated on the same dataset, e.g. the held-out set of seen camera models and the D455 set. Per
figure (the 2D keypoints of the network's first stage and of the pipeline; image only: the kinematic fit's
joints and base; the fixed camera's joints; with readings aligned to the masks where both have it; the
pipeline's mask IoU and type) prints the median over recordings
of candidate minus reference with a 95 % bootstrap interval (recordings resampled), on how many recordings
the candidate is better, and whether the interval excludes 0 (the rule for adopting a change).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from armsight.estimator.evaluation.metrics import bootstrap_median_ci

# (pipeline mode, per-recording figure, label, lower is better)
FIGURES = (("kinematic_fit", "mask_iou", "mask IoU, the pipeline's", False),
           ("kinematic_fit", "type_accuracy", "robot type, the pipeline's", False),
           ("kinematic_fit", "joint_error_median_cm", "joint median, image only (cm)", True),
           ("kinematic_fit", "base_error_median_cm", "base median, image only (cm)", True),
           ("fixed_camera", "joint_error_median_cm", "joint median, image only, fixed camera (cm)", True),
           ("with_joint_readings_silhouette", "joint_error_median_cm", "joint median, readings aligned (cm)", True),
           ("kinematic_fit", "keypoint_error_median_px", "2D keypoint median, the pipeline's (px)", True),
           (None, "keypoint_error_median_px", "2D keypoint median, the network's stage 1 (px)", True))


def per_recording(metrics: dict, mode: str | None, key: str) -> dict[str, float]:
    """``recording -> figure`` of one pipeline mode, or (``mode`` None) of the network's stage-1 outputs (an
    undefined figure, a miss in every image, as inf)."""
    block = metrics if mode is None else (metrics.get("pipeline") or {}).get(mode) or {}
    return {r["recording"]: (np.inf if r["model"].get(key) is None else float(r["model"][key]))
            for r in block.get("per_recording", [])}


def baseline_per_recording(metrics: dict, key: str) -> dict[str, float]:
    """``recording -> figure`` of the predict-the-training-mean baseline (one for every mode: it ignores the image)."""
    return {r["recording"]: float(r["baseline"][key]) for r in metrics.get("per_recording", [])
            if (r.get("baseline") or {}).get(key) is not None}


def compare(pairs: list[tuple[dict, dict]]) -> list[dict]:
    """One row per figure: candidate minus reference paired by recording over all pairs, with both models' and
    the reference's training-mean baseline's medians over the same recordings."""
    rows = []
    for mode, key, label, lower in FIGURES:
        diffs, cands, refs, bases = [], [], [], []
        for cand, ref in pairs:
            a, b = per_recording(cand, mode, key), per_recording(ref, mode, key)
            base = baseline_per_recording(ref, key)
            for n in sorted(set(a) & set(b)):
                if np.isfinite(a[n]) and np.isfinite(b[n]):
                    diffs.append(a[n] - b[n])
                    cands.append(a[n])
                    refs.append(b[n])
                    if n in base:
                        bases.append(base[n])
        if not diffs:
            continue
        med, lo, hi = bootstrap_median_ci(diffs)
        better = int(sum((d < 0) if lower else (d > 0) for d in diffs))
        beyond = (hi < 0) if lower else (lo > 0)
        worse = (lo > 0) if lower else (hi < 0)
        rows.append({"figure": label, "recordings": len(diffs), "candidate_median": float(np.median(cands)),
                     "reference_median": float(np.median(refs)),
                     # the type's baseline is one class a recording (0 or 1): its mean, as the cards give it
                     "baseline_median": (float(np.mean(bases)) if key == "type_accuracy" else float(np.median(bases)))
                     if bases else None,
                     "median_diff": med, "ci95": [lo, hi],
                     "candidate_better_on": better,
                     "verdict": "better beyond the interval" if beyond else
                     ("worse beyond the interval" if worse else "inside the interval")})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("reports", type=Path, nargs="+", help="candidate and reference report folders, in pairs")
    ap.add_argument("--out", type=Path, help="also write the rows as JSON here")
    args = ap.parse_args()
    if len(args.reports) % 2:
        ap.error("give the reports in pairs: candidate, reference")
    load = lambda p: json.loads((p / "metrics.json").read_text())   # noqa: E731
    pairs = [(load(a), load(b)) for a, b in zip(args.reports[::2], args.reports[1::2])]
    rows = compare(pairs)
    print("| figure | recordings | candidate | reference | training mean | candidate - reference (median) | "
          "95 % interval | candidate better on | verdict |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        base = "-" if r["baseline_median"] is None else f"{r['baseline_median']:.3f}"
        print(f"| {r['figure']} | {r['recordings']} | {r['candidate_median']:.3f} | {r['reference_median']:.3f} | "
              f"{base} | {r['median_diff']:+.3f} | [{r['ci95'][0]:+.3f}, {r['ci95'][1]:+.3f}] | "
              f"{r['candidate_better_on']} | {r['verdict']} |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"reports": [str(p) for p in args.reports], "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
