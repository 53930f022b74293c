"""Does training the UR model longer help on held-out recordings? A finished ``armsight experiment base`` run
extended with ``armsight train --resume --epochs N`` (a warm restart: the learning rate a run planned for N epochs
has at the old last epoch, decaying to the old final rate), then the shipped model's tuning stages and held-out
evaluations on the same corpora (cli/shipped_model.py), side by side with the run it started from.

``python benchmarks/continued_training.py --root out/ship --out out/cont --epochs 50 [--no-silhouette]``

ROOT is an ``armsight experiment base`` folder whose run and evaluations are finished. The run is copied to
OUT/runs/base_ur and extended there (resumed if interrupted); OUT/reports/base_ur_{seen,unseen}/ are its
evaluations; OUT/base_ur.json its card (as ``experiment base`` writes one; nothing is shipped). Prints, per
held-out set, the headline figures before and after and their ratio. ``--no-silhouette`` skips the silhouette
gate and the alignment of recording poses to the masks (about 1 min a recording): image-only figures only.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from armsight.cli.shipped_model import evaluate_stage, gate_stage, headline, threshold_stage
from armsight.cli.stages import stage_key, stage_record
from armsight.estimator.train import resume_config, train
from armsight.labeler.dataset import atomic_file

RUN_FILES = ("checkpoint.pt", "config.json", "log.csv", "loss_curves.png")
SETS = (("seen", "ur_test"), ("unseen", "ur_test_d455"))
ROWS = (("joint_error_median_cm_kinematic_fit", "joint median, kinematic fit (cm)"),
        ("joint_error_median_cm_network", "joint median, network keypoints (cm)"),
        ("joint_error_median_cm", "joint median, stage 1 (cm)"),
        ("pipeline_base_error_median_cm_kinematic_fit", "base median, kinematic fit (cm)"),
        ("pipeline_base_error_median_cm", "base median, network keypoints (cm)"),
        ("pipeline_mask_iou", "mask IoU, pipeline"),
        ("pipeline_type_accuracy", "robot type, pipeline"),
        ("joint_error_median_cm_with_joint_readings_silhouette", "with readings, aligned to the masks (cm)"))


def extend_run(source: Path, run: Path, epochs: int) -> dict:
    """``source``'s run copied to ``run`` (once) and trained on to ``epochs`` in total; its last log row."""
    if not (run / "checkpoint.pt").exists():
        run.mkdir(parents=True, exist_ok=True)
        for name in RUN_FILES:
            shutil.copy2(source / name, run / name)
    result = train(resume_config(run, epochs=epochs), resume=True)
    return result.log[-1]


def compare(before: dict, after: dict) -> list[str]:
    """Markdown rows: each headline figure's median before, after and after / before."""
    lines = ["| figure | before | after | after / before |", "|---|---|---|---|"]
    for key, label in ROWS:
        a, b = (before.get(key) or {}).get("median"), (after.get(key) or {}).get("median")
        if a is None or b is None:
            continue
        pct = "mask" in key or "type" in key
        fmt = (lambda v: f"{100 * v:.1f} %") if pct else (lambda v: f"{v:.2f}")
        lines.append(f"| {label} | {fmt(a)} | {fmt(b)} | {b / a:.2f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True, help="finished armsight experiment base folder")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--epochs", type=int, required=True, help="new total of epochs")
    parser.add_argument("--no-silhouette", dest="silhouette", action="store_false")
    args = parser.parse_args()
    source, run = args.root / "runs" / "base_ur", args.out / "runs" / "base_ur"
    last = extend_run(source, run, args.epochs)
    print(f"trained to epoch {last['epoch']}: validation joints {last['val_joint_error_median_cm']:.2f} cm, "
          f"base {last['val_base_error_median_cm']:.2f} cm, mask IoU {100 * last['val_mask_iou']:.1f} %")
    run_key = stage_key({"stage": "continued", "from": (stage_record(source) or {}).get("key"),
                         "epochs": args.epochs})
    train_set = args.root / "corpus" / "ur_train"
    if args.silhouette:
        eval_key, _ = gate_stage(run, run_key, train_set)
    else:
        eval_key, _ = threshold_stage(run, run_key, train_set)
    card = {"command": f"python benchmarks/continued_training.py --root {args.root} --out {args.out} "
                       f"--epochs {args.epochs}" + ("" if args.silhouette else " --no-silhouette"),
            "from": str(source), "epochs": args.epochs, "last_epoch": last, "held_out": {}}
    for label, name in SETS:
        corpus = args.root / "corpus" / name
        after = headline(evaluate_stage(run, eval_key, corpus, (stage_record(corpus) or {}).get("key", name),
                                        args.out / "reports" / f"base_ur_{label}", silhouette=args.silhouette))
        before = headline(json.loads((args.root / "reports" / f"base_ur_{label}" / "metrics.json").read_text()))
        card["held_out"][label] = after
        print(f"\n{label} ({after['recordings']} recordings), {source} -> {run}:")
        print("\n".join(compare(before, after)))
    for name in ("inference_choice.json", "mask_threshold.json", "silhouette_gate.json"):
        if (run / name).exists():
            card[name.removesuffix(".json")] = json.loads((run / name).read_text())
    with atomic_file(args.out / "base_ur.json") as tmp:
        tmp.write_text(json.dumps(card, indent=1, default=str) + "\n")


if __name__ == "__main__":
    main()
