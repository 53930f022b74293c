"""The paper's experiment on armsight's own data (issue 6): recordings simulated, calibrated from their own
captures (not the truth) and labelled with that calibration; then the UR base model and the iiwa transfer.

Orchestration across labeler and estimator lives here (cli is the only package that imports both). Each
stage skips what an earlier, completed run already wrote, so an interrupted build resumes.

    ROOT/recordings/<name>/      simulate output (session/, calibration_capture/, truth.json)
    ROOT/recordings/<name>/calibration.json   from `calibrate` on the capture
    ROOT/datasets/<name>/        labelled with that calibration
    ROOT/data.json               per recording: robot, split, frames, calibration error, label error vs truth
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from labeler.dataset import atomic_file

UR_ROBOTS = ("ur3", "ur5", "ur10")


@dataclass(frozen=True)
class RecordingSpec:
    """One simulated recording of the experiment."""

    name: str
    robot: str
    frames: int
    seed: int
    split: str          # "train" or "test" (test scenes share no camera placement or room with train)


def write_json(path: Path, data) -> None:
    """A JSON file written atomically (labeler.dataset.atomic_file): a crash never leaves half of one."""
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1, default=str) + "\n")


def experiment_recordings(scale: str = "paper") -> list[RecordingSpec]:
    """The recordings: ``paper`` (about the paper's sample counts: UR 3 x 3 x 400 train, iiwa 12 x 150 train,
    plus held-out test recordings), ``small`` (for a quick look), ``tiny`` (tests)."""
    sizes = {"paper": (3, 400, 1, 80, 12, 150, 2, 100), "small": (1, 120, 1, 30, 3, 80, 1, 40),
             "tiny": (1, 8, 1, 4, 1, 12, 1, 4)}
    if scale not in sizes:
        raise ValueError(f"scale must be one of {', '.join(sizes)}, got '{scale}'")
    ur_n, ur_f, ur_tn, ur_tf, ii_n, ii_f, ii_tn, ii_tf = sizes[scale]
    specs = []
    for r_i, robot in enumerate(UR_ROBOTS):
        specs += [RecordingSpec(f"{robot}_train_{k}", robot, ur_f, 1000 + 10 * r_i + k, "train") for k in range(ur_n)]
        specs += [RecordingSpec(f"{robot}_test_{k}", robot, ur_tf, 5000 + 10 * r_i + k, "test") for k in range(ur_tn)]
    specs += [RecordingSpec(f"iiwa_train_{k:02d}", "iiwa", ii_f, 2000 + k, "train") for k in range(ii_n)]
    specs += [RecordingSpec(f"iiwa_test_{k}", "iiwa", ii_tf, 6000 + k, "test") for k in range(ii_tn)]
    return specs


def build_recording(spec: RecordingSpec, root: Path, workers: int = 2, capture_frames: int | None = None,
                    progress=None) -> dict:
    """Simulate, calibrate from the capture, label with that calibration; returns the recording's record."""
    from labeler.calibration.calibrate import calibrate_capture
    from labeler.calibration.result import load_calibration, save_calibration
    from labeler.truth import compare_to_truth
    from labeler.labelling import LabelConfig, label_sessions
    from labeler.simulate.recorder import SimulateConfig, simulate_session
    from labeler.transforms import pose_error

    rec = root / "recordings" / spec.name
    dataset = root / "datasets" / spec.name
    seconds = {}
    t = time.perf_counter()
    if not (rec / "truth.json").is_file():
        simulate_session(SimulateConfig(spec.robot, spec.frames, spec.seed, workers=workers,
                                        capture_frames=capture_frames), rec, overwrite=True, progress=progress)
    seconds["simulate"] = time.perf_counter() - t
    t = time.perf_counter()
    if not (rec / "calibration.json").is_file():
        save_calibration(rec / "calibration.json", calibrate_capture(rec / "calibration_capture").calibration)
    calib = load_calibration(rec / "calibration.json")
    seconds["calibrate"] = time.perf_counter() - t
    t = time.perf_counter()
    if not (dataset / "samples.jsonl").is_file():
        label_sessions([rec / "session"], [calib.T_camera_base], dataset, LabelConfig(workers=workers),
                       overwrite=True)
    seconds["label"] = time.perf_counter() - t
    truth = json.loads((rec / "truth.json").read_text())
    t_err, r_err = pose_error(calib.T_camera_base, np.array(truth["T_camera_base"]))
    return {**asdict(spec), "calibration_error_mm": t_err * 1000, "calibration_error_deg": r_err,
            "calibration_verdict": calib.extra.get("verdict"),
            "calibration_std_mm": calib.extra.get("std_translation_mm"),
            "labels_vs_truth": compare_to_truth(dataset, rec / "truth.json"), "seconds": seconds}


