"""Encoder and appearance ablation: each variant of the keypoint network trained for the same CPU budget on the
same simulated corpus (UR3/UR5/UR10 and Panda), then measured on simulated held-out recordings (unseen
placements and rooms; one corpus of an unseen camera model, the D455) and on the real protocol (the real Panda
photos of calibration_data/real/).

    .venv/bin/python benchmarks/encoder_ablation.py --root out/ablation [--minutes 7] [--variants A B ...]
    .venv/bin/python benchmarks/encoder_ablation.py --root out/ablation --report-only

Variants (one change at a time against their neighbour):
  small          today's encoder (width 16, GroupNorm), trained from random weights
  lite0_scratch  EfficientNet-Lite0 from random weights (BatchNorm on batch statistics)
  lite0          EfficientNet-Lite0 from its ImageNet weights, BatchNorm frozen, every layer trained
  lite0_frozen3  the same with the stem and the first 3 blocks (to stride 4) frozen
  lite0_wide     lite0 with the wide appearance randomisation (appearance.py)
  small_wide     small with the wide appearance randomisation

Budget. Each variant's epochs are planned from its measured cost per training image (a pilot of a few steps,
in CPU seconds of this process, which other jobs on the machine do not inflate as they do wall time) so that
its planned training takes ``--minutes`` on the machine's two cores; the figures report the wall and CPU
minutes each actually took. The learning curve is the validation recordings' joint median (held out by
recording from the training corpus) against CPU minutes, per epoch.

Stages are keyed (workflows/stages.py): a re-run skips what is done, so the benchmark can be stopped and resumed.
Results: ROOT/ablation.json; --out-dir (default benchmarks/results/encoder_ablation/) gets ablation.json, the
table (ablation.md) and the learning curves (learning_curve.png).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

VARIANTS = {
    "small": dict(encoder="small"),
    "lite0_scratch": dict(encoder="lite0", encoder_pretrained=False),
    "lite0": dict(encoder="lite0"),
    "lite0_frozen3": dict(encoder="lite0", encoder_frozen_blocks=3),
    "lite0_wide": dict(encoder="lite0", appearance="wide"),
    "small_wide": dict(encoder="small", appearance="wide"),
}
ROBOTS = ("ur3", "ur5", "ur10", "panda")
RESULTS = Path(__file__).resolve().parent / "results" / "encoder_ablation"


def corpora_specs(scale: str) -> dict:
    from armsight.estimator.workflows.shipped_model import SEEN_CAMERAS, UNSEEN_CAMERA
    from armsight.labeler.simulate.corpus import CorpusConfig

    n = {"bench": (120, 8, 6), "tiny": (4, 2, 2)}[scale]
    side = 512 if scale == "bench" else 160
    frames = 10 if scale == "bench" else 3
    return {"train": CorpusConfig(robots=ROBOTS, placements=n[0], frames=frames, seed=0, cameras=SEEN_CAMERAS,
                                  max_side_px=side, workers=2),
            "test_seen": CorpusConfig(robots=ROBOTS, placements=n[1], frames=frames, seed=1, cameras=SEEN_CAMERAS,
                                      max_side_px=side, workers=2),
            "test_d455": CorpusConfig(robots=ROBOTS, placements=n[2], frames=frames, seed=2,
                                      cameras=(UNSEEN_CAMERA,), max_side_px=side, workers=2)}


def corpus_stage(config, folder: Path) -> str:
    from armsight.estimator.workflows.shipped_model import corpus_stage as stage

    return stage(config, folder, {"robots": list(config.robots), "placements": config.placements})


def train_config(variant: str, dataset: Path, run: Path, epochs: int, batch_size: int, width: int):
    from armsight.estimator.training.config import TrainConfig

    return TrainConfig([str(dataset)], str(run), arch="keypoint", epochs=epochs, batch_size=batch_size, width=width,
                       seed=0, val_split="recording", **VARIANTS[variant])


class _Stop(Exception):
    pass


def pilot_cpu_s_per_image(variant: str, dataset: Path, folder: Path, batch_size: int, width: int,
                          steps: int = 8) -> float:
    """CPU seconds of this process per training image (steps 3..``steps`` of a pilot run, augmentation and
    data loading included)."""
    from armsight.estimator.training.config import TrainingInterrupted
    from armsight.estimator.training.loop import train

    marks = []

    def on_step(epoch, step):
        marks.append(time.process_time())
        if len(marks) >= steps:
            raise KeyboardInterrupt

    try:   # epochs enough for ``steps`` steps on a small corpus; interrupted after them
        train(train_config(variant, dataset, folder, 10 * steps, batch_size, width), overwrite=True,
              on_step=on_step)
    except TrainingInterrupted:
        pass
    return (marks[-1] - marks[2]) / ((len(marks) - 3) * batch_size)


def train_stage(variant: str, dataset: Path, corpus_key: str, root: Path, minutes: float, batch_size: int,
                width: int, cores: int = 2) -> tuple[str, dict]:
    from armsight.estimator.data.datasets import load_datasets, make_split
    from armsight.estimator.training.loop import train
    from armsight.estimator.workflows.stages import is_current, mark_stage, stage_key, stage_record

    run = root / "runs" / variant
    plan_key = stage_key({"stage": "plan", "variant": VARIANTS[variant], "corpus": corpus_key, "minutes": minutes,
                          "batch_size": batch_size, "width": width})
    record = stage_record(run) or {}
    if record.get("plan_key") == plan_key and is_current(run, record.get("key", "")):
        return record["key"], record
    cpu_per_image = pilot_cpu_s_per_image(variant, dataset, root / "pilot" / variant, batch_size, width)
    data = load_datasets([str(dataset)])
    n_train = len(make_split(data, "recording", 0.2, 0).train)
    epoch_cpu_s = cpu_per_image * max(1, n_train // batch_size) * min(batch_size, n_train)
    epochs = max(1, int(round(minutes * 60 * cores / epoch_cpu_s)))
    config = train_config(variant, dataset, run, epochs, batch_size, width)
    cfg = {k: v for k, v in config.to_json().items() if k not in ("out", "datasets", "device", "workers")}
    key = stage_key({"stage": "train", "corpus": corpus_key, **cfg})
    resume = record.get("key") == key and (run / "checkpoint.pt").is_file()
    mark_stage(run, key, cfg, complete=False, plan_key=plan_key)
    t, c = time.perf_counter(), time.process_time()
    result = train(config, resume=resume, overwrite=not resume)
    extra = {"plan_key": plan_key, "variant": variant, "epochs": epochs, "pilot_cpu_s_per_image": cpu_per_image,
             "train_images": n_train, "wall_min": (time.perf_counter() - t) / 60,
             "cpu_min": (time.process_time() - c) / 60, "log": result.log,
             "parameters": result.meta.get("parameters"),
             "trainable_parameters": result.meta.get("trainable_parameters")}
    mark_stage(run, key, cfg, **extra)
    return key, stage_record(run)


def measure(run: Path, run_key: str, dataset: Path, corpus_key: str, report: Path) -> dict:
    """The held-out figures of one run on one labelled dataset: evaluate's (across recordings, pipeline) and the
    error budget's (2D px at input and native resolution, root depth ratio, type)."""
    from error_budget import error_budget

    from armsight.estimator.workflows.shipped_model import evaluate_stage, headline
    from armsight.estimator.workflows.stages import is_current, mark_stage, stage_key

    metrics = evaluate_stage(run, run_key, dataset, corpus_key, report, silhouette=False)
    key = stage_key({"stage": "budget", "run": run_key, "corpus": corpus_key})
    budget_file = report / "error_budget.json"
    if not (is_current(report / "budget", key) and budget_file.is_file()):
        budget_file.write_text(json.dumps(error_budget(run, dataset), indent=1) + "\n")
        mark_stage(report / "budget", key, {})
    budget = json.loads(budget_file.read_text())
    return {"headline": headline(metrics), "budget": budget, "protocol": metrics.get("protocol")}


