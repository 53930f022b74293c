"""How much do the demo's figures depend on its draw? ``armsight demo`` with several seeds (each seed its own
simulated setups: the training recording, the held-out recordings, their cameras and rooms), side by side.

``python benchmarks/demo_seeds.py --out out/demo_seeds [--seeds 0 1 2] [--json FILE]``

Each seed's demo goes to OUT/seed_N (reused when its report.json is there, e.g. ``make demo``'s out/demo can be
linked as seed_0). Prints per seed the held-out medians over its three recordings: the kinematic fit's joints
(what ``predict`` writes), the network keypoints', stage 1's, the fit's base, the pipeline's mask IoU, the joints
with readings aligned to the masks (and per recording), and the mean-pose baseline; then the range over seeds.
About 5-10 min a seed on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from armsight.estimator.workflows.demo import across, run_demo
from armsight.labeler.dataset import atomic_file

GOAL_IMAGE_CM, GOAL_READINGS_CM = 2.87, 1.0


def figures(folder: Path) -> dict:
    """The held-out medians of one demo folder (its reports/held_out/metrics.json)."""
    m = json.loads((folder / "reports" / "held_out" / "metrics.json").read_text())
    p, joints = m["pipeline"], "joint_error_median_cm"
    aligned = p["with_joint_readings_silhouette"]
    return {"kinematic_fit_cm": across(p["kinematic_fit"], joints), "network_cm": across(p["network"], joints),
            "stage1_cm": across(m, joints), "base_kinematic_fit_cm": across(p["kinematic_fit"], "base_error_median_cm"),
            "mask_iou": across(p["network"], "mask_iou"), "aligned_cm": across(aligned, joints),
            "aligned_per_recording_cm": [float(r["model"]["joint_error_median_cm"]) for r in aligned["per_recording"]],
            "baseline_cm": across(m, joints, "baseline")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--json", type=Path, default=Path("benchmarks/results/demo_seeds/summary.json"))
    args = parser.parse_args()
    rows = {}
    for seed in args.seeds:
        folder = args.out / f"seed_{seed}"
        if not (folder / "report.json").is_file():
            run_demo(folder, seed=seed)
        rows[seed] = figures(folder)
    print("| seed | kinematic fit (cm) | network keypoints | stage 1 | base, fit | mask IoU | with readings aligned "
          "(per recording) | mean pose | x image goal | readings goal |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for seed, f in rows.items():
        per = " / ".join(f"{v:.2f}" for v in f["aligned_per_recording_cm"])
        print(f"| {seed} | {f['kinematic_fit_cm']:.2f} | {f['network_cm']:.2f} | {f['stage1_cm']:.2f} | "
              f"{f['base_kinematic_fit_cm']:.2f} | {100 * f['mask_iou']:.1f} % | {f['aligned_cm']:.2f} ({per}) | "
              f"{f['baseline_cm']:.2f} | {f['kinematic_fit_cm'] / GOAL_IMAGE_CM:.1f}x | "
              f"{'met' if f['aligned_cm'] <= GOAL_READINGS_CM else 'missed'} |")
    for key in ("kinematic_fit_cm", "aligned_cm"):
        values = [f[key] for f in rows.values()]
        print(f"{key}: {min(values):.2f} - {max(values):.2f} over {len(values)} seeds")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(args.json) as tmp:
        tmp.write_text(json.dumps({"command": f"python benchmarks/demo_seeds.py --out {args.out} --seeds "
                                   + " ".join(map(str, args.seeds)), "seeds": rows}, indent=1) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
