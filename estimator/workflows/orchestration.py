"""What the demo and the experiment share: recordings simulated, calibrated from their own capture and
labelled with that calibration (each stage keyed by its config, estimator/workflows/stages.py), training runs and their
evaluation summaries. cli is the only package that imports both labeler and estimator; this module is where
that orchestration lives, estimator/workflows/demo.py and estimator/workflows/experiment.py both use it."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from armsight.labeler.dataset import atomic_file

from .stages import is_current, mark_stage, stage_key


@dataclass(frozen=True)
class RecordingSpec:
    """One simulated recording of the experiment."""

    name: str
    robot: str
    frames: int
    seed: int
    split: str          # "train" or "test" (test scenes share no camera placement or room with train)
    camera: str | None = None   # a camera preset (calibration_data/cameras); None: the Kinect v2


def write_json(path: Path, data) -> None:
    """A JSON file written atomically (labeler.dataset.atomic_file): a crash never leaves half of one."""
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1, default=str) + "\n")




def build_recording(spec: RecordingSpec, root: Path, workers: int = 2, capture_frames: int | None = None,
                    progress=None) -> dict:
    """Simulate, calibrate from the capture, label with that calibration; returns the recording's record."""
    from armsight.labeler.calibration.calibrate import calibrate_capture
    from armsight.labeler.calibration.result import load_calibration, save_calibration
    from armsight.labeler.camera import preset
    from armsight.labeler.labelling import LabelConfig, label_sessions
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session
    from armsight.labeler.transforms import pose_error
    from armsight.labeler.truth import compare_to_truth

    rec = root / "recordings" / spec.name
    dataset = root / "datasets" / spec.name
    label_config = LabelConfig(workers=workers)
    # each stage keyed by what went into it: a changed spec re-simulates, and so re-calibrates and re-labels
    keys = {"simulate": stage_key({"stage": "simulate", **asdict(spec), "capture_frames": capture_frames})}
    keys["calibrate"] = stage_key({"stage": "calibrate", "recording": keys["simulate"]})
    keys["label"] = stage_key({"stage": "label", "calibration": keys["calibrate"],
                               **{k: v for k, v in asdict(label_config).items() if k != "workers"}})
    seconds = {}
    t = time.perf_counter()
    if not is_current(rec, keys["simulate"]):
        simulate_session(SimulateConfig(spec.robot, spec.frames, spec.seed, workers=workers,
                                        capture_frames=capture_frames,
                                        camera=preset(spec.camera) if spec.camera else None),
                         rec, overwrite=True, progress=progress)
        mark_stage(rec, keys["simulate"], asdict(spec))
    seconds["simulate"] = time.perf_counter() - t
    t = time.perf_counter()
    if not is_current(rec / "calibration.json", keys["calibrate"]):
        save_calibration(rec / "calibration.json", calibrate_capture(rec / "calibration_capture").calibration)
        mark_stage(rec / "calibration.json", keys["calibrate"], {"capture": str(rec / "calibration_capture")})
    calib = load_calibration(rec / "calibration.json")
    seconds["calibrate"] = time.perf_counter() - t
    t = time.perf_counter()
    if not is_current(dataset, keys["label"]):
        label_sessions([rec / "session"], [calib.T_camera_base], dataset, label_config, overwrite=True)
        mark_stage(dataset, keys["label"], {"recording": str(rec)})
    seconds["label"] = time.perf_counter() - t
    truth = json.loads((rec / "truth.json").read_text())
    t_err, r_err = pose_error(calib.T_camera_base, np.array(truth["T_camera_base"]))
    return {**asdict(spec), "calibration_error_mm": t_err * 1000, "calibration_error_deg": float(np.degrees(r_err)),
            "calibration_verdict": calib.extra.get("verdict"),
            "calibration_std_mm": calib.extra.get("std_translation_mm"),
            "labels_vs_truth": compare_to_truth(dataset, rec / "truth.json"), "seconds": seconds}