def summary_row(variant: str, record: dict, results: dict) -> dict:
    def med(block, key):
        entry = (block or {}).get("headline", {}).get(key)
        return entry["median"] if entry else None

    row = {"variant": variant, "config": VARIANTS[variant], "epochs": record.get("epochs"),
           "wall_min": record.get("wall_min"), "cpu_min": record.get("cpu_min"),
           "parameters": record.get("parameters"), "trainable_parameters": record.get("trainable_parameters"),
           "images_seen": (record.get("epochs") or 0) * (record.get("train_images") or 0)}
    for name, block in results.items():
        if block is None:
            continue
        b = block["budget"]
        row[name] = {
            "protocol": block["protocol"],
            "mask_iou": med(block, "pipeline_mask_iou") or med(block, "mask_iou"),
            "type_accuracy": med(block, "type_accuracy"),
            "joint_median_cm_network": med(block, "joint_error_median_cm_network"),
            "joint_median_cm_kinematic_fit": med(block, "joint_error_median_cm_kinematic_fit"),
            "joint_median_cm_with_readings": med(block, "joint_error_median_cm_with_joint_readings_recording"),
            "base_median_cm_kinematic_fit": med(block, "pipeline_base_error_median_cm_kinematic_fit"),
            "keypoint_2d_median_px_input": b["keypoint_2d_median_px"],
            "keypoint_2d_p90_px_input": b["keypoint_2d_p90_px"],
            "keypoint_2d_median_px_native": b.get("keypoint_2d_median_px_native"),
            "keypoint_2d_p90_px_native": b.get("keypoint_2d_p90_px_native"),
            "root_depth_error_ratio_median": b["root_depth_error_ratio_median"],
            "joint_median_cm_stage1": b["joint_median_cm"]["network"],
        }
    return row


