"""Transfer of the keypoint arch to a robot with another joint count (UR, 6 joints -> KUKA LBR iiwa, 7) from
about 300 samples, against training the same network from scratch on the same samples, both evaluated on
held-out iiwa recordings (unseen placements and rooms).

    .venv/bin/python benchmarks/transfer_keypoint.py --base out/gen/runs/kp_300 \
        [--train out/gen/iiwa_train] [--test out/gen/iiwa_test] [--root out/gen] [--epochs 40]

Data (made unless they exist): ``simulate-corpus --family iiwa --placements 31 --frames 10 --seed 10``
(310 samples; the run validates on 10 % of its recordings, so it trains on about 280) and a held-out
``--seed 11`` corpus of 15 placements. Transfer: ``train --from BASE --transfer`` (frozen trunk, feature
cache, no augmentation); transfer, augmented: the same frozen layers run on every augmented image
(``--no-feature-cache``: it sees crops and new backgrounds, at the cost of the full forward pass); scratch:
``train`` of a new keypoint network with the full augmentation. Modes already in results.json are kept
(``--rerun`` trains them again). Results:
``benchmarks/results/transfer_keypoint/{results.json,report.md}``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CAMERAS = ("kinect_v2", "realsense_d435", "azure_kinect", "random")



def corpus(folder: Path, placements: int, seed: int) -> Path:
    from armsight.labeler.simulate.corpus import FAMILIES, CorpusConfig, make_corpus

    if not (folder / "dataset.json").is_file():
        make_corpus(CorpusConfig(robots=FAMILIES["iiwa"], placements=placements, frames=10, seed=seed,
                                 cameras=CAMERAS, max_side_px=512), folder, overwrite=True)
    return folder


def run(name: str, config) -> dict:
    from armsight.estimator.training.loop import train

    t = time.perf_counter()
    log = Path(config.out) / "log.csv"
    done = log.is_file() and len(log.read_text().splitlines()) - 1 >= config.epochs
    # a finished run of the same folder is reused (resume with the same epochs trains nothing)
    result = train(config, resume=done, overwrite=not done, warn=lambda m: None)
    seconds = sum(float(r.get("seconds", 0.0)) for r in result.log) if done else time.perf_counter() - t
    return {"mode": name, "run": config.out, "seconds": seconds, "epochs": config.epochs,
            "train_images": len(result.meta["train_ids"]), "notes": result.notes,
            "trainable_parameters": result.meta["trainable_parameters"], "last": result.log[-1]}


def main() -> None:
    import sys

    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run
    from armsight.estimator.training.config import TrainConfig

    sys_argv = sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", type=Path, required=True)
    parser.add_argument("--root", type=Path, default=REPO / "out" / "gen")
    parser.add_argument("--train", type=Path, default=None)
    parser.add_argument("--test", type=Path, default=None)
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--modes", nargs="+", default=["transfer", "transfer, augmented", "scratch"],
                        help="transfer (feature cache, no augmentation), 'transfer, augmented' (frozen trunk "
                             "run on every augmented image), scratch")
    parser.add_argument("--rerun", action="store_true", help="train modes already in results.json again")
    parser.add_argument("--results", type=Path, default=REPO / "benchmarks" / "results" / "transfer_keypoint")
    args = parser.parse_args()
    train_set = corpus(args.train or args.root / "iiwa_train", 31, 10)
    test_set = corpus(args.test or args.root / "iiwa_test", 15, 11)
    runs = args.root / "runs"
    common = dict(epochs=args.epochs, batch_size=16, val_fraction=0.1)
    configs = {
        "transfer": TrainConfig([str(train_set)], str(runs / "iiwa_transfer"), base_run=str(args.base),
                                transfer=True, **common),
        "transfer, augmented": TrainConfig([str(train_set)], str(runs / "iiwa_transfer_aug"), base_run=str(args.base),
                                           transfer=True, feature_cache=False, **common),
        "scratch": TrainConfig([str(train_set)], str(runs / "iiwa_scratch"), **common)}
    previous = {}
    if (args.results / "results.json").is_file():
        previous = {r["mode"]: r for r in json.loads((args.results / "results.json").read_text())["runs"]}
    rows = []
    for mode in args.modes:
        if mode in previous and not args.rerun:
            rows.append(previous[mode])       # kept from an earlier run of this script
            continue
        rows.append(run(mode, configs[mode]))
        rows[-1]["fresh"] = True
    for row in rows:
        if not row.pop("fresh", False):
            continue
        m = evaluate_run(EvaluateConfig(row["run"], [str(test_set)], str(args.root / "reports" / f"iiwa_{row['mode']}"),
                                        overlays=6, timing_repeats=5), overwrite=True)
        row["test"] = {k: m.get(k) for k in ("across_recordings", "pipeline", "with_joint_readings", "protocol",
                                             "images")}
    results = {"argv": sys_argv, "runs": rows}
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    text = report(results)
    (args.results / "report.md").write_text(text)
    print(text)


def report(results: dict) -> str:
    from generalization import ROWS, cell  # benchmarks/ is on sys.path when run as a script

    rows = results["runs"]
    lines = ["# Transfer of the keypoint arch to the iiwa (7 joints) vs training from scratch", "",
             "Produced by `.venv/bin/python benchmarks/transfer_keypoint.py " + " ".join(results["argv"]) + "`. "
             "Protocol: held-out iiwa recordings (placements and rooms no training recording has). Cells: median "
             "over recordings [95 % bootstrap interval] (training-mean baseline).", "",
             "| figure | " + " | ".join(r["mode"] for r in rows) + " |", "|---|" + "---|" * len(rows)]
    for name, path, share in ROWS:
        cells = [cell(r["test"], path, share) for r in rows]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| training images / epochs / trainable parameters / wall (s) | " + " | ".join(
        f"{r['train_images']} / {r['epochs']} / {r['trainable_parameters']} / {r['seconds']:.0f}" for r in rows) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