# issue 12's goals (held-out protocol): the experiment's report and the demo say how far each is missed
GOALS = (("UR joint median, held-out (cm)", 2.46), ("iiwa transfer joint median, held-out (cm)", 2.87),
         ("mask IoU, held-out", 0.90), ("robot type, held-out", 0.99), ("base median, held-out (cm)", 2.0),
         ("joint median with joint readings, held-out (cm)", 1.0))
READINGS_GOAL_CM = GOALS[5][1]


def subset_datasets(sources: list[Path], count: int | None, out: Path, seed: int = 0) -> list[Path]:
    """``count`` samples drawn (seeded) from the datasets ``sources``, as dataset folders under ``out`` that
    share the sources' images (``labeler.dataset.write_subset``); all of them for None."""
    from armsight.labeler.dataset import write_subset

    rng = np.random.default_rng(seed)
    rows = [(i, line) for i, src in enumerate(sources)
            for line in (Path(src) / "samples.jsonl").read_text().splitlines() if line.strip()]
    keep = sorted(rng.choice(len(rows), size=min(count, len(rows)), replace=False)) if count else range(len(rows))
    by_source: dict[int, list[str]] = {}
    for k in keep:
        by_source.setdefault(rows[k][0], []).append(rows[k][1])
    return [write_subset(sources[i], out / Path(sources[i]).name, lines) for i, lines in sorted(by_source.items())]


def train_run(datasets: list[Path], out: Path, epochs: int, base: Path | None = None, transfer: bool = False,
              feature_cache: bool = True, input_size: tuple[int, int] | None = (128, 106), seed: int = 0,
              val_split: str = "recording",
              progress=None, arch: str = "m18", transfer_layers: str = "last") -> dict:
    """One training run (the paper's network unless ``arch`` says otherwise: this is its reproduction);
    returns its final log row plus wall time, the split and its protocol. ``input_size`` None: the arch's."""
    from ..training.config import TrainConfig
    from ..training.loop import train

    w, h = input_size or (None, None)
    config = TrainConfig(datasets=[str(d) for d in datasets], out=str(out), epochs=epochs, arch=arch,
                         input_width=w, input_height=h, seed=seed, val_split=val_split,
                         base_run=str(base) if base else None, transfer=transfer, feature_cache=feature_cache,
                         transfer_layers=transfer_layers)
    t = time.perf_counter()
    result = train(config, overwrite=True, progress=progress)
    return {**result.log[-1], "wall_s": time.perf_counter() - t, "epochs": epochs,
            "val_split": result.meta.get("val_split"), "val_protocol": result.meta.get("val_protocol"),
            "val_baseline": result.meta.get("val_baseline")}


SUMMARY_KEYS = ("images", "mask_iou", "mask_pixel_accuracy", "empty_mask_pixel_accuracy", "type_accuracy",
                "joint_error_median_cm", "joint_error_mean_cm", "joint_error_per_joint", "add_auc_0_10cm",
                "add_auc_0_100mm", "base_error_median_cm", "keypoint_error_median_px", "pck_10px",
                "forward_ms_per_image", "protocol", "across_recordings", "per_recording", "by_camera_model",
                "with_joint_readings", "pipeline", "arch")


def evaluate_summary(run: Path, datasets: list[Path], report: Path, overlays: int = 12) -> dict:
    """The evaluation's main figures, its protocol, the figures across recordings and the baseline's."""
    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run
    from armsight.estimator.evaluation.metrics import FIGURES

    m = evaluate_run(EvaluateConfig(run=str(run), datasets=[str(d) for d in datasets], report=str(report),
                                    overlays=overlays, timing_repeats=10), overwrite=True)
    out = {k: m[k] for k in SUMMARY_KEYS if k in m}
    out["baseline"] = {k: m["baseline"][k] for k in ("source", *FIGURES) if k in m["baseline"]}
    return out


def fmt_figure(v, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{100 * v:.1f} %" if pct else f"{v:.2f}"


