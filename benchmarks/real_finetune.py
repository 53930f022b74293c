"""What a few real labelled frames buy: a model evaluated on the real protocol's photos, then fine-tuned (every
layer) on the first frames of the real recording and evaluated again on the last ones.

    .venv/bin/python benchmarks/real_finetune.py --root out/real_finetune [--model calibration_data/models/panda.pt]
        [--train-frames 35] [--epochs 30]

The shipped real recording is one fixed camera in one room, so the split can only be by time: frames
0..N-1 train (their labels come from ``label`` with the source's calibration, RGB-only), frames N.. are
scored; the last frames are closer to the camera than the first. "before" is the model as given on the
same scored frames, and on all frames (the real protocol). Results: ROOT/real_finetune.json and
benchmarks/results/real_finetune/real_finetune.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
RESULTS = Path(__file__).resolve().parent / "results" / "real_finetune"
FIGURES = (("mask_iou", "pipeline_mask_iou"), ("joints_fit_cm", "joint_error_median_cm_kinematic_fit"),
           ("joints_network_cm", "joint_error_median_cm_network"),
           ("joints_with_readings_cm", "joint_error_median_cm_with_joint_readings_recording"),
           ("base_fit_cm", "pipeline_base_error_median_cm_kinematic_fit"))


def split_frames(dataset: Path, out: Path, n_train: int) -> tuple[Path, Path]:
    """(first ``n_train`` frames, the rest) of the one-recording ``dataset`` as dataset folders."""
    from armsight.labeler.dataset import write_subset

    lines = [ln for ln in (dataset / "samples.jsonl").read_text().splitlines() if ln.strip()]
    lines.sort(key=lambda ln: json.loads(ln)["id"])
    return (write_subset(dataset, out / "train", lines[:n_train]), write_subset(dataset, out / "test", lines[n_train:]))


def figures(run: Path, dataset: Path, report: Path, source: str) -> dict:
    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run
    from armsight.estimator.workflows.shipped_model import headline

    m = evaluate_run(EvaluateConfig(str(run), [str(dataset)], str(report), overlays=6, timing_repeats=2,
                                    silhouette=False, data_source=source, own_mean_baseline=True), overwrite=True)
    h = headline(m)
    out = {name: (h.get(key) or {}).get("median") for name, key in FIGURES}
    out["baseline_joints_cm"] = (h.get("joint_error_median_cm") or {}).get("baseline")
    out["own_mean_joints_cm"] = (m.get("own_mean_baseline") or {}).get("joint_error_median_cm")
    out["images"], out["protocol"] = m["images"], m["protocol"]
    return out


def main() -> None:
    from armsight.estimator.data.real import real_datasets
    from armsight.estimator.training.config import TrainConfig
    from armsight.estimator.training.loop import train

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--model", type=Path, default=Path("calibration_data/models/panda.pt"))
    parser.add_argument("--train-frames", type=int, default=35)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--out-dir", type=Path, default=RESULTS)
    parser.add_argument("--name", help="results file real_finetune_NAME.json (default: the model's file stem, or its "
                                       "run folder's name for a checkpoint.pt)")
    args = parser.parse_args()
    torch.set_num_threads(2)
    real = real_datasets(args.root / "real")
    train_set, test_set = split_frames(real.path, args.root / "split", args.train_frames)
    result = {"model": str(args.model), "train_frames": args.train_frames, "epochs": args.epochs,
              "recordings": list(real.recordings),
              "before_all_frames": figures(args.model, real.path, args.root / "reports" / "before_all", "real"),
              "before_test_frames": figures(args.model, test_set, args.root / "reports" / "before_test",
                                            f"real, frames {args.train_frames}.."),
              }
    run = args.root / "runs" / "finetune"
    config = TrainConfig([str(train_set)], str(run), arch="keypoint", epochs=args.epochs, batch_size=8, seed=0,
                         base_run=str(args.model), val_split="frame", val_fraction=0.15)
    train(config, overwrite=True)
    result["after_test_frames"] = figures(run, test_set, args.root / "reports" / "after_test",
                                          f"real, frames {args.train_frames}.. (fine-tuned on the frames before)")
    text = json.dumps(result, indent=1) + "\n"
    (args.root / "real_finetune.json").write_text(text)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    name = args.name or (args.model.parent.name if args.model.stem == "checkpoint" else args.model.stem)
    (args.out_dir / f"real_finetune_{name}.json").write_text(text)
    for name in ("before_all_frames", "before_test_frames", "after_test_frames"):
        r = result[name]
        print(f"{name:20s} " + "  ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()))


if __name__ == "__main__":
    main()
