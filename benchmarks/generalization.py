"""Generalization to unseen setups: train on N placements of the simulated corpus, test on held-out
recordings whose placement, room and (for one test set) camera model no training recording has; the keypoint
arch beside the paper's m18 on the same data; image-only and with joint readings; every figure beside the
predict-the-training-mean baseline.

    .venv/bin/python benchmarks/generalization.py --placements 30 300 --archs keypoint m18 \
        [--root out/gen] [--epochs 14] [--max-epochs 40]

Data (each made once, under ROOT, unless it exists):
- ``ur_train``: ``simulate-corpus --family ur --placements MAX(N) --frames 10 --seed 0`` with camera models
  kinect_v2, realsense_d435, azure_kinect and random intrinsics, 512 px longest side;
- ``ur_test``: the same generator and camera models, seed 1, 30 placements (unseen placements and rooms);
- ``ur_test_d455``: seed 2, 15 placements, RealSense D455 only (a camera model no training recording has).
Training: N placements are the first N recordings of ``ur_train`` (a subset dataset of links); the run
holds out 20 % of its recordings for validation. Epochs: ``--epochs`` at the largest N, and for smaller N
as many as give the same number of steps, at most ``--max-epochs`` (so small N may train fewer steps; the
results say how many). A run folder ``ROOT/runs/<arch>_<N>`` whose config matches is reused.
Evaluation: ``armsight evaluate`` on both test sets (the keypoint arch's whole pipeline: both stages, the
kinematic fit, PnP with the joint readings). Results: ``benchmarks/results/generalization/{results.json,
report.md,generalization.png}``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SEEN_CAMERAS = ("kinect_v2", "realsense_d435", "azure_kinect", "random")
UNSEEN_CAMERA = "realsense_d455"
FRAMES = 10
SHORT = {"keypoint": "kp", "m18": "m18"}
# (label, metrics path, is a share)
ROWS = [("mask IoU", ("across_recordings", "mask_iou"), True),
        ("robot type", ("across_recordings", "type_accuracy"), True),
        ("joint median, stage 1 (cm)", ("across_recordings", "joint_error_median_cm"), False),
        ("joint median, both stages (cm)", ("pipeline", "network", "joint_error_median_cm"), False),
        ("joint median, kinematic fit (cm)", ("pipeline", "kinematic_fit", "joint_error_median_cm"), False),
        ("joint median, with joint readings: rigid fit (cm)", ("with_joint_readings", "joint_error_median_cm"), False),
        ("joint median, with joint readings: PnP (cm)", ("pipeline", "with_joint_readings_pnp",
                                                         "joint_error_median_cm"), False),
        ("base median, stage 1 (cm)", ("across_recordings", "base_error_median_cm"), False),
        ("base median, both stages (cm)", ("pipeline", "network", "base_error_median_cm"), False),
        ("2D keypoint median, stage 1 (px, full frame)", ("across_recordings", "keypoint_error_median_px"), False),
        ("2D keypoint median, both stages (px)", ("pipeline", "network", "keypoint_error_median_px"), False)]


def corpus(root: Path, name: str, placements: int, seed: int, cameras: tuple[str, ...]) -> Path:
    """A corpus under ROOT/name, made unless it exists."""
    from armsight.labeler.simulate.corpus import FAMILIES, CorpusConfig, make_corpus

    folder = root / name
    if not (folder / "dataset.json").is_file():
        make_corpus(CorpusConfig(robots=FAMILIES["ur"], placements=placements, frames=FRAMES, seed=seed,
                                 cameras=cameras, max_side_px=512), folder, overwrite=True)
    return folder


def subset(corpus_folder: Path, n: int, root: Path) -> Path:
    """The first ``n`` recordings (sorted session names) of a corpus as a dataset folder (links to its images)."""
    from armsight.labeler.dataset import recordings_subset

    sessions = sorted(json.loads((corpus_folder / "dataset.json").read_text())["sessions"])
    if n >= len(sessions):
        return corpus_folder
    folder = root / "subsets" / f"{corpus_folder.name}_{n}"
    if (folder / "samples.jsonl").is_file():
        return folder
    return recordings_subset(corpus_folder, folder, set(sessions[:n]))


def epochs_for(n: int, n_max: int, epochs: int, max_epochs: int) -> int:
    return max(1, min(max_epochs, math.ceil(epochs * n_max / n)))


def _same_config(run: Path, expected: dict) -> bool:
    cfg_path, ckpt = run / "config.json", run / "checkpoint.pt"
    if not (cfg_path.is_file() and ckpt.is_file()):
        return False
    train = json.loads(cfg_path.read_text())["train"]
    if any(train.get(k) != v for k, v in expected.items()):
        return False
    log = run / "log.csv"
    return log.is_file() and len(log.read_text().splitlines()) - 1 >= expected["epochs"]


def train_run(dataset: Path, run: Path, arch: str, epochs: int) -> dict:
    from armsight.estimator.training.config import TrainConfig
    from armsight.estimator.training.loop import train

    config = TrainConfig([str(dataset)], str(run), arch=arch, epochs=epochs, batch_size=16)
    expected = {"datasets": config.datasets, "arch": arch, "epochs": epochs, "batch_size": 16, "seed": 0}
    t = time.perf_counter()
    reused = _same_config(run, expected)
    if not reused:
        train(config, overwrite=True, warn=lambda m: None)
    meta = json.loads((run / "config.json").read_text())["meta"]
    return {"run": str(run), "reused": reused, "seconds": time.perf_counter() - t, "epochs": epochs,
            "train_images": len(meta["train_ids"]), "train_recordings": len(meta["train_sessions"]),
            "steps": epochs * (len(meta["train_ids"]) // 16), "input_size": meta["input_size"]}


def evaluate(run: Path, dataset: Path, report: Path) -> dict:
    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run

    if (report / "metrics.json").is_file() and (report / "metrics.json").stat().st_mtime > \
            (run / "checkpoint.pt").stat().st_mtime:
        return json.loads((report / "metrics.json").read_text())
    return evaluate_run(EvaluateConfig(str(run), [str(dataset)], str(report), overlays=6, timing_repeats=5),
                        overwrite=True)


def figure(metrics: dict, path: tuple[str, ...]) -> dict | None:
    """{"median", "ci95", "baseline"} of a metrics.json figure (across recordings where there is such)."""
    node = metrics
    for key in path[:-1]:
        node = (node or {}).get(key)
    if not node:
        return None
    key = path[-1]
    if "model" in node:                          # an across_recordings block
        model, base = node["model"].get(key), node["baseline"].get(key)
        return model and {"median": model["median"], "ci95": model["ci95"],
                          "baseline": base["median"] if base else None}
    across = node.get("across_recordings", {}).get("model", {}).get(key)
    return across and {"median": across["median"], "ci95": across["ci95"], "baseline": None}


def _fmt(value, share: bool) -> str:
    if value is None:
        return "-"
    return f"{100 * value:.1f} %" if share else f"{value:.2f}"


def cell(metrics: dict, path: tuple[str, ...], share: bool) -> str:
    """A table cell: median [95 % interval] (baseline), or '-'."""
    f = figure(metrics, path)
    if not f:
        return "-"
    lo, hi = f["ci95"]
    text = f"{_fmt(f['median'], share)} [{_fmt(lo, share)}, {_fmt(hi, share)}]"
    return text + (f" ({_fmt(f['baseline'], share)})" if f.get("baseline") is not None else "")


def report(results: dict) -> str:
    lines = ["# Generalization to unseen placements, rooms and camera models", "",
             "Produced by `.venv/bin/python benchmarks/generalization.py " + " ".join(results["argv"]) + "`. "
             "Protocol: held-out recordings for every figure (no test recording shares a placement or room with "
             "training; the D455 set's camera model is in no training recording). Cells: median over recordings "
             "[95 % bootstrap interval]; where the training-mean baseline applies it follows in parentheses.", ""]
    for test, label in (("seen", "held-out recordings, camera models seen in training"),
                        ("unseen", f"held-out recordings, unseen camera model ({UNSEEN_CAMERA})")):
        cols = [r for r in results["runs"] if test in r["tests"]]
        lines += [f"## {label}", "", "| figure | " + " | ".join(f"{r['arch']}, N={r['placements']}" for r in cols)
                  + " |", "|---|" + "---|" * len(cols)]
        for name, path, share in ROWS:
            cells = [cell(r["tests"][test], path, share) for r in cols]
            if any(c != "-" for c in cells):
                lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("| training: images / epochs / steps | " + " | ".join(
            f"{r['train']['train_images']} / {r['train']['epochs']} / {r['train']['steps']}" for r in cols) + " |")
        lines.append("")
    lines += ["![generalization](generalization.png)", ""]
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, test in zip(axes, ("seen", "unseen")):
        for arch in sorted({r["arch"] for r in results["runs"]}):
            runs = sorted((r for r in results["runs"] if r["arch"] == arch and test in r["tests"]),
                          key=lambda r: r["placements"])
            ns = [r["placements"] for r in runs]
            for name, p, style in (("stage 1", ("across_recordings", "joint_error_median_cm"), "o-"),
                                   ("both stages", ("pipeline", "network", "joint_error_median_cm"), "s--"),
                                   ("with joint readings", ("with_joint_readings", "joint_error_median_cm"), "^:")):
                ys = [(figure(r["tests"][test], p) or {}).get("median") for r in runs]
                if any(y is not None for y in ys):
                    ax.plot(ns, [float("nan") if y is None else y for y in ys], style, label=f"{arch}, {name}")
            base = [(figure(r["tests"][test], ("across_recordings", "joint_error_median_cm")) or {}).get("baseline")
                    for r in runs]
            if arch == "keypoint" and any(b is not None for b in base):
                ax.plot(ns, base, "k-", alpha=0.4, label="training mean")
        ax.set_xscale("log")
        ax.set_xlabel("training placements")
        ax.set_title("seen camera models" if test == "seen" else f"unseen camera ({UNSEEN_CAMERA})")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("joint error, median over recordings (cm)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    import sys

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=REPO / "out" / "gen")
    parser.add_argument("--placements", type=int, nargs="+", default=[30, 300])
    parser.add_argument("--archs", nargs="+", default=["keypoint", "m18"], choices=["keypoint", "m18"])
    parser.add_argument("--epochs", type=int, default=14, help="epochs at the largest N")
    parser.add_argument("--max-epochs", type=int, default=40)
    parser.add_argument("--m18-placements", type=int, nargs="*", default=None,
                        help="N for m18 (default: the largest N only)")
    parser.add_argument("--results", type=Path, default=REPO / "benchmarks" / "results" / "generalization")
    args = parser.parse_args()
    n_max = max(args.placements)
    train_corpus = corpus(args.root, "ur_train", n_max, 0, SEEN_CAMERAS)
    tests = {"seen": corpus(args.root, "ur_test", 30, 1, SEEN_CAMERAS),
             "unseen": corpus(args.root, "ur_test_d455", 15, 2, (UNSEEN_CAMERA,))}
    runs = []
    for arch in args.archs:
        ns = args.placements if arch == "keypoint" else (args.m18_placements or [n_max])
        for n in sorted(ns):
            dataset = subset(train_corpus, n, args.root)
            run = args.root / "runs" / f"{SHORT[arch]}_{n}"
            print(f"[generalization] {arch} N={n}: training", flush=True)
            row = {"arch": arch, "placements": n,
                   "train": train_run(dataset, run, arch, epochs_for(n, n_max, args.epochs, args.max_epochs)),
                   "tests": {}}
            for test, folder in tests.items():
                print(f"[generalization] {arch} N={n}: evaluating on {test}", flush=True)
                m = evaluate(run, folder, args.root / "reports" / f"{SHORT[arch]}_{n}_{test}")
                row["tests"][test] = {k: m.get(k) for k in ("across_recordings", "pipeline", "with_joint_readings",
                                                            "protocol", "images", "forward_ms_per_image")}
            runs.append(row)
    results = {"argv": sys.argv[1:], "runs": runs}
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.results / "report.md").write_text(report(results))
    plot(results, args.results / "generalization.png")
    print(report(results))


if __name__ == "__main__":
    main()
