"""A fixed camera without joint readings against each image alone, on held-out simulated recordings.

``python benchmarks/fixed_camera.py [--model calibration_data/models/base_ur.pt] [--root out/fixed_camera] [--reuse]``

Makes (once) the shipped UR model's held-out corpora (workflows/shipped_model.py: 30 placements and rooms of the
training camera models, seed 1; 15 of the RealSense D455, seed 2), runs ``armsight evaluate`` on each without
the silhouette step, and prints per held-out set, median over recordings: the image-only kinematic fit per
image and the fixed-camera fit (one type and one ``T_camera_base`` per recording, estimator/inference/fixed_camera.py)
for joints and base, the type right per image and per recording, and each ratio to the issue's goals
(base <= 2.0 cm, joints <= 2.0 cm, type right on >= 99 % of recordings, >= 3x better than per image).
Writes ``benchmarks/results/fixed_camera/<model>.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run
from armsight.estimator.workflows.shipped_model import BASE_MODEL, SCALES, make_corpus_stage
from armsight.labeler.dataset import atomic_file

RESULTS = Path(__file__).parent / "results" / "fixed_camera"
GOALS = {"base_cm": 2.0, "joint_cm": 2.0, "type_recordings": 0.99, "better_than_per_image": 3.0}


def _median(block: dict | None, key: str) -> dict | None:
    fig = ((block or {}).get("across_recordings") or {}).get("model", {}).get(key)
    return None if fig is None else {"median": fig["median"], "ci95": fig["ci95"]}


def _paired(a: list[float], b: list[float]) -> dict:
    """Median of b - a over recordings with a 95 % bootstrap interval, and how many recordings b is lower on."""
    d = np.asarray([np.nan if v is None else v for v in b], float) - \
        np.asarray([np.nan if v is None else v for v in a], float)
    missing = int(np.sum(~np.isfinite(d)))      # a recording whose per-image figure is undefined (NaN joints)
    d = d[np.isfinite(d)]
    rng = np.random.default_rng(0)
    meds = [np.median(rng.choice(d, len(d))) for _ in range(2000)]
    return {"median_diff_cm": float(np.median(d)), "ci95": [float(np.percentile(meds, 2.5)),
                                                           float(np.percentile(meds, 97.5))],
            "lower_on": int(np.sum(d < 0)), "recordings": len(d), "recordings_undefined": missing}


def paired(metrics: dict) -> dict:
    """Fixed camera minus per image, paired by recording: the joint median and the base."""
    pipe = metrics["pipeline"]
    per = {r["recording"]: r["model"] for r in pipe["kinematic_fit"]["per_recording"]}
    fixed = {r["recording"]: r["model"] for r in pipe["fixed_camera"]["per_recording"]}
    poses = {p["recording"]: p for p in pipe["fixed_camera"]["recording_poses"] if p["ok"]}
    names = sorted(set(per) & set(poses))
    return {"joint_error_median_cm": _paired([per[n]["joint_error_median_cm"] for n in names],
                                             [fixed[n]["joint_error_median_cm"] for n in names]),
            "base_error_cm": _paired([per[n]["base_error_median_cm"] for n in names],
                                     [poses[n]["base_error_cm"] for n in names])}


def summary(metrics: dict) -> dict:
    """The per-image and fixed-camera figures of one evaluation (median over recordings)."""
    pipe = metrics["pipeline"]
    per, fixed = pipe["kinematic_fit"], pipe["fixed_camera"]
    poses = fixed["recording_poses"]
    shared_base = [p["base_error_cm"] for p in poses if p["ok"]]
    return {"recordings": len(poses), "images": sum(p["frames"] for p in poses),
            "per_image": {"joint_error_median_cm": _median(per, "joint_error_median_cm"),
                          "base_error_median_cm": _median(per, "base_error_median_cm"),
                          "type_accuracy": _median(per, "type_accuracy"),
                          "ms_per_image_median": per["ms_per_image_median"]},
            "fixed_camera": {"joint_error_median_cm": _median(fixed, "joint_error_median_cm"),
                             "base_error_median_cm": float(np.median(shared_base)) if shared_base else None,
                             "recordings_type_right": fixed["recording_pose_errors"]["type_correct"],
                             "failed": fixed["recording_pose_errors"]["failed"],
                             "ms_per_image_median": fixed["ms_per_image_median"]},
            "baseline": {k: (metrics["across_recordings"]["baseline"].get(k) or {}).get("median")
                         for k in ("joint_error_median_cm", "base_error_median_cm")},
            "paired_fixed_minus_per_image": paired(metrics)}


def table(name: str, s: dict) -> list[str]:
    per, fixed = s["per_image"], s["fixed_camera"]
    pj, pb = per["joint_error_median_cm"]["median"], per["base_error_median_cm"]["median"]
    fj, fb = fixed["joint_error_median_cm"]["median"], fixed["base_error_median_cm"]
    right = fixed["recordings_type_right"] / max(s["recordings"], 1)
    return [f"{name} ({s['recordings']} recordings, {s['images']} images)",
            "| figure | per image | fixed camera | per image / fixed | goal | fixed / goal | mean pose |",
            "|---|---|---|---|---|---|---|",
            f"| joint median (cm) | {pj:.2f} | {fj:.2f} | {pj / fj:.2f} | {GOALS['joint_cm']} | "
            f"{fj / GOALS['joint_cm']:.2f} | {s['baseline']['joint_error_median_cm']:.2f} |",
            f"| base median (cm) | {pb:.2f} | {fb:.2f} | {pb / fb:.2f} | {GOALS['base_cm']} | "
            f"{fb / GOALS['base_cm']:.2f} | {s['baseline']['base_error_median_cm']:.2f} |",
            f"| type right | {100 * per['type_accuracy']['median']:.0f} % of images (median over recordings) | "
            f"{100 * right:.0f} % of recordings | - | 99 % of recordings | "
            f"{right / GOALS['type_recordings']:.2f} | - |",
            f"| time per image (ms, median) | {per['ms_per_image_median']:.1f} | {fixed['ms_per_image_median']:.1f} "
            f"| - | - | - | - |", ""] + [
            f"paired by recording, fixed camera - per image, {k}: {v['median_diff_cm']:+.2f} cm "
            f"[{v['ci95'][0]:+.2f}, {v['ci95'][1]:+.2f}], lower on {v['lower_on']} of {v['recordings']}"
            for k, v in s["paired_fixed_minus_per_image"].items()] + [""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=BASE_MODEL)
    ap.add_argument("--root", type=Path, default=Path("out/fixed_camera"))
    ap.add_argument("--reuse", action="store_true", help="summarise the reports already in ROOT/reports")
    args = ap.parse_args()
    ship = SCALES["paper"]
    sets = {"seen": ("ur_test", ship.test_seen), "unseen": ("ur_test_d455", ship.test_unseen)}
    result = {"model": str(args.model), "protocol": "held-out recordings, image only; unseen: camera model "
                                                    "realsense_d455 too", "goals": GOALS, "sets": {}}
    lines = []
    for label, (name, spec) in sets.items():
        corpus = args.root / "corpus" / name
        report = args.root / "reports" / f"{args.model.stem}_{label}"
        if args.reuse and (report / "metrics.json").is_file():
            metrics = json.loads((report / "metrics.json").read_text())
        else:
            make_corpus_stage(spec, corpus)
            metrics = evaluate_run(EvaluateConfig(str(args.model), [str(corpus)], str(report), overlays=0,
                                                  timing_repeats=1, silhouette=False), overwrite=True)
        result["sets"][label] = summary(metrics)
        lines += table(label, result["sets"][label])
    print("\n".join(lines))
    RESULTS.mkdir(parents=True, exist_ok=True)
    with atomic_file(RESULTS / f"{args.model.stem}.json") as tmp:
        tmp.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {RESULTS / (args.model.stem + '.json')}")


if __name__ == "__main__":
    main()