def build_data(root: Path, scale: str = "paper", workers: int = 2, progress=None) -> dict:
    """All recordings of ``scale`` into ``root``; writes and returns ``root/data.json``."""
    root = Path(root)
    records = []
    specs = experiment_recordings(scale)
    for i, spec in enumerate(specs):
        records.append(build_recording(spec, root, workers))
        if progress:
            progress(i + 1, len(specs), spec.name)
    summary = {"scale": scale, "recordings": records}
    write_json(root / "data.json", summary)
    return summary


def datasets_of(root: Path, robots: tuple[str, ...], split: str, scale: str = "paper") -> list[Path]:
    """Dataset folders of the given robots and split."""
    return [Path(root) / "datasets" / s.name for s in experiment_recordings(scale)
            if s.robot in robots and s.split == split]


# ---------------------------------------------------------------- the base model and the transfer sweep

TRANSFER_COUNTS = (25, 50, 100, 200, 312, 500, 1000, None)  # None: all training samples

PAPER_TABLE_II = {  # Miseikis et al., Table II: full training on UR, transfer to the iiwa
    "full": {"mask_pixel_accuracy": 0.98, "type_accuracy": 0.983, "joint_error_median_cm": 2.46,
             "base_error_median_cm": 2.13, "forward_ms": 13.5},
    "transfer": {"mask_pixel_accuracy": 0.973, "type_accuracy": None, "joint_error_median_cm": 2.87,
                 "base_error_median_cm": 2.02, "forward_ms": 13.5},
}


def subset_datasets(sources: list[Path], count: int | None, out: Path, seed: int = 0) -> list[Path]:
    """``count`` samples drawn (seeded) from the datasets ``sources``, as dataset folders under ``out`` that
    share the sources' images (symlinked folders, a subset of samples.jsonl); all of them for None."""
    rng = np.random.default_rng(seed)
    rows = [(i, line) for i, src in enumerate(sources)
            for line in (Path(src) / "samples.jsonl").read_text().splitlines() if line.strip()]
    keep = sorted(rng.choice(len(rows), size=min(count, len(rows)), replace=False)) if count else range(len(rows))
    by_source: dict[int, list[str]] = {}
    for k in keep:
        by_source.setdefault(rows[k][0], []).append(rows[k][1])
    folders = []
    for i, lines in sorted(by_source.items()):
        src, dst = Path(sources[i]).resolve(), out / Path(sources[i]).name
        dst.mkdir(parents=True, exist_ok=True)
        meta = json.loads((src / "dataset.json").read_text())
        meta["count"] = len(lines)
        meta["subset_of"] = str(src)
        (dst / "dataset.json").write_text(json.dumps(meta, indent=1) + "\n")
        (dst / "samples.jsonl").write_text("\n".join(lines) + "\n")
        for sub in ("rgb", "depth", "mask"):
            if (src / sub).exists() and not (dst / sub).exists():
                (dst / sub).symlink_to(src / sub, target_is_directory=True)
        folders.append(dst)
    return folders