def per_recording_fit_cm(report: Path) -> dict[str, float]:
    """Recording -> its kinematic-fit joint median (cm) in an evaluation's metrics.json."""
    m = json.loads((report / "metrics.json").read_text())
    rows = ((m.get("pipeline") or {}).get("kinematic_fit") or {}).get("per_recording") or []
    return {r["recording"]: r["model"]["joint_error_median_cm"] for r in rows
            if r["model"].get("joint_error_median_cm") is not None}


def paired_against(root: Path, variant: str, reference: str, parts=("sim", "d455")) -> dict | None:
    """The variant's minus the reference's kinematic-fit joint median (cm), paired by held-out recording over
    ``parts``: median difference with a 95 % bootstrap interval, and on how many recordings the variant is better."""
    from armsight.estimator.evaluation.metrics import bootstrap_median_ci

    diffs = []
    for part in parts:
        a, b = (root / "reports" / v / part for v in (variant, reference))
        if not ((a / "metrics.json").is_file() and (b / "metrics.json").is_file()):
            return None
        ra, rb = per_recording_fit_cm(a), per_recording_fit_cm(b)
        diffs += [ra[k] - rb[k] for k in sorted(set(ra) & set(rb))]
    if not diffs:
        return None
    med, lo, hi = bootstrap_median_ci(diffs)
    return {"reference": reference, "parts": list(parts), "recordings": len(diffs), "median_diff_cm": med,
            "ci95": [lo, hi], "better_on": int(sum(d < 0 for d in diffs))}


def learning_curve(record: dict) -> list[tuple[float, float]]:
    """(CPU minutes, validation joint median cm) per epoch; CPU minutes spread in proportion to the epochs'
    wall seconds (the log keeps wall seconds only)."""
    log = record.get("log") or []
    secs = np.cumsum([r.get("seconds", 0.0) for r in log])
    scale = (record.get("cpu_min") or 0.0) / max(secs[-1] / 60, 1e-9) if len(log) else 1.0
    return [(float(s / 60 * scale), float(r.get("val_joint_error_median_cm", np.nan))) for s, r in zip(secs, log)]


