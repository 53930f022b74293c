"""What data variety alone buys: today's network (the paper's multi-objective CNN, 128x106, 40 epochs) trained
on the many-placement corpus, beside the shipped model trained on 9 recordings, both evaluated on held-out
recordings with armsight's evaluation (per recording, median over recordings with a bootstrap interval, the
predict-the-training-mean baseline beside every figure).

    .venv/bin/python benchmarks/data_variety.py [--root out/data_variety] [--corpus out/corpus/ur_train]

Stages (each skipped when its output exists and was made with the same settings and, for simulated data,
the same simulator code, kept in ``stage.json``):
1. the training corpus: ``simulate-corpus --family ur --placements 360 --frames 10 --seed 0`` (unless given);
2. held-out corpus recordings: the same generator, seed 1 (other placements, rooms, lights, cameras);
3. held-out Kinect recordings: the paper-scale experiment's three UR test recordings (``armsight
   experiment``'s ur3/ur5/ur10_test_0: the old simulator, calibrated from their own captures and labelled);
4. training on the corpus (validation on held-out corpus recordings);
5. evaluation of both models on both test sets.
Results: ``benchmarks/results/data_variety/{results.json,report.md}`` (``--results`` to change).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "calibration_data" / "models" / "base_ur.pt"
FIGURES = [("mask_iou", "mask IoU", True), ("mask_pixel_accuracy", "mask pixel accuracy", True),
           ("type_accuracy", "robot type", True), ("joint_error_median_cm", "joint error median (cm)", False),
           ("joint_depth_error_median_cm", "  of it: depth (cm)", False),
           ("joint_lateral_error_median_cm", "  of it: lateral (cm)", False),
           ("base_error_median_cm", "base error median (cm)", False),
           ("add_auc_0_10cm", "ADD AUC 0-10 cm", True), ("keypoint_error_median_px", "2D keypoint error median (px)",
                                                         False), ("pck_10px", "PCK @ 10 px", True)]


def _stage(folder: Path, settings: dict, build) -> Path:
    """Run ``build(folder)`` unless ``folder`` holds a finished stage made with the same ``settings``."""
    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]
    marker = folder / "stage.json"
    if marker.is_file() and json.loads(marker.read_text()).get("key") == key:
        return folder
    if folder.exists():
        shutil.rmtree(folder)
    t = time.perf_counter()
    build(folder)
    marker.write_text(json.dumps({"key": key, "settings": settings, "seconds": time.perf_counter() - t}) + "\n")
    return folder


def simulator_code_key() -> str:
    """A hash of the code that makes corpus pixels and labels: a changed simulator re-runs the stages."""
    files = sorted((REPO / "labeler" / "simulate").glob("*.py")) + [
        REPO / "labeler" / name for name in ("render.py", "meshes.py", "camera.py", "kinematics.py", "robots.py")]
    files += (sorted((REPO / "labeler" / "shaders").glob("*"))
              + sorted((REPO / "calibration_data" / "cameras").glob("*")))
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:16]


def corpus_stage(out: Path, placements: int, frames: int, seed: int) -> Path:
    from armsight.labeler.simulate.corpus import CorpusConfig, make_corpus

    settings = {"placements": placements, "frames": frames, "seed": seed, "family": "ur",
                "code": simulator_code_key()}
    return _stage(out, settings, lambda f: make_corpus(CorpusConfig(placements=placements, frames=frames, seed=seed),
                                                       f, overwrite=True))


def kinect_stage(root: Path) -> list[Path]:
    from armsight.estimator.workflows.experiment import experiment_recordings
    from armsight.estimator.workflows.orchestration import build_recording

    specs = [s for s in experiment_recordings("paper") if s.split == "test" and s.robot in ("ur3", "ur5", "ur10")]

    def build(folder: Path) -> None:
        folder.mkdir(parents=True)
        records = [build_recording(s, folder) for s in specs]
        (folder / "data.json").write_text(json.dumps(records, indent=1, default=str) + "\n")

    folder = _stage(root / "kinect_test", {"specs": [s.name for s in specs], "seeds": [s.seed for s in specs]}, build)
    return [folder / "datasets" / s.name for s in specs]


def train_stage(root: Path, corpus: Path, epochs: int) -> Path:
    from armsight.estimator.workflows.orchestration import train_run

    def build(folder: Path) -> None:
        folder.mkdir(parents=True)
        row = train_run([corpus], folder / "run", epochs, val_split="recording")
        (folder / "train.json").write_text(json.dumps(row, indent=1, default=str) + "\n")

    # the corpus's labels and config identify it (however it was made)
    corpus_key = hashlib.sha256((corpus / "dataset.json").read_bytes() + (corpus / "samples.jsonl").read_bytes())
    return _stage(root / "corpus_model", {"corpus": str(corpus.resolve()), "epochs": epochs,
                                          "corpus_key": corpus_key.hexdigest()[:16]}, build) / "run"


def _cell(summary: dict, key: str, pct: bool) -> str:
    def f(v):
        if v is None:
            return "-"
        return f"{100 * v:.1f} %" if pct else f"{v:.2f}"

    ar = summary.get("across_recordings", {})
    model = ar.get("model", {}).get(key, {})
    base = ar.get("baseline", {}).get(key, {})
    if not model:
        return f"{f(summary.get(key))} (mean {f(summary.get('baseline', {}).get(key))})"
    lo, hi = model.get("ci95", [None, None])
    return f"{f(model.get('median'))} [{f(lo)}, {f(hi)}]" + (f" (mean {f(base.get('median'))})" if base else "")


def report(results: dict) -> str:
    runs = [("shipped (9 recordings)", "shipped"), ("corpus (360 placements)", "corpus")]
    tests = [("held-out corpus recordings", "corpus_test"), ("held-out Kinect recordings", "kinect_test")]
    lines = ["# Data variety alone: the shipped model vs the same network trained on the corpus", "",
             "Produced by `.venv/bin/python benchmarks/data_variety.py`. Both models are today's network (the "
             "paper's multi-objective CNN, 128x106 input, 40 epochs, fully-connected 3D heads that never see the "
             "camera intrinsics). Protocol: held-out recordings for every figure (no test recording shares a "
             "camera placement or room with training). Cells: median over recordings [95 % bootstrap interval] "
             "(the predict-the-training-mean baseline's median; for the shipped model, which stores no training "
             "mean, the test-set mean: an optimistic baseline).", ""]
    for tname, tkey in tests:
        lines += [f"## {tname}", "", f"recordings: {results[tkey + '_recordings']}; protocol per evaluation: "
                  + ", ".join(f"{r}: {results['eval'][rk][tkey]['protocol']}" for r, rk in runs), "",
                  "| figure | " + " | ".join(r for r, _ in runs) + " |", "|---|" + "---|" * len(runs)]
        for key, label, pct in FIGURES:
            lines.append(f"| {label} | " + " | ".join(_cell(results["eval"][rk][tkey], key, pct) for _, rk in runs)
                         + " |")
        for key, label, pct in FIGURES[3:7] + FIGURES[8:]:
            cells = [_cell(results["eval"][rk][tkey].get("with_joint_readings") or {}, key, pct) for _, rk in runs]
            lines.append(f"| with joint readings (PnP against FK): {label.strip()} | " + " | ".join(cells) + " |")
        lines.append("")
    t = results.get("corpus_train", {})
    lines += ["## Training", "", f"corpus model: {t.get('epochs')} epochs, {t.get('wall_s', 0) / 60:.1f} min on this "
              f"machine; validation ({t.get('val_protocol')}): joint median "
              f"{t.get('val_joint_error_median_cm', float('nan')):.2f} cm.", ""]
    return "\n".join(lines) + "\n"


def main() -> None:
    from armsight.estimator.workflows.orchestration import evaluate_summary

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=REPO / "out" / "data_variety")
    ap.add_argument("--corpus", type=Path, default=None, help="an existing training corpus (default: build it)")
    ap.add_argument("--placements", type=int, default=360)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--test-placements", type=int, default=60)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--results", type=Path, default=REPO / "benchmarks" / "results" / "data_variety")
    args = ap.parse_args()
    root = args.root
    root.mkdir(parents=True, exist_ok=True)
    corpus = args.corpus or corpus_stage(root / "corpus_train", args.placements, args.frames, 0)
    corpus_test = corpus_stage(root / "corpus_test", args.test_placements, 8, 1)
    kinect_test = kinect_stage(root)
    run = train_stage(root, corpus, args.epochs)
    results = {"corpus": str(corpus), "corpus_test_recordings": f"{args.test_placements} placements x 8 frames, seed 1",
               "kinect_test_recordings": ", ".join(p.name for p in kinect_test),
               "corpus_train": json.loads((run.parent / "train.json").read_text()), "eval": {}}
    for name, model in (("shipped", SHIPPED), ("corpus", run)):
        results["eval"][name] = {
            "corpus_test": evaluate_summary(model, [corpus_test], root / "reports" / f"{name}_on_corpus_test"),
            "kinect_test": evaluate_summary(model, kinect_test, root / "reports" / f"{name}_on_kinect_test")}
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "results.json").write_text(json.dumps(results, indent=1, default=str) + "\n")
    text = report(results)
    (args.results / "report.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