def train_run(datasets: list[Path], out: Path, epochs: int, base: Path | None = None, transfer: bool = False,
              feature_cache: bool = True, input_size=(128, 106), seed: int = 0, val_split: str = "recording",
              progress=None, arch: str = "m18") -> dict:
    """One training run (the paper's network unless ``arch`` says otherwise: this is its reproduction);
    returns its final log row plus wall time, the split and its protocol."""
    from estimator.train import TrainConfig, train

    config = TrainConfig(datasets=[str(d) for d in datasets], out=str(out), epochs=epochs, arch=arch,
                         input_width=input_size[0], input_height=input_size[1], seed=seed, val_split=val_split,
                         base_run=str(base) if base else None, transfer=transfer, feature_cache=feature_cache)
    t = time.perf_counter()
    result = train(config, overwrite=True, progress=progress)
    return {**result.log[-1], "wall_s": time.perf_counter() - t, "epochs": epochs,
            "val_split": result.meta.get("val_split"), "val_protocol": result.meta.get("val_protocol"),
            "val_baseline": result.meta.get("val_baseline")}


SUMMARY_KEYS = ("images", "mask_iou", "mask_pixel_accuracy", "empty_mask_pixel_accuracy", "type_accuracy",
                "joint_error_median_cm", "joint_error_mean_cm", "joint_error_per_joint", "add_auc_0_10cm",
                "add_auc_0_100mm", "base_error_median_cm", "keypoint_error_median_px", "pck_10px",
                "forward_ms_per_image", "protocol", "across_recordings", "with_joint_readings")


def evaluate_summary(run: Path, datasets: list[Path], report: Path, overlays: int = 12) -> dict:
    """The evaluation's main figures, its protocol, the figures across recordings and the baseline's."""
    from estimator.evaluate import EvaluateConfig, evaluate_run
    from estimator.metrics import FIGURES

    m = evaluate_run(EvaluateConfig(run=str(run), datasets=[str(d) for d in datasets], report=str(report),
                                    overlays=overlays, timing_repeats=10), overwrite=True)
    out = {k: m[k] for k in SUMMARY_KEYS if k in m}
    out["baseline"] = {k: m["baseline"][k] for k in ("source", *FIGURES) if k in m["baseline"]}
    return out


def train_base(root: Path, epochs: int = 40, scale: str = "paper", progress=None) -> dict:
    """Full training on the UR train recordings; evaluated on the held-out UR test recordings."""
    root = Path(root)
    run = root / "runs" / "base_ur"
    # validation: the paper's protocol (a random 80/20 of frames: frames of the training recordings, not
    # held-out); the held-out figures are the evaluation on the test recordings
    row = train_run(datasets_of(root, UR_ROBOTS, "train", scale), run, epochs, val_split="frame", progress=progress)
    metrics = evaluate_summary(run, datasets_of(root, UR_ROBOTS, "test", scale), root / "reports" / "base_ur")
    out = {"train": row, "test": metrics}
    write_json(root / "base_ur.json", out)
    return out


def transfer_epochs(n_train: int) -> int:
    """Epochs for a run on ``n_train`` samples: about 6000 sample presentations, 8 to 60 epochs."""
    return int(np.clip(round(6000 / max(n_train, 1)), 8, 60))


def transfer_sweep(root: Path, base_run: Path, counts=TRANSFER_COUNTS, scale: str = "paper",
                   scratch: bool = True, progress=None) -> list[dict]:
    """Transfer the base model to the iiwa with each sample count (and train from scratch on the same
    samples); every run is evaluated on the held-out iiwa test recordings. Writes ROOT/transfer.json."""
    root = Path(root)
    sources = datasets_of(root, ("iiwa",), "train", scale)
    tests = datasets_of(root, ("iiwa",), "test", scale)
    total = sum(len((Path(s) / "samples.jsonl").read_text().splitlines()) for s in sources)
    rows = []
    for count in counts:
        n = min(count or total, total)
        subset = subset_datasets(sources, n, root / "subsets" / f"iiwa_{n}")
        epochs = transfer_epochs(int(0.8 * n))
        for mode in ("transfer", "scratch") if scratch else ("transfer",):
            run = root / "runs" / f"iiwa_{mode}_{n}"
            row = train_run(subset, run, epochs, base=base_run if mode == "transfer" else None,
                            transfer=mode == "transfer", val_split="frame", progress=progress)
            metrics = evaluate_summary(run, tests, root / "reports" / f"iiwa_{mode}_{n}", overlays=6)
            rows.append({"mode": mode, "samples": n, "train": row, "test": metrics})
            write_json(root / "transfer.json", rows)
    return rows