def write_outputs(rows: list[dict], curves: dict, out_dir: Path, minutes: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "ablation.json").write_text(json.dumps({"minutes_per_variant": minutes, "rows": rows,
                                                       "learning_curves": curves}, indent=1) + "\n")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, pts in curves.items():
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ms=3, label=name)
    ax.set_xlabel("training CPU minutes (2 cores: wall minutes x 2 when alone)")
    ax.set_ylabel("validation joint median (cm)")
    ax.set_title("learning curves (validation recordings held out from the training corpus)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "learning_curve.png", dpi=110)
    plt.close(fig)
    (out_dir / "ablation.md").write_text(table(rows, minutes) + "\n")


def _f(v, pct=False, digits=2):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{100 * v:.1f} %" if pct else f"{v:.{digits}f}"


def paired_cell(p: dict | None) -> str:
    if not p:
        return "reference" if p is None else "-"
    lo, hi = p["ci95"]
    return (f"{p['median_diff_cm']:+.2f} [{lo:+.2f}, {hi:+.2f}] vs {p['reference']}, better on "
            f"{p['better_on']}/{p['recordings']}")


def table(rows: list[dict], minutes: float) -> str:
    lines = [f"Each variant: {minutes:g} planned minutes on 2 cores. sim = simulated held-out recordings (unseen "
             "placements and rooms, seen camera models); D455 = the same with an unseen camera model; real = the "
             "real Panda photos (calibration_data/real/). Medians over recordings; 2D px at the source images' "
             "resolution.", "",
             "| variant | wall / CPU min | images seen | sim mask IoU | sim type | sim 2D px median / p90 | "
             "sim root depth ratio | sim joints fit (cm) | sim base fit (cm) | D455 joints fit (cm) | "
             "real mask IoU | real joints fit (cm) | real with readings (cm) | paired joints fit, sim + D455 (cm) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s, d, q = r.get("sim") or {}, r.get("d455") or {}, r.get("real") or {}
        lines.append(
            f"| {r['variant']} | {_f(r['wall_min'], digits=1)} / {_f(r['cpu_min'], digits=1)} | {r['images_seen']} | "
            f"{_f(s.get('mask_iou'), True)} | {_f(s.get('type_accuracy'), True)} | "
            f"{_f(s.get('keypoint_2d_median_px_native'), digits=1)} / "
            f"{_f(s.get('keypoint_2d_p90_px_native'), digits=1)} | "
            f"{_f(s.get('root_depth_error_ratio_median'), digits=3)} | {_f(s.get('joint_median_cm_kinematic_fit'))} | "
            f"{_f(s.get('base_median_cm_kinematic_fit'))} | {_f(d.get('joint_median_cm_kinematic_fit'))} | "
            f"{_f(q.get('mask_iou'), True)} | {_f(q.get('joint_median_cm_kinematic_fit'))} | "
            f"{_f(q.get('joint_median_cm_with_readings'))} | {paired_cell(r.get('paired'))} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--minutes", type=float, default=7.0)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--scale", default="bench", choices=("bench", "tiny"))
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--width", type=int, default=16)
    parser.add_argument("--no-real", action="store_true", help="skip the real protocol")
    parser.add_argument("--reference", default="small", help="the variant the others are paired against")
    parser.add_argument("--out-dir", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(2)
    root = args.root
    specs = corpora_specs(args.scale)
    keys = {}
    for name, spec in specs.items():
        t = time.perf_counter()
        keys[name] = corpus_stage(spec, root / "corpus" / name)
        print(f"corpus {name}: {time.perf_counter() - t:.0f} s", flush=True)
    real = None
    if not args.no_real:
        from armsight.estimator.data.real import real_datasets

        real = real_datasets(root / "real")
    rows, curves = [], {}
    for variant in args.variants:
        print(f"== {variant}", flush=True)
        key, record = train_stage(variant, root / "corpus" / "train", keys["train"], root, args.minutes,
                                  args.batch_size, args.width)
        run = root / "runs" / variant
        results = {"sim": measure(run, key, root / "corpus" / "test_seen", keys["test_seen"],
                                  root / "reports" / variant / "sim"),
                   "d455": measure(run, key, root / "corpus" / "test_d455", keys["test_d455"],
                                   root / "reports" / variant / "d455")}
        if real is not None:
            results["real"] = measure(run, key, real.path, real.key, root / "reports" / variant / "real")
        rows.append(summary_row(variant, record, results))
        if variant != args.reference:
            rows[-1]["paired"] = paired_against(root, variant, args.reference) or {}
        curves[variant] = learning_curve(record)
        (root / "ablation.json").write_text(json.dumps({"rows": rows, "learning_curves": curves}, indent=1) + "\n")
        write_outputs(rows, curves, args.out_dir, args.minutes)
        print(table(rows[-1:], args.minutes).splitlines()[-1], flush=True)
    print(table(rows, args.minutes))


if __name__ == "__main__":
    main()