def fmt_figure(v, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{100 * v:.1f} %" if pct else f"{v:.2f}"


PAPER_PROTOCOL = "paper's protocol: frames of the training recordings (not held-out)"
VAL_KEYS = {"mask_iou": "val_mask_iou", "mask_pixel_accuracy": "val_mask_accuracy",
            "type_accuracy": "val_type_accuracy", "joint_error_median_cm": "val_joint_error_median_cm",
            "base_error_median_cm": "val_base_error_median_cm"}


def held_out_label(test: dict) -> str:
    """'held-out recordings' where the evaluation says its recordings are disjoint from the training ones
    (results written before evaluate checked it: the test recordings are separate simulations)."""
    from estimator.metrics import HELD_OUT

    protocol = test.get("protocol", HELD_OUT)
    return HELD_OUT if protocol == HELD_OUT else f"test recordings: {protocol}"


def _with_baseline(value, baseline, pct: bool) -> str:
    text = fmt_figure(value, pct)
    return f"{text} (mean {fmt_figure(baseline, pct)})" if baseline is not None and text != "-" else text


def frame_split_cell(train_row: dict, key: str, pct: bool) -> str:
    """A figure of the run's validation on the paper's frame split, with the training-mean baseline's."""
    return _with_baseline(train_row.get(VAL_KEYS[key]), (train_row.get("val_baseline") or {}).get(key), pct)


def held_out_cell(test: dict, key: str, pct: bool) -> str:
    """A figure of the evaluation on the test recordings (pooled), with the training-mean baseline's."""
    return _with_baseline(test.get(key), (test.get("baseline") or {}).get(key), pct)


def across_recordings_section(runs: list[tuple[str, dict]]) -> list[str]:
    """Median over the test recordings with 95 % bootstrap intervals, model and baseline (runs that have it)."""
    from estimator.metrics import FIGURES, PERCENT_FIGURES

    runs = [(name, t) for name, t in runs if t.get("across_recordings")]
    if not runs:
        return []
    lines = ["", "## Across the test recordings (median over recordings, 95 % bootstrap interval)", "",
             "| figure | " + " | ".join(f"{name}: model | {name}: {t['baseline'].get('source', 'baseline')}"
                                       for name, t in runs) + " |", "|---|" + "---|---|" * len(runs)]

    def cell(entry, key):
        if not entry:
            return "-"
        pct = key in PERCENT_FIGURES
        lo, hi = entry["ci95"]
        return f"{fmt_figure(entry['median'], pct)} [{fmt_figure(lo, pct)}, {fmt_figure(hi, pct)}]"

    for key, label in FIGURES.items():
        if any(key in t["across_recordings"]["model"] for _, t in runs):
            lines.append(f"| {label} | " + " | ".join(
                f"{cell(t['across_recordings']['model'].get(key), key)} | "
                f"{cell(t['across_recordings']['baseline'].get(key), key)}" for _, t in runs) + " |")
    return lines


def write_report(root: Path, out: Path | None = None) -> Path:
    """ROOT/report/: report.md (our Table II beside the paper's, the sweep, the data), fig5c.png (final loss
    and training time against sample count), fig5b.png (per-joint error of the 312-sample transfer)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(root)
    out = Path(out) if out else root / "report"
    out.mkdir(parents=True, exist_ok=True)
    data = json.loads((root / "data.json").read_text()) if (root / "data.json").is_file() else {"recordings": []}
    base = json.loads((root / "base_ur.json").read_text())
    sweep = json.loads((root / "transfer.json").read_text())
    by = {(r["mode"], r["samples"]): r for r in sweep}
    counts = sorted({r["samples"] for r in sweep})
    t312 = min(counts, key=lambda n: abs(n - 312))
    tr = by[("transfer", t312)]
    bt, tt = base["test"], tr["test"]
    lines = ["# The paper's experiment on armsight's data", "",
             "UR3/UR5/UR10 and KUKA LBR iiwa recordings simulated by `armsight simulate`, each calibrated from its "
             "own calibration capture by `armsight calibrate` (not the truth) and labelled with that calibration. "
             "Two test sets: a random 20 % of the training recordings' frames (the paper's 80/20 split, scenes the "
             f"model saw; labelled \"{PAPER_PROTOCOL}\") and held-out recordings whose camera placements and rooms "
             "no training recording has. In parentheses: the predict-the-training-mean baseline (mean joints and "
             "base of the training samples, their mean mask, the majority robot type) on the same images.", "",
             f"## Table II (full: the UR base model; transfer: {t312} iiwa samples)", "",
             f"| | paper full | ours full, {PAPER_PROTOCOL} | ours full, {held_out_label(bt)} | paper transfer | "
             f"ours transfer, {PAPER_PROTOCOL} | ours transfer, {held_out_label(tt)} |",
             "|---|---|---|---|---|---|---|"]
    P = PAPER_TABLE_II
    bv, tv = base["train"], tr["train"]
    for key, name, pct in (("mask_iou", "mask IoU", False), ("mask_pixel_accuracy", "mask accuracy", True),
                           ("type_accuracy", "robot type", True),
                           ("joint_error_median_cm", "joint error median (cm)", False),
                           ("base_error_median_cm", "base error median (cm)", False)):
        lines.append(f"| {name} | {fmt_figure(P['full'].get(key), pct)} | {frame_split_cell(bv, key, pct)} | "
                     f"{held_out_cell(bt, key, pct)} | {fmt_figure(P['transfer'].get(key), pct)} | "
                     f"{frame_split_cell(tv, key, pct)} | {held_out_cell(tt, key, pct)} |")
    lines.append(f"| forward pass (ms, batch 1) | 13.5 (GTX 1080 Ti) | | {bt['forward_ms_per_image']['batch_1']:.1f} "
                 f"(2-core CPU, 128x106) | 13.5 | | {tt['forward_ms_per_image']['batch_1']:.1f} |")
    lines.append(f"| training time | 60 h | | {base['train']['wall_s'] / 60:.1f} min | 2 h | | "
                 f"{tr['train']['wall_s'] / 60:.2f} min |")
    goal_j, goal_m = tt["joint_error_median_cm"] <= 2.87, tt["mask_pixel_accuracy"] >= 0.973
    lines += ["", f"Goals below are judged on the {held_out_label(tt)} (the harder test); the other \"ours\" "
              f"columns are the {PAPER_PROTOCOL}."]
    speedup = base["train"]["wall_s"] / max(tr["train"]["wall_s"], 1e-9)
    lines += ["", "Goals (<= 312 samples): joint median <= 2.87 cm: "
              + ("met" if goal_j else f"**not met** ({tt['joint_error_median_cm']:.2f} cm, "
                                      f"{tt['joint_error_median_cm'] / 2.87:.1f}x)")
              + "; mask accuracy >= 97.3 %: " + ("met" if goal_m else f"**not met** ({100 * tt['mask_pixel_accuracy']:.1f} %)")
              + f"; transfer {speedup:.0f}x faster than full training (goal >= 30x: "
              + ("met" if speedup >= 30 else "**not met**") + f"). On the {PAPER_PROTOCOL}, the transfer's "
              f"joint median is {tv.get('val_joint_error_median_cm', float('nan')):.2f} cm and its mask accuracy "
              f"{100 * tv.get('val_mask_accuracy', float('nan')):.1f} % (goals 2.87 cm, 97.3 %).",
              *across_recordings_section([("full", bt), (f"transfer {t312}", tt)]), "",
              "## Sample-count sweep (held-out iiwa recordings)", "",
              "Validation loss and joint median: the paper's protocol (frames of the training recordings, not "
              "held-out); the last three columns: the held-out iiwa recordings.", "",
              "| samples | mode | epochs | final train loss | val loss (not held-out) | time (s) | val joint median, "
              "not held-out (cm) | held-out joint median (cm) | held-out base median (cm) | held-out mask acc. |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for n in counts:
        for mode in ("transfer", "scratch"):
            r = by.get((mode, n))
            if r:
                lines.append(f"| {n} | {mode} | {r['train']['epochs']} | {r['train']['train_total']:.3f} | "
                             f"{r['train'].get('val_total', float('nan')):.3f} | {r['train']['wall_s']:.0f} | "
                             f"{r['train'].get('val_joint_error_median_cm', float('nan')):.2f} | "
                             f"{r['test']['joint_error_median_cm']:.2f} | {r['test']['base_error_median_cm']:.2f} | "
                             f"{100 * r['test']['mask_pixel_accuracy']:.1f} % |")
    recs = data["recordings"]
    if recs:
        cal = np.array([r["calibration_error_mm"] for r in recs])
        iou = np.array([r["labels_vs_truth"]["mask_iou_mean"] for r in recs])
        jerr = np.array([r["labels_vs_truth"]["joint_error_max_mm"] for r in recs])
        lines += ["", "## Labels made through calibration vs the truth", "",
                  f"{len(recs)} recordings, {sum(r['frames'] for r in recs)} frames. Calibration error "
                  f"(T_camera_base translation): median {np.median(cal):.2f} mm, max {cal.max():.2f} mm; label "
                  f"mask IoU vs truth: mean {iou.mean():.4f}, min {iou.min():.4f}; joint position error: max "
                  f"{jerr.max():.2f} mm over all frames."]
    with atomic_file(out / "report.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for mode, style in (("transfer", "o-"), ("scratch", "s--")):
        ns = [n for n in counts if (mode, n) in by]
        ax[0].plot(ns, [by[(mode, n)]["train"].get("val_total", np.nan) for n in ns], style, label=mode)
        ax[1].plot(ns, [by[(mode, n)]["train"]["wall_s"] for n in ns], style, label=mode)
    for a, t in zip(ax, ("final validation loss", "training time (s)")):
        a.set_xscale("log"), a.set_xlabel("iiwa training samples"), a.set_title(t), a.legend(), a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "fig5c.png", dpi=120)
    plt.close(fig)
    per = tt["joint_error_per_joint"].get("iiwa", {})
    if per:
        fig, a = plt.subplots(figsize=(6, 3.5))
        a.bar(np.arange(1, len(per["median_cm"]) + 1), per["median_cm"])
        a.set_xlabel("iiwa joint"), a.set_ylabel("median error (cm)"), a.set_title(f"transfer, {t312} samples")
        fig.tight_layout()
        fig.savefig(out / "fig5b.png", dpi=120)
        plt.close(fig)
    return out / "report.md"


def ship_base_model(run: Path, dest: Path | None = None) -> Path:
    """The run's weights, model config and metadata (no optimizer state) as the package's base model."""
    import torch

    from estimator.checkpoint import load_checkpoint, save_checkpoint

    from .demo import BASE_MODEL

    state = load_checkpoint(run)
    dest = Path(dest) if dest else BASE_MODEL
    dest.parent.mkdir(parents=True, exist_ok=True)
    keep = {k: state[k] for k in ("model", "model_config", "meta", "config") if k in state}
    keep["model"] = {k: v.clone() for k, v in keep["model"].items()}
    save_checkpoint(dest, {**keep, "epoch": state.get("epoch"), "shipped_from": str(run),
                           "torch": str(torch.__version__)})
    return dest
